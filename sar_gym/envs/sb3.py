"""The stable-baselines3 ``VecEnv`` over the native batch (needs the ``train`` extra).

Imported lazily by :mod:`sar_gym.envs`, so that ``import sar_gym`` works without SB3 and torch.
Per-sub-env semantics follow SB3's ``DummyVecEnv``: ``get_attr``, ``set_attr`` and
``env_method`` act on one :class:`SubEnv` view per index.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from sar_gym.envs.sar_env import SARState
from sar_gym.envs.spec import SARSpec
from sar_gym.envs.vector import VectorCore

__all__ = ["SB3VecEnv", "SubEnv"]


def _sb3_vec_env_base() -> type:
    try:
        from stable_baselines3.common.vec_env import VecEnv
    except ImportError as e:  # pragma: no cover - the train extra brings it
        raise gym.error.DependencyNotInstalled(
            "SB3VecEnv needs stable-baselines3: "
            'pip install torch==2.13.0 && pip install -e ".[train]"'
        ) from e
    return VecEnv


class SubEnv:
    """Sub-env i of a batched env, as ``get_attr``/``set_attr``/``env_method`` see it.

    Shared attributes (``sar_spec``, ``dt``, ``render_mode``, ``action_space``, ...) read through
    to the vector env; ``state``, ``np_random``, ``set_state`` and ``reset`` are sub-env i's own.
    """

    def __init__(self, venv: SB3VecEnv, index: int) -> None:
        self._venv = venv
        self._index = index

    @property
    def state(self) -> SARState:
        b, i = self._venv._core.batch, self._index
        return SARState(b.Q[i].copy(), b.Qdot[i].copy(), b.t.item(i))

    def set_state(self, Q: NDArray, Qdot: NDArray, t: float = 0.0) -> None:
        self._venv._core.set_state(np.asarray(Q)[None], np.asarray(Qdot)[None], t, [self._index])

    @property
    def np_random(self) -> np.random.Generator:
        return self._venv._core.rngs[self._index]

    @property
    def observation_space(self) -> gym.spaces.Box:
        return self._venv.observation_space

    @property
    def action_space(self) -> gym.spaces.Box:
        return self._venv.action_space

    def reset(self) -> NDArray[np.float32]:
        core = self._venv._core
        core.reset_one(self._index)
        return core.batch.obs[self._index].copy()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._venv, name)


class SB3VecEnv(_sb3_vec_env_base()):  # type: ignore[misc]
    """stable-baselines3 ``VecEnv`` over the native batch: same-step autoreset, the last
    observation in ``infos[i]["terminal_observation"]``, ``"TimeLimit.truncated"`` set when an
    episode ended by time, and SAREnv's documented ``info`` keys in every ``infos[i]``. Wrap it in
    ``VecMonitor`` for episode statistics.

    Args:
        env_id: a registered sar_gym id, e.g. ``"sar_gym/FiveLink-v0"`` (its kwargs apply), or None
            with ``task=...`` in ``env_kwargs``.
        num_envs: B.
        seed: sub-env i is seeded ``seed + i`` at the first reset.
        parallel, max_episode_steps, initial_state, leader_force, **env_kwargs: as for
            :class:`SARVectorEnv`.
    """

    def __init__(self, env_id: str | None = None, num_envs: int = 8, seed: int | None = None, *,
                 parallel: bool | None = None, max_episode_steps: int | None = None,
                 initial_state: str = "random", leader_force: str | Callable = "paper",
                 **env_kwargs: Any) -> None:
        if env_id is not None:
            spec = gym.spec(env_id)
            env_kwargs = {**spec.kwargs, **env_kwargs}
            if max_episode_steps is None:
                max_episode_steps = spec.max_episode_steps
        self.render_mode = None
        self._core = VectorCore(num_envs, max_episode_steps, parallel, initial_state,
                                leader_force, env_kwargs)
        self.env_id = env_id
        self.sar_spec: SARSpec = self._core.spec
        # before VecEnv.__init__, which reads render_mode through get_attr
        self._views = [SubEnv(self, i) for i in range(self._core.num_envs)]
        super().__init__(self._core.num_envs, self.sar_spec.observation_space(),
                         self.sar_spec.action_space())
        if seed is not None:
            self.seed(seed)

    @property
    def dt(self) -> float:
        """The control period in seconds."""
        return self._core.config.dt

    @property
    def max_episode_steps(self) -> int:
        return self._core.max_episode_steps

    def reset(self) -> NDArray[np.float32]:
        if any(s is not None for s in self._seeds):
            self._core.seed_rngs(self._seeds)
        self._core.reset(self._options[0] if self._options else None)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [self._core.info_one(b) for b in range(self.num_envs)]
        return self._core.batch.obs.copy()

    def step_async(self, actions: NDArray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_],
                                 list[dict[str, Any]]]:
        core = self._core
        reward, terminated, truncated = core.step(self._actions)  # checks the shape strictly
        dones = terminated | truncated
        obs = core.batch.obs.copy()
        infos = [core.info_one(b) for b in range(self.num_envs)]
        for b in np.flatnonzero(dones):
            infos[b]["terminal_observation"] = obs[b].copy()
            infos[b]["TimeLimit.truncated"] = bool(truncated[b] and not terminated[b])
            core.reset_one(int(b))
            obs[b] = core.batch.obs[b]
        return obs, reward, dones, infos

    def close(self) -> None:
        pass

    # -- per-sub-env access, as DummyVecEnv -------------------------------------------------------
    def _targets(self, indices: Any) -> list[SubEnv]:
        return [self._views[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(v, attr_name) for v in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute of the chosen sub-envs. The batch shares every attribute but a
        sub-env's own (``state``), so a shared one may only be set on all sub-envs at once."""
        targets = self._targets(indices)
        if attr_name == "state":
            for v in targets:
                v.set_state(*value)
            return
        if len(targets) != self.num_envs:
            raise ValueError(
                f"{attr_name!r} is shared by all {self.num_envs} sub-envs of the batch; set it "
                f"with indices=None, not {indices!r}")
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        return [getattr(v, method_name)(*method_args, **method_kwargs)
                for v in self._targets(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._targets(indices)]

    def get_images(self) -> Sequence[NDArray | None]:
        return [None for _ in range(self.num_envs)]
