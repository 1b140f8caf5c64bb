"""What collision checking (issue 20) costs: the env step with ``collisions="cost"`` against the
same env with ``collisions="off"``, and the broad phase of :func:`sar_gym.geometry.min_clearance`.

* ``collisions.FiveLink-v0``: ``sar_gym/FiveLink-v0`` stepped with ``collisions="cost"`` (every
  counted rod pair's clearance after every RK4 substep, the info keys ``cost``,
  ``min_clearance``, ``collisions``) vs ``collisions="off"``: sar_gym = µs per step with
  collisions, peer = without, ratio = with / without, target <= 1.2 (adds at most 20%);
* ``collisions.RandomTree-v0.n1000``: the same on ``sar_gym/RandomTree-v0`` with
  ``n_links=1000`` (about 5e5 counted pairs, through the sweep-and-prune broad phase): target
  <= 1.5. A random 1000-rod tree's start has crossing rods, which the env refuses at any radius
  > 0 (a state must start free); the row then runs at ``rod_radius=0.0`` (rods that cross touch
  with clearance 0, not < 0) and says so in its label and ``details``;
* ``collisions.Chain-v0.n1000``: the same on ``sar_gym/Chain-v0`` with ``n_links=1000``
  (a sparse 1000-rod robot whose rods do not cross: what the broad phase is for), target <= 1.5.
  The random tree above is a hairball (depth about log n, so 1000 rods of 0.1-0.3 m within
  about a metre, each crossing dozens of others): its every scan has tens of thousands of
  overlapping boxes, and it stays the harder row;
* ``collisions.min_clearance.<2d|3d>``: one call of ``geometry.min_clearance`` at the start of
  a 1000-rod random tree (the task's default radius), the broad phase (sweep and prune) vs every
  pair (``broad_phase=False``): sar_gym = broad-phase µs, peer = all-pairs µs, ratio = broad /
  all pairs; no target;
* ``collisions.min_clearance.agreement``: a correctness row: the largest difference between the
  two (smallest clearance, and contacts) over 2D and 3D trees of 30 to 1000 rods; target 0.

Both envs of a row step the same pre-sampled actions (:class:`benchmarks.env_step.Stepper`), their
windows alternating (:func:`benchmarks.harness.interleave`); the figures are the best window's µs
per step with the resets taken out (every window and the medians are in ``details``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks.env_step import Stepper, _summary
from benchmarks.harness import Row, Target, attempt, interleave, spread, timings

SIZES = {True: {"five": (2000, 5, 300), "tree": (20, 3, 5), "calls": 3, "agree": (30, 300)},
         False: {"five": (5000, 7, 1000), "tree": (100, 5, 20), "calls": 10,
                 "agree": (30, 100, 300, 1000)}}
N_TREE = 1000  # rods of the large tree
TARGETS = {"five": 1.2, "tree": 1.5}  # with / without collisions


def run(quick: bool) -> list[Row]:
    """The rows described in the module docstring (a part that crashes leaves the others)."""
    size = SIZES[quick]
    return (attempt("collisions.FiveLink-v0", lambda: [_overhead(
                "collisions.FiveLink-v0", "sar_gym/FiveLink-v0", {}, size["five"],
                TARGETS["five"])])
            + attempt(f"collisions.RandomTree-v0.n{N_TREE}", lambda: [_overhead(
                f"collisions.RandomTree-v0.n{N_TREE}", "sar_gym/RandomTree-v0",
                {"n_links": N_TREE}, size["tree"], TARGETS["tree"])])
            + attempt(f"collisions.Chain-v0.n{N_TREE}", lambda: [_overhead(
                f"collisions.Chain-v0.n{N_TREE}", "sar_gym/Chain-v0",
                {"n_links": N_TREE}, size["tree"], TARGETS["tree"])])
            + attempt("collisions.min_clearance", lambda: _broad_phase(size["calls"]))
            + attempt("collisions.min_clearance.agreement",
                      lambda: [_agreement(size["agree"])]))


def _overhead(key: str, env_id: str, kwargs: dict[str, Any], size: tuple[int, int, int],
              target: float) -> Row:
    """µs per step with collisions="cost" vs "off", same actions, windows alternating."""
    steps, repeat, warmup = size
    note, cost_kwargs = "", {**kwargs, "collisions": "cost"}
    try:
        cost = Stepper(env_id, steps, warmup, **cost_kwargs)
    except ValueError as e:  # the task's own start is in collision at the default radius
        if "collision" not in str(e):
            raise
        note = f"rod_radius=0 (the start is in collision at the default radius: {e})"
        cost_kwargs["rod_radius"] = 0.0
        cost = Stepper(env_id, steps, warmup, **cost_kwargs)
    off = Stepper(env_id, steps, warmup, **kwargs, collisions="off")
    windows = interleave([cost.window, off.window], repeat)
    details = {"cost": _summary(windows[0], cost.env), "off": _summary(windows[1], off.env),
               "steps": steps, "kwargs": cost_kwargs,
               "rod_radius": float(cost.env.unwrapped.rod_radius),
               "pairs": len(cost.env.unwrapped.collision_pairs), "note": note}
    with_us = details["cost"]["us_per_step"]["best"]
    without_us = details["off"]["us_per_step"]["best"]
    name = env_id.split("/")[1] + (f", {kwargs['n_links']} rods" if "n_links" in kwargs else "")
    label = f"`{name}` step, collisions=\"cost\" vs \"off\"" + (", rod_radius=0" if note else "")
    for s in (cost, off):
        s.env.close()
    return Row(key, label, "us", with_us, without_us, with_us / without_us, "cost/off",
               Target("ratio", "<=", target), details=details)


def _tree(n_rods: int, dim: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
    """(Q, parents, the task's default rod radius) at the start of a random tree."""
    from sar_gym import scenarios
    from sar_gym.envs.tasks import default_rod_radius

    sc = scenarios.random_tree(n_rods, seed, dim=dim)
    Q = np.ascontiguousarray(sc.Q0, dtype=float)
    return Q, np.asarray(sc.system.tree.parents, dtype=np.int64), default_rod_radius(sc)


def _broad_phase(calls: int) -> list[Row]:
    from sar_gym import geometry

    rows = []
    for dim in (2, 3):
        Q, parents, r = _tree(N_TREE, dim)
        obst = geometry.make_obstacles(None, dim)
        fast = timings(lambda Q=Q, p=parents, r=r, o=obst:
                       geometry.min_clearance(Q, p, r, o), calls, 1)
        slow = timings(lambda Q=Q, p=parents, r=r, o=obst:
                       geometry.min_clearance(Q, p, r, o, broad_phase=False), calls, 1)
        f, s = spread(fast[0], 1e6), spread(slow[0], 1e6)
        rows.append(Row(
            f"collisions.min_clearance.{dim}d",
            f"`min_clearance`, {N_TREE}-rod {dim}D tree: broad phase vs all pairs", "us",
            f["best"], s["best"], f["best"] / s["best"], "broad/all pairs",
            details={"broad_phase_us": f, "all_pairs_us": s, "rod_radius": r,
                     "pairs": len(geometry.collision_pairs(parents)),
                     "min_clearance": fast[1][0], "contacts": fast[1][1]}))
    return rows


def _agreement(sizes: tuple[int, ...]) -> Row:
    """The largest |broad - all pairs| of the smallest clearance (m) and of the contact count."""
    from sar_gym import geometry

    worst, worst_contacts, cases = 0.0, 0, []
    for n in sizes:
        for dim in (2, 3):
            for seed in (0, 1):
                Q, parents, r = _tree(n, dim, seed)
                a = geometry.min_clearance(Q, parents, r)
                b = geometry.min_clearance(Q, parents, r, broad_phase=False)
                worst = max(worst, abs(a[0] - b[0]))
                worst_contacts = max(worst_contacts, abs(a[1] - b[1]))
                cases.append({"n": n, "dim": dim, "seed": seed, "broad": a, "all_pairs": b})
    return Row("collisions.min_clearance.agreement",
               "broad phase = all pairs (max |difference|: min_clearance in m, contacts)", "",
               max(worst, worst_contacts), target=Target("sar_gym", "<=", 0.0), correctness=True,
               details={"max_abs_min_clearance": worst, "max_abs_contacts": worst_contacts,
                        "cases": cases})


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.collisions [--quick] [--repeat K] [--out FILE.json]``."""
    from benchmarks import harness

    return harness.module_main("benchmarks.collisions", "collisions", "results/collisions.json",
                               __doc__.split("\n\n")[0], "shorter windows", argv)


if __name__ == "__main__":
    import sys

    sys.exit(main())
