"""Desired edge trajectories Q_e,d(t) and leader forces f_l(t), with exact derivatives.

Both are small picklable callables, vectorised over time: given t of any shape a shape returns
(Rd, Rd_dot, Rd_ddot) = (Q_e,d, Q̇_e,d, Q̈_e,d), each t.shape + (n-1, d), and a force returns f_l,
t.shape + (d,). In space (d = 3, z up) a shape's in-plane angle φ_j turns the rod in the vertical
x-z plane, as in the plane, and its out-of-plane angle χ_j tilts it towards y.

The integrator samples them at its RK4 stage times, so the feed-forward r̈_ej,d of
eq. (proposed_future_control) is exact rather than finite-differenced. The formulas live in the
compiled ``*_at`` functions, which the environments call directly from their compiled step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = ["EdgeAngleShape", "SinusoidalForce", "constant_shape", "flapping"]

Array = NDArray[np.float64]


@njit(cache=True, error_model="numpy")
def edge_angles_at(t, lengths, phi0, amp, omega, phase, Rd, Rd_dot, Rd_ddot):
    """r_ej,d = l_j (cos phi_j, sin phi_j), phi_j = phi0_j + A_j cos(omega t + psi_j), is row j of
    Q_e,d(t): Rd, Rd_dot, Rd_ddot (n-1, 2) receive Q_e,d and its exact derivatives Q̇_e,d, Q̈_e,d."""
    for j in range(lengths.shape[0]):
        c_arg = np.cos(omega * t + phase[j])
        s_arg = np.sin(omega * t + phase[j])
        phi = phi0[j] + amp[j] * c_arg
        phi_dot = -amp[j] * omega * s_arg
        phi_ddot = -amp[j] * omega * omega * c_arg
        c, s = np.cos(phi), np.sin(phi)  # radial (c, s); tangent (-s, c)
        ell = lengths[j]
        Rd[j, 0] = ell * c
        Rd[j, 1] = ell * s
        Rd_dot[j, 0] = -ell * phi_dot * s
        Rd_dot[j, 1] = ell * phi_dot * c
        Rd_ddot[j, 0] = -ell * (phi_ddot * s + phi_dot * phi_dot * c)
        Rd_ddot[j, 1] = ell * (phi_ddot * c - phi_dot * phi_dot * s)


@njit(cache=True, error_model="numpy")
def spatial_angles_at(t, lengths, phi0, amp, omega, phase, chi0, chi_amp, chi_phase, Rd, Rd_dot,
                      Rd_ddot):
    """r_ej,d = l_j (cos χ cos φ, sin χ, cos χ sin φ) with φ_j = φ0_j + A_j cos(ω t + ψ_j) and
    χ_j = χ0_j + B_j cos(ω t + ψ'_j): row j of Q_e,d(t) in space, with its exact derivatives, into
    Rd, Rd_dot, Rd_ddot (n-1, 3). χ = 0 is the planar shape in the x-z plane."""
    for j in range(lengths.shape[0]):
        ca = np.cos(omega * t + phase[j])
        sa = np.sin(omega * t + phase[j])
        cb = np.cos(omega * t + chi_phase[j])
        sb = np.sin(omega * t + chi_phase[j])
        phi = phi0[j] + amp[j] * ca
        p1 = -amp[j] * omega * sa
        p2 = -amp[j] * omega * omega * ca
        chi = chi0[j] + chi_amp[j] * cb
        x1 = -chi_amp[j] * omega * sb
        x2 = -chi_amp[j] * omega * omega * cb
        c1, s1, c2, s2 = np.cos(phi), np.sin(phi), np.cos(chi), np.sin(chi)
        ell = lengths[j]
        Rd[j, 0] = ell * c1 * c2
        Rd[j, 1] = ell * s2
        Rd[j, 2] = ell * s1 * c2
        Rd_dot[j, 0] = ell * (-s1 * c2 * p1 - c1 * s2 * x1)
        Rd_dot[j, 1] = ell * c2 * x1
        Rd_dot[j, 2] = ell * (c1 * c2 * p1 - s1 * s2 * x1)
        w2 = p1 * p1 + x1 * x1
        Rd_ddot[j, 0] = ell * (-c1 * c2 * w2 + 2.0 * s1 * s2 * p1 * x1 - s1 * c2 * p2
                               - c1 * s2 * x2)
        Rd_ddot[j, 1] = ell * (-s2 * x1 * x1 + c2 * x2)
        Rd_ddot[j, 2] = ell * (-s1 * c2 * w2 - 2.0 * c1 * s2 * p1 * x1 + c1 * c2 * p2
                               - s1 * s2 * x2)


@njit(cache=True, error_model="numpy")
def shape_at(t, lengths, phi0, amp, omega, phase, chi0, chi_amp, chi_phase, Rd, Rd_dot, Rd_ddot):
    """Q_e,d(t) and its derivatives in the plane (:func:`edge_angles_at`, d = 2) or in space
    (:func:`spatial_angles_at`, d = 3), by the width of ``Rd``."""
    if Rd.shape[1] == 2:
        edge_angles_at(t, lengths, phi0, amp, omega, phase, Rd, Rd_dot, Rd_ddot)
    else:
        spatial_angles_at(t, lengths, phi0, amp, omega, phase, chi0, chi_amp, chi_phase, Rd,
                          Rd_dot, Rd_ddot)


@njit(cache=True, error_model="numpy")
def sinusoids_at(t, amp, omega, phase, offset, out):
    """f(t) = offset + sum_k amp_k cos(omega_k t + phase_k), written into ``out`` (d,)."""
    for a in range(out.shape[0]):
        out[a] = offset[a]
    for k in range(amp.shape[0]):
        c = np.cos(omega[k] * t + phase[k])
        for a in range(out.shape[0]):
            out[a] += amp[k, a] * c


@njit(cache=True)
def _edge_angles_many(ts, lengths, phi0, amp, omega, phase, chi0, chi_amp, chi_phase, Rd, Rd_dot,
                      Rd_ddot):
    for i in range(ts.shape[0]):
        shape_at(ts[i], lengths, phi0, amp, omega, phase, chi0, chi_amp, chi_phase, Rd[i],
                 Rd_dot[i], Rd_ddot[i])


@njit(cache=True)
def _sinusoids_many(ts, amp, omega, phase, offset, out):
    for i in range(ts.shape[0]):
        sinusoids_at(ts[i], amp, omega, phase, offset, out[i])


def _row(x: ArrayLike, size: int, name: str) -> Array:
    v = np.asarray(x, dtype=float)
    v = np.broadcast_to(v, (size,)).copy() if v.ndim == 0 else v
    if v.shape != (size,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite with shape ({size},), got {v}")
    return v


@dataclass(frozen=True, init=False)
class EdgeAngleShape:
    """r_ej,d(t) = l_j (cos phi_j, sin phi_j), phi_j(t) = phi0_j + A_j cos(omega t + psi_j).

    Every desired edge has its rod's length, so ||r_ej,d|| = l_j as Problem 1 requires. A = 0 gives
    a constant shape; one omega with per-edge phases psi_j gives a travelling wave; the paper's
    five-link "flapping" is :func:`flapping`.

    With ``dim=3`` the rod also leaves the vertical x-z plane by
    chi_j(t) = chi0_j + B_j cos(omega t + psi'_j) (``chi0``, ``chi_amplitude``, ``chi_phase``):
    r_ej,d = l_j (cos chi cos phi, sin chi, cos chi sin phi), z up (:func:`spatial_angles_at`).
    """

    lengths: Array
    phi0: Array
    amplitude: Array
    omega: float
    phase: Array
    dim: int
    chi0: Array
    chi_amplitude: Array
    chi_phase: Array

    def __init__(self, lengths: ArrayLike, phi0: ArrayLike, amplitude: ArrayLike = 0.0,
                 omega: float = 0.0, phase: ArrayLike = 0.0, *, dim: int = 2,
                 chi0: ArrayLike = 0.0, chi_amplitude: ArrayLike = 0.0,
                 chi_phase: ArrayLike = 0.0) -> None:
        ne = np.asarray(lengths).size
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 (the plane) or 3 (space), got {dim!r}")
        rows = {"lengths": lengths, "phi0": phi0, "amplitude": amplitude, "phase": phase,
                "chi0": chi0, "chi_amplitude": chi_amplitude, "chi_phase": chi_phase}
        for name, value in rows.items():
            object.__setattr__(self, name, _row(value, ne, name))
        if dim == 2 and (np.any(self.chi0) or np.any(self.chi_amplitude)):
            raise ValueError("an out-of-plane angle chi needs dim=3")
        object.__setattr__(self, "omega", float(omega))
        object.__setattr__(self, "dim", int(dim))

    @property
    def n_edges(self) -> int:
        return self.lengths.size

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        """(Rd, Rd_dot, Rd_ddot) = (Q_e,d, Q̇_e,d, Q̈_e,d) at t, each t.shape + (n-1, d)."""
        t = np.asarray(t, dtype=float)
        ts = np.ascontiguousarray(t.reshape(-1))
        d = self.dim
        Rd3 = [np.empty((ts.size, self.n_edges, d)) for _ in range(3)]
        _edge_angles_many(ts, self.lengths, self.phi0, self.amplitude, self.omega, self.phase,
                          self.chi0, self.chi_amplitude, self.chi_phase, *Rd3)
        return tuple(X.reshape((*t.shape, self.n_edges, d)) for X in Rd3)


def constant_shape(Rd: ArrayLike) -> EdgeAngleShape:
    """A constant desired shape Q_e,d from desired edge vectors Rd, (n-1, d), d = 2 or 3 (their
    norms become the lengths, as Problem 1's ||r_ej,d|| = l_j asks)."""
    Rd = np.asarray(Rd, dtype=float)
    ell = np.linalg.norm(Rd, axis=-1)
    if Rd.shape[-1] == 2:
        return EdgeAngleShape(ell, np.arctan2(Rd[:, 1], Rd[:, 0]))
    return EdgeAngleShape(ell, np.arctan2(Rd[:, 2], Rd[:, 0]), dim=3,
                          chi0=np.arcsin(np.clip(Rd[:, 1] / ell, -1.0, 1.0)))


def flapping(lengths: ArrayLike) -> EdgeAngleShape:
    """The five-link flapping Q_e,d(t) of Section V-B, theta(t) = 3pi/16 cos(pi t) + pi/16:

    rows (-l cos th, -l sin th), (l cos th, -l sin th), (0, l), (-l cos th, l sin th),
    (l cos th, l sin th); i.e. phi_j = base_j + s_j theta(t) with base = (pi, 0, pi/2, pi, 0)
    and s = (+1, -1, 0, -1, +1).
    """
    base = np.array([np.pi, 0.0, np.pi / 2, np.pi, 0.0])
    sign = np.array([1.0, -1.0, 0.0, -1.0, 1.0])
    return EdgeAngleShape(lengths, base + sign * np.pi / 16, sign * 3 * np.pi / 16, np.pi)


@dataclass(frozen=True, init=False)
class SinusoidalForce:
    """f_l(t) = offset + sum_k amplitude_k cos(omega_k t + phase_k), the leader's open-loop input.

    The paper's two-link f_l = (0, 0.5 cos pi t) and five-link f_l = (0, sin 2 pi t) are one
    component each (sin x = cos(x - pi/2)); ``amplitude = 0`` gives no leader force. A few random
    components make the smooth random forces of the environments.

    Args:
        amplitude: (d,) for one component or (K, d) for K components.
        omega, phase: scalars or (K,).
        offset: (d,), a constant part; zero by default.
    """

    amplitude: Array
    omega: Array
    phase: Array
    offset: Array

    def __init__(self, amplitude: ArrayLike, omega: ArrayLike = 0.0, phase: ArrayLike = 0.0,
                 offset: ArrayLike | None = None) -> None:
        amp = np.atleast_2d(np.asarray(amplitude, dtype=float))
        K, d = amp.shape
        off = np.zeros(d) if offset is None else np.asarray(offset, dtype=float)
        values = {"amplitude": amp, "omega": _row(omega, K, "omega"),
                  "phase": _row(phase, K, "phase"), "offset": _row(off, d, "offset")}
        if not np.all(np.isfinite(amp)):
            raise ValueError(f"amplitude must be finite, got {amp}")
        for name, value in values.items():
            object.__setattr__(self, name, value)

    def __call__(self, t: ArrayLike) -> Array:
        """f_l at t, shape t.shape + (d,)."""
        t = np.asarray(t, dtype=float)
        ts = np.ascontiguousarray(t.reshape(-1))
        out = np.empty((ts.size, self.offset.size))
        _sinusoids_many(ts, self.amplitude, self.omega, self.phase, self.offset, out)
        return out.reshape((*t.shape, self.offset.size))
