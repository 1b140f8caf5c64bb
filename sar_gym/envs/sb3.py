"""The stable-baselines3 ``VecEnv`` over the native batch (needs the ``train`` extra).

Imported lazily by :mod:`sar_gym.envs`, so that ``import sar_gym`` works without SB3 and torch.
Per-sub-env semantics follow SB3's ``DummyVecEnv``: ``get_attr``, ``set_attr`` and
``env_method`` act on one :class:`SubEnv` view per index, which reads like an :class:`SAREnv`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from sar_gym.envs import tasks
from sar_gym.envs.batch import SARState
from sar_gym.envs.sar_env import SAREnv, render_fps
from sar_gym.envs.spec import SARSpec, info_list
from sar_gym.envs.vector import VectorCore, check_env_kwargs, check_indices, face_params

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
    """Sub-env i of an :class:`SB3VecEnv`, as ``get_attr``/``set_attr``/``env_method`` see it:
    it reads like the :class:`SAREnv` it equals, from the batch.

    The task's attributes (``config``, ``system``, ``task``, ``sar_spec``, ``spec``, ``dt``,
    ``metadata``, ``render_mode``, ``observation_space``, ``action_space``) and the episode
    options (``initial_state``, ``leader_force_mode``) are the batch's, shared by every sub-env;
    ``state``, ``np_random``, :meth:`observation`, :meth:`set_state` and :meth:`reset` are
    sub-env i's own. ``unwrapped`` is the view itself (there is no separate env to unwrap).
    """

    def __init__(self, venv: SB3VecEnv, index: int) -> None:
        self._venv = venv
        self._index = index

    # -- the batch's, shared -----------------------------------------------------------------
    @property
    def config(self) -> tasks.EnvConfig:
        return self._venv._core.config

    @property
    def system(self) -> Any:
        return self._venv._core.config.scenario.system

    @property
    def task(self) -> str:
        return self._venv._core.config.scenario.name

    @property
    def sar_spec(self) -> SARSpec:
        return self._venv._core.spec

    @property
    def spec(self) -> gym.envs.registration.EnvSpec | None:
        """The registered spec of ``env_id`` as gym.make gives it (None without an env_id)."""
        return self._venv._env_spec

    @property
    def dt(self) -> float:
        return self._venv._core.config.dt

    @property
    def metadata(self) -> dict[str, Any]:
        return {**SAREnv.metadata, "render_fps": render_fps(self.dt)}

    @property
    def render_mode(self) -> None:
        return self._venv.render_mode

    @property
    def initial_state(self) -> str:
        return self._venv._core.initial_state

    @property
    def leader_force_mode(self) -> str | Callable:
        return self._venv._core.leader_force_mode

    @property
    def observation_space(self) -> gym.spaces.Box:
        return self._venv.observation_space

    @property
    def action_space(self) -> gym.spaces.Box:
        return self._venv.action_space

    @property
    def unwrapped(self) -> SubEnv:
        return self

    # -- sub-env i's own ---------------------------------------------------------------------
    @property
    def state(self) -> SARState:
        return self._venv._core.batch.snapshot(self._index)

    @property
    def masses(self) -> NDArray[np.float64]:
        """Sub-env i's true masses this episode, (n,) (see SAREnv.masses)."""
        return self._venv._core.batch.masses[self._index].copy()

    @property
    def nominal_masses(self) -> NDArray[np.float64]:
        """Sub-env i's nominal masses m̄_i, (n,)."""
        return self._venv._core.batch.nominal_masses[self._index].copy()

    def set_state(self, Q: NDArray, Qdot: NDArray, t: float = 0.0) -> None:
        """Place sub-env i at (Q, Q̇) at time t, as ``SAREnv.set_state``."""
        self._venv._core.set_state(Q, Qdot, t, [self._index])

    @property
    def np_random(self) -> np.random.Generator:
        return self._venv._core.rngs[self._index]

    def observation(self) -> NDArray[np.float32]:
        return self._venv._core.batch.out.obs[self._index].copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Restart sub-env i alone, as ``SAREnv.reset``: (obs, info)."""
        core = self._venv._core
        mode = core.mode(options)
        if seed is not None:
            seeds: list[int | None] = [None] * core.num_envs
            seeds[self._index] = seed
            core.seed_rngs(seeds)
        core.reset_one(self._index, mode)
        return core.batch.out.obs[self._index].copy(), core.info_one(self._index)

    def __repr__(self) -> str:
        return f"SubEnv({self._venv.env_id or self.task!r}, index={self._index})"

    def __getattr__(self, name: str) -> Any:
        """An attribute that ``set_attr`` gave every sub-env."""
        venv = self.__dict__.get("_venv")  # absent while unpickling
        shared = {} if venv is None else venv.__dict__.get("_shared_attrs", {})
        if name in shared:
            return shared[name]
        raise AttributeError(f"a sub-env of SB3VecEnv has no attribute {name!r}")


class SB3VecEnv(_sb3_vec_env_base()):  # type: ignore[misc]
    """stable-baselines3 ``VecEnv`` over the native batch: same-step autoreset, the last
    observation in ``infos[i]["terminal_observation"]``, ``"TimeLimit.truncated"`` set when an
    episode ended by time, and SAREnv's documented ``info`` keys in every ``infos[i]``. Wrap it in
    ``VecMonitor`` for episode statistics.

    ``get_attr``, ``set_attr`` and ``env_method`` act, as in ``DummyVecEnv``, on a
    :class:`SubEnv` view per index that reads like an SAREnv (``get_attr("unwrapped")`` gives the
    views). ``set_attr("initial_state" | "leader_force_mode", v)`` changes the batch's option for
    the next episodes (all sub-envs at once; a leader force can not change between a callable and
    a named one); ``set_attr("state", (Q, Qdot[, t]), i)`` places sub-env i. ``reset()`` resets
    each sub-env with its own seed and options (``seed``, ``set_options``).

    Args:
        env_id: a registered sar_gym id, e.g. ``"sar_gym/FiveLink-v0"`` (its kwargs apply), or None
            with ``task=...`` in ``env_kwargs``.
        num_envs: B.
        seed: sub-env i is seeded ``seed + i`` at the first reset.
        draw_forces: accepted for SAREnv's kwargs and ignored: SB3VecEnv does not render.
        parallel, max_episode_steps, initial_state, leader_force, **env_kwargs: as for
            :class:`SARVectorEnv`; an unknown kwarg raises a ValueError listing the valid ones.
    """

    def __init__(self, env_id: str | None = None, num_envs: int = 8, seed: int | None = None, *,
                 parallel: bool | None = None, max_episode_steps: int | None = None,
                 initial_state: str = "random", leader_force: str | Callable = "paper",
                 draw_forces: bool = True, render_mode: None = None,
                 **env_kwargs: Any) -> None:
        if render_mode is not None:
            raise ValueError(f"SB3VecEnv does not render: render_mode must be None, got "
                             f"{render_mode!r}")
        if not isinstance(draw_forces, bool | np.bool_):
            raise ValueError(f"draw_forces must be a bool, got {draw_forces!r}")
        registered = None
        if env_id is not None:
            registered = gym.spec(env_id)
            env_kwargs = {**registered.kwargs, **env_kwargs}
            if max_episode_steps is None:
                max_episode_steps = registered.max_episode_steps
        check_env_kwargs("SB3VecEnv", env_kwargs, face_params(SB3VecEnv),
                         task_hint="an env_id (e.g. 'sar_gym/FiveLink-v0') or ")
        self.render_mode = None
        self._shared_attrs: dict[str, Any] = {}
        self._core = VectorCore(num_envs, max_episode_steps, parallel, initial_state,
                                leader_force, env_kwargs)
        self.env_id = env_id
        self.sar_spec: SARSpec = self._core.spec
        self._env_spec = None if registered is None else dataclasses.replace(
            registered, max_episode_steps=self._core.max_episode_steps,
            kwargs={**env_kwargs, "initial_state": initial_state, "leader_force": leader_force})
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

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed sub-env i with ``seed + i`` at the next reset, as SB3's VecEnv (None: a random
        seed). ``seed`` follows every face's rule (:func:`sar_gym.envs.tasks.check_seed`):
        a Python or numpy integer >= 0, not a bool; anything else raises ValueError."""
        return super().seed(tasks.check_seed(seed))

    def reset(self) -> NDArray[np.float32]:
        """Reset every sub-env with its own seed (``seed``) and options (``set_options``), used
        once, as DummyVecEnv."""
        core = self._core
        options = self._options if self._options else [{}] * self.num_envs
        if len(options) != self.num_envs:
            raise ValueError(f"set_options needs a dict or {self.num_envs} dicts, got "
                             f"{options!r}")
        modes = [core.mode(o) for o in options]  # all checked before any sub-env resets
        if any(s is not None for s in self._seeds):
            core.seed_rngs(self._seeds)
        for b, mode in enumerate(modes):
            core.reset_one(b, mode)
        core.reset_done = True
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [core.info_one(b) for b in range(self.num_envs)]
        return core.batch.out.obs.copy()

    def step_async(self, actions: NDArray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_],
                                 list[dict[str, Any]]]:
        core = self._core
        reward, terminated, truncated = core.step(self._actions)  # checks the shape strictly
        dones = terminated | truncated
        obs = core.batch.out.obs.copy()
        infos = info_list(core.batch)
        for b in np.flatnonzero(dones):
            infos[b]["terminal_observation"] = obs[b].copy()
            infos[b]["TimeLimit.truncated"] = bool(truncated[b] and not terminated[b])
            core.reset_one(int(b))
            obs[b] = core.batch.out.obs[b]
        return obs, reward, dones, infos

    def close(self) -> None:
        pass

    # -- per-sub-env access, as DummyVecEnv -------------------------------------------------------
    def _get_indices(self, indices: Any) -> list[int]:
        """None (all), an int or ints in range(num_envs); anything else raises ValueError."""
        return check_indices(indices, self.num_envs)

    def _targets(self, indices: Any) -> list[SubEnv]:
        return [self._views[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The attribute of each chosen :class:`SubEnv`; an unknown one raises AttributeError
        naming it."""
        return [getattr(v, attr_name) for v in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Set an attribute of the chosen sub-envs, as DummyVecEnv.

        ``state`` ((Q, Qdot) or (Q, Qdot, t)) and ``np_random`` are each sub-env's own. The batch
        shares everything else, so it may only be set on all sub-envs at once (else ValueError):
        ``initial_state`` and ``leader_force_mode`` change the batch's episode options from the
        next reset (checked; a leader force can not change between a callable and a named one,
        which needs a new env), the task's attributes are read-only (ValueError), and any other
        name is stored for ``get_attr``.
        """
        targets = self._targets(indices)
        core = self._core
        if attr_name == "state":  # every target checked before any is placed
            if not isinstance(value, tuple | list) or len(value) not in (2, 3):
                raise ValueError(f"state must be (Q, Qdot) or (Q, Qdot, t), got {value!r}")
            Q, Qdot, *t = value
            chosen = list(dict.fromkeys(v._index for v in targets))  # a repeat sets it again
            core.set_state(Q, Qdot, t[0] if t else 0.0, chosen)
            return
        if attr_name == "np_random":
            if not isinstance(value, np.random.Generator):
                raise ValueError(f"np_random must be a numpy Generator, got {value!r}")
            for v in targets:
                core.rngs[v._index] = value
            return
        if len(targets) != self.num_envs:
            raise ValueError(
                f"{attr_name!r} is shared by all {self.num_envs} sub-envs of the batch; set it "
                f"with indices=None, not {indices!r}")
        if attr_name == "initial_state":
            tasks.check_modes(value, core.leader_force_mode)
            core.initial_state = value
        elif attr_name == "leader_force_mode":
            tasks.check_modes(core.initial_state, value)
            if callable(value) != callable(core.leader_force_mode):
                raise ValueError(
                    f"leader_force_mode can not change between a callable and a named force "
                    f"({core.leader_force_mode!r} to {value!r}) in a built batch; make a new "
                    "SB3VecEnv with leader_force=...")
            core.leader_force_mode = value
            core.force = value if callable(value) else None
        elif hasattr(SubEnv, attr_name):
            raise ValueError(f"{attr_name!r} of SB3VecEnv's sub-envs is read-only; make a new "
                             "SB3VecEnv to change it")
        else:
            self._shared_attrs[attr_name] = value

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method of each chosen :class:`SubEnv` (``reset`` gives (obs, info), as
        DummyVecEnv's envs)."""
        return [getattr(v, method_name)(*method_args, **method_kwargs)
                for v in self._targets(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._targets(indices)]

    def get_images(self) -> Sequence[NDArray | None]:
        return [None for _ in range(self.num_envs)]
