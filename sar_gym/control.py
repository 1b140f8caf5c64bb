"""The decentralized leader-follower controller (paper, Section IV).

The edge inputs U (eq. (proposed_future_control)) and the recursive follower law (Section IV-B) are
the kernel's own functions, so the integrator, the environments and these helpers apply one law.
:func:`force_matrix_form` is the paper's matrix form, eq. (proposed_controller), kept separately in
numpy because the two forms are meant to be checked against each other.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sar_gym import kernel
from sar_gym.dynamics import SARSystem
from sar_gym.model import LAW, edge_inputs

__all__ = [
    "decentralized_forces",
    "edge_control",
    "force_matrix_form",
    "force_recursive",
    "projection",
]

Array = NDArray[np.float64]


def projection(Qe: ArrayLike) -> Array:
    """P_j = I - r_ej r_ej^T / l_j^2 for every edge, shape (..., n-1, d, d) (Section IV-C).

    |r_ej|^2 stands for l_j^2 (they are equal on the constraint manifold), so P_j r_ej = 0 exactly.
    """
    Qe = np.asarray(Qe, dtype=float)
    rr = np.sum(Qe**2, axis=-1)[..., None, None]
    eye = np.eye(Qe.shape[-1])
    return eye - Qe[..., :, None] * Qe[..., None, :] / rr


def _per_edge(k: ArrayLike, B: int, ne: int, name: str) -> Array:
    k = np.asarray(k, dtype=float)
    try:
        return np.ascontiguousarray(np.broadcast_to(k, (B, ne)))
    except ValueError:
        raise ValueError(f"{name} must be a scalar or have shape ({ne},), got {k.shape}") from None


def edge_control(
    Qe: ArrayLike,
    Qe_dot: ArrayLike,
    Rd: ArrayLike,
    Rd_dot: ArrayLike,
    Rd_ddot: ArrayLike,
    kc: ArrayLike,
    kv: ArrayLike,
) -> Array:
    """U with u_j = P_j(-k_c e_c,j - k_v e_v,j + r̈_ej,d), eq. (proposed_future_control).

    e_c,j = r_ej - r_ej,d and e_v,j = ṙ_ej - ṙ_ej,d. With a constant desired shape this is
    eq. (final_control_u). Arrays are (n-1, d) or batched (B, n-1, d); gains scalar or per edge.
    The kernel's LAW inputs compute it (:func:`sar_gym.kernel.edge_inputs`).

    Args:
        Qe, Qe_dot: the edge coordinates Q_e = D^T Q and their rates Q̇_e (rows r_ej, ṙ_ej).
        Rd, Rd_dot, Rd_ddot: the desired edge trajectory Q_e,d and its derivatives Q̇_e,d, Q̈_e,d
            at the same time (rows r_ej,d, ṙ_ej,d, r̈_ej,d).
        kc, kv: the gains k_c, k_v.
    """
    arrs = [np.asarray(X, dtype=float) for X in (Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)]
    single = arrs[0].ndim == 2
    shape = np.broadcast_shapes(*(X.shape for X in arrs))
    arrs = [np.broadcast_to(X, shape) for X in arrs]
    # The _b suffix marks an array given a leading batch axis (B, n-1, d).
    Qe_b, Qe_dot_b, Rd_b, Rd_dot_b, Rd_ddot_b = (np.ascontiguousarray(X[None] if single else X)
                                                 for X in arrs)
    B, ne, d = Qe_b.shape
    inputs = edge_inputs(LAW, ne, d, kc=_per_edge(kc, B, ne, "kc"), kv=_per_edge(kv, B, ne, "kv"),
                         Rd=Rd_b[:, None], Rd_dot=Rd_dot_b[:, None], Rd_ddot=Rd_ddot_b[:, None],
                         batch=(B,))
    U = np.empty((B, ne, d))
    lengths = np.sqrt(np.sum(Qe_b[0] ** 2, axis=-1))  # read only by tangential inputs
    kernel.edge_inputs(inputs, Qe_b, Qe_dot_b, lengths, U)
    return U[0] if single else U


def force_matrix_form(system: SARSystem, U: ArrayLike, f_l: ArrayLike) -> Array:
    """F = M(1_n f_l^T / m_1 + G + H^T U), eq. (proposed_controller), in matrix form.

    With each u_j ⊥ r_ej, lambda does not depend on F (Proposition 1), f_1 = f_l + m_1 g e_2, and
    the edge dynamics become Q̈_e = -L_e Lambda Q_e + U (eq. (leader_follower)).
    """
    U = np.asarray(U, dtype=float)
    f_l = np.asarray(f_l, dtype=float)
    ones = np.ones((system.n_nodes, 1))
    inner = ones * f_l[..., None, :] / system.masses[0] + system.G + system.tree.head_matrix.T @ U
    return system.masses[:, None] * inner


def force_recursive(system: SARSystem, U: ArrayLike, f_l: ArrayLike) -> Array:
    """The recursive follower law of Section IV-B, walked from the root:

    f_1 = f_l + m_1 g e_2,  f_i = f̄_i + m_i g e_2,  f̄_i = m_i (f̄_k / m_k + u_j), e_j = (v_k, v_i).
    """
    U = np.asarray(U, dtype=float)
    f_l = np.asarray(f_l, dtype=float)
    single = U.ndim == 2
    U_b = np.ascontiguousarray(U[None] if single else U)  # with a batch axis, (B, n-1, d)
    f_l_b = np.ascontiguousarray(np.broadcast_to(f_l, (U_b.shape[0], U_b.shape[-1])))
    F = np.empty((U_b.shape[0], system.n_nodes, U_b.shape[-1]))
    kernel.recursive_forces(system.model, U_b, f_l_b, F)
    return F[0] if single else F


def decentralized_forces(
    system: SARSystem,
    Q: ArrayLike,
    Qdot: ArrayLike,
    Rd: ArrayLike,
    Rd_dot: ArrayLike,
    Rd_ddot: ArrayLike,
    f_l: ArrayLike,
    kc: ArrayLike,
    kv: ArrayLike,
) -> Array:
    """The paper's feedback law end to end, eq. (feedback_control): state in, F out.

    Q, Qdot are the node positions and velocities; Rd, Rd_dot, Rd_ddot the desired edge trajectory
    Q_e,d and its derivatives; f_l the leader's force; kc, kv the gains. U is
    :func:`edge_control` (eq. (proposed_future_control)) and F :func:`force_recursive`.
    """
    U = edge_control(system.edge_coordinates(Q), system.edge_coordinates(Qdot), Rd, Rd_dot,
                     Rd_ddot, kc, kv)
    return force_recursive(system, U, f_l)
