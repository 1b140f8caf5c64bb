"""Minimal-coordinates (Euler–Lagrange) models, independent of the graph form (Theorem 1).

The paper's Section III-A ("Motivating example", Fig. 1) describes two pendulums on a cart in
minimal coordinates q = [q1, q2, q3]: q1 is the cart's position along the rail (x), q2 and q3 the
angles of the rods l1 and l2 from straight down, positive counter-clockwise. The dynamics are

    M(q) q̈ + C(q, q̇) q̇ + N(q) = τ,

with M(q) printed in the paper. This module writes them out by hand, in plain numpy, so the tests
and ``python -m sar_gym.reproduce`` can check the graph form of ``SARSystem(..., root="rail")``
against them. It also gives the textbook double pendulum, the pinned two-rod chain.

Conventions: masses = (m1, m2, m3) are the cart and the two bobs, lengths = (l1, l2); the cart is
at (q1, 0), bob k at (q1 + l sin q, -l cos q); gravity g acts along -y.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "cart_pendulums_accelerations",
    "cart_pendulums_coordinates",
    "cart_pendulums_generalized_forces",
    "cart_pendulums_mass_matrix",
    "cart_pendulums_nodes",
    "double_pendulum_accelerations",
]

Array = NDArray[np.float64]


def _vec(x: ArrayLike, size: int, name: str) -> Array:
    v = np.asarray(x, dtype=float)
    if v.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {v.shape}")
    return v


def _params(masses: ArrayLike, lengths: ArrayLike) -> tuple[Array, Array]:
    m = _vec(masses, 3, "masses (m1 cart, m2, m3 bobs)")
    ell = _vec(lengths, 2, "lengths (l1, l2)")
    if np.any(m <= 0) or np.any(ell <= 0):
        raise ValueError(f"masses and lengths must be > 0, got {m} and {ell}")
    return m, ell


def cart_pendulums_mass_matrix(q: ArrayLike, masses: ArrayLike, lengths: ArrayLike) -> Array:
    """M(q) of Section III-A, exactly as printed:

        [[m1+m2+m3,      m2 l1 cos q2,  m3 l2 cos q3],
         [m2 l1 cos q2,  m2 l1²,        0           ],
         [m3 l2 cos q3,  0,             m3 l2²      ]]

    The zeros at (2,3)/(3,2) are the sparsity the paper points out; M(q)^-1 is dense.
    """
    q = _vec(q, 3, "q")
    (m1, m2, m3), (l1, l2) = _params(masses, lengths)
    c2, c3 = np.cos(q[1]), np.cos(q[2])
    return np.array([
        [m1 + m2 + m3, m2 * l1 * c2, m3 * l2 * c3],
        [m2 * l1 * c2, m2 * l1**2, 0.0],
        [m3 * l2 * c3, 0.0, m3 * l2**2],
    ])


def cart_pendulums_accelerations(
    q: ArrayLike,
    qdot: ArrayLike,
    masses: ArrayLike,
    lengths: ArrayLike,
    gravity: float,
    tau: ArrayLike | None = None,
) -> Array:
    """q̈ from M(q) q̈ + C(q, q̇) q̇ + N(q) = τ (Section III-A), derived by hand.

    With T = ½ m1 q̇1² + Σ_k ½ m_k (q̇1² + 2 q̇1 l_k cos q_k q̇_k + l_k² q̇_k²) and
    V = -Σ_k m_k g l_k cos q_k (k over the two bobs):

        C(q, q̇) q̇ = (-m2 l1 sin q2 q̇2² - m3 l2 sin q3 q̇3², 0, 0),
        N(q)      = (0, m2 g l1 sin q2, m3 g l2 sin q3).

    tau (3,) is the generalized force (see :func:`cart_pendulums_generalized_forces`); zero by
    default.
    """
    q, qdot = _vec(q, 3, "q"), _vec(qdot, 3, "qdot")
    tau = np.zeros(3) if tau is None else _vec(tau, 3, "tau")
    (_, m2, m3), (l1, l2) = _params(masses, lengths)
    s2, s3 = np.sin(q[1]), np.sin(q[2])
    Cqdot = np.array([-m2 * l1 * s2 * qdot[1] ** 2 - m3 * l2 * s3 * qdot[2] ** 2, 0.0, 0.0])
    N = np.array([0.0, m2 * gravity * l1 * s2, m3 * gravity * l2 * s3])
    return np.linalg.solve(cart_pendulums_mass_matrix(q, masses, lengths), tau - Cqdot - N)


def cart_pendulums_nodes(q: ArrayLike, qdot: ArrayLike, lengths: ArrayLike) -> tuple[Array, Array]:
    """The node coordinates (Q, Q̇), each (3, 2), of the minimal state (q, q̇): the cart (node 0)
    at (q1, 0), bob k at (q1 + l sin q, -l cos q) (Section III-A's over-parameterization)."""
    q, qdot = _vec(q, 3, "q"), _vec(qdot, 3, "qdot")
    ell = _vec(lengths, 2, "lengths (l1, l2)")
    ang, rate = q[1:], qdot[1:]
    Q = np.zeros((3, 2))
    Qdot = np.zeros((3, 2))
    Q[:, 0] = q[0]
    Qdot[:, 0] = qdot[0]
    Q[1:, 0] += ell * np.sin(ang)
    Q[1:, 1] = -ell * np.cos(ang)
    Qdot[1:, 0] += ell * np.cos(ang) * rate
    Qdot[1:, 1] = ell * np.sin(ang) * rate
    return Q, Qdot


def cart_pendulums_coordinates(Q: ArrayLike, Qdot: ArrayLike) -> tuple[Array, Array]:
    """The inverse of :func:`cart_pendulums_nodes`: (q, q̇) from node coordinates (3, 2).

    q_k = atan2(r_x, -r_y) and q̇_k = (r × ṙ) / |r|² for the rod r = bob - cart.
    """
    Q, Qdot = np.asarray(Q, dtype=float), np.asarray(Qdot, dtype=float)
    if Q.shape != (3, 2) or Qdot.shape != (3, 2):
        raise ValueError(f"Q and Qdot must have shape (3, 2), got {Q.shape} and {Qdot.shape}")
    r, rdot = Q[1:] - Q[0], Qdot[1:] - Qdot[0]
    ang = np.arctan2(r[:, 0], -r[:, 1])
    rate = (r[:, 0] * rdot[:, 1] - r[:, 1] * rdot[:, 0]) / np.sum(r**2, axis=1)
    return np.concatenate([[Q[0, 0]], ang]), np.concatenate([[Qdot[0, 0]], rate])


def cart_pendulums_generalized_forces(q: ArrayLike, F: ArrayLike, lengths: ArrayLike) -> Array:
    """τ = Jᵀ F: node forces F (3, 2) through the Jacobian of the node positions w.r.t. q.

    τ1 = Σ_i F_i,x (the cart's vertical force is absorbed by the rail);
    τ_k = l (cos q F_x + sin q F_y) on bob k (its torque about the cart).
    """
    q = _vec(q, 3, "q")
    ell = _vec(lengths, 2, "lengths (l1, l2)")
    F = np.asarray(F, dtype=float)
    if F.shape != (3, 2):
        raise ValueError(f"F must have shape (3, 2), got {F.shape}")
    ang = q[1:]
    bobs = ell * (np.cos(ang) * F[1:, 0] + np.sin(ang) * F[1:, 1])
    return np.concatenate([[F[:, 0].sum()], bobs])


def double_pendulum_accelerations(
    theta: ArrayLike,
    theta_dot: ArrayLike,
    m1: float,
    m2: float,
    l1: float,
    l2: float,
    g: float,
) -> Array:
    """θ̈ of the textbook planar double pendulum, pivot fixed (a pinned two-rod chain).

    θ1, θ2 are the absolute angles of the rods from straight down (counter-clockwise positive);
    m1 on the end of rod l1, m2 on the end of rod l2. With δ = θ1 - θ2 and
    den = 2 m1 + m2 - m2 cos 2δ:

        θ̈1 = [-g (2 m1 + m2) sin θ1 - m2 g sin(θ1 - 2 θ2)
               - 2 sin δ m2 (θ̇2² l2 + θ̇1² l1 cos δ)] / (l1 den)
        θ̈2 = [2 sin δ (θ̇1² l1 (m1 + m2) + g (m1 + m2) cos θ1 + θ̇2² l2 m2 cos δ)] / (l2 den)
    """
    t1, t2 = _vec(theta, 2, "theta")
    w1, w2 = _vec(theta_dot, 2, "theta_dot")
    d = t1 - t2
    den = 2 * m1 + m2 - m2 * np.cos(2 * d)
    a1 = (-g * (2 * m1 + m2) * np.sin(t1) - m2 * g * np.sin(t1 - 2 * t2)
          - 2 * np.sin(d) * m2 * (w2**2 * l2 + w1**2 * l1 * np.cos(d))) / (l1 * den)
    a2 = (2 * np.sin(d) * (w1**2 * l1 * (m1 + m2) + g * (m1 + m2) * np.cos(t1)
                           + w2**2 * l2 * m2 * np.cos(d))) / (l2 * den)
    return np.array([a1, a2])
