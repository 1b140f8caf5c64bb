"""Property-based tests (hypothesis) of the graph identities and dynamics of Sections II-IV.

Trees are drawn as parent arrays (parents[i] in range(i)) and, half of the time, relabelled and
re-ordered before being passed to ``Tree.from_edges``. States are drawn ON the constraint manifold
(eq. hol and eq. vel_const hold exactly). All references are plain numpy from ``tree.edges``.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sar_gym
from sar_gym import control

GRAVITY = 9.81
SETTINGS = settings(max_examples=50, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------------------------
# strategies and references
# --------------------------------------------------------------------------------------------
@st.composite
def trees(draw, max_nodes=9):
    """(tree, input_edges): a random arborescence, possibly with shuffled labels and edge order."""
    n = draw(st.integers(2, max_nodes))
    parents = [-1] + [draw(st.integers(0, i - 1)) for i in range(1, n)]
    if not draw(st.booleans()):
        return sar_gym.Tree(parents), [(parents[i], i) for i in range(1, n)]
    perm = draw(st.permutations(range(n)))
    names = [f"v{p}" if draw(st.booleans()) else p + 100 for p in perm]
    edges = [(names[parents[i]], names[i]) for i in range(1, n)]
    edges = [edges[k] for k in draw(st.permutations(range(n - 1)))]
    return sar_gym.Tree.from_edges(edges), edges


@st.composite
def systems(draw):
    """(tree, system, masses, lengths, rng)."""
    tree, _ = draw(trees())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = tree.n_nodes
    masses = np.exp(rng.uniform(np.log(0.1), np.log(10.0), n))
    lengths = rng.uniform(0.1, 3.0, n - 1)
    system = sar_gym.SARSystem(tree, masses=masses, lengths=lengths, gravity=GRAVITY, dim=2)
    return tree, system, masses, lengths, rng


def ref_edges(tree):
    return [(int(t), int(h)) for t, h in np.asarray(tree.edges)]


def ref_incidence(edges, n):
    """Definition 2."""
    D = np.zeros((n, len(edges)))
    for j, (t, h) in enumerate(edges):
        D[h, j] = 1.0
        D[t, j] = -1.0
    return D


def ref_head_matrix(edges, n):
    """Lemma 4: H[j, i] = 1 iff edge j lies on the root-to-i path (i in e_j's head component)."""
    edge_of_head = {h: j for j, (_, h) in enumerate(edges)}
    parent = {h: t for t, h in edges}
    H = np.zeros((len(edges), n))
    for i in range(n):
        v = i
        while v in edge_of_head:
            H[edge_of_head[v], i] = 1.0
            v = parent[v]
    return H


def manifold_state(edges, n, lengths, rng):
    """Root position/velocity + rod angles/rates; returns (Q, Qdot) on the manifold."""
    edge_of_head = {h: j for j, (_, h) in enumerate(edges)}
    parent = {h: t for t, h in edges}
    kids = {i: [] for i in range(n)}
    for t, h in edges:
        kids[t].append(h)
    order = [next(i for i in range(n) if i not in edge_of_head)]
    for v in order:
        order.extend(kids[v])
    theta = rng.uniform(-np.pi, np.pi, len(edges))
    omega = 2.0 * rng.standard_normal(len(edges))
    Q = np.zeros((n, 2))
    Qdot = np.zeros((n, 2))
    Q[order[0]] = 3 * rng.standard_normal(2)
    Qdot[order[0]] = rng.standard_normal(2)
    for v in order[1:]:
        j = edge_of_head[v]
        u = np.array([np.cos(theta[j]), np.sin(theta[j])])
        Q[v] = Q[parent[v]] + lengths[j] * u
        Qdot[v] = Qdot[parent[v]] + lengths[j] * omega[j] * np.array([-u[1], u[0]])
    return Q, Qdot


def kkt_lambda_qdd(edges, masses, Q, Qdot, F, g=GRAVITY):
    """Saddle-point solve of eq. (EL) with constraints eq. (hol); multiplier = paper's lambda."""
    n, d = Q.shape
    k, N = len(edges), n * d
    A = np.zeros((k, N))
    c = np.zeros(k)
    for j, (t, h) in enumerate(edges):
        r, v = Q[h] - Q[t], Qdot[h] - Qdot[t]
        A[j, h * d : (h + 1) * d] += r
        A[j, t * d : (t + 1) * d] -= r
        c[j] = -v @ v
    grav = np.zeros((n, d))
    grav[:, 1] = g
    K = np.block([[np.diag(np.repeat(masses, d)), A.T], [A, np.zeros((k, k))]])
    sol = np.linalg.solve(K, np.concatenate([(F - masses[:, None] * grav).ravel(), c]))
    return sol[N:], sol[:N].reshape(n, d)


def close(a, b, rtol=1e-9):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (a.shape, b.shape)
    scale = max(1.0, float(np.max(np.abs(b))) if b.size else 1.0)
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


# --------------------------------------------------------------------------------------------
# graph (Section II)
# --------------------------------------------------------------------------------------------
@SETTINGS
@given(trees())
def test_from_edges_preserves_structure(data):
    """Definition 1: relabelling keeps the arborescence; tree.labels maps back to input labels,
    every non-root node is the head of exactly one edge (Lemma 1), order is root-to-leaf."""
    tree, input_edges = data
    n = tree.n_nodes
    assert tree.n_edges == n - 1 == len(input_edges)
    edges = ref_edges(tree)
    index = {lab: i for i, lab in enumerate(tree.labels)}
    assert {(index[t], index[h]) for t, h in input_edges} == set(edges)
    heads = sorted(h for _, h in edges)
    assert heads == list(range(1, n))  # node 0 is the root
    pos = {int(v): k for k, v in enumerate(tree.order)}
    assert sorted(pos) == list(range(n)) and pos[0] == 0
    assert all(pos[t] < pos[h] for t, h in edges)
    for i, kids in enumerate(tree.children):
        assert sorted(int(c) for c in kids) == sorted(h for t, h in edges if t == i)


@SETTINGS
@given(trees())
def test_incidence_and_head_matrix(data):
    """Definition 2, Lemmas 2-4: D matches its definition, D^T 1 = 0, rank D = n-1, H matches
    its head-component definition and H D = I."""
    tree, _ = data
    n = tree.n_nodes
    edges = ref_edges(tree)
    D = np.asarray(tree.incidence)
    H = np.asarray(tree.head_matrix)
    np.testing.assert_array_equal(D, ref_incidence(edges, n))
    np.testing.assert_array_equal(H, ref_head_matrix(edges, n))
    np.testing.assert_array_equal(D.T @ np.ones(n), np.zeros(n - 1))
    assert np.linalg.matrix_rank(D) == n - 1
    np.testing.assert_array_equal(H @ D, np.eye(n - 1))
    np.testing.assert_array_equal(H[:, 0], np.zeros(n - 1))  # no head component holds the root


@SETTINGS
@given(trees(), st.integers(0, 2**32 - 1))
def test_laplacians(data, seed):
    """Definitions 4-5: L_w = D W_e D^T (L_w 1 = 0, PSD) and L_e = D^T W_n D (PD for W_n > 0)."""
    tree, _ = data
    n = tree.n_nodes
    rng = np.random.default_rng(seed)
    D = ref_incidence(ref_edges(tree), n)
    w = rng.uniform(0.1, 5, n - 1)
    wn = rng.uniform(0.1, 5, n)
    Lw = np.asarray(tree.laplacian(w))
    Le = np.asarray(tree.edge_laplacian(wn))
    close(Lw, D @ np.diag(w) @ D.T, 1e-13)
    close(Le, D.T @ np.diag(wn) @ D, 1e-13)
    close(Lw @ np.ones(n), np.zeros(n), 1e-12)
    assert np.linalg.eigvalsh(Lw).min() > -1e-10
    assert np.linalg.eigvalsh(Le).min() > 0


# --------------------------------------------------------------------------------------------
# dynamics (Section III)
# --------------------------------------------------------------------------------------------
@SETTINGS
@given(systems())
def test_L_e_and_J_positive_definite(data):
    """Theorem 1 proof: L_e = D^T M^-1 D is PD; J = L_e (Hadamard) Q_e Q_e^T is PD on the
    manifold (Djokovic's Lemma 1), and min_eig_J is its smallest eigenvalue."""
    tree, system, masses, lengths, rng = data
    n = tree.n_nodes
    edges = ref_edges(tree)
    D = ref_incidence(edges, n)
    Le = D.T @ np.diag(1 / masses) @ D
    close(system.L_e, Le, 1e-13)
    assert np.linalg.eigvalsh(Le).min() > 0
    Q, _ = manifold_state(edges, n, lengths, rng)
    Qe = D.T @ Q
    close(system.edge_coordinates(Q), Qe, 1e-13)
    J = Le * (Qe @ Qe.T)
    close(system.J(Q), J, 1e-12)
    eig = np.linalg.eigvalsh(J).min()
    assert eig > 0
    np.testing.assert_allclose(system.min_eig_J(Q), eig, rtol=1e-8, atol=1e-12)


@SETTINGS
@given(systems())
def test_accelerations_satisfy_constraints(data):
    """Theorem 1 proof: d_j^T Qdd Q^T d_j + |Qdot^T d_j|^2 = 0 for every edge, and in D^T form
    diagV(D^T Qdd Q_e^T + Qdot_e Qdot_e^T) = 0; the drawn state satisfies eq. (hol) and
    eq. (vel_const) diagV(D^T Qdot Q^T D) = 0."""
    tree, system, masses, lengths, rng = data
    n = tree.n_nodes
    edges = ref_edges(tree)
    D = ref_incidence(edges, n)
    Q, Qdot = manifold_state(edges, n, lengths, rng)
    assert system.constraint_residual(Q) < 1e-12
    np.testing.assert_allclose(np.diag(D.T @ Qdot @ Q.T @ D), 0, atol=1e-12)
    F = rng.standard_normal((n, 2)) * 5 * masses[:, None]
    Qdd, _ = system.accelerations(Q, Qdot, F)
    Qdd = np.asarray(Qdd)
    scale = max(1.0, np.abs(Qdd).max()) * max(1.0, lengths.max())
    for j in range(n - 1):
        dj = D[:, j]
        val = dj @ Qdd @ Q.T @ dj + np.sum((Qdot.T @ dj) ** 2)
        assert abs(val) < 1e-9 * scale, (j, val)
    Qe, Qe_dot = D.T @ Q, D.T @ Qdot
    np.testing.assert_allclose(np.diag(D.T @ Qdd @ Qe.T + Qe_dot @ Qe_dot.T), 0,
                               atol=1e-9 * scale)


@SETTINGS
@given(systems())
def test_constraint_forces_and_equation_of_motion(data):
    """eqs. (Gamma_thm), (EL), (consensus): Gamma = L_w(lambda) Q = D Lambda D^T Q and
    M Qdd + M G + Gamma = F."""
    tree, system, masses, lengths, rng = data
    n = tree.n_nodes
    edges = ref_edges(tree)
    D = ref_incidence(edges, n)
    Q, Qdot = manifold_state(edges, n, lengths, rng)
    F = rng.standard_normal((n, 2)) * 5 * masses[:, None]
    Qdd, lam = system.accelerations(Q, Qdot, F)
    Gamma = np.asarray(system.constraint_forces(Q, Qdot, F))
    close(Gamma, D @ np.diag(lam) @ D.T @ Q)
    close(Gamma, np.asarray(tree.laplacian(lam)) @ Q)
    grav = np.zeros((n, 2))
    grav[:, 1] = GRAVITY
    close(masses[:, None] * (np.asarray(Qdd) + grav) + Gamma, F)
    close(system.G, grav, 1e-15)
    close(system.M, np.diag(masses), 1e-15)


@SETTINGS
@given(systems())
def test_closed_form_lambda_equals_kkt(data):
    """eq. (Lambda): the closed-form lambda (and Qdd) equal the KKT solution of eq. (EL) +
    eq. (hol), independently assembled, to 1e-9 relative."""
    tree, system, masses, lengths, rng = data
    n = tree.n_nodes
    edges = ref_edges(tree)
    Q, Qdot = manifold_state(edges, n, lengths, rng)
    F = rng.standard_normal((n, 2)) * 5 * masses[:, None]
    lam_ref, Qdd_ref = kkt_lambda_qdd(edges, masses, Q, Qdot, F)
    close(system.multipliers(Q, Qdot, F), lam_ref)
    Qdd, lam = system.accelerations(Q, Qdot, F)
    close(lam, lam_ref)
    close(Qdd, Qdd_ref)


@SETTINGS
@given(systems())
def test_energy_and_residual(data):
    """Energy = kinetic + sum_i m_i g y_i; constraint_residual = max_j ||r_ej| - l_j| (eq. hol)."""
    tree, system, masses, lengths, rng = data
    n = tree.n_nodes
    edges = ref_edges(tree)
    Q, Qdot = manifold_state(edges, n, lengths, rng)
    E = 0.5 * np.sum(masses[:, None] * Qdot**2) + GRAVITY * np.sum(masses * Q[:, 1])
    np.testing.assert_allclose(system.energy(Q, Qdot), E, rtol=1e-12, atol=1e-12)
    Qp = Q + 0.01 * rng.standard_normal(Q.shape)
    res = max(abs(np.linalg.norm(Qp[h] - Qp[t]) - lengths[j]) for j, (t, h) in enumerate(edges))
    np.testing.assert_allclose(system.constraint_residual(Qp), res, rtol=1e-9, atol=1e-14)


# --------------------------------------------------------------------------------------------
# control (Section IV)
# --------------------------------------------------------------------------------------------
@SETTINGS
@given(systems())
def test_edge_control_orthogonal_and_lambda_free(data):
    """eq. (final_control_u) with the projection P_j: u_j = P_j(-kc e_c - kv e_v + rdd_d) is
    orthogonal to r_ej, so by Proposition 1 lambda under F = M(1 f_l^T/m_1 + G + H^T U) is the
    F = 0 lambda; force_recursive == force_matrix_form (eq. feedback_control)."""
    tree, system, masses, lengths, rng = data
    n = tree.n_nodes
    edges = ref_edges(tree)
    D = ref_incidence(edges, n)
    Q, Qdot = manifold_state(edges, n, lengths, rng)
    Qe, Qe_dot = D.T @ Q, D.T @ Qdot
    P = np.asarray(control.projection(Qe))
    P_ref = np.eye(2)[None] - np.einsum("ja,jb->jab", Qe, Qe) / np.sum(Qe**2, 1)[:, None, None]
    close(P, P_ref, 1e-13)
    close(np.einsum("jab,jb->ja", P, Qe), np.zeros_like(Qe), 1e-12)
    Qd, Qd_dot, Qd_ddot = (rng.standard_normal(Qe.shape) for _ in range(3))
    kc, kv = rng.uniform(0.5, 20), rng.uniform(0.5, 20)
    U = np.asarray(control.edge_control(Qe, Qe_dot, Qd, Qd_dot, Qd_ddot, kc, kv))
    U_ref = np.einsum("jab,jb->ja", P_ref, -kc * (Qe - Qd) - kv * (Qe_dot - Qd_dot) + Qd_ddot)
    close(U, U_ref, 1e-12)
    np.testing.assert_allclose(np.sum(U * Qe, 1), 0, atol=1e-11 * max(1, np.abs(U).max()))
    f_l = rng.standard_normal(2) * 3
    F = np.asarray(control.force_matrix_form(system, U, f_l))
    F_rec = np.asarray(control.force_recursive(system, U, f_l))
    np.testing.assert_allclose(F_rec, F, rtol=1e-12, atol=1e-12 * max(1, np.abs(F).max()))
    lam_ref, _ = kkt_lambda_qdd(edges, masses, Q, Qdot, np.zeros((n, 2)))
    close(system.multipliers(Q, Qdot, F), lam_ref)
    close(system.edge_accelerations(Q, Qdot, F), -system.L_e @ (lam_ref[:, None] * Qe) + U)
