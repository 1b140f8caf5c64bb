"""Independent re-implementation of "the way the paper's authors simulate it".

This module is a deliberately plain baseline used by ``benchmarks/simulate.py``: a
numpy right-hand side written line by line from the equations of the paper
(Sections III-V), integrated with ``scipy.integrate.solve_ivp`` (DOP853,
``rtol = atol = 1e-10``).  It shares no numerical code with ``sar_gym``; only
the scenario *data* (tree, masses, lengths, gravity, gains, desired edge
trajectory, leader force) is read from a ``sar_gym.scenarios`` object, so that
both simulators solve exactly the same problem.

Equations used at every right-hand-side call (paper numbering):

* edge coordinates, eq. (Qe):            ``Q_e = D^T Q``
* node-weighted edge Laplacian (Def. 4): ``L_e = D^T M^-1 D``
* ``J = L_e (Hadamard) Q_e Q_e^T``, inverted densely with ``np.linalg.inv``
* Lagrange multipliers, eq. (Lambda):
  ``lambda = J^-1 diag(D^T M^-1 F Q_e^T + Q̇_e Q̇_e^T)``
* follower control, eq. (proposed_future_control):
  ``u_j = P_j (-k_c e_cj - k_v e_vj + r̈_ej,d)``, ``P_j = I - r_ej r_ej^T / l_j^2``
* control force, eq. (proposed_controller):
  ``F = M (1 f_l^T / m_1 + G + H^T U)``
* node dynamics, Theorem 1, eq. (consensus):
  ``Qddot = -M^-1 D Lambda D^T Q + M^-1 F - G``

The state is ``(Q, Qdot)`` flattened (row-major), exactly as a first-order
system would be handed to a generic ODE solver.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

FloatArray = NDArray[np.float64]

__all__ = [
    "AuthorsModel",
    "authors_model",
    "authors_rhs",
    "edge_errors",
    "simulate_authors",
]


class AuthorsModel:
    """Constant matrices of a SAR system, taken from a ``sar_gym`` scenario.

    Attributes:
        n: number of nodes (particles); node 0 is the root / leader.
        d: spatial dimension (2 in the paper).
        D: incidence matrix ``D(G)`` (n, n-1), Definition 2.
        H: head matrix ``H(G)`` (n-1, n), Lemma 4 (``H D = I``).
        masses: particle masses ``m_i`` (n,).
        lengths: rod lengths ``l_j`` (n-1,).
        M: mass matrix ``diag(m)`` (n, n).
        Minv: ``M^-1``.
        G: generalized gravity ``[0_n, g 1_n]`` (n, d), Section III-D.
        L_e: node-weighted edge Laplacian ``D^T M^-1 D`` (n-1, n-1).
        kc, kv: controller gains ``k_c``, ``k_v``.
        desired: ``t -> (Rd, Rd_dot, Rd_ddot)``, i.e. Q_e,d(t) and its derivatives.
        leader_force: ``t -> f_l(t)``.
    """

    def __init__(self, sc: Any) -> None:
        """Read the scenario data (not the numerics) from ``sc``.

        Args:
            sc: a scenario from ``sar_gym.scenarios`` (``sc.system``,
                ``sc.kc``, ``sc.kv``, ``sc.desired``, ``sc.leader_force``,
                ``sc.Q0``, ``sc.Qdot0``).
        """
        system = sc.system
        tree = system.tree
        self.D: FloatArray = np.asarray(tree.incidence, dtype=np.float64)
        self.H: FloatArray = np.asarray(tree.head_matrix, dtype=np.float64)
        self.n: int = self.D.shape[0]
        self.d: int = int(system.dim)
        if self.d < 2:
            raise ValueError(
                "the paper's gravity matrix G = [0_n, g 1_n] needs dim >= 2"
            )
        self.masses: FloatArray = np.asarray(system.masses, dtype=np.float64)
        self.lengths: FloatArray = np.broadcast_to(
            np.asarray(system.lengths, dtype=np.float64), (self.D.shape[1],)
        ).copy()
        self.M: FloatArray = np.diag(self.masses)
        self.Minv: FloatArray = np.diag(1.0 / self.masses)
        self.G: FloatArray = np.zeros((self.n, self.d))
        self.G[:, 1] = float(system.gravity)  # [0_n, g 1_n]: gravity acts along -y
        self.L_e: FloatArray = self.D.T @ self.Minv @ self.D
        self.kc: float = float(sc.kc)
        self.kv: float = float(sc.kv)
        self.desired: Callable[[float], tuple[Any, Any, Any]] = sc.desired
        self.leader_force: Callable[[float], Any] = sc.leader_force
        self.Q0: FloatArray = np.asarray(sc.Q0, dtype=np.float64).reshape(
            self.n, self.d
        )
        self.Qdot0: FloatArray = np.asarray(sc.Qdot0, dtype=np.float64).reshape(
            self.n, self.d
        )


def authors_model(sc: Any) -> AuthorsModel:
    """Build the constant matrices of the paper's model for scenario ``sc``."""
    return AuthorsModel(sc)


def authors_rhs(
    t: float, y: FloatArray, model: AuthorsModel, controlled: bool = True
) -> FloatArray:
    """First-order right-hand side ``d/dt (Q, Qdot)`` written from the paper.

    Args:
        t: time.
        y: flattened state ``(Q, Qdot)``, length ``2 n d``.
        model: constant matrices, see :class:`AuthorsModel`.
        controlled: if False, ``F = 0`` (passive system under gravity).

    Returns:
        ``(Qdot, Qddot)`` flattened, with ``Qddot`` from Theorem 1, eq. (consensus).
    """
    n, d = model.n, model.d
    D, M, Minv, G = model.D, model.M, model.Minv, model.G
    Q = y[: n * d].reshape(n, d)
    Qdot = y[n * d :].reshape(n, d)

    # eq. (Qe): edge coordinates and their velocities.
    Qe = D.T @ Q
    Qe_dot = D.T @ Qdot

    if controlled:
        # Decentralized follower control, eq. (proposed_future_control):
        # u_j = P_j(-k_c e_cj - k_v e_vj + r̈_ej,d), P_j = I - r_ej r_ej^T / l_j^2.
        Rd, Rd_dot, Rd_ddot = model.desired(t)
        e_c = Qe - np.asarray(Rd)
        e_v = Qe_dot - np.asarray(Rd_dot)
        w = -model.kc * e_c - model.kv * e_v + np.asarray(Rd_ddot)
        P = (
            np.eye(d)[None, :, :]
            - Qe[:, :, None] * Qe[:, None, :] / (model.lengths**2)[:, None, None]
        )
        U = np.einsum("jab,jb->ja", P, w)
        # eq. (proposed_controller): F = M(1 f_l^T / m_1 + G + H^T U).
        f_l = np.asarray(model.leader_force(t), dtype=np.float64).reshape(d)
        F = M @ (np.ones((n, 1)) @ f_l[None, :] / model.masses[0] + G + model.H.T @ U)
    else:
        F = np.zeros((n, d))

    # eq. (Lambda): lambda = J^-1 diag(D^T M^-1 F Q_e^T + Q̇_e Q̇_e^T),
    # J = L_e o Q_e Q_e^T, with the dense inverse of J, as written in the paper.
    J = model.L_e * (Qe @ Qe.T)
    rhs = np.diag(D.T @ Minv @ F @ Qe.T + Qe_dot @ Qe_dot.T)
    lam = np.linalg.inv(J) @ rhs

    # Theorem 1, eq. (consensus): Qddot = -M^-1 D Lambda D^T Q + M^-1 F - G.
    Qddot = -Minv @ D @ np.diag(lam) @ D.T @ Q + Minv @ F - G
    return np.concatenate((Qdot.reshape(-1), Qddot.reshape(-1)))


def simulate_authors(
    sc: Any,
    duration: float,
    dt: float,
    controlled: bool = True,
    rtol: float = 1e-10,
    atol: float = 1e-10,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Simulate scenario ``sc`` the way the authors would: DOP853 on eq. (consensus).

    Args:
        sc: a ``sar_gym.scenarios`` scenario.
        duration: final time (s).
        dt: output sampling period; samples at ``t_k = k dt``,
            ``k = 0 .. round(duration / dt)``.
        controlled: apply the paper's controller (True) or ``F = 0``.
        rtol: relative tolerance of ``solve_ivp``.
        atol: absolute tolerance of ``solve_ivp``.

    Returns:
        ``(t, Q, Qdot)`` with ``t`` (T,), ``Q`` and ``Qdot`` (T, n, d).
    """
    model = AuthorsModel(sc)
    n, d = model.n, model.d
    steps = round(duration / dt)
    t_eval = np.arange(steps + 1, dtype=np.float64) * dt
    y0 = np.concatenate((model.Q0.reshape(-1), model.Qdot0.reshape(-1)))
    sol = solve_ivp(
        authors_rhs,
        (0.0, float(t_eval[-1])),
        y0,
        method="DOP853",
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
        args=(model, controlled),
    )
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    Y = sol.y.T
    Q = Y[:, : n * d].reshape(-1, n, d)
    Qdot = Y[:, n * d :].reshape(-1, n, d)
    return sol.t, Q, Qdot


def edge_errors(sc: Any, t: FloatArray, Q: FloatArray) -> FloatArray:
    """Edge tracking errors ``|r_ej(t) - r_ej,d(t)|`` (T, n-1) of a trajectory."""
    D = np.asarray(sc.system.tree.incidence, dtype=np.float64)
    Qe = np.einsum("ij,tid->tjd", D, Q)
    Rd = np.stack([np.asarray(sc.desired(float(tk))[0]) for tk in t])
    return np.linalg.norm(Qe - Rd, axis=-1)
