"""The native vector env, :class:`SARVectorEnv`, and the core it shares with the SB3 adapter.

Both it and :class:`sar_gym.envs.sb3.SB3VecEnv` step all sub-environments in one batched call of
the core that :class:`SAREnv` uses with B = 1 (:class:`sar_gym.envs.core.SARBatch`), so sub-env i
equals a single env seeded ``s + i``. They differ only in when a finished sub-env restarts:
:class:`SARVectorEnv` on the *next* step, like Gymnasium's ``CartPoleVectorEnv``; ``SB3VecEnv``
in the *same* step, returning the last observation in ``info["terminal_observation"]`` as SB3
expects.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from sar_gym.envs import core as C
from sar_gym.envs import tasks
from sar_gym.envs.core import TERMINATION_REASONS, SARBatch
from sar_gym.envs.sar_env import reset_env, spaces_for

__all__ = ["SARVectorEnv"]

PARALLEL_FROM = 64  # sub-envs from which stepping on all cores pays for the thread start-up


class _VectorCore:
    """B sub-environments of one task: seeding, stepping, resetting and ``info`` in batch."""

    def __init__(self, num_envs: int, max_episode_steps: int, parallel: bool | None,
                 initial_state: str, leader_force: Any, env_kwargs: dict[str, Any]) -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        if int(max_episode_steps) != max_episode_steps or max_episode_steps < 1:
            raise ValueError(
                f"max_episode_steps must be a positive integer, got {max_episode_steps}")
        self.config = tasks.make_config(**env_kwargs)
        tasks.check_modes(initial_state, leader_force)
        self.initial_state = initial_state
        self.leader_force_mode = leader_force
        self.num_envs = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        parallel = num_envs >= PARALLEL_FROM if parallel is None else parallel
        self.batch = SARBatch(self.config, self.num_envs, parallel=parallel)
        self.single_action_space, self.single_observation_space = spaces_for(self.config)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self.rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(num_envs)]

    def seed_rngs(self, seed: int | Sequence[int | None] | None) -> None:
        """Seed sub-env i with ``seed + i`` (an int) or ``seed[i]`` (a list), as SyncVectorEnv."""
        if seed is None:
            return
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None:
                self.rngs[i] = seeding.np_random(s)[0]

    def reset_all(self, options: dict[str, Any] | None) -> None:
        mode = (options or {}).get("initial_state", self.initial_state)
        tasks.check_modes(mode, self.leader_force_mode)
        for b in range(self.num_envs):
            self.reset_one(b, mode)

    def reset_one(self, b: int, mode: str | None = None) -> None:
        reset_env(self.batch, b, self.config, mode or self.initial_state, self.leader_force_mode,
                  self.rngs[b])
        self.steps[b] = 0

    def step(self, actions: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Advance every sub-env; returns (reward, terminated, truncated)."""
        batch = self.batch
        batch.apply(actions, (self.num_envs, *self.single_action_space.shape),
                    self.leader_force_mode)
        self.steps += 1
        return (batch.stat[:, C.REWARD].copy(), batch.status != 0,
                self.steps >= self.max_episode_steps)

    def info(self) -> dict[str, Any]:
        """The documented ``info`` of SAREnv, as arrays with a leading sub-env axis."""
        b = self.batch
        st = b.stat
        info: dict[str, Any] = {
            "t": b.t.copy(),
            "edge_error": b.edge_error.copy(),
            "mse": st[:, C.MSE].copy(),
            "constraint_residual": st[:, C.RESIDUAL].copy(),
            "forces": b.F[:, 1].copy(),
            "multipliers": b.lam[:, 1].copy(),
            "leader_force": st[:, C.FL_X:C.FL_Y + 1].copy(),
            "node_positions": b.Q.copy(),
            "reward_tracking": st[:, C.TRACKING].copy(),
            "reward_velocity": st[:, C.VELOCITY].copy(),
            "reward_effort": st[:, C.EFFORT].copy(),
            "saturation": st[:, C.SATURATION].copy(),
        }
        failed = b.status != 0
        if np.any(failed):
            reasons = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(failed):
                reasons[i] = TERMINATION_REASONS[int(b.status[i])]
            info["termination_reason"] = reasons
            info["_termination_reason"] = failed.copy()
        everyone = np.ones(self.num_envs, dtype=bool)
        for key in [k for k in info if not k.startswith("_")]:
            info.setdefault(f"_{key}", everyone)
        return info


class _CoreAccess:
    """``dt`` and ``config`` of a vector env, read from its :class:`_VectorCore`."""

    _core: _VectorCore

    @property
    def dt(self) -> float:
        """The control period in seconds."""
        return self._core.config.dt

    @property
    def config(self) -> C.EnvConfig:
        return self._core.config


class SARVectorEnv(_CoreAccess, VectorEnv):
    """B SAR environments stepped in one batched call; see :class:`sar_gym.envs.SAREnv` for the
    task, spaces, reward and ``info``. Finished sub-envs restart on the next step (Gymnasium's
    ``AutoresetMode.NEXT_STEP``, as ``CartPoleVectorEnv``): that step ignores their action and
    returns the reset observation with reward 0.

    Args:
        num_envs: B.
        max_episode_steps: truncation length (500 = 10 s at dt = 0.02).
        parallel: step on all cores; by default from 64 sub-envs.
        render_mode: ``"rgb_array"`` renders every sub-env.
        initial_state, leader_force, **env_kwargs: as for :class:`SAREnv`.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 50,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(self, num_envs: int = 1, max_episode_steps: int = 500, *,
                 parallel: bool | None = None, render_mode: str | None = None,
                 initial_state: str = "random", leader_force: str | Callable = "paper",
                 **env_kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self._core = _VectorCore(num_envs, max_episode_steps, parallel, initial_state,
                                 leader_force, env_kwargs)
        self.num_envs = self._core.num_envs
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._core.config.dt)}
        self.single_action_space = self._core.single_action_space
        self.single_observation_space = self._core.single_observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        self._reset_done = False
        self._renderers: list[Any] | None = None

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset every sub-env; ``seed=s`` seeds sub-env i with s + i, a list seeds each."""
        super().reset(seed=seed if isinstance(seed, int) else None)
        self._core.seed_rngs(seed)
        self._core.reset_all(options)
        self._prev_done[:] = False
        self._reset_done = True
        return self._core.batch.obs.copy(), self._core.info()

    def step(self, actions: NDArray) -> tuple[NDArray[np.float32], NDArray[np.float64],
                                             NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        if not self._reset_done:
            raise gym.error.ResetNeeded("call reset() before step()")
        reward, terminated, truncated = self._core.step(actions)
        restarted = self._prev_done
        for b in np.flatnonzero(restarted):  # next-step autoreset: the reset replaces the step
            self._core.reset_one(int(b))
        reward[restarted] = 0.0
        terminated[restarted] = False
        truncated[restarted] = False
        info = self._core.info()
        self._prev_done = terminated | truncated
        return self._core.batch.obs.copy(), reward, terminated, truncated, info

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        if self.render_mode is None:
            gym.logger.warn("You are calling render method without specifying any render mode.")
            return None
        from sar_gym.envs.rendering import SARRenderer

        core = self._core
        system = core.config.scenario.system
        if self._renderers is None:
            self._renderers = [SARRenderer(system.tree.parents, system.lengths, self.render_mode,
                                           self.metadata["render_fps"])
                               for _ in range(self.num_envs)]
        b = core.batch
        fl = b.stat[:, C.FL_X:C.FL_Y + 1]
        return tuple(r.render(b.Q[i], b.Rd[i], F=b.F[i, 1], leader_force=fl[i], t=float(b.t[i]))
                     for i, r in enumerate(self._renderers))

    def close_extras(self, **kwargs: Any) -> None:
        for r in self._renderers or []:
            r.close()
        self._renderers = None
