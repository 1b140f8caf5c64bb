"""``sar_gym.simulate`` against the authors' way of simulating the paper.

Times ``sar_gym.simulate(five_link(), 10.0, 0.01)`` (warm: first-call costs excluded) against
:func:`benchmarks.authors_method.simulate_authors` (a numpy right-hand side of Theorem 1 with lambda
from a dense ``np.linalg.inv`` of J, integrated by scipy's DOP853 at ``rtol = atol = 1e-10``) and
checks both answers:

* ``simulate.five_link``: best ms per run of each; ratio = authors / sar_gym (target >= 50);
* ``simulate.agreement``: max |Q_sar_gym - Q_authors| over the whole run (must be <= 1e-6);
* ``simulate.reference``: the largest deviation of the authors' edge errors and root heights from
  :mod:`sar_gym.reference` (must be <= its quoted tolerance, half a unit in the 5th decimal), so
  the peer provably solves the paper's problem; sar_gym's own deviation is in ``details``.

The two correctness rows fail the exit status of ``python -m benchmarks``.
"""

from __future__ import annotations

import numpy as np

import sar_gym
from benchmarks.authors_method import edge_errors, simulate_authors
from benchmarks.harness import Row, Target, spread, timings
from sar_gym import reference

DURATION, DT = 10.0, 0.01
SPEED_TARGET = 50.0  # authors / sar_gym
AGREE = 1e-6  # max |Q_sar_gym - Q_authors|


def _deviation(name: str, t: np.ndarray, Q: np.ndarray, E: np.ndarray) -> float:
    """Largest |value - reference| of a run's edge errors E (T, n-1) and root heights."""
    k = {tq: round(tq / DT) for tq in reference.TIMES}
    if any(abs(t[i] - tq) > 1e-9 for tq, i in k.items()):
        raise ValueError(f"the grid misses a time of {reference.TIMES}")
    dev = max(abs(E[k[tq], j - 1] - v) for j, values in reference.EDGE_ERRORS[name].items()
              for tq, v in zip(reference.TIMES, values, strict=True))
    roots = [abs(Q[k[tq], 0, 1] - y) for (s, tq), y in reference.ROOT_Y.items() if s == name]
    return float(max(dev, *roots))


def run(quick: bool) -> list[Row]:
    """The three rows described in the module docstring."""
    repeat = 3 if quick else 5
    sc = sar_gym.scenarios.five_link
    ours, traj = timings(lambda: sar_gym.simulate(sc(), DURATION, DT), repeat)
    theirs, (t, Q, _) = timings(lambda: simulate_authors(sc(), DURATION, DT), repeat, warmup=0)
    if np.asarray(traj.Q).shape != Q.shape:
        raise RuntimeError(f"grids differ: sar_gym {np.shape(traj.Q)}, authors {Q.shape}")
    dq = float(np.max(np.abs(np.asarray(traj.Q) - Q)))

    dev = {"five_link": _deviation("five_link", t, Q, edge_errors(sc(), t, Q))}
    dev_sar = {"five_link": _deviation("five_link", t, np.asarray(traj.Q),
                                       np.asarray(traj.edge_error))}
    two = sar_gym.scenarios.two_link
    t2, Q2, _ = simulate_authors(two(), max(reference.TIMES), DT)
    dev["two_link"] = _deviation("two_link", t2, Q2, edge_errors(two(), t2, Q2))
    tr2 = sar_gym.simulate(two(), max(reference.TIMES), DT)
    dev_sar["two_link"] = _deviation("two_link", t2, np.asarray(tr2.Q), np.asarray(tr2.edge_error))

    a, b = spread(ours, 1e3), spread(theirs, 1e3)
    return [
        Row("simulate.five_link", "`simulate(five_link(), 10.0, 0.01)` vs the authors' method "
            "(DOP853 at 1e-10, dense inverse of J)", "ms", a["best"], b["best"],
            b["best"] / a["best"], "authors/sar_gym", Target("ratio", ">=", SPEED_TARGET),
            details={"sar_gym_ms": a, "authors_ms": b, "samples_per_run": len(t)}),
        Row("simulate.agreement", "same run: max |Q_sar_gym − Q_authors|", "", dq,
            target=Target("sar_gym", "<=", AGREE), correctness=True),
        Row("simulate.reference", "authors' method vs `sar_gym.reference` (max deviation)", "",
            max(dev.values()), target=Target("sar_gym", "<=", reference.QUOTED_TOL),
            correctness=True, details={"authors": dev, "sar_gym": dev_sar}),
    ]
