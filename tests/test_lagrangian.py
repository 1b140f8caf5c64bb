"""PPO-Lagrangian (agents/lagrangian.py): the multiplier follows the episode cost against the
limit as OmniSafe's PPOLag, λ = 0 is plain PPO bit for bit, and SB3's save/load keeps λ.

The env is a small real one with a cost in its info: a point on a line, rewarded for moving right
and costed where it is right of 0.3 (so the reward pulls into the cost)."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from agents.lagrangian import (
    LAGRANGIAN_MULTIPLIER_INIT,
    LAMBDA_LR,
    CostActorCriticPolicy,
    LagrangianSettings,
    PPOLagrangian,
    as_lagrangian,
)

KW = {"n_steps": 32, "batch_size": 32, "n_epochs": 2, "seed": 0, "device": "cpu"}


class CostlyLine(gym.Env):
    """x' = clip(x + 0.2 a, -1, 1) from x0 ~ U(-0.5, 0); reward x; cost 1 while x > 0.3."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, with_cost: bool = True) -> None:
        self.with_cost = with_cost
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.5, 0.0))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.x = float(np.clip(self.x + 0.2 * float(np.clip(action[0], -1, 1)), -1.0, 1.0))
        info = {"cost": float(self.x > 0.3)} if self.with_cost else {}
        return np.array([self.x], np.float32), self.x, False, False, info


def venv(n: int = 2, with_cost: bool = True) -> DummyVecEnv:
    """Episodes of 20 steps, ended by time (so the timeout bootstrap runs)."""
    return DummyVecEnv([lambda: gym.wrappers.TimeLimit(CostlyLine(with_cost), 20)
                        for _ in range(n)])


class Trace(BaseCallback):
    """Ĵ_C at each rollout's end and λ at each rollout's start (so after the update before)."""

    def __init__(self) -> None:
        super().__init__()
        self.jc: list[float | None] = []
        self.lam: list[float] = []

    def _on_rollout_end(self) -> None:
        self.jc.append(self.model.ep_cost_mean)

    def _on_rollout_start(self) -> None:
        self.lam.append(self.model.lagrangian_multiplier)

    def _on_step(self) -> bool:
        return True

    def updates(self) -> list[tuple[float | None, float, float]]:
        """(Ĵ_C, λ before, λ after) of every update but the last (whose λ no rollout saw)."""
        return [(self.jc[k], self.lam[k], self.lam[k + 1]) for k in range(len(self.lam) - 1)]


def test_defaults_are_omnisafes():
    s = LagrangianSettings()
    assert (s.lagrangian_multiplier_init, s.lambda_lr) == (0.001, 0.035)  # PPOLag.yaml
    assert (LAGRANGIAN_MULTIPLIER_INIT, LAMBDA_LR) == (0.001, 0.035)
    assert s.ep_cost_window == 100 and s.lagrangian_upper_bound is None


@pytest.mark.parametrize("kwargs", [
    {"cost_limit": -1.0}, {"cost_limit": float("nan")}, {"lambda_lr": -0.1},
    {"lagrangian_multiplier_init": float("inf")}, {"ep_cost_window": 0},
    {"lagrangian_upper_bound": -1.0}, {"cost_limit": True},
])
def test_bad_settings_are_refused(kwargs):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name):
        LagrangianSettings(**kwargs)


def test_unreachable_limit_from_zero_is_plain_ppo_bitwise():
    th.set_num_threads(1)
    plain = PPO("MlpPolicy", venv(), **KW).learn(320)
    lag = PPOLagrangian("MlpPolicy", venv(), cost_limit=1e9, lagrangian_multiplier_init=0.0,
                        **KW).learn(320)
    assert lag.lagrangian_multiplier == 0.0
    assert lag.ep_cost_mean is not None and lag.ep_cost_mean > 0  # costs were seen and ignored
    mine, theirs = lag.policy.policy_parameters(), list(plain.policy.parameters())
    assert len(mine) == len(theirs)
    assert all(th.equal(a, b) for a, b in zip(mine, theirs, strict=True))
    # the cost critic learned something meanwhile (it is not the plain policy's)
    assert not all(th.equal(a, b) for a, b in zip(lag.policy.cost_critic.parameters(), theirs,
                                                  strict=False))


def test_multiplier_rises_while_cost_is_above_the_limit():
    trace = Trace()
    model = PPOLagrangian("MlpPolicy", venv(), cost_limit=0.0, **KW)
    model.learn(640, callback=trace)
    updates = trace.updates()
    above = [(before, after) for jc, before, after in updates if jc is not None and jc > 0.0]
    assert len(above) >= 5
    assert all(after > before for before, after in above)  # Ĵ_C > d: up at every update
    assert all(after >= before for _, before, after in updates)  # (Ĵ_C = d: Adam's momentum)
    assert model.lagrangian_multiplier > 5 * LAGRANGIAN_MULTIPLIER_INIT


def test_multiplier_falls_to_zero_below_the_limit_and_stays():
    trace = Trace()
    model = PPOLagrangian("MlpPolicy", venv(), cost_limit=1000.0, lagrangian_multiplier_init=0.1,
                          **KW)
    model.learn(960, callback=trace)
    updates = trace.updates()
    for jc, before, after in updates:
        assert jc < 1000.0 and (after < before or after == before == 0.0)
    assert updates[-1][2] == 0.0 and updates[-2][2] == 0.0  # down to 0, and held there


def test_no_episode_finished_yet_leaves_lambda():
    """An n_steps shorter than an episode: the first update has no Ĵ_C (OmniSafe asserts one)."""
    model = PPOLagrangian("MlpPolicy", venv(), cost_limit=0.0, **{**KW, "n_steps": 8,
                                                                  "batch_size": 8})
    model.learn(16)
    assert model.ep_cost_mean is None
    assert model.lagrangian_multiplier == pytest.approx(LAGRANGIAN_MULTIPLIER_INIT)


def test_lambda_and_episode_cost_are_logged(tmp_path):
    model = PPOLagrangian("MlpPolicy", venv(), cost_limit=0.0, **KW)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(320)
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    lam = [float(r["train/lagrangian_multiplier"]) for r in rows
           if r.get("train/lagrangian_multiplier")]
    cost = [float(r["rollout/ep_cost_mean"]) for r in rows if r.get("rollout/ep_cost_mean")]
    assert lam and cost and lam[-1] > 0 and all(c >= 0 for c in cost)
    assert "train/cost_value_loss" in rows[-1]


def test_save_load_keeps_lambda_critic_and_window(tmp_path):
    env = VecNormalize(venv(), norm_reward=False)
    model = PPOLagrangian("MlpPolicy", env, cost_limit=0.0, **KW).learn(320)
    lam = model.lagrangian_multiplier
    assert lam > 0
    model.save(tmp_path / "m.zip")
    loaded = PPOLagrangian.load(tmp_path / "m.zip", env=env)
    assert isinstance(loaded.policy, CostActorCriticPolicy)
    assert loaded.lagrangian_multiplier == lam and loaded.cost_limit == 0.0
    assert list(loaded.ep_costs) == list(model.ep_costs)
    for a, b in zip(loaded.policy.state_dict().values(), model.policy.state_dict().values(),
                    strict=True):
        assert th.equal(a, b)
    saved = model.policy.optimizer.state_dict()["state"]
    again = loaded.policy.optimizer.state_dict()["state"]
    assert saved.keys() == again.keys()  # Adam's moments, λ's and the cost critic's included
    loaded.learn(64, reset_num_timesteps=False)  # and it goes on training under the constraint
    assert loaded.lagrangian_multiplier > lam
    # plain PPO.load (the evaluation's) reads it as the trained policy; as_lagrangian gives the
    # algorithm back (agents.resume loads with PPO.load)
    plain = PPO.load(tmp_path / "m.zip", env=env)
    obs = env.reset()
    assert np.array_equal(plain.predict(obs, deterministic=True)[0],
                          model.predict(obs, deterministic=True)[0])
    back = as_lagrangian(plain)
    assert isinstance(back, PPOLagrangian) and back.lagrangian_multiplier == lam
    with pytest.raises(ValueError, match="not saved by PPOLagrangian"):
        as_lagrangian(PPO("MlpPolicy", venv(), **KW))


def test_env_without_cost_is_refused():
    model = PPOLagrangian("MlpPolicy", venv(with_cost=False), **KW)
    with pytest.raises(ValueError, match="collisions='cost'"):
        model.learn(32)
