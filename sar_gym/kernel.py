"""The one physics kernel: C++ compiled ahead of time (``sar_gym._core``), reading whole records.

Everything that moves a SAR system goes through here: :class:`~sar_gym.dynamics.SARSystem`,
:func:`~sar_gym.simulate.simulate`, the environments and the baseline controller. A system is a
:class:`~sar_gym.model.Model` record and its inputs an :class:`~sar_gym.model.EdgeInputs` record;
the plant and the controller each take a model. Arrays are unbatched inside the ``_one``
functions; the batched entry points loop over a leading axis so that one implementation serves a
single system and a vector of systems.

Notation (paper, Sections II-IV; docs/api/glossary.md): node coordinates Q (n, d) and velocities
Qdot, edge coordinates Qe = D^T Q (n-1, d) and Qe_dot, edge j = (parents[j+1], j+1) with head
j+1, multipliers lam (λ), J = L_e ⊙ Q_e Q_e^T. Every solve with J goes through :func:`factor`
and :func:`solve`: a dense Cholesky for small trees, the O(n) tree elimination of
:func:`tree_factor` and :func:`tree_solve` beyond ``DENSE_MAX_EDGES`` rods. The last coordinate
axis points up, so gravity is -g e_d.

A constrained root (``Model.root``: pinned, or on a rail along x) has infinite mass along its
constrained axes: its inverse mass is M_0^-1 = P_root / m_0, P_root the projection onto its free
axes. Theorem 1 keeps its form with this M^-1 (J = D^T M^-1 D ⊙ Q_e Q_e^T generalises to
J_jk = Σ_i D_ij D_ik r_jᵀ M_i^-1 r_k), and the rail's or pin's reaction is the force that the
infinite mass absorbs. Such a tree is always solved by the O(n) tree elimination, where only the
root's articulated inverse mass changes (``root_inverse`` in solve.hpp).

The kernel is the C++ of ``sar_gym/_native`` (``solve.hpp``: the solves with J; ``integrate.hpp``:
Theorem 1, the force structure and the projected RK4, which on a planar free tree moved by
internal forces alone also restores the angular momentum after every step; ``step.hpp``: the
env step; ``trajectories.hpp``), built at install time by scikit-build-core with nanobind into
the extension ``sar_gym._core``, so that a fresh process steps at once instead of compiling for a
minute. It
mirrors the former numba kernel function by function (same names, same order of operations), and
this module keeps its entry points as thin wrappers. Its arithmetic differs from numba's in the
last bits only (no FMA contraction on a generic x86-64 target, another libm): the rollouts of
``tests/data/native_reference.npz``, recorded from the numba kernel, agree to 1e-10 and single
transitions to 1e-13 (``tests/test_native_reference.py``).

Each entry point checks its records (dtype, C-contiguity, shapes, writeable outputs) and raises a
ValueError on a wrong one; arrays the kernel only reads are made contiguous float64 here first.

Status codes returned per system: ``OK`` (0), ``NONFINITE`` (1, the state or a force became NaN or
inf), ``SINGULAR`` (2, J was not positive definite: a rod of zero length) and ``DIVERGED`` (3, the
projection onto the rod constraints did not converge).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from sar_gym.model import (
    DENSE_MAX_EDGES,
    JOINT_TORQUE,
    LAW,
    PASSIVE,
    PROJECTED,
    ROOT_FREE,
    ROOT_PINNED,
    ROOT_RAIL,
    TANGENTIAL,
)

try:
    _core = importlib.import_module("sar_gym._core")
except ImportError as e:  # an uninstalled checkout, or a build for another Python
    raise ImportError(
        "sar_gym's compiled physics kernel (the extension sar_gym._core) is missing or does not "
        f"load ({e}). Build it by installing the package from its checkout: `pip install -e .` "
        "(needs a C++17 compiler; scikit-build-core and nanobind are fetched as build "
        "requirements).") from e

__all__ = ["DIVERGED", "NONFINITE", "OK", "SINGULAR", "STATUS_MESSAGES", "accelerations", "bind",
           "edge_inputs", "integrate", "joint_forces", "recursive_forces", "solver_size",
           "tree_factor", "tree_solve", "workspace_size"]

OK, NONFINITE, SINGULAR, DIVERGED = 0, 1, 2, 3
STATUS_MESSAGES = {
    OK: "ok",
    NONFINITE: "the state or a force became non-finite (NaN or inf)",
    SINGULAR: "J = L_e ⊙ Q_e Q_e^T is not positive definite (a rod has collapsed to zero length)",
    DIVERGED: "the projection could not bring the rods back to their lengths: the motion is too "
              "fast for the step (reduce dt or the gains)",
}

# The codes the C++ hard-codes must be model.py's (a mismatch is a build of other sources).
if ((_core.OK, _core.NONFINITE, _core.SINGULAR, _core.DIVERGED) != (OK, NONFINITE, SINGULAR,
                                                                      DIVERGED)
        or (_core.LAW, _core.TANGENTIAL, _core.PROJECTED, _core.PASSIVE, _core.JOINT_TORQUE)
        != (LAW, TANGENTIAL, PROJECTED, PASSIVE, JOINT_TORQUE)
        or (_core.ROOT_FREE, _core.ROOT_PINNED, _core.ROOT_RAIL)
        != (ROOT_FREE, ROOT_PINNED, ROOT_RAIL)
        or _core.DENSE_MAX_EDGES != DENSE_MAX_EDGES):
    raise ImportError("sar_gym._core was built from other sources than this sar_gym: rebuild it "
                      "with `pip install -e .`")


def _f64(X: Any) -> np.ndarray:
    """An array the kernel only reads, as contiguous float64 (no copy when it already is)."""
    return np.ascontiguousarray(X, dtype=np.float64)


def bind(fn: Any, *records: Any) -> Callable[..., Any]:
    """``fn`` (:func:`sar_gym.envs.step.step_batch` or :func:`~sar_gym.envs.step.place`) bound
    to the env's records: the C++ object reads their arrays by pointer from then on (checked
    once, here) and keeps the records alive, and the returned callable takes only the scalars
    (``lo, hi`` or ``b``) and releases the GIL. The records' arrays must not be replaced after
    binding, only written in place: the environments own them and rebind when they do."""
    return fn.bind(*records)


def workspace_size(n: int, d: int) -> int:
    """Floats of scratch memory one system's integration needs for n nodes in d dimensions:
    O(n)."""
    return _core.workspace_size(int(n), int(d))


def solver_size(n: int, d: int) -> int:
    """Floats of solver scratch: J when dense, else the tree elimination's A, s, b and T."""
    return _core.solver_size(int(n), int(d))


def tree_factor(model: Any, Qe: Any, S: np.ndarray) -> bool:
    """Factor J = L_e ⊙ Q_e Q_e^T along the tree into the solver memory S (:func:`solver_size`
    floats), in O(n); False if J is singular.

    Leaves to root, each subtree hanging from node i answers a force f at i with the acceleration
    A_i f + b_i, where A_i = (m_i I + Σ_children r_c r_cᵀ / s_c)^-1 and s_c = r_cᵀ A_c r_c: the
    articulated-body elimination of the KKT system [M Aᵀ; A 0] of the constrained Euler-Lagrange
    equation (eq. (EL) with the twice-differentiated eq. (hol)), leaves first, without fill-in.
    A star, whose J is dense, costs no more than a chain.
    """
    return bool(_core.tree_factor(model, _f64(Qe), S))


def tree_solve(model: Any, Qe: Any, c: Any, G: Any, S: np.ndarray, lam: np.ndarray,
               acc: np.ndarray) -> None:
    """Given :func:`tree_factor`, solve for the multipliers ``lam`` and node accelerations
    ``acc`` of

        M Q̈ + D Λ Q_e = G,   r_jᵀ (q̈_head − q̈_tail) = −c_j  for every edge j.

    With G = F − M g e_d and c_j = |ṙ_ej|² this is Theorem 1: λ of eq. (Lambda) and Q̈ of
    eq. (consensus). With G = 0 it returns λ = J^-1 c, the solve the projection needs.
    """
    _core.tree_solve(model, _f64(Qe), _f64(c), _f64(G), S, lam, acc)


def integrate(plant: Any, ctrl: Any, inputs: Any, exo: Any, Q: np.ndarray, Qdot: np.ndarray,
              h: float, n_steps: int, record_every: int, trace: Any, status: np.ndarray) -> None:
    """Advance B systems ``n_steps`` RK4 steps of size ``h``, projecting after each step onto the
    rod constraints (eqs. (hol) and (vel_const), by mass-weighted Newton steps on internal forces,
    which keep the centre of mass and the momentum).

    Q, Qdot (B, n, d) are updated in place. ``plant`` moves; ``ctrl`` is the model the force
    structure of eq. (proposed_controller) compensates (the same record unless the controller's
    model is wrong). ``inputs`` (:class:`~sar_gym.model.EdgeInputs`) and ``exo``
    (:class:`~sar_gym.model.Exogenous`) are batched records sampled at the RK4 stage times: index
    2k is t_k, 2k+1 is t_k + h/2, so f_l, f_ff are (B, 2 n_steps + 1, d) and, for the LAW,
    ``inputs.Rd`` (B, 2 n_steps + 1, n-1, d); the pushes act throughout. Every ``record_every``
    steps (and at the end) the state, F and λ are written to the next row of the batched
    :class:`~sar_gym.model.Trace`. On failure a system's state is left at its last good step and
    its status code (:data:`STATUS_MESSAGES`) written to ``status`` (B,) int64.
    """
    _core.integrate(plant, ctrl, inputs, exo, Q, Qdot, float(h), int(n_steps),
                    int(record_every), trace, status)


def accelerations(model: Any, Q: Any, Qdot: Any, F: Any, Qddot: np.ndarray, lam: np.ndarray,
                  status: np.ndarray) -> None:
    """Batched Theorem 1: λ = J^-1 diagV(D^T M^-1 F Q_e^T + Q̇_e Q̇_e^T) (eq. (Lambda)) into
    ``lam`` (B, n-1) and Q̈ = -M^-1 L_w Q + M^-1 F - G (eq. (consensus)) into ``Qddot``
    (B, n, d), for Q, Qdot, F (B, n, d); status (B,) OK or SINGULAR (J not positive definite)."""
    _core.accelerations(model, _f64(Q), _f64(Qdot), _f64(F), Qddot, lam, status)


def edge_inputs(inputs: Any, Qe: Any, Qe_dot: Any, lengths: Any, U: np.ndarray) -> None:
    """U of Section IV at stage sample 0, from a batched :class:`~sar_gym.model.EdgeInputs`;
    Qe, Qe_dot, U (B, n-1, d), lengths (n-1,).

    LAW: u_j = P_j(-k_c e_c,j - k_v e_v,j + r̈_ej,d), eq. (proposed_future_control);
    PROJECTED: u_j = P_j w_j; TANGENTIAL: u_j = w_j n̂_j with n̂_j = r_ej turned +90° over ℓ_j
    in the plane, and u_j = w_j0 P_j b_j + w_j1 (r_ej/ℓ_j) × b_j on the rod's frame vector b_j
    in space. P_j = I - r_ej r_ej^T / ℓ_j^2 is applied with |r_ej|^2 in place of ℓ_j^2, equal on
    the constraint manifold, so that u_j ⊥ r_ej holds exactly also off it (Proposition 1).
    """
    _core.edge_inputs(inputs, _f64(Qe), _f64(Qe_dot), _f64(lengths), U)


def recursive_forces(model: Any, U: Any, f_l: Any, F: np.ndarray) -> None:
    """The decentralized follower law of Section IV-B with the exact feed-forward, batched:
    f_i = f̄_i + m_i g e_d with f̄_i = m_i (f̄_k / m_k + u_j) for edge e_j = (v_k, v_i) and
    f̄_1 = f_l at the leader, walked from the root; equal to F = M(1 f_l^T / m_1 + G + H^T U),
    eq. (proposed_controller). U (B, n-1, d), f_l (B, d), F (B, n, d). ``model`` is the
    controller's: its masses and gravity are the ones compensated. With a constrained root the
    followers feed forward only f_l's free part (nothing when pinned, the x part on the rail)."""
    _core.recursive_forces(model, _f64(U), _f64(f_l), F)


def joint_forces(model: Any, Q: Any, tau: Any, F: np.ndarray) -> None:
    """Batched joint torques as node forces (issue 22), into F (B, n, d); Q (B, n, d), tau
    (B, n-1, d): row j the torque τ_j of the motor at rod j's tail (column 0 in the plane; a
    vector in space, whose part along the rod does nothing), zeros where there is none.

    τ_j acts +τ_j on rod j and −τ_j on the rod upstream (the parent rod; at a free root the first
    rod leaving it; at a held root the ground). A couple τ on rod r = q_b − q_a is the force pair
    ±(τ × r)/|r|² at b and a (in the plane τ (−r_y, r_x)/|r|²), of torque r × f = P_r τ.
    """
    _core.joint_forces(model, _f64(Q), _f64(tau), F)
