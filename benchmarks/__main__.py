"""``python -m benchmarks [--quick] [--repeat K] [--out FILE.json] [--ppo]``: every benchmark in one
process, JSON to ``--out`` (default ``results/benchmarks.json``) and one markdown table.

Runs :data:`SUITE` ``K`` times (default 1) and reports every run and the median of each figure,
on which the targets are judged. ``--quick`` (fewer repeats, shorter windows) has a target of its
own, the whole run under 60 s, and leaves out :data:`NOT_QUICK` (the fresh-process first step).
Exit status 1 when sar_gym and the authors' method disagree (or the authors' method misses
:mod:`sar_gym.reference`), 2 when a benchmark crashed, else 0: missed speed targets are
reported, not failed. ``--ppo`` adds :mod:`benchmarks.ppo_share` (slow).
"""

from __future__ import annotations

import argparse
import sys

from benchmarks import harness

SUITE = ("benchmarks.simulate", "benchmarks.env_step", "benchmarks.vector", "benchmarks.scale",
         "benchmarks.spatial", "benchmarks.floor", "benchmarks.collisions",
         "benchmarks.safety_filter", "benchmarks.joint_torques", "benchmarks.first_step")
# Left out of --quick: 18 fresh processes do not fit its 60 s (python -m benchmarks.first_step).
NOT_QUICK = ("benchmarks.first_step",)
QUICK_WALL_TARGET = 60.0  # seconds for one --quick run


def main(argv: list[str] | None = None) -> int:
    """Entry point; the exit status."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (under a minute)")
    parser.add_argument("--repeat", type=int, default=1, help="runs; the median is reported")
    parser.add_argument("--out", default="results/benchmarks.json", help="JSON file ('-': none)")
    parser.add_argument("--ppo", action="store_true", help="also PPO's time share in the env")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    suite = tuple(m for m in SUITE if not (args.quick and m in NOT_QUICK))
    suite += ("benchmarks.ppo_share",) if args.ppo else ()
    result = harness.run_suite(suite, args.quick, args.repeat, "benchmarks",
                               QUICK_WALL_TARGET if args.quick else None,
                               sys.argv[1:] if argv is None else argv)
    return harness.finish(result, None if args.out == "-" else args.out)


if __name__ == "__main__":
    sys.exit(main())
