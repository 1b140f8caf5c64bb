"""The batch under the faces (:mod:`sar_gym.envs.batch`, :mod:`sar_gym.envs.disturbances`),
driven directly: the action buffer's shapes, the motor rows of joint torques, a refused step
that changes nothing, and the delay line and mass draws of the conditions.
"""

from __future__ import annotations

import numpy as np
import pytest

from sar_gym.envs import tasks
from sar_gym.envs.batch import SARBatch
from sar_gym.envs.disturbances import Disturbances


def _batch(num: int = 2, **kwargs) -> tuple[SARBatch, tasks.EnvConfig]:
    config = tasks.make_config("five_link", **kwargs)
    batch = SARBatch(config, config.spec(), num)
    rng = np.random.default_rng(0)
    sc = config.scenario
    for b in range(num):
        batch.start_episode(b, rng)
        batch.place(b, np.array(sc.Q0), np.array(sc.Qdot0))
    return batch, config


def test_actions_take_the_faces_shapes_and_refuse_others():
    batch, config = _batch()
    shape = config.spec().action_space().shape
    batch.set_actions(np.full((2, *shape), 0.5), (2, *shape))
    np.testing.assert_array_equal(batch.buf.actions, 0.5)
    with pytest.raises(ValueError, match="shape"):
        batch.set_actions(np.zeros((2, shape[0] + 1)), (2, *shape))
    with pytest.raises(ValueError, match="real numbers"):
        batch.set_actions(np.zeros((2, *shape), dtype=complex), (2, *shape))


def test_joint_torque_actions_fill_the_motor_rows_only():
    batch, _ = _batch(action_mode="joint_torque", root="pinned",
                           actuated=[False, True, False, True, True])
    assert batch.buf.actions.shape == (2, 5, 1)  # the step's buffer: a row per rod
    batch.set_actions(np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]), (2, 3))
    np.testing.assert_array_equal(batch.buf.actions[..., 0],
                                  [[0, 1, 0, 2, 3], [0, 4, 0, 5, 6]])


def test_a_refused_step_changes_nothing():
    batch, config = _batch()
    before = batch.state.Q.copy(), batch.state.t.copy()
    shape = (2, *config.spec().action_space().shape)
    batch.set_actions(np.full(shape, np.nan), shape)
    with pytest.raises(ValueError, match="finite"):
        batch.step()
    np.testing.assert_array_equal(batch.state.Q, before[0])
    np.testing.assert_array_equal(batch.state.t, before[1])


def test_the_delay_line_applies_an_action_delay_steps_later():
    config = tasks.make_config("five_link", action_delay=2)
    d = Disturbances(config.conditions, config.spec(), 1, (5, 1))
    chosen = [np.full((1, 5, 1), float(k + 1)) for k in range(4)]
    applied = []
    for a in chosen:
        buf = a.copy()
        d.delay(buf)
        applied.append(buf[0, 0, 0])
    assert applied == [0.0, 0.0, 1.0, 2.0]


def test_masses_are_drawn_in_the_mass_range_from_the_envs_generator():
    config = tasks.make_config("five_link", mass_range=(0.5, 2.0))
    d = Disturbances(config.conditions, config.spec(), 1, (5, 1))
    nominal = np.array(config.scenario.system.masses)
    m1 = d.start(0, np.random.default_rng(7), nominal)
    m2 = d.start(0, np.random.default_rng(7), nominal)
    np.testing.assert_array_equal(m1, m2)  # seeded by the env's generator
    assert np.all(m1 >= 0.5 * nominal) and np.all(m1 <= 2.0 * nominal)
    assert not np.array_equal(m1, nominal)
