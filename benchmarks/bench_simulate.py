"""Benchmark: ``sar_gym.simulate`` versus the authors' way of simulating the paper.

Usage::

    python benchmarks/bench_simulate.py [--repeat N] [--duration T] [--dt DT]

In one process this script

1. times ``sar_gym.simulate(sar_gym.scenarios.five_link(), 10.0, 0.01)`` (after
   one warm-up call, so numba compilation is excluded) against
   :func:`benchmarks.authors_method.simulate_authors` (a plain numpy
   right-hand side of Theorem 1, eq. (consensus), with lambda from eq. (Lambda)
   via a dense ``np.linalg.inv`` of ``J = L_e (Hadamard) Q_e Q_e^T``, integrated
   with DOP853 at ``rtol = atol = 1e-10``), reporting the best and median of
   ``N`` repeats, the speed ratio and the largest ``|Q_sar_gym - Q_authors|``
   over the run (target: ratio >= 40x with agreement <= 1e-6);
2. prints the edge errors ``|r_ej - r_ej,d|`` of the authors' method at
   ``t = 1, 3, 6 s`` for the five-link (Section V-B) and two-link (Section V-A)
   examples, plus the root height, and checks them against the reference table
   of an independent implementation (values quoted to 5 decimals).

Exit status is 0 when the reference table is reproduced and the two simulators
agree to ``--agree`` (default 1e-6); the speed ratio is reported but, being
machine dependent, does not affect the exit status.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

if __package__ in (None, ""):
    # Run as a script: make the repo root (``sar_gym``, ``benchmarks``) importable.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

sar_gym = importlib.import_module("sar_gym")
_authors = importlib.import_module("benchmarks.authors_method")
edge_errors: Callable[..., NDArray[np.float64]] = _authors.edge_errors
simulate_authors: Callable[..., tuple[Any, Any, Any]] = _authors.simulate_authors

FloatArray = NDArray[np.float64]

RATIO_TARGET = 40.0
REF_TIMES = (1.0, 3.0, 6.0)
# Reference edge errors |r_ej - r_ej,d| at t = 1, 3, 6 s (independent implementation).
REF_EDGE_ERRORS: dict[str, dict[int, tuple[float, float, float]]] = {
    "five_link": {
        1: (0.17336, 0.02245, 7.0e-05),
        2: (0.17336, 0.02245, 7.0e-05),
        3: (0.0, 0.0, 0.0),
        4: (0.17914, 0.02742, 0.00318),
        5: (0.17914, 0.02742, 0.00318),
    },
    "two_link": {
        1: (0.07259, 0.00823, 0.00028),
        2: (0.07259, 0.00823, 0.00028),
    },
}
# Reference root height y_1(t): (scenario, t) -> value.
REF_ROOT_Y: dict[tuple[str, float], float] = {
    ("five_link", 6.0): 0.78767,
    ("two_link", 1.0): 0.13267,
}
# The table is quoted to 5 decimals: accept half a unit in the last place (+ slack).
REF_TOL = 5.0e-6 + 1.0e-9


def _time_it(fn: Callable[[], Any], repeat: int) -> tuple[list[float], Any]:
    """Call ``fn`` ``repeat`` times; return the wall times (s) and the last result."""
    times: list[float] = []
    result: Any = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return times, result


def _index(t: FloatArray, tq: float) -> int:
    """Index of the sample at time ``tq`` on the grid ``t``."""
    k = int(np.argmin(np.abs(t - tq)))
    if abs(float(t[k]) - tq) > 1e-9:
        raise ValueError(f"t = {tq} is not a sample time")
    return k


def _yes(flag: bool) -> str:
    """``"yes"`` / ``"NO"`` for a pass/fail flag."""
    return "yes" if flag else "NO"


def bench_five_link(repeat: int, duration: float, dt: float, agree: float) -> bool:
    """Time sar_gym vs the authors' method on five_link; True if they agree."""
    five_link = sar_gym.scenarios.five_link
    # Warm-up: numba compilation (and any first-call caches) excluded from timing.
    sar_gym.simulate(five_link(), duration, dt)

    sg_times, traj = _time_it(
        lambda: sar_gym.simulate(five_link(), duration, dt), repeat
    )
    au_times, (t_au, Q_au, _) = _time_it(
        lambda: simulate_authors(five_link(), duration, dt), repeat
    )

    t_sg = np.asarray(traj.t)
    Q_sg = np.asarray(traj.Q)
    if Q_sg.shape != Q_au.shape or not np.allclose(t_sg, t_au, rtol=0.0, atol=1e-9):
        raise RuntimeError(f"grids differ: sar_gym {Q_sg.shape}, authors {Q_au.shape}")
    dq = float(np.max(np.abs(Q_sg - Q_au)))

    sg_best, au_best = min(sg_times), min(au_times)
    sg_med, au_med = statistics.median(sg_times), statistics.median(au_times)
    ratio_best, ratio_med = au_best / sg_best, au_med / sg_med
    ok_ratio = ratio_best >= RATIO_TARGET
    ok_agree = dq <= agree

    sg_name = "sar_gym.simulate (warm, numba compiled)"
    au_name = "authors (DOP853 1e-10 + dense inverse)"
    print(
        f"== simulate five_link {duration:g} s, dt = {dt:g}: {len(t_sg)} samples, ",
        end="",
    )
    print(f"{repeat} repeats ==")
    print(f"{'method':<42}{'best ms':>10}{'median ms':>12}")
    print(f"{sg_name:<42}{sg_best * 1e3:>10.2f}{sg_med * 1e3:>12.2f}")
    print(f"{au_name:<42}{au_best * 1e3:>10.2f}{au_med * 1e3:>12.2f}")
    print(f"speed ratio (authors / sar_gym): best {ratio_best:.1f} x, ", end="")
    print(
        f"median {ratio_med:.1f} x   [target >= {RATIO_TARGET:g} x: {_yes(ok_ratio)}]"
    )
    print(f"max |dQ| over the run: {dq:.3e}   [target <= {agree:g}: {_yes(ok_agree)}]")
    print(
        f"simulate five_link {duration:g} s: sar_gym {sg_best * 1e3:.2f} ms, "
        f"authors (DOP853 + dense inverse) {au_best * 1e3:.2f} ms, "
        f"ratio {ratio_best:.1f} x, max |dQ| {dq:.2e}"
    )
    return ok_agree


def reference_table(duration: float, dt: float) -> bool:
    """Print authors'-method edge errors at t = 1, 3, 6 s; True if the table matches.

    The last column is the largest difference, over the three sample times, between
    the authors' edge error and ``sar_gym.simulate(...).edge_error``.
    """
    all_ok = True
    print()
    print("== edge errors |r_ej - r_ej,d| of the authors' method vs reference table ==")
    head = "".join(f"{f't={tq:g} s':>21}" for tq in REF_TIMES)
    print(f"{'scenario':<10}{'edge':>7}{head}{'match':>10}{'|d sar_gym|':>13}")
    for name, refs in REF_EDGE_ERRORS.items():
        scenario = getattr(sar_gym.scenarios, name)
        t_end = max(duration, *REF_TIMES)
        t, Q, _ = simulate_authors(scenario(), t_end, dt)
        E = edge_errors(scenario(), t, Q)
        traj = sar_gym.simulate(scenario(), t_end, dt)
        E_sg = np.asarray(traj.edge_error)
        idx = [_index(t, tq) for tq in REF_TIMES]
        for edge, ref in refs.items():
            vals = [float(E[k, edge - 1]) for k in idx]
            ok = all(abs(v - r) <= REF_TOL for v, r in zip(vals, ref, strict=True))
            all_ok &= ok
            d_sg = max(
                abs(float(E_sg[k, edge - 1]) - v)
                for k, v in zip(idx, vals, strict=True)
            )
            cells = "".join(
                f"{v:>11.5f} ({r:<7.5g})" for v, r in zip(vals, ref, strict=True)
            )
            mark = "ok" if ok else "MISMATCH"
            print(f"{name:<10}{edge:>7}{cells}{mark:>10}{d_sg:>13.1e}")
        for (rname, tq), ref_y in REF_ROOT_Y.items():
            if rname != name:
                continue
            k = _index(t, tq)
            y = float(Q[k, 0, 1])
            ok = abs(y - ref_y) <= REF_TOL
            all_ok &= ok
            d_sg = abs(float(np.asarray(traj.Q)[k, 0, 1]) - y)
            mark = "ok" if ok else "MISMATCH"
            label = f"root y at t={tq:g} s:"
            row = f"{name:<10}{label:>28}{y:>11.5f} ({ref_y:<7.5g})"
            print(f"{row:<80}{mark:>10}{d_sg:>13.1e}")
    print("(authors' value to 5 decimals, reference in parentheses; match tolerance")
    print(" 5e-6 = half a unit in the 5th decimal, as the table is quoted)")
    print(f"reference table reproduced: {_yes(all_ok)}")
    return all_ok


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--repeat", type=int, default=5, help="timed repeats per method (default 5)"
    )
    parser.add_argument(
        "--duration", type=float, default=10.0, help="simulated time in s (default 10)"
    )
    parser.add_argument(
        "--dt",
        type=float,
        default=0.01,
        help="output sampling period in s (default 0.01)",
    )
    parser.add_argument(
        "--agree", type=float, default=1e-6, help="required max |dQ| (default 1e-6)"
    )
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")

    ok_agree = bench_five_link(args.repeat, args.duration, args.dt, args.agree)
    ok_ref = reference_table(args.duration, args.dt)
    return 0 if (ok_agree and ok_ref) else 1


if __name__ == "__main__":
    sys.exit(main())
