"""The physical floor of the native vector env at ``FiveLink-v0``: the flops of its physics against
the core's measured scalar rate, and how close the vector env comes to it (issue 24).

**The flops**, counted by instrumentation, not estimated: :data:`COUNTER` (``flop_count.cpp``)
compiles the kernel's own source, ``sar_gym/_native/integrate.hpp``, with every ``double``
replaced by a type that counts each +, −, ×, ÷ and √ (a sign flip, ``fabs`` and comparisons are
not counted), and runs ``integrate_one`` from a FiveLink state (n = 6 nodes, d = 2, the dense
Cholesky of J, tangential inputs; a state after :data:`WARM_STEPS` random-action env steps) for
1, 2 and 3 RK4 substeps of h = 0.01 s. One substep is the difference of two consecutive counts:
four right-hand sides (the edge inputs, the follower forces of Section IV-B, J = L_e ⊙ Q_e Q_eᵀ
formed and factored by Cholesky, Theorem 1's solve) and the RK4 combination, then the
projection (each Newton step one more factor and solve, then the velocity solve). One env step
of FiveLink (dt = 0.02 s) is ``integrate_one`` over its 2 substeps, which adds one more
right-hand side at the end (F and λ for the trace and ``info``). The desired trajectory, the
observation, the reward and the leader's sinusoids (cos and sin, besides the step's other
stages) are not counted, so the floor below is optimistic: the env does more than this. The
count is of the source's operations; the compiler may merge a few identical ones.

**The rate**, measured: two loops in the extension (``sar_gym._core.flop_chain`` and
``flop_independent``), built with the kernel's flags (``-O3``, baseline x86-64, no FMA): rounds of
``x = x * a + b`` on one dependent chain (the latency bound: what a step whose every operation
waits for the last would get) and on 12 independent chains, not vectorised (the throughput bound
of scalar code, the peak the kernel could reach). Both are scalar: the kernel is scalar code, and
SIMD (2 doubles per SSE2 op, 4 with AVX2, twice again with FMA, where the CPU has them) would
raise the peak by up to 8× on hardware that has it, but only for code written across systems.

**The floor**: steps/s per core = rate / (flops per env step), for both rates; the measured figure
is the native vector env of 1024 FiveLink systems on one thread (``parallel=False``) in env-steps
per second, and on every core (the default) divided by the step threads. ``floor.vector_env``'s
ratio is floor / measured at the independent-ops rate, target <= 3 (within 3× of the floor).
``python -m benchmarks.floor [--quick] [--repeat K] [--out FILE.json]`` runs it alone (JSON to
``results/floor.json``); ``python -m benchmarks`` includes it. The counter needs a C++ compiler
(``CXX``, else ``c++``); without one the count row says so and the floor is not computed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import harness
from benchmarks.harness import Row, Target, interleave, spread

ENV_ID = "sar_gym/FiveLink-v0"
NUM_ENVS = 1024
WARM_STEPS = 10
COUNTER = Path(__file__).with_name("flop_count.cpp")
NATIVE = Path(__file__).resolve().parents[1] / "sar_gym" / "_native"
FLOOR_TARGET = 3.0  # floor / measured
A, B = 0.999999, 1e-6  # x -> b / (1 - a) = 1: no overflow, no subnormals
SIZES = {True: {"chain": 20_000_000, "independent": 5_000_000, "repeat": 3, "steps": 50},
         False: {"chain": 100_000_000, "independent": 25_000_000, "repeat": 5, "steps": 200}}


def compiler() -> str | None:
    """The C++ compiler for the counter: ``$CXX``, else ``c++``, ``g++`` or ``clang++``."""
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return name
    return None


def five_link_input(seed: int = 0, max_steps: int = 3) -> tuple[str, dict[str, Any]]:
    """The counter's stdin (see ``flop_count.cpp``) for a FiveLink state after WARM_STEPS
    seeded random-action env steps, and the facts it holds (n, d, h, substeps)."""
    import gymnasium as gym

    import sar_gym  # noqa: F401  (registers the ids)

    env = gym.make(ENV_ID)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(WARM_STEPS):
        env.step(env.action_space.sample())
    batch = env.unwrapped._batch
    plant, params, inputs = batch.plant, batch.params, batch.buf.inputs
    n, d = plant.m.shape[1], plant.dim
    # the last step's stage samples of f_l, extended to max_steps substeps (values do not change
    # the count: no branch of the kernel depends on f_l)
    f_l = np.resize(batch.forces.samples[0], (2 * max_steps + 1, d))
    L_e = plant.L_e[0].ravel() if plant.L_e.shape[1] else np.zeros(1)
    parts = [[n, d, plant.root, plant.g, inputs.mode, inputs.w.shape[-1], params.h],
             plant.parents[0], plant.order[0], plant.m[0], plant.inv_m[0], plant.lengths[0],
             L_e, inputs.w[0].ravel(), f_l.ravel(), batch.forces.push[0].ravel(),
             batch.state.Q[0].ravel(), batch.state.Qdot[0].ravel(), [max_steps]]
    text = "\n".join(" ".join(repr(float(x)) if isinstance(x, float | np.floating) else str(x)
                               for x in np.asarray(p, dtype=object).ravel()) for p in parts)
    env.close()
    return text, {"n": int(n), "d": int(d), "h": float(params.h),
                  "substeps": int(params.substeps), "dt": float(params.dt)}


def count_flops(cxx: str) -> dict[str, Any]:
    """Compile and run the counter; flops of 1, 2 and 3 substeps, one substep, one env step.

    Raises:
        RuntimeError: if the counter does not build or run, or a run fails.
    """
    text, facts = five_link_input()
    with tempfile.TemporaryDirectory(prefix="sar_gym_flops_") as tmp:
        exe = Path(tmp) / "flop_count"
        built = subprocess.run([cxx, "-std=c++17", "-O0", f"-I{NATIVE}", str(COUNTER), "-o",
                                str(exe)], capture_output=True, text=True, check=False)
        if built.returncode != 0:
            raise RuntimeError(f"the flop counter did not build: {built.stderr.strip()[:300]}")
        ran = subprocess.run([str(exe)], input=text, capture_output=True, text=True,
                             check=False)
    if ran.returncode != 0:
        raise RuntimeError(f"the flop counter failed: {ran.stderr.strip()[:300]}")
    runs = {}
    for line in ran.stdout.split("\n"):
        if line.strip():
            steps, status, add, mul, div, sqrt, cmp = (int(x) for x in line.split())
            if status != 0:
                raise RuntimeError(f"the kernel failed ({status}) over {steps} substeps")
            runs[steps] = {"add": add, "mul": mul, "div": div, "sqrt": sqrt, "cmp": cmp,
                           "flops": add + mul + div + sqrt}
    per = [runs[k + 1]["flops"] - runs[k]["flops"] for k in (1, 2)]
    substep = {op: runs[2][op] - runs[1][op] for op in runs[1]}
    return {**facts, "by_substeps": runs, "substep": substep, "substep_flops": per[0],
            "substep_flops_next": per[1], "env_step_flops": runs[facts["substeps"]]["flops"]}


def rates(size: dict[str, int]) -> dict[str, Any]:
    """GFLOP/s of the dependent chain and of the 12 independent ones (best of size["repeat"])."""
    from sar_gym import _core

    def timed(fn: Any, iters: int, flops: int) -> Any:
        def window() -> float:
            t0 = time.perf_counter()
            fn(iters, A, B)
            return flops * iters / (time.perf_counter() - t0) / 1e9

        window()  # warm-up
        return window

    results = interleave([timed(_core.flop_chain, size["chain"], 2),
                          timed(_core.flop_independent, size["independent"], 24)],
                         size["repeat"])
    return {"chain_gflops": spread(results[0], best=max),
            "independent_gflops": spread(results[1], best=max)}


def vector_rates(size: dict[str, int]) -> dict[str, Any]:
    """Env-steps/s of the 1024-system native vector env on one thread and on every core."""
    import gymnasium as gym

    from benchmarks.vector import windowed
    from sar_gym.envs.batch import threads

    envs = [gym.make_vec(ENV_ID, NUM_ENVS, vectorization_mode="vector_entry_point",
                         parallel=parallel) for parallel in (False, True)]
    results = interleave([windowed(env, size["steps"], 5) for env in envs], size["repeat"])
    for env in envs:
        env.close()
    return {"one_thread": spread([r[0] for r in results[0]], best=max),
            "threaded": spread([r[0] for r in results[1]], best=max), "threads": threads()}


def run(quick: bool) -> list[Row]:
    """The rows described in the module docstring."""
    size = SIZES[quick]
    rate = rates(size)
    vec = vector_rates(size)
    chain, indep = rate["chain_gflops"]["best"], rate["independent_gflops"]["best"]
    one, threaded = vec["one_thread"]["best"], vec["threaded"]["best"]
    rows = [Row("floor.rate", "the core's scalar rate: 12 independent mul-add chains (peer: one "
                "dependent chain)", "", indep * 1e9, chain * 1e9, indep / chain,
                "independent/chain", details=rate)]
    cxx = compiler()
    if cxx is None:
        return [*rows, Row("floor.flops", "flops per RK4 substep of `FiveLink-v0`", "",
                           skipped="skipped: no C++ compiler for the flop counter (set CXX)")]
    flops = count_flops(cxx)
    per_step = flops["env_step_flops"]
    floor_indep, floor_chain = indep * 1e9 / per_step, chain * 1e9 / per_step
    rows += [
        Row("floor.flops", f"flops per RK4 substep of `FiveLink-v0` (n = {flops['n']}, d = "
            f"{flops['d']}; peer: per env step, {flops['substeps']} substeps)", "",
            flops["substep_flops"], per_step, details=flops),
        Row("floor.vector_env", f"{NUM_ENVS} `FiveLink-v0`, one thread: floor at the "
            "independent-ops rate vs the native vector env", "steps/s", floor_indep, one,
            floor_indep / one, "floor/measured", Target("ratio", "<=", FLOOR_TARGET),
            details={"floor_chain_steps_per_s": floor_chain,
                     "floor_independent_steps_per_s": floor_indep,
                     "measured_one_thread": vec["one_thread"], "measured_threaded": vec["threaded"],
                     "threads": vec["threads"], "measured_per_thread": threaded / vec["threads"],
                     "floor_chain_over_measured": floor_chain / one,
                     "measured_gflops_one_thread": one * per_step / 1e9}),
    ]
    return rows


def main(argv: list[str] | None = None) -> int:
    """Entry point; the exit status."""
    return harness.module_main("benchmarks.floor", "floor", "results/floor.json",
                               __doc__.split("\n\n")[0], "shorter loops and windows", argv)


if __name__ == "__main__":
    sys.exit(main())
