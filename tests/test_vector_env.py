"""The vector environments (sar_gym/envs/vector.py): the native Gymnasium SARVectorEnv (next-step
autoreset) and the stable-baselines3 adapter SB3VecEnv (same-step autoreset).

Sub-env i of a vector env seeded s must be the single env seeded s + i, step for step and across
episode ends, so most tests replay the same actions through single envs and compare.
"""

from __future__ import annotations

import os
import signal

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from sar_gym import scenarios
from sar_gym.envs import SARVectorEnv, SB3VecEnv

FIVE = "sar_gym/FiveLink-v0"
TWO_ID = "sar_gym/TwoLink-v0"
N = 4
TOL = 1e-6


def actions_for(shape: tuple[int, ...], steps: int, seed: int) -> np.ndarray:
    """Random actions, partly outside [-1, 1] so that clipping is exercised."""
    return np.random.default_rng(seed).uniform(-1.5, 1.5, (steps, *shape))


def single_env_rollout(env_id: str, seeds: list[int], actions: np.ndarray, **kwargs):
    """Single envs seeded ``seeds`` driven by ``actions`` (T, N, ...) with Gymnasium's next-step
    autoreset: the step after a done resets (no seed) and returns the reset obs with reward 0.

    Returns the reset (obs, infos) and per step (obs, reward, terminated, truncated, infos).
    """
    envs = [gym.make(env_id, **kwargs) for _ in seeds]
    first = [e.reset(seed=s) for e, s in zip(envs, seeds, strict=True)]
    done = [False] * len(envs)
    steps = []
    for a in actions:
        row = []
        for i, e in enumerate(envs):
            if done[i]:
                obs, info = e.reset()
                row.append((obs, 0.0, False, False, info))
            else:
                row.append(e.step(a[i]))
            done[i] = row[-1][2] or row[-1][3]
        obs, rew, term, trunc, infos = zip(*row, strict=True)
        steps.append((np.array(obs), np.array(rew), np.array(term), np.array(trunc), infos))
    return (np.array([f[0] for f in first]), [f[1] for f in first]), steps


def stack(infos, key: str) -> np.ndarray:
    return np.array([i[key] for i in infos])


# -- SARVectorEnv ----------------------------------------------------------------------------------
def test_make_vec_gives_native_vector_env():
    """make_vec(vector_entry_point) builds SARVectorEnv with next-step autoreset and the spaces."""
    venv = gym.make_vec(FIVE, num_envs=N, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, SARVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.num_envs == N
    assert venv.single_observation_space == gym.make(FIVE).observation_space
    assert venv.single_action_space == gym.make(FIVE).action_space
    assert venv.observation_space.shape == (N, 50) and venv.action_space.shape == (N, 5)
    assert venv.unwrapped.dt == 0.02 and venv.metadata["render_fps"] == 50
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (N, 50) and obs.dtype == np.float32
    assert venv.observation_space.contains(obs)


@pytest.mark.parametrize("kwargs", [{}, {"omega_max": 3.0}, {"leader_force": "random",
                                                             "action_mode": "projected"}],
                         ids=["truncation", "terminations", "random_force_projected"])
def test_vector_env_equals_single_envs_over_episode_ends(kwargs):
    """Sub-env i equals the single env seeded s + i for 520 steps, across episode ends."""
    # 520 steps cross the 500-step truncation (or terminations at omega_max = 3) and the
    # next-step autoreset: the step after a done returns the reset obs with reward 0.
    T, seed = 520, 10
    venv = gym.make_vec(FIVE, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)
    actions = actions_for(venv.action_space.shape, T, seed=1)
    (obs0, infos0), ref = single_env_rollout(FIVE, [seed + i for i in range(N)], actions, **kwargs)
    obs, info = venv.reset(seed=seed)
    np.testing.assert_allclose(obs, obs0, atol=TOL, rtol=0)
    np.testing.assert_allclose(info["forces"], stack(infos0, "forces"), atol=TOL, rtol=0)
    n_done = n_restarts = 0
    prev_done = np.zeros(N, dtype=bool)
    for k in range(T):
        obs, rew, term, trunc, info = venv.step(actions[k])
        r_obs, r_rew, r_term, r_trunc, r_infos = ref[k]
        np.testing.assert_allclose(obs, r_obs, atol=TOL, rtol=0, err_msg=f"step {k}")
        np.testing.assert_allclose(rew, r_rew, atol=TOL, rtol=0, err_msg=f"step {k}")
        np.testing.assert_array_equal(term, r_term)
        np.testing.assert_array_equal(trunc, r_trunc)
        np.testing.assert_allclose(info["edge_error"], stack(r_infos, "edge_error"), atol=TOL,
                                   rtol=0)
        np.testing.assert_allclose(info["forces"], stack(r_infos, "forces"), atol=TOL, rtol=0)
        assert np.all(rew[prev_done] == 0.0) and np.all(info["t"][prev_done] == 0.0)
        n_restarts += prev_done.sum()
        prev_done = term | trunc
        n_done += prev_done.sum()
    assert n_done >= N and n_restarts >= N  # every sub-env crossed an episode end
    if not kwargs.get("omega_max"):
        assert trunc.sum() == 0 and n_done == N  # exactly one truncation each, at step 500


def test_reset_with_seed_list_seeds_each():
    """reset(seed=[...]) seeds sub-env i with seed[i] (None keeps its generator running)."""
    seeds = [5, 9, 2, 7]
    venv = SARVectorEnv(N, task="five_link")
    obs, info = venv.reset(seed=seeds)
    for i, s in enumerate(seeds):
        o, inf = gym.make(FIVE).reset(seed=s)
        np.testing.assert_array_equal(obs[i], o)
        np.testing.assert_array_equal(info["node_positions"][i], inf["node_positions"])
    again, _ = venv.reset(seed=[5, None, 2, None])
    np.testing.assert_array_equal(again[[0, 2]], obs[[0, 2]])
    assert not np.array_equal(again[1], obs[1]) and not np.array_equal(again[3], obs[3])
    with pytest.raises(ValueError, match="seeds"):
        venv.reset(seed=[1, 2, 3])


def test_reset_options_and_autoreset_start():
    """reset(options={"initial_state": "paper"}) starts all at Q0; the autoresets are random."""
    Q0 = scenarios.five_link().Q0
    venv = SARVectorEnv(2, max_episode_steps=3, task="five_link")
    _, info = venv.reset(seed=0, options={"initial_state": "paper"})
    for i in range(2):
        np.testing.assert_array_equal(info["node_positions"][i], Q0)
    for _ in range(4):
        _, rew, _, trunc, info = venv.step(np.zeros((2, 5)))
    assert np.all(rew == 0.0) and not trunc.any()  # the fourth step is the autoreset
    assert not np.allclose(info["node_positions"][0], Q0)


def test_vector_render_rgb_array():
    """render_mode="rgb_array" renders one (600, 600, 3) uint8 frame per sub-env."""
    pytest.importorskip("pygame")
    venv = SARVectorEnv(3, task="two_link", render_mode="rgb_array")
    venv.reset(seed=0)
    venv.step(np.zeros((3, 2)))
    frames = venv.render()
    venv.close()
    assert len(frames) == 3
    assert all(f.shape == (600, 600, 3) and f.dtype == np.uint8 for f in frames)


@pytest.mark.parametrize("kwargs", [{}, {"omega_max": 3.0}], ids=["truncation", "terminations"])
def test_vector_env_equals_sync_vector_env(kwargs):
    """SARVectorEnv equals make_vec(..., "sync") with the same seeds, info and masks included."""
    T = 510
    native = gym.make_vec(FIVE, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)
    sync = gym.make_vec(FIVE, num_envs=N, vectorization_mode="sync", **kwargs)
    assert sync.metadata["autoreset_mode"] == native.metadata["autoreset_mode"]
    a_obs, _ = native.reset(seed=3)
    b_obs, _ = sync.reset(seed=3)
    np.testing.assert_array_equal(a_obs, b_obs)
    reasons = 0
    for a in actions_for((N, 5), T, seed=2):
        x, y = native.step(a), sync.step(a)
        for u, v in zip(x[:4], y[:4], strict=True):
            np.testing.assert_allclose(u, v, atol=TOL, rtol=0)
        xi, yi = x[4], y[4]
        for key in ("edge_error", "forces", "multipliers", "leader_force", "node_positions", "t",
                    "mse", "saturation"):
            np.testing.assert_allclose(xi[key], yi[key], atol=TOL, rtol=0, err_msg=key)
        assert ("termination_reason" in xi) == ("termination_reason" in yi)
        if "termination_reason" in xi:
            np.testing.assert_array_equal(xi["_termination_reason"], yi["_termination_reason"])
            m = xi["_termination_reason"]
            assert list(xi["termination_reason"][m]) == list(yi["termination_reason"][m])
            reasons += m.sum()
    assert (reasons > 0) == bool(kwargs)


def test_parallel_equals_serial_bitwise():
    """parallel=True and parallel=False give bitwise-identical trajectories."""
    kwargs = {"task": "five_link", "leader_force": "random", "omega_max": 5.0}
    envs = [SARVectorEnv(8, parallel=p, **kwargs) for p in (True, False)]
    outs = [e.reset(seed=0) for e in envs]
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    for a in actions_for((8, 5), 80, seed=0):
        (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = (e.step(a) for e in envs)
        for u, v in ((o1, o2), (r1, r2), (te1, te2), (tr1, tr2), (i1["forces"], i2["forces"]),
                     (i1["multipliers"], i2["multipliers"]), (i1["node_positions"],
                                                              i2["node_positions"])):
            np.testing.assert_array_equal(u, v)


def test_default_parallelism_by_size():
    """By default 64 sub-envs step in parallel (threads over disjoint ranges) and 4 serially;
    either way the result is bitwise that of an explicitly serial batch."""
    for num in (64, 4):
        default = gym.make_vec(FIVE, num_envs=num, vectorization_mode="vector_entry_point",
                               omega_max=5.0)
        serial = SARVectorEnv(num, parallel=False, task="five_link", omega_max=5.0)
        threaded = SARVectorEnv(num, parallel=True, task="five_link", omega_max=5.0)
        envs = (default, serial, threaded)
        outs = [e.reset(seed=0)[0] for e in envs]
        for a in actions_for((num, 5), 10, seed=num):
            outs = [e.step(a) for e in envs]
            for other in outs[1:]:
                for u, v in zip(outs[0][:4], other[:4], strict=True):
                    np.testing.assert_array_equal(u, v)
                np.testing.assert_array_equal(outs[0][4]["forces"], other[4]["forces"])
        obs, rew = outs[0][:2]
        assert obs.shape == (num, 50) and rew.shape == (num,) and np.all(np.isfinite(obs))


def test_info_arrays_and_masks():
    """info arrays lead with num_envs, have "_key" masks; termination_reason is masked objects."""
    venv = gym.make_vec(FIVE, num_envs=N, vectorization_mode="vector_entry_point", omega_max=0.9)
    _, info = venv.reset(seed=0)
    shapes = {"t": (N,), "edge_error": (N, 5), "mse": (N,), "constraint_residual": (N,),
              "forces": (N, 6, 2), "multipliers": (N, 5), "leader_force": (N, 2),
              "node_positions": (N, 6, 2), "reward_tracking": (N,), "reward_velocity": (N,),
              "reward_effort": (N,), "saturation": (N,)}
    for key, shape in shapes.items():
        assert info[key].shape == shape, key
        assert info[f"_{key}"].dtype == np.bool_ and info[f"_{key}"].all()
    assert "termination_reason" not in info
    seen = 0
    for _ in range(20):
        _, _, term, _, info = venv.step(np.zeros((N, 5)))
        if term.any():
            seen += 1
            assert not term.all()  # omega_max = 0.9 stops some sub-envs, not all
            reasons, mask = info["termination_reason"], info["_termination_reason"]
            assert reasons.dtype == object and reasons.shape == (N,)
            np.testing.assert_array_equal(mask, term)
            assert all(r.startswith("angular_speed") for r in reasons[mask])
            assert all(r is None for r in reasons[~mask])
        else:
            assert "termination_reason" not in info
    assert seen >= 2


@pytest.mark.parametrize("bad_value", [np.nan, np.inf])
def test_vector_nonfinite_actions_raise(bad_value):
    """A NaN/inf in any sub-env's action raises ValueError and leaves every sub-env unchanged."""
    venv = SARVectorEnv(N, task="five_link")
    venv.reset(seed=0)
    before = (*venv.state, venv.observation())
    a = np.zeros((N, 5))
    a[2, 3] = bad_value
    with pytest.raises(ValueError, match="finite"):
        venv.step(a)
    for x, y in zip(before, (*venv.state, venv.observation()), strict=True):
        np.testing.assert_array_equal(x, y)
    obs, *_ = venv.step(np.zeros((N, 5)))
    assert np.all(np.isfinite(obs))


@pytest.mark.parametrize("shape", [(N,), (N, 4), (N - 1, 5), (N, 5, 1), (N * 5,)])
def test_vector_wrong_action_shape_raises(shape):
    """Actions not of shape (num_envs, n-1) raise ValueError."""
    venv = SARVectorEnv(N, task="five_link")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros(shape))


def test_vector_step_before_reset_and_bad_sizes_raise():
    """step() before reset() raises ResetNeeded; num_envs and seed lists are validated."""
    with pytest.raises(gym.error.ResetNeeded):
        SARVectorEnv(N, task="five_link").step(np.zeros((N, 5)))
    with pytest.raises(ValueError, match="num_envs"):
        SARVectorEnv(0, task="five_link")
    with pytest.raises(ValueError, match="max_episode_steps"):
        SARVectorEnv(2, max_episode_steps=0, task="five_link")


# -- SB3VecEnv -------------------------------------------------------------------------------------
def test_sb3_vec_env_spaces_and_step_types():
    """SB3VecEnv resets to (4, 50) float32 and steps to (obs, float64 rewards, dones, infos)."""
    env = SB3VecEnv(FIVE, num_envs=N, seed=0)
    obs = env.reset()
    assert obs.shape == (N, 50) and obs.dtype == np.float32
    assert env.observation_space.shape == (50,) and env.action_space.shape == (5,)
    obs, rewards, dones, infos = env.step(np.zeros((N, 5)))
    assert obs.shape == (N, 50) and obs.dtype == np.float32
    assert rewards.shape == (N,) and rewards.dtype == np.float64
    assert dones.shape == (N,) and dones.dtype == np.bool_ and not dones.any()
    assert isinstance(infos, list) and len(infos) == N and all(isinstance(i, dict) for i in infos)
    assert all("terminal_observation" not in i for i in infos)


def test_sb3_vec_env_truncation_and_same_step_autoreset():
    """At step 500: terminal_observation, TimeLimit.truncated, and the reset obs is returned."""
    # Before the first done SB3VecEnv equals SARVectorEnv; the returned obs after the done, and
    # those after it, equal the single env seeded s + i reset then.
    seed, T = 0, 503
    sb3 = SB3VecEnv(FIVE, num_envs=N, seed=seed)
    native = SARVectorEnv(N, task="five_link")
    actions = actions_for((N, 5), T, seed=4)
    obs = sb3.reset()
    n_obs, _ = native.reset(seed=seed)
    np.testing.assert_array_equal(obs, n_obs)
    singles = [gym.make(FIVE) for _ in range(N)]
    for i, e in enumerate(singles):
        e.reset(seed=seed + i)
    for k in range(T):
        obs, rewards, dones, infos = sb3.step(actions[k])
        n_obs, n_rew, n_term, n_trunc, _ = native.step(actions[k])
        single = [e.step(actions[k, i]) for i, e in enumerate(singles)]
        if k < 499:  # before the first done SB3VecEnv and SARVectorEnv agree
            assert not dones.any()
            np.testing.assert_array_equal(obs, n_obs)
            np.testing.assert_array_equal(rewards, n_rew)
        elif k == 499:
            assert dones.all() and n_trunc.all() and not n_term.any()
            for i, info in enumerate(infos):
                assert info["TimeLimit.truncated"] is True
                assert "termination_reason" not in info
                np.testing.assert_array_equal(info["terminal_observation"], n_obs[i])
                assert single[i][3]  # the single env truncated too
                reset_obs, _ = singles[i].reset()
                np.testing.assert_array_equal(obs[i], reset_obs)
        else:
            assert not dones.any()
            np.testing.assert_array_equal(obs, np.array([s[0] for s in single]))


def test_sb3_vec_env_terminations():
    """On termination: terminal_observation, TimeLimit.truncated False, reason, then reset obs."""
    seed = 7
    sb3 = SB3VecEnv(FIVE, num_envs=N, seed=seed, omega_max=2.0)
    singles = [gym.make(FIVE, omega_max=2.0) for _ in range(N)]
    for i, e in enumerate(singles):
        e.reset(seed=seed + i)
    sb3.reset()
    ends = 0
    for a in actions_for((N, 5), 150, seed=5):
        obs, _, dones, infos = sb3.step(a)
        for i, e in enumerate(singles):
            s_obs, _, term, trunc, s_info = e.step(a[i])
            assert dones[i] == (term or trunc)
            if dones[i]:
                ends += 1
                assert term and infos[i]["TimeLimit.truncated"] is False
                assert infos[i]["termination_reason"] == s_info["termination_reason"]
                np.testing.assert_array_equal(infos[i]["terminal_observation"], s_obs)
                s_obs, _ = e.reset()
            np.testing.assert_array_equal(obs[i], s_obs)
    assert ends >= N


def test_sb3_ppo_learns_a_few_steps():
    """stable-baselines3 PPO trains on SB3VecEnv (n_steps=64, batch_size=64, 1 epoch, 256 steps)."""
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", SB3VecEnv(FIVE, num_envs=N, seed=0), n_steps=64, batch_size=64,
                n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps == 256
    action, _ = model.predict(np.zeros(50, dtype=np.float32), deterministic=True)
    assert action.shape == (5,) and np.all(np.abs(action) <= 1.0)


def test_sb3_vec_monitor_reports_episode_returns():
    """VecMonitor(SB3VecEnv) reports each episode's return and length at the 500-step end."""
    from stable_baselines3.common.vec_env import VecMonitor

    env = VecMonitor(SB3VecEnv("sar_gym/TwoLink-v0", num_envs=N, seed=0))
    env.reset()
    totals = np.zeros(N)
    episodes = []
    for a in actions_for((N, 2), 501, seed=0):
        _, rewards, _, infos = env.step(a)
        totals += rewards
        for i, info in enumerate(infos):
            if "episode" in info:
                episodes.append((info["episode"]["r"], info["episode"]["l"], totals[i]))
                totals[i] = 0.0
    assert len(episodes) == N
    for ret, length, total in episodes:
        assert length == 500
        assert ret == pytest.approx(total, rel=1e-4)
        assert ret < 0.0


def test_sb3_vec_normalize_wraps():
    """VecNormalize over SB3VecEnv normalizes observations and rewards and keeps the raw ones."""
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(SB3VecEnv(FIVE, num_envs=N, seed=0), clip_obs=10.0)
    obs = env.reset()
    for a in actions_for((N, 5), 30, seed=0):
        obs, rewards, dones, _ = env.step(a)
    raw = env.get_original_obs()
    assert obs.shape == raw.shape == (N, 50)
    assert np.all(np.isfinite(obs)) and np.abs(obs).max() <= 10.0
    assert not np.allclose(obs, raw)
    assert rewards.shape == (N,) and np.all(np.isfinite(rewards)) and not dones.any()


def test_vector_state_and_set_state_with_indices():
    """venv.state is every sub-env's (Q, Qdot, t); set_state(indices=...) places only those, and
    they then continue like a single env placed at the same state."""
    venv = SARVectorEnv(3, task="five_link")
    venv.reset(seed=0)
    venv.step(np.full((3, 5), 0.5))
    single = gym.make(FIVE)
    single.reset(seed=7)
    single.step(np.full(5, -0.5))
    s = single.unwrapped.state
    before = venv.state
    assert before.Q.shape == (3, 6, 2) and before.t.shape == (3,)
    venv.set_state(s.Q[None], s.Qdot[None], s.t, indices=[1])
    after = venv.state
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(x[[0, 2]], y[[0, 2]])
    np.testing.assert_array_equal(after.Q[1], s.Q)
    assert after.t[1] == s.t
    np.testing.assert_array_equal(venv.observation()[1], single.unwrapped.observation())
    a = actions_for((3, 5), 5, seed=3)
    for k in range(5):
        obs, rew, *_ = venv.step(a[k])
        s_obs, s_rew, *_ = single.step(a[k, 1])
        np.testing.assert_allclose(obs[1], s_obs, atol=TOL, rtol=0)
        np.testing.assert_allclose(rew[1], s_rew, atol=TOL, rtol=0)
    with pytest.raises(ValueError, match="rod constraints"):
        venv.set_state(2.0 * s.Q, s.Qdot)


def test_reset_mask_with_seed_seeds_only_the_masked_like_sync():
    """reset(seed=s, options={"reset_mask": m}) resets and seeds only the masked sub-envs, as
    SyncVectorEnv: the others keep their state and generators (seen at their next autoreset)."""
    kwargs = {"max_episode_steps": 4}
    native = gym.make_vec(FIVE, num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    sync = gym.make_vec(FIVE, num_envs=3, vectorization_mode="sync", **kwargs)
    for e in (native, sync):
        e.reset(seed=0)
        e.step(np.zeros((3, 5)))
    mask = np.array([True, False, True])
    a_obs, a_info = native.reset(seed=10, options={"reset_mask": mask})
    b_obs, b_info = sync.reset(seed=10, options={"reset_mask": mask})
    np.testing.assert_allclose(a_obs, b_obs, atol=TOL, rtol=0)
    np.testing.assert_allclose(a_info["t"][mask], b_info["t"][mask], atol=TOL, rtol=0)
    for a in actions_for((3, 5), 10, seed=1):  # every sub-env autoresets at least once
        x, y = native.step(a), sync.step(a)
        for u, v in zip(x[:4], y[:4], strict=True):
            np.testing.assert_allclose(u, v, atol=TOL, rtol=0)


# -- review findings -------------------------------------------------------------------------------
def test_review_sb3_attrs_reach_the_batch():
    """get_attr reads SAREnv's attributes from the batch; set_attr of the episode options changes
    the batch; a shared one on a subset, a read-only or unknown one raise naming it."""
    env = SB3VecEnv(FIVE, num_envs=2, seed=0)
    single = gym.make(FIVE).unwrapped
    assert env.get_attr("initial_state") == ["random", "random"]
    assert env.get_attr("leader_force_mode") == ["paper", "paper"]
    assert env.get_attr("task") == [single.task] * 2 == ["five_link"] * 2
    assert env.get_attr("dt") == [single.dt] * 2
    for sar_spec in env.get_attr("sar_spec"):
        assert sar_spec.task == single.sar_spec.task
        assert sar_spec.max_episode_steps == single.sar_spec.max_episode_steps
        np.testing.assert_array_equal(sar_spec.lengths, single.sar_spec.lengths)
    for config, system, spec in zip(env.get_attr("config"), env.get_attr("system"),
                                    env.get_attr("spec"), strict=True):
        assert config.dt == single.config.dt and config.u_max == single.config.u_max
        assert system is config.scenario.system and system.n_nodes == single.system.n_nodes
        assert spec.id == FIVE and spec.max_episode_steps == gym.make(FIVE).spec.max_episode_steps
    assert SB3VecEnv(num_envs=2, task="two_link").get_attr("spec") == [None, None]
    assert env.get_attr("metadata")[0]["render_fps"] == single.metadata["render_fps"]

    env.set_attr("initial_state", "paper")
    assert env.get_attr("initial_state") == ["paper"] * 2
    env.reset()
    for s in env.get_attr("state"):
        np.testing.assert_array_equal(s.Q, scenarios.five_link().Q0)
    env.set_attr("leader_force_mode", "none")
    assert env.get_attr("leader_force_mode") == ["none"] * 2
    env.reset()
    np.testing.assert_array_equal(np.stack([i["leader_force"] for i in env.reset_infos]), 0.0)
    _, _, _, infos = env.step(np.zeros((2, 5)))
    np.testing.assert_array_equal(np.stack([i["leader_force"] for i in infos]), 0.0)

    with pytest.raises(ValueError, match=r"initial_state.*'bogus'"):
        env.set_attr("initial_state", "bogus")
    with pytest.raises(ValueError, match="shared"):
        env.set_attr("initial_state", "random", indices=[0])
    with pytest.raises(ValueError, match="callable"):
        env.set_attr("leader_force_mode", lambda t: np.zeros(2))
    with pytest.raises(ValueError, match=r"'dt'.*read-only"):
        env.set_attr("dt", 0.01)
    with pytest.raises(ValueError, match=r"'reset'.*read-only"):
        env.set_attr("reset", None)
    assert env.get_attr("initial_state") == ["paper"] * 2 and env.dt == 0.02
    with pytest.raises(AttributeError, match="no_such_thing"):
        env.get_attr("no_such_thing")
    with pytest.raises(AttributeError, match="no_such_method"):
        env.env_method("no_such_method")
    views = env.get_attr("unwrapped")
    assert [v.unwrapped for v in views] == views
    for v, s in zip(views, env.get_attr("state"), strict=True):
        np.testing.assert_array_equal(v.state.Q, s.Q)


BAD_INDICES = [[5], [-1], 2, -1, [True], True, [0.0], "0", [0, 2], 1.5]


@pytest.mark.parametrize("indices", BAD_INDICES, ids=[repr(i) for i in BAD_INDICES])
def test_review_bad_indices_raise_value_error(indices):
    """get_attr, set_attr, env_method and env_is_wrapped refuse an index that is not an int in
    range(num_envs) (negative and bool included) with a ValueError showing it and the range."""
    env = SB3VecEnv(TWO_ID, num_envs=2, seed=0)
    env.reset()
    before = env.get_attr("state")
    calls = [lambda: env.get_attr("dt", indices), lambda: env.set_attr("foo", 1, indices),
             lambda: env.env_method("observation", indices=indices),
             lambda: env.env_is_wrapped(object, indices),
             lambda: env.set_attr("state", (before[0].Q, before[0].Qdot), indices)]
    for call in calls:
        with pytest.raises(ValueError, match=r"range\(0, 2\)") as e:
            call()
        assert repr(indices) in str(e.value)
    for x, y in zip(before, env.get_attr("state"), strict=True):
        np.testing.assert_array_equal(x.Q, y.Q)
    # what DummyVecEnv takes: None, an int, a sequence (numpy ints, repeats, a range)
    assert len(env.get_attr("dt", np.int64(1))) == 1
    assert len(env.get_attr("dt", [1, 1])) == 2 and len(env.get_attr("dt", range(2))) == 2


def test_review_sb3_reset_uses_each_sub_envs_options():
    """set_options([{"initial_state": "paper"}, {}]) starts sub-env 0 at Q0 and sub-env 1 from
    its seeded random start, as DummyVecEnv; options are used once, checked before any reset."""
    Q0 = scenarios.five_link().Q0
    env = SB3VecEnv(FIVE, num_envs=2, seed=0)
    env.set_options([{"initial_state": "paper"}, {}])
    obs = env.reset()
    states = env.get_attr("state")
    np.testing.assert_array_equal(states[0].Q, Q0)
    ref, _ = gym.make(FIVE).reset(seed=1)
    np.testing.assert_array_equal(obs[1], ref)
    assert not np.allclose(states[1].Q, Q0)
    env.reset()  # the options were used once
    assert not np.allclose(env.get_attr("state")[0].Q, Q0)
    env.set_options({"initial_state": "paper"})  # one dict for all
    env.reset()
    for s in env.get_attr("state"):
        np.testing.assert_array_equal(s.Q, Q0)
    env.step(np.zeros((2, 5)))
    before = env.get_attr("state")
    env.set_options([{}, {"initial_state": "bogus"}])
    with pytest.raises(ValueError, match=r"initial_state.*'bogus'"):
        env.reset()
    for x, y in zip(before, env.get_attr("state"), strict=True):  # nothing was reset
        np.testing.assert_array_equal(x.Q, y.Q)
        assert x.t == y.t == 0.02


def test_review_set_state_checks_everything_before_placing():
    """set_state refuses a bad index (out of range, negative, bool, float, repeated) or a bad
    state anywhere in the batch with a ValueError, and then no sub-env has changed."""
    def force(t):
        if t > 1.0:
            return np.array([np.nan, 0.0])
        return np.array([0.1, 0.0])

    Q0 = scenarios.five_link().Q0
    venv = SARVectorEnv(3, task="five_link", leader_force=force)
    venv.reset(seed=0)
    venv.step(np.full((3, 5), 0.5))
    before = (*venv.state, venv.observation())
    zero = np.zeros_like(Q0)
    off = Q0 * 2.0
    bad_calls = [
        ((Q0, zero, 0.0, [0, 100]), r"\[0, 100\]"),
        ((Q0, zero, 0.0, [0, -1]), r"\[0, -1\]"),
        ((Q0, zero, 0.0, [True]), r"\[True\]"),
        ((Q0, zero, 0.0, [0.0]), r"\[0\.0\]"),
        ((Q0, zero, 0.0, [1, 1]), r"distinct.*\[1, 1\]"),
        ((np.stack([Q0, off]), np.stack([zero, zero]), 0.0, [0, 1]), "rod constraints"),
        ((np.stack([Q0, Q0]), zero, 0.0, [0, 1, 2]), "shape"),
        ((Q0, zero, [0.0, True], [0, 1]), "t must be"),
        ((Q0, zero, [0.0, 0.5], [0, 1, 2]), "t must be"),
        ((Q0, zero, [0.0, 2.0], [0, 1]), "leader_force"),  # f_l(2.0) is NaN
    ]
    for args, match in bad_calls:
        with pytest.raises(ValueError, match=match):
            venv.set_state(*args)
        for x, y in zip(before, (*venv.state, venv.observation()), strict=True):
            np.testing.assert_array_equal(x, y, err_msg=repr(args[3]))
    venv.set_state(Q0, zero, [0.0, 0.5], [2, 0])  # t per index, in the order of the indices
    assert list(venv.state.t) == [0.5, 0.02, 0.0]


def test_review_env_kwargs_of_the_vector_faces():
    """draw_forces (an SAREnv kwarg) is accepted by the vector faces, and honoured by
    SARVectorEnv's rendering; an unknown kwarg raises a ValueError listing the valid ones; no
    task (and no env_id) raises a clear ValueError."""
    venv = gym.make_vec(FIVE, 2, vectorization_mode="vector_entry_point", draw_forces=False)
    assert venv.unwrapped.draw_forces is False
    assert SB3VecEnv(FIVE, num_envs=2, draw_forces=False).num_envs == 2
    makers = {
        "make_vec": lambda **kw: gym.make_vec(FIVE, 2, vectorization_mode="vector_entry_point",
                                              **kw),
        "SARVectorEnv": lambda **kw: SARVectorEnv(2, task="five_link", **kw),
        "SB3VecEnv": lambda **kw: SB3VecEnv(FIVE, num_envs=2, **kw),
    }
    for name, make in makers.items():
        with pytest.raises(ValueError, match=r"unknown kwarg.*'bogus'.*valid kwargs.*omega_max"
                           ) as e:
            make(bogus=1)
        assert "make_config" not in str(e.value), name
        assert "draw_forces" in str(e.value) and "initial_state" in str(e.value), name
        with pytest.raises(ValueError, match=r"draw_forces.*'no'"):
            make(draw_forces="no")
    with pytest.raises(ValueError, match=r"env_id.*task=.*five_link"):
        SB3VecEnv(num_envs=2)
    with pytest.raises(ValueError, match=r"task=.*five_link"):
        SARVectorEnv(2)
    with pytest.raises(ValueError, match="does not render"):
        SB3VecEnv(FIVE, num_envs=2, render_mode="rgb_array")

    pytest.importorskip("pygame")
    frames = {}
    for draw in (True, False):
        v = SARVectorEnv(2, task="five_link", render_mode="rgb_array", draw_forces=draw)
        v.reset(seed=0)
        v.step(np.zeros((2, 5)))
        frames[draw] = v.render()
        v.close()
        single = gym.make(FIVE, render_mode="rgb_array", draw_forces=draw)
        single.reset(seed=0)
        single.step(np.zeros(5))
        np.testing.assert_array_equal(frames[draw][0], single.render())
        single.close()
    assert not np.array_equal(frames[True][0], frames[False][0])


def test_review_env_method_reset_gives_obs_and_info():
    """env_method("reset") returns (obs, info) per sub-env, as DummyVecEnv's envs, with
    SAREnv's seed and options; get_attr("unwrapped") gives the SubEnv views."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sar_gym.envs.sb3 import SubEnv
    from sar_gym.envs.spec import INFO_KEYS

    env = SB3VecEnv(FIVE, num_envs=2, seed=0)
    dummy = DummyVecEnv([lambda: gym.make(FIVE)] * 2)
    env.reset()
    dummy.reset()
    ours, theirs = env.env_method("reset", indices=[1]), dummy.env_method("reset", indices=[1])
    assert len(ours) == len(theirs) == 1
    (obs, info), (d_obs, d_info) = ours[0], theirs[0]
    assert obs.shape == d_obs.shape and obs.dtype == d_obs.dtype
    assert set(info) == set(d_info) == set(INFO_KEYS)
    np.testing.assert_array_equal(obs, env.get_attr("unwrapped")[1].observation())
    (obs, info), = env.env_method("reset", seed=5, indices=1)
    ref_obs, ref_info = gym.make(FIVE).reset(seed=5)
    np.testing.assert_array_equal(obs, ref_obs)
    np.testing.assert_array_equal(info["forces"], ref_info["forces"])
    (_, info), = env.env_method("reset", options={"initial_state": "paper"}, indices=[0])
    np.testing.assert_array_equal(info["node_positions"], scenarios.five_link().Q0)
    views = env.get_attr("unwrapped")
    assert all(isinstance(v, SubEnv) for v in views) and len(views) == 2


@pytest.mark.parametrize("parallel", [False, True], ids=["serial", "threaded"])
def test_review_next_step_ignores_restarting_actions(parallel):
    """NEXT_STEP: a restarting sub-env's action is ignored, whatever it is (NaN, inf, huge): the
    step equals the one with zeros there, and SyncVectorEnv's; a callable leader force is not
    evaluated beyond the episode's end for it. A NaN in a stepped sub-env still raises."""
    calls: list[float] = []

    def force(t):
        calls.append(t)
        return np.array([0.1, 0.0]) if t <= 0.06 + 1e-9 else np.array([np.nan, 0.0])

    kwargs = {"max_episode_steps": 3, "leader_force": force}
    envs = [SARVectorEnv(2, task="five_link", parallel=parallel, **kwargs) for _ in range(3)]
    sync = gym.make_vec(FIVE, 2, vectorization_mode="sync", **kwargs)
    for e in (*envs, sync):
        e.reset(seed=0)
    a = np.full((2, 5), 0.3)
    for _ in range(3):
        outs = [e.step(a) for e in (*envs, sync)]
    assert outs[0][3].all()  # both truncated: the next step restarts them
    calls.clear()
    filler = [np.zeros((2, 5)), np.full((2, 5), np.nan), np.full((2, 5), -np.inf)]
    outs = [e.step(x) for e, x in zip(envs, filler, strict=True)] + [sync.step(filler[1])]
    assert max(calls) <= 0.02 + 1e-9  # only the resets' f_l(0 .. dt), never f_l(0.06 + ...)
    for other in outs[1:]:
        for u, v in zip(outs[0][:4], other[:4], strict=True):
            np.testing.assert_allclose(u, v, atol=TOL, rtol=0)
        np.testing.assert_allclose(outs[0][4]["leader_force"], other[4]["leader_force"],
                                   atol=TOL, rtol=0)
    assert np.all(outs[0][1] == 0.0) and np.all(outs[0][4]["t"] == 0.0)
    # and they continue alike
    outs = [e.step(a) for e in (*envs, sync)]
    for other in outs[1:]:
        for u, v in zip(outs[0][:4], other[:4], strict=True):
            np.testing.assert_allclose(u, v, atol=TOL, rtol=0)
        np.testing.assert_allclose(outs[0][4]["leader_force"], other[4]["leader_force"],
                                   atol=TOL, rtol=0)
    bad = a.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        envs[0].step(bad)
    # one sub-env restarting, the other stepped: only the restarting one's action is free
    venv = SARVectorEnv(2, task="five_link", parallel=parallel, max_episode_steps=3)
    venv.reset(seed=0)
    venv.step(a)
    venv.set_state(*(x[0] for x in venv.state), indices=[1])  # sub-env 1 restarts its count
    venv.step(a)
    _, _, _, trunc, _ = venv.step(a)
    assert list(trunc) == [True, False]
    before = (*venv.state, venv.observation())
    with pytest.raises(ValueError, match="finite"):  # sub-env 1 is stepped: its NaN counts
        venv.step(np.full((2, 5), np.nan))
    for x, y in zip(before, (*venv.state, venv.observation()), strict=True):
        np.testing.assert_array_equal(x, y)
    mixed = a.copy()
    mixed[0] = np.nan
    _, rew, _, _, info = venv.step(mixed)
    assert rew[0] == 0.0 and info["t"][0] == 0.0 and info["t"][1] == pytest.approx(0.08)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_threaded_batch_steps_in_a_forked_child():
    """The stepping threads belong to one process: a child forked after the parent stepped a
    threaded batch (as SubprocVecEnv's fork start method does) gets its own, not a deadlock."""
    venv = SARVectorEnv(4, parallel=True, task="two_link")
    venv.reset(seed=0)
    venv.step(np.zeros((4, 2)))
    pid = os.fork()
    if pid == 0:  # the child: exit 0 only if the threaded step completes (SIGALRM kills a hang)
        signal.alarm(30)
        try:
            venv.step(np.zeros((4, 2)))
        finally:
            os._exit(0 if np.isfinite(venv.observation()).all() else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
