"""Desired edge trajectories Q_e,d(t) and leader forces f_l(t), with exact derivatives.

Both are small picklable callables, vectorised over time: given t of any shape a shape returns
(Rd, Rd_dot, Rd_ddot) = (Q_e,d, Q̇_e,d, Q̈_e,d), each t.shape + (n-1, d), and a force returns f_l,
t.shape + (d,). In space (d = 3, z up) a shape's in-plane angle φ_j turns the rod in the vertical
x-z plane, as in the plane, and its out-of-plane angle χ_j tilts it towards y.

The integrator samples them at its RK4 stage times, so the feed-forward r̈_ej,d of
eq. (proposed_future_control) is exact rather than finite-differenced. The formulas live in the
compiled ``*_at`` functions of ``sar_gym/_native/trajectories.hpp`` (``edge_angles_at`` in the
plane, ``spatial_angles_at`` in space, ``shape_at`` choosing by d, ``sinusoids_at``), which the
compiled env step calls directly and the callables here call over many times at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sar_gym.kernel import _core

__all__ = ["EdgeAngleShape", "SinusoidalForce", "constant_shape", "flapping"]

Array = NDArray[np.float64]


def _row(x: ArrayLike, size: int, name: str) -> Array:
    v = np.asarray(x, dtype=float)
    v = np.broadcast_to(v, (size,)).copy() if v.ndim == 0 else np.ascontiguousarray(v)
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
        _core.shape_many(ts, self.lengths, self.phi0, self.amplitude, self.omega, self.phase,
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
        amp = np.ascontiguousarray(np.atleast_2d(np.asarray(amplitude, dtype=float)))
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
        _core.sinusoids_many(ts, self.amplitude, self.omega, self.phase, self.offset, out)
        return out.reshape((*t.shape, self.offset.size))
