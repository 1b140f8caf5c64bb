"""Benchmark: throughput of sar_gym's native vector env versus Gymnasium's SyncVectorEnv.

Usage::

    python benchmarks/bench_vector.py [--num-envs B] [--steps N] [--sync-steps S]
                                      [--repeat R] [--quick]

In one process this script measures env-steps per second (``num_envs`` x
``step()`` calls / wall time) of

* ``gym.make_vec("sar_gym/FiveLink-v0", B, vectorization_mode="vector_entry_point")``,
  the native :class:`sar_gym.SARVectorEnv` (one compiled batched step, numba
  ``prange`` over the cores from 64 sub-envs), target >= 200k env-steps/s (set
  for B = 1024);
* ``gym.make_vec("sar_gym/FiveLink-v0", B, vectorization_mode="sync")``, a
  ``SyncVectorEnv`` of B single ``SAREnv`` (each from ``gym.make``), target
  native / sync >= 5;
* :class:`sar_gym.envs.SB3VecEnv` (stable-baselines3 ``VecEnv`` over the same
  batch), reported without target;
* the native env for B in (1, 16, 256, 1024), as a table.

Autoresets are inside every timed window, at the steady-state rate of one per
sub-env per episode (``max_episode_steps`` = 500; with random actions no
FiveLink episode terminates early, so every episode is 500 steps long):

* native and SB3: the window is ``N`` step calls, by default whole episode
  cycles (NEXT_STEP autoreset: 500 steps + 1 reset step = 501 calls; SB3's
  same-step autoreset: 500), so every sub-env resets inside it;
* sync: stepping 1024 single envs is slow, so its window is shorter (``S``
  calls), and the sub-envs start at staggered points of their episodes, the
  step counters of their ``TimeLimit`` wrappers spread uniformly over 0..499
  (the one private attribute touched; it changes no physics), so about
  B / 501 of them reset at every call.

The resets counted inside each window are printed. Actions are pre-sampled
(a bank of 64 random batches, cycled); warm-up steps (numba compilation,
thread-pool start) are not timed. Best and median over ``R`` repeats; the
repeats of the native, sync and SB3 envs alternate, so drift affects all alike.

Exit status is 0 unless an environment fails to run; the throughputs, being
machine dependent, do not affect it.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit
from numpy.typing import NDArray

if __package__ in (None, ""):
    # Run as a script: make the repo root (``sar_gym``, ``benchmarks``) importable.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

importlib.import_module("sar_gym")  # registers the sar_gym/... ids
_vector = importlib.import_module("sar_gym.envs.vector")
PARALLEL_FROM: int = _vector.PARALLEL_FROM

ENV_ID = "sar_gym/FiveLink-v0"
EPISODE = 500  # max_episode_steps of ENV_ID
NEXT_STEP_CYCLE = EPISODE + 1  # step calls per episode under NEXT_STEP autoreset
THROUGHPUT_TARGET = 200_000.0  # native env-steps/s at 1024 sub-envs
SPEEDUP_TARGET = 5.0  # native / sync
TABLE_SIZES = (1, 16, 256, 1024)
ACTION_BANK = 64
DEFAULTS = {"steps": 2 * NEXT_STEP_CYCLE, "sync_steps": 100, "repeat": 3, "warmup": 20}
QUICK = {"steps": NEXT_STEP_CYCLE, "sync_steps": 20, "repeat": 3, "warmup": 5}


@dataclass
class Throughput:
    """Env-steps per second of one vector env over ``repeat`` windows.

    Attributes:
        label: what was timed.
        num_envs: sub-envs B.
        steps: ``step()`` calls per window.
        rates: env-steps/s, one value per repeat.
        episode_ends: terminated or truncated flags seen in each window (each is one
            autoreset, done on the next call for NEXT_STEP envs, in the same call for SB3).
    """

    label: str
    num_envs: int
    steps: int
    rates: list[float] = field(default_factory=list)
    episode_ends: list[int] = field(default_factory=list)

    @property
    def best(self) -> float:
        """Highest env-steps/s."""
        return max(self.rates)

    @property
    def median(self) -> float:
        """Median env-steps/s."""
        return statistics.median(self.rates)

    @property
    def reset_share(self) -> float:
        """Episode ends per env-step in the median window (1/501 at steady state)."""
        return statistics.median(self.episode_ends) / (self.num_envs * self.steps)


def _action_bank(space: gym.spaces.Box, num_envs: int, seed: int) -> NDArray[np.float32]:
    """``ACTION_BANK`` random action batches of shape (num_envs, *space.shape)."""
    rng = np.random.default_rng(seed)
    shape = (ACTION_BANK, num_envs, *space.shape)
    return rng.uniform(space.low, space.high, size=shape).astype(space.dtype)


class _GymRunner:
    """A Gymnasium vector env, warmed up, with its pre-sampled actions; runs timed windows."""

    def __init__(self, env: gym.vector.VectorEnv, label: str, steps: int, warmup: int,
                 seed: int, before_window: Callable[[], None] | None = None) -> None:
        self.env = env
        self.seed = seed
        self.before_window = before_window
        self.actions = _action_bank(env.single_action_space, env.num_envs, seed)
        self.result = Throughput(label, env.num_envs, steps)
        env.reset(seed=seed)
        for k in range(warmup):
            env.step(self.actions[k % ACTION_BANK])

    def window(self, repeat_index: int) -> None:
        """Time ``steps`` calls from a fresh reset; record the rate and the episode ends."""
        env, actions, num = self.env, self.actions, self.env.num_envs
        env.reset(seed=self.seed + repeat_index * num)
        if self.before_window is not None:
            self.before_window()
        gc.collect()
        step = env.step
        ends = 0
        start = time.perf_counter()
        for k in range(self.result.steps):
            _, _, terminated, truncated, _ = step(actions[k % ACTION_BANK])
            ends += int(np.count_nonzero(terminated | truncated))
        wall = time.perf_counter() - start
        self.result.rates.append(num * self.result.steps / wall)
        self.result.episode_ends.append(ends)

    def close(self) -> None:
        """Close the env."""
        self.env.close()


class _SB3Runner:
    """:class:`sar_gym.envs.SB3VecEnv`, warmed up; runs timed windows like :class:`_GymRunner`."""

    def __init__(self, num_envs: int, steps: int, warmup: int, seed: int) -> None:
        envs = importlib.import_module("sar_gym.envs")
        self.env = envs.SB3VecEnv(ENV_ID, num_envs, seed=seed)
        self.seed = seed
        self.actions = _action_bank(self.env.action_space, num_envs, seed)
        self.result = Throughput("SB3VecEnv", num_envs, steps)
        self.env.reset()
        for k in range(warmup):
            self.env.step(self.actions[k % ACTION_BANK])

    def window(self, repeat_index: int) -> None:
        """Time ``steps`` calls from a fresh reset; record the rate and the episode ends."""
        env, actions, num = self.env, self.actions, self.env.num_envs
        env.seed(self.seed + repeat_index * num)
        env.reset()
        gc.collect()
        ends = 0
        start = time.perf_counter()
        for k in range(self.result.steps):
            env.step_async(actions[k % ACTION_BANK])
            _, _, dones, _ = env.step_wait()
            ends += int(np.count_nonzero(dones))
        wall = time.perf_counter() - start
        self.result.rates.append(num * self.result.steps / wall)
        self.result.episode_ends.append(ends)

    def close(self) -> None:
        """Close the env."""
        self.env.close()


def _stagger(env: gym.vector.SyncVectorEnv) -> None:
    """Spread the sub-envs' ``TimeLimit`` step counters uniformly over 0..EPISODE-1."""
    num = env.num_envs
    for i, sub in enumerate(env.envs):
        wrapper: Any = sub
        while not isinstance(wrapper, TimeLimit):
            if not isinstance(wrapper, gym.Wrapper):
                raise RuntimeError(f"no TimeLimit wrapper around sub-env {i}: {sub}")
            wrapper = wrapper.env
        wrapper._elapsed_steps = (i * EPISODE) // num


def native_runner(num_envs: int, steps: int, warmup: int, seed: int = 0) -> _GymRunner:
    """``make_vec(..., vectorization_mode="vector_entry_point")``, ready to time."""
    env = gym.make_vec(ENV_ID, num_envs, vectorization_mode="vector_entry_point")
    return _GymRunner(env, "native SARVectorEnv", steps, warmup, seed)


def sync_runner(num_envs: int, steps: int, warmup: int, seed: int = 0) -> _GymRunner:
    """``make_vec(..., vectorization_mode="sync")``, sub-envs staggered before each window."""
    env = gym.make_vec(ENV_ID, num_envs, vectorization_mode="sync")
    return _GymRunner(env, "SyncVectorEnv of SAREnv", steps, warmup, seed,
                      before_window=lambda: _stagger(env))


def sb3_runner(num_envs: int, steps: int, warmup: int, seed: int = 0) -> _SB3Runner | str:
    """:class:`sar_gym.envs.SB3VecEnv` ready to time, or a "skipped: ..." line without SB3."""
    try:
        return _SB3Runner(num_envs, steps, warmup, seed)
    except (ImportError, gym.error.Error) as e:
        return f"skipped: SB3VecEnv unavailable ({type(e).__name__}: {e})"


def time_runners(runners: list[_GymRunner | _SB3Runner], repeat: int) -> list[Throughput]:
    """Run ``repeat`` windows of every runner, alternating them so that drift in the machine's
    speed affects all alike; close them; their throughputs."""
    for r in range(repeat):
        for runner in runners:
            runner.window(r)
    for runner in runners:
        runner.close()
    return [runner.result for runner in runners]


def native_throughput(
    num_envs: int, steps: int, repeat: int, warmup: int, seed: int = 0
) -> Throughput:
    """Env-steps/s of the native vector env alone."""
    return time_runners([native_runner(num_envs, steps, warmup, seed)], repeat)[0]


@dataclass
class VectorResult:
    """Everything :func:`measure` timed.

    Attributes:
        native, sync: the headline pair at ``num_envs``.
        sb3: SB3VecEnv at ``num_envs``, or the line saying why it was skipped.
        table: native throughput per sub-env count.
    """

    native: Throughput
    sync: Throughput
    sb3: Throughput | str
    table: dict[int, Throughput]

    @property
    def speedup(self) -> float:
        """Native / sync, best throughputs."""
        return self.native.best / self.sync.best

    @property
    def speedup_median(self) -> float:
        """Native / sync, median throughputs."""
        return self.native.median / self.sync.median

    @property
    def throughput_met(self) -> bool:
        """Native best throughput >= :data:`THROUGHPUT_TARGET`."""
        return self.native.best >= THROUGHPUT_TARGET

    @property
    def speedup_met(self) -> bool:
        """Native / sync >= :data:`SPEEDUP_TARGET`."""
        return self.speedup >= SPEEDUP_TARGET


def measure(
    num_envs: int = 1024,
    steps: int = DEFAULTS["steps"],
    sync_steps: int = DEFAULTS["sync_steps"],
    repeat: int = DEFAULTS["repeat"],
    warmup: int = DEFAULTS["warmup"],
    sizes: tuple[int, ...] = TABLE_SIZES,
    seed: int = 0,
) -> VectorResult:
    """Time the native, sync and SB3 vector envs at ``num_envs`` (their repeats alternate) and
    the native one at every size of ``sizes`` (the ``num_envs`` measurement is reused there)."""
    native = native_runner(num_envs, steps, warmup, seed)
    sync = sync_runner(num_envs, sync_steps, warmup, seed)
    sb3 = sb3_runner(num_envs, steps, warmup, seed)
    runners: list[_GymRunner | _SB3Runner] = [native, sync]
    if not isinstance(sb3, str):
        runners.append(sb3)
    times = time_runners(runners, repeat)
    native_t, sync_t = times[0], times[1]
    sb3_t: Throughput | str = sb3 if isinstance(sb3, str) else times[2]
    table = {
        n: native_t if n == num_envs else native_throughput(n, steps, repeat, warmup, seed)
        for n in sorted({*sizes, num_envs})
    }
    return VectorResult(native_t, sync_t, sb3_t, table)


def _yes(flag: bool) -> str:
    """``"yes"`` / ``"NO"`` for a pass/fail flag."""
    return "yes" if flag else "NO"


def _line(t: Throughput) -> str:
    """One line of the headline table."""
    return (
        f"  {t.label:<26}{t.best:>12,.0f}{t.median:>12,.0f}{t.steps:>7}"
        f"{statistics.median(t.episode_ends):>8.0f}{t.reset_share * 1e3:>9.2f}"
    )


def report(res: VectorResult) -> None:
    """Print the headline comparison and the native scaling table."""
    n = res.native.num_envs
    print(f"== vector {ENV_ID}, {n} sub-envs, {len(res.native.rates)} repeats ==")
    print(
        f"  {'vector env':<26}{'best/s':>12}{'median/s':>12}{'calls':>7}"
        f"{'resets':>8}{'rst/1k':>9}"
    )
    print(_line(res.native))
    print(_line(res.sync))
    if isinstance(res.sb3, str):
        print(f"  SB3VecEnv: {res.sb3}")
    else:
        print(_line(res.sb3))
    print(
        "  (env-steps/s = sub-envs x step calls / s; resets = episode ends in the window,\n"
        "   autoreset included in the timing; rst/1k = resets per 1000 env-steps, 2.00 at\n"
        f"   steady state; sync sub-envs start staggered over their {EPISODE}-step episodes)"
    )
    print(
        f"  native throughput at {n}: {res.native.best:,.0f} env-steps/s   "
        f"[target >= {THROUGHPUT_TARGET:,.0f}: {_yes(res.throughput_met)}]"
    )
    print(
        f"  native / sync: best {res.speedup:.1f} x, median {res.speedup_median:.1f} x   "
        f"[target >= {SPEEDUP_TARGET:g} x: {_yes(res.speedup_met)}]"
    )
    print()
    print(f"== native SARVectorEnv scaling ({res.native.steps} calls per window) ==")
    print(f"  {'num_envs':>8}{'prange':>8}{'best/s':>12}{'median/s':>12}{'us/call':>10}")
    for size, t in res.table.items():
        par = _yes(size >= PARALLEL_FROM).replace("NO", "no")
        print(
            f"  {size:>8}{par:>8}{t.best:>12,.0f}{t.median:>12,.0f}"
            f"{size / t.best * 1e6:>10.1f}"
        )
    print()


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--num-envs", type=int, default=1024, help="sub-envs (1024)")
    parser.add_argument(
        "--steps", type=int,
        help=f"step calls per native/SB3 window ({DEFAULTS['steps']}; > {EPISODE} for resets)",
    )
    parser.add_argument(
        "--sync-steps", type=int, help=f"step calls per sync window ({DEFAULTS['sync_steps']})"
    )
    parser.add_argument("--repeat", type=int, help=f"timed windows ({DEFAULTS['repeat']})")
    parser.add_argument("--warmup", type=int, help=f"untimed warm-up calls ({DEFAULTS['warmup']})")
    parser.add_argument("--seed", type=int, default=0, help="action and reset seed (0)")
    parser.add_argument(
        "--quick", action="store_true", help=f"smaller defaults: {QUICK} (about 25 s)"
    )
    args = parser.parse_args(argv)
    base = QUICK if args.quick else DEFAULTS

    def pick(value: int | None, key: str) -> int:
        return value if value is not None else base[key]

    steps, sync_steps = pick(args.steps, "steps"), pick(args.sync_steps, "sync_steps")
    repeat, warmup = pick(args.repeat, "repeat"), pick(args.warmup, "warmup")
    if min(args.num_envs, steps, sync_steps, repeat) < 1 or warmup < 0:
        parser.error("--num-envs, --steps, --sync-steps, --repeat must be >= 1, --warmup >= 0")
    if steps <= EPISODE:
        print(f"note: --steps {steps} <= {EPISODE}: the native windows hold no autoreset")
    report(measure(args.num_envs, steps, sync_steps, repeat, warmup, seed=args.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
