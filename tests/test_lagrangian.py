"""PPO-Lagrangian (agents/training/lagrangian.py): the multiplier follows the episode cost against
the limit as OmniSafe's PPOLag, λ = 0 is plain PPO bit for bit, and SB3's save/load keeps λ.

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

from agents.training.lagrangian import (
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
    with open(tmp_path / "progress.csv") as f:
        rows = list(csv.DictReader(f))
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
    # algorithm back (agents.training.resume loads with PPO.load)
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


def test_resumed_from_plain_ppo_load_it_goes_on_bit_for_bit(tmp_path):
    """agents.training.resume loads a checkpoint with PPO.load; as_lagrangian makes it go on exactly
    as the uninterrupted PPOLagrangian (env and generators restored as a checkpoint does)."""
    import copy
    import random

    env = venv()
    model = PPOLagrangian("MlpPolicy", env, cost_limit=0.0, **KW).learn(320)
    model.save(tmp_path / "m.zip")
    saved_env = copy.deepcopy(env)
    rng = (random.getstate(), np.random.get_state(), th.get_rng_state())  # noqa: NPY002
    model.learn(320, reset_num_timesteps=False)
    again = as_lagrangian(PPO.load(tmp_path / "m.zip", env=saved_env, force_reset=False))
    random.setstate(rng[0])
    np.random.set_state(rng[1])  # noqa: NPY002
    th.set_rng_state(rng[2])
    again.learn(320, reset_num_timesteps=False)
    assert again.lagrangian_multiplier == model.lagrangian_multiplier
    for a, b in zip(again.policy.state_dict().values(), model.policy.state_dict().values(),
                    strict=True):
        assert th.equal(a, b)


# -- the safe-RL variants through agents.training.ppo, agents.training.variants and train.py (issue
# 20, item 5) --

SAFE = "sar_gym/SafeFold-v0"
TRAIN = ["--total-timesteps", "512", "--n-envs", "2", "--eval-episodes", "2", "--eval-freq",
         "512", "--no-gifs", "--no-progress-bar", "--quiet", "--tuned-gains",
         '{"kc": 40, "kv": 20}']


def _chain(env):
    names = []
    while env is not None:
        names.append(type(env).__name__)
        env = getattr(env, "venv", None)
    return names


def test_variants_set_up_the_safe_configs():
    from agents.training.ppo import DEFAULT_COST_PENALTY, load_config
    from agents.training.variants import LEARNED, SHIELD, variant_name, variant_setup

    assert {"ppo_lagrangian", "ppo_shielded"} <= set(LEARNED)
    cfg = load_config(SAFE)
    assert cfg.cost_penalty == DEFAULT_COST_PENALTY and variant_name(cfg) == "ppo"
    lag, kw = variant_setup(cfg, "ppo_lagrangian", {"dt": 0.02}, cost_limit=3.0)
    assert lag.lagrangian == LagrangianSettings(cost_limit=3.0) and kw == {"dt": 0.02}
    assert variant_name(lag) == "ppo_lagrangian" and lag.residual is None
    shielded, _ = variant_setup(cfg, "ppo_shielded")
    assert shielded.shield == SHIELD and variant_name(shielded) == "ppo_shielded"
    assert variant_setup(cfg, "ppo", cost_penalty=0.5)[0].cost_penalty == 0.5
    with pytest.raises(ValueError, match="cost_limit"):
        variant_setup(cfg, "ppo", cost_limit=1.0)
    with pytest.raises(ValueError, match="cost_penalty"):
        variant_setup(cfg, "ppo", cost_penalty=-1.0)


def test_ppo_trains_on_the_reward_less_the_weighted_cost_where_there_is_one():
    from agents.training.ppo import load_config, make_vec_env
    from agents.training.variants import variant_setup
    from sar_gym.baselines import DecentralizedController
    from sar_gym.envs import SB3VecEnv

    cfg, _ = variant_setup(load_config(SAFE), "ppo", cost_penalty=0.5)
    penalised = make_vec_env(cfg, 2, seed=0, normalize=False)
    assert _chain(penalised) == ["CostPenaltyVecEnv", "VecMonitor", "SB3VecEnv"]
    raw = SB3VecEnv(SAFE, num_envs=2, seed=0)
    law = DecentralizedController(raw)
    obs, _ = penalised.reset(), raw.reset()
    paid = 0.0
    for _ in range(30):
        a = law.predict(obs)[0]
        obs, r_pen, _, infos = penalised.step(a)
        _, r_raw, _, _ = raw.step(a)
        costs = np.array([i["cost"] for i in infos])
        assert np.array_equal(r_pen, r_raw - 0.5 * costs)
        paid += costs.sum()
    assert paid > 0  # the paper's law collides: the penalty was paid
    # no penalty: collisions off, ppo_lagrangian (its multiplier weighs the cost), w = 0
    five = load_config("sar_gym/FiveLink-v0")
    assert "CostPenaltyVecEnv" not in _chain(make_vec_env(five, 2, 0, normalize=False))
    for variant, w in (("ppo_lagrangian", None), ("ppo", 0.0)):
        c, _ = variant_setup(load_config(SAFE), variant, cost_penalty=w)
        assert "CostPenaltyVecEnv" not in _chain(make_vec_env(c, 2, 0, normalize=False))


def test_shielded_training_env_acts_through_the_filter():
    pytest.importorskip("qpsolvers")
    from agents.training.ppo import load_config, make_vec_env
    from agents.training.variants import variant_setup
    from sar_gym.baselines import DecentralizedController
    from sar_gym.safety_filter import SafetyShield

    cfg, _ = variant_setup(load_config(SAFE), "ppo_shielded", cost_penalty=0.0)
    venv = make_vec_env(cfg, 2, seed=0, normalize=False)
    assert _chain(venv) == ["VecMonitor", "DummyVecEnv"]
    assert all(isinstance(e, SafetyShield) for e in venv.venv.envs)
    law = DecentralizedController(venv.venv.envs[0])
    obs = venv.reset()
    corrected = 0.0
    for _ in range(30):  # the paper's law as the agent: it would cut a rod through another
        obs, _, _, infos = venv.step(law.predict(obs)[0])
        corrected += sum(i["shield_correction"] for i in infos)
        assert all("shield_status" in i for i in infos)
    assert corrected > 0


def test_shielded_learning_curve_is_measured_through_the_shield():
    """The learning curve of a ppo_shielded run evaluates the policy as it acts: behind the
    filter (a shielded PPOPolicy, bound to single envs of the validation episodes)."""
    pytest.importorskip("qpsolvers")
    from agents.training.callbacks import VALIDATION_SEED, CompareCallback, run_episodes

    cb = CompareCallback(SAFE, {}, eval_freq=1000, episodes=2, shield={})
    model = PPO("MlpPolicy", DummyVecEnv([lambda: gym.make(SAFE)]), n_steps=64, seed=0)
    cb.init_callback(model)
    assert cb._policy().acts_through_env
    cost = run_episodes(cb.env, cb._policy(), VALIDATION_SEED).metrics["cost"]
    assert np.all(cost == 0.0)  # the filter keeps even an untrained policy clear
    plain = CompareCallback(SAFE, {}, eval_freq=1000, episodes=2)
    plain.init_callback(model)
    assert not plain._policy().acts_through_env


def test_lagrangian_with_the_per_rod_policy():
    from agents.training.lagrangian import CostRodPolicy
    from agents.training.rod_policy import RodPolicy
    from sar_gym.envs import SB3VecEnv

    env = SB3VecEnv(SAFE, num_envs=2, seed=0, observe_tree=True)
    model = PPOLagrangian(RodPolicy, env, policy_kwargs={"dim": 2}, **KW).learn(64)
    assert isinstance(model.policy, CostRodPolicy)
    assert isinstance(model.policy.cost_critic, RodPolicy)
    assert model.lagrangian_multiplier >= 0.0


@pytest.mark.slow
def test_train_ppo_lagrangian_on_a_safe_id_records_the_constraint(tmp_path):
    import json

    import train

    train.main(["--env", SAFE, "--variant", "ppo_lagrangian", "--cost-limit", "2", *TRAIN,
                "--out", str(tmp_path)])
    training = json.loads((tmp_path / "report.json").read_text())["meta"]["training"]
    assert training["variant"] == "ppo_lagrangian" and training["cost_limit"] == 2.0
    assert training["lagrangian"]["lambda_lr"] == LAMBDA_LR
    assert training["lagrangian_multiplier"] >= 0 and training["train_ep_cost_mean"] >= 0
    assert "cost_penalty" not in training  # the multiplier weighs the cost instead
    assert json.loads((tmp_path / "policy.json").read_text())["variant"] == "ppo_lagrangian"
    model = PPOLagrangian.load(tmp_path / "model.zip")
    assert model.cost_limit == 2.0
    assert model.lagrangian_multiplier == training["lagrangian_multiplier"]


@pytest.mark.parametrize(("argv", "message"), [
    (["--env", "sar_gym/FiveLink-v0", "--variant", "ppo_lagrangian"], "collisions off"),
    (["--env", SAFE, "--variant", "ppo", "--cost-limit", "3"], "--cost-limit"),
    (["--env", SAFE, "--variant", "ppo_lagrangian", "--cost-limit", "nan"], "--cost-limit"),
    (["--env", SAFE, "--cost-penalty", "-1"], "--cost-penalty"),
])
def test_train_refuses_bad_safe_rl_flags(argv, message, capsys, tmp_path):
    import train

    with pytest.raises(SystemExit):
        train.main([*argv, *TRAIN, "--out", str(tmp_path)])
    assert message in capsys.readouterr().err
