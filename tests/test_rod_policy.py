"""agents.rod_policy: the per-rod policy's symmetry, locality, size transfer and SB3 plumbing.

Observations are built by hand from random trees (numpy parent pointers, rods numbered in random
order) in the env's layout; a tiny gymnasium env of that layout drives the PPO runs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # benchmarks/ is not installed: import it from the checkout
    sys.path.insert(0, str(ROOT))

from agents.rod_policy import SCALE_REF, RodPolicy, load_rod_model, rod_width  # noqa: E402

D = 2
P = rod_width(D)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """As train.py trains: on 2 busy cores a second intra-op thread slows these small ops a lot."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)
UP, SCALE = 5 * D, 5 * D + 1  # the tree fields' columns within a rod's row


def random_upstream(n: int, rng: np.random.Generator) -> np.ndarray:
    """The upstream field of a random tree of n rods numbered in random order (0: the leader)."""
    parent = rng.integers(0, np.arange(1, n + 1))  # node i's parent, 0 the leader
    label = rng.permutation(n) + 1
    up = np.zeros(n, dtype=np.int64)
    up[label - 1] = np.where(parent == 0, 0, label[np.maximum(parent, 1) - 1])
    return up


def make_obs(up: np.ndarray, rng: np.random.Generator, batch: int = 1, dim: int = D
             ) -> np.ndarray:
    """(batch, n·P) observations of tree ``up``: unit directions, rates, desired motion."""
    n = len(up)
    unit = rng.normal(size=(2, batch, n, dim))
    unit /= np.linalg.norm(unit, axis=-1, keepdims=True)
    rate, des_rate, des_acc = (s * rng.normal(size=(batch, n, dim)) for s in (3, 3, 10))
    rows = np.concatenate([unit[0], rate, unit[1], des_rate, des_acc,
                           np.broadcast_to(up, (batch, n))[..., None].astype(float),
                           rng.uniform(1 / 60, 0.05, size=(batch, n, 1))], axis=-1)
    return rows.reshape(batch, -1).astype(np.float32)


def box_spaces(n: int, k: int = 1, dim: int = D) -> tuple[spaces.Box, spaces.Box]:
    w = 50.0
    high = np.r_[np.repeat([1.0, w, 1.0, w, w * w], dim), n, 0.05].astype(np.float32)
    low = np.r_[-high[:-2], 0.0, 0.0].astype(np.float32)
    return (spaces.Box(np.tile(low, n), np.tile(high, n), dtype=np.float32),
            spaces.Box(-1.0, 1.0, (n * k,), dtype=np.float32))


def make_policy(n: int, seed: int = 0, k: int = 1, dim: int = D, **kwargs) -> RodPolicy:
    """A RodPolicy with O(1) random weights (SB3's init makes the actor's output ~0.01)."""
    th.manual_seed(seed)
    policy = RodPolicy(*box_spaces(n, k, dim), lambda _: 3e-4, dim=dim, **kwargs)
    with th.no_grad():
        for p in policy.parameters():
            p.normal_(0.0, 0.3)
    return policy


def act(policy: RodPolicy, obs: np.ndarray) -> np.ndarray:
    """The deterministic mean action (unclipped)."""
    with th.no_grad():
        return policy._predict(th.as_tensor(obs), deterministic=True).numpy()


def value(policy: RodPolicy, obs: np.ndarray) -> np.ndarray:
    with th.no_grad():
        return policy.predict_values(th.as_tensor(obs)).numpy()


class TreeEnv(gym.Env):
    """Random observations of a random tree in the env's layout; reward -‖a - a*‖², a* the
    paper's law in tangential mode (k_c = k_v = 10), clipped."""

    def __init__(self, n_rods: int = 5, episode: int = 16) -> None:
        self.n, self.episode = n_rods, episode
        self.observation_space, self.action_space = box_spaces(n_rods)
        self._rng = np.random.default_rng(0)

    def _observe(self) -> np.ndarray:
        obs = make_obs(self._up, self._rng)[0]
        self._target = law(obs, self.n)
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._up, self._t = random_upstream(self.n, self._rng), 0
        return self._observe(), {}

    def step(self, action):
        reward = -float(np.sum((np.asarray(action) - self._target) ** 2))
        self._t += 1
        return self._observe(), reward, False, self._t >= self.episode, {}


def law(obs: np.ndarray, n: int) -> np.ndarray:
    r = obs.reshape(n, P).astype(float)
    u = -10 * (r[:, 0:2] - r[:, 4:6]) - 10 * (r[:, 2:4] - r[:, 6:8]) + r[:, 8:10]
    n_hat = np.stack([-r[:, 1], r[:, 0]], axis=1)
    return np.clip(r[:, SCALE] * np.sum(u * n_hat, axis=1), -1, 1).astype(np.float32)


# -- symmetry and locality ------------------------------------------------------------------------
@pytest.mark.parametrize(("k", "rounds"), [(1, 2), (D, 1), (1, 0)])
def test_relabelling_rods_permutes_actions_and_keeps_the_value(k, rounds):
    rng = np.random.default_rng(1)
    n = 12
    policy = make_policy(n, k=k, message_rounds=rounds)
    up = random_upstream(n, rng)
    obs = make_obs(up, rng, batch=3)
    perm = rng.permutation(n)  # new rod i is old rod perm[i]
    new_number = np.empty(n, dtype=np.int64)
    new_number[perm] = np.arange(1, n + 1)
    rows = obs.reshape(3, n, P)[:, perm].copy()
    old_up = up[perm]
    rows[..., UP] = np.where(old_up == 0, 0, new_number[np.maximum(old_up, 1) - 1])
    obs_perm = rows.reshape(3, -1)
    a, a_perm = act(policy, obs).reshape(3, n, k), act(policy, obs_perm).reshape(3, n, k)
    assert np.abs(a).max() > 0.1  # not trivially zero
    np.testing.assert_allclose(a_perm, a[:, perm], atol=1e-5)
    np.testing.assert_allclose(value(policy, obs_perm), value(policy, obs), atol=1e-5)


def _changed(policy: RodPolicy, obs: np.ndarray, rod: int, rng: np.random.Generator
             ) -> np.ndarray:
    """Per-rod |Δ action| when rod ``rod``'s fields (all but upstream) are redrawn."""
    other = make_obs(obs.reshape(-1, P)[:, UP].astype(np.int64), rng)
    rows, new = obs.reshape(-1, P).copy(), other.reshape(-1, P)
    rows[rod, :UP], rows[rod, SCALE] = new[rod, :UP], new[rod, SCALE]
    return np.abs(act(policy, rows.reshape(1, -1)) - act(policy, obs))[0]


def test_reach_of_the_message_rounds_on_a_chain():
    """Chain 1 ← 2 ← … ← 8: with r rounds rod j sees r + 1 rods upstream, r downstream."""
    rng = np.random.default_rng(2)
    n = 8
    obs = make_obs(np.arange(n), rng)  # rod j (number j+1) hangs from rod j-1
    for rounds in (0, 1, 2):
        policy = make_policy(n, message_rounds=rounds)
        j = 3
        for other in range(n):
            seen = bool(_changed(policy, obs, other, rng)[j] > 1e-6)
            assert seen == (j - rounds - 1 <= other <= j + rounds), (rounds, other)


def test_locality_on_a_random_tree():
    """rounds = 0: a rod reads itself and its upstream rod only; rounds = 1: also its children."""
    rng = np.random.default_rng(3)
    n = 15
    up = random_upstream(n, rng)
    obs = make_obs(up, rng)
    local, one = make_policy(n, message_rounds=0), make_policy(n, message_rounds=1)
    parent_of = up - 1  # -1 at the leader
    j = int(np.flatnonzero(np.bincount(parent_of[parent_of >= 0], minlength=n) > 0)[0])
    child = int(np.flatnonzero(parent_of == j)[0])
    for other in range(n):
        delta = _changed(local, obs, other, rng)
        assert delta[other] > 1e-6  # a rod always reads its own fields
        assert (delta[j] > 1e-6) == (other in (j, parent_of[j])), other
    assert _changed(one, obs, child, rng)[j] > 1e-6


def test_action_carries_the_action_scale_factor():
    """The mean is (action_scale / SCALE_REF) · head: a rod of action_scale 0 gets exactly 0."""
    rng = np.random.default_rng(4)
    n = 6
    policy = make_policy(n, message_rounds=1)
    obs = make_obs(np.arange(n), rng)
    rows = obs.reshape(n, P).copy()
    rows[:, SCALE] = SCALE_REF
    a_ref = act(policy, rows.reshape(1, -1))[0]
    assert np.all(np.isfinite(a_ref)) and np.abs(a_ref).max() > 0
    rows[:, SCALE] = 0.0  # a rod of no length is given no action
    np.testing.assert_allclose(act(policy, rows.reshape(1, -1))[0], 0.0, atol=1e-7)


@pytest.mark.parametrize("projected", [False, True])
def test_the_papers_law_is_linear_in_the_features(projected):
    """The actor's linear skip path can express u_j = -k_c e_c - k_v e_v + r̈_d (on n̂_j when
    tangential) exactly: a least-squares fit on random rods leaves no residual."""
    rng = np.random.default_rng(8)
    n = 40
    policy = make_policy(n, k=D if projected else 1)
    obs = make_obs(random_upstream(n, rng), rng, batch=5)
    with th.no_grad():
        g = policy.features(th.as_tensor(obs))
    r = obs.reshape(-1, P).astype(float)
    u = -10 * (r[:, 0:2] - r[:, 4:6]) - 10 * (r[:, 2:4] - r[:, 6:8]) + r[:, 8:10]
    if not projected:
        u = np.sum(u * np.stack([-r[:, 1], r[:, 0]], axis=1), axis=1, keepdims=True)
    target = SCALE_REF * u  # head + skip, before the factor action_scale / SCALE_REF
    x = g.x.numpy().astype(float)
    w, *_ = np.linalg.lstsq(x, target, rcond=None)
    assert np.abs(x @ w - target).max() < 1e-3 * np.abs(target).max()


# -- sizes ----------------------------------------------------------------------------------------
def test_parameter_count_does_not_depend_on_n():
    counts = {n: [tuple(p.shape) for p in make_policy(n).parameters()] for n in (1, 5, 50)}
    assert counts[1] == counts[5] == counts[50]
    assert tuple(make_policy(5, k=D).log_std.shape) == (D,)


def test_saved_5_rod_model_acts_on_50_rods(tmp_path):
    model = PPO(RodPolicy, TreeEnv(5), n_steps=32, batch_size=32, seed=0, device="cpu",
                policy_kwargs=dict(dim=D, message_rounds=2, hidden=32))
    with th.no_grad():
        for p in model.policy.parameters():
            p.normal_(0.0, 0.3)
    path = tmp_path / "rod.zip"
    model.save(path)
    big = load_rod_model(path, DummyVecEnv([lambda: TreeEnv(50)] * 2))
    assert isinstance(big.policy, RodPolicy) and big.policy.hidden == 32
    assert big.observation_space.shape == (50 * P,) and big.action_space.shape == (50,)
    rng = np.random.default_rng(5)
    obs = make_obs(random_upstream(50, rng), rng, batch=4)
    one, _ = big.predict(obs[0], deterministic=True)
    batch, _ = big.predict(obs, deterministic=True)
    assert one.shape == (50,) and batch.shape == (4, 50)
    direct = np.clip(act(model.policy, obs), -1, 1)  # the 5-rod policy's own parameters
    np.testing.assert_allclose(batch, direct, atol=1e-6)
    np.testing.assert_allclose(one, direct[0], atol=1e-6)
    # the policy alone round-trips too (BaseModel.save / load: the constructor parameters)
    big.policy.save(tmp_path / "policy.pt")
    again = RodPolicy.load(tmp_path / "policy.pt", device="cpu")
    np.testing.assert_allclose(act(again, obs), act(big.policy, obs), atol=1e-6)
    big.learn(64)  # and it trains on the bigger tree


def test_load_rod_model_rejects_another_policy_and_vecnormalize(tmp_path):
    path = tmp_path / "mlp.zip"
    PPO("MlpPolicy", TreeEnv(5), n_steps=32, batch_size=32, device="cpu").save(path)
    with pytest.raises(ValueError, match="not a RodPolicy"):
        load_rod_model(path, TreeEnv(5))
    with pytest.raises(ValueError, match="VecNormalize"):
        load_rod_model(path, VecNormalize(DummyVecEnv([lambda: TreeEnv(5)])))


def test_short_ppo_learn_runs():
    env = TreeEnv(5)
    model = PPO(RodPolicy, env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu",
                policy_kwargs=dict(dim=D, message_rounds=1, hidden=32))
    model.learn(256)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (5,) and np.all(np.abs(action) <= 1)


def test_space_and_projected_mode_shapes():
    rng = np.random.default_rng(6)
    policy = make_policy(7, k=3, dim=3, message_rounds=1, share_trunk=True)
    assert policy.vf_trunk is None
    assert sum(p.numel() for p in policy.parameters()) < sum(
        p.numel() for p in make_policy(7, k=3, dim=3, message_rounds=1).parameters())
    obs = make_obs(random_upstream(7, rng), rng, batch=2, dim=3)
    actions, values, log_prob = policy(th.as_tensor(obs))
    assert actions.shape == (2, 21) and values.shape == (2, 1) and log_prob.shape == (2,)
    v, lp, ent = policy.evaluate_actions(th.as_tensor(obs), actions)
    assert v.shape == (2, 1) and lp.shape == (2,) and ent.shape == (2,)


# -- errors ---------------------------------------------------------------------------------------
def test_bad_layouts_raise():
    with pytest.raises(ValueError, match="5\\*dim\\+2"):
        RodPolicy(spaces.Box(-1, 1, (5 * P + 3,)), spaces.Box(-1, 1, (5,)), lambda _: 3e-4)
    with pytest.raises(ValueError, match="n_rods \\* k"):
        RodPolicy(*box_spaces(5, k=1)[:1], spaces.Box(-1, 1, (7,)), lambda _: 3e-4)
    policy = make_policy(5)
    rng = np.random.default_rng(7)
    obs = make_obs(np.arange(4), rng)
    with pytest.raises(ValueError, match="multiple of the row"):
        policy._predict(th.as_tensor(obs[:, :-1]))
    with pytest.raises(ValueError, match="n_rods \\* k"):
        policy.evaluate_actions(th.as_tensor(obs), th.zeros(1, 5))
    bad = obs.reshape(4, P).copy()
    bad[2, UP] = 3  # rod 3 upstream of itself
    with pytest.raises(ValueError, match="upstream"):
        policy._predict(th.as_tensor(bad.reshape(1, -1)))


# -- the benchmark --------------------------------------------------------------------------------
def test_benchmark_runs_on_tiny_sizes():
    from benchmarks import rod_policy

    result = rod_policy.run(sizes=(10, 40), repeats=1, batches=(1, 2), window_s=0.005)
    assert {"sizes", "rows", "per_rod_ratio", "n_parameters"} <= set(result)
    assert len(result["rows"]) == 2 * 2 * 2  # families × sizes × batches
    for row in result["rows"]:
        assert row["forward_us"] > 0 and row["predict_us"] > 0 and row["forward_us_per_rod"] > 0
    assert set(result["per_rod_ratio"]) == {"chain.b1", "chain.b2", "random.b1", "random.b2"}
    assert all(x > 0 for x in result["per_rod_ratio"].values())
    assert "| chain | 40 | 2 |" in rod_policy.markdown(result)
