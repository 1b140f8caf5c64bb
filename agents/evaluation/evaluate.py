"""``python -m agents.evaluate``: a saved PPO model against the paper's controller.

``python -m agents.evaluate --env sar_gym/TwoLink-v0 --model runs/twolink`` (the folder,
``runs/twolink/model.zip`` or ``runs/twolink/model``; or an ``agents.rllib`` run folder, whose
``rllib.json`` and RLlib checkpoint give the policy) compares the saved PPO model with the
paper's controller (``baseline``, the paper's gains) and with the controller tuned for the env's
reward (``baseline_tuned``, :mod:`agents.evaluation.tuning`), on the same held-out episodes
(:mod:`agents.evaluation.comparison`); ``--policy baseline`` evaluates the analytic controller
alone. On joint torques (``action_mode="joint_torque"``, the torque ids' default; issue 22) the
analytic policies are ``torque_mapped``, ``torque_mapped_tuned`` and, at a pinned or railed
root, ``computed_torque`` (:func:`agents.evaluation.policies.analytic_names`), and ``--policy``
takes those names there; ``--conditions all`` runs the presets the env takes (no leader thrust
feed-forward on joint torques), naming the others in the report's ``meta.conditions_skipped``.

``--conditions all`` (or a comma list of :data:`sar_gym.conditions.CONDITIONS`' presets, e.g.
``nominal,noise,delay``) evaluates every policy under every preset on the same episodes, one
table per preset, and (unless ``--no-sweeps``) the robustness figure of
:mod:`agents.evaluation.robustness`. ``--env-kwargs '{"n_links": 20}'`` passes env kwargs (JSON) to
every env, under every preset.
Metrics (:mod:`agents.evaluation.episodes`): ``effort`` is the mean ‖u_j‖ the policy chose (m/s²);
``success`` is every rod's RMS edge error over the last second below 5% of its length.

On an env that checks collisions (``collisions`` not ``"off"``: the Safe ids, or
``--env-kwargs '{"collisions": "cost"}'``; issue 20) every table also reports the episode cost
(the sum of ``info["cost"]`` over an episode), the collision rate (the fraction of episodes with
an episode cost > 0) and the episode's smallest clearance, beside return and RMS edge error, and
the analytic policies include ``safety_filter`` (the CBF-QP filter around the paper's law;
``--policy safety_filter`` asks for it on any env).

Everything is checked before anything runs: the model exists, was trained on ``--env`` (its
``policy.json``'s ``env_id``, and its spaces), the conditions and env kwargs parse, and the
report would not replace train.py's; a bad input or file (an unknown ``--env``, a negative
``--seed``, a file that is not a model, a malformed ``policy.json``, a run without the
``vecnormalize.pkl`` its model needs) is a one-line usage error naming it (:mod:`agents.cli`).
Without ``--out`` the report goes to
``DIR/evaluate-<env>-<seed>/`` beside the model (``...-conditions/`` with ``--conditions``), or
to ``out/...`` without one. ``baseline_tuned`` reuses the tuned gains of the model's run only
when that run had the same env and env kwargs; otherwise it searches afresh.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from agents import progress as pg
from agents.cli import ENV_ERRORS, user_errors
from agents.evaluation.comparison import (
    applicable_conditions,
    parse_conditions,
    parse_env_kwargs,
    refused_text,
    run_comparison,
    run_conditions_report,
)
from agents.evaluation.episodes import make_eval_env
from agents.evaluation.policies import (
    POLICY_NAMES,
    PPOPolicy,
    analytic_names,
    analytic_policies,
)
from agents.evaluation.tuning import tune_gains, tuned_gains_for
from agents.seeds import EVAL_SEED
from agents.training.artifacts import (
    RLLIB_CHECKPOINT,
    RLLIB_META_FILE,
    SavedRun,
    find_run,
    is_rllib_run,
    portable_path,
    read_json,
)


def parse_args(argv: list[str] | None = None) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    p = argparse.ArgumentParser(prog="python -m agents.evaluate",
                                description="Compare PPO with the paper's controller.")
    p.add_argument("--env", default="sar_gym/TwoLink-v0", help="registered sar_gym id")
    p.add_argument("--model", type=Path, default=None,
                   help="a train.py output folder DIR, DIR/model.zip or DIR/model, or an "
                        "agents.rllib output folder")
    p.add_argument("--policy", choices=["all", *POLICY_NAMES], default="all",
                   help="which policies to evaluate")
    p.add_argument("--episodes", type=int, default=50, help="held-out episodes per policy")
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="first evaluation seed (>= 0)")
    p.add_argument("--conditions", default=None,
                   help="'all' or a comma list of sar_gym.conditions presets (default: the plain "
                        "comparison on the env as given)")
    p.add_argument("--env-kwargs", default=None,
                   help='env kwargs as a JSON object, e.g. \'{"n_links": 20}\'')
    p.add_argument("--sweeps", action=argparse.BooleanOptionalAction, default=True,
                   help="with --conditions: the robustness sweeps and their figure (costs time)")
    p.add_argument("--out", type=Path, default=None,
                   help="report folder (default: DIR/evaluate-<env>-<seed>/)")
    p.add_argument("--force", action="store_true", help="overwrite a training run's report")
    p.add_argument("--no-plots", action="store_true", help="skip the figures and GIFs")
    p.add_argument("--device", default="auto", help="torch device for the model")
    pg.add_quiet_flag(p)
    return p, p.parse_args(argv)


def default_out(env_id: str, seed: int, run: SavedRun | Path | None,
                conditions: bool = False) -> Path:
    """``DIR/evaluate-<env>-<seed>`` beside the model (``run``: its run, or an RLlib run's
    folder), ``out/evaluate-<env>-<seed>`` without (``-conditions`` appended for an evaluation
    under conditions)."""
    name = f"evaluate-{env_id.split('/')[-1]}-{seed}" + ("-conditions" if conditions else "")
    folder = run.folder if isinstance(run, SavedRun) else run
    return (folder if folder is not None else Path("out")) / name


def holds_training_report(out: Path) -> bool:
    """Whether ``out/report.json`` is a train.py report (its meta has ``training``)."""
    path = out / "report.json"
    if not path.is_file():
        return False
    try:
        return "training" in json.loads(path.read_text()).get("meta", {})
    except (json.JSONDecodeError, AttributeError):
        return True  # not ours to replace either


def tuned_gains(env_id: str, env_kwargs: dict[str, Any] | None,
                saved: dict[str, Any] | None) -> dict[str, Any]:
    """The tuned gains for ``env_id`` with ``env_kwargs``: a run's saved ones (``policy.json``)
    when that run had the same env and env kwargs, else a fresh search on that env."""
    saved = saved or {}
    if (saved.get("env_kwargs") or {}) != (env_kwargs or {}):
        return tune_gains(env_id, env_kwargs or None)
    return tuned_gains_for(env_id, saved)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser, args = parse_args(argv)
    with pg.unless_quiet(args):
        return _main(parser, args)


def _main(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)  # small networks: threads cost more than they give on few cores
    if args.episodes < 1:
        parser.error(f"--episodes must be a positive integer, got {args.episodes}")
    if args.seed < 0:
        parser.error(f"--seed must be a non-negative integer, got {args.seed}")
    with user_errors(parser):
        env_kwargs = parse_env_kwargs(args.env_kwargs)
        conditions = parse_conditions(args.conditions) if args.conditions is not None else None
    want = POLICY_NAMES if args.policy == "all" else (args.policy,)
    if "ppo" in want and args.model is None:
        parser.error("--model is needed to evaluate PPO (or use --policy baseline)")
    # -- every check first: the model's files, its env, the env kwargs, the output folder
    policies: dict[str, Any] = {}
    run = None
    rllib = args.model is not None and is_rllib_run(args.model)  # agents.rllib's folder
    rllib_meta: dict[str, Any] = {}
    with user_errors(parser):  # a missing or malformed file, a model of another env
        if rllib:
            rllib_meta = read_json(args.model / RLLIB_META_FILE)
        elif args.model is not None:
            run = find_run(args.model)
            run.check_env(args.env)  # a per-rod model fits every env
            env_kwargs = run.env_kwargs(env_kwargs)  # the tree in the observation, for one
    # an unknown id (gymnasium's NameNotFound), a bad kwarg (ValueError, TypeError)
    with user_errors(parser, f"--env {args.env} with --env-kwargs {json.dumps(env_kwargs)}: ",
                     ENV_ERRORS):
        probe = make_eval_env(args.env, 1, env_kwargs)
    names = analytic_names(probe)  # on joint torques: torque_mapped, ... (not baseline)
    skipped: dict[str, str] = {}
    if conditions is not None:  # 'all' on joint torques: the presets the env takes
        conditions, skipped = applicable_conditions(args.env, conditions, env_kwargs)
        if skipped and (args.conditions.strip() != "all" or not conditions):
            parser.error(f"--conditions: {args.env} refuses {refused_text(skipped)}")
    if args.policy in POLICY_NAMES and args.policy not in ("ppo", "safety_filter", *names.names):
        parser.error(f"--policy {args.policy} does not apply to --env {args.env} ("
                     + ("joint torques" if names.joint_torque else "thrust on the rods")
                     + f"): its analytic policies are {', '.join(names.names)}")
    with user_errors(parser):  # ModelEnvMismatch, a missing file, a file that is no model
        if "ppo" in want and rllib:
            from agents.distributed.rllib import RLlibPolicy

            policies["ppo"] = RLlibPolicy.load(args.model, args.env, env_kwargs)
        elif "ppo" in want:
            policies["ppo"] = PPOPolicy.load(run, args.env, device=args.device,
                                             env_kwargs=env_kwargs or None)
    out = args.out or default_out(args.env, args.seed, args.model if rllib else run,
                                  conditions is not None)
    if holds_training_report(out) and not args.force:
        parser.error(f"{out} holds a training run's report.json; pass another --out, or --force "
                     "to replace it")
    # -- the analytic controllers, tuned gains looked up for this env only
    tuned = None
    if any(n in want for n in names.needs_tuning):
        saved = rllib_meta if rllib else run.meta if run is not None else None
        tuned = tuned_gains(args.env, env_kwargs, saved)
    analytic = analytic_policies(probe, tuned,
                                 safety=True if args.policy == "safety_filter" else None)
    policies.update({k: v for k, v in analytic.items() if k in want})
    model = args.model / RLLIB_CHECKPOINT if rllib else run.model if run is not None else None
    meta = {"tuned_gains": tuned,
            "model": portable_path(model, out) if model is not None else None}
    if rllib:
        meta["library"] = "rllib"
    if skipped:
        meta["conditions_skipped"] = skipped
    if conditions is None:
        return run_comparison(args.env, policies, out, episodes=args.episodes, seed=args.seed,
                              meta=meta, plots=not args.no_plots, gifs=not args.no_plots,
                              env_kwargs=env_kwargs or None)
    if args.sweeps:
        from agents.evaluation import robustness

        curves = robustness.sweep(args.env, policies, episodes=args.episodes, seed=args.seed,
                                  env_kwargs=env_kwargs or None)
        out.mkdir(parents=True, exist_ok=True)
        (out / "robustness.json").write_text(json.dumps(curves, indent=2, default=list))
        if not args.no_plots:
            robustness.plot(curves, out / "robustness.png")
        meta["robustness"] = {"figure": None if args.no_plots else "robustness.png",
                              "data": "robustness.json"}
    return run_conditions_report(args.env, policies, conditions, out, episodes=args.episodes,
                                 seed=args.seed, env_kwargs=env_kwargs, meta=meta)


if __name__ == "__main__":
    main()
