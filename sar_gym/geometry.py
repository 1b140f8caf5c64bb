"""Collisions between the robot's parts: rods as capsules, obstacles, clearances and gradients.

The paper's conclusion names "avoiding inter-component collisions" as future work; this module
gives the geometry that turns it into constraints. Rod j is edge j = (parents[j+1], j+1) of the
arborescence, the segment from its tail q_{parents[j+1]} to its head q_{j+1}, thickened into a
capsule of radius r (``rod_radius``). Two rods count as a pair when they share no node (rods that
share a node touch at their joint by construction). Their **clearance** is

    h_{j1 j2}(Q) = min_{s, t ∈ [0, 1]} ‖(p1 + s d1) − (p2 + t d2)‖ − 2 r

(Ericson, *Real-Time Collision Detection*, §5.1.9, for the closest points, with its parallel
and degenerate cases), negative when the capsules overlap. Obstacles are spheres (discs in the
plane) of centre c and radius R, with clearance ‖closest point of the rod − c‖ − R − r, and a
floor plane at height y_f on the vertical axis (y in the plane, z in space), with clearance
min(tail height, head height) − y_f − r. Where the closest points are unique, ∇_Q h is the unit
normal between them spread on the end nodes by s and t (the envelope theorem): what the CBF
filter (:class:`sar_gym.baselines.SafetyFilter`) needs.

Everything is computed by the compiled extension (``sar_gym/_native/geometry.hpp``), the same
code that the env step runs after every RK4 substep when ``collisions`` is on; the smallest
clearance of a large tree goes through a sweep-and-prune broad phase, exact.

| name | what |
|---|---|
| :func:`collision_pairs` | the counted rod pairs (k, 2) |
| :class:`Obstacles`, :func:`make_obstacles` | spheres / discs and a floor, validated |
| :func:`clearances`, :func:`clearance_gradients` | rod pairs: h (k,), ∇h (k, n, d) |
| :func:`obstacle_clearances`, :func:`obstacle_gradients` | rods × obstacles: h (ne, c), ∇h |
| :func:`constraints` | every clearance within a margin, with its gradient and its parts |
| :func:`min_clearance` | the smallest clearance of all, and the contacts (broad phase) |
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sar_gym.kernel import _core

__all__ = ["COLLISION_MODES", "Obstacles", "check_radius", "clearance_gradients", "clearances",
           "collision_pairs", "constraints", "make_obstacles", "min_clearance",
           "obstacle_clearances", "obstacle_gradients"]

Array = NDArray[np.float64]

# The env's ``collisions`` modes, in the order of their codes in the compiled step.
COLLISION_MODES = ("off", "cost", "terminate")
if _core.COLLISIONS != (0, 1, 2):
    raise ImportError("sar_gym._core was built from other sources than this sar_gym: rebuild it "
                      "with `pip install -e .`")


class Obstacles(NamedTuple):
    """Static obstacles in world coordinates.

    Attributes:
        spheres: (m, d+1) rows [*centre, radius]: spheres in space, discs in the plane.
        floor: the height of a floor plane on the vertical axis (y in the plane, z in space),
            or None: no floor.
    """

    spheres: Array
    floor: float | None = None

    @property
    def count(self) -> int:
        """c, the obstacles a rod is checked against: the spheres, then the floor if any."""
        return len(self.spheres) + (self.floor is not None)

    def floor_array(self) -> Array:
        """The floor as the compiled code takes it: (1,) with its height, or (0,)."""
        return np.array([] if self.floor is None else [self.floor], dtype=float)


def no_obstacles(dim: int) -> Obstacles:
    """No sphere and no floor in ``dim`` dimensions."""
    return Obstacles(np.zeros((0, dim + 1)))


def make_obstacles(obstacles: Mapping[str, Any] | Obstacles | None, dim: int) -> Obstacles:
    """Validate a user's obstacles: ``None`` (none), an :class:`Obstacles`, or a mapping with
    ``"spheres"`` (rows [*centre, radius], (m, dim+1)) and/or ``"floor"`` (a height).

    Raises:
        ValueError: naming the fault: an unknown key, a wrong shape, a radius <= 0, a non-finite
            number.
    """
    if obstacles is None:
        return no_obstacles(dim)
    if isinstance(obstacles, Obstacles):
        obstacles = {"spheres": obstacles.spheres, "floor": obstacles.floor}
    if not isinstance(obstacles, Mapping):
        raise ValueError("obstacles must be None or a mapping {'spheres': [[*centre, radius], "
                         f"...], 'floor': height}}, got {obstacles!r}")
    unknown = set(obstacles) - {"spheres", "floor"}
    if unknown:
        raise ValueError(f"obstacles takes the keys 'spheres' and 'floor', got {sorted(unknown)}")
    raw = obstacles.get("spheres")
    try:
        spheres = np.array([] if raw is None else raw, dtype=float)
    except (TypeError, ValueError):
        spheres = None
    if spheres is not None and spheres.size == 0:
        spheres = spheres.reshape(0, dim + 1)
    elif spheres is not None and spheres.shape == (dim + 1,):  # one sphere as a flat row
        spheres = spheres[None]
    if spheres is not None and (spheres.ndim != 2 or spheres.shape[1] != dim + 1):
        spheres = None
    if spheres is None:
        raise ValueError(f"obstacles['spheres'] must be rows [*centre, radius] of {dim + 1} "
                         f"numbers in {dim}D (shape (m, {dim + 1})), got {raw!r}")
    if not np.all(np.isfinite(spheres)):
        raise ValueError("obstacles['spheres'] must be finite")
    if np.any(spheres[:, dim] <= 0):
        raise ValueError(f"every sphere's radius must be > 0, got {spheres[:, dim].tolist()}")
    floor = obstacles.get("floor")
    if floor is not None:
        if isinstance(floor, bool) or not isinstance(floor, int | float | np.floating
                                                      | np.integer) or not np.isfinite(floor):
            raise ValueError(f"obstacles['floor'] must be a finite height or None, got {floor!r}")
        floor = float(floor)
    spheres = np.ascontiguousarray(spheres)
    spheres.flags.writeable = False
    return Obstacles(spheres, floor)


def check_radius(rod_radius: Any) -> float:
    """``rod_radius`` as a float >= 0 (m).

    Raises:
        ValueError: if it is not a finite number >= 0.
    """
    if isinstance(rod_radius, bool) or not isinstance(rod_radius, int | float | np.floating
                                                      | np.integer):
        raise ValueError(f"rod_radius must be a number >= 0 (m), got {rod_radius!r}")
    if not (np.isfinite(rod_radius) and rod_radius >= 0):
        raise ValueError(f"rod_radius must be finite and >= 0 (m), got {rod_radius!r}")
    return float(rod_radius)


def collision_pairs(parents: ArrayLike) -> NDArray[np.int64]:
    """The counted rod pairs (k, 2), j1 < j2 in lexicographic order: the rods that share no node.

    Rod j joins parents[j+1] to j+1; rods j1 < j2 share a node when one's tail or head is the
    other's tail or head.
    """
    p = np.asarray(parents, dtype=np.int64)
    ne = p.size - 1
    tail, head = p[1:], np.arange(1, ne + 1)
    j1, j2 = np.triu_indices(ne, k=1)
    share = ((tail[j1] == tail[j2]) | (tail[j1] == head[j2]) | (head[j1] == tail[j2]))
    return np.ascontiguousarray(np.stack([j1[~share], j2[~share]], axis=1).astype(np.int64))


def _tree(Q: ArrayLike, parents: ArrayLike) -> tuple[Array, NDArray[np.int64]]:
    Q = np.ascontiguousarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] not in (2, 3):
        raise ValueError(f"Q must have shape (n, 2) or (n, 3), got {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise ValueError("Q must be finite, got NaN or inf")
    return Q, np.ascontiguousarray(parents, dtype=np.int64)


def clearances(Q: ArrayLike, parents: ArrayLike, rod_radius: float,
               pairs: ArrayLike | None = None) -> Array:
    """h (k,): each pair's segment distance minus 2 ``rod_radius`` at node positions Q (n, d),
    for ``pairs`` (k, 2) (default: :func:`collision_pairs`)."""
    return clearance_gradients(Q, parents, rod_radius, pairs, gradient=False)[0]


def clearance_gradients(Q: ArrayLike, parents: ArrayLike, rod_radius: float,
                        pairs: ArrayLike | None = None, *, gradient: bool = True
                        ) -> tuple[Array, Array]:
    """(h (k,), ∇_Q h (k, n, d)) of ``pairs`` (default: :func:`collision_pairs`); the gradient is
    zero where two segments touch (their normal is undefined there)."""
    Q, p = _tree(Q, parents)
    r = check_radius(rod_radius)
    pr = collision_pairs(p) if pairs is None else np.ascontiguousarray(pairs, dtype=np.int64)
    pr = pr.reshape(-1, 2)
    h = np.empty(len(pr))
    grad = np.zeros((len(pr), *Q.shape) if gradient else (0, 0, 0))
    _core.pair_clearances(Q, p, r, pr, h, grad)
    return h, grad


def obstacle_clearances(Q: ArrayLike, parents: ArrayLike, rod_radius: float,
                        obstacles: Obstacles) -> Array:
    """h (ne, c): every rod's clearance to every obstacle (the spheres, then the floor)."""
    return obstacle_gradients(Q, parents, rod_radius, obstacles, gradient=False)[0]


def obstacle_gradients(Q: ArrayLike, parents: ArrayLike, rod_radius: float, obstacles: Obstacles,
                       *, gradient: bool = True) -> tuple[Array, Array]:
    """(h (ne, c), ∇_Q h (ne, c, n, d)) of every rod against every obstacle."""
    Q, p = _tree(Q, parents)
    r = check_radius(rod_radius)
    obstacles = make_obstacles(obstacles, Q.shape[1])
    ne, c = Q.shape[0] - 1, obstacles.count
    h = np.empty((ne, c))
    grad = np.zeros((ne, c, *Q.shape) if gradient else (0, 0, 0, 0))
    _core.obstacle_clearances(Q, p, r, obstacles.spheres, obstacles.floor_array(), h, grad)
    return h, grad


def constraints(Q: ArrayLike, parents: ArrayLike, rod_radius: float,
                obstacles: Obstacles | None = None, margin: float = np.inf,
                pairs: ArrayLike | None = None) -> tuple[Array, Array, NDArray[np.int64]]:
    """Every clearance h <= ``margin``: (h (c,), ∇_Q h (c, n, d), who (c, 2)), the rod pairs
    first, then the rods against the obstacles; ``who`` rows are (j1, j2) for a rod pair and
    (j, -1 - o) for rod j against obstacle o (the floor is the last one)."""
    Q, p = _tree(Q, parents)
    pr = collision_pairs(p) if pairs is None else np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    h, g = clearance_gradients(Q, p, rod_radius, pr)
    keep = h <= margin
    hs, gs, who = [h[keep]], [g[keep]], [pr[keep]]
    obstacles = make_obstacles(obstacles, Q.shape[1])
    if obstacles.count:
        ho, go = obstacle_gradients(Q, p, rod_radius, obstacles)
        j, o = np.nonzero(ho <= margin)
        hs.append(ho[j, o])
        gs.append(go[j, o])
        who.append(np.stack([j, -1 - o], axis=1))
    return (np.concatenate(hs), np.concatenate(gs).reshape(-1, *Q.shape),
            np.concatenate(who).astype(np.int64).reshape(-1, 2))


def min_clearance(Q: ArrayLike, parents: ArrayLike, rod_radius: float,
                  obstacles: Obstacles | None = None, *, broad_phase: bool = True
                  ) -> tuple[float, int]:
    """(the smallest clearance of all rod pairs and rod-obstacle pairs, the number of them in
    contact) at Q, as the env step computes it: pair by pair for small trees, by sweep and prune
    along x from ``_core.BROAD_PHASE_MIN_RODS`` rods (exact: the same result). +inf when there is
    nothing to collide."""
    Q, p = _tree(Q, parents)
    obstacles = make_obstacles(obstacles, Q.shape[1])
    h, contacts = _core.min_clearance(Q, p, check_radius(rod_radius), obstacles.spheres,
                                      obstacles.floor_array(), broad_phase)
    return float(h), int(contacts)
