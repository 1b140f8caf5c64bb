"""What the CBF-QP safety filter (:class:`sar_gym.baselines.SafetyFilter`, issue 20 item 4) costs
and buys, and the measurement behind its solver (ProxQP, through qpsolvers).

* ``safety_filter.FiveLink-v0``: the median time of ``SafetyFilter.predict`` per step on
  ``sar_gym/FiveLink-v0`` with ``collisions="cost"`` (the filter drives the episode; the paper's
  law is its nominal policy), against the law's own ``predict`` timed at the same observations in
  the same run (the two calls alternate at every step): sar_gym = filter µs, peer = law µs,
  ratio = filter / law; target sar_gym <= 1000 µs (1 ms per FiveLink step). The filter's time
  includes the law's.
* ``safety_filter.SafeFold-v0``: the same on ``sar_gym/SafeFold-v0``, where the law would cut a
  forearm through the other wing and the QP binds at most steps; no target (the 1 ms target is
  FiveLink's).
* ``safety_filter.solver.<name>``: the median time of one hard QP, min ‖a − a_nom‖² s.t. the
  ECBF rows and the box, through ``qpsolvers.solve_qp`` with ``osqp``, ``clarabel`` and
  ``proxqp``, warm-started from the previous QP's solution where the solver takes one (Clarabel
  takes none; ``proxqp_cold`` is ProxQP without it), over the same QPs: binding QPs recorded in
  order along SafeFold-v0 and SafeFold3D-v0 episodes of the filter (half on each).
  ``details`` hold the failure rate (no answer, or an answer off its rows or box by more than
  1e-6 in action units, on QPs that another run solved), the largest distance to each other
  run's answers, and (``random_qps``) the same for random QPs of the filter's shape (1-5
  variables, 1-6 rows, the box binding too), cold. The box goes in as rows, as the filter
  passes it (:func:`sar_gym.safety_filter.box_rows`). This is the measurement that picked ProxQP.
* ``safety_filter.collision_rate.<id>``: the fraction of episodes of the filter (paper's law as
  nominal) with any cost on each Safe id, from seeds 1000, 1001, ...: target <= 0.05 (issue 20);
  ``details`` give the paper's law's rate from the same seeds, the RMS edge errors and the
  smallest clearance.

``python -m benchmarks.safety_filter [--quick]``; the full mode runs 20 episodes per Safe id.
"""

from __future__ import annotations

import statistics
import time
import warnings
from typing import Any

import numpy as np

from benchmarks.harness import Row, Target, attempt

SAFE_IDS = ("sar_gym/SafeFold-v0", "sar_gym/SafeFold3D-v0")
SOLVERS = ("proxqp", "osqp", "clarabel")
# (row name, solver, warm start): Clarabel takes no warm start; ProxQP also cold, to show what
# the warm start buys
RUNS = (("proxqp", "proxqp", True), ("osqp", "osqp", True), ("clarabel", "clarabel", False),
        ("proxqp_cold", "proxqp", False))
SIZES = {True: {"five_steps": 300, "fold_steps": 150, "episodes": 5, "qps": 60,
                "random_qps": 100},
         False: {"five_steps": 1000, "fold_steps": 500, "episodes": 20, "qps": 300,
                 "random_qps": 1000}}
FILTER_TARGET_US = 1000.0
COLLISION_RATE_TARGET = 0.05
ROW_TOL = 1e-6  # action units: rows are scaled to unit norm


def run(quick: bool) -> list[Row]:
    """The rows described in the module docstring (a part that crashes leaves the others)."""
    size = SIZES[quick]
    rows = attempt("safety_filter.FiveLink-v0", lambda: [_timing(
        "safety_filter.FiveLink-v0", "sar_gym/FiveLink-v0", {"collisions": "cost"},
        size["five_steps"], Target("sar_gym", "<=", FILTER_TARGET_US))])
    rows += attempt("safety_filter.SafeFold-v0", lambda: [_timing(
        "safety_filter.SafeFold-v0", "sar_gym/SafeFold-v0", {}, size["fold_steps"], None)])
    rows += attempt("safety_filter.solver", lambda: _solvers(size["qps"], size["random_qps"]))
    for env_id in SAFE_IDS:
        key = f"safety_filter.collision_rate.{env_id.split('/')[1]}"
        rows += attempt(key, lambda env_id=env_id, key=key: [
            _collision_rate(key, env_id, size["episodes"])])
    return rows


def _timing(key: str, env_id: str, kwargs: dict[str, Any], steps: int,
            target: Target | None) -> Row:
    """Median µs of the filter's and the law's predict at the same observations."""
    import gymnasium as gym

    import sar_gym  # noqa: F401  (registers the ids)
    from sar_gym.baselines import DecentralizedController, SafetyFilter

    env = gym.make(env_id, **kwargs)
    law = DecentralizedController(env)
    filt = SafetyFilter(env, law)
    clock = time.perf_counter
    obs, _ = env.reset(seed=0)
    filt_s, law_s, status = [], [], {}
    for k in range(steps + 20):  # 20 untimed warm-up steps
        t0 = clock()
        law.predict(obs)
        t1 = clock()
        a, _ = filt.predict(obs)
        t2 = clock()
        if k >= 20:
            law_s.append(t1 - t0)
            filt_s.append(t2 - t1)
            status[filt.last.status] = status.get(filt.last.status, 0) + 1
        obs, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            obs, _ = env.reset()
    f_us, l_us = statistics.median(filt_s) * 1e6, statistics.median(law_s) * 1e6
    env.close()
    name = env_id.split("/")[1]
    return Row(key, f"`SafetyFilter.predict` on `{name}` vs the paper's law (median)", "us",
               f_us, l_us, f_us / l_us, "filter/law", target,
               details={"steps": steps, "status": status, "kwargs": kwargs,
                        "filter_us": _quantiles(filt_s), "law_us": _quantiles(law_s),
                        "solver": filt.solver})


def _quantiles(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs) * 1e6
    return {"median": float(np.median(a)), "p10": float(np.percentile(a, 10)),
            "p90": float(np.percentile(a, 90)), "max": float(a.max())}


def record_qps(n: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Up to ``n`` binding QPs (G, b, a_nom), rows at unit norm, recorded in order along episodes
    of the filter on the Safe ids (half on each)."""
    import gymnasium as gym

    import sar_gym  # noqa: F401
    from sar_gym.baselines import SafetyFilter

    qps = []
    for env_id in SAFE_IDS:
        env = gym.make(env_id)
        filt = SafetyFilter(env)
        u = env.unwrapped
        seed, got = 0, 0
        obs, _ = env.reset(seed=seed)
        while got < n // len(SAFE_IDS):
            a_nom, _ = filt.nominal.predict(obs)
            a_nom = np.clip(np.asarray(a_nom, dtype=float), -filt.a_max, filt.a_max)
            s = u.state
            frame = (u.sar_spec.obs.field(np.asarray(obs, dtype=float), "frame")
                     if u.sar_spec.obs.frame else None)
            A0, B = filt.acceleration_map(s.Q, s.Qdot, frame, filt._leader_force())
            G, b, _ = filt.cbf_rows(s.Q, s.Qdot, A0, B)
            if len(b):
                norm = np.linalg.norm(G, axis=1)
                G, b = G / norm[:, None], b / norm
                if np.any(G @ a_nom > b):
                    qps.append((G, b, a_nom))
                    got += 1
            obs, _, terminated, truncated, _ = env.step(filt.filter(a_nom))
            if terminated or truncated:
                seed += 1
                obs, _ = env.reset(seed=seed)
        env.close()
    return qps


def random_qps(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``n`` random QPs of the filter's shape: 1-5 variables, 1-6 unit rows, a nominal action in
    [-1.5, 1.5] (so that the box binds too); about a quarter of them infeasible."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        k, r = int(rng.integers(1, 6)), int(rng.integers(1, 7))
        G = rng.normal(size=(r, k))
        G /= np.linalg.norm(G, axis=1)[:, None]
        out.append((G, rng.normal(scale=0.5, size=r), rng.uniform(-1.5, 1.5, k)))
    return out


def _solve_all(qps: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
               runs: tuple[tuple[str, str, bool], ...]
               ) -> tuple[dict[str, list[np.ndarray | None]], dict[str, list[float]]]:
    """Every QP through every run (name, solver, warm start) as the filter passes them: the box
    as rows, CSC matrices to the sparse solvers, its tolerances; an answer off its rows by more
    than ROW_TOL counts as none."""
    import qpsolvers
    import scipy.sparse as sp

    from sar_gym.safety_filter import SOLVER_SETTINGS, box_rows

    answers: dict[str, list[np.ndarray | None]] = {}
    times: dict[str, list[float]] = {}
    for name, solver, warm in runs:
        settings = SOLVER_SETTINGS.get(solver, {})
        sparse = solver not in qpsolvers.dense_solvers
        prev, out, ts = None, [], []
        for G, b, a_nom in qps:
            k = len(a_nom)
            kwargs = dict(settings)
            if warm and prev is not None and len(prev) == k:
                kwargs["initvals"] = prev
            t0 = time.perf_counter()
            P, (Gm, bm) = np.eye(k), box_rows(G, b, -np.ones(k), np.ones(k))
            if sparse:
                P, Gm = sp.csc_matrix(P), sp.csc_matrix(Gm)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    x = qpsolvers.solve_qp(P, -a_nom, Gm, bm, solver=solver, **kwargs)
                except Exception:  # a solver error counts as no answer
                    x = None
            ts.append(time.perf_counter() - t0)
            ok = (x is not None and np.all(np.isfinite(x)) and np.all(G @ x <= b + ROW_TOL)
                  and np.all(np.abs(x) <= 1.0 + ROW_TOL))
            out.append(np.asarray(x) if ok else None)
            prev = np.asarray(x) if ok else prev
        answers[name], times[name] = out, ts
    return answers, times


def _failures(answers: dict[str, list[np.ndarray | None]], name: str) -> dict[str, Any]:
    """``name``'s failures (no answer where another run answered) and largest distance to each
    other run's answers."""
    names = list(answers)
    count = len(answers[name])
    solvable = [i for i in range(count) if any(answers[s][i] is not None for s in names)]
    fails = sum(answers[name][i] is None for i in solvable)
    gap_to = {o: max((float(np.max(np.abs(answers[name][i] - answers[o][i]))) for i in solvable
                      if answers[name][i] is not None and answers[o][i] is not None),
                     default=None)
              for o in names if o != name}
    return {"qps": count, "solvable": len(solvable), "failures": fails,
            "failure_rate": fails / max(len(solvable), 1), "max_gap_to": gap_to}


def _solvers(n: int, n_random: int) -> list[Row]:
    """The solver comparison of the module docstring."""
    from sar_gym.safety_filter import SOLVER_SETTINGS

    answers, times = _solve_all(record_qps(n), RUNS)
    cold = tuple(r for r in RUNS if r[0] in SOLVERS)
    random_answers, _ = _solve_all(random_qps(n_random), cold)
    rows = []
    for name, solver, warm in RUNS:
        us = statistics.median(times[name]) * 1e6
        rows.append(Row(
            f"safety_filter.solver.{name}",
            f"one binding ECBF-QP through qpsolvers, `{solver}` "
            f"({'warm' if warm else 'cold'} start, median)", "us", us,
            details={**_failures(answers, name), "us": _quantiles(times[name]),
                     "warm_start": warm, "settings": SOLVER_SETTINGS.get(solver, {}),
                     **({"random_qps": _failures(random_answers, name)}
                        if name in random_answers else {})}))
    return rows


def _collision_rate(key: str, env_id: str, episodes: int) -> Row:
    """The filter's and the law's collision rates from the same seeds."""
    import gymnasium as gym

    import sar_gym  # noqa: F401
    from sar_gym.baselines import DecentralizedController, SafetyFilter

    env = gym.make(env_id)
    law = DecentralizedController(env)
    results = {}
    for name, policy in (("filter", SafetyFilter(env, law)), ("law", law)):
        costs, rms, smallest, status = [], [], [], {}
        for ep in range(episodes):
            obs, _ = env.reset(seed=1000 + ep)
            cost, mse, low = 0.0, [], np.inf
            while True:
                a, _ = policy.predict(obs)
                if name == "filter":
                    status[policy.last.status] = status.get(policy.last.status, 0) + 1
                obs, _, terminated, truncated, info = env.step(a)
                cost += info["cost"]
                mse.append(info["mse"])
                low = min(low, info["min_clearance"])
                if terminated or truncated:
                    break
            costs.append(cost)
            rms.append(float(np.sqrt(np.mean(mse))))
            smallest.append(low)
        results[name] = {"collision_rate": float(np.mean(np.array(costs) > 0)),
                         "episode_cost_mean": float(np.mean(costs)),
                         "rms_edge_error_mean": float(np.mean(rms)),
                         "min_clearance": float(np.min(smallest)),
                         "min_clearance_median": float(np.median(smallest)),
                         **({"status": status} if status else {})}
    env.close()
    name = env_id.split("/")[1]
    rate = results["filter"]["collision_rate"]
    return Row(key, f"collision rate of the filter on `{name}` ({episodes} episodes)", "%",
               100.0 * rate, 100.0 * results["law"]["collision_rate"], None, "",
               Target("sar_gym", "<=", 100.0 * COLLISION_RATE_TARGET),
               details={"episodes": episodes, "seeds": [1000, 1000 + episodes - 1],
                        "peer": "the paper's law, same seeds", **results})


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.safety_filter [--quick] [--repeat K] [--out FILE.json]``."""
    from benchmarks import harness

    return harness.module_main("benchmarks.safety_filter", "safety_filter",
                               "results/safety_filter.json", __doc__.split("\n\n")[0],
                               "fewer steps, QPs and episodes", argv)


if __name__ == "__main__":
    import sys

    sys.exit(main())
