"""The one physics kernel: numba-compiled, batched over a leading axis.

Everything that moves a SAR system goes through here: :class:`~sar_gym.dynamics.SARSystem`,
:func:`~sar_gym.simulate.simulate`, the environments and the baseline controller. Arrays are plain
and unbatched inside the ``_one`` functions; the public entry points loop over a leading batch axis
so that one implementation serves a single system (B = 1) and a vector of systems.

Notation (paper, Sections II-IV): node coordinates Q (n, d), edge coordinates Q_e = D^T Q
(n-1, d), edge j = (parents[j+1], j+1) with head j+1, mass matrix M, node-weighted edge Laplacian
L_e = D^T M^-1 D, multipliers lambda, J = L_e ⊙ Q_e Q_e^T. Every solve with J goes through
:func:`factor` and :func:`solve`: a dense Cholesky for small trees, and beyond DENSE_MAX_EDGES rods
the O(n) tree elimination of :func:`tree_factor` and :func:`tree_solve`. The last coordinate axis
points up, so gravity G = [0 ... 0, g] in every row.

Status codes returned per system: ``OK`` (0), ``NONFINITE`` (1, the state or a force became NaN or
inf), ``SINGULAR`` (2, J was not positive definite: a rod of zero length) and ``DIVERGED`` (3, the
projection onto the rod constraints did not converge).
"""

from __future__ import annotations

import numpy as np
from numba import njit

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
_jit = njit(cache=True, error_model="numpy", fastmath={"contract"})
_jit_inline = njit(cache=True, error_model="numpy", fastmath={"contract"}, inline="always")


@_jit_inline
def edge_coordinates_one(Q, parents, Qe):
    """Q_e = D^T Q, eq. (Qe): row j is r_ej = r_head - r_tail. Also used for velocities."""
    for j in range(Qe.shape[0]):
        i = j + 1
        k = parents[i]
        for a in range(Q.shape[1]):
            Qe[j, a] = Q[i, a] - Q[k, a]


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


# Up to this many rods the dense Cholesky of J is faster than the tree elimination (measured:
# 20-40% at the paper's 2 and 5 rods, even at ~10, and 3-4x slower at 40); beyond it, O(n).
DENSE_MAX_EDGES = 10


@_jit
def solver_size(n, d):
    """Floats of scratch memory the solver needs: [L_e | J] when dense, else the tree's."""
    ne = n - 1
    tree = n * d * d + ne + n * d + d * d
    return max(tree, 2 * ne * ne) if ne <= DENSE_MAX_EDGES else tree


@_jit_inline
def solver_init(parents, inv_m, S):
    """Once per call of the integrator: the dense path keeps L_e = D^T M^-1 D in S."""
    ne = parents.shape[0] - 1
    if ne > DENSE_MAX_EDGES:
        return
    Le = S[:ne * ne].reshape((ne, ne))
    for j in range(ne):
        hj, tj = j + 1, parents[j + 1]
        for k in range(ne):
            hk, tk = k + 1, parents[k + 1]
            w = 0.0  # sum over the nodes the two edges share of d_ij d_ik / m_i
            if hj == hk:
                w += inv_m[hj]
            if tj == tk:
                w += inv_m[tj]
            if hj == tk:
                w -= inv_m[hj]
            if tj == hk:
                w -= inv_m[tj]
            Le[j, k] = w


@_jit_inline
def factor(Qe, parents, order, inv_m, S):
    """Factor J = L_e ⊙ Q_e Q_e^T (the matrix of eq. (Lambda)); False if it is singular.

    Dense Cholesky for small trees, :func:`tree_factor` (O(n)) beyond DENSE_MAX_EDGES rods.
    """
    ne = Qe.shape[0]
    if ne > DENSE_MAX_EDGES:
        return tree_factor(Qe, parents, order, inv_m, S)
    Le = S[:ne * ne].reshape((ne, ne))
    J = S[ne * ne:2 * ne * ne].reshape((ne, ne))
    for j in range(ne):
        for k in range(j + 1):
            w = Le[j, k]
            if w != 0.0:
                t = 0.0
                for a in range(Qe.shape[1]):
                    t += Qe[j, a] * Qe[k, a]
                J[j, k] = w * t
            else:
                J[j, k] = 0.0
    return _cholesky(J)


@_jit_inline
def solve(Qe, c, G, parents, order, inv_m, S, lam, acc):
    """Given :func:`factor`, the multipliers and node accelerations of

        M Q̈ + D Λ Q_e = G,   r_jᵀ (q̈_head − q̈_tail) = −c_j  for every edge j,

    i.e. J lambda = diagV(D^T M^-1 G Q_e^T) + c and Q̈ = M^-1 (G − D Λ Q_e). With G = F − M g e_d
    and c_j = |ṙ_ej|² this is Theorem 1 (eqs. (Lambda) and (consensus)); with G = 0 it is the
    plain solve J lambda = c of the projection. ``lam`` may be ``c`` and ``acc`` may be ``G``.
    """
    ne, d = Qe.shape
    if ne > DENSE_MAX_EDGES:
        tree_solve(Qe, c, G, parents, order, S, lam, acc)
        return
    L = S[ne * ne:2 * ne * ne].reshape((ne, ne))
    for j in range(ne):
        i = j + 1
        k = parents[i]
        b = c[j]
        for a in range(d):
            b += (G[i, a] * inv_m[i] - G[k, a] * inv_m[k]) * Qe[j, a]
        lam[j] = b
    _cho_solve(L, lam)
    for i in range(ne + 1):
        for a in range(d):
            acc[i, a] = G[i, a] * inv_m[i]
    subtract_internal(acc, lam, Qe, parents, inv_m)


@_jit_inline
def subtract_internal(X, w, Qe, parents, inv_m):
    """X <- X - M^-1 D diag(w) Q_e: the node response to internal rod forces w_j r_ej, which push
    the head of rod j by -w_j r_ej and its tail by +w_j r_ej (Gamma = D Lambda Q_e, eq. (Gamma))."""
    for j in range(Qe.shape[0]):
        i = j + 1
        k = parents[i]
        for a in range(Qe.shape[1]):
            f = w[j] * Qe[j, a]
            X[i, a] -= inv_m[i] * f
            X[k, a] += inv_m[k] * f


@_jit_inline
def solve_J(Qe, c, parents, order, inv_m, S, Z):
    """c <- J^-1 c, given :func:`factor` (Z: (n, d) scratch for the tree path)."""
    ne = Qe.shape[0]
    if ne > DENSE_MAX_EDGES:
        Z[:] = 0.0
        tree_solve(Qe, c, Z, parents, order, S, c, Z)
    else:
        _cho_solve(S[ne * ne:2 * ne * ne].reshape((ne, ne)), c)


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
    """M <- M^-1 for a small SPD d x d matrix, via Cholesky in T; False if not PD."""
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
def tree_factor(Qe, parents, order, inv_m, S):
    """Factor J = L_e ⊙ Q_e Q_e^T along the tree, in O(n); False if J is singular.

    Leaves to root, each subtree hanging from node i answers a force f at i with the acceleration
    A_i f + b_i, where A_i = (m_i I + Σ_children r_c r_cᵀ / s_c)^-1 and s_c = r_cᵀ A_c r_c: the
    articulated-body elimination of the KKT system [M Aᵀ; A 0] of the constrained Euler-Lagrange
    equation (eq. (EL) with the twice-differentiated eq. (hol)), leaves first, without fill-in.
    A star, whose J is dense, costs no more than a chain.
    """
    n, d = Qe.shape[0] + 1, Qe.shape[1]
    A, s, _, T = _tree_views(S, n, d)
    for i in range(n):
        for a in range(d):
            for c in range(d):
                A[i, a, c] = 0.0
            A[i, a, a] = 1.0 / inv_m[i]
    for p in range(n - 1, -1, -1):  # children before parents
        i = order[p]
        if not _spd_inverse(A[i], T):
            return False
        if i == 0:
            break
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


@_jit
def tree_solve(Qe, c, G, parents, order, S, lam, acc):
    """Given :func:`tree_factor`, solve for the multipliers and the node accelerations of

        M Q̈ + D Λ Q_e = G,   r_jᵀ (q̈_head − q̈_tail) = −c_j  for every edge j.

    With G = F − M G_grav and c_j = |ṙ_ej|² this is Theorem 1: lambda of eq. (Lambda) and Q̈ of
    eq. (consensus). With G = 0 it returns lambda = J^-1 c, the solve the projection needs.
    """
    n, d = G.shape
    A, s, b, _ = _tree_views(S, n, d)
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


@_jit
def accelerations_one(Q, Qd, F, parents, order, inv_m, g, Qe, Qed, S, lam, Qdd):
    """Theorem 1: lambda in closed form (eq. (Lambda)), then Q̈ = -M^-1 L_w Q + M^-1 F - G
    (eq. (consensus)). Returns False if J is singular. See :func:`accelerations_from_edges`.
    """
    edge_coordinates_one(Q, parents, Qe)
    edge_coordinates_one(Qd, parents, Qed)
    return accelerations_from_edges(Qe, Qed, F, parents, order, inv_m, g, S, lam, Qdd)


@_jit_inline
def accelerations_from_edges(Qe, Qed, F, parents, order, inv_m, g, S, lam, Qdd):
    """Theorem 1 given Q_e = D^T Q and Q̇_e, by :func:`factor` and :func:`solve`:
    lambda = J^-1 diagV(D^T M^-1 F Q_e^T + Q̇_e Q̇_e^T), and Q̈ with Gamma = L_w Q = D Lambda Q_e
    (eq. (Gamma)). ``lam`` doubles as scratch for |ṙ_ej|^2. S must hold :func:`solver_init`'s
    data.
    """
    n, d = F.shape
    if not factor(Qe, parents, order, inv_m, S):
        return False
    for j in range(n - 1):
        v = 0.0
        for a in range(d):
            v += Qed[j, a] * Qed[j, a]
        lam[j] = v
    for i in range(n):  # Qdd holds G = F - M g e_d until solve overwrites it
        for a in range(d):
            Qdd[i, a] = F[i, a]
        Qdd[i, d - 1] -= g / inv_m[i]
    solve(Qe, lam, Qdd, parents, order, inv_m, S, lam, Qdd)
    return True


@_jit_inline
def edge_inputs_one(Qe, Qed, Rd, Rd_dot, Rd_ddot, kc, kv, W, s, lengths, U):
    """U of Section IV: u_j = P_j(-k_c e_c,j - k_v e_v,j + r̈_ej,d + w_j) + s_j n̂_j.

    eq. (proposed_future_control) with two extra inputs an agent can drive: w_j, projected like the
    PD term, and s_j along n̂_j = r_ej rotated by +90 degrees over l_j (planar systems only; pass
    s = 0 otherwise). P_j = I - r_ej r_ej^T / l_j^2 is applied with |r_ej|^2 in place of l_j^2,
    equal on the constraint manifold, so that u_j ⊥ r_ej holds exactly also at RK stages off it
    (Proposition 1).
    """
    ne, d = Qe.shape
    for j in range(ne):
        rr = 0.0
        ra = 0.0
        for a in range(d):
            v = (
                -kc[j] * (Qe[j, a] - Rd[j, a])
                - kv[j] * (Qed[j, a] - Rd_dot[j, a])
                + Rd_ddot[j, a]
                + W[j, a]
            )
            U[j, a] = v
            rr += Qe[j, a] * Qe[j, a]
            ra += Qe[j, a] * v
        c = ra / rr
        for a in range(d):
            U[j, a] -= c * Qe[j, a]
        if s[j] != 0.0:
            U[j, 0] -= s[j] * Qe[j, 1] / lengths[j]
            U[j, 1] += s[j] * Qe[j, 0] / lengths[j]


@_jit_inline
def recursive_forces_one(U, f_l, parents, order, m, inv_m, g, F):
    """The decentralized follower law, Section IV-B: f_i = f̄_i + m_i g e_2 with
    f̄_i = m_i (f̄_k / m_k + u_j) for edge e_j = (v_k, v_i), and f̄_1 = f_l at the leader.

    Walks the tree from the root; each node uses only its upstream node's force and its own edge's
    input. Equals the matrix form F = M(1 f_l^T / m_1 + G + H^T U), eq. (proposed_controller).
    F holds f̄ until the last loop adds gravity compensation.
    """
    n, d = F.shape
    for a in range(d):
        F[0, a] = f_l[a]
    for p in range(1, n):
        i = order[p]
        k = parents[i]
        for a in range(d):
            F[i, a] = m[i] * (F[k, a] * inv_m[k] + U[i - 1, a])
    for i in range(n):
        F[i, d - 1] += m[i] * g


@_jit_inline
def project_one(Q, Qd, parents, order, inv_m, lengths, Qe, Qed, S, mu, Z):
    """Mass-weighted projection onto the position and velocity constraints; returns a status.

    Positions: Newton on h_j(Q) = 0 (eq. (hol)) along internal constraint forces,
    Q <- Q - M^-1 D diag(mu) Q_e with J mu = diagV(Q_e Q_e^T - l^2)/2. Velocities: the constraint
    of eq. (vel_const) is linear, so one solve J nu = diagV(Q_e Q̇_e^T) is exact. Both corrections
    are internal forces, so the centre of mass and the total momentum are unchanged. The solves
    with J are :func:`solve_J` (Z: (n, d) scratch). Returns SINGULAR if J is not positive
    definite and DIVERGED if Newton does not converge.
    """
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
        if not factor(Qe, parents, order, inv_m, S):
            return SINGULAR
        solve_J(Qe, mu, parents, order, inv_m, S, Z)
        subtract_internal(Q, mu, Qe, parents, inv_m)
    edge_coordinates_one(Q, parents, Qe)
    edge_coordinates_one(Qd, parents, Qed)
    for j in range(ne):
        w = 0.0
        for a in range(d):
            w += Qe[j, a] * Qed[j, a]
        mu[j] = w
    # J nu = w, with J from the last Newton step: O(|h|) away from J(Q), itself O(h^5)
    solve_J(Qe, mu, parents, order, inv_m, S, Z)
    subtract_internal(Qd, mu, Qe, parents, inv_m)
    return OK


@_jit
def _all_finite(X):
    for v in X.ravel():
        if not np.isfinite(v):
            return False
    return True


@_jit_inline
def _rhs(Q, Qd, idx, controlled, f_l, Rd, Rd_dot, Rd_ddot, kc, kv, W, s, parents, order, m,
         inv_m, lengths, g, Qe, Qed, S, U, F, lam, Qdd):
    """Right-hand side at stage sample ``idx``: the force law, then Theorem 1."""
    edge_coordinates_one(Q, parents, Qe)
    edge_coordinates_one(Qd, parents, Qed)
    if controlled:
        edge_inputs_one(Qe, Qed, Rd[idx], Rd_dot[idx], Rd_ddot[idx], kc, kv, W, s, lengths, U)
        recursive_forces_one(U, f_l[idx], parents, order, m, inv_m, g, F)
    else:
        F[:] = 0.0
    return accelerations_from_edges(Qe, Qed, F, parents, order, inv_m, g, S, lam, Qdd)


@_jit
def workspace_size(n, d):
    """Floats of scratch memory :func:`integrate_one` needs for n nodes in d dimensions: O(n)."""
    return (n - 1) * (3 * d + 1) + n * d * 12 + solver_size(n, d)


@_jit_inline
def _workspace(work, n, d):
    """Views into one flat scratch array, so that the hot loop never allocates."""
    ne = n - 1
    o = 0
    Qe = work[o:o + ne * d].reshape((ne, d))
    o += ne * d
    Qed = work[o:o + ne * d].reshape((ne, d))
    o += ne * d
    U = work[o:o + ne * d].reshape((ne, d))
    o += ne * d
    S = work[o:o + solver_size(n, d)]
    o += solver_size(n, d)
    Z = work[o:o + n * d].reshape((n, d))
    o += n * d
    lam = work[o:o + ne]
    o += ne
    F = work[o:o + n * d].reshape((n, d))
    o += n * d
    kq = work[o:o + 4 * n * d].reshape((4, n, d))
    o += 4 * n * d
    kv_ = work[o:o + 4 * n * d].reshape((4, n, d))
    o += 4 * n * d
    Qt = work[o:o + n * d].reshape((n, d))
    o += n * d
    Qdt = work[o:o + n * d].reshape((n, d))
    return Qe, Qed, U, S, Z, lam, F, kq, kv_, Qt, Qdt


@_jit
def integrate_one(Q, Qd, h, n_steps, record_every, controlled, f_l, Rd, Rd_dot, Rd_ddot, kc, kv,
                  W, s, parents, order, m, inv_m, lengths, g, Q_rec, Qd_rec, F_rec, lam_rec,
                  work):
    """Advance one system ``n_steps`` RK4 steps of size ``h``, projecting after each step.

    Exogenous inputs are sampled at the RK4 stage times: index 2k is t_k, 2k+1 is t_k + h/2, so
    ``f_l`` has shape (2 n_steps + 1, d) and ``Rd`` (2 n_steps + 1, n-1, d). The controller is
    evaluated at every stage, as the continuous-time law of the paper. Every ``record_every`` steps
    (and at the end) the state, F and lambda are written to the ``*_rec`` arrays. On failure the
    state is left at the last good step and the status code is returned. ``work`` is scratch
    memory of :func:`workspace_size` floats.
    """
    n, d = Q.shape
    Qe, Qed, U, S, Z, lam, F, kq, kv_, Qt, Qdt = _workspace(work, n, d)
    solver_init(parents, inv_m, S)
    r = 0
    for step in range(n_steps + 1):
        idx = 2 * step
        ok = _rhs(Q, Qd, idx, controlled, f_l, Rd, Rd_dot, Rd_ddot, kc, kv, W, s, parents, order,
                  m, inv_m, lengths, g, Qe, Qed, S, U, F, lam, kv_[0])
        if not ok:
            return SINGULAR if _all_finite(F) else NONFINITE
        if step % record_every == 0 or step == n_steps:
            if not (_all_finite(F) and _all_finite(lam)):
                return NONFINITE
            if r < Q_rec.shape[0]:
                Q_rec[r] = Q
                Qd_rec[r] = Qd
                F_rec[r] = F
                lam_rec[r] = lam
            r += 1
        if step == n_steps:
            break
        kq[0] = Qd
        for stage in range(1, 4):
            c = 0.5 * h if stage < 3 else h
            for i in range(n):
                for a in range(d):
                    Qt[i, a] = Q[i, a] + c * kq[stage - 1, i, a]
                    Qdt[i, a] = Qd[i, a] + c * kv_[stage - 1, i, a]
            kq[stage] = Qdt
            sidx = idx + 1 if stage < 3 else idx + 2
            ok = _rhs(Qt, Qdt, sidx, controlled, f_l, Rd, Rd_dot, Rd_ddot, kc, kv, W, s, parents,
                      order, m, inv_m, lengths, g, Qe, Qed, S, U, F, lam, kv_[stage])
            if not ok:
                return SINGULAR if _all_finite(F) and _all_finite(Qt) and _all_finite(Qdt) \
                    else NONFINITE
        for i in range(n):
            for a in range(d):
                Qt[i, a] = Q[i, a] + h / 6.0 * (
                    kq[0, i, a] + 2.0 * kq[1, i, a] + 2.0 * kq[2, i, a] + kq[3, i, a])
                Qdt[i, a] = Qd[i, a] + h / 6.0 * (
                    kv_[0, i, a] + 2.0 * kv_[1, i, a] + 2.0 * kv_[2, i, a] + kv_[3, i, a])
        if not (_all_finite(Qt) and _all_finite(Qdt)):
            return NONFINITE
        code = project_one(Qt, Qdt, parents, order, inv_m, lengths, Qe, Qed, S, lam, Z)
        if code != OK:
            return code
        if not (_all_finite(Qt) and _all_finite(Qdt)):
            return NONFINITE
        Q[:] = Qt
        Qd[:] = Qdt
    return OK


@_jit
def integrate(Q, Qd, h, n_steps, record_every, controlled, f_l, Rd, Rd_dot, Rd_ddot, kc, kv, W,
              s, parents, order, m, inv_m, lengths, g, Q_rec, Qd_rec, F_rec, lam_rec, status):
    """Batched :func:`integrate_one`: every per-system array has a leading axis of size B.

    Q, Qd: (B, n, d), updated in place. f_l: (B, S, d); Rd, Rd_dot, Rd_ddot: (B, S, n-1, d) with
    S = 2 n_steps + 1; kc, kv, s: (B, n-1); W: (B, n-1, d). Records: (B, R, ...). status: (B,).
    """
    work = np.empty(workspace_size(Q.shape[1], Q.shape[2]))
    for b in range(Q.shape[0]):
        status[b] = integrate_one(
            Q[b], Qd[b], h, n_steps, record_every, controlled, f_l[b], Rd[b], Rd_dot[b],
            Rd_ddot[b], kc[b], kv[b], W[b], s[b], parents, order, m, inv_m, lengths, g,
            Q_rec[b], Qd_rec[b], F_rec[b], lam_rec[b], work)


@_jit
def accelerations(Q, Qd, F, parents, order, inv_m, g, Qdd, lam, status):
    """Batched :func:`accelerations_one`: Q, Qd, F, Qdd (B, n, d); lam (B, n-1)."""
    B, n, d = Q.shape
    Qe = np.empty((n - 1, d))
    Qed = np.empty((n - 1, d))
    S = np.empty(solver_size(n, d))
    solver_init(parents, inv_m, S)
    for b in range(B):
        ok = accelerations_one(Q[b], Qd[b], F[b], parents, order, inv_m, g, Qe, Qed, S, lam[b],
                               Qdd[b])
        status[b] = OK if ok else SINGULAR


@_jit
def edge_inputs(Qe, Qed, Rd, Rd_dot, Rd_ddot, kc, kv, W, s, lengths, U):
    """Batched :func:`edge_inputs_one`: all arrays with a leading axis B; lengths (n-1,)."""
    for b in range(Qe.shape[0]):
        edge_inputs_one(Qe[b], Qed[b], Rd[b], Rd_dot[b], Rd_ddot[b], kc[b], kv[b], W[b], s[b],
                        lengths, U[b])


@_jit
def recursive_forces(U, f_l, parents, order, m, g, F):
    """Batched :func:`recursive_forces_one`: U (B, n-1, d), f_l (B, d), F (B, n, d)."""
    inv_m = 1.0 / m
    for b in range(U.shape[0]):
        recursive_forces_one(U[b], f_l[b], parents, order, m, inv_m, g, F[b])
