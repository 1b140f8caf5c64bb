"""The single Gymnasium environment SAREnv (sar_gym/envs/sar_env.py) behind the registered ids.

Checks the API contracts (Gymnasium's and stable-baselines3's env checkers, spaces, seeding,
truncation, rendering) and the documented physics of an env step: the observation layout, the
reward, the leader-follower force structure and Proposition 1 (lambda does not depend on U).
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import inspect
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sar_gym import scenarios
from sar_gym.envs import SAREnv

ENV_IDS = ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0", "sar_gym/Chain-v0",
           "sar_gym/RandomTree-v0"]
SCENARIOS = {  # the scenario behind each id with its registered kwargs
    "sar_gym/TwoLink-v0": scenarios.two_link,
    "sar_gym/FiveLink-v0": scenarios.five_link,
    "sar_gym/Chain-v0": lambda: scenarios.chain(5),
    "sar_gym/RandomTree-v0": lambda: scenarios.random_tree(5, 0),
}
INFO_SCALARS = ("t", "mse", "constraint_residual", "reward_tracking", "reward_velocity",
                "reward_effort", "saturation")
E2 = np.array([0.0, 1.0])


def edges(Q: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """r_ej = q_head - q_tail for every edge j (head j+1, tail parents[j+1])."""
    return Q[1:] - Q[parents[1:]]


def angles(Q: np.ndarray, parents: np.ndarray) -> np.ndarray:
    r = edges(Q, parents)
    return np.arctan2(r[:, 1], r[:, 0])


def snapshot(env: gym.Env) -> tuple[np.ndarray, np.ndarray, float]:
    """A copy of the env's state (Q, Q̇, t), through the public ``env.unwrapped.state``."""
    return tuple(env.unwrapped.state)


def restore(env: gym.Env, state: tuple[np.ndarray, np.ndarray, float]) -> None:
    """Put the env back at a :func:`snapshot` (``env.unwrapped.set_state``)."""
    env.unwrapped.set_state(*state)


def random_actions(env: gym.Env, steps: int, seed: int, scale: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return scale * rng.uniform(-1.0, 1.0, (steps, *env.action_space.shape))


def assert_info_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], str):
            assert a[k] == b[k]
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# -- API checkers -------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs", [{}, {"action_mode": "projected"}, {"leader_force": "random"}],
                         ids=["default", "projected", "random_force"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_checkers_pass(env_id, kwargs):
    """Gymnasium's and stable-baselines3's env checkers accept every id, without warnings."""
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
        sb3_check_env(env.unwrapped, warn=True)
    assert [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)] == []
    assert isinstance(env.unwrapped, SAREnv)


# -- time ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_time_constants(env_id):
    """Every id has 500-step (10 s) episodes at dt = 0.02 and renders at 50 fps."""
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == 500
    assert env.unwrapped.dt == 0.02
    assert env.metadata["render_fps"] == 50
    assert env.unwrapped.metadata["render_fps"] == 50


@pytest.mark.parametrize(("dt", "fps"), [(0.05, 20), (0.01, 100), (0.04, 25)])
def test_render_fps_follows_dt(dt, fps):
    """metadata["render_fps"] is 1/dt, per instance (the class default stays 50)."""
    env = gym.make("sar_gym/FiveLink-v0", dt=dt)
    assert env.unwrapped.dt == dt
    assert env.metadata["render_fps"] == fps
    assert SAREnv.metadata["render_fps"] == 50


def test_truncates_at_500_steps():
    """The env truncates itself exactly at step 500, i.e. t = 10 s, without terminating."""
    env = gym.make("sar_gym/TwoLink-v0", initial_state="paper")
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for k in range(1, 501):
        obs, _, terminated, truncated, info = env.step(zero)
        assert not terminated
        assert truncated == (k == 500), k
    assert info["t"] == pytest.approx(10.0, abs=1e-9)
    assert np.all(np.isfinite(obs))


# -- seeding and starts ----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_episode(env_id):
    """Two envs reset with the same seed give identical obs, rewards and infos step by step."""
    envs = [gym.make(env_id, leader_force="random") for _ in range(2)]
    first = [e.reset(seed=123) for e in envs]
    np.testing.assert_array_equal(first[0][0], first[1][0])
    assert_info_equal(first[0][1], first[1][1])
    for a in random_actions(envs[0], 60, seed=5, scale=1.5):
        (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = (e.step(a) for e in envs)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2 and te1 == te2 and tr1 == tr2
        assert_info_equal(i1, i2)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_different_seeds_differ(env_id):
    """Different seeds give different random starts."""
    env = gym.make(env_id)
    o1, i1 = env.reset(seed=1)
    o2, i2 = env.reset(seed=2)
    assert not np.array_equal(o1, o2)
    assert not np.array_equal(i1["node_positions"], i2["node_positions"])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_paper_start_is_the_scenario_start(env_id):
    """initial_state="paper" starts exactly at the scenario's Q0, t = 0, whatever the seed."""
    sc = SCENARIOS[env_id]()
    env = gym.make(env_id, initial_state="paper")
    for seed in (0, 1):
        _, info = env.reset(seed=seed)
        np.testing.assert_array_equal(info["node_positions"], sc.Q0)
        assert info["t"] == 0.0


def test_five_link_paper_start_matches_paper():
    """FiveLink's paper start: r_e1 = r_e2 = (0, -l), r_e3..5 = (0, l), the leader at the origin."""
    env = gym.make("sar_gym/FiveLink-v0", initial_state="paper")
    _, info = env.reset(seed=0)
    Q = info["node_positions"]
    np.testing.assert_array_equal(Q, scenarios.five_link().Q0)
    np.testing.assert_array_equal(Q[0], [0.0, 0.0])
    r = edges(Q, scenarios.five_link().system.tree.parents)
    np.testing.assert_allclose(r, [[0, -0.3], [0, -0.3], [0, 0.3], [0, 0.3], [0, 0.3]],
                               atol=1e-15)


def test_reset_option_overrides_start_once():
    """options={"initial_state": "paper"} gives Q0 for that reset only; the next is random again."""
    Q0 = scenarios.five_link().Q0
    env = gym.make("sar_gym/FiveLink-v0")
    _, info = env.reset(seed=3)
    assert not np.allclose(info["node_positions"], Q0)
    _, info = env.reset(options={"initial_state": "paper"})
    np.testing.assert_array_equal(info["node_positions"], Q0)
    _, info = env.reset()
    assert not np.allclose(info["node_positions"], Q0)
    with pytest.raises(ValueError, match="initial_state"):
        env.reset(options={"initial_state": "sideways"})


# -- observation -----------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observation_layout(env_id):
    """obs[10j:10j+10] = (r, ṙ, r_d, ṙ_d, r̈_d)_j / l_j from the state and scenario.desired(t)."""
    sc = SCENARIOS[env_id]()
    parents, ell = sc.system.tree.parents, sc.system.lengths
    env = gym.make(env_id)
    layout = env.unwrapped.sar_spec.obs
    assert layout.per_rod == 10 and layout.size == 10 * sc.system.n_edges
    obs, info = env.reset(seed=4)
    actions = random_actions(env, 25, seed=6)
    for k in range(len(actions) + 1):
        o = obs.reshape(sc.system.n_edges, 10).astype(float)
        for name, cols in (("direction", o[:, 0:2]), ("rate", o[:, 2:4]),
                           ("desired_direction", o[:, 4:6]), ("desired_rate", o[:, 6:8]),
                           ("desired_acceleration", o[:, 8:10])):
            np.testing.assert_array_equal(layout.field(obs, name), cols, err_msg=name)
        Q = info["node_positions"]
        Qd = env.unwrapped.state.Qdot
        np.testing.assert_array_equal(Q, env.unwrapped.state.Q)
        np.testing.assert_array_equal(obs, env.unwrapped.observation())
        np.testing.assert_allclose(o[:, 0:2], edges(Q, parents) / ell[:, None], atol=1e-6)
        np.testing.assert_allclose(o[:, 2:4], edges(Qd, parents) / ell[:, None], atol=1e-5)
        Rd, Rd_dot, Rd_ddot = sc.desired(info["t"])
        np.testing.assert_allclose(o[:, 4:6], Rd / ell[:, None], atol=1e-6)
        np.testing.assert_allclose(o[:, 6:8], Rd_dot / ell[:, None], atol=1e-6)
        np.testing.assert_allclose(o[:, 8:10], Rd_ddot / ell[:, None], rtol=1e-6, atol=1e-5)
        if k < len(actions):
            obs, _, _, _, info = env.step(actions[k])
    assert info["t"] == pytest.approx(0.02 * len(actions))


@pytest.mark.parametrize("mode", ["tangential", "projected"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observation_in_bounds_under_extreme_actions(env_id, mode):
    """200 steps of +-5 actions (clipped) keep obs float32, finite and inside observation_space."""
    env = gym.make(env_id, action_mode=mode)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    space = env.observation_space
    for _ in range(200):
        assert obs.dtype == np.float32 and obs.shape == space.shape
        assert np.all(np.isfinite(obs)) and space.contains(obs)
        a = rng.choice([-5.0, 5.0], size=env.action_space.shape)
        obs, reward, terminated, truncated, info = env.step(a)
        assert info["saturation"] == 1.0
        assert np.isfinite(reward)
        if terminated or truncated:
            obs, _ = env.reset()
    assert space.contains(obs)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_never_nonfinite_under_any_action(env_id):
    """Random, huge and stiff-input actions never give NaN/inf in obs, reward or info."""
    values = np.array([-1e300, -1e6, -5.0, -1.0, -0.3, 0.0, 0.3, 1.0, 5.0, 1e6, 1e300])
    reasons = set()
    # omega_max=1e6 is the largest allowed (tasks.OMEGA_MAX_LIMIT): practically no speed limit
    for kwargs in ({}, {"u_max": 1e3, "omega_max": 1e6}, {"u_max": 1e5, "leader_force": "random"}):
        env = gym.make(env_id, **kwargs)
        env.reset(seed=1)
        rng = np.random.default_rng(2)
        for _ in range(120):
            a = rng.choice(values, size=env.action_space.shape)
            obs, reward, terminated, truncated, info = env.step(a)
            assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
            assert np.isfinite(reward)
            for key, v in info.items():
                if key != "termination_reason":
                    assert np.all(np.isfinite(v)), key
            if terminated:
                reasons.add(info["termination_reason"].split(":")[0])
            if terminated or truncated:
                env.reset()
    assert reasons  # the stiff settings do reach failures, and they are reported
    assert reasons <= {"nonfinite", "singular", "diverged", "angular_speed"}


@pytest.mark.parametrize(("mode", "action", "fraction"), [
    ("tangential", [5.0, -5.0, 0.3, 2.0, -0.2], 0.6),
    ("tangential", [1.0, -1.0, 0.0, 0.5, -0.999], 0.0),
    ("projected", [5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.5], 0.2),
])
def test_saturation_reports_clipped_fraction(mode, action, fraction):
    """info["saturation"] is the clipped fraction of entries; the effort uses clipped values."""
    env = gym.make("sar_gym/FiveLink-v0", action_mode=mode)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array(action))
    assert info["saturation"] == pytest.approx(fraction)
    assert info["reward_effort"] == pytest.approx(np.sum(np.clip(action, -1, 1) ** 2))


# -- info and reward -------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_info_keys_and_shapes(env_id):
    """info has the documented keys and shapes at reset and after steps; residual < 1e-12."""
    sc = SCENARIOS[env_id]()
    n = sc.system.n_nodes
    parents = sc.system.tree.parents
    env = gym.make(env_id)
    _, info = env.reset(seed=0)
    infos = [info]
    for a in random_actions(env, 30, seed=1):
        infos.append(env.step(a)[4])
    shapes = {"edge_error": (n - 1,), "forces": (n, 2), "multipliers": (n - 1,),
              "leader_force": (2,), "node_positions": (n, 2)}
    for info in infos:
        assert set(info) == set(INFO_SCALARS) | set(shapes)
        for k in INFO_SCALARS:
            assert isinstance(info[k], float), k
        for k, shape in shapes.items():
            assert np.shape(info[k]) == shape, k
        assert info["constraint_residual"] < 1e-12
        Rd = sc.desired(info["t"])[0]
        err = np.linalg.norm(edges(info["node_positions"], parents) - Rd, axis=-1)
        np.testing.assert_allclose(info["edge_error"], err, atol=1e-12)
        assert info["mse"] == pytest.approx(np.mean(err**2), abs=1e-14)
    assert infos[-1]["t"] == pytest.approx(0.6)


@pytest.mark.parametrize("weights", [None, (2.0, 0.5, 0.3), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0)])
@pytest.mark.parametrize("env_id", ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"])
def test_reward_is_weighted_sum_of_terms(env_id, weights):
    """reward = -(w_c tracking + w_v velocity + w_u effort)/(n-1), default (1.0, 0.05, 0.01)."""
    kwargs = {} if weights is None else {"reward_weights": weights}
    w = (1.0, 0.05, 0.01) if weights is None else weights
    sc = SCENARIOS[env_id]()
    parents, ell, ne = sc.system.tree.parents, sc.system.lengths, sc.system.n_edges
    env = gym.make(env_id, **kwargs)
    env.reset(seed=2)
    for a in random_actions(env, 20, seed=3, scale=1.3):
        _, reward, _, _, info = env.step(a)
        Rd, Rd_dot, _ = sc.desired(info["t"])
        r = edges(info["node_positions"], parents)
        rdot = edges(env.unwrapped.state.Qdot, parents)
        tracking = np.sum(((r - Rd) / ell[:, None]) ** 2)
        velocity = np.sum(((rdot - Rd_dot) / ell[:, None]) ** 2)
        effort = np.sum(np.clip(a, -1, 1) ** 2)
        assert info["reward_tracking"] == pytest.approx(tracking, rel=1e-9, abs=1e-12)
        assert info["reward_velocity"] == pytest.approx(velocity, rel=1e-9, abs=1e-12)
        assert info["reward_effort"] == pytest.approx(effort, rel=1e-12)
        expected = -(w[0] * tracking + w[1] * velocity + w[2] * effort) / ne
        assert reward == pytest.approx(expected, rel=1e-9, abs=1e-12)
        assert isinstance(reward, float)


@pytest.mark.parametrize("env_id", ["sar_gym/TwoLink-v0", "sar_gym/RandomTree-v0"])
def test_perfect_idle_tracking_scores_zero(env_id):
    """Placed at rest on a constant desired shape, the zero action scores ~0 for a whole episode."""
    env = gym.make(env_id)
    env.reset(seed=0)
    sc = SCENARIOS[env_id]()
    Q = sc.system.tree.nodes_from_edges(sc.desired(0.0)[0])
    env.unwrapped.set_state(Q, np.zeros_like(Q), 0.0)
    rewards = [env.step(np.zeros(env.action_space.shape))[1] for _ in range(500)]
    assert max(abs(r) for r in rewards) < 1e-12


@pytest.mark.parametrize(("env_id", "u_max"), [("sar_gym/TwoLink-v0", 2.0),
                                               ("sar_gym/FiveLink-v0", 6.0)])
def test_default_u_max(env_id, u_max):
    """u_max defaults to 2 k_c max_j l_j (TwoLink 2.0, FiveLink 6.0) and can be overridden."""
    assert gym.make(env_id).unwrapped.sar_spec.u_max == pytest.approx(u_max)
    assert gym.make(env_id, u_max=1.5).unwrapped.sar_spec.u_max == 1.5


# -- Proposition 1 and the force structure ---------------------------------------------------------
@pytest.mark.parametrize("mode", ["tangential", "projected"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_proposition1_multipliers_do_not_depend_on_action(env_id, mode):
    """Proposition 1: from one state, two actions give different F but lambda does not depend on
    the agent's input: the env's lambda is Theorem 1's under F and under F without M H^T U."""
    env = gym.make(env_id, action_mode=mode, leader_force="random")
    env.reset(seed=7)
    for a in random_actions(env, 5, seed=8):
        env.step(a)
    state = snapshot(env)
    system = env.unwrapped.system
    m, g = system.masses, system.gravity
    results = []
    for a in (np.full(env.action_space.shape, 0.8), -np.linspace(-1, 1, env.action_space.shape[0])):
        restore(env, state)
        _, _, terminated, _, info = env.step(a)
        assert not terminated
        Q, Qd, F = info["node_positions"], env.unwrapped.state.Qdot, info["forces"]
        F_idle = m[:, None] * (info["leader_force"] / m[0] + g * E2)  # the same law with U = 0
        lam_F, lam_idle = system.multipliers(Q, Qd, F), system.multipliers(Q, Qd, F_idle)
        np.testing.assert_allclose(info["multipliers"], lam_F, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(lam_F, lam_idle, rtol=1e-12, atol=1e-13)
        assert np.abs(F - F_idle).max() > 0.1  # the action did change the forces
        # the leader gets no agent input: f_1 = f_l(t) + m_1 g e_2
        np.testing.assert_allclose(F[0], info["leader_force"] + m[0] * g * E2, atol=1e-12)
        results.append(info)
    info1, info2 = results
    assert np.abs(info1["forces"] - info2["forces"]).max() > 0.1
    assert not np.allclose(info1["node_positions"], info2["node_positions"])


@pytest.mark.parametrize("leader_force", ["paper", "random", "none", "callable"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_leader_row_of_forces(env_id, leader_force):
    """Row 0 of info["forces"] is f_l + m_1 g e_2 at every step: the leader gets no agent input."""
    force = (lambda t: np.array([0.3 * np.cos(t), np.sin(t)])) if leader_force == "callable" \
        else leader_force
    env = gym.make(env_id, leader_force=force)
    m0, g = env.unwrapped.system.masses[0], env.unwrapped.system.gravity
    _, info = env.reset(seed=0)
    infos = [info] + [env.step(a)[4] for a in random_actions(env, 20, seed=1, scale=2.0)]
    for info in infos:
        np.testing.assert_allclose(info["forces"][0], info["leader_force"] + m0 * g * E2,
                                   atol=1e-12)
    pushed = max(np.abs(i["leader_force"]).max() for i in infos)
    quiet = leader_force == "none" or (leader_force == "paper" and env_id in ENV_IDS[2:])
    assert (pushed == 0.0) if quiet else (pushed > 1e-3)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_forces_follow_leader_follower_law(env_id):
    """F = M(1 f_lᵀ/m_1 + G + Hᵀ U) with u_j = u_max a_j n̂_j at the end state (tangential)."""
    env = gym.make(env_id)
    system = env.unwrapped.system
    parents, order = system.tree.parents, system.tree.order
    m, g, ell = system.masses, system.gravity, system.lengths
    u_max = env.unwrapped.sar_spec.u_max
    env.reset(seed=0)
    for a in random_actions(env, 10, seed=2, scale=1.5):
        _, _, _, _, info = env.step(a)
        r = edges(info["node_positions"], parents)
        n_hat = np.stack([-r[:, 1], r[:, 0]], axis=-1) / ell[:, None]
        U = u_max * np.clip(a, -1, 1)[:, None] * n_hat
        per_mass = np.zeros((system.n_nodes, 2))  # f_l/m_1 + sum of u_j on the path to node i
        per_mass[0] = info["leader_force"] / m[0]
        for i in order[1:]:
            per_mass[i] = per_mass[parents[i]] + U[i - 1]
        expected = m[:, None] * (per_mass + g * E2)
        np.testing.assert_allclose(info["forces"], expected, atol=1e-9)


# -- actions ---------------------------------------------------------------------------------------
def test_positive_tangential_action_turns_rod_counter_clockwise():
    """a_j > 0 turns rod j counter-clockwise relative to a zero action (a_j < 0 clockwise)."""
    env = gym.make("sar_gym/FiveLink-v0")
    env.reset(seed=11)
    for a in random_actions(env, 3, seed=12):
        env.step(a)
    state = snapshot(env)
    parents = env.unwrapped.system.tree.parents
    ne = env.action_space.shape[0]
    restore(env, state)
    base = angles(env.step(np.zeros(ne))[4]["node_positions"], parents)
    for j in range(ne):
        for sign in (1.0, -1.0):
            a = np.zeros(ne)
            a[j] = sign
            restore(env, state)
            turned = angles(env.step(a)[4]["node_positions"], parents)
            d = np.angle(np.exp(1j * (turned - base)))
            assert sign * d[j] > 1e-3, (j, sign, d)
            assert np.abs(np.delete(d, j)).max() < 0.1 * abs(d[j])


def test_projected_radial_component_has_no_effect_from_rest():
    """Projected mode: from rest, a purely along-rod action equals the zero action (~1e-12)."""
    env = gym.make("sar_gym/FiveLink-v0", action_mode="projected", initial_state="paper")
    _, info = env.reset(seed=0)
    state = snapshot(env)
    r = edges(info["node_positions"], env.unwrapped.system.tree.parents)
    r_hat = r / np.linalg.norm(r, axis=-1, keepdims=True)
    restore(env, state)
    o0, *_ = env.step(np.zeros(10))
    Q0, Qd0 = snapshot(env)[:2]
    restore(env, state)
    o1, *_, info1 = env.step((0.7 * r_hat).ravel())
    Q1, Qd1 = snapshot(env)[:2]
    np.testing.assert_allclose(Q1, Q0, atol=1e-12)
    np.testing.assert_allclose(Qd1, Qd0, atol=1e-12)
    np.testing.assert_allclose(o1, o0, atol=1e-7)
    assert info1["reward_effort"] == pytest.approx(5 * 0.49)


def test_projected_radial_component_is_removed_while_moving():
    """Projected, moving rods: an along-rod part acts < 2% as much as an equal tangential one."""
    # P_j is re-applied at every RK4 stage while the action is held, so the along-rod part of a
    # leaks into the tangent only as the rod turns within the step: O(omega dt), not zero.
    env = gym.make("sar_gym/FiveLink-v0", action_mode="projected")
    env.reset(seed=3)
    for a in random_actions(env, 3, seed=4):
        env.step(a)
    state = snapshot(env)
    r = edges(state[0], env.unwrapped.system.tree.parents)
    r_hat = r / np.linalg.norm(r, axis=-1, keepdims=True)
    n_hat = np.stack([-r_hat[:, 1], r_hat[:, 0]], axis=-1)
    base = 0.4 * n_hat
    outcomes = []
    for a in (base, base + 0.6 * r_hat, base + 0.6 * n_hat):
        restore(env, state)
        env.step(a.ravel())
        outcomes.append(snapshot(env)[1])
    radial_effect = np.abs(outcomes[1] - outcomes[0]).max()
    tangential_effect = np.abs(outcomes[2] - outcomes[0]).max()
    assert radial_effect < 0.02 * tangential_effect


@pytest.mark.parametrize("bad", [np.zeros(4), np.zeros((5, 1)), np.zeros(10), np.zeros(())])
def test_wrong_action_shape_raises(bad):
    """An action of the wrong shape raises ValueError naming the expected shape."""
    env = gym.make("sar_gym/FiveLink-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(5,\)"):
        env.unwrapped.step(bad)


@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
def test_nonfinite_action_raises_and_leaves_state(bad_value):
    """A NaN/inf action raises ValueError, leaves the state, and later steps match a fresh env."""
    actions = random_actions(gym.make("sar_gym/FiveLink-v0"), 6, seed=9)
    env, fresh = gym.make("sar_gym/FiveLink-v0"), gym.make("sar_gym/FiveLink-v0")
    for e in (env, fresh):
        e.reset(seed=21)
        for a in actions[:3]:
            e.step(a)
    before = (*env.unwrapped.state, env.unwrapped.observation())
    bad = actions[3].copy()
    bad[2] = bad_value
    with pytest.raises(ValueError, match="finite"):
        env.unwrapped.step(bad)
    after = (*env.unwrapped.state, env.unwrapped.observation())
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(x, y)
    for a in actions[3:]:
        o1, r1, te1, tr1, i1 = env.unwrapped.step(a)
        o2, r2, te2, tr2, i2 = fresh.unwrapped.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, te1, tr1) == (r2, te2, tr2)
        assert_info_equal(i1, i2)


def test_step_before_reset_raises():
    """step() before reset() raises ResetNeeded, on the bare env and through gym.make."""
    with pytest.raises(gym.error.ResetNeeded):
        SAREnv("five_link").step(np.zeros(5))
    with pytest.raises(gym.error.ResetNeeded):
        gym.make("sar_gym/FiveLink-v0").step(np.zeros(5))


# -- leader force ----------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_leader_force_none_is_zero(env_id):
    """leader_force="none" gives f_l = 0 at reset and every step."""
    env = gym.make(env_id, leader_force="none")
    _, info = env.reset(seed=0)
    infos = [info] + [env.step(a)[4] for a in random_actions(env, 15, seed=0)]
    for info in infos:
        np.testing.assert_array_equal(info["leader_force"], [0.0, 0.0])


def test_leader_force_paper_is_the_scenario_force():
    """leader_force="paper" (default) applies FiveLink's f_l(t) = (0, sin 2 pi t)."""
    env = gym.make("sar_gym/FiveLink-v0")
    _, info = env.reset(seed=0)
    infos = [info] + [env.step(np.zeros(5))[4] for _ in range(30)]
    for info in infos:
        np.testing.assert_allclose(info["leader_force"], [0.0, np.sin(2 * np.pi * info["t"])],
                                   atol=1e-12)


def leader_forces(env_id: str, seed: int, steps: int = 500) -> np.ndarray:
    env = gym.make(env_id, leader_force="random")
    _, info = env.reset(seed=seed)
    return np.array([info["leader_force"]]
                    + [env.step(np.zeros(env.action_space.shape))[4]["leader_force"]
                       for _ in range(steps)])


@pytest.mark.parametrize("env_id", ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"])
def test_leader_force_random_is_seeded_and_smooth(env_id):
    """leader_force="random" is seeded, differs by seed, is bounded and changes smoothly."""
    # documented: three sinusoids, amplitude <= 0.2 M N each, 0.1-1 Hz: |f| <= 0.6 M and
    # |f(t + dt) - f(t)| <= sum_k A_k w_k dt <= 0.6 M 2 pi (1 Hz) dt
    a, b, c = leader_forces(env_id, 0), leader_forces(env_id, 0), leader_forces(env_id, 1)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
    total_mass = SCENARIOS[env_id]().system.total_mass
    assert np.abs(a).max() <= 0.6 * total_mass
    max_change = 0.6 * total_mass * 2 * np.pi * 1.0 * 0.02
    for f in (a, c):
        assert np.abs(np.diff(f, axis=0)).max() <= max_change
        assert np.abs(f).max() > 1e-3


def test_leader_force_callable_is_used():
    """A callable t -> (0, sin t) is applied: info["leader_force"] equals it at info["t"]."""
    def force(t):
        return np.array([0.0, np.sin(t)])

    env = gym.make("sar_gym/FiveLink-v0", leader_force=force)
    _, info = env.reset(seed=0)
    infos = [info] + [env.step(a)[4] for a in random_actions(env, 40, seed=0)]
    for info in infos:
        np.testing.assert_allclose(info["leader_force"], force(info["t"]), atol=1e-12)
    assert infos[-1]["leader_force"][1] == pytest.approx(np.sin(0.8))
    # and it drives the dynamics: a different callable gives a different trajectory
    other = gym.make("sar_gym/FiveLink-v0", leader_force=lambda t: np.zeros(2))
    other.reset(seed=0)
    for a in random_actions(other, 40, seed=0):
        last = other.step(a)[4]
    assert not np.allclose(last["node_positions"], infos[-1]["node_positions"])


def test_leader_force_callable_bad_shape_raises():
    """A callable that does not return a finite (2,) array raises ValueError (at reset already,
    with the same message as at step)."""
    env = gym.make("sar_gym/FiveLink-v0", leader_force=lambda t: np.zeros(3))
    with pytest.raises(ValueError, match=r"leader_force\(t\) must return a finite real array"):
        env.reset(seed=0)
    # one that goes bad later raises at that step
    late = gym.make("sar_gym/FiveLink-v0", leader_force=lambda t: np.zeros(2 if t < 0.03 else 3))
    late.reset(seed=0)
    late.step(np.zeros(5))  # its RK4 stages span t = 0 .. 0.02
    with pytest.raises(ValueError, match=r"leader_force\(t\) must return a finite real array"):
        late.step(np.zeros(5))


# -- argument validation ---------------------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "match"), [
    ({"leader_force": "sideways"}, "leader_force must be one of"),
    ({"leader_force": 5}, "leader_force must be one of"),
    ({"leader_force": None}, "leader_force must be one of"),
    ({"initial_state": "upside_down"}, "initial_state must be one of"),
    ({"initial_state": None}, "initial_state must be one of"),
    ({"action_mode": "cartesian"}, "action_mode must be one of"),
    ({"dt": 0.0}, "dt"),
    ({"dt": -0.02}, "dt"),
    ({"dt": float("nan")}, "dt"),
    ({"dt": float("inf")}, "dt"),
    ({"u_max": 0.0}, "u_max"),
    ({"u_max": -1.0}, "u_max"),
    ({"u_max": float("inf")}, "u_max"),
    ({"u_max": float("nan")}, "u_max"),
    ({"reward_weights": (1.0, 0.05)}, "reward_weights"),
    ({"reward_weights": (1.0, -0.05, 0.01)}, "reward_weights"),
    ({"reward_weights": (1.0, float("nan"), 0.01)}, "reward_weights"),
    ({"substeps": 0}, "substeps"),
    ({"substeps": 1.5}, "substeps"),
    ({"omega_max": 0.0}, "omega_max"),
    ({"render_mode": "ascii"}, "render_mode"),
    ({"task": "six_link"}, "task must be one of"),
    ({"n_links": 3}, "takes no n_links"),
    ({"tree_seed": 1}, "takes no n_links"),
])
def test_bad_kwargs_raise_clear_value_error(kwargs, match):
    """Bad constructor arguments raise ValueError with a message naming the argument."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gym.make's own warning about the unknown render_mode
        with pytest.raises(ValueError, match=match):
            gym.make("sar_gym/FiveLink-v0", **kwargs)


@pytest.mark.parametrize(("env_id", "kwargs"), [
    ("sar_gym/Chain-v0", {"n_links": 0}),
    ("sar_gym/Chain-v0", {"n_links": 2.5}),
    ("sar_gym/RandomTree-v0", {"n_links": -1}),
    ("sar_gym/TwoLink-v0", {"n_links": 2}),
])
def test_bad_task_kwargs_raise(env_id, kwargs):
    """Bad n_links for the families, and any n_links for the paper's fixed tasks, raise."""
    with pytest.raises(ValueError, match="n_links"):
        gym.make(env_id, **kwargs)


def test_leader_force_array_gives_clear_message():
    """A constant array as leader_force is rejected with a message naming leader_force."""
    with pytest.raises(ValueError, match="leader_force"):
        gym.make("sar_gym/FiveLink-v0", leader_force=np.array([0.0, 1.0]))


def test_chain_rejects_tree_seed():
    """Chain-v0 has no tree to draw, so tree_seed is rejected like on the paper's tasks."""
    with pytest.raises(ValueError, match="tree_seed"):
        gym.make("sar_gym/Chain-v0", tree_seed=3)


# -- termination -----------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_angular_speed_termination(env_id):
    """With omega_max=0.5 a random start terminates with reason "angular_speed", finite obs."""
    env = gym.make(env_id, omega_max=0.5)
    env.reset(seed=0)
    for _ in range(500):
        obs, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
        if terminated or truncated:
            break
    assert terminated is True and truncated is False
    assert info["termination_reason"].startswith("angular_speed")
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
    rates = obs.reshape(-1, 10)[:, 2:4]
    assert np.abs(rates).max() <= 0.5


def test_no_termination_reason_while_running():
    """termination_reason appears only on terminated steps."""
    env = gym.make("sar_gym/FiveLink-v0")
    env.reset(seed=0)
    for a in random_actions(env, 50, seed=0):
        _, _, terminated, _, info = env.step(a)
        assert not terminated
        assert "termination_reason" not in info


# -- rendering -------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"])
def test_render_rgb_array(env_id):
    """render_mode="rgb_array" returns a (600, 600, 3) uint8 frame after reset and steps."""
    pytest.importorskip("pygame")
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frames = [env.render()]
    for a in random_actions(env, 3, seed=0):
        env.step(a)
        frames.append(env.render())
    env.close()
    for f in frames:
        assert isinstance(f, np.ndarray) and f.shape == (600, 600, 3) and f.dtype == np.uint8
        assert f.std() > 0  # something is drawn
    assert not np.array_equal(frames[0], frames[-1])


def test_render_without_mode_warns_and_returns_none():
    """render() without a render_mode returns None and warns."""
    env = gym.make("sar_gym/FiveLink-v0")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.unwrapped.render() is None


def test_render_human_with_dummy_driver():
    """render_mode="human" runs headless (SDL dummy driver) through reset, steps and close."""
    pytest.importorskip("pygame")
    env = gym.make("sar_gym/FiveLink-v0", render_mode="human")
    env.reset(seed=0)
    for a in random_actions(env, 3, seed=0):
        obs, *_ = env.step(a)
    assert env.render() is None
    env.close()
    assert np.all(np.isfinite(obs))


# -- documentation ---------------------------------------------------------------------------------
def test_docstring_sections():
    """SAREnv's docstring has the cartpole-style sections, in order."""
    doc = inspect.getdoc(SAREnv)
    sections = ["Description", "Action Space", "Observation Space", "Rewards", "Starting State",
                "Episode End", "Arguments", "Version History"]
    positions = [doc.find(f"## {s}") for s in sections]
    assert all(p >= 0 for p in positions), dict(zip(sections, positions, strict=True))
    assert positions == sorted(positions)


# -- sizes -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(("env_id", "kwargs", "scenario"), [
    ("sar_gym/Chain-v0", {"n_links": 12}, lambda: scenarios.chain(12)),
    ("sar_gym/RandomTree-v0", {"tree_seed": 3}, lambda: scenarios.random_tree(5, 3)),
    ("sar_gym/RandomTree-v0", {"n_links": 9, "tree_seed": 3}, lambda: scenarios.random_tree(9, 3)),
])
@pytest.mark.parametrize("mode", ["tangential", "projected"])
def test_families_scale_with_n_links(env_id, kwargs, scenario, mode):
    """Chain-v0(n_links=12) and RandomTree-v0(tree_seed=3) run; spaces and info scale with n."""
    sc = scenario()
    ne = sc.system.n_edges
    env = gym.make(env_id, action_mode=mode, initial_state="paper", **kwargs)
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["node_positions"], sc.Q0)
    assert obs.shape == (10 * ne,) == env.observation_space.shape
    assert env.action_space.shape == ((2 * ne,) if mode == "projected" else (ne,))
    for a in random_actions(env, 30, seed=0):
        obs, _, terminated, _, info = env.step(a)
        assert not terminated
    assert info["forces"].shape == (ne + 1, 2) and info["edge_error"].shape == (ne,)
    assert info["constraint_residual"] < 1e-12
    assert env.observation_space.contains(obs)


def test_random_tree_seed_changes_tree():
    """RandomTree-v0 with tree_seed=3 is scenarios.random_tree(5, 3), not the default tree."""
    env = gym.make("sar_gym/RandomTree-v0", tree_seed=3)
    tree = env.unwrapped.system.tree
    np.testing.assert_array_equal(tree.parents, scenarios.random_tree(5, 3).system.tree.parents)
    np.testing.assert_array_equal(env.unwrapped.system.lengths,
                                  scenarios.random_tree(5, 3).system.lengths)
    assert not np.array_equal(env.unwrapped.system.lengths,
                              gym.make("sar_gym/RandomTree-v0").unwrapped.system.lengths)


# -- public state ----------------------------------------------------------------------------------
def test_state_and_set_state_round_trip():
    """env.unwrapped.state read from one env and set on another continues identically; set_state
    refuses a wrong shape, a non-finite value, a state off the rods, and a bad t."""
    a, b = gym.make("sar_gym/FiveLink-v0"), gym.make("sar_gym/FiveLink-v0")
    a.reset(seed=0)
    b.reset(seed=1)
    for act in random_actions(a, 3, seed=0):
        a.step(act)
    state = a.unwrapped.state
    assert state.t == pytest.approx(0.06) and isinstance(state.t, float)
    state.Q[:] = 0.0  # a copy: the env is untouched
    state = a.unwrapped.state
    assert np.any(state.Q != 0.0)
    b.unwrapped.set_state(*state)
    np.testing.assert_array_equal(b.unwrapped.observation(), a.unwrapped.observation())
    for act in random_actions(a, 5, seed=1):
        (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = a.step(act), b.step(act)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, te1, tr1) == (r2, te2, tr2)
        assert_info_equal(i1, i2)
    Q, Qd, _ = b.unwrapped.state
    with pytest.raises(ValueError, match="shape"):
        b.unwrapped.set_state(Q[:-1], Qd[:-1])
    with pytest.raises(ValueError, match="finite"):
        b.unwrapped.set_state(Q, np.full_like(Qd, np.nan))
    with pytest.raises(ValueError, match="rod constraints"):
        b.unwrapped.set_state(2.0 * Q, Qd)
    with pytest.raises(ValueError, match="t must be"):
        b.unwrapped.set_state(Q, Qd, float("inf"))
    np.testing.assert_array_equal(b.unwrapped.state.Q, Q)  # a refused state changes nothing
