"""Closed-loop simulation of a scenario: :func:`simulate` -> :class:`Trajectory`.

The paper's controller is evaluated inside the integrator at every RK4 stage, as the
continuous-time law of Section IV; after every step the state is projected back onto the rod
constraints (see ``project_one`` in sar_gym/_native/integrate.hpp).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sar_gym import kernel
from sar_gym.model import LAW, PASSIVE, Trace, edge_inputs, exogenous
from sar_gym.scenarios import Scenario

__all__ = ["SimulationError", "Trajectory", "simulate", "stage_inputs"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Trajectory:
    """Samples of a run at t_k = k dt.

    Attributes:
        t: (T,) sample times.
        Q, Qdot: (T, n, d) node positions and velocities.
        Qe, Qe_dot: (T, n-1, d) edge coordinates D^T Q and their rates.
        Qe_desired: (T, n-1, d) the desired edge coordinates Q_e,d(t) (``Rd`` elsewhere).
        F: (T, n, d) the applied forces; lam: (T, n-1) the multipliers of eq. (Lambda).
        edge_error: (T, n-1) |r_ej - r_ej,d|.
        leader_force: (T, d) f_l(t).
        scenario: the scenario that was run.
    """

    t: Array
    Q: Array
    Qdot: Array
    Qe: Array
    Qe_dot: Array
    Qe_desired: Array
    F: Array
    lam: Array
    edge_error: Array
    leader_force: Array
    scenario: Scenario

    def at(self, time: float) -> int:
        """Index of the sample nearest to ``time``."""
        return int(np.argmin(np.abs(self.t - time)))


class SimulationError(RuntimeError):
    """The integration failed (non-finite state or singular J); ``.trajectory`` holds the samples
    up to the failure."""

    def __init__(self, message: str, trajectory: Trajectory) -> None:
        super().__init__(message)
        self.trajectory = trajectory


def stage_inputs(scenario: Scenario, t0: float, h: float, n_steps: int):
    """The exogenous inputs at the RK4 stage times t0 + k h/2, k = 0..2 n_steps.

    Returns (f_l, Rd, Rd_dot, Rd_ddot), i.e. f_l and (Q_e,d, Q̇_e,d, Q̈_e,d), with shapes (S, d) and
    (S, n-1, d), S = 2 n_steps + 1.
    """
    ts = t0 + 0.5 * h * np.arange(2 * n_steps + 1)
    Rd, Rd_dot, Rd_ddot = scenario.desired(ts)
    return scenario.leader_force(ts), Rd, Rd_dot, Rd_ddot


def simulate(
    scenario: Scenario,
    duration: float,
    dt: float,
    *,
    substeps: int = 1,
    controlled: bool = True,
) -> Trajectory:
    """Integrate ``scenario`` for ``duration`` seconds and sample every ``dt``.

    Args:
        scenario: the system, task, gains and initial state.
        duration: seconds to simulate; must be a whole number of ``dt``.
        dt: the sampling period; the RK4 step is ``dt / substeps``.
        substeps: RK4 steps per sample.
        controlled: True applies the decentralized controller of eq. (feedback_control) with the
            scenario's f_l(t); False leaves the system passive (F = 0, gravity only).

    Raises:
        ValueError: on a bad duration, dt or substeps.
        SimulationError: if the state becomes non-finite or J singular (with the partial run).
    """
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt}")
    if not (np.isfinite(duration) and duration >= 0):
        raise ValueError(f"duration must be finite and >= 0, got {duration}")
    n_samples = round(duration / dt)
    if abs(n_samples * dt - duration) > 1e-9 * max(1.0, duration):
        raise ValueError(f"duration {duration} is not a whole number of dt = {dt}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps}")
    system = scenario.system
    n, d, ne = system.n_nodes, system.dim, system.n_edges
    h = dt / substeps
    n_steps = n_samples * substeps
    f_l, Rd, Rd_dot, Rd_ddot = stage_inputs(scenario, 0.0, h, n_steps)

    Q = np.array(scenario.Q0, dtype=float)[None].copy()
    Qdot = np.array(scenario.Qdot0, dtype=float)[None].copy()
    R = n_samples + 1
    trace = Trace(*(np.full((1, R, n, d), np.nan) for _ in range(3)), np.full((1, R, ne), np.nan))
    status = np.zeros(1, dtype=np.int64)
    mode = LAW if controlled else PASSIVE
    inputs = edge_inputs(mode, ne, d, kc=scenario.kc, kv=scenario.kv, Rd=Rd[None],
                         Rd_dot=Rd_dot[None], Rd_ddot=Rd_ddot[None], batch=(1,))
    model = system.model  # the controller compensates the true model here
    kernel.integrate(model, model, inputs, exogenous(f_l[None], n), Q, Qdot, h, n_steps, substeps,
                     trace, status)
    filled = int(np.sum(np.isfinite(trace.lam[0, :, 0])))
    every = 2 * substeps  # stage samples at the recorded times t_k = k dt
    if not controlled:
        f_l = np.zeros_like(f_l)  # a passive system feels no leader force
    traj = _trajectory(scenario, dt, *(X[0, :filled] for X in trace), Rd[::every][:filled],
                       f_l[::every][:filled])
    if status[0] != kernel.OK:
        raise SimulationError(
            f"simulation of {scenario.name} failed at t = {traj.t[-1] if filled else 0.0:.4f} s: "
            f"{kernel.STATUS_MESSAGES[int(status[0])]}",
            traj,
        )
    return traj


def _trajectory(scenario: Scenario, dt: float, Q: Array, Qdot: Array, F: Array, lam: Array,
                Rd: Array, f_l: Array) -> Trajectory:
    """The :class:`Trajectory` of recorded samples: Q, Qdot, F (T, n, d), lam (T, n-1) and the
    desired edge coordinates Rd = Q_e,d(t_k) (T, n-1, d), stored as ``Qe_desired``."""
    tree = scenario.system.tree
    Qe, Qe_dot = tree.edge_coordinates(Q), tree.edge_coordinates(Qdot)
    return Trajectory(
        t=dt * np.arange(len(Q)), Q=Q, Qdot=Qdot, Qe=Qe, Qe_dot=Qe_dot, Qe_desired=Rd, F=F,
        lam=lam, edge_error=np.linalg.norm(Qe - Rd, axis=-1), leader_force=f_l,
        scenario=scenario,
    )
