"""Collisions on every face (issue 20): the vector env, SB3VecEnv and the per-rod PettingZoo env
carry the single env's cost, clearance and contacts; rods in contact are drawn red; the Safe ids
are registered with the cost on."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import sar_gym
from sar_gym.baselines import DecentralizedController
from sar_gym.envs import SAFE_IDS
from sar_gym.envs.rendering import CONTACT
from sar_gym.envs.sb3 import SB3VecEnv
from sar_gym.geometry import min_clearance

ID = "sar_gym/SafeFold-v0"
STEPS = 60  # the paper's law has cut a forearm through the hub by then (about 0.5 s)


def _law_run(env: gym.Env, seed: int, steps: int = STEPS) -> list[dict]:
    """The paper's law from seed ``seed``: every step's info."""
    law = DecentralizedController(env)
    obs, _ = env.reset(seed=seed)
    infos = []
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(law.predict(obs)[0])
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def test_safe_ids_are_registered_with_the_cost_on() -> None:
    for env_id in SAFE_IDS:
        env = gym.make(env_id)
        assert env.unwrapped.collisions == "cost" and env.unwrapped.rod_radius == 0.01
        _, info = env.reset(seed=0)
        assert info["cost"] == 0.0 and info["min_clearance"] > 0  # starts are drawn free
        infos = _law_run(env, 0)
        assert sum(i["cost"] for i in infos) > 0  # the paper's law collides


def test_vector_env_carries_the_single_envs_cost() -> None:
    """Sub-env i of a vector env seeded s is the single env seeded s + i, cost included."""
    n = 3
    venv = gym.make_vec(ID, n, vectorization_mode="vector_entry_point")
    law = DecentralizedController(gym.make(ID))
    obs, info = venv.reset(seed=4)
    assert info["cost"].shape == (n,) and info["_cost"].all()
    costs, clearance = [], []
    for _ in range(STEPS):
        actions = np.stack([law.predict(o)[0] for o in obs])
        obs, _, _, _, info = venv.step(actions)
        costs.append(info["cost"].copy())
        clearance.append(info["min_clearance"].copy())
    for i in range(n):
        single = _law_run(gym.make(ID), 4 + i)
        np.testing.assert_array_equal([s["cost"] for s in single], np.array(costs)[:, i])
        np.testing.assert_array_equal([s["min_clearance"] for s in single],
                                      np.array(clearance)[:, i])


def test_sb3_vec_env_infos_have_the_cost() -> None:
    venv = SB3VecEnv(ID, 2)
    law = DecentralizedController(gym.make(ID))
    obs = venv.reset()
    total = np.zeros(2)
    for _ in range(STEPS):
        obs, _, _, infos = venv.step(np.stack([law.predict(o)[0] for o in obs]))
        total += [i["cost"] for i in infos]
        assert all({"cost", "min_clearance", "collisions"} <= set(i) for i in infos)
    assert np.all(total > 0)


def test_per_rod_env_gives_each_rod_its_own_cost() -> None:
    """The per-rod costs are the flags of the rods that touched: their maximum is the team's
    cost, and a rod that touched is in a counted pair with another that did (or an obstacle)."""
    pz = sar_gym.parallel_env(ID)
    single = gym.make(ID)
    law = DecentralizedController(single)
    pz.reset(seed=2)
    team_obs, _ = single.reset(seed=2)
    seen = 0.0
    for _ in range(STEPS):
        a = law.predict(team_obs)[0].reshape(len(pz.agents), -1)
        _, _, _, _, infos = pz.step({agent: a[j] for j, agent in enumerate(pz.agents)})
        team_obs, _, _, _, team = single.step(a.reshape(-1))
        rod = np.array([infos[agent]["cost"] for agent in pz.possible_agents])
        assert rod.max() == team["cost"]
        seen += rod.sum()
        assert all(infos[agent]["min_clearance"] == team["min_clearance"] for agent in infos)
    assert seen > 0


def test_rods_in_contact_are_drawn_red() -> None:
    env = gym.make(ID, render_mode="rgb_array", collisions="terminate")
    before = env.reset(seed=1) and env.render()
    red = np.all(before == CONTACT, axis=-1).sum()
    infos = _law_run(env, 1, 200)
    assert infos[-1]["termination_reason"] == "collision"
    frame = env.render()
    assert np.all(frame == CONTACT, axis=-1).sum() > red + 50  # the rods in contact, red


@pytest.mark.parametrize("env_id", ["sar_gym/FiveLink-v0", "sar_gym/FiveLink3D-v0"])
def test_collisions_off_is_the_default_and_changes_nothing(env_id: str) -> None:
    """Today's ids check nothing by default (no safety keys) and step exactly as with "cost"
    apart from those keys: the clearance stage reads the state, never writes it."""
    plain, checked = gym.make(env_id), gym.make(env_id, collisions="cost")
    o1, i1 = plain.reset(seed=3)
    o2, i2 = checked.reset(seed=3)
    assert "cost" not in i1 and "cost" in i2
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-1, 1, plain.action_space.shape)
        o1, r1, *_ = plain.step(a)
        o2, r2, *_ = checked.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2


FACES = {
    "single": lambda **kw: gym.make("sar_gym/FiveLink-v0", **kw),
    "vector": lambda **kw: gym.make_vec("sar_gym/FiveLink-v0", 2,
                                        vectorization_mode="vector_entry_point", **kw),
    "sb3": lambda **kw: SB3VecEnv("sar_gym/FiveLink-v0", 2, **kw),
    "per_rod": lambda **kw: sar_gym.parallel_env("sar_gym/FiveLink-v0", **kw),
}


@pytest.mark.parametrize("face", sorted(FACES))
@pytest.mark.parametrize(("kwargs", "named"), [
    ({"collisions": "bogus"}, "collisions"),
    ({"collisions": "cost", "rod_radius": -0.01}, "rod_radius"),
    ({"collisions": "cost", "obstacles": {"spheres": [[0.0, 1.0]]}}, "spheres"),
    ({"collisions": "cost", "obstacles": {"walls": []}}, "obstacles"),
    ({"collisions": "cost", "rod_radius": 0.2}, "in collision"),  # the task's start touches
])
def test_bad_collision_input_is_refused_on_every_face(face, kwargs, named):
    with pytest.raises(ValueError, match=named):
        FACES[face](**kwargs)


def test_a_state_in_collision_is_refused_by_set_state_on_the_vector_env():
    """A state the paper's law reaches by cutting a forearm through the hub (found with the
    collisions off) is refused where they are on, and the sub-env is left as it was."""
    free = gym.make(ID, collisions="off")
    law = DecentralizedController(free)
    obs, _ = free.reset(seed=0)
    u = free.unwrapped
    while True:
        obs, *_ = free.step(law.predict(obs)[0])
        if min_clearance(u.state.Q, u.system.tree.parents, u.rod_radius)[1]:
            break
    venv = gym.make_vec(ID, 2, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    before = venv.unwrapped.state.Q.copy()
    with pytest.raises(ValueError, match="in collision"):
        venv.unwrapped.set_state(u.state.Q, u.state.Qdot, indices=[1])
    np.testing.assert_array_equal(venv.unwrapped.state.Q, before)
