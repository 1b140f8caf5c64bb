"""The benchmark harness: the result record, timing helpers, machine facts, JSON and the table.

A benchmark module exposes ``run(quick: bool) -> list[Row]``: every figure is a number in a
:class:`Row`, never text to re-parse. :func:`run_suite` imports and runs the modules in this
process ``repeat`` times, adds the wall time of each run, takes the median of every figure over
the runs (the project judges its targets on the median of three runs) and returns one JSON-ready
dict; :func:`finish` writes it and prints one markdown table built from the records.

Timings depend on the machine and its load, so the harness also measures the CPU time other
processes used (``/proc/stat`` less this process) just before and during each run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import importlib
import importlib.metadata
import json
import os
import platform
import statistics
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

OTHERS_LIMIT = 0.1  # CPUs busy with other processes above which the timings are flagged
SCHEMA = "sar_gym.benchmarks/1"
DISTRIBUTIONS = ("sar-gym", "numpy", "scipy", "gymnasium", "mujoco",
                 "stable-baselines3", "torch")


@dataclasses.dataclass(frozen=True)
class Target:
    """A target on one figure of a :class:`Row`: ``row.<on> <op> value``.

    Attributes:
        on: ``"sar_gym"`` or ``"ratio"``: the figure the target is about.
        op: ``"<="`` or ``">="``.
        value: the bound.
    """

    on: str
    op: str
    value: float

    def met(self, row: Row) -> bool | None:
        """Whether ``row`` meets the target (None when the figure is missing)."""
        x = getattr(row, self.on)
        if x is None:
            return None
        return bool(x <= self.value if self.op == "<=" else x >= self.value)


@dataclasses.dataclass
class Row:
    """One comparison: sar_gym's figure, the peer's, their ratio and the target.

    Attributes:
        key: stable id, the same in every run (``"env_step.TwoLink-v0"``).
        label: what is compared, for the table.
        unit: unit of ``sar_gym`` and ``peer``: ``ms``, ``us``, ``s``, ``steps/s`` (env-steps per
            second), ``x`` (a growth factor), ``MiB``, ``%`` or ``""`` (a plain number).
        sar_gym: sar_gym's figure (None when it could not be measured).
        peer: the peer's figure, in the same unit (None when there is none).
        ratio: the ratio the row is about (None when there is none).
        ratio_of: what ``ratio`` divides, e.g. ``"sar_gym/peer"``.
        target: the target, or None.
        correctness: a missed target here is a wrong result, not a slow one (exit status 1).
        skipped: why the row (or its peer) did not run; "" when it ran.
        details: the raw measurements (every repeat, medians, sizes) behind the figures.
    """

    key: str
    label: str
    unit: str
    sar_gym: float | None = None
    peer: float | None = None
    ratio: float | None = None
    ratio_of: str = ""
    target: Target | None = None
    correctness: bool = False
    skipped: str = ""
    details: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def met(self) -> bool | None:
        """Whether the target is met; None without a target or a figure."""
        return None if self.target is None else self.target.met(self)

    @property
    def headline(self) -> float | None:
        """The figure the target is about (else the ratio, else sar_gym's figure)."""
        if self.target is not None:
            return getattr(self, self.target.on)
        return self.ratio if self.ratio is not None else self.sar_gym

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, with ``met``."""
        return {**dataclasses.asdict(self), "met": self.met}


Benchmark = Callable[[bool], list[Row]]


# -- timing --------------------------------------------------------------------------------------
def timings(fn: Callable[[], Any], repeat: int, number: int = 1,
            warmup: int = 1) -> tuple[list[float], Any]:
    """Seconds per call of ``fn`` in each of ``repeat`` windows of ``number`` calls, after
    ``warmup`` untimed calls (first-call caches, lazy imports); and the last result."""
    result = None
    for _ in range(warmup):
        result = fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            result = fn()
        samples.append((time.perf_counter() - t0) / number)
    return samples, result


def interleave(windows: Sequence[Callable[[], Any]], repeat: int) -> list[list[Any]]:
    """Call every window ``repeat`` times, round robin (so drift in the machine's speed hits all
    alike); the results per window."""
    out: list[list[Any]] = [[] for _ in windows]
    for _ in range(repeat):
        for results, window in zip(out, windows, strict=True):
            results.append(window())
    return out


def spread(samples: Sequence[float], scale: float = 1.0, best: Callable[..., float] = min
           ) -> dict[str, Any]:
    """``{"best", "median", "samples"}`` of ``samples`` times ``scale``; best is the smallest
    (a time) unless ``best=max`` (a rate)."""
    xs = [x * scale for x in samples]
    return {"best": best(xs), "median": statistics.median(xs), "samples": xs}


# -- the machine ---------------------------------------------------------------------------------
def _busy_cpu_seconds() -> float | None:
    """CPU seconds the whole machine spent busy since boot (Linux ``/proc/stat``)."""
    try:
        ticks = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        return (sum(ticks[:8]) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return None


class OtherLoad:
    """How many CPUs other processes kept busy since construction: the machine's busy CPU time
    less this process's own (:func:`time.process_time`), per wall second."""

    def __init__(self) -> None:
        self._machine = _busy_cpu_seconds()
        self._own = time.process_time()
        self._wall = time.perf_counter()

    def cpus(self) -> float | None:
        """Average CPUs used by other processes so far (None off Linux)."""
        machine, wall = _busy_cpu_seconds(), time.perf_counter() - self._wall
        if machine is None or self._machine is None or wall <= 0:
            return None
        own = time.process_time() - self._own
        return round(max(0.0, (machine - self._machine - own) / wall), 3)


def _loadavg() -> list[float] | None:
    with contextlib.suppress(AttributeError, OSError):
        return [round(x, 2) for x in os.getloadavg()]
    return None


def machine_info() -> dict[str, Any]:
    """Platform, CPU model and counts, the threads a parallel batch steps on
    (:func:`sar_gym.envs.batch.threads`) and Python."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    threads = None
    with contextlib.suppress(ImportError):
        threads = importlib.import_module("sar_gym.envs.batch").threads()
    return {"platform": platform.platform(), "cpu": cpu, "logical_cpus": os.cpu_count(),
            "usable_cpus": usable, "step_threads": threads,
            "python": f"{platform.python_version()} ({platform.python_implementation()})"}


def versions() -> dict[str, str | None]:
    """Installed versions of sar_gym and the libraries it is timed with (None: not installed)."""
    out: dict[str, str | None] = {}
    for dist in DISTRIBUTIONS:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


# -- running -------------------------------------------------------------------------------------
def attempt(key: str, fn: Callable[[], list[Row]]) -> list[Row]:
    """``fn()``, or where it raises, one ``<key>.error`` row with the error's first line (the
    traceback in ``details``): a broken benchmark must not hide the others' figures."""
    try:
        return fn()
    except Exception as e:
        first = "".join(c for c in (str(e).strip().splitlines() or [""])[0] if c.isprintable())
        return [Row(f"{key}.error", key, "", skipped=f"error: {type(e).__name__}: {first[:160]}",
                    details={"traceback": traceback.format_exc()})]


def _run_one(name: str, quick: bool) -> list[Row]:
    """Import benchmark module ``name`` and run it (see :func:`attempt`)."""
    return attempt(name, lambda: importlib.import_module(name).run(quick))


def median_rows(runs: list[list[Row]]) -> list[Row]:
    """One row per key (in first-seen order): the median over the runs of each figure, with the
    per-run headline figures in ``details["runs"]``."""
    by_key: dict[str, list[Row]] = {}
    for rows in runs:
        for row in rows:
            by_key.setdefault(row.key, []).append(row)
    out = []
    for rows in by_key.values():

        def med(field: str, rows: list[Row] = rows) -> float | None:
            xs = [getattr(r, field) for r in rows if getattr(r, field) is not None]
            return statistics.median(xs) if xs else None

        out.append(dataclasses.replace(
            rows[0], sar_gym=med("sar_gym"), peer=med("peer"), ratio=med("ratio"),
            skipped="; ".join(sorted({r.skipped for r in rows if r.skipped})),
            details={"runs": [r.headline for r in rows]}))
    return out


def run_suite(modules: Sequence[str], quick: bool, repeat: int, suite: str,
              wall_target: float | None = None, argv: Sequence[str] = ()) -> dict[str, Any]:
    """Run every benchmark module ``repeat`` times in this process; the JSON-ready result.

    Each run ends with a ``<suite>.wall`` row: its wall time in seconds, with ``wall_target`` as
    its target. ``median`` holds the median over the runs of every row; ``exit_status`` is 1 if a
    correctness row failed in any run, 2 if a benchmark crashed, else 0 (speed targets missed are
    reported, not failed).
    """
    start, started = time.perf_counter(), datetime.datetime.now(datetime.timezone.utc)
    load_before = _loadavg()
    probe = OtherLoad()
    time.sleep(0.5)
    others_before = probe.cpus()
    runs = []
    for _ in range(repeat):
        during, t0 = OtherLoad(), time.perf_counter()
        rows, module_s = [], {}
        for name in modules:
            t1 = time.perf_counter()
            rows += _run_one(name, quick)
            module_s[name] = time.perf_counter() - t1
        wall = time.perf_counter() - t0
        target = None if wall_target is None else Target("sar_gym", "<=", wall_target)
        mode = "--quick" if quick else "full"
        rows.append(Row(f"{suite}.wall", f"wall time of this {mode} run", "s", sar_gym=wall,
                        target=target))
        runs.append({"wall_s": wall, "module_s": module_s, "others_cpus": during.cpus(),
                     "rows": rows})
    median = median_rows([r["rows"] for r in runs])
    all_rows = [row for r in runs for row in r["rows"]]
    wrong = any(r.correctness and r.met is False for r in all_rows)
    crashed = any(r.key.endswith(".error") for r in all_rows)
    return {
        "schema": SCHEMA, "suite": suite, "argv": list(argv), "mode": "quick" if quick else "full",
        "repeat": repeat, "started": started.isoformat(timespec="seconds"),
        "machine": machine_info(), "versions": versions(),
        "load": {"loadavg_before": load_before, "loadavg_after": _loadavg(),
                 "others_cpus_before": others_before, "limit": OTHERS_LIMIT},
        "runs": [{**r, "rows": [row.as_dict() for row in r["rows"]]} for r in runs],
        "median": [row.as_dict() for row in median],
        "total_wall_s": time.perf_counter() - start,
        "exit_status": 1 if wrong else 2 if crashed else 0,
    }


# -- output --------------------------------------------------------------------------------------
def yes(flag: bool | None) -> str:
    """``"yes"`` / ``"NO"`` / ``"-"`` for a met / missed / untargeted row."""
    return "-" if flag is None else ("yes" if flag else "NO")


def fmt(x: float | None, unit: str) -> str:
    """A figure with its unit, e.g. ``"17.5 µs"``, ``"225k/s"``, ``"9.0×"``."""
    if x is None:
        return "-"
    if unit == "steps/s":
        return f"{x / 1e3:,.0f}k/s"
    if unit == "x":
        return f"{x:.1f}×"
    if unit == "":
        return f"{x:.1e}"
    digits = {"ms": 2, "%": 0}.get(unit, 1)
    return f"{x:.{digits}f} {unit.replace('us', 'µs')}".replace(" %", "%")


def _ratio(x: float | None) -> str:
    """A ratio to 3 or 4 significant digits, trailing zeros kept (``"0.400"``, ``"65.6"``)."""
    if x is None:
        return "-"
    return f"{x:.{3 if x < 1 else 2 if x < 10 else 1 if x < 100 else 0}f}"


def markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The markdown table of row dicts (:meth:`Row.as_dict`); a ``runs`` column lists each run's
    headline figure when a row holds several."""
    many = any(len(r["details"].get("runs", ())) > 1 for r in rows)
    head = ["comparison", "sar_gym", "peer", "ratio", "target", "met"] + (["runs"] if many else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        unit, t = r["unit"], r["target"]
        peer = r["skipped"] if r["skipped"] and r["peer"] is None else fmt(r["peer"], unit)
        ratio = "-" if r["ratio"] is None else f"{_ratio(r['ratio'])} {r['ratio_of']}".strip()
        target = "-"
        if t is not None:
            bound = f"{t['value']:g}" if t["on"] == "ratio" else fmt(t["value"], unit)
            target = f"{t['on'].replace('sar_gym', '')} {t['op']} {bound}".strip()
        cells = [r["label"], fmt(r["sar_gym"], unit), peer, ratio,
                 target.replace("<=", "≤").replace(">=", "≥"), yes(r["met"])]
        if many:
            on_ratio = t["on"] == "ratio" if t is not None else r["ratio"] is not None
            cells.append(" / ".join(_ratio(x) if on_ratio else fmt(x, unit)
                                    for x in r["details"].get("runs", ())))
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def module_main(module: str, suite: str, out: str, description: str, quick_help: str,
                argv: list[str] | None = None) -> int:
    """``python -m <module> [--quick] [--repeat K] [--out FILE.json]``: one benchmark module on
    its own, through :func:`run_suite` and :func:`finish`; the exit status."""
    import argparse

    parser = argparse.ArgumentParser(prog=f"python -m {module}", description=description)
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--repeat", type=int, default=1, help="runs; the median is reported")
    parser.add_argument("--out", default=out, help="JSON file ('-': none)")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    result = run_suite([module], args.quick, args.repeat, suite,
                       argv=sys.argv[1:] if argv is None else argv)
    return finish(result, None if args.out == "-" else args.out)


def finish(result: dict[str, Any], out: str | Path | None) -> int:
    """Write ``result`` as JSON to ``out`` (unless None), print the machine, a load warning where
    other processes were busy, and the median table; the exit status."""
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(result, indent=1, allow_nan=True) + "\n")
    m, v = result["machine"], result["versions"]
    print(f"{m['cpu']}, {m['usable_cpus']}/{m['logical_cpus']} CPUs, step threads "
          f"{m['step_threads']}; python {m['python']}; "
          + ", ".join(f"{k} {x or 'not installed'}" for k, x in v.items()))
    others = [result["load"]["others_cpus_before"], *(r["others_cpus"] for r in result["runs"])]
    if any(x is not None and x > OTHERS_LIMIT for x in others):
        print(f"WARNING: other processes used {max(x for x in others if x is not None):.2f} CPUs "
              "(before / during the runs): these timings understate sar_gym and its peers.")
    print(f"{result['mode']} mode, {result['repeat']} run(s), median shown; total wall "
          f"{result['total_wall_s']:.1f} s" + (f"; JSON: {out}" if out is not None else ""))
    print()
    print(markdown(result["median"]))
    print("\nEach figure: the best window of a run (details in the JSON); over several runs, the")
    print("median of each column on its own, and met is judged on that median.")
    for row in result["median"]:
        if row["key"].endswith(".error"):
            print(f"\n{row['label']} crashed: {row['skipped']}", file=sys.stderr)
    return int(result["exit_status"])
