"""Desired edge trajectories Q_e,d(t) and leader forces f_l(t), with exact derivatives.

All are small picklable callables, vectorised over time: given t of shape (T,) (or a scalar) a
shape returns (Q_e,d, Q̇_e,d, Q̈_e,d), each (T, n-1, 2), and a force returns (T, 2). The integrator
samples them at its RK4 stage times, so the feed-forward r̈_ej,d of eq. (proposed_future_control)
is exact rather than finite-differenced.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["EdgeAngleShape", "SinusoidalForce", "constant_shape", "flapping"]

Array = NDArray[np.float64]


def _row(x: ArrayLike, size: int, name: str) -> Array:
    v = np.asarray(x, dtype=float)
    v = np.broadcast_to(v, (size,)).copy() if v.ndim == 0 else v
    if v.shape != (size,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite with shape ({size},), got {v}")
    return v


@dataclass(frozen=True)
class EdgeAngleShape:
    """r_ej,d(t) = l_j (cos phi_j, sin phi_j), phi_j(t) = phi0_j + A_j cos(omega t + psi_j).

    Every desired edge has its rod's length, so ||r_ej,d|| = l_j as Problem 1 requires. A = 0 gives
    a constant shape; one omega with per-edge phases psi_j gives a travelling wave; the paper's
    five-link "flapping" is :func:`flapping`.
    """

    lengths: Array
    phi0: Array
    amplitude: Array = field(default=None)  # type: ignore[assignment]
    omega: float = 0.0
    phase: Array = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        ne = np.asarray(self.lengths).size
        object.__setattr__(self, "lengths", _row(self.lengths, ne, "lengths"))
        object.__setattr__(self, "phi0", _row(self.phi0, ne, "phi0"))
        for name in ("amplitude", "phase"):
            value = getattr(self, name)
            object.__setattr__(self, name, _row(0.0 if value is None else value, ne, name))

    def angles(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        """(phi, phi_dot, phi_ddot), each of shape t.shape + (n-1,)."""
        arg = self.omega * np.asarray(t, dtype=float)[..., None] + self.phase
        c, s = np.cos(arg), np.sin(arg)
        phi = self.phi0 + self.amplitude * c
        phi_dot = -self.amplitude * self.omega * s
        phi_ddot = -self.amplitude * self.omega**2 * c
        return phi, phi_dot, phi_ddot

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        """(Q_e,d, Q̇_e,d, Q̈_e,d) at t, each of shape t.shape + (n-1, 2)."""
        phi, w, a = self.angles(t)
        ell = self.lengths
        c, s = np.cos(phi), np.sin(phi)  # radial unit vector (c, s); tangent (-s, c)
        r = np.empty((*phi.shape, 2))
        r[..., 0], r[..., 1] = ell * c, ell * s
        lw, lw2 = ell * w, ell * w * w
        r_dot = np.empty_like(r)
        r_dot[..., 0], r_dot[..., 1] = -lw * s, lw * c
        la = ell * a
        r_ddot = np.empty_like(r)
        r_ddot[..., 0], r_ddot[..., 1] = -la * s - lw2 * c, la * c - lw2 * s
        return r, r_dot, r_ddot


def constant_shape(Qe_d: ArrayLike) -> EdgeAngleShape:
    """A constant desired shape from desired edge vectors (their norms become the lengths)."""
    Qe_d = np.asarray(Qe_d, dtype=float)
    return EdgeAngleShape(np.linalg.norm(Qe_d, axis=-1), np.arctan2(Qe_d[:, 1], Qe_d[:, 0]))


def flapping(lengths: ArrayLike) -> EdgeAngleShape:
    """The five-link flapping Q_e,d(t) of Section V-B, theta(t) = 3pi/16 cos(pi t) + pi/16:

    rows (-l cos th, -l sin th), (l cos th, -l sin th), (0, l), (-l cos th, l sin th),
    (l cos th, l sin th); i.e. phi_j = base_j + s_j theta(t) with base = (pi, 0, pi/2, pi, 0)
    and s = (+1, -1, 0, -1, +1).
    """
    base = np.array([np.pi, 0.0, np.pi / 2, np.pi, 0.0])
    sign = np.array([1.0, -1.0, 0.0, -1.0, 1.0])
    return EdgeAngleShape(lengths, base + sign * np.pi / 16, sign * 3 * np.pi / 16, np.pi)


@dataclass(frozen=True)
class SinusoidalForce:
    """f_l(t) = offset + amplitude * cos(omega t + phase), the leader's open-loop input.

    The paper's two-link f_l = (0, 0.5 cos pi t) and five-link f_l = (0, sin 2 pi t) are both of
    this form (sin x = cos(x - pi/2)). ``amplitude = 0`` gives no leader force.
    """

    amplitude: Array
    omega: float = 0.0
    phase: float = 0.0
    offset: Array | None = None

    def __call__(self, t: ArrayLike) -> Array:
        t = np.asarray(t, dtype=float)[..., None]
        amp = np.asarray(self.amplitude, dtype=float)
        off = 0.0 if self.offset is None else np.asarray(self.offset, dtype=float)
        return off + amp * np.cos(self.omega * t + self.phase)
