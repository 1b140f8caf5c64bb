"""The one physics kernel: numba-compiled, reading whole records.

Everything that moves a SAR system goes through here: :class:`~sar_gym.dynamics.SARSystem`,
:func:`~sar_gym.simulate.simulate`, the environments and the baseline controller. A system is a
:class:`~sar_gym.model.Model` record and its inputs an :class:`~sar_gym.model.EdgeInputs` record;
the plant and the controller each take a model. Arrays are unbatched inside the ``_one``
functions; the batched entry points loop over a leading axis so that one implementation serves a
single system and a vector of systems.

Notation (paper, Sections II-IV; the README's glossary): node coordinates Q (n, d) and velocities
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
root's articulated inverse mass changes (:func:`_root_inverse`).

Status codes returned per system: ``OK`` (0), ``NONFINITE`` (1, the state or a force became NaN or
inf), ``SINGULAR`` (2, J was not positive definite: a rod of zero length) and ``DIVERGED`` (3, the
projection onto the rod constraints did not converge).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numba
import numpy as np
from numba import njit

from sar_gym.model import (
    DENSE_MAX_EDGES,
    LAW,
    PASSIVE,
    PROJECTED,
    ROOT_FREE,
    ROOT_RAIL,
    EdgeInputs,
    Exogenous,
    Trace,
)

OK, NONFINITE, SINGULAR, DIVERGED = 0, 1, 2, 3
STATUS_MESSAGES = {
    OK: "ok",
    NONFINITE: "the state or a force became non-finite (NaN or inf)",
    SINGULAR: "J = L_e ⊙ Q_e Q_e^T is not positive definite (a rod has collapsed to zero length)",
    DIVERGED: "the projection could not bring the rods back to their lengths: the motion is too "
              "fast for the step (reduce dt or the gains)",
}

# A position projection stops once every |h_j| / l_j^2 is below _PROJECTION_TOL (h_j of eq. (hol)),
# and fails (DIVERGED) if after _PROJECTION_ITERS Newton steps it is still above _PROJECTION_FAIL.
_PROJECTION_TOL = 1e-15
_PROJECTION_FAIL = 1e-10
_PROJECTION_ITERS = 4

# numpy's error model: no Python-style zero-division checks in the hot loops; FMA contraction.
# No reference counting (numba's NRT) in the compute functions: they allocate nothing and return
# no array, and the atomic incref/decref numba emits for every array pulled out of a record cost
# 3-4x the arithmetic of a small tree. Only the batched entry points, which allocate their
# scratch, run with NRT (_jit_nrt).
_jit = njit(cache=True, error_model="numpy", fastmath={"contract"}, _nrt=False)
_jit_nrt = njit(cache=True, error_model="numpy", fastmath={"contract"})
# The small functions of the RK4 stage are inlined in numba's IR: numba compiles each function
# into a module of its own, so without this every stage pays a dozen calls.
_jit_inline = njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always",
                   _nrt=False)


def bind(fn: Any, *args: Any) -> Callable[..., Any]:
    """``fn`` compiled for the types of ``args``, as a callable that skips numba's per-call type
    dispatch (about 0.3 µs per record field). The caller must pass arguments of exactly these
    types from then on: the environments do, with buffers and records they own."""
    return fn.compile(tuple(numba.typeof(a) for a in args))


# -- the root's constraint ------------------------------------------------------------------------
@_jit_inline
def root_moves(root, a):
    """True if the root may move along axis a: every axis when free, x alone on the rail."""
    if root == ROOT_FREE:
        return True
    return root == ROOT_RAIL and a == 0


@_jit_inline
def dense_solve(model, ne):
    """True if J is solved densely: a free root and at most DENSE_MAX_EDGES rods."""
    return ne <= DENSE_MAX_EDGES and model.root == ROOT_FREE


# -- geometry -------------------------------------------------------------------------------------
@_jit_inline
def edge_coordinates_one(Q, parents, Qe):
    """Q_e = D^T Q, eq. (Qe): row j is r_ej = q_head - q_tail. Also maps Qdot to Qe_dot."""
    for j in range(Qe.shape[0]):
        i = j + 1
        k = parents[i]
        for a in range(Q.shape[1]):
            Qe[j, a] = Q[i, a] - Q[k, a]


@_jit_inline
def all_finite(X):
    """True if every entry of the 2-D array X is finite."""
    for i in range(X.shape[0]):
        for a in range(X.shape[1]):
            if not np.isfinite(X[i, a]):
                return False
    return True


@_jit_inline
def copy_into(dst, src):
    """dst[:] = src for 2-D arrays, as a plain loop: numba's slice assignment allocates a
    temporary whenever it cannot rule out overlap, which costs more than the copy here."""
    for i in range(src.shape[0]):
        for a in range(src.shape[1]):
            dst[i, a] = src[i, a]


@_jit_inline
def all_finite_1d(x):
    """True if every entry of the 1-D array x is finite."""
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


# -- solves with J --------------------------------------------------------------------------------
@_jit_inline
def _cholesky(J):
    """In-place lower Cholesky factor of a small SPD matrix; False if it is not positive definite.

    The diagonal holds 1 / L_jj, so that the solves multiply instead of divide.
    """
    ne = J.shape[0]
    for j in range(ne):
        s = J[j, j]
        for p in range(j):
            s -= J[j, p] * J[j, p]
        if not s > 0.0:  # also catches NaN
            return False
        inv = 1.0 / np.sqrt(s)
        J[j, j] = inv
        for i in range(j + 1, ne):
            t = J[i, j]
            for p in range(j):
                t -= J[i, p] * J[j, p]
            J[i, j] = t * inv
    return True


@_jit_inline
def _cho_solve(L, x):
    """Solve (L L^T) y = x in place, L from :func:`_cholesky` (reciprocal diagonal)."""
    ne = L.shape[0]
    for i in range(ne):
        t = x[i]
        for p in range(i):
            t -= L[i, p] * x[p]
        x[i] = t * L[i, i]
    for i in range(ne - 1, -1, -1):
        t = x[i]
        for p in range(i + 1, ne):
            t -= L[p, i] * x[p]
        x[i] = t * L[i, i]


@_jit
def solver_size(n, d):
    """Floats of solver scratch: J when dense, else the tree elimination's A, s, b and T."""
    ne = n - 1
    tree = n * d * d + ne + n * d + d * d
    return max(tree, ne * ne) if ne <= DENSE_MAX_EDGES else tree


@_jit_inline
def factor(model, Qe, J, S):
    """Factor J = L_e ⊙ Q_e Q_e^T (the matrix of eq. (Lambda)) into J (dense, (n-1, n-1)) or the
    solver memory S; False if it is singular. Dense Cholesky with the model's L_e for small trees,
    the O(n) tree elimination of :func:`tree_factor` beyond.
    """
    ne = Qe.shape[0]
    if not dense_solve(model, ne):
        return tree_factor(model, Qe, S)
    L_e = model.L_e
    for j in range(ne):
        for k in range(j + 1):
            w = L_e[j, k]
            if w != 0.0:
                t = 0.0
                for a in range(Qe.shape[1]):
                    t += Qe[j, a] * Qe[k, a]
                J[j, k] = w * t
            else:
                J[j, k] = 0.0
    return _cholesky(J)


@_jit_inline
def solve(model, Qe, c, G, J, S, lam, acc):
    """Given :func:`factor`, the multipliers and node accelerations of

        M Q̈ + D Λ Q_e = G,   r_jᵀ (q̈_head − q̈_tail) = −c_j  for every edge j,

    i.e. J λ = diagV(D^T M^-1 G Q_e^T) + c and Q̈ = M^-1 (G − D Λ Q_e). With G = F − M g e_d
    and c_j = |ṙ_ej|² this is Theorem 1 (eqs. (Lambda) and (consensus)); with G = 0 it is the
    plain solve J λ = c of the projection. ``lam`` may be ``c`` and ``acc`` may be ``G``.
    """
    ne, d = Qe.shape
    if not dense_solve(model, ne):
        tree_solve(model, Qe, c, G, S, lam, acc)
        return
    parents, inv_m = model.parents, model.inv_m
    for j in range(ne):
        i = j + 1
        k = parents[i]
        b = c[j]
        for a in range(d):
            b += (G[i, a] * inv_m[i] - G[k, a] * inv_m[k]) * Qe[j, a]
        lam[j] = b
    _cho_solve(J, lam)
    for i in range(ne + 1):
        for a in range(d):
            acc[i, a] = G[i, a] * inv_m[i]
    subtract_internal(model, acc, lam, Qe)


@_jit_inline
def solve_J(model, Qe, c, J, S, Z):
    """c <- J^-1 c, given :func:`factor`."""
    ne = Qe.shape[0]
    if not dense_solve(model, ne):
        Z[:] = 0.0
        tree_solve(model, Qe, c, Z, S, c, Z)
    else:
        _cho_solve(J, c)


@_jit_inline
def subtract_internal(model, X, w, Qe):
    """X <- X - M^-1 D diag(w) Q_e: the node response to internal rod forces w_j r_ej, which push
    the head of rod j by -w_j r_ej and its tail by +w_j r_ej (Γ = D Λ Q_e, eq. (Gamma_thm)).
    A constrained root does not move along its constrained axes (infinite mass there)."""
    parents, inv_m, root = model.parents, model.inv_m, model.root
    for j in range(Qe.shape[0]):
        i = j + 1
        k = parents[i]
        for a in range(Qe.shape[1]):
            f = w[j] * Qe[j, a]
            X[i, a] -= inv_m[i] * f
            if k != 0 or root_moves(root, a):
                X[k, a] += inv_m[k] * f


@_jit_inline
def _tree_views(S, n, d):
    """A (n, d, d): each subtree's inverse articulated mass; s (n-1,): r_j^T A_head r_j;
    b (n, d): each subtree's bias acceleration; T (d, d): scratch."""
    o = n * d * d
    A = S[:o].reshape((n, d, d))
    s = S[o:o + n - 1]
    o += n - 1
    b = S[o:o + n * d].reshape((n, d))
    o += n * d
    T = S[o:o + d * d].reshape((d, d))
    return A, s, b, T


@_jit
def _spd_inverse(M, T):
    """M <- M^-1 for a small SPD d x d matrix: in closed form for d = 2 and 3, else via
    Cholesky in T; False if not PD."""
    d = M.shape[0]
    if d == 2:  # the planar case in closed form
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        if not (M[0, 0] > 0.0 and det > 0.0):
            return False
        inv = 1.0 / det
        a, b, c = M[0, 0], M[0, 1], M[1, 1]
        M[0, 0] = c * inv
        M[0, 1] = -b * inv
        M[1, 0] = -b * inv
        M[1, 1] = a * inv
        return True
    if d == 3:  # in space: the adjugate over the determinant (Sylvester's criterion for PD)
        a, b, c = M[0, 0], M[0, 1], M[0, 2]
        e, f, k = M[1, 1], M[1, 2], M[2, 2]
        c00, c01, c02 = e * k - f * f, c * f - b * k, b * f - c * e
        c11, c12, c22 = a * k - c * c, b * c - a * f, a * e - b * b
        det = a * c00 + b * c01 + c * c02
        if not (a > 0.0 and c22 > 0.0 and det > 0.0):
            return False
        inv = 1.0 / det
        M[0, 0] = c00 * inv
        M[0, 1] = M[1, 0] = c01 * inv
        M[0, 2] = M[2, 0] = c02 * inv
        M[1, 1] = c11 * inv
        M[1, 2] = M[2, 1] = c12 * inv
        M[2, 2] = c22 * inv
        return True
    for i in range(d):
        for j in range(d):
            T[i, j] = M[i, j]
    if not _cholesky(T):
        return False
    for c in range(d):  # column c of the inverse: solve (L L^T) x = e_c
        for i in range(d):
            t = 1.0 if i == c else 0.0
            for p in range(i):
                t -= T[i, p] * M[p, c]
            M[i, c] = t * T[i, i]
        for i in range(d - 1, -1, -1):
            t = M[i, c]
            for p in range(i + 1, d):
                t -= T[p, i] * M[p, c]
            M[i, c] = t * T[i, i]
    return True


@_jit
def tree_factor(model, Qe, S):
    """:func:`_tree_factor` on the solver memory S (:func:`solver_size` floats)."""
    A, s, _, T = _tree_views(S, Qe.shape[0] + 1, Qe.shape[1])
    return _tree_factor(model, Qe, A, s, T)


@_jit
def tree_solve(model, Qe, c, G, S, lam, acc):
    """:func:`_tree_solve` on the solver memory S of :func:`tree_factor`."""
    A, s, b, _ = _tree_views(S, G.shape[0], G.shape[1])
    _tree_solve(model, Qe, c, G, A, s, b, lam, acc)


@_jit
def _tree_factor(model, Qe, A, s, T):
    """Factor J = L_e ⊙ Q_e Q_e^T along the tree, in O(n); False if J is singular.

    Leaves to root, each subtree hanging from node i answers a force f at i with the acceleration
    A_i f + b_i, where A_i = (m_i I + Σ_children r_c r_cᵀ / s_c)^-1 and s_c = r_cᵀ A_c r_c: the
    articulated-body elimination of the KKT system [M Aᵀ; A 0] of the constrained Euler-Lagrange
    equation (eq. (EL) with the twice-differentiated eq. (hol)), leaves first, without fill-in.
    A star, whose J is dense, costs no more than a chain.
    """
    n, d = Qe.shape[0] + 1, Qe.shape[1]
    parents, order, m = model.parents, model.order, model.m
    for i in range(n):
        for a in range(d):
            for c in range(d):
                A[i, a, c] = 0.0
            A[i, a, a] = m[i]
    for p in range(n - 1, -1, -1):  # children before parents
        i = order[p]
        if i == 0:
            return _root_inverse(model.root, A[0], T)
        if not _spd_inverse(A[i], T):
            return False
        j = i - 1
        sj = 0.0
        for a in range(d):
            for c in range(d):
                sj += Qe[j, a] * A[i, a, c] * Qe[j, c]
        if not sj > 0.0:
            return False
        s[j] = sj
        k = parents[i]
        for a in range(d):
            for c in range(d):
                A[k, a, c] += Qe[j, a] * Qe[j, c] / sj
    return True


@_jit_inline
def _root_inverse(root, A0, T):
    """The root's articulated inverse mass, in place: (m_0 I + Σ r_c r_cᵀ / s_c)^-1 when free;
    P (P A P)^+ P on the free axes P when constrained (infinite mass elsewhere): zero when pinned,
    1 / A_xx on x alone on the rail. False if it is singular."""
    if root == ROOT_FREE:
        return _spd_inverse(A0, T)
    axx = A0[0, 0]
    d = A0.shape[0]
    for a in range(d):
        for c in range(d):
            A0[a, c] = 0.0
    if root == ROOT_RAIL:
        if not axx > 0.0:
            return False
        A0[0, 0] = 1.0 / axx
    return True


@_jit
def _tree_solve(model, Qe, c, G, A, s, b, lam, acc):
    """Given :func:`tree_factor`, solve for the multipliers and the node accelerations of

        M Q̈ + D Λ Q_e = G,   r_jᵀ (q̈_head − q̈_tail) = −c_j  for every edge j.

    With G = F − M g e_d and c_j = |ṙ_ej|² this is Theorem 1: λ of eq. (Lambda) and Q̈ of
    eq. (consensus). With G = 0 it returns λ = J^-1 c, the solve the projection needs.
    """
    n, d = G.shape
    parents, order = model.parents, model.order
    for i in range(n):
        for a in range(d):
            acc[i, a] = G[i, a]  # acc holds each node's accumulated force until the forward pass
    for p in range(n - 1, -1, -1):
        i = order[p]
        rb = 0.0
        for a in range(d):
            t = 0.0
            for e in range(d):
                t += A[i, a, e] * acc[i, e]
            b[i, a] = t
        if i == 0:
            break
        j = i - 1
        for a in range(d):
            rb += Qe[j, a] * b[i, a]
        w = (rb + c[j]) / s[j]
        k = parents[i]
        for a in range(d):
            acc[k, a] += Qe[j, a] * w
    for a in range(d):
        acc[0, a] = b[0, a]
    for p in range(1, n):  # root to leaves
        i = order[p]
        j = i - 1
        k = parents[i]
        t = c[j]
        for a in range(d):
            t += Qe[j, a] * (b[i, a] - acc[k, a])
        lam[j] = t / s[j]
        for a in range(d):
            Ar = 0.0
            for e in range(d):
                Ar += A[i, a, e] * Qe[j, e]
            acc[i, a] = b[i, a] - lam[j] * Ar


# -- Theorem 1 ------------------------------------------------------------------------------------
@_jit_inline
def accelerations_from_edges(model, Qe, Qe_dot, F, J, S, lam, Qddot):
    """Theorem 1 given Q_e = D^T Q and Q̇_e, by :func:`factor` and :func:`solve`:
    λ = J^-1 diagV(D^T M^-1 F Q_e^T + Q̇_e Q̇_e^T) (eq. (Lambda)), and
    Q̈ = -M^-1 L_w Q + M^-1 F - G with L_w Q = Γ = D Λ Q_e (eqs. (consensus), (Gamma_thm)).
    ``lam`` doubles as scratch for |ṙ_ej|^2. Returns False if J is singular.
    """
    n, d = F.shape
    if not factor(model, Qe, J, S):
        return False
    for j in range(n - 1):
        v = 0.0
        for a in range(d):
            v += Qe_dot[j, a] * Qe_dot[j, a]
        lam[j] = v
    m, g = model.m, model.g
    for i in range(n):  # Qddot holds F - M g e_d until solve overwrites it
        for a in range(d):
            Qddot[i, a] = F[i, a]
        Qddot[i, d - 1] -= g * m[i]
    solve(model, Qe, lam, Qddot, J, S, lam, Qddot)
    return True


class Scratch(NamedTuple):
    """Views into one flat work array, so that the hot loop never allocates."""

    Qe: Any
    Qe_dot: Any
    U: Any
    S: Any  # the solver's memory: the tree elimination's, or J (dense, also as ``J``)
    J: Any
    Z: Any
    lam: Any
    F: Any
    K_Q: Any  # the four RK4 stage derivatives of Q ...
    K_Qdot: Any  # ... and of Qdot
    Q_stage: Any
    Qdot_stage: Any


@_jit
def workspace_size(n, d):
    """Floats of scratch memory :func:`integrate_one` needs for n nodes in d dimensions: O(n)."""
    return (n - 1) * (3 * d + 1) + n * d * 12 + solver_size(n, d)


@_jit_inline
def scratch(work, n, d):
    """The :class:`Scratch` views of ``work`` (:func:`workspace_size` floats)."""
    ne = n - 1
    o1 = ne * d
    o2 = o1 + ne * d
    o3 = o2 + ne * d
    o4 = o3 + solver_size(n, d)
    o5 = o4 + n * d
    o6 = o5 + ne
    o7 = o6 + n * d
    o8 = o7 + 4 * n * d
    o9 = o8 + 4 * n * d
    o10 = o9 + n * d
    S = work[o3:o4]
    J = S[:ne * ne].reshape((ne, ne)) if ne <= DENSE_MAX_EDGES else S[:0].reshape((0, 0))
    return Scratch(
        work[:o1].reshape((ne, d)), work[o1:o2].reshape((ne, d)), work[o2:o3].reshape((ne, d)),
        S, J, work[o4:o5].reshape((n, d)), work[o5:o6], work[o6:o7].reshape((n, d)),
        work[o7:o8].reshape((4, n, d)), work[o8:o9].reshape((4, n, d)),
        work[o9:o10].reshape((n, d)), work[o10:o10 + n * d].reshape((n, d)))


@_jit_inline
def accelerations_one(model, Q, Qdot, F, sc, lam, Qddot):
    """Theorem 1 at one state: λ into ``lam`` and Q̈ into ``Qddot``; False if J is singular."""
    edge_coordinates_one(Q, model.parents, sc.Qe)
    edge_coordinates_one(Qdot, model.parents, sc.Qe_dot)
    return accelerations_from_edges(model, sc.Qe, sc.Qe_dot, F, sc.J, sc.S, lam, Qddot)


# -- Section IV: the edge inputs and the force structure ------------------------------------------
@_jit_inline
def edge_inputs_one(inputs, idx, Qe, Qe_dot, lengths, U):
    """U of Section IV from an :class:`~sar_gym.model.EdgeInputs` record at stage sample ``idx``.

    LAW: u_j = P_j(-k_c e_c,j - k_v e_v,j + r̈_ej,d), eq. (proposed_future_control);
    PROJECTED: u_j = P_j w_j; TANGENTIAL: u_j = w_j n̂_j with n̂_j = r_ej turned +90° over ℓ_j
    in the plane, and u_j = w_j0 P_j b_j + w_j1 (r_ej/ℓ_j) × b_j on the rod's frame vector b_j
    (``inputs.frame``, held over the call) in space: for a rod in the x-z plane with b_j = y
    that is the planar input, and both terms are ⊥ r_ej at every stage. P_j = I - r_ej r_ej^T /
    ℓ_j^2 is applied with |r_ej|^2 in place of ℓ_j^2, equal on the constraint manifold, so that
    u_j ⊥ r_ej holds exactly also at RK stages off it (Proposition 1).
    """
    ne, d = Qe.shape
    mode = inputs.mode
    w = inputs.w
    if mode != LAW and mode != PROJECTED:  # tangential
        if d == 2:
            for j in range(ne):
                s = w[j, 0] / lengths[j]
                U[j, 0] = -s * Qe[j, 1]
                U[j, 1] = s * Qe[j, 0]
            return
        frame = inputs.frame
        for j in range(ne):
            r0, r1, r2 = Qe[j, 0], Qe[j, 1], Qe[j, 2]
            b0, b1, b2 = frame[j, 0], frame[j, 1], frame[j, 2]
            c = (r0 * b0 + r1 * b1 + r2 * b2) / (r0 * r0 + r1 * r1 + r2 * r2)
            s0 = w[j, 0]
            s1 = w[j, 1] / lengths[j]
            U[j, 0] = s0 * (b0 - c * r0) + s1 * (r1 * b2 - r2 * b1)
            U[j, 1] = s0 * (b1 - c * r1) + s1 * (r2 * b0 - r0 * b2)
            U[j, 2] = s0 * (b2 - c * r2) + s1 * (r0 * b1 - r1 * b0)
        return
    kc, kv = inputs.kc, inputs.kv
    Rd, Rd_dot, Rd_ddot = inputs.Rd[idx], inputs.Rd_dot[idx], inputs.Rd_ddot[idx]
    for j in range(ne):
        if mode == LAW:
            for a in range(d):
                U[j, a] = (-kc[j] * (Qe[j, a] - Rd[j, a]) - kv[j] * (Qe_dot[j, a] - Rd_dot[j, a])
                           + Rd_ddot[j, a])
        else:
            for a in range(d):
                U[j, a] = w[j, a]
        rr = 0.0
        ra = 0.0
        for a in range(d):
            rr += Qe[j, a] * Qe[j, a]
            ra += Qe[j, a] * U[j, a]
        c = ra / rr
        for a in range(d):
            U[j, a] -= c * Qe[j, a]


@_jit_inline
def recursive_forces_one(model, U, f_l, f_ff, F):
    """The decentralized follower law, Section IV-B: f_i = f̄_i + m_i g e_d with
    f̄_i = m_i (f̄_k / m_k + u_j) for edge e_j = (v_k, v_i), and f̄_1 = f_l at the leader.

    Walks the tree from the root; each node uses only its upstream node's force and its own edge's
    input. Equals the matrix form F = M(1 f_l^T / m_1 + G + H^T U), eq. (proposed_controller).
    ``model`` is the controller's: its masses and gravity are the ones compensated.
    ``f_ff`` is the f̄_1 the followers are told (``f_l`` itself for the paper's law): the leader
    applies f_l, the followers feed forward f_ff:
    F = M(1 f_ffᵀ/m_1 + G + HᵀU) + e_1 (f_l − f_ff)ᵀ.
    With a constrained root, f̄_1/m_1 becomes M_1^-1 f_ff = P_root f_ff / m_1, the acceleration
    that force gives the leader's infinite-mass axes: the followers feed forward only its free
    part (nothing when pinned, the x part on the rail).
    """
    n, d = F.shape
    parents, order, m, inv_m = model.parents, model.order, model.m, model.inv_m
    for a in range(d):
        F[0, a] = f_ff[a] if root_moves(model.root, a) else 0.0
    for p in range(1, n):
        i = order[p]
        k = parents[i]
        for a in range(d):
            F[i, a] = m[i] * (F[k, a] * inv_m[k] + U[i - 1, a])
    for a in range(d):
        F[0, a] = f_l[a]
    for i in range(n):
        F[i, d - 1] += m[i] * model.g


@_jit_inline
def forces_one(ctrl, inputs, idx, exo, Qe, Qe_dot, U, F):
    """F at stage sample ``idx``: the edge inputs, then the force structure (zero if PASSIVE),
    plus the pushes ``exo.push``."""
    if inputs.mode == PASSIVE:
        F[:] = 0.0
    else:
        edge_inputs_one(inputs, idx, Qe, Qe_dot, ctrl.lengths, U)
        recursive_forces_one(ctrl, U, exo.f_l[idx], exo.f_ff[idx], F)
    push = exo.push
    for i in range(F.shape[0]):
        for a in range(F.shape[1]):
            if push[i, a] != 0.0:  # no push leaves F bitwise as it was (-0.0 included)
                F[i, a] += push[i, a]


# -- the integrator -------------------------------------------------------------------------------
@_jit_inline
def project_one(model, Q, Qdot, sc):
    """Mass-weighted projection onto the position and velocity constraints; returns a status.

    Positions: Newton on h_j(Q) = 0 (eq. (hol)) along internal constraint forces,
    Q <- Q - M^-1 D diag(mu) Q_e with J mu = diagV(Q_e Q_e^T - l^2)/2. Velocities: the constraint
    of eq. (vel_const) is linear, so one solve J nu = diagV(Q_e Q̇_e^T) is exact. Both corrections
    are internal forces, so the centre of mass and the total momentum are unchanged. Returns
    SINGULAR if J is not positive definite and DIVERGED if Newton does not converge.
    """
    Qe, Qe_dot, mu, J, S, Z = sc.Qe, sc.Qe_dot, sc.lam, sc.J, sc.S, sc.Z
    parents, lengths = model.parents, model.lengths
    ne, d = Qe.shape
    for it in range(_PROJECTION_ITERS + 1):
        edge_coordinates_one(Q, parents, Qe)
        worst = 0.0
        for j in range(ne):
            rr = 0.0
            for a in range(d):
                rr += Qe[j, a] * Qe[j, a]
            c = 0.5 * (rr - lengths[j] * lengths[j])
            mu[j] = c
            worst = max(worst, abs(c) / (lengths[j] * lengths[j]))
        if not worst < 1.0:  # NaN, or a rod ~70% off its length: no sound step does that
            return DIVERGED
        if it > 0 and worst < _PROJECTION_TOL:
            break
        if it == _PROJECTION_ITERS:
            if worst > _PROJECTION_FAIL:
                return DIVERGED
            break
        if not factor(model, Qe, J, S):
            return SINGULAR
        solve_J(model, Qe, mu, J, S, Z)
        subtract_internal(model, Q, mu, Qe)
    edge_coordinates_one(Q, parents, Qe)
    edge_coordinates_one(Qdot, parents, Qe_dot)
    for j in range(ne):  # mu now holds nu, the velocity multipliers
        r_rdot = 0.0
        for a in range(d):
            r_rdot += Qe[j, a] * Qe_dot[j, a]
        mu[j] = r_rdot
    # J nu = diagV(Q_e Q̇_e^T), J from the last Newton step (O(|h|) away from J(Q), itself O(h^5))
    solve_J(model, Qe, mu, J, S, Z)
    subtract_internal(model, Qdot, mu, Qe)
    return OK


@_jit_inline
def _rhs(plant, ctrl, inputs, exo, idx, Q, Qdot, sc, Qddot):
    """The right-hand side at stage sample ``idx``: the force law (the controller's model), then
    Theorem 1 (the plant's)."""
    edge_coordinates_one(Q, plant.parents, sc.Qe)
    edge_coordinates_one(Qdot, plant.parents, sc.Qe_dot)
    forces_one(ctrl, inputs, idx, exo, sc.Qe, sc.Qe_dot, sc.U, sc.F)
    return accelerations_from_edges(plant, sc.Qe, sc.Qe_dot, sc.F, sc.J, sc.S, sc.lam, Qddot)


@_jit
def integrate_one(plant, ctrl, inputs, exo, Q, Qdot, h, n_steps, record_every, trace, work):
    """Advance one system ``n_steps`` RK4 steps of size ``h``, projecting after each step.

    ``plant`` moves; ``ctrl`` is the model the force structure compensates (the same record
    unless the controller's model is wrong). Exogenous inputs are sampled at the RK4 stage times:
    index 2k is t_k, 2k+1 is t_k + h/2, so the :class:`~sar_gym.model.Exogenous` record ``exo``
    holds f_l and f_ff of shape (2 n_steps + 1, d) and, for the LAW, ``inputs.Rd``
    (2 n_steps + 1, n-1, d); its pushes act throughout. The force law is evaluated at every
    stage, as the paper's continuous-time law. Every ``record_every`` steps (and at the end) the
    state, F and λ are written to the next row of the :class:`~sar_gym.model.Trace`. On failure
    the state is left at the last good step and the status code is returned. ``work``:
    :func:`workspace_size` floats.
    """
    n, d = Q.shape
    sc = scratch(work, n, d)
    K_Q, K_Qdot, Qs, Qdots = sc.K_Q, sc.K_Qdot, sc.Q_stage, sc.Qdot_stage
    r = 0
    for step in range(n_steps + 1):
        idx = 2 * step
        if not _rhs(plant, ctrl, inputs, exo, idx, Q, Qdot, sc, K_Qdot[0]):
            return SINGULAR if all_finite(sc.F) else NONFINITE
        if step % record_every == 0 or step == n_steps:
            if not (all_finite(sc.F) and all_finite_1d(sc.lam)):
                return NONFINITE
            if r < trace.Q.shape[0]:
                copy_into(trace.Q[r], Q)
                copy_into(trace.Qdot[r], Qdot)
                copy_into(trace.F[r], sc.F)
                for j in range(sc.lam.shape[0]):
                    trace.lam[r, j] = sc.lam[j]
            r += 1
        if step == n_steps:
            break
        copy_into(K_Q[0], Qdot)
        for stage in range(1, 4):
            c = 0.5 * h if stage < 3 else h
            for i in range(n):
                for a in range(d):
                    Qs[i, a] = Q[i, a] + c * K_Q[stage - 1, i, a]
                    Qdots[i, a] = Qdot[i, a] + c * K_Qdot[stage - 1, i, a]
            copy_into(K_Q[stage], Qdots)
            sidx = idx + 1 if stage < 3 else idx + 2
            if not _rhs(plant, ctrl, inputs, exo, sidx, Qs, Qdots, sc, K_Qdot[stage]):
                finite = all_finite(sc.F) and all_finite(Qs) and all_finite(Qdots)
                return SINGULAR if finite else NONFINITE
        for i in range(n):
            for a in range(d):
                Qs[i, a] = Q[i, a] + h / 6.0 * (
                    K_Q[0, i, a] + 2.0 * K_Q[1, i, a] + 2.0 * K_Q[2, i, a] + K_Q[3, i, a])
                Qdots[i, a] = Qdot[i, a] + h / 6.0 * (
                    K_Qdot[0, i, a] + 2.0 * K_Qdot[1, i, a] + 2.0 * K_Qdot[2, i, a]
                    + K_Qdot[3, i, a])
        if not (all_finite(Qs) and all_finite(Qdots)):
            return NONFINITE
        code = project_one(plant, Qs, Qdots, sc)
        if code != OK:
            return code
        if not (all_finite(Qs) and all_finite(Qdots)):
            return NONFINITE
        copy_into(Q, Qs)
        copy_into(Qdot, Qdots)
    return OK


# -- batched entry points -------------------------------------------------------------------------
@_jit_inline
def row(inputs, b):
    """System b's :class:`~sar_gym.model.EdgeInputs` from a batched record."""
    return EdgeInputs(inputs.mode, inputs.w[b], inputs.kc[b], inputs.kv[b], inputs.Rd[b],
                      inputs.Rd_dot[b], inputs.Rd_ddot[b], inputs.frame[b])


@_jit_inline
def exo_row(exo, b):
    """System b's :class:`~sar_gym.model.Exogenous` from a batched record."""
    return Exogenous(exo.f_l[b], exo.f_ff[b], exo.push[b])


@_jit
def _integrate_batch(plant, ctrl, inputs, exo, Q, Qdot, h, n_steps, record_every, trace, status,
                     work):
    for b in range(Q.shape[0]):
        tr = Trace(trace.Q[b], trace.Qdot[b], trace.F[b], trace.lam[b])
        status[b] = integrate_one(plant, ctrl, row(inputs, b), exo_row(exo, b), Q[b], Qdot[b], h,
                                  n_steps, record_every, tr, work)


@_jit_nrt
def integrate(plant, ctrl, inputs, exo, Q, Qdot, h, n_steps, record_every, trace, status):
    """Batched :func:`integrate_one`: Q, Qdot (B, n, d) updated in place; ``inputs``, ``exo``
    (f_l, f_ff (B, S, d), push (B, n, d)) and ``trace`` batched records; status (B,)."""
    work = np.empty(workspace_size(Q.shape[1], Q.shape[2]))
    _integrate_batch(plant, ctrl, inputs, exo, Q, Qdot, h, n_steps, record_every, trace, status,
                     work)


@_jit
def _accelerations_batch(model, Q, Qdot, F, Qddot, lam, status, work):
    B, n, d = Q.shape
    sc = scratch(work, n, d)
    for b in range(B):
        ok = accelerations_one(model, Q[b], Qdot[b], F[b], sc, lam[b], Qddot[b])
        status[b] = OK if ok else SINGULAR


@_jit_nrt
def accelerations(model, Q, Qdot, F, Qddot, lam, status):
    """Batched Theorem 1: Q, Qdot, F, Qddot (B, n, d); lam (B, n-1); status (B,)."""
    work = np.empty(workspace_size(Q.shape[1], Q.shape[2]))
    _accelerations_batch(model, Q, Qdot, F, Qddot, lam, status, work)


@_jit
def edge_inputs(inputs, Qe, Qe_dot, lengths, U):
    """Batched :func:`edge_inputs_one` at stage sample 0: ``inputs`` batched; arrays (B, n-1, d)."""
    for b in range(Qe.shape[0]):
        edge_inputs_one(row(inputs, b), 0, Qe[b], Qe_dot[b], lengths, U[b])


@_jit
def recursive_forces(model, U, f_l, F):
    """Batched :func:`recursive_forces_one` with the exact feed-forward: U (B, n-1, d),
    f_l (B, d), F (B, n, d)."""
    for b in range(U.shape[0]):
        recursive_forces_one(model, U[b], f_l[b], f_l[b], F[b])
