"""The falling cat (issue 22, Reorient-v0): sar_gym.shape_cycle's hand-made cycle, simulated
through the compiled kernel, turns the free chain by the target and ends in its start shape; the
turn is a geometric phase (it flips with the loop, equals ∮ a · dα of the L = 0 connection in the
slow limit, and is nothing for one shape angle); internal torques keep the momenta."""

from __future__ import annotations

from itertools import pairwise

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sar_gym  # noqa: F401  (registers the ids)
from sar_gym import SARSystem
from sar_gym.scenarios import REORIENT
from sar_gym.shape_cycle import (
    LOOP_SCALE,
    REORIENT_CYCLE,
    REORIENT_FEEDBACK,
    ShapeCycleController,
    _at_rest,
    _signed_turn,
    net_turn,
    orientation_error,
    shape_angles,
)

TARGET = REORIENT["target"]  # π/2


def chain(n_rods: int = 3) -> SARSystem:
    """The Reorient chain (four 1 kg masses, rods of 0.5 m, g = 0, free), or a shorter one."""
    return SARSystem(list(range(-1, n_rods)), REORIENT["masses"][:n_rods + 1],
                     REORIENT["lengths"][:n_rods], gravity=0.0, dim=2, root="free")


@pytest.fixture(scope="module")
def system() -> SARSystem:
    return chain()


@pytest.fixture(scope="module")
def cycle(system):
    return net_turn(system, ShapeCycleController(system), REORIENT_CYCLE["seconds"])


def test_cycle_turns_by_the_target_and_ends_in_its_start_shape(system, cycle):
    assert system.joints.tolist() == [1, 2]
    assert TARGET <= cycle.turn <= TARGET + np.radians(5)  # measured: +92.0°
    assert cycle.shape_error < np.radians(2)  # measured: 0.48°
    assert cycle.saturation == 0.0 and cycle.peak_torque < REORIENT_CYCLE["torque_max"]


def test_reversing_the_loop_reverses_the_turn(system, cycle):
    back = net_turn(system, ShapeCycleController(system, direction=1), 8.0)
    assert back.turn < 0
    assert back.turn == pytest.approx(-cycle.turn, rel=0.01)  # −91.94° against +92.00°
    assert back.shape_error < np.radians(2)


def _connection(system: SARSystem, alpha: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """a(α) of dθ_0 = a · dα at L = 0: L = I θ̇_0 + Σ_k b_k α̇_k with I = Σ m |x|² and
    b_k = Σ m x × ∂x/∂α_k (rigid rotation plus the shape's own motion), so a = −b / I."""
    m, X = system.masses, _at_rest(system, alpha)
    b = []
    for k in range(len(alpha)):
        dX = (_at_rest(system, alpha + eps * np.eye(len(alpha))[k])
              - _at_rest(system, alpha - eps * np.eye(len(alpha))[k])) / (2 * eps)
        b.append(m @ (X[:, 0] * dX[:, 1] - X[:, 1] * dX[:, 0]))
    return -np.array(b) / (m @ np.sum(X * X, axis=1))


def test_slow_turn_is_the_loops_geometric_phase(system):
    """One loop, four times slower than in the cycle: the simulated turn approaches
    ∮ a · dα along the reference path (the moves to and from the loop retrace and cancel)."""
    ctrl = ShapeCycleController(system, cycles=1, seconds=32.0, transfer=2.0)
    path = np.array([ctrl.desired(t)[0] for t in np.linspace(0.0, 32.0, 1201)])
    phase = sum(_connection(system, 0.5 * (p + q)) @ (q - p) for p, q in pairwise(path))
    run = net_turn(system, ctrl, 32.0)
    assert np.degrees(phase) == pytest.approx(27.78, abs=0.02)
    assert run.turn == pytest.approx(phase, rel=2e-3)  # measured: 27.80° against 27.78°


def test_one_shape_angle_turns_nothing():
    """Two rods: one joint, a one-dimensional shape space; three strokes of α_1 and back."""
    two = chain(2)
    ctrl = ShapeCycleController(two, start=None, center=(1.0,), amplitude=(1.0,), cycles=3,
                                seconds=8.0, transfer=0.0)
    run = net_turn(two, ctrl, 10.0)
    assert run.shape_error < 1e-9
    assert abs(run.turn) < 1e-6  # measured: 5e-16


def test_moving_alpha_1_alone_turns_only_by_the_tracking_error(system, cycle):
    """Three rods, α_2 held by its PD while α_1 strokes: the loop closes only through α_2's
    tracking error, whose area (and turn) vanishes as the strokes slow down."""
    turns = []
    for seconds in (8.0, 16.0):
        ctrl = ShapeCycleController(system, start=None, center=(1.0, 1.0), amplitude=(1.0, 0.0),
                                    cycles=3, seconds=seconds, transfer=0.0)
        run = net_turn(system, ctrl, seconds + 2.0)
        assert run.shape_error < 1e-6
        turns.append(abs(run.turn))
    assert turns[0] < 0.005 * cycle.turn  # measured: 2.8e-3 rad against 1.6 rad
    assert turns[1] < turns[0] / 8  # measured: 12x smaller


def test_momenta_over_the_run(system, cycle):
    """The centre of mass and the linear momentum are kept exactly by RK4 (linear invariants);
    the angular momentum L, quadratic, RK4 keeps only to O(h⁴), and the kernel restores it after
    every substep (integrate.hpp's momentum_projection), so it holds to rounding at the env's own
    step as at a fine one, and the projection's rotation changes the turn by no more than the
    step's truncation error."""
    assert cycle.com_drift < 1e-10 and cycle.linear_momentum < 1e-10  # measured: 5e-15
    assert cycle.angular_momentum < 1e-10 * cycle.angular_momentum_scale  # 1e-15 (8.5e-8 unkept)
    fine = net_turn(system, ShapeCycleController(system), 8.0, substeps=16)
    assert fine.angular_momentum < 1e-10 * fine.angular_momentum_scale
    assert fine.turn == pytest.approx(cycle.turn, abs=1e-5)


@settings(max_examples=30, deadline=None)
@given(alpha=st.lists(st.floats(-2.5, 2.5), min_size=2, max_size=2),
       theta=st.floats(-np.pi, np.pi),
       rates=st.lists(st.floats(-5, 5), min_size=3, max_size=3),
       tau=st.lists(st.floats(-10, 10), min_size=2, max_size=2))
def test_internal_torques_keep_the_momenta(system, alpha, theta, rates, tau):
    """Theorem 1 under joint torques (SARSystem.joint_forces): Σ m q̈ = 0 and
    dL/dt = Σ m (q − c) × q̈ = 0 to 1e-10 relative, at any shape and rates."""
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    Q = _at_rest(system, np.array(alpha)) @ R.T
    Qe = system.edge_coordinates(Q)
    Qdot = system.tree.nodes_from_edges(np.array(rates)[:, None] * Qe @ np.array([[0, 1],
                                                                                 [-1, 0]]))
    Qdot -= system.masses @ Qdot / system.total_mass
    F = system.joint_forces(Q, tau)
    Qddot, _ = system.accelerations(Q, Qdot, F)
    m = system.masses
    # the floor: a norm squares its entries, so below 1e-154 N m the scale underflows to 0
    scale = m @ (np.linalg.norm(Qddot, axis=1) * (1 + np.linalg.norm(Q, axis=1))) + 1e-290
    assert np.linalg.norm(m @ Qddot) <= 1e-10 * scale
    assert abs(m @ (Q[:, 0] * Qddot[:, 1] - Q[:, 1] * Qddot[:, 0])) <= 1e-10 * scale


def test_controller_tracks_its_reference(system):
    ctrl = ShapeCycleController(system)
    a0, a0_dot = ctrl.desired(0.0)
    np.testing.assert_allclose(a0, REORIENT_CYCLE["start"])
    np.testing.assert_allclose(a0_dot, 0.0, atol=1e-12)
    np.testing.assert_allclose(ctrl.desired(ctrl.seconds + 1.0)[0], REORIENT_CYCLE["start"])
    Q = _at_rest(system, a0)
    np.testing.assert_allclose(shape_angles(system, system.edge_coordinates(Q),
                                            np.zeros((3, 2)))[0], a0, atol=1e-12)
    t = 3.1  # on the loop: the PD's torque, τ = k_p (α_d − α) at rest
    tau = ctrl.torques(system.edge_coordinates(Q), np.zeros((3, 2)), t)
    a_d, a_d_dot = ctrl.desired(t)
    np.testing.assert_allclose(tau, np.clip(ctrl.kp * (a_d - a0) + ctrl.kd * a_d_dot, -8, 8))


def test_env_face_turns_the_same(cycle):
    """predict on Reorient-v0's observations (every joint actuated, this torque_max) turns the
    env's chain as net_turn turns it: one kernel, float32 actions."""
    env = gym.make("sar_gym/Reorient-v0", torque_max=REORIENT_CYCLE["torque_max"])
    system = env.unwrapped.config.scenario.system
    ctrl = ShapeCycleController(system)
    obs, info = env.reset(seed=0, options={"initial_state": "paper"})
    m, X0 = system.masses, info["node_positions"] - system.masses @ info["node_positions"] / 4
    turn = prev = 0.0
    for k in range(400):
        action, _ = ctrl.predict(obs, episode_start=k == 0)
        obs, _, terminated, _, info = env.step(action)
        assert not terminated
        X = info["node_positions"] - m @ info["node_positions"] / m.sum()
        now = np.arctan2(m @ (X0[:, 0] * X[:, 1] - X0[:, 1] * X[:, 0]), m @ np.sum(X0 * X, 1))
        turn, prev = turn + np.angle(np.exp(1j * (now - prev))), now
    env.close()
    assert turn == pytest.approx(cycle.turn, abs=1e-6)


@pytest.mark.parametrize("kwargs, match", [
    ({"amplitude": (1.0,)}, "amplitude must be 2"),
    ({"start": (0.0, 0.0, 0.0)}, "start must be 2"),
    ({"direction": 0}, "direction"),
    ({"cycles": 1.5}, "cycles"),
    ({"seconds": 1.0, "transfer": 0.75}, "seconds must exceed"),
    ({"torque_max": 0.0}, "torque_max"),
    ({"kp": -1.0}, "kp"),
    ({"feedback": -1.0}, "feedback"),
    ({"feedback": float("nan")}, "feedback"),
])
def test_bad_arguments_are_named(system, kwargs, match):
    with pytest.raises(ValueError, match=match):
        ShapeCycleController(system, **kwargs)


def test_bad_system_and_observation(system):
    with pytest.raises(ValueError, match="planar"):
        ShapeCycleController(SARSystem([-1, 0, 1, 2], np.ones(4), np.ones(3), dim=3))
    with pytest.raises(ValueError, match="controller's system"):
        net_turn(chain(), ShapeCycleController(system), 1.0)
    with pytest.raises(ValueError, match="observation must have shape"):
        ShapeCycleController(system).predict(np.zeros(7))


def test_the_cycle_is_an_analytic_policy_of_reorient_only():
    """Reorient's studies and comparisons include the cycle (a time-varying law) among the
    analytic policies; a task or a motor set it was not made for does not."""
    from agents.evaluation.policies import analytic_names, analytic_policies

    assert "shape_cycle" in analytic_names(gym.make("sar_gym/Reorient-v0")).extra
    assert "shape_cycle" not in analytic_names(
        gym.make("sar_gym/Reorient-v0", actuated=[True, False])).extra
    assert "shape_cycle" not in analytic_names(gym.make("sar_gym/SwingUp-v0")).extra
    policies = analytic_policies(gym.make("sar_gym/Reorient-v0"), {"kc": 640.0, "kv": 80.0})
    assert isinstance(policies["shape_cycle"], ShapeCycleController)
    assert policies["shape_cycle"].feedback == 0.0
    assert policies["shape_cycle_feedback"].feedback == REORIENT_FEEDBACK
    needs_tuning = analytic_names(gym.make("sar_gym/Reorient-v0")).needs_tuning
    assert "shape_cycle" not in needs_tuning and "shape_cycle_feedback" not in needs_tuning


def test_run_episodes_restarts_the_cycles_clock():
    """run_episodes passes episode_start, so a second run of the same episodes with the same
    cycle object is the first again, not the cycle's continuation (its clock restarts)."""
    from agents.evaluation.episodes import make_eval_env, run_episodes
    from agents.evaluation.policies import shape_cycle_policy

    env = make_eval_env("sar_gym/Reorient-v0", 3)
    cycle = shape_cycle_policy(env)
    first = run_episodes(env, cycle, 7).metrics["final_edge_error"]
    again = run_episodes(env, cycle, 7).metrics["final_edge_error"]
    np.testing.assert_array_equal(first, again)
    assert np.all(first < 0.25)  # it turns each of them most of the way (idle: 90° off, ~0.7 m)


# -- the closed loop ------------------------------------------------------------------------------

def _final_turn_errors(system, ctrl, seeds):
    """The signed final turn error per episode of Reorient-v0 (random starts) under ``ctrl``,
    the mass-weighted best rotation from the reference's nodes onto the env's final nodes (whose
    size is orientation_error's), and the predicted error ê at t = 0 of each."""
    env = gym.make("sar_gym/Reorient-v0")
    final, predicted = [], []
    for s in seeds:
        obs, info = env.reset(seed=s)
        layout, ell = ctrl.layout, system.lengths[:, None]
        predicted.append(ctrl.predicted_error(layout.field(obs, "direction") * ell,
                                              layout.field(obs, "desired_direction") * ell, 0.0))
        for k in range(env.spec.max_episode_steps):
            action, _ = ctrl.predict(obs, episode_start=k == 0)
            obs, _, terminated, _, info = env.step(action)
            assert not terminated
        Q_d = system.tree.nodes_from_edges(layout.field(obs, "desired_direction") * ell)
        final.append(_signed_turn(system, Q_d, info["node_positions"]))
        assert abs(final[-1]) == pytest.approx(orientation_error(system, info["node_positions"],
                                                                 Q_d))
    env.close()
    return np.array(final), np.array(predicted)


def test_the_open_loop_ends_where_its_start_predicts(system):
    """With L = 0 the open loop turns every start as it turns the task's own: its final
    orientation error is the predicted error ê(0), the start's rotation off the nominal run plus
    the nominal's miss (+2°), to the fraction that the random start's other shape changes the
    phase (measured on the 30 held-out episodes: 0.07° rms, at most 0.26°, against an 8.2°
    spread)."""
    ctrl = ShapeCycleController(system)
    final, predicted = _final_turn_errors(system, ctrl, range(3000, 3010))
    assert np.all(np.abs(final - predicted) < np.radians(0.5))
    assert np.std(predicted) > np.radians(3)  # the starts do differ (else the test is empty)
    assert ctrl.open_loop_turn() == pytest.approx(np.radians(92), abs=np.radians(0.5))


def test_the_closed_loop_steers_every_start_onto_the_target(system):
    """feedback = REORIENT_FEEDBACK scales the loop by the turn error it would end with: on
    random starts of Reorient-v0 it ends on the target within 0.01° (measured on the held-out
    episodes: final edge error at most 0.06 mm), where the open loop misses by several degrees."""
    ctrl = ShapeCycleController(system, feedback=REORIENT_FEEDBACK)
    final, predicted = _final_turn_errors(system, ctrl, range(3000, 3010))
    assert np.max(np.abs(predicted)) > np.radians(3)  # starts the open loop misses by degrees
    assert np.all(np.abs(final) < np.radians(0.01))


def test_the_closed_loop_needs_the_reference_and_bounds_its_loop(system):
    ctrl = ShapeCycleController(system, feedback=2.0)
    Qe = system.edge_coordinates(_at_rest(system, np.array(REORIENT_CYCLE["start"])))
    with pytest.raises(ValueError, match="Qe_desired"):
        ctrl.torques(Qe, np.zeros((3, 2)), 1.0)
    t = 0.5 * (ctrl.transfer + ctrl.seconds - ctrl.transfer)  # mid-loop: the window is 1
    a_open, _ = ctrl.desired(t)
    for e, rho in ((0.1, 1 - 2.0 * 0.1), (10.0, LOOP_SCALE[0]), (-10.0, LOOP_SCALE[1])):
        a_d, _ = ctrl.desired(t, e)  # the turn is +: an overshoot (e > 0) shrinks the loop
        np.testing.assert_allclose(a_d - ctrl.center, rho * (a_open - ctrl.center), atol=1e-12)
    # at the loop's ends the window closes: the moves join it unchanged
    np.testing.assert_allclose(ctrl.desired(ctrl.transfer, 0.3)[0], ctrl.desired(ctrl.transfer)[0])
    # without feedback, torques ignore a reference
    free = ShapeCycleController(system)
    np.testing.assert_array_equal(free.torques(Qe, np.zeros((3, 2)), 1.0, Qe),
                                  free.torques(Qe, np.zeros((3, 2)), 1.0))


@pytest.mark.parametrize("direction", [-1, 1])
def test_the_closed_loop_steers_either_turn_to_a_reference(system, direction):
    """Either way round (the turn +92° or −92°) and to a reference 4° short of or past the open
    loop's end, the closed loop lands on it: the sign of the correction follows the turn's."""
    from sar_gym.shape_cycle import _rollout

    ctrl = ShapeCycleController(system, direction=direction, feedback=REORIENT_FEEDBACK)
    nominal = ctrl.nominal()
    assert np.sign(ctrl.open_loop_turn()) == -direction
    for miss in (np.radians(4), -np.radians(4)):
        c, s = np.cos(miss), np.sin(miss)
        Q_d = nominal[-1] @ np.array([[c, s], [-s, c]])  # the open loop's end turned by miss
        Qe_desired = system.edge_coordinates(Q_d)
        assert _signed_turn(system, Q_d, nominal[-1]) == pytest.approx(-miss)
        steps = round((ctrl.seconds + 1.0) / ctrl.dt)
        for _, Q, _, _ in _rollout(system, ctrl, steps, ctrl.dt, 2, Qe_desired):
            end = Q.copy()  # _rollout reuses its buffers
        assert orientation_error(system, end, Q_d) < np.radians(0.05)


def test_the_closed_loop_refuses_a_loop_that_turns_nothing(system):
    """With no loop to scale (cycles = 0) feedback could not act: it says so, not silently."""
    ctrl = ShapeCycleController(system, cycles=0, feedback=REORIENT_FEEDBACK)
    Qe = system.edge_coordinates(_at_rest(system, np.array(REORIENT_CYCLE["start"])))
    with pytest.raises(ValueError, match="turns the body"):
        ctrl.torques(Qe, np.zeros((3, 2)), 1.0, Qe)


def test_the_nominal_run_takes_the_envs_substeps(system):
    """The nominal run integrates as the env it predicts does: 2 RK4 steps at Reorient's
    0.02 s, default_substeps at another period, and an explicit count as given."""
    from agents.evaluation.policies import shape_cycle_policy
    from sar_gym.envs.tasks import default_substeps

    env = gym.make("sar_gym/Reorient-v0")
    assert shape_cycle_policy(env).substeps == env.unwrapped.config.substeps == 2
    assert ShapeCycleController(system, dt=0.05).substeps == default_substeps(0.05, 3)
    assert ShapeCycleController(system, substeps=7).substeps == 7
    with pytest.raises(ValueError, match="substeps"):
        ShapeCycleController(system, substeps=0)


def test_the_closed_loop_does_not_fold_the_chain_onto_itself():
    """The loop's scale is capped (LOOP_SCALE) so that a start the loop must enlarge for does not
    fold the chain: on 30 random starts of Reorient-v0 no two rods (as segments) come within
    4 cm (measured: 53 mm on the validation starts, 54 mm on the held-out; the open loop 233 mm;
    a cap of 1.75 let them within 2 mm), and the turn is still reached."""
    from agents.evaluation.episodes import make_eval_env, run_episodes
    from agents.evaluation.policies import shape_cycle_policy

    env = make_eval_env("sar_gym/Reorient-v0", 30, {"collisions": "cost", "rod_radius": 0.0})
    m = run_episodes(env, shape_cycle_policy(env, REORIENT_FEEDBACK), 900_000).metrics
    assert np.min(m["min_clearance"]) > 0.04
    assert np.max(m["final_edge_error"]) < 1e-4
