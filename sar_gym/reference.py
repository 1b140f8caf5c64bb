"""Reference values of the paper's two runs (Section V), shared by the tests, ``benchmarks/`` and
:mod:`sar_gym.reproduce`.

The paper shows its two runs only as plots: the two-link robot holding a constant shape
(Section V-A, Fig. 2c) and the five-link robot flapping (Section V-B, Fig. 3c). The numbers here
come from an independent implementation of the paper run with the authors' published setup
(masses, rod lengths, gains k_c and k_v, desired edge trajectories and leader force f_l(t) of
Section V; ``sar_gym.scenarios.two_link()`` and ``five_link()`` hold the same data), sampled at
t = 1, 3 and 6 s and quoted to 5 decimals, so a value is known to :data:`QUOTED_TOL` (half a unit
in the 5th decimal). ``benchmarks/authors_method.py`` (scipy DOP853 at 1e-10 with the dense
inverse of J, as the paper writes eq. (Lambda)) reproduces them to that tolerance; the tests hold
``sar_gym.simulate`` to 1e-4.
"""

from __future__ import annotations

TIMES: tuple[float, float, float] = (1.0, 3.0, 6.0)
"""The sample times (s) of the table."""

EDGE_ERRORS: dict[str, dict[int, tuple[float, float, float]]] = {
    "two_link": {
        1: (0.07259, 0.00823, 0.00028),
        2: (0.07259, 0.00823, 0.00028),
    },
    "five_link": {
        1: (0.17336, 0.02245, 7.0e-05),
        2: (0.17336, 0.02245, 7.0e-05),
        3: (0.0, 0.0, 0.0),  # the centre rod starts on its target and stays there
        4: (0.17914, 0.02742, 0.00318),
        5: (0.17914, 0.02742, 0.00318),
    },
}
"""Edge tracking errors |r_ej(t) - r_ej,d(t)| (m): scenario -> edge j (1-based, the paper's
e_j) -> the values at :data:`TIMES`."""

ROOT_Y: dict[tuple[str, float], float] = {
    ("two_link", 1.0): 0.13267,
    ("five_link", 6.0): 0.78767,
}
"""Height y_1(t) (m) of the root (the leader, node 1) driven by f_l(t): (scenario, t) -> y."""

QUOTED_TOL: float = 5.0e-6
"""Half a unit in the 5th decimal: how far the true value may lie from a quoted one."""

__all__ = ["EDGE_ERRORS", "QUOTED_TOL", "ROOT_Y", "TIMES"]
