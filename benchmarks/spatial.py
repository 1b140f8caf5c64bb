"""``env.step`` in space against the same tree in the plane: the cost of the third dimension.

The same task, ``gym.make(id, dim=3)`` (the planar task in the vertical x-z plane) against
``gym.make(id)``, so both integrate the same tree with the same substeps and the same inputs:

* ``sar_gym/FiveLink-v0`` (5 rods: the kernel's dense Cholesky of J);
* ``sar_gym/Chain-v0`` with 50 rods (the O(n) tree elimination, with a 3×3 articulated inverse
  mass per node instead of a 2×2 one);

each in both action modes (in space the tangential inputs act on each rod's transported frame,
which the step carries along). Target: 3D / 2D <= 1.6. The timing is :mod:`benchmarks.env_step`'s
(the windows of the two envs alternate; µs per step, resets taken out, best window), with
:data:`SIZES` of its own: ``--quick`` windows of 1000 steps, not 2000.
``python -m benchmarks.spatial [--quick] [--repeat K] [--out FILE.json]`` runs it alone
(JSON to ``results/spatial_benchmark.json``); ``python -m benchmarks`` includes it.
"""

from __future__ import annotations

import sys
from typing import Any

from benchmarks import harness
from benchmarks.env_step import Stepper, _summary
from benchmarks.harness import Row, Target, interleave

TARGET = 1.6
# env_step's windows, but half as long in --quick (8 envs here: the quick suite's 60 s budget)
SIZES = {True: {"steps": 1000, "repeat": 5, "warmup": 300},
         False: {"steps": 5000, "repeat": 7, "warmup": 1000}}
CASES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("sar_gym/FiveLink-v0", {}),
    ("sar_gym/FiveLink-v0", {"action_mode": "projected"}),
    ("sar_gym/Chain-v0", {"n_links": 50}),
    ("sar_gym/Chain-v0", {"n_links": 50, "action_mode": "projected"}),
)


def run(quick: bool) -> list[Row]:
    """One row per case of :data:`CASES`: 3D over 2D µs per ``env.step``."""
    size = SIZES[quick]
    rows = []
    for env_id, kwargs in CASES:
        plane = Stepper(env_id, size["steps"], size["warmup"], **kwargs)
        space = Stepper(env_id, size["steps"], size["warmup"], dim=3, **kwargs)
        results = interleave([space.window, plane.window], size["repeat"])
        d3, d2 = _summary(results[0], space.env), _summary(results[1], plane.env)
        b3, b2 = d3["us_per_step"]["best"], d2["us_per_step"]["best"]
        name = env_id.split("/")[1]
        mode = kwargs.get("action_mode", "tangential")
        n = plane.env.unwrapped.sar_spec.n_edges
        rows.append(Row(
            f"spatial.{name}.{n}.{mode}", f"`{name}` ({n} rods, {mode}) step: 3D vs 2D", "us",
            b3, b2, b3 / b2, "3D/2D", Target("ratio", "<=", TARGET),
            details={"3d": d3, "2d": d2, "steps": size["steps"], "kwargs": kwargs}))
        space.env.close()
        plane.env.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    """Entry point; the exit status."""
    return harness.module_main("benchmarks.spatial", "spatial", "results/spatial_benchmark.json",
                               __doc__.split("\n\n")[0], "shorter windows", argv)


if __name__ == "__main__":
    sys.exit(main())
