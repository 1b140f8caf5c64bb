"""Cross-checks of sar_gym against independent formulations of the same physics.

Every reference below is written from the paper (Lane & Hyun, Sections II-IV) in plain numpy,
using only the tree's structure (``tree.edges``) and the physical parameters; nothing is copied
from sar_gym's output.

* KKT: the constrained Euler-Lagrange equations (eq. EL) with the rod constraints h_j (eq. hol)
  solved as one saddle-point system.
* Minimal coordinates: root position plus the absolute angle of every rod, the classical
  Lagrangian M(q) q'' + C(q, q') q' + N(q) = tau of Section III-A.
* Proposition 1 / Corollary 2 / eq. (recursive follower): lambda is control independent when
  D^T M^-1 F = U with u_j orthogonal to r_ej.
* Corollary 1: edge dynamics Q_e'' = -L_e Lambda Q_e + D^T M^-1 F.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import sar_gym
from sar_gym import control

GRAVITY = 9.81


# --------------------------------------------------------------------------------------------
# Independent reference implementations (structure from tree.edges only)
# --------------------------------------------------------------------------------------------
def ref_edges(tree) -> list[tuple[int, int]]:
    """(tail, head) pairs of the arborescence."""
    return [(int(t), int(h)) for t, h in np.asarray(tree.edges)]


def ref_incidence(edges, n: int) -> np.ndarray:
    """D of Definition 2: +1 at the head, -1 at the tail of each edge."""
    D = np.zeros((n, len(edges)))
    for j, (t, h) in enumerate(edges):
        D[h, j] = 1.0
        D[t, j] = -1.0
    return D


def ref_root(edges, n: int) -> int:
    """The one node that is never a head."""
    heads = {h for _, h in edges}
    (root,) = [i for i in range(n) if i not in heads]
    return root


def ref_bfs(edges, n: int) -> list[int]:
    """Nodes in an order where every tail precedes its head."""
    kids: dict[int, list[int]] = {i: [] for i in range(n)}
    for t, h in edges:
        kids[t].append(h)
    order = [ref_root(edges, n)]
    for v in order:
        order.extend(kids[v])
    return order


def ref_path_matrix(edges, n: int) -> np.ndarray:
    """P[i, j] = 1 iff edge j lies on the directed path from the root to node i."""
    edge_of_head = {h: j for j, (_, h) in enumerate(edges)}
    parent = {h: t for t, h in edges}
    P = np.zeros((n, len(edges)))
    for i in range(n):
        v = i
        while v in edge_of_head:
            P[i, edge_of_head[v]] = 1.0
            v = parent[v]
    return P


def manifold_state(edges, n, lengths, rng, omega_scale=1.5):
    """A random (Q, Qdot) on the constraint manifold: eq. (hol) and eq. (vel_const) hold."""
    edge_of_head = {h: j for j, (_, h) in enumerate(edges)}
    parent = {h: t for t, h in edges}
    theta = rng.uniform(-np.pi, np.pi, len(edges))
    omega = omega_scale * rng.standard_normal(len(edges))
    Q = np.zeros((n, 2))
    Qdot = np.zeros((n, 2))
    order = ref_bfs(edges, n)
    Q[order[0]] = rng.standard_normal(2)
    Qdot[order[0]] = rng.standard_normal(2)
    for v in order[1:]:
        j = edge_of_head[v]
        c, s = np.cos(theta[j]), np.sin(theta[j])
        Q[v] = Q[parent[v]] + lengths[j] * np.array([c, s])
        Qdot[v] = Qdot[parent[v]] + lengths[j] * omega[j] * np.array([-s, c])
    return Q, Qdot


def kkt_solve(edges, masses, Q, Qdot, F, g=GRAVITY):
    """Solve [M_big A^T; A 0][vec Qdd; nu] = [vec(F - M G); -|Qdot^T d_j|^2] (eqs. hol, EL).

    vec is row-major (node-major). Row j of A is the gradient of h_j = |Q^T d_j|^2/2 - l_j^2/2,
    i.e. vec(d_j r_ej^T) = vec(A_j^T) (eq. Aj). The first block row reads
    M Qdd + sum_j nu_j A_j^T = F - M G, which is eq. (EL) with Gamma = sum_j lambda_j A_j^T,
    so nu is exactly the paper's lambda (positive = rod in tension). The second block row is the
    second time derivative of h_j: grad h_j . vec(Qdd) + |Qdot^T d_j|^2 = 0.
    """
    n, d = Q.shape
    k = len(edges)
    N = n * d
    A = np.zeros((k, N))
    c = np.zeros(k)
    for j, (t, h) in enumerate(edges):
        r = Q[h] - Q[t]
        v = Qdot[h] - Qdot[t]
        A[j, h * d : (h + 1) * d] += r
        A[j, t * d : (t + 1) * d] -= r
        c[j] = -v @ v
    grav = np.zeros((n, d))
    grav[:, -1] = g  # gravity along -e_d (y up in the plane)
    b = (F - masses[:, None] * grav).ravel()
    K = np.zeros((N + k, N + k))
    K[:N, :N] = np.diag(np.repeat(masses, d))
    K[:N, N:] = A.T
    K[N:, :N] = A
    sol = np.linalg.solve(K, np.concatenate([b, c]))
    return sol[:N].reshape(n, d), sol[N:]


class MinimalModel:
    """Classical Lagrangian model in minimal coordinates q = (x_root, y_root, theta_1..theta_k).

    r_root = (x, y); r_head(j) = r_tail(j) + l_j (cos theta_j, sin theta_j). With the node
    Jacobian Jq = d vec(Q) / dq, T = q'^T Jq^T M_big Jq q' / 2 and V = sum_i m_i g y_i, the
    Euler-Lagrange equations are
        Mq q'' + Jq^T M_big Jqdot q' + Jq^T vec(M G) = Jq^T vec(F),   Mq = Jq^T M_big Jq.
    """

    def __init__(self, edges, n, masses, lengths, g=GRAVITY):
        self.edges = list(edges)
        self.n = n
        self.k = len(self.edges)
        self.m = np.asarray(masses, dtype=float)
        self.ell = np.asarray(lengths, dtype=float)
        self.g = g
        self.P = ref_path_matrix(self.edges, n)
        self.Mbig = np.diag(np.repeat(self.m, 2))

    # coordinates <-> nodes
    def positions(self, q):
        th = q[2:]
        u = self.ell[:, None] * np.stack([np.cos(th), np.sin(th)], axis=1)
        return q[:2][None, :] + self.P @ u

    def jacobian(self, q):
        """Jq, shape (2n, 2 + k), rows row-major over (node, axis)."""
        th = q[2:]
        J = np.zeros((self.n, 2, 2 + self.k))
        J[:, 0, 0] = 1.0
        J[:, 1, 1] = 1.0
        J[:, 0, 2:] = self.P * (-self.ell * np.sin(th))[None, :]
        J[:, 1, 2:] = self.P * (self.ell * np.cos(th))[None, :]
        return J.reshape(2 * self.n, 2 + self.k)

    def jdot_qdot(self, q, qdot):
        """Jqdot q', shape (2n,): d/dt [l_j(-sin, cos) theta_j'] = l_j(-cos, -sin) theta_j'^2."""
        th, w = q[2:], qdot[2:]
        a = (self.ell * w**2)[:, None] * np.stack([-np.cos(th), -np.sin(th)], axis=1)
        return (self.P @ a).ravel()

    def mass_matrix(self, q):
        J = self.jacobian(q)
        return J.T @ self.Mbig @ J

    def gravity_vector(self, q):
        grav = np.zeros((self.n, 2))
        grav[:, 1] = self.g
        return self.jacobian(q).T @ (self.m[:, None] * grav).ravel()

    def qdd(self, q, qdot, F):
        J = self.jacobian(q)
        Mq = J.T @ self.Mbig @ J
        rhs = J.T @ np.asarray(F, dtype=float).ravel()
        rhs -= J.T @ self.Mbig @ self.jdot_qdot(q, qdot)
        rhs -= self.gravity_vector(q)
        return np.linalg.solve(Mq, rhs)

    def node_accelerations(self, q, qdot, F):
        """Qdd = Jq q'' + Jqdot q', reshaped to (n, 2)."""
        qdd = self.qdd(q, qdot, F)
        return (self.jacobian(q) @ qdd + self.jdot_qdot(q, qdot)).reshape(self.n, 2)

    def node_velocities(self, q, qdot):
        return (self.jacobian(q) @ qdot).reshape(self.n, 2)

    def from_nodes(self, Q, Qdot):
        """Minimal coordinates of a state on the manifold (inverse of positions/velocities)."""
        root = ref_root(self.edges, self.n)
        q = np.zeros(2 + self.k)
        qdot = np.zeros(2 + self.k)
        q[:2] = Q[root]
        qdot[:2] = Qdot[root]
        for j, (t, h) in enumerate(self.edges):
            r = Q[h] - Q[t]
            v = Qdot[h] - Qdot[t]
            q[2 + j] = np.arctan2(r[1], r[0])
            qdot[2 + j] = (r[0] * v[1] - r[1] * v[0]) / (r @ r)
        return q, qdot

    def energy(self, q, qdot):
        V = self.node_velocities(q, qdot)
        Q = self.positions(q)
        return 0.5 * np.sum(self.m[:, None] * V**2) + self.g * np.sum(self.m * Q[:, 1])


def make_system(tree, rng):
    """A random SARSystem with its (masses, lengths) for the given tree."""
    n = tree.n_nodes
    masses = rng.uniform(0.3, 3.0, n)
    lengths = rng.uniform(0.3, 2.0, n - 1)
    system = sar_gym.SARSystem(tree, masses=masses, lengths=lengths, gravity=GRAVITY, dim=2)
    return system, masses, lengths


def assert_close(actual, desired, rtol=1e-9):
    """Relative comparison scaled by the size of the reference array."""
    actual = np.asarray(actual, dtype=float)
    desired = np.asarray(desired, dtype=float)
    assert actual.shape == desired.shape, (actual.shape, desired.shape)
    scale = max(1.0, float(np.max(np.abs(desired))))
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=rtol * scale)


def perpendicular_U(Qe, rng):
    """Rows u_j = a_j * rot90(r_ej), orthogonal to r_ej (hypothesis of Proposition 1)."""
    a = rng.standard_normal(Qe.shape[0]) * 3.0
    return a[:, None] * np.stack([-Qe[:, 1], Qe[:, 0]], axis=1)


TREES = {
    "two_link": [-1, 0, 0],
    "five_link": [-1, 0, 0, 0, 3, 3],
    "chain2": [-1, 0],
    "chain5": [-1, 0, 1, 2, 3, 4],
    "star6": [-1, 0, 0, 0, 0, 0, 0],
    "mixed": [-1, 0, 1, 1, 0, 4, 5, 2],
}


def _random_parents(rng, n):
    return [-1] + [int(rng.integers(0, i)) for i in range(1, n)]


def all_trees():
    trees = [(name, sar_gym.Tree(p)) for name, p in TREES.items()]
    rng = np.random.default_rng(1234)
    for k in range(4):
        trees.append((f"random{k}", sar_gym.Tree(_random_parents(rng, int(rng.integers(3, 10))))))
    # relabelled through from_edges
    edges = [("hip", "knee"), ("torso", "hip"), ("torso", "head"), ("knee", "foot"), ("hip", "k2")]
    trees.append(("labelled", sar_gym.Tree.from_edges(edges)))
    return trees


_ALL_TREES = all_trees()
TREE_PARAMS = pytest.mark.parametrize(
    "tree", [t for _, t in _ALL_TREES], ids=[name for name, _ in _ALL_TREES]
)


# --------------------------------------------------------------------------------------------
# Sanity of the references themselves
# --------------------------------------------------------------------------------------------
def test_minimal_model_matches_paper_cart_mass_matrix():
    """Section III-A: the printed M(q) of two pendulums on a cart (q_2, q_3 from the downward
    vertical) equals the (x, theta_1, theta_2) block of the minimal model's Mq."""
    m = np.array([0.9, 0.4, 0.7])
    ell = np.array([1.3, 0.6])
    model = MinimalModel([(0, 1), (0, 2)], 3, m, ell)
    q2, q3 = 0.3, -1.1
    q = np.array([0.2, 0.5, q2 - np.pi / 2, q3 - np.pi / 2])  # theta = q - pi/2
    Mq = model.mass_matrix(q)[np.ix_([0, 2, 3], [0, 2, 3])]
    paper = np.array(
        [
            [m.sum(), m[1] * ell[0] * np.cos(q2), m[2] * ell[1] * np.cos(q3)],
            [m[1] * ell[0] * np.cos(q2), m[1] * ell[0] ** 2, 0.0],
            [m[2] * ell[1] * np.cos(q3), 0.0, m[2] * ell[1] ** 2],
        ]
    )
    np.testing.assert_allclose(Mq, paper, atol=1e-13)


def test_minimal_model_coriolis_matches_christoffel():
    """The Jqdot-based velocity term equals C(q, q')q' = Mdot q' - grad_q(q'^T Mq q')/2 computed
    by central finite differences of Mq (reference self-check)."""
    rng = np.random.default_rng(7)
    edges = ref_edges(sar_gym.Tree([-1, 0, 0, 0, 3, 3]))
    model = MinimalModel(edges, 6, rng.uniform(0.5, 2, 6), rng.uniform(0.5, 1.5, 5))
    q = rng.standard_normal(7)
    qd = rng.standard_normal(7)
    eps = 1e-6
    dM = [
        (model.mass_matrix(q + eps * e) - model.mass_matrix(q - eps * e)) / (2 * eps)
        for e in np.eye(7)
    ]
    Mdot = sum(qd[i] * dM[i] for i in range(7))
    cq = Mdot @ qd - 0.5 * np.array([qd @ dM[i] @ qd for i in range(7)])
    J = model.jacobian(q)
    ours = J.T @ model.Mbig @ model.jdot_qdot(q, qd)
    np.testing.assert_allclose(ours, cq, rtol=1e-6, atol=1e-7)


def test_kkt_two_body_spinning_tension():
    """eq. (EL) sign convention: two free masses spinning about each other need a rod tension
    mu |v_rel|^2 / l, i.e. lambda = mu |v_rel|^2 / l^2 > 0 (mu the reduced mass)."""
    m = np.array([0.7, 0.2])
    Q = np.array([[0.0, 0.0], [0.3, 0.4]])
    Qdot = np.array([[0.1, 0.0], [0.1 - 0.8, 0.6]])  # relative velocity (-0.8, 0.6) is orthogonal
    _, nu = kkt_solve([(0, 1)], m, Q, Qdot, np.zeros((2, 2)))
    mu = m[0] * m[1] / m.sum()
    np.testing.assert_allclose(nu, [mu * 1.0 / 0.25], rtol=1e-12)
    tree = sar_gym.Tree([-1, 0])
    system = sar_gym.SARSystem(tree, masses=m, lengths=[0.5], gravity=GRAVITY, dim=2)
    np.testing.assert_allclose(system.multipliers(Q, Qdot, np.zeros((2, 2))), nu, rtol=1e-10)


# --------------------------------------------------------------------------------------------
# (a) KKT system vs Theorem 1
# --------------------------------------------------------------------------------------------
@TREE_PARAMS
def test_theorem1_matches_kkt(tree):
    """Theorem 1, eqs. (consensus) and (Lambda): sar_gym's Qdd and lambda equal the solution of
    the full constrained Euler-Lagrange KKT system built from eq. (hol)."""
    rng = np.random.default_rng(tree.n_nodes * 31 + 5)
    system, masses, lengths = make_system(tree, rng)
    edges = ref_edges(tree)
    for _ in range(5):
        Q, Qdot = manifold_state(edges, tree.n_nodes, lengths, rng)
        F = 5.0 * rng.standard_normal((tree.n_nodes, 2))
        Qdd_ref, lam_ref = kkt_solve(edges, masses, Q, Qdot, F)
        Qdd, lam = system.accelerations(Q, Qdot, F)
        assert_close(lam, lam_ref)
        assert_close(Qdd, Qdd_ref)
        assert_close(system.multipliers(Q, Qdot, F), lam_ref)


# --------------------------------------------------------------------------------------------
# (b) Minimal coordinates
# --------------------------------------------------------------------------------------------
@TREE_PARAMS
def test_accelerations_match_minimal_coordinates(tree):
    """Theorem 1 vs the classical minimal-coordinate Lagrangian (Section III-A): node
    accelerations Jq q'' + Jqdot q' equal sar_gym's Qdd for random states and forces."""
    rng = np.random.default_rng(tree.n_nodes * 17 + 3)
    system, masses, lengths = make_system(tree, rng)
    edges = ref_edges(tree)
    model = MinimalModel(edges, tree.n_nodes, masses, lengths)
    for _ in range(5):
        Q, Qdot = manifold_state(edges, tree.n_nodes, lengths, rng)
        q, qdot = model.from_nodes(Q, Qdot)
        np.testing.assert_allclose(model.positions(q), Q, atol=1e-12)
        np.testing.assert_allclose(model.node_velocities(q, qdot), Qdot, atol=1e-12)
        F = 5.0 * rng.standard_normal((tree.n_nodes, 2))
        Qdd_ref = model.node_accelerations(q, qdot, F)
        Qdd, _ = system.accelerations(Q, Qdot, F)
        assert_close(Qdd, Qdd_ref, rtol=1e-8)


SCENARIOS = {
    "two_link": lambda: sar_gym.scenarios.two_link(),
    "five_link": lambda: sar_gym.scenarios.five_link(),
    "chain4": lambda: sar_gym.scenarios.chain(4),
    "star4": lambda: sar_gym.scenarios.star(4),
    "random5": lambda: sar_gym.scenarios.random_tree(5, seed=3),
}


def _scenario_params(sc):
    """(edges, n, masses, lengths, g) of a scenario's system from documented attributes."""
    system = sc.system
    tree = getattr(system, "tree", None)
    M = np.asarray(system.M, dtype=float)
    n = M.shape[0]
    masses = np.diag(M).copy()
    if tree is not None:
        edges = ref_edges(tree)
    else:  # pragma: no cover - fallback if SARSystem does not expose its tree
        pytest.skip("SARSystem has no .tree attribute")
    lengths = getattr(system, "lengths", None)
    if lengths is None:  # pragma: no cover
        Q0 = np.asarray(sc.Q0, dtype=float)
        lengths = np.array([np.linalg.norm(Q0[h] - Q0[t]) for t, h in edges])
    g = float(np.asarray(system.G)[0, 1])
    return edges, n, masses, np.asarray(lengths, dtype=float), g


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_accelerations_match_minimal_coordinates(name):
    """Theorem 1 vs minimal coordinates on the library's scenarios (incl. the paper's five-link
    tree, Section V-B) at random manifold states and forces."""
    sc = SCENARIOS[name]()
    edges, n, masses, lengths, g = _scenario_params(sc)
    model = MinimalModel(edges, n, masses, lengths, g)
    rng = np.random.default_rng(11)
    for _ in range(4):
        Q, Qdot = manifold_state(edges, n, lengths, rng)
        F = rng.standard_normal((n, 2)) * masses[:, None] * 5.0
        q, qdot = model.from_nodes(Q, Qdot)
        Qdd, _ = sc.system.accelerations(Q, Qdot, F)
        assert_close(Qdd, model.node_accelerations(q, qdot, F), rtol=1e-8)


def _with_initial_state(sc, Q0, Qdot0):
    """A copy of the scenario with another initial state, if the scenario object allows it."""
    if dataclasses.is_dataclass(sc) and not isinstance(sc, type):
        try:
            return dataclasses.replace(sc, Q0=Q0, Qdot0=Qdot0)
        except (TypeError, ValueError):
            pass
    try:
        new = copy.copy(sc)
        new.Q0 = Q0
        new.Qdot0 = Qdot0
        return new
    except (AttributeError, TypeError):
        return None


@pytest.mark.parametrize("name", ["two_link", "five_link", "chain4"])
def test_passive_simulation_matches_minimal_coordinates(name):
    """simulate(controlled=False), F = 0 (eq. consensus under gravity only), against a tight
    solve_ivp integration of the minimal-coordinate Lagrangian for 2 s from a spinning state."""
    sc = SCENARIOS[name]()
    edges, n, masses, lengths, g = _scenario_params(sc)
    model = MinimalModel(edges, n, masses, lengths, g)
    rng = np.random.default_rng(5)
    # rods much shorter than 1 m (e.g. the paper's 0.1 m) spin fast at ~1.5 rad/s: keep omega
    # moderate so the comparison probes the integrator's accuracy, not its stiffness.
    Q0, Qdot0 = manifold_state(edges, n, lengths, rng, omega_scale=2.0)
    sc2 = _with_initial_state(sc, Q0, Qdot0)
    if sc2 is None:
        pytest.skip("scenario does not allow setting an initial state")
    duration, dt = 2.0, 0.001
    traj = sar_gym.simulate(sc2, duration=duration, dt=dt, substeps=1, controlled=False)
    t = np.asarray(traj.t, dtype=float)
    np.testing.assert_allclose(np.asarray(traj.Q)[0], Q0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(traj.Qdot)[0], Qdot0, atol=1e-12)

    q0, qd0 = model.from_nodes(Q0, Qdot0)
    k = len(q0)

    def rhs(_t, y):
        return np.concatenate([y[k:], model.qdd(y[:k], y[k:], np.zeros((n, 2)))])

    sol = solve_ivp(rhs, (t[0], t[-1]), np.concatenate([q0, qd0]), method="DOP853",
                    t_eval=t, rtol=1e-11, atol=1e-12)
    assert sol.success
    Q_ref = np.stack([model.positions(y[:k]) for y in sol.y.T])
    Qdot_ref = np.stack([model.node_velocities(y[:k], y[k:]) for y in sol.y.T])
    # self-check: the reference conserves energy
    E = [model.energy(y[:k], y[k:]) for y in sol.y.T]
    np.testing.assert_allclose(E, E[0], rtol=1e-8, atol=1e-8)

    # RK4 at h = 1 ms is ~1e-11 accurate here; 1e-7 leaves room for any 4th-order scheme.
    np.testing.assert_allclose(np.asarray(traj.Q), Q_ref, atol=1e-7)
    np.testing.assert_allclose(np.asarray(traj.Qdot), Qdot_ref, atol=1e-6)
    D = ref_incidence(edges, n)
    Qe_ref = np.einsum("ij,tia->tja", D, Q_ref)  # the shape of the body, free of the free fall
    np.testing.assert_allclose(np.asarray(traj.Qe), Qe_ref, atol=1e-7 * lengths.max())
    # and the recorded multipliers are the KKT ones along the trajectory
    lam_traj = np.asarray(traj.lam)
    for i in range(0, len(t), max(1, len(t) // 10)):
        _, lam_ref = kkt_solve(edges, masses, np.asarray(traj.Q)[i], np.asarray(traj.Qdot)[i],
                               np.zeros((n, 2)), g)
        assert_close(lam_traj[i], lam_ref, rtol=1e-6)


# --------------------------------------------------------------------------------------------
# (c) Proposition 1, Corollary 2, recursive follower controller
# --------------------------------------------------------------------------------------------
def ref_head_matrix(edges, n):
    """H of Lemma 4: h_ji = 1 iff node i is in the head component of G minus e_j."""
    return ref_path_matrix(edges, n).T.copy()


@TREE_PARAMS
def test_proposition1_lambda_independent_of_control(tree):
    """Proposition 1 / Corollary 2 (eq. proposed_controller): with F = M(1 f_l^T/m_1 + G + H^T U)
    and u_j orthogonal to r_ej, lambda = J^-1 diagV(Qdot_e Qdot_e^T), the same as for F = 0 and
    for pure gravity compensation F = M G: it depends on (Q_e, Qdot_e) only."""
    rng = np.random.default_rng(tree.n_nodes + 99)
    system, masses, lengths = make_system(tree, rng)
    edges = ref_edges(tree)
    n = tree.n_nodes
    D = ref_incidence(edges, n)
    grav = np.zeros((n, 2))
    grav[:, 1] = GRAVITY
    for _ in range(4):
        Q, Qdot = manifold_state(edges, n, lengths, rng)
        Qe, Qe_dot = D.T @ Q, D.T @ Qdot
        J = (D.T @ np.diag(1 / masses) @ D) * (Qe @ Qe.T)
        lam_free = np.linalg.solve(J, np.einsum("jk,jk->j", Qe_dot, Qe_dot))
        U = perpendicular_U(Qe, rng)
        f_l = rng.standard_normal(2) * 4.0
        F = np.asarray(control.force_matrix_form(system, U, f_l))
        lam = system.multipliers(Q, Qdot, F)
        assert_close(lam, lam_free)
        assert_close(lam, system.multipliers(Q, Qdot, np.zeros((n, 2))))
        assert_close(lam, system.multipliers(Q, Qdot, masses[:, None] * grav))
        _, lam_kkt = kkt_solve(edges, masses, Q, Qdot, F)
        assert_close(lam, lam_kkt)
        # only (Q_e, Qdot_e) matter: translate the whole body and add a common velocity
        shift, vshift = rng.standard_normal(2) * 10, rng.standard_normal(2) * 3
        assert_close(system.multipliers(Q + shift, Qdot + vshift, F), lam_free)
        # eq. (leader_follower): Qdd_e = -L_e Lambda Q_e + U
        Le = D.T @ np.diag(1 / masses) @ D
        assert_close(system.edge_accelerations(Q, Qdot, F), -Le @ (lam_free[:, None] * Qe) + U)


@TREE_PARAMS
def test_proposition1_needs_orthogonality(tree):
    """Remark 3 / Proposition 1 converse: a U with a component along r_ej does change lambda."""
    rng = np.random.default_rng(tree.n_nodes + 7)
    system, _, lengths = make_system(tree, rng)
    edges = ref_edges(tree)
    Q, Qdot = manifold_state(edges, tree.n_nodes, lengths, rng)
    Qe = ref_incidence(edges, tree.n_nodes).T @ Q
    U = perpendicular_U(Qe, rng) + 0.5 * Qe
    F = np.asarray(control.force_matrix_form(system, U, np.zeros(2)))
    lam0 = system.multipliers(Q, Qdot, np.zeros((tree.n_nodes, 2)))
    assert np.max(np.abs(system.multipliers(Q, Qdot, F) - lam0)) > 1e-3


@TREE_PARAMS
def test_force_matrix_and_recursive_forms(tree):
    """eq. (proposed_controller) == eq. (recursive follower) to 1e-12, both == our own
    M(1 f_l^T/m_1 + G + H^T U) with H from Lemma 4, and f_1 = f_l + m_1 g e_2."""
    rng = np.random.default_rng(tree.n_nodes + 3)
    system, masses, _ = make_system(tree, rng)
    edges = ref_edges(tree)
    n = tree.n_nodes
    root = ref_root(edges, n)
    H = ref_head_matrix(edges, n)
    grav = np.zeros((n, 2))
    grav[:, 1] = GRAVITY
    for _ in range(3):
        U = rng.standard_normal((n - 1, 2)) * 3  # identity holds for any U
        f_l = rng.standard_normal(2) * 2
        F_mat = np.asarray(control.force_matrix_form(system, U, f_l))
        F_rec = np.asarray(control.force_recursive(system, U, f_l))
        atol = 1e-12 * max(1.0, np.abs(F_mat).max())
        np.testing.assert_allclose(F_rec, F_mat, rtol=1e-12, atol=atol)
        F_ref = masses[:, None] * (np.outer(np.ones(n), f_l) / masses[root] + grav + H.T @ U)
        assert_close(F_mat, F_ref, rtol=1e-12)
        np.testing.assert_allclose(F_mat[root], f_l + masses[root] * GRAVITY * np.array([0, 1]),
                                   atol=1e-12)
        # eq. (plug): D^T M^-1 F = U
        D = ref_incidence(edges, n)
        assert_close(D.T @ (F_mat / masses[:, None]), U, rtol=1e-12)


# --------------------------------------------------------------------------------------------
# (d) Corollary 1
# --------------------------------------------------------------------------------------------
@TREE_PARAMS
def test_corollary1_edge_dynamics(tree):
    """Corollary 1, eq. (edge): D^T Qdd = -L_e Lambda Q_e + D^T M^-1 F, with L_e = D^T M^-1 D and
    lambda taken from the independent KKT solve."""
    rng = np.random.default_rng(tree.n_nodes + 1234)
    system, masses, lengths = make_system(tree, rng)
    edges = ref_edges(tree)
    n = tree.n_nodes
    D = ref_incidence(edges, n)
    Le = D.T @ np.diag(1 / masses) @ D
    for _ in range(4):
        Q, Qdot = manifold_state(edges, n, lengths, rng)
        F = rng.standard_normal((n, 2)) * 5
        _, lam = kkt_solve(edges, masses, Q, Qdot, F)
        Qe = D.T @ Q
        rhs = -Le @ (lam[:, None] * Qe) + D.T @ (F / masses[:, None])
        Qdd, _ = system.accelerations(Q, Qdot, F)
        assert_close(D.T @ Qdd, rhs)
        assert_close(system.edge_accelerations(Q, Qdot, F), rhs)
        assert_close(system.edge_coordinates(Q), Qe, rtol=1e-14)
        assert_close(system.L_e, Le, rtol=1e-14)


@pytest.mark.parametrize("parents", [[-1, 0, 0, 0, 3, 3], [-1, 0, 1, 2], [-1, 0, 0, 1, 1, 2]])
def test_theorem1_matches_kkt_3d(parents):
    """Theorem 1 in d = 3 (the equations hold for any d; gravity along -e_3) against the KKT
    solve of eq. (EL) with the constraints of eq. (hol)."""
    rng = np.random.default_rng(len(parents))
    tree = sar_gym.Tree(parents)
    n = tree.n_nodes
    masses = rng.uniform(0.3, 3.0, n)
    lengths = rng.uniform(0.3, 2.0, n - 1)
    system = sar_gym.SARSystem(tree, masses=masses, lengths=lengths, gravity=GRAVITY, dim=3)
    edges = ref_edges(tree)
    for _ in range(3):
        Q = np.zeros((n, 3))
        Qdot = np.zeros((n, 3))
        Q[0], Qdot[0] = rng.standard_normal(3), rng.standard_normal(3)
        for j, (t, h) in enumerate(edges):  # tails precede heads: edge j has head j + 1
            u = rng.standard_normal(3)
            u /= np.linalg.norm(u)
            w = rng.standard_normal(3)
            Q[h] = Q[t] + lengths[j] * u
            Qdot[h] = Qdot[t] + lengths[j] * (w - (w @ u) * u)
        F = 5.0 * rng.standard_normal((n, 3))
        Qdd_ref, lam_ref = kkt_solve(edges, masses, Q, Qdot, F)
        Qdd, lam = system.accelerations(Q, Qdot, F)
        assert_close(lam, lam_ref)
        assert_close(Qdd, Qdd_ref)


def _reference_controller(sc, edges, n, masses, g):
    """F(t, Q, Qdot) of eqs. (proposed_controller) and (final_control_u), written from the paper:
    u_j = P_j(-kc e_c - kv e_v + rdd_ej,d), F = M(1 f_l^T / m_1 + G + H^T U)."""
    D = ref_incidence(edges, n)
    H = ref_head_matrix(edges, n)
    root = ref_root(edges, n)
    grav = np.zeros((n, 2))
    grav[:, 1] = g

    def force(t, Q, Qdot):
        Qe, Qe_dot = D.T @ Q, D.T @ Qdot
        Qd, Qd_dot, Qd_ddot = (np.asarray(x, dtype=float) for x in sc.desired(t))
        f_l = np.asarray(sc.leader_force(t), dtype=float)
        v = -sc.kc * (Qe - Qd) - sc.kv * (Qe_dot - Qd_dot) + Qd_ddot
        U = v - (np.sum(v * Qe, 1) / np.sum(Qe * Qe, 1))[:, None] * Qe  # P_j v
        return masses[:, None] * (np.outer(np.ones(n), f_l) / masses[root] + grav + H.T @ U), U

    return force


@pytest.mark.parametrize("name", ["two_link", "five_link", "random5"])
def test_controlled_simulation_matches_minimal_coordinates(name):
    """simulate(controlled=True), eq. (feedback_control) in closed loop, against solve_ivp of the
    minimal-coordinate Lagrangian driven by our own controller; along the run the recorded F is
    our F and the recorded lambda is the F = 0 (KKT) lambda (Proposition 1)."""
    sc = SCENARIOS[name]()
    edges, n, masses, lengths, g = _scenario_params(sc)
    model = MinimalModel(edges, n, masses, lengths, g)
    force = _reference_controller(sc, edges, n, masses, g)
    traj = sar_gym.simulate(sc, duration=2.0, dt=0.001, substeps=1, controlled=True)
    t = np.asarray(traj.t, dtype=float)
    q0, qd0 = model.from_nodes(np.asarray(sc.Q0), np.asarray(sc.Qdot0))
    k = len(q0)

    def rhs(tt, y):
        q, qd = y[:k], y[k:]
        F, _ = force(tt, model.positions(q), model.node_velocities(q, qd))
        return np.concatenate([qd, model.qdd(q, qd, F)])

    sol = solve_ivp(rhs, (t[0], t[-1]), np.concatenate([q0, qd0]), method="DOP853",
                    t_eval=t, rtol=1e-11, atol=1e-12)
    assert sol.success
    Q_ref = np.stack([model.positions(y[:k]) for y in sol.y.T])
    D = ref_incidence(edges, n)
    np.testing.assert_allclose(np.asarray(traj.Q), Q_ref, atol=1e-6)
    Qe_ref = np.einsum("ij,tia->tja", D, Q_ref)
    np.testing.assert_allclose(np.asarray(traj.Qe), Qe_ref, atol=1e-6 * lengths.max())
    Qd_all = np.asarray(sc.desired(t)[0])
    np.testing.assert_allclose(np.asarray(traj.Qe_desired), Qd_all, atol=1e-12)
    err = np.linalg.norm(np.asarray(traj.Qe) - Qd_all, axis=-1)
    np.testing.assert_allclose(np.asarray(traj.edge_error), err, atol=1e-12)
    for i in range(0, len(t), max(1, len(t) // 10)):
        Qi, Qdi = np.asarray(traj.Q)[i], np.asarray(traj.Qdot)[i]
        F_ref, U = force(t[i], Qi, Qdi)
        assert_close(np.asarray(traj.F)[i], F_ref, rtol=1e-9)
        assert_close(D.T @ (np.asarray(traj.F)[i] / masses[:, None]), U, rtol=1e-9)  # eq. (plug)
        _, lam0 = kkt_solve(edges, masses, Qi, Qdi, np.zeros((n, 2)), g)
        _, lamF = kkt_solve(edges, masses, Qi, Qdi, F_ref, g)
        assert_close(lamF, lam0, rtol=1e-8)
        assert_close(np.asarray(traj.lam)[i], lam0, rtol=1e-8)
