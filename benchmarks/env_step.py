"""``env.step`` of sar_gym's single envs against Gymnasium peers, both from ``gym.make``.

* ``sar_gym/TwoLink-v0`` vs ``Acrobot-v1`` (both a two-link chain integrated with RK4): target
  sar_gym / peer <= 0.4;
* ``sar_gym/FiveLink-v0`` vs ``Swimmer-v5`` (a MuJoCo planar chain): target <= 0.3; the row is
  skipped, with the reason, when MuJoCo is not installed.

Both sides carry the same ``gym.make`` wrappers. Actions are sampled beforehand from the seeded
``action_space``; after untimed warm-up steps each window runs ``steps`` steps from a fresh
episode, resetting when an episode ends. The figures are µs per step with the resets taken out
(best window; the with-resets times and medians are in ``details``); the windows of the two envs
alternate. The peers do different physics per call (Acrobot one RK4 step of 0.2 s, TwoLink and
FiveLink two RK4 substeps of 0.01 s, Swimmer four MuJoCo steps of 0.01 s): the comparison is per
``env.step`` call, what an RL loop pays.
"""

from __future__ import annotations

import gc
import time
from typing import Any

import gymnasium as gym

from benchmarks.harness import Row, Target, interleave, spread

PAIRS = (("sar_gym/TwoLink-v0", "Acrobot-v1", 0.4), ("sar_gym/FiveLink-v0", "Swimmer-v5", 0.3))
SIZES = {True: {"steps": 2000, "repeat": 5, "warmup": 300},
         False: {"steps": 5000, "repeat": 7, "warmup": 1000}}


class Stepper:
    """One env from ``gym.make`` with pre-sampled actions, warmed up; :meth:`window` times one
    window of ``steps`` steps."""

    def __init__(self, env_id: str, steps: int, warmup: int, seed: int = 0,
                 **kwargs: Any) -> None:
        import sar_gym  # noqa: F401  (registers the sar_gym/... ids)

        self.env: gym.Env[Any, Any] = gym.make(env_id, **kwargs)
        self.env.action_space.seed(seed)
        self.actions = [self.env.action_space.sample() for _ in range(steps)]
        self.seed, self.windows = seed, 0
        self.env.reset(seed=seed)
        for k in range(warmup):
            if any(self.env.step(self.actions[k % steps])[2:4]):
                self.env.reset()

    def window(self) -> tuple[float, float, int]:
        """(s per step without resets, s per step with them, resets) of one window."""
        step, reset, clock = self.env.step, self.env.reset, time.perf_counter
        self.windows += 1
        reset(seed=self.seed + self.windows)
        gc.collect()
        resets, reset_s = 0, 0.0
        start = clock()
        for action in self.actions:
            _, _, terminated, truncated, _ = step(action)
            if terminated or truncated:
                t1 = clock()
                reset()
                reset_s += clock() - t1
                resets += 1
        total = clock() - start
        n = len(self.actions)
        return (total - reset_s) / n, total / n, resets


def _summary(windows: list[tuple[float, float, int]], env: gym.Env[Any, Any]) -> dict[str, Any]:
    return {"us_per_step": spread([w[0] for w in windows], 1e6),
            "us_per_step_with_resets": spread([w[1] for w in windows], 1e6),
            "resets": [w[2] for w in windows], "sim_dt": getattr(env.unwrapped, "dt", None)}


def run(quick: bool) -> list[Row]:
    """One row per pair of :data:`PAIRS`."""
    size = SIZES[quick]
    rows = []
    for sar_id, peer_id, target in PAIRS:
        sar = Stepper(sar_id, size["steps"], size["warmup"])
        label = f"`{sar_id.split('/')[1]}` step vs `{peer_id}`"
        key = f"env_step.{sar_id.split('/')[1]}"
        try:
            peer: Stepper | None = Stepper(peer_id, size["steps"], size["warmup"])
        except (ImportError, gym.error.Error, OSError) as e:
            peer, skipped = None, f"skipped: {peer_id} unavailable ({type(e).__name__})"
        runners = [sar] if peer is None else [sar, peer]
        results = interleave([r.window for r in runners], size["repeat"])
        details = {sar_id: _summary(results[0], sar.env), "steps": size["steps"]}
        best = details[sar_id]["us_per_step"]["best"]
        if peer is None:
            rows.append(Row(key, label, "us", best, target=Target("ratio", "<=", target),
                            skipped=skipped, details=details))
        else:
            details[peer_id] = _summary(results[1], peer.env)
            peer_best = details[peer_id]["us_per_step"]["best"]
            rows.append(Row(key, label, "us", best, peer_best, best / peer_best, "sar_gym/peer",
                            Target("ratio", "<=", target), details=details))
        for r in runners:
            r.env.close()
    return rows
