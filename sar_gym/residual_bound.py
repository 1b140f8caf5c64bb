"""The residual vector field of the edge error dynamics and its bound (paper, Section IV,
"Upperbound of the residual vector field").

With the controller of eq. (feedback_control) the j-th edge's error dynamics read

    ė_c,j = e_v,j,    ė_v,j = -k_c P_j e_c,j - k_v P_j e_v,j + X_j,

    X_j := -Q_e^T Λ L_e(G) e_j  ∈ R^d,   Λ = diag(λ),  L_e = D^T M^-1 D,

and eq. (bound) claims, for some β₂ > 0,

    ||X_j||_2 <= β₂ / σ(J) · Σ_j ||e_v,j||²,   σ(J) the smallest eigenvalue of J = L_e ⊙ Q_e Q_e^T,

with e_v,j = ṙ_ej - ṙ_ej,d. The functions here are pure array code: :func:`residual_field`
evaluates X_j, :func:`bound_series` the two sides of eq. (bound) along a simulated
:class:`~sar_gym.simulate.Trajectory`, and :func:`smallest_beta2` the smallest β₂ for which the
bound holds at every sample of that run.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from sar_gym.dynamics import SARSystem
    from sar_gym.simulate import Trajectory

__all__ = ["FLOOR", "BoundSeries", "bound_series", "residual_field", "smallest_beta2",
           "velocity_error_energy"]

Array = NDArray[np.float64]

FLOOR: float = 1e-12
"""Samples whose Σ_j ||e_v,j||² is at most FLOOR times its largest value along the run are left
out of the supremum that defines β₂ (at t = 0 the robot is at rest and both sides of eq. (bound)
vanish, so their ratio is 0/0)."""


def residual_field(system: SARSystem, Q: ArrayLike, lam: ArrayLike) -> Array:
    """X_j = -Q_e^T Λ L_e(G) e_j for every edge j (Section IV, the error dynamics before
    eq. (bound)).

    Row j of the result is X_j = -Σ_k λ_k (L_e)_kj r_ek, i.e. the j-th row of -L_e^T Λ Q_e
    (L_e is symmetric, so this is also the rod-force term of Corollary 1, eq. (edge)).

    Args:
        system: the :class:`~sar_gym.dynamics.SARSystem` (gives Q_e = D^T Q and L_e).
        Q: node positions, (n, d) or (T, n, d).
        lam: the multipliers λ of eq. (Lambda), (n-1,) or (T, n-1).

    Returns:
        X, (n-1, d) or (T, n-1, d): row j is X_j.
    """
    Qe = np.asarray(system.edge_coordinates(Q), dtype=float)
    lam = np.asarray(lam, dtype=float)
    if lam.shape != Qe.shape[:-1]:
        raise ValueError(f"lam must have shape {Qe.shape[:-1]} for Q of shape "
                         f"{np.shape(Q)}, got {lam.shape}")
    return -np.einsum("kj,...k,...kd->...jd", system.L_e, lam, Qe)


def velocity_error_energy(Qe_dot: ArrayLike, Qe_dot_desired: ArrayLike) -> Array:
    """Σ_j ||e_v,j||² with e_v,j = ṙ_ej - ṙ_ej,d (Section IV), the right-hand factor of
    eq. (bound); equal to Tr(Q̇_e Q̇_e^T) when Q̇_e,d = 0. Inputs (..., n-1, d); output (...)."""
    Ev = np.asarray(Qe_dot, dtype=float) - np.asarray(Qe_dot_desired, dtype=float)
    return np.einsum("...jd,...jd->...", Ev, Ev)


class BoundSeries(NamedTuple):
    """Both sides of eq. (bound) along a run, sampled at ``t``.

    Attributes:
        t: (T,) sample times.
        X_norm: (T, n-1) ||X_j(t)||_2.
        sigma: (T,) σ(J(t)).
        ev_sq: (T,) Σ_j ||e_v,j(t)||².
        ratio: (T,) max_j ||X_j|| σ(J) / Σ_j ||e_v,j||², NaN at the samples below the floor.
        beta2: the smallest β₂ for which eq. (bound) holds at every counted sample,
            sup of ``ratio``.
        k_max: index of the sample where the supremum is attained (the bound is tight there).
        bound: (T,) the right-hand side β₂ / σ(J) · Σ_j ||e_v,j||².
    """

    t: Array
    X_norm: Array
    sigma: Array
    ev_sq: Array
    ratio: Array
    beta2: float
    k_max: int
    bound: Array

    @property
    def t_at_max(self) -> float:
        """The time at which the bound is tight."""
        return float(self.t[self.k_max])


def bound_series(traj: Trajectory, floor: float = FLOOR) -> BoundSeries:
    """The two sides of eq. (bound) along ``traj`` and the smallest β₂ that makes it hold.

    X_j comes from :func:`residual_field` with the run's recorded λ; e_v,j = ṙ_ej - ṙ_ej,d uses
    the desired edge rates ``traj.scenario.desired(traj.t)[1]``. β₂ is the supremum, over the
    samples whose Σ_j ||e_v,j||² exceeds ``floor`` times its maximum, of
    max_j ||X_j|| σ(J) / Σ_j ||e_v,j||².

    Raises:
        ValueError: if Σ_j ||e_v,j||² is zero along the whole run (no sample to bound).
    """
    system = traj.scenario.system
    X_norm = np.linalg.norm(residual_field(system, traj.Q, traj.lam), axis=-1)
    sigma = np.atleast_1d(system.min_eig_J(traj.Q))
    ev_sq = velocity_error_energy(traj.Qe_dot, traj.scenario.desired(traj.t)[1])
    top = float(np.max(ev_sq)) if ev_sq.size else 0.0
    if not top > 0:
        raise ValueError("sum_j |e_v,j|^2 vanishes along the whole run: eq. (bound) has nothing "
                         "to bound")
    counted = ev_sq > floor * top
    ratio = np.full(ev_sq.shape, np.nan)
    ratio[counted] = X_norm[counted].max(axis=-1) * sigma[counted] / ev_sq[counted]
    k_max = int(np.nanargmax(ratio))
    beta2 = float(ratio[k_max])
    return BoundSeries(t=np.asarray(traj.t, dtype=float), X_norm=X_norm, sigma=sigma,
                       ev_sq=ev_sq, ratio=ratio, beta2=beta2, k_max=k_max,
                       bound=beta2 / sigma * ev_sq)


def smallest_beta2(traj: Trajectory, floor: float = FLOOR) -> tuple[float, float]:
    """(β₂, t): the smallest β₂ for which eq. (bound), ||X_j|| <= β₂/σ(J) Σ_j ||e_v,j||², holds
    for every edge j at every sample of ``traj`` (samples with Σ_j ||e_v,j||² below ``floor``
    relative to its maximum left out), and the time at which it is attained. See
    :func:`bound_series` for the series themselves."""
    s = bound_series(traj, floor)
    return s.beta2, s.t_at_max
