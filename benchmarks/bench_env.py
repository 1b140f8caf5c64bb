"""Benchmark: ``env.step`` of sar_gym's single environments versus Gymnasium peers.

Usage::

    python benchmarks/bench_env.py [--steps N] [--repeat R] [--warmup W] [--quick]

In one process this script times ``env.step`` of

* ``gym.make("sar_gym/TwoLink-v0")`` against ``gym.make("Acrobot-v1")`` (both a
  two-link chain integrated with RK4), target sar_gym / peer <= 0.5;
* ``gym.make("sar_gym/FiveLink-v0")`` against ``gym.make("Swimmer-v5")`` (a
  MuJoCo planar chain), target sar_gym / peer <= 0.5.

Both sides of a pair come from ``gym.make`` and so carry the same wrappers
(``TimeLimit``, ``OrderEnforcing``, ``PassiveEnvChecker``). For each env the
actions are sampled beforehand from its seeded ``action_space`` (sampling is
not timed), the env is warmed up first (numba compilation, MuJoCo model load
and first-call caches are excluded), and each repeat runs ``N`` steps,
resetting whenever an episode ends. The window is timed as a whole and the
resets inside it separately, so both "steps only" (window minus resets) and
"with resets" per-step times are reported. The repeats of the two envs of a
pair alternate, so that machine-load drift affects both alike. The target is
judged on the best steps-only time; medians and the with-resets ratio are
printed beside it.

The peers do different amounts of physics per step (printed as the simulated
time per step): Acrobot takes one RK4 step of 0.2 s, TwoLink and FiveLink two
RK4 substeps of 0.01 s, Swimmer four MuJoCo steps of 0.01 s. The comparison is
per ``env.step`` call, which is what an RL loop pays. If MuJoCo is missing the
Swimmer comparison prints ``skipped: ...``.

Exit status is 0 unless an environment fails to run; the ratios, being machine
dependent, do not affect it.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

if __package__ in (None, ""):
    # Run as a script: make the repo root (``sar_gym``, ``benchmarks``) importable.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

importlib.import_module("sar_gym")  # registers the sar_gym/... ids

RATIO_TARGET = 0.5  # sar_gym time per step / peer time per step
PAIRS: tuple[tuple[str, str, str], ...] = (
    ("TwoLink vs Acrobot", "sar_gym/TwoLink-v0", "Acrobot-v1"),
    ("FiveLink vs Swimmer", "sar_gym/FiveLink-v0", "Swimmer-v5"),
)
DEFAULTS = {"steps": 5000, "repeat": 7, "warmup": 1000}
QUICK = {"steps": 2000, "repeat": 5, "warmup": 300}


@dataclass
class StepTiming:
    """Per-step wall times of one env over ``repeat`` windows of ``steps`` steps.

    Attributes:
        env_id: the Gymnasium id.
        steps: ``env.step`` calls per timed window.
        sim_dt: simulated seconds per ``env.step`` (``env.unwrapped.dt``), if known.
        max_episode_steps: the id's truncation length.
        step_us: µs per step, resets excluded, one value per repeat.
        total_us: µs per step, resets included, one value per repeat.
        resets: resets inside each window.
        reset_us: mean µs per reset, over all windows.
    """

    env_id: str
    steps: int
    sim_dt: float | None
    max_episode_steps: int | None
    step_us: list[float] = field(default_factory=list)
    total_us: list[float] = field(default_factory=list)
    resets: list[int] = field(default_factory=list)
    reset_us: float = float("nan")

    @property
    def best(self) -> float:
        """Best µs per step, resets excluded."""
        return min(self.step_us)

    @property
    def median(self) -> float:
        """Median µs per step, resets excluded."""
        return statistics.median(self.step_us)

    @property
    def best_total(self) -> float:
        """Best µs per step, resets included."""
        return min(self.total_us)

    @property
    def median_total(self) -> float:
        """Median µs per step, resets included."""
        return statistics.median(self.total_us)


@dataclass
class PairResult:
    """One sar_gym env against its peer.

    Attributes:
        name: the comparison, e.g. ``"TwoLink vs Acrobot"``.
        sar_gym: timings of the sar_gym env.
        peer: timings of the peer, or None when skipped.
        skipped: why the peer could not run ("" when it ran).
        target: the largest acceptable sar_gym / peer ratio.
    """

    name: str
    sar_gym: StepTiming
    peer: StepTiming | None
    skipped: str = ""
    target: float = RATIO_TARGET

    @property
    def ratio(self) -> float:
        """sar_gym / peer, best steps-only times (nan when skipped)."""
        return self.sar_gym.best / self.peer.best if self.peer else float("nan")

    @property
    def ratio_median(self) -> float:
        """sar_gym / peer, median steps-only times (nan when skipped)."""
        return self.sar_gym.median / self.peer.median if self.peer else float("nan")

    @property
    def ratio_total(self) -> float:
        """sar_gym / peer, best times with resets (nan when skipped)."""
        return self.sar_gym.best_total / self.peer.best_total if self.peer else float("nan")

    @property
    def met(self) -> bool:
        """Whether the best steps-only ratio meets the target."""
        return self.peer is not None and self.ratio <= self.target


class _Runner:
    """One env with its pre-sampled actions, ready to run timed windows."""

    def __init__(self, env_id: str, steps: int, warmup: int, seed: int) -> None:
        self.env: gym.Env[Any, Any] = gym.make(env_id)
        self.env.action_space.seed(seed)
        self.actions = [self.env.action_space.sample() for _ in range(steps)]
        self.seed = seed
        spec = self.env.spec
        dt = getattr(self.env.unwrapped, "dt", None)
        self.timing = StepTiming(
            env_id=env_id,
            steps=steps,
            sim_dt=float(dt) if dt is not None else None,
            max_episode_steps=spec.max_episode_steps if spec else None,
        )
        self._reset_total_s = 0.0
        self._reset_count = 0
        # Warm-up: compile / load everything, including the reset path.
        self.env.reset(seed=seed)
        for k in range(warmup):
            _, _, terminated, truncated, _ = self.env.step(self.actions[k % steps])
            if terminated or truncated:
                self.env.reset()
        self.env.reset()

    def window(self, repeat_index: int) -> None:
        """Run one timed window of ``steps`` steps from a fresh episode; record it."""
        env = self.env
        step = env.step
        reset = env.reset
        clock = time.perf_counter
        env.reset(seed=self.seed + 1 + repeat_index)
        gc.collect()
        reset_s = 0.0
        resets = 0
        start = clock()
        for action in self.actions:
            _, _, terminated, truncated, _ = step(action)
            if terminated or truncated:
                t1 = clock()
                reset()
                reset_s += clock() - t1
                resets += 1
        total_s = clock() - start
        n = len(self.actions)
        self.timing.total_us.append(total_s / n * 1e6)
        self.timing.step_us.append((total_s - reset_s) / n * 1e6)
        self.timing.resets.append(resets)
        self._reset_total_s += reset_s
        self._reset_count += resets
        if self._reset_count:
            self.timing.reset_us = self._reset_total_s / self._reset_count * 1e6

    def close(self) -> None:
        """Close the env."""
        self.env.close()


def time_pair(
    name: str, sar_id: str, peer_id: str, steps: int, repeat: int, warmup: int, seed: int
) -> PairResult:
    """Time ``sar_id`` against ``peer_id``, alternating their repeats.

    A peer that cannot be made (e.g. MuJoCo not installed) is skipped, not fatal.
    """
    sar = _Runner(sar_id, steps, warmup, seed)
    peer: _Runner | None = None
    skipped = ""
    try:
        peer = _Runner(peer_id, steps, warmup, seed)
    except (ImportError, gym.error.Error, OSError, RuntimeError) as e:
        skipped = f"skipped: {peer_id} unavailable ({type(e).__name__}: {e})"
    for r in range(repeat):
        sar.window(r)
        if peer is not None:
            peer.window(r)
    sar.close()
    if peer is not None:
        peer.close()
    return PairResult(name, sar.timing, peer.timing if peer else None, skipped)


def measure(
    steps: int = DEFAULTS["steps"],
    repeat: int = DEFAULTS["repeat"],
    warmup: int = DEFAULTS["warmup"],
    seed: int = 0,
) -> dict[str, PairResult]:
    """Time every pair of :data:`PAIRS`; keyed by the comparison's name."""
    return {
        name: time_pair(name, sar_id, peer_id, steps, repeat, warmup, seed)
        for name, sar_id, peer_id in PAIRS
    }


def _yes(flag: bool) -> str:
    """``"yes"`` / ``"NO"`` for a pass/fail flag."""
    return "yes" if flag else "NO"


def _row(t: StepTiming) -> str:
    """One line of the per-env table."""
    dt = f"{t.sim_dt:g}" if t.sim_dt is not None else "?"
    resets = "/".join(str(r) for r in sorted(set(t.resets)))
    return (
        f"  {t.env_id:<22}{t.best:>9.2f}{t.median:>9.2f}{t.best_total:>10.2f}"
        f"{t.median_total:>9.2f}{t.reset_us:>10.1f}{resets:>8}{dt:>8}"
        f"{t.max_episode_steps or '-':>7}"
    )


def report(results: dict[str, PairResult]) -> None:
    """Print the per-env timings and the ratio of each pair."""
    for res in results.values():
        t = res.sar_gym
        print(f"== env.step {res.name}: {t.steps} steps x {len(t.step_us)} repeats ==")
        print(
            f"  {'env (gym.make)':<22}{'best':>9}{'median':>9}{'best+rst':>10}"
            f"{'med+rst':>9}{'us/reset':>10}{'resets':>8}{'sim dt':>8}{'T max':>7}"
        )
        print(_row(t))
        if res.peer is None:
            print(f"  {res.skipped}")
            print()
            continue
        print(_row(res.peer))
        print("  (us per env.step; best/median exclude resets, +rst include them)")
        print(
            f"  ratio sar_gym / peer: best {res.ratio:.2f} x, median {res.ratio_median:.2f} x, "
            f"with resets {res.ratio_total:.2f} x   "
            f"[target <= {res.target:g} x: {_yes(res.met)}]"
        )
        print()


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, help=f"steps per window ({DEFAULTS['steps']})")
    parser.add_argument("--repeat", type=int, help=f"timed windows per env ({DEFAULTS['repeat']})")
    parser.add_argument("--warmup", type=int, help=f"untimed warm-up steps ({DEFAULTS['warmup']})")
    parser.add_argument("--seed", type=int, default=0, help="action and reset seed (0)")
    parser.add_argument(
        "--quick", action="store_true", help=f"smaller defaults: {QUICK} (about 3 s)"
    )
    args = parser.parse_args(argv)
    base = QUICK if args.quick else DEFAULTS
    steps = args.steps if args.steps is not None else base["steps"]
    repeat = args.repeat if args.repeat is not None else base["repeat"]
    warmup = args.warmup if args.warmup is not None else base["warmup"]
    if steps < 1 or repeat < 1 or warmup < 0:
        parser.error("--steps and --repeat must be >= 1, --warmup >= 0")
    report(measure(steps, repeat, warmup, args.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
