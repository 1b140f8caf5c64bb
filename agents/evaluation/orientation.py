"""``python -m agents.evaluation.orientation``: Reorient-v0's final orientation error per episode.

    python -m agents.evaluation.orientation --study results/study-Reorient-v0 [--episodes 30]
        [--tolerance-deg 10] [--out FILE.json]

Issue 22's target on the falling cat: PPO ends within 10° of the target orientation in at least
half of the episodes. For every trial of the study's learned variants and for its analytic laws
(at the gains the study ran them at), each of the study's held-out episodes (seeds
``EVAL_SEED`` onwards, the study's) is run to its end, and its final orientation error is
:func:`sar_gym.shape_cycle.orientation_error` of the final nodes against the reference's (the
start shape turned by the target), in degrees. Each episode's *settle time* is also recorded:
the time from which its RMS edge error stays within :data:`SETTLE_TOLERANCE` of its final value.
A continuous, time-invariant feedback cannot make the turned shape asymptotically stable
(Brockett's condition, docs/guides/torques.md), so such a policy comes to rest short of it, and
the settle time says how much of the episode is spent there. The JSON (default
``<study>/orientation.json``) holds each policy's per-episode errors and settle times (per seed
for the learned ones), the fraction within ``--tolerance-deg`` and the medians; stdout gets a
table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.seeds import EVAL_SEED

__all__ = ["SETTLE_TOLERANCE", "EpisodeEnds", "episode_ends", "main", "settle_time"]

SETTLE_TOLERANCE = 1e-3  # m of RMS edge error: a millimetre, 0.2% of a rod


class EpisodeEnds(NamedTuple):
    """Per episode: the final orientation error (degrees) and the settle time (s)."""

    orientation_deg: list[float]
    settle_s: list[float]


def settle_time(t: NDArray, error: NDArray, tolerance: float = SETTLE_TOLERANCE) -> float:
    """The first time t_k from which ``error`` (one per sample of ``t``) stays within
    ``tolerance`` of its last value: t[0] for an episode that never moved, t[-1] for one still
    changing at its end."""
    error = np.asarray(error, dtype=float)
    off = np.abs(error - error[-1]) > tolerance
    return float(t[0] if not off.any() else t[min(np.flatnonzero(off)[-1] + 1, len(t) - 1)])


def episode_ends(env_id: str, policy: Any, episodes: int, seed: int = EVAL_SEED,
                 env_kwargs: dict[str, Any] | None = None,
                 options: dict[str, Any] | None = None) -> EpisodeEnds:
    """Run ``policy`` on episodes seeded ``seed``, ``seed`` + 1, ... (reset with ``options``) to
    termination or truncation in a single env of ``env_id`` (made with ``env_kwargs``), and
    measure each one's end: its final orientation error and its settle time
    (:func:`settle_time` of the RMS edge error over the rods)."""
    from agents.evaluation.episodes import takes_episode_start
    from sar_gym.shape_cycle import orientation_error

    env = gym.make(env_id, **(env_kwargs or {}))
    system = env.unwrapped.system
    layout = env.unwrapped.sar_spec.obs
    angles, settle = [], []
    clocked = takes_episode_start(policy)  # as run_episodes: SB3's episode_start where taken
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e, options=options)
        t, err = [info["t"]], [np.sqrt(np.mean(info["edge_error"] ** 2))]
        done, start = False, True
        while not done:
            flag = {"episode_start": np.array([start])} if clocked else {}
            action = policy.predict(obs, **flag)[0]
            obs, _, terminated, truncated, info = env.step(action)
            t.append(info["t"])
            err.append(np.sqrt(np.mean(info["edge_error"] ** 2)))
            done, start = terminated or truncated, False
        Rd = layout.field(obs[None].astype(float), "desired_direction")[0] * system.lengths[:,
                                                                                      None]
        target = system.tree.nodes_from_edges(Rd)
        angles.append(float(np.degrees(orientation_error(system, info["node_positions"],
                                                         target))))
        settle.append(settle_time(np.array(t), np.array(err)))
    env.close()
    return EpisodeEnds(angles, settle)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m agents.evaluation.orientation",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--study", type=Path, required=True, help="a study folder (study.json)")
    p.add_argument("--episodes", type=int, default=None, help="default: the study's")
    p.add_argument("--tolerance-deg", type=float, default=10.0)
    p.add_argument("--out", type=Path, default=None, help="default: <study>/orientation.json")
    args = p.parse_args(argv)
    from agents.evaluation.policies import PPOPolicy, analytic_policies

    study = json.loads((args.study / "study.json").read_text())
    env_id, meta = study["env_id"], study["meta"]
    episodes = args.episodes or int(meta["budgets"]["episodes"])
    out: dict[str, Any] = {"env_id": env_id, "episodes": episodes, "eval_seed": EVAL_SEED,
                           "tolerance_deg": args.tolerance_deg, "policies": {}}
    # the study's analytic policies, at the gains it ran them at
    laws = analytic_policies(gym.make(env_id), meta.get("tuned_gains") or None)
    rows = []
    for name, entry in study["variants"].items():
        if entry.get("kind") != "learned":
            continue
        ends = [episode_ends(env_id, PPOPolicy.load(args.study / folder, env_id, device="cpu"),
                             episodes) for folder in entry["trials"]]
        out["policies"][name] = {"per_seed": [e.orientation_deg for e in ends],
                                 "settle_s_per_seed": [e.settle_s for e in ends],
                                 **_summary(np.concatenate([e.orientation_deg for e in ends]),
                                            np.concatenate([e.settle_s for e in ends]),
                                            args.tolerance_deg)}
    for name, law in laws.items():
        end = episode_ends(env_id, law, episodes)
        out["policies"][name] = {"episodes": end.orientation_deg, "settle_s": end.settle_s,
                                 **_summary(np.array(end.orientation_deg),
                                            np.array(end.settle_s), args.tolerance_deg)}
    for name, entry in out["policies"].items():
        rows.append(f"| {name} | {100 * entry['within']:.0f}% | {entry['median_deg']:.1f} | "
                    f"{entry['median_settle_s']:.2f} |")
    path = args.out or args.study / "orientation.json"
    path.write_text(json.dumps(out, indent=2))
    print(f"| policy | within {args.tolerance_deg:g}° | median error (°) | "
          f"median settle time (s) |\n|---|---|---|---|")
    print("\n".join(rows))
    return out


def _summary(deg: NDArray, settle: NDArray, tolerance: float) -> dict[str, float]:
    return {"within": float(np.mean(deg <= tolerance)), "median_deg": float(np.median(deg)),
            "median_settle_s": float(np.median(settle)), "max_settle_s": float(np.max(settle))}


if __name__ == "__main__":
    main(sys.argv[1:])
