"""The compiled kernel's bindings (sar_gym._core): a wrong record is a clear ValueError, never a
read of the wrong memory, and a bound step keeps its records alive (issue 24)."""

from __future__ import annotations

import gc

import gymnasium as gym
import numpy as np
import pytest

import sar_gym
from sar_gym import kernel
from sar_gym.envs import step as S
from sar_gym.model import Trace


@pytest.fixture
def two_link():
    system = sar_gym.scenarios.two_link().system
    Q = np.array(sar_gym.scenarios.two_link().Q0, dtype=float)[None].copy()
    return system, Q


def test_accelerations_refuse_wrong_outputs(two_link):
    system, Q = two_link
    n, d = Q.shape[1:]
    Qdot, F = np.zeros_like(Q), np.zeros_like(Q)
    lam, status = np.empty((1, n - 1)), np.empty(1, dtype=np.int64)
    with pytest.raises(ValueError, match="Qddot must have dtype float64"):
        kernel.accelerations(system.model, Q, Qdot, F, np.empty(Q.shape, np.float32), lam, status)
    with pytest.raises(ValueError, match="C-contiguous"):
        kernel.accelerations(system.model, Q, Qdot, F, np.empty((1, d, n)).transpose(0, 2, 1),
                             lam, status)
    with pytest.raises(ValueError, match="status must have dtype int64"):
        kernel.accelerations(system.model, Q, Qdot, F, np.empty_like(Q), lam, np.empty(1))
    with pytest.raises(ValueError, match="lam must have shape"):
        kernel.accelerations(system.model, Q, Qdot, F, np.empty_like(Q), np.empty((1, n)), status)
    ro = np.empty_like(Q)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="writeable"):
        kernel.accelerations(system.model, Q, Qdot, F, ro, lam, status)
    Qddot = np.empty_like(Q)
    kernel.accelerations(system.model, Q.T.copy().T, Qdot, F, Qddot, lam, status)  # inputs: any
    assert status[0] == kernel.OK


def test_integrate_refuses_short_samples(two_link):
    system, Q = two_link
    n, d = Q.shape[1:]
    inputs = sar_gym.model.edge_inputs(sar_gym.model.PROJECTED, n - 1, d, batch=(1,))
    exo = sar_gym.model.exogenous(np.zeros((1, 3, d)), n)  # one step's samples
    trace = Trace(*(np.zeros((1, 2, n, d)) for _ in range(3)), np.zeros((1, 2, n - 1)))
    status = np.zeros(1, dtype=np.int64)
    with pytest.raises(ValueError, match="f_l must hold 5 stage samples"):
        kernel.integrate(system.model, system.model, inputs, exo, Q, np.zeros_like(Q), 1e-3, 2, 1,
                         trace, status)
    kernel.integrate(system.model, system.model, inputs, exo, Q, np.zeros_like(Q), 1e-3, 1, 1,
                     trace, status)
    assert status[0] == kernel.OK


def test_bound_step_keeps_its_records_and_checks_them():
    env = gym.make("sar_gym/FiveLink-v0").unwrapped
    env.reset(seed=0)
    batch = env._batch
    records = batch._records()
    step = kernel.bind(S.step_batch, *records)
    del records
    gc.collect()
    assert step(0, 1) is True
    bad = batch.state._replace(t=np.zeros(2))
    with pytest.raises(ValueError, match=r"State.t must have shape \(1, \)"):
        kernel.bind(S.step_batch, batch.plant, batch.ctrl, batch.params, batch.shape,
                    batch.forces, bad, batch.out, batch.buf)
    with pytest.raises(ValueError, match="lo <= hi"):
        step(0, 2)
