"""The paper's decentralized controller as a policy (sar_gym/baselines.py).

DecentralizedController reads only the observation; here it is checked against the paper's law
(eq. (proposed_future_control)) written out independently in numpy, against the closed-loop
simulator :func:`sar_gym.simulate`, and as an SB3-style model.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import sar_gym
from sar_gym import scenarios
from sar_gym.baselines import DecentralizedController
from sar_gym.envs import SARVectorEnv, SB3VecEnv

ENV_IDS = ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0", "sar_gym/Chain-v0",
           "sar_gym/RandomTree-v0"]
PAPER = {"sar_gym/TwoLink-v0": scenarios.two_link, "sar_gym/FiveLink-v0": scenarios.five_link}


def paper_law(obs: np.ndarray, lengths: np.ndarray, kc, kv, u_max: float,
              projected: bool) -> np.ndarray:
    """The env action of u_j = P_j(-k_c e_c - k_v e_v + r̈_d), P_j = I - r rᵀ/l², from obs."""
    ne = lengths.size
    o = np.asarray(obs, dtype=float).reshape(-1, ne, 10)
    ell = lengths[None, :, None]
    r, r_dot, r_d, r_d_dot, r_d_ddot = (o[..., k:k + 2] * ell for k in range(0, 10, 2))
    kc = np.broadcast_to(np.asarray(kc, dtype=float), (ne,))[None, :, None]
    kv = np.broadcast_to(np.asarray(kv, dtype=float), (ne,))[None, :, None]
    v = -kc * (r - r_d) - kv * (r_dot - r_d_dot) + r_d_ddot
    P = np.eye(2) - r[..., :, None] * r[..., None, :] / (lengths[None, :, None, None] ** 2)
    u = np.einsum("njab,njb->nja", P, v)
    if projected:
        a = u.reshape(u.shape[0], -1) / u_max
    else:
        n_hat = np.stack([-r[..., 1], r[..., 0]], axis=-1) / ell  # r/l rotated by +90 degrees
        a = np.sum(u * n_hat, axis=-1) / u_max
    return np.clip(a, -1.0, 1.0)


def rollout_observations(env: gym.Env, steps: int, seed: int) -> np.ndarray:
    """Observations along a random-action run (reset again on episode ends)."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        if terminated or truncated:
            obs, _ = env.reset()
        out.append(obs)
    return np.array(out)


def closed_loop(env: gym.Env, policy: DecentralizedController, steps: int, **reset_kwargs):
    """Run ``policy`` for ``steps``; returns (edge errors incl. the reset sample, actions)."""
    obs, info = env.reset(**reset_kwargs)
    errors, actions = [info["edge_error"]], []
    for _ in range(steps):
        a, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(a)
        assert not terminated
        errors.append(info["edge_error"])
        actions.append(a)
        if truncated:
            break
    return np.array(errors), np.array(actions)


# -- the policy interface --------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["tangential", "projected"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_predict_shapes_and_dtype(env_id, mode):
    """predict returns (actions, None): float32 of the action shape for one obs or a batch."""
    env = gym.make(env_id, action_mode=mode)
    ctrl = DecentralizedController(env)
    obs, _ = env.reset(seed=0)
    action, state = ctrl.predict(obs)
    assert state is None
    assert action.shape == env.action_space.shape and action.dtype == np.float32
    assert env.action_space.contains(action)
    batch = rollout_observations(env, 6, seed=1)
    actions, state = ctrl.predict(batch)
    assert state is None
    assert actions.shape == (len(batch), *env.action_space.shape) and actions.dtype == np.float32
    np.testing.assert_array_equal(actions[0], ctrl.predict(batch[0])[0])


def test_predict_is_deterministic():
    """The same observation always gives the same action, whatever `deterministic` says."""
    env = gym.make("sar_gym/FiveLink-v0")
    ctrl = DecentralizedController(env)
    batch = rollout_observations(env, 20, seed=2)
    first = ctrl.predict(batch)[0]
    for det in (True, False):
        np.testing.assert_array_equal(ctrl.predict(batch, deterministic=det)[0], first)
    np.testing.assert_array_equal(DecentralizedController(env).predict(batch)[0], first)


@pytest.mark.parametrize("bad", [
    np.zeros(49), np.zeros((3, 51)), np.zeros((2, 3, 50)), np.zeros(10), np.zeros((0,)),
    pytest.param(np.zeros(()), id="0-d"),
])
def test_predict_rejects_bad_shapes(bad):
    """An observation that is not (50,) or (B, 50) raises ValueError naming the shape."""
    ctrl = DecentralizedController(gym.make("sar_gym/FiveLink-v0"))
    with pytest.raises(ValueError, match="shape"):
        ctrl.predict(bad)


@pytest.mark.parametrize("bad_value", [np.nan, np.inf])
def test_predict_rejects_nonfinite(bad_value):
    """A NaN or inf anywhere in the observation raises ValueError."""
    env = gym.make("sar_gym/FiveLink-v0")
    ctrl = DecentralizedController(env)
    obs = rollout_observations(env, 3, seed=0)
    obs[2, 17] = bad_value
    with pytest.raises(ValueError, match="finite"):
        ctrl.predict(obs)
    with pytest.raises(ValueError, match="finite"):
        ctrl.predict(obs[2])


def test_constructor_validation():
    """A non-sar_gym env or non-finite gains raise ValueError."""
    with pytest.raises(ValueError, match="sar_gym"):
        DecentralizedController(gym.make("CartPole-v1"))
    env = gym.make("sar_gym/FiveLink-v0")
    with pytest.raises(ValueError, match="finite"):
        DecentralizedController(env, kc=np.nan)
    with pytest.raises(ValueError, match="finite"):
        DecentralizedController(env, kv=[1.0, 2.0, np.inf, 1.0, 1.0])


# -- the law ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("u_max", [None, 0.5])
@pytest.mark.parametrize("mode", ["tangential", "projected"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_matches_paper_law_in_numpy(env_id, mode, u_max):
    """The actions equal the paper's law computed here from obs x l_j, then clipped."""
    env = gym.make(env_id, action_mode=mode, u_max=u_max)
    spec = env.unwrapped.sar_spec
    ctrl = DecentralizedController(env)
    obs = rollout_observations(env, 80, seed=3)
    expected = paper_law(obs, spec.lengths, spec.kc, spec.kv, spec.u_max, mode == "projected")
    actions, _ = ctrl.predict(obs)
    np.testing.assert_allclose(actions, expected, atol=2e-5, rtol=0)
    if u_max == 0.5:  # a small u_max saturates: the clipping is exercised
        assert np.any(np.abs(expected) == 1.0)


@pytest.mark.parametrize("env_id", ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"])
def test_custom_gains_change_actions(env_id):
    """kc/kv (scalar or per rod) enter the law; they change the actions from the defaults'."""
    env = gym.make(env_id)
    spec = env.unwrapped.sar_spec
    ne, ell = spec.n_edges, spec.lengths
    obs = rollout_observations(env, 40, seed=4)
    default = DecentralizedController(env).predict(obs)[0]
    explicit = DecentralizedController(env, kc=10.0, kv=10.0).predict(obs)[0]
    np.testing.assert_array_equal(default, explicit)  # the paper's gains are the defaults
    per_rod_kc = np.linspace(2.0, 6.0, ne)
    for kc, kv in ((4.0, 10.0), (10.0, 3.0), (per_rod_kc, 1.0)):
        a = DecentralizedController(env, kc=kc, kv=kv).predict(obs)[0]
        assert np.abs(a - default).max() > 1e-3
        np.testing.assert_allclose(a, paper_law(obs, ell, kc, kv, spec.u_max, False), atol=2e-5)


# -- closed loop against the simulator -------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"])
def test_tracks_like_the_simulator_from_paper_start(env_id):
    """From the paper start the env + policy RMS edge error over 6 s is within 15% of simulate's."""
    env = gym.make(env_id, initial_state="paper")
    errors, _ = closed_loop(env, DecentralizedController(env), 300, seed=0)
    assert errors.shape == (301, env.action_space.shape[0])
    rms_env = float(np.sqrt(np.mean(errors**2)))
    traj = sar_gym.simulate(PAPER[env_id](), 6.0, 0.02)
    rms_sim = float(np.sqrt(np.mean(traj.edge_error**2)))
    print(f"{env_id}: RMS edge error env {rms_env:.5f} m, simulate {rms_sim:.5f} m, "
          f"ratio {rms_env / rms_sim:.4f}")
    assert rms_env == pytest.approx(rms_sim, rel=0.15)
    assert errors[-1].max() < errors[0].max()  # the rods converged from hanging down


@pytest.mark.parametrize("env_id", ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"])
def test_no_saturation_from_paper_start(env_id):
    """From the paper start the policy never saturates: |a_j| < 1 over a full 10 s episode."""
    env = gym.make(env_id, initial_state="paper")
    _, actions = closed_loop(env, DecentralizedController(env), 500, seed=0)
    assert actions.shape[0] == 500
    assert np.abs(actions).max() < 1.0


def test_vector_env_policy_equals_single():
    """On SARVectorEnv the batched policy drives every sub-env as on the single env."""
    venv = SARVectorEnv(3, task="five_link", initial_state="paper")
    single = gym.make("sar_gym/FiveLink-v0", initial_state="paper")
    ctrl = DecentralizedController(venv)
    assert DecentralizedController(single).u_max == ctrl.u_max
    obs, _ = venv.reset(seed=0)
    s_obs, _ = single.reset(seed=0)
    for _ in range(50):
        a, _ = ctrl.predict(obs)
        obs, *_ = venv.step(a)
        s_obs, *_ = single.step(ctrl.predict(s_obs)[0])
    for i in range(3):
        np.testing.assert_array_equal(obs[i], s_obs)


# -- with stable-baselines3 ------------------------------------------------------------------------
def test_evaluate_policy_on_wrapped_env():
    """evaluate_policy runs the controller on a Monitor-wrapped env; it beats the zero action."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    class Zero:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), 5), dtype=np.float32), None

    results = {}
    for name in ("controller", "zero"):
        env = Monitor(gym.make("sar_gym/FiveLink-v0"))
        env.reset(seed=0)
        policy = DecentralizedController(env) if name == "controller" else Zero()
        rewards, lengths = evaluate_policy(policy, env, n_eval_episodes=2,
                                           return_episode_rewards=True)
        assert lengths == [500, 500]
        results[name] = np.mean(rewards)
    assert np.isfinite(results["controller"]) and results["controller"] <= 0.0
    assert results["controller"] > results["zero"]


def test_evaluate_policy_on_sb3_vec_env():
    """evaluate_policy runs the controller on SB3VecEnv: two full episodes, finite returns."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecMonitor

    for venv in (SB3VecEnv("sar_gym/FiveLink-v0", num_envs=2, seed=0),
                 VecMonitor(SB3VecEnv("sar_gym/TwoLink-v0", num_envs=2, seed=0))):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the bare VecEnv is not Monitor-wrapped
            rewards, lengths = evaluate_policy(DecentralizedController(venv), venv,
                                               n_eval_episodes=2, return_episode_rewards=True)
        assert lengths == [500, 500]
        assert all(np.isfinite(r) and r < 0.0 for r in rewards)


# -- measured: how often the paper's law saturates from random starts ------------------------------
def saturation_fraction(env_id: str, episodes: int = 20) -> float:
    """Fraction of steps with any |a_j| >= 1 over ``episodes`` random-start episodes."""
    env = gym.make(env_id)
    ctrl = DecentralizedController(env)
    saturated = total = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=1000 + ep)
        done = False
        while not done:
            a, _ = ctrl.predict(obs)
            saturated += bool(np.any(np.abs(a) >= 1.0))
            total += 1
            obs, _, terminated, truncated, _ = env.step(a)
            done = terminated or truncated
    return saturated / total


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"])
def test_measure_saturation_from_random_starts(env_id):
    """Saturated-step fraction, 20 random starts (measured: TwoLink 0.0, FiveLink 0.0001)."""
    fraction = saturation_fraction(env_id)
    print(f"{env_id}: baseline saturates on {fraction:.5f} of steps from random starts")
    assert 0.0 <= fraction <= 1.0
    assert fraction < 0.05  # u_max is sized for the paper's law; random starts rarely exceed it
