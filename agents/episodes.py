"""Episodes of one policy on the raw env, and their per-episode metrics.

One episode per sub-env of a batched vector env, sub-env i seeded ``seed + i``. Per episode:

| metric | definition |
|---|---|
| ``return`` | sum of rewards |
| ``rms_edge_error`` | sqrt(mean over samples, t = 0 .. T, and rods of ‖r_ej − r_ej,d‖²), m |
| ``final_edge_error`` | sqrt(mean over rods of ‖r_ej − r_ej,d‖²) at the last step, m |
| ``effort`` | mean over steps and followers of ‖f_i‖, N (gravity compensation included) |
| ``peak_lambda`` | max over steps and rods of |λ_j|, N/m (the rod forces are λ_j ℓ_j) |
| ``success`` | every rod within SUCCESS_FRACTION · ℓ_j of its target at the last step |
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import sar_gym  # noqa: F401  (registers the envs)
from sar_gym.envs import SARVectorEnv

SUCCESS_FRACTION = 0.05
METRICS = ("return", "rms_edge_error", "final_edge_error", "effort", "peak_lambda", "success")


@dataclass
class Episodes:
    """Per-episode metrics of one policy (arrays of length ``episodes``), and episode 0 traced:
    ``t``, ``Qe`` and ``Qe_desired`` (the edge vectors r_ej and r_ej,d, (T, n-1, d), m)."""

    metrics: dict[str, NDArray]
    trace: dict[str, NDArray] = field(default_factory=dict)


def make_eval_env(env_id: str, episodes: int, env_kwargs: dict[str, Any] | None = None
                  ) -> SARVectorEnv:
    """The raw (un-normalised, un-wrapped) batch of evaluation episodes."""
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point",
                       **(env_kwargs or {}))
    return env.unwrapped


def run_episodes(env: SARVectorEnv, policy: Any, seed: int) -> Episodes:
    """Run one episode per sub-env of ``env`` (seeded seed + i) under ``policy``."""
    spec = env.unwrapped.sar_spec
    ell = np.asarray(spec.lengths)
    B = env.num_envs
    obs, info = env.reset(seed=seed)
    alive = np.ones(B, dtype=bool)
    ret = np.zeros(B)
    sq = info["edge_error"] ** 2
    sq_sum, samples = sq.mean(axis=1), np.ones(B)
    effort, steps = np.zeros(B), np.zeros(B)
    peak = np.zeros(B)
    final = np.sqrt(sq.mean(axis=1))
    success = np.all(info["edge_error"] < SUCCESS_FRACTION * ell, axis=1)
    trace: dict[str, list] = {"t": [], "Qe": [], "Qe_desired": []}

    def record(obs: NDArray, t: float) -> None:
        trace["t"].append(t)
        trace["Qe"].append(spec.obs.field(obs, "direction") * ell[:, None])
        trace["Qe_desired"].append(spec.obs.field(obs, "desired_direction") * ell[:, None])

    record(obs[0], info["t"][0])
    for _ in range(spec.max_episode_steps):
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
            record(obs[0], info["t"][0])
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    success &= steps == spec.max_episode_steps  # a failed episode is no success
    metrics = {"return": ret, "rms_edge_error": np.sqrt(sq_sum / samples),
               "final_edge_error": final, "effort": effort / np.maximum(steps, 1),
               "peak_lambda": peak, "success": success.astype(float)}
    return Episodes(metrics, {k: np.asarray(v) for k, v in trace.items()})
