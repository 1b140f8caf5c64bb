"""Regression tests of issue 13 (reliability of the environments), and of issue 8's
``max_episode_steps`` that follows ``dt``.

Every test here fails on the code before the fixes (commit da10481, before the redesign of
issue 8) and passes now. Items: 1 copies and pickles continue bitwise; 2 a callable
``leader_force`` is checked at reset; 7 wrong types and values raise a ValueError naming the
parameter; 8 ``render_fps`` is never 0; 9 huge finite rates raise instead of returning inf/NaN.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import copy
import pickle
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from sar_gym import scenarios
from sar_gym.envs import SARVectorEnv, SB3VecEnv
from sar_gym.envs.spec import INFO_KEYS

TWO, FIVE, CHAIN, TREE = ("sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0", "sar_gym/Chain-v0",
                          "sar_gym/RandomTree-v0")
FORCE_ERROR = r"leader_force\(t\) must return a finite real array of shape \(2,\)"


def pickled(x):
    return pickle.loads(pickle.dumps(x))


CLONES = {"deepcopy": copy.deepcopy, "pickle": pickled}


def push(t: float) -> np.ndarray:
    """A leader force as a module-level function, so that an env holding it pickles."""
    return np.array([0.3 * np.cos(2.0 * t), 0.2 * np.sin(t)])


def step_in_lockstep(envs: list, action, where: str = ""):
    """Step the original (envs[0]) and its clones with ``action``; all give identical results,
    which are returned (the original's)."""
    outs = [e.step(action) for e in envs]
    for other in outs[1:]:
        assert_bitwise(outs[0], other, where)
    return outs[0]


def assert_bitwise(a, b, where: str = "") -> None:
    """a and b are identical: same keys, types, dtypes, shapes and bits."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            assert_bitwise(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, tuple | list):
        assert type(a) is type(b) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_bitwise(x, y, f"{where}[{k}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        if a.dtype == object:  # final_obs, final_info, termination_reason
            for idx in np.ndindex(a.shape):
                assert_bitwise(a[idx], b[idx], f"{where}[{idx}]")
        else:
            assert a.tobytes() == b.tobytes(), where
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def any_actions(shape: tuple[int, ...], steps: int, seed: int) -> list[np.ndarray]:
    """Actions of every kind the env accepts: in range, clipped, huge, zero, ints, float32."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(steps):
        kind = k % 5
        if kind == 0:
            a = rng.uniform(-1.0, 1.0, shape).astype(np.float32)
        elif kind == 1:
            a = rng.choice([-5.0, 5.0, 1e6, -1e300], size=shape)
        elif kind == 2:
            a = np.zeros(shape)
        elif kind == 3:
            a = rng.integers(-2, 3, shape)
        else:
            a = rng.uniform(-1.5, 1.5, shape)
        out.append(a)
    return out


# -- 1: copies and pickles continue exactly like the original ------------------------------------
@pytest.mark.parametrize(("env_id", "kwargs"), [
    (TWO, {}),
    (FIVE, {"leader_force": "random", "action_mode": "projected", "omega_max": 3.0}),
    (TREE, {"leader_force": push, "omega_max": 4.0}),
], ids=["two_link", "five_link_random_force_terminations", "random_tree_callable_force"])
def test_issue13_1_copied_and_pickled_single_env_continues_bitwise(env_id, kwargs):
    """gym.make's env, deep-copied and pickled mid-episode, continues bitwise like the original
    under any actions, across terminations and unseeded resets (the generator is copied too)."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    shape = env.action_space.shape
    env.step(np.resize(np.array([0.7, -0.7], np.float32), shape))
    clones = [copy.deepcopy(env), pickled(env)]
    ends = 0
    for k, a in enumerate(any_actions(shape, 60, seed=1)):
        out = step_in_lockstep([env, *clones], a, f"step {k}")
        if out[2] or out[3]:
            ends += 1
            resets = [e.reset() for e in (env, *clones)]
            for other in resets[1:]:
                assert_bitwise(resets[0], other, f"reset after step {k}")
    if kwargs.get("omega_max"):
        assert ends >= 1  # the copies followed the original through an episode end


def test_issue13_1_copied_and_pickled_vector_env_continues_bitwise():
    """SARVectorEnv (next-step and same-step autoreset), copied and pickled, continues bitwise."""
    for mode in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
        chosen = {} if mode == AutoresetMode.NEXT_STEP else {"autoreset_mode": mode}  # the default
        venv = SARVectorEnv(3, task="five_link", leader_force="random", omega_max=3.0, **chosen)
        venv.reset(seed=5)
        venv.step(np.full((3, 5), 0.7))
        clones = [copy.deepcopy(venv), pickled(venv)]
        ends = 0
        for k, a in enumerate(any_actions((3, 5), 50, seed=2)):
            out = step_in_lockstep([venv, *clones], a, f"{mode} step {k}")
            ends += int(np.sum(out[2] | out[3]))
        assert ends >= 1
        again = [e.reset() for e in (venv, *clones)]
        for other in again[1:]:
            assert_bitwise(again[0], other, f"{mode} reset")


def test_issue13_1_copied_and_pickled_sb3_vec_env_continues_bitwise():
    """SB3VecEnv, copied and pickled, continues bitwise across its same-step autoresets."""
    env = SB3VecEnv(TWO, num_envs=3, seed=0, max_episode_steps=15, leader_force="random")
    env.reset()
    env.step(np.full((3, 2), 0.7))
    clones = [copy.deepcopy(env), pickled(env)]
    ends = 0
    for k, a in enumerate(any_actions((3, 2), 40, seed=3)):
        out = step_in_lockstep([env, *clones], a, f"step {k}")
        ends += sum("terminal_observation" in i for i in out[3])
    assert ends >= 3  # every sub-env restarted at least once
    for other in clones:  # and the copies are sub-env for sub-env the original
        assert_bitwise(env.get_attr("state"), other.get_attr("state"))


def test_issue13_1_env_with_started_renderer_copies_pickles_and_renders_again():
    """An rgb_array env whose renderer has drawn copies and pickles; every copy renders again,
    the same frame as the original, and continues bitwise."""
    pytest.importorskip("pygame")
    env = gym.make(FIVE, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.full(5, 0.7))
    first = env.render()
    assert first is not None and first.shape == (600, 600, 3)
    clones = [copy.deepcopy(env), pickled(env)]
    try:
        for c in clones:
            np.testing.assert_array_equal(c.render(), first)
        for a in any_actions((5,), 5, seed=4):
            step_in_lockstep([env, *clones], a)
        frames = [e.render() for e in (env, *clones)]
        for f in frames[1:]:
            np.testing.assert_array_equal(f, frames[0])
        assert not np.array_equal(frames[0], first)
    finally:
        for e in (env, *clones):
            e.close()
    assert env.render() is not None  # and after close() it starts afresh
    env.close()


# -- 2: a callable leader_force is checked at reset --------------------------------------------
BAD_FORCES = {
    "scalar": lambda t: 1.0,
    "none": lambda t: None,
    "column": lambda t: np.zeros((2, 1)),
    "three": lambda t: np.zeros(3),
    "nan": lambda t: np.array([np.nan, 0.0]),
    "inf": lambda t: np.array([0.0, np.inf]),
}


@pytest.mark.parametrize("bad", list(BAD_FORCES), ids=list(BAD_FORCES))
def test_issue13_2_bad_leader_force_callable_raises_at_reset(bad):
    """A callable leader_force that returns a scalar, None, (2, 1), (3,), NaN or inf raises the
    same clear ValueError at reset as at step, on the single, vector and SB3 envs."""
    force = BAD_FORCES[bad]
    with pytest.raises(ValueError, match=FORCE_ERROR + "; at t = 0 it returned") as at_reset:
        gym.make(TWO, leader_force=force).reset(seed=0)
    with pytest.raises(ValueError, match=FORCE_ERROR):
        SARVectorEnv(2, task="two_link", leader_force=force).reset(seed=0)
    with pytest.raises(ValueError, match=FORCE_ERROR):
        SB3VecEnv(TWO, num_envs=2, seed=0, leader_force=force).reset()

    # a force that goes bad only later raises the same error at that step
    def late(t):
        return np.zeros(2) if t < 0.03 else force(t)

    env = gym.make(TWO, leader_force=late)
    env.reset(seed=0)
    env.step(np.zeros(2))  # its RK4 stages span t = 0 .. 0.02
    with pytest.raises(ValueError, match=FORCE_ERROR) as at_step:
        env.step(np.zeros(2))
    prefix = "; at t = "
    assert str(at_reset.value).split(prefix)[0] == str(at_step.value).split(prefix)[0]


def test_issue13_2_no_nonfinite_leader_force_ever_reaches_info():
    """A callable that turns NaN (or inf) mid-episode raises at that step, leaves the state, and
    no NaN/inf ever appears in an info (single and vector env)."""
    for value in (np.nan, np.inf):
        def force(t, value=value):
            return np.array([0.1, 0.0]) if t < 0.05 else np.array([value, 0.0])

        env = gym.make(FIVE, leader_force=force)
        _, info = env.reset(seed=0)
        infos = [info] + [env.step(np.full(5, 0.3))[4] for _ in range(2)]  # t = 0.02, 0.04
        before = (*env.unwrapped.state, env.unwrapped.observation())
        for _ in range(2):  # the step from t = 0.04 needs f_l(0.05)
            with pytest.raises(ValueError, match=FORCE_ERROR):
                env.step(np.zeros(5))
        for x, y in zip(before, (*env.unwrapped.state, env.unwrapped.observation()), strict=True):
            np.testing.assert_array_equal(x, y)
        venv = SARVectorEnv(2, task="five_link", leader_force=force)
        _, vinfo = venv.reset(seed=0)
        infos.append(vinfo)
        for _ in range(2):
            infos.append(venv.step(np.zeros((2, 5)))[4])
        with pytest.raises(ValueError, match=FORCE_ERROR):
            venv.step(np.zeros((2, 5)))
        for info in infos:
            for key in INFO_KEYS:
                assert np.all(np.isfinite(info[key])), key


# -- 7: wrong types and values name the parameter and the bad value ------------------------------
BAD_KWARGS = [
    (TWO, "dt", "0.02"),
    (TWO, "u_max", "2.0"),
    (TWO, "omega_max", "50"),
    (TWO, "omega_max", 1e300),
    (TWO, "omega_max", 1e20),
    (TREE, "tree_seed", -1),
    (TREE, "tree_seed", 2.5),
    (TWO, "task", ["two_link"]),
    (TWO, "action_mode", ["tangential"]),
    (CHAIN, "n_links", True),
    (TWO, "substeps", True),
    (TWO, "dt", 10**400),  # a real number beyond float64
]


@pytest.mark.parametrize(("env_id", "name", "value"), BAD_KWARGS,
                         ids=[f"{n}={v!r}"[:24] for _, n, v in BAD_KWARGS])
def test_issue13_7_bad_kwarg_names_parameter_and_value(env_id, name, value):
    """A wrong type or value raises ValueError naming the parameter, with repr of the value, on
    gym.make, make_vec's SARVectorEnv and SB3VecEnv (omega_max is limited to 1e6)."""
    pattern = rf"{name}\b.*{re.escape(repr(value))}"
    makers = {
        "make": lambda: gym.make(env_id, **{name: value}),
        "make_vec": lambda: gym.make_vec(env_id, 2, vectorization_mode="vector_entry_point",
                                         **{name: value}),
        "sb3": lambda: SB3VecEnv(env_id, num_envs=2, **{name: value}),
    }
    for make in makers.values():
        with pytest.raises(ValueError, match=pattern):
            make()


def test_issue13_7_omega_max_limit():
    """omega_max up to 1e6 rad/s is accepted; above, or 1e300, raises (omega_max² in float32)."""
    env = gym.make(TWO, omega_max=1e6)
    assert env.observation_space.high.max() == np.float32(1e12)  # omega_max² bounds r̈_d
    obs, _ = env.reset(seed=0)
    assert np.all(np.isfinite(env.observation_space.high)) and env.observation_space.contains(obs)
    for value in (1.000001e6, 1e20, 1e300):
        with pytest.raises(ValueError, match=r"omega_max.*1e\+06"):
            gym.make(TWO, omega_max=value)


def test_issue13_7_complex_actions_raise_on_every_face():
    """A complex action raises ValueError (it is not silently cast to its real part)."""
    env, fresh = gym.make(TWO), gym.make(TWO)
    env.reset(seed=0)
    fresh.reset(seed=0)
    with pytest.raises(ValueError, match="real numbers"):
        env.step(np.array([0.5 + 1j, 0.0]))
    with pytest.raises(ValueError, match="real numbers"):
        env.step(np.array([0.5 + 0j, 0.0]))  # even with a zero imaginary part
    assert_bitwise(env.step(np.array([0.5, 0.0])), fresh.step(np.array([0.5, 0.0])))  # unchanged
    venv = SARVectorEnv(2, task="two_link")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="real numbers"):
        venv.step(np.zeros((2, 2), dtype=complex))
    sb3 = SB3VecEnv(TWO, num_envs=2, seed=0)
    sb3.reset()
    with pytest.raises(ValueError, match="real numbers"):
        sb3.step(np.zeros((2, 2), dtype=np.complex64))


def test_issue13_7_vector_reset_seed_must_be_an_integer():
    """Vector reset(seed=1.5) (or True, a string, or a list holding one) raises ValueError with
    the bad seed; numpy integers are integers."""
    venv = SARVectorEnv(2, task="two_link")
    for seed, bad in ((1.5, 1.5), (True, True), ("3", "3"), ([1, 2.5], 2.5), ([-1, 2], -1)):
        with pytest.raises(ValueError, match=r"seed.*" + re.escape(repr(bad))):
            venv.reset(seed=seed)
    obs, _ = venv.reset(seed=np.int64(3))
    np.testing.assert_array_equal(obs, SARVectorEnv(2, task="two_link").reset(seed=3)[0])


def test_issue13_7_make_vec_autoreset_mode_same_step_matches_sync():
    """make_vec(vector_entry_point, autoreset_mode=SAME_STEP) restarts in the same step with
    final_obs / final_info like SyncVectorEnv; a bad autoreset_mode raises ValueError."""
    T, N, kwargs = 40, 3, {"max_episode_steps": 12, "omega_max": 3.0}
    native = gym.make_vec(FIVE, N, vectorization_mode="vector_entry_point",
                          autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    sync = gym.make_vec(FIVE, N, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kwargs)
    assert native.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert native.unwrapped.autoreset_mode == sync.metadata["autoreset_mode"]
    np.testing.assert_array_equal(native.reset(seed=1)[0], sync.reset(seed=1)[0])
    finals = 0
    rng = np.random.default_rng(0)
    for k in range(T):
        a = rng.uniform(-1.5, 1.5, (N, 5))
        x, y = native.step(a), sync.step(a)
        for u, v in zip(x[:4], y[:4], strict=True):
            np.testing.assert_allclose(u, v, atol=1e-6, rtol=0, err_msg=f"step {k}")
        xi, yi = x[4], y[4]
        assert ("final_obs" in xi) == ("final_obs" in yi) == bool(np.any(x[2] | x[3]))
        if "final_obs" in xi:
            finals += 1
            for key in ("_final_obs", "_final_info"):
                np.testing.assert_array_equal(xi[key], yi[key])
            mask = xi["_final_obs"]
            np.testing.assert_array_equal(mask, x[2] | x[3])
            np.testing.assert_allclose(np.stack(xi["final_obs"][mask]),
                                       np.stack(yi["final_obs"][mask]), atol=1e-6, rtol=0)
            fx, fy = xi["final_info"], yi["final_info"]
            for key in INFO_KEYS:
                np.testing.assert_allclose(fx[key][mask], fy[key][mask], atol=1e-6, rtol=0,
                                           err_msg=key)
            assert ("termination_reason" in fx) == ("termination_reason" in fy)
            # the returned obs is already the next episode's: t restarts at 0
            assert np.all(xi["t"][mask] == 0.0)
    assert finals >= 2
    for bad in ("bogus", 3, None):
        with pytest.raises(ValueError, match="autoreset_mode"):
            gym.make_vec(FIVE, 2, vectorization_mode="vector_entry_point", autoreset_mode=bad)


def test_issue13_7_make_vec_autoreset_mode_disabled():
    """make_vec(vector_entry_point, autoreset_mode=DISABLED): a done sub-env is not restarted;
    stepping raises ResetNeeded until reset(options={"reset_mask": ...}) restarts it."""
    venv = gym.make_vec(TWO, 2, vectorization_mode="vector_entry_point", max_episode_steps=2,
                        autoreset_mode=AutoresetMode.DISABLED)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    venv.reset(seed=0)
    for _ in range(2):
        _, _, _, trunc, info = venv.step(np.zeros((2, 2)))
    assert trunc.all() and "final_obs" not in info
    np.testing.assert_allclose(info["t"], 0.04)
    with pytest.raises(gym.error.ResetNeeded, match="reset_mask"):
        venv.step(np.zeros((2, 2)))
    _, info = venv.reset(options={"reset_mask": np.array([True, True])})
    np.testing.assert_array_equal(info["t"], 0.0)
    _, _, _, trunc, _ = venv.step(np.zeros((2, 2)))
    assert not trunc.any()


def test_issue13_7_sb3_vec_env_validates():
    """SB3VecEnv: step before reset raises ResetNeeded, max_episode_steps=0 raises ValueError,
    and an action of the wrong layout (flat, missing or extra axes) raises ValueError."""
    env = SB3VecEnv(TWO, num_envs=3, seed=0)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros((3, 2)))
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match=rf"max_episode_steps.*{re.escape(repr(bad))}"):
            SB3VecEnv(TWO, num_envs=3, max_episode_steps=bad)
    env.reset()
    for shape in ((6,), (2, 3), (3,), (3, 2, 1), (1, 3, 2)):
        with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
            env.step(np.zeros(shape))
    obs, *_ = env.step(np.zeros((3, 2)))  # a wrong action changed nothing: still step 1
    assert np.all(np.isfinite(obs))


def test_issue13_7_sb3_set_attr_honours_indices():
    """set_attr / env_method / get_attr act on the chosen sub-envs only; a shared attribute set
    on a subset raises ValueError instead of silently changing every sub-env."""
    env = SB3VecEnv(FIVE, num_envs=3, seed=0)
    env.reset()
    with pytest.raises(ValueError, match="shared"):
        env.set_attr("some_setting", 1, indices=[0])
    assert not hasattr(env, "some_setting")
    env.set_attr("some_setting", 1)
    assert env.get_attr("some_setting") == [1, 1, 1]
    env.step(np.full((3, 5), 0.5))
    before = env.get_attr("state")
    Q = scenarios.five_link().Q0
    env.set_attr("state", (Q, np.zeros_like(Q)), indices=[1])
    after = env.get_attr("state")
    for i in (0, 2):
        assert_bitwise(after[i], before[i])
    np.testing.assert_array_equal(after[1].Q, Q)
    np.testing.assert_array_equal(after[1].Qdot, 0.0)
    assert before[1].t == 0.02 and after[1].t == 0.0
    env.env_method("set_state", Q, np.zeros_like(Q), 0.5, indices=[2])
    assert [s.t for s in env.get_attr("state")] == [0.02, 0.0, 0.5]
    assert env.get_attr("state", indices=[2])[0].t == 0.5
    before = env.get_attr("state")
    obs0, _ = env.env_method("reset", indices=[0])[0]  # (obs, info), as DummyVecEnv
    after = env.get_attr("state")
    assert_bitwise(after[1:], before[1:])
    assert after[0].t == 0.0 and not np.array_equal(after[0].Q, before[0].Q)
    assert obs0.shape == (50,)
    # each sub-env has its own generator (seeded seed + i)
    draws = [g.uniform() for g in env.get_attr("np_random")]
    assert len(set(draws)) == 3


# -- 8: render_fps ---------------------------------------------------------------------------
def test_issue13_8_render_fps_is_never_zero():
    """render_fps is 1/dt: an int when whole (>= 1), else the float, e.g. 0.5 at dt = 2 s."""
    whole = {0.02: 50, 0.04: 25, 0.5: 2, 1.0: 1}
    fractional = (0.3, 0.7, 2.0, 3.0, 10.0)
    for dt in (*whole, *fractional):
        for metadata in (gym.make(TWO, dt=dt).metadata,
                         SARVectorEnv(2, task="two_link", dt=dt).metadata):
            fps = metadata["render_fps"]
            assert fps > 0, dt
            if dt in whole:
                assert fps == whole[dt] and isinstance(fps, int), (dt, fps)
            else:
                assert isinstance(fps, float) and fps == pytest.approx(1.0 / dt, rel=1e-12)
            assert fps >= 1 or (dt > 1 and fps == pytest.approx(1.0 / dt, rel=1e-12))
    pytest.importorskip("pygame")
    env = gym.make(TWO, dt=2.0, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(2))
    assert env.render().shape == (600, 600, 3)
    env.close()


# -- 9: huge finite rates ------------------------------------------------------------------------
def test_issue13_9_accelerations_with_huge_rates_raise():
    """Finite but huge rates (1e160 rad/s) raise a clear ValueError instead of inf/NaN."""
    for sc in (scenarios.two_link(), scenarios.chain(12)):  # dense and tree solvers
        system = sc.system
        Qe = system.edge_coordinates(sc.Q0)
        tangent = np.stack([-Qe[:, 1], Qe[:, 0]], axis=-1)
        ok = scenarios.nodes_from_edges(system.tree, 3.0 * tangent)
        Qdd, lam = system.accelerations(sc.Q0, ok)
        assert np.all(np.isfinite(Qdd)) and np.all(np.isfinite(lam))
        for rate in (1e160, 1e200):
            Qd = scenarios.nodes_from_edges(system.tree, rate * tangent)
            assert np.all(np.isfinite(Qd))
            with pytest.raises(ValueError, match=r"overflow|too large"):
                system.accelerations(sc.Q0, Qd)
            with pytest.raises(ValueError, match=r"overflow|too large"):
                system.accelerations(np.stack([sc.Q0, sc.Q0]), np.stack([ok, Qd]))


# -- issue 8 and the documented outputs ------------------------------------------------------------
def test_issue8_max_episode_steps_follows_dt():
    """At dt = 0.01 the env truncates itself after 1000 steps (10 s) and says so everywhere."""
    env = gym.make(TWO, dt=0.01, initial_state="paper")
    assert env.spec.max_episode_steps == 1000
    assert env.unwrapped.sar_spec.max_episode_steps == 1000
    assert SARVectorEnv(2, task="two_link", dt=0.01).max_episode_steps == 1000
    assert SB3VecEnv(TWO, num_envs=2, dt=0.01).max_episode_steps == 1000
    assert gym.make(TWO).spec.max_episode_steps == 500
    env.reset(seed=0)
    zero = np.zeros(2, dtype=np.float32)
    for k in range(1, 1001):
        _, _, terminated, truncated, info = env.step(zero)
        assert not terminated
        assert truncated == (k == 1000), k
    assert info["t"] == pytest.approx(10.0, abs=1e-9)


def test_issue13_rewards_are_float64_on_all_faces():
    """The reward is a Python float on SAREnv and float64 on SARVectorEnv and SB3VecEnv, the
    same numbers on all three."""
    single = gym.make(FIVE)
    single.reset(seed=4)
    venv = SARVectorEnv(2, task="five_link")
    venv.reset(seed=4)
    sb3 = SB3VecEnv(FIVE, num_envs=2, seed=4)
    sb3.reset()
    for a in any_actions((2, 5), 10, seed=5):
        r1 = single.step(a[0])[1]
        r2 = venv.step(a)[1]
        r3 = sb3.step(a)[1]
        assert type(r1) is float
        assert r2.dtype == np.float64 and r3.dtype == np.float64
        assert r1 == r2[0] == r3[0]
        np.testing.assert_array_equal(r2, r3)


def test_issue13_sb3_infos_carry_documented_keys():
    """Every SB3VecEnv info, at reset and every step, has SAREnv's documented keys, the single
    env's values, and on an episode end the terminal observation and the reason."""
    seed = 2
    env = SB3VecEnv(FIVE, num_envs=2, seed=seed, omega_max=2.0)
    singles = [gym.make(FIVE, omega_max=2.0) for _ in range(2)]
    env.reset()
    ref = [s.reset(seed=seed + i)[1] for i, s in enumerate(singles)]
    for info, r in zip(env.reset_infos, ref, strict=True):
        assert set(info) == set(INFO_KEYS)
        for key in INFO_KEYS:
            np.testing.assert_array_equal(info[key], r[key], err_msg=key)
    ends = 0
    for a in any_actions((2, 5), 60, seed=6):
        _, _, dones, infos = env.step(a)
        for i, (info, s) in enumerate(zip(infos, singles, strict=True)):
            _, _, term, trunc, r = s.step(a[i])
            assert dones[i] == (term or trunc)
            assert set(INFO_KEYS) <= set(info)
            for key in INFO_KEYS:
                np.testing.assert_array_equal(info[key], r[key], err_msg=key)
                assert type(info[key]) is type(r[key]), key
            if dones[i]:
                ends += 1
                assert info["termination_reason"] == r["termination_reason"]
                assert "terminal_observation" in info and "TimeLimit.truncated" in info
                s.reset()
            else:
                assert set(info) == set(INFO_KEYS)
    assert ends >= 1



def test_single_and_vector_info_agree_key_for_key():
    """SAREnv's info (spec.info_one), SARVectorEnv's (spec.info_batch) and SB3VecEnv's
    (spec.info_list) give the same documented keys and values for the same episode."""
    single = gym.make(TWO)
    vec = SARVectorEnv(1, task="two_link")
    sb3 = SB3VecEnv(TWO, num_envs=1, seed=4)
    single.reset(seed=4)
    vec.reset(seed=4)
    sb3.reset()
    for a in any_actions((1, 2), 5, seed=1):
        a = np.nan_to_num(a, nan=0.0, posinf=1.0, neginf=-1.0).astype(np.float32)
        info = single.step(a[0])[4]
        vinfo = vec.step(a)[4]
        sinfo = sb3.step(a)[3][0]
        assert list(info)[:len(INFO_KEYS)] == list(INFO_KEYS)
        for k in INFO_KEYS:
            np.testing.assert_array_equal(np.asarray(info[k]), vinfo[k][0], err_msg=k)
            np.testing.assert_array_equal(np.asarray(info[k]), np.asarray(sinfo[k]), err_msg=k)


def test_a_vector_env_whose_constructor_raised_is_collected_silently():
    """Gymnasium's VectorEnv.__del__ closes the half-built object: closing must not raise
    (it did under gymnasium 1.2.2, the version Ray pins: an AttributeError on _renderers)."""
    import gc
    import sys

    seen = []
    hook, sys.unraisablehook = sys.unraisablehook, seen.append
    try:
        with pytest.raises(ValueError):
            SARVectorEnv(2, task="two_link", bogus=1)
        gc.collect()
    finally:
        sys.unraisablehook = hook
    assert not seen, [repr(u.exc_value) for u in seen]
