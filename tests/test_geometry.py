"""Independent tests of the collision geometry of issue 20 (:mod:`sar_gym.geometry`).

The references here are NOT Ericson's clamped-line algorithm (Real-Time Collision Detection,
§5.1.9), which ``sar_gym.geometry`` follows. The squared distance between two segments,
f(s, t) = |P0 + s u - R0 - t v|^2, is a convex quadratic on the box [0, 1]^2, so its minimum is
attained at one of these candidates:

* the stationary point, written with cross products (Lagrange's identity:
  ``s = (u x v).(v x w) / |u x v|^2``, ``t = (u x v).(u x w) / |u x v|^2``), if it lies inside;
* on each of the four edges, the clamped 1-D projection (the exact minimum along that edge);
* the four corners.

:func:`exact_segment_distance` enumerates them in exact rational arithmetic (``Fraction``: the
float inputs are exact rationals, so only the final square root rounds); :func:`ref_distances`
does the same in float64, vectorised over pairs, for the bulk of the random states. Both are
checked against a dense grid. A rod pair counts when the rods share no node (tail and head sets
disjoint); rod j = edge j = ``(parents[j + 1], j + 1)``.
"""

from __future__ import annotations

import itertools
import math
import zlib
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

geometry = pytest.importorskip("sar_gym.geometry")

TOL = 1e-9  # m: the target
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# -- references ------------------------------------------------------------------------------
def brute_pairs(parents) -> np.ndarray:
    """Every rod pair (j1 < j2, lexicographic) whose rods share no node, by set intersection."""
    p = list(parents)
    rods = [{p[i], i} for i in range(1, len(p))]
    out = [(a, b) for a, b in itertools.combinations(range(len(rods)), 2)
           if not rods[a] & rods[b]]
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def _fr(x) -> list[Fraction]:
    return [Fraction(float(c)) for c in x]


def _dot(a, b):
    return sum((x * y for x, y in zip(a, b, strict=True)), Fraction(0))


def _clamp01(x: Fraction) -> Fraction:
    return min(max(x, Fraction(0)), Fraction(1))


def exact_segment_distance(p0, p1, q0, q1) -> tuple[float, Fraction, Fraction]:
    """(distance, s*, t*) between segments p0-p1 and q0-q1, the minimum over the candidates of
    the module docstring in exact rational arithmetic; one minimiser where there are several."""
    P0, P1, R0, R1 = _fr(p0), _fr(p1), _fr(q0), _fr(q1)
    u = [b - a for a, b in zip(P0, P1, strict=True)]
    v = [b - a for a, b in zip(R0, R1, strict=True)]
    w = [a - b for a, b in zip(P0, R0, strict=True)]
    a, b, c, d, e = _dot(u, u), _dot(u, v), _dot(v, v), _dot(u, w), _dot(v, w)
    cands = [(Fraction(s), Fraction(t)) for s in (0, 1) for t in (0, 1)]
    if c > 0:  # the edges s = 0 and s = 1: t minimising |w + s u - t v|
        cands += [(Fraction(0), _clamp01(e / c)), (Fraction(1), _clamp01((e + b) / c))]
    if a > 0:  # the edges t = 0 and t = 1
        cands += [(_clamp01(-d / a), Fraction(0)), (_clamp01((b - d) / a), Fraction(1))]
    det = a * c - b * b  # exact: no cancellation error in rationals
    if det > 0:
        s, t = (b * e - c * d) / det, (a * e - b * d) / det
        if 0 <= s <= 1 and 0 <= t <= 1:
            cands.append((s, t))

    def f(st_):
        s, t = st_
        r = [wi + s * ui - t * vi for wi, ui, vi in zip(w, u, v, strict=True)]
        return _dot(r, r)

    best = min(cands, key=f)
    return math.sqrt(f(best)), best[0], best[1]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """u x v: a scalar (k, 1) in 2D, a vector (k, 3) in 3D."""
    if a.shape[-1] == 2:
        return (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])[..., None]
    return np.cross(a, b)


def ref_closest(P0, P1, R0, R1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance (k,), s* (k,), t* (k,)) of k segment pairs (arrays (k, d)), float64, the
    candidates of the module docstring (the interior one from cross products)."""
    u, v, w = P1 - P0, R1 - R0, P0 - R0
    a, b, c = (u * u).sum(-1), (u * v).sum(-1), (v * v).sum(-1)
    d, e = (u * w).sum(-1), (v * w).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        def proj(num, den):
            return np.where(den > 0, np.clip(num / np.where(den > 0, den, 1.0), 0.0, 1.0), 0.0)

        uv = _cross(u, v)
        det = (uv * uv).sum(-1)
        ok = det > 0
        safe = np.where(ok, det, 1.0)
        s_in = np.clip((uv * _cross(v, w)).sum(-1) / safe, 0.0, 1.0)  # clipped: still feasible
        t_in = np.clip((uv * _cross(u, w)).sum(-1) / safe, 0.0, 1.0)
    zero, one = np.zeros_like(a), np.ones_like(a)
    cands = [(zero, zero), (zero, one), (one, zero), (one, one),
             (zero, proj(e, c)), (one, proj(e + b, c)),
             (proj(-d, a), zero), (proj(b - d, a), one),
             (np.where(ok, s_in, 0.0), np.where(ok, t_in, 0.0))]
    S = np.stack([s for s, _ in cands])
    T = np.stack([t for _, t in cands])
    D = np.linalg.norm(w[None] + S[..., None] * u[None] - T[..., None] * v[None], axis=-1)
    k = np.argmin(D, axis=0)
    idx = np.arange(D.shape[1])
    return D[k, idx], S[k, idx], T[k, idx]


def rod_ends(Q: np.ndarray, parents, rods) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(parents)
    rods = np.asarray(rods, dtype=np.int64)
    return Q[p[rods + 1]], Q[rods + 1]


def ref_clearances(Q, parents, r, pairs=None) -> np.ndarray:
    pairs = brute_pairs(parents) if pairs is None else np.asarray(pairs).reshape(-1, 2)
    if len(pairs) == 0:
        return np.zeros(0)
    P0, P1 = rod_ends(Q, parents, pairs[:, 0])
    R0, R1 = rod_ends(Q, parents, pairs[:, 1])
    return ref_closest(P0, P1, R0, R1)[0] - 2 * r


def ref_obstacle_clearances(Q, parents, r, spheres, floor) -> np.ndarray:
    """(ne, c): point-to-segment by the clamped projection, minus the sphere's and the rod's
    radius; the floor: the lower end's height above it, minus the rod's radius."""
    ne = len(parents) - 1
    A, B = rod_ends(Q, parents, np.arange(ne))
    cols = []
    for row in np.asarray(spheres, dtype=float).reshape(-1, Q.shape[1] + 1):
        centre, rad = row[:-1], row[-1]
        u = B - A
        uu = (u * u).sum(-1)
        t = np.where(uu > 0, np.clip(((centre - A) * u).sum(-1) / np.where(uu > 0, uu, 1), 0, 1),
                     0.0)
        cols.append(np.linalg.norm(A + t[:, None] * u - centre, axis=-1) - rad - r)
    if floor is not None:
        cols.append(np.minimum(A[:, -1], B[:, -1]) - floor - r)
    return np.stack(cols, axis=1) if cols else np.zeros((ne, 0))


def chain(n_rods: int) -> list[int]:
    return [-1, *range(n_rods)]


def two_rods(p0, p1, q0, q1) -> tuple[np.ndarray, list[int]]:
    """A 3-rod chain whose rods 0 and 2 (the only counted pair) are p0-p1 and q0-q1."""
    return np.array([p0, p1, q0, q1], dtype=float), chain(3)


def random_rotation(rng: np.random.Generator, d: int) -> np.ndarray:
    M, R = np.linalg.qr(rng.normal(size=(d, d)))
    return M * np.sign(np.diag(R))


# -- the references themselves ---------------------------------------------------------------
def test_references_agree_with_a_dense_grid_and_each_other():
    """The exact and float references agree, and no grid point of [0, 1]^2 beats them."""
    rng = np.random.default_rng(1)
    g = np.linspace(0.0, 1.0, 401)
    for d in (2, 3):
        for _ in range(15):
            p0, p1, q0, q1 = rng.normal(size=(4, d))
            exact, s, t = exact_segment_distance(p0, p1, q0, q1)
            approx = ref_closest(*(x[None] for x in (p0, p1, q0, q1)))[0][0]
            assert abs(exact - approx) < 1e-12
            pts = p0 + g[:, None] * (p1 - p0)
            qts = q0 + g[:, None] * (q1 - q0)
            grid = np.linalg.norm(pts[:, None] - qts[None], axis=-1).min()
            assert exact <= grid + 1e-12
            assert grid - exact < 2e-2 * np.linalg.norm(p1 - p0 + q1 - q0) + 1e-12
            ps = p0 + float(s) * (p1 - p0)
            qt = q0 + float(t) * (q1 - q0)
            assert abs(np.linalg.norm(ps - qt) - exact) < 1e-12


# -- hand-made configurations ----------------------------------------------------------------
def _cases() -> dict[str, tuple[list, list, list, list, float]]:
    """name -> (p0, p1, q0, q1, expected distance) in the plane (z = 0 lifts them to 3D)."""
    cases = {
        "crossing X": ([-1, 0], [1, 0], [0, -1], [0, 1], 0.0),
        "parallel overlapping": ([0, 0], [2, 0], [1, 0.3], [3, 0.3], 0.3),
        "parallel, no overlap": ([0, 0], [1, 0], [2, 0.4], [3, 0.4], math.hypot(1.0, 0.4)),
        "antiparallel overlapping": ([0, 0], [2, 0], [3, 0.25], [1, 0.25], 0.25),
        "parallel end to end": ([0, 0], [1, 0], [1, 0.1], [2, 0.1], 0.1),
        "collinear overlapping": ([0, 0], [2, 0], [1, 0], [3, 0], 0.0),
        "collinear, one inside the other": ([0, 0], [4, 0], [1, 0], [2, 0], 0.0),
        "collinear with a gap": ([0, 0], [1, 0], [1.5, 0], [3, 0], 0.5),
        "collinear touching at an end": ([0, 0], [1, 0], [1, 0], [2, 0], 0.0),
        "T junction": ([-1, 0], [1, 0], [0.3, 0], [0.3, 2], 0.0),
        "T with a gap": ([-1, 0], [1, 0], [0.3, 0.2], [0.3, 2], 0.2),
        "end to interior, oblique": ([0, 0], [2, 0], [1, 0.5], [3, 2.5], 0.5),
        "corner to corner": ([0, 0], [1, 1], [2, 1], [3, 0], 1.0),
        "identical": ([0, 0], [1, 0.5], [0, 0], [1, 0.5], 0.0),
        "reversed identical": ([0, 0], [1, 0.5], [1, 0.5], [0, 0], 0.0),
        "zero-length rod on the other": ([0, 0], [2, 0], [1, 0], [1, 0], 0.0),
        "zero-length rod off it": ([0, 0], [2, 0], [1, 0.7], [1, 0.7], 0.7),
        "both zero-length": ([0, 0], [0, 0], [0.3, 0.4], [0.3, 0.4], 0.5),
    }
    for k in range(2, 13):  # nearly parallel: crossing, and apart by 0.05 at the crossing
        th = 10.0**-k
        c, s = math.cos(th), math.sin(th)
        cases[f"nearly parallel crossing 1e-{k}"] = ([-0.5, 0], [0.7, 0], [-0.4 * c, -0.4 * s],
                                                     [0.6 * c, 0.6 * s], 0.0)
        cases[f"nearly parallel, 0.05 apart, 1e-{k}"] = (
            [-0.5, 0.05], [0.7, 0.05], [-0.4 * c, -0.4 * s], [0.6 * c, 0.6 * s], None)
    return cases


CASES = _cases()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("name", list(CASES))
def test_special_configurations(name, dim):
    """Parallel, crossing, touching, collinear, zero-length and nearly parallel rods, as built and
    rotated and moved at random: clearance = the exact distance - 2 r, to 1e-9 m."""
    p0, p1, q0, q1, expected = CASES[name]
    pts = np.array([p0, p1, q0, q1], dtype=float)
    if dim == 3:
        pts = np.hstack([pts, np.zeros((4, 1))])
    rng = np.random.default_rng(zlib.crc32(f"{name}/{dim}".encode()))
    r = 0.05
    for trial in range(3):
        X = pts if trial == 0 else pts @ random_rotation(rng, dim).T + rng.uniform(-5, 5, dim)
        exact = exact_segment_distance(*X)[0]
        if trial == 0 and expected is not None:
            assert exact == pytest.approx(expected, abs=1e-15)  # the case is what it says
        Q, parents = two_rods(*X)
        h = geometry.clearances(Q, parents, r)
        assert h.shape == (1,)
        assert abs(h[0] - (exact - 2 * r)) <= TOL, (name, trial, h[0] + 2 * r, exact)
        # and with the rods' ends swapped (the pair seen from the other rod)
        Q2, _ = two_rods(X[3], X[2], X[1], X[0])
        assert abs(geometry.clearances(Q2, parents, r)[0] - (exact - 2 * r)) <= TOL


def test_touching_rods_have_zero_clearance():
    """Parallel rods exactly 2 r apart, and crossing rods of radius 0, touch: h = 0 (to 1e-15)."""
    Q, parents = two_rods([0, 0], [1, 0], [0.25, 0.5], [1.5, 0.5])
    assert abs(geometry.clearances(Q, parents, 0.25)[0]) < 1e-15
    Q, parents = two_rods([0, 0, 0], [1, 1, 1], [1, 0, 0], [0, 1, 1])
    assert abs(geometry.clearances(Q, parents, 0.0)[0]) < 1e-15


# -- random states ---------------------------------------------------------------------------
@st.composite
def tree_states(draw, max_rods=12, dims=(2, 3)):
    """(parents, Q, rod_radius, rng): a random tree (parents[i] < i) with random node positions,
    spread (few contacts) or crowded (many crossing rods)."""
    n_rods = draw(st.integers(1, max_rods))
    parents = [-1] + [draw(st.integers(0, i - 1)) for i in range(1, n_rods + 1)]
    dim = draw(st.sampled_from(dims))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = draw(st.sampled_from([0.3, 1.0, 5.0]))
    Q = rng.normal(scale=scale, size=(n_rods + 1, dim))
    r = draw(st.sampled_from([0.0, 0.01, 0.1]))
    return parents, Q, r, rng


@SETTINGS
@given(parents=st.integers(1, 30).flatmap(
    lambda n: st.tuples(*[st.integers(0, i - 1) for i in range(1, n + 1)])))
def test_collision_pairs_are_the_pairs_sharing_no_node(parents):
    parents = [-1, *parents]
    got = geometry.collision_pairs(parents)
    want = brute_pairs(parents)
    assert got.dtype == np.int64 and got.shape == want.shape
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(geometry.collision_pairs(np.array(parents)), want)


def test_collision_pairs_of_small_trees():
    """A star has none (every rod holds the root), a 3-chain one, a 4-chain three."""
    assert geometry.collision_pairs([-1, 0, 0, 0, 0]).shape == (0, 2)
    assert geometry.collision_pairs([-1, 0]).shape == (0, 2)
    assert geometry.collision_pairs(chain(3)).tolist() == [[0, 2]]
    assert geometry.collision_pairs(chain(4)).tolist() == [[0, 2], [0, 3], [1, 3]]


@SETTINGS
@given(tree_states())
def test_clearances_equal_the_brute_force(state):
    parents, Q, r, rng = state
    want = ref_clearances(Q, parents, r)
    got = geometry.clearances(Q, parents, r)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
    pairs = geometry.collision_pairs(parents)
    if len(pairs):  # a subset of the pairs, in a shuffled order
        sub = pairs[rng.permutation(len(pairs))[: max(1, len(pairs) // 2)]]
        np.testing.assert_allclose(geometry.clearances(Q, parents, r, sub),
                                   ref_clearances(Q, parents, r, sub), rtol=0, atol=TOL)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tree_states(max_rods=6))
def test_clearances_equal_the_exact_distance(state):
    """A few random states against the rational reference, which does not round."""
    parents, Q, r, _ = state
    pairs = brute_pairs(parents)
    got = geometry.clearances(Q, parents, r)
    for (j1, j2), h in zip(pairs, got, strict=True):
        ends = [Q[parents[j1 + 1]], Q[j1 + 1], Q[parents[j2 + 1]], Q[j2 + 1]]
        assert abs(h - (exact_segment_distance(*ends)[0] - 2 * r)) <= TOL


def _analytic_gradient(Q, parents, j1, j2):
    """d|P(s*) - R(t*)| / dQ from the reference's unique closest points (Danskin's theorem)."""
    ends = [parents[j1 + 1], j1 + 1, parents[j2 + 1], j2 + 1]
    dist, s, t = ref_closest(*(Q[i][None] for i in ends))
    s, t = s[0], t[0]
    n = (Q[ends[0]] + s * (Q[ends[1]] - Q[ends[0]]) - Q[ends[2]] - t * (Q[ends[3]] - Q[ends[2]]))
    n /= dist[0]
    G = np.zeros_like(Q)
    for i, wgt in zip(ends, (1 - s, s, -(1 - t), -t), strict=True):
        G[i] += wgt * n
    return G


def _unique_closest_points(Q, parents, j1, j2) -> bool:
    """Apart and far from parallel: the minimiser (s*, t*) is unique and the distance smooth."""
    P0, P1 = Q[parents[j1 + 1]], Q[j1 + 1]
    R0, R1 = Q[parents[j2 + 1]], Q[j2 + 1]
    u, v = P1 - P0, R1 - R0
    lu, lv = np.linalg.norm(u), np.linalg.norm(v)
    if lu < 0.05 or lv < 0.05:
        return False
    sin = np.linalg.norm(_cross(u[None], v[None])) / (lu * lv)
    return sin > 0.05 and ref_closest(P0[None], P1[None], R0[None], R1[None])[0][0] > 0.05


@SETTINGS
@given(tree_states(max_rods=8))
def test_clearance_gradients_against_finite_differences(state):
    parents, Q, r, _ = state
    h, G = geometry.clearance_gradients(Q, parents, r)
    pairs = geometry.collision_pairs(parents)
    n, d = Q.shape
    assert G.shape == (len(pairs), n, d)
    np.testing.assert_allclose(h, ref_clearances(Q, parents, r), rtol=0, atol=TOL)
    eps = 1e-6
    for k, (j1, j2) in enumerate(pairs):
        ends = {parents[j1 + 1], j1 + 1, parents[j2 + 1], j2 + 1}
        others = [i for i in range(n) if i not in ends]
        assert np.all(G[k, others] == 0.0), "the gradient lives on the pair's four end nodes"
        if not _unique_closest_points(Q, parents, j1, j2):
            continue
        np.testing.assert_allclose(G[k], _analytic_gradient(Q, parents, j1, j2), atol=1e-9)
        fd = np.zeros_like(Q)
        for i in ends:
            for c in range(d):
                Qp, Qm = Q.copy(), Q.copy()
                Qp[i, c] += eps
                Qm[i, c] -= eps
                hp = ref_clearances(Qp, parents, r, [[j1, j2]])[0]
                hm = ref_clearances(Qm, parents, r, [[j1, j2]])[0]
                fd[i, c] = (hp - hm) / (2 * eps)
        np.testing.assert_allclose(G[k], fd, atol=1e-5)


# -- obstacles -------------------------------------------------------------------------------
@st.composite
def obstacle_states(draw):
    parents, Q, r, rng = draw(tree_states(max_rods=8))
    d = Q.shape[1]
    m = draw(st.integers(0, 3))
    spheres = np.hstack([rng.normal(scale=1.5, size=(m, d)), rng.uniform(0.0, 0.8, (m, 1))])
    floor = draw(st.one_of(st.none(), st.floats(-3.0, 0.5)))
    return parents, Q, r, spheres, floor


@SETTINGS
@given(obstacle_states())
def test_obstacle_clearances_and_gradients(state):
    parents, Q, r, spheres, floor = state
    n, d = Q.shape
    obst = geometry.Obstacles(spheres, floor)
    want = ref_obstacle_clearances(Q, parents, r, spheres, floor)
    got = geometry.obstacle_clearances(Q, parents, r, obst)
    assert got.shape == want.shape == (n - 1, len(spheres) + (floor is not None))
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
    h, G = geometry.obstacle_gradients(Q, parents, r, obst)
    np.testing.assert_allclose(h, want, rtol=0, atol=TOL)
    assert G.shape == (*want.shape, n, d)
    eps = 1e-6
    for j in range(n - 1):
        ends = [parents[j + 1], j + 1]
        others = [i for i in range(n) if i not in ends]
        assert np.all(G[j][:, others] == 0.0)
        A, B = Q[ends[0]], Q[ends[1]]
        for o in range(want.shape[1]):
            if o < len(spheres):  # smooth where the rod is well clear of the centre
                c = spheres[o, :d]
                u = B - A
                if np.linalg.norm(u) < 0.05:
                    continue
                t = np.clip((c - A) @ u / (u @ u), 0, 1)
                if np.linalg.norm(A + t * u - c) < 0.05:
                    continue
            elif abs(A[-1] - B[-1]) < 1e-3:  # the floor: the lower end must be unique
                continue
            fd = np.zeros((n, d))
            for i in ends:
                for k in range(d):
                    Qp, Qm = Q.copy(), Q.copy()
                    Qp[i, k] += eps
                    Qm[i, k] -= eps
                    fd[i, k] = (ref_obstacle_clearances(Qp, parents, r, spheres, floor)[j, o]
                                - ref_obstacle_clearances(Qm, parents, r, spheres, floor)[j, o]
                                ) / (2 * eps)
            np.testing.assert_allclose(G[j, o], fd, atol=1e-5)


def test_obstacles_by_hand():
    """A rod through a disc, beside it, and ends on and under the floor; 2D and 3D."""
    Q = np.array([[0.0, 1.0], [2.0, 1.0]])
    obst = geometry.Obstacles(np.array([[1.0, 1.0, 0.5], [1.0, 3.0, 0.5], [-1.0, 1.0, 0.5]]), 0.2)
    h = geometry.obstacle_clearances(Q, [-1, 0], 0.1, obst)
    np.testing.assert_allclose(h, [[-0.6, 1.4, 0.4, 0.7]], atol=1e-15)
    Q3 = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, -0.5]])
    obst3 = geometry.Obstacles(np.array([[1.0, 0.0, 3.0, 0.5]]), -1.0)
    h3 = geometry.obstacle_clearances(Q3, [-1, 0], 0.1, obst3)
    want = ref_obstacle_clearances(Q3, [-1, 0], 0.1, obst3.spheres, -1.0)
    np.testing.assert_allclose(h3, want, atol=1e-15)
    assert h3[0, -1] == pytest.approx(-0.5 + 1.0 - 0.1, abs=1e-15)


def test_make_obstacles():
    o = geometry.make_obstacles({"spheres": [[1.0, 2.0, 0.5]], "floor": -1.0}, 2)
    assert isinstance(o, geometry.Obstacles)
    np.testing.assert_array_equal(o.spheres, [[1.0, 2.0, 0.5]])
    assert o.spheres.dtype == np.float64 and o.floor == -1.0
    none = geometry.make_obstacles(None, 3)
    assert none.spheres.shape == (0, 4) and none.floor is None
    floor_only = geometry.make_obstacles({"floor": 0.0}, 3)
    assert floor_only.spheres.shape == (0, 4) and floor_only.floor == 0.0


# -- constraints and min_clearance -----------------------------------------------------------
@SETTINGS
@given(obstacle_states(), st.sampled_from([-0.5, 0.0, 0.3, 1.0, np.inf]))
def test_constraints_are_the_clearances_within_the_margin(state, margin):
    parents, Q, r, spheres, floor = state
    obst = geometry.Obstacles(spheres, floor)
    h, G, who = geometry.constraints(Q, parents, r, obst, margin)
    n, d = Q.shape
    assert h.shape == (len(who),) and G.shape == (len(who), n, d) and who.shape == (len(who), 2)
    hp, Gp = geometry.clearance_gradients(Q, parents, r)
    ho, Go = geometry.obstacle_gradients(Q, parents, r, obst)
    pairs = geometry.collision_pairs(parents)
    want = {(int(a), int(b)): (hp[k], Gp[k]) for k, (a, b) in enumerate(pairs) if hp[k] <= margin}
    for j in range(n - 1):
        for o in range(ho.shape[1]):
            if ho[j, o] <= margin:
                want[(j, -1 - o)] = (ho[j, o], Go[j, o])
    got = {(int(a), int(b)): (h[k], G[k]) for k, (a, b) in enumerate(who)}
    assert len(got) == len(who), "no row twice"
    assert set(got) == set(want)
    for key, (hk, Gk) in got.items():
        assert hk == want[key][0]
        np.testing.assert_array_equal(Gk, want[key][1])
    assert np.all(h <= margin)
    np.testing.assert_allclose(
        [hk for hk, _ in got.values()],
        [ref_clearances(Q, parents, r, [k])[0] if k[1] >= 0 else
         ref_obstacle_clearances(Q, parents, r, spheres, floor)[k[0], -1 - k[1]] for k in got],
        atol=TOL)


def _all_clearances(Q, parents, r, spheres, floor) -> np.ndarray:
    return np.concatenate([ref_clearances(Q, parents, r).ravel(),
                           ref_obstacle_clearances(Q, parents, r, spheres, floor).ravel()])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(5, 300), st.sampled_from([2, 3]), st.integers(0, 2**32 - 1),
       st.sampled_from(["crowded", "spread", "tree"]), st.booleans())
def test_min_clearance_is_the_min_of_all(n_rods, dim, seed, layout, with_obstacles):
    """The broad phase is exact: min_clearance = the min over every pair (and obstacle), and its
    contacts the number of negative clearances, on random trees of 5 to 300 rods: crowded (rods
    crossing everywhere), spread (most pairs far apart) and laid out as the scenarios' random
    trees at their random starts (rods of length about 1 at random angles)."""
    from sar_gym import scenarios

    rng = np.random.default_rng(seed)
    if layout == "tree":
        sc = scenarios.random_tree(n_rods, seed % 1000, dim=dim)
        parents, Q = list(sc.system.tree.parents), np.array(sc.Q0, dtype=float)
    else:
        parents = [-1] + [int(rng.integers(0, i)) for i in range(1, n_rods + 1)]
        size = np.sqrt(n_rods) if layout == "crowded" else 10.0 * n_rods
        Q = rng.uniform(-size, size, (n_rods + 1, dim))
    r = float(rng.uniform(0.0, 0.1))
    spheres, floor = np.zeros((0, dim + 1)), None
    if with_obstacles:
        spheres = np.hstack([rng.normal(size=(3, dim)), rng.uniform(0.1, 1.0, (3, 1))])
        floor = float(Q[:, -1].min() + rng.uniform(-1.0, 1.0))
    obst = geometry.Obstacles(spheres, floor)
    h, contacts = geometry.min_clearance(Q, parents, r, obst)
    want = _all_clearances(Q, parents, r, spheres, floor)
    assert abs(h - want.min()) <= TOL
    # the module's own all-pairs figures: the broad phase prunes, it does not approximate
    own = np.concatenate([geometry.clearances(Q, parents, r),
                          geometry.obstacle_clearances(Q, parents, r, obst).ravel()])
    assert h == own.min()
    assert contacts == int(np.sum(own < 0)) == int(np.sum(want < -TOL))
    assert geometry.min_clearance(Q, parents, r, obst, broad_phase=False) == (h, contacts)


def test_min_clearance_with_nothing_to_collide_is_inf():
    """A star (every rod holds the root) without obstacles: no clearance at all."""
    Q = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    assert geometry.min_clearance(Q, [-1, 0, 0, 0], 0.1) == (np.inf, 0)


@pytest.mark.parametrize("n", [8, 48, 400])
def test_min_clearance_of_a_tree_whose_rods_cross(n):
    """A straight chain of n - 2 rods along x and a branch from the root, up and then back down
    across rod 3: the broad phase must find that one crossing among all the pairs."""
    Q = np.zeros((n + 1, 2))
    Q[: n - 1, 0] = np.arange(n - 1)
    Q[n - 1], Q[n] = [0.0, 3.0], [7.0, -3.0]
    parents = [-1, *range(n - 2), 0, n - 1]
    h, contacts = geometry.min_clearance(Q, parents, 0.05)
    assert h == pytest.approx(-0.1, abs=TOL) and contacts == 1
    assert np.sum(ref_clearances(Q, parents, 0.05) < 0) == 1
    assert geometry.min_clearance(Q, parents, 0.05, broad_phase=False) == (h, contacts)


# -- bad input -------------------------------------------------------------------------------
def test_bad_input_raises_value_errors_naming_the_fault():
    Q, parents = two_rods([0, 0], [1, 0], [0, 1], [1, 1])
    no = geometry.Obstacles(np.zeros((0, 3)), None)
    for fn in (lambda r: geometry.clearances(Q, parents, r),
               lambda r: geometry.clearance_gradients(Q, parents, r),
               lambda r: geometry.obstacle_clearances(Q, parents, r, no),
               lambda r: geometry.constraints(Q, parents, r, no),
               lambda r: geometry.min_clearance(Q, parents, r, no)):
        with pytest.raises(ValueError, match=r"(?i)radius"):
            fn(-0.1)
        with pytest.raises(ValueError, match=r"(?i)radius"):
            fn(float("nan"))
    bad = Q.copy()
    bad[2, 1] = np.nan
    for fn in (lambda Q: geometry.clearances(Q, parents, 0.1),
               lambda Q: geometry.clearance_gradients(Q, parents, 0.1),
               lambda Q: geometry.obstacle_clearances(Q, parents, 0.1, no),
               lambda Q: geometry.constraints(Q, parents, 0.1, no),
               lambda Q: geometry.min_clearance(Q, parents, 0.1, no)):
        with pytest.raises(ValueError, match=r"(?i)nan|finite"):
            fn(bad)
        with pytest.raises(ValueError, match=r"(?i)shape|\bQ\b"):
            fn(Q[:3])  # 3 nodes for a 4-node tree
    for spec, word in [({"spheres": [[0.0, 0.0]]}, "sphere"),  # 2 columns in 2D: no radius
                       ({"spheres": [[0.0, 0.0, 0.0, 1.0]]}, "sphere"),  # a 3D sphere in 2D
                       ({"spheres": [[0.0, 0.0, -1.0]]}, "radius"),
                       ({"spheres": [[0.0, np.nan, 1.0]]}, "(?i)nan|finite"),
                       ({"floor": [0.0, 1.0]}, "floor"),
                       ({"floor": np.inf}, "floor"),
                       ({"spheres": [[0, 0, 1]], "pillars": []}, "pillars"),
                       ([[0.0, 0.0, 1.0]], "(?i)dict|mapping|spheres")]:
        with pytest.raises(ValueError, match=word):
            geometry.make_obstacles(spec, 2)
    with pytest.raises(ValueError, match=r"(?i)sphere"):
        geometry.obstacle_clearances(Q, parents, 0.1,
                                     geometry.Obstacles(np.zeros((1, 4)), None))
    with pytest.raises(ValueError, match=r"(?i)pair"):
        geometry.clearances(Q, parents, 0.1, np.array([[0, 5]]))


# -- the env ---------------------------------------------------------------------------------
COLLISION_KEYS = ("cost", "min_clearance", "collisions")


def _make(env_id="sar_gym/FiveLink-v0", **kwargs):
    import gymnasium as gym

    import sar_gym  # noqa: F401  (registers the ids)

    return gym.make(env_id, **kwargs)


def _env_reference(env) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pair clearances, obstacle clearances, parents) of the env's current state, brute force."""
    u = env.unwrapped
    Q = np.asarray(u.state.Q, dtype=float)
    parents = list(u.system.tree.parents)
    obst = u.obstacles
    return (ref_clearances(Q, parents, u.rod_radius),
            ref_obstacle_clearances(Q, parents, u.rod_radius, obst.spheres, obst.floor), parents)


@pytest.mark.parametrize("kwargs", [{}, {"collisions": "off"}])
def test_env_without_collisions_has_no_collision_info(kwargs):
    env = _make(**kwargs)
    _, info = env.reset(seed=0)
    assert not set(COLLISION_KEYS) & set(info)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert not set(COLLISION_KEYS) & set(info)
    assert env.unwrapped.collisions == "off"


def _check_info(env, info) -> tuple[float, int]:
    """The per-step invariants of the collision info at the env's state; (cost, collisions)."""
    u = env.unwrapped
    pairs, obst, _ = _env_reference(env)
    np.testing.assert_allclose(u.clearances(), pairs, rtol=0, atol=TOL)
    np.testing.assert_allclose(u.obstacle_clearances(), obst, rtol=0, atol=TOL)
    allh = np.concatenate([pairs, obst.ravel()])
    assert info["min_clearance"] <= allh.min() + TOL  # the period's min includes its end
    assert info["cost"] == float(info["min_clearance"] < 0)
    assert info["collisions"] == int(np.sum(allh < 0))
    return info["cost"], info["collisions"]


@pytest.mark.parametrize(("env_id", "kwargs"), [
    ("sar_gym/FiveLink-v0", {}),
    ("sar_gym/FiveLink3D-v0", {}),
    ("sar_gym/FiveLink-v0", {"rod_radius": 0.05,
                             "obstacles": {"spheres": [[0.6, 0.0, 0.1]], "floor": -1.0}}),
    ("sar_gym/RandomTree-v0", {"n_links": 6, "tree_seed": 1}),
    ("sar_gym/RandomTree3D-v0", {"n_links": 8}),
])
def test_env_collision_info_matches_the_brute_force(env_id, kwargs):
    """At every step, of random actions and of a subtree swung through another rod:
    clearances() and obstacle_clearances() are the brute force at the env's state; info's
    min_clearance is at most the end state's, cost is 1 exactly when it is negative, collisions
    counts the end state's contacts."""
    env = _make(env_id, collisions="cost", **kwargs)
    env.action_space.seed(0)
    u = env.unwrapped
    _, info = env.reset(seed=0)
    pairs, obst, parents = _env_reference(env)
    np.testing.assert_array_equal(u.collision_pairs, brute_pairs(parents))
    assert info["cost"] == 0.0 and info["collisions"] == 0  # starts are free
    assert info["min_clearance"] == pytest.approx(
        np.concatenate([pairs, obst.ravel()]).min(), abs=TOL)
    _check_info(env, info)
    for _ in range(30):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert set(COLLISION_KEYS) <= set(info)
        _check_info(env, info)
        if terminated or truncated:
            break
    env.reset(seed=1)
    u.set_state(*_swing_into_collision(env, speed=5.0)[:2])
    zero = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
    seen = np.array([_check_info(env, env.step(zero)[4]) for _ in range(12)])
    assert seen[:, 0].max() == 1.0 and seen[:, 1].max() > 0, "the swing made contact"


def _rotate(D: np.ndarray, axis: np.ndarray, alpha: float) -> np.ndarray:
    """Rows of D (k, 3) turned by alpha about the unit axis (Rodrigues' formula)."""
    return (D * np.cos(alpha) + np.cross(axis, D) * np.sin(alpha)
            + np.outer(D @ axis, axis) * (1 - np.cos(alpha)))


def _swing_into_collision(env, speed: float = 30.0
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A state of the env's tree, free, from which a subtree spins rigidly about its joint into
    another rod, and the first state of that swing in collision: (Q, Qdot, Q_hit), consistent
    with the rods' constraints (a rigid rotation keeps every rod's length). Found by sweeping
    the rotation angle against the brute-force clearances; ``speed`` in rad/s."""
    u = env.unwrapped
    Q0 = np.asarray(u.state.Q, dtype=float)
    parents = list(u.system.tree.parents)
    r, (n, d) = u.rod_radius, Q0.shape
    P0 = np.hstack([Q0, np.zeros((n, 3 - d))])  # in space; the plane is z = 0
    children = {i: [k for k in range(n) if parents[k] == i] for i in range(n)}
    axes = np.eye(3)[2:] if d == 2 else np.eye(3)
    for joint in range(1, n):  # the subtree below a non-root joint
        sub, stack = [], list(children[joint])
        while stack:
            k = stack.pop()
            sub.append(k)
            stack += children[k]
        for axis, sign in itertools.product(axes if sub else [], (1.0, -1.0)):
            prev = None
            for alpha in np.linspace(0.0, sign * 2 * np.pi, 361)[1:]:
                P = P0.copy()
                P[sub] = P0[joint] + _rotate(P0[sub] - P0[joint], axis, alpha)
                Q = P[:, :d]
                h = ref_clearances(Q, parents, r).min()
                if h < 0 and prev is not None:
                    Qdot = np.zeros_like(P)
                    Qdot[sub] = sign * speed * np.cross(axis, prev[sub] - prev[joint])
                    return prev[:, :d].copy(), Qdot[:, :d].copy(), Q
                prev = P if h > 0.02 else prev
    raise AssertionError("no rigid swing of a subtree reaches another rod")


def test_terminate_ends_the_episode_on_a_collision():
    """Spin FiveLink's wings about their joint into the body: "terminate" ends the episode with
    termination_reason "collision"; "cost" goes on, with cost 1 in that step."""
    ends = {}
    for mode in ("terminate", "cost"):
        env = _make(collisions=mode)
        env.reset(seed=0)
        Q, Qdot, _ = _swing_into_collision(env)
        env.unwrapped.set_state(Q, Qdot)
        zero = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
        for k in range(25):  # noqa: B007  (k: the step it ended on)
            _, _, terminated, truncated, info = env.step(zero)
            if info["cost"] or terminated or truncated:
                break
        ends[mode] = (k, terminated, info)
    k, terminated, info = ends["terminate"]
    assert terminated and info["termination_reason"] == "collision"
    assert info["cost"] == 1.0 and info["min_clearance"] < 0
    kc, terminated_c, info_c = ends["cost"]
    assert kc == k and not terminated_c and info_c["cost"] == 1.0
    assert "termination_reason" not in info_c


def test_env_bad_collision_arguments():
    with pytest.raises(ValueError, match="collisions"):
        _make(collisions="bogus")
    with pytest.raises(ValueError, match="rod_radius"):
        _make(collisions="cost", rod_radius=-0.01)
    with pytest.raises(ValueError, match="spheres"):
        _make(collisions="cost", obstacles={"spheres": [[0.0, 1.0]]})
    env = _make(collisions="cost")
    env.reset(seed=0)
    Q_hit = _swing_into_collision(env)[2]
    with pytest.raises(ValueError, match="collision"):  # a start already in collision
        env.unwrapped.set_state(Q_hit, np.zeros_like(Q_hit))
    _make(collisions="off").unwrapped.set_state(Q_hit, np.zeros_like(Q_hit))  # fine when off
