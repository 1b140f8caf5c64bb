"""The O(n) tree solver (issue: linear-time dynamics) against the dense closed form of Theorem 1."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sar_gym
from sar_gym import kernel


def random_state(system: sar_gym.SARSystem, rng: np.random.Generator):
    """A state on the constraint manifold (eqs. (hol), (vel_const)) and a random force."""
    ne, ell = system.n_edges, system.lengths
    phi = rng.uniform(-np.pi, np.pi, ne)
    rate = rng.normal(0.0, 2.0, ne)
    radial = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    tangent = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    Q = system.tree.nodes_from_edges(ell[:, None] * radial, rng.normal(size=2))
    Qd = system.tree.nodes_from_edges((ell * rate)[:, None] * tangent, rng.normal(size=2))
    return Q, Qd, rng.normal(size=Q.shape)


def dense_theorem1(system: sar_gym.SARSystem, Q, Qd, F):
    """eq. (Lambda) with a dense solve of J = L_e ⊙ Q_e Q_e^T, then eq. (consensus), in numpy."""
    D = system.tree.incidence
    Minv = np.diag(1.0 / system.masses)
    Qe, Qed = D.T @ Q, D.T @ Qd
    J = (D.T @ Minv @ D) * (Qe @ Qe.T)
    lam = np.linalg.solve(J, np.diag(D.T @ Minv @ F @ Qe.T + Qed @ Qed.T))
    Qdd = -Minv @ D @ np.diag(lam) @ Qe + Minv @ F - system.G
    return Qdd, lam


@settings(max_examples=40, deadline=None)
@given(n_links=st.integers(kernel.DENSE_MAX_EDGES + 1, 150), seed=st.integers(0, 2**31 - 1),
       shape=st.sampled_from(["random", "chain", "star", "broom"]))
def test_tree_solver_equals_dense_closed_form(n_links, seed, shape):
    """Beyond DENSE_MAX_EDGES rods the tree elimination gives Theorem 1's lambda and Q̈ to 1e-8."""
    rng = np.random.default_rng(seed)
    parents = {"random": [-1] + [int(rng.integers(0, i)) for i in range(1, n_links + 1)],
               "chain": [-1, *range(n_links)],
               "star": [-1] + [0] * n_links,
               "broom": [-1, *range(n_links // 2)] + [n_links // 2] * (n_links - n_links // 2)}
    system = sar_gym.SARSystem(parents[shape], rng.uniform(0.05, 2.0, n_links + 1),
                               rng.uniform(0.05, 0.5, n_links))
    Q, Qd, F = random_state(system, rng)
    Qdd, lam = system.accelerations(Q, Qd, F)
    Qdd_ref, lam_ref = dense_theorem1(system, Q, Qd, F)
    np.testing.assert_allclose(lam, lam_ref, rtol=1e-8, atol=1e-8 * np.abs(lam_ref).max())
    np.testing.assert_allclose(Qdd, Qdd_ref, rtol=1e-8, atol=1e-8 * np.abs(Qdd_ref).max())


@pytest.mark.parametrize("n_links", [1, 2, 5, 10])
def test_tree_path_equals_dense_path_on_small_trees(n_links):
    """Both solvers behind solve.hpp's factor/solve agree where the dense one is used (<= 10
    rods)."""
    assert n_links <= kernel.DENSE_MAX_EDGES
    rng = np.random.default_rng(n_links)
    system = sar_gym.scenarios.random_tree(n_links, seed=n_links).system
    Q, Qd, F = random_state(system, rng)
    Qe, Qed = system.edge_coordinates(Q), system.edge_coordinates(Qd)
    n, ne, d = system.n_nodes, system.n_edges, system.dim
    model = system.model
    S = np.empty(kernel.solver_size(n, d))
    assert kernel.tree_factor(model, Qe, S)
    G = F - system.masses[:, None] * system.G
    c = np.sum(Qed**2, axis=1)
    lam, acc = np.empty(ne), np.empty((n, d))
    kernel.tree_solve(model, Qe, c, G, S, lam, acc)
    Qdd, lam_dense = system.accelerations(Q, Qd, F)  # the dense path at this size
    np.testing.assert_allclose(lam, lam_dense, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(acc, Qdd, rtol=1e-10, atol=1e-12)


def test_thousand_link_trees_simulate_with_rigid_rods():
    """simulate runs 1000-rod chains, stars and random trees; every rod stays at its length."""
    for sc, substeps in [(sar_gym.scenarios.chain(1000), 4), (sar_gym.scenarios.star(1000), 1),
                         (sar_gym.scenarios.random_tree(1000, 0), 1)]:
        tr = sar_gym.simulate(sc, 0.2, 0.01, substeps=substeps)
        assert np.all(np.isfinite(tr.Q)) and np.all(np.isfinite(tr.lam))
        assert max(sc.system.constraint_residual(q) for q in tr.Q) < 1e-12


def test_long_chain_with_too_large_a_step_fails_loudly():
    """A 1000-rod chain at h = 0.01 s is too stiff for RK4: a SimulationError says so (no NaN)."""
    with pytest.raises(sar_gym.SimulationError, match="reduce dt") as info:
        sar_gym.simulate(sar_gym.scenarios.chain(1000), 1.0, 0.01)
    assert np.all(np.isfinite(info.value.trajectory.Q))


@pytest.mark.parametrize("env_id", ["sar_gym/Chain-v0", "sar_gym/RandomTree-v0"])
def test_thousand_link_envs_step(env_id):
    """Chain-v0 and RandomTree-v0 run with n_links=1000 (deep trees get more substeps)."""
    env = gym.make(env_id, n_links=1000)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (10_000,)
    if env_id == "sar_gym/Chain-v0":
        assert env.unwrapped.config.substeps == 8  # h <= 2.5 ms at depth 1000
    controller = sar_gym.baselines.DecentralizedController(env)
    for _ in range(5):
        obs, reward, terminated, _, info = env.step(controller.predict(obs)[0])
        assert np.isfinite(reward) and not terminated
        assert info["constraint_residual"] < 1e-12


@pytest.mark.slow
def test_deep_chain_env_runs_from_the_paper_start_at_the_default_substeps():
    """A 1000-rod chain whips: the default step (h <= 2.5 ms at this depth, so 8 substeps at
    dt = 0.02 s) keeps it on its rods for 100 control steps, idle or under the paper's law."""
    from sar_gym.baselines import DecentralizedController

    env = gym.make("sar_gym/Chain-v0", n_links=1000, initial_state="paper")
    assert env.unwrapped.config.substeps == 8
    controller = DecentralizedController(env)
    for policy in (lambda o: np.zeros(env.action_space.shape, np.float32),
                   lambda o: controller.predict(o)[0]):
        obs, _ = env.reset(seed=0)
        for _ in range(100):
            obs, _, terminated, _, info = env.step(policy(obs))
            assert not terminated, info.get("termination_reason")
        assert info["constraint_residual"] < 1e-9
