"""Gymnasium environments of SAR systems; importing :mod:`sar_gym` registers them.

| id | task | kwargs |
|---|---|---|
| ``sar_gym/TwoLink-v0`` | the paper's Section V-A, constant desired shape | |
| ``sar_gym/FiveLink-v0`` | the paper's Section V-B flapping | |
| ``sar_gym/Chain-v0`` | a travelling wave along a chain | ``n_links`` |
| ``sar_gym/RandomTree-v0`` | a random tree holding a random shape (a new one per | ``n_links``, |
| | episode with ``tree_seed=None``) | ``tree_seed`` |
| ``sar_gym/Star-v0`` | a leader with ``n_links`` spokes spreading and swaying | ``n_links`` |
| ``sar_gym/FiveLink3D-v0`` | the five-link flapper in space, flapping out of plane | |
| ``sar_gym/RandomTree3D-v0`` | a random tree in space, directions on the sphere | as RandomTree |
| ``sar_gym/CartPendulums-v0`` | the paper's Fig. 1: two pendulums on a cart on a rail, | |
| | the cart pushed along it | |
| ``sar_gym/SafeFold-v0`` | a pinned bird folds its wings from over its back to | ``collisions`` |
| | under its belly; the paper's law cuts them through the hub | (``"cost"``) |
| ``sar_gym/SafeFold3D-v0`` | the bird in space with a fuselage across the fold | as SafeFold |
| ``sar_gym/SwingUp-v0`` | a pinned double pendulum swings up and holds upright, | joint |
| | its base's motor alone (the pendubot) | torques |
| ``sar_gym/Reorient-v0`` | the falling cat: a free chain in zero gravity turns by | joint |
| | 90° with internal torques and ends in its starting shape | torques |

Every id takes ``collisions="off"|"cost"|"terminate"``, ``rod_radius`` and ``obstacles``
(:mod:`sar_gym.geometry`): ``"off"`` (default) everywhere but on the Safe ids, where it is
``"cost"``, with 1 cm rods and 5 s episodes (:data:`sar_gym.scenarios.SAFE_DEFAULTS`).

Every id takes ``action_mode="joint_torque"`` (motors at the joints, issue 22), with
``actuated`` (a mask of the joints with a motor) and ``torque_max``; it is the default on the
torque ids.

Every planar task also takes ``dim=3`` (the task in the vertical x-z plane of space), and every
task ``root="free"|"pinned"|"rail"``.

Every id has 10 s episodes, truncated by the env itself after ``round(10 / dt)`` steps (500 at the
default ``dt=0.02``; ``env.spec.max_episode_steps`` follows ``dt``), and a ``vector_entry_point``,
so ``gym.make_vec(id, n, vectorization_mode="vector_entry_point")`` gives the native
:class:`SARVectorEnv`.

| module | what |
|---|---|
| :mod:`~sar_gym.envs.spec` | what an env exposes: spaces, named observation fields, info |
| :mod:`~sar_gym.envs.tasks` | the registered tasks, kwargs validation, per-episode draws |
| :mod:`~sar_gym.envs.step` | the compiled step: action → transition → observation → reward |
| :mod:`~sar_gym.envs.batch` | the state and buffers of B systems (no Gymnasium logic) |
| :mod:`~sar_gym.envs.sar_env`, :mod:`~sar_gym.envs.vector`, :mod:`~sar_gym.envs.sb3` | the faces |
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from sar_gym.envs.sar_env import SAREnv
from sar_gym.envs.vector import SARVectorEnv
from sar_gym.scenarios import SAFE_DEFAULTS

__all__ = ["ENV_IDS", "SAFE_IDS", "TORQUE_IDS", "SAREnv", "SARVectorEnv", "SB3VecEnv",
           "register_envs"]

ENV_IDS = {
    "sar_gym/TwoLink-v0": {"task": "two_link"},
    "sar_gym/FiveLink-v0": {"task": "five_link"},
    "sar_gym/Chain-v0": {"task": "chain", "n_links": 5},
    "sar_gym/RandomTree-v0": {"task": "random_tree", "n_links": 5, "tree_seed": 0},
    "sar_gym/Star-v0": {"task": "star", "n_links": 5},
    "sar_gym/FiveLink3D-v0": {"task": "five_link_3d"},
    "sar_gym/RandomTree3D-v0": {"task": "random_tree", "n_links": 5, "tree_seed": 0, "dim": 3},
    "sar_gym/CartPendulums-v0": {"task": "cart_two_pendulums"},
    "sar_gym/SafeFold-v0": {"task": "safe_fold", "collisions": "cost",
                            **SAFE_DEFAULTS["safe_fold"]},
    "sar_gym/SafeFold3D-v0": {"task": "safe_fold_3d", "collisions": "cost",
                              **SAFE_DEFAULTS["safe_fold_3d"]},
    "sar_gym/SwingUp-v0": {"task": "swing_up", "action_mode": "joint_torque",
                           "reward_weights": (1.0, 0.01, 0.01)},
    "sar_gym/Reorient-v0": {"task": "reorient", "action_mode": "joint_torque"},  # f_l = 0
}
# The Safe ids: collisions between the robot's parts are their cost (issue 20).
SAFE_IDS = ("sar_gym/SafeFold-v0", "sar_gym/SafeFold3D-v0")
# The joint-torque ids: motors at the joints, tasks only learning solves (issue 22).
TORQUE_IDS = ("sar_gym/SwingUp-v0", "sar_gym/Reorient-v0")


def __getattr__(name: str) -> Any:
    """``SB3VecEnv`` on first use: it subclasses SB3's VecEnv, and sar_gym works without SB3."""
    if name == "SB3VecEnv":
        from sar_gym.envs.sb3 import SB3VecEnv

        return SB3VecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` with Gymnasium (idempotent)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="sar_gym.envs.sar_env:SAREnv",
            vector_entry_point="sar_gym.envs.vector:SARVectorEnv",
            max_episode_steps=None,  # the env truncates itself after 10 s at any dt
            kwargs=dict(kwargs),
        )
