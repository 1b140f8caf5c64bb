"""``python -m agents.evaluate``: a saved PPO model against the paper's controller.

``python -m agents.evaluate --env sar_gym/TwoLink-v0 --model runs/twolink`` (the folder,
``runs/twolink/model.zip`` or ``runs/twolink/model``) compares the saved PPO model with the
paper's controller (``baseline``, the paper's gains) and with the controller tuned for the env's
reward (``baseline_tuned``, :mod:`agents.tuning`), on the same held-out episodes
(:mod:`agents.comparison`); ``--policy baseline`` evaluates the analytic controller alone.

Everything is checked before anything runs: the model exists, was trained on ``--env`` (its
``policy.json``'s ``env_id``, and its spaces), and the report would not replace train.py's.
Without ``--out`` the report goes to ``DIR/evaluate-<env>-<seed>/`` beside the model (or to
``out/evaluate-<env>-<seed>/`` without one).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from agents.artifacts import ModelEnvMismatch, SavedRun, find_run, portable_path
from agents.comparison import run_comparison
from agents.episodes import make_eval_env
from agents.policies import POLICY_NAMES, PPOPolicy, analytic_policies
from agents.seeds import EVAL_SEED
from agents.tuning import tuned_gains_for


def parse_args(argv: list[str] | None = None) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    p = argparse.ArgumentParser(description="Compare PPO with the paper's controller.")
    p.add_argument("--env", default="sar_gym/TwoLink-v0", help="registered sar_gym id")
    p.add_argument("--model", type=Path, default=None,
                   help="a train.py output folder DIR, DIR/model.zip or DIR/model")
    p.add_argument("--policy", choices=["all", *POLICY_NAMES], default="all",
                   help="which policies to evaluate")
    p.add_argument("--episodes", type=int, default=50, help="held-out episodes per policy")
    p.add_argument("--seed", type=int, default=EVAL_SEED, help="first evaluation seed")
    p.add_argument("--out", type=Path, default=None,
                   help="report folder (default: DIR/evaluate-<env>-<seed>/)")
    p.add_argument("--force", action="store_true", help="overwrite a training run's report")
    p.add_argument("--no-plots", action="store_true", help="skip the figures and GIFs")
    p.add_argument("--device", default="auto", help="torch device for the model")
    return p, p.parse_args(argv)


def default_out(env_id: str, seed: int, run: SavedRun | None) -> Path:
    """``DIR/evaluate-<env>-<seed>`` beside the model, ``out/evaluate-<env>-<seed>`` without."""
    name = f"evaluate-{env_id.split('/')[-1]}-{seed}"
    return (run.folder if run is not None else Path("out")) / name


def holds_training_report(out: Path) -> bool:
    """Whether ``out/report.json`` is a train.py report (its meta has ``training``)."""
    path = out / "report.json"
    if not path.is_file():
        return False
    try:
        return "training" in json.loads(path.read_text()).get("meta", {})
    except (json.JSONDecodeError, AttributeError):
        return True  # not ours to replace either


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser, args = parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be a positive integer, got {args.episodes}")
    want = POLICY_NAMES if args.policy == "all" else (args.policy,)
    if "ppo" in want and args.model is None:
        parser.error("--model is needed to evaluate PPO (or use --policy baseline)")
    # -- every check first: the model's files, its env, the output folder
    policies: dict[str, Any] = {}
    run = None
    try:
        if args.model is not None:
            run = find_run(args.model)
            run.check_env(args.env)
        if "ppo" in want:
            policies["ppo"] = PPOPolicy.load(run, args.env, device=args.device)
    except (FileNotFoundError, ModelEnvMismatch) as e:
        parser.error(str(e))
    out = args.out or default_out(args.env, args.seed, run)
    if holds_training_report(out) and not args.force:
        parser.error(f"{out} holds a training run's report.json; pass another --out, or --force "
                     "to replace it")
    # -- the analytic controllers, tuned gains looked up for this env only
    tuned = None
    if "baseline_tuned" in want:
        tuned = tuned_gains_for(args.env, run.meta if run is not None else None)
    analytic = analytic_policies(make_eval_env(args.env, 1), tuned)
    policies.update({k: v for k, v in analytic.items() if k in want})
    meta = {"tuned_gains": tuned,
            "model": portable_path(run.model, out) if run is not None else None}
    return run_comparison(args.env, policies, out, episodes=args.episodes, seed=args.seed,
                          meta=meta, plots=not args.no_plots, gifs=not args.no_plots)


if __name__ == "__main__":
    main()
