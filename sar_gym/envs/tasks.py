"""The tasks behind the registered ids, and the per-episode draws of start state and leader force.

Both the single and the vector environment build their :class:`EnvConfig` and
draw their episodes here, from each sub-environment's own random generator, so that sub-env i of a
vector env seeded s is the single env seeded s + i.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sar_gym import scenarios
from sar_gym.conditions import Conditions, check_mass_range, make_conditions
from sar_gym.dynamics import SARSystem
from sar_gym.envs.batch import FORCE_COMPONENTS, SARBatch
from sar_gym.envs.spec import ObsLayout, SARSpec
from sar_gym.envs.step import StepParams
from sar_gym.geometry import (
    COLLISION_MODES,
    Obstacles,
    check_radius,
    collision_pairs,
    make_obstacles,
    min_clearance,
)
from sar_gym.model import root_code
from sar_gym.scenarios import Scenario
from sar_gym.trajectories import SinusoidalForce

Array = NDArray[np.float64]

TASKS: dict[str, Callable[..., Scenario]] = {
    "two_link": lambda n_links=None, tree_seed=None, dim=2: scenarios.two_link(dim),
    "five_link": lambda n_links=None, tree_seed=None, dim=2: scenarios.five_link(dim),
    "five_link_3d": lambda n_links=None, tree_seed=None, dim=3: scenarios.five_link_3d(),
    "cart_two_pendulums": lambda n_links=None, tree_seed=None, dim=2: (
        scenarios.cart_two_pendulums()),
    "safe_fold": lambda n_links=None, tree_seed=None, dim=2: scenarios.safe_fold(dim),
    "safe_fold_3d": lambda n_links=None, tree_seed=None, dim=3: scenarios.safe_fold_3d(),
    "swing_up": lambda n_links=None, tree_seed=None, dim=2: scenarios.swing_up(dim),
    "reorient": lambda n_links=None, tree_seed=None, dim=2: scenarios.reorient(dim),
    "chain": lambda n_links=5, tree_seed=None, dim=2: scenarios.chain(n_links, dim=dim),
    "star": lambda n_links=5, tree_seed=None, dim=2: scenarios.star(n_links, dim=dim),
    # tree_seed None: a new tree every episode (tree 0 stands in until the first reset)
    "random_tree": lambda n_links=5, tree_seed=None, dim=2: scenarios.random_tree(
        n_links, 0 if tree_seed is None else tree_seed, dim),
}
# the paper's systems and the spatial flapper take no n_links
FIXED_SIZE = ("two_link", "five_link", "five_link_3d", "cart_two_pendulums", "safe_fold",
              "safe_fold_3d", "swing_up", "reorient")
# the tasks of one dimension only
FIXED_DIM = {"five_link_3d": 3, "cart_two_pendulums": 2, "safe_fold_3d": 3}
DIMS = (2, 3)
ONE_TREE = ("chain", "star")  # one tree per n_links: no tree_seed
ACTION_MODES = ("tangential", "projected", "joint_torque")
INITIAL_STATES = ("paper", "random")
LEADER_FORCES = ("paper", "none", "random")
EPISODE_SECONDS = 10.0  # as the paper's runs; max_episode_steps = round(EPISODE_SECONDS / dt)
# The default RK4 step h: at most H_MAX s, and H_MAX * DEPTH_PER_H / depth for trees deeper than
# DEPTH_PER_H rods, whose tension, and so stiffness, grows with depth (a 1000-rod chain needs
# h <= 2.5 ms: measured with scenarios.chain); substeps = max(2, ceil(dt / h)).
H_MAX = 0.01
DEPTH_PER_H = 250
# dt bounds: below 1e-4 s an episode has 1e5+ steps; beyond 100 s it is one step long.
DT_RANGE = (1e-4, 100.0)
# omega_max bounds the observation's rates and omega_max² its accelerations, which must stay
# finite in float32; beyond 1e6 rad/s no step of this integrator is meaningful anyway.
OMEGA_MAX_LIMIT = 1e6

# Random starts: each link's angle off the task's start, uniform in +-ANGLE_NOISE rad, and its
# angular rate uniform in +-RATE_NOISE rad/s; the leader starts at the origin at rest.
ANGLE_NOISE = 0.5
RATE_NOISE = 1.0
# Random leader forces: FORCE_COMPONENTS sinusoids, each of random direction, magnitude uniform in
# [0, RANDOM_FORCE_ACCEL * total mass / FORCE_COMPONENTS] N, frequency uniform in
# RANDOM_FORCE_HZ and random phase.
RANDOM_FORCE_ACCEL = 0.6
RANDOM_FORCE_HZ = (0.1, 1.0)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a task; see :class:`sar_gym.envs.SAREnv` for the meaning."""

    scenario: Scenario
    dt: float
    substeps: int
    u_max: float
    action_mode: str
    w_tracking: float
    w_velocity: float
    w_effort: float
    omega_max: float
    episode_seconds: float = EPISODE_SECONDS
    conditions: Conditions = field(default_factory=Conditions)
    tree_varies: bool = False  # a new random tree every episode (RandomTree, tree_seed=None)
    observe_tree: bool = False  # the observation carries spec.TREE_FIELDS
    collisions: str = "off"  # geometry.COLLISION_MODES
    rod_radius: float = 0.0  # m, the rods' capsule radius
    obstacles: Obstacles | None = None  # None: no obstacle
    actuated_rods: tuple[int, ...] = ()  # joint_torque: the rods whose tail joint has a motor

    @property
    def on_frame(self) -> bool:
        """Tangential inputs or joint torques in space: two numbers per rod on its transported
        frame."""
        return (self.action_mode in ("tangential", "joint_torque")
                and self.scenario.system.dim == 3)

    @property
    def max_episode_steps(self) -> int:
        """The truncation length: the episode's seconds at this dt (500 at dt = 0.02 s)."""
        return max(1, round(self.episode_seconds / self.dt))

    def step_params(self, sampled_force: bool = False) -> StepParams:
        """The compiled step's constants."""
        return StepParams(self.dt, self.dt / self.substeps, self.substeps, self.u_max,
                          self.omega_max, self.w_tracking, self.w_velocity, self.w_effort,
                          bool(sampled_force), self.conditions.feedforward_code,
                          self.conditions.actuator_limit, self.on_frame,
                          COLLISION_MODES.index(self.collisions))

    def spec(self) -> SARSpec:
        """The env spec of this task (:mod:`sar_gym.envs.spec`)."""
        sc = self.scenario
        ne = sc.system.n_edges
        lengths = (np.full(ne, scenarios.RANDOM_LENGTHS[1]) if self.tree_varies
                   else np.array(sc.system.lengths))
        dim = sc.system.dim
        name = ((f"random_tree{ne}" + ("_3d" if dim == 3 else "")) if self.tree_varies
                else sc.name)
        return SARSpec(task=name, obs=ObsLayout(ne, dim, self.observe_tree, self.on_frame),
                       action_mode=self.action_mode, lengths=lengths,
                       u_max=self.u_max, kc=sc.kc, kv=sc.kv, dt=self.dt,
                       max_episode_steps=self.max_episode_steps, omega_max=self.omega_max,
                       tree_varies=self.tree_varies, root=sc.system.root,
                       actuated_rods=self.actuated_rods)

    def episode_scenario(self, rng: np.random.Generator) -> Scenario | None:
        """This episode's tree, drawn from ``rng``, when the tree varies; else None."""
        if not self.tree_varies:
            return None
        system = self.scenario.system
        return with_root(scenarios.random_tree(system.n_edges, rng, system.dim), system.root)


def with_root(sc: Scenario, root: str) -> Scenario:
    """``sc`` with its root held as ``root`` (``"free"``, ``"pinned"`` or ``"rail"``), starting
    at rest along the held axes."""
    s = sc.system
    if root == s.root:
        return sc
    system = SARSystem(s.tree, s.masses, s.lengths, s.gravity, s.dim, root)
    Qdot0 = np.array(sc.Qdot0)
    Qdot0 -= Qdot0[0] * ~system.free_axes  # the held axes of every node: the root's rest frame
    return dataclasses.replace(sc, system=system, Qdot0=Qdot0)


def _real(name: str, value: Any, *, low: float = 0.0, high: float = np.inf) -> float:
    """``value`` as a float in (low, high], or a ValueError naming the parameter."""
    try:  # an int beyond float64 (10**400) overflows here
        x = float(value) if isinstance(value, Real) and not isinstance(value, bool) else np.nan
    except OverflowError:
        x = np.nan
    if not np.isfinite(x) or not low < x <= high:
        bound = f"in ({low:g}, {high:g}]" if np.isfinite(high) else f"> {low:g}"
        raise ValueError(f"{name} must be a finite real number {bound}, got {value!r}")
    return x


def _integer(name: str, value: Any, *, low: int = 1) -> int:
    """``value`` as an int >= low (bools and floats refused), or a ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, Integral) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


SEED_RULE = ("seed must be None or an integer >= 0 (a Python int or a numpy integer, not a bool; "
             "a vector env also takes a list of them, one per sub-env)")


def check_seed(seed: Any) -> int | None:
    """``seed`` as a Python int (None stays None): the one rule of every face's ``reset`` and
    ``seed``, so that np.int64(s) seeds as s does and ``s + i`` reproduces sub-env i.

    Raises:
        ValueError: :data:`SEED_RULE` with the bad value, on a bool (``seed=True``), a negative
            integer, a float, a string or anything else that is not an integer.
    """
    if seed is None:
        return None
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, Integral) or seed < 0:
        raise ValueError(f"{SEED_RULE}, got {seed!r}")
    return int(seed)


def check_action_delay(action_delay: int, max_episode_steps: int) -> None:
    """A delay of ``max_episode_steps`` or more would apply no chosen action in an episode (and
    its delay line, ``action_delay`` actions per sub-env, grows with it), so it is refused. Every
    face calls it at construction with its own episode length, before allocating the line.

    Raises:
        ValueError: naming ``action_delay`` and the episode's length.
    """
    if action_delay >= max_episode_steps:
        raise ValueError(
            f"action_delay must be < max_episode_steps = {max_episode_steps} (the episode's "
            f"control periods): with a delay of {action_delay!r} no chosen action would ever "
            "act")


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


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
    episode_seconds: float = EPISODE_SECONDS,
    mass_range: tuple[float, float] | None = None,
    leader_feedforward: str = "exact",
    obs_noise: float = 0.0,
    action_delay: int = 0,
    push_force: float = 0.0,
    push_prob: float = 0.0,
    actuator_limit: float = 1.0,
    observe_tree: bool | None = None,
    dim: int | None = None,
    root: str | None = None,
    collisions: str = "off",
    rod_radius: float | None = None,
    obstacles: Any = None,
    actuated: Any = None,
    torque_max: float | None = None,
) -> EnvConfig:
    """Validate the env kwargs and build the task's configuration (see SAREnv for each, and
    :mod:`sar_gym.conditions` for the seven conditions). ``tree_seed=None`` on ``random_tree``
    draws a new tree every episode, and then the observation must carry the tree
    (``observe_tree``, on by default there, off elsewhere). ``dim`` 3 puts a planar task in the
    vertical x-z plane of space (``five_link_3d`` is spatial only, ``cart_two_pendulums`` planar
    only); ``root`` holds the leader (the task's own by default: a rail for the cart).
    ``collisions`` ("off", "cost" or "terminate") checks the clearances of rods of radius
    ``rod_radius`` (None: :func:`default_rod_radius`) and of ``obstacles`` after every RK4
    substep (:mod:`sar_gym.geometry`). ``action_mode="joint_torque"`` drives motors at the
    joints instead of the rods' thrust (issue 22): ``actuated`` masks the joints that have one
    (:attr:`sar_gym.SARSystem.joints`; all by default) and ``torque_max`` (N m; None:
    :func:`default_torque_max`) scales the action.

    Raises:
        ValueError: naming the parameter, what was expected and the bad value.
    """
    _choice("task", task, tuple(sorted(TASKS)))
    kwargs: dict[str, int] = {}
    if n_links is not None:
        kwargs["n_links"] = _integer("n_links", n_links)
    if tree_seed is not None:
        kwargs["tree_seed"] = _integer("tree_seed", tree_seed, low=0)
    if task in FIXED_SIZE and ("n_links" in kwargs or "tree_seed" in kwargs):
        raise ValueError(f"task {task!r} is fixed by the paper; it takes no n_links or tree_seed")
    if task in ONE_TREE and "tree_seed" in kwargs:
        raise ValueError(f"task {task!r} has one tree for each n_links; it takes no tree_seed")
    if dim is not None:
        if isinstance(dim, bool) or dim not in DIMS:
            raise ValueError(f"dim must be one of {DIMS}, got {dim!r}")
        if task in FIXED_DIM and dim != FIXED_DIM[task]:
            raise ValueError(f"task {task!r} is {FIXED_DIM[task]}D only; got dim={dim!r}")
        kwargs["dim"] = int(dim)
    if root is not None:
        root_code(root)
    tree_varies = task == "random_tree" and tree_seed is None
    if observe_tree is None:
        observe_tree = tree_varies
    if not isinstance(observe_tree, bool | np.bool_):
        raise ValueError(f"observe_tree must be a bool or None, got {observe_tree!r}")
    if tree_varies and not observe_tree:
        raise ValueError("a tree drawn per episode (tree_seed=None) must be observed: "
                         "observe_tree must be True (or None)")
    dt = _real("dt (the control period, s)", dt, high=DT_RANGE[1])
    if dt < DT_RANGE[0]:
        raise ValueError(f"dt (the control period, s) must be in [{DT_RANGE[0]:g}, "
                         f"{DT_RANGE[1]:g}], got {dt!r}")
    _choice("action_mode", action_mode, ACTION_MODES)
    omega_max = _real("omega_max (rad/s)", omega_max, high=OMEGA_MAX_LIMIT)
    episode_seconds = _real("episode_seconds", episode_seconds)
    if u_max is not None:
        u_max = _real("u_max (m/s²)", u_max)
    torques = action_mode == "joint_torque"
    if not torques and (actuated is not None or torque_max is not None):
        raise ValueError("actuated and torque_max set the joint motors of "
                         f"action_mode='joint_torque'; got action_mode={action_mode!r}")
    if torques:
        if u_max is not None:
            raise ValueError("u_max scales the rods' thrust; with action_mode='joint_torque' "
                             "the action is scaled by torque_max (N m)")
        if tree_varies:
            raise ValueError("action_mode='joint_torque' needs a fixed tree, whose joints the "
                             "action addresses; tree_seed=None draws a new tree every episode")
        if leader_feedforward != "exact":
            raise ValueError("leader_feedforward is the followers' thrust feed-forward of the "
                             "leader force; action_mode='joint_torque' has no thrust to feed it "
                             f"forward, got leader_feedforward={leader_feedforward!r}")
        if torque_max is not None:
            torque_max = _real("torque_max (N m)", torque_max)
    if substeps is not None:
        substeps = _integer("substeps", substeps)
    try:
        w = np.asarray(reward_weights, dtype=float)
    except (TypeError, ValueError):
        w = np.full(1, np.nan)
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("reward_weights must be 3 finite weights >= 0 (tracking, velocity, "
                         f"effort), got {reward_weights!r}")
    conditions = make_conditions(
        mass_range=mass_range, leader_feedforward=leader_feedforward, obs_noise=obs_noise,
        action_delay=action_delay, push_force=push_force, push_prob=push_prob,
        actuator_limit=actuator_limit)
    scenario = TASKS[task](**kwargs)
    if root is not None:
        scenario = with_root(scenario, root)
    # a per-episode tree may be as deep (a chain) and its rods as long as the draw allows
    depth = scenario.system.n_edges if tree_varies else int(scenario.system.tree.depth.max())
    longest = (scenarios.RANDOM_LENGTHS[1] if tree_varies
               else float(np.max(scenario.system.lengths)))
    if substeps is None:
        substeps = default_substeps(dt, depth)
    actuated_rods: tuple[int, ...] = ()
    if torques:
        own = scenarios.TORQUE_DEFAULTS.get(task, {})  # the joint-torque tasks' own motors
        actuated_rods = check_actuated(scenario.system,
                                       own.get("actuated") if actuated is None else actuated)
        if torque_max is None:
            torque_max = own.get("torque_max") or default_torque_max(scenario)
        u_max = float(torque_max)
    elif u_max is None:  # the PD term's size at the worst edge error, 2 l: the paper's law fits
        u_max = 2.0 * scenario.kc * longest
    masses = (scenarios.RANDOM_MASSES if tree_varies
              else (float(np.min(scenario.system.masses)), float(np.max(scenario.system.masses))))
    check_mass_range(conditions.mass_range, *masses)  # the masses each episode may draw
    safety = check_collisions(scenario, collisions, rod_radius, obstacles, tree_varies)
    return EnvConfig(scenario, dt, substeps, float(u_max), action_mode, float(w[0]), float(w[1]),
                     float(w[2]), omega_max, episode_seconds, conditions, bool(tree_varies),
                     bool(observe_tree), *safety, actuated_rods)


def check_actuated(system: SARSystem, actuated: Any) -> tuple[int, ...]:
    """The rods whose tail joint has a motor: ``actuated`` is None (every joint) or one bool per
    joint of :attr:`sar_gym.SARSystem.joints`, with at least one True.

    Raises:
        ValueError: naming the joints, on a mask of the wrong length or type, or with no motor.
    """
    joints = system.joints.tolist()
    if actuated is None:
        return tuple(joints)
    mask = np.asarray(actuated)
    if mask.shape != (len(joints),) or mask.dtype != bool:
        raise ValueError(f"actuated must be {len(joints)} bools, one per joint (the tails of rods "
                         f"{joints}; a free root's first rod has none), got {actuated!r}")
    if not mask.any():
        raise ValueError("actuated has no motor: at least one joint must be actuated, got "
                         f"{actuated!r}")
    return tuple(j for j, on in zip(joints, mask.tolist(), strict=True) if on)


def default_torque_max(sc: Scenario) -> float:
    """The joint torque scale (N m): at the worst joint, the torque that holds the subtree
    beyond it straight out against gravity and gives it the paper's PD angular acceleration
    at a 2 rad error, 2 k_c (the analogue of u_max = 2 k_c max ℓ_j): max over joints of
    Σ_i m_i d_i (g + 2 k_c d_i), i over the subtree's nodes and d_i their distance along the
    tree from the joint."""
    system = sc.system
    tree, m, ell = system.tree, system.masses, system.lengths
    parents = tree.parents
    best = 0.0
    for j in system.joints.tolist():
        dist = {j + 1: float(ell[j])}
        for i in tree.order.tolist():  # root to leaves: a node after its parent
            k = int(parents[i])
            if k in dist and i not in dist:
                dist[i] = dist[k] + float(ell[i - 1])
        torque = sum(m[i] * d * (system.gravity + 2.0 * sc.kc * d) for i, d in dist.items())
        best = max(best, torque)
    return float(best)


# The default rod radius: this fraction of the task's shortest rod (a rod 20x longer than thick).
ROD_RADIUS_FRACTION = 0.05
# Random starts in collision are drawn again, at most this many times.
START_DRAWS = 1000


def default_rod_radius(sc: Scenario) -> float:
    """The rods' capsule radius when the user gives none: ROD_RADIUS_FRACTION of the shortest
    rod (the Safe tasks set their own)."""
    return ROD_RADIUS_FRACTION * float(np.min(sc.system.lengths))


def check_collisions(sc: Scenario, collisions: Any, rod_radius: Any, obstacles: Any,
                     tree_varies: bool) -> tuple[str, float, Obstacles]:
    """(collisions, rod_radius, obstacles) validated against the task.

    Raises:
        ValueError: on an unknown mode, a negative radius, obstacles of the wrong shape, a task
            with nothing that can collide (no rod pair sharing no node, no obstacle), or a start
            already in collision.
    """
    _choice("collisions", collisions, COLLISION_MODES)
    radius = default_rod_radius(sc) if rod_radius is None else check_radius(rod_radius)
    obs = make_obstacles(obstacles, sc.system.dim)
    if collisions == "off":
        return collisions, radius, obs
    if not tree_varies and not len(collision_pairs(sc.system.tree.parents)) and not obs.count:
        raise ValueError(f"collisions={collisions!r} on task {sc.name!r} checks nothing: every "
                         "two rods share a node and there is no obstacle; pass obstacles=")
    if not tree_varies:
        check_clear(sc.system.tree.parents, sc.Q0, radius, obs, "the task's start")
    return collisions, radius, obs


def check_clear(parents: Any, Q: Array, rod_radius: float, obstacles: Obstacles,
                what: str) -> None:
    """Raise ValueError if Q is in collision (a clearance < 0), naming ``what``."""
    h, contacts = min_clearance(Q, parents, rod_radius, obstacles)
    if contacts:
        raise ValueError(f"{what} is in collision: its smallest clearance is {h:.4g} m at "
                         f"rod_radius={rod_radius:g} m (a state must start free)")


def default_substeps(dt: float, depth: int) -> int:
    """RK4 steps per control period: h = dt / substeps at most H_MAX s, less for deep trees."""
    h = H_MAX * min(1.0, DEPTH_PER_H / max(depth, 1))
    return max(2, int(np.ceil(dt / h - 1e-9)))


def check_modes(initial_state: str, leader_force: object) -> None:
    """Check the per-episode options (``initial_state``, ``leader_force``)."""
    _choice("initial_state", initial_state, INITIAL_STATES)
    if not (callable(leader_force) or (isinstance(leader_force, str)
                                        and leader_force in LEADER_FORCES)):
        raise ValueError(
            f"leader_force must be one of {LEADER_FORCES} or a callable t -> (d,), "
            f"got {leader_force!r}"
        )


def initial_state(sc: Scenario, mode: str, rng: np.random.Generator) -> tuple[Array, Array]:
    """(Q, Q̇) at the start of an episode of ``sc``: its start, or a seeded perturbation of it."""
    if mode == "paper":
        return np.array(sc.Q0), np.array(sc.Qdot0)
    tree, ell = sc.system.tree, sc.system.lengths
    Qe0 = tree.edge_coordinates(sc.Q0)
    if sc.system.dim == 3:
        return _initial_state_3d(sc, Qe0, rng)
    phi = np.arctan2(Qe0[:, 1], Qe0[:, 0]) + rng.uniform(-ANGLE_NOISE, ANGLE_NOISE, ell.size)
    rate = rng.uniform(-RATE_NOISE, RATE_NOISE, ell.size)
    if sc.rest_start:  # drawn all the same, so that the stream of draws stays as elsewhere
        rate = np.zeros_like(rate)
    radial = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    tangent = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    Q = tree.nodes_from_edges(ell[:, None] * radial)
    Qdot = tree.nodes_from_edges((ell * rate)[:, None] * tangent)
    return Q, Qdot


def _orthonormal(r: Array, v: Array) -> Array:
    """v made orthogonal to the unit rows of r and normalised, row by row (v random, so never
    parallel to r in practice)."""
    v = v - np.sum(v * r, axis=-1, keepdims=True) * r
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _initial_state_3d(sc: Scenario, Qe0: Array, rng: np.random.Generator) -> tuple[Array, Array]:
    """A random start in space: each rod turned off its start by an angle uniform in
    +-ANGLE_NOISE towards a random direction, its rate a random tangent vector with each of its
    two components uniform in +-RATE_NOISE rad/s; the leader at rest."""
    tree, ell = sc.system.tree, sc.system.lengths
    r = Qe0 / ell[:, None]
    e = _orthonormal(r, rng.normal(size=r.shape))
    theta = rng.uniform(-ANGLE_NOISE, ANGLE_NOISE, ell.size)[:, None]
    r = np.cos(theta) * r + np.sin(theta) * e
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    e1 = _orthonormal(r, rng.normal(size=r.shape))
    e2 = np.cross(r, e1)
    rate = rng.uniform(-RATE_NOISE, RATE_NOISE, (ell.size, 2))
    Qe_dot = ell[:, None] * (rate[:, :1] * e1 + rate[:, 1:] * e2)
    return tree.nodes_from_edges(ell[:, None] * r), tree.nodes_from_edges(Qe_dot)


def leader_force(sc: Scenario, mode: object, rng: np.random.Generator) -> SinusoidalForce:
    """The episode's f_l(t) on ``sc`` as sinusoids; a user callable is evaluated by the env
    instead."""
    if mode == "paper":
        return sc.leader_force
    if mode == "random":
        K = FORCE_COMPONENTS
        size = rng.uniform(0.0, RANDOM_FORCE_ACCEL * sc.system.total_mass / K, K)
        if sc.system.dim == 2:
            direction = rng.uniform(0.0, 2 * np.pi, K)
            unit = np.stack([np.cos(direction), np.sin(direction)], axis=-1)
        else:  # uniform on the sphere
            unit = rng.normal(size=(K, sc.system.dim))
            unit /= np.linalg.norm(unit, axis=-1, keepdims=True)
        amp = size[:, None] * unit
        omega = 2 * np.pi * rng.uniform(*RANDOM_FORCE_HZ, K)
        return SinusoidalForce(amp, omega, rng.uniform(0.0, 2 * np.pi, K))
    return SinusoidalForce(np.zeros(sc.system.dim))  # "none", and the zero bank behind a callable



def reset_episode(batch: SARBatch, b: int, config: EnvConfig, initial_state_mode: str,
                  leader_force_mode: object, rng: np.random.Generator) -> None:
    """Draw a new episode for system b of ``batch`` from ``rng`` and place it at t = 0: its tree
    first (when the tree varies), then its start, its leader force and its conditions.

    Raises:
        ValueError: if a callable ``leader_force`` does not return a finite (d,) vector (the same
            check as every step's).
    """
    scenario = config.episode_scenario(rng)
    if scenario is not None:
        batch.set_scenario(b, scenario)
    sc = batch.scenarios[b]
    Q, Qdot = initial_state(sc, initial_state_mode, rng)
    if config.collisions != "off":  # random starts are drawn free of collisions
        parents = sc.system.tree.parents
        for _ in range(START_DRAWS):
            if not min_clearance(Q, parents, config.rod_radius, config.obstacles)[1]:
                break
            Q, Qdot = initial_state(sc, initial_state_mode, rng)
        else:
            raise ValueError(f"no start free of collisions in {START_DRAWS} draws at "
                             f"rod_radius={config.rod_radius:g} m: reduce it or the obstacles")
    batch.set_leader_force(b, leader_force(sc, leader_force_mode, rng))
    batch.start_episode(b, rng)  # the conditions' draws (none by default), after the episode's
    force = leader_force_mode if callable(leader_force_mode) else None
    batch.place(b, Q, Qdot, 0.0, batch.force_samples(force, 0.0))
