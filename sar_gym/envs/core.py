"""The batched environment core shared by :class:`SAREnv` (B = 1) and :class:`SARVectorEnv`.

One compiled step advances B systems over one control period: it maps each action into the edge
inputs U (u_j ⊥ r_ej at every RK4 stage, so Proposition 1 holds), samples the exogenous leader force
f_l(t) at the stage times, integrates with :func:`sar_gym.kernel.integrate_one` (the only physics),
then writes the observation, the reward terms and the diagnostics. The single env and the vector
env call the same function, so they agree to the last bit.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit
from numpy.typing import NDArray

from sar_gym import kernel
from sar_gym.scenarios import Scenario
from sar_gym.trajectories import EdgeAngleShape, SinusoidalForce, edge_angles_at, sinusoids_at

Array = NDArray[np.float64]

TANGENTIAL, PROJECTED = 0, 1
OBS_PER_EDGE = 10  # r/l (2), rdot/l (2), r_d/l (2), rdot_d/l (2), rddot_d/l (2)
# Termination codes: the kernel's (OK, NONFINITE, SINGULAR, DIVERGED) and the env's own.
ANGULAR_SPEED = 4
TERMINATION_REASONS = {
    kernel.NONFINITE: "nonfinite: " + kernel.STATUS_MESSAGES[kernel.NONFINITE],
    kernel.SINGULAR: "singular: " + kernel.STATUS_MESSAGES[kernel.SINGULAR],
    kernel.DIVERGED: "diverged: " + kernel.STATUS_MESSAGES[kernel.DIVERGED],
    ANGULAR_SPEED: "angular_speed: a link spun faster than omega_max",
}
# Columns of SARBatch.stat, per system.
REWARD, TRACKING, VELOCITY, EFFORT, MSE, RESIDUAL, PEAK_OMEGA, SATURATION, FL_X, FL_Y = range(10)
N_STAT = 10
FORCE_COMPONENTS = 3  # sinusoids per leader force (the paper's use one; random ones three)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a task; see :class:`sar_gym.envs.SAREnv` for the meaning."""

    scenario: Scenario
    dt: float
    substeps: int
    u_max: float
    action_mode: int
    w_tracking: float
    w_velocity: float
    w_effort: float
    omega_max: float
    episode_seconds: float


# -- the compiled step -------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def diagnose_one(Q, Qd, t, parents, lengths, shape, shape_omega, weights, omega_max, Rd3, obs,
                 stat, edge_error):
    """Everything the env reports about one state at time t: the observation (clipped to its
    bounds), the reward and its terms (stat[EFFORT] must be set), the edge errors, the rod-length
    residual and the fastest link's angular speed."""
    Rd, Rd_dot, Rd_ddot = Rd3[0], Rd3[1], Rd3[2]
    edge_angles_at(t, lengths, shape[0], shape[1], shape_omega, shape[2], Rd, Rd_dot, Rd_ddot)
    ne = lengths.shape[0]
    w2 = omega_max * omega_max
    track = 0.0
    vel = 0.0
    sq_err = 0.0
    worst = 0.0
    fastest = 0.0
    for j in range(ne):
        i = j + 1
        k = parents[i]
        inv = 1.0 / lengths[j]
        o = OBS_PER_EDGE * j
        rr = 0.0
        ee = 0.0
        vv = 0.0
        for a in range(2):
            r = Q[i, a] - Q[k, a]
            v = Qd[i, a] - Qd[k, a]
            rr += r * r
            ee += (r - Rd[j, a]) ** 2
            vv += v * v
            r, v = r * inv, v * inv
            rd, vd, ad = Rd[j, a] * inv, Rd_dot[j, a] * inv, Rd_ddot[j, a] * inv
            track += (r - rd) ** 2
            vel += (v - vd) ** 2
            obs[o + a] = min(max(r, -1.0), 1.0)
            obs[o + 2 + a] = min(max(v, -omega_max), omega_max)
            obs[o + 4 + a] = min(max(rd, -1.0), 1.0)
            obs[o + 6 + a] = min(max(vd, -omega_max), omega_max)
            obs[o + 8 + a] = min(max(ad, -w2), w2)
        edge_error[j] = np.sqrt(ee)
        sq_err += ee
        worst = max(worst, abs(np.sqrt(rr) - lengths[j]))
        fastest = max(fastest, np.sqrt(vv) * inv)
    stat[TRACKING] = track
    stat[VELOCITY] = vel
    stat[REWARD] = -(weights[0] * track + weights[1] * vel + weights[2] * stat[EFFORT]) / ne
    stat[MSE] = sq_err / ne
    stat[RESIDUAL] = worst
    stat[PEAK_OMEGA] = fastest


@njit(cache=True, error_model="numpy")
def _leader_force_one(t, bank, out):
    """f_l(t) from one system's sinusoids, bank rows [amp_x, amp_y, omega, phase] and a last row
    [offset_x, offset_y, 0, 0]."""
    K = bank.shape[0] - 1
    sinusoids_at(t, bank[:K, 0:2], bank[:K, 2], bank[:K, 3], bank[K, 0:2], out)


def _step_batch_py(Q, Qd, t, actions, mode, substeps, fl_bank, p, fl, bank, shape, parents,
                   order, m, inv_m, lengths, Z, kzero, W, s, rec, F, lam, work, Rd3, obs, stat,
                   edge_error, status):
    """Step every system b (in prange) over one control period of ``substeps`` RK4 steps.

    p = (u_max, h, dt, omega_max, g, w_tracking, w_velocity, w_effort, shape_omega). Returns False,
    changing nothing, if any action is not finite.
    """
    u_max, h, dt, omega_max, g = p[0], p[1], p[2], p[3], p[4]
    B = Q.shape[0]
    ne = lengths.shape[0]
    for v in actions.ravel():
        if not np.isfinite(v):
            return False
    for b in numba.prange(B):
        # Action -> edge inputs, held over the period: s_j n̂_j or P_j w_j (clipped to [-1, 1]).
        effort = 0.0
        clipped = 0
        for j in range(ne):
            for c in range(actions.shape[2]):
                a = actions[b, j, c]
                if a < -1.0 or a > 1.0:
                    clipped += 1
                    a = min(max(a, -1.0), 1.0)
                effort += a * a
                if mode == TANGENTIAL:
                    s[b, j] = u_max * a
                else:
                    W[b, j, c] = u_max * a
        if fl_bank:  # the leader's open-loop force at the RK4 stage times t + k h / 2
            for k in range(fl.shape[1]):
                _leader_force_one(t[b] + 0.5 * h * k, bank[b], fl[b, k])
        status[b] = kernel.integrate_one(
            Q[b], Qd[b], h, substeps, substeps, True, fl[b], Z, Z, Z, kzero, kzero, W[b], s[b],
            parents, order, m, inv_m, lengths, g, rec[b, 0], rec[b, 1], F[b], lam[b],
            work[b])
        if status[b] == kernel.OK:
            t[b] += dt
        stat[b, EFFORT] = effort
        stat[b, SATURATION] = clipped / (ne * actions.shape[2])
        diagnose_one(Q[b], Qd[b], t[b], parents, lengths, shape, p[8], p[5:8], omega_max, Rd3[b],
                     obs[b], stat[b], edge_error[b])
        if fl_bank:
            _leader_force_one(t[b], bank[b], stat[b, FL_X:FL_Y + 1])
        if status[b] == kernel.OK and not stat[b, PEAK_OMEGA] <= omega_max:
            status[b] = ANGULAR_SPEED
    return True


def _renamed(func, name: str):
    """A copy of ``func`` under another name: numba's on-disk cache is keyed by the qualified
    name, so the serial and the parallel compilations of one body need distinct names."""
    copy = types.FunctionType(func.__code__, func.__globals__, name, func.__defaults__)
    copy.__qualname__ = name
    return copy


_step_serial = njit(cache=True, error_model="numpy")(_step_batch_py)
_step_parallel = njit(cache=True, error_model="numpy", parallel=True)(
    _renamed(_step_batch_py, "_step_batch_parallel"))


@njit(cache=True, error_model="numpy")
def _place_one(Q, Qd, t, f_l, p, shape, parents, order, m, inv_m, lengths, F, lam, Rd3, obs,
               stat, edge_error):
    """Diagnostics of a freshly placed system, with the forces of zero edge input (leader force
    and gravity compensation only) and their multipliers; False if J is singular."""
    n = Q.shape[0]
    ne = n - 1
    U = np.zeros((ne, 2))
    kernel.recursive_forces_one(U, f_l, parents, order, m, inv_m, p[4], F)
    Qe = np.empty((ne, 2))
    Qed = np.empty((ne, 2))
    S = np.empty(kernel.solver_size(n, 2))
    kernel.solver_init(parents, inv_m, S)
    Qdd = np.empty((n, 2))
    ok = kernel.accelerations_one(Q, Qd, F, parents, order, inv_m, p[4], Qe, Qed, S, lam, Qdd)
    stat[:] = 0.0
    stat[FL_X] = f_l[0]
    stat[FL_Y] = f_l[1]
    diagnose_one(Q, Qd, t, parents, lengths, shape, p[8], p[5:8], p[3], Rd3, obs, stat, edge_error)
    return ok


def callable_force_samples(force: Callable, t: Array, config: EnvConfig) -> Array:
    """A user's f_l(t) at the RK4 stage times of the coming step, (B, 2 substeps + 1, 2)."""
    h = config.dt / config.substeps
    ts = t[:, None] + 0.5 * h * np.arange(2 * config.substeps + 1)
    out = np.array([[np.asarray(force(float(s)), dtype=float) for s in row] for row in ts])
    if out.shape != (*ts.shape, 2) or not np.all(np.isfinite(out)):
        raise ValueError(f"leader_force(t) must return a finite array of shape (2,), got {out}")
    return out


# -- the batch of systems ------------------------------------------------------------------------
class SARBatch:
    """State and buffers of B environments of one task; no Gymnasium logic lives here.

    After every :meth:`step` or :meth:`set_state`: ``obs`` (B, 10(n-1)) float32, ``stat``
    (B, N_STAT) with the columns named in this module, ``edge_error`` (B, n-1), ``F`` and ``lam``
    (forces and multipliers at the end of the period, index 1 of their second axis) and
    ``status`` (0, or the termination code).

    Args:
        config: the task.
        num: B, the number of systems.
        parallel: step the systems on all cores (numba ``prange``); worth it from ~64 systems.
    """

    def __init__(self, config: EnvConfig, num: int, parallel: bool = False) -> None:
        sc = config.scenario
        system = sc.system
        if system.dim != 2:
            raise ValueError(f"the environments are planar (dim = 2), got dim = {system.dim}")
        if not isinstance(sc.desired, EdgeAngleShape):
            raise ValueError("the environments need an EdgeAngleShape desired trajectory")
        self.config = config
        self.num = num
        n, ne = system.n_nodes, system.n_edges
        self.n_nodes, self.n_edges = n, ne
        self._step = _step_parallel if parallel else _step_serial
        self._consts = (system.tree.parents, system.tree.order, np.array(system.masses),
                        1.0 / system.masses, np.array(system.lengths))
        d = sc.desired
        self._shape = np.stack([d.phi0, d.amplitude, d.phase])
        self._p = np.array([config.u_max, config.dt / config.substeps, config.dt,
                            config.omega_max, system.gravity, config.w_tracking,
                            config.w_velocity, config.w_effort, d.omega])
        S = 2 * config.substeps + 1
        self.Q = np.zeros((num, n, 2))
        self.Qd = np.zeros((num, n, 2))
        self.t = np.zeros(num)
        self.fl = np.zeros((num, S, 2))
        self.bank = np.zeros((num, FORCE_COMPONENTS + 1, 4))  # see _leader_force_one
        self._Z = np.zeros((S, ne, 2))
        self._kzero = np.zeros(ne)
        self._W = np.zeros((num, ne, 2))
        self._s = np.zeros((num, ne))
        self._rec = np.zeros((num, 2, 2, n, 2))
        self.F = np.zeros((num, 2, n, 2))  # forces and multipliers at the start and end of a step
        self.lam = np.zeros((num, 2, ne))
        self._work = np.zeros((num, int(kernel.workspace_size(n, 2))))
        self.Rd3 = np.zeros((num, 3, ne, 2))  # Q_e,d, its rate and acceleration at t
        self.obs = np.zeros((num, OBS_PER_EDGE * ne), dtype=np.float32)
        self.stat = np.zeros((num, N_STAT))
        self.edge_error = np.zeros((num, ne))
        self.status = np.zeros(num, dtype=np.int64)
        self.actions = np.zeros((num, ne, 2 if config.action_mode == PROJECTED else 1))
        self._action_views: dict[tuple[int, ...], Array] = {}

    @property
    def Rd(self) -> Array:
        """Q_e,d(t) of every system, (B, n-1, 2)."""
        return self.Rd3[:, 0]

    # -- state ---------------------------------------------------------------------------------
    def set_leader_force(self, b: int, force: SinusoidalForce) -> None:
        """Give system b the leader force ``force`` (at most FORCE_COMPONENTS sinusoids)."""
        k = force.amplitude.shape[0]
        if k > FORCE_COMPONENTS:
            raise ValueError(f"a leader force may have at most {FORCE_COMPONENTS} sinusoids")
        self.bank[b] = 0.0
        self.bank[b, :k, 0:2] = force.amplitude
        self.bank[b, :k, 2] = force.omega
        self.bank[b, :k, 3] = force.phase
        self.bank[b, -1, 0:2] = force.offset

    def set_state(self, b: int, Q: Array, Qd: Array, t: float = 0.0,
                  f_l: Array | None = None) -> None:
        """Place system b at (Q, Q̇) at time t and compute its diagnostics (f_l: the leader force
        now, if it is not the system's sinusoids)."""
        self.Q[b] = Q
        self.Qd[b] = Qd
        self.t[b] = t
        f = self.leader_force_at(b, t) if f_l is None else np.asarray(f_l, dtype=float)
        ok = _place_one(self.Q[b], self.Qd[b], float(t), f, self._p, self._shape,
                        *self._consts, self.F[b, 1], self.lam[b, 1], self.Rd3[b], self.obs[b],
                        self.stat[b], self.edge_error[b])
        self.status[b] = kernel.OK if ok else kernel.SINGULAR

    def leader_force_at(self, b: int, t: float) -> Array:
        out = np.empty(2)
        _leader_force_one(float(t), self.bank[b], out)
        return out

    # -- dynamics --------------------------------------------------------------------------------
    def apply(self, actions: Array, shape: tuple[int, ...], leader_force=None) -> None:
        """Validate ``actions`` against ``shape`` (the env's action shape, with the batch axis for
        a vector env) and step; ``leader_force`` is a user callable t -> f_l(t), or None for the
        systems' own sinusoids."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != shape:
            raise ValueError(f"action must have shape {shape}, got {a.shape}")
        view = self._action_views.get(shape)
        if view is None:
            view = self._action_views[shape] = self.actions.reshape(shape)
        np.copyto(view, a)
        fl = None
        if callable(leader_force):
            fl = callable_force_samples(leader_force, self.t, self.config)
        self.step(self.actions, fl)  # raises ValueError on a non-finite action
        if fl is not None:
            self.stat[:, FL_X:FL_Y + 1] = fl[:, -1]

    def step(self, actions: Array, fl: Array | None = None) -> None:
        """Advance all systems one control period under ``actions`` (B, n-1, 1 or 2), clipped to
        [-1, 1]. ``fl`` gives a user-supplied f_l at the stage times (B, S, 2); by default each
        system's sinusoids are evaluated in the compiled step.

        Raises:
            ValueError: if an action is not finite (then nothing is changed).
        """
        c = self.config
        bank_mode = fl is None
        if not bank_mode:
            self.fl[:] = fl
        ok = self._step(self.Q, self.Qd, self.t, actions, c.action_mode, c.substeps, bank_mode,
                        self._p, self.fl, self.bank, self._shape, *self._consts, self._Z,
                        self._kzero, self._W, self._s, self._rec, self.F, self.lam, self._work,
                        self.Rd3, self.obs, self.stat, self.edge_error, self.status)
        if not ok:
            raise ValueError(f"actions must be finite, got {actions.reshape(self.num, -1)}")
