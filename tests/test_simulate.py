"""Closed-loop and passive simulation (paper, Sections III-V): the reproduction table of the
paper's two runs, integrator accuracy, the rod constraints, conservation laws of the passive
system, the Trajectory record and the desired trajectories of Section V.
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

import sar_gym
from sar_gym import control, reference, scenarios, simulate, trajectories
from sar_gym.scenarios import nodes_from_edges

E2 = np.array([0.0, 1.0])


@cache
def paper_run(name: str) -> sar_gym.Trajectory:
    """The paper's run: simulate(scenario, 10.0, 0.01), cached across tests."""
    return simulate(getattr(scenarios, name)(), 10.0, 0.01)


# --------------------------------------------------------------------------------------------
# reproduction table (Section V)
# --------------------------------------------------------------------------------------------
TABLE = [  # (scenario, edges (1-based), |r_ej - r_ej,d| at reference.TIMES), from sar_gym.reference
    (name, (j,), values) for name, edges in reference.EDGE_ERRORS.items()
    for j, values in edges.items()
]


@pytest.mark.parametrize(("name", "edges", "expected"), TABLE)
def test_reproduction_table_edge_errors(name, edges, expected):
    """||r_ej - r_ej,d|| at t = 1, 3, 6 s of the Section V-A / V-B runs (Fig. 2c, 3c) match the
    reference table to 1e-4."""
    tr = paper_run(name)
    for t, value in zip(reference.TIMES, expected, strict=True):
        k = tr.at(t)
        assert tr.t[k] == pytest.approx(t, abs=1e-12)
        for j in edges:
            assert abs(tr.edge_error[k, j - 1] - value) <= 1e-4, (name, j, t)


@pytest.mark.parametrize(("name", "t", "y"),
                         [(name, t, y) for (name, t), y in reference.ROOT_Y.items()])
def test_reproduction_table_root_height(name, t, y):
    """The leader's height y(t) driven by f_l(t) (Section V) matches the reference to 1e-4."""
    tr = paper_run(name)
    assert abs(tr.Q[tr.at(t), 0, 1] - y) <= 1e-4


def test_five_link_centre_link_never_moves_off_target():
    """Edge 3 starts on r_e3,d = (0, l) with zero error (Section V-B) and stays there."""
    assert np.max(paper_run("five_link").edge_error[:, 2]) < 1e-12


@pytest.mark.parametrize("name", ["two_link", "five_link"])
def test_tracking_error_decays(name):
    """The controller of eq. (feedback_control) / (proposed_future_control) drives Q_e to Q_e,d:
    the error at t = 10 s is a small fraction of the error at t = 1 s."""
    tr = paper_run(name)
    early = tr.edge_error[tr.at(1.0)].max()
    assert tr.edge_error[-1].max() < 0.05 * early


# --------------------------------------------------------------------------------------------
# accuracy and the rod constraints
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["two_link", "five_link"])
def test_dt_001_matches_fine_rk4_reference(name):
    """The dt = 0.01 run agrees with a 1e-4 s RK4 reference (substeps=100) to 1e-6 in Q, Qdot."""
    tr = paper_run(name)
    ref = simulate(getattr(scenarios, name)(), 10.0, 0.01, substeps=100)
    np.testing.assert_array_equal(ref.t, tr.t)
    assert np.max(np.abs(tr.Q - ref.Q)) <= 1e-6
    assert np.max(np.abs(tr.Qdot - ref.Qdot)) <= 1e-6


CONSTRAINT_RUNS = {
    "two_link": lambda: paper_run("two_link"),
    "five_link": lambda: paper_run("five_link"),
    "chain20": lambda: simulate(scenarios.chain(20), 3.0, 0.01),
    "star8": lambda: simulate(scenarios.star(8), 3.0, 0.01),
    "random_tree15_s1": lambda: simulate(scenarios.random_tree(15, seed=1), 3.0, 0.01),
    "random_tree15_s7": lambda: simulate(scenarios.random_tree(15, seed=7), 3.0, 0.01),
}


@pytest.mark.parametrize("name", list(CONSTRAINT_RUNS))
def test_rods_keep_their_lengths(name):
    """Every sample satisfies |r_ej| = l_j (eq. hol) to 1e-12 and r_ej . rdot_ej = 0 (eq.
    vel_const) to 1e-12 relative to l_j max(1, |rdot_ej|), for the paper's runs, chain(20),
    star(8) and random_tree(15) runs."""
    tr = CONSTRAINT_RUNS[name]()
    system = tr.scenario.system
    assert np.max(system.constraint_residual(tr.Q)) <= 1e-12
    dot = np.abs(np.einsum("tjd,tjd->tj", tr.Qe, tr.Qe_dot))
    scale = system.lengths * np.maximum(1.0, np.linalg.norm(tr.Qe_dot, axis=-1))
    assert np.max(dot / scale) <= 1e-12
    assert np.max(np.linalg.norm(tr.Qe_dot, axis=-1)) > 1e-2  # the rods do move


# --------------------------------------------------------------------------------------------
# the passive system: energy, momentum, centre of mass
# --------------------------------------------------------------------------------------------
PASSIVE_DT, PASSIVE_SUBSTEPS = 0.005, 4  # RK4 step 1.25e-3 s


def spinning(sc: sar_gym.Scenario, omegas, root_velocity, root=(0.0, 0.0)) -> sar_gym.Scenario:
    """sc with rods in their initial directions spinning at rates omegas (rdot_ej = w_j x r_ej),
    built with nodes_from_edges so that eqs. (hol) and (vel_const) hold exactly."""
    tree = sc.system.tree
    Qe = sc.system.edge_coordinates(sc.Q0)
    Qe_dot = np.asarray(omegas)[:, None] * np.stack([-Qe[:, 1], Qe[:, 0]], axis=-1)
    Q0 = nodes_from_edges(tree, Qe, np.asarray(root, dtype=float))
    Qdot0 = nodes_from_edges(tree, Qe_dot, np.asarray(root_velocity, dtype=float))
    return dataclasses.replace(sc, Q0=Q0, Qdot0=Qdot0)


@cache
def passive_run(which: str) -> sar_gym.Trajectory:
    if which == "five_link":
        sc = spinning(scenarios.five_link(), [3.0, -2.0, 1.5, 4.0, -4.0], (0.5, 1.0))
    else:
        base = scenarios.random_tree(8, seed=3)  # depth 3
        omegas = np.random.default_rng(0).uniform(-4.0, 4.0, base.system.n_edges)
        sc = spinning(base, omegas, (0.5, 1.0), root=(0.2, -0.1))
    return simulate(sc, 10.0, PASSIVE_DT, substeps=PASSIVE_SUBSTEPS, controlled=False)


@pytest.mark.parametrize("which", ["five_link", "random_tree"])
def test_passive_initial_state_is_on_the_manifold(which):
    """The spinning start used below satisfies eq. (hol) and eq. (vel_const) and really moves."""
    tr = passive_run(which)
    system = tr.scenario.system
    assert system.constraint_residual(tr.Q[0]) < 1e-15
    assert np.max(np.abs(np.einsum("jd,jd->j", tr.Qe[0], tr.Qe_dot[0]))) < 1e-15
    assert np.min(np.linalg.norm(tr.Qe_dot[0], axis=-1)) > 0.1


@pytest.mark.parametrize("which", ["five_link", "random_tree"])
def test_passive_energy_is_conserved(which):
    """With F = 0 only gravity and the workless rod forces act (Theorem 1), so E = T + V is
    constant: max|E - E0| / |E0| <= 1e-8 over 10 s (dt = 0.005, 4 RK4 substeps)."""
    tr = passive_run(which)
    system = tr.scenario.system
    np.testing.assert_array_equal(tr.F, 0.0)
    E = system.energy(tr.Q, tr.Qdot)
    kinetic0 = 0.5 * np.sum(system.masses[:, None] * tr.Qdot[0] ** 2)
    assert kinetic0 > 1.0  # a real test: the kinetic energy is not negligible against E0
    assert np.max(np.abs(E - E[0])) / abs(E[0]) <= 1e-8
    assert np.max(np.abs(E - E[0])) / kinetic0 <= 1e-8


@pytest.mark.parametrize("which", ["five_link", "random_tree"])
def test_passive_momentum_changes_only_by_gravity(which):
    """The rod forces are internal (D^T 1 = 0, Lemma 2), so sum_i m_i qdot_i(t) = p0 - M g t e2."""
    tr = passive_run(which)
    system = tr.scenario.system
    p = np.einsum("i,tid->td", system.masses, tr.Qdot)
    expected = p[0] - system.total_mass * system.gravity * tr.t[:, None] * E2
    assert np.max(np.abs(p - expected)) <= 1e-10
    assert np.max(np.abs(p[:, 0] - p[0, 0])) <= 1e-12  # no horizontal force at all


@pytest.mark.parametrize("which", ["five_link", "random_tree"])
def test_passive_centre_of_mass_follows_parabola(which):
    """The centre of mass falls freely: c(t) = c0 + v0 t - g t^2 / 2 e2, v0 = p0 / M."""
    tr = passive_run(which)
    system = tr.scenario.system
    M = system.total_mass
    c = np.einsum("i,tid->td", system.masses, tr.Q) / M
    v0 = system.masses @ tr.Qdot[0] / M
    t = tr.t[:, None]
    expected = c[0] + v0 * t - 0.5 * system.gravity * t**2 * E2
    assert np.max(np.abs(c - expected)) <= 1e-10


# --------------------------------------------------------------------------------------------
# the Trajectory record
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["two_link", "five_link"])
def test_trajectory_fields_and_shapes(name):
    """Documented shapes: t (T,) = k dt from 0; Q, Qdot, F (T, n, 2); Qe, Qe_dot, Qe_desired
    (T, n-1, 2); lam, edge_error (T, n-1); leader_force (T, 2)."""
    tr = paper_run(name)
    sc = tr.scenario
    n = sc.system.n_nodes
    T = 1001
    np.testing.assert_array_equal(tr.t, 0.01 * np.arange(T))
    assert tr.t[0] == 0.0
    for field, shape in [("Q", (T, n, 2)), ("Qdot", (T, n, 2)), ("F", (T, n, 2)),
                         ("Qe", (T, n - 1, 2)), ("Qe_dot", (T, n - 1, 2)),
                         ("Qe_desired", (T, n - 1, 2)), ("lam", (T, n - 1)),
                         ("edge_error", (T, n - 1)), ("leader_force", (T, 2))]:
        assert getattr(tr, field).shape == shape, field
    assert tr.scenario.name == name
    np.testing.assert_array_equal(tr.Q[0], sc.Q0)
    np.testing.assert_array_equal(tr.Qdot[0], sc.Qdot0)
    assert tr.at(3.004) == 300 and tr.at(3.006) == 301 and tr.at(100.0) == T - 1


@pytest.mark.parametrize("name", ["two_link", "five_link"])
def test_trajectory_edge_quantities(name):
    """Qe = D^T Q and Qe_dot = D^T Qdot (eq. Qe); Qe_desired = Q_e,d(t_k); edge_error is
    |r_ej - r_ej,d|; leader_force = f_l(t_k)."""
    tr = paper_run(name)
    sc = tr.scenario
    D = sc.system.tree.incidence
    np.testing.assert_allclose(tr.Qe, np.einsum("ij,tid->tjd", D, tr.Q), rtol=0, atol=1e-15)
    np.testing.assert_allclose(tr.Qe_dot, np.einsum("ij,tid->tjd", D, tr.Qdot), rtol=0,
                               atol=1e-15)
    np.testing.assert_allclose(tr.Qe_desired, sc.desired(tr.t)[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(tr.edge_error, np.linalg.norm(tr.Qe - tr.Qe_desired, axis=-1),
                               rtol=0, atol=1e-15)
    np.testing.assert_allclose(tr.leader_force, sc.leader_force(tr.t), rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", ["two_link", "five_link"])
def test_recorded_forces_are_the_decentralized_controller(name):
    """F at each sample equals control.decentralized_forces (eq. (feedback_control) with the
    feed-forward of eq. (proposed_future_control)) of the sampled state, Q_e,d and f_l."""
    tr = paper_run(name)
    sc = tr.scenario
    Rd, Rd_dot, Rd_ddot = sc.desired(tr.t)
    F = control.decentralized_forces(sc.system, tr.Q, tr.Qdot, Rd, Rd_dot, Rd_ddot,
                                     sc.leader_force(tr.t), sc.kc, sc.kv)
    np.testing.assert_allclose(tr.F, F, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["two_link", "five_link"])
def test_recorded_lambda_is_theorem1(name):
    """lam at each sample is eq. (Lambda) of the sampled state and recorded force."""
    tr = paper_run(name)
    lam = tr.scenario.system.multipliers(tr.Q, tr.Qdot, tr.F)
    np.testing.assert_allclose(tr.lam, lam, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", ["two_link", "five_link"])
def test_leader_row_of_F(name):
    """Corollary of Section IV: f_1 = f_l + m_1 g e2 (H e_1 = 0, no head component holds v1)."""
    tr = paper_run(name)
    system = tr.scenario.system
    expected = tr.scenario.leader_force(tr.t) + system.masses[0] * system.gravity * E2
    np.testing.assert_allclose(tr.F[:, 0], expected, rtol=0, atol=1e-14)


@pytest.mark.parametrize("make", [scenarios.five_link, lambda: scenarios.random_tree(6, seed=2)])
def test_same_scenario_gives_bitwise_identical_runs(make):
    """Simulating the same scenario twice gives bitwise-identical trajectories."""
    a = simulate(make(), 3.0, 0.01)
    b = simulate(make(), 3.0, 0.01)
    for field in ("t", "Q", "Qdot", "Qe", "Qe_dot", "Qe_desired", "F", "lam", "edge_error",
                  "leader_force"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field


def test_sigma_J_is_smallest_at_t0_for_five_link():
    """Remark after Fig. 3: sigma(J), the smallest eigenvalue of J = L_e ⊙ Q_e Q_e^T, is minimal
    at t = 0 (all r_ej aligned vertically) over the five-link run; it stays positive (eq. bound)."""
    tr = paper_run("five_link")
    sigma = tr.scenario.system.min_eig_J(tr.Q)
    assert sigma.shape == tr.t.shape
    assert int(np.argmin(sigma)) == 0
    assert np.min(sigma[1:]) > sigma[0] > 0


# --------------------------------------------------------------------------------------------
# desired trajectories (sar_gym.trajectories)
# --------------------------------------------------------------------------------------------
SHAPE_SCENARIOS = {
    "two_link": scenarios.two_link,
    "five_link": scenarios.five_link,
    "chain6": lambda: scenarios.chain(6),
    "star5": lambda: scenarios.star(5),
    "random_tree7": lambda: scenarios.random_tree(7, seed=2),
}
TIMES = np.linspace(0.0, 10.0, 1001)


@pytest.mark.parametrize("name", list(SHAPE_SCENARIOS))
def test_desired_edges_have_rod_lengths(name):
    """Problem 1: every desired edge satisfies ||r_ej,d(t)|| = l_j, so it is reachable."""
    sc = SHAPE_SCENARIOS[name]()
    Rd, Rd_dot, Rd_ddot = sc.desired(TIMES)
    ne = sc.system.n_edges
    assert Rd.shape == Rd_dot.shape == Rd_ddot.shape == (len(TIMES), ne, 2)
    np.testing.assert_allclose(np.linalg.norm(Rd, axis=-1),
                               np.broadcast_to(sc.system.lengths, (len(TIMES), ne)),
                               rtol=1e-15, atol=0)
    # the velocity is tangent, as |r_ej,d| is constant
    assert np.max(np.abs(np.einsum("tjd,tjd->tj", Rd, Rd_dot))) < 1e-14


@pytest.mark.parametrize("name", list(SHAPE_SCENARIOS))
def test_desired_derivatives_match_finite_differences(name):
    """Q̇_e,d and Q̈_e,d (used as the feed-forward of eq. (proposed_future_control)) equal central
    finite differences of Q_e,d(t) to 1e-6."""
    sc = SHAPE_SCENARIOS[name]()
    t = np.linspace(0.0, 10.0, 201)
    h = 1e-4
    Rd, Rd_dot, Rd_ddot = sc.desired(t)
    plus, minus = sc.desired(t + h)[0], sc.desired(t - h)[0]
    np.testing.assert_allclose(Rd_dot, (plus - minus) / (2 * h), rtol=0, atol=1e-6)
    np.testing.assert_allclose(Rd_ddot, (plus - 2 * Rd + minus) / h**2, rtol=0, atol=1e-6)


def test_desired_scalar_time():
    """A scalar t gives one (n-1, 2) desired shape."""
    Rd, Rd_dot, Rd_ddot = scenarios.five_link().desired(0.3)
    assert Rd.shape == Rd_dot.shape == Rd_ddot.shape == (5, 2)


def test_five_link_flapping_matches_paper_matrix():
    """Section V-B: Q_e,d(t) rows (-l cos th, -l sin th), (l cos th, -l sin th), (0, l),
    (-l cos th, l sin th), (l cos th, l sin th) with theta(t) = 3pi/16 cos(pi t) + pi/16."""
    sc = scenarios.five_link()
    ell = 0.3
    for t in np.linspace(0.0, 4.0, 81):
        th = 3 * np.pi / 16 * np.cos(np.pi * t) + np.pi / 16
        paper = np.array([
            [-ell * np.cos(th), -ell * np.sin(th)],
            [ell * np.cos(th), -ell * np.sin(th)],
            [0.0, ell],
            [-ell * np.cos(th), ell * np.sin(th)],
            [ell * np.cos(th), ell * np.sin(th)],
        ])
        np.testing.assert_allclose(sc.desired(t)[0], paper, rtol=0, atol=1e-15)
    np.testing.assert_allclose(trajectories.flapping(np.full(5, ell))(TIMES)[0],
                               sc.desired(TIMES)[0], rtol=0, atol=0)


def test_two_link_desired_and_leader_force_match_paper():
    """Section V-A: r_e1,d = (-l, 0), r_e2,d = (l, 0) constant, f_l(t) = (0, 0.5 cos pi t)."""
    sc = scenarios.two_link()
    Rd, Rd_dot, Rd_ddot = sc.desired(TIMES)
    np.testing.assert_allclose(Rd, np.broadcast_to([[-0.1, 0.0], [0.1, 0.0]], Rd.shape),
                               rtol=0, atol=1e-16)
    np.testing.assert_array_equal(Rd_dot, 0.0)
    np.testing.assert_array_equal(Rd_ddot, 0.0)
    expected = np.stack([np.zeros_like(TIMES), 0.5 * np.cos(np.pi * TIMES)], axis=-1)
    np.testing.assert_allclose(sc.leader_force(TIMES), expected, rtol=0, atol=1e-15)


def test_five_link_leader_force_matches_paper():
    """Section V-B: f_l(t) = (0, sin 2 pi t)."""
    f = scenarios.five_link().leader_force(TIMES)
    expected = np.stack([np.zeros_like(TIMES), np.sin(2 * np.pi * TIMES)], axis=-1)
    np.testing.assert_allclose(f, expected, rtol=0, atol=1e-14)


def test_five_link_initial_state_matches_paper():
    """Section V-B: links start vertical (x of every r_ej is 0), e_c,3 = 0, at rest."""
    sc = scenarios.five_link()
    Qe0 = sc.system.edge_coordinates(sc.Q0)
    np.testing.assert_allclose(Qe0[:, 0], 0.0, atol=1e-16)
    np.testing.assert_allclose(Qe0, [[0, -0.3], [0, -0.3], [0, 0.3], [0, 0.3], [0, 0.3]],
                               atol=1e-16)
    np.testing.assert_allclose(Qe0[2], sc.desired(0.0)[0][2], atol=1e-16)
    np.testing.assert_array_equal(sc.Qdot0, 0.0)


def test_constant_shape_round_trip():
    """constant_shape(Q_e,d) reproduces the given edge vectors with zero derivatives."""
    Qe_d = np.array([[0.3, 0.0], [0.0, -0.2], [-0.1, 0.1]])
    Rd, Rd_dot, Rd_ddot = trajectories.constant_shape(Qe_d)(TIMES[:5])
    np.testing.assert_allclose(Rd, np.broadcast_to(Qe_d, Rd.shape), rtol=0, atol=1e-16)
    np.testing.assert_array_equal(Rd_dot, 0.0)
    np.testing.assert_array_equal(Rd_ddot, 0.0)
