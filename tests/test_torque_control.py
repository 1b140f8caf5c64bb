"""The joint-torque baselines (sar_gym/torque_control.py, issue 22 item 3).

ComputedTorqueController is checked against the hand-written minimal-coordinates models of
sar_gym.minimal_coordinates (the pinned double pendulum and the cart with two pendulums), where a
joint torque enters through its virtual work alone; TorqueMappedController through the least-
squares properties of its projection (zero residual where the law's accelerations are reachable,
a residual orthogonal to every reachable direction everywhere). The paper's law u_j is written out
here in numpy, independently of the kernel's.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sar_gym import minimal_coordinates as mc
from sar_gym.dynamics import SARSystem
from sar_gym.envs import SARVectorEnv
from sar_gym.envs.spec import ObsLayout
from sar_gym.torque_control import ComputedTorqueController, TorqueMappedController

KC, KV = 10.0, 7.0


def paper_u(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot, kc=KC, kv=KV):
    """u_j = P_j(−k_c (r − r_d) − k_v (ṙ − ṙ_d) + r̈_d), P_j = I − r rᵀ/|r|²."""
    v = -kc * (Qe - Rd) - kv * (Qe_dot - Rd_dot) + Rd_ddot
    return v - Qe * (np.sum(Qe * v, -1) / np.sum(Qe**2, -1))[..., None]


def cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def rods_state(rng, lengths, dim, batch=1, speed=2.0):
    """Random (Q_e, Q̇_e) on the rods' constraints, and random desired R_d, Ṙ_d, R̈_d."""
    ne = len(lengths)
    r = rng.normal(size=(batch, ne, dim))
    r *= (lengths / np.linalg.norm(r, axis=-1))[..., None]
    v = speed * rng.normal(size=(batch, ne, dim))
    v -= r * (np.sum(r * v, -1) / np.sum(r * r, -1))[..., None]
    return r, v, rng.normal(size=r.shape), rng.normal(size=r.shape), 5 * rng.normal(size=r.shape)


# -- the pinned double pendulum ------------------------------------------------------------------
def double_pendulum_nodes(th, w, l1, l2):
    """Q, Q̇ (3, 2) of the absolute rod angles from straight down (counter-clockwise positive)."""
    s, c = np.sin(th), np.cos(th)
    r = np.stack([[l1 * s[0], -l1 * c[0]], [l2 * s[1], -l2 * c[1]]])
    rd = np.stack([[l1 * c[0] * w[0], l1 * s[0] * w[0]], [l2 * c[1] * w[1], l2 * s[1] * w[1]]])
    Q = np.array([[0.0, 0.0], r[0], r[0] + r[1]])
    Qdot = np.array([[0.0, 0.0], rd[0], rd[0] + rd[1]])
    return Q, Qdot


def double_pendulum_mass_matrix(th, m1, m2, l1, l2):
    """M(θ) of the textbook double pendulum: T = ½ θ̇ᵀ M θ̇."""
    c = np.cos(th[0] - th[1])
    return np.array([[(m1 + m2) * l1**2, m2 * l1 * l2 * c], [m2 * l1 * l2 * c, m2 * l2**2]])


@pytest.mark.parametrize("seed", range(6))
def test_computed_torque_on_the_double_pendulum_matches_minimal_coordinates(seed):
    rng = np.random.default_rng(seed)
    m0, m1, m2 = rng.uniform(0.2, 2.0, 3)
    l1, l2 = rng.uniform(0.3, 1.5, 2)
    g = 9.81
    sys_ = SARSystem([-1, 0, 1], [m0, m1, m2], [l1, l2], gravity=g, root="pinned")
    th, w = rng.uniform(-np.pi, np.pi, 2), rng.normal(scale=2.0, size=2)
    Q, Qdot = double_pendulum_nodes(th, w, l1, l2)
    # the hand M is the kinetic energy's: ½ θ̇ᵀ M θ̇ = ½ Σ m |q̇|²
    M = double_pendulum_mass_matrix(th, m1, m2, l1, l2)
    assert 0.5 * w @ M @ w == pytest.approx(0.5 * (m1 * Qdot[1] @ Qdot[1]
                                                   + m2 * Qdot[2] @ Qdot[2]), rel=1e-12)
    Qe, Qe_dot = sys_.edge_coordinates(Q)[None], sys_.edge_coordinates(Qdot)[None]
    Rd, Rd_dot, Rd_ddot = (rng.normal(size=Qe.shape) for _ in range(3))
    ct = ComputedTorqueController.from_system(sys_, KC, KV)
    tau = ct.torques(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)[0]
    # virtual work: motor 0 (ground → rod 0) does τ0 dθ1, motor 1 (rod 0 → rod 1) τ1 (dθ2 − dθ1)
    tau_gen = np.array([tau[0] - tau[1], tau[1]])
    # ... which is Jᵀ F of the kernel's couples (J: the node positions' Jacobian in θ)
    F = sys_.joint_forces(Q, tau)
    d1, d2 = l1 * np.array([np.cos(th[0]), np.sin(th[0])]), l2 * np.array([np.cos(th[1]),
                                                                            np.sin(th[1])])
    np.testing.assert_allclose([(F[1] + F[2]) @ d1, F[2] @ d2], tau_gen,
                               atol=1e-12 * (1 + np.abs(tau).max()))
    theta_ddot = (mc.double_pendulum_accelerations(th, w, m1, m2, l1, l2, g)
                  + np.linalg.solve(M, tau_gen))
    u = paper_u(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)[0]
    desired = cross2(Qe[0], u) / np.array([l1, l2]) ** 2  # θ̈_j = r_j × r̈_j / ℓ_j², r̈ ∥ r aside
    np.testing.assert_allclose(theta_ddot, desired, rtol=1e-9, atol=1e-9)


# -- the cart with two pendulums -----------------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_computed_torque_on_the_cart_matches_minimal_coordinates(seed):
    rng = np.random.default_rng(100 + seed)
    masses = rng.uniform(0.2, 2.0, 3)
    lengths = rng.uniform(0.3, 1.5, 2)
    g = 9.81
    sys_ = SARSystem([-1, 0, 0], masses, lengths, gravity=g, root="rail")
    q = np.r_[rng.normal(), rng.uniform(-np.pi, np.pi, 2)]
    qdot = rng.normal(scale=2.0, size=3)  # the cart moves: the controller is not told how fast
    Q, Qdot = mc.cart_pendulums_nodes(q, qdot, lengths)
    Qe, Qe_dot = sys_.edge_coordinates(Q)[None], sys_.edge_coordinates(Qdot)[None]
    Rd, Rd_dot, Rd_ddot = (rng.normal(size=Qe.shape) for _ in range(3))
    ct = ComputedTorqueController.from_system(sys_, KC, KV)
    tau = ct.torques(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)[0]
    # a motor between the cart's base and rod k turns rod k only (the cart body cannot rotate)
    # and pushes the cart along the rail not at all: τ_gen = (0, τ0, τ1); the kernel's couples
    # agree through the hand-written Jᵀ F
    tau_gen = np.r_[0.0, tau]
    np.testing.assert_allclose(
        mc.cart_pendulums_generalized_forces(q, sys_.joint_forces(Q, tau), lengths), tau_gen,
        atol=1e-12 * (1 + np.abs(tau).max()))
    qddot = mc.cart_pendulums_accelerations(q, qdot, masses, lengths, g, tau_gen)
    u = paper_u(Qe, Qe_dot, Rd, Rd_dot, Rd_ddot)[0]
    np.testing.assert_allclose(qddot[1:], cross2(Qe[0], u) / lengths**2, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("root", ["rail", "pinned", "free"])
def test_theorem_1_sees_only_the_edge_coordinates(root):
    """What lets the controllers rebuild Q with node 0 at the origin and at rest: shifting every
    node, and on a rail or a free root moving every node with the root along its free axes,
    leaves Q̈ unchanged."""
    rng = np.random.default_rng(7)
    sys_ = SARSystem([-1, 0, 0, 1], rng.uniform(0.2, 2, 4), rng.uniform(0.3, 1.5, 3), root=root)
    Qe, Qe_dot, *_ = rods_state(rng, sys_.lengths, 2)
    Q, Qdot = sys_.tree.nodes_from_edges(Qe[0]), sys_.tree.nodes_from_edges(Qe_dot[0])
    F = rng.normal(size=Q.shape)
    shift = rng.normal(size=2)
    v0 = rng.normal(size=2) * sys_.free_axes
    assert root == "pinned" or np.any(v0 != 0)
    a0 = sys_.accelerations(Q, Qdot, F)[0]
    a1 = sys_.accelerations(Q + shift, Qdot + v0, F)[0]
    np.testing.assert_allclose(a1, a0, rtol=0, atol=1e-12 * np.abs(a0).max())


def test_computed_torque_refuses_a_free_root():
    sys_ = SARSystem([-1, 0, 1], [1.0, 1.0, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="'free'"):
        ComputedTorqueController.from_system(sys_, KC, KV)
    TorqueMappedController.from_system(sys_, KC, KV)  # the mapped law takes any root


# -- the mapped law ------------------------------------------------------------------------------
def weighted_residual(tm, args):
    """(τ, the M^{1/2}-weighted residual of the accelerations, the law's in the same norm)."""
    tau, acc, acc_law = tm.solve(*args)
    w = np.sqrt(tm.system.masses)[None, :, None]
    return tau, (acc - acc_law) * w, (acc_law - tm.affine_map(*args[:2])[0]) * w


@pytest.mark.parametrize("dim", [2, 3])
def test_mapped_law_is_exact_on_a_fully_actuated_pinned_tree(dim):
    rng = np.random.default_rng(dim)
    sys_ = SARSystem([-1, 0, 1, 1, 3], rng.uniform(0.2, 2, 5), rng.uniform(0.3, 1.5, 4),
                     dim=dim, root="pinned")
    args = rods_state(rng, sys_.lengths, dim, batch=3)
    tm = TorqueMappedController.from_system(sys_, KC, KV)
    _, res, law = weighted_residual(tm, args)
    assert np.abs(res).max() <= 1e-9 * np.abs(law).max()
    # Every rigid motion of a pinned tree is reachable with a motor on every joint, so the
    # accelerations are the law's ones; at rest the law's rods do not couple (λ = 0 when the
    # gravity is compensated and nothing moves), and the law is then computed torque itself.
    ct = ComputedTorqueController.from_system(sys_, KC, KV)
    at_rest = (args[0], 0 * args[1], *args[2:])
    np.testing.assert_allclose(tm.torques(*at_rest), ct.torques(*at_rest), rtol=1e-9,
                               atol=1e-9 * np.abs(ct.torques(*at_rest)).max())
    # in motion the law's rods are coupled through the tensions (the residual field X_j of
    # Section IV) and the mapped law keeps that coupling, which computed torque cancels
    assert np.abs(tm.torques(*args) - ct.torques(*args)).max() > 1e-3


def test_mapped_law_leaves_a_residual_with_a_passive_joint():
    rng = np.random.default_rng(3)
    sys_ = SARSystem([-1, 0, 1], [1.0, 0.5, 0.4], [1.0, 0.8], root="pinned")
    args = rods_state(rng, sys_.lengths, 2, batch=4)
    tm = TorqueMappedController.from_system(sys_, KC, KV, actuated_rods=[1])  # Acrobot
    tau, res, law = weighted_residual(tm, args)
    assert np.all(tau[:, 0] == 0.0)  # the passive base joint gets nothing
    assert np.all(np.sqrt(np.sum(res**2, axis=(1, 2))) > 1e-3 * np.abs(law).max())


@st.composite
def pinned_trees(draw):
    n = draw(st.integers(2, 6))
    parents = [-1] + [draw(st.integers(0, i - 1)) for i in range(1, n)]
    root = draw(st.sampled_from(["pinned", "rail", "free"]))
    dim = draw(st.sampled_from([2, 3]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    sys_ = SARSystem(parents, rng.uniform(0.1, 3.0, n), rng.uniform(0.2, 2.0, n - 1),
                     dim=dim, root=root)
    joints = sys_.joints.tolist()
    mask = draw(st.lists(st.booleans(), min_size=len(joints), max_size=len(joints)).filter(any))
    return sys_, [j for j, on in zip(joints, mask, strict=True) if on], rng


@settings(max_examples=40, deadline=None)
@given(pinned_trees())
def test_mapped_residual_is_orthogonal_to_what_the_motors_reach(case):
    """Least squares in the kinetic-energy metric: the M^{1/2}-weighted residual is orthogonal to
    the acceleration of every actuated unit torque, so no torque comes closer to the law."""
    sys_, rods, rng = case
    tm = TorqueMappedController.from_system(sys_, KC, KV, actuated_rods=rods)
    args = rods_state(rng, sys_.lengths, sys_.dim, batch=2)
    tau, res, law = weighted_residual(tm, args)
    _, AB, _, _ = tm.affine_map(*args[:2])
    w = np.sqrt(sys_.masses)[None, None, :, None]
    scale = np.abs(law).max() * np.abs(AB * w).max() * sys_.n_nodes
    assert np.abs(np.einsum("bknd,bnd->bk", AB * w, res)).max() <= 1e-9 * scale
    passive = [i for i, j in enumerate(sys_.joints.tolist()) if j not in rods]
    assert np.all(tau[:, passive] == 0.0)
    if sys_.dim == 3:  # in space the torques lie ⊥ their rods (the axial part does nothing)
        Qe = args[0][:, sys_.joints]
        assert np.abs(np.sum(tau * Qe, -1)).max() <= 1e-12 * (1 + np.abs(tau).max())


# -- predict -------------------------------------------------------------------------------------
def observations(layout, lengths, args, frame=None):
    ne = len(lengths)
    rows = np.zeros((len(args[0]), ne, layout.per_rod))
    for name, X in zip(("direction", "rate", "desired_direction", "desired_rate",
                        "desired_acceleration"), args, strict=True):
        rows[..., layout.slice(name)] = X / lengths[:, None]
    if frame is not None:
        rows[..., layout.slice("frame")] = frame
    return rows.reshape(len(rows), -1)


def test_predict_in_the_plane():
    rng = np.random.default_rng(11)
    sys_ = SARSystem([-1, 0, 1, 0], [1.0, 0.5, 0.4, 0.3], [1.0, 0.8, 0.6], root="pinned")
    args = rods_state(rng, sys_.lengths, 2, batch=5)
    for cls in (TorqueMappedController, ComputedTorqueController):
        ctrl = cls.from_system(sys_, KC, KV, actuated_rods=[2, 0], torque_max=20.0)
        obs = observations(ctrl.layout, sys_.lengths, args)
        a, state = ctrl.predict(obs)
        assert state is None and a.dtype == np.float32 and a.shape == (5, 2)
        tau = ctrl.torques(*args)
        assert np.all(tau[:, 1] == 0.0)
        np.testing.assert_allclose(a, np.clip(tau[:, [2, 0]] / 20.0, -1, 1), atol=1e-6)
        a1, _ = ctrl.predict(obs[0])
        np.testing.assert_array_equal(a1, a[0])
        with pytest.raises(ValueError, match="observation must have shape"):
            ctrl.predict(obs[:, :-1])
        with pytest.raises(ValueError, match="finite"):
            ctrl.predict(np.full_like(obs[0], np.nan))
    small = ComputedTorqueController.from_system(sys_, KC, KV, torque_max=1e-3)
    assert np.all(np.abs(small.predict(obs)[0]) == 1.0)  # clipped


def test_predict_in_space_acts_on_the_rod_frame():
    rng = np.random.default_rng(12)
    sys_ = SARSystem([-1, 0, 1], [1.0, 0.5, 0.4], [1.0, 0.8], dim=3, root="pinned")
    args = rods_state(rng, sys_.lengths, 3, batch=3)
    b = rng.normal(size=args[0].shape)
    b -= args[0] * (np.sum(b * args[0], -1) / np.sum(args[0] ** 2, -1))[..., None]
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    tm = TorqueMappedController.from_system(sys_, KC, KV, torque_max=1e4)
    a, _ = tm.predict(observations(tm.layout, sys_.lengths, args, frame=b))
    assert a.shape == (3, 4)
    a = a.astype(float).reshape(3, 2, 2)
    r_hat = args[0] / sys_.lengths[:, None]
    tau = 1e4 * (a[..., :1] * b + a[..., 1:] * np.cross(r_hat, b))  # the env's τ_j
    np.testing.assert_allclose(tau, tm.torques(*args), rtol=1e-5, atol=1e-6 * 1e4)


def test_bad_inputs_are_named():
    sys_ = SARSystem([-1, 0, 1], [1.0, 0.5, 0.4], [1.0, 0.8], root="pinned")
    with pytest.raises(ValueError, match="actuated_rods"):
        TorqueMappedController.from_system(sys_, KC, KV, actuated_rods=[0, 5])
    with pytest.raises(ValueError, match="kc"):
        TorqueMappedController.from_system(sys_, [1.0, 2.0, 3.0], KV)
    with pytest.raises(ValueError, match="torque_max"):
        TorqueMappedController.from_system(sys_, KC, KV, torque_max=0.0)
    with pytest.raises(ValueError, match="frame"):
        TorqueMappedController.from_system(
            SARSystem([-1, 0], [1.0, 1.0], [1.0], dim=3, root="pinned"), KC, KV,
            obs=ObsLayout(1, 3))
    tm = TorqueMappedController.from_system(sys_, KC, KV)
    with pytest.raises(ValueError, match="direction must have shape"):
        tm.torques(np.zeros((1, 3, 2)), *np.zeros((4, 1, 2, 2)))
    with pytest.raises(ValueError, match="sar_gym environment"):
        TorqueMappedController(object())


# -- the env face --------------------------------------------------------------------------------
def tracking(env, policy, steps=150):
    """Mean of the largest edge error over the last 20 of ``steps`` control periods."""
    obs, _ = env.reset(seed=0)
    errs = []
    for _ in range(steps):
        a = (np.zeros(env.action_space.shape, np.float32) if policy is None
             else policy.predict(obs)[0])
        assert env.action_space.contains(a)
        obs, _, terminated, truncated, info = env.step(a)
        assert not (terminated or truncated)
        errs.append(np.abs(info["edge_error"]).max())
    return float(np.mean(errs[-20:]))


@pytest.mark.parametrize(("env_id", "kwargs"), [
    ("sar_gym/TwoLink-v0", {"root": "pinned"}),
    ("sar_gym/TwoLink-v0", {"root": "pinned", "dim": 3}),  # the actions on the rod's frame
    ("sar_gym/FiveLink-v0", {"root": "rail"}),
])
def test_both_laws_track_in_the_env(env_id, kwargs):
    """End to end (observation parsing, action order, torque_max, the frame in space): with
    motors on every joint both laws bring the paper's flapping error down by more than 5x from
    what the passive robot does (measured: 8-10x)."""
    env = gym.make(env_id, action_mode="joint_torque", **kwargs)
    spec = env.unwrapped.sar_spec
    assert spec.actuated_rods == tuple(range(spec.n_edges))
    passive = tracking(env, None)
    for cls in (TorqueMappedController, ComputedTorqueController):
        ctrl = cls(env)
        assert ctrl.torque_max == spec.u_max and ctrl.system is env.unwrapped.config.scenario.system
        assert tracking(env, ctrl) < passive / 5


def test_env_masks_vector_envs_and_the_free_root():
    env = gym.make("sar_gym/TwoLink-v0", action_mode="joint_torque", root="pinned",
                   actuated=[False, True])
    ct = ComputedTorqueController(env, kc=4.0, kv=3.0)
    assert ct.actuated_rods == (1,) and np.all(ct.kc == 4.0) and np.all(ct.kv == 3.0)
    obs, _ = env.reset(seed=1)
    a, _ = ct.predict(obs)
    assert a.shape == env.action_space.shape == (1,)
    tau = ct.torques(*ct.state(obs))[0]
    assert tau[0] == 0.0 and a[0] == np.float32(np.clip(tau[1] / ct.torque_max, -1, 1))
    venv = SARVectorEnv(3, task="two_link", action_mode="joint_torque", root="pinned")
    obs, _ = venv.reset(seed=2)
    tm = TorqueMappedController(venv)
    np.testing.assert_array_equal(tm.predict(obs)[0],
                                  np.stack([tm.predict(o)[0] for o in obs]))
    free = gym.make("sar_gym/Reorient-v0")
    with pytest.raises(ValueError, match="'free'"):
        ComputedTorqueController(free)
    obs, _ = free.reset(seed=3)
    a, _ = TorqueMappedController(free).predict(obs)
    assert free.action_space.contains(a)
    with pytest.raises(ValueError, match="joint_torque"):
        TorqueMappedController(gym.make("sar_gym/TwoLink-v0"))
