"""Train PPO on a sar_gym env and compare it, fairly, with the paper's analytic controller.

    python train.py                                   # a short, useful run on TwoLink-v0
    python train.py --env sar_gym/FiveLink-v0 --total-timesteps 1000000 --n-envs 16 --seed 0 \
        --out runs/fivelink
    python train.py --env sar_gym/RandomTree-v0 --env-kwargs '{"tree_seed": null}' --policy rod
        # one shared network per rod, on a new random tree every episode: it acts on any tree
    python train.py --env sar_gym/SafeFold-v0 --variant ppo_lagrangian --cost-limit 5
        # safe RL (issue 20): PPO-Lagrangian under episode cost <= 5 (agents/training/lagrangian.py)

What happens, in order:
1. read the env's entry of hyperparams/ppo.yml (rl-zoo3 format);
2. tune the analytic controller's gains for the env's reward (``baseline_tuned``,
   agents/evaluation/tuning.py);
3. train SB3 PPO on the native batched env (VecNormalize, TensorBoard, and a periodic evaluation
   that logs PPO beside both analytic controllers on the same episodes), writing a checkpoint of
   the whole training state to DIR/checkpoints/step-<N>/ every ``--checkpoint-freq`` steps;
   ``--resume`` goes on from the newest one bit for bit (agents/training/resume.py), and refuses an
   incomplete or damaged one unless ``--resume-fallback`` lets it go on from an older one;
4. save DIR/model.zip, DIR/vecnormalize.pkl and DIR/policy.json;
5. compare PPO, ``baseline`` (paper gains) and ``baseline_tuned`` on 50 held-out episodes of the
   raw env (agents/evaluation/comparison.py, the pipeline ``python -m agents.evaluate`` runs too),
   and write DIR/report.json, DIR/report.md, the learning curve, the tracking plot and a GIF per
   policy.

On joint torques (``action_mode="joint_torque"``, the default of ``sar_gym/SwingUp-v0`` and
``sar_gym/Reorient-v0``; issue 22) the analytic policies are ``torque_mapped`` (the paper's law
mapped onto the motors, paper gains), ``torque_mapped_tuned`` (its gains searched) and, at a pinned
or railed root, ``computed_torque`` (agents.evaluation.policies.analytic_names); the residual
option corrects the mapped law, and on the torque ids the closing comparison is by the final edge
error (agents.studies.aggregate.score_metric).

While it runs, stdout gets the results (the gains, the evaluations during training, the table)
and stderr what it is doing and how far along (agents/progress.py): a line as each stage starts,
then a bar (redrawn on a terminal; a line at most every 10 s in a log). ``--quiet`` drops
those; ``--progress-bar`` is SB3's own bar over training (default on a terminal).

Seeds: training uses ``--seed`` + i for its i-th env; tuning, validation and the final
comparison use their own disjoint ranges (agents/seeds.py).

On an env that checks collisions (a ``sar_gym/Safe*`` id, or ``--env-kwargs
'{"collisions": "cost"}'``; issue 20) PPO trains on r − w c (``--cost-penalty`` w, default
``agents.training.ppo.DEFAULT_COST_PENALTY``; 0: the task's reward alone), except ``--variant
ppo_lagrangian``, which trains against ``--cost-limit`` (default: 25 per 1000 steps of episode,
as agents.study), and ``--variant ppo_shielded`` acts through the CBF-QP filter in training and
in the comparison. report.json's ``meta.training`` records the cost limit, the penalty, the
final multiplier and the training episodes' mean cost. On SwingUp-v0 ``--variant ppo_balanced``
acts through an LQR that takes over near the upright (:mod:`agents.training.balance`), in the
training-time evaluations and the comparison; PPO itself trains as plain PPO unless the
settings say ``train``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import configure_logger, set_random_seed
from stable_baselines3.common.vec_env import VecNormalize

from agents import progress as pg
from agents.cli import ENV_ERRORS, fail, user_errors
from agents.evaluation import report
from agents.evaluation.comparison import parse_json_object, run_comparison
from agents.evaluation.episodes import make_eval_env, score_metric
from agents.evaluation.policies import (
    AnalyticNames,
    PPOPolicy,
    analytic_names,
    analytic_policies,
    checks_collisions,
)
from agents.evaluation.tuning import tune_gains
from agents.seeds import EVAL_SEED, TRAINING_SEED, check_training_seed
from agents.training.artifacts import MODEL_FILE, VECNORMALIZE_FILE, portable_path, write_meta
from agents.training.balance import trains_through
from agents.training.callbacks import CompareCallback
from agents.training.lagrangian import PPOLagrangian, as_lagrangian, default_cost_limit
from agents.training.ppo import (
    DEFAULT_CONFIG,
    POLICIES,
    load_config,
    make_model,
    make_vec_env,
    with_policy,
)
from agents.training.resume import ResumableCheckpoint, resume
from agents.training.variants import LEARNED, variant_name, variant_setup


@dataclass
class Args:
    env: str = "sar_gym/TwoLink-v0"
    total_timesteps: int | None = None  # default: the config's n_timesteps
    n_envs: int | None = None  # default: the config's n_envs
    seed: int = TRAINING_SEED
    out: Path | None = None  # default: runs/<env>-s<seed>
    config: Path = DEFAULT_CONFIG
    device: str = "cpu"
    eval_episodes: int = 50
    eval_freq: int | None = None  # default: 10 evaluations per run
    progress_bar: bool = sys.stderr.isatty()
    gifs: bool = True
    variant: str | None = None  # default: the config as it is (plain PPO, or its env_wrapper)
    env_kwargs: dict | None = None  # task kwargs for training and the comparison
    tuned_gains: dict | None = None  # default: searched afresh (agents/evaluation/tuning.py)
    policy: str = "mlp"  # the network: the config's MLP, or "rod" (agents/training/rod_policy.py)
    resume: bool = False  # go on from DIR/checkpoints' newest checkpoint, if there is one
    checkpoint_freq: int | None = None  # default: eval_freq
    resume_fallback: bool = False  # --resume past incomplete or damaged checkpoints
    quiet: bool = False  # no progress on stderr (agents/progress.py); stdout is the same
    cost_limit: float | None = None  # ppo_lagrangian's; default: 25 per 1000 episode steps
    cost_penalty: float | None = None  # w of r - w c where the env has costs; default: config's


PROG = "train.py"


def parse_args(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("--env", default=Args.env, help="registered sar_gym id")
    p.add_argument("--total-timesteps", type=int, default=None, help="training steps")
    p.add_argument("--n-envs", type=int, default=None, help="parallel training envs")
    p.add_argument("--seed", type=int, default=Args.seed, help="training seed")
    p.add_argument("--out", type=Path, default=None, help="output folder")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="rl-zoo3 hyperparameters")
    p.add_argument("--device", default=Args.device, help="torch device (cpu, cuda, auto)")
    p.add_argument("--eval-episodes", type=int, default=Args.eval_episodes,
                   help="held-out episodes per policy in the final comparison")
    p.add_argument("--eval-freq", type=int, default=None, help="steps between evaluations")
    p.add_argument("--progress-bar", action=argparse.BooleanOptionalAction, default=None,
                   help="show SB3's progress bar (default: when stderr is a terminal, unless "
                        "--quiet)")
    p.add_argument("--gifs", action=argparse.BooleanOptionalAction, default=True,
                   help="render a GIF of each policy")
    p.add_argument("--variant", choices=LEARNED, default=None,
                   help="ppo: plain PPO; ppo_residual: the residual option; ppo_robust: plain PPO "
                        "trained under the 'all' conditions; ppo_lagrangian: PPO-Lagrangian "
                        "against --cost-limit; ppo_shielded: PPO through the CBF-QP filter; "
                        "ppo_balanced: PPO through an LQR catch near a held upright "
                        "(SwingUp-v0) (default: the config as it is)")
    p.add_argument("--cost-limit", type=float, default=None,
                   help="ppo_lagrangian: the allowed mean episode cost (default: 25 per 1000 "
                        "steps of episode, Safety-Gymnasium's)")
    p.add_argument("--cost-penalty", type=float, default=None,
                   help="where the env checks collisions: PPO's reward is r - w c for this w "
                        "(every variant but ppo_lagrangian; 0: off; default: "
                        "agents.training.ppo.DEFAULT_COST_PENALTY)")
    p.add_argument("--policy", choices=POLICIES, default=Args.policy,
                   help="mlp: the config's network; rod: one network shared by every rod "
                        "(agents/training/rod_policy.py), which acts on trees of any size")
    p.add_argument("--env-kwargs", default=None,
                   help='env kwargs as JSON, e.g. \'{"n_links": 20}\' (training and comparison)')
    p.add_argument("--tuned-gains", default=None,
                   help="baseline_tuned's gains as JSON, e.g. '{\"kc\": 160, \"kv\": 40}' (a "
                        "study tunes once for all its trials); default: searched afresh")
    p.add_argument("--resume", action="store_true",
                   help="go on from the newest checkpoint in DIR/checkpoints (bit for bit; a "
                        "checkpoint of other settings, or an incomplete or damaged newest one, "
                        "is refused); none there: start afresh")
    p.add_argument("--resume-fallback", action="store_true",
                   help="with --resume: go on from the newest complete, valid checkpoint, "
                        "skipping (and naming) newer incomplete or damaged ones, which are kept")
    p.add_argument("--checkpoint-freq", type=int, default=None,
                   help="steps between checkpoints (default: --eval-freq's)")
    pg.add_quiet_flag(p)
    a = p.parse_args(argv)
    if a.progress_bar is None:
        a.progress_bar = Args.progress_bar and not a.quiet
    if a.resume_fallback and not a.resume:
        p.error("--resume-fallback needs --resume")
    if a.checkpoint_freq is not None and a.checkpoint_freq < 1:
        p.error(f"--checkpoint-freq must be a positive integer, got {a.checkpoint_freq}")
    for flag, value in (("--cost-limit", a.cost_limit), ("--cost-penalty", a.cost_penalty)):
        if value is not None and not (np.isfinite(value) and value >= 0):
            p.error(f"{flag} must be a finite number >= 0, got {value}")
    if a.cost_limit is not None and a.variant != "ppo_lagrangian":
        p.error("--cost-limit is ppo_lagrangian's constraint: pass --variant ppo_lagrangian "
                "(the other variants put the cost in the reward: --cost-penalty)")
    env_kwargs, tuned = (_json_object(p, flag, text) for flag, text in
                         (("--env-kwargs", a.env_kwargs), ("--tuned-gains", a.tuned_gains)))
    if tuned is not None:
        for key in ("kc", "kv"):
            value = tuned.get(key)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                p.error(f"--tuned-gains needs positive numbers kc and kv, got {a.tuned_gains!r}")
    return Args(a.env, a.total_timesteps, a.n_envs, a.seed, a.out, a.config, a.device,
                a.eval_episodes, a.eval_freq, a.progress_bar, a.gifs, a.variant, env_kwargs,
                tuned, a.policy, a.resume, a.checkpoint_freq, a.resume_fallback, a.quiet,
                a.cost_limit, a.cost_penalty)


def _json_object(parser: argparse.ArgumentParser, flag: str, text: str | None) -> dict | None:
    """``text`` as a JSON object (None for None), or a parser error naming ``flag``."""
    if text is None:
        return None
    with user_errors(parser):
        return parse_json_object(text, flag)


def comparison_line(summary: dict, names: AnalyticNames, metric: str, seconds: float,
                    episodes: int) -> str:
    """The run's closing line: PPO's mean ``metric`` against each analytic policy's in
    ``summary`` (the paper's and the tuned gains; on joint torques also computed torque)."""
    ppo = summary["ppo"][metric]["mean"]
    head = f"\ntrained in {seconds:.0f} s on {episodes} held-out episodes per policy: "
    if not names.joint_torque:  # the paper's law: the line as it always was
        base, tuned = (summary[k][metric]["mean"] for k in names.names)
        return (head + f"RMS edge error PPO {ppo:.4f} m, paper gains {base:.4f} m, tuned gains "
                f"{tuned:.4f} m -> PPO is {'better' if ppo < base else 'worse'} than the "
                f"paper's gains and {'better' if ppo < tuned else 'worse'} than the tuned gains.")
    others = {k: summary[k][metric]["mean"] for k in names.names if k in summary}
    return (head + f"{metric.replace('_', ' ')} PPO {ppo:.4f} m, "
            + ", ".join(f"{k} {v:.4f} m" for k, v in others.items()) + " -> PPO is "
            + ", ".join(f"{'better' if ppo < v else 'worse'} than {k}"
                        for k, v in others.items()) + ".")


class StepsBar(BaseCallback):
    """Training's progress (agents/progress.py) when SB3's own bar is off: steps done of the
    run's total, a line at most every 10 s in a log."""

    def __init__(self, total: int, start: int) -> None:
        super().__init__()
        self.bar = pg.bar(total, "training", unit="step", initial=start)

    def _on_step(self) -> bool:
        self.bar.update(self.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    with pg.unless_quiet(args):
        return _main(args)


def _main(args: Args) -> dict:
    """The run of the module docstring, for parsed ``args``; returns the comparison's summary."""
    env_kwargs = dict(args.env_kwargs or {})
    if args.policy == "rod":  # the per-rod network reads the tree from the observation
        env_kwargs = {"observe_tree": True, **env_kwargs}
    with user_errors(PROG, f"--env {args.env}: ", ENV_ERRORS):
        probe = make_eval_env(args.env, 1, env_kwargs)
        costed = checks_collisions(probe)
        names = analytic_names(probe)  # on joint torques: torque_mapped, torque_mapped_tuned
        cost_limit = args.cost_limit
        if args.variant == "ppo_lagrangian" and cost_limit is None:
            cost_limit = default_cost_limit(probe.sar_spec.max_episode_steps)
        cfg, train_kwargs = variant_setup(load_config(args.env, args.config), args.variant,
                                          env_kwargs, cost_limit=cost_limit,
                                          cost_penalty=args.cost_penalty)
        cfg = with_policy(cfg, args.policy, probe.sar_spec.dim)
    if cfg.lagrangian is not None and not costed:
        fail(PROG, f"--variant ppo_lagrangian needs an env with a cost: {args.env} has "
                   "collisions off (use a sar_gym/Safe* id, or pass --env-kwargs "
                   '\'{"collisions": "cost"}\')')
    variant = args.variant or variant_name(cfg)
    eval_kwargs = env_kwargs  # every variant is compared on the nominal task
    total = cfg.n_timesteps if args.total_timesteps is None else args.total_timesteps
    n_envs = cfg.n_envs if args.n_envs is None else args.n_envs
    for name, value in (("--total-timesteps", total), ("--n-envs", n_envs)):
        if value < 1:
            fail(PROG, f"{name} must be a positive integer, got {value}")
    with user_errors(PROG, "--seed: "):
        check_training_seed(args.seed, n_envs)
    out = args.out or Path("runs") / f"{args.env.split('/')[-1]}-s{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # small MLPs: threads cost more than they give on 2 cores
    print(f"== {args.env}: {variant} ({args.policy} policy) for {total} steps on {n_envs} envs, "
          f"seed {args.seed} -> {out}")

    # -- 1. the analytic controllers: the paper's gains, and gains tuned for this reward
    t0 = time.perf_counter()
    if args.tuned_gains is not None:
        tuned = {"env_id": args.env, **args.tuned_gains}
        print(f"tuned gains given: k_c = {tuned['kc']:g}, k_v = {tuned['kv']:g}")
    else:
        tuned = tune_gains(args.env, eval_kwargs)
        print(f"tuned gains: k_c = {tuned['kc']:g}, k_v = {tuned['kv']:g} "
              f"(mean return {tuned['mean_return']:.2f}; {time.perf_counter() - t0:.1f} s)")

    # -- 2. PPO on the native batched env
    set_random_seed(args.seed)
    with user_errors(PROG, f"--variant {variant}: ", (ImportError,)):
        venv = make_vec_env(cfg, n_envs, args.seed, train_kwargs)
    eval_freq = args.eval_freq or max(total // 10, n_envs)
    penalty = cfg.penalty(venv)
    # the safe-RL settings and ppo_balanced's catch, where they apply (a run without them keeps
    # its identity as before)
    safety = {k: v for k, v in (
        ("cost_limit", cfg.lagrangian.cost_limit if cfg.lagrangian else None),
        ("lagrangian", cfg.lagrangian.kwargs() if cfg.lagrangian else None),
        ("cost_penalty", penalty), ("shield", cfg.shield), ("balance", cfg.balance))
        if v is not None}
    shown = {k: v for k, v in safety.items() if k not in ("lagrangian", "balance")}
    if shown:
        print("safe RL: " + ", ".join(f"{k} {v}" for k, v in shown.items()))
    if cfg.balance is not None:
        print(f"balance: the LQR catch {cfg.balance} (sar_gym.balance), in evaluation"
              + (" and training" if trains_through(cfg.balance) else ""))

    def compare() -> CompareCallback:
        return CompareCallback(args.env, {names.paper: {}, names.tuned: tuned},
                               eval_freq=eval_freq, residual=cfg.residual, verbose=1,
                               env_kwargs=eval_kwargs, shield=cfg.shield,
                               balance=cfg.balance)

    run = json.loads(json.dumps(
        {"env_id": args.env, "variant": variant, "policy": args.policy, "seed": args.seed,
         "total_timesteps": total, "n_envs": n_envs, "eval_freq": eval_freq,
         "env_kwargs": train_kwargs, "hyperparams": cfg.raw, **safety}, default=str))

    def warn(message: str) -> None:
        print(f"{PROG}: warning: {message}", file=sys.stderr)

    compare_cb = compare()  # draws from no global generator, so before the model either way
    resumed = None
    if args.resume:  # the generators are restored last, after everything built afresh
        with user_errors(PROG, "--resume: "):
            resumed = resume(out, venv, run, {"compare": compare_cb}, args.device,
                             args.resume_fallback, warn)
    if resumed is None:
        model = make_model(cfg, venv, args.seed, args.device)
    else:
        model, start = resumed
        if cfg.lagrangian is not None:  # agents.training.resume loads with PPO.load
            model = as_lagrangian(model)
        print(f"resumed from {start.name} ({model.num_timesteps} of {total} steps)")
    # TensorBoard logs go to out/tb/ppo_<i> (SB3's layout, continued on resume) through a logger
    # set here, not SB3's tensorboard_log, which model.zip would keep as given: a machine's path.
    model.tensorboard_log = None
    model.set_logger(configure_logger(model.verbose, str(out / "tb"), "ppo", resumed is None))
    checkpoints = ResumableCheckpoint(out, args.checkpoint_freq or eval_freq, run,
                                      {"compare": compare_cb}, warn)
    callbacks = [compare_cb, checkpoints]
    pg.phase(f"training: {total - model.num_timesteps} steps on {n_envs} envs, an evaluation "
             f"every {eval_freq} steps, checkpoints in {out / 'checkpoints'}")
    if not args.progress_bar and pg.enabled():  # SB3's bar shows the same on a terminal
        callbacks.append(StepsBar(total, model.num_timesteps))
    t0 = time.perf_counter()
    model.learn(total - model.num_timesteps, callback=callbacks,
                progress_bar=args.progress_bar, tb_log_name="ppo",
                reset_num_timesteps=resumed is None)
    train_seconds = time.perf_counter() - t0

    # -- 3. save what evaluation needs: model.zip, vecnormalize.pkl, policy.json
    model.save(out / MODEL_FILE)
    if isinstance(venv, VecNormalize):
        venv.save(str(out / VECNORMALIZE_FILE))
    write_meta(out, args.env, cfg.residual, tuned, cfg.raw, args.seed, variant=variant,
               env_kwargs=eval_kwargs, train_env_kwargs=train_kwargs, policy=args.policy,
               balance=cfg.balance)

    # -- 4. the fair comparison on held-out episodes of the raw env
    # (agents/evaluation/comparison.py)
    # (a ppo_shielded run, its policy.json says so, acts through the filter it trained behind)
    policies = {"ppo": PPOPolicy.load(out, args.env, device=args.device, env_kwargs=eval_kwargs),
                **analytic_policies(make_eval_env(args.env, 1, eval_kwargs), tuned)}
    if isinstance(model, PPOLagrangian):
        safety["lagrangian_multiplier"] = model.lagrangian_multiplier
        safety["train_ep_cost_mean"] = model.ep_cost_mean
    meta = {
        "tuned_gains": tuned,
        "training": {"variant": variant, "policy": args.policy, "env_kwargs": train_kwargs,
                     "total_timesteps": total, "n_envs": n_envs, "seed": args.seed,
                     "wall_time_s": round(train_seconds, 1),
                     "residual_scale": cfg.residual.scale if cfg.residual else None,
                     "config": portable_path(args.config, out), **safety},
        "machine": report.machine(),
        "learning_curve": compare_cb.to_dict(),
    }
    summary = run_comparison(args.env, policies, out, episodes=args.eval_episodes,
                             seed=EVAL_SEED, meta=meta, gifs=args.gifs, env_kwargs=eval_kwargs)
    metric = score_metric(args.env)  # on the torque ids the final edge error
    report.learning_curve(compare_cb.points,
                          {k: v[metric] for k, v in compare_cb.baselines.items()},
                          out / "learning_curve.png", metric=metric)
    print(comparison_line(summary, names, metric, train_seconds, args.eval_episodes))
    print(f"artifacts in {out}/ (report.md, report.json, model.zip, learning_curve.png, ...)")
    return summary


if __name__ == "__main__":
    np.set_printoptions(precision=4, suppress=True)
    main()
