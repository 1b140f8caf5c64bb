"""Regression tests of issue 23 on the faces of one env (SAREnv, SARVectorEnv, SB3VecEnv and the
per-rod PettingZoo env): they agree on actions, seeds, bad kwargs, ``set_state``'s time and what
happens after an episode ended. Each test fails on the code before its fix (commit ac39ac1); the
comment above each item says how it failed there.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sar_gym
from sar_gym.envs import SAREnv, SARVectorEnv, SB3VecEnv

pytest.importorskip("pettingzoo")

TWO, FIVE, FIVE3D = "sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0", "sar_gym/FiveLink3D-v0"


# -- 4: the per-rod env keeps float64 actions ------------------------------------------------------
# Before: it cast them to float32, so its transitions differed from the single env's in the last
# bits, and 1e300 became inf ("actions must be finite") where the single env clips it.
@pytest.mark.parametrize("env_id, kwargs", [
    (FIVE, {}),
    (FIVE3D, {"action_mode": "projected"}),
    (FIVE, {"action_delay": 2, "mass_range": (0.8, 1.2)}),
])
def test_parallel_env_steps_float64_actions_as_the_single_env_does(env_id, kwargs):
    """The same float64 actions (not representable in float32, and ±1e300, which the single env
    clips) through the per-rod env and the single env give bitwise the same Q, Q̇ and
    observation at every step."""
    par = sar_gym.parallel_env(env_id, **kwargs)
    single = gym.make(env_id, **kwargs)
    par.reset(seed=3)
    single.reset(seed=3)
    agents = par.possible_agents
    k = par.action_space(agents[0]).shape[0]
    rng = np.random.default_rng(0)
    for step in range(6):
        a = rng.uniform(-1.1, 1.1, (len(agents), k))  # float64
        if step in (1, 4):
            a[0, 0], a[-1, -1] = 1e300, -1e300
        par.step({name: a[j] for j, name in enumerate(agents)})
        o1, *_ = single.step(a.reshape(-1))
        s, s1 = par.env.state, single.unwrapped.state
        np.testing.assert_array_equal(s.Q, s1.Q)
        np.testing.assert_array_equal(s.Qdot, s1.Qdot)
        np.testing.assert_array_equal(par.state(), o1)
        assert np.all(np.isfinite(s.Q))


# -- 5: seeds, one rule on every face --------------------------------------------------------------
# Before: np.int64(5) was refused by SAREnv and the per-rod env (gymnasium's "Seed must be a python
# integer"), seed=True accepted by three faces, and the faces' error texts differed.
SEED_ERROR = r"seed must be None or an integer >= 0 \(a Python int or a numpy integer, not a bool"


def _seeded_faces(seed):
    """The first observation of sub-env 0 (or the env) on every face, reset with ``seed``."""
    sb3 = SB3VecEnv(TWO, num_envs=2)
    sb3.seed(seed)
    view = SB3VecEnv(TWO, num_envs=2)
    view.reset()
    return {
        "SAREnv": SAREnv("two_link").reset(seed=seed)[0],
        "gym.make": gym.make(TWO).reset(seed=seed)[0],
        "parallel_env": _parallel_state(seed),
        "SARVectorEnv": SARVectorEnv(2, task="two_link").reset(seed=seed)[0][0],
        "SB3VecEnv.seed": sb3.reset()[0],
        "SB3VecEnv(seed=)": SB3VecEnv(TWO, num_envs=2, seed=seed).reset()[0],
        "SubEnv.reset": view.env_method("reset", seed=seed, indices=[1])[0][0],
    }


def _parallel_state(seed):
    par = sar_gym.parallel_env(TWO)
    par.reset(seed=seed)
    return par.state()


@pytest.mark.parametrize("seed", [np.int64(5), np.int32(5), np.uint8(5), 5])
def test_numpy_integer_seeds_are_accepted_on_every_face(seed):
    """np.int64(5) seeds every face as 5 does."""
    ref = SAREnv("two_link").reset(seed=5)[0]
    for face, obs in _seeded_faces(seed).items():
        np.testing.assert_array_equal(obs, ref, err_msg=face)


def test_sub_env_i_is_the_single_env_seeded_s_plus_i_from_a_numpy_seed():
    """A vector env (native and SB3) seeded np.int64(s): sub-env i is SAREnv seeded s + i, where
    s + i is itself a numpy integer."""
    s = np.int64(7)
    venv = SARVectorEnv(3, task="two_link")
    vobs, _ = venv.reset(seed=s)
    sb3 = SB3VecEnv(TWO, num_envs=3, seed=s)
    sobs = sb3.reset()
    for i in range(3):
        single = SAREnv("two_link").reset(seed=s + i)[0]
        np.testing.assert_array_equal(vobs[i], single)
        np.testing.assert_array_equal(sobs[i], single)


def _reset_every_face(seed):
    """Reset every face with ``seed``; the error text of each."""
    sb3 = SB3VecEnv(TWO, num_envs=2)
    calls = {
        "SAREnv": lambda: SAREnv("two_link").reset(seed=seed),
        "gym.make": lambda: gym.make(TWO).reset(seed=seed),
        "parallel_env": lambda: sar_gym.parallel_env(TWO).reset(seed=seed),
        "SARVectorEnv": lambda: SARVectorEnv(2, task="two_link").reset(seed=seed),
        "SARVectorEnv list": lambda: SARVectorEnv(2, task="two_link").reset(seed=[0, seed]),
        "SB3VecEnv.seed": lambda: sb3.seed(seed),
        "SB3VecEnv(seed=)": lambda: SB3VecEnv(TWO, num_envs=2, seed=seed),
        "SubEnv.reset": lambda: sb3.env_method("reset", seed=seed, indices=[0]),
    }
    texts = {}
    for face, call in calls.items():
        with pytest.raises(ValueError, match=SEED_ERROR) as e:
            call()
        texts[face] = str(e.value)
    return texts


@pytest.mark.parametrize("seed", [True, False, np.bool_(True), -1, np.int64(-3), 1.0, 2.5,
                                  "5", np.float64(5.0)])
def test_bad_seeds_are_refused_with_one_text_on_every_face(seed):
    """bool (seed=True), negative, float and str seeds: the same ValueError on every face."""
    texts = _reset_every_face(seed)
    assert len(set(texts.values())) == 1, texts
    assert repr(seed) in next(iter(texts.values()))


# -- 6: action_delay is bounded by the episode ----------------------------------------------------
# Before: any delay was accepted (10**6 at 1024 sub-envs allocates a 40 GB delay line).
def test_action_delay_must_be_shorter_than_the_episode():
    """A delay of max_episode_steps or more (no action would ever act) is refused at
    construction, on every face, naming action_delay; one step less is accepted."""
    for delay in (500, 10**6, 10**12):
        for make in (lambda d: SAREnv("two_link", action_delay=d),
                     lambda d: gym.make(TWO, action_delay=d),
                     lambda d: sar_gym.parallel_env(TWO, action_delay=d),
                     lambda d: SARVectorEnv(1024, task="two_link", action_delay=d),
                     lambda d: SB3VecEnv(TWO, num_envs=1024, action_delay=d)):
            with pytest.raises(ValueError, match=r"action_delay .*< max_episode_steps = 500"):
                make(delay)
    assert SAREnv("two_link", action_delay=499).config.conditions.action_delay == 499
    # it follows the episode: 1 s at dt = 0.02 s is 50 steps, and so does a vector override
    with pytest.raises(ValueError, match="action_delay"):
        SAREnv("two_link", episode_seconds=1.0, action_delay=50)
    SAREnv("two_link", episode_seconds=1.0, action_delay=49)
    with pytest.raises(ValueError, match=r"action_delay .*< max_episode_steps = 3"):
        SARVectorEnv(2, max_episode_steps=3, task="two_link", action_delay=3)
    with pytest.raises(ValueError, match=r"action_delay .*< max_episode_steps = 3"):
        SB3VecEnv(TWO, num_envs=2, max_episode_steps=3, action_delay=3)
    SARVectorEnv(2, max_episode_steps=3, task="two_link", action_delay=2).reset(seed=0)


# -- 7: mass_range is checked at construction -----------------------------------------------------
# Before: (5e-324, 5e-324) passed the constructor; reset() then said "node weights must be finite".
@pytest.mark.parametrize("mass_range", [(5e-324, 5e-324), (1e-320, 1.0), (1e-308, 1e-308)])
@pytest.mark.parametrize("task, kwargs", [("two_link", {}), ("random_tree", {"tree_seed": None})])
def test_mass_range_whose_masses_are_not_representable_is_refused_at_construction(
        mass_range, task, kwargs):
    """Factors that draw a subnormal mass (whose 1/m is inf) are refused by the constructor,
    naming mass_range, on every face; before, reset() said "node weights must be finite"."""
    makers = (lambda: SAREnv(task, mass_range=mass_range, **kwargs),
              lambda: SARVectorEnv(2, task=task, mass_range=mass_range, **kwargs),
              lambda: SB3VecEnv(None, num_envs=2, task=task, mass_range=mass_range, **kwargs))
    for make in makers:
        with pytest.raises(ValueError, match=r"mass_range=.*1/m"):
            make()


def test_mass_range_of_representable_masses_still_works():
    """Tiny and huge but representable masses pass; the physics then reports its own failure
    as a termination, as for any extreme input."""
    env = SAREnv("two_link", mass_range=(1e-300, 1e-300))
    env.reset(seed=0)
    assert np.all(env.masses > 0) and np.all(np.isfinite(1.0 / env.masses))
    SAREnv("two_link", mass_range=(0.7, 1.3)).reset(seed=0)


# -- 8: set_state's time ---------------------------------------------------------------------------
# Before: t=10**400 raised numpy's TypeError (np.isfinite of an int beyond float64).
@pytest.mark.parametrize("t", [10**400, -(10**400), 2**1024], ids=["1e400", "-1e400", "2^1024"])
def test_set_state_with_a_time_beyond_float64_raises_value_error_on_every_face(t):
    env = SAREnv("two_link")
    env.reset(seed=0)
    Q, Qdot, _ = env.state
    venv = SARVectorEnv(2, task="two_link")
    venv.reset(seed=0)
    sb3 = SB3VecEnv(TWO, num_envs=2, seed=0)
    sb3.reset()
    calls = (lambda: env.set_state(Q, Qdot, t=t),
             lambda: gym.make(TWO).unwrapped.set_state(Q, Qdot, t),
             lambda: venv.set_state(Q, Qdot, t=t),
             lambda: venv.set_state(Q, Qdot, t=[0.0, t]),
             lambda: sb3.env_method("set_state", Q, Qdot, t, indices=[1]),
             lambda: sb3.set_attr("state", (Q, Qdot, t), 0))
    for call in calls:
        with pytest.raises(ValueError, match="t must be a finite real number"):
            call()
    np.testing.assert_array_equal(venv.state.t, [0.0, 0.0])  # nothing was placed


# -- 11: the smaller inconsistencies ---------------------------------------------------------------
# Before: the per-rod step(None) raised TypeError; its step before any reset said "the episode has
# ended"; a moving rail root was "the root is rail"; the single env stepped on after its episode
# had ended (t advanced) while the per-rod env raised ResetNeeded.
@pytest.mark.parametrize("actions", [None, [0.0, 0.0], 0.0, "rod_1"])
def test_parallel_step_with_no_dict_raises_value_error(actions):
    par = sar_gym.parallel_env(TWO)
    par.reset(seed=0)
    with pytest.raises(ValueError, match="actions must be a dict"):
        par.step(actions)
    par.step({"rod_1": [0.0], "rod_2": [0.0]})  # nothing was changed: it still steps


def test_parallel_step_before_reset_says_reset_was_not_called():
    par = sar_gym.parallel_env(TWO)
    with pytest.raises(gym.error.ResetNeeded, match=r"reset\(\) has not been called") as e:
        par.step({"rod_1": [0.0], "rod_2": [0.0]})
    assert "ended" not in str(e.value)
    with pytest.raises(gym.error.ResetNeeded, match=r"reset\(\) has not been called"):
        SAREnv("two_link").step(np.zeros(2))


def test_held_root_messages_read_as_english():
    """A moving held root is refused with "the root is on a rail" / "the root is pinned"."""
    for env_id, kwargs, axis, text in ((
            "sar_gym/CartPendulums-v0", {}, 1, "the root is on a rail"),
            (TWO, {"root": "pinned"}, 0, "the root is pinned")):
        env = gym.make(env_id, **kwargs)
        env.reset(seed=0)
        Q, Qdot, _ = env.unwrapped.state
        Qdot = Qdot.copy()
        Qdot[:, axis] += 1.0  # the whole robot moves along a held axis: on the rods' constraints
        with pytest.raises(ValueError, match=text):
            env.unwrapped.set_state(Q, Qdot)


def _single_and_parallel(**kwargs):
    single = gym.make(TWO, **kwargs)
    par = sar_gym.parallel_env(TWO, **kwargs)
    return single, par


def _run_to_the_end(single, par):
    """Step both faces with zero actions until their episodes end; the last infos."""
    single.reset(seed=0)
    par.reset(seed=0)
    for _ in range(600):
        _, _, term, trunc, info = single.step(np.zeros(2))
        _, _, terms, truncs, _ = par.step({"rod_1": [0.0], "rod_2": [0.0]})
        assert (term, trunc) == (terms["rod_1"], truncs["rod_1"])
        if term or trunc:
            return term, info
    raise AssertionError("the episode did not end")


@pytest.mark.parametrize("kwargs, why", [
    ({"episode_seconds": 0.1}, r"truncated after 5 steps"),
    ({"omega_max": 0.5}, r"terminated \(angular_speed: a link spun faster than omega_max\)"),
])
def test_stepping_after_the_episode_ended_raises_reset_needed_on_both_faces(kwargs, why):
    """After a termination or a truncation the single env and the per-rod env alike raise
    ResetNeeded, saying why the episode ended and to call reset(); the state does not move.
    reset() (or set_state) starts a new episode that steps again."""
    single, par = _single_and_parallel(**kwargs)
    _run_to_the_end(single, par)
    before = single.unwrapped.state
    for step in (lambda: single.step(np.zeros(2)), lambda: single.unwrapped.step(np.zeros(2)),
                 lambda: par.step({"rod_1": [0.0], "rod_2": [0.0]})):
        with pytest.raises(gym.error.ResetNeeded, match=why) as e:
            step()
        assert "call reset()" in str(e.value)
    after = single.unwrapped.state
    assert after.t == before.t
    np.testing.assert_array_equal(after.Q, before.Q)
    single.reset(seed=1)
    single.step(np.zeros(2))
    par.reset(seed=1)
    par.step({"rod_1": [0.0], "rod_2": [0.0]})
    # set_state starts an episode too
    _run_to_the_end(single, par)
    Q, Qdot, _ = single.unwrapped.state
    single.unwrapped.set_state(Q, np.zeros_like(Qdot), 0.0)
    single.step(np.zeros(2))
