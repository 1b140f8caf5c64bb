"""``baseline_tuned``: the paper's controller with gains searched for the env's own reward.

A small, documented grid search: k_c in KC_GRID times k_v in KV_GRID, each pair scored by its mean
return over TUNING_EPISODES random-start episodes seeded from TUNING_SEED (disjoint from the
training, validation and evaluation seeds, :mod:`agents.seeds`). The best pair wins.
On joint torques (``action_mode="joint_torque"``, issue 22) the policy searched is the law mapped
onto the motors (:func:`agents.evaluation.policies.baseline_policy` is
:func:`sar_gym.baselines.analytic_controller`): its result is ``torque_mapped_tuned``'s gains, and
``computed_torque``'s. Tuned gains belong to one env: :func:`tuned_gains_for` reuses a run's
saved search only when the run trained on that very env.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents import progress as pg
from agents.evaluation.episodes import make_eval_env, run_episodes
from agents.evaluation.policies import baseline_policy
from agents.seeds import TUNING_SEED

KC_GRID = (5.0, 10.0, 20.0, 40.0, 80.0, 160.0, 320.0, 640.0)
KV_GRID = (2.5, 5.0, 10.0, 20.0, 40.0, 80.0)
TUNING_EPISODES = 16


def tune_gains(env_id: str, env_kwargs: dict[str, Any] | None = None,
               episodes: int = TUNING_EPISODES, seed: int = TUNING_SEED,
               progress: bool | None = None) -> dict[str, Any]:
    """Grid-search (k_c, k_v) for the highest mean return; returns the gains and the grid.
    ``progress``: a phase line and a bar over the pairs on stderr (:mod:`agents.progress`)."""
    pairs = len(KC_GRID) * len(KV_GRID)
    pg.phase(f"tuning gains: {pairs} (k_c, k_v) pairs x {episodes} episodes on {env_id}",
             progress)
    env = make_eval_env(env_id, episodes, env_kwargs)
    scores = np.zeros((len(KC_GRID), len(KV_GRID)))
    with pg.bar(pairs, "tuning gains", unit="pair", progress=progress) as bar:
        for a, kc in enumerate(KC_GRID):
            for b, kv in enumerate(KV_GRID):
                run = run_episodes(env, baseline_policy(env, kc, kv), seed)
                scores[a, b] = run.metrics["return"].mean()
                bar.update()
    env.close()
    a, b = np.unravel_index(np.argmax(scores), scores.shape)
    return {"kc": KC_GRID[a], "kv": KV_GRID[b], "mean_return": float(scores[a, b]),
            "grid": {"kc": list(KC_GRID), "kv": list(KV_GRID), "mean_return": scores.tolist()},
            "episodes": episodes, "seed": seed, "env_id": env_id}


def tuned_gains_for(env_id: str, saved: dict[str, Any] | None = None) -> dict[str, Any]:
    """``env_id``'s tuned gains: those in ``saved`` (a run's ``policy.json``) when that run
    trained on ``env_id``, else a fresh :func:`tune_gains` (never another env's gains)."""
    saved = saved or {}
    tuned = saved.get("tuned_gains")
    if tuned and saved.get("env_id") == env_id and tuned.get("env_id", env_id) == env_id:
        return tuned
    return tune_gains(env_id)
