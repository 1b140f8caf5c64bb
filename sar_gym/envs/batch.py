"""The state and buffers of B environments of one task: :class:`SARBatch`. No Gymnasium logic.

It owns the records of :mod:`sar_gym.envs.step` and calls the compiled step, bound once to them
(:func:`sar_gym.kernel.bind`) so that a call checks nothing and passes only scalars. Every array
is its own object (no views between buffers), so ``copy.deepcopy`` and ``pickle`` give a batch that
continues exactly like the original.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from sar_gym import kernel
from sar_gym.conditions import FF_DELAYED
from sar_gym.envs import step as S
from sar_gym.envs.disturbances import Disturbances
from sar_gym.envs.spec import N_STAT, SARSpec
from sar_gym.model import JOINT_TORQUE, PROJECTED, TANGENTIAL, Model, Trace, edge_inputs
from sar_gym.trajectories import SinusoidalForce

Array = NDArray[np.float64]

FORCE_COMPONENTS = 3  # sinusoids per leader force (the paper's use one; random ones three)


class SARState(NamedTuple):
    """A copy of an env's state: node positions Q (n, d) and velocities Qdot, and time t (s);
    batched (B, ...) for a vector env."""

    Q: NDArray[np.float64]
    Qdot: NDArray[np.float64]
    t: float | NDArray[np.float64]


_POOLS: dict[int, ThreadPoolExecutor] = {}


def threads() -> int:
    """The threads a parallel batch steps on: one per core (os.cpu_count())."""
    return os.cpu_count() or 1


def _pool() -> ThreadPoolExecutor:
    """The threads that step a parallel batch, one per core, shared by every batch of this
    process (keyed by pid: a forked child gets its own, since the parent's threads are not
    there)."""
    pool = _POOLS.get(os.getpid())
    if pool is None:
        pool = _POOLS[os.getpid()] = ThreadPoolExecutor(max_workers=threads(),
                                                         thread_name_prefix="sar_gym")
    return pool


class SARBatch:
    """B systems of one task. After every :meth:`step` or :meth:`place`, ``out`` holds the
    observation, the columns of :data:`~sar_gym.envs.spec.STAT_COLUMNS`, the edge errors and f_l;
    :attr:`F` and :attr:`lam` the forces and multipliers at the end of the period; ``status`` the
    termination code (0 while alive).

    Args:
        config: the task (:class:`sar_gym.envs.tasks.EnvConfig`).
        spec: its env spec.
        num: B.
        parallel: step the systems on all cores (threads over disjoint ranges of the batch);
            worth it from ~64 systems.
        sampled_force: f_l comes from a user callable, as samples, instead of sinusoids.
    """

    def __init__(self, config: Any, spec: SARSpec, num: int, parallel: bool = False,
                 sampled_force: bool = False) -> None:
        scenario = config.scenario
        system = scenario.system
        self.num = num
        self.parallel = parallel
        n, ne, d = system.n_nodes, system.n_edges, system.dim
        # Each system's scenario: the task's, or this episode's tree when the tree varies.
        self.scenarios = [scenario] * num
        self.ctrl = _batched(system.model, num)  # the nominal models the force structure assumes
        self.plant = _batched(system.model, num)  # the tree and masses each system moves with
        self.params = config.step_params(sampled_force)
        self.shape = S.Shape(*(np.array(np.broadcast_to(x, (num, *np.shape(x))), dtype=float,
                                        order="C")
                               for x in _shape_rows(scenario.desired)))
        S_ = 2 * config.substeps + 1
        K = FORCE_COMPONENTS
        self.forces = S.LeaderForces(np.zeros((num, K, d)), np.zeros((num, K)),
                                     np.zeros((num, K)), np.zeros((num, d)),
                                     np.zeros((num, S_, d)), np.zeros((num, S_, d)),
                                     np.zeros((num, n, d)))
        self.state = S.State(np.zeros((num, n, d)), np.zeros((num, n, d)), np.zeros(num),
                             np.zeros(num, dtype=np.int64), np.zeros((num, ne, d)))
        self.out = S.Outputs(np.zeros((num, spec.obs.size), dtype=np.float32),
                             np.zeros((num, N_STAT)), np.zeros((num, ne)), np.zeros((num, d)),
                             np.zeros((num, 3, ne, d)), np.zeros((num, ne, 3)))
        mode = {"projected": PROJECTED, "joint_torque": JOINT_TORQUE}.get(spec.action_mode,
                                                                         TANGENTIAL)
        k = d - 1 if mode == JOINT_TORQUE else spec.action_shape[0] // ne
        # joint torques: the action has a row per motor, the step's buffer one per rod (zeros
        # where a rod's tail has no motor); a slice where the motors sit on consecutive rods (a
        # free root's: every rod but the first), assigned at half the cost of a scatter
        motors = np.array(spec.actuated_rods, dtype=np.intp)
        self._motors: slice | NDArray[np.intp] | None = None
        if mode == JOINT_TORQUE and not np.array_equal(motors, np.arange(ne)):
            consecutive = len(motors) and np.array_equal(motors, np.arange(motors[0],
                                                                           motors[-1] + 1))
            self._motors = slice(motors[0], motors[-1] + 1) if consecutive else motors
        self._n_motors = len(motors)
        self.buf = S.Buffers(
            np.zeros((num, ne, k)), edge_inputs(mode, ne, d, batch=(num,)),
            Trace(np.zeros((num, 2, n, d)), np.zeros((num, 2, n, d)), np.zeros((num, 2, n, d)),
                  np.zeros((num, 2, ne))),
            np.zeros((num, int(kernel.workspace_size(n, d)))))
        # the clearance stage's geometry and outputs; None when collisions are off
        self.contacts = None
        if config.collisions != "off":
            obstacles = config.obstacles
            self.contacts = S.Contacts(float(config.rod_radius),
                                       np.array(obstacles.spheres, dtype=float, order="C"),
                                       obstacles.floor_array(), np.zeros((num, 3)),
                                       np.zeros((num, ne)),
                                       np.full((num, ne + 2), -1, dtype=np.int64),
                                       np.zeros((num, 2 * ne * d)))
        conditions = config.conditions
        self.disturbances = (Disturbances(conditions, spec, num, self.buf.actions.shape[1:])
                             if conditions.drawn else None)
        self._bind()

    def _records(self) -> tuple[Any, ...]:
        return (self.plant, self.ctrl, self.params, self.shape, self.forces, self.state, self.out,
                self.buf, self.contacts)

    def _bind(self) -> None:
        records = self._records()
        self._step = kernel.bind(S.step_batch, *records)
        self._place = kernel.bind(S.place, *records)
        # Views of the action buffer for the shapes the faces pass: rebuilt here, never copied
        # (a copied view would be a separate array that the step no longer reads).
        acts = self.buf.actions
        self._action_views = {acts.shape: acts,
                              (self.num, acts[0].size): acts.reshape(self.num, -1)}
        if self.num == 1:
            self._action_views[(acts[0].size,)] = acts.reshape(-1)
        # Threads step disjoint ranges of the batch (the compiled step releases the GIL).
        workers = min(threads(), self.num) if self.parallel else 1
        self._ranges = [(self.num * k // workers, self.num * (k + 1) // workers)
                        for k in range(workers)]

    # A bound step holds pointers into these records, which neither copy nor pickle: rebind.
    def __getstate__(self) -> dict[str, Any]:
        skip = ("_step", "_place", "_action_views")
        return {k: v for k, v in self.__dict__.items() if k not in skip}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        # pickle protocol 5 may rebuild arrays on read-only buffers; set_masses must own them
        self.plant = _batched_copy(self.plant)
        self.ctrl = _batched_copy(self.ctrl)
        self._bind()

    # -- views -------------------------------------------------------------------------------------
    @property
    def F(self) -> Array:
        """F at the end of the last period, (B, n, d)."""
        return self.buf.trace.F[:, 1]

    @property
    def lam(self) -> Array:
        """λ at the end of the last period, (B, n-1)."""
        return self.buf.trace.lam[:, 1]

    @property
    def Rd(self) -> Array:
        """Q_e,d(t) of every system, (B, n-1, d)."""
        return self.out.Rd3[:, 0]

    def snapshot(self, index: int | slice) -> SARState:
        """A copy of system ``index``'s (Q, Qdot, t), or of every system's for ``slice(None)``."""
        st = self.state
        t = st.t[index]
        return SARState(st.Q[index].copy(), st.Qdot[index].copy(),
                        t.copy() if isinstance(index, slice) else float(t))

    def force_samples(self, force: Callable[[float], Any] | None, t: Any) -> Array | None:
        """A user's f_l, and the f̄_1 the followers are told, at the RK4 stage times of a step
        from time ``t``: (2, S, d) for a scalar t, (B', 2, S, d) for B' times; None when the
        systems' own sinusoids give f_l (``force`` None). For :meth:`place`."""
        if force is None:
            return None
        ts = np.atleast_1d(np.asarray(t, dtype=float))
        f_l = sample_force(force, ts, self.params, self.plant.dim)
        ff = (sample_force(force, ts, self.params, self.plant.dim, delay=self.params.dt)
              if self.params.feedforward == FF_DELAYED else f_l)
        samples = np.stack([f_l, ff], axis=1)
        return samples[0] if np.ndim(t) == 0 else samples

    @property
    def masses(self) -> Array:
        """The masses every system moves with this episode, (B, n)."""
        return self.plant.m

    @property
    def nominal_masses(self) -> Array:
        """The nominal masses m̄_i, (B, n): the controller's model, which the force structure
        compensates."""
        return self.ctrl.m

    @property
    def lengths(self) -> Array:
        """Every system's rod lengths ℓ_j this episode, (B, n-1)."""
        return self.plant.lengths

    def system(self, b: int) -> Any:
        """System b's :class:`~sar_gym.SARSystem` (nominal masses) this episode."""
        return self.scenarios[b].system

    # -- state -------------------------------------------------------------------------------------
    def start_episode(self, b: int, rng: np.random.Generator) -> None:
        """Draw system b's conditions for a new episode from ``rng`` (its env's generator): its
        true masses and the generator of its per-step draws. Nothing is drawn, and ``rng`` is
        not touched, when no condition draws anything."""
        if self.disturbances is None:
            return
        self.set_masses(b, self.disturbances.start(b, rng, self.ctrl.m[b]))

    def set_masses(self, b: int, masses: Array) -> None:
        """Give system b's plant the masses ``masses`` (n,): m, 1/m and L_e = DᵀM⁻¹D."""
        m = np.asarray(masses, dtype=np.float64)
        _set_row(self.plant, b, m=m, inv_m=1.0 / m,
                 L_e=self.system(b).tree.edge_laplacian(1.0 / m) if self.plant.L_e.shape[1]
                 else None)

    def set_scenario(self, b: int, scenario: Any) -> None:
        """Give system b another tree of the same size (a per-episode tree): its
        ``scenario``'s tree, masses (plant and controller), lengths and desired shape."""
        system, desired = scenario.system, scenario.desired
        if system.model.root != self.plant.root:
            raise ValueError(f"a system of the batch has a {system.root} root, not another")
        if system.n_nodes != self.plant.m.shape[1] or system.dim != self.plant.dim:
            raise ValueError(f"a system of the batch has {self.plant.m.shape[1]} nodes in "
                             f"{self.plant.dim}D, got {system.n_nodes} in {system.dim}D")
        self.scenarios[b] = scenario
        model = system.model
        fields = {k: getattr(model, k) for k in ("parents", "order", "m", "inv_m", "lengths")}
        fields["L_e"] = model.L_e if self.plant.L_e.shape[1] else None
        _set_row(self.plant, b, **fields)
        _set_row(self.ctrl, b, **fields)
        for X, value in zip(self.shape, _shape_rows(desired), strict=True):
            X[b] = value

    def set_leader_force(self, b: int, force: SinusoidalForce) -> None:
        """Give system b the leader force ``force`` (at most FORCE_COMPONENTS sinusoids)."""
        k = force.amplitude.shape[0]
        if k > FORCE_COMPONENTS:
            raise ValueError(f"a leader force may have at most {FORCE_COMPONENTS} sinusoids")
        fo = self.forces
        for X in (fo.amplitude, fo.omega, fo.phase):
            X[b] = 0.0
        fo.amplitude[b, :k] = force.amplitude
        fo.omega[b, :k] = force.omega
        fo.phase[b, :k] = force.phase
        fo.offset[b] = force.offset

    def place(self, b: int, Q: Array, Qdot: Array, t: float = 0.0,
              force_samples: Array | None = None) -> None:
        """Put system b at (Q, Q̇) at time t and report it (F and λ of a zero action).
        ``force_samples`` (2, S, d): :meth:`force_samples` at t, for a user callable."""
        st = self.state
        st.Q[b] = Q
        st.Qdot[b] = Qdot
        st.t[b] = t
        if force_samples is not None:
            self.forces.samples[b] = force_samples[0]
            self.forces.ff_samples[b] = force_samples[1]
            self.out.leader_force[b] = force_samples[0, 0]
        self._place(b)
        if self.disturbances is not None:
            self.disturbances.queue[:, b] = 0.0  # no action chosen before a placement acts
            self.disturbances.noise(self.out.obs, (b,))

    # -- dynamics ----------------------------------------------------------------------------------
    def set_actions(self, actions: Any, shape: tuple[int, ...]) -> None:
        """Check ``actions`` against the env's action ``shape`` (with the batch axis for a vector
        env) and copy them into the step's buffer.

        Raises:
            ValueError: on a wrong shape or a dtype that is not real numbers (complex, object).
        """
        a = np.asarray(actions)
        if a.shape != shape:
            raise ValueError(f"action must have shape {shape}, got {a.shape}")
        if a.dtype.kind not in "iuf":
            raise ValueError(f"action must hold real numbers, got dtype {a.dtype}: {a!r}")
        if self._motors is not None:
            self.buf.actions[:, self._motors] = a.reshape(self.num, self._n_motors, -1)
            return
        view = self._action_views.get(shape)
        np.copyto(self.buf.actions.reshape(shape) if view is None else view, a)

    def step(self, force: Callable[[float], Any] | None = None,
             skip: NDArray[np.bool_] | None = None) -> None:
        """Advance all systems one control period under ``buf.actions`` (set them first);
        ``force`` is the user callable t -> f_l(t) when ``params.sampled_force``. ``skip``: the
        systems whose step the caller discards (a vector env's restarting sub-envs): their
        actions count as zeros and ``force`` is not called for them.

        Raises:
            ValueError: if an action is not finite (then nothing is changed), or ``force``
                returns something that is not a finite (d,) vector.
        """
        if skip is not None and skip.any():
            self.buf.actions[skip] = 0.0
        dist = self.disturbances
        if len(self._ranges) > 1 or force is not None or dist is not None:
            # check first, so that a NaN anywhere changes nothing anywhere (the compiled step
            # checks its own range only, a callable force is sampled before it runs, and a
            # delayed action would be applied only later)
            if not np.isfinite(self.buf.actions).all():
                self._refuse()
        live = slice(None) if skip is None else ~skip
        if force is not None:
            fo = self.forces
            samples = np.zeros_like(fo.samples)
            samples[live] = sample_force(force, self.state.t[live], self.params, self.plant.dim)
            np.copyto(fo.samples, samples)
            if self.params.feedforward == FF_DELAYED:
                samples[live] = sample_force(force, self.state.t[live], self.params,
                                             self.plant.dim, delay=self.params.dt)
                np.copyto(fo.ff_samples, samples)
        if dist is not None:
            dist.delay(self.buf.actions)
            dist.pushes(self.forces.push, np.ones(self.num, bool) if skip is None else ~skip)
        if len(self._ranges) == 1:
            ok = self._step(0, self.num)
        else:
            # the calling thread steps the first range itself, the pool the others (one thread
            # fewer to wake and wait for); every range is waited for before anything is read
            others = [_pool().submit(self._step, *r) for r in self._ranges[1:]]
            try:
                first = self._step(*self._ranges[0])
            finally:
                rest = [f.result() for f in others]
            ok = first and all(rest)
        if not ok:
            self._refuse()
        if force is not None:  # f_l at the end of the step, where it advanced
            moved = self.state.status == 0
            self.out.leader_force[moved] = self.forces.samples[moved, -1]
        if dist is not None:
            dist.noise(self.out.obs, range(self.num) if skip is None else np.flatnonzero(~skip))

    def _refuse(self) -> None:
        bad = self.buf.actions.reshape(self.num, -1)
        raise ValueError(f"actions must be finite, got {bad}")


def sample_force(force: Callable[[float], Any], t0: Array, params: S.StepParams,
                 dim: int, delay: float = 0.0) -> Array:
    """A user's f_l(t) at the RK4 stage times of the coming step, (B, 2 substeps + 1, d); with
    ``delay``, f_l(max(s − delay, 0)) at each stage time s.

    Raises:
        ValueError: if f_l(t) is not a finite real vector of shape (d,).
    """
    ts = np.asarray(t0, dtype=float)[:, None] + 0.5 * params.h * np.arange(2 * params.substeps + 1)
    if delay:
        ts = np.maximum(ts - delay, 0.0)
    out = np.empty((*ts.shape, dim))
    for idx, s in np.ndenumerate(ts):
        try:
            value = force(float(s))
        except Exception as e:
            raise ValueError(f"leader_force(t) raised {type(e).__name__}: {e} at t = {s:g}; it "
                             f"must return a finite real array of shape ({dim},)") from e
        out[idx] = check_force_value(value, dim, float(s))
    return out


def check_force_value(value: Any, dim: int, t: float) -> Array:
    """``value`` as a finite (d,) float vector, or a ValueError that says what f_l(t) returned."""
    try:
        v = np.asarray(value)
        ok = v.shape == (dim,) and v.dtype.kind in "iuf" and bool(np.all(np.isfinite(v)))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(
            f"leader_force(t) must return a finite real array of shape ({dim},); at t = {t:g} it "
            f"returned {value!r}")
    return v.astype(np.float64)


def _shape_rows(desired: Any) -> tuple[Any, ...]:
    """An EdgeAngleShape's arrays in the order of :class:`~sar_gym.envs.step.Shape`."""
    return (desired.phi0, desired.amplitude, desired.omega, desired.phase, desired.chi0,
            desired.chi_amplitude, desired.chi_phase)


_PER_SYSTEM = ("parents", "order", "m", "inv_m", "lengths", "L_e")  # a Model's batched fields


def _batched_copy(model: Model) -> Model:
    """``model`` with its batched fields copied into arrays of their own."""
    fields = model._asdict()
    for name in _PER_SYSTEM:
        X = np.array(fields[name], order="C")  # the kernel reads C-contiguous arrays
        X.flags.writeable = False
        fields[name] = X
    return Model(**fields)


def _batched(model: Model, num: int) -> Model:
    """``model`` with a leading system axis on its tree, masses and lengths, read-only like the
    record's own arrays (:meth:`SARBatch.set_masses` and :meth:`SARBatch.set_scenario` change
    them)."""
    fields = model._asdict()
    for name in _PER_SYSTEM:
        X = np.array(np.broadcast_to(fields[name], (num, *fields[name].shape)),
                     order="C")  # owns its data, C-contiguous as the kernel reads it
        X.flags.writeable = False
        fields[name] = X
    return Model(**fields)


def _set_row(model: Model, b: int, **values: Any) -> None:
    """Write row b of a batched model's read-only fields (a None value is skipped)."""
    for name, value in values.items():
        if value is None:
            continue
        X = getattr(model, name)
        X.flags.writeable = True
        X[b] = value
        X.flags.writeable = False
