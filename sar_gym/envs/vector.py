"""The native vector env, :class:`SARVectorEnv`, and the core it shares with the SB3 adapter.

Both it and :class:`sar_gym.envs.sb3.SB3VecEnv` step all sub-environments in one batched call of
the compiled step that :class:`SAREnv` uses with B = 1 (:class:`~sar_gym.envs.batch.SARBatch`), so
sub-env i equals a single env seeded ``s + i``. They differ only in when a finished sub-env
restarts: :class:`SARVectorEnv` follows Gymnasium's ``autoreset_mode`` (``NEXT_STEP`` by default,
like ``CartPoleVectorEnv``; ``SAME_STEP`` and ``DISABLED`` as ``SyncVectorEnv``); ``SB3VecEnv``
restarts in the same step with the last observation in ``info["terminal_observation"]``, as SB3
expects.

Both accept the kwargs of :class:`SAREnv`; ``draw_forces`` matters only where the face renders
(:class:`SARVectorEnv`), and any other name raises a ValueError that lists the valid ones.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Sequence
from numbers import Integral
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from sar_gym.envs import tasks
from sar_gym.envs.batch import SARBatch, SARState
from sar_gym.envs.sar_env import check_state, contact_flags, render_fps
from sar_gym.envs.spec import REWARD, TERMINATION_REASONS, SARSpec, info_batch, info_one

__all__ = ["SARVectorEnv"]

PARALLEL_FROM = 64  # sub-envs from which stepping on all cores pays for the thread start-up


def _count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


# The task kwargs that every face passes on to tasks.make_config.
CONFIG_KWARGS = tuple(inspect.signature(tasks.make_config).parameters)


def face_params(cls: type) -> tuple[str, ...]:
    """The named parameters of a face's constructor (its own kwargs, not the task's)."""
    return tuple(name for name, p in inspect.signature(cls.__init__).parameters.items()
                 if name != "self" and p.kind is not inspect.Parameter.VAR_KEYWORD)


def check_env_kwargs(face: str, env_kwargs: dict[str, Any], own: Sequence[str],
                     task_hint: str = "") -> dict[str, Any]:
    """``env_kwargs`` checked to be :func:`tasks.make_config`'s, with a ``task``.

    Raises:
        ValueError: naming an unknown kwarg and listing the valid ones (``own``, the face's
            parameters, and the task's), or saying that ``task`` is missing.
    """
    unknown = sorted(set(env_kwargs) - set(CONFIG_KWARGS))
    if unknown:
        valid = sorted({*own, *CONFIG_KWARGS})
        raise ValueError(f"{face} got unknown kwarg(s) {', '.join(map(repr, unknown))}; the "
                         f"valid kwargs are {', '.join(valid)}")
    if "task" not in env_kwargs:
        raise ValueError(f"{face} needs {task_hint}task=... (one of {sorted(tasks.TASKS)})")
    return env_kwargs


def check_indices(indices: Any, num_envs: int, distinct: bool = False) -> list[int]:
    """``indices`` (None: all, an int, or a sequence of ints) as a list of sub-env indices.

    Raises:
        ValueError: with the repr of ``indices`` and the valid range, on anything but ints in
            ``range(num_envs)`` (bools and negative indices included), or with ``distinct`` on
            a repeated index.
    """
    if indices is None:
        return list(range(num_envs))
    items = [indices] if isinstance(indices, Integral | bool | np.bool_) else indices
    try:
        items = list(items)
    except TypeError:
        items = None
    ok = items is not None and all(
        isinstance(i, Integral) and not isinstance(i, bool | np.bool_) and 0 <= i < num_envs
        for i in items)
    if not ok or (distinct and len(set(items)) != len(items)):
        what = "distinct ints" if distinct else "ints"
        raise ValueError(f"indices must be None, an int or {what} in range(0, {num_envs}) "
                         f"(0 <= i < {num_envs}), got {indices!r}")
    return [int(i) for i in items]


class VectorCore:
    """B sub-environments of one task: seeding, stepping, resetting, state and ``info``."""

    def __init__(self, num_envs: int, max_episode_steps: int | None, parallel: bool | None,
                 initial_state: str, leader_force: Any, env_kwargs: dict[str, Any]) -> None:
        """``env_kwargs``: :func:`tasks.make_config`'s (the face checks them first)."""
        self.num_envs = _count("num_envs", num_envs)
        self.config = tasks.make_config(**env_kwargs)
        spec = self.config.spec()
        if max_episode_steps is not None:  # None: the task's own, round(10 s / dt)
            spec = dataclasses.replace(
                spec, max_episode_steps=_count("max_episode_steps", max_episode_steps))
        self.spec: SARSpec = spec
        tasks.check_action_delay(self.config.conditions.action_delay, spec.max_episode_steps)
        tasks.check_modes(initial_state, leader_force)
        self.initial_state = initial_state
        self.leader_force_mode = leader_force
        self.force = leader_force if callable(leader_force) else None
        parallel = self.num_envs >= PARALLEL_FROM if parallel is None else bool(parallel)
        self.batch = SARBatch(self.config, spec, self.num_envs, parallel=parallel,
                              sampled_force=self.force is not None)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self.rngs: list[np.random.Generator] = [seeding.np_random()[0]
                                                for _ in range(self.num_envs)]
        self.reset_done = False

    @property
    def max_episode_steps(self) -> int:
        return self.spec.max_episode_steps

    def seed_rngs(self, seed: int | Sequence[int | None] | None,
                  mask: NDArray[np.bool_] | None = None) -> None:
        """Seed sub-env i with ``seed + i`` (an integer) or ``seed[i]`` (a list), as
        SyncVectorEnv; with a reset ``mask``, only the sub-envs it selects. Every seed follows
        the one rule of :func:`tasks.check_seed` (Python or numpy integers >= 0, not bools).

        Raises:
            ValueError: on a seed that :func:`tasks.check_seed` refuses (in a list too), or a
                list of the wrong length.
        """
        if seed is None:
            return
        if isinstance(seed, list | tuple):
            seeds: list[Any] = [tasks.check_seed(s) for s in seed]
        else:
            first = tasks.check_seed(seed)
            seeds = [first + i for i in range(self.num_envs)]
        if len(seeds) != self.num_envs:
            raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}: {seed!r}")
        for i, s in enumerate(seeds):
            if s is not None and (mask is None or mask[i]):
                self.rngs[i] = seeding.np_random(int(s))[0]

    def mode(self, options: dict[str, Any] | None) -> str:
        """The start of the next episode: ``options["initial_state"]``, else the env's; checked."""
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {options!r}")
        mode = (options or {}).get("initial_state", self.initial_state)
        tasks.check_modes(mode, self.leader_force_mode)
        return mode

    def reset(self, options: dict[str, Any] | None, mask: NDArray[np.bool_] | None = None
              ) -> None:
        """Reset every sub-env, or those in ``mask``."""
        mode = self.mode(options)
        for b in range(self.num_envs) if mask is None else np.flatnonzero(mask):
            self.reset_one(int(b), mode)
        self.reset_done = True

    def reset_one(self, b: int, mode: str | None = None) -> None:
        tasks.reset_episode(self.batch, b, self.config, mode or self.initial_state,
                            self.leader_force_mode, self.rngs[b])
        self.steps[b] = 0

    def step(self, actions: NDArray, skip: NDArray[np.bool_] | None = None
             ) -> tuple[NDArray, NDArray, NDArray]:
        """Advance every sub-env; returns (reward (float64), terminated, truncated).

        ``skip``: the sub-envs whose step the caller discards (they restart, NEXT_STEP
        autoreset). Their actions are replaced by zeros, so they may be anything (NaN
        included, within the batch's shape and real dtype), and a callable leader force is
        not evaluated for them.
        """
        if not self.reset_done:
            raise gym.error.ResetNeeded("call reset() before step()")
        batch = self.batch
        shape = (self.num_envs, *self.spec.action_shape)
        a = np.asarray(actions)
        if skip is not None and skip.any() and a.shape == shape and a.dtype.kind in "iuf":
            a = a.copy()
            a[skip] = 0  # anything goes there, NaN included: the step is discarded
        batch.set_actions(a, shape)  # says what is wrong with a bad shape or dtype
        batch.step(self.force, skip)
        self.steps += 1
        return (batch.out.stat[:, REWARD].copy(), batch.state.status != 0,
                self.steps >= self.spec.max_episode_steps)

    def info(self, mask: NDArray[np.bool_] | None = None) -> dict[str, Any]:
        """The documented ``info`` of SAREnv, as arrays with a leading sub-env axis and the
        ``_key`` masks of Gymnasium's vector info (True where ``mask`` is, by default
        everywhere)."""
        b = self.batch
        info: dict[str, Any] = info_batch(b)
        failed = b.state.status != 0
        if np.any(failed):
            reasons = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(failed):
                reasons[i] = TERMINATION_REASONS[int(b.state.status[i])]
            info["termination_reason"] = reasons
            info["_termination_reason"] = failed.copy()
        everyone = np.ones(self.num_envs, dtype=bool) if mask is None else mask.copy()
        for key in [k for k in info if not k.startswith("_")]:
            info.setdefault(f"_{key}", everyone)
        return info

    def info_one(self, b: int) -> dict[str, Any]:
        return info_one(self.batch, b)

    # -- state -------------------------------------------------------------------------------------
    def state(self) -> SARState:
        return self.batch.snapshot(slice(None))

    def set_state(self, Q: NDArray, Qdot: NDArray, t: Any = 0.0,
                  indices: Any = None) -> list[int]:
        """Place sub-envs ``indices`` (all by default) at (Q, Q̇) at time t: Q, Qdot
        (len(indices), n, d) or one (n, d) state for all; t a scalar or one per sub-env.
        Returns the indices placed.

        Everything is checked before anything is placed, so on an error no sub-env changes.

        Raises:
            ValueError: on an index that is not an int in range(num_envs) (bools and negative
                ones included) or is repeated, on shapes that do not fit, or on a state that
                :func:`check_state` refuses.
        """
        idx = check_indices(indices, self.num_envs, distinct=True)
        system = self.config.scenario.system
        shape = (system.n_nodes, system.dim)  # every sub-env's (its tree may differ)
        k = len(idx)
        per_env = []
        for name, X in (("Q", Q), ("Qdot", Qdot)):
            A = np.asarray(X)
            if A.ndim == 2:
                A = np.broadcast_to(A, (k, *A.shape))
            elif A.ndim != 3 or len(A) != k:
                raise ValueError(f"{name} must have shape {shape} or ({k}, *{shape}) for "
                                 f"indices {idx}, got {A.shape}")
            per_env.append(A)
        ts = np.asarray(t, dtype=object)
        if ts.ndim == 0:
            t_each = [ts.item()] * k
        elif ts.shape == (k,):
            t_each = list(ts)
        else:
            raise ValueError(f"t must be a number or {k} numbers (one per index), got {t!r}")
        states = [check_state(self.batch.system(b), per_env[0][j], per_env[1][j], t_each[j])
                  for j, b in enumerate(idx)]
        cfg = self.config
        if cfg.collisions != "off":
            for b, (Q_b, _, _) in zip(idx, states, strict=True):
                tasks.check_clear(self.batch.system(b).tree.parents, Q_b, cfg.rod_radius,
                                  cfg.obstacles, f"the state of sub-env {b}")
        samples = self.batch.force_samples(self.force, [s[2] for s in states])  # before placing
        for j, (b, (Q_b, Qdot_b, t_b)) in enumerate(zip(idx, states, strict=True)):
            self.batch.place(b, Q_b, Qdot_b, t_b, None if samples is None else samples[j])
            self.steps[b] = 0
        self.reset_done = True
        return idx


class SARVectorEnv(VectorEnv):
    """B SAR environments stepped in one batched call; see :class:`sar_gym.envs.SAREnv` for the
    task, spaces, reward and ``info``.

    Finished sub-envs restart according to ``autoreset_mode``, as in Gymnasium's vector envs:
    ``NEXT_STEP`` (default, like ``CartPoleVectorEnv``): the next step ignores their action (it
    may be anything of the batch's real dtype, NaN included: it is replaced by zeros, and a
    callable ``leader_force`` is not evaluated for them) and returns the reset observation with
    reward 0; ``SAME_STEP``: they restart at once, the last observation and info in
    ``info["final_obs"]`` and ``info["final_info"]``; ``DISABLED``: the user resets them with
    ``reset(options={"reset_mask": mask})``.

    Args:
        num_envs: B.
        max_episode_steps: truncation length; by default the task's, round(10 s / dt).
        parallel: step on all cores; by default from 64 sub-envs.
        autoreset_mode: a ``gymnasium.vector.AutoresetMode`` or its value.
        render_mode: ``"rgb_array"`` renders every sub-env.
        draw_forces: draw the force arrows when rendering, as for :class:`SAREnv`.
        initial_state, leader_force, **env_kwargs: as for :class:`SAREnv` (``task`` is
            required); an unknown kwarg raises a ValueError listing the valid ones.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 50,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, *,
                 parallel: bool | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, draw_forces: bool = True,
                 initial_state: str = "random", leader_force: str | Callable = "paper",
                 **env_kwargs: Any) -> None:
        check_env_kwargs("SARVectorEnv", env_kwargs, face_params(SARVectorEnv))
        if not isinstance(draw_forces, bool | np.bool_):
            raise ValueError(f"draw_forces must be a bool, got {draw_forces!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, "
                             f"got {autoreset_mode!r}") from None
        self._core = VectorCore(num_envs, max_episode_steps, parallel, initial_state,
                                leader_force, env_kwargs)
        self.num_envs = self._core.num_envs
        self.render_mode = render_mode
        self.draw_forces = bool(draw_forces)
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "render_fps": render_fps(self._core.config.dt),
                         "autoreset_mode": mode}
        self.sar_spec: SARSpec = self._core.spec
        self.single_action_space = self.sar_spec.action_space()
        self.single_observation_space = self.sar_spec.observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        self._renderers: list[Any] | None = None

    @property
    def dt(self) -> float:
        """The control period in seconds."""
        return self._core.config.dt

    @property
    def config(self) -> tasks.EnvConfig:
        return self._core.config

    @property
    def max_episode_steps(self) -> int:
        return self._core.max_episode_steps

    @property
    def state(self) -> SARState:
        """A copy of every sub-env's (Q, Qdot, t), with a leading sub-env axis."""
        return self._core.state()

    @property
    def masses(self) -> NDArray[np.float64]:
        """Every sub-env's true masses this episode, (num_envs, n) (see SAREnv.masses)."""
        return self._core.batch.masses.copy()

    @property
    def lengths(self) -> NDArray[np.float64]:
        """Every sub-env's rod lengths ℓ_j this episode, (num_envs, n-1)."""
        return self._core.batch.lengths.copy()

    @property
    def nominal_masses(self) -> NDArray[np.float64]:
        """Every sub-env's nominal masses m̄_i, (num_envs, n), which the force structure
        assumes (one tree's, repeated, unless the tree varies per episode)."""
        return self._core.batch.nominal_masses.copy()

    def set_state(self, Q: NDArray, Qdot: NDArray, t: Any = 0.0,
                  indices: Sequence[int] | None = None) -> None:
        """Place sub-envs ``indices`` (all by default) at (Q, Q̇) at time t; see SAREnv. Every
        index (an int in range(num_envs)) and state is checked before any is placed: on a
        ValueError no sub-env changes."""
        placed = self._core.set_state(Q, Qdot, t, indices)
        self._prev_done[placed] = False

    def observation(self) -> NDArray[np.float32]:
        """The observations of the current states."""
        return self._core.batch.out.obs.copy()

    def reset(self, *, seed: int | list[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset every sub-env (or those of ``options["reset_mask"]``); ``seed=s`` seeds sub-env
        i with s + i, a list seeds each."""
        mask = (options or {}).get("reset_mask")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a boolean array of shape "
                                 f"({self.num_envs},) with a True, got {mask!r}")
            options = {k: v for k, v in options.items() if k != "reset_mask"}
        self._core.seed_rngs(seed, mask)  # only the sub-envs that reset, as SyncVectorEnv
        if seed is not None and not isinstance(seed, list | tuple):  # an integer: checked
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        self._core.reset(options, mask)
        self._prev_done[slice(None) if mask is None else mask] = False
        return self._core.batch.out.obs.copy(), self._core.info(mask)

    def step(self, actions: NDArray) -> tuple[NDArray[np.float32], NDArray[np.float64],
                                             NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        core = self._core
        if self.autoreset_mode == AutoresetMode.DISABLED and self._prev_done.any():
            raise gym.error.ResetNeeded(
                f"sub-envs {np.flatnonzero(self._prev_done).tolist()} are done: reset them with "
                "reset(options={'reset_mask': mask}) (autoreset_mode=DISABLED)")
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        reward, terminated, truncated = core.step(actions, self._prev_done if next_step else None)
        done = terminated | truncated
        if next_step:
            restarted = self._prev_done
            for b in np.flatnonzero(restarted):  # the reset replaces the step
                core.reset_one(int(b))
            reward[restarted] = 0.0
            terminated[restarted] = False
            truncated[restarted] = False
            done = terminated | truncated
            info = core.info()
        elif self.autoreset_mode == AutoresetMode.SAME_STEP:
            final: dict[str, Any] = {}
            for b in np.flatnonzero(done):
                final = self._add_info(final, {"final_obs": core.batch.out.obs[b].copy(),
                                               "final_info": core.info_one(int(b))}, int(b))
                core.reset_one(int(b))
            info = {**core.info(), **final}
            done = np.zeros_like(done)  # restarted already
        else:
            info = core.info()
        self._prev_done = done
        return core.batch.out.obs.copy(), reward, terminated, truncated, info

    def render(self) -> tuple[NDArray[np.uint8], ...] | None:
        if self.render_mode is None:
            gym.logger.warn("You are calling render method without specifying any render mode.")
            return None
        from sar_gym.envs.rendering import SARRenderer

        b = self._core.batch
        if self._renderers is None:
            self._renderers = [None] * self.num_envs
        for i, r in enumerate(self._renderers):
            system = b.system(i)
            if r is None or r.tree is not system.tree:  # first use, or a new tree this episode
                if r is not None:
                    r.close()
                self._renderers[i] = SARRenderer(system.tree, system.lengths, self.render_mode,
                                                 self.metadata["render_fps"])
        cfg = self._core.config
        return tuple(r.render(b.state.Q[i], b.Rd[i], F=b.F[i],
                              leader_force=b.out.leader_force[i], t=float(b.state.t[i]),
                              draw_forces=self.draw_forces,
                              contacts=None if cfg.collisions == "off" else contact_flags(
                                  b.system(i).tree.parents, b.state.Q[i], cfg.rod_radius,
                                  cfg.obstacles))
                     for i, r in enumerate(self._renderers))

    def close_extras(self, **kwargs: Any) -> None:
        # getattr: Gymnasium's __del__ closes an env whose __init__ raised before this was set
        for r in getattr(self, "_renderers", None) or []:
            r.close()
        self._renderers = None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_renderers": None}
