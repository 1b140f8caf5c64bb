"""Issue 9's conditions (sar_gym.conditions): each does what it says, same seed gives the same
draws, and the defaults are bitwise the env as it was before them.

The mass-mismatch step is checked against an independent formulation: the minimal-coordinates
Lagrangian of tests/test_crosscheck.py, integrated by scipy, with the true masses in the plant
and the nominal masses in the force structure written out from eq. (proposed_controller).
"""

from __future__ import annotations

import copy
import hashlib
import json
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_crosscheck import MinimalModel

import sar_gym
from sar_gym import control
from sar_gym.conditions import CONDITIONS, SWEEPS, make_conditions

TWO, FIVE = "sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"
GOLDEN = Path(__file__).parent / "data" / "default_rollouts.json"


def rollout_hash(env_id: str, kwargs: dict, steps: int = 40) -> str:
    """A hash of a seeded rollout under fixed random actions: obs, reward, F, λ and Q."""
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(7)
    h = hashlib.sha256()
    obs, info = env.reset(seed=11)
    h.update(obs.tobytes())
    h.update(info["forces"].tobytes())
    for _ in range(steps):
        a = rng.uniform(-1.2, 1.2, env.action_space.shape).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        for x in (obs, np.float64(r), info["forces"], info["multipliers"], info["node_positions"]):
            h.update(np.ascontiguousarray(x).tobytes())
        if term or trunc:
            obs, info = env.reset()
    return h.hexdigest()


GOLDEN_CASES = {
    "TwoLink": (TWO, {}),
    "FiveLink": (FIVE, {"leader_force": "random"}),
    "FiveLinkProjected": (FIVE, {"action_mode": "projected"}),
    "RandomTree": ("sar_gym/RandomTree-v0", {"n_links": 7, "tree_seed": 3,
                                             "leader_force": "random"}),
}


# -- defaults ------------------------------------------------------------------------------------
@pytest.mark.parametrize("case", sorted(GOLDEN_CASES))
def test_defaults_are_bitwise_the_env_before_conditions(case):
    """The hashes in tests/data were taken with the commit before the conditions existed
    (90c745e) and regenerated once, unchanged otherwise, when the compiled C++ kernel replaced
    numba (issue 24): its arithmetic differs from numba's in the last bits (no FMA contraction on
    a generic x86-64 target, another libm; tests/test_native_reference.py bounds the difference),
    so the bits changed with the kernel and not with the conditions. The same rollouts must give
    the same bits."""
    env_id, kwargs = GOLDEN_CASES[case]
    assert rollout_hash(env_id, kwargs) == json.loads(GOLDEN.read_text())[case]


OFF = {"mass_range": None, "leader_feedforward": "exact", "obs_noise": 0.0, "action_delay": 0,
       "push_force": 0.0, "push_prob": 0.0, "actuator_limit": 1.0}


@pytest.mark.parametrize("kwargs", [OFF, {"mass_range": (1.0, 1.0)},
                                    {"push_force": 3.0, "push_prob": 0.0},
                                    {"push_force": 0.0, "push_prob": 0.5}])
def test_conditions_set_to_nothing_change_nothing(kwargs):
    assert rollout_hash(FIVE, kwargs, steps=20) == rollout_hash(FIVE, {}, steps=20)


# -- each condition ------------------------------------------------------------------------------
def two_link_force(t):
    """TwoLink's leader force, from the paper (Sec. V-A): f_l = (0, 0.5 cos πt)."""
    return np.array([0.0, 0.5 * np.cos(np.pi * t)])


def test_mass_range_step_equals_true_mass_dynamics_with_nominal_mass_forces():
    """One zero-action step from set_state: the plant moves with this episode's masses m, the
    forces are F = M̄(1 f_lᵀ/m̄_1 + G) with the nominal m̄ (U = 0): integrated independently."""
    env = gym.make(TWO, mass_range=(0.5, 1.5), initial_state="random")
    env.reset(seed=5)
    u = env.unwrapped
    m, m_bar = u.masses, u.nominal_masses
    assert not np.allclose(m, m_bar)
    assert np.all((m >= 0.5 * m_bar) & (m <= 1.5 * m_bar))
    Q0, Qdot0, _ = u.state
    u.set_state(Q0, Qdot0, t=0.3)
    edges = [tuple(e) for e in u.system.tree.edges]
    lengths = np.array(u.system.lengths)

    def forces(t):
        F = np.zeros((3, 2))
        F[:] = m_bar[:, None] * two_link_force(t)[None] / m_bar[0]
        F[0] = two_link_force(t)
        F[:, 1] += m_bar * 9.81
        return F

    def integrate(masses):
        model = MinimalModel(edges, 3, masses, lengths)
        q0, qdot0 = model.from_nodes(Q0, Qdot0)
        k = q0.size

        def rhs(t, y):
            return np.concatenate([y[k:], model.qdd(y[:k], y[k:], forces(t))])

        sol = solve_ivp(rhs, (0.3, 0.3 + u.dt), np.concatenate([q0, qdot0]), rtol=1e-12,
                        atol=1e-12, method="DOP853")
        return model.positions(sol.y[:k, -1])

    env.step(np.zeros(2, dtype=np.float32))
    Q1 = u.state.Q
    np.testing.assert_allclose(Q1, integrate(m), atol=1e-8)
    assert np.abs(Q1 - integrate(m_bar)).max() > 1e3 * 1e-8  # the masses did matter


def test_masses_are_drawn_per_episode_and_held_within_it():
    env = gym.make(FIVE, mass_range=(0.8, 1.2))
    env.reset(seed=1)
    m1 = env.unwrapped.masses
    for _ in range(5):
        env.step(env.action_space.sample())
    np.testing.assert_array_equal(env.unwrapped.masses, m1)
    env.reset()
    assert not np.array_equal(env.unwrapped.masses, m1)
    np.testing.assert_array_equal(env.unwrapped.nominal_masses, env.unwrapped.system.masses)
    plain = gym.make(FIVE)
    plain.reset(seed=1)
    np.testing.assert_array_equal(plain.unwrapped.masses, plain.unwrapped.nominal_masses)


def follower_forces(feedforward, steps=3):
    """F after ``steps`` zero-action steps of TwoLink from the paper's start, and the time."""
    env = gym.make(TWO, initial_state="paper", leader_feedforward=feedforward)
    env.reset(seed=0)
    for _ in range(steps):
        _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    return info["forces"], info["t"], env.unwrapped


@pytest.mark.parametrize("feedforward", ["exact", "none", "delayed"])
def test_leader_feedforward_sets_what_the_followers_feed_forward(feedforward):
    """With U = 0, f_i = m_i f̄_1/m_1 + m_i g e_y for the followers and f_1 = f_l + m_1 g e_y,
    where f̄_1 = f_l(t), 0 or f_l(t - dt)."""
    F, t, env = follower_forces(feedforward)
    m = env.nominal_masses
    told = {"exact": two_link_force(t), "none": np.zeros(2),
            "delayed": two_link_force(t - env.dt)}[feedforward]
    gravity = np.array([0.0, 9.81])
    np.testing.assert_allclose(F[0], two_link_force(t) + m[0] * gravity, atol=1e-12)
    for i in (1, 2):
        np.testing.assert_allclose(F[i], m[i] * told / m[0] + m[i] * gravity, atol=1e-12)


def edge_trajectory(leader_force, feedforward, steps=100):
    """Q_e over a zero-action run from a random start (rods off the vertical, so that a
    vertical f_l has a component across them)."""
    env = gym.make(TWO, initial_state="random", leader_force=leader_force,
                   leader_feedforward=feedforward)
    env.reset(seed=0)
    tree = env.unwrapped.system.tree
    Qe = []
    for _ in range(steps):
        _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        Qe.append(tree.edge_coordinates(info["node_positions"]))
    return np.array(Qe)


def test_without_feedforward_the_rods_feel_the_leader_force():
    """The paper's claim (the edge dynamics do not depend on f_l) holds with the exact
    feed-forward and fails without it."""
    exact = np.abs(edge_trajectory("paper", "exact") - edge_trajectory("none", "exact")).max()
    assert exact < 1e-9
    none = np.abs(edge_trajectory("paper", "none") - edge_trajectory("none", "none")).max()
    assert none > 1e-3  # metres, on 0.1 m rods


def test_delayed_feedforward_with_a_callable_force_matches_the_sinusoid():
    """A callable f_l is delayed like the built-in sinusoids (f_l(max(s - dt, 0)))."""
    a = gym.make(TWO, initial_state="paper", leader_feedforward="delayed")
    b = gym.make(TWO, initial_state="paper", leader_feedforward="delayed",
                 leader_force=two_link_force)
    a.reset(seed=0)
    b.reset(seed=0)
    for _ in range(10):
        _, _, _, _, ia = a.step(np.zeros(2, dtype=np.float32))
        _, _, _, _, ib = b.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_allclose(ib["node_positions"], ia["node_positions"], atol=1e-12)
    np.testing.assert_allclose(ib["forces"], ia["forces"], atol=1e-12)


def test_obs_noise_is_gaussian_on_the_measured_fields_only():
    sigma = 0.02
    noisy, clean = gym.make(FIVE, obs_noise=sigma), gym.make(FIVE)
    spec = noisy.unwrapped.sar_spec
    diffs = {f: [] for f in ("direction", "rate", "desired_direction", "desired_rate",
                             "desired_acceleration")}
    on, _ = noisy.reset(seed=2)
    oc, _ = clean.reset(seed=2)
    rewards = []
    action_rng = np.random.default_rng(0)
    for _ in range(200):
        for f in diffs:
            diffs[f].append(spec.obs.field(on, f) - spec.obs.field(oc, f))
        a = action_rng.uniform(-1, 1, noisy.action_space.shape)
        on, rn, *_ = noisy.step(a)
        oc, rc, *_ = clean.step(a)
        rewards.append(rn - rc)
    assert noisy.observation_space.contains(on)
    for f in ("desired_direction", "desired_rate", "desired_acceleration"):
        assert np.all(np.asarray(diffs[f]) == 0), f
    for f in ("direction", "rate"):
        d = np.asarray(diffs[f]).ravel()
        assert abs(d.mean()) < 4 * sigma / np.sqrt(d.size)
        assert abs(d.std() / sigma - 1) < 0.1  # few directions are clipped at this σ
    assert np.all(np.asarray(rewards) == 0)  # the noise is in what the agent sees only


@pytest.mark.parametrize("k", [1, 3])
def test_action_delay_applies_the_action_chosen_k_steps_earlier(k):
    delayed, now = gym.make(FIVE, action_delay=k), gym.make(FIVE)
    o1, _ = delayed.reset(seed=4)
    o2, _ = now.reset(seed=4)
    rng = np.random.default_rng(1)
    actions = [rng.uniform(-1, 1, 5).astype(np.float32) for _ in range(30)]
    zeros = [np.zeros(5, dtype=np.float32)] * k
    for a, a_then in zip(actions, zeros + actions, strict=False):
        o1, *_ = delayed.step(a)
        o2, *_ = now.step(a_then)
        np.testing.assert_array_equal(o1, o2)


def test_action_delay_line_is_cleared_at_reset_and_refuses_nan_first():
    env = gym.make(FIVE, action_delay=2)
    ref = gym.make(FIVE)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.ones(5, dtype=np.float32))
    env.reset(seed=9)
    ref.reset(seed=9)
    np.testing.assert_array_equal(env.step(np.ones(5))[0], ref.step(np.zeros(5))[0])
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(5, np.nan))
    # nothing was queued: the next two applied actions are the ones chosen before the NaN
    np.testing.assert_array_equal(env.step(np.zeros(5))[0], ref.step(np.zeros(5))[0])


def law_forces(env, t):
    """F = M(1 f_lᵀ/m_1 + G) of a zero action (eq. (proposed_controller), matrix form), with
    FiveLink's f_l = (0, sin 2πt) (Sec. V-B)."""
    f_l = np.array([0.0, np.sin(2 * np.pi * t)])
    return control.force_matrix_form(env.unwrapped.system, np.zeros((5, 2)), f_l)


def test_a_push_is_push_force_on_one_follower_for_one_period():
    zero = np.zeros(5, dtype=np.float32)
    pushed = gym.make(FIVE, push_force=3.0, push_prob=1.0, initial_state="paper")
    clean = gym.make(FIVE, initial_state="paper")
    pushed.reset(seed=0)
    clean.reset(seed=0)
    _, _, _, _, ip = pushed.step(zero)
    _, _, _, _, ic = clean.step(zero)
    push = ip["forces"] - law_forces(pushed, ip["t"])  # F at the end of the step
    hit = np.flatnonzero(np.linalg.norm(push, axis=1) > 1e-9)
    assert hit.size == 1 and hit[0] >= 1  # one follower, never the leader
    np.testing.assert_allclose(np.linalg.norm(push[hit[0]]), 3.0, rtol=1e-12)
    np.testing.assert_allclose(ic["forces"], law_forces(clean, ic["t"]), atol=1e-12)
    assert np.abs(ip["node_positions"] - ic["node_positions"]).max() > 1e-5


def test_pushes_happen_at_the_stated_rate():
    env = gym.make(FIVE, push_force=2.0, push_prob=0.2, initial_state="paper")
    env.reset(seed=3)
    hits = 0
    for _ in range(500):
        _, _, _, _, info = env.step(np.zeros(5, dtype=np.float32))
        hits += bool(np.abs(info["forces"] - law_forces(env, info["t"])).max() > 1e-9)
    assert abs(hits / 500 - 0.2) < 4 * np.sqrt(0.2 * 0.8 / 500)


def test_actuator_limit_clips_the_action_and_keeps_its_meaning():
    """Below the limit an action does what it always did; beyond it, it saturates there."""
    weak, full = gym.make(FIVE, actuator_limit=0.5), gym.make(FIVE)
    assert weak.unwrapped.sar_spec.u_max == full.unwrapped.sar_spec.u_max
    a = np.array([0.3, -0.4, 0.9, -1.0, 0.5], dtype=np.float32)
    for env in (weak, full):
        env.reset(seed=6)
    o_weak, _, _, _, i_weak = weak.step(a)
    o_full, _, _, _, i_full = full.step(np.clip(a, -0.5, 0.5))
    np.testing.assert_array_equal(o_weak, o_full)
    np.testing.assert_array_equal(i_weak["forces"], i_full["forces"])
    assert i_weak["saturation"] == 2 / 5
    weak.reset(seed=6)
    full.reset(seed=6)
    small = np.full(5, 0.2, dtype=np.float32)
    np.testing.assert_array_equal(weak.step(small)[0], full.step(small)[0])


# -- seeds ---------------------------------------------------------------------------------------
def test_same_seed_same_draws_and_vector_sub_env_i_is_seed_s_plus_i():
    kw = CONDITIONS["all"]
    a, b = gym.make(FIVE, **kw), gym.make(FIVE, **kw)
    vec = gym.make_vec(FIVE, num_envs=3, vectorization_mode="vector_entry_point", **kw)
    oa, _ = a.reset(seed=21)
    ob, _ = b.reset(seed=21)
    ov, _ = vec.reset(seed=20)
    np.testing.assert_array_equal(oa, ob)
    np.testing.assert_array_equal(oa, ov[1])
    rng = np.random.default_rng(3)
    for _ in range(60):
        act = rng.uniform(-1, 1, (3, 5)).astype(np.float32)
        oa, ra, *_ = a.step(act[1])
        ob, rb, *_ = b.step(act[1])
        ov, rv, *_ = vec.step(act)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(oa, ov[1])
        assert ra == rb == rv[1]
    np.testing.assert_array_equal(a.unwrapped.masses, vec.unwrapped.masses[1])
    c = gym.make(FIVE, **kw)
    c.reset(seed=22)
    assert not np.array_equal(c.unwrapped.masses, a.unwrapped.masses)


def test_a_seed_gives_the_same_start_under_every_condition():
    starts = {name: gym.make(FIVE, **kw).reset(seed=8)[1]["node_positions"]
              for name, kw in CONDITIONS.items()}
    for name, Q in starts.items():
        np.testing.assert_array_equal(Q, starts["nominal"], err_msg=name)


def test_copies_and_pickles_continue_exactly_under_conditions():
    env = gym.make(FIVE, **CONDITIONS["all"]).unwrapped
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    twins = [copy.deepcopy(env), pickle.loads(pickle.dumps(env)),
             pickle.loads(pickle.dumps(env, protocol=5))]
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, 5)
        o = env.step(a)[0]
        for twin in twins:
            np.testing.assert_array_equal(twin.step(a)[0], o)
    for twin in twins:  # and they start new episodes (new masses) like the original
        np.testing.assert_array_equal(twin.reset(seed=3)[0], env.reset(seed=3)[0])
        np.testing.assert_array_equal(twin.masses, env.masses)


def test_set_state_clears_the_delay_line():
    env, ref = gym.make(FIVE, action_delay=2), gym.make(FIVE)
    env.reset(seed=0)
    ref.reset(seed=0)
    env.step(np.ones(5))
    Q, Qdot, t = env.unwrapped.state
    env.unwrapped.set_state(Q, Qdot, t)
    ref.unwrapped.set_state(Q, Qdot, t)
    np.testing.assert_array_equal(env.step(np.ones(5))[0], ref.step(np.zeros(5))[0])


# -- validation ----------------------------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "match"), [
    ({"mass_range": (1.2, 0.8)}, "lo <= hi"),
    ({"mass_range": (-0.5, 1.0)}, "mass_range"),
    ({"mass_range": (np.nan, 1.0)}, "mass_range"),
    ({"mass_range": 0.3}, "pair"),
    ({"leader_feedforward": "sometimes"}, "leader_feedforward"),
    ({"obs_noise": -0.1}, "obs_noise"),
    ({"obs_noise": np.nan}, "obs_noise"),
    ({"action_delay": -1}, "action_delay"),
    ({"action_delay": 1.5}, "action_delay"),
    ({"push_force": -1.0}, "push_force"),
    ({"push_prob": 1.5}, "push_prob"),
    ({"push_prob": np.nan}, "push_prob"),
    ({"actuator_limit": 0.0}, "actuator_limit"),
    ({"actuator_limit": 1.5}, "actuator_limit"),
])
def test_bad_condition_values_raise_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_conditions(**kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make(TWO, **kwargs)
    with pytest.raises(ValueError, match=match):
        sar_gym.envs.SB3VecEnv(TWO, num_envs=2, **kwargs)


def test_presets_and_sweeps_are_valid_env_kwargs():
    needed = {"nominal", "mass_30", "no_feedforward", "delayed_feedforward", "noise", "delay",
              "push", "weak_actuators", "all"}
    assert needed <= set(CONDITIONS)
    assert CONDITIONS["nominal"] == {}
    for kw in CONDITIONS.values():
        make_conditions(**kw)
    for sweep in SWEEPS.values():
        assert sweep[0] == (0.0, {})
        mags = [m for m, _ in sweep]
        assert mags == sorted(mags)
        for _, kw in sweep:
            make_conditions(**kw)
