"""RLlib's sampling throughput on ``sar_gym/FiveLink-v0`` against stable-baselines3's, timed in
the same run.

Usage::

    python -m benchmarks.rllib_sampling [--quick] [--repeat K] [--out FILE.json]

Env steps per second (one env step: every sub-env advanced once; on the per-rod env one step
of every rod) of

* ``rllib_sampling.sample``: RLlib's (``agents.rllib``, single-agent PPO) 2 env runners, each
  holding sar_gym's native vector env of 8 sub-envs (``VECTOR_ENTRY_POINT``), sampling in
  parallel (``EnvRunner.sample``, exploration on; the episodes stay in the runners), against
  SB3 PPO's rollout collection (``collect_rollouts``, 128 steps of 16 envs) on the native batch
  as ``train.py`` builds it (``agents.training.ppo.make_vec_env`` / ``make_model``: ``SB3VecEnv``,
  VecMonitor, VecNormalize, the config's MLP): ratio RLlib / SB3;
* ``rllib_sampling.sample_rods``: the same for RLlib's per-rod multi-agent PPO (2 runners x 8
  ``ParallelPettingZooEnv(sar_gym.parallel_env(...))``, 5 agents per env step), against the
  same SB3 windows;
* ``rllib_sampling.train``: whole training iterations, RLlib's single-agent PPO
  (``Algorithm.train``: sampling, the learner's update and the weight sync, 2048 env steps per
  iteration, 10 epochs of minibatch 256) against SB3's ``model.learn`` with the same batch,
  epochs and minibatch.

The RLlib and SB3 windows alternate (:func:`benchmarks.harness.interleave`); each figure is the
best window. Ray is started in-process (no dashboard) with a logical CPU for each runner and
the learner (both algorithms exist at once, so that all three sampling windows
alternate). Not part of ``python -m benchmarks`` (Ray's start alone takes seconds).
"""

from __future__ import annotations

import sys
import time
from typing import Any

from benchmarks import harness
from benchmarks.harness import Row, interleave, spread

ENV_ID = "sar_gym/FiveLink-v0"
RUNNERS = 2
ENVS_PER_RUNNER = 8
SB3_ENVS = RUNNERS * ENVS_PER_RUNNER  # the same number of sub-envs on both sides
SIZES = {True: {"sample": 2048, "iterations": 1, "repeat": 2},
         False: {"sample": 8192, "iterations": 3, "repeat": 3}}
BATCH = 2048  # env steps per training iteration: hyperparams/ppo.yml's 128 steps x 16 envs


def _rllib_algo(multi_agent: bool) -> Any:
    from agents.distributed import rllib

    if multi_agent:
        rllib.register_rod_env()
    hp = rllib.hyperparams(multi_agent, {"num_envs_per_env_runner": ENVS_PER_RUNNER,
                                         "train_batch_size": BATCH, "minibatch_size": 256})
    return rllib.build_config(ENV_ID, multi_agent=multi_agent, num_env_runners=RUNNERS,
                              seed=0, hp=hp).build_algo()


def _rllib_sample(algo: Any, steps: int) -> Any:
    """A window: every remote runner samples ``steps / RUNNERS`` env steps at once."""
    per_runner = steps // RUNNERS

    def window() -> float:
        t0 = time.perf_counter()
        counts = algo.env_runner_group.foreach_env_runner(
            lambda er: sum(e.env_steps() for e in er.sample(num_timesteps=per_runner)),
            local_env_runner=False)
        return sum(counts) / (time.perf_counter() - t0)

    window()  # warm-up: the first reset, torch's first calls
    return window


def _sb3_model() -> Any:
    from agents.training.ppo import load_config, make_model, make_vec_env

    cfg = load_config(ENV_ID)
    venv = make_vec_env(cfg, SB3_ENVS, seed=0)
    return make_model(cfg, venv, seed=0, device="cpu")


def _sb3_sample(model: Any, steps: int) -> Any:
    """A window: SB3's ``collect_rollouts`` until ``steps`` env steps (whole rollouts)."""
    _, callback = model._setup_learn(10**9, None)
    rollouts = max(1, steps // (model.n_steps * model.n_envs))

    def window() -> float:
        t0 = time.perf_counter()
        for _ in range(rollouts):
            model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
        return rollouts * model.n_steps * model.n_envs / (time.perf_counter() - t0)

    window()
    return window


def run(quick: bool) -> list[Row]:
    """The rows described in the module docstring."""
    import ray
    import torch

    torch.set_num_threads(1)  # as agents.rllib and train.py: small MLPs on few cores
    size = SIZES[quick]
    started = not ray.is_initialized()
    if started:  # logical CPUs for both algorithms' runners (only one samples at a time)
        ray.init(address="local", num_cpus=2 * RUNNERS + 1, include_dashboard=False,
                 logging_level="WARNING")
    try:
        sb3 = _sb3_model()
        single, rods = _rllib_algo(False), _rllib_algo(True)
        sample = interleave([_rllib_sample(single, size["sample"]),
                             _rllib_sample(rods, size["sample"]),
                             _sb3_sample(sb3, size["sample"])], size["repeat"])
        rods.stop()

        its = size["iterations"]

        def rllib_train() -> float:
            t0 = time.perf_counter()
            for _ in range(its):
                single.train()
            return its * BATCH / (time.perf_counter() - t0)

        def sb3_train() -> float:
            t0 = time.perf_counter()
            sb3.learn(its * BATCH, reset_num_timesteps=False)
            return its * BATCH / (time.perf_counter() - t0)

        train = interleave([rllib_train, sb3_train], size["repeat"])
        single.stop()
    finally:
        if started:
            ray.shutdown()
    r_s, r_rod, s_s = (spread(x, best=max) for x in sample)
    r_t, s_t = (spread(x, best=max) for x in train)
    setup = {"env_runners": RUNNERS, "envs_per_runner": ENVS_PER_RUNNER, "sb3_envs": SB3_ENVS,
             "window_env_steps": size["sample"], "sb3_n_steps": sb3.n_steps}
    label = f"`FiveLink-v0`, {RUNNERS} env runners x {ENVS_PER_RUNNER} vs SB3's {SB3_ENVS} envs"
    return [
        Row("rllib_sampling.sample", f"{label}: RLlib sampling (native vector env) vs SB3 "
            "rollouts", "steps/s", r_s["best"], s_s["best"], r_s["best"] / s_s["best"],
            "rllib/sb3", details={"rllib": r_s, "sb3": s_s, **setup}),
        Row("rllib_sampling.sample_rods", f"{label}: RLlib per-rod multi-agent sampling vs SB3 "
            "rollouts", "steps/s", r_rod["best"], s_s["best"], r_rod["best"] / s_s["best"],
            "rllib/sb3", details={"rllib": r_rod, "sb3": s_s, "agents_per_env_step": 5,
                                  **setup}),
        Row("rllib_sampling.train", f"{label}: whole PPO iterations ({BATCH} env steps, 10 "
            "epochs)", "steps/s", r_t["best"], s_t["best"], r_t["best"] / s_t["best"],
            "rllib/sb3", details={"rllib": r_t, "sb3": s_t, "iterations": its, **setup}),
    ]


def main(argv: list[str] | None = None) -> int:
    """Entry point; the exit status."""
    return harness.module_main("benchmarks.rllib_sampling", "rllib_sampling",
                               "results/rllib_sampling.json", __doc__.split("\n\n")[0],
                               "shorter windows, fewer repeats", argv)


if __name__ == "__main__":
    sys.exit(main())
