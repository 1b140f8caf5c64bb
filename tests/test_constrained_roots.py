"""Constrained roots: ``SARSystem(..., root="pinned" | "rail")`` against independent models.

* The paper's motivating example (Section III-A, Fig. 1, two pendulums on a cart): the graph form
  on a rail against the hand-derived Euler–Lagrange model of :mod:`sar_gym.minimal_coordinates`,
  state by state and along a whole passive run (scipy DOP853 as the reference integrator).
* M(q) of Section III-A: exact zeros at (2,3)/(3,2), a dense inverse of the printed form, SPD.
* A pinned two-rod chain against the textbook double pendulum.
* Pinned and rail roots, 2-D and 3-D, on small (dense Cholesky) and large (> 10 rods, the O(n)
  tree elimination) trees against a KKT saddle-point solve built here from the parents alone.
* Along simulated passive runs the root stays on its constraint, the rods keep their lengths and
  the energy is conserved.

Every reference is plain numpy written from the physics, not from sar_gym's kernel.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sar_gym import minimal_coordinates as mc
from sar_gym import scenarios
from sar_gym.dynamics import SARSystem
from sar_gym.graph import Tree
from sar_gym.scenarios import Scenario
from sar_gym.simulate import simulate

GRAVITY = 9.81
CART_MASSES = (1.0, 0.2, 0.3)
CART_LENGTHS = (0.4, 0.3)
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

angles = st.floats(-np.pi, np.pi)
rates = st.floats(-6.0, 6.0)
forces = st.floats(-10.0, 10.0)


def _close(a, b, tol: float = 1e-10) -> float:
    """max |a - b| relative to max(1, |b|); asserts it is within tol and returns it."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    gap = float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))
    assert gap <= tol, f"gap {gap:.3g} > {tol:g}\n{a}\nvs\n{b}"
    return gap


# --------------------------------------------------------------------------------------------
# Section III-A: two pendulums on a cart
# --------------------------------------------------------------------------------------------
def cart_system(gravity: float = GRAVITY) -> SARSystem:
    return SARSystem(Tree([-1, 0, 0]), CART_MASSES, CART_LENGTHS, gravity=gravity, root="rail")


def minimal_node_accelerations(q, qdot, qddot) -> np.ndarray:
    """Q̈ (3, 2) of the minimal state: the cart (q̈1, 0), bob k the cart's plus the rod's
    r̈ = l q̈ (cos q, sin q) + l q̇² (-sin q, cos q)."""
    ell = np.asarray(CART_LENGTHS)
    a, w, al = q[1:], qdot[1:], qddot[1:]
    Qddot = np.zeros((3, 2))
    Qddot[:, 0] = qddot[0]
    Qddot[1:, 0] += ell * (al * np.cos(a) - w**2 * np.sin(a))
    Qddot[1:, 1] = ell * (al * np.sin(a) + w**2 * np.cos(a))
    return Qddot


def minimal_tensions(Q, Qddot, F, gravity: float = GRAVITY) -> np.ndarray:
    """lambda of each rod from its bob's Newton equation m Q̈ = F - m g e_y - lambda r_e."""
    m = np.asarray(CART_MASSES)[1:, None]
    r = Q[1:] - Q[0]
    net = m * Qddot[1:] - F[1:] + m * np.array([0.0, gravity])
    return -np.sum(r * net, axis=1) / np.sum(r**2, axis=1)


def graph_to_qddot(Q, Qddot) -> np.ndarray:
    """q̈ from node accelerations: q̈1 = ẍ_cart, q̈_k = (r × r̈) / |r|² for rod r = bob - cart."""
    r, rdd = Q[1:] - Q[0], Qddot[1:] - Qddot[0]
    return np.r_[Qddot[0, 0], (r[:, 0] * rdd[:, 1] - r[:, 1] * rdd[:, 0]) / np.sum(r**2, axis=1)]


def test_cart_scenario_is_the_papers_figure_1():
    sc = scenarios.cart_two_pendulums()
    s = sc.system
    assert s.tree == Tree([-1, 0, 0])
    assert s.root == "rail" and s.dim == 2 and s.gravity == pytest.approx(GRAVITY)
    np.testing.assert_array_equal(s.masses, CART_MASSES)
    np.testing.assert_array_equal(s.lengths, CART_LENGTHS)
    assert SARSystem(Tree([-1, 0, 0]), CART_MASSES, CART_LENGTHS).root == "free"


@SETTINGS
@given(st.floats(-3.0, 3.0), angles, angles, rates, rates, rates,
       st.lists(forces, min_size=6, max_size=6), st.sampled_from([0.0, GRAVITY]))
def test_cart_graph_form_equals_minimal_coordinates(x, q2, q3, v1, w2, w3, f, g):
    """Q̈ and lambda of the rail-rooted graph form equal the Euler–Lagrange model with τ = JᵀF."""
    q, qdot, F = np.array([x, q2, q3]), np.array([v1, w2, w3]), np.reshape(f, (3, 2))
    Q, Qdot = mc.cart_pendulums_nodes(q, qdot, CART_LENGTHS)
    Qddot, lam = cart_system(g).accelerations(Q, Qdot, F)
    tau = mc.cart_pendulums_generalized_forces(q, F, CART_LENGTHS)
    qddot = mc.cart_pendulums_accelerations(q, qdot, CART_MASSES, CART_LENGTHS, g, tau)
    assert abs(Qddot[0, 1]) <= 1e-12  # the cart stays on the rail
    _close(graph_to_qddot(Q, Qddot), qddot)
    ref = minimal_node_accelerations(q, qdot, qddot)
    _close(Qddot, ref)
    _close(lam, minimal_tensions(Q, ref, F, g))


def test_cart_graph_form_batch_and_rail_reaction():
    """Many random states in one batch; the cart's vertical force goes into the rail."""
    rng = np.random.default_rng(1)
    B = 2000
    q = np.c_[rng.uniform(-3, 3, B), rng.uniform(-np.pi, np.pi, (B, 2))]
    qdot = rng.uniform(-6, 6, (B, 3))
    F = rng.uniform(-10, 10, (B, 3, 2))
    Q, Qdot = map(np.array, zip(*(mc.cart_pendulums_nodes(a, b, CART_LENGTHS)
                                  for a, b in zip(q, qdot, strict=True)), strict=True))
    system = cart_system()
    Qddot, lam = system.accelerations(Q, Qdot, F)
    worst = 0.0
    for b in range(B):
        tau = mc.cart_pendulums_generalized_forces(q[b], F[b], CART_LENGTHS)
        qdd = mc.cart_pendulums_accelerations(q[b], qdot[b], CART_MASSES, CART_LENGTHS,
                                              GRAVITY, tau)
        worst = max(worst, _close(Qddot[b], minimal_node_accelerations(q[b], qdot[b], qdd)))
    print(f"\ncart: graph form vs minimal coordinates, max relative gap in Q̈ {worst:.2e}")
    F2 = F.copy()
    F2[:, 0, 1] += rng.uniform(-100, 100, B)
    Qddot2, lam2 = system.accelerations(Q, Qdot, F2)
    _close(Qddot2, Qddot, 1e-12)
    _close(lam2, lam, 1e-12)


def test_cart_trajectory_matches_minimal_coordinates():
    """A whole passive run (RK4 + projection, dt = 1e-3, 2 s) against DOP853 on M q̈ + C q̇ + N."""
    q0, qdot0 = np.array([0.1, 2.0, -1.0]), np.array([0.5, 1.0, -2.0])
    Q0, Qdot0 = mc.cart_pendulums_nodes(q0, qdot0, CART_LENGTHS)
    sc = dataclasses.replace(scenarios.cart_two_pendulums(), Q0=Q0, Qdot0=Qdot0)
    tr = simulate(sc, 2.0, 1e-3, controlled=False)
    assert np.all(tr.F == 0)

    def rhs(_t, y):
        return np.r_[y[3:], mc.cart_pendulums_accelerations(y[:3], y[3:], CART_MASSES,
                                                            CART_LENGTHS, GRAVITY)]

    sol = solve_ivp(rhs, (0.0, tr.t[-1]), np.r_[q0, qdot0], method="DOP853", t_eval=tr.t,
                    rtol=1e-12, atol=1e-12)
    assert sol.success
    ref = [mc.cart_pendulums_nodes(y[:3], y[3:], CART_LENGTHS) for y in sol.y.T]
    Q_ref, Qdot_ref = np.array([r[0] for r in ref]), np.array([r[1] for r in ref])
    gap_Q = float(np.abs(tr.Q - Q_ref).max())
    gap_Qdot = float(np.abs(tr.Qdot - Qdot_ref).max())
    q_run = np.array([mc.cart_pendulums_coordinates(a, b)[0] for a, b in
                      zip(tr.Q, tr.Qdot, strict=True)])
    dq = q_run - sol.y[:3].T
    dq[:, 1:] = (dq[:, 1:] + np.pi) % (2 * np.pi) - np.pi
    gap_q = float(np.abs(dq).max())
    print(f"\ncart trajectory vs DOP853 minimal model: max |ΔQ| {gap_Q:.2e} m, "
          f"max |ΔQ̇| {gap_Qdot:.2e} m/s, max |Δq| {gap_q:.2e}")
    assert np.all(tr.Q[:, 0, 1] == pytest.approx(0.0, abs=1e-12))
    assert gap_Q < 2e-9 and gap_Qdot < 2e-8 and gap_q < 5e-9  # measured 2.0e-10, 2.0e-9, 5.8e-10


@settings(max_examples=100, deadline=None)
@given(st.floats(-3.0, 3.0), angles, angles, st.floats(-1.0, 1.0))
def test_mass_matrix_sparse_inverse_dense(x, q2, q3, dq):
    """Section III-A: M(q) is SPD with exact zeros at (2,3)/(3,2); M^-1 is dense, of the printed
    form f(q) [[1, -cos q2/l1, -cos q3/l2], ..., M22(q3), M33(q2)]."""
    l1, l2 = CART_LENGTHS
    q = np.array([x, q2, q3])
    M = mc.cart_pendulums_mass_matrix(q, CART_MASSES, CART_LENGTHS)
    assert M.shape == (3, 3)
    np.testing.assert_array_equal(M, M.T)
    assert M[1, 2] == 0.0 and M[2, 1] == 0.0
    assert np.linalg.eigvalsh(M).min() > 0
    Minv = np.linalg.inv(M)
    f = Minv[0, 0]
    assert f > 0
    np.testing.assert_allclose(Minv[0, 1:], -f * np.cos(q[1:]) / np.array([l1, l2]),
                               rtol=1e-9, atol=1e-12 * f)
    if min(abs(np.cos(q2)), abs(np.cos(q3))) > 0.05:  # generic: every entry is nonzero
        assert np.all(np.abs(Minv) > 1e-6 * np.abs(Minv).max())
    # M22 / f depends on q3 only, M33 / f on q2 only
    Mi2 = np.linalg.inv(mc.cart_pendulums_mass_matrix(q + np.array([0, dq, 0]), CART_MASSES,
                                                      CART_LENGTHS))
    Mi3 = np.linalg.inv(mc.cart_pendulums_mass_matrix(q + np.array([0, 0, dq]), CART_MASSES,
                                                      CART_LENGTHS))
    assert Mi2[1, 1] / Mi2[0, 0] == pytest.approx(Minv[1, 1] / f, rel=1e-10)
    assert Mi3[2, 2] / Mi3[0, 0] == pytest.approx(Minv[2, 2] / f, rel=1e-10)


def test_minimal_model_conserves_energy_and_momentum():
    """The hand-derived EL model itself: passive energy and the x momentum are conserved."""
    q0, qdot0 = np.array([0.0, 2.5, -0.7]), np.array([-1.0, 3.0, 1.0])
    m = np.asarray(CART_MASSES)[:, None]

    def rhs(_t, y):
        return np.r_[y[3:], mc.cart_pendulums_accelerations(y[:3], y[3:], CART_MASSES,
                                                            CART_LENGTHS, GRAVITY)]

    sol = solve_ivp(rhs, (0, 3), np.r_[q0, qdot0], method="DOP853", rtol=1e-12, atol=1e-12)
    E, px = [], []
    for y in sol.y.T:
        Q, Qdot = mc.cart_pendulums_nodes(y[:3], y[3:], CART_LENGTHS)
        q_back, qdot_back = mc.cart_pendulums_coordinates(Q, Qdot)
        np.testing.assert_allclose(np.cos(q_back - y[:3]), 1.0, atol=1e-12)
        np.testing.assert_allclose(qdot_back, y[3:], atol=1e-12)
        E.append(0.5 * np.sum(m * Qdot**2) + GRAVITY * np.sum(m[:, 0] * Q[:, 1]))
        px.append(np.sum(m[:, 0] * Qdot[:, 0]))
    assert np.ptp(E) < 1e-10 and np.ptp(px) < 1e-10


def test_generalized_forces_are_virtual_power():
    """τ · q̇ = Σ F_i · Q̇_i for any q̇ (τ = JᵀF)."""
    rng = np.random.default_rng(2)
    for _ in range(50):
        q, qdot, F = rng.normal(size=3), rng.normal(size=3), rng.normal(size=(3, 2))
        _, Qdot = mc.cart_pendulums_nodes(q, qdot, CART_LENGTHS)
        tau = mc.cart_pendulums_generalized_forces(q, F, CART_LENGTHS)
        assert tau @ qdot == pytest.approx(np.sum(F * Qdot), abs=1e-12)


def test_minimal_coordinates_validate_shapes():
    with pytest.raises(ValueError, match="shape"):
        mc.cart_pendulums_mass_matrix([0.0, 1.0], CART_MASSES, CART_LENGTHS)
    with pytest.raises(ValueError, match="shape"):
        mc.cart_pendulums_accelerations(np.zeros(3), np.zeros(3), CART_MASSES[:2], CART_LENGTHS,
                                        GRAVITY)
    with pytest.raises(ValueError, match="shape"):
        mc.cart_pendulums_generalized_forces(np.zeros(3), np.zeros((3, 3)), CART_LENGTHS)
    with pytest.raises(ValueError, match="shape"):
        mc.cart_pendulums_coordinates(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="shape"):
        mc.double_pendulum_accelerations(np.zeros(3), np.zeros(2), 1, 1, 1, 1, GRAVITY)


# --------------------------------------------------------------------------------------------
# Pinned two-rod chain: the double pendulum
# --------------------------------------------------------------------------------------------
@SETTINGS
@given(angles, angles, rates, rates, st.floats(0.1, 3.0), st.floats(0.1, 3.0),
       st.floats(0.2, 2.0), st.floats(0.2, 2.0), st.sampled_from([0.0, GRAVITY]))
def test_pinned_chain_is_the_double_pendulum(t1, t2, w1, w2, m1, m2, l1, l2, g):
    theta, omega = np.array([t1, t2]), np.array([w1, w2])
    pivot = np.array([0.3, -0.2])
    e = np.stack([np.sin(theta), -np.cos(theta)], axis=1) * np.array([[l1], [l2]])
    edot = np.stack([np.cos(theta), np.sin(theta)], axis=1) * (omega * [l1, l2])[:, None]
    Q = pivot + np.array([[0.0, 0.0], e[0], e[0] + e[1]])
    Qdot = np.array([[0.0, 0.0], edot[0], edot[0] + edot[1]])
    ref = mc.double_pendulum_accelerations(theta, omega, m1, m2, l1, l2, g)
    for m0 in (0.5, 50.0):  # the pivot's own mass plays no part
        s = SARSystem(Tree([-1, 0, 1]), [m0, m1, m2], [l1, l2], gravity=g, root="pinned")
        Qddot, _ = s.accelerations(Q, Qdot)
        assert np.all(np.abs(Qddot[0]) <= 1e-12)
        r, rdd = np.diff(Q, axis=0), np.diff(Qddot, axis=0)
        thdd = (r[:, 0] * rdd[:, 1] - r[:, 1] * rdd[:, 0]) / np.sum(r**2, axis=1)
        _close(thdd, ref)


def test_pinned_chain_double_pendulum_batch():
    """The same on 1000 seeded states in one batch, reporting the worst gap."""
    rng = np.random.default_rng(3)
    B, (m1, m2, l1, l2) = 1000, (0.4, 1.7, 0.8, 0.35)
    theta, omega = rng.uniform(-np.pi, np.pi, (B, 2)), rng.uniform(-6, 6, (B, 2))
    r = np.stack([np.sin(theta), -np.cos(theta)], axis=-1) * np.array([l1, l2])[:, None]
    rdot = (np.stack([np.cos(theta), np.sin(theta)], axis=-1)
            * (omega * [l1, l2])[..., None])
    Q = np.concatenate([np.zeros((B, 1, 2)), np.cumsum(r, axis=1)], axis=1)
    Qdot = np.concatenate([np.zeros((B, 1, 2)), np.cumsum(rdot, axis=1)], axis=1)
    s = SARSystem(Tree([-1, 0, 1]), [1.0, m1, m2], [l1, l2], gravity=GRAVITY, root="pinned")
    Qddot, _ = s.accelerations(Q, Qdot)
    rdd = np.diff(Qddot, axis=1)
    thdd = (r[..., 0] * rdd[..., 1] - r[..., 1] * rdd[..., 0]) / np.sum(r**2, axis=-1)
    worst = max(_close(thdd[b], mc.double_pendulum_accelerations(theta[b], omega[b], m1, m2,
                                                                   l1, l2, GRAVITY))
                for b in range(B))
    print(f"\ndouble pendulum: max relative gap in θ̈ {worst:.2e}")


# --------------------------------------------------------------------------------------------
# Pinned and rail roots on arbitrary trees against a KKT solve
# --------------------------------------------------------------------------------------------
def constrained_axes(root: str, dim: int) -> list[int]:
    return list(range(dim)) if root == "pinned" else list(range(1, dim))


def kkt_accelerations(parents, masses, lengths, g, root, Q, Qdot, F):
    """Solve [[M, Aᵀ], [A, 0]] [Q̈; mu] = [F - m g e_d; b]: A holds a row per rod,
    r_ejᵀ (Q̈_head - Q̈_tail) = -|ṙ_ej|² (eq. (hol) twice differentiated), and a row e_a for
    every constrained axis a of node 0 (Q̈_0a = 0). The rod multipliers mu_j are the lambda_j."""
    n, d = Q.shape
    axes = constrained_axes(root, d)
    nc = n - 1 + len(axes)
    A = np.zeros((nc, n * d))
    b = np.zeros(nc)
    for j in range(n - 1):
        h, t = j + 1, parents[j + 1]
        r, rdot = Q[h] - Q[t], Qdot[h] - Qdot[t]
        A[j, h * d:(h + 1) * d] = r
        A[j, t * d:(t + 1) * d] = -r
        b[j] = -rdot @ rdot
    for k, a in enumerate(axes):
        A[n - 1 + k, a] = 1.0
    Mbig = np.diag(np.repeat(masses, d))
    rhs = F.copy()
    rhs[:, -1] -= np.asarray(masses) * g
    K = np.block([[Mbig, A.T], [A, np.zeros((nc, nc))]])
    sol = np.linalg.solve(K, np.r_[rhs.ravel(), b])
    return sol[:n * d].reshape(n, d), sol[n * d:n * d + n - 1]


def random_state(rng, parents, lengths, root, dim):
    """(Q, Q̇) exactly on the rods and on the root's constraint."""
    n = len(parents)
    u = rng.normal(size=(n - 1, dim))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    Qe = u * lengths[:, None]
    v = rng.normal(size=(n - 1, dim)) * 2.0
    Qe_dot = v - np.sum(v * u, axis=1, keepdims=True) * u
    root_Q, root_Qdot = rng.normal(size=dim), rng.normal(size=dim)
    axes = constrained_axes(root, dim)
    root_Qdot[axes] = 0.0
    if root == "rail":
        root_Q[axes] = 0.0
    tree = Tree(parents)
    return tree.nodes_from_edges(Qe, root_Q), tree.nodes_from_edges(Qe_dot, root_Qdot)


@st.composite
def parent_arrays(draw, lo, hi):
    n_rods = draw(st.integers(lo, hi))
    shape = draw(st.sampled_from(["random", "random", "chain", "star"]))
    if shape == "chain":
        return [-1, *range(n_rods)]
    if shape == "star":
        return [-1] + [0] * n_rods
    return [-1] + [draw(st.integers(0, i - 1)) for i in range(1, n_rods + 1)]


KKT_WORST: dict[str, float] = {}


@pytest.mark.parametrize("root", ["pinned", "rail"])
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("sizes", [(1, 10), (11, 40)], ids=["dense", "tree-elimination"])
def test_constrained_root_matches_kkt(root, dim, sizes):
    @settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(parent_arrays(*sizes), st.integers(0, 2**32 - 1), st.sampled_from([0.0, GRAVITY]))
    def check(parents, seed, g):
        rng = np.random.default_rng(seed)
        n = len(parents)
        masses, lengths = rng.uniform(0.2, 2.0, n), rng.uniform(0.3, 1.5, n - 1)
        s = SARSystem(Tree(parents), masses, lengths, gravity=g, dim=dim, root=root)
        assert s.root == root
        states = [random_state(rng, parents, lengths, root, dim) for _ in range(3)]
        Q, Qdot = np.array([a for a, _ in states]), np.array([b for _, b in states])
        F = rng.normal(size=Q.shape) * 3.0
        Qddot, lam = s.accelerations(Q, Qdot, F)
        for k in range(len(Q)):
            Qdd_ref, lam_ref = kkt_accelerations(parents, masses, lengths, g, root, Q[k],
                                                 Qdot[k], F[k])
            assert np.all(np.abs(Qddot[k, 0, constrained_axes(root, dim)]) <= 1e-12)
            gap = max(_close(Qddot[k], Qdd_ref), _close(lam[k], lam_ref))
            KKT_WORST[key] = max(KKT_WORST.get(key, 0.0), gap)
            one, lam_one = s.accelerations(Q[k], Qdot[k], F[k])  # unbatched gives the same
            _close(one, Qddot[k], 1e-13)
            _close(lam_one, lam[k], 1e-13)

    key = f"{root} d={dim} rods {sizes[0]}-{sizes[1]}"
    check()
    print(f"\nKKT {key}: max relative gap {KKT_WORST[key]:.2e}")


# --------------------------------------------------------------------------------------------
# Passive runs: the root keeps its constraint, rods their lengths, energy is conserved
# --------------------------------------------------------------------------------------------
def passive_scenario(system: SARSystem, Q0, Qdot0) -> Scenario:
    ne, d = system.n_edges, system.dim

    def desired(t):
        z = np.zeros((*np.shape(t), ne, d))
        return z, z, z

    def leader_force(t):
        return np.zeros((*np.shape(t), d))

    return Scenario("passive", system, desired, leader_force, 0.0, 0.0, Q0, Qdot0)


@pytest.mark.parametrize("root", ["pinned", "rail"])
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n_rods", [4, 14])
def test_passive_run_keeps_root_rods_and_energy(root, dim, n_rods):
    rng = np.random.default_rng(10 * n_rods + dim)
    parents = [-1] + [int(rng.integers(0, i)) for i in range(1, n_rods + 1)]
    masses, lengths = rng.uniform(0.2, 2.0, n_rods + 1), rng.uniform(0.3, 1.0, n_rods)
    s = SARSystem(Tree(parents), masses, lengths, gravity=GRAVITY, dim=dim, root=root)
    Q0, Qdot0 = random_state(rng, parents, lengths, root, dim)
    tr = simulate(passive_scenario(s, Q0, Qdot0), 2.0, 1e-3, controlled=False)
    assert len(tr.t) == 2001
    axes = constrained_axes(root, dim)
    np.testing.assert_array_equal(tr.Q[:, 0, axes], np.broadcast_to(Q0[0, axes],
                                                                     tr.Q[:, 0, axes].shape))
    assert np.all(tr.Qdot[:, 0, axes] == 0.0)
    rod = float(np.max(s.constraint_residual(tr.Q)))
    E = s.energy(tr.Q, tr.Qdot)
    scale = float(np.sum(masses) * GRAVITY * np.sum(lengths) + 0.5 * np.sum(masses[:, None]
                                                                             * Qdot0**2))
    drift = float(np.ptp(E) / scale)
    msg = f"{root} d={dim} {n_rods} rods: rod residual {rod:.2e} m, energy drift {drift:.2e}"
    if root == "rail":  # the rail pushes only across x: the x momentum is conserved
        px = tr.Qdot[:, :, 0] @ masses
        msg += f", x-momentum drift {np.ptp(px):.2e}"
        assert np.ptp(px) < 1e-9 * (1 + np.abs(px).max())
    print("\n" + msg)
    assert rod < 1e-12
    assert drift < 1e-6, msg  # measured <= 2.4e-7 (14 rods), ~1e-8 (4 rods)


def test_bad_root_names_the_choices():
    with pytest.raises(ValueError) as err:
        SARSystem(Tree([-1, 0]), [1.0, 1.0], [1.0], root="wobbly")
    message = str(err.value)
    assert "wobbly" in message or "root" in message
    for choice in ("free", "pinned", "rail"):
        assert choice in message
