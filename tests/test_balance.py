"""The upright balance and its catch (sar_gym/balance.py, agents/training/balance.py; issue 22).

Checked against formulations that share nothing with the module: SciPy's matrix exponential and
Riccati solver, the env's own RK4 step (finite differences of what the policy really acts on),
and the textbook double pendulum in minimal coordinates (sar_gym.minimal_coordinates).
"""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sar_gym  # noqa: F401  (registers the ids)
from agents.evaluation.policies import PPOPolicy
from agents.training.balance import BalanceCatchVecEnv, Catch, check_settings
from agents.training.ppo import load_config, make_model, make_vec_env
from agents.training.variants import BALANCE, variant_name, variant_setup
from sar_gym.balance import (
    CATCH_LEVEL,
    HELD_LEVEL,
    BalanceCatch,
    UprightBalance,
    discrete_lqr,
    zero_order_hold,
)
from sar_gym.minimal_coordinates import double_pendulum_accelerations

scipy_linalg = pytest.importorskip("scipy.linalg")

ENV = "sar_gym/SwingUp-v0"
UP = np.array([np.pi / 2, np.pi / 2, 0.0, 0.0])  # both rods straight up, at rest


@pytest.fixture(scope="module")
def balance() -> UprightBalance:
    return UprightBalance(gym.make(ENV))


def _place(env, x):
    """Put ``env`` (unwrapped) at rod angles and rates x = (θ1, θ2, ω1, ω2), the pin at 0."""
    ell = env.config.scenario.system.lengths
    u = np.stack([np.cos(x[:2]), np.sin(x[:2])], axis=1)
    n_hat = np.stack([-u[:, 1], u[:, 0]], axis=1)
    zero = np.zeros((1, 2))
    env.set_state(np.vstack([zero, np.cumsum(ell[:, None] * u, axis=0)]),
                  np.vstack([zero, np.cumsum((ell * x[2:])[:, None] * n_hat, axis=0)]))


def _angles(env):
    r, v = np.diff(env.state.Q, axis=0), np.diff(env.state.Qdot, axis=0)
    return np.r_[np.arctan2(r[:, 1], r[:, 0]),
                 (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]) / np.sum(r * r, axis=1)]


def _env_step(env, x, a):
    _place(env, x)
    env.step(np.array([a], dtype=np.float32))
    return _angles(env)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.integers(1, 3),
       st.floats(1e-3, 0.5))
def test_zero_order_hold_is_scipys_matrix_exponential(seed, n, m, dt):
    rng = np.random.default_rng(seed)
    Ac, Bc = 3 * rng.standard_normal((n, n)), rng.standard_normal((n, m))
    A, B = zero_order_hold(Ac, Bc, dt)
    Z = np.zeros((n + m, n + m))
    Z[:n, :n], Z[:n, n:] = Ac * dt, Bc * dt
    E = scipy_linalg.expm(Z)
    np.testing.assert_allclose(A, E[:n, :n], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(B, E[:n, n:], rtol=1e-10, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.integers(1, 2))
def test_the_riccati_solution_is_scipys(seed, n, m):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) * 0.8
    B = rng.standard_normal((n, m)) + np.eye(n, m)
    Q = np.eye(n) * rng.uniform(0.5, 5)
    R = np.eye(m) * rng.uniform(0.1, 2)
    K, P = discrete_lqr(A, B, Q, R)
    P_ref = scipy_linalg.solve_discrete_are(A, B, Q, R)
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(K, np.linalg.solve(R + B.T @ P_ref @ B, B.T @ P_ref @ A),
                               rtol=1e-7, atol=1e-9)


def test_an_unstabilisable_plant_is_refused():
    A = np.diag([1.5, 0.5])  # the unstable mode is not driven
    with pytest.raises(ValueError, match="not stabilisable"):
        discrete_lqr(A, np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))


def test_the_plant_is_the_envs_own_step(balance):
    """(A, B) equal central differences of the env's RK4 step at the upright (which the
    linearisation never calls): O(h⁴) of RK4 and the differences' own error apart."""
    env = gym.make(ENV).unwrapped
    env.reset(seed=0)
    eps = 1e-6
    A = np.column_stack([(_env_step(env, UP + eps * e, 0) - _env_step(env, UP - eps * e, 0))
                         / (2 * eps) for e in np.eye(4)])
    B = (_env_step(env, UP, eps) - _env_step(env, UP, -eps)) / (2 * eps)
    np.testing.assert_allclose(balance.A, A, atol=2e-6)
    np.testing.assert_allclose(balance.B[:, 0], B, atol=2e-6)
    P = scipy_linalg.solve_discrete_are(balance.A, balance.B, np.diag([10.0, 10, 1, 1]),
                                        np.eye(1))
    np.testing.assert_allclose(balance.P, P, rtol=1e-8)


def test_the_linearisation_matches_the_textbook_double_pendulum(balance):
    """θ̈'s rows of A_c against minimal coordinates: the double pendulum's angles are from
    straight down (θ + π/2), its m1, m2 the elbow's and the tip's masses."""
    system = balance.system
    m1, m2 = system.masses[1:]
    l1, l2 = system.lengths
    Ac, _ = balance.linearization(UP)
    down = UP[:2] + np.pi / 2
    h = 1e-6
    cols = []
    for e in np.eye(4):
        plus = double_pendulum_accelerations(down + h * e[:2], h * e[2:], m1, m2, l1, l2,
                                             system.gravity)
        minus = double_pendulum_accelerations(down - h * e[:2], -h * e[2:], m1, m2, l1, l2,
                                              system.gravity)
        cols.append((plus - minus) / (2 * h))
    np.testing.assert_allclose(Ac[2:], np.column_stack(cols), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(Ac[:2], np.c_[np.zeros((2, 2)), np.eye(2)])


def test_every_start_on_the_held_level_is_brought_back(balance):
    """HELD_LEVEL: from 12 random starts with δxᵀPδx = HELD_LEVEL the clipped LQR, on the
    env's own step, ends within 0.01 of upright within 5 s."""
    env = gym.make(ENV).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(12):
        d = rng.standard_normal(4)
        d *= np.sqrt(HELD_LEVEL / (d @ balance.P @ d))
        _place(env, UP + d)
        obs = env.observation()
        assert balance.value(obs)[0] == pytest.approx(HELD_LEVEL, rel=1e-5)
        for _ in range(250):
            obs, _, terminated, _, _ = env.step(balance.actions(obs)[0])
            assert not terminated
        assert np.abs(balance.deviation(obs)).max() < 0.01


def test_the_catch_switches_on_the_level(balance):
    env = gym.make(ENV).unwrapped
    env.reset(seed=0)
    rows = []
    for x in (UP + np.array([0.02, -0.01, 0.1, 0.0]), UP + np.array([1.0, 0.5, 0.0, 0.0])):
        _place(env, x)
        rows.append(env.observation())
    obs = np.stack(rows)
    assert balance.value(obs)[0] < CATCH_LEVEL < balance.value(obs)[1]
    policy = np.array([[0.5], [0.5]], dtype=np.float32)
    a, caught = balance.catch(obs, policy)
    assert caught.tolist() == [True, False]
    assert a[0] == balance.actions(obs[:1])[0] and a[1] == 0.5
    a1, c1 = balance.catch(obs[0], policy[0])  # one observation
    assert a1.shape == (1,) and bool(c1) and a1[0] == a[0, 0]


def test_the_gym_wrapper_holds_the_upright_and_says_so():
    env = BalanceCatch(gym.make(ENV))
    env.reset(seed=0)
    _place(env.unwrapped, UP + np.array([0.03, -0.02, 0.0, 0.1]))
    env._obs = env.unwrapped.observation()
    for _ in range(200):
        obs, _, terminated, _, info = env.step(np.array([1.0], dtype=np.float32))
        assert info["balance_caught"] and not terminated
    assert np.abs(env.balance.deviation(obs)).max() < 0.01  # the +1 PPO sent never acted
    obs, info = env.reset(seed=1)  # hanging: far from the catch
    _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert not info["balance_caught"]


@pytest.mark.parametrize(("env_id", "kwargs", "match"), [
    ("sar_gym/TwoLink-v0", {}, "joint-torque"),
    ("sar_gym/Reorient-v0", {}, "pinned"),
    ("sar_gym/FiveLink3D-v0", {"action_mode": "joint_torque", "root": "pinned"}, "planar"),
    ("sar_gym/TwoLink-v0", {"action_mode": "joint_torque", "root": "pinned"}, "rest point"),
])
def test_bad_envs_are_refused(env_id, kwargs, match):
    with pytest.raises(ValueError, match=match):
        UprightBalance(gym.make(env_id, **kwargs))


@pytest.mark.parametrize(("settings_", "match"), [
    ({"level": 0}, "level"), ({"level": float("nan")}, "level"), ({"level": True}, "level"),
    ({"lvl": 3}, "unknown balance settings"), ({"train": "yes"}, "train"),
])
def test_bad_settings_are_refused(settings_, match):
    with pytest.raises(ValueError, match=match):
        check_settings(settings_)


def test_the_gym_wrapper_refuses_a_bad_level():
    with pytest.raises(ValueError, match="level"):
        BalanceCatch(gym.make(ENV), level=-1.0)


def test_ppo_balanced_acts_through_the_catch(tmp_path):
    """By default the variant trains plain PPO's env and acts through the catch; with
    ``train`` the batch is wrapped too; a saved run's policy.json brings the same catch back."""
    cfg, kw = variant_setup(load_config(ENV), "ppo_balanced")
    assert cfg.balance == BALANCE and kw == {} and variant_name(cfg) == "ppo_balanced"
    cfg = dataclasses.replace(cfg, n_envs=2, ppo_kwargs={**cfg.ppo_kwargs, "n_steps": 32,
                                                         "batch_size": 32})
    names = [type(w).__name__ for w in _wrappers(make_vec_env(cfg, 2, seed=0))]
    assert "BalanceCatchVecEnv" not in names
    cfg = dataclasses.replace(cfg, balance={"train": True})
    venv = make_vec_env(cfg, 2, seed=0)
    catch = next(w for w in _wrappers(venv) if isinstance(w, BalanceCatchVecEnv))
    venv.reset()
    _, _, _, infos = venv.step(np.zeros((2, 1), dtype=np.float32))
    assert all(i["balance_caught"] is False for i in infos)  # hanging: far from the catch
    model = make_model(cfg, venv, seed=0)
    model.learn(64)
    model.save(tmp_path / "model.zip")
    venv.save(str(tmp_path / "vecnormalize.pkl"))
    (tmp_path / "policy.json").write_text(json.dumps(
        {"env_id": ENV, "variant": "ppo_balanced", "balance": {"level": 250.0},
         "config": cfg.raw}))
    policy = PPOPolicy.load(tmp_path, ENV)
    assert isinstance(policy.balance, Catch) and policy.balance.level == 250.0
    env = gym.make(ENV).unwrapped
    env.reset(seed=0)
    _place(env, UP + np.array([0.02, 0.0, 0.0, 0.0]))
    obs = env.observation()
    a, _ = policy.predict(obs)
    np.testing.assert_array_equal(a, catch.catch.balance.actions(obs)[0])
    (tmp_path / "policy.json").write_text(json.dumps(
        {"env_id": ENV, "variant": "ppo_balanced", "config": cfg.raw}))  # the variant's own
    assert PPOPolicy.load(tmp_path, ENV).balance.level == CATCH_LEVEL
    (tmp_path / "policy.json").write_text(json.dumps(
        {"env_id": ENV, "variant": "ppo_balanced", "balance": [1], "config": cfg.raw}))
    with pytest.raises(ValueError, match=r"policy\.json: balance must be an object"):
        PPOPolicy.load(tmp_path, ENV)


def _wrappers(venv):
    while True:
        yield venv
        if not hasattr(venv, "venv"):
            return
        venv = venv.venv
