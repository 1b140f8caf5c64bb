"""Run every sar_gym speed benchmark in one process and print one summary table.

Usage::

    python benchmarks/run.py [--quick]
    python -m benchmarks.run [--quick]

Runs, in this order and in this process,

1. ``bench_simulate``: ``sar_gym.simulate`` on the five-link task against the
   authors' method (its :func:`bench_five_link`, imported unchanged; its
   result line is parsed from the captured output, which is echoed);
2. ``bench_env``: ``env.step`` of TwoLink vs Acrobot-v1 and FiveLink vs Swimmer-v5;
3. ``bench_vector``: the native vector env vs ``SyncVectorEnv`` and SB3VecEnv
   at 1024 sub-envs, plus the native scaling table;
4. ``bench_scale``: Theorem 1 at 10, 100 and 1000 rods (chain, star, random) against the dense
   closed form, the controller's cost, the peak memory of 1024 vector envs and the share of a PPO
   run spent in the env;

then prints the machine and a table with one row per comparison: the sar_gym
figure, the peer's, their ratio, the target and whether it is met. The
authors'-method reference table of ``bench_simulate`` (a correctness check,
not a timing) is not rerun here: ``python benchmarks/bench_simulate.py`` does.

``--quick`` uses fewer repeats and shorter windows (under a minute on 2 cores).
Timings depend on the machine and its load: the CPU time used by other
processes (``/proc/stat`` minus this process) is measured for a second before
and over the whole run, and a warning is printed above 0.1 CPU, as the ratios
are only meaningful on an otherwise idle machine. Exit status is 1 when
sar_gym and the authors' method disagree (beyond 1e-6), else 0; missed speed
targets are reported, not failed.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import platform
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# The dense peers run single-threaded (see bench_scale); must precede numpy's import.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

if __package__ in (None, ""):
    # Run as a script: make the repo root (``sar_gym``, ``benchmarks``) importable.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

bench_simulate: Any = importlib.import_module("benchmarks.bench_simulate")
bench_env: Any = importlib.import_module("benchmarks.bench_env")
bench_vector: Any = importlib.import_module("benchmarks.bench_vector")
bench_scale: Any = importlib.import_module("benchmarks.bench_scale")

AGREE = 1e-6  # max |Q_sar_gym - Q_authors| required by bench_simulate
SIMULATE_ARGS = {"full": {"repeat": 5}, "quick": {"repeat": 3}}
DURATION, DT = 10.0, 0.01
OTHERS_LIMIT = 0.1  # CPUs busy with other processes above which the timings are flagged
# The last line bench_simulate.bench_five_link prints.
_SIMULATE_LINE = re.compile(
    r"simulate five_link .*?: sar_gym (?P<sg>[\d.]+) ms, authors .*? (?P<au>[\d.]+) ms, "
    r"ratio (?P<ratio>[\d.]+) x, max \|dQ\| (?P<dq>[-+\d.eE]+)"
)


@dataclass
class Row:
    """One line of the summary table.

    Attributes:
        comparison: what is compared.
        sar_gym: sar_gym's figure, with its unit.
        peer: the peer's figure ("-" when there is none).
        ratio: the ratio the target is about, with its direction.
        target: the target.
        met: True / False, or None when there is no target or the row was skipped.
    """

    comparison: str
    sar_gym: str
    peer: str
    ratio: str
    target: str
    met: bool | None


def _env_version(module: str) -> str:
    """``module.__version__``, or "not installed"."""
    try:
        return str(importlib.import_module(module).__version__)
    except ImportError:
        return "not installed"


def _cpu_model() -> str:
    """The CPU model from /proc/cpuinfo, else :func:`platform.processor`."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _load() -> str:
    """The 1/5/15-minute load averages, where the OS reports them."""
    try:
        return "/".join(f"{x:.2f}" for x in os.getloadavg())
    except (AttributeError, OSError):
        return "n/a"


def _busy_cpu_seconds() -> float | None:
    """CPU seconds spent busy by the whole machine since boot (Linux ``/proc/stat``)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        ticks = [int(x) for x in fields[1:]]
        hz = os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return None
    # user nice system idle iowait irq softirq steal ...: all but idle and iowait are busy.
    return (sum(ticks[:8]) - ticks[3] - ticks[4]) / hz


class OtherLoad:
    """How many CPUs other processes kept busy over an interval: the machine's busy CPU time
    (``/proc/stat``) minus this process's own (:func:`time.process_time`), per wall second."""

    def __init__(self) -> None:
        self._machine = _busy_cpu_seconds()
        self._own = time.process_time()
        self._wall = time.perf_counter()

    def cpus(self) -> float | None:
        """Average number of CPUs used by other processes since construction (None off Linux)."""
        machine = _busy_cpu_seconds()
        if machine is None or self._machine is None:
            return None
        wall = time.perf_counter() - self._wall
        own = time.process_time() - self._own
        return max(0.0, (machine - self._machine - own) / wall) if wall > 0 else None


def _idle_check(seconds: float = 1.0) -> float | None:
    """CPUs used by other processes during a ``seconds`` pause before the run."""
    probe = OtherLoad()
    time.sleep(seconds)
    return probe.cpus()


def machine_info() -> list[str]:
    """Lines describing the machine and the library versions."""
    numba = importlib.import_module("numba")
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return [
        f"platform: {platform.platform()} ({platform.machine()})",
        f"cpu: {_cpu_model()}; {os.cpu_count()} logical CPUs, {usable} usable; "
        f"numba threads {numba.get_num_threads()}",
        f"python {platform.python_version()} ({platform.python_implementation()}); "
        f"numpy {_env_version('numpy')}, numba {numba.__version__}, "
        f"gymnasium {_env_version('gymnasium')}, mujoco {_env_version('mujoco')}, "
        f"stable-baselines3 {_env_version('stable_baselines3')}",
    ]


def _yes(flag: bool | None) -> str:
    """"yes" / "NO" / "-" for a met / missed / untargeted row."""
    return "-" if flag is None else ("yes" if flag else "NO")


def _rate(x: float) -> str:
    """An env-steps/s figure, e.g. ``"237k/s"``."""
    return f"{x / 1e3:,.0f}k/s"


def run_simulate(quick: bool) -> tuple[list[Row], bool]:
    """Run ``bench_simulate.bench_five_link``; its rows and whether the simulators agree."""
    repeat = SIMULATE_ARGS["quick" if quick else "full"]["repeat"]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        agree = bool(bench_simulate.bench_five_link(repeat, DURATION, DT, AGREE))
    out = buf.getvalue()
    print(out, end="")
    name = f"simulate five_link {DURATION:g} s vs authors"
    match = _SIMULATE_LINE.search(out)
    if match is None:  # bench_simulate changed its output: say so rather than guess
        return [Row(name, "?", "?", "unparsed", "peer/sar >= 40", None)], agree
    sg, au, ratio, dq = (float(match[k]) for k in ("sg", "au", "ratio", "dq"))
    target = float(bench_simulate.RATIO_TARGET)
    return [
        Row(name, f"{sg:.2f} ms", f"{au:.1f} ms", f"peer/sar {ratio:.1f}",
            f">= {target:g}", ratio >= target),
        Row("  same run: max |Q_sar - Q_authors|", f"{dq:.1e}", "-", "-",
            f"<= {AGREE:g}", dq <= AGREE),
    ], agree


def run_env(quick: bool) -> list[Row]:
    """Run ``bench_env`` and print its report; its rows."""
    kw = bench_env.QUICK if quick else bench_env.DEFAULTS
    results = bench_env.measure(kw["steps"], kw["repeat"], kw["warmup"])
    bench_env.report(results)
    rows = []
    for res in results.values():
        name = f"env.step {res.name}"
        target = f"<= {res.target:g}"
        if res.peer is None:
            rows.append(Row(name, f"{res.sar_gym.best:.1f} us", res.skipped, "-", target, None))
            continue
        rows.append(Row(name, f"{res.sar_gym.best:.1f} us", f"{res.peer.best:.1f} us",
                        f"sar/peer {res.ratio:.2f}", target, res.met))
    return rows


def run_vector(quick: bool) -> list[Row]:
    """Run ``bench_vector`` (1024 sub-envs) and print its report; its rows."""
    kw = bench_vector.QUICK if quick else bench_vector.DEFAULTS
    res = bench_vector.measure(1024, kw["steps"], kw["sync_steps"], kw["repeat"], kw["warmup"])
    bench_vector.report(res)
    n = res.native.num_envs
    rows = [
        Row(f"vector {n}: native vs SyncVectorEnv", _rate(res.native.best),
            _rate(res.sync.best), f"sar/peer {res.speedup:.1f}",
            f">= {bench_vector.SPEEDUP_TARGET:g}", res.speedup_met),
        Row(f"vector {n}: native throughput", _rate(res.native.best), "-", "-",
            f">= {_rate(bench_vector.THROUGHPUT_TARGET)}", res.throughput_met),
    ]
    if isinstance(res.sb3, str):
        rows.append(Row(f"vector {n}: SB3VecEnv (vs native)", res.sb3, "-", "-", "-", None))
    else:
        rows.append(Row(f"vector {n}: SB3VecEnv (vs native)", _rate(res.sb3.best),
                        _rate(res.native.best), f"sb3/native {res.sb3.best / res.native.best:.2f}",
                        "-", None))
    return rows


def run_scale(quick: bool) -> list[Row]:
    """Run ``bench_scale`` (dynamics at 10/100/1000 rods, controller, memory, PPO's env share)."""
    m = bench_scale.measure(quick)
    print(bench_scale.report(m))
    rows = []
    for name, row in m["dynamics"].items():
        ours, dense = row[1000][0] / row[100][0], row[1000][1] / row[100][1]
        rows.append(Row(f"Theorem 1, {name}: n=1000 / n=100", f"{ours:.1f}x", f"{dense:.0f}x",
                        f"n=1000: {row[1000][1] / row[1000][0]:.0f}x faster", "<= 15x",
                        ours <= 15.0))
    c = m["controller"]
    rows.append(Row("controller: n=1000 / n=100", f"{c[1000] / c[100]:.1f}x", "-", "-",
                    "linear", c[1000] / c[100] <= 15.0))
    rows.append(Row("peak memory, 1024 FiveLink envs", f"{m['memory_mib']:.1f} MiB", "-", "-",
                    "-", None))
    share, seconds = m["ppo_env_share"]
    rows.append(Row("PPO wall time spent in the env", f"{100 * share:.0f}%", "-",
                    f"({seconds:.0f} s run)", "-", None))
    return rows


def print_summary(rows: list[Row]) -> None:
    """Print the table of :class:`Row`."""
    heads = ("comparison", "sar_gym", "peer", "ratio", "target", "met")
    cells = [(r.comparison, r.sar_gym, r.peer, r.ratio, r.target, _yes(r.met)) for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(heads)]

    def line(values: tuple[str, ...]) -> str:
        first = f"{values[0]:<{widths[0]}}"
        rest = "".join(f"  {v:>{w}}" for v, w in zip(values[1:], widths[1:], strict=True))
        return first + rest

    print(line(heads))
    print("-" * len(line(heads)))
    for c in cells:
        print(line(c))


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (under a minute)")
    args = parser.parse_args(argv)

    load_before = _load()
    others_before = _idle_check()
    during = OtherLoad()
    start = time.perf_counter()
    rows: list[Row] = []
    sim_rows, agree = run_simulate(args.quick)
    rows += sim_rows
    print()
    rows += run_env(args.quick)
    rows += run_vector(args.quick)
    print()
    rows += run_scale(args.quick)
    wall = time.perf_counter() - start

    print("=" * 32 + " summary " + "=" * 32)
    for info in machine_info():
        print(info)
    mode = "quick" if args.quick else "full"
    others = during.cpus()
    print(f"mode: {mode}; wall {wall:.0f} s; load average before {load_before}, after {_load()}")
    if others is not None and others_before is not None:
        print(f"CPUs used by other processes: {others_before:.2f} just before, "
              f"{others:.2f} on average during the run")
        if max(others, others_before) > OTHERS_LIMIT:
            print("WARNING: other processes were using the CPUs, so these timings (the parallel")
            print("native vector env above all) understate sar_gym and its peers; rerun idle.")
    print()
    print_summary(rows)
    print()
    print("times: best of the repeats (env.step: resets excluded); throughput: env-steps/s,")
    print("autoresets inside the window. Ratios are machine and load dependent.")
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
