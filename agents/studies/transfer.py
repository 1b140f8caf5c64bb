"""``python -m agents.transfer``: the per-rod policy, trained on small trees, zero-shot on large.

    python -m agents.transfer --seeds 5 --total-timesteps 150000 --episodes 20 --jobs 2 \\
        --out results/transfer

1. **Train** (``train.py --policy rod``, one process per trial, resumed where its ``model.zip``
   is there) on each of two sources, ``--seeds`` seeds each: ``random5``, a new random 5-rod
   tree every episode (``RandomTree-v0``, ``tree_seed=None``), and ``fixed``, the tree of
   ``--env`` (FiveLink by default).
2. **Evaluate zero-shot** every model on every target of :data:`TARGETS` (FiveLink, a 20-link
   chain, a 20-rod star, 50- and 200-link random trees), beside the analytic law with the
   paper's gains (``baseline``) and with gains tuned on that target (``baseline_tuned``), on the
   same ``--episodes`` held-out episodes. An MLP PPO trained on that very tree is shown where one
   exists: the FiveLink study's (``--mlp``); an MLP's input is fixed to one tree, so elsewhere
   the table says it cannot run.
3. **Aggregate** with rliable (:mod:`agents.studies.aggregate`: IQM of the per-episode RMS edge
   error, stratified-bootstrap CIs over seeds and episodes), write ``transfer.json``,
   ``transfer.md`` and ``transfer.png`` (error against the number of rods).

While it runs, stderr says which phase and target runs and how far along it is
(:mod:`agents.progress`); ``--quiet`` drops that, and stdout is the same either way.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from agents import progress as pg
from agents.cli import ENV_ERRORS, user_errors
from agents.evaluation.comparison import compare
from agents.seeds import EVAL_SEED
from agents.studies.aggregate import aggregate
from agents.training.artifacts import REPO, portable_path

FIVE = "sar_gym/FiveLink-v0"
RANDOM = "sar_gym/RandomTree-v0"
# The sources: name -> (env id, env kwargs); "fixed" takes --env.
RANDOM_SOURCE = (RANDOM, {"n_links": 5, "tree_seed": None})
# The targets: name -> (env id, env kwargs, rods).
TARGETS: dict[str, tuple[str, dict[str, Any], int]] = {
    "FiveLink": (FIVE, {}, 5),
    "Chain20": ("sar_gym/Chain-v0", {"n_links": 20}, 20),
    "Star20": ("sar_gym/Star-v0", {"n_links": 20}, 20),
    "RandomTree50": (RANDOM, {"n_links": 50}, 50),
    "RandomTree200": (RANDOM, {"n_links": 200}, 200),
}
MLP_STUDY = "results/study-FiveLink-v0"  # the plain-PPO MLPs trained on FiveLink, 5 seeds


def sources(env_id: str) -> dict[str, tuple[str, dict[str, Any]]]:
    """name -> (env id, env kwargs): ``random5`` and the fixed tree, named after ``env_id``
    (``fivelink``)."""
    return {"random5": RANDOM_SOURCE, env_id.split("/")[-1].split("-")[0].lower(): (env_id, {})}


def shown(path: Path) -> str:
    """``path`` relative to the repository (where the commands run): no absolute path of this
    machine in a log or a report."""
    return os.path.relpath(Path(path).resolve(), REPO)


def train_command(env_id: str, env_kwargs: dict[str, Any], seed: int, total: int,
                  folder: Path, episodes: int, tuned: dict[str, float],
                  extra: tuple[str, ...] = ()) -> list[str]:
    """One trial's ``train.py --policy rod`` command line (``extra``: more train.py flags)."""
    return [sys.executable, str(REPO / "train.py"), "--env", env_id, "--env-kwargs",
            json.dumps(env_kwargs), "--policy", "rod", "--seed", str(seed),
            "--total-timesteps", str(total), "--out", shown(folder), "--eval-episodes",
            str(episodes), "--no-gifs", "--no-progress-bar", "--tuned-gains", json.dumps(tuned),
            *extra]


def train(out: Path, env_id: str, seeds: list[int], total: int, episodes: int,
          jobs: int, tune_episodes: int, extra: tuple[str, ...] = (),
          train_missing: bool = True) -> dict[str, Path]:
    """Every (source, seed) model, trained where its folder has no ``model.zip`` yet (the
    source's gains tuned once, for the training-time comparison, as a study does); with
    ``train_missing`` False, only the models already there."""
    from agents.evaluation.tuning import tune_gains

    todo, folders = [], {}
    for name, (src_id, kwargs) in sources(env_id).items():
        tuned = None
        for seed in seeds:
            folder = out / "trials" / f"{name}-s{seed}"
            if (folder / "model.zip").is_file() or train_missing:
                folders[f"{name}-s{seed}"] = folder
            if train_missing and not (folder / "model.zip").is_file():
                if tuned is None:
                    g = tune_gains(src_id, kwargs, episodes=tune_episodes)
                    tuned = {"kc": g["kc"], "kv": g["kv"]}
                todo.append(train_command(src_id, kwargs, seed, total, folder, episodes, tuned,
                                          extra))

    def run(cmd: list[str]) -> None:
        folder = REPO / cmd[cmd.index("--out") + 1]
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / "train.log", "w") as log:
            rc = subprocess.run(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT).returncode
        if rc != 0:
            raise RuntimeError(f"train.py failed (exit {rc}); see {folder / 'train.log'}")

    pg.phase(f"transfer: training {len(todo)} models, {max(1, jobs)} at a time (train.py, logs "
             f"in {out / 'trials'}/*/train.log)")
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool, \
            pg.bar(len(todo), "training", unit="model") as bar:  # each trial is a process
        futures = [pool.submit(run, cmd) for cmd in todo]
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            bar.update(len(finished))
        for f in futures:
            f.result()
    return folders


def evaluate_target(target: str, folders: dict[str, Path], episodes: int, seed: int,
                    mlp: Path | None, tune_episodes: int) -> dict[str, Any]:
    """Per-episode RMS edge errors on one target: {policy: (seeds, episodes) list}, plus the
    tuned gains and which policies could not run."""
    from agents.evaluation.episodes import make_eval_env
    from agents.evaluation.policies import PPOPolicy, analytic_policies
    from agents.evaluation.tuning import tune_gains

    env_id, kwargs, _ = TARGETS[target]
    observed = {**kwargs, "observe_tree": True}  # what the per-rod models read
    models = {name: PPOPolicy.load(f, env_id, device="cpu", env_kwargs=observed)
              for name, f in folders.items()}
    tuned = tune_gains(env_id, kwargs, episodes=tune_episodes)
    probe = make_eval_env(env_id, 1, observed)
    policies = {**models, **analytic_policies(probe, tuned)}
    _, runs = compare(env_id, policies, episodes, seed, observed)
    rms = {name: run.metrics["rms_edge_error"] for name, run in runs.items()}
    scores: dict[str, Any] = {}
    for source in dict.fromkeys(n.rsplit("-s", 1)[0] for n in models):
        scores[f"rod_{source}"] = np.array([rms[n] for n in models
                                            if n.rsplit("-s", 1)[0] == source])
    for name in ("baseline", "baseline_tuned"):
        scores[name] = rms[name][None]
    missing = {}
    if mlp is not None and target == "FiveLink":
        trials = sorted(mlp.glob("trials/ppo-s*"))
        mlps = {t.name: PPOPolicy.load(t, env_id, device="cpu", env_kwargs=kwargs or None)
                for t in trials}
        _, mlp_runs = compare(env_id, mlps, episodes, seed, kwargs or None)  # the same episodes
        scores["mlp"] = np.array([r.metrics["rms_edge_error"] for r in mlp_runs.values()])
    else:
        width = probe.single_observation_space.shape[0] - 2 * TARGETS[target][2]
        missing["mlp"] = (f"not run: an MLP's input is one tree's {width} numbers, and none was "
                          "trained on this tree in this study")
    return {"scores": {k: v.tolist() for k, v in scores.items()}, "tuned_gains":
            {k: tuned[k] for k in ("kc", "kv")}, "missing": missing,
            "success": {k: float(np.mean(r.metrics["success"])) for k, r in runs.items()
                        if k in ("baseline", "baseline_tuned")}}




def report(results: dict[str, Any], meta: dict[str, Any]) -> dict[str, Any]:
    """rliable's IQM and CIs per (policy, target), and the markdown table."""
    scores: dict[str, dict[str, Any]] = {}
    for target, r in results.items():
        for policy, x in r["scores"].items():
            scores.setdefault(policy, {})[target] = np.asarray(x)
    stats = aggregate(scores)
    table = {p: {t: stats["variants"][p]["conditions"].get(t) for t in results}
             for p in stats["variants"]}
    return {"meta": meta, "targets": {t: {"rods": TARGETS[t][2], **r} for t, r in
                                      results.items()},
            "iqm": table, "profiles": stats["profiles"]}


def markdown(study: dict[str, Any]) -> str:
    targets = list(study["targets"])
    lines = ["| policy | " + " | ".join(f"{t} ({study['targets'][t]['rods']})" for t in targets)
             + " |", "|---|" + "---|" * len(targets)]
    for p, by in study["iqm"].items():
        cells = []
        for t in targets:
            e = by.get(t)
            if e is None:
                cells.append("n/a")
                continue
            mark = ""
            if p.startswith("rod_"):
                base = study["iqm"]["baseline"][t]["ci"]
                mark = " ✓" if e["ci"][1] < base[0] else ""
            cells.append(f"{1e3 * e['iqm']:.1f} [{1e3 * e['ci'][0]:.1f}, {1e3 * e['ci'][1]:.1f}]"
                         f"{mark}")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    notes = [f"- {t}, mlp: {r['missing']['mlp']}" for t, r in study["targets"].items()
             if "mlp" in r["missing"]]
    return ("IQM of the per-episode RMS edge error, mm [95% stratified-bootstrap CI over seeds × "
            "episodes]; ✓: the per-rod policy's CI lies wholly below the paper gains'.\n\n"
            + "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n")


def plot(study: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    targets = list(study["targets"])
    rods = [study["targets"][t]["rods"] for t in targets]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for k, (p, by) in enumerate(study["iqm"].items()):
        pts = [(r + 0.03 * k * r, by[t]) for r, t in zip(rods, targets, strict=True) if by.get(t)]
        if not pts:
            continue
        x = [q[0] for q in pts]
        y = np.array([1e3 * q[1]["iqm"] for q in pts])
        lo = y - np.array([1e3 * q[1]["ci"][0] for q in pts])
        hi = np.array([1e3 * q[1]["ci"][1] for q in pts]) - y
        ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, linestyle="none", label=p)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(sorted(set(rods)))
    ax.set_xticklabels([str(r) for r in sorted(set(rods))])
    ax.set_xlabel("rods of the target tree (log)")
    ax.set_ylabel("IQM RMS edge error, mm (log)")
    ax.set_title("zero-shot transfer: " + ", ".join(targets), fontsize=8)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m agents.transfer",
                                description=__doc__.splitlines()[0])
    p.add_argument("--env", default=FIVE, help="the fixed-tree source (the other: random 5-rod)")
    p.add_argument("--seeds", type=int, default=5, help="seeds per source: 0 .. N-1")
    p.add_argument("--total-timesteps", type=int, default=150_000, help="steps per trial")
    p.add_argument("--episodes", type=int, default=20, help="held-out episodes per target")
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="first evaluation seed")
    p.add_argument("--targets", default=",".join(TARGETS), help="comma list of TARGETS")
    p.add_argument("--jobs", type=int, default=1, help="trials trained at once")
    p.add_argument("--mlp", type=Path, default=Path(MLP_STUDY),
                   help="a study folder whose trials/ppo-s* are MLPs trained on FiveLink")
    p.add_argument("--tune-episodes", type=int, default=8, help="episodes per gain pair")
    p.add_argument("--train", action=argparse.BooleanOptionalAction, default=True,
                   help="train the missing models (--no-train: evaluate those already there)")
    p.add_argument("--n-envs", type=int, default=None, help="train.py --n-envs (default: config)")
    p.add_argument("--eval-freq", type=int, default=None,
                   help="train.py --eval-freq: steps between training-time evaluations")
    p.add_argument("--out", type=Path, default=Path("results/transfer"), help="output folder")
    pg.add_quiet_flag(p)
    a = p.parse_args(argv)
    unknown = [t for t in a.targets.split(",") if t not in TARGETS]
    if unknown:
        p.error(f"--targets: unknown {', '.join(unknown)}; expected a comma list of "
                f"{', '.join(TARGETS)}")
    for flag in ("seeds", "total_timesteps", "episodes", "jobs", "tune_episodes"):
        if getattr(a, flag) < 1:
            p.error(f"--{flag.replace('_', '-')} must be a positive integer, got "
                    f"{getattr(a, flag)}")
    if a.seed < 0:
        p.error(f"--seed must be a non-negative integer, got {a.seed}")
    from agents.evaluation.episodes import make_eval_env

    # the fixed source: a sar_gym id (gymnasium's NameNotFound otherwise) that observes its tree
    with user_errors(p, f"--env {a.env}: ", ENV_ERRORS):
        make_eval_env(a.env, 1, {"observe_tree": True}).close()
    return a


def command(args: argparse.Namespace) -> str:
    """The command line that gives these results, with repository-relative paths."""
    return (f"python -m agents.transfer --env {args.env} --seeds {args.seeds} "
            f"--total-timesteps {args.total_timesteps} --episodes {args.episodes} "
            f"--seed {args.seed} --targets {args.targets} --jobs {args.jobs} "
            f"--mlp {shown(args.mlp)} --tune-episodes {args.tune_episodes} "
            + "".join(f"--{k.replace('_', '-')} {v} " for k, v in
                      (("n_envs", args.n_envs), ("eval_freq", args.eval_freq)) if v is not None)
            + ("" if args.train else "--no-train ") + f"--out {shown(args.out)}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    with pg.unless_quiet(args):
        return _main(args)


def _main(args: argparse.Namespace) -> dict[str, Any]:
    """The three phases of the module docstring for parsed ``args``."""
    import torch

    torch.set_num_threads(1)  # small networks: threads cost more than they give (index_add_ 10x)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    extra = tuple(x for flag, v in (("--n-envs", args.n_envs), ("--eval-freq", args.eval_freq))
                  if v is not None for x in (flag, str(v)))
    pg.phase("transfer phase 1/3: train the per-rod models")
    folders = train(out, args.env, list(range(args.seeds)), args.total_timesteps,
                    args.episodes, args.jobs, args.tune_episodes, extra, args.train)
    train_s = time.perf_counter() - t0
    mlp = args.mlp if (args.mlp / "trials").is_dir() else None
    targets = args.targets.split(",")
    results = {}
    for k, t in enumerate(targets, 1):
        pg.phase(f"transfer phase 2/3: zero-shot on target {k}/{len(targets)}, {t} "
                 f"({TARGETS[t][2]} rods)")
        results[t] = evaluate_target(t, folders, args.episodes, args.seed, mlp,
                                     args.tune_episodes)
    pg.phase(f"transfer phase 3/3: aggregate (rliable) and write the report -> {out}")
    meta = {"command": command(args),
            "sources": {k: {"env_id": v[0], "env_kwargs": v[1]} for k, v in
                        sources(args.env).items()},
            "seeds": args.seeds, "models": sorted(folders),
            "total_timesteps": args.total_timesteps,
            "episodes": args.episodes, "eval_seed": args.seed,
            "mlp": portable_path(mlp, out) if mlp is not None else None,
            "wall_time_s": {"train": round(train_s, 1),
                            "evaluate": round(time.perf_counter() - t0 - train_s, 1)}}
    study = report(results, meta)
    (out / "transfer.json").write_text(json.dumps(study, indent=2))
    text = markdown(study)
    (out / "transfer.md").write_text("# Zero-shot transfer of the per-rod policy\n\n"
                                     f"`{meta['command']}`\n\n" + text)
    plot(study, out / "transfer.png")
    print(text)
    return study


if __name__ == "__main__":
    main()
