"""The first step of a fresh process: ``import``, ``gym.make``, ``reset`` and one ``step``, with no
cache anywhere, for five sar_gym ids against Gymnasium's ``Acrobot-v1`` (issue 24).

Each sample is a new ``python -c`` process (:data:`SCRIPT`) that reads the clock first, then
imports gymnasium (and sar_gym, for its ids), makes the env, resets it with a seed, takes one
step with a seeded sampled action and prints the seconds since its first line; the
interpreter's own start-up is outside that figure (it is in ``details["process_s"]``, the wall
time of the whole subprocess as the parent sees it). Every process gets an empty bytecode cache
of its own (``PYTHONPYCACHEPREFIX`` on a fresh temporary folder), so that every module it
imports, numpy's and gymnasium's included, is compiled from source, as on a fresh clone with no
``__pycache__`` anywhere; there is no other cache (the physics is compiled at install time).

Rows ``first_step.<id>``: the median of :data:`SAMPLES` processes in seconds (target <= 3 s),
the peer Acrobot-v1's median of the same kind of processes, and their ratio sar_gym / Acrobot.
The processes of all ids run round robin, so a change in the machine's load hits every id alike.
``python -m benchmarks.first_step [--repeat K] [--out FILE.json]`` runs it alone (JSON to
``results/first_step.json``); ``python -m benchmarks`` includes it in full mode only: its 18
processes take longer than ``--quick``'s 60 s leave.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

from benchmarks import harness
from benchmarks.harness import Row, Target

TARGET_S = 3.0
SAMPLES = 3
PEER = "Acrobot-v1"
IDS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("sar_gym/TwoLink-v0", {}),
    ("sar_gym/FiveLink-v0", {}),
    ("sar_gym/FiveLink3D-v0", {}),
    ("sar_gym/CartPendulums-v0", {}),
    ("sar_gym/RandomTree-v0", {"n_links": 50}),
)
TIMEOUT_S = 120.0

# argv[1]: the env id, argv[2]: its kwargs as a Python literal. The clock is read first.
SCRIPT = """\
import time; t0 = time.perf_counter()
import ast, sys
import gymnasium as gym
if sys.argv[1].startswith("sar_gym/"):
    import sar_gym
env = gym.make(sys.argv[1], **ast.literal_eval(sys.argv[2]))
env.reset(seed=0)
env.action_space.seed(0)
env.step(env.action_space.sample())
print(repr(time.perf_counter() - t0))
"""


def first_step(env_id: str, kwargs: dict[str, Any]) -> tuple[float, float]:
    """(seconds from the first line to the end of the first step, wall seconds of the whole
    process) of one fresh process with an empty bytecode cache.

    Raises:
        RuntimeError: with the child's stderr, if it fails or prints no figure.
    """
    with tempfile.TemporaryDirectory(prefix="sar_gym_pycache_") as cache:
        # the installed sar_gym, run from the empty folder (so not a checkout on the path)
        env = {**os.environ, "PYTHONPYCACHEPREFIX": cache}
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", SCRIPT, env_id, repr(kwargs)],
                              capture_output=True, text=True, env=env, cwd=cache,
                              timeout=TIMEOUT_S, check=False)
        wall = time.perf_counter() - t0
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        tail = proc.stderr.strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"{env_id}: the fresh process failed ({proc.returncode}): {tail[0]}")
    return float(lines[-1]), wall


def _label(env_id: str, kwargs: dict[str, Any]) -> str:
    name = env_id.split("/")[-1]
    return name + "".join(f", {k}={v}" for k, v in kwargs.items())


def run(quick: bool) -> list[Row]:
    """One row per id of :data:`IDS` (``quick`` changes nothing: every figure is one process)."""
    cases = [(PEER, {}), *IDS]
    samples: list[list[tuple[float, float]]] = [[] for _ in cases]
    for _ in range(SAMPLES):  # round robin over the ids
        for out, (env_id, kwargs) in zip(samples, cases, strict=True):
            out.append(first_step(env_id, kwargs))

    def summary(xs: list[tuple[float, float]]) -> dict[str, Any]:
        return {"first_step_s": [x[0] for x in xs], "process_s": [x[1] for x in xs],
                "median_s": statistics.median(x[0] for x in xs),
                "median_process_s": statistics.median(x[1] for x in xs)}

    peer = summary(samples[0])
    rows = []
    for (env_id, kwargs), xs in zip(cases[1:], samples[1:], strict=True):
        ours = summary(xs)
        name = _label(env_id, kwargs)
        rows.append(Row(
            f"first_step.{name.replace(', ', '.').replace('=', '')}",
            f"first step of a fresh process, no cache: `{name}` vs `{PEER}`", "s",
            ours["median_s"], peer["median_s"], ours["median_s"] / peer["median_s"],
            "sar_gym/peer", Target("sar_gym", "<=", TARGET_S),
            details={"sar_gym": ours, PEER: peer, "kwargs": kwargs, "samples": SAMPLES,
                     "python": sys.version.split()[0]}))
    return rows


def main(argv: list[str] | None = None) -> int:
    """Entry point; the exit status."""
    return harness.module_main("benchmarks.first_step", "first_step", "results/first_step.json",
                               __doc__.split("\n\n")[0], "the same as without it", argv)


if __name__ == "__main__":
    sys.exit(main())
