"""Ready-made SAR tasks: the paper's two runs (Section V) and families for scale and learning.

A :class:`Scenario` bundles a system, the desired edge trajectory (with its derivatives), the
leader's open-loop force f_l(t), the controller gains and the initial state. ``n_links`` counts
rods, so a scenario with ``n_links`` rods has ``n_links + 1`` masses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sar_gym.dynamics import SARSystem
from sar_gym.graph import Tree
from sar_gym.trajectories import EdgeAngleShape, SinusoidalForce, flapping

__all__ = ["RANDOM_LENGTHS", "RANDOM_MASSES", "Scenario", "chain", "five_link", "nodes_from_edges",
           "random_tree", "star", "two_link"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    """A SAR system with a task: track ``desired`` while the leader is pushed by ``leader_force``.

    Attributes:
        name: a short identifier.
        system: the :class:`~sar_gym.dynamics.SARSystem`.
        desired: t -> (Rd, Rd_dot, Rd_ddot) = (Q_e,d, Q̇_e,d, Q̈_e,d), each t.shape + (n-1, 2).
        leader_force: t -> f_l(t), t.shape + (2,).
        kc, kv: the gains k_c, k_v of eq. (final_control_u).
        Q0, Qdot0: the initial node positions and velocities, (n, 2), on the constraint manifold.
    """

    name: str
    system: SARSystem
    desired: Callable[[NDArray], tuple[Array, Array, Array]]
    leader_force: Callable[[NDArray], Array]
    kc: float
    kv: float
    Q0: Array
    Qdot0: Array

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


def _at_rest(tree: Tree, lengths: Array, angles: Array) -> tuple[Array, Array]:
    Qe = lengths[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    Q = tree.nodes_from_edges(Qe)
    return Q, np.zeros_like(Q)


def two_link() -> Scenario:
    """Section V-A: a two-link "bird". m = (0.7, 0.2, 0.2), l = 0.1, k_c = k_v = 10,
    r_e1,d = (-l, 0), r_e2,d = (l, 0), f_l(t) = (0, 0.5 cos pi t); starts hanging straight down at
    rest with the root at the origin."""
    tree = Tree([-1, 0, 0])
    ell = np.full(2, 0.1)
    system = SARSystem(tree, masses=[0.7, 0.2, 0.2], lengths=ell, gravity=9.81)
    desired = EdgeAngleShape(ell, phi0=[np.pi, 0.0])
    force = SinusoidalForce(amplitude=[0.0, 0.5], omega=np.pi)
    Q0, Qdot0 = _at_rest(tree, ell, np.full(2, -np.pi / 2))
    return Scenario("two_link", system, desired, force, 10.0, 10.0, Q0, Qdot0)


def five_link() -> Scenario:
    """Section V-B: a five-link flapper on Tree([-1, 0, 0, 0, 3, 3]).

    m = (0.7, 0.2, 0.2, 0.5, 0.1, 0.1), l_j = 0.3, gains 10, the flapping Q_e,d(t) with
    theta(t) = 3pi/16 cos(pi t) + pi/16, f_l(t) = (0, sin 2 pi t); starts with
    r_e1 = r_e2 = (0, -l) and r_e3 = r_e4 = r_e5 = (0, l) at rest, the root at the origin.
    """
    tree = Tree([-1, 0, 0, 0, 3, 3])
    ell = np.full(5, 0.3)
    system = SARSystem(tree, masses=[0.7, 0.2, 0.2, 0.5, 0.1, 0.1], lengths=ell, gravity=9.81)
    force = SinusoidalForce(amplitude=[0.0, 1.0], omega=2 * np.pi, phase=-np.pi / 2)
    Q0, Qdot0 = _at_rest(tree, ell, np.array([-1, -1, 1, 1, 1]) * np.pi / 2)
    return Scenario("five_link", system, flapping(ell), force, 10.0, 10.0, Q0, Qdot0)


def chain(n_links: int = 5, *, length: float = 0.1, mass: float = 0.1, leader_mass: float = 0.5,
          amplitude: float = np.pi / 6, frequency: float = 0.5) -> Scenario:
    """A serial chain 0 - 1 - ... - n swimming: a travelling wave along a horizontal body.

    phi_j(t) = A cos(2 pi f t - 2 pi j / n_links): one wavelength along the body, moving tailward.
    It starts on the wave at t = 0 (the desired shape and edge rates, the leader at rest), so
    that even a 1000-link chain needs no violent correction; the leader gets no force.
    """
    n_links = _links(n_links)
    tree = Tree([-1, *list(range(n_links))])
    ell = np.full(n_links, float(length))
    masses = np.r_[leader_mass, np.full(n_links, float(mass))]
    system = SARSystem(tree, masses, ell)
    phase = -2 * np.pi * np.arange(n_links) / n_links
    desired = EdgeAngleShape(ell, np.zeros(n_links), np.full(n_links, amplitude),
                             2 * np.pi * frequency, phase)
    Rd0, Rd_dot0, _ = desired(0.0)  # start on Q_e,d(0) with its rates Q̇_e,d(0)
    Q0, Qdot0 = tree.nodes_from_edges(Rd0), tree.nodes_from_edges(Rd_dot0)
    return Scenario(f"chain{n_links}", system, desired, SinusoidalForce([0.0, 0.0]), 10.0, 10.0,
                    Q0, Qdot0)


def star(n_links: int = 5, *, length: float = 0.2, mass: float = 0.1,
         leader_mass: float = 0.5) -> Scenario:
    """A leader with ``n_links`` spokes that spread from hanging down to evenly spaced angles,
    the whole star rotating slowly (0.1 Hz); f_l(t) = (0, 0.5 cos pi t) bobs the hub."""
    n_links = _links(n_links)
    tree = Tree([-1] + [0] * n_links)
    ell = np.full(n_links, float(length))
    masses = np.r_[leader_mass, np.full(n_links, float(mass))]
    system = SARSystem(tree, masses, ell)
    spread = -np.pi / 2 + 2 * np.pi * (np.arange(n_links) + 0.5) / n_links
    # phi_j = spread_j + 0.2 pi t would need a ramp; a slow 0.1 Hz sway keeps derivatives bounded.
    desired = EdgeAngleShape(ell, spread, np.full(n_links, np.pi / 8), 2 * np.pi * 0.1)
    Q0, Qdot0 = _at_rest(tree, ell, np.full(n_links, -np.pi / 2))
    force = SinusoidalForce([0.0, 0.5], omega=np.pi)
    return Scenario(f"star{n_links}", system, desired, force, 10.0, 10.0, Q0, Qdot0)


RANDOM_MASSES = (0.1, 0.5)  # random_tree's masses and lengths are uniform in these ranges
RANDOM_LENGTHS = (0.1, 0.3)


def random_tree(n_links: int = 5, seed: int | np.random.Generator = 0) -> Scenario:
    """A random arborescence (each node's parent drawn uniformly from earlier nodes), masses in
    RANDOM_MASSES, lengths in RANDOM_LENGTHS, a random constant desired shape, a random start at
    rest and no leader force. The same ``(n_links, seed)`` always gives the same scenario; a
    Generator ``seed`` is drawn from (the per-episode trees of ``RandomTree`` with
    ``tree_seed=None``)."""
    n_links = _links(n_links)
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(0, i)) for i in range(1, n_links + 1)]
    tree = Tree(parents)
    ell = rng.uniform(*RANDOM_LENGTHS, n_links)
    masses = rng.uniform(*RANDOM_MASSES, n_links + 1)
    system = SARSystem(tree, masses, ell)
    desired = EdgeAngleShape(ell, rng.uniform(-np.pi, np.pi, n_links))
    Q0, Qdot0 = _at_rest(tree, ell, rng.uniform(-np.pi, np.pi, n_links))
    name = (f"random_tree{n_links}" if isinstance(seed, np.random.Generator)
            else f"random_tree{n_links}_s{seed}")
    return Scenario(name, system, desired, SinusoidalForce([0.0, 0.0]), 10.0, 10.0, Q0, Qdot0)


def _links(n_links: int) -> int:
    if int(n_links) != n_links or n_links < 1:
        raise ValueError(f"n_links must be a positive integer (the number of rods), got {n_links}")
    return int(n_links)
