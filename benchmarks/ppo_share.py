"""The share of a PPO training run's wall time spent in the environment.

Usage::

    python -m benchmarks.ppo_share [--quick] [--repeat K] [--out FILE.json]

Trains stable-baselines3 PPO on ``sar_gym/TwoLink-v0`` on the CPU (torch on one thread) for 8192
(``--quick``) or 65536 steps, the env stack wrapped in a timer: ``ppo.env_share`` is 100 x the
seconds spent in its ``reset`` / ``step_async`` / ``step_wait`` over the wall time of
``model.learn``. The env stack and hyperparameters are the project's training setup
(``agents.training.ppo``: the native batch through ``SB3VecEnv``, the residual option, VecMonitor
and VecNormalize as ``hyperparams/ppo.yml`` configures them); where ``agents.training.ppo`` is
unavailable, plain PPO with that file's TwoLink hyperparameters on ``VecNormalize(SB3VecEnv(...))``
(``details["setup"]`` says which). Not part of ``python -m benchmarks`` unless ``--ppo`` is given.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from benchmarks import harness

ENV_ID = "sar_gym/TwoLink-v0"
STEPS = {True: 8192, False: 65536}
# hyperparams/ppo.yml's TwoLink entry, for the fallback without agents.training.ppo
PPO_KWARGS = {"n_steps": 128, "batch_size": 256, "gae_lambda": 0.95, "gamma": 0.99, "n_epochs": 10,
              "learning_rate": 3e-4, "clip_range": 0.2, "max_grad_norm": 0.5,
              "policy_kwargs": {"log_std_init": -1.5, "net_arch": {"pi": [64, 64], "vf": [64, 64]}}}


def _model(seed: int) -> tuple[Any, Any, str]:
    """(PPO model, its timed env stack, setup name)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnvWrapper, VecNormalize

    class Timed(VecEnvWrapper):
        """Adds the seconds spent in the wrapped env to ``self.seconds``."""

        seconds = 0.0

        def _timed(self, fn: Any, *args: Any) -> Any:
            t0 = time.perf_counter()
            out = fn(*args)
            self.seconds += time.perf_counter() - t0
            return out

        def reset(self) -> Any:
            return self._timed(self.venv.reset)

        def step_async(self, actions: Any) -> None:
            self._timed(self.venv.step_async, actions)

        def step_wait(self) -> Any:
            return self._timed(self.venv.step_wait)

    try:
        from agents.training.ppo import load_config, make_model, make_vec_env

        cfg = load_config(ENV_ID)
        venv = Timed(make_vec_env(cfg, cfg.n_envs, seed=seed))
        return make_model(cfg, venv, seed=seed, device="cpu"), venv, "agents.training.ppo"
    except (ImportError, AttributeError, TypeError):
        from sar_gym.envs import SB3VecEnv

        venv = Timed(VecNormalize(SB3VecEnv(ENV_ID, 16, seed)))
        model = PPO("MlpPolicy", venv, seed=seed, device="cpu", **PPO_KWARGS)
        return model, venv, "stable_baselines3.PPO"


def run(quick: bool) -> list[harness.Row]:
    """The ``ppo.env_share`` row."""
    import torch

    torch.set_num_threads(1)
    model, venv, setup = _model(seed=0)
    t0 = time.perf_counter()
    model.learn(STEPS[quick])
    total = time.perf_counter() - t0
    return [harness.Row("ppo.env_share", f"share of a PPO run's wall time spent in the env "
                        f"(`{ENV_ID.split('/')[1]}`)", "%", 100 * venv.seconds / total,
                        details={"learn_s": total, "env_s": venv.seconds,
                                 "timesteps": STEPS[quick], "setup": setup})]


def main(argv: list[str] | None = None) -> int:
    """Entry point; the exit status."""
    return harness.module_main("benchmarks.ppo_share", "ppo", "results/ppo_share.json",
                               __doc__.split("\n\n")[0], f"{STEPS[True]} steps", argv)


if __name__ == "__main__":
    sys.exit(main())
