"""Input validation: SARSystem, its methods, Scenario, the scenario families and simulate.

Every bad input must raise a ValueError whose message names the problem; a run that blows up must
raise SimulationError with the finite samples before the failure instead of returning NaN.
Batched calls (B, n, d) must agree with a loop of single calls.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import sar_gym
from sar_gym import SARSystem, SimulationError, Tree, scenarios, simulate
from sar_gym.scenarios import nodes_from_edges

FIVE_LINK = [-1, 0, 0, 0, 3, 3]
MASSES = [0.7, 0.2, 0.2, 0.5, 0.1, 0.1]  # Section V-B
LENGTHS = [0.3] * 5


def five_link_system() -> SARSystem:
    return SARSystem(Tree(FIVE_LINK), masses=MASSES, lengths=LENGTHS, gravity=9.81)


def manifold_states(system: SARSystem, B: int, seed: int = 0):
    """B states (Q, Qdot, F) with |r_ej| = l_j and r_ej . rdot_ej = 0 (eqs. hol, vel_const)."""
    rng = np.random.default_rng(seed)
    tree, ell, ne = system.tree, system.lengths, system.n_edges
    Qs, Qds = [], []
    for _ in range(B):
        phi = rng.uniform(-np.pi, np.pi, ne)
        omega = rng.normal(0.0, 2.0, ne)
        u = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        Qe = ell[:, None] * u
        Qed = (ell * omega)[:, None] * np.stack([-u[:, 1], u[:, 0]], axis=-1)
        Qs.append(nodes_from_edges(tree, Qe, rng.normal(size=2)))
        Qds.append(nodes_from_edges(tree, Qed, rng.normal(size=2)))
    F = rng.normal(size=(B, system.n_nodes, 2))
    return np.array(Qs), np.array(Qds), F


# --------------------------------------------------------------------------------------------
# SARSystem constructor
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [0.0, -0.2, np.nan, np.inf, -np.inf])
def test_masses_must_be_positive_and_finite(bad):
    """m_i > 0 and finite (M must be invertible, Theorem 1)."""
    m = list(MASSES)
    m[3] = bad
    with pytest.raises(ValueError, match="masses must be finite and > 0"):
        SARSystem(Tree(FIVE_LINK), masses=m, lengths=LENGTHS)


@pytest.mark.parametrize("bad", [0.0, -0.3, np.nan, np.inf])
def test_lengths_must_be_positive_and_finite(bad):
    """l_j > 0 and finite (a rod of zero length makes J singular, eq. (Lambda))."""
    ell = list(LENGTHS)
    ell[1] = bad
    with pytest.raises(ValueError, match="lengths must be finite and > 0"):
        SARSystem(Tree(FIVE_LINK), masses=MASSES, lengths=ell)


@pytest.mark.parametrize("masses", [MASSES[:5], [*MASSES, 1.0], [MASSES], 1.0])
def test_masses_shape(masses):
    """One mass per node: shape (n,) exactly."""
    with pytest.raises(ValueError, match=r"masses must have shape \(6,\)"):
        SARSystem(Tree(FIVE_LINK), masses=masses, lengths=LENGTHS)


@pytest.mark.parametrize("lengths", [LENGTHS[:4], [*LENGTHS, 0.3], [LENGTHS], np.ones((5, 2))])
def test_lengths_shape(lengths):
    """One length per rod: shape (n-1,) exactly."""
    with pytest.raises(ValueError, match=r"lengths must have shape \(5,\)"):
        SARSystem(Tree(FIVE_LINK), masses=MASSES, lengths=lengths)


@pytest.mark.parametrize("g", [-9.81, -1e-12, np.nan, np.inf])
def test_gravity_must_be_non_negative_and_finite(g):
    """g >= 0 acts along -e_d (G = [0 g1], Section III-D); negative or non-finite g is refused."""
    with pytest.raises(ValueError, match="gravity must be finite and >= 0"):
        SARSystem(Tree(FIVE_LINK), masses=MASSES, lengths=LENGTHS, gravity=g)


@pytest.mark.parametrize("dim", [0, -2, 1.5])
def test_dim_must_be_positive_integer(dim):
    """The space dimension d must be a positive integer."""
    with pytest.raises(ValueError, match="dim must be a positive integer"):
        SARSystem(Tree(FIVE_LINK), masses=MASSES, lengths=LENGTHS, dim=dim)


def test_zero_gravity_and_3d_are_accepted():
    """g = 0 and d = 3 are valid; the d-dimensional system checks shapes against its own d."""
    system = SARSystem(Tree(FIVE_LINK), masses=MASSES, lengths=LENGTHS, gravity=0.0, dim=3)
    assert system.dim == 3
    assert system.G.shape == (6, 3)
    np.testing.assert_array_equal(system.G, 0.0)
    with pytest.raises(ValueError, match=r"Q must have shape \(6, 3\)"):
        system.edge_coordinates(np.zeros((6, 2)))


def test_bad_tree_given_as_list():
    """A parent list is turned into a Tree, so its errors surface from SARSystem too."""
    with pytest.raises(ValueError, match="second root"):
        SARSystem([-1, -1], masses=[1.0, 1.0], lengths=[1.0])


def test_constants_are_read_only():
    """masses and lengths cannot be changed behind the cached L_e's back."""
    system = five_link_system()
    with pytest.raises(ValueError, match="read-only"):
        system.masses[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        system.lengths[0] = 1.0


# --------------------------------------------------------------------------------------------
# SARSystem methods
# --------------------------------------------------------------------------------------------
STATE_METHODS = ["accelerations", "multipliers", "edge_accelerations", "constraint_forces"]


def call(system, method, Q, Qdot, F):
    if method == "energy":
        return system.energy(Q, Qdot)
    return getattr(system, method)(Q, Qdot, F)


def method_cases(cases):
    """(method, *case) for every method; energy takes no F, so F cases skip it."""
    return [(m, *c) for m in [*STATE_METHODS, "energy"] for c in cases
            if not (m == "energy" and c[0] == "F")]


@pytest.mark.parametrize(("method", "which", "shape"), method_cases([
    ("Q", (5, 2)), ("Q", (6, 3)), ("Q", (6,)), ("Q", (12,)), ("Q", (1, 1, 6, 2)),
    ("Qdot", (6, 1)), ("Qdot", (7, 2)), ("Qdot", (2, 2, 6, 2)),
    ("F", (6, 3)), ("F", (5, 2)), ("F", (6,)),
]))
def test_wrong_shapes(method, which, shape):
    """Q, Qdot, F must be (n, d) or (B, n, d); the message names the array and the shape."""
    system = five_link_system()
    Q, Qd, F = (X[0] for X in manifold_states(system, 1))
    args = {"Q": Q, "Qdot": Qd, "F": F}
    args[which] = np.zeros(shape)
    with pytest.raises(ValueError, match=rf"{which} must have shape \(6, 2\) or \(B, 6, 2\)"):
        call(system, method, args["Q"], args["Qdot"], args["F"])


@pytest.mark.parametrize(("method", "which", "bad"), method_cases([
    (which, bad) for which in ("Q", "Qdot", "F") for bad in (np.nan, np.inf, -np.inf)
]))
def test_non_finite_inputs(method, which, bad):
    """NaN or inf anywhere in Q, Qdot or F is refused rather than propagated."""
    system = five_link_system()
    Q, Qd, F = manifold_states(system, 3)
    args = {"Q": Q, "Qdot": Qd, "F": F}
    args[which] = args[which].copy()
    args[which][2, 4, 1] = bad  # one entry of the last system in a batch
    with pytest.raises(ValueError, match=f"{which} must be finite"):
        call(system, method, args["Q"], args["Qdot"], args["F"])


@pytest.mark.parametrize("method", ["edge_coordinates", "constraint_residual", "J", "min_eig_J"])
def test_configuration_methods_validate_Q(method):
    """Methods of Q alone check its shape and finiteness too."""
    system = five_link_system()
    fn = getattr(system, method)
    with pytest.raises(ValueError, match=r"Q must have shape \(6, 2\)"):
        fn(np.zeros((5, 2)))
    Q = manifold_states(system, 1)[0][0]
    Q[2, 0] = np.nan
    with pytest.raises(ValueError, match="Q must be finite"):
        fn(Q)


@pytest.mark.parametrize("method", STATE_METHODS)
@pytest.mark.parametrize("sizes", [(3, 2, 3), (2, 3, 3), (3, 3, 2), (4, 2, 1)])
def test_mismatched_batch_sizes(method, sizes):
    """Batches of Q, Qdot and F must have equal sizes (or size 1); 3 vs 2 is an error."""
    system = five_link_system()
    Q, Qd, F = manifold_states(system, 4)
    bq, bqd, bf = sizes
    with pytest.raises(ValueError, match="batch sizes of Q, Qdot and F differ"):
        call(system, method, Q[:bq], Qd[:bqd], F[:bf])


@pytest.mark.parametrize(("bq", "bqd"), [(3, 2), (2, 3), (4, 2)])
def test_energy_mismatched_batch_sizes(bq, bqd):
    """energy(Q, Qdot) refuses batches of Q and Qdot of different sizes."""
    system = five_link_system()
    Q, Qd, _ = manifold_states(system, 4)
    with pytest.raises(ValueError, match="batch sizes of Q, Qdot and F differ"):
        system.energy(Q[:bq], Qd[:bqd])


@pytest.mark.parametrize("method", STATE_METHODS)
def test_collapsed_rod_is_singular(method):
    """Two nodes at the same point: r_ej = 0, J = L_e ⊙ Q_e Q_e^T is singular (Theorem 1 needs
    |r_ej| = l_j > 0), so lambda cannot be solved and a ValueError says why."""
    system = five_link_system()
    Q, Qd, F = (X[0] for X in manifold_states(system, 1))
    Q[4] = Q[3]  # rod 4 (v4 -> v5) has zero length
    with pytest.raises(ValueError, match=r"not positive definite.*collapsed|off the rod constr"):
        getattr(system, method)(Q, Qd, F)


def test_rod_far_from_its_length_is_refused():
    """A configuration with a rod 10% longer than l_j is not the robot's: a clear ValueError,
    never the silent dynamics of another robot (eq. (hol))."""
    system = five_link_system()
    Q, Qd, F = (X[0] for X in manifold_states(system, 1))
    Q[5] = Q[3] + 1.1 * (Q[5] - Q[3])
    with pytest.raises(ValueError, match="off the rod constraints"):
        system.accelerations(Q, Qd, F)
    Q2 = Q.copy()
    Q2[5, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        system.accelerations(Q2, Qd, F)


def test_collapsed_rod_in_a_batch_and_sigma():
    """One collapsed system in a batch makes the batched call fail too; sigma(J) is 0 there and
    positive for the others (eq. (bound) needs sigma(J) > 0)."""
    system = five_link_system()
    Q, Qd, F = manifold_states(system, 3)
    Q[1, 1] = Q[1, 0]  # rod 1 of system 1
    with pytest.raises(ValueError, match=r"collapsed|off the rod constraints"):
        system.accelerations(Q, Qd, F)
    sigma = system.min_eig_J(Q)
    assert abs(sigma[1]) < 1e-15
    assert sigma[0] > 1e-6 and sigma[2] > 1e-6


def test_batched_calls_equal_looped_calls():
    """Every SARSystem method on a (B, n, d) batch returns the stack of its single-state results."""
    system = SARSystem(Tree([-1, 0, 1, 0, 0, 1, 1, 5, 6]), masses=np.linspace(0.1, 0.9, 9),
                       lengths=np.linspace(0.1, 0.5, 8))
    B = 5
    Q, Qd, F = manifold_states(system, B, seed=3)
    Qdd, lam = system.accelerations(Q, Qd, F)
    assert Qdd.shape == (B, 9, 2) and lam.shape == (B, 8)
    batched = {
        "Qdd": Qdd, "lam": lam,
        "multipliers": system.multipliers(Q, Qd, F),
        "edge_accelerations": system.edge_accelerations(Q, Qd, F),
        "constraint_forces": system.constraint_forces(Q, Qd, F),
        "energy": system.energy(Q, Qd),
        "edge_coordinates": system.edge_coordinates(Q),
        "constraint_residual": system.constraint_residual(Q),
        "J": system.J(Q),
        "min_eig_J": system.min_eig_J(Q),
    }
    for b in range(B):
        qdd, lm = system.accelerations(Q[b], Qd[b], F[b])
        single = {
            "Qdd": qdd, "lam": lm,
            "multipliers": system.multipliers(Q[b], Qd[b], F[b]),
            "edge_accelerations": system.edge_accelerations(Q[b], Qd[b], F[b]),
            "constraint_forces": system.constraint_forces(Q[b], Qd[b], F[b]),
            "energy": system.energy(Q[b], Qd[b]),
            "edge_coordinates": system.edge_coordinates(Q[b]),
            "constraint_residual": system.constraint_residual(Q[b]),
            "J": system.J(Q[b]),
            "min_eig_J": system.min_eig_J(Q[b]),
        }
        for name, value in single.items():
            assert np.shape(value) == np.shape(batched[name][b]), name
            np.testing.assert_allclose(batched[name][b], value, rtol=1e-13, atol=1e-13,
                                       err_msg=name)
    assert isinstance(system.energy(Q[0], Qd[0]), float)
    assert isinstance(system.constraint_residual(Q[0]), float)


def test_size_one_batches_broadcast():
    """A single Qdot (or a batch of one) broadcasts against a batch of Q, as in a loop."""
    system = five_link_system()
    Q, Qd, F = manifold_states(system, 3, seed=5)
    Qdd, lam = system.accelerations(Q, Qd[0], F[:1])
    for b in range(3):
        qdd, lm = system.accelerations(Q[b], Qd[0], F[0])
        np.testing.assert_allclose(Qdd[b], qdd, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(lam[b], lm, rtol=1e-13, atol=1e-13)


def test_single_state_of_batch_one_keeps_batch_axis():
    """A (1, n, d) input returns batched shapes; an (n, d) input returns unbatched ones."""
    system = five_link_system()
    Q, Qd, F = manifold_states(system, 1)
    Qdd, lam = system.accelerations(Q, Qd, F)
    assert Qdd.shape == (1, 6, 2) and lam.shape == (1, 5)
    Qdd, lam = system.accelerations(Q[0], Qd[0], F[0])
    assert Qdd.shape == (6, 2) and lam.shape == (5,)


# --------------------------------------------------------------------------------------------
# Scenario and the scenario families
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("field", "shape"), [
    ("Q0", (5, 2)), ("Q0", (6, 3)), ("Q0", (1, 6, 2)), ("Q0", (12,)),
    ("Qdot0", (6, 1)), ("Qdot0", (7, 2)),
])
def test_scenario_rejects_bad_initial_shapes(field, shape):
    """Q0 and Qdot0 must be (n, 2) for the scenario's system."""
    with pytest.raises(ValueError, match=rf"{field} must have shape \(6, 2\)"):
        dataclasses.replace(scenarios.five_link(), **{field: np.zeros(shape)})


@pytest.mark.parametrize("field", ["Q0", "Qdot0"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_scenario_rejects_non_finite_initial_state(field, bad):
    """NaN or inf in Q0 or Qdot0 is refused."""
    sc = scenarios.five_link()
    X = np.array(getattr(sc, field))
    X[2, 1] = bad
    with pytest.raises(ValueError, match=f"{field} must be finite"):
        dataclasses.replace(sc, **{field: X})


def test_scenario_rejects_a_start_off_the_constraints():
    """Q0 must satisfy the rod constraints (eq. hol) and Qdot0 their rates (eq. vel_const)."""
    sc = scenarios.five_link()
    with pytest.raises(ValueError, match="off the rod constraints"):
        dataclasses.replace(sc, Q0=1.1 * sc.Q0)
    stretching = np.zeros_like(sc.Qdot0)
    stretching[1] = [0.0, -1.0]  # node 1 moving along its rod, away from the root
    with pytest.raises(ValueError, match="stretches a rod"):
        dataclasses.replace(sc, Qdot0=stretching)


@pytest.mark.parametrize("gain", ["kc", "kv"])
@pytest.mark.parametrize("bad", [-1.0, -1e-9, np.nan, np.inf])
def test_scenario_rejects_bad_gains(gain, bad):
    """k_c, k_v of eq. (final_control_u) must be finite and non-negative."""
    with pytest.raises(ValueError, match=f"{gain} must be finite and >= 0"):
        dataclasses.replace(scenarios.five_link(), **{gain: bad})


def test_scenario_initial_state_is_frozen():
    """The stored Q0 is a read-only copy: editing the caller's array or Q0 changes nothing."""
    sc = scenarios.five_link()
    Q0 = np.array(sc.Q0)
    sc2 = dataclasses.replace(sc, Q0=Q0)
    Q0[0, 0] = 99.0
    assert sc2.Q0[0, 0] == 0.0
    with pytest.raises(ValueError, match="read-only"):
        sc2.Q0[0, 0] = 1.0


@pytest.mark.parametrize(("family", "args"), [
    (scenarios.chain, (0,)), (scenarios.chain, (-3,)), (scenarios.chain, (2.5,)),
    (scenarios.star, (0,)), (scenarios.random_tree, (-1,)), (scenarios.random_tree, (0, 4)),
])
def test_scenario_families_reject_bad_sizes(family, args):
    """chain / star / random_tree need a positive integer number of rods."""
    with pytest.raises(ValueError, match="n_links must be a positive integer"):
        family(*args)


# --------------------------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.inf])
def test_simulate_rejects_bad_dt(dt):
    """dt must be finite and > 0."""
    with pytest.raises(ValueError, match="dt must be finite and > 0"):
        simulate(scenarios.two_link(), 1.0, dt)


@pytest.mark.parametrize(("duration", "dt"), [(1.005, 0.01), (1.0, 0.3), (0.25, 0.1)])
def test_simulate_rejects_duration_not_multiple_of_dt(duration, dt):
    """The samples are t_k = k dt, so the duration must be a whole number of dt."""
    with pytest.raises(ValueError, match="is not a whole number of dt"):
        simulate(scenarios.two_link(), duration, dt)


@pytest.mark.parametrize("duration", [-1.0, np.nan, np.inf])
def test_simulate_rejects_bad_duration(duration):
    """A negative or non-finite duration is refused."""
    with pytest.raises(ValueError, match="duration must be finite and >= 0"):
        simulate(scenarios.two_link(), duration, 0.01)


@pytest.mark.parametrize("substeps", [0, -1, 1.5])
def test_simulate_rejects_bad_substeps(substeps):
    """substeps (RK4 steps per sample) must be a positive integer."""
    with pytest.raises(ValueError, match="substeps must be a positive integer"):
        simulate(scenarios.two_link(), 1.0, 0.01, substeps=substeps)


def test_simulate_zero_duration():
    """duration = 0 returns just the initial sample."""
    sc = scenarios.two_link()
    tr = simulate(sc, 0.0, 0.01)
    np.testing.assert_array_equal(tr.t, [0.0])
    np.testing.assert_array_equal(tr.Q[0], sc.Q0)


def assert_partial_run_is_clean(err: SimulationError, dt: float, t_end: float):
    tr = err.trajectory
    assert isinstance(tr, sar_gym.Trajectory)
    assert 1 <= len(tr.t) and tr.t[-1] < t_end
    np.testing.assert_allclose(tr.t, dt * np.arange(len(tr.t)), rtol=0, atol=1e-12)
    for name in ("Q", "Qdot", "Qe", "Qe_dot", "Qe_desired", "F", "lam", "edge_error",
                 "leader_force"):
        value = getattr(tr, name)
        assert len(value) == len(tr.t), name
        assert np.all(np.isfinite(value)), f"{name} holds NaN or inf"


@pytest.mark.parametrize("gains", [{"kc": 1e12}, {"kv": 1e12}, {"kc": 1e5, "kv": 1e3}])
def test_huge_gain_blows_up_with_simulation_error(gains):
    """k_c h^2 >> 1 makes explicit RK4 diverge: simulate raises SimulationError saying when and why,
    with the finite samples before the failure, instead of returning NaN."""
    sc = dataclasses.replace(scenarios.five_link(), **gains)
    with pytest.raises(SimulationError, match=r"five_link failed at t = \d+\.\d{4} s: ") as info:
        simulate(sc, 10.0, 0.01)
    msg = str(info.value)
    assert "non-finite" in msg or "not positive definite" in msg or "rods back" in msg
    assert isinstance(info.value, RuntimeError)
    assert_partial_run_is_clean(info.value, 0.01, 10.0)
    assert f"t = {info.value.trajectory.t[-1]:.4f} s" in msg


def nan_after(t_fail: float):
    """A leader force that is zero until t_fail and NaN after it."""

    def force(t):
        t = np.asarray(t, dtype=float)
        f = np.zeros((*t.shape, 2))
        f[t > t_fail] = np.nan
        return f

    return force


def test_nan_leader_force_raises_simulation_error():
    """A leader force turning NaN after t = 0.5 stops the run at the last good sample (t = 0.5)
    with a SimulationError; the partial trajectory is finite."""
    sc = dataclasses.replace(scenarios.five_link(), leader_force=nan_after(0.5))
    with pytest.raises(SimulationError, match=r"failed at t = 0\.5000 s") as info:
        simulate(sc, 2.0, 0.01)
    assert_partial_run_is_clean(info.value, 0.01, 2.0)
    assert len(info.value.trajectory.t) == 51
    np.testing.assert_allclose(info.value.trajectory.t[-1], 0.5)


def test_nan_leader_force_from_the_start():
    """A NaN leader force at t = 0 fails at once: the message says non-finite, no samples kept."""
    sc = dataclasses.replace(scenarios.five_link(), leader_force=nan_after(-1.0))
    with pytest.raises(SimulationError, match=r"t = 0\.0000 s: .*non-finite") as info:
        simulate(sc, 1.0, 0.01)
    assert len(info.value.trajectory.t) == 0


def test_nan_leader_force_message_names_the_cause():
    """The SimulationError for a NaN leader force (after t = 0.5) says non-finite, not collapse."""
    sc = dataclasses.replace(scenarios.five_link(), leader_force=nan_after(0.5))
    with pytest.raises(SimulationError, match="non-finite"):
        simulate(sc, 2.0, 0.01)


def test_partial_run_samples_satisfy_constraints():
    """Samples kept in a SimulationError's trajectory still satisfy the rod constraints (eq. hol):
    the run should stop once the per-step projection can no longer restore them."""
    sc = dataclasses.replace(scenarios.five_link(), kc=1e12)
    with pytest.raises(SimulationError) as info:
        simulate(sc, 10.0, 0.01)
    tr = info.value.trajectory
    assert np.max(sc.system.constraint_residual(tr.Q)) <= 1e-9


def test_passive_run_ignores_leader_force():
    """controlled=False applies F = 0, so a NaN leader force cannot break a passive run."""
    sc = dataclasses.replace(scenarios.five_link(), leader_force=nan_after(0.5))
    tr = simulate(sc, 1.0, 0.01, controlled=False)
    assert np.all(np.isfinite(tr.Q)) and np.all(tr.F == 0.0)
