"""Ready-made SAR tasks: the paper's two runs (Section V) and families for scale and learning.

A :class:`Scenario` bundles a system, the desired edge trajectory (with its derivatives), the
leader's open-loop force f_l(t), the controller gains and the initial state. ``n_links`` counts
rods, so a scenario with ``n_links`` rods has ``n_links + 1`` masses.

Every family takes ``dim=3``: the same task in space, its plane the vertical x-z plane (z up,
gravity along -z), so that a planar scenario's (x, y) becomes (x, 0, y). :func:`five_link_3d`
leaves that plane, and :func:`random_tree` with ``dim=3`` draws its directions on the sphere.
:func:`cart_two_pendulums` is the paper's motivating example (Section III-A), on a rail.
:func:`safe_fold` and :func:`safe_fold_3d` are the Safe tasks of issue 20, where the paper's law
cuts one rod through another (their env kwargs: :data:`SAFE_DEFAULTS`). :func:`swing_up` and
:func:`reorient` are the joint-torque tasks of issue 22, which the paper's law cannot drive: an
underactuated swing-up and a free-floating reorientation (their motors: :data:`TORQUE_DEFAULTS`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sar_gym.dynamics import SARSystem
from sar_gym.graph import Tree
from sar_gym.trajectories import EdgeAngleShape, SinusoidalForce, flapping

__all__ = ["CART", "RANDOM_LENGTHS", "RANDOM_MASSES", "REORIENT", "SAFE_DEFAULTS", "SAFE_FOLD",
           "SWING_UP", "TORQUE_DEFAULTS", "Scenario", "cart_two_pendulums", "chain", "five_link",
           "five_link_3d", "nodes_from_edges", "random_tree", "reorient", "safe_fold",
           "safe_fold_3d", "star", "swing_up", "two_link"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    """A SAR system with a task: track ``desired`` while the leader is pushed by ``leader_force``.

    Attributes:
        name: a short identifier.
        system: the :class:`~sar_gym.dynamics.SARSystem`.
        desired: t -> (Rd, Rd_dot, Rd_ddot) = (Q_e,d, Q̇_e,d, Q̈_e,d), each t.shape + (n-1, d).
        leader_force: t -> f_l(t), t.shape + (d,).
        kc, kv: the gains k_c, k_v of eq. (final_control_u).
        Q0, Qdot0: the initial node positions and velocities, (n, d), on the constraint manifold
            (a held root at rest along its held axes).
        rest_start: random starts perturb the angles only and start at rest (a free robot
            driven by internal torques alone cannot shed the momentum a random rate gives it).
    """

    name: str
    system: SARSystem
    desired: Callable[[NDArray], tuple[Array, Array, Array]]
    leader_force: Callable[[NDArray], Array]
    kc: float
    kv: float
    Q0: Array
    Qdot0: Array
    rest_start: bool = False

    def __post_init__(self) -> None:
        sysm = self.system
        for name in ("Q0", "Qdot0"):
            X = np.array(getattr(self, name), dtype=float)
            if X.shape != (sysm.n_nodes, sysm.dim):
                raise ValueError(
                    f"{name} must have shape ({sysm.n_nodes}, {sysm.dim}), got {X.shape}")
            if not np.all(np.isfinite(X)):
                raise ValueError(f"{name} must be finite, got NaN or inf")
            X.flags.writeable = False
            object.__setattr__(self, name, X)
        # The start must satisfy the rod constraints (eq. (hol)) and their rates (eq. (vel_const)).
        ell = sysm.lengths
        if sysm.constraint_residual(self.Q0) > 1e-9 * ell.max():
            raise ValueError(
                f"Q0 is off the rod constraints by {sysm.constraint_residual(self.Q0):.3g} m; "
                "every |r_ej| must equal l_j (build Q0 with nodes_from_edges)"
            )
        sysm.check_root_velocity(self.Qdot0)
        Qe, Qe_dot = sysm.edge_coordinates(self.Q0), sysm.edge_coordinates(self.Qdot0)
        rate = np.abs(np.sum(Qe * Qe_dot, axis=-1)) / ell
        if np.any(rate > 1e-9 * max(1.0, float(np.abs(Qe_dot).max()))):
            raise ValueError(
                "Qdot0 stretches a rod: every r_ej . rdot_ej must be 0 (eq. (vel_const))")
        for name in ("kc", "kv"):
            k = float(getattr(self, name))
            if not (np.isfinite(k) and k >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {k}")
            object.__setattr__(self, name, k)


def nodes_from_edges(tree: Tree, Qe: Array, root: Array | None = None) -> Array:
    """Node coordinates Q from edge coordinates Q_e and the root's position (inverse of D^T,
    eq. (Qe)); also maps Q̇_e to Q̇. A thin alias kept for the tests and older callers: the one
    implementation is :meth:`sar_gym.graph.Tree.nodes_from_edges`, which new code should call."""
    return tree.nodes_from_edges(Qe, root)


def _dim(dim: int) -> int:
    if dim not in (2, 3) or isinstance(dim, bool):
        raise ValueError(f"dim must be 2 (the plane) or 3 (space), got {dim!r}")
    return int(dim)


def _embed(X: ArrayLike, dim: int) -> Array:
    """Planar vectors (..., 2) in the vertical x-z plane when dim = 3: (x, y) -> (x, 0, y)."""
    X = np.asarray(X, dtype=float)
    return X if dim == 2 else np.insert(X, 1, 0.0, axis=-1)


def _force(amplitude: ArrayLike, dim: int, **kwargs: float) -> SinusoidalForce:
    return SinusoidalForce(_embed(amplitude, dim), **kwargs)


def _shape(shape: EdgeAngleShape, dim: int) -> EdgeAngleShape:
    """A planar shape as the same shape in the x-z plane of space when dim = 3."""
    if dim == 2:
        return shape
    return EdgeAngleShape(shape.lengths, shape.phi0, shape.amplitude, shape.omega, shape.phase,
                          dim=3)


def _at_rest(tree: Tree, lengths: Array, angles: Array, dim: int = 2,
             chi: Array | None = None) -> tuple[Array, Array]:
    """Rods at planar angles ``angles`` (tilted out of plane by ``chi`` in space), at rest."""
    Qe = lengths[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    if dim == 3:
        c = np.ones_like(angles) if chi is None else np.cos(chi)
        Qe = np.stack([Qe[:, 0] * c, lengths * (0.0 if chi is None else np.sin(chi)),
                       Qe[:, 1] * c], axis=-1)
    Q = tree.nodes_from_edges(Qe)
    return Q, np.zeros_like(Q)


def two_link(dim: int = 2) -> Scenario:
    """Section V-A: a two-link "bird". m = (0.7, 0.2, 0.2), l = 0.1, k_c = k_v = 10,
    r_e1,d = (-l, 0), r_e2,d = (l, 0), f_l(t) = (0, 0.5 cos pi t); starts hanging straight down at
    rest with the root at the origin."""
    dim = _dim(dim)
    tree = Tree([-1, 0, 0])
    ell = np.full(2, 0.1)
    system = SARSystem(tree, masses=[0.7, 0.2, 0.2], lengths=ell, gravity=9.81, dim=dim)
    desired = EdgeAngleShape(ell, phi0=[np.pi, 0.0], dim=dim)
    force = _force([0.0, 0.5], dim, omega=np.pi)
    Q0, Qdot0 = _at_rest(tree, ell, np.full(2, -np.pi / 2), dim)
    return Scenario(_name("two_link", dim), system, desired, force, 10.0, 10.0, Q0, Qdot0)


FIVE_LINK_TREE = [-1, 0, 0, 0, 3, 3]
FIVE_LINK_MASSES = [0.7, 0.2, 0.2, 0.5, 0.1, 0.1]


def five_link(dim: int = 2) -> Scenario:
    """Section V-B: a five-link flapper on Tree([-1, 0, 0, 0, 3, 3]).

    m = (0.7, 0.2, 0.2, 0.5, 0.1, 0.1), l_j = 0.3, gains 10, the flapping Q_e,d(t) with
    theta(t) = 3pi/16 cos(pi t) + pi/16, f_l(t) = (0, sin 2 pi t); starts with
    r_e1 = r_e2 = (0, -l) and r_e3 = r_e4 = r_e5 = (0, l) at rest, the root at the origin.
    """
    dim = _dim(dim)
    tree = Tree(FIVE_LINK_TREE)
    ell = np.full(5, 0.3)
    system = SARSystem(tree, masses=FIVE_LINK_MASSES, lengths=ell, gravity=9.81, dim=dim)
    force = _force([0.0, 1.0], dim, omega=2 * np.pi, phase=-np.pi / 2)
    Q0, Qdot0 = _at_rest(tree, ell, np.array([-1, -1, 1, 1, 1]) * np.pi / 2, dim)
    return Scenario(_name("five_link", dim), system, _shape(flapping(ell), dim), force, 10.0,
                    10.0, Q0, Qdot0)


# five_link_3d's out-of-plane stroke: the amplitude B_j of chi_j per rod, which leads the flap
# angle by a quarter period (chi_j = B_j sin(pi t)); the lower pair tilts against the upper one.
FIVE_LINK_3D_CHI = (-np.pi / 8, -np.pi / 8, 0.0, np.pi / 5, np.pi / 5)


def five_link_3d() -> Scenario:
    """The five-link flapper of Section V-B in space: the paper's flapping angles phi_j(t) in the
    vertical x-z plane, and every wing leaving that plane by chi_j(t) = B_j sin(pi t) with
    B = :data:`FIVE_LINK_3D_CHI`, so that its stroke is out of plane and its tip traces a loop;
    the lower pair's stroke twists against the upper pair's. Its masses, lengths, gains, start
    (in plane, at rest) and leader force (0, 0, sin 2 pi t) are five_link's.
    """
    sc = five_link(dim=3)
    d = sc.desired
    desired = EdgeAngleShape(d.lengths, d.phi0, d.amplitude, d.omega, d.phase, dim=3,
                             chi_amplitude=FIVE_LINK_3D_CHI, chi_phase=np.full(5, -np.pi / 2))
    return Scenario("five_link_3d", sc.system, desired, sc.leader_force, sc.kc, sc.kv, sc.Q0,
                    sc.Qdot0)


# The cart with two pendulums of the paper's Fig. 1 (Section III-A, which gives no values):
# cart m_1, bobs m_2, m_3 (kg), rods l_1, l_2 (m); unequal so that no symmetry hides an error.
CART = {"masses": (1.0, 0.2, 0.3), "lengths": (0.4, 0.3), "gravity": 9.81}


def cart_two_pendulums() -> Scenario:
    """The paper's motivating example (Section III-A, Fig. 1): a cart on a platform with two
    pendulums hanging from it, as a SAR system on Tree([-1, 0, 0]) whose root, the cart, is on a
    rail along x (``root="rail"``). Parameters: :data:`CART`.

    The pendulum angles q_2, q_3 are measured from straight down, counter-clockwise, so that a bob
    sits at (q_1 + l sin q, -l cos q) from the cart at (q_1, 0). The task: q_2,d(t) =
    -pi/6 + pi/12 cos(pi t) and q_3,d(t) = pi/6 - pi/12 cos(pi t) (the pendulums swing in
    antiphase about +-30 degrees) while the leader force f_l(t) = (1.5 cos(pi t / 2), 0) N pushes
    the cart along the rail (its vertical part would be absorbed by the rail). Gains 10, 10;
    starts hanging at rest, the cart at the origin.
    """
    tree = Tree([-1, 0, 0])
    ell = np.array(CART["lengths"])
    system = SARSystem(tree, CART["masses"], ell, CART["gravity"], root="rail")
    q0 = np.array([-np.pi / 6, np.pi / 6])
    desired = EdgeAngleShape(ell, q0 - np.pi / 2, np.array([1.0, -1.0]) * np.pi / 12, np.pi)
    force = SinusoidalForce([1.5, 0.0], omega=np.pi / 2)
    Q0, Qdot0 = _at_rest(tree, ell, np.full(2, -np.pi / 2))
    return Scenario("cart_two_pendulums", system, desired, force, 10.0, 10.0, Q0, Qdot0)


def _name(base: str, dim: int) -> str:
    return base if dim == 2 else f"{base}_3d"


def chain(n_links: int = 5, *, length: float = 0.1, mass: float = 0.1, leader_mass: float = 0.5,
          amplitude: float = np.pi / 6, frequency: float = 0.5, dim: int = 2) -> Scenario:
    """A serial chain 0 - 1 - ... - n swimming: a travelling wave along a horizontal body.

    phi_j(t) = A cos(2 pi f t - 2 pi j / n_links): one wavelength along the body, moving tailward.
    It starts on the wave at t = 0 (the desired shape and edge rates, the leader at rest), so
    that even a 1000-link chain needs no violent correction; the leader gets no force.
    """
    n_links = _links(n_links)
    dim = _dim(dim)
    tree = Tree([-1, *list(range(n_links))])
    ell = np.full(n_links, float(length))
    masses = np.r_[leader_mass, np.full(n_links, float(mass))]
    system = SARSystem(tree, masses, ell, dim=dim)
    phase = -2 * np.pi * np.arange(n_links) / n_links
    desired = EdgeAngleShape(ell, np.zeros(n_links), np.full(n_links, amplitude),
                             2 * np.pi * frequency, phase, dim=dim)
    Rd0, Rd_dot0, _ = desired(0.0)  # start on Q_e,d(0) with its rates Q̇_e,d(0)
    Q0, Qdot0 = tree.nodes_from_edges(Rd0), tree.nodes_from_edges(Rd_dot0)
    return Scenario(_name(f"chain{n_links}", dim), system, desired, _force([0.0, 0.0], dim),
                    10.0, 10.0, Q0, Qdot0)


def star(n_links: int = 5, *, length: float = 0.2, mass: float = 0.1,
         leader_mass: float = 0.5, dim: int = 2) -> Scenario:
    """A leader with ``n_links`` spokes that spread from hanging down to evenly spaced angles,
    the whole star rotating slowly (0.1 Hz); f_l(t) = (0, 0.5 cos pi t) bobs the hub."""
    n_links = _links(n_links)
    dim = _dim(dim)
    tree = Tree([-1] + [0] * n_links)
    ell = np.full(n_links, float(length))
    masses = np.r_[leader_mass, np.full(n_links, float(mass))]
    system = SARSystem(tree, masses, ell, dim=dim)
    spread = -np.pi / 2 + 2 * np.pi * (np.arange(n_links) + 0.5) / n_links
    # phi_j = spread_j + 0.2 pi t would need a ramp; a slow 0.1 Hz sway keeps derivatives bounded.
    desired = EdgeAngleShape(ell, spread, np.full(n_links, np.pi / 8), 2 * np.pi * 0.1, dim=dim)
    Q0, Qdot0 = _at_rest(tree, ell, np.full(n_links, -np.pi / 2), dim)
    force = _force([0.0, 0.5], dim, omega=np.pi)
    return Scenario(_name(f"star{n_links}", dim), system, desired, force, 10.0, 10.0, Q0, Qdot0)


RANDOM_MASSES = (0.1, 0.5)  # random_tree's masses and lengths are uniform in these ranges
RANDOM_LENGTHS = (0.1, 0.3)


def random_tree(n_links: int = 5, seed: int | np.random.Generator = 0, dim: int = 2) -> Scenario:
    """A random arborescence (each node's parent drawn uniformly from earlier nodes), masses in
    RANDOM_MASSES, lengths in RANDOM_LENGTHS, a random constant desired shape, a random start at
    rest and no leader force. The same ``(n_links, seed)`` always gives the same scenario; a
    Generator ``seed`` is drawn from (the per-episode trees of ``RandomTree`` with
    ``tree_seed=None``). With ``dim=3`` the desired and starting directions are uniform on the
    sphere (the planar draws, then the out-of-plane angles chi with sin chi uniform)."""
    n_links = _links(n_links)
    dim = _dim(dim)
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(0, i)) for i in range(1, n_links + 1)]
    tree = Tree(parents)
    ell = rng.uniform(*RANDOM_LENGTHS, n_links)
    masses = rng.uniform(*RANDOM_MASSES, n_links + 1)
    system = SARSystem(tree, masses, ell, dim=dim)
    phi_d = rng.uniform(-np.pi, np.pi, n_links)
    phi0 = rng.uniform(-np.pi, np.pi, n_links)
    chi_d = chi0 = None
    if dim == 3:  # drawn after the planar draws, so that dim=2 draws what it always did
        chi_d = np.arcsin(rng.uniform(-1.0, 1.0, n_links))
        chi0 = np.arcsin(rng.uniform(-1.0, 1.0, n_links))
    desired = (EdgeAngleShape(ell, phi_d) if dim == 2
               else EdgeAngleShape(ell, phi_d, dim=3, chi0=chi_d))
    Q0, Qdot0 = _at_rest(tree, ell, phi0, dim, chi0)
    name = (f"random_tree{n_links}" if isinstance(seed, np.random.Generator)
            else f"random_tree{n_links}_s{seed}")
    return Scenario(_name(name, dim), system, desired, _force([0.0, 0.0], dim), 10.0, 10.0, Q0,
                    Qdot0)


def _links(n_links: int) -> int:
    if int(n_links) != n_links or n_links < 1:
        raise ValueError(f"n_links must be a positive integer (the number of rods), got {n_links}")
    return int(n_links)


# The Safe tasks of issue 20 (collisions between the robot's parts as safety constraints): a bird
# pinned at its hub (node 0) whose wings are two rods each, an arm from the hub and a forearm from
# the elbow. ``fold`` is alpha, the forearm's fold angle off the arm's line; ``flap`` and
# ``flap_hz`` the beat of the folded forearms; ``body`` the length of each half of the spatial
# bird's fuselage (rods along +-y). The forearm outreaches the arm (so that, pointing at the hub,
# it passes through it), and forearm cos(fold - flap) < arm keeps the folded tips apart.
SAFE_FOLD = {"arm": 0.15, "forearm": 0.22, "fold": 1.2, "flap": 0.15, "flap_hz": 0.5,
             "body": 0.2}
# The env kwargs of each Safe task (its registered id reads them): rods of radius 1 cm (7% of an
# arm, 5% of a forearm), no static obstacle (the hazard is the robot itself) and 5 s episodes;
# u_max is the env's default, 2 k_c max_j l_j = 4.4 m/s² (not a kwarg here, so that the ids also
# take action_mode="joint_torque", which has no u_max). Measured on 50 random starts: the law
# with the tuned gains (320, 80) holds the reference within 5% of each rod from about 1.3 s, the
# paper's (10, 10) from about 4.5 s, and unfolding-then-refolding (the law through a waypoint,
# gains 40, 12) from about 1.9 s.
SAFE_DEFAULTS = {
    "safe_fold": {"rod_radius": 0.01, "obstacles": None, "episode_seconds": 5.0},
    "safe_fold_3d": {"rod_radius": 0.01, "obstacles": None, "episode_seconds": 5.0},
}
SAFE_FOLD_TREE = [-1, 0, 1, 0, 3]  # rods: right arm, right forearm, left arm, left forearm
SAFE_FOLD_3D_TREE = [*SAFE_FOLD_TREE, 0, 0]  # and the fuselage: head (+y), tail (-y)
SAFE_FOLD_MASSES = [0.5, 0.1, 0.05, 0.1, 0.05]  # hub (pinned), elbow, tip, elbow, tip
SAFE_FOLD_3D_MASSES = [*SAFE_FOLD_MASSES, 0.1, 0.1]  # and the head and the tail


def _safe_fold_angles(alpha: float, flap: float) -> tuple[Array, Array, Array]:
    """The planar angles of the four wing rods: the reference's phi0 and beat amplitude A (the
    folded-down wings, mirrored about the vertical axis: phi -> pi - phi), and the start (the
    same wings folded up)."""
    phi0 = np.array([0.0, np.pi + alpha, np.pi, -alpha])
    amplitude = np.array([0.0, flap, 0.0, -flap])
    start = np.array([0.0, np.pi - alpha, np.pi, alpha])
    return phi0, amplitude, start


def safe_fold(dim: int = 2) -> Scenario:
    """SafeFold: wings folded over the back that must fold under the belly (issue 20's "wings
    that fold past the body"), where the paper's law cuts each wing through the hub.

    A bird pinned at its hub on Tree(:data:`SAFE_FOLD_TREE`): each wing is an arm (l_a = 0.15 m,
    horizontal, phi = 0 and pi) and a forearm (l_f = 0.22 m) from the elbow. It starts at rest
    with the forearms folded up over the arms (phi = pi - alpha on the right, alpha on the left,
    alpha = 1.2 rad: :data:`SAFE_FOLD`); the reference folds them down under the arms and beats
    them, phi_f,d(t) = pi + alpha + 0.15 cos(pi t) (mirrored on the left), arms held. No leader
    force (the hub is pinned), gravity 9.81, gains 10, 10.

    Why the law collides: its PD term pulls each r_ej along the shortest rotation towards
    r_ej,d, so the forearm's angle to the reversed arm, psi = phi_f - phi_a - pi, runs from
    about -alpha to +alpha through 0, where the forearm points at the hub; as l_f > l_a it then
    lies across the hub and along the other arm, a rod it shares no node with. Random starts
    (each angle +-0.5 rad off) keep that rotation the short way (2 alpha + 0.5 < pi) and start
    psi below 0, so every such transient collides. Turning the long way round instead
    (unfolding each forearm outwards, psi through pi, and refolding) touches nothing, and the
    reference keeps every pair apart at all times (its closest pair, the two forearm tips at
    the beat's extreme, are 8 cm apart: a clearance of 6 cm at rod_radius 1 cm). With ``dim=3``
    the same bird in the vertical x-z plane (named as the spatial :func:`safe_fold_3d`, as
    five_link's is).
    """
    dim = _dim(dim)
    p = SAFE_FOLD
    tree = Tree(SAFE_FOLD_TREE)
    ell = np.array([p["arm"], p["forearm"], p["arm"], p["forearm"]])
    system = SARSystem(tree, SAFE_FOLD_MASSES, ell, gravity=9.81, dim=dim, root="pinned")
    phi0, amplitude, start = _safe_fold_angles(p["fold"], p["flap"])
    desired = EdgeAngleShape(ell, phi0, amplitude, 2 * np.pi * p["flap_hz"], dim=dim)
    Q0, Qdot0 = _at_rest(tree, ell, start, dim)
    return Scenario(_name("safe_fold", dim), system, desired, _force([0.0, 0.0], dim), 10.0,
                    10.0, Q0, Qdot0)


def safe_fold_3d() -> Scenario:
    """SafeFold3D: :func:`safe_fold`'s bird in space with a fuselage across its wings' fold.

    Tree(:data:`SAFE_FOLD_3D_TREE`): the wings of :func:`safe_fold` in the vertical x-z plane
    (z up), and a fuselage through the pinned hub along the y axis, a head rod (+y) and a tail
    rod (-y) of 0.2 m each, held. Start, reference (the wings fold from over the back to under
    the belly and beat there), gains 10, 10, no leader force and gravity are safe_fold's.

    In space a forearm turning the short way no longer has to pass exactly through the hub, but
    it sweeps a surface (about the x-z plane, around its elbow) that the fuselage pierces
    transversally at the hub, and a transversal crossing survives random starts (each rod turned
    up to 0.5 rad off its start towards a random direction): the forearm hits the fuselage, the
    other arm or the other forearm. Unfolding outwards and refolding (the long way round) stays
    clear of all of them, and the reference keeps every pair apart at all times.
    """
    p = SAFE_FOLD
    tree = Tree(SAFE_FOLD_3D_TREE)
    ell = np.array([p["arm"], p["forearm"], p["arm"], p["forearm"], p["body"], p["body"]])
    system = SARSystem(tree, SAFE_FOLD_3D_MASSES, ell, gravity=9.81, dim=3, root="pinned")
    phi0, amplitude, start = _safe_fold_angles(p["fold"], p["flap"])
    pad = np.zeros(2)  # the fuselage: phi is moot at chi = +-pi/2
    chi0 = np.array([0.0, 0.0, 0.0, 0.0, np.pi / 2, -np.pi / 2])
    desired = EdgeAngleShape(ell, np.r_[phi0, pad], np.r_[amplitude, pad],
                             2 * np.pi * p["flap_hz"], dim=3, chi0=chi0)
    Q0, Qdot0 = _at_rest(tree, ell, np.r_[start, pad], 3, chi0)
    return Scenario("safe_fold_3d", system, desired, _force([0.0, 0.0], 3), 10.0, 10.0, Q0,
                    Qdot0)


# SwingUp (issue 22): a double pendulum with point masses, 1 kg at the elbow and at the tip, rods
# of 0.5 m, hanging from a pin. Only the base has a motor (the pendubot), and it may give half the
# torque that holds the arm out horizontally, g (m_1 l_1 + m_2 (l_1 + l_2)) / 2, so that it must
# pump energy rather than lift. The elbow-only motor (Acrobot, ``actuated=(False, True)``) is
# harder to hold: at half the forearm's holding torque its linearised balance (LQR, clipped)
# catches only starts within about 0.02 rad of upright (2 of 10 within 0.1 rad), the pendubot's
# every start within 0.1 rad (tests/test_swing_up_balance.py).
SWING_UP = {"masses": (1.0, 1.0, 1.0), "lengths": (0.5, 0.5), "gravity": 9.81,
            "torque_fraction": 0.5}
# Reorient (issue 22): a free chain of three rods in zero gravity, to turn by ``target`` rad.
# torque_max: the hand-made cycle of sar_gym.shape_cycle turns it 92° in 8 s peaking at 7.2 N m
# (it still works, clipped, down to 5.5 N m; at 1 N m it would need 20 s).
REORIENT = {"masses": (1.0, 1.0, 1.0, 1.0), "lengths": (0.5, 0.5, 0.5),
            "start": (0.0, 1.0, 0.0), "target": np.pi / 2, "torque_max": 8.0}
# The joint-torque tasks' motors when action_mode="joint_torque" (the env's defaults for
# ``actuated`` and ``torque_max`` there; every other task: every joint, tasks.default_torque_max).
TORQUE_DEFAULTS = {
    "swing_up": {"actuated": (True, False),
                 "torque_max": SWING_UP["torque_fraction"] * SWING_UP["gravity"]
                 * (SWING_UP["masses"][1] * SWING_UP["lengths"][0]
                    + SWING_UP["masses"][2] * sum(SWING_UP["lengths"]))},
    "reorient": {"actuated": None, "torque_max": REORIENT["torque_max"]},
}


def swing_up(dim: int = 2) -> Scenario:
    """SwingUp: a pinned double pendulum, hanging down, to swing up and hold upright.

    Tree([-1, 0, 1]) pinned at node 0, point masses of 1 kg at the elbow and the tip, rods of
    0.5 m (:data:`SWING_UP`), gravity 9.81. It starts hanging straight down at rest; the
    reference is both rods straight up, held (phi_d = pi/2, no motion). Driven by joint torques,
    with a motor at the base only and the elbow passive, the pendubot (``actuated=(False, True)``
    puts the one motor at the elbow instead, Acrobot, Gymnasium's ``Acrobot-v1`` with point
    masses): the paper's law, which needs a force on every mass, has no counterpart, and the
    motor's torque limit (:data:`TORQUE_DEFAULTS`) is half what holds the arm out, so it must pump
    energy first. Gains 10, 10 (the paper's) for the analytic laws.
    """
    dim = _dim(dim)
    p = SWING_UP
    tree = Tree([-1, 0, 1])
    ell = np.array(p["lengths"])
    system = SARSystem(tree, p["masses"], ell, gravity=p["gravity"], dim=dim, root="pinned")
    desired = EdgeAngleShape(ell, phi0=np.full(2, np.pi / 2), dim=dim)
    Q0, Qdot0 = _at_rest(tree, ell, np.full(2, -np.pi / 2), dim)
    return Scenario(_name("swing_up", dim), system, desired, _force([0.0, 0.0], dim), 10.0, 10.0,
                    Q0, Qdot0)


def reorient(dim: int = 2) -> Scenario:
    """Reorient: the falling cat. A free chain in zero gravity turns its whole shape by a target
    angle with internal torques alone, and ends in its starting shape.

    Tree([-1, 0, 1, 2]), four masses of 1 kg, rods of 0.5 m (:data:`REORIENT`), g = 0, no leader
    force. It starts at rest in a bent shape (rod angles ``start``); the reference is that shape
    turned by ``target`` (pi/2), held. Joint torques are internal: they leave the centre of mass
    and the angular momentum (zero) where they are, so the robot can turn only through a
    geometric phase, by a closed cycle of shapes that encloses area in its two-dimensional shape
    space (two relative angles: with one, a cycle turns nothing). Random starts perturb the angles
    at rest (``rest_start``). :mod:`sar_gym.shape_cycle` gives a hand-made cycle that reaches the
    target, and closed on the turn ends on it within 0.06 mm.
    """
    dim = _dim(dim)
    p = REORIENT
    tree = Tree([-1, 0, 1, 2])
    ell = np.array(p["lengths"])
    system = SARSystem(tree, p["masses"], ell, gravity=0.0, dim=dim, root="free")
    start = np.array(p["start"])
    desired = EdgeAngleShape(ell, phi0=start + p["target"], dim=dim)
    Q0, Qdot0 = _at_rest(tree, ell, start, dim)
    return Scenario(_name("reorient", dim), system, desired, _force([0.0, 0.0], dim), 10.0, 10.0,
                    Q0, Qdot0, rest_start=True)
