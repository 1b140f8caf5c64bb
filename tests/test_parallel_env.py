"""The per-rod PettingZoo env (sar_gym.parallel_env) and per-episode trees (RandomTree,
tree_seed=None): API tests, bitwise agreement with the single env, the information pattern,
local rewards, seeded trees and the SuperSuit + SB3 route."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sar_gym
from sar_gym.graph import Tree

pettingzoo = pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

FIVE = "sar_gym/FiveLink-v0"
RANDOM = "sar_gym/RandomTree-v0"


def test_agents_are_the_rods_in_the_paper_numbering():
    env = sar_gym.parallel_env(FIVE)
    assert env.possible_agents == [f"rod_{j}" for j in range(1, 6)]
    assert env.observation_space("rod_1").shape == (20,)
    assert env.action_space("rod_3").shape == (1,)
    projected = sar_gym.parallel_env(FIVE, action_mode="projected")
    assert projected.action_space("rod_1").shape == (2,)


@pytest.mark.parametrize("env_id, kwargs", [
    (FIVE, {}),
    (FIVE, {"action_mode": "projected", "reward": "local"}),
    (RANDOM, {"tree_seed": None, "n_links": 6}),
    (FIVE, {"mass_range": (0.7, 1.3), "obs_noise": 0.1, "action_delay": 2, "push_force": 2.0,
            "push_prob": 0.2}),
])
def test_pettingzoo_api_and_seed_tests(env_id, kwargs):
    parallel_api_test(sar_gym.parallel_env(env_id, **kwargs), num_cycles=40)
    parallel_seed_test(lambda: sar_gym.parallel_env(env_id, **kwargs), num_cycles=40)


@pytest.mark.parametrize("env_id, kwargs", [
    (FIVE, {"leader_force": "random"}),
    (FIVE, {"action_mode": "projected"}),
    (RANDOM, {"tree_seed": None, "n_links": 7}),
    (FIVE, {"mass_range": (0.7, 1.3), "obs_noise": 0.05, "leader_feedforward": "none",
            "push_force": 1.0, "push_prob": 0.3}),
])
def test_transitions_equal_the_single_env_bitwise(env_id, kwargs):
    """Same seed, same actions: the state, the global observation and the team reward of the
    parallel env are the single env's to the last bit, across an episode boundary."""
    par = sar_gym.parallel_env(env_id, episode_seconds=0.3, **kwargs)
    single = gym.make(env_id, episode_seconds=0.3, **kwargs)
    rng = np.random.default_rng(3)
    par.reset(seed=9)
    o1, _ = single.reset(seed=9)
    np.testing.assert_array_equal(par.state(), o1)
    k = par.action_space("rod_1").shape[0]
    resets = 0
    for _ in range(25):
        a = rng.uniform(-1.2, 1.2, (len(par.possible_agents), k)).astype(np.float32)
        _, rew, term, trunc, _ = par.step(dict(zip(par.possible_agents, a, strict=True)))
        o1, r1, t1, tr1, _ = single.step(a.reshape(-1))
        np.testing.assert_array_equal(par.state(), o1)
        np.testing.assert_array_equal(par.env.state.Q, single.unwrapped.state.Q)
        assert rew["rod_1"] == r1 and term["rod_2"] == t1 and trunc["rod_2"] == tr1
        if t1 or tr1:
            assert par.agents == []
            par.reset()
            single.reset()
            resets += 1
    assert resets >= 1  # 0.3 s episodes: across a boundary


def test_each_rod_sees_itself_and_its_upstream_rod():
    """The paper's information pattern: rod j's row, then the row of the rod it hangs from
    (zeros for rods at the leader)."""
    par = sar_gym.parallel_env(RANDOM, n_links=8, tree_seed=4)
    obs, _ = par.reset(seed=0)
    rows = par.state().reshape(8, -1)
    parents = par.env.system.tree.parents
    for j, agent in enumerate(par.possible_agents):
        np.testing.assert_array_equal(obs[agent][:10], rows[j])
        up = parents[j + 1]
        expected = np.zeros(10, np.float32) if up == 0 else rows[up - 1]
        np.testing.assert_array_equal(obs[agent][10:], expected)
    assert any(parents[1:] == 0) and any(parents[1:] > 0)


def test_local_rewards_average_to_the_team_reward():
    par = sar_gym.parallel_env(FIVE, reward="local")
    team = sar_gym.parallel_env(FIVE)
    par.reset(seed=1)
    team.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = {agent: rng.uniform(-1, 1, 1).astype(np.float32) for agent in par.possible_agents}
        _, local, *_ = par.step(a)
        _, shared, *_ = team.step(a)
        assert np.mean(list(local.values())) == pytest.approx(shared["rod_1"], rel=1e-12)
        assert len(set(local.values())) > 1  # the rods' terms differ


def test_bad_actions_are_refused_and_change_nothing():
    par = sar_gym.parallel_env(FIVE)
    par.reset(seed=0)
    before = par.env.state.Q
    good = {a: np.zeros(1, np.float32) for a in par.possible_agents}
    with pytest.raises(ValueError, match="missing"):
        par.step({"rod_1": np.zeros(1)})
    with pytest.raises(ValueError, match="unknown"):
        par.step({**good, "rod_9": np.zeros(1)})
    with pytest.raises(ValueError, match="must be 1 real"):
        par.step({**good, "rod_2": np.zeros(2)})
    with pytest.raises(ValueError, match="finite"):
        par.step({**good, "rod_2": np.array([np.nan])})
    np.testing.assert_array_equal(par.env.state.Q, before)
    with pytest.raises(ValueError, match="reward"):
        sar_gym.parallel_env(FIVE, reward="selfish")
    with pytest.raises(ValueError, match="unknown env id"):
        sar_gym.parallel_env("sar_gym/Nope-v0")


# -- per-episode trees ---------------------------------------------------------------------------
def test_per_episode_trees_are_seeded_valid_and_differ():
    env = gym.make(RANDOM, tree_seed=None, n_links=9)
    trees = []
    for seed in (0, 1, 0):
        env.reset(seed=seed)
        system = env.unwrapped.system
        Tree(system.tree.parents)  # a valid arborescence, or a ValueError
        trees.append((system.tree.parents.copy(), system.lengths.copy()))
    np.testing.assert_array_equal(trees[0][0], trees[2][0])
    np.testing.assert_array_equal(trees[0][1], trees[2][1])
    assert not np.array_equal(trees[0][1], trees[1][1])
    env.reset()  # unseeded: the generator goes on, so another tree
    assert not np.array_equal(env.unwrapped.system.lengths, trees[2][1])


def test_vector_sub_envs_draw_their_own_trees_in_one_batch():
    """Sub-env i of a vector env seeded s is the single env seeded s + i, tree and all, and
    every step is one batched call over the different trees."""
    vec = gym.make_vec(RANDOM, num_envs=4, vectorization_mode="vector_entry_point",
                       tree_seed=None, n_links=6)
    obs, _ = vec.reset(seed=20)
    batch = vec.unwrapped._core.batch
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (3, 4, 6)).astype(np.float32)
    for a in actions:
        obs, *_ = vec.step(a)
    assert len({tuple(p) for p in batch.plant.parents}) > 1
    for i in range(4):
        single = gym.make(RANDOM, tree_seed=None, n_links=6)
        single.reset(seed=20 + i)
        np.testing.assert_array_equal(single.unwrapped.system.tree.parents,
                                      batch.plant.parents[i])
        Tree(batch.plant.parents[i])
        for a in actions:
            o, *_ = single.step(a[i])
        np.testing.assert_array_equal(o, obs[i])


def test_the_observation_carries_the_tree():
    env = gym.make(RANDOM, tree_seed=None, n_links=5)
    obs, _ = env.reset(seed=3)
    u = env.unwrapped
    layout = u.sar_spec.obs
    assert layout.tree and layout.per_rod == 12 and obs.shape == (60,)
    up = layout.field(obs, "upstream")[:, 0]
    np.testing.assert_array_equal(up, u.system.tree.parents[1:])
    scale = layout.field(obs, "action_scale")[:, 0]
    np.testing.assert_allclose(scale, u.system.lengths / u.sar_spec.u_max, rtol=1e-6)
    assert env.observation_space.contains(obs)
    # off by default on fixed trees; on request there
    assert gym.make(FIVE).observation_space.shape == (50,)
    assert gym.make(FIVE, observe_tree=True).observation_space.shape == (60,)
    with pytest.raises(ValueError, match="observe_tree"):
        gym.make(RANDOM, tree_seed=None, observe_tree=False)


def test_the_analytic_law_tracks_per_episode_trees():
    """The baseline reads each episode's lengths from the observation: it holds every random
    tree's shape as it holds a fixed one."""
    from sar_gym.baselines import DecentralizedController

    vec = gym.make_vec(RANDOM, num_envs=3, vectorization_mode="vector_entry_point",
                       tree_seed=None, n_links=5, initial_state="random")
    ctrl = DecentralizedController(vec)
    obs, info = vec.reset(seed=0)
    for _ in range(499):  # a whole episode: a rod that starts opposite its target is slow to turn
        obs, _, term, _, info = vec.step(ctrl.predict(obs)[0])
        assert not term.any()
    ell = vec.unwrapped.lengths
    assert np.all(info["edge_error"] < 0.05 * ell)
    # and on a fixed tree the tree fields change nothing in what the law does
    fixed = gym.make(FIVE, observe_tree=True)
    plain = gym.make(FIVE)
    o1, _ = fixed.reset(seed=2)
    o2, _ = plain.reset(seed=2)
    a1 = DecentralizedController(fixed).predict(o1)[0]
    a2 = DecentralizedController(plain).predict(o2)[0]
    np.testing.assert_allclose(a1, a2, atol=1e-6)


def test_supersuit_and_sb3_train_with_parameter_sharing(tmp_path):
    """The standard route: SuperSuit turns the rods into a vector env, SB3 PPO shares one policy
    over them."""
    ss = pytest.importorskip("supersuit")
    from stable_baselines3 import PPO

    vec = ss.pettingzoo_env_to_vec_env_v1(sar_gym.parallel_env(FIVE, episode_seconds=0.5))
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="stable_baselines3")
    assert vec.num_envs == 10  # 2 copies x 5 rods
    # no seed= here: SuperSuit 3.11's SB3 vec env has no seed() (seed it through reset)
    model = PPO("MlpPolicy", vec, n_steps=16, batch_size=80, n_epochs=1)
    model.learn(320)
    model.save(tmp_path / "shared")
    loaded = PPO.load(tmp_path / "shared")
    par = sar_gym.parallel_env(FIVE)
    obs, _ = par.reset(seed=0)
    acts = {a: loaded.predict(o, deterministic=True)[0] for a, o in obs.items()}
    _, rew, *_ = par.step(acts)
    assert np.isfinite(rew["rod_1"])


def test_rendering_follows_the_tree_of_each_episode():
    """A new tree at reset gets a renderer of its own (single, vector and parallel faces)."""
    env = gym.make(RANDOM, tree_seed=None, n_links=4, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    tree = env.unwrapped._renderer.tree
    env.reset(seed=1)
    second = env.render()
    assert env.unwrapped._renderer.tree is env.unwrapped.system.tree is not tree
    assert first.shape == second.shape and first.dtype == np.uint8
    vec = gym.make_vec(RANDOM, num_envs=2, vectorization_mode="vector_entry_point",
                       tree_seed=None, n_links=4, render_mode="rgb_array")
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and frames[0].ndim == 3
    par = sar_gym.parallel_env(RANDOM, tree_seed=None, n_links=4, render_mode="rgb_array")
    par.reset(seed=0)
    assert par.render().ndim == 3
