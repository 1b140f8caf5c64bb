"""``python -m agents.study``: a multi-seed study of the learned variants under every condition.

    python -m agents.study --env sar_gym/TwoLink-v0 --seeds 5 \
        --variants ppo,ppo_residual,ppo_robust --total-timesteps 300000 --out runs/study \
        [--episodes 50] [--jobs 2] [--conditions all] [--no-sweeps] \
        [--backend sequential|ray] [--address HEAD:6379] [--cpus-per-trial 1] [--quiet] \
        [--cost-limit C] [--tuned-gains '{"kc": 160, "kv": 40}']

``--seeds K`` is seeds 0 .. K−1; a comma list (``0,3,7``, or ``7,`` for seed 7 alone) names them.

Every (variant, seed) is a trial (:mod:`agents.studies.trials`): train.py in its own process, then
an evaluation under every preset; a trial recorded with other settings is refused unless
``--force``. The ``sequential`` backend (default) runs the trials here, ``--jobs`` at a time;
``--backend ray`` runs them as Ray Tune trials (:mod:`agents.distributed.tune_backend`: a local Ray,
or the cluster at ``--address``), with checkpoints and retries. Both give the same numbers. The
analytic policies (``baseline``: the paper's gains; ``baseline_tuned``) do not depend on the
training seed: they are evaluated once per preset, on the same episodes; their gain search runs
once (or ``--tuned-gains`` gives its result) and every trial's train.py reuses it. The
statistics are :mod:`agents.studies.aggregate`'s (rliable), the outputs
:mod:`agents.studies.study_report`'s; with ``--sweeps`` (default) the robustness sweeps run over
every trial's model, each variant's seeds × episodes pooled (:mod:`agents.evaluation.robustness`).

``DIR`` receives ``study.json`` (``env_id``, ``seeds``, ``variants``: name -> ``conditions``:
preset -> {``iqm``, ``ci``, ``per_seed``, ...}, the analytic policies included, plus
``profiles``, ``robustness`` and ``meta``: command, machine, wall time, budgets; no absolute
paths), ``study.md``, ``performance_profiles.png``, ``conditions_iqm.png``, ``robustness.json``
and ``robustness.png``.

**With collisions** (an env whose ``collisions`` is not ``"off"``: the Safe ids, or
``--env-kwargs '{"collisions": "cost"}'``; issue 20) each variant's preset entry also has
``cost`` ({``iqm``, ``ci``, ``mean``, ``mean_ci``, ``per_seed``}: the episode cost, the sum of
``info["cost"]`` over an episode, aggregated by the same stratified bootstrap as the score,
:func:`agents.studies.aggregate.aggregate_cost`), ``collision_rate`` (the fraction of seeds ×
episodes with an episode cost > 0) and ``collision_rate_ci``; ``meta.cost_limit`` is the
``--cost-limit`` handed to the trials that train against it (``ppo_lagrangian``; default
train.py's, :func:`agents.training.lagrangian.default_cost_limit`: Safety-Gymnasium's 25 per 1000
steps of episode, 6.25 on the 250-step Safe ids); the analytic policies include ``safety_filter``;
study.md gets the cost and collision-rate tables, and ``pareto.png`` shows, per preset, every
policy's IQM RMS edge error against its mean episode cost, each with its 95% CI as error bars,
and the cost limit. With collisions off none of this is there and the study is as before.

**On joint torques** (``action_mode="joint_torque"``, the default of the torque ids
:data:`sar_gym.envs.TORQUE_IDS`; issue 22) the analytic policies are those of
:func:`agents.evaluation.policies.analytic_names`: ``torque_mapped`` (the law mapped onto the
motors, the scenario's gains), ``torque_mapped_tuned`` (the same at the tuned gains, the search
run on the mapped law) and, at a pinned or railed root, ``computed_torque`` (at the tuned gains);
``torque_mapped_tuned`` is the reference of P(improvement) (``score.reference``) and
``torque_mapped`` the law a trial's time to beat the paper is measured against. On the torque ids
the score (``score.metric``) is the ``final_edge_error``, the edge error at the episode's last
step, instead of the ``rms_edge_error`` (:func:`agents.studies.aggregate.score_metric`).
``--conditions all`` runs the presets the env takes (joint torques have no leader thrust to feed
forward, so ``no_feedforward``, ``delayed_feedforward`` and ``all`` are refused), naming the
others in ``meta.conditions_skipped``; a list naming a refused preset is a usage error.

While it runs, stderr says which phase runs and how far along it is (:mod:`agents.progress`):
the trials (each trial's training counted at its checkpoints), the analytic policies, the
sweeps, the report; ``--quiet`` drops that, and stdout is the same either way.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents import progress as pg
from agents.cli import ENV_ERRORS, user_errors
from agents.evaluation.comparison import (
    applicable_conditions,
    compare_conditions,
    parse_conditions,
    parse_env_kwargs,
    parse_json_object,
    refused_text,
)
from agents.evaluation.episodes import SUCCESS_FRACTION, make_eval_env
from agents.evaluation.policies import AnalyticNames, analytic_names, checks_collisions
from agents.evaluation.report import machine
from agents.seeds import EVAL_SEED, check_training_seed
from agents.studies.aggregate import (
    COST,
    REPS,
    aggregate,
    aggregate_cost,
    score_metric,
    summarize_times,
    time_to_beat,
)
from agents.studies.study_report import markdown, write
from agents.studies.trials import (
    TRIAL_FILE,
    TrialConfig,
    run_trial,
    run_trials,
    trial_name,
    trial_spec,
)
from agents.training.artifacts import portable_path
from agents.training.lagrangian import default_cost_limit  # train.py's: 25 per 1000 episode steps

__all__ = ["TrialConfig", "aggregate", "default_cost_limit", "main", "markdown", "run_trial",
           "run_trials", "summarize_times", "time_to_beat", "trial_name", "trial_spec", "write"]


BACKENDS = ("sequential", "ray")


def parse_seeds(text: str) -> list[int]:
    """``K`` -> 0 .. K−1; ``a,b,c`` -> those seeds (distinct, >= 0). ValueError otherwise."""
    text = str(text).strip()
    try:
        if "," not in text:
            k = int(text)
            if k < 1:
                raise ValueError
            return list(range(k))
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--seeds must be a count K >= 1 (seeds 0..K-1) or a comma list of "
                         f"seeds >= 0 like 0,3,7; got {text!r}") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds must list distinct seeds >= 0; got {text!r}")
    return seeds


def parse_variants(text: str) -> list[str]:
    """A comma list of :data:`agents.training.variants.LEARNED`; ValueError naming the unknown
    ones."""
    from agents.training.variants import LEARNED

    names = [n.strip() for n in str(text).split(",") if n.strip()]
    unknown = [n for n in names if n not in LEARNED]
    if not names or unknown or len(set(names)) != len(names):
        raise ValueError(f"--variants must be distinct names from {', '.join(LEARNED)}; got "
                         f"{text!r}")
    return names


def parse_args(argv: list[str] | None = None) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    p = argparse.ArgumentParser(prog="python -m agents.study",
                                description="A multi-seed study of PPO variants under conditions.")
    p.add_argument("--env", default="sar_gym/TwoLink-v0", help="registered sar_gym id")
    p.add_argument("--seeds", default="5", help="K (seeds 0..K-1) or a comma list (0,3,7)")
    p.add_argument("--variants", default="ppo,ppo_residual,ppo_robust",
                   help="comma list of learned variants")
    p.add_argument("--total-timesteps", type=int, default=None,
                   help="training steps per trial (default: the config's)")
    p.add_argument("--out", type=Path, default=None,
                   help="study folder (default: runs/study-<env>)")
    p.add_argument("--episodes", type=int, default=50, help="held-out episodes per preset")
    p.add_argument("--jobs", type=int, default=None,
                   help="trials run at once (default: 1 sequential; ray: as the CPUs allow)")
    p.add_argument("--backend", choices=BACKENDS, default="sequential",
                   help="run the trials here (sequential) or as Ray Tune trials (ray)")
    p.add_argument("--address", default=None,
                   help="with --backend ray: a running Ray cluster (default: a local Ray)")
    p.add_argument("--cpus-per-trial", type=float, default=None,
                   help="with --backend ray: CPUs each trial asks for (default 1)")
    p.add_argument("--conditions", default="all", help="'all' or a comma list of presets")
    p.add_argument("--env-kwargs", default=None, help="env kwargs as a JSON object")
    p.add_argument("--n-envs", type=int, default=None, help="train.py --n-envs")
    p.add_argument("--eval-freq", type=int, default=None, help="train.py --eval-freq")
    p.add_argument("--config", type=Path, default=None, help="train.py --config (hyperparameters)")
    p.add_argument("--reps", type=int, default=REPS, help="bootstrap resamples")
    p.add_argument("--cost-limit", type=float, default=None,
                   help="on an env that checks collisions: train.py --cost-limit of the "
                        "variants that train against it, the expected episode cost allowed "
                        "(default: 25 x episode steps / 1000)")
    p.add_argument("--tuned-gains", default=None,
                   help="the tuned analytic law's gains as JSON, e.g. '{\"kc\": 160, \"kv\": "
                        "40}': the gain search's result, not run again (default: searched once, "
                        "or read from the first trial's policy.json)")
    p.add_argument("--force", action="store_true", help="redo trials recorded with other settings")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--sweeps", action=argparse.BooleanOptionalAction, default=True,
                   help="the robustness sweeps (agents/evaluation/robustness.py) over every "
                        "trial's model")
    pg.add_quiet_flag(p)
    return p, p.parse_args(argv)


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, Any]:
    """Every input checked before anything runs; returns the parsed pieces."""
    from agents.training.ppo import load_config

    for name in ("episodes", "jobs", "reps"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name} must be a positive integer, got {getattr(args, name)}")
    if args.backend != "ray" and (args.address is not None or args.cpus_per_trial is not None):
        parser.error("--address and --cpus-per-trial need --backend ray")
    if args.cpus_per_trial is not None and not args.cpus_per_trial > 0:
        parser.error(f"--cpus-per-trial must be positive, got {args.cpus_per_trial}")
    if args.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            parser.error('--backend ray needs Ray: pip install -e ".[distributed]"')
        if args.address is not None:  # no head there: one line in seconds, not ray.init's wait
            from agents.distributed.tune_backend import check_address

            with user_errors(parser):
                check_address(args.address)
    with user_errors(parser):
        seeds = parse_seeds(args.seeds)
        variants = parse_variants(args.variants)
        conditions = parse_conditions(args.conditions)
        env_kwargs = parse_env_kwargs(args.env_kwargs)
    # gymnasium's unknown id, a bad kwarg (TypeError), a missing config file or entry
    with user_errors(parser, f"--env {args.env} (env kwargs {json.dumps(env_kwargs)}): ",
                     ENV_ERRORS):
        probe = make_eval_env(args.env, 1, env_kwargs)
        costed = checks_collisions(probe)
        steps = probe.sar_spec.max_episode_steps
        names = analytic_names(probe)
        probe.close()
        cfg = load_config(args.env, args.config)
    # the presets this env takes: on joint torques no leader thrust feed-forward to remove
    conditions, skipped = applicable_conditions(args.env, conditions, env_kwargs)
    if skipped and args.conditions.strip() != "all":
        parser.error(f"--conditions: {args.env} refuses {refused_text(skipped)}")
    if not conditions:
        parser.error(f"--conditions: {args.env} takes none of them: {refused_text(skipped)}")
    cost_limit = None
    if args.cost_limit is not None and not costed:
        parser.error(f"--cost-limit needs an env that checks collisions; {args.env} with env "
                     f"kwargs {json.dumps(env_kwargs)} has collisions off (pass "
                     '--env-kwargs \'{"collisions": "cost"}\' or a Safe id)')
    if costed:
        cost_limit = default_cost_limit(steps) if args.cost_limit is None else args.cost_limit
        if not (np.isfinite(cost_limit) and cost_limit >= 0):
            parser.error(f"--cost-limit must be a finite episode cost >= 0, got {cost_limit}")
    total = cfg.n_timesteps if args.total_timesteps is None else args.total_timesteps
    for flag, value in (("--total-timesteps", total), ("--n-envs", args.n_envs),
                        ("--eval-freq", args.eval_freq)):
        if value is not None and value < 1:
            parser.error(f"{flag} must be a positive integer, got {value}")
    with user_errors(parser):
        for s in seeds:
            check_training_seed(s, args.n_envs or cfg.n_envs)
    tuned = None
    if args.tuned_gains is not None:
        with user_errors(parser):
            tuned = parse_json_object(args.tuned_gains, "--tuned-gains")
        if set(tuned) - {"kc", "kv"} or not all(
                not isinstance(tuned.get(k), bool) and isinstance(tuned.get(k), int | float)
                and np.isfinite(tuned[k]) and tuned[k] > 0 for k in ("kc", "kv")):
            parser.error(f"--tuned-gains needs positive numbers kc and kv (and nothing else), "
                         f"got {args.tuned_gains!r}")
        tuned = {"kc": float(tuned["kc"]), "kv": float(tuned["kv"])}
    return {"seeds": seeds, "variants": variants, "conditions": conditions,
            "env_kwargs": env_kwargs, "total": total, "cost_limit": cost_limit,
            "names": names, "tuned": tuned, "skipped": skipped}


def _stale_trials(out: Path, env_id: str, variants: Sequence[str], seeds: Sequence[int],
                  config: TrialConfig) -> list[Path]:
    """Trial folders that record another trial than the one this study would run there."""
    stale = []
    for v in variants:
        for s in seeds:
            path = out / "trials" / trial_name(v, s) / TRIAL_FILE
            if path.is_file() and json.loads(path.read_text()).get("trial") != trial_spec(
                    env_id, v, s, config):
                stale.append(path.parent)
    return stale


def _tuned(env_id: str, env_kwargs: dict[str, Any], variants: Sequence[str],
           seeds: Sequence[int], out: Path) -> dict[str, Any]:
    """baseline_tuned's gains: the search a trial's train.py ran on the nominal task (its
    ``policy.json``), when that task had these env kwargs; else a fresh search
    (:func:`agents.evaluation.evaluate.tuned_gains`). The search is seeded, so every trial's is the
    same."""
    from agents.evaluation.evaluate import tuned_gains

    meta_path = out / "trials" / trial_name(variants[0], seeds[0]) / "policy.json"
    saved = json.loads(meta_path.read_text()) if meta_path.is_file() else None
    return tuned_gains(env_id, env_kwargs, saved)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser, args = parse_args(argv)
    with pg.unless_quiet(args):
        return _main(parser, args, argv)


def _main(parser: argparse.ArgumentParser, args: argparse.Namespace,
          argv: list[str] | None) -> dict[str, Any]:
    """The study of the module docstring for parsed ``args``; progress on stderr, by phase
    (:mod:`agents.progress`)."""
    checked = _check(parser, args)
    seeds, variants, conditions = checked["seeds"], checked["variants"], checked["conditions"]
    env_kwargs = checked["env_kwargs"]
    out = args.out or Path("runs") / f"study-{args.env.split('/')[-1]}"
    config = TrialConfig(str(out.resolve()), checked["total"], args.episodes, tuple(conditions),
                         env_kwargs, args.n_envs, args.eval_freq, EVAL_SEED,
                         str(args.config.resolve()) if args.config else None,
                         cost_limit=checked["cost_limit"])
    names: AnalyticNames = checked["names"]
    metric = score_metric(args.env)
    tuned = checked["tuned"] or _tuned(args.env, env_kwargs, variants, seeds, out)
    config = dataclasses.replace(config, tuned_gains={k: float(tuned[k]) for k in ("kc", "kv")})
    stale = _stale_trials(out, args.env, variants, seeds, config)
    if stale and not args.force:
        parser.error(f"{', '.join(map(str, stale))} hold trials run with other settings; pass "
                     "another --out, or --force to redo them")
    for folder in stale:
        shutil.rmtree(folder)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print(f"== study on {args.env}: {len(variants)} variants x {len(seeds)} seeds, "
          f"{checked['total']} steps each, {len(conditions)} conditions -> {out}")
    if checked["skipped"]:
        print(f"(conditions {', '.join(checked['skipped'])} skipped: {args.env} refuses them)")
    phases = 4 if args.sweeps else 3
    pg.phase(f"study phase 1/{phases}: the trials ({args.backend} backend)")
    if args.backend == "ray":
        from agents.distributed import tune_backend

        trials = tune_backend.run_trials(
            args.env, variants, seeds, config, args.jobs, args.address,
            args.cpus_per_trial or tune_backend.CPUS_PER_TRIAL)
    else:
        trials = run_trials(args.env, variants, seeds, config, args.jobs or 1)

    # -- the analytic policies, once per preset, on the same episodes
    from agents.evaluation.policies import analytic_policies

    analytic = analytic_policies(make_eval_env(args.env, 1, env_kwargs or None), tuned)
    pg.phase(f"study phase 2/{phases}: the analytic policies ({', '.join(analytic)}), once "
             "per preset")
    _, runs = compare_conditions(args.env, analytic, conditions, args.episodes, EVAL_SEED,
                                 env_kwargs or None)
    scores: dict[str, dict[str, NDArray]] = {
        v: {c: np.array([trials[v, s]["conditions"][c][metric] for s in seeds])
            for c in conditions} for v in variants}
    for name in analytic:
        scores[name] = {c: runs[c][name].metrics[metric][None, :] for c in conditions}
    pg.phase(f"study: aggregating (rliable, {args.reps} bootstrap resamples)")
    stats = aggregate(scores, names.tuned, args.reps, analytic=tuple(analytic))
    costed = config.cost_limit is not None
    if costed:  # the episode cost and the collision rate beside the score, same bootstrap
        costs: dict[str, dict[str, NDArray]] = {
            v: {c: np.array([trials[v, s]["conditions"][c][COST] for s in seeds])
                for c in conditions} for v in variants}
        for name in analytic:
            costs[name] = {c: runs[c][name].metrics[COST][None, :] for c in conditions}
        for name, by in aggregate_cost(costs, args.reps).items():
            for c, figures in by.items():
                stats["variants"][name]["conditions"][c].update(figures)
    for v in variants:
        entry = stats["variants"][v]
        entry["kind"] = "learned"
        entry["trials"] = [trials[v, s]["folder"] for s in seeds]
        entry["time_to_beat_paper"] = summarize_times(
            [{"seed": s, **trials[v, s]["time_to_beat_paper"]} for s in seeds])
        for c in conditions:
            entry["conditions"][c]["success"] = float(np.mean(
                [trials[v, s]["conditions"][c]["success"] for s in seeds]))
    for name in analytic:
        entry = stats["variants"][name]
        entry["kind"], entry["seed_independent"] = "analytic", True
        for c in conditions:
            entry["conditions"][c]["success"] = float(runs[c][name].metrics["success"].mean())
    robustness_files = None
    if args.sweeps:  # each variant's seeds pooled: the mean over seeds x episodes
        from agents.evaluation import robustness
        from agents.evaluation.policies import PPOPolicy

        pg.phase(f"study phase 3/{phases}: the robustness sweeps over every trial's model")
        groups: dict[str, Any] = {
            v: [PPOPolicy.load(out / trials[v, s]["folder"], args.env, device="cpu",
                               env_kwargs=env_kwargs or None) for s in seeds] for v in variants}
        curves = robustness.sweep(args.env, {**groups, **analytic}, args.episodes, EVAL_SEED,
                                  env_kwargs or None)
        (out / "robustness.json").write_text(json.dumps(curves, indent=2, default=list))
        if not args.no_plots:
            robustness.plot(curves, out / "robustness.png")
        robustness_files = {"data": "robustness.json",
                            "figure": None if args.no_plots else "robustness.png",
                            "pooled": "each learned variant's seeds x episodes"}
    study = {"env_id": args.env, "seeds": seeds, "variants": stats["variants"],
             "profiles": stats["profiles"], "robustness": robustness_files,
             "score": {"metric": metric, "unit": "m", "lower_is_better": True,
                       "reference": names.tuned, "confidence": stats["confidence"],
                       "bootstrap": "stratified over seeds within episodes and over episodes "
                                    f"(rliable), {args.reps} resamples, percentile"},
             "meta": _meta(sys.argv[1:] if argv is None else list(argv), args, out, config,
                           conditions, tuned, time.perf_counter() - t0)}
    if checked["skipped"]:  # 'all' on joint torques: the presets the env refuses, and why
        study["meta"]["conditions_skipped"] = checked["skipped"]
    if costed:
        study["cost"] = {"metric": COST, "unit": "control periods in contact per episode",
                         "lower_is_better": True, "cost_limit": config.cost_limit,
                         "definition": "episode cost: the sum over an episode's steps of "
                                       "info['cost'] (1 for a period with any negative "
                                       "clearance at an RK4 substep); collision_rate: the "
                                       "fraction of seeds x episodes with an episode cost > 0"}
    pg.phase(f"study phase {phases}/{phases}: the report (study.json, study.md"
             + ("" if args.no_plots else ", figures") + f") -> {out}")
    write(out, study, plots=not args.no_plots)
    print((out / "study.md").read_text())
    return study


def _meta(argv: list[str], args: argparse.Namespace, out: Path, config: TrialConfig,
          conditions: Mapping[str, Any], tuned: dict[str, Any], seconds: float) -> dict[str, Any]:
    """The study's record: its command (paths made portable), budgets, conditions, machine."""

    words = [portable_path(a, out) if os.path.isabs(a) else a for a in argv]
    return {"command": " ".join(["python -m agents.study", *words]),
            "wall_time_s": round(seconds, 1),
            "budgets": {"total_timesteps": config.total_timesteps, "episodes": config.episodes,
                        "n_envs": config.n_envs, "eval_freq": config.eval_freq,
                        "jobs": args.jobs, "reps": args.reps},
            "backend": args.backend, "cluster": args.address is not None,
            "conditions": {k: dict(v) for k, v in conditions.items()},
            "env_kwargs": config.env_kwargs, "eval_seed": config.eval_seed,
            "success_fraction": SUCCESS_FRACTION,
            "tuned_gains": {k: tuned[k] for k in ("kc", "kv") if k in tuned},
            **({} if config.cost_limit is None else {"cost_limit": config.cost_limit}),
            "machine": machine()}



if __name__ == "__main__":
    main()
