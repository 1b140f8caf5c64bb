"""Joint torques (issue 22) against formulations that share no code with sar_gym's kernel.

``SARSystem.joint_forces(Q, tau)`` turns the motor torques at the rods' tails into node forces,
and ``SARSystem.accelerations(Q, Qdot, F)`` (Theorem 1) moves the point masses. Here they are
checked against:

* MuJoCo: the same tree as rigid bodies (each a point mass at its rod's head, with a tiny
  inertia), hinges (2D, in MuJoCo's x-z plane) or ball joints (3D) at the rods' tails, a
  ``<motor>`` on every joint that has one. The point-mass accelerations are read at sites with
  ``mj_objectAcceleration``. Pinned, railed and free roots. In 3D the part of a torque along a rod
  spins that rod's body, with acceleration ~ tau / inertia. For such torques MuJoCo is evaluated
  at inertias eps, 2 eps, 4 eps and 8 eps and extrapolated to eps -> 0 (Richardson), the
  point-mass limit. Torques perpendicular to the rods they act on are compared directly.
* Minimal coordinates: the Euler-Lagrange equations of a pinned planar tree in the absolute rod
  angles, written out by hand. Also the cart with two pendulums of
  :mod:`sar_gym.minimal_coordinates`. A joint torque does virtual work
  tau_j (dtheta_j - dtheta_parent).
* Power and momentum: the power of the node forces equals sum_j tau_j . (omega_j - omega_up).
  Internal torques at a free root leave the momentum and, in the plane, the angular momentum
  unchanged, also through the compiled RK4 kernel.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sar_gym import SARSystem, kernel
from sar_gym import minimal_coordinates as mc
from sar_gym.model import JOINT_TORQUE, Trace, edge_inputs, exogenous

TOL = 1e-9  # issue 22's target for the MuJoCo cross-check (relative)


# --------------------------------------------------------------------------------------------
# Shared helpers (states and the upstream rule, written from the contract)
# --------------------------------------------------------------------------------------------
def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Relative error of a against the reference b."""
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def random_system(rng: np.random.Generator, parents, dim: int, root: str,
                  gravity: float = 9.81) -> SARSystem:
    n = len(parents)
    return SARSystem(list(parents), rng.uniform(0.2, 3.0, n), rng.uniform(0.3, 2.0, n - 1),
                     gravity=gravity, dim=dim, root=root)


def random_tree(rng: np.random.Generator, n: int) -> list[int]:
    return [-1] + [int(rng.integers(0, i)) for i in range(1, n)]


def random_state(system: SARSystem, rng: np.random.Generator,
                 speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(Q, Qdot) on the constraint manifold, the root held as the system's root is."""
    n, d, par = system.n_nodes, system.dim, system.tree.parents
    u = rng.normal(size=(n - 1, d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = speed * rng.normal(size=(n - 1, d))
    v -= np.sum(v * u, axis=1, keepdims=True) * u  # r_j . rdot_j = 0
    Q, Qdot = np.zeros((n, d)), np.zeros((n, d))
    Q[0] = rng.normal(size=d)
    Qdot[0] = np.where(system.free_axes, speed * rng.normal(size=d), 0.0)
    for i in system.tree.order[1:]:
        Q[i] = Q[par[i]] + system.lengths[i - 1] * u[i - 1]
        Qdot[i] = Qdot[par[i]] + system.lengths[i - 1] * v[i - 1]
    return Q, Qdot


def rods(Q: np.ndarray, parents) -> np.ndarray:
    return Q[1:] - Q[np.asarray(parents)[1:]]


def upstream(parents, root: str) -> list[int | None]:
    """The rod on which motor j's reaction acts: the parent rod, the first root rod at a free
    root, None (the ground or the cart) at a held root."""
    parents = np.asarray(parents)
    first = int(np.flatnonzero(parents[1:] == 0)[0])
    out: list[int | None] = []
    for j in range(len(parents) - 1):
        k = int(parents[j + 1])
        out.append(k - 1 if k != 0 else (first if root == "free" and j != first else None))
    return out


def angular_velocities(Q: np.ndarray, Qdot: np.ndarray, parents) -> np.ndarray:
    """omega_j = r_j x rdot_j / |r_j|^2 (a scalar per rod in the plane)."""
    r, rd = rods(Q, parents), rods(Qdot, parents)
    rr = np.sum(r**2, axis=1)
    if r.shape[1] == 2:
        return (r[:, 0] * rd[:, 1] - r[:, 1] * rd[:, 0]) / rr
    return np.cross(r, rd) / rr[:, None]


def full_torques(system: SARSystem, tau: np.ndarray) -> np.ndarray:
    """tau on every rod (zeros where no motor): (n-1,) in the plane, (n-1, 3) in space."""
    out = np.zeros((system.n_edges, *np.shape(tau)[1:]))
    out[system.joints] = tau
    return out


def perpendicular_torques(system: SARSystem, Q: np.ndarray,
                          rng: np.random.Generator) -> np.ndarray:
    """Random 3D torques perpendicular to the rod they drive and to the rod upstream, so that no
    body in MuJoCo is spun about its axis."""
    r, up = rods(Q, system.tree.parents), upstream(system.tree.parents, system.root)
    tau = np.zeros((system.n_edges, 3))
    for j in system.joints:
        if up[j] is None:
            v = rng.normal(size=3)
            tau[j] = v - (v @ r[j]) * r[j] / (r[j] @ r[j])
        else:
            tau[j] = rng.normal() * np.cross(r[j], r[up[j]])
    return tau[system.joints]


# --------------------------------------------------------------------------------------------
# 1. MuJoCo
# --------------------------------------------------------------------------------------------
def _mujoco():
    return pytest.importorskip("mujoco")


def _xyz(p: np.ndarray) -> np.ndarray:
    """Our coordinates in MuJoCo's: the plane (x, y) is MuJoCo's (x, z)."""
    return np.array([p[0], 0.0, p[1]]) if len(p) == 2 else np.asarray(p, dtype=float)


def mjcf(system: SARSystem, Q: np.ndarray, inertia: float) -> str:
    """The tree at configuration Q as MJCF, every body frame aligned with the world (qpos0 is
    Q). Body b<i> is rod i-1 with the point mass m_i at its head; its joint j<i> is at its tail.
    A free root is a body with sliding joints only (a point mass does not turn); its other rods
    hang from the first root rod's body, so that their motors push on it (the contract's
    upstream rule). 2D hinges turn about -y: MuJoCo's rotation from x toward z, our
    counter-clockwise."""
    par, d, n = system.tree.parents, system.dim, system.n_nodes
    kids: dict[int, list[int]] = {i: [] for i in range(n)}
    for i in range(1, n):
        kids[int(par[i])].append(i)
    first = kids[0][0]
    if system.root == "free":  # the other root rods hang from the first one
        kids[first] = kids[first] + kids[0][1:]
        kids[0] = [first]
    eps = f'{inertia:.17g} {inertia:.17g} {inertia:.17g}'

    def vec(x) -> str:
        return " ".join(f"{c:.17g}" for c in x)

    def body(i: int, origin: np.ndarray) -> str:
        tail = _xyz(Q[par[i]])
        joint = (f'<joint name="j{i}" type="hinge" axis="0 -1 0"/>' if d == 2
                 else f'<joint name="j{i}" type="ball"/>')
        head = _xyz(Q[i]) - tail
        return (f'<body name="b{i}" pos="{vec(tail - origin)}">{joint}'
                f'<inertial pos="{vec(head)}" mass="{system.masses[i]:.17g}" diaginertia="{eps}"/>'
                f'<site name="s{i}" pos="{vec(head)}"/>'
                + "".join(body(c, tail) for c in kids[i]) + "</body>")

    if system.root == "pinned":
        world = "".join(body(c, np.zeros(3)) for c in kids[0])
    else:
        axes = ["1 0 0"] if system.root == "rail" else (
            ["1 0 0", "0 0 1"] if d == 2 else ["1 0 0", "0 1 0", "0 0 1"])
        slides = "".join(f'<joint name="root{a}" type="slide" axis="{ax}"/>'
                         for a, ax in enumerate(axes))
        origin = _xyz(Q[0])
        world = (f'<body name="b0" pos="{vec(origin)}">{slides}'
                 f'<inertial pos="0 0 0" mass="{system.masses[0]:.17g}" diaginertia="{eps}"/>'
                 '<site name="s0"/>' + "".join(body(c, origin) for c in kids[0]) + "</body>")
    gears = ["1"] if d == 2 else ["1 0 0 0 0 0", "0 1 0 0 0 0", "0 0 1 0 0 0"]
    motors = "".join(f'<motor joint="j{j + 1}" gear="{g}" ctrllimited="false"/>'
                     for j in system.joints for g in gears)
    return (f'<mujoco><option gravity="0 0 {-system.gravity:.17g}"/>'
            f"<worldbody>{world}</worldbody><actuator>{motors}</actuator></mujoco>")


def mujoco_accelerations(system: SARSystem, Q: np.ndarray, Qdot: np.ndarray, tau: np.ndarray,
                         inertia: float = 1e-12) -> np.ndarray:
    """The node accelerations (n, d) MuJoCo computes for the state (Q, Qdot) under the motor
    torques tau (system.joint_torque_shape), node 0's being zero when pinned."""
    mujoco = _mujoco()
    par, n, d = system.tree.parents, system.n_nodes, system.dim
    model = mujoco.MjModel.from_xml_string(mjcf(system, Q, inertia))
    data = mujoco.MjData(model)
    omega = angular_velocities(Q, Qdot, par)
    up = upstream(par, system.root)
    for j in range(system.n_edges):  # a joint's rate is relative to its MuJoCo parent body
        adr = model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"j{j + 1}")]
        w = omega[j] - (omega[up[j]] if up[j] is not None else 0.0)
        data.qvel[adr:adr + (1 if d == 2 else 3)] = w
    if system.root != "pinned":
        for a, axis in enumerate(np.flatnonzero(system.free_axes)):
            adr = model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT,
                                                     f"root{a}")]
            data.qvel[adr] = Qdot[0, axis]
    data.ctrl[:] = np.asarray(tau, dtype=float).reshape(-1)  # local frame = world at qpos0
    mujoco.mj_forward(model, data)
    mujoco.mj_rnePostConstraint(model, data)  # fills cacc for mj_objectAcceleration
    A = np.zeros((n, d))
    V = np.zeros((n, d))
    for i in range(0 if system.root != "pinned" else 1, n):
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"s{i}")
        acc, vel = np.zeros(6), np.zeros(6)
        mujoco.mj_objectAcceleration(model, data, mujoco.mjtObj.mjOBJ_SITE, site, acc, 0)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)
        a = acc[3:] + model.opt.gravity  # MuJoCo's accelerations are offset by -gravity
        A[i] = [a[0], a[2]] if d == 2 else a
        V[i] = [vel[3], vel[5]] if d == 2 else vel[3:]
    # the state went across: MuJoCo's site velocities are our node velocities
    np.testing.assert_allclose(V, Qdot, rtol=0, atol=1e-12 * (1 + np.abs(Qdot).max()))
    return A


def mujoco_point_mass_limit(system: SARSystem, Q: np.ndarray, Qdot: np.ndarray,
                            tau: np.ndarray, eps: float = 3e-5) -> np.ndarray:
    """MuJoCo's accelerations extrapolated to zero body inertia: a(eps) = a_0 + c_1 eps + ...,
    fourth order from eps, 2 eps, 4 eps, 8 eps (Richardson). Direct evaluation at a tiny
    inertia loses digits to the huge axial spin of a body under an axial torque."""
    a = [mujoco_accelerations(system, Q, Qdot, tau, eps * 2.0**k) for k in range(4)]
    return (64 * a[0] - 56 * a[1] + 14 * a[2] - a[3]) / 21


def ours(system: SARSystem, Q: np.ndarray, Qdot: np.ndarray, tau: np.ndarray) -> np.ndarray:
    return system.accelerations(Q, Qdot, system.joint_forces(Q, tau))[0]


TREES = {
    "double pendulum": [-1, 0, 1],
    "five-rod chain": [-1, 0, 1, 2, 3, 4],
    "star": [-1, 0, 1, 1, 0, 4],
    "unordered": [-1, 2, 0, 1],  # heads numbered out of root-to-leaf order
}


ROOTS = ["pinned", "rail", "free"]


@pytest.mark.parametrize("root", ROOTS)
@pytest.mark.parametrize("name", list(TREES))
def test_planar_matches_mujoco_hinge_motors(name, root):
    rng = np.random.default_rng([list(TREES).index(name), ROOTS.index(root), 2])
    system = random_system(rng, TREES[name], 2, root)
    worst = 0.0
    for _ in range(3):
        Q, Qdot = random_state(system, rng, speed=1.5)
        tau = 5.0 * rng.normal(size=system.joint_torque_shape)
        worst = max(worst, rel(ours(system, Q, Qdot, tau),
                               mujoco_accelerations(system, Q, Qdot, tau)))
    assert worst < TOL, f"{name}, root {root}: relative error {worst:.3g}"


@pytest.mark.parametrize("root", ROOTS)
@pytest.mark.parametrize("name", list(TREES))
def test_spatial_matches_mujoco_ball_motors(name, root):
    rng = np.random.default_rng([list(TREES).index(name), ROOTS.index(root), 3])
    system = random_system(rng, TREES[name], 3, root)
    for _ in range(2):
        Q, Qdot = random_state(system, rng, speed=1.5)
        # perpendicular torques: MuJoCo at a tiny inertia, directly
        tau = 5.0 * perpendicular_torques(system, Q, rng)
        err = rel(ours(system, Q, Qdot, tau), mujoco_accelerations(system, Q, Qdot, tau))
        assert err < TOL, f"{name}, root {root}, perpendicular torques: {err:.3g}"
        # any torques, axial parts included: MuJoCo's point-mass limit
        tau = 5.0 * rng.normal(size=system.joint_torque_shape)
        err = rel(ours(system, Q, Qdot, tau), mujoco_point_mass_limit(system, Q, Qdot, tau))
        assert err < TOL, f"{name}, root {root}, general torques: {err:.3g}"


@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 8), dim=st.sampled_from([2, 3]),
       root=st.sampled_from(["pinned", "free"]))
def test_random_trees_match_mujoco(seed, n, dim, root):
    rng = np.random.default_rng(seed)
    system = random_system(rng, random_tree(rng, n), dim, root)
    if len(system.joints) == 0:
        return  # a free single rod has no motor
    Q, Qdot = random_state(system, rng, speed=2.0)
    tau = 3.0 * rng.normal(size=system.joint_torque_shape)
    ref = (mujoco_accelerations(system, Q, Qdot, tau) if dim == 2
           else mujoco_point_mass_limit(system, Q, Qdot, tau))
    assert rel(ours(system, Q, Qdot, tau), ref) < TOL


def test_rk4_trajectory_matches_mujoco_rk4():
    """End to end through the compiled kernel: a pinned planar chain under constant motor
    torques, integrated with RK4 by both, agrees to the integrators' truncation error."""
    mujoco = _mujoco()
    rng = np.random.default_rng(7)
    system = random_system(rng, [-1, 0, 1, 2], 2, "pinned")
    Q, Qdot = random_state(system, rng)
    tau = 3.0 * rng.normal(size=system.joint_torque_shape)
    h, n_steps = 1e-3, 300
    Q_end = integrate(system, Q, Qdot, tau[:, None], h, n_steps).Q[0, -1]
    model = mujoco.MjModel.from_xml_string(
        mjcf(system, Q, 1e-12).replace("<option ", f'<option integrator="RK4" timestep="{h}" '))
    data = mujoco.MjData(model)
    omega = angular_velocities(Q, Qdot, system.tree.parents)
    data.qvel[:] = np.diff(np.concatenate([[0.0], omega]))  # a chain: relative rates
    data.ctrl[:] = tau
    for _ in range(n_steps):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    sites = np.array([data.site(f"s{i}").xpos for i in range(1, system.n_nodes)])
    err = np.abs(sites[:, [0, 2]] - Q_end[1:]).max() / system.lengths.sum()
    assert err < 1e-10, err  # measured 3e-12, falling as h^4


# --------------------------------------------------------------------------------------------
# 2. Minimal coordinates
# --------------------------------------------------------------------------------------------
def planar_tree_lagrangian(parents, masses, lengths, g, theta, theta_dot, tau_rods):
    """Node accelerations (n, 2) of a planar tree pinned at the origin, from its Euler-Lagrange
    equations in the absolute rod angles theta_j (from +x, counter-clockwise).

    With S_j the nodes downstream of rod j (its head included) and mu_jk the mass of S_j & S_k,
    T = 1/2 sum_jk mu_jk l_j l_k cos(theta_j - theta_k) thetadot_j thetadot_k and
    V = g sum_i m_i y_i, so that

        sum_k mu_jk l_j l_k [cos(theta_j - theta_k) thetaddot_k + sin(theta_j - theta_k)
        thetadot_k^2] + g l_j cos(theta_j) mu_jj = Q_j,

    with Q_j = tau_j - sum of the torques of rod j's child rods (virtual work
    tau_c (dtheta_c - dtheta_j)).
    """
    parents = np.asarray(parents)
    n = len(parents)
    ne = n - 1
    below = np.zeros((ne, n), dtype=bool)  # below[j, i]: node i is downstream of rod j
    for i in range(1, n):
        k = i
        while k != 0:
            below[k - 1, i] = True
            k = parents[k]
    mu = (below[:, None, :] & below[None, :, :]) @ np.asarray(masses, dtype=float)
    diff = theta[:, None] - theta[None, :]
    ll = np.outer(lengths, lengths)
    Mq = mu * ll * np.cos(diff)
    rhs = np.array(tau_rods, dtype=float)
    for j in range(ne):
        if parents[j + 1] != 0:
            rhs[parents[j + 1] - 1] -= tau_rods[j]
    rhs -= (mu * ll * np.sin(diff)) @ theta_dot**2 + g * lengths * np.cos(theta) * np.diag(mu)
    theta_ddot = np.linalg.solve(Mq, rhs)
    rod_acc = lengths[:, None] * (
        np.stack([-np.sin(theta), np.cos(theta)], axis=1) * theta_ddot[:, None]
        - np.stack([np.cos(theta), np.sin(theta)], axis=1) * theta_dot[:, None] ** 2)
    return below.T.astype(float) @ rod_acc  # node i sums the rods on its path


def pinned_planar_state(system, theta, theta_dot):
    par = system.tree.parents
    r = system.lengths[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    rd = (system.lengths * theta_dot)[:, None] * np.stack([-np.sin(theta), np.cos(theta)], axis=1)
    Q, Qdot = np.zeros((system.n_nodes, 2)), np.zeros((system.n_nodes, 2))
    for i in system.tree.order[1:]:
        Q[i], Qdot[i] = Q[par[i]] + r[i - 1], Qdot[par[i]] + rd[i - 1]
    return Q, Qdot


@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1),
       parents=st.sampled_from([[-1, 0], [-1, 0, 1], [-1, 0, 1, 2, 3, 4], [-1, 0, 1, 1, 0, 4],
                                [-1, 2, 0, 1], [-1, 0, 0, 0]]))
def test_planar_matches_minimal_coordinates(seed, parents):
    rng = np.random.default_rng(seed)
    system = random_system(rng, parents, 2, "pinned")
    theta = rng.uniform(-np.pi, np.pi, system.n_edges)
    theta_dot = 2.0 * rng.normal(size=system.n_edges)
    tau = 5.0 * rng.normal(size=system.joint_torque_shape)
    Q, Qdot = pinned_planar_state(system, theta, theta_dot)
    ref = planar_tree_lagrangian(parents, system.masses, system.lengths, system.gravity, theta,
                                 theta_dot, full_torques(system, tau))
    assert rel(ours(system, Q, Qdot, tau), ref) < 1e-11


def test_cart_matches_minimal_coordinates():
    """The cart of Section III-A: rod torques tau_k act on rod k and on the cart's base, whose
    turn the rail takes, so the generalized force is (0, tau_1, tau_2) (q_k from straight down,
    counter-clockwise: dtheta_k = dq_k)."""
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(10):
        masses, lengths = rng.uniform(0.3, 3.0, 3), rng.uniform(0.3, 2.0, 2)
        system = SARSystem([-1, 0, 0], masses, lengths, gravity=9.81, root="rail")
        q, qdot = rng.uniform(-np.pi, np.pi, 3), 2.0 * rng.normal(size=3)
        tau = 5.0 * rng.normal(size=system.joint_torque_shape)
        Q, Qdot = mc.cart_pendulums_nodes(q, qdot, lengths)
        qdd = mc.cart_pendulums_accelerations(q, qdot, masses, lengths, 9.81,
                                              tau=np.concatenate([[0.0], tau]))
        ang, rate, acc = q[1:], qdot[1:], qdd[1:]
        ref = np.zeros((3, 2))
        ref[:, 0] = qdd[0]
        ref[1:, 0] += lengths * (np.cos(ang) * acc - np.sin(ang) * rate**2)
        ref[1:, 1] = lengths * (np.sin(ang) * acc + np.cos(ang) * rate**2)
        worst = max(worst, rel(ours(system, Q, Qdot, tau), ref))
    assert worst < 1e-11, worst


# --------------------------------------------------------------------------------------------
# 3. Power, statics and momentum
# --------------------------------------------------------------------------------------------
@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 9), dim=st.sampled_from([2, 3]),
       root=st.sampled_from(["free", "pinned", "rail"]))
def test_power_is_torque_times_relative_rate(seed, n, dim, root):
    """sum_i F_i . qdot_i = sum_j tau_j . (omega_j - omega_up): the couples do the work of the
    motors (the cart and the ground do not turn), for any velocity on the manifold."""
    rng = np.random.default_rng(seed)
    system = random_system(rng, random_tree(rng, n), dim, root)
    Q, Qdot = random_state(system, rng)
    tau = rng.normal(size=system.joint_torque_shape)
    omega = angular_velocities(Q, Qdot, system.tree.parents)
    up = upstream(system.tree.parents, root)
    full = full_torques(system, tau)
    motors = sum(np.sum(full[j] * (omega[j] - (omega[up[j]] if up[j] is not None else 0.0)))
                 for j in range(system.n_edges))
    power = np.sum(system.joint_forces(Q, tau) * Qdot)
    scale = np.abs(full).sum() * np.abs(omega).max() + 1e-300
    assert abs(power - motors) < 1e-12 * scale


def _moment(Q: np.ndarray, F: np.ndarray) -> np.ndarray:
    if Q.shape[1] == 2:
        return np.sum(Q[:, 0] * F[:, 1] - Q[:, 1] * F[:, 0])
    return np.cross(Q, F).sum(axis=0)


@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 9), dim=st.sampled_from([2, 3]))
def test_free_root_torques_are_internal(seed, n, dim):
    rng = np.random.default_rng(seed)
    system = random_system(rng, random_tree(rng, n), dim, "free")
    Q, _ = random_state(system, rng)
    Q += 10.0 * rng.normal(size=dim)  # away from the origin: the moment is about any point
    r = rods(Q, system.tree.parents)
    scale = 1.0 / system.lengths.min()
    tau = perpendicular_torques(system, Q, rng) if dim == 3 else rng.normal(size=len(system.joints))
    F = system.joint_forces(Q, tau)
    scale *= np.abs(tau).sum()
    assert np.abs(F.sum(axis=0)).max() < 1e-13 * scale
    assert np.abs(_moment(Q, F)).max() < 1e-13 * scale * np.abs(Q).max()
    if dim == 3:  # any torque: the net moment is sum_j (P_j - P_up) tau_j, the dropped axial parts
        tau = rng.normal(size=system.joint_torque_shape)
        F = system.joint_forces(Q, tau)
        up = upstream(system.tree.parents, "free")

        def axial(v, k):
            return (v @ r[k]) * r[k] / (r[k] @ r[k])

        expect = sum(axial(tau[a], up[j]) - axial(tau[a], j) for a, j in enumerate(system.joints))
        assert np.abs(F.sum(axis=0)).max() < 1e-13 * scale * 3
        assert np.abs(_moment(Q, F) - expect).max() < 1e-13 * scale * np.abs(Q).max()


def integrate(system: SARSystem, Q, Qdot, w, h, n_steps, frame=None, f_l=None) -> Trace:
    """The compiled RK4 kernel in JOINT_TORQUE mode, a constant leader force f_l (default none),
    every step recorded."""
    n, d = system.n_nodes, system.dim
    inputs = edge_inputs(JOINT_TORQUE, n - 1, d, w=np.asarray(w, dtype=float)[None],
                         frame=None if frame is None else np.asarray(frame)[None], batch=(1,))
    leader = np.zeros(d) if f_l is None else np.asarray(f_l, dtype=float)
    exo = exogenous(np.broadcast_to(leader, (1, 2 * n_steps + 1, d)).copy(), n)
    trace = Trace(*(np.zeros((1, n_steps + 1, n, d)) for _ in range(3)),
                  np.zeros((1, n_steps + 1, n - 1)))
    status = np.zeros(1, dtype=np.int64)
    Qb, Qdb = np.array(Q, dtype=float)[None], np.array(Qdot, dtype=float)[None]
    kernel.integrate(system.model, system.model, inputs, exo, Qb, Qdb, h, n_steps, 1, trace,
                     status)
    assert status[0] == kernel.OK, kernel.STATUS_MESSAGES[int(status[0])]
    return trace


def momenta(system: SARSystem, trace: Trace) -> tuple[np.ndarray, np.ndarray, float]:
    """Linear momentum (R, d), angular momentum about the centre of mass (R,) or (R, 3), and the
    scale M l v: total mass, longest rod, fastest node relative to the centre of mass."""
    m, Q, V = system.masses, trace.Q[0], trace.Qdot[0]
    P = np.einsum("i,rid->rd", m, V)
    X = Q - np.einsum("i,rid->rd", m, Q)[:, None] / m.sum()
    U = V - P[:, None] / m.sum()
    if system.dim == 2:
        L = np.einsum("i,ri->r", m, X[..., 0] * U[..., 1] - X[..., 1] * U[..., 0])
    else:
        L = np.einsum("i,rid->rd", m, np.cross(X, U))
    scale = m.sum() * system.lengths.max() * np.linalg.norm(U, axis=-1).max()
    return P, L, scale


@pytest.mark.parametrize("parents", [[-1, 0, 1], [-1, 0, 1, 1, 0, 4], [-1, 0, 0, 0],
                                     [-1, 2, 0, 1, 1]])
def test_free_planar_tree_conserves_momenta_through_the_kernel(parents):
    rng = np.random.default_rng(len(parents))
    system = random_system(rng, parents, 2, "free", gravity=0.0)
    Q, Qdot = random_state(system, rng)
    w = np.zeros((system.n_edges, 1))
    w[system.joints, 0] = 3.0 * rng.normal(size=len(system.joints))
    trace = integrate(system, Q, Qdot, w, 1e-3, 400)
    P, L, scale = momenta(system, trace)
    assert np.abs(P - P[0]).max() < 1e-10 * scale
    assert np.abs(L - L[0]).max() < 1e-10 * scale
    for r in (0, 200, 400):  # the kernel forms the couples of SARSystem.joint_forces
        np.testing.assert_allclose(trace.F[0, r], system.joint_forces(trace.Q[0, r],
                                                                      w[system.joints, 0]),
                                   rtol=0, atol=1e-12 * np.abs(w).max())


def test_free_planar_tree_keeps_its_momentum_at_a_coarse_step():
    """At the envs' 10 ms substep RK4 alone keeps L only to O(h⁴) (8.5e-8 relative on Reorient);
    the kernel restores it after every step, a rigid rotation about the centre of mass that
    leaves the rod constraints and the linear momentum as they were."""
    rng = np.random.default_rng(5)
    system = random_system(rng, [-1, 0, 1, 1, 0, 4], 2, "free", gravity=9.81)
    Q, Qdot = random_state(system, rng)
    w = np.zeros((system.n_edges, 1))
    w[system.joints, 0] = 3.0 * rng.normal(size=len(system.joints))
    trace = integrate(system, Q, Qdot, w, 1e-2, 200)
    P, L, scale = momenta(system, trace)
    assert np.abs(L - L[0]).max() < 1e-10 * scale  # uniform gravity has no moment about c
    assert np.abs(P[:, 0] - P[0, 0]).max() < 1e-10 * scale  # and no horizontal part
    r = trace.Q[0][:, 1:] - trace.Q[0][:, system.tree.parents[1:]]
    assert np.abs(np.linalg.norm(r, axis=-1) - system.lengths).max() < 1e-12
    # ... and the integrator stays fourth order: over 0.5 s, against h = 1/8000 s
    ref = integrate(system, Q, Qdot, w, 0.5 / 4000, 4000).Q[0, -1]
    err = [np.abs(integrate(system, Q, Qdot, w, 0.5 / k, k).Q[0, -1] - ref).max()
           for k in (50, 100)]
    assert err[0] < 1e-5 and err[0] / err[1] > 8  # measured: 9.3e-7, 16x


def test_the_momentum_projection_stays_off_under_an_external_force():
    """A leader force has a moment about the centre of mass, so L is no invariant and must change
    as the force makes it: d L / dt = (q_0 − c) × f_l, integrated against the fine run."""
    rng = np.random.default_rng(6)
    system = random_system(rng, [-1, 0, 1, 1], 2, "free", gravity=0.0)
    Q, Qdot = random_state(system, rng)
    w = np.zeros((system.n_edges, 1))
    w[system.joints, 0] = rng.normal(size=len(system.joints))
    f_l = np.array([2.0, -1.0])
    coarse = integrate(system, Q, Qdot, w, 1e-2, 100, f_l=f_l)
    fine = integrate(system, Q, Qdot, w, 1e-3, 1000, f_l=f_l)
    _, L, scale = momenta(system, coarse)
    _, L_fine, _ = momenta(system, fine)
    assert abs(L[-1] - L[0]) > 1e-2 * scale  # the force did turn it
    assert abs(L[-1] - L_fine[-1]) < 1e-6 * scale


def test_free_spatial_tree_through_the_kernel():
    """In space the kernel takes two numbers per rod on its frame vector b_j:
    tau_j = w0 P_j b_j + w1 (r_j/l_j) x b_j. It forms SARSystem.joint_forces of that torque at
    every step and keeps the momentum. A tree in a tilted plane, with w0 = 0 and b_j in the
    plane, has torques normal to the plane, perpendicular to every rod: it stays in its plane
    and keeps its angular momentum too."""
    rng = np.random.default_rng(11)
    parents = [-1, 0, 1, 1, 0, 4]
    system = random_system(rng, parents, 3, "free", gravity=0.0)
    Q, Qdot = random_state(system, rng)
    frame = rng.normal(size=(system.n_edges, 3))
    w = np.zeros((system.n_edges, 2))
    w[system.joints] = 3.0 * rng.normal(size=(len(system.joints), 2))
    trace = integrate(system, Q, Qdot, w, 1e-3, 300, frame)
    P, _, scale = momenta(system, trace)
    assert np.abs(P - P[0]).max() < 1e-10 * scale
    lengths = system.lengths[:, None]
    for r in (0, 150, 300):
        Qr = trace.Q[0, r]
        e = rods(Qr, parents)
        b = frame - np.sum(frame * e, axis=1, keepdims=True) * e / np.sum(e**2, axis=1)[:, None]
        tau = w[:, :1] * b + w[:, 1:] * np.cross(e / lengths, frame)
        np.testing.assert_allclose(trace.F[0, r], system.joint_forces(Qr, tau[system.joints]),
                                   rtol=0, atol=1e-12 * np.abs(w).max() * 10)

    # the planar case, embedded in a tilted plane
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    planar = SARSystem(parents, system.masses, system.lengths, gravity=0.0, dim=2)
    Q2, Qdot2 = random_state(planar, rng)
    Q3 = np.pad(Q2, ((0, 0), (0, 1))) @ R.T
    Qdot3 = np.pad(Qdot2, ((0, 0), (0, 1))) @ R.T
    frame = np.pad(rng.normal(size=(system.n_edges, 2)), ((0, 0), (0, 1))) @ R.T
    w[:, 0] = 0.0
    trace = integrate(system, Q3, Qdot3, w, 1e-3, 300, frame)
    P, L, scale = momenta(system, trace)
    normal = R[:, 2]
    assert np.abs(trace.Q[0] @ normal - Q3[0] @ normal).max() < 1e-10 * system.lengths.max()
    assert np.abs(P - P[0]).max() < 1e-10 * scale
    assert np.abs(L - L[0]).max() < 1e-10 * scale
    assert np.abs(trace.F[0]).max() > 0.1  # the torques did act


# --------------------------------------------------------------------------------------------
# 4. Input errors, joints and batches
# --------------------------------------------------------------------------------------------
def test_joints_and_torque_shape():
    assert SARSystem([-1, 0, 1, 0], np.ones(4), 1.0, root="pinned").joints.tolist() == [0, 1, 2]
    assert SARSystem([-1, 0, 1, 0], np.ones(4), 1.0, root="rail").joints.tolist() == [0, 1, 2]
    assert SARSystem([-1, 0, 1, 0], np.ones(4), 1.0).joints.tolist() == [1, 2]
    # the first rod leaving the root is rod 1 here (node 2's), rod 0 hangs from node 2
    free = SARSystem([-1, 2, 0, 0], np.ones(4), 1.0, dim=3)
    assert free.joints.tolist() == [0, 2]
    assert free.joint_torque_shape == (2, 3)
    assert SARSystem([-1, 0, 1], np.ones(3), 1.0, root="pinned").joint_torque_shape == (2,)


def test_bad_input_raises():
    planar = SARSystem([-1, 0, 1, 1], np.ones(4), 1.0, root="pinned")
    spatial = SARSystem([-1, 0, 1, 1], np.ones(4), 1.0, dim=3, root="pinned")
    Q2 = pinned_planar_state(planar, np.array([0.1, 0.5, 1.0]), np.zeros(3))[0]
    Q3 = np.pad(Q2, ((0, 0), (0, 1)))
    with pytest.raises(ValueError, match=r"tau must have shape \(3,\)"):
        planar.joint_forces(Q2, np.ones(2))
    with pytest.raises(ValueError, match=r"tau must have shape \(3, 3\)"):
        spatial.joint_forces(Q3, np.ones(3))
    with pytest.raises(ValueError, match=r"tau must have shape \(3, 3\)"):
        spatial.joint_forces(Q3, np.ones((3, 2)))  # the env's two numbers are not a torque
    with pytest.raises(ValueError, match="tau must be finite"):
        planar.joint_forces(Q2, [1.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="tau must be finite"):
        spatial.joint_forces(Q3, np.full((3, 3), np.inf))
    with pytest.raises(ValueError, match=r"Q must have shape \(4, 2\)"):
        planar.joint_forces(Q2[:3], np.ones(3))
    with pytest.raises(ValueError, match=r"Q must have shape \(4, 3\)"):
        spatial.joint_forces(Q2, np.ones((3, 3)))
    with pytest.raises(ValueError, match="Q must be finite"):
        planar.joint_forces(np.full((4, 2), np.nan), np.ones(3))
    with pytest.raises(ValueError, match="tau must have shape"):  # batches of 2 and 3
        planar.joint_forces(np.stack([Q2, Q2]), np.ones((3, 3)))


def test_batches_match_single_calls():
    rng = np.random.default_rng(5)
    system = random_system(rng, [-1, 0, 1, 1, 0], 3, "free")
    Qs = np.stack([random_state(system, rng)[0] for _ in range(4)])
    taus = rng.normal(size=(4, *system.joint_torque_shape))
    F = system.joint_forces(Qs, taus)
    assert F.shape == Qs.shape
    for b in range(4):
        np.testing.assert_array_equal(F[b], system.joint_forces(Qs[b], taus[b]))
    np.testing.assert_array_equal(system.joint_forces(Qs, taus[0])[2],
                                  system.joint_forces(Qs[2], taus[0]))
    np.testing.assert_array_equal(system.joint_forces(Qs[1], taus)[3],
                                  system.joint_forces(Qs[1], taus[3]))


# --------------------------------------------------------------------------------------------
# 5. The sign convention
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("angle", [0.0, 0.7, 2.5, -1.9])
def test_positive_torque_turns_counter_clockwise(angle):
    m, ell, tau = 1.7, 0.6, 0.9
    system = SARSystem([-1, 0], [5.0, m], [ell], gravity=0.0, root="pinned")
    r = ell * np.array([np.cos(angle), np.sin(angle)])
    Q = np.array([[0.3, -0.2], [0.0, 0.0]])
    Q[1] = Q[0] + r
    Qddot = system.accelerations(Q, np.zeros((2, 2)), system.joint_forces(Q, [tau]))[0]
    alpha = (r[0] * Qddot[1, 1] - r[1] * Qddot[1, 0]) / ell**2
    assert alpha > 0
    assert alpha == pytest.approx(tau / (m * ell**2), rel=1e-13)
    # at rest nothing pulls along the rod: the head accelerates along +90 degrees from r
    np.testing.assert_allclose(Qddot[1], tau / (m * ell) * np.array([-np.sin(angle),
                                                                     np.cos(angle)]),
                               rtol=0, atol=1e-14)
    np.testing.assert_array_equal(Qddot[0], 0.0)
