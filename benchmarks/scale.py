"""How sar_gym's cost grows with the number of rods n, and the memory of a large vector env.

* ``scale.theorem1.<tree>``: seconds per call of Theorem 1 (lambda from eq. (Lambda), then Q̈ from
  eq. (consensus)) for chains, stars and random trees of n = 10, 100 and 1000 rods, against the
  dense closed form in numpy (J = L_e ⊙ Q_e Q_e^T built and solved densely, single-threaded).
  sar_gym = its growth from n = 100 to n = 1000 (target <= 15x; linear is 10x), peer = the dense
  growth (O(n^3) is far more), ratio = dense / sar_gym seconds at n = 1000;
* ``scale.controller``: the decentralized law (u_j of eq. (proposed_future_control) by
  ``control.edge_control``, then the recursive follower forces of Section IV-B by
  ``control.force_recursive``) on random trees, growth from 100 to 1000 rods (linear: <= 15x);
* ``scale.memory``: peak traced memory (MiB, tracemalloc) of creating, resetting and stepping 1024
  ``FiveLink-v0`` native vector envs; no target.

Per-n seconds are in ``details`` (each the best of 3 windows), with ``details["call"]``, the call
of Theorem 1 timed (see :func:`theorem1`).
"""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks.harness import Row, Target, attempt, timings

SIZES = (10, 100, 1000)
GROWTH_TARGET = 15.0  # cost at n = 1000 / cost at n = 100


def _families() -> dict[str, Callable[[int], Any]]:
    from sar_gym import scenarios

    return {"chain": scenarios.chain, "star": scenarios.star,
            "random": lambda n: scenarios.random_tree(n, 0)}


def theorem1(system: Any, Q: np.ndarray, Qdot: np.ndarray, F: np.ndarray
             ) -> tuple[Callable[[], Any], str]:
    """A call of Theorem 1 on the batched state (1, n, d) with the least Python overhead on offer,
    and its name: ``sar_gym.kernel.accelerations(system.model, Q, Qdot, F, Qddot, lam, status)``
    where that works and agrees with the public API, else ``system.accelerations(Q, Qdot, F)``
    (which also validates its input, a fixed cost that flattens the growth at small n)."""
    public = (lambda: system.accelerations(Q, Qdot, F)), "SARSystem.accelerations"
    model = getattr(system, "model", None)
    if model is None:
        return public
    try:
        from sar_gym import kernel

        Qddot, lam = np.empty_like(Q), np.empty((Q.shape[0], Q.shape[1] - 1))
        status = np.empty(Q.shape[0], dtype=np.int64)

        def fast() -> None:
            kernel.accelerations(model, Q, Qdot, F, Qddot, lam, status)

        fast()
        if np.allclose(Qddot, public[0]()[0], rtol=1e-9, atol=1e-9):
            return fast, "kernel.accelerations(model, ...)"
    except Exception:  # the low-level signature is not there (yet): use the public one
        pass
    return public


def _dense(system: Any, Q: np.ndarray, Qdot: np.ndarray, F: np.ndarray) -> Callable[[], Any]:
    """eq. (Lambda) as the paper writes it: J = L_e ⊙ Q_e Q_e^T, solved densely."""
    D, L_e, inv_m = np.asarray(system.tree.incidence), np.asarray(system.L_e), 1.0 / system.masses

    def solve() -> np.ndarray:
        Qe, Qe_dot = D.T @ Q, D.T @ Qdot
        b = np.sum((D.T @ (inv_m[:, None] * F)) * Qe, axis=1) + np.sum(Qe_dot**2, axis=1)
        return np.linalg.solve(L_e * (Qe @ Qe.T), b)

    return solve


def _state(sc: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    Q = np.array(sc.Q0, dtype=float)[None]
    return Q, np.zeros_like(Q), np.random.default_rng(0).normal(size=Q.shape)


def run(quick: bool) -> list[Row]:
    """The rows described in the module docstring (a part that crashes leaves the others)."""
    budget = 2000 if quick else 20000
    return (attempt("scale.theorem1", lambda: _theorem1(budget))
            + attempt("scale.controller", lambda: [_controller(budget)])
            + attempt("scale.memory", lambda: [Row(
                "scale.memory", "peak memory of 1024 `FiveLink-v0` vector envs", "MiB",
                _memory(1024, 20 if quick else 100))]))


def _theorem1(budget: int) -> list[Row]:
    rows = []
    for name, make in _families().items():
        ours, dense, path = {}, {}, ""
        for n in SIZES:
            sc = make(n)
            Q, Qdot, F = _state(sc)
            call, path = theorem1(sc.system, Q, Qdot, F)
            ours[n] = min(timings(call, 3, max(20, budget // n))[0])
            dense[n] = min(timings(_dense(sc.system, Q[0], Qdot[0], F[0]), 2 if n == 1000 else 3,
                                   max(1, budget // 10 // n))[0])
        growth, dense_growth = ours[1000] / ours[100], dense[1000] / dense[100]
        rows.append(Row(f"scale.theorem1.{name}", f"Theorem 1 cost, n = 1000 / n = 100 ({name})",
                        "x", growth, dense_growth, dense[1000] / ours[1000],
                        "dense/sar_gym at n=1000", Target("sar_gym", "<=", GROWTH_TARGET),
                        details={"sar_gym_s": ours, "dense_s": dense, "call": path}))
    return rows


def _controller(budget: int) -> Row:
    from sar_gym import control, scenarios

    cost = {}
    for n in SIZES:
        sc = scenarios.random_tree(n, 0)
        s = sc.system
        Q, Qdot, _ = _state(sc)
        Qe, Qe_dot = s.edge_coordinates(Q), s.edge_coordinates(Qdot)
        desired = [np.asarray(X)[None] for X in sc.desired(0.3)]  # Rd, Rd_dot, Rd_ddot
        f_l = np.asarray(sc.leader_force(0.3), dtype=float)[None]

        def law(s: Any = s, Qe: Any = Qe, Qe_dot: Any = Qe_dot, desired: Any = desired,
                f_l: Any = f_l, sc: Any = sc) -> Any:
            U = control.edge_control(Qe, Qe_dot, *desired, sc.kc, sc.kv)
            return control.force_recursive(s, U, f_l)

        cost[n] = min(timings(law, 3, max(20, 5 * budget // 2 // n))[0])
    return Row("scale.controller", "decentralized controller, n = 1000 / n = 100", "x",
               cost[1000] / cost[100], target=Target("sar_gym", "<=", GROWTH_TARGET),
               details={"seconds": cost})


def _memory(num_envs: int, steps: int) -> float:
    import gymnasium as gym

    import sar_gym  # noqa: F401  (registers the ids)

    tracemalloc.start()
    try:
        env = gym.make_vec("sar_gym/FiveLink-v0", num_envs, vectorization_mode="vector_entry_point")
        env.reset(seed=0)
        actions = np.zeros((num_envs, *env.single_action_space.shape), dtype=np.float32)
        for _ in range(steps):
            env.step(actions)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    env.close()
    return peak / 2**20
