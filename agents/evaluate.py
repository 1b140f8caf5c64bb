"""The fair comparison: every policy on the same held-out episodes of the raw environment.

``python -m agents.evaluate --env sar_gym/TwoLink-v0 --model runs/twolink/model.zip`` compares the
saved PPO model with the paper's controller (``baseline``, the paper's gains) and with the
controller tuned for the env's reward (``baseline_tuned``, see :mod:`agents.tuning`);
``--policy baseline`` evaluates the analytic controller alone.

Episodes are seeded ``seed + i`` for i < episodes (held-out: training uses small seeds, tuning
500 000 onwards, evaluation 1 000 000 onwards) and run in one batched vector env. Per episode:

| metric | definition |
|---|---|
| ``return`` | sum of rewards |
| ``rms_edge_error`` | sqrt(mean over samples, t = 0 .. T, and rods of ‖r_ej − r_ej,d‖²), m |
| ``final_edge_error`` | sqrt(mean over rods of ‖r_ej − r_ej,d‖²) at the last step, m |
| ``effort`` | mean over steps and followers of ‖f_i‖, N (gravity compensation included) |
| ``peak_lambda`` | max over steps and rods of |λ_j|, N/m (the rod forces are λ_j ℓ_j) |
| ``success`` | every rod within SUCCESS_FRACTION · ℓ_j of its target at the last step |

Each is reported as its mean over episodes with a 95% bootstrap CI, plus ``worst_half_rms``: the
mean RMS of the worst half of the episodes (safe-control-gym's CVaR-style figure).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import sar_gym  # noqa: F401  (registers the envs)
from agents import report
from agents.policies import PPOPolicy, baseline_policy
from agents.tuning import tune_gains
from sar_gym.envs import SARVectorEnv

EVAL_SEED = 1_000_000
SUCCESS_FRACTION = 0.05
METRICS = ("return", "rms_edge_error", "final_edge_error", "effort", "peak_lambda", "success")


@dataclass
class Episodes:
    """Per-episode metrics of one policy (arrays of length ``episodes``), and episode 0 traced."""

    metrics: dict[str, NDArray]
    trace: dict[str, NDArray] = field(default_factory=dict)


def make_eval_env(env_id: str, episodes: int, env_kwargs: dict[str, Any] | None = None
                  ) -> SARVectorEnv:
    """The raw (un-normalised, un-wrapped) batch of evaluation episodes."""
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point",
                       **(env_kwargs or {}))
    return env.unwrapped


def run_episodes(env: SARVectorEnv, policy: Any, seed: int = EVAL_SEED) -> Episodes:
    """Run one episode per sub-env of ``env`` (seeded seed + i) under ``policy``."""
    B = env.num_envs
    obs, info = env.reset(seed=seed)
    system = env.config.scenario.system
    ell = system.lengths
    alive = np.ones(B, dtype=bool)
    ret = np.zeros(B)
    sq = info["edge_error"] ** 2
    sq_sum, samples = sq.mean(axis=1), np.ones(B)
    effort, steps = np.zeros(B), np.zeros(B)
    peak = np.zeros(B)
    final = np.sqrt(sq.mean(axis=1))
    success = np.all(info["edge_error"] < SUCCESS_FRACTION * ell, axis=1)
    trace = {"t": [info["t"][0]], "Qe": [_edges(info["node_positions"][0], system)],
             "Qe_desired": [obs[0].reshape(-1, 10)[:, 4:6] * ell[:, None]]}
    for _ in range(env._core.max_episode_steps):
        actions, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(actions)
        live = alive.copy()
        ret[live] += reward[live]
        err = info["edge_error"]
        sq_sum[live] += (err[live] ** 2).mean(axis=1)
        samples[live] += 1
        effort[live] += np.linalg.norm(info["forces"][live, 1:], axis=-1).mean(axis=1)
        steps[live] += 1
        peak[live] = np.maximum(peak[live], np.abs(info["multipliers"][live]).max(axis=1))
        final[live] = np.sqrt((err[live] ** 2).mean(axis=1))
        success[live] = np.all(err[live] < SUCCESS_FRACTION * ell, axis=1)
        if alive[0]:
            trace["t"].append(info["t"][0])
            trace["Qe"].append(_edges(info["node_positions"][0], system))
            trace["Qe_desired"].append(obs[0].reshape(-1, 10)[:, 4:6] * ell[:, None])
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    success &= steps == env._core.max_episode_steps  # a failed episode is no success
    metrics = {"return": ret, "rms_edge_error": np.sqrt(sq_sum / samples),
               "final_edge_error": final, "effort": effort / np.maximum(steps, 1),
               "peak_lambda": peak, "success": success.astype(float)}
    return Episodes(metrics, {k: np.asarray(v) for k, v in trace.items()})


def _edges(Q: NDArray, system) -> NDArray:
    return Q[1:] - Q[system.tree.parents[1:]]


def compare(env_id: str, policies: dict[str, Any], episodes: int = 50, seed: int = EVAL_SEED,
            env_kwargs: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Episodes]]:
    """Evaluate every policy on the same episodes; returns (summary per policy, raw episodes)."""
    env = make_eval_env(env_id, episodes, env_kwargs)
    runs = {name: run_episodes(env, pol, seed) for name, pol in policies.items()}
    env.close()
    return {name: report.summarize(run.metrics) for name, run in runs.items()}, runs


def analytic_policies(env: Any, tuned: dict[str, float] | None) -> dict[str, Any]:
    """``baseline`` (the paper's gains) and ``baseline_tuned`` (the searched gains)."""
    policies = {"baseline": baseline_policy(env)}
    if tuned is not None:
        policies["baseline_tuned"] = baseline_policy(env, tuned["kc"], tuned["kv"])
    return policies


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description="Compare PPO with the paper's controller.")
    parser.add_argument("--env", default="sar_gym/TwoLink-v0", help="registered sar_gym id")
    parser.add_argument("--model", type=Path, default=None, help="a model.zip from train.py")
    parser.add_argument("--policy", choices=["all", "ppo", "baseline", "baseline_tuned"],
                        default="all", help="which policies to evaluate")
    parser.add_argument("--episodes", type=int, default=50, help="held-out episodes per policy")
    parser.add_argument("--seed", type=int, default=EVAL_SEED, help="first evaluation seed")
    parser.add_argument("--out", type=Path, default=None,
                        help="where to write report.json/.md (default: the model's folder)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures and GIFs")
    args = parser.parse_args(argv)

    probe = make_eval_env(args.env, 1)
    meta_path = args.model.parent / "policy.json" if args.model else None
    meta = json.loads(meta_path.read_text()) if meta_path and meta_path.exists() else {}
    want = {"ppo", "baseline", "baseline_tuned"} if args.policy == "all" else {args.policy}
    if "ppo" in want and args.model is None:
        parser.error("--model is needed to evaluate PPO (or use --policy baseline)")
    tuned = meta.get("tuned_gains")
    if "baseline_tuned" in want and tuned is None:
        tuned = tune_gains(args.env)
    policies: dict[str, Any] = {}
    if "ppo" in want:
        policies["ppo"] = PPOPolicy.load(args.model, probe)
    policies.update({k: v for k, v in analytic_policies(probe, tuned).items() if k in want})
    summary, runs = compare(args.env, policies, args.episodes, args.seed)
    out = args.out or (args.model.parent if args.model else Path("out/evaluate"))
    extra = {"env_id": args.env, "episodes": args.episodes, "seed": args.seed,
             "success_fraction": SUCCESS_FRACTION, "tuned_gains": tuned,
             "model": str(args.model) if args.model else None}
    report.write(out, summary, extra)
    if not args.no_plots:
        report.tracking_plot(runs, probe.config.scenario.system.lengths, out / "tracking.png")
        for name, pol in policies.items():
            report.gif(args.env, pol, out / f"{name}.gif", seed=args.seed)
    print(report.markdown_table(summary))
    print(f"\nreport written to {out}/report.json and {out}/report.md")
    return summary


if __name__ == "__main__":
    main()
