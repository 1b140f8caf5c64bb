"""sar_gym.wrappers: Safety-Gymnasium's 6-tuple step on sar_gym's envs (cost = info["cost"],
as Safety-Gymnasium 1.0's Gymnasium2SafetyGymnasium), and the refusal of an env without a cost."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sar_gym  # noqa: F401  (registers the envs)
from sar_gym.baselines import DecentralizedController
from sar_gym.wrappers import SafetyStep, SafetyVectorStep


def test_step_is_safety_gymnasiums_six_tuple_with_the_infos_cost():
    """Same seed, same actions: the wrapped env's step is the env's, with info["cost"] in third
    place and info untouched."""
    raw = gym.make("sar_gym/FiveLink-v0", collisions="cost")
    safe = SafetyStep(gym.make("sar_gym/FiveLink-v0", collisions="cost"))
    o1, i1 = raw.reset(seed=3)
    o2, i2 = safe.reset(seed=3)
    assert np.array_equal(o1, o2) and i1.keys() == i2.keys()
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, raw.action_space.shape).astype(np.float32)
        obs, reward, terminated, truncated, info = raw.step(a)
        out = safe.step(a)
        assert len(out) == 6
        obs2, reward2, cost, terminated2, truncated2, info2 = out
        assert np.array_equal(obs, obs2) and reward == reward2
        assert (terminated, truncated) == (terminated2, truncated2)
        assert cost == info2["cost"] == info["cost"] and cost in (0.0, 1.0)
        assert info2.keys() == info.keys()


def test_the_papers_law_pays_a_cost_on_a_safe_id():
    """On SafeFold-v0 (collisions='cost' by default) the paper's law cuts a rod through another:
    the episode cost, the sum of the 6-tuple's costs, is > 0, and it is the infos' sum."""
    env = SafetyStep(gym.make("sar_gym/SafeFold-v0"))
    law = DecentralizedController(env)
    obs, _ = env.reset(seed=0)
    total, from_info, done = 0.0, 0.0, False
    while not done:
        obs, _, cost, terminated, truncated, info = env.step(law.predict(obs)[0])
        total += cost
        from_info += info["cost"]
        done = terminated or truncated
    assert total == from_info > 0


def test_collisions_off_is_refused_with_the_fix():
    with pytest.raises(ValueError, match="collisions='cost'"):
        SafetyStep(gym.make("sar_gym/FiveLink-v0"))  # collisions="off" by default
    with pytest.raises(ValueError, match="collisions='cost'"):
        SafetyVectorStep(gym.make_vec("sar_gym/FiveLink-v0", num_envs=2,
                                      vectorization_mode="vector_entry_point"))


def test_terminate_mode_has_a_cost_too():
    env = SafetyStep(gym.make("sar_gym/SafeFold-v0", collisions="terminate"))
    law = DecentralizedController(env)
    obs, _ = env.reset(seed=0)
    for _ in range(env.unwrapped.sar_spec.max_episode_steps):
        obs, _, cost, terminated, truncated, info = env.step(law.predict(obs)[0])
        if terminated or truncated:
            break
    assert terminated and cost == 1.0 and info["termination_reason"] == "collision"


class NoCost(gym.Env):
    """A Gymnasium env that is not sar_gym's and has no cost in its info."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), 0.0, False, False, {}


def test_an_info_without_cost_is_refused_at_the_step():
    env = SafetyStep(NoCost())  # nothing says collisions are off: the step finds out
    env.reset(seed=0)
    with pytest.raises(ValueError, match="collisions='cost'"):
        env.step(np.zeros(1, np.float32))


def test_vector_step_gives_the_batchs_costs():
    venv = SafetyVectorStep(gym.make_vec("sar_gym/SafeFold-v0", num_envs=3,
                                         vectorization_mode="vector_entry_point"))
    law = DecentralizedController(venv)
    obs, _ = venv.reset(seed=0)
    seen = 0.0
    for _ in range(40):
        obs, _, costs, _, _, infos = venv.step(law.predict(obs)[0])
        assert costs.shape == (3,) and costs.dtype == np.float64
        assert np.array_equal(costs, infos["cost"])
        seen += costs.sum()
    assert seen > 0
