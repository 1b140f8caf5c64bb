"""The stable-baselines3 ``VecEnv`` over the native batch (needs the ``train`` extra).

Imported lazily by :mod:`sar_gym.envs`, so that ``import sar_gym`` works without SB3 and torch.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from sar_gym.envs import core as C
from sar_gym.envs.core import TERMINATION_REASONS
from sar_gym.envs.vector import _CoreAccess, _VectorCore

__all__ = ["SB3VecEnv"]


def _sb3_vec_env_base() -> type:
    try:
        from stable_baselines3.common.vec_env import VecEnv
    except ImportError as e:  # pragma: no cover - the train extra brings it
        raise gym.error.DependencyNotInstalled(
            "SB3VecEnv needs stable-baselines3: "
            'pip install torch==2.13.0 && pip install -e ".[train]"'
        ) from e
    return VecEnv


class SB3VecEnv(_CoreAccess, _sb3_vec_env_base()):  # type: ignore[misc]
    """stable-baselines3 ``VecEnv`` over the native batch: same-step autoreset, the last
    observation in ``infos[i]["terminal_observation"]`` and ``"TimeLimit.truncated"`` set when an
    episode ended by time. Wrap it in ``VecMonitor`` for episode statistics.

    Args:
        env_id: a registered sar_gym id, e.g. ``"sar_gym/FiveLink-v0"`` (its kwargs apply), or None
            with ``task=...`` in ``env_kwargs``.
        num_envs: B.
        seed: sub-env i is seeded ``seed + i`` at the first reset.
        parallel, max_episode_steps, **env_kwargs: as for :class:`SARVectorEnv`.
    """

    def __init__(self, env_id: str | None = None, num_envs: int = 8, seed: int | None = None, *,
                 parallel: bool | None = None, max_episode_steps: int | None = None,
                 initial_state: str = "random", leader_force: str | Callable = "paper",
                 **env_kwargs: Any) -> None:
        if env_id is not None:
            spec = gym.spec(env_id)
            env_kwargs = {**spec.kwargs, **env_kwargs}
            max_episode_steps = max_episode_steps or spec.max_episode_steps
        self.render_mode = None
        self._core = _VectorCore(num_envs, max_episode_steps or 500, parallel, initial_state,
                                 leader_force, env_kwargs)
        self.env_id = env_id
        super().__init__(num_envs, self._core.single_observation_space,
                         self._core.single_action_space)
        if seed is not None:
            self.seed(seed)
        self._actions: NDArray | None = None

    def reset(self) -> NDArray[np.float32]:
        if any(s is not None for s in self._seeds):
            self._core.seed_rngs(self._seeds)
        self._core.reset_all(self._options[0] if self._options else None)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{"t": 0.0, "mse": m} for m in self._core.batch.stat[:, C.MSE].tolist()]
        return self._core.batch.obs.copy()

    def step_async(self, actions: NDArray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(
            self.num_envs, *self._core.single_action_space.shape)

    def step_wait(self):
        core = self._core
        reward, terminated, truncated = core.step(self._actions)
        dones = terminated | truncated
        obs = core.batch.obs.copy()
        times, mse = core.batch.t.tolist(), core.batch.stat[:, C.MSE].tolist()
        infos: list[dict[str, Any]] = [{"t": t, "mse": m} for t, m in zip(times, mse, strict=True)]
        for b in np.flatnonzero(dones):
            infos[b]["terminal_observation"] = obs[b].copy()
            infos[b]["TimeLimit.truncated"] = bool(truncated[b] and not terminated[b])
            if terminated[b]:
                infos[b]["termination_reason"] = TERMINATION_REASONS[int(core.batch.status[b])]
            core.reset_one(int(b))
            obs[b] = core.batch.obs[b]
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        pass

    def _indices(self, indices: Any) -> Iterable[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._indices(indices)]
