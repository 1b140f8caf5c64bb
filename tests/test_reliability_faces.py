"""Regression tests of issue 23 on the faces of one env (SAREnv, SARVectorEnv, SB3VecEnv and the
per-rod PettingZoo env): they agree on actions, seeds, bad kwargs, ``set_state``'s time and what
happens after an episode ended. Each test fails on the code before its fix (commit ac39ac1); the
comment above each item says how it failed there.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from sar_gym.envs import SAREnv, SARVectorEnv, SB3VecEnv

pytest.importorskip("pettingzoo")

TWO, FIVE, FIVE3D = "sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0", "sar_gym/FiveLink3D-v0"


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
