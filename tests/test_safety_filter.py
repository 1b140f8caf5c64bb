"""The CBF-QP safety filter (sar_gym/safety_filter.py, issue 20 item 4).

Everything runs on real envs: the affine map Q̈(a) is checked against the env's own step, the QP's
answer against its rows and against random feasible actions, and the filter against the paper's
law on a chain whose last rod swings into its first.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import sar_gym  # noqa: F401  (registers the ids)
from sar_gym import geometry
from sar_gym.baselines import DecentralizedController, SafetyFilter
from sar_gym.safety_filter import SafetyShield, box_rows

ROW_TOL = 1e-6


def chain_env(**kwargs):
    """Chain-v0 with three rods (rods 0 and 2 are a pair), no leader force, 1 cm rods."""
    return gym.make("sar_gym/Chain-v0", n_links=3, collisions="cost", rod_radius=0.01,
                    leader_force="none", **kwargs)


def fold_state(env, angles, rates):
    """(Q, Q̇) of the chain with its rods at planar ``angles`` turning at ``rates`` (rad/s)."""
    system = env.unwrapped.system
    ell = system.lengths[:, None]
    angles, rates = np.asarray(angles, float), np.asarray(rates, float)
    r = np.stack([np.cos(angles), np.sin(angles)], -1)
    r_dot = rates[:, None] * np.stack([-np.sin(angles), np.cos(angles)], -1)
    return (system.tree.nodes_from_edges(ell * r), system.tree.nodes_from_edges(ell * r_dot))


# Rod 0 along +x, rod 1 up, rod 2 pointing down-left from the top and turning towards rod 0 at
# 3 rad/s: the law's shortest rotation back to the level chain sweeps rod 2 through rod 0.
APPROACH = ([0.0, np.pi / 2, 3.6], [0.0, 0.0, 3.0])


def run(env, policy, steps, state=APPROACH):
    """Episode cost and smallest clearance of ``policy`` from ``state`` over ``steps`` steps."""
    env.reset(seed=0)
    env.unwrapped.set_state(*fold_state(env, *state))
    obs = env.unwrapped.observation()
    cost, smallest = 0.0, np.inf
    for _ in range(steps):
        a, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(a)
        cost += info["cost"]
        smallest = min(smallest, info["min_clearance"])
        assert not (terminated or truncated)
    return cost, smallest


@pytest.fixture(scope="module")
def chain():
    return chain_env()


# -- the dynamics come from the kernel -----------------------------------------------------------
@pytest.mark.parametrize("kwargs", [{}, {"dim": 3}, {"action_mode": "projected"},
                                    {"root": "pinned"}])
def test_acceleration_map_is_the_env_step(kwargs):
    """Q̈_0 + Σ a_i B_i equals the env's own (Q̇(t + dt) − Q̇(t)) / dt over a tiny period, in the
    plane, in space (on the rods' frames), with projected inputs and with a pinned root."""
    dt = 1e-4
    env = gym.make("sar_gym/FiveLink-v0", dt=dt, substeps=1, **kwargs)
    obs, _ = env.reset(seed=3)
    f = SafetyFilter(env)
    u = env.unwrapped
    s0 = u.state
    frame = u.sar_spec.obs.field(obs.astype(float), "frame") if u.sar_spec.obs.frame else None
    A0, B = f.acceleration_map(s0.Q, s0.Qdot, frame, f._leader_force())
    a = np.random.default_rng(0).uniform(-1, 1, env.action_space.shape)
    predicted = A0 + np.einsum("i,ind->nd", a, B)
    env.step(a)
    measured = (u.state.Qdot - s0.Qdot) / dt
    # the difference quotient is first order: its error is about |jerk| dt / 2
    assert np.abs(measured - predicted).max() < 2e-4 * np.abs(predicted).max() + 2e-3


# -- the QP ---------------------------------------------------------------------------------------
def test_no_active_constraint_returns_the_nominal_action_exactly():
    """Far from any collision, predict is the paper's law bitwise, and filter(a) is a."""
    env = gym.make("sar_gym/FiveLink-v0", collisions="cost")
    f, law = SafetyFilter(env), DecentralizedController(env)
    obs, _ = env.reset(seed=1, options={"initial_state": "paper"})
    for _ in range(20):
        a, _ = f.predict(obs)
        assert f.last.status == "nominal"
        np.testing.assert_array_equal(a, law.predict(obs)[0])
        obs, *_ = env.step(a)
    a_nom = np.linspace(-0.9, 0.9, 5)
    np.testing.assert_array_equal(f.filter(a_nom), a_nom)


def binding_state(env):
    """The approach state a few steps in, where the filter's rows bind."""
    env.reset(seed=0)
    env.unwrapped.set_state(*fold_state(env, *APPROACH))
    return env.unwrapped.observation()


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
def test_qp_solution_satisfies_the_rows_and_is_the_closest(chain, a_nom, other):
    """The solution meets every ECBF row and the box, and no feasible action is closer to the
    nominal one (here: a random action pulled into the feasible set along a segment)."""
    binding_state(chain)
    f = SafetyFilter(chain)
    a_nom = np.array(a_nom)
    a = f.filter(a_nom)
    u = chain.unwrapped
    s = u.state
    A0, B = f.acceleration_map(s.Q, s.Qdot, None, f._leader_force())
    G, b, who = f.cbf_rows(s.Q, s.Qdot, A0, B)
    assert len(b) >= 1 and np.all(who[:, 1] >= 0)  # the pair (0, 2) is within the margin
    scale = np.linalg.norm(G, axis=1)
    assert np.all(np.abs(a) <= 1.0)
    assert f.last.status in ("nominal", "qp")
    assert np.all((G @ a - b) / scale <= ROW_TOL)
    # every feasible point on the segment from a to another action is no closer to a_nom
    y = np.array(other)
    for t in np.linspace(0.0, 1.0, 11):
        z = (1 - t) * a + t * y
        if np.all((G @ z - b) / scale <= 0):
            assert np.linalg.norm(z - a_nom) >= np.linalg.norm(a - a_nom) - 1e-6


def test_filter_keeps_two_approaching_rods_apart_where_the_law_collides(chain):
    """Rod 2 swings into rod 0: the paper's law collides, the filter (and its decentralized
    variant) keep every clearance positive over the same 2 s."""
    cost, smallest = run(chain, DecentralizedController(chain), 100)
    assert cost > 0 and smallest < 0
    for kwargs in ({}, {"decentralized": True}):
        cost, smallest = run(chain, SafetyFilter(chain, **kwargs), 100)
        assert cost == 0 and smallest > 0, kwargs


def test_infeasible_start_gives_the_least_violating_finite_action(chain):
    """4 mm apart and closing at 0.4 m/s no input in the box can avoid contact: the filter falls
    back on the slack QP and returns a finite action in the box (never NaN)."""
    chain.reset(seed=0)
    chain.unwrapped.set_state(*fold_state(chain, [0.0, np.pi / 2, 4.0], [0.0, 0.0, 6.0]))
    f = SafetyFilter(chain)
    a = f.filter(np.zeros(3))
    assert f.last.status == "slack"
    assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
    assert f.last.violation > 0
    # the projected-gradient fallback: rows a_0 <= -2 and a_0 >= 0.5 cannot both hold; the
    # least squared violation, (a_0 + 2)² + (0.5 - a_0)², is least at a_0 = -0.75
    G = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    out = f._projected_gradient(G, np.array([-2.0, -0.5]), np.zeros(3))
    assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 1.0)
    np.testing.assert_allclose(out, [-0.75, 0.0, 0.0], atol=1e-3)


@pytest.mark.filterwarnings("ignore::UserWarning")  # qpsolvers' dense-to-sparse, infeasible
@settings(max_examples=60, deadline=None)
@given(st.integers(1, 5), st.integers(0, 2**32 - 1))
@example(4, 12004)  # ProxQP gives no answer here: Clarabel's rescue
@example(1, 544612)  # a row and a bound active at once (ProxQP's own box got this wrong)
def test_decentralized_closed_forms_are_the_qp(chain, rows, seed):
    """The decentralized variant's exact small solvers (an interval in one variable, a polygon
    in two) give the QP's answer (Clarabel's), and say infeasible exactly when it is; and so
    does the filter's own QP path (ProxQP with the box as rows, Clarabel where ProxQP gives no
    answer: seed 12004 with 4 rows is such a QP)."""
    import qpsolvers

    f = SafetyFilter(chain)
    rng = np.random.default_rng(seed)
    for k in (1, 2):
        G = rng.normal(size=(rows, k))
        G /= np.linalg.norm(G, axis=1)[:, None]
        b = rng.normal(scale=0.5, size=rows)
        a0 = rng.uniform(-1.5, 1.5, k)
        ref = qpsolvers.solve_qp(np.eye(k), -a0, *box_rows(G, b, -np.ones(k), np.ones(k)),
                                 solver="clarabel", tol_gap_abs=1e-10, tol_gap_rel=1e-10,
                                 tol_feas=1e-10)
        if k == 1:
            f.last.status = "qp"
            x = f._interval(G[:, 0], b, float(a0[0]))
            assert (f.last.status == "slack") == (ref is None)
            if ref is None:
                continue
        else:
            x = f._polygon(G, b, a0)
            assert (x is None) == (ref is None)
            if x is None:
                continue
        np.testing.assert_allclose(x, ref, atol=1e-6)
        y = f._solve(G, b, a0, key=(0, k))  # the filter's QP: ProxQP, Clarabel where it fails
        assert f.last.status == "qp"
        np.testing.assert_allclose(y, ref, atol=1e-6)


@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
def test_other_solvers_agree(chain, solver):
    """OSQP and Clarabel (through qpsolvers) give ProxQP's solution at a binding state (to
    1e-4: OSQP's ADMM stops short of the tolerance it is given here)."""
    binding_state(chain)
    a_nom = np.array([0.3, -0.2, 0.5])
    ref = SafetyFilter(chain).filter(a_nom)
    other = SafetyFilter(chain, solver=solver)
    np.testing.assert_allclose(other.filter(a_nom), ref, atol=1e-4)
    assert other.last.status == "qp"


def point_segment(p, a, b):
    """|p − the closest point of segment ab|, in numpy (independent of sar_gym.geometry)."""
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(a + t * (b - a) - p))


@pytest.mark.parametrize("dim", [2, 3])
def test_clearances_are_the_pairs_smooth_features(dim):
    """SafetyFilter.clearances: each endpoint feature is a numpy point-to-segment distance
    minus 2 r; the smallest row of each pair is geometry's clearance of the pair; the gradient
    and the curvature Q̇ᵀ∇²hQ̇ match central differences of h along a straight-line motion."""
    r = 0.01
    env = gym.make("sar_gym/Chain-v0", n_links=4, dim=dim, rod_radius=r)
    f = SafetyFilter(env)
    parents = env.unwrapped.system.tree.parents
    pairs = geometry.collision_pairs(parents)
    rng = np.random.default_rng(dim)
    for _ in range(10):
        Q = rng.normal(scale=0.1, size=(len(parents), dim))
        V = rng.normal(size=Q.shape)
        h, grad, curv, what, who = f.clearances(Q, V)
        for (kind, j, k), hk in zip(what, h, strict=True):
            if kind == 0:
                assert hk == pytest.approx(
                    point_segment(Q[k], Q[parents[j + 1]], Q[j + 1]) - 2 * r, abs=1e-12)
        h_pairs = geometry.clearances(Q, parents, r, pairs)
        for pair, hp in zip(pairs, h_pairs, strict=True):
            assert h[np.all(who == pair, axis=1)].min() >= hp - 1e-12
        assert h.min() == pytest.approx(h_pairs.min(), abs=1e-12)
        # a margin keeps exactly the rows at or below it
        margin = float(np.median(h))
        h_m, _, _, what_m, _ = f.clearances(Q, V, margin)
        assert np.all(h_m <= margin) and len(h_m) == np.count_nonzero(h <= margin)
        np.testing.assert_array_equal(what_m, what[h <= margin])
        # along Q + τV: ḣ = ⟨∇h, V⟩ and ḧ = Vᵀ∇²hV (while the closest features stay put)
        tau = 1e-4
        hp_, *_ = f.clearances(Q + tau * V, V)
        hm_, *_ = f.clearances(Q - tau * V, V)
        # (crossing rods, h = −2r, have no normal: left out)
        if len(hp_) == len(h) == len(hm_):
            apart = h > -2 * r + 1e-9
            np.testing.assert_allclose(np.einsum("cnd,nd->c", grad, V)[apart],
                                       ((hp_ - hm_) / (2 * tau))[apart], rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(curv[apart], ((hp_ - 2 * h + hm_) / tau**2)[apart],
                                       rtol=1e-3, atol=1e-3)


def test_obstacle_rows_are_geometrys():
    """With a disc and a floor, the obstacle rows are geometry's rod-obstacle clearances, with
    their gradients, and their curvature matches a second difference along the motion."""
    obstacles = {"spheres": [[0.25, -0.35, 0.05]], "floor": -0.45}
    env = gym.make("sar_gym/FiveLink-v0", collisions="cost", obstacles=obstacles)
    env.reset(seed=0)
    f = SafetyFilter(env)
    u = env.unwrapped
    s = u.state
    h, grad, curv, what, who = f.clearances(s.Q, s.Qdot)
    obst = what[:, 0] == 2
    ho, go = geometry.obstacle_gradients(s.Q, u.system.tree.parents, u.rod_radius, u.obstacles)
    assert obst.sum() == ho.size  # every rod against the disc and the floor
    j, o = what[obst, 1], what[obst, 2]
    np.testing.assert_array_equal(h[obst], ho[j, o])
    np.testing.assert_array_equal(grad[obst], go[j, o])
    np.testing.assert_array_equal(who[obst], np.stack([j, -1 - o], 1))
    tau = 1e-4
    hp = geometry.obstacle_clearances(s.Q + tau * s.Qdot, u.system.tree.parents, u.rod_radius,
                                      u.obstacles)[j, o]
    hm = geometry.obstacle_clearances(s.Q - tau * s.Qdot, u.system.tree.parents, u.rod_radius,
                                      u.obstacles)[j, o]
    np.testing.assert_allclose(curv[obst], (hp - 2 * h[obst] + hm) / tau**2, rtol=1e-3,
                               atol=1e-3)
    a, _ = f.predict(u.observation())
    assert np.all(np.isfinite(a))


# -- the wrapper ----------------------------------------------------------------------------------
def test_shield_sends_the_filtered_action(chain):
    """SafetyShield steps the env with filter(a) and reports what it did."""
    shielded = SafetyShield(chain_env())
    binding_state(shielded)
    twin = chain_env()
    binding_state(twin)
    a = np.array([1.0, -1.0, 1.0], dtype=np.float32)
    expected = SafetyFilter(twin).filter(a)
    _, _, _, _, info = shielded.step(a)
    twin.step(expected)
    np.testing.assert_array_equal(shielded.unwrapped.state.Q, twin.unwrapped.state.Q)
    assert info["shield_status"] == "qp" and info["shield_correction"] > 0


# -- bad input ------------------------------------------------------------------------------------
def test_bad_input_raises_value_error(chain):
    with pytest.raises(ValueError, match="sar_gym single env"):
        SafetyFilter(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="nominal"):
        SafetyFilter(chain, nominal=object())
    with pytest.raises(ValueError, match="rates"):
        SafetyFilter(chain, rates=(-1.0, 2.0))
    with pytest.raises(ValueError, match="rates"):
        SafetyFilter(chain, rates=3.0)
    with pytest.raises(ValueError, match="buffer"):
        SafetyFilter(chain, buffer=-0.01)
    with pytest.raises(ValueError, match="solver"):
        SafetyFilter(chain, solver="cvxopt_typo")
    with pytest.raises(ValueError, match="decentralized"):
        SafetyFilter(chain, decentralized="yes")
    with pytest.raises(ValueError, match="nominal"):
        SafetyShield(chain_env(), nominal=None)
    f = SafetyFilter(chain)
    obs, _ = chain.reset(seed=0)
    with pytest.raises(ValueError, match="observation must be"):
        f.predict(obs[:-1])
    with pytest.raises(ValueError, match="observation must be"):
        f.predict(np.stack([obs, obs]))
    with pytest.raises(ValueError, match="finite"):
        f.predict(np.full_like(obs, np.nan))
    with pytest.raises(ValueError, match="shape"):
        f.filter(np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        f.filter(np.array([0.0, np.inf, 0.0]))


@pytest.mark.slow
def test_an_ill_posed_slack_qp_does_not_stall_the_filter():
    """Under a 30% mass error the filter's QPs go infeasible by ~1e3 and, without iteration
    caps, ProxQP's slack QP ran for minutes on one step (issue 20's study, --conditions
    mass_30). The episode now ends; run in a subprocess so that a stall fails, not hangs."""
    import subprocess
    import sys

    code = (
        "import gymnasium as gym, sar_gym\n"
        "from sar_gym.conditions import CONDITIONS\n"
        "from sar_gym.baselines import SafetyFilter\n"
        "from agents.seeds import EVAL_SEED\n"
        "env = gym.make('sar_gym/SafeFold-v0', **CONDITIONS['mass_30'])\n"
        "f = SafetyFilter(env)\n"
        "obs, _ = env.reset(seed=EVAL_SEED)\n"
        "statuses = set()\n"
        "for _ in range(140):\n"
        "    obs, _, term, trunc, _ = env.step(f.predict(obs)[0])\n"
        "    statuses.add(f.last.status)\n"
        "    assert not (term or trunc)\n"
        "print(sorted(statuses))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "slack" in out.stdout  # the ill-posed QPs were met, and passed
