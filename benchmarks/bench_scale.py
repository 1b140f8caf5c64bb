"""Benchmark: how sar_gym scales, and where a training run spends its time.

Usage::

    python benchmarks/bench_scale.py [--quick]

In one process it prints

1. the cost of ``SARSystem``'s dynamics (kernel.accelerations, Theorem 1) for chains, stars and
   random trees of n = 10, 100 and 1000 rods, against the dense closed form (numpy: J = L_e ⊙
   Q_e Q_e^T built and solved densely, as the paper writes eq. (Lambda)), with the growth from
   100 to 1000 rods (target: at most 15x for sar_gym; linear is 10x, dense O(n^3) far more);
2. the cost of the decentralized controller (u_j of eq. (proposed_future_control) and the
   recursive follower forces of Section IV-B) at the same sizes: linear, as the paper claims;
3. the peak memory of 1024 FiveLink-v0 vector envs (tracemalloc over creation, reset and steps);
4. the share of a PPO training run's wall time spent inside the environment.
"""

from __future__ import annotations

import os

# The dense peer runs single-threaded: OpenBLAS threads only help far beyond n = 100 here, and on a
# busy 2-core machine their spin-waiting makes a 100 x 100 solve ~500x slower (seen here).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time
import tracemalloc
from collections.abc import Callable
from typing import Any

import numpy as np

import sar_gym
from sar_gym import kernel
from sar_gym.scenarios import Scenario

SIZES = (10, 100, 1000)
FAMILIES: dict[str, Callable[[int], Scenario]] = {
    "chain": sar_gym.scenarios.chain,
    "star": sar_gym.scenarios.star,
    "random": lambda n: sar_gym.scenarios.random_tree(n, 0),
}


def _best(fn: Callable[[], Any], repeat: int, number: int) -> float:
    fn()
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def _state(sc: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    Q = np.array(sc.Q0)[None]
    Qd = np.zeros_like(Q)
    return Q, Qd, rng.normal(size=Q.shape)


def dynamics_costs(quick: bool) -> dict[str, dict[int, tuple[float, float]]]:
    """{family: {n: (sar_gym seconds, dense seconds)}} per call of Theorem 1."""
    out: dict[str, dict[int, tuple[float, float]]] = {}
    for name, make in FAMILIES.items():
        out[name] = {}
        for n in SIZES:
            sc = make(n)
            s = sc.system
            Q, Qd, F = _state(sc)
            Qdd = np.empty_like(Q)
            lam = np.empty((1, s.n_edges))
            status = np.empty(1, dtype=np.int64)
            args = (Q, Qd, F, s.tree.parents, s.tree.order, 1.0 / s.masses, s.gravity, Qdd, lam,
                    status)
            number = max(1, (2000 if quick else 20000) // n)
            ours = _best(lambda args=args: kernel.accelerations(*args), 3, number)
            D = s.tree.incidence
            Minv = 1.0 / s.masses
            Le = np.array(s.L_e)

            def dense(Q=Q[0], Qd=Qd[0], F=F[0], D=D, Minv=Minv, Le=Le) -> np.ndarray:
                Qe, Qed = D.T @ Q, D.T @ Qd
                J = Le * (Qe @ Qe.T)
                b = np.sum((D.T @ (Minv[:, None] * F)) * Qe, axis=1) + np.sum(Qed**2, axis=1)
                return np.linalg.solve(J, b)

            dense_number = max(1, (200 if quick else 2000) // n)
            theirs = _best(dense, 2 if n == 1000 else 3, dense_number if n < 1000 else 1)
            out[name][n] = (ours, theirs)
    return out


def controller_costs(quick: bool) -> dict[int, float]:
    """Seconds per evaluation of the decentralized law (all u_j, then the recursive forces)."""
    out = {}
    for n in SIZES:
        sc = sar_gym.scenarios.random_tree(n, 0)
        s = sc.system
        Q, Qd, _ = _state(sc)
        Qe, Qed = s.edge_coordinates(Q), s.edge_coordinates(Qd)
        Rd, Rd_dot, Rd_ddot = (X[None] for X in sc.desired(0.3))
        k = np.full((1, n), 10.0)
        W, sj = np.zeros_like(Qe), np.zeros((1, n))
        U = np.empty_like(Qe)
        F = np.empty((1, n + 1, 2))
        fl = np.zeros((1, 2))

        def law(Qe=Qe, Qed=Qed, Rd=Rd, Rd_dot=Rd_dot, Rd_ddot=Rd_ddot, k=k, W=W, sj=sj, U=U,
                F=F, s=s, fl=fl) -> None:
            kernel.edge_inputs(Qe, Qed, Rd, Rd_dot, Rd_ddot, k, k, W, sj, s.lengths, U)
            kernel.recursive_forces(U, fl, s.tree.parents, s.tree.order, s.masses, s.gravity, F)

        out[n] = _best(law, 3, max(1, (5000 if quick else 50000) // n))
    return out


def vector_env_memory(num_envs: int = 1024, steps: int = 50) -> float:
    """Peak traced memory (MiB) of creating, resetting and stepping ``num_envs`` FiveLink envs."""
    import gymnasium as gym

    tracemalloc.start()
    env = gym.make_vec("sar_gym/FiveLink-v0", num_envs=num_envs,
                       vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    actions = np.zeros((num_envs, 5), dtype=np.float32)
    for _ in range(steps):
        env.step(actions)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    env.close()
    return peak / 2**20


def ppo_env_share(total_timesteps: int) -> tuple[float, float]:
    """(share of PPO's wall time spent in env.step/reset, total seconds) on TwoLink-v0."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    from agents.ppo import load_config, make_model, make_vec_env

    class Timed(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.seconds = 0.0

        def reset(self):
            t0 = time.perf_counter()
            obs = self.venv.reset()
            self.seconds += time.perf_counter() - t0
            return obs

        def step_wait(self):
            t0 = time.perf_counter()
            out = self.venv.step_wait()
            self.seconds += time.perf_counter() - t0
            return out

        def step_async(self, actions):
            t0 = time.perf_counter()
            self.venv.step_async(actions)
            self.seconds += time.perf_counter() - t0

    import torch

    torch.set_num_threads(1)
    cfg = load_config("sar_gym/TwoLink-v0")
    venv = Timed(make_vec_env(cfg, cfg.n_envs, seed=0))
    model = make_model(cfg, venv, seed=0, device="cpu")
    t0 = time.perf_counter()
    model.learn(total_timesteps)
    total = time.perf_counter() - t0
    return venv.seconds / total, total


def measure(quick: bool = False) -> dict[str, Any]:
    return {
        "dynamics": dynamics_costs(quick),
        "controller": controller_costs(quick),
        "memory_mib": vector_env_memory(1024, 20 if quick else 100),
        "ppo_env_share": ppo_env_share(8192 if quick else 65536),
    }


def report(m: dict[str, Any]) -> str:
    lines = ["== scaling: Theorem 1 per call (sar_gym kernel vs dense numpy closed form) ==",
             f"{'tree':<8}" + "".join(f"{f'n={n}':>22}" for n in SIZES)
             + f"{'1000/100 ours':>16}{'1000/100 dense':>16}"]
    for name, row in m["dynamics"].items():
        cells = "".join(f"{row[n][0] * 1e6:>9.1f} us /{row[n][1] * 1e6:>9.0f} us" for n in SIZES)
        lines.append(f"{name:<8}{cells}{row[1000][0] / row[100][0]:>15.1f}x"
                     f"{row[1000][1] / row[100][1]:>15.0f}x")
    c = m["controller"]
    lines += ["", "== the decentralized controller per evaluation (random trees) ==",
              "  ".join(f"n={n}: {c[n] * 1e6:.2f} us" for n in SIZES)
              + f"   1000/100: {c[1000] / c[100]:.1f}x",
              "", f"peak memory of 1024 FiveLink-v0 vector envs: {m['memory_mib']:.1f} MiB",
              f"PPO on TwoLink-v0: {100 * m['ppo_env_share'][0]:.1f}% of the training wall time "
              f"is spent in the env ({m['ppo_env_share'][1]:.1f} s run)"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer repeats (under half a minute)")
    m = measure(p.parse_args(argv).quick)
    print(report(m))
    return m


if __name__ == "__main__":
    main()
