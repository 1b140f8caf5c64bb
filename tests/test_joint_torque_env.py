"""action_mode="joint_torque" on the env faces (issue 22): spaces, the motor mask, the forces the
step applies, the faces' agreement, the torque ids and the errors.

The physics of the couples is checked against MuJoCo and minimal coordinates in
tests/test_joint_torques.py; here the env's step is checked against SARSystem.joint_forces, the
public function the kernel's step shares its code with.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sar_gym  # noqa: F401  (registers the ids)
from sar_gym.envs import ENV_IDS, TORQUE_IDS
from sar_gym.envs.tasks import default_torque_max

PLAIN_IDS = [i for i in ENV_IDS if i not in TORQUE_IDS]


def _make(env_id: str, **kw):
    return gym.make(env_id, action_mode="joint_torque", **kw).unwrapped


@pytest.mark.parametrize("env_id", PLAIN_IDS)
@pytest.mark.parametrize("root", ["free", "pinned", "rail"])
def test_every_id_and_root_takes_joint_torques(env_id, root):
    kw = {} if ENV_IDS[env_id].get("tree_seed", 0) is not None else {"tree_seed": 0}
    env = _make(env_id, root=root, **kw)
    system = env.config.scenario.system
    spec = env.sar_spec
    assert spec.actuated_rods == tuple(system.joints.tolist())
    n_joints = system.n_edges - (root == "free")
    assert len(spec.actuated_rods) == n_joints
    assert env.action_space.shape == ((system.dim - 1) * n_joints,)
    assert spec.torque_max == pytest.approx(default_torque_max(env.config.scenario))
    env.reset(seed=1)
    for _ in range(3):
        obs, reward, terminated, _, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        if terminated:
            assert "termination_reason" in info
            break
    env.close()


@pytest.mark.parametrize("mask, rows", [([True, False, True, True, False], [0, 2, 3]),
                                         (None, [0, 1, 2, 3, 4])])
def test_step_forces_are_joint_forces(mask, rows):
    """The step's F (recorded at the end of the period, the action held) is SARSystem.joint_forces
    of torque_max · a on the motors of the mask, zero torque on the others: no gravity
    compensation and no thrust (the pinned root's f_l is the pin's to absorb)."""
    env = _make("sar_gym/FiveLink-v0", root="pinned", actuated=mask)
    env.reset(seed=0)
    system = env.config.scenario.system
    a = np.linspace(-0.9, 0.8, len(rows)).astype(np.float32)
    _, _, _, _, info = env.step(a)
    F, Q = info["forces"], info["node_positions"]
    tau = np.zeros(system.joint_torque_shape)
    tau[rows] = env.sar_spec.torque_max * a.astype(float)
    expected = system.joint_forces(Q, tau)
    np.testing.assert_allclose(F[1:], expected[1:], rtol=1e-12, atol=1e-12)


def test_free_root_forces_sum_to_the_leader_force_only():
    """Internal torques at a free root: the step's forces sum to f_l (zero on Reorient-v0) and,
    in the plane, exert no torque about the origin."""
    env = gym.make("sar_gym/Reorient-v0").unwrapped
    env.reset(seed=3)
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([1.0, -1.0], dtype=np.float32))
    F, Q = info["forces"], info["node_positions"]
    np.testing.assert_allclose(F.sum(0), 0.0, atol=1e-12)
    assert abs(np.sum(Q[:, 0] * F[:, 1] - Q[:, 1] * F[:, 0])) < 1e-12


def test_reorient_keeps_its_centre_of_mass():
    env = gym.make("sar_gym/Reorient-v0").unwrapped
    env.reset(seed=0)
    m = env.config.scenario.system.masses
    rng = np.random.default_rng(0)
    coms = []
    for _ in range(100):
        _, _, term, _, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert not term
        coms.append(m @ info["node_positions"] / m.sum())
    np.testing.assert_allclose(coms, np.broadcast_to(coms[0], np.shape(coms)), atol=1e-10)


def test_faces_agree_on_joint_torques():
    """The single env, the native vector env and SB3VecEnv step the same compiled function."""
    kw = {"action_mode": "joint_torque", "root": "pinned", "actuated": [False, True]}
    single = gym.make("sar_gym/TwoLink-v0", **kw)
    venv = gym.make_vec("sar_gym/TwoLink-v0", 2, vectorization_mode="vector_entry_point", **kw)
    from sar_gym.envs import SB3VecEnv

    sb3 = SB3VecEnv("sar_gym/TwoLink-v0", num_envs=2, seed=5, **kw)
    obs_s, _ = single.reset(seed=5)
    obs_v, _ = venv.reset(seed=[5, 6])
    obs_b = sb3.reset()
    np.testing.assert_array_equal(obs_s, obs_v[0])
    np.testing.assert_array_equal(obs_s, obs_b[0])
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        obs_s, r_s, *_ = single.step(a[0])
        obs_v, r_v, *_ = venv.step(a)
        obs_b, r_b, _, _ = sb3.step(a)
        np.testing.assert_array_equal(obs_s, obs_v[0])
        np.testing.assert_array_equal(obs_s, obs_b[0])
        assert r_s == r_v[0] == r_b[0]
    for e in (single, venv, sb3):
        e.close()


def test_spatial_torques_act_on_the_rods_frame():
    """In space two numbers per motor on the rod's transported frame b_j (observed, as in the
    tangential mode): τ_j = torque_max (a0 P_j b_j + a1 r̂_j × b_j)."""
    env = _make("sar_gym/FiveLink3D-v0", root="pinned")
    obs, _ = env.reset(seed=2)
    spec, system = env.sar_spec, env.config.scenario.system
    assert env.action_space.shape == (10,)
    a = np.zeros(10, dtype=np.float32)
    a[2], a[3] = 0.7, -0.4  # the motor at rod 1's tail
    Q = env._batch.state.Q[0].copy()
    b = spec.obs.field(obs[None], "frame")[0, 1].astype(float)
    env.step(a)
    F0 = env._batch.buf.trace.F[0, 0]  # F at the start of the period
    r = Q[2] - Q[system.tree.parents[2]]  # rod 1: node 2 and its parent
    r_hat = r / np.linalg.norm(r)
    b = b - (b @ r_hat) * r_hat  # the observed frame is float32
    tau = np.zeros(system.joint_torque_shape)
    tau[1] = spec.torque_max * (0.7 * b - 0.4 * np.cross(r_hat, b / np.linalg.norm(b)))
    np.testing.assert_allclose(F0, system.joint_forces(Q, tau), atol=1e-6)


def test_parallel_env_drives_the_motors_and_refuses_actions_without_one():
    pytest.importorskip("pettingzoo")
    from sar_gym.envs.parallel import parallel_env

    penv = parallel_env("sar_gym/FiveLink-v0", action_mode="joint_torque")
    penv.reset(seed=0)
    acts = {a: np.zeros(1, dtype=np.float32) for a in penv.agents}
    acts["rod_2"] = np.ones(1, dtype=np.float32)
    penv.step(acts)
    acts["rod_1"] = np.ones(1, dtype=np.float32)  # the free root's first rod has no motor
    with pytest.raises(ValueError, match="no motor"):
        penv.step(acts)


@pytest.mark.parametrize("kwargs, match", [
    ({"actuated": [True, True, True]}, "one per joint"),
    ({"actuated": [1, 0]}, "bools"),
    ({"actuated": [False, False]}, "no motor"),
    ({"u_max": 2.0}, "torque_max"),
    ({"torque_max": 0.0}, "torque_max"),
    ({"torque_max": float("nan")}, "torque_max"),
    ({"leader_feedforward": "none"}, "feed"),
])
def test_bad_joint_torque_options_name_the_problem(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("sar_gym/TwoLink-v0", action_mode="joint_torque", root="pinned", **kwargs)


def test_joint_torque_options_need_the_mode_and_a_fixed_tree():
    with pytest.raises(ValueError, match="joint_torque"):
        gym.make("sar_gym/TwoLink-v0", actuated=[True])
    with pytest.raises(ValueError, match="joint_torque"):
        gym.make("sar_gym/TwoLink-v0", torque_max=1.0)
    with pytest.raises(ValueError, match="fixed tree"):
        gym.make("sar_gym/RandomTree-v0", action_mode="joint_torque", tree_seed=None)


def test_the_papers_law_refuses_joint_torques():
    from sar_gym.baselines import DecentralizedController

    with pytest.raises(ValueError, match="TorqueMappedController"):
        DecentralizedController(gym.make("sar_gym/SwingUp-v0"))


def test_torque_ids():
    swing = gym.make("sar_gym/SwingUp-v0").unwrapped
    assert swing.sar_spec.root == "pinned" and swing.sar_spec.actuated_rods == (0,)  # pendubot
    assert swing.action_space.shape == (1,)
    sys_s = swing.config.scenario.system
    m, ell = sys_s.masses, sys_s.lengths
    # half the torque that holds the whole arm out from the pin: it must pump energy, not lift
    assert swing.sar_spec.torque_max == pytest.approx(
        0.5 * sys_s.gravity * (m[1] * ell[0] + m[2] * (ell[0] + ell[1])))
    obs, _ = swing.reset(seed=0)
    up = swing.sar_spec.obs.field(obs[None], "desired_direction")[0]
    np.testing.assert_allclose(up, [[0.0, 1.0], [0.0, 1.0]], atol=1e-7)
    # the elbow is passive: a motor mask may put the one motor there instead (Acrobot)
    acrobot = gym.make("sar_gym/SwingUp-v0", actuated=[False, True]).unwrapped
    assert acrobot.sar_spec.actuated_rods == (1,)

    cat = gym.make("sar_gym/Reorient-v0").unwrapped
    system = cat.config.scenario.system
    assert system.gravity == 0.0 and system.root == "free" and system.n_edges == 3
    assert cat.sar_spec.actuated_rods == (1, 2)
    cat.reset(seed=4)
    state = cat._batch.state
    np.testing.assert_array_equal(state.Qdot[0], 0.0)  # random starts at rest: zero momentum


def test_joint_torque_on_an_unactuated_mask_gives_the_passive_joint_no_torque():
    """With the base joint passive (Acrobot's mask on SwingUp) the forces the step applies have
    no couple at the base: the elbow's couple is internal to the tree, so the torque of the
    applied forces about the pin is 0. With the base's motor (the pendubot, SwingUp's default)
    it is the motor's torque."""
    env = gym.make("sar_gym/SwingUp-v0", actuated=[False, True]).unwrapped
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
    F, Q = info["forces"], info["node_positions"]
    assert abs(np.sum(Q[:, 0] * F[:, 1] - Q[:, 1] * F[:, 0])) < 1e-12
    assert np.linalg.norm(F) > 0.1
    pendubot = gym.make("sar_gym/SwingUp-v0").unwrapped
    pendubot.reset(seed=0)
    _, _, _, _, info = pendubot.step(np.array([0.5], dtype=np.float32))
    F, Q = info["forces"], info["node_positions"]
    assert np.sum(Q[:, 0] * F[:, 1] - Q[:, 1] * F[:, 0]) == pytest.approx(
        0.5 * pendubot.sar_spec.torque_max, rel=1e-9)


@pytest.mark.parametrize("env_id", TORQUE_IDS)
def test_the_torque_laws_run_on_noisy_observations(env_id):
    """Under obs_noise the observed directions are off unit length: the laws put each rod back
    on its length (else Theorem 1 refuses the state) and act finitely."""
    from sar_gym.baselines import analytic_controller

    env = gym.make(env_id, obs_noise=0.1)
    law = analytic_controller(env)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        action, _ = law.predict(obs)
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
        obs, *_ = env.step(action)
