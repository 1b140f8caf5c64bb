"""SAR systems in space (d = 3): the spatial scenarios, simulator and environments.

* The planar tasks with ``dim=3`` are the plane's runs in the vertical x-z plane, to 1e-12.
* A controlled 3D run (five_link_3d, a random 3D tree) against an independent formulation
  written here from the paper in plain numpy: the constrained Euler-Lagrange equations (eq. EL)
  with the rod constraints (eq. hol) as one KKT saddle-point solve, driven by the paper's law
  (eqs. proposed_controller, proposed_future_control) and integrated by scipy's DOP853.
* Passive 3D runs keep the rods' lengths and conserve energy and (horizontal) momentum.
* EdgeAngleShape(dim=3): exact derivatives, |r_d| = l, five_link_3d leaves the plane.
* The 3D envs: API checkers, spaces, the tangential frame (unit, ⊥ r̂, transported without
  flips through the poles where the spherical basis flips), tangential ≡ projected, the
  baseline, the vector and PettingZoo faces, the conditions, the cart and the pinned root, and
  bad input.

Measured figures are printed (``pytest -s``) and quoted in the assertion messages.
"""

from __future__ import annotations

import dataclasses
import os
import warnings

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import sar_gym
from sar_gym import scenarios
from sar_gym.baselines import DecentralizedController
from sar_gym.simulate import simulate
from sar_gym.trajectories import EdgeAngleShape

FIVE3D = "sar_gym/FiveLink3D-v0"
TREE3D = "sar_gym/RandomTree3D-v0"
CART = "sar_gym/CartPendulums-v0"
EZ = np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The angle between unit vectors u and v (row by row), robust near 0 and pi."""
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1))


def rods(Q: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """r_ej = q_head - q_tail for edge j = (parents[j+1], j+1)."""
    return Q[1:] - Q[np.asarray(parents)[1:]]


def frame64(env: gym.Env) -> np.ndarray:
    """The rods' frame vectors b_j in float64 (n-1, 3). The observation carries them only in
    float32, which cannot show a 1e-12 property; this reads the env's own state."""
    return np.array(env.unwrapped._batch.state.frame[0])


def my_seed_frame(r_hat: np.ndarray) -> np.ndarray:
    """The documented seed: y made orthogonal to r̂ (x when r̂ is within ~25° of ±y)."""
    out = np.empty_like(r_hat)
    for j, r in enumerate(r_hat):
        axis = np.array([0.0, 1.0, 0.0]) if abs(r[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        v = axis - (axis @ r) * r
        out[j] = v / np.linalg.norm(v)
    return out


def my_transport(b: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """b (unit, ⊥ u) carried by the smallest rotation taking unit u to unit v (about u × v),
    written here independently: R = cos a I + sin a [k]x + (1 - cos a) k kᵀ."""
    out = np.empty_like(b)
    for j in range(len(b)):
        w = np.cross(u[j], v[j])
        s, c = np.linalg.norm(w), u[j] @ v[j]
        if s < 1e-300:
            x = b[j].copy()
        else:
            k = w / s
            x = c * b[j] + s * np.cross(k, b[j]) + (1.0 - c) * (k @ b[j]) * k
        x -= (x @ v[j]) * v[j]
        out[j] = x / np.linalg.norm(x)
    return out


# --------------------------------------------------------------------------------------------
# 1. the planar tasks embedded in the x-z plane
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [scenarios.two_link, scenarios.five_link],
                         ids=["two_link", "five_link"])
def test_planar_task_in_space_is_the_planar_run(make):
    """scenario(dim=3) simulates exactly the planar run with (x, y) -> (x, 0, y): y stays 0
    bit for bit and the other components agree to 1e-12 (positions, velocities, forces, λ)."""
    tr2 = simulate(make(), 3.0, 0.005, substeps=2)
    tr3 = simulate(make(dim=3), 3.0, 0.005, substeps=2)
    assert tr3.Q.shape[-1] == 3 and len(tr3.t) == len(tr2.t)
    for X in (tr3.Q, tr3.Qdot, tr3.F, tr3.Qe_desired, tr3.leader_force):
        np.testing.assert_array_equal(X[..., 1], 0.0)
    gap = max(np.max(np.abs(tr3.Q[..., [0, 2]] - tr2.Q)),
              np.max(np.abs(tr3.Qdot[..., [0, 2]] - tr2.Qdot)))
    print(f"\n[planar embedding] {make.__name__}: max |3D - 2D| = {gap:.2e}")
    assert gap <= 1e-12, gap
    np.testing.assert_allclose(tr3.F[..., [0, 2]], tr2.F, rtol=0, atol=1e-11)
    np.testing.assert_allclose(tr3.lam, tr2.lam, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(tr3.edge_error, tr2.edge_error, rtol=0, atol=1e-12)
    assert np.ptp(tr2.Q[..., 0]) > 1e-2  # it really moves


# --------------------------------------------------------------------------------------------
# 2. independent cross-check of a controlled 3D run
# --------------------------------------------------------------------------------------------
FLAP_BASE = np.array([np.pi, 0.0, np.pi / 2, np.pi, 0.0])  # Section V-B's rows as angles
FLAP_SIGN = np.array([1.0, -1.0, 0.0, -1.0, 1.0])
FLAP_CHI = np.array([-np.pi / 8, -np.pi / 8, 0.0, np.pi / 5, np.pi / 5])  # five_link_3d's B_j


def flapping_3d(t: float, ell: np.ndarray):
    """five_link_3d's desired shape written here: the paper's phi_j = base_j + s_j theta(t),
    theta = 3pi/16 cos(pi t) + pi/16, tilted out of the x-z plane by chi_j = B_j sin(pi t):
    r = l (cos chi cos phi, sin chi, cos chi sin phi), with derivatives by the chain rule."""
    w = np.pi
    th, th1, th2 = (3 * np.pi / 16 * np.cos(w * t) + np.pi / 16,
                    -3 * np.pi / 16 * w * np.sin(w * t), -3 * np.pi / 16 * w * w * np.cos(w * t))
    p, p1, p2 = FLAP_BASE + FLAP_SIGN * th, FLAP_SIGN * th1, FLAP_SIGN * th2
    x, x1, x2 = FLAP_CHI * np.sin(w * t), FLAP_CHI * w * np.cos(w * t), -FLAP_CHI * w * w * np.sin(
        w * t)
    cp, sp, cx, sx = np.cos(p), np.sin(p), np.cos(x), np.sin(x)
    f = np.stack([cx * cp, sx, cx * sp], -1)
    f_p = np.stack([-cx * sp, 0 * cx, cx * cp], -1)
    f_x = np.stack([-sx * cp, cx, -sx * sp], -1)
    f_pp = np.stack([-cx * cp, 0 * cx, -cx * sp], -1)
    f_px = np.stack([sx * sp, 0 * cx, -sx * cp], -1)
    f_xx = np.stack([-cx * cp, -sx, -cx * sp], -1)
    c = ell[:, None]
    rd = c * f
    rd1 = c * (f_p * p1[:, None] + f_x * x1[:, None])
    rd2 = c * (f_pp * (p1**2)[:, None] + 2 * f_px * (p1 * x1)[:, None] + f_xx * (x1**2)[:, None]
               + f_p * p2[:, None] + f_x * x2[:, None])
    return rd, rd1, rd2


def kkt_closed_loop(parents, masses, lengths, g, kc, kv, shape, leader, Q0, Qdot0, t_eval):
    """The paper's closed loop in space, independently: positions and velocities of every node
    integrated by DOP853 (rtol = atol = 1e-11) with, at every evaluation,

      u_j = P_j(-kc e_c,j - kv e_v,j + r̈_ej,d),  P_j = I - r_ej r_ejᵀ / l_j²
      F   = M(1 f_lᵀ / m_1 + G + Hᵀ U),           G = g e_z for every node
      [[M ⊗ I, Aᵀ], [A, 0]] [vec Q̈; λ] = [vec(F - M G); -|ṙ_ej|²]

    with A_j = ∂h_j/∂vec Q (h_j = |r_ej|²/2 - l_j²/2) and H_ji = 1 iff node i lies in the
    subtree hanging from edge j (Lemma 3). Returns the node positions (T, n, 3)."""
    parents = np.asarray(parents)
    n, d = len(parents), 3
    ne, N = n - 1, n * d
    m, ell = np.asarray(masses, float), np.asarray(lengths, float)
    D = np.zeros((n, ne))
    H = np.zeros((ne, n))
    for j in range(ne):
        D[j + 1, j], D[parents[j + 1], j] = 1.0, -1.0
        for i in range(n):
            v = i
            while v > 0 and v != j + 1:
                v = parents[v]
            H[j, i] = float(v == j + 1)
    G = np.zeros((n, d))
    G[:, 2] = g
    K = np.zeros((N + ne, N + ne))
    K[:N, :N] = np.diag(np.repeat(m, d))

    def rhs(t, y):
        Q, Qd = y[:N].reshape(n, d), y[N:].reshape(n, d)
        Qe, Qe_dot = D.T @ Q, D.T @ Qd
        rd, rd1, rd2 = shape(t)
        v = -kc * (Qe - rd) - kv * (Qe_dot - rd1) + rd2
        U = v - (np.sum(Qe * v, axis=1) / ell**2)[:, None] * Qe
        F = m[:, None] * (np.outer(np.ones(n), leader(t)) / m[0] + G + H.T @ U)
        A = np.zeros((ne, N))
        for j in range(ne):
            h, k = j + 1, parents[j + 1]
            A[j, h * d:(h + 1) * d] += Qe[j]
            A[j, k * d:(k + 1) * d] -= Qe[j]
        K[:N, N:], K[N:, :N] = A.T, A
        b = np.concatenate([(F - m[:, None] * G).ravel(), -np.sum(Qe_dot**2, axis=1)])
        return np.concatenate([Qd.ravel(), np.linalg.solve(K, b)[:N]])

    y0 = np.concatenate([np.ravel(Q0), np.ravel(Qdot0)])
    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), y0, method="DOP853", t_eval=t_eval,
                    rtol=1e-11, atol=1e-11)
    assert sol.success, sol.message
    return sol.y[:N].T.reshape(-1, n, d)


def _crosscheck_case(name: str):
    """(scenario, shape(t), f_l(t)) with the task written independently of the library."""
    if name == "five_link_3d":
        sc = scenarios.five_link_3d()
        ell = np.asarray(sc.system.lengths)
        return sc, (lambda t: flapping_3d(t, ell)), (
            lambda t: np.array([0.0, 0.0, np.sin(2 * np.pi * t)]))
    sc = scenarios.random_tree(6, seed=1, dim=3)
    Rd0 = np.array(sc.desired(0.0)[0])  # a constant shape (checked below)
    zero = np.zeros_like(Rd0)
    return sc, (lambda t: (Rd0, zero, zero)), (lambda t: np.zeros(3))


CROSSCHECK_T = 2.0
_REFERENCES: dict[str, np.ndarray] = {}


def _reference(name: str) -> np.ndarray:
    """The KKT/DOP853 node positions at t = 0, 1 ms, ..., 2 s (cached per module run)."""
    if name not in _REFERENCES:
        sc, shape, leader = _crosscheck_case(name)
        s = sc.system
        _REFERENCES[name] = kkt_closed_loop(
            s.tree.parents, s.masses, s.lengths, s.gravity, sc.kc, sc.kv, shape, leader, sc.Q0,
            sc.Qdot0, np.arange(round(CROSSCHECK_T / 1e-3) + 1) * 1e-3)
    return _REFERENCES[name]


@pytest.mark.parametrize("name", ["five_link_3d", "random_tree6_3d"])
def test_controlled_3d_run_matches_independent_kkt_reference(name):
    """simulate(controlled=True) in space (RK4 at h = 1 ms, projected) against the independent
    KKT closed loop integrated by DOP853: node positions agree to 3e-10 over 2 s (measured
    3e-11 on five_link_3d, 1e-11 on the random tree: the reference's own tolerance)."""
    sc, shape, leader = _crosscheck_case(name)
    # the task written here is the scenario's task
    for t in (0.0, 0.37, 1.21):
        for mine, theirs in zip(shape(t), sc.desired(t), strict=True):
            np.testing.assert_allclose(theirs, mine, rtol=0, atol=1e-13)
        np.testing.assert_allclose(sc.leader_force(t), leader(t), rtol=0, atol=1e-15)
    Q_ref = _reference(name)
    tr = simulate(sc, CROSSCHECK_T, 1e-3, substeps=1, controlled=True)
    gap = float(np.max(np.abs(tr.Q - Q_ref)))
    moved = float(np.max(np.abs(Q_ref - Q_ref[0])))
    print(f"\n[3D cross-check] {name}: RK4 h=1ms vs KKT/DOP853 (rtol=atol=1e-11) over "
          f"{CROSSCHECK_T} s: worst node gap {gap:.2e} m (nodes move up to {moved:.2f} m)")
    assert gap <= 3e-10, f"worst node gap {gap:.3e} m"
    assert moved > 0.05
    assert np.max(np.abs(Q_ref[:, :, 1])) > 1e-2  # genuinely out of the x-z plane


@pytest.mark.parametrize("name", ["five_link_3d", "random_tree6_3d"])
def test_controlled_3d_run_is_fourth_order(name):
    """Halving the RK4 step (8 ms -> 4 ms) shrinks the gap to the reference ~16x (measured
    16.6 on five_link_3d, 16.5 on the random tree): a 4th-order method on the right equations."""
    sc, _, _ = _crosscheck_case(name)
    Q_ref = _reference(name)
    gaps = []
    for substeps in (1, 2):
        tr = simulate(sc, CROSSCHECK_T, 8e-3, substeps=substeps, controlled=True)
        gaps.append(float(np.max(np.abs(tr.Q - Q_ref[::8]))))
    ratio = gaps[0] / gaps[1]
    print(f"\n[3D cross-check order] {name}: gap h=8ms {gaps[0]:.2e}, h=4ms {gaps[1]:.2e}, "
          f"ratio {ratio:.1f}")
    assert gaps[1] > 1e-10  # well above the reference's own error, so the ratio means something
    assert 11.0 <= ratio <= 22.0, (gaps, ratio)


# --------------------------------------------------------------------------------------------
# 3. passive 3D runs
# --------------------------------------------------------------------------------------------
def spinning_3d(sc: sar_gym.Scenario, seed: int) -> sar_gym.Scenario:
    """sc with every rod spinning about a random axis (ṙ_ej = ω_j × r_ej, |ω_j| <= ~4 rad/s)
    and the root moving, built with nodes_from_edges so that eqs. (hol), (vel_const) hold."""
    rng = np.random.default_rng(seed)
    tree = sc.system.tree
    Qe = sc.system.edge_coordinates(sc.Q0)
    omega = rng.uniform(-2.5, 2.5, Qe.shape)
    Q0 = tree.nodes_from_edges(Qe, np.array([0.2, -0.1, 0.3]))
    Qdot0 = tree.nodes_from_edges(np.cross(omega, Qe), np.array([0.5, -0.3, 1.0]))
    return dataclasses.replace(sc, Q0=Q0, Qdot0=Qdot0)


_PASSIVE: dict[int, sar_gym.Trajectory] = {}


def passive_run(seed: int) -> sar_gym.Trajectory:
    if seed not in _PASSIVE:
        sc = spinning_3d(scenarios.random_tree(8, seed=seed, dim=3), seed)
        _PASSIVE[seed] = simulate(sc, 5.0, 0.005, substeps=4, controlled=False)
    return _PASSIVE[seed]


@pytest.mark.parametrize("seed", [3, 11])
def test_passive_3d_rods_keep_their_lengths(seed):
    """F = 0 in space: every sample has |r_ej| = l_j to 1e-12 and r_ej · ṙ_ej = 0 to 1e-12
    (relative to l_j max(1, |ṙ_ej|)); the rods really turn out of any plane."""
    tr = passive_run(seed)
    s = tr.scenario.system
    np.testing.assert_array_equal(tr.F, 0.0)
    res = float(np.max(s.constraint_residual(tr.Q)))
    dot = np.abs(np.einsum("tjd,tjd->tj", tr.Qe, tr.Qe_dot))
    rate = float(np.max(dot / (s.lengths * np.maximum(1.0, np.linalg.norm(tr.Qe_dot, axis=-1)))))
    print(f"\n[passive 3D] random_tree(8, seed={seed}, dim=3): length residual {res:.1e}, "
          f"rate residual {rate:.1e}")
    assert res < 1e-12 and rate < 1e-12
    assert np.ptp(tr.Qe[..., 1]) > 0.1 and np.min(np.linalg.norm(tr.Qe_dot[0], axis=-1)) > 0.05


@pytest.mark.parametrize("seed", [3, 11])
def test_passive_3d_energy_and_momentum(seed):
    """Only gravity and the workless rods act: E = T + V is conserved to 1e-9 of E0 and of the
    kinetic energy over 5 s (dt = 5 ms, 4 RK4 substeps; measured <= 5e-11), the horizontal
    momentum (x, y) is constant to 1e-12 and the vertical one falls as p0 - M g t."""
    tr = passive_run(seed)
    s = tr.scenario.system
    E = s.energy(tr.Q, tr.Qdot)
    kinetic0 = 0.5 * np.sum(s.masses[:, None] * tr.Qdot[0] ** 2)
    drift = float(np.max(np.abs(E - E[0])))
    print(f"\n[passive 3D] random_tree(8, seed={seed}, dim=3) over 5 s: energy drift "
          f"{drift:.2e} J = {drift / abs(E[0]):.1e} of |E0| = {drift / kinetic0:.1e} of T0 "
          f"({kinetic0:.2f} J)")
    assert kinetic0 > 0.1
    assert drift / abs(E[0]) <= 1e-9 and drift / kinetic0 <= 1e-9, drift
    p = np.einsum("i,tid->td", s.masses, tr.Qdot)
    np.testing.assert_allclose(p[:, :2], np.broadcast_to(p[0, :2], p[:, :2].shape), rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(p[:, 2], p[0, 2] - s.total_mass * s.gravity * tr.t, rtol=0,
                               atol=1e-10)


# --------------------------------------------------------------------------------------------
# 4. the desired shape in space
# --------------------------------------------------------------------------------------------
_angles = st.floats(-3.0, 3.0, allow_nan=False)
_amplitudes = st.floats(-1.5, 1.5, allow_nan=False)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 4).flatmap(lambda k: st.tuples(
    st.lists(st.floats(0.05, 2.0), min_size=k, max_size=k),
    *(st.lists(s, min_size=k, max_size=k) for s in (_angles, _amplitudes, _angles) * 2),
    st.floats(0.0, 3.0), st.floats(-5.0, 5.0))))
def test_edge_angle_shape_3d_derivatives_match_finite_differences(params):
    """EdgeAngleShape(dim=3): |r_d| = l_j, ṙ_d ⊥ r_d, and ṙ_d, r̈_d equal central finite
    differences of r_d (h = 1e-4) to l (1e-6 + 3e-8 s^4), s = 1 + ω(|A| + |B|) the angular rate
    scale: ~10x the differences' own truncation error, and far below any missing chain-rule
    term (O(l ω² A B))."""
    ell, phi0, amp, phase, chi0, chi_amp, chi_phase, omega, t = params
    shape = EdgeAngleShape(ell, phi0, amp, omega, phase, dim=3, chi0=chi0,
                           chi_amplitude=chi_amp, chi_phase=chi_phase)
    h = 1e-4
    Rd, Rd_dot, Rd_ddot = shape(t)
    plus, minus = shape(t + h)[0], shape(t - h)[0]
    ell = np.asarray(ell)
    s = 1 + omega * (np.abs(amp) + np.abs(chi_amp))
    assert Rd.shape == Rd_dot.shape == Rd_ddot.shape == (len(ell), 3)
    np.testing.assert_allclose(np.linalg.norm(Rd, axis=-1), ell, rtol=1e-14)
    assert np.all(np.abs(np.sum(Rd * Rd_dot, axis=-1)) <= 1e-14 * ell**2 * s)
    tol = (ell * (1e-6 + 3e-8 * s**4))[:, None]
    assert np.all(np.abs(Rd_dot - (plus - minus) / (2 * h)) <= tol)
    assert np.all(np.abs(Rd_ddot - (plus - 2 * Rd + minus) / h**2) <= tol)


def test_five_link_3d_desired_shape_leaves_the_plane():
    """five_link_3d's Q_e,d: in the x-z plane at t = 0 (where it equals five_link(dim=3)'s),
    leaving it at once (ẏ ≠ 0 at t = 0), and out of plane (y ≠ 0) for 0 < t < 1 on every wing;
    its projection on x-z keeps the paper's flap angles, and the centre rod stays (0, 0, l)."""
    sc = scenarios.five_link_3d()
    Rd0, Rd_dot0, _ = sc.desired(0.0)
    np.testing.assert_allclose(Rd0[:, 1], 0.0, atol=1e-15)
    np.testing.assert_allclose(Rd0, scenarios.five_link(dim=3).desired(0.0)[0], atol=1e-15)
    wings = [0, 1, 3, 4]
    assert np.all(np.abs(Rd_dot0[wings, 1]) > 0.1)
    t = np.linspace(0.02, 0.98, 49)
    Rd = sc.desired(t)[0]
    assert np.all(np.abs(Rd[:, wings, 1]) > 1e-3)
    np.testing.assert_allclose(Rd[:, 2], np.broadcast_to([0.0, 0.0, 0.3], Rd[:, 2].shape),
                               atol=1e-15)
    theta = 3 * np.pi / 16 * np.cos(np.pi * t) + np.pi / 16
    phi = np.arctan2(Rd[..., 2], Rd[..., 0])
    np.testing.assert_allclose(np.cos(phi - (FLAP_BASE + FLAP_SIGN * theta[:, None])), 1.0,
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(Rd, axis=-1), 0.3, rtol=1e-14)


# --------------------------------------------------------------------------------------------
# 5. the env API in space
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("env_id", "kwargs"), [
    (FIVE3D, {}), (FIVE3D, {"action_mode": "projected"}), (TREE3D, {}),
    (TREE3D, {"tree_seed": None}), (TREE3D, {"tree_seed": None, "action_mode": "projected"}),
    (CART, {}), ("sar_gym/FiveLink-v0", {"dim": 3}),
], ids=["five3d", "five3d_projected", "tree3d", "tree3d_varies", "tree3d_varies_projected",
        "cart", "five_dim3"])
def test_spatial_env_checker_passes(env_id, kwargs):
    """Gymnasium's env checker accepts the 3D ids (and the cart), without warnings."""
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)] == []


@pytest.mark.parametrize(("kwargs", "obs", "act", "per_rod"), [
    ({}, 90, 10, 18), ({"action_mode": "projected"}, 75, 15, 15)])
def test_five_link_3d_spaces_and_bounds(kwargs, obs, act, per_rod):
    """FiveLink3D: 18 numbers per rod tangential (5 three-vectors and the frame b_j), 15
    projected; actions 2 or 3 per rod; observations finite and in bounds over random steps."""
    env = gym.make(FIVE3D, **kwargs)
    spec = env.unwrapped.sar_spec
    assert env.observation_space.shape == (obs,) and env.action_space.shape == (act,)
    assert spec.obs.per_rod == per_rod and spec.dim == 3
    o, info = env.reset(seed=4)
    assert info["node_positions"].shape == (6, 3) and info["forces"].shape == (6, 3)
    assert info["leader_force"].shape == (3,)
    env.action_space.seed(4)
    for _ in range(25):
        assert np.all(np.isfinite(o)) and env.observation_space.contains(o)
        o, r, term, _, info = env.step(env.action_space.sample())
        assert not term and np.isfinite(r)
    direction = spec.obs.field(o, "direction")
    np.testing.assert_allclose(np.linalg.norm(direction, axis=-1), 1.0, atol=1e-6)


# --------------------------------------------------------------------------------------------
# 6. tangential against projected
# --------------------------------------------------------------------------------------------
def _tangential_vs_projected(frame_from_obs: bool, steps: int = 15, dt: float = 0.02) -> float:
    """Step a tangential FiveLink3D with random a, and a projected one from the same seed with
    the world vector a1 b_j + a2 r̂_j × b_j; returns the worst state gap over the steps."""
    tan = gym.make(FIVE3D, leader_force="random", dt=dt)
    proj = gym.make(FIVE3D, leader_force="random", action_mode="projected", dt=dt)
    o, _ = tan.reset(seed=12)
    proj.reset(seed=12)
    Q = tan.unwrapped.state.Q
    np.testing.assert_array_equal(Q, proj.unwrapped.state.Q)
    layout = tan.unwrapped.sar_spec.obs
    parents = tan.unwrapped.system.tree.parents
    r_hat = unit(rods(Q, parents))
    b = my_seed_frame(r_hat)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(steps):
        # |a_j| <= 0.7: the world vector's components stay within [-1, 1], so neither clips
        a = 0.7 * unit(rng.normal(size=(5, 2))) * rng.uniform(0, 1, (5, 1))
        if frame_from_obs:
            b_use = layout.field(o, "frame").astype(float)
            r_use = layout.field(o, "direction").astype(float)
        else:
            b_use, r_use = b, r_hat
        world = a[:, :1] * b_use + a[:, 1:] * np.cross(r_use, b_use)
        assert np.max(np.abs(world)) <= 1.0
        o, *_ = tan.step(a.reshape(-1))
        proj.step(world.reshape(-1))
        (Qt, Qdt, tt), (Qp, Qdp, tp) = tan.unwrapped.state, proj.unwrapped.state
        assert tt == tp
        worst = max(worst, float(np.max(np.abs(Qt - Qp))), float(np.max(np.abs(Qdt - Qdp))))
        new_r = unit(rods(Qt, parents))
        b, r_hat = my_transport(b, r_hat, new_r), new_r
    return worst


def test_tangential_is_the_frame_world_vector_turning_with_the_rod():
    """At the start of a period the tangential push u_max (a1 b_j + a2 r̂_j × b_j) is the
    projected mode's u_max P_j w_j with that world vector; within the period the tangential
    one turns with the rod (r̂_j × b_j is recomputed at every RK stage, as n̂_j is in the plane)
    while the projected one is held. So the two runs differ, by a gap that shrinks at least
    fourfold when dt halves (a push that turns with the rod differs from a held one by
    O(dt²) per period in the velocity), and the observation's float32 frame gives the same."""
    coarse = _tangential_vs_projected(frame_from_obs=False)
    fine = _tangential_vs_projected(frame_from_obs=False, dt=0.01)
    rounded = _tangential_vs_projected(frame_from_obs=True)
    print(f"\n[tangential vs projected] worst state gap over 15 steps: {coarse:.1e} at dt 0.02, "
          f"{fine:.1e} at dt 0.01; {rounded:.1e} from the float32 obs frame")
    assert 0.0 < coarse <= 1e-3, coarse
    assert fine <= coarse / 4, (coarse, fine)
    assert abs(rounded - coarse) <= 1e-6, (rounded, coarse)


# --------------------------------------------------------------------------------------------
# 7. the transported frame
# --------------------------------------------------------------------------------------------
def test_frame_is_unit_orthogonal_and_transported_on_five_link_3d():
    """After every step of FiveLink3D under random actions, b_j is unit and ⊥ r̂_j to 1e-12,
    equals the minimal-rotation transport of the previous b_j (written here) to 1e-12, and the
    observation's frame field is b_j in float32; reset and set_state seed it as documented."""
    env = gym.make(FIVE3D)
    o, _ = env.reset(seed=5)
    layout = env.unwrapped.sar_spec.obs
    parents = env.unwrapped.system.tree.parents
    r_hat = unit(rods(env.unwrapped.state.Q, parents))
    b = frame64(env)
    np.testing.assert_allclose(b, my_seed_frame(r_hat), rtol=0, atol=1e-15)
    rng = np.random.default_rng(1)
    for _ in range(40):
        o, *_ = env.step(rng.uniform(-1, 1, 10))
        new_r = unit(rods(env.unwrapped.state.Q, parents))
        b_env = frame64(env)
        assert np.max(np.abs(np.linalg.norm(b_env, axis=-1) - 1.0)) <= 1e-12
        assert np.max(np.abs(np.sum(b_env * new_r, axis=-1))) <= 1e-12
        np.testing.assert_allclose(b_env, my_transport(b, r_hat, new_r), rtol=0, atol=1e-12)
        np.testing.assert_array_equal(layout.field(o, "frame"), b_env.astype(np.float32))
        b, r_hat = b_env, new_r
    Q, Qdot, _ = env.unwrapped.state
    env.unwrapped.set_state(Q, Qdot, 1.0)  # a placement re-seeds from the direction alone
    np.testing.assert_allclose(frame64(env), my_seed_frame(new_r), rtol=0, atol=1e-15)


def test_frame_turns_with_the_rod_through_the_poles_where_the_spherical_basis_flips():
    """A pinned TwoLink in space, rod 1 starting 0.03 rad off straight up and pushed with a
    constant tangential action a = (1, 0): it accelerates along a great circle through ±y and
    within 0.03 rad of ±z, several revolutions. The transported b_j stays the unit tangent of
    that circle (to 1e-9) and turns between steps by exactly the rod's own turning angle (no
    flips), while the spherical basis e_φ along the same sampled path jumps by ~π at the poles.
    """
    env = gym.make("sar_gym/TwoLink-v0", dim=3, root="pinned", leader_force="none")
    env.reset(seed=0)
    ell = env.unwrapped.system.lengths
    r0 = np.array([unit(np.array([0.03, 0.0, 1.0])), unit(np.array([1.0, 0.2, -0.3]))])
    Q = np.vstack([np.zeros(3), ell[:, None] * r0])
    env.unwrapped.set_state(Q, np.zeros_like(Q))
    parents = env.unwrapped.system.tree.parents
    dirs, frames = [unit(rods(Q, parents))], [frame64(env)]
    np.testing.assert_allclose(frames[0][0], [0.0, 1.0, 0.0], atol=1e-15)  # the seed: y
    for _ in range(60):
        _, _, term, _, info = env.step(np.array([1.0, 0.0, 0.4, -0.7]))
        assert not term
        np.testing.assert_array_equal(info["node_positions"][0], 0.0)  # pinned
        dirs.append(unit(rods(info["node_positions"], parents)))
        frames.append(frame64(env))
    dirs, frames = np.array(dirs), np.array(frames)  # (T, 2, 3)
    r, b = dirs[:, 0], frames[:, 0]
    # the path: a great circle in the plane of r0 and y, passing ±y and near ±z
    normal = unit(np.cross(r[0], [0.0, 1.0, 0.0]))
    assert np.max(np.abs(r @ normal)) <= 1e-9
    turned = float(np.sum(angle(r[:-1], r[1:])))
    assert turned > 4 * np.pi, turned  # two revolutions at least
    phase = np.unwrap(np.arctan2(r @ np.cross(normal, r[0]), r @ r[0]))
    for target in (np.pi / 2, np.pi, 3 * np.pi / 2, 2 * np.pi):  # crosses y, -z, -y, +z
        assert phase.min() < target < phase.max()
    # b_j is the circle's unit tangent, in the direction of motion
    tangent = unit(np.cross(normal, r))
    np.testing.assert_allclose(b, tangent, rtol=0, atol=1e-9)
    # every rod: b_j turns by no more than the rod (slack 1e-9), and no less
    for j in range(2):
        d_b = angle(frames[:-1, j], frames[1:, j])
        d_r = angle(dirs[:-1, j], dirs[1:, j])
        assert np.all(d_b <= d_r + 1e-9), np.max(d_b - d_r)
        np.testing.assert_allclose(np.linalg.norm(frames[:, j], axis=-1), 1.0, atol=1e-12)
        assert np.max(np.abs(np.sum(frames[:, j] * dirs[:, j], axis=-1))) <= 1e-12
    np.testing.assert_allclose(angle(b[:-1], b[1:]), angle(r[:-1], r[1:]), atol=1e-9)
    # the spherical basis e_φ = (-sin φ, cos φ, 0), φ = atan2(y, x), along the same samples
    phi = np.arctan2(r[:, 1], r[:, 0])
    e_phi = np.stack([-np.sin(phi), np.cos(phi), 0 * phi], axis=-1)
    excess = angle(e_phi[:-1], e_phi[1:]) - angle(r[:-1], r[1:])
    worst_b = float(np.max(angle(b[:-1], b[1:]) - angle(r[:-1], r[1:])))
    print(f"\n[frame at the poles] rod turned {turned / (2 * np.pi):.2f} rev, max step "
          f"{np.max(angle(r[:-1], r[1:])):.2f} rad; transported b: max excess turn "
          f"{worst_b:.1e} rad; spherical e_phi: max excess turn {np.max(excess):.2f} rad")
    assert np.max(excess) > 2.0  # the spherical basis flips at the poles
    assert np.sum(excess > 1.0) >= 2  # at each pole passage, not once by accident


# --------------------------------------------------------------------------------------------
# 8. the paper's baseline in space
# --------------------------------------------------------------------------------------------
def _baseline_run(env_id: str, steps: int = 500, exact: bool = False, **kwargs):
    """Run the DecentralizedController for ``steps`` from the paper's start; returns the node
    positions (T, n, d), the edge errors (T, n-1) and the rewards. ``exact``: feed it the
    controller's own float64 actions rather than predict's float32 ones."""
    env = gym.make(env_id, initial_state="paper", **kwargs)
    ctrl = DecentralizedController(env)
    o, info = env.reset(seed=0)
    Q, err, rew = [info["node_positions"]], [info["edge_error"]], []
    for _ in range(steps):
        if exact:
            a = _float64_actions(env, ctrl, o)
        else:
            a, _ = ctrl.predict(o)
        o, r, term, _, info = env.step(a)
        assert not term
        Q.append(info["node_positions"])
        err.append(info["edge_error"])
        rew.append(r)
    return np.array(Q), np.array(err), np.array(rew)


def _float64_actions(env, ctrl, o) -> np.ndarray:
    """The controller's U expressed as the env's action without float32 rounding (the frame
    in float64 from the env's state)."""
    spec = env.unwrapped.sar_spec
    parents = env.unwrapped.system.tree.parents
    r_hat = unit(rods(env.unwrapped.state.Q, parents))
    U = ctrl.edge_inputs(o)[0]
    # U is ⊥ the observation's float32 direction; make it ⊥ the state's, as both modes apply it
    U = U - np.sum(U * r_hat, -1, keepdims=True) * r_hat
    if spec.action_mode == "projected":
        return (U / spec.u_max).reshape(-1)
    b = frame64(env)
    a = np.stack([np.sum(U * b, -1), np.sum(U * np.cross(r_hat, b), -1)], -1) / spec.u_max
    return a.reshape(-1)


def test_baseline_tracks_five_link_3d():
    """The paper's law as a policy on FiveLink3D from the paper's start: the RMS edge error over
    the 500-step episode is below 0.1 m (measured ~0.07 m: the start is ~0.5 m off), the last
    second's below 0.02 m, and it never saturates."""
    Q, err, rew = _baseline_run(FIVE3D)
    rms = float(np.sqrt(np.mean(err[1:] ** 2)))
    late = float(np.sqrt(np.mean(err[-50:] ** 2)))
    print(f"\n[baseline 3D] FiveLink3D-v0, paper start, 500 steps: RMS edge error {rms:.4f} m, "
          f"last 1 s {late:.4f} m, max at start {err[0].max():.3f} m, mean reward "
          f"{rew.mean():.4f}")
    assert rms < 0.1, rms
    assert late < 0.02, late
    assert np.max(np.abs(Q[:, :, 1])) > 0.05  # it flaps out of plane


def test_baseline_tangential_and_projected_agree_in_space():
    """Its tangential and projected actions drive nearly the same trajectory: they push alike at
    the start of each period, and the tangential push then turns with the rod (see
    test_tangential_is_the_frame_world_vector_turning_with_the_rod); measured 2.7e-5 m over 200
    steps."""
    gaps = {}
    for exact in (True, False):
        Qt, *_ = _baseline_run(FIVE3D, 200, exact)
        Qp, *_ = _baseline_run(FIVE3D, 200, exact, action_mode="projected")
        gaps[exact] = float(np.max(np.abs(Qt - Qp)))
    print(f"\n[baseline 3D] tangential vs projected over 500 steps: {gaps[True]:.1e} (float64 "
          f"actions), {gaps[False]:.1e} (predict, float32 actions)")
    assert gaps[True] <= 1e-4, gaps
    assert abs(gaps[False] - gaps[True]) <= 1e-6, gaps


@pytest.mark.parametrize("mode", [
    "projected",
    "tangential",
])
def test_baseline_on_planar_task_in_space_equals_planar_env(mode):
    """On FiveLink-v0 with dim=3 the baseline's run is the planar env's run, (x, y) -> (x, 0, y):
    y stays exactly 0 and positions, edge errors and rewards agree to 1e-12 (projected) and
    1e-7 (tangential: the controller forms the same u_j·n̂_j as u_j·(r̂_j × y) in space, which
    can round to another float32 action; measured 4.8e-9 m over 250 steps, while one step with
    the same action agrees to 1e-12, see the next test)."""
    Q2, err2, rew2 = _baseline_run("sar_gym/FiveLink-v0", 250, action_mode=mode)
    Q3, err3, rew3 = _baseline_run("sar_gym/FiveLink-v0", 250, action_mode=mode, dim=3)
    np.testing.assert_array_equal(Q3[..., 1], 0.0)
    gap = float(np.max(np.abs(Q3[..., [0, 2]] - Q2)))
    print(f"\n[baseline planar embedding] FiveLink-v0 {mode}, dim=3 vs 2D over 250 steps: "
          f"max |dQ| = {gap:.1e} m")
    tol = 1e-12 if mode == "projected" else 1e-7
    assert gap <= tol, gap
    np.testing.assert_allclose(err3, err2, rtol=0, atol=tol)
    np.testing.assert_allclose(rew3, rew2, rtol=1e-10 if mode == "projected" else 1e-6,
                               atol=tol)


@pytest.mark.parametrize("mode", [
    "projected",
    "tangential",
])
def test_one_step_of_planar_task_in_space_equals_planar_env(mode):
    """One TwoLink step from rods spinning at ±5 rad/s under a full push: the dim=3 env's next
    state is the planar env's, (x, y) -> (x, 0, y), to 1e-12 (a = 1 in the plane is
    a = (0, 1) on the frame b_j = y tangentially, and (1, 0) -> (1, 0, 0) projected)."""
    kw = {"initial_state": "paper", "leader_force": "none", "action_mode": mode}
    e2, e3 = gym.make("sar_gym/TwoLink-v0", **kw), gym.make("sar_gym/TwoLink-v0", dim=3, **kw)
    e2.reset(seed=0)
    e3.reset(seed=0)
    Q = np.array([[0.0, 0.0], [0.0, -0.1], [0.0, -0.1]])
    Qdot = np.array([[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0]])
    e2.unwrapped.set_state(Q, Qdot)
    e3.unwrapped.set_state(np.insert(Q, 1, 0.0, axis=1), np.insert(Qdot, 1, 0.0, axis=1))
    a2, a3 = ((np.ones(2), np.array([0.0, 1.0, 0.0, 1.0])) if mode == "tangential"
              else (np.array([1.0, 0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])))
    e2.step(a2)
    e3.step(a3)
    (Q2, Qd2, _), (Q3, Qd3, _) = e2.unwrapped.state, e3.unwrapped.state
    np.testing.assert_array_equal(Q3[:, 1], 0.0)
    gap = max(float(np.max(np.abs(Q3[:, [0, 2]] - Q2))),
              float(np.max(np.abs(Qd3[:, [0, 2]] - Qd2))))
    print(f"\n[one step, planar embedding] TwoLink {mode}: |d(Q, Qdot)| = {gap:.1e}")
    assert gap <= 1e-12, gap


# --------------------------------------------------------------------------------------------
# 9. the vector env in space
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs", [{}, {"action_mode": "projected"}],
                         ids=["tangential", "projected"])
def test_vector_env_3d_equals_single_envs(kwargs):
    """make_vec(FiveLink3D, 3, vector_entry_point): sub-env i is the single env seeded s + i,
    observations (the frame included) and rewards bit for bit over 20 steps."""
    vec = gym.make_vec(FIVE3D, 3, vectorization_mode="vector_entry_point", **kwargs)
    singles = [gym.make(FIVE3D, **kwargs) for _ in range(3)]
    obs, _ = vec.reset(seed=21)
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=21 + i)
        np.testing.assert_array_equal(obs[i], o)
    rng = np.random.default_rng(2)
    for _ in range(20):
        a = rng.uniform(-1, 1, (3, *singles[0].action_space.shape)).astype(np.float32)
        obs, rew, term, _, _ = vec.step(a)
        assert not term.any()
        for i, env in enumerate(singles):
            o, r, *_ = env.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r
    vec.close()


# --------------------------------------------------------------------------------------------
# 10. the conditions in space
# --------------------------------------------------------------------------------------------
CONDITIONS_3D = {
    "mass_range": {"mass_range": (0.8, 1.2)},
    "obs_noise": {"obs_noise": 0.01},
    "action_delay": {"action_delay": 1},
    "push": {"push_force": 1.0, "push_prob": 0.5},
    "no_feedforward": {"leader_feedforward": "none"},
}


def _run(env_id, seed, actions, **kwargs):
    env = gym.make(env_id, **kwargs)
    o, _ = env.reset(seed=seed)
    out = [(o, None)]
    for a in actions:
        o, r, term, _, info = env.step(a)
        assert not term, info.get("termination_reason")
        assert np.all(np.isfinite(o)) and np.isfinite(r)
        out.append((o, info))
    return env, out


@pytest.mark.parametrize("name", list(CONDITIONS_3D))
def test_conditions_run_seeded_in_space(name):
    """FiveLink3D under each condition: 50 steps without failure, the same seed gives the same
    observations, and the condition changes the run."""
    actions = 0.5 * np.random.default_rng(3).uniform(-1, 1, (50, 10))
    kw = CONDITIONS_3D[name]
    env, a = _run(FIVE3D, 7, actions, **kw)
    _, b = _run(FIVE3D, 7, actions, **kw)
    _, plain = _run(FIVE3D, 7, actions)
    for (oa, _), (ob, _) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
    differs = any(not np.array_equal(oa, op) for (oa, _), (op, _) in zip(a, plain, strict=True))
    assert differs, f"{name} changed nothing"
    if name == "mass_range":
        ratio = env.unwrapped.masses / env.unwrapped.nominal_masses
        assert np.all((ratio >= 0.8) & (ratio <= 1.2)) and np.ptp(ratio) > 0
    if name == "push":
        dF = [np.max(np.abs(ia["forces"] - ip["forces"])) for (_, ia), (_, ip) in
              zip(a[1:], plain[1:], strict=True)]
        assert max(dF) > 0.5


def test_action_delay_in_space_shifts_the_actions():
    """action_delay=1 with actions a_0, a_1, ... is the undelayed env with 0, a_0, a_1, ...
    (each action acts on the frame of the step where it is applied)."""
    actions = 0.5 * np.random.default_rng(4).uniform(-1, 1, (20, 10))
    _, delayed = _run(FIVE3D, 9, actions, action_delay=1)
    _, shifted = _run(FIVE3D, 9, np.vstack([np.zeros((1, 10)), actions[:-1]]))
    for (od, _), (os_, _) in zip(delayed, shifted, strict=True):
        np.testing.assert_array_equal(od, os_)


def test_pushes_are_spatial():
    """Pushes act in 3D: the in-plane task FiveLink-v0 with dim=3 stays exactly in the x-z plane
    without pushes, and leaves it (node and force y ≠ 0) when pushed."""
    actions = np.zeros((50, 10))
    _, calm = _run("sar_gym/FiveLink-v0", 2, actions, dim=3, initial_state="paper")
    _, pushed = _run("sar_gym/FiveLink-v0", 2, actions, dim=3, initial_state="paper",
                     push_force=1.0, push_prob=0.5)
    for _, info in calm[1:]:
        np.testing.assert_array_equal(info["node_positions"][:, 1], 0.0)
        np.testing.assert_array_equal(info["forces"][:, 1], 0.0)
    y = max(np.max(np.abs(info["node_positions"][:, 1])) for _, info in pushed[1:])
    fy = max(np.max(np.abs(info["forces"][:, 1])) for _, info in pushed[1:])
    assert y > 1e-3 and fy > 0.1, (y, fy)


# --------------------------------------------------------------------------------------------
# 11. the cart on its rail, and a pinned root
# --------------------------------------------------------------------------------------------
def test_cart_stays_on_rail_moves_and_the_baseline_tracks():
    """CartPendulums-v0 under the baseline for 500 steps from rest: the cart's height is exactly
    0 at every step, it moves along x under f_l = (1.5 cos(πt/2), 0), and the pendulums track
    their swinging angles (measured figures printed)."""
    env = gym.make(CART, initial_state="paper")
    ctrl = DecentralizedController(env)
    o, info = env.reset(seed=0)
    x, err = [info["node_positions"][0, 0]], [info["edge_error"]]
    for _ in range(500):
        o, _, term, trunc, info = env.step(ctrl.predict(o)[0])
        assert not term
        assert info["node_positions"][0, 1] == 0.0
        x.append(info["node_positions"][0, 0])
        err.append(info["edge_error"])
    assert trunc
    x, err = np.array(x), np.array(err)
    final, late = float(err[-1].max()), float(np.sqrt(np.mean(err[-100:] ** 2)))
    rms = float(np.sqrt(np.mean(err[1:] ** 2)))
    print(f"\n[cart] x range [{x.min():.3f}, {x.max():.3f}] m; edge error: start "
          f"{err[0].max():.3f} m, RMS {rms:.4f} m, last 2 s RMS {late:.2e} m, final {final:.2e} m")
    assert np.ptp(x) > 0.1
    assert final < 0.01 and late < 0.01


def test_cart_rail_holds_under_random_actions():
    """The rail holds whatever the follower inputs: node 0's height stays exactly 0 and its
    vertical velocity exactly 0."""
    env = gym.make(CART, leader_force="random")
    env.reset(seed=3)
    env.action_space.seed(3)
    for _ in range(100):
        *_, term, _, info = env.step(env.action_space.sample())
        assert not term
        assert info["node_positions"][0, 1] == 0.0
        assert env.unwrapped.state.Qdot[0, 1] == 0.0


@pytest.mark.parametrize("kwargs", [{}, {"dim": 3}], ids=["2d", "3d"])
def test_pinned_root_never_moves(kwargs):
    """TwoLink-v0 with root="pinned": node 0 stays exactly where it started, under the leader
    force and random actions, while the rods move."""
    env = gym.make("sar_gym/TwoLink-v0", root="pinned", **kwargs)
    _, info = env.reset(seed=1)
    q0 = info["node_positions"][0].copy()
    env.action_space.seed(1)
    moved = 0.0
    for _ in range(100):
        *_, term, _, info = env.step(env.action_space.sample())
        assert not term
        np.testing.assert_array_equal(info["node_positions"][0], q0)
        np.testing.assert_array_equal(env.unwrapped.state.Qdot[0], 0.0)
        moved = max(moved, float(np.max(np.abs(info["node_positions"][1:] - q0))))
    assert moved > 0.05


# --------------------------------------------------------------------------------------------
# 12. the PettingZoo face in space
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "k", "obs"), [({}, 2, 36), ({"action_mode": "projected"}, 3,
                                                                  30)])
def test_parallel_env_3d_api(kwargs, k, obs):
    """sar_gym.parallel_env(FiveLink3D) passes PettingZoo's parallel API test; each rod agent
    acts with 2 numbers on its frame (3 projected) and sees its row and its upstream rod's."""
    from pettingzoo.test import parallel_api_test

    env = sar_gym.parallel_env(FIVE3D, **kwargs)
    assert env.possible_agents == [f"rod_{j}" for j in range(1, 6)]
    for agent in env.possible_agents:
        assert env.action_space(agent).shape == (k,)
        assert env.observation_space(agent).shape == (obs,)
    parallel_api_test(env, num_cycles=30)


# --------------------------------------------------------------------------------------------
# 13. bad input
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("env_id", "kwargs"), [
    (FIVE3D, {"dim": 2}), (CART, {"dim": 3}), ("sar_gym/FiveLink-v0", {"dim": 4}),
    ("sar_gym/TwoLink-v0", {"dim": 1}), ("sar_gym/TwoLink-v0", {"dim": True}),
    ("sar_gym/TwoLink-v0", {"root": "x"}), (FIVE3D, {"root": "fixed"}),
], ids=["five3d_dim2", "cart_dim3", "dim4", "dim1", "dim_bool", "root_x", "root_fixed"])
def test_bad_dim_or_root_raises(env_id, kwargs):
    with pytest.raises(ValueError):
        gym.make(env_id, **kwargs)


def test_bad_spatial_input_raises():
    """Scenarios and shapes refuse a dim other than 2 or 3, an out-of-plane angle in the plane;
    a callable leader force returning a planar (2,) vector in space raises ValueError."""
    for make in (scenarios.two_link, scenarios.five_link):
        with pytest.raises(ValueError):
            make(dim=4)
    with pytest.raises(ValueError):
        scenarios.random_tree(4, 0, dim=4)
    with pytest.raises(ValueError):
        EdgeAngleShape([0.1], [0.0], dim=4)
    with pytest.raises(ValueError):
        EdgeAngleShape([0.1], [0.0], chi0=0.2)
    env = gym.make(FIVE3D, leader_force=lambda t: np.zeros(2))
    with pytest.raises(ValueError):
        env.reset(seed=0)
    ok = gym.make(FIVE3D, leader_force=lambda t: np.array([0.0, 0.0, np.sin(t)]))
    ok.reset(seed=0)
    ok.step(np.zeros(10))
