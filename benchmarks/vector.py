"""Throughput of sar_gym's native vector env against Gymnasium's ``SyncVectorEnv`` and the SB3
adapter, at 1024 ``sar_gym/FiveLink-v0`` sub-envs.

Env-steps per second = sub-envs x ``step()`` calls / wall seconds, for

* the native env, ``gym.make_vec(ENV_ID, 1024, vectorization_mode="vector_entry_point")``:
  target >= 350k env-steps/s (``vector.native``);
* a ``SyncVectorEnv`` of 1024 single envs, ``vectorization_mode="sync"``: target native / sync >= 8
  (``vector.sync``);
* ``sar_gym.envs.SB3VecEnv(ENV_ID, 1024, seed)``, the stable-baselines3 adapter over the native
  batch, without target (``vector.sb3``);
* in full mode, the native env at 1, 16 and 256 sub-envs too, without target.

Actions are pre-sampled (a bank of 64 batches, cycled) and warm-up calls are untimed. Full mode's
native and SB3 windows are two whole episode cycles (NEXT_STEP autoreset: 500 steps + 1 reset
call), so every sub-env resets inside them; quick mode's are 100 calls, with no autoreset in them.
The sync sub-envs start each window spread uniformly over their 500-step episodes (their
``TimeLimit`` counters are set, which changes no physics), so about 1024 / 501 reset per call.
Figures are the best window; the windows of the three envs alternate.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit

from benchmarks.harness import Row, Target, interleave, spread

ENV_ID = "sar_gym/FiveLink-v0"
NUM_ENVS = 1024
EPISODE = 500  # max_episode_steps of ENV_ID
THROUGHPUT_TARGET = 350_000.0
SPEEDUP_TARGET = 8.0
SIZES = {True: {"steps": 100, "sync_steps": 10, "repeat": 3, "warmup": 5, "table": ()},
         False: {"steps": 2 * (EPISODE + 1), "sync_steps": 100, "repeat": 3, "warmup": 20,
                 "table": (1, 16, 256)}}


def _stagger(env: Any) -> None:
    """Spread a SyncVectorEnv's ``TimeLimit`` step counters uniformly over 0..EPISODE-1."""
    for i, sub in enumerate(env.envs):
        while not isinstance(sub, TimeLimit):
            sub = sub.env
        sub._elapsed_steps = (i * EPISODE) // env.num_envs


def windowed(env: Any, steps: int, warmup: int, seed: int = 0, sb3: bool = False,
             before: Callable[[], None] | None = None) -> Callable[[], tuple[float, int]]:
    """Warm ``env`` up; a function timing one window of ``steps`` calls from a fresh reset, which
    returns (env-steps/s, episode ends seen). ``sb3``: a stable-baselines3 VecEnv."""
    space = env.action_space if sb3 else env.single_action_space
    rng = np.random.default_rng(seed)
    bank = rng.uniform(space.low, space.high, (64, env.num_envs, *space.shape)).astype(space.dtype)
    if sb3:
        env.reset()
        step = env.step
    else:
        env.reset(seed=seed)

        def step(action: np.ndarray) -> Any:
            _, r, terminated, truncated, info = env.step(action)
            return None, r, terminated | truncated, info

    for k in range(warmup):
        step(bank[k % 64])

    def window() -> tuple[float, int]:
        if sb3:
            env.reset()
        else:
            env.reset(seed=seed)
        if before is not None:
            before()
        gc.collect()
        ends, start = 0, time.perf_counter()
        for k in range(steps):
            ends += int(np.count_nonzero(step(bank[k % 64])[2]))
        return env.num_envs * steps / (time.perf_counter() - start), ends

    return window


def run(quick: bool) -> list[Row]:
    """The rows described in the module docstring."""
    import sar_gym.envs

    size = SIZES[quick]
    steps, warmup = size["steps"], size["warmup"]
    native = gym.make_vec(ENV_ID, NUM_ENVS, vectorization_mode="vector_entry_point")
    # A TimeLimit per sub-env (the env also truncates itself at the same 500 steps), so that
    # _stagger can spread their episode ends as the native env's autoresets are spread.
    sync = gym.make_vec(ENV_ID, NUM_ENVS, vectorization_mode="sync", max_episode_steps=EPISODE)
    windows = [windowed(native, steps, warmup),
               windowed(sync, size["sync_steps"], warmup, before=lambda: _stagger(sync))]
    sb3, skipped = None, ""
    try:
        sb3 = sar_gym.envs.SB3VecEnv(ENV_ID, NUM_ENVS, 0)
        windows.append(windowed(sb3, steps, warmup, sb3=True))
    except ImportError as e:
        skipped = f"skipped: stable-baselines3 unavailable ({e})"
    results = interleave(windows, size["repeat"])
    for env in (native, sync, sb3):
        if env is not None:
            env.close()
    stats = [{"steps_per_s": spread([r[0] for r in res], best=max),
              "episode_ends": [r[1] for r in res]} for res in results]
    nat, syn = (s["steps_per_s"]["best"] for s in stats[:2])
    details = {"native": stats[0], "sync": stats[1], "steps": steps,
               "sync_steps": size["sync_steps"]}
    label = f"{NUM_ENVS} `FiveLink-v0`"
    rows = [
        Row("vector.sync", f"{label}: native vector env vs `SyncVectorEnv`", "steps/s", nat, syn,
            nat / syn, "native/sync", Target("ratio", ">=", SPEEDUP_TARGET), details=details),
        Row("vector.native", f"{label}: native throughput", "steps/s", nat,
            target=Target("sar_gym", ">=", THROUGHPUT_TARGET)),
        Row("vector.sb3", f"{label} through the SB3 adapter", "steps/s",
            stats[2]["steps_per_s"]["best"] if sb3 else None, nat if sb3 else None,
            stats[2]["steps_per_s"]["best"] / nat if sb3 else None, "sb3/native",
            skipped=skipped, details={"sb3": stats[2]} if sb3 else {}),
    ]
    for n in size["table"]:
        env = gym.make_vec(ENV_ID, n, vectorization_mode="vector_entry_point")
        rates = [r[0] for r in interleave([windowed(env, steps, warmup)], size["repeat"])[0]]
        env.close()
        rows.append(Row(f"vector.native_{n}", f"{n} `FiveLink-v0`: native throughput", "steps/s",
                        max(rates), details={"steps_per_s": spread(rates, best=max)}))
    return rows
