"""The residual option: the env receives the analytic controller's action plus a learned correction.

a_env = clip(a_baseline(obs) + scale * w(obs) * a_agent, -1, 1). With a zero correction the agent
*is* the paper's controller, so PPO starts from it and only has to learn what improves on it.
With ``gate`` set, each rod's correction is weighted by w_j = tanh(e_j / gate), where
e_j = sqrt(‖e_c,j‖²/ℓ_j² + (‖e_v,j‖/ℓ_j / GATE_RATE)²) is the rod's normalised tracking error:
the correction fades out on target, so a network's small constant output cannot bias the
steady state.
The same rule serves a single Gymnasium env (:class:`ResidualActionWrapper`, usable as rl-zoo3's
``env_wrapper``) and the native batch (:class:`ResidualVecEnv`, an SB3 ``VecEnvWrapper``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sar_gym.baselines import DecentralizedController
from sar_gym.envs.core import OBS_PER_EDGE

GATE_RATE = 10.0  # rad/s of rate error that weigh like one rod length of position error


def error_gate(obs: NDArray, n_edges: int, gate: float) -> NDArray:
    """w_j = tanh(e_j / gate) per rod, (B, n-1), from the observation's own error terms."""
    o = np.asarray(obs, dtype=float).reshape(-1, n_edges, OBS_PER_EDGE)
    e_c = np.sum((o[..., 0:2] - o[..., 4:6]) ** 2, axis=-1)
    e_v = np.sum((o[..., 2:4] - o[..., 6:8]) ** 2, axis=-1) / GATE_RATE**2
    return np.tanh(np.sqrt(e_c + e_v) / gate)


def residual_action(baseline: DecentralizedController, obs: NDArray, correction: NDArray,
                    scale: float, gate: float | None = None) -> NDArray[np.float32]:
    """clip(baseline(obs) + scale * w * correction, -1, 1), for one observation or a batch."""
    base, _ = baseline.predict(obs)
    c = np.clip(np.asarray(correction, dtype=np.float32), -1.0, 1.0)
    if gate is not None:
        ne = baseline.n_edges
        w = error_gate(obs, ne, gate)
        c = (c.reshape(w.shape[0], ne, -1) * w[..., None]).reshape(c.shape)
    a = base + scale * c
    return np.clip(a, -1.0, 1.0).astype(np.float32)


class ResidualActionWrapper(gym.Wrapper):
    """Single-env residual wrapper (for rl-zoo3's ``env_wrapper``).

    Args:
        env: a sar_gym env.
        scale: the correction's authority, as a fraction of u_max.
        kc, kv: the baseline's gains (the scenario's by default).
        gate: fade the correction out on target (see the module docstring); None: never.
    """

    def __init__(self, env: gym.Env, scale: float = 0.5, kc: float | None = None,
                 kv: float | None = None, gate: float | None = None) -> None:
        super().__init__(env)
        self.scale = float(scale)
        self.gate = gate
        self.baseline = DecentralizedController(env, kc, kv)
        self._obs: NDArray | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: NDArray):
        a = residual_action(self.baseline, self._obs, action, self.scale, self.gate)
        obs, reward, terminated, truncated, info = self.env.step(a)
        self._obs = obs
        return obs, reward, terminated, truncated, info


class ResidualVecEnv(VecEnvWrapper):
    """Batched residual wrapper over an SB3 ``VecEnv`` of sar_gym envs (same rule)."""

    def __init__(self, venv: VecEnv, scale: float = 0.5, kc: float | None = None,
                 kv: float | None = None, gate: float | None = None) -> None:
        super().__init__(venv)
        self.scale = float(scale)
        self.gate = gate
        self.baseline = DecentralizedController(venv, kc, kv)
        self._obs: NDArray | None = None

    def reset(self) -> NDArray:
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions: NDArray) -> None:
        self.venv.step_async(
            residual_action(self.baseline, self._obs, actions, self.scale, self.gate))

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = obs  # after a done this is already the next episode's first observation
        return obs, rewards, dones, infos
