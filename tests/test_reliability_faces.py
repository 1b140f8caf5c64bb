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
