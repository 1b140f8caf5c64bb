"""The Gymnasium environment of a SAR system: :class:`SAREnv`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from sar_gym.envs import tasks
from sar_gym.envs.batch import SARBatch, SARState
from sar_gym.envs.spec import REWARD, SARSpec, info_one
from sar_gym.geometry import Obstacles, clearances, collision_pairs, obstacle_clearances

__all__ = ["SAREnv", "SARState", "contact_flags", "render_fps"]


class SAREnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """
    ## Description

    A single articulated robotic (SAR) system, after Lane & Hyun, *Graph-Based Dynamics and Network
    Control of a Single Articulated Robotic System*: point masses on the nodes of a tree, joined by
    massless rigid rods, moving in a vertical plane (or in space, ``dim=3``) under gravity. Node 0
    is the *leader* (free, pinned or on a rail: ``root``); an
    exogenous force f_l(t) pushes it and is not under the agent's control. The agent steers the
    *followers* so that every rod r_ej tracks a desired, possibly moving, direction r_ej,d(t).

    The forces follow the paper's leader-follower structure F = M(1 f_lᵀ/m₁ + G + HᵀU)
    (eq. (proposed_controller)): gravity is compensated, every node receives the leader's
    feed-forward, and the agent chooses the edge inputs U. Each u_j is kept orthogonal to its rod
    r_ej at every integration substep, so the rod tensions λ do not depend on the control
    (Proposition 1) and the edge dynamics are Q̈_e = −L_eΛQ_e + U (eq. (leader_follower)).
    Between control steps the state is integrated with projected RK4 (``substeps`` steps per
    period) with f_l(t) evaluated at every RK4 stage.

    | id | task | rods |
    |---|---|---|
    | `sar_gym/TwoLink-v0` | Sec. V-A: hold both rods level; f_l = (0, 0.5 cos πt) | 2 |
    | `sar_gym/FiveLink-v0` | Sec. V-B: flap, θ = 3π/16 cos πt + π/16; f_l = (0, sin 2πt) | 5 |
    | `sar_gym/Chain-v0` | a level chain swimming a travelling wave | `n_links` |
    | `sar_gym/RandomTree-v0` | a random tree holding a random shape | `n_links` |
    | `sar_gym/Star-v0` | a leader with `n_links` spokes spreading and swaying | `n_links` |
    | `sar_gym/FiveLink3D-v0` | FiveLink in space: the flap plus an out-of-plane stroke | 5 |
    | `sar_gym/RandomTree3D-v0` | RandomTree in space: directions on the sphere | `n_links` |
    | `sar_gym/CartPendulums-v0` | Sec. III-A, Fig. 1: two pendulums on a cart on a rail | 2 |
    | | (x); they swing in antiphase about ±30° while f_l = (1.5 cos πt/2, 0) N pushes it | |
    | `sar_gym/SafeFold-v0` | a pinned bird folds its wings under its belly; collisions cost | 4 |
    | `sar_gym/SafeFold3D-v0` | the bird in space, with a fuselage across the fold | 6 |
    | `sar_gym/SwingUp-v0` | joint torques: a pinned double pendulum swings up from hanging | 2 |
    | | and holds upright, its base's motor alone (the pendubot) | |
    | `sar_gym/Reorient-v0` | joint torques: a free chain in zero gravity turns by 90° and | 3 |
    | | ends in its starting shape (the falling cat) | |

    Every planar task also runs in space with `dim=3`: the same task in the vertical x-z plane
    (z up, gravity along −z; the plane's (x, y) is space's (x, 0, z)). `root="pinned"` fixes the
    leader (a pendulum tree; f_l is then absorbed), `root="rail"` lets it slide along x only.

    `RandomTree-v0` with `tree_seed=None` draws a new tree of `n_links` rods at every reset
    (parents, masses, lengths, desired shape and start), from the env's seeded generator; see
    "Morphology randomisation".

    ## Action Space

    `action_mode="tangential"` (default): `Box(-1, 1, (n-1,), float32)`. Action a_j sets
    u_j = u_max · a_j · n̂_j, with n̂_j = r_ej rotated by +90° over ℓ_j, recomputed at every
    substep (a_j > 0 turns rod j counter-clockwise).

    `action_mode="projected"`: `Box(-1, 1, (2(n-1),), float32)`; entries 2j and 2j+1 are a 2-vector
    a_j and u_j = u_max · P_j a_j with P_j = I − r_ej r_ejᵀ/ℓ_j².

    In space (`dim=3`) "projected" takes a 3-vector per rod, `Box(-1, 1, (3(n-1),))`, and
    "tangential" two numbers per rod, `Box(-1, 1, (2(n-1),))`:
    u_j = u_max (a_j1 P_j b_j + a_j2 r̂_j × b_j) on the rod's *frame* b_j ⊥ r_ej, r̂_j recomputed
    at every substep as n̂_j is in the plane (b_j is held over the period). No frame that
    is a function of the rod's direction alone is smooth everywhere (the hairy-ball theorem: the
    spherical basis spins about a rod passing a pole), so b_j is *transported*: after every step
    it is turned by the smallest rotation that takes the rod's old direction to its new one. It
    never flips, it turns only as the rod turns, and it is observed. At reset (and `set_state`)
    b_j starts as the y axis made orthogonal to r_ej (the x axis when r_ej is within ~25° of
    ±y), so that for a rod in the x-z plane b_j = y and a_j2 is the plane's tangential input.

    `action_mode="joint_torque"` (issue 22; the default on SwingUp and Reorient) drives motors at
    the joints instead of the rods' thrust: `Box(-1, 1, ((d−1) · motors,), float32)`, one number
    per motor in the plane, two in space. The motor of rod j sits at its tail, the joint it
    shares with the rod upstream, and its torque τ_j = `torque_max` · a acts +τ_j on rod j and
    −τ_j on the rod upstream: the parent rod; at a pinned or railed root the ground or the cart
    (a motor fixed to the base, as MuJoCo's hinge motors); at a free root, the first rod leaving
    it, which has no motor of its own (`SARSystem.joints` lists the joints). Each couple is the
    force pair ±(τ × r)/|r|² on the rod's two masses, formed at every RK4 stage; in the plane
    τ > 0 turns the rod counter-clockwise, in space τ_j = `torque_max` (a_j1 P_j b_j +
    a_j2 r̂_j × b_j) on the rod's frame, as the tangential input is. Then F is f_l at the leader
    plus the couples: gravity is not compensated, and at a free root the torques are internal, so
    they move neither the centre of mass nor, in the plane, the angular momentum (which the
    kernel restores after every substep, where it is an invariant, against RK4's O(h⁴) drift;
    `docs/guides/torques.md`). `actuated`
    (one bool per joint) says which joints have a motor; the action has entries for those only,
    in rod order (`sar_spec.actuated_rods`). The paper's law needs a force on every mass, so its
    analytic counterparts here are `sar_gym.torque_control.TorqueMappedController` (the law's
    forces projected onto what the motors can produce) and, on a held root,
    `ComputedTorqueController` (inverse dynamics through Theorem 1). On a planar pinned tree
    with a held rest point (SwingUp's upright) `sar_gym.balance.UprightBalance` is the discrete
    LQR of the linearised dynamics, and `sar_gym.balance.BalanceCatch` hands a swing-up policy's
    state to it near the top.

    Actions are held over the control period `dt`. Entries outside [-1, 1] are clipped; a wrong
    shape, a complex or non-numeric dtype, or a NaN raises `ValueError`. An action keeps its dtype
    up to the step (the step's buffer is float64, so a float64 action is not rounded to float32),
    on every face, the per-rod PettingZoo env's included.

    ## Observation Space

    `Box(low, high, (10(n-1),), float32)`: ten numbers per rod j, at index 10j + k. All lengths are
    divided by the rod's length ℓ_j, so rates are in rad/s.

    | k | observation | min | max |
    |---|---|---|---|
    | 0, 1 | r_ej / ℓ_j (x, y): the rod's direction | -1 | 1 |
    | 2, 3 | ṙ_ej / ℓ_j | -omega_max | omega_max |
    | 4, 5 | r_ej,d / ℓ_j: the desired direction | -1 | 1 |
    | 6, 7 | ṙ_ej,d / ℓ_j | -omega_max | omega_max |
    | 8, 9 | r̈_ej,d / ℓ_j: the desired acceleration | -omega_max² | omega_max² |

    In space every vector has three entries (x, y, z), 15 numbers per rod at index 15j + k, and
    tangential inputs add the rod's frame b_j (k = 15, 16, 17, bounds ±1): 18 numbers per rod.

    `observe_tree=True` (forced on for per-episode trees) appends two numbers per rod, so that a
    row has 12 numbers in the plane, at index 12j + k:

    | k | observation | min | max |
    |---|---|---|---|
    | 10 | upstream rod: the rod whose head is rod j's tail (0: the leader) | 0 | n-1 |
    | 11 | ℓ_j / u_max: the action per m/s² of acceleration per metre of rod | 0 | max ℓ/u_max |

    This is all that the paper's decentralized controller needs, so the baseline
    :class:`sar_gym.baselines.DecentralizedController` is a pure function of the observation.
    Values are clipped to the bounds (they are reached only just before an angular-speed
    termination).

    ## Rewards

    r = −(w_c Σ_j ‖e_c,j‖²/ℓ_j² + w_v Σ_j ‖e_v,j‖²/ℓ_j² + w_u Σ ‖a_j‖²) / (n−1), with
    e_c,j = r_ej − r_ej,d, e_v,j = ṙ_ej − ṙ_ej,d evaluated after the step, a the clipped action,
    and `reward_weights` = (w_c, w_v, w_u) = (1.0, 0.05, 0.01) by default. The terms before
    weighting are in `info["reward_tracking"]`, `info["reward_velocity"]`, `info["reward_effort"]`.
    A perfectly tracking, idle system scores 0; the worst tracking term is 4 (a rod pointing
    opposite to its target).

    ## Starting State

    `initial_state="paper"`: the paper's start exactly (TwoLink: both rods hanging down; FiveLink:
    r_e1 = r_e2 = (0, −ℓ), r_e3..5 = (0, ℓ)), at rest, leader at the origin, t = 0.
    `initial_state="random"` (default): each rod's angle is perturbed uniformly within ±0.5 rad
    and given an angular rate uniform in ±1 rad/s, from the env's seeded generator (Reorient
    starts at rest: internal torques could never shed the angular momentum a rate gives it).
    SwingUp starts hanging straight down; Reorient in a bent shape, rods at 0, 1 and 0 rad.

    `reset(seed=s)` takes None or an integer s >= 0, a Python int or a numpy integer (np.int64(5)
    seeds as 5 does), and refuses a bool (`seed=True`), a float or anything else with one
    `ValueError` (`sar_gym.envs.tasks.check_seed`), as every face does: sub-env i of a vector env
    seeded s is this env seeded s + i.

    `leader_force`: `"paper"` (default: the task's f_l; zero for Chain and RandomTree), `"none"`,
    `"random"` (a smooth force drawn per episode: three sinusoids of random direction, amplitude
    up to 0.2 · total mass N each, 0.1-1 Hz, random phase; in space, directions uniform on the
    sphere), or a callable t ↦ f_l(t) of shape (d,) (checked at `reset` and at every RK4 stage:
    anything but a finite real (d,) vector raises `ValueError`).

    ## Episode End

    The episode terminates only on failure, with the reason in `info["termination_reason"]`:
    a non-finite state, a singular constraint matrix J, the projection failing to converge, or a
    rod spinning faster than `omega_max` (50 rad/s by default, about 8 revolutions per second).
    The state then stays at its last finite value, so no NaN or inf is ever returned. It is
    truncated after 10 s, by the env itself: `max_episode_steps` = round(10/dt), 500 at the
    default dt = 0.02 s, follows `dt` (`env.spec.max_episode_steps` and
    `env.unwrapped.sar_spec.max_episode_steps` say it). For longer or shorter episodes pass
    `episode_seconds`; `gym.make(..., max_episode_steps=N)` adds Gymnasium's `TimeLimit`, which
    can only end an episode sooner.

    After the episode has ended (a step returned terminated or truncated), `step()` raises
    `gymnasium.error.ResetNeeded`, saying why it ended ("terminated (angular_speed: ...)" or
    "truncated after 500 steps") and to call `reset()`, which (or `set_state`) starts the next;
    nothing moves. The per-rod PettingZoo env does the same; the vector envs restart finished
    sub-envs themselves (autoreset). Gymnasium leaves stepping past the end undefined (CartPole
    warns and steps on); here it would step a failed state held at its last finite value, or
    run t past the episode, so it is refused.

    ## State

    `env.unwrapped.state` is a copy of (Q, Qdot, t), and `env.unwrapped.set_state(Q, Qdot, t=0.0)`
    places the system, as MuJoCo envs do; the next observation is `env.unwrapped.observation()`.
    A state off the rod constraints by more than 0.1% of a rod's length is refused, and so is a
    t that is not a finite real number (an int beyond float64, 10**400, included): `ValueError`.

    ## Arguments

    ```python
    import gymnasium as gym
    import sar_gym
    env = gym.make("sar_gym/FiveLink-v0", initial_state="paper", leader_force="paper",
                   action_mode="tangential", dt=0.02, substeps=2, render_mode="rgb_array")
    ```

    | kwarg | default | meaning |
    |---|---|---|
    | `task` | set by the id | a key of `sar_gym.envs.tasks.TASKS` (`"five_link"`, `"chain"`, ...) |
    | `n_links` | 5 | rods of Chain, Star and RandomTree |
    | `tree_seed` | 0 | RandomTree's tree; None: a new tree every episode |
    | `initial_state` | `"random"` | `"paper"` or `"random"` |
    | `leader_force` | `"paper"` | `"paper"`, `"none"`, `"random"` or a callable |
    | `action_mode` | `"tangential"` | `"tangential"`, `"projected"` or `"joint_torque"` |
    | `dt` | 0.02 | control period, s (`env.unwrapped.dt`); `render_fps` is 1/dt |
    | `substeps` | max(2, ⌈dt/h⌉) | RK4 steps per period, h = 10 ms (less for trees over 250 deep) |
    | `u_max` | 2 k_c max ℓ_j | edge-input scale, m/s² (TwoLink 2.0, FiveLink 6.0) |
    | `actuated` | every joint | joint torques: one bool per joint, which have a motor (4) |
    | `torque_max` | see (4) | joint torques: the torque scale, N m |
    | `reward_weights` | (1.0, 0.05, 0.01) | (tracking, velocity, effort) |
    | `omega_max` | 50.0 | angular-speed limit, rad/s (at most 1e6) |
    | `episode_seconds` | 10.0 | episode length, s (`max_episode_steps` = its round(·/dt)) |
    | `mass_range` | None | (lo, hi): true masses m_i = m̄_i · U(lo, hi) per episode (1) |
    | `leader_feedforward` | `"exact"` | the f̄_1 followers use: `"exact"`, `"none"`, `"delayed"` |
    | `obs_noise` | 0.0 | std of Gaussian noise on r_ej/ℓ_j and ṙ_ej/ℓ_j |
    | `action_delay` | 0 | control periods between choosing an action and applying it (2) |
    | `push_force`, `push_prob` | 0.0, 0.0 | push a random follower, N, with probability per step |
    | `actuator_limit` | 1.0 | weak actuators: a_j clipped to ±this (≤ 1), not ±1 |
    | `observe_tree` | None | add the tree's fields to every rod's row (None: iff the tree varies) |
    | `dim` | the task's | 3: the task in space (a planar task in the x-z plane) |
    | `root` | the task's | `"free"`, `"pinned"` or `"rail"` (along x; the cart's) |
    | `collisions` | `"off"` | `"off"`, `"cost"` or `"terminate"` (Safe ids: `"cost"`) (3) |
    | `rod_radius` | 5% of the shortest rod | the rods' capsule radius, m (Safe ids: 0.01) |
    | `obstacles` | None | `{"spheres": [[*centre, radius], ...], "floor": height}` |
    | `render_mode` | None | `"human"` or `"rgb_array"` |
    | `draw_forces` | True | draw force arrows when rendering |

    (1) Checked at construction: every mass it can draw, m_i and 1/m_i, must be finite and
    positive (`mass_range=(5e-324, 5e-324)` draws 0 kg: a `ValueError` naming `mass_range`).
    (2) At most `max_episode_steps` - 1: a longer delay would apply no action in an episode.
    (3) See "Collisions" below; a task with nothing that can collide (every two rods share a
    node, no obstacle: TwoLink, Star) refuses it, as it does a start already in collision.
    (4) With `action_mode="joint_torque"` only (elsewhere a `ValueError`, as is `u_max` with it):
    a mask of the wrong length, or with no motor, raises `ValueError`. `torque_max` defaults to
    the torque that holds the subtree beyond the worst joint straight out against gravity and
    gives it the paper's PD angular acceleration at a 2 rad error, max_j Σ_i m_i d_i (g + 2 k_c d_i)
    (`sar_gym.envs.tasks.default_torque_max`); SwingUp's base motor gets half the torque that
    holds the arm out (7.36 N m, so it must pump), Reorient 8 N m (`scenarios.TORQUE_DEFAULTS`).
    Per-episode trees (`tree_seed=None`) and `leader_feedforward` other than `"exact"` are
    refused with it.

    `u_max` is sized so that the paper's controller never saturates on TwoLink and FiveLink from
    the paper's start (its peak |u_j| there is 1.0 and 3.36 m/s²). From random starts it
    saturates (some |a_j| ≥ 1) on 0 of 10 000 steps on TwoLink and 1 of 10 000 on FiveLink
    (20 episodes each, `tests/test_baselines.py`).

    `info` holds `t`, `edge_error` (|r_ej − r_ej,d| per rod, m), `mse` (mean squared edge error,
    m²), `constraint_residual` (max_j |‖r_ej‖ − ℓ_j|), `forces` (F, n×d, at the end of the step),
    `multipliers` (λ), `leader_force` (f_l(t)), `node_positions` (Q), the three reward terms,
    and `saturation` (the fraction of action entries that were clipped).

    ## Conditions

    The last seven kwargs break the paper controller's assumptions (presets in
    `sar_gym.conditions.CONDITIONS`; all off by default, where the env is bitwise unchanged).
    With the nominal masses M̄ (the controller's) and f̄_1 the leader force the followers are
    told, the forces are

        F = M̄(1 f̄_1ᵀ/m̄_1 + G + HᵀU) + e_1 (f_l − f̄_1)ᵀ + F_push,

    and the plant moves with its true masses M (Theorem 1). `leader_feedforward="exact"`:
    f̄_1 = f_l(t), the paper's law, under which the edge dynamics do not depend on f_l;
    `"none"`: f̄_1 = 0, so every rod feels f_l/m_1 through its root; `"delayed"`:
    f̄_1 = f_l(t − dt) (f_l(0) before t = dt). `env.unwrapped.masses` is this episode's M,
    `env.unwrapped.nominal_masses` M̄. Every draw comes from a generator spawned from the env's
    at reset, after the start and the leader force: a seed gives the same start under every
    condition.

    ## Collisions

    The paper leaves "avoiding inter-component collisions" to future work; `collisions` makes
    them a safety constraint (`sar_gym.geometry`). Rods are capsules of radius `rod_radius`; a
    pair of rods that share no node (`env.unwrapped.collision_pairs`, (k, 2)) has the
    clearance segment distance − 2 `rod_radius` (`env.unwrapped.clearances()`, (k,)), and each
    rod has one to each obstacle (`env.unwrapped.obstacle_clearances()`: discs or spheres, a
    floor on the vertical axis). The compiled step checks them after every RK4 substep
    (a sweep-and-prune broad phase from 24 rods) and `info` gains, as Safety-Gymnasium's cost:

    | key | meaning |
    |---|---|
    | `cost` | 1.0 if any clearance was negative at any substep of the period, else 0.0 |
    | `min_clearance` | the smallest clearance over pairs, obstacles and substeps, m (1e9: none) |
    | `collisions` | the pairs and rod-obstacle contacts in contact at the end of the period |

    `"cost"` only reports; `"terminate"` also ends the episode, with `termination_reason`
    `"collision"`. Random starts are drawn again until free, and `set_state` refuses a state
    in collision. With `"off"` (the default but on the Safe ids) nothing is checked and the
    env is bitwise as before. `sar_gym.wrappers.SafetyStep` gives Safety-Gymnasium's 6-tuple;
    rods in contact are drawn red. `sar_gym/SafeFold-v0` and `sar_gym/SafeFold3D-v0` are tasks
    where the paper's law collides: see `sar_gym.scenarios.safe_fold`.

    ## Morphology randomisation

    With `tree_seed=None` (RandomTree only) each reset first draws a tree from the env's
    generator, exactly as `sar_gym.scenarios.random_tree(n_links, rng)`: each node's parent
    uniform among earlier nodes, masses in [0.1, 0.5] kg, lengths in [0.1, 0.3] m, a random
    constant desired shape and start. Then the start, the leader force and the conditions are
    drawn as on a fixed tree. `env.unwrapped.system` is this episode's system;
    `sar_spec.lengths` holds the longest a rod can be (0.3 m), which sizes `u_max` = 6 m/s²,
    and the substeps assume the deepest tree (a chain). In a vector env each sub-env draws its
    own tree from its own generator and the batch steps them all in one compiled call (the
    kernel reads each system's tree). The structure reaches a policy through the observation's
    tree fields: each rod's upstream-rod number, which is the tree's parent pointer on edges,
    and ℓ_j/u_max.

    ## Version History

    * v0: Initial version. Later additions, all off by default: the conditions, `Star-v0`,
      `observe_tree`, per-episode trees (`tree_seed=None`; it was tree 0 before), and `dim`,
      `root`, `FiveLink3D-v0`, `RandomTree3D-v0` and `CartPendulums-v0`; `collisions`,
      `rod_radius`, `obstacles` and the Safe ids `SafeFold-v0`, `SafeFold3D-v0`;
      `action_mode="joint_torque"`, `actuated`, `torque_max` and the torque ids `SwingUp-v0`,
      `Reorient-v0`. SwingUp-v0 first had its motor at the elbow (Acrobot, now
      `actuated=[False, True]`); before any release it moved to the base (the pendubot), whose
      upright a learned policy can reach. On planar free trees under joint torques the kernel
      then began to restore the angular momentum after each substep (it had drifted at RK4's
      O(h⁴), up to 1.5e-5 of its scale over a random episode of Reorient-v0).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        task: str = "five_link",
        *,
        n_links: int | None = None,
        tree_seed: int | None = None,
        initial_state: str = "random",
        leader_force: str | Callable[[float], NDArray] = "paper",
        action_mode: str = "tangential",
        dt: float = 0.02,
        substeps: int | None = None,
        u_max: float | None = None,
        reward_weights: tuple[float, float, float] = (1.0, 0.05, 0.01),
        omega_max: float = 50.0,
        episode_seconds: float = tasks.EPISODE_SECONDS,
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
        render_mode: str | None = None,
        draw_forces: bool = True,
    ) -> None:
        self.config = tasks.make_config(
            task, n_links=n_links, tree_seed=tree_seed, dt=dt, substeps=substeps, u_max=u_max,
            action_mode=action_mode, reward_weights=reward_weights, omega_max=omega_max,
            episode_seconds=episode_seconds, mass_range=mass_range,
            leader_feedforward=leader_feedforward, obs_noise=obs_noise, action_delay=action_delay,
            push_force=push_force, push_prob=push_prob, actuator_limit=actuator_limit,
            observe_tree=observe_tree, dim=dim, root=root, collisions=collisions,
            rod_radius=rod_radius, obstacles=obstacles, actuated=actuated,
            torque_max=torque_max)
        tasks.check_action_delay(self.config.conditions.action_delay,
                                 self.config.max_episode_steps)
        tasks.check_modes(initial_state, leader_force)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        self.initial_state = initial_state
        self.leader_force_mode = leader_force
        self.render_mode = render_mode
        if not isinstance(draw_forces, bool | np.bool_):
            raise ValueError(f"draw_forces must be a bool, got {draw_forces!r}")
        self.draw_forces = bool(draw_forces)
        self.metadata = {**self.metadata, "render_fps": render_fps(self.config.dt)}
        self.sar_spec: SARSpec = self.config.spec()
        self._force = leader_force if callable(leader_force) else None
        self._batch = SARBatch(self.config, self.sar_spec, 1, sampled_force=self._force is not None)
        self.action_space = self.sar_spec.action_space()
        self.observation_space = self.sar_spec.observation_space()
        self._renderer: Any = None
        self._steps = 0
        self._reset_done = False
        self._ended = None

    @property
    def dt(self) -> float:
        """The control period in seconds."""
        return self.config.dt

    @property
    def task(self) -> str:
        return self.sar_spec.task

    @property
    def system(self) -> Any:
        """This episode's :class:`~sar_gym.SARSystem` (its nominal masses): the task's, or the
        tree drawn at the last reset when the tree varies (``tree_seed=None``)."""
        return self._batch.system(0)

    @property
    def masses(self) -> NDArray[np.float64]:
        """This episode's true masses m_i, (n,): the nominal ones unless ``mass_range``."""
        return self._batch.masses[0].copy()

    @property
    def nominal_masses(self) -> NDArray[np.float64]:
        """The nominal masses m̄_i, (n,), which the force structure and the analytic controller
        assume."""
        return self._batch.nominal_masses[0].copy()

    # gym.make sets the registered spec, whose max_episode_steps is None: the env truncates
    # itself after round(10 s / dt) steps, and says so here.
    @property
    def spec(self) -> Any:
        return self._spec

    @spec.setter
    def spec(self, value: Any) -> None:
        if value is not None and value.max_episode_steps is None:
            value = dataclasses.replace(value, max_episode_steps=self.sar_spec.max_episode_steps)
        self._spec = value

    _spec = None

    # -- collisions (sar_gym.geometry) ---------------------------------------------------------
    @property
    def collisions(self) -> str:
        """The collisions mode: ``"off"``, ``"cost"`` or ``"terminate"``."""
        return self.config.collisions

    @property
    def rod_radius(self) -> float:
        """The rods' capsule radius r, m."""
        return self.config.rod_radius

    @property
    def obstacles(self) -> Obstacles:
        """The static obstacles (spheres or discs, a floor)."""
        return self.config.obstacles

    @property
    def collision_pairs(self) -> NDArray[np.int64]:
        """The counted rod pairs of this episode's tree, (k, 2): the rods sharing no node."""
        return collision_pairs(self.system.tree.parents)

    def clearances(self) -> NDArray[np.float64]:
        """The clearance of every pair of :attr:`collision_pairs` at the current state, (k,), m:
        segment distance minus 2 rod_radius, negative in contact."""
        return clearances(self._batch.state.Q[0], self.system.tree.parents, self.rod_radius,
                          self.collision_pairs)

    def obstacle_clearances(self) -> NDArray[np.float64]:
        """Every rod's clearance to every obstacle at the current state, (n-1, c), m."""
        return obstacle_clearances(self._batch.state.Q[0], self.system.tree.parents,
                                   self.rod_radius, self.obstacles)

    # -- state -------------------------------------------------------------------------------------
    @property
    def state(self) -> SARState:
        """A copy of the current (Q, Qdot, t)."""
        return self._batch.snapshot(0)

    def set_state(self, Q: NDArray, Qdot: NDArray, t: float = 0.0) -> None:
        """Place the system at (Q, Q̇) at time t, as at the start of an episode (the step count
        restarts). Raises ValueError on a wrong shape, a non-finite value, or a state off the rod
        constraints (eq. (hol)) by more than SARSystem.rod_tolerance."""
        Q, Qdot, t = check_state(self.system, Q, Qdot, t)
        if self.collisions != "off":
            tasks.check_clear(self.system.tree.parents, Q, self.rod_radius, self.obstacles,
                              "the state")
        self._batch.place(0, Q, Qdot, t, self._batch.force_samples(self._force, t))
        self._steps = 0
        self._reset_done = True
        self._ended = None

    def observation(self) -> NDArray[np.float32]:
        """The observation of the current state."""
        return self._batch.out.obs[0].copy()

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode. ``options={"initial_state": "paper"}`` overrides the start once.
        ``seed``: None or an integer >= 0, a Python int or a numpy integer (not a bool), as on
        every face; anything else raises ValueError (:func:`sar_gym.envs.tasks.check_seed`)."""
        super().reset(seed=tasks.check_seed(seed))
        mode = (options or {}).get("initial_state", self.initial_state)
        tasks.check_modes(mode, self.leader_force_mode)
        tasks.reset_episode(self._batch, 0, self.config, mode, self.leader_force_mode,
                            self.np_random)
        self._steps = 0
        self._reset_done = True
        self._ended = None
        if self.render_mode == "human":
            self.render()
        return self._batch.out.obs[0].copy(), info_one(self._batch, 0)

    def step(
        self, action: NDArray
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Advance one control period under ``action``.

        Raises:
            gymnasium.error.ResetNeeded: before the first reset, or once the episode has ended
                (terminated or truncated) until reset() or set_state() starts another; the
                message says why it ended.
            ValueError: on an action of a wrong shape or dtype, or not finite (nothing changes).
        """
        if self._ended is not None or not self._reset_done:
            self._refuse_step()
        batch = self._batch
        batch.set_actions(action, self.action_space.shape)
        batch.step(self._force)
        self._steps += 1
        status = batch.state.status.item(0)
        info = info_one(batch, 0)  # with the termination reason, if any
        truncated = self._steps >= self.sar_spec.max_episode_steps
        if status != 0:
            self._ended = f"terminated ({info['termination_reason']})"
        elif truncated:
            self._ended = (f"was truncated after {self._steps} steps "
                           f"({self._steps * self.dt:g} s, max_episode_steps)")
        if self.render_mode == "human":
            self.render()
        return (batch.out.obs[0].copy(), batch.out.stat.item(0, REWARD), status != 0, truncated,
                info)

    def _refuse_step(self) -> None:
        """Raise the ResetNeeded that says why no step can be taken now."""
        if not self._reset_done:
            raise gym.error.ResetNeeded("reset() has not been called: call reset() before step()")
        raise gym.error.ResetNeeded(
            f"the episode has ended: it {self._ended}; call reset() (or set_state()) to start "
            "another before step()")

    # Why the episode ended ("terminated (reason)" / "was truncated after N steps"), None while it
    # runs; a class default, so that an env pickled before it existed unpickles running.
    _ended: str | None = None

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. You can "
                "specify the render_mode at initialization, "
                'e.g. gym.make(id, render_mode="rgb_array")'
            )
            return None
        if self._renderer is not None and self._renderer.tree is not self.system.tree:
            self._renderer.close()  # a new tree this episode
            self._renderer = None
        if self._renderer is None:
            from sar_gym.envs.rendering import SARRenderer

            self._renderer = SARRenderer(self.system.tree, self.system.lengths, self.render_mode,
                                         self.metadata["render_fps"])
        b = self._batch
        return self._renderer.render(b.state.Q[0], b.Rd[0], F=b.F[0],
                                     leader_force=b.out.leader_force[0], t=b.state.t.item(0),
                                     draw_forces=self.draw_forces, contacts=self._contacts())

    def _contacts(self) -> NDArray[np.bool_] | None:
        """The rods in contact now (drawn red), or None when collisions are off."""
        if self.collisions == "off":
            return None
        return contact_flags(self.system.tree.parents, self._batch.state.Q[0], self.rod_radius,
                             self.obstacles)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # A started renderer holds a pygame surface or window: a copy drops it and makes its own.
    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_renderer": None}


def contact_flags(parents: NDArray[np.int64], Q: NDArray[np.float64], rod_radius: float,
                  obstacles: Obstacles) -> NDArray[np.bool_]:
    """(n-1,) True for each rod in contact at Q: with a rod it shares no node with, or with an
    obstacle (what the renderer draws red)."""
    hit = np.zeros(len(parents) - 1, dtype=bool)
    pairs = collision_pairs(parents)
    hit[pairs[clearances(Q, parents, rod_radius, pairs) < 0].ravel()] = True
    if obstacles.count:
        hit |= np.any(obstacle_clearances(Q, parents, rod_radius, obstacles) < 0, axis=1)
    return hit


def render_fps(dt: float) -> float | int:
    """1/dt frames per second: an int when 1/dt is one (50 at dt = 0.02), else the float, so that
    human rendering keeps real time at any dt (never 0)."""
    fps = 1.0 / dt
    return round(fps) if abs(fps - round(fps)) < 1e-9 * fps and round(fps) >= 1 else fps


def check_state(system: Any, Q: Any, Qdot: Any, t: Any) -> tuple[NDArray, NDArray, float]:
    """(Q, Q̇, t) validated for :meth:`SAREnv.set_state`: shapes (n, d), finite, on the rod
    constraints within ``system.rod_tolerance``; t a finite real."""
    shape = (system.n_nodes, system.dim)
    out = []
    for name, X in (("Q", Q), ("Qdot", Qdot)):
        A = np.asarray(X)
        if A.shape != shape or A.dtype.kind not in "iuf":
            raise ValueError(f"{name} must be a real array of shape {shape}, got {A.dtype} "
                             f"{A.shape}")
        if not np.all(np.isfinite(A)):
            raise ValueError(f"{name} must be finite, got {A!r}")
        out.append(A.astype(np.float64))
    real = isinstance(t, int | float | np.integer | np.floating) and not isinstance(t, bool)
    try:  # an int beyond float64 (10**400) overflows here, as np.isfinite would refuse it
        t_float = float(t) if real else np.nan
    except OverflowError:
        t_float = np.nan
    if not np.isfinite(t_float):
        raise ValueError(f"t must be a finite real number, got {t!r}")
    system.check_on_constraints(out[0], out[1])  # eqs. (hol) and (vel_const)
    return out[0], out[1], t_float
