"""The tasks behind the registered ids, and the per-episode draws of start state and leader force.

Both the single and the vector environment build their :class:`~sar_gym.envs.core.EnvConfig` and
draw their episodes here, from each sub-environment's own random generator, so that sub-env i of a
vector env seeded s is the single env seeded s + i.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from sar_gym import scenarios
from sar_gym.envs.core import FORCE_COMPONENTS, PROJECTED, TANGENTIAL, EnvConfig
from sar_gym.scenarios import Scenario, nodes_from_edges
from sar_gym.trajectories import SinusoidalForce

Array = NDArray[np.float64]

TASKS: dict[str, Callable[..., Scenario]] = {
    "two_link": lambda n_links=None, tree_seed=None: scenarios.two_link(),
    "five_link": lambda n_links=None, tree_seed=None: scenarios.five_link(),
    "chain": lambda n_links=5, tree_seed=None: scenarios.chain(n_links),
    "random_tree": lambda n_links=5, tree_seed=0: scenarios.random_tree(n_links, tree_seed),
}
ACTION_MODES = {"tangential": TANGENTIAL, "projected": PROJECTED}
INITIAL_STATES = ("paper", "random")
LEADER_FORCES = ("paper", "none", "random")
EPISODE_SECONDS = 10.0  # as the paper's runs
# Default RK4 substeps per 0.02 s control step: 2, and one more per DEPTH_PER_SUBSTEP rods of depth
# (a 1000-rod chain needs h <= 0.0025 s; measured with scenarios.chain).
DEPTH_PER_SUBSTEP = 250

# Random starts: each link's angle off the task's start, uniform in +-ANGLE_NOISE rad, and its
# angular rate uniform in +-RATE_NOISE rad/s; the leader starts at the origin at rest.
ANGLE_NOISE = 0.5
RATE_NOISE = 1.0
# Random leader forces: FORCE_COMPONENTS sinusoids, each of random direction, magnitude uniform in
# [0, RANDOM_FORCE_ACCEL * total mass / FORCE_COMPONENTS] N, frequency uniform in
# RANDOM_FORCE_HZ and random phase.
RANDOM_FORCE_ACCEL = 0.6
RANDOM_FORCE_HZ = (0.1, 1.0)


def make_config(
    task: str,
    *,
    n_links: int | None = None,
    tree_seed: int | None = None,
    dt: float = 0.02,
    substeps: int | None = None,
    u_max: float | None = None,
    action_mode: str = "tangential",
    reward_weights: tuple[float, float, float] = (1.0, 0.05, 0.01),
    omega_max: float = 50.0,
) -> EnvConfig:
    """Validate the env kwargs and build the task's configuration (see SAREnv for each)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {sorted(TASKS)}")
    kwargs = {k: v for k, v in (("n_links", n_links), ("tree_seed", tree_seed)) if v is not None}
    if task in ("two_link", "five_link") and kwargs:
        raise ValueError(f"task {task!r} is fixed by the paper; it takes no n_links or tree_seed")
    if task == "chain" and "tree_seed" in kwargs:
        raise ValueError("task 'chain' has one tree for each n_links; it takes no tree_seed")
    scenario = TASKS[task](**kwargs)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt (the control period, s) must be finite and > 0, got {dt}")
    if substeps is None:  # deep trees whip: tension, and so stiffness, grows with depth
        substeps = max(2, int(np.ceil(scenario.system.tree.depth.max() / DEPTH_PER_SUBSTEP)))
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps}")
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {sorted(ACTION_MODES)}, got {action_mode!r}")
    if u_max is None:  # the PD term's size at the worst edge error, 2 l: the paper's law fits
        u_max = 2.0 * scenario.kc * float(np.max(scenario.system.lengths))
    if not (np.isfinite(u_max) and u_max > 0):
        raise ValueError(f"u_max must be finite and > 0, got {u_max}")
    w = np.asarray(reward_weights, dtype=float)
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(
            f"reward_weights must be 3 finite weights >= 0 (tracking, velocity, effort), got {w}"
        )
    if not (np.isfinite(omega_max) and omega_max > 0):
        raise ValueError(f"omega_max must be finite and > 0, got {omega_max}")
    return EnvConfig(scenario, float(dt), int(substeps), float(u_max), ACTION_MODES[action_mode],
                     float(w[0]), float(w[1]), float(w[2]), float(omega_max), EPISODE_SECONDS)


def check_modes(initial_state: str, leader_force: object) -> None:
    if initial_state not in INITIAL_STATES:
        raise ValueError(f"initial_state must be one of {INITIAL_STATES}, got {initial_state!r}")
    if not (callable(leader_force) or (isinstance(leader_force, str)
                                        and leader_force in LEADER_FORCES)):
        raise ValueError(
            f"leader_force must be one of {LEADER_FORCES} or a callable t -> (2,), "
            f"got {leader_force!r}"
        )


def initial_state(config: EnvConfig, mode: str, rng: np.random.Generator) -> tuple[Array, Array]:
    """(Q, Q̇) at the start of an episode: the task's start, or a seeded perturbation of it."""
    sc = config.scenario
    if mode == "paper":
        return np.array(sc.Q0), np.array(sc.Qdot0)
    tree, ell = sc.system.tree, sc.system.lengths
    Qe0 = sc.Q0[1:] - sc.Q0[tree.parents[1:]]
    phi = np.arctan2(Qe0[:, 1], Qe0[:, 0]) + rng.uniform(-ANGLE_NOISE, ANGLE_NOISE, ell.size)
    rate = rng.uniform(-RATE_NOISE, RATE_NOISE, ell.size)
    radial = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    tangent = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    Q = nodes_from_edges(tree, ell[:, None] * radial)
    Qd = nodes_from_edges(tree, (ell * rate)[:, None] * tangent)
    return Q, Qd


def leader_force(config: EnvConfig, mode: object, rng: np.random.Generator) -> SinusoidalForce:
    """The episode's f_l(t) as sinusoids; a user callable is evaluated by the env instead."""
    sc = config.scenario
    if mode == "paper":
        return sc.leader_force
    if mode == "random":
        K = FORCE_COMPONENTS
        size = rng.uniform(0.0, RANDOM_FORCE_ACCEL * sc.system.total_mass / K, K)
        direction = rng.uniform(0.0, 2 * np.pi, K)
        amp = size[:, None] * np.stack([np.cos(direction), np.sin(direction)], axis=-1)
        omega = 2 * np.pi * rng.uniform(*RANDOM_FORCE_HZ, K)
        return SinusoidalForce(amp, omega, rng.uniform(0.0, 2 * np.pi, K))
    return SinusoidalForce([0.0, 0.0])  # "none", and the zero bank behind a callable
