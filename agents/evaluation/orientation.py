"""``python -m agents.evaluation.orientation``: Reorient-v0's final orientation error per episode.

    python -m agents.evaluation.orientation --study results/study-Reorient-v0 [--episodes 30]
        [--tolerance-deg 10] [--out FILE.json]

Issue 22's target on the falling cat: PPO ends within 10° of the target orientation in at least
half of the episodes. For every trial of the study's learned variants and for its analytic laws
(at the gains the study ran them at), each of the study's held-out episodes (seeds
``EVAL_SEED`` onwards, the study's) is run to its end, and its final orientation error is
:func:`sar_gym.shape_cycle.orientation_error` of the final nodes against the reference's (the
start shape turned by the target), in degrees. The JSON (default ``<study>/orientation.json``)
holds each policy's per-episode errors (per seed for the learned ones) and the fraction within
``--tolerance-deg``; stdout gets a table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.seeds import EVAL_SEED

__all__ = ["final_orientation_errors", "main"]


def final_orientation_errors(env_id: str, policy: Any, episodes: int,
                             seed: int = EVAL_SEED) -> list[float]:
    """The final orientation error (degrees) of ``policy`` on episodes seeded ``seed``,
    ``seed`` + 1, ...: run to termination or truncation in a single env."""
    from sar_gym.shape_cycle import orientation_error

    env = gym.make(env_id)
    system = env.unwrapped.system
    errors = []
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
            done = terminated or truncated
        layout = env.unwrapped.sar_spec.obs
        Rd = layout.field(obs[None].astype(float), "desired_direction")[0] * system.lengths[:,
                                                                                      None]
        target = system.tree.nodes_from_edges(Rd)
        errors.append(float(np.degrees(orientation_error(system, info["node_positions"],
                                                         target))))
    env.close()
    return errors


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
        per_seed = [final_orientation_errors(
            env_id, PPOPolicy.load(args.study / folder, env_id, device="cpu"), episodes)
            for folder in entry["trials"]]
        flat = np.concatenate(per_seed)
        out["policies"][name] = {"per_seed": per_seed,
                                 "within": float(np.mean(flat <= args.tolerance_deg)),
                                 "median_deg": float(np.median(flat))}
    for name, law in laws.items():
        errs = np.array(final_orientation_errors(env_id, law, episodes))
        out["policies"][name] = {"episodes": errs.tolist(),
                                 "within": float(np.mean(errs <= args.tolerance_deg)),
                                 "median_deg": float(np.median(errs))}
    for name, entry in out["policies"].items():
        rows.append(f"| {name} | {100 * entry['within']:.0f}% | {entry['median_deg']:.1f} |")
    path = args.out or args.study / "orientation.json"
    path.write_text(json.dumps(out, indent=2))
    print(f"| policy | within {args.tolerance_deg:g}° | median error (°) |\n|---|---|---|")
    print("\n".join(rows))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
