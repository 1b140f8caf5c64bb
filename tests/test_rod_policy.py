"""agents.training.rod_policy: the per-rod policy's symmetry, locality, size transfer and SB3
plumbing.

Observations are built by hand from random trees (numpy parent pointers, rods numbered in random
order) in the env's layout; a tiny gymnasium env of that layout drives the PPO runs. In space the
layout has the rod's frame vector b_j after the five fields with tangential actions (2 per rod)
and none with projected ones (3 per rod); the last tests run on the real sar_gym 3D envs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # benchmarks/ is not installed: import it from the checkout
    sys.path.insert(0, str(ROOT))

from agents.training.rod_policy import SCALE_REF, RodPolicy, load_rod_model, rod_width  # noqa: E402

D = 2
P = rod_width(D)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """As train.py trains: on 2 busy cores a second intra-op thread slows these small ops a lot."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)
UP, SCALE = 5 * D, 5 * D + 1  # the tree fields' columns within a rod's row


def random_upstream(n: int, rng: np.random.Generator) -> np.ndarray:
    """The upstream field of a random tree of n rods numbered in random order (0: the leader)."""
    parent = rng.integers(0, np.arange(1, n + 1))  # node i's parent, 0 the leader
    label = rng.permutation(n) + 1
    up = np.zeros(n, dtype=np.int64)
    up[label - 1] = np.where(parent == 0, 0, label[np.maximum(parent, 1) - 1])
    return up


def make_obs(up: np.ndarray, rng: np.random.Generator, batch: int = 1, dim: int = D,
             frame: bool = False) -> np.ndarray:
    """(batch, n·P) observations of tree ``up``: unit directions, rates, desired motion (and
    with ``frame`` a random unit b_j ⊥ r̂_j after them)."""
    n = len(up)
    unit = rng.normal(size=(2, batch, n, dim))
    unit /= np.linalg.norm(unit, axis=-1, keepdims=True)
    rate, des_rate, des_acc = (s * rng.normal(size=(batch, n, dim)) for s in (3, 3, 10))
    fields = [unit[0], rate, unit[1], des_rate, des_acc]
    if frame:
        b = rng.normal(size=(batch, n, dim))
        b -= np.sum(b * unit[0], axis=-1, keepdims=True) * unit[0]
        fields.append(b / np.linalg.norm(b, axis=-1, keepdims=True))
    rows = np.concatenate([*fields, np.broadcast_to(up, (batch, n))[..., None].astype(float),
                           rng.uniform(1 / 60, 0.05, size=(batch, n, 1))], axis=-1)
    return rows.reshape(batch, -1).astype(np.float32)


def box_spaces(n: int, k: int = 1, dim: int = D, frame: bool = False
               ) -> tuple[spaces.Box, spaces.Box]:
    w = 50.0
    high = np.r_[np.repeat([1.0, w, 1.0, w, w * w] + [1.0] * frame, dim), n, 0.05]
    high = high.astype(np.float32)
    low = np.r_[-high[:-2], 0.0, 0.0].astype(np.float32)
    return (spaces.Box(np.tile(low, n), np.tile(high, n), dtype=np.float32),
            spaces.Box(-1.0, 1.0, (n * k,), dtype=np.float32))


def make_policy(n: int, seed: int = 0, k: int = 1, dim: int = D, **kwargs) -> RodPolicy:
    """A RodPolicy with O(1) random weights (SB3's init makes the actor's output ~0.01); in
    space k = 2 is the tangential layout (with the frame field), k = 3 the projected one."""
    th.manual_seed(seed)
    spaces_ = box_spaces(n, k, dim, frame=dim == 3 and k == 2)
    policy = RodPolicy(*spaces_, lambda _: 3e-4, dim=dim, **kwargs)
    with th.no_grad():
        for p in policy.parameters():
            p.normal_(0.0, 0.3)
    return policy


def act(policy: RodPolicy, obs: np.ndarray) -> np.ndarray:
    """The deterministic mean action (unclipped)."""
    with th.no_grad():
        return policy._predict(th.as_tensor(obs), deterministic=True).numpy()


def value(policy: RodPolicy, obs: np.ndarray) -> np.ndarray:
    with th.no_grad():
        return policy.predict_values(th.as_tensor(obs)).numpy()


class TreeEnv(gym.Env):
    """Random observations of a random tree in the env's layout; reward -‖a - a*‖², a* the
    paper's law in tangential mode (k_c = k_v = 10), clipped (in space: ``dim=3``, tangential
    on the rod's frame with k = 2, projected with k = 3)."""

    def __init__(self, n_rods: int = 5, episode: int = 16, dim: int = D, k: int = 1) -> None:
        self.n, self.episode, self.dim, self.k = n_rods, episode, dim, k
        self.frame = dim == 3 and k == 2
        self.observation_space, self.action_space = box_spaces(n_rods, k, dim, self.frame)
        self._rng = np.random.default_rng(0)

    def _observe(self) -> np.ndarray:
        obs = make_obs(self._up, self._rng, dim=self.dim, frame=self.frame)[0]
        self._target = (law(obs, self.n) if self.dim == 2 else
                        np.clip(law3(obs.reshape(self.n, -1), self.k == 3), -1, 1).ravel())
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._up, self._t = random_upstream(self.n, self._rng), 0
        return self._observe(), {}

    def step(self, action):
        reward = -float(np.sum((np.asarray(action) - self._target) ** 2))
        self._t += 1
        return self._observe(), reward, False, self._t >= self.episode, {}


def law(obs: np.ndarray, n: int) -> np.ndarray:
    r = obs.reshape(n, P).astype(float)
    u = -10 * (r[:, 0:2] - r[:, 4:6]) - 10 * (r[:, 2:4] - r[:, 6:8]) + r[:, 8:10]
    n_hat = np.stack([-r[:, 1], r[:, 0]], axis=1)
    return np.clip(r[:, SCALE] * np.sum(u * n_hat, axis=1), -1, 1).astype(np.float32)


# -- symmetry and locality ------------------------------------------------------------------------
@pytest.mark.parametrize(("k", "rounds", "dim"),
                         [(1, 2, D), (D, 1, D), (1, 0, D), (2, 2, 3), (3, 1, 3)])
def test_relabelling_rods_permutes_actions_and_keeps_the_value(k, rounds, dim):
    """In the plane and in space (k = 2: tangential with the rod frame, k = 3: projected)."""
    rng = np.random.default_rng(1)
    n = 12
    policy = make_policy(n, k=k, message_rounds=rounds, dim=dim)
    up = random_upstream(n, rng)
    frame = dim == 3 and k == 2
    obs = make_obs(up, rng, batch=3, dim=dim, frame=frame)
    perm = rng.permutation(n)  # new rod i is old rod perm[i]
    new_number = np.empty(n, dtype=np.int64)
    new_number[perm] = np.arange(1, n + 1)
    rows = obs.reshape(3, n, rod_width(dim, frame))[:, perm].copy()
    old_up = up[perm]
    rows[..., -2] = np.where(old_up == 0, 0, new_number[np.maximum(old_up, 1) - 1])
    obs_perm = rows.reshape(3, -1)
    a, a_perm = act(policy, obs).reshape(3, n, k), act(policy, obs_perm).reshape(3, n, k)
    assert np.abs(a).max() > 0.1  # not trivially zero
    np.testing.assert_allclose(a_perm, a[:, perm], atol=1e-5)
    np.testing.assert_allclose(value(policy, obs_perm), value(policy, obs), atol=1e-5)


def _changed(policy: RodPolicy, obs: np.ndarray, rod: int, rng: np.random.Generator
             ) -> np.ndarray:
    """Per-rod |Δ action| when rod ``rod``'s fields (all but upstream) are redrawn."""
    other = make_obs(obs.reshape(-1, P)[:, UP].astype(np.int64), rng)
    rows, new = obs.reshape(-1, P).copy(), other.reshape(-1, P)
    rows[rod, :UP], rows[rod, SCALE] = new[rod, :UP], new[rod, SCALE]
    return np.abs(act(policy, rows.reshape(1, -1)) - act(policy, obs))[0]


def test_reach_of_the_message_rounds_on_a_chain():
    """Chain 1 ← 2 ← … ← 8: with r rounds rod j sees r + 1 rods upstream, r downstream."""
    rng = np.random.default_rng(2)
    n = 8
    obs = make_obs(np.arange(n), rng)  # rod j (number j+1) hangs from rod j-1
    for rounds in (0, 1, 2):
        policy = make_policy(n, message_rounds=rounds)
        j = 3
        for other in range(n):
            seen = bool(_changed(policy, obs, other, rng)[j] > 1e-6)
            assert seen == (j - rounds - 1 <= other <= j + rounds), (rounds, other)


def test_locality_on_a_random_tree():
    """rounds = 0: a rod reads itself and its upstream rod only; rounds = 1: also its children."""
    rng = np.random.default_rng(3)
    n = 15
    up = random_upstream(n, rng)
    obs = make_obs(up, rng)
    local, one = make_policy(n, message_rounds=0), make_policy(n, message_rounds=1)
    parent_of = up - 1  # -1 at the leader
    j = int(np.flatnonzero(np.bincount(parent_of[parent_of >= 0], minlength=n) > 0)[0])
    child = int(np.flatnonzero(parent_of == j)[0])
    for other in range(n):
        delta = _changed(local, obs, other, rng)
        assert delta[other] > 1e-6  # a rod always reads its own fields
        assert (delta[j] > 1e-6) == (other in (j, parent_of[j])), other
    assert _changed(one, obs, child, rng)[j] > 1e-6


def test_action_carries_the_action_scale_factor():
    """The mean is (action_scale / SCALE_REF) · head: a rod of action_scale 0 gets exactly 0."""
    rng = np.random.default_rng(4)
    n = 6
    policy = make_policy(n, message_rounds=1)
    obs = make_obs(np.arange(n), rng)
    rows = obs.reshape(n, P).copy()
    rows[:, SCALE] = SCALE_REF
    a_ref = act(policy, rows.reshape(1, -1))[0]
    assert np.all(np.isfinite(a_ref)) and np.abs(a_ref).max() > 0
    rows[:, SCALE] = 0.0  # a rod of no length is given no action
    np.testing.assert_allclose(act(policy, rows.reshape(1, -1))[0], 0.0, atol=1e-7)


@pytest.mark.parametrize("projected", [False, True])
def test_the_papers_law_is_linear_in_the_features(projected):
    """The actor's linear skip path can express u_j = -k_c e_c - k_v e_v + r̈_d (on n̂_j when
    tangential) exactly: a least-squares fit on random rods leaves no residual."""
    rng = np.random.default_rng(8)
    n = 40
    policy = make_policy(n, k=D if projected else 1)
    obs = make_obs(random_upstream(n, rng), rng, batch=5)
    with th.no_grad():
        g = policy.features(th.as_tensor(obs))
    r = obs.reshape(-1, P).astype(float)
    u = -10 * (r[:, 0:2] - r[:, 4:6]) - 10 * (r[:, 2:4] - r[:, 6:8]) + r[:, 8:10]
    if not projected:
        u = np.sum(u * np.stack([-r[:, 1], r[:, 0]], axis=1), axis=1, keepdims=True)
    target = SCALE_REF * u  # head + skip, before the factor action_scale / SCALE_REF
    x = g.x.numpy().astype(float)
    w, *_ = np.linalg.lstsq(x, target, rcond=None)
    assert np.abs(x @ w - target).max() < 1e-3 * np.abs(target).max()


# -- sizes ----------------------------------------------------------------------------------------
def test_parameter_count_does_not_depend_on_n():
    counts = {n: [tuple(p.shape) for p in make_policy(n).parameters()] for n in (1, 5, 50)}
    assert counts[1] == counts[5] == counts[50]
    assert tuple(make_policy(5, k=D).log_std.shape) == (D,)


def test_saved_5_rod_model_acts_on_50_rods(tmp_path):
    model = PPO(RodPolicy, TreeEnv(5), n_steps=32, batch_size=32, seed=0, device="cpu",
                policy_kwargs=dict(dim=D, message_rounds=2, hidden=32))
    with th.no_grad():
        for p in model.policy.parameters():
            p.normal_(0.0, 0.3)
    path = tmp_path / "rod.zip"
    model.save(path)
    big = load_rod_model(path, DummyVecEnv([lambda: TreeEnv(50)] * 2))
    assert isinstance(big.policy, RodPolicy) and big.policy.hidden == 32
    assert big.observation_space.shape == (50 * P,) and big.action_space.shape == (50,)
    rng = np.random.default_rng(5)
    obs = make_obs(random_upstream(50, rng), rng, batch=4)
    one, _ = big.predict(obs[0], deterministic=True)
    batch, _ = big.predict(obs, deterministic=True)
    assert one.shape == (50,) and batch.shape == (4, 50)
    direct = np.clip(act(model.policy, obs), -1, 1)  # the 5-rod policy's own parameters
    np.testing.assert_allclose(batch, direct, atol=1e-6)
    np.testing.assert_allclose(one, direct[0], atol=1e-6)
    # the policy alone round-trips too (BaseModel.save / load: the constructor parameters)
    big.policy.save(tmp_path / "policy.pt")
    again = RodPolicy.load(tmp_path / "policy.pt", device="cpu")
    np.testing.assert_allclose(act(again, obs), act(big.policy, obs), atol=1e-6)
    big.learn(64)  # and it trains on the bigger tree


def test_load_rod_model_rejects_another_policy_and_vecnormalize(tmp_path):
    path = tmp_path / "mlp.zip"
    PPO("MlpPolicy", TreeEnv(5), n_steps=32, batch_size=32, device="cpu").save(path)
    with pytest.raises(ValueError, match="not a RodPolicy"):
        load_rod_model(path, TreeEnv(5))
    with pytest.raises(ValueError, match="VecNormalize"):
        load_rod_model(path, VecNormalize(DummyVecEnv([lambda: TreeEnv(5)])))


@pytest.mark.slow
def test_short_ppo_learn_runs():
    env = TreeEnv(5)
    model = PPO(RodPolicy, env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu",
                policy_kwargs=dict(dim=D, message_rounds=1, hidden=32))
    model.learn(256)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (5,) and np.all(np.abs(action) <= 1)


def test_space_and_projected_mode_shapes():
    rng = np.random.default_rng(6)
    policy = make_policy(7, k=3, dim=3, message_rounds=1, share_trunk=True)
    assert policy.vf_trunk is None
    assert sum(p.numel() for p in policy.parameters()) < sum(
        p.numel() for p in make_policy(7, k=3, dim=3, message_rounds=1).parameters())
    obs = make_obs(random_upstream(7, rng), rng, batch=2, dim=3)
    actions, values, log_prob = policy(th.as_tensor(obs))
    assert actions.shape == (2, 21) and values.shape == (2, 1) and log_prob.shape == (2,)
    v, lp, ent = policy.evaluate_actions(th.as_tensor(obs), actions)
    assert v.shape == (2, 1) and lp.shape == (2,) and ent.shape == (2,)


# -- space ----------------------------------------------------------------------------------------
P3, P3F = rod_width(3), rod_width(3, frame=True)  # 17 projected, 20 with the frame b_j


def law3(rows: np.ndarray, projected: bool) -> np.ndarray:
    """The paper's law (k_c = k_v = 10) on space rows (m, P), per unit action_scale: u_j itself
    (projected: the env projects it) or its components on (b_j, r̂_j × b_j) (tangential)."""
    r = rows.astype(float)
    u = -10 * (r[:, 0:3] - r[:, 6:9]) - 10 * (r[:, 3:6] - r[:, 9:12]) + r[:, 12:15]
    if projected:
        return u
    b = r[:, 15:18]
    return np.stack([np.sum(u * b, axis=1), np.sum(u * np.cross(r[:, 0:3], b), axis=1)], axis=1)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def rotate(obs: np.ndarray, q: np.ndarray, frame: bool) -> np.ndarray:
    """Every 3-vector field of every rod (the five, and b_j with ``frame``) turned by q."""
    p = rod_width(3, frame)
    rows = obs.reshape(len(obs), -1, p).astype(float)
    vectors = rows[..., :p - 2].reshape(*rows.shape[:2], -1, 3) @ q.T
    rows = np.concatenate([vectors.reshape(*rows.shape[:2], -1), rows[..., p - 2:]], axis=-1)
    return rows.reshape(len(obs), -1).astype(np.float32)


def z_rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("projected", [False, True])
def test_the_papers_law_is_linear_in_the_features_in_space(projected):
    """As in the plane: the skip path can express the law exactly, in the rod's frame
    (tangential, 2 components) or in the world frame (projected: u_j, and P_j u_j too)."""
    rng = np.random.default_rng(8)
    n = 40
    policy = make_policy(n, k=3 if projected else 2, dim=3)
    obs = make_obs(random_upstream(n, rng), rng, batch=5, dim=3, frame=not projected)
    with th.no_grad():
        x = policy.features(th.as_tensor(obs)).x.numpy().astype(float)
    rows = obs.reshape(-1, P3 if projected else P3F)
    u = law3(rows, projected)
    targets = [u]
    if projected:
        r_hat = rows[:, 0:3].astype(float)
        targets.append(u - np.sum(u * r_hat, axis=1, keepdims=True) * r_hat)
    for target in targets:
        target = SCALE_REF * target
        w, *_ = np.linalg.lstsq(x, target, rcond=None)
        assert np.abs(x @ w - target).max() < 1e-3 * np.abs(target).max()


def test_tangential_action_in_space_is_invariant_under_any_rotation():
    """With every vector in the rod's frame (r̂_j, b_j, r̂_j × b_j), turning the whole scene —
    every field and every frame vector b_j — by any rotation (about the vertical z or not)
    changes neither the features, the actions (their components on the turned frame) nor the
    value."""
    rng = np.random.default_rng(9)
    n = 10
    policy = make_policy(n, k=2, dim=3, message_rounds=2)
    obs = make_obs(random_upstream(n, rng), rng, batch=3, dim=3, frame=True)
    a, v = act(policy, obs), value(policy, obs)
    with th.no_grad():
        x = policy.features(th.as_tensor(obs)).x.numpy()
    assert np.abs(a).max() > 0.1
    for q in (z_rotation(0.7), random_rotation(rng), random_rotation(rng)):
        turned = rotate(obs, q, frame=True)
        with th.no_grad():
            np.testing.assert_allclose(policy.features(th.as_tensor(turned)).x.numpy(), x,
                                       atol=2e-5)
        np.testing.assert_allclose(act(policy, turned), a, atol=2e-5)
        np.testing.assert_allclose(value(policy, turned), v, atol=2e-5)


def test_projected_features_in_space_turn_with_the_scene():
    """Projected mode has no rod frame (hairy ball): its features are world-frame vectors and
    rotation-invariant scalars. What holds under a rotation q is that each vector block turns by
    q and each scalar stays; the action, a free MLP of those numbers, is not equivariant."""
    rng = np.random.default_rng(10)
    n = 8
    policy = make_policy(n, k=3, dim=3, message_rounds=1)
    obs = make_obs(random_upstream(n, rng), rng, batch=2, dim=3)
    own = ["v"] * 7 + ["s"] * 6 + ["v"] * 6  # world vectors, v·r̂, P_j v
    blocks = own + own + ["s"] * 3 + ["s", "v"]  # parent's, scale/flag/children, upstream
    assert sum(3 if b == "v" else 1 for b in blocks) == policy.features.n_out
    for q in (z_rotation(-1.1), random_rotation(rng)):
        with th.no_grad():
            x = policy.features(th.as_tensor(obs)).x.numpy().astype(float)
            x_turned = policy.features(th.as_tensor(rotate(obs, q, frame=False))).x.numpy()
        expected, i = [], 0
        for b in blocks:
            expected.append(x[:, i:i + 3] @ q.T if b == "v" else x[:, i:i + 1])
            i += 3 if b == "v" else 1
        np.testing.assert_allclose(x_turned, np.concatenate(expected, axis=1), atol=2e-5)


@pytest.mark.parametrize(("k", "explicit"), [(2, False), (2, True), (3, False)])
def test_saved_5_rod_model_acts_on_30_rods_in_space(tmp_path, k, explicit):
    """Both space layouts save and load across sizes; ``frame`` is resolved from the zip's
    spaces when it was left to inference, and the policy's own save keeps it."""
    kwargs = dict(dim=3, message_rounds=1, hidden=16) | ({"frame": k == 2} if explicit else {})
    model = PPO(RodPolicy, TreeEnv(5, dim=3, k=k), n_steps=32, batch_size=32, seed=0,
                device="cpu", policy_kwargs=kwargs)
    assert model.policy.frame == (k == 2) and model.policy.per_rod_actions == k
    with th.no_grad():
        for p in model.policy.parameters():
            p.normal_(0.0, 0.3)
    path = tmp_path / "rod3.zip"
    model.save(path)
    big = load_rod_model(path, DummyVecEnv([lambda: TreeEnv(30, dim=3, k=k)] * 2))
    assert big.policy.frame == (k == 2) and big.action_space.shape == (30 * k,)
    rng = np.random.default_rng(11)
    obs = make_obs(random_upstream(30, rng), rng, batch=3, dim=3, frame=k == 2)
    batch, _ = big.predict(obs, deterministic=True)
    np.testing.assert_allclose(batch, np.clip(act(model.policy, obs), -1, 1), atol=1e-6)
    big.policy.save(tmp_path / "policy.pt")
    again = RodPolicy.load(tmp_path / "policy.pt", device="cpu")
    assert again.frame == (k == 2)
    np.testing.assert_allclose(act(again, obs), act(big.policy, obs), atol=1e-6)
    other = 5 - k  # the other space layout (3 <-> 2 actions per rod)
    with pytest.raises(ValueError, match="action_mode"):
        load_rod_model(path, TreeEnv(30, dim=3, k=other))
    big.learn(32)


def test_ppo_on_fivelink3d_zero_shot_on_a_random_3d_tree_and_the_analytic_law(tmp_path):
    """The real 3D envs: a short PPO run on FiveLink3D; its zip acts on a new 11-rod random tree
    in space; the baseline's actions (its u_j on the env's own frame) are linear in the features
    in both action modes; a planar model and the other action mode are refused by name."""
    import sar_gym  # noqa: F401  (registers the envs)
    from sar_gym.baselines import DecentralizedController

    env = gym.make("sar_gym/FiveLink3D-v0", observe_tree=True)
    model = PPO(RodPolicy, env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu",
                policy_kwargs=dict(dim=3, message_rounds=1, hidden=16))
    assert model.policy.frame and model.policy.per_rod_actions == 2
    model.learn(64)
    path = tmp_path / "five3d.zip"
    model.save(path)
    tree = gym.make("sar_gym/RandomTree3D-v0", n_links=12, tree_seed=None)
    big = load_rod_model(path, tree)
    obs, _ = tree.reset(seed=0)
    for _ in range(3):
        action, _ = big.predict(obs, deterministic=True)
        assert action.shape == tree.action_space.shape and np.all(np.abs(action) <= 1)
        obs, *_ = tree.step(action)

    for mode in ("tangential", "projected"):
        e = gym.make("sar_gym/FiveLink3D-v0", observe_tree=True, action_mode=mode)
        spec, controller = e.unwrapped.sar_spec, DecentralizedController(e)
        rng = np.random.default_rng(12)
        o, _ = e.reset(seed=0)
        seen = []
        for _ in range(12):
            seen.append(o)
            noise = 0.3 * rng.uniform(-1, 1, e.action_space.shape)
            o, *_ = e.step((controller.predict(o)[0] + noise).astype(np.float32))
        seen = np.array(seen, dtype=np.float32)
        policy = RodPolicy(e.observation_space, e.action_space, lambda _: 3e-4, dim=3)
        assert policy.frame == (mode == "tangential")
        with th.no_grad():
            x = policy.features(th.as_tensor(seen)).x.numpy().astype(float)
        U = controller.edge_inputs(seen) / spec.u_max  # (B, n, 3), P_j u_j / u_max
        if mode == "tangential":
            r, b = (spec.obs.field(seen, name) for name in ("direction", "frame"))
            U = np.stack([np.sum(U * b, -1), np.sum(U * np.cross(r, b), -1)], axis=-1)
        scale = spec.obs.field(seen, "action_scale") / SCALE_REF
        target = (U / scale).reshape(len(x), -1)
        w, *_ = np.linalg.lstsq(x, target, rcond=None)
        assert np.abs(x @ w - target).max() < 1e-4 * np.abs(target).max(), mode
        if mode == "projected":
            with pytest.raises(ValueError, match="action_mode"):
                load_rod_model(path, e)

    planar = tmp_path / "planar.zip"
    PPO(RodPolicy, TreeEnv(5), n_steps=32, batch_size=32, device="cpu",
        policy_kwargs=dict(hidden=8, message_rounds=0)).save(planar)
    with pytest.raises(ValueError, match=r"2D .*cannot act on a 3D env"):
        load_rod_model(planar, env)
    with pytest.raises(ValueError, match="do not fit"):  # no sar_spec: told by the widths
        load_rod_model(planar, TreeEnv(5, dim=3, k=2))


def test_bad_layouts_raise_in_space():
    with pytest.raises(ValueError, match=r"6\*dim\+2.*5\*dim\+2"):
        RodPolicy(spaces.Box(-1, 1, (5 * P3F + 3,)), spaces.Box(-1, 1, (10,)), lambda _: 3e-4,
                  dim=3)
    with pytest.raises(ValueError, match="frame=True needs dim=3"):
        RodPolicy(*box_spaces(5), lambda _: 3e-4, frame=True)
    with pytest.raises(ValueError, match=r"k = 3 .*frame=True"):  # tangential without the frame
        RodPolicy(*box_spaces(5, k=3, dim=3)[:1], spaces.Box(-1, 1, (10,)), lambda _: 3e-4,
                  dim=3, frame=False)
    with pytest.raises(ValueError, match="6\\*dim\\+2"):  # the frame, on a projected layout
        RodPolicy(*box_spaces(5, k=3, dim=3), lambda _: 3e-4, dim=3, frame=True)
    with pytest.raises(ValueError, match="n_rods \\* k"):
        RodPolicy(*box_spaces(5, k=2, dim=3, frame=True)[:1], spaces.Box(-1, 1, (15,)),
                  lambda _: 3e-4, dim=3, frame=True)
    policy = make_policy(4, k=2, dim=3)
    rng = np.random.default_rng(13)
    obs = make_obs(np.arange(4), rng, dim=3, frame=True)
    with pytest.raises(ValueError, match="multiple of the row"):
        policy._predict(th.as_tensor(obs[:, :-1]))
    with pytest.raises(ValueError, match="n_rods \\* k"):
        policy.evaluate_actions(th.as_tensor(obs), th.zeros(1, 4))
    bad = obs.reshape(4, P3F).copy()
    bad[1, -2] = 2  # rod 2 upstream of itself
    with pytest.raises(ValueError, match="upstream"):
        policy._predict(th.as_tensor(bad.reshape(1, -1)))


# -- errors ---------------------------------------------------------------------------------------
def test_bad_layouts_raise():
    with pytest.raises(ValueError, match="5\\*dim\\+2"):
        RodPolicy(spaces.Box(-1, 1, (5 * P + 3,)), spaces.Box(-1, 1, (5,)), lambda _: 3e-4)
    with pytest.raises(ValueError, match="n_rods \\* k"):
        RodPolicy(*box_spaces(5, k=1)[:1], spaces.Box(-1, 1, (7,)), lambda _: 3e-4)
    policy = make_policy(5)
    rng = np.random.default_rng(7)
    obs = make_obs(np.arange(4), rng)
    with pytest.raises(ValueError, match="multiple of the row"):
        policy._predict(th.as_tensor(obs[:, :-1]))
    with pytest.raises(ValueError, match="n_rods \\* k"):
        policy.evaluate_actions(th.as_tensor(obs), th.zeros(1, 5))
    bad = obs.reshape(4, P).copy()
    bad[2, UP] = 3  # rod 3 upstream of itself
    with pytest.raises(ValueError, match="upstream"):
        policy._predict(th.as_tensor(bad.reshape(1, -1)))


# -- the benchmark --------------------------------------------------------------------------------
def test_benchmark_runs_on_tiny_sizes():
    from benchmarks import rod_policy

    result = rod_policy.run(sizes=(10, 40), repeats=1, batches=(1, 2), window_s=0.005)
    assert {"sizes", "rows", "per_rod_ratio", "n_parameters"} <= set(result)
    assert len(result["rows"]) == 2 * 2 * 2  # families × sizes × batches
    for row in result["rows"]:
        assert row["forward_us"] > 0 and row["predict_us"] > 0 and row["forward_us_per_rod"] > 0
    assert set(result["per_rod_ratio"]) == {"chain.b1", "chain.b2", "random.b1", "random.b2"}
    assert all(x > 0 for x in result["per_rod_ratio"].values())
    assert "| chain | 40 | 2 |" in rod_policy.markdown(result)
