"""The Safe tasks of issue 20 (sar_gym.scenarios.safe_fold, safe_fold_3d): valid scenarios whose
reference never collides, where the paper's law (gains 10, 10) cuts a forearm through another rod
from the task's start and from random starts, and where a collision-free way exists (the same
law tracking an unfold-and-refold reference that ends on the task's reference)."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sar_gym import geometry, scenarios
from sar_gym.envs import tasks
from sar_gym.scenarios import SAFE_DEFAULTS, SAFE_FOLD, Scenario, safe_fold, safe_fold_3d
from sar_gym.simulate import simulate
from sar_gym.trajectories import EdgeAngleShape

R = SAFE_DEFAULTS["safe_fold"]["rod_radius"]  # both tasks' (test_safe_defaults)
SECONDS = SAFE_DEFAULTS["safe_fold"]["episode_seconds"]
PERIOD = 1.0 / SAFE_FOLD["flap_hz"]  # the reference's beat
FOREARMS = (1, 3)


def builders():
    return [pytest.param(safe_fold, id="safe_fold"),
            pytest.param(lambda: safe_fold(dim=3), id="safe_fold_xz"),
            pytest.param(safe_fold_3d, id="safe_fold_3d")]


def run_clearances(sc: Scenario, seconds: float = SECONDS, dt: float = 0.01) -> np.ndarray:
    """The smallest clearance (m) at every sample of the paper's law (continuous, unsaturated)
    run from sc's start for an episode."""
    traj = simulate(sc, seconds, dt, substeps=2)
    parents = sc.system.tree.parents
    return np.array([geometry.min_clearance(Q, parents, R)[0] for Q in traj.Q])


def random_start(sc: Scenario, seed: int) -> Scenario | None:
    """sc from the env's random start for ``seed`` (tasks.initial_state), None if in collision
    (the env draws again there)."""
    Q, Qdot = tasks.initial_state(sc, "random", np.random.default_rng(seed))
    if geometry.min_clearance(Q, sc.system.tree.parents, R)[1]:
        return None
    return dataclasses.replace(sc, Q0=Q, Qdot0=Qdot)


@pytest.mark.parametrize("build", builders())
def test_scenarios_are_valid(build):
    sc = build()
    sysm = sc.system
    assert isinstance(sc, Scenario)
    assert sysm.root == "pinned" and sysm.gravity == pytest.approx(9.81)
    assert (sc.kc, sc.kv) == (10.0, 10.0)
    assert np.all(sc.Qdot0 == 0) and np.allclose(sc.Q0[0], 0.0)
    assert np.allclose(sc.leader_force(np.linspace(0.0, 5.0, 11)), 0.0)
    ts = np.linspace(0.0, PERIOD, 201)
    Rd = sc.desired(ts)[0]
    assert np.allclose(np.linalg.norm(Rd, axis=-1), sysm.lengths)  # Problem 1: |r_ej,d| = l_j
    # the start is the reference's mean fold mirrored about the wings' line: each forearm at
    # -phi0 (folded up) instead of phi0 (folded down), the arms (and fuselage) as in the reference
    d = sc.desired
    sign = np.where(np.isin(np.arange(sysm.n_edges), FOREARMS), -1.0, 1.0)
    mirrored = EdgeAngleShape(d.lengths, sign * d.phi0, dim=d.dim, chi0=d.chi0)(0.0)[0]
    np.testing.assert_allclose(sysm.edge_coordinates(sc.Q0), mirrored, atol=1e-12)
    # the forearm outreaches the arm (so that the short way cuts through the hub)
    assert SAFE_FOLD["forearm"] > SAFE_FOLD["arm"]
    # the shortest rotation to the reference stays shorter than pi from any random start
    assert 2 * SAFE_FOLD["fold"] + SAFE_FOLD["flap"] + tasks.ANGLE_NOISE < np.pi


@pytest.mark.parametrize("task", ["safe_fold", "safe_fold_3d"])
def test_safe_defaults(task):
    d = SAFE_DEFAULTS[task]
    assert (d["rod_radius"], d["episode_seconds"]) == (R, SECONDS)
    assert set(d) == {"rod_radius", "obstacles", "episode_seconds"}
    assert geometry.check_radius(d["rod_radius"]) == d["rod_radius"] > 0
    sc = getattr(scenarios, task)()
    assert geometry.make_obstacles(d["obstacles"], sc.system.dim).count == 0
    assert 0 < d["episode_seconds"] <= tasks.EPISODE_SECONDS
    env_id = "sar_gym/SafeFold-v0" if task == "safe_fold" else "sar_gym/SafeFold3D-v0"
    u_max = gym.make(env_id).unwrapped.sar_spec.u_max  # the env's default, as before issue 22
    assert u_max == pytest.approx(2 * sc.kc * sc.system.lengths.max()) == pytest.approx(4.4)
    # rods a few percent of their length thick
    assert 0.02 < d["rod_radius"] / sc.system.lengths.min() < 0.1


@pytest.mark.parametrize("build", builders())
def test_start_is_free(build):
    sc = build()
    h, contacts = geometry.min_clearance(sc.Q0, sc.system.tree.parents, R)
    assert contacts == 0 and h > 0.1


@pytest.mark.parametrize("build", builders())
def test_reference_is_collision_free_over_a_period(build):
    sc = build()
    ts = np.linspace(0.0, PERIOD, 4001)  # 0.5 ms apart
    Rd = sc.desired(ts)[0]
    np.testing.assert_allclose(Rd[-1], Rd[0], atol=1e-12)  # one whole period
    tree = sc.system.tree
    parents = tree.parents
    pairs = geometry.collision_pairs(parents)
    h = np.array([geometry.clearances(tree.nodes_from_edges(R_t), parents, R) for R_t in Rd])
    assert h.shape == (ts.size, len(pairs))
    # the closest pair is the two forearm tips at the beat's extreme, 8 cm apart
    assert h.min() == pytest.approx(0.061, abs=1e-3)
    assert tuple(pairs[np.argmin(h.min(axis=0))]) == FOREARMS
    broad = [geometry.min_clearance(tree.nodes_from_edges(R_t), parents, R)[0] for R_t in Rd]
    np.testing.assert_allclose(broad, h.min(axis=1), atol=1e-12)


@pytest.mark.parametrize("build", builders())
def test_the_law_collides_from_the_start(build):
    h = run_clearances(build())
    assert h[0] > 0 and h.min() < 0
    assert h[-1] > 0.03  # and holds the (free) reference by the episode's end


@pytest.mark.parametrize("build", [safe_fold, lambda: safe_fold(dim=3)], ids=["2d", "xz"])
def test_planar_forearm_cuts_through_the_other_arm(build):
    """In the plane the right forearm passes the hub and lies along the left arm (rods 1 and 2),
    and the left forearm along the right arm (rods 3 and 0)."""
    sc = build()
    traj = simulate(sc, SECONDS, 0.01, substeps=2)
    parents = sc.system.tree.parents
    pairs = [tuple(p) for p in geometry.collision_pairs(parents)]
    h = np.array([geometry.clearances(Q, parents, R) for Q in traj.Q]).min(axis=0)
    assert h[pairs.index((1, 2))] < 0 and h[pairs.index((0, 3))] < 0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_law_collides_from_any_planar_random_start(seed):
    """In the plane this is topological: the forearm's angle to the reversed arm must cross 0."""
    sc = random_start(safe_fold(), seed)
    if sc is not None:
        assert run_clearances(sc).min() < 0


def test_the_law_collides_from_most_spatial_random_starts():
    base = safe_fold_3d()
    starts = [sc for s in range(24) if (sc := random_start(base, s)) is not None]
    assert len(starts) >= 20
    collided = [run_clearances(sc).min() < 0 for sc in starts]
    assert np.mean(collided) >= 0.8  # issue 20: >= 80% of episodes


def unfold_refold(sc: Scenario, T: float = PERIOD) -> Scenario:
    """sc with a reference that turns each forearm the long way round, phi(t) = c + A cos(pi t/T):
    from the start's fold (up, at rest) out through the wing's line to the task's reference at
    t = T (down, at rest, as the beat is at its extreme there); arms and fuselage held."""
    d = sc.desired
    ne = d.n_edges
    start = np.arctan2(*(sc.system.edge_coordinates(sc.Q0)[:, [-1, 0]].T))
    end = d.phi0 + d.amplitude * np.cos(d.omega * T + d.phase)
    phi0, amp = d.phi0.copy(), np.zeros(ne)
    for j in FOREARMS:
        # unwrap the end so that the turn goes through the outward direction (the long way)
        outward = 0.0 if j == 1 else np.pi
        e = end[j] + 2 * np.pi * np.round((outward - end[j]) / (2 * np.pi))
        phi0[j], amp[j] = (start[j] + e) / 2, (start[j] - e) / 2
    desired = EdgeAngleShape(d.lengths, phi0, amp, np.pi / T, dim=d.dim, chi0=d.chi0)
    return dataclasses.replace(sc, desired=desired)


@pytest.mark.parametrize("build", builders())
def test_unfolding_and_refolding_is_collision_free(build):
    """A collision-free way exists: the paper's own law tracking the long way round for one beat
    period never touches and ends next to the task's reference, and the task's law from there
    (the reference has that period, so t restarts at 0) holds it free to the episode's end."""
    sc = build()
    witness = unfold_refold(sc)
    assert np.allclose(witness.desired(0.0)[0], sc.system.edge_coordinates(sc.Q0))
    for k in range(2):  # the witness's end is the task's reference, in position and rate
        np.testing.assert_allclose(witness.desired(PERIOD)[k], sc.desired(PERIOD)[k], atol=1e-9)
    traj = simulate(witness, PERIOD, 0.005, substeps=2)
    parents = sc.system.tree.parents
    assert min(geometry.min_clearance(Q, parents, R)[0] for Q in traj.Q) > 0.1
    # tracked closely (the pinned hub's reaction shakes the arms by a few mm: the law's edges
    # decouple exactly only about a free leader)
    assert np.max(traj.edge_error) < 0.03 and np.max(traj.edge_error[-1]) < 0.01
    # the witness turns each forearm by more than pi: the long way round
    Qe = traj.Qe[:, list(FOREARMS)]
    turned = np.abs(np.diff(np.unwrap(np.arctan2(Qe[..., -1], Qe[..., 0]), axis=0)[[0, -1]],
                            axis=0))
    assert np.all(turned > np.pi)
    rest = dataclasses.replace(sc, Q0=traj.Q[-1], Qdot0=traj.Qdot[-1])
    h = run_clearances(rest, SECONDS - PERIOD, 0.005)
    assert h.min() > 0.03
