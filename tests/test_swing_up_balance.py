"""Why SwingUp-v0's one motor sits at the base (the pendubot) and not at the elbow (Acrobot).

At the task's torque limit, half the torque that holds the arm (or, at the elbow, the forearm)
out, the linearised balance at the top (a discrete LQR on the env's own step, clipped to the
action bounds) catches every start within 0.1 rad of upright with the base's motor, and with the
elbow's only those within about 0.02 rad (2 of 10 within 0.1 rad, measured): Acrobot's upright
is a far smaller target for the swing-up to hit (sar_gym/scenarios.py, SWING_UP).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

import sar_gym  # noqa: F401  (registers the ids)

UP = np.array([np.pi / 2, np.pi / 2, 0.0, 0.0])  # rod angles and rates: both rods straight up


def _nodes(env, x):
    """Node positions and velocities of rod angles (θ1, θ2) and rates (ω1, ω2), pin at 0."""
    ell = env.config.scenario.system.lengths
    r = ell[:, None] * np.stack([np.cos(x[:2]), np.sin(x[:2])], axis=1)
    v = (ell * x[2:])[:, None] * np.stack([-np.sin(x[:2]), np.cos(x[:2])], axis=1)
    zero = np.zeros((1, 2))
    return np.vstack([zero, np.cumsum(r, axis=0)]), np.vstack([zero, np.cumsum(v, axis=0)])


def _angles(env):
    Q, Qdot = env.state.Q, env.state.Qdot
    r, v = np.diff(Q, axis=0), np.diff(Qdot, axis=0)
    theta = np.arctan2(r[:, 1], r[:, 0])
    omega = (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]) / np.sum(r * r, axis=1)
    return np.r_[theta, omega]


def _step(env, x, a):
    env.set_state(*_nodes(env, x))
    env.step(np.array([a], dtype=np.float32))
    return _angles(env)


def _caught(actuated, amplitude, starts=10, steps=250):
    """How many of ``starts`` random starts within ``amplitude`` rad (3x that in rad/s) of
    upright the clipped LQR brings back to within 0.01 of it."""
    env = gym.make("sar_gym/SwingUp-v0", actuated=actuated).unwrapped
    env.reset(seed=0)
    eps = 1e-6
    A = np.column_stack([(_step(env, UP + eps * e, 0) - _step(env, UP - eps * e, 0)) / (2 * eps)
                         for e in np.eye(4)])
    B = ((_step(env, UP, eps) - _step(env, UP, -eps)) / (2 * eps))[:, None]
    R = np.eye(1)
    P = scipy.linalg.solve_discrete_are(A, B, np.diag([10.0, 10.0, 1.0, 1.0]), R)
    K = np.linalg.solve(B.T @ P @ B + R, B.T @ P @ A)
    rng = np.random.default_rng(0)
    caught = 0
    for _ in range(starts):
        x = UP + amplitude * rng.uniform(-1, 1, 4) * np.array([1, 1, 3, 3])
        env.set_state(*_nodes(env, x))
        for _ in range(steps):
            d = _angles(env) - UP
            d[:2] = (d[:2] + np.pi) % (2 * np.pi) - np.pi
            _, _, terminated, _, _ = env.step(np.clip(-K @ d, -1, 1).astype(np.float32))
            if terminated:
                break
        d = _angles(env) - UP
        d[:2] = (d[:2] + np.pi) % (2 * np.pi) - np.pi
        caught += bool(not terminated and np.abs(d).max() < 0.01)
    return caught


@pytest.mark.parametrize(("actuated", "amplitude", "least", "most"), [
    ([True, False], 0.1, 10, 10),  # the pendubot (SwingUp's default) catches them all
    ([False, True], 0.02, 10, 10),  # Acrobot only the nearest
    ([False, True], 0.1, 0, 5),
])
def test_the_pendubots_upright_is_easier_to_catch_than_acrobots(actuated, amplitude, least, most):
    assert least <= _caught(actuated, amplitude) <= most
