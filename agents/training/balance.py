"""``ppo_balanced``'s catch: PPO swings up, the LQR holds (issue 22, SwingUp-v0).

The rule is :meth:`sar_gym.balance.UprightBalance.catch`: where the LQR's cost-to-go of an
observation is below ``level`` its action replaces the policy's. By default it acts in
evaluation only: PPO learns the swing-up as plain PPO does, and the balance is designed apart,
as in Spong's swing-up and balance (1995). ``train: true`` trains through it as well
(:class:`BalanceCatchVecEnv`). That was measured worse on SwingUp-v0 at 1M steps: seed 0,
trained through the catch, was held in 50% of the 30 held-out episodes, against 70% for plain
PPO's seed 0 with the catch added afterwards. A caught step ignores the action PPO sampled, so
its advantage is noise.

:class:`BalanceCatchVecEnv` sits right on the batch, under the residual option's wrapper (which
adds the law to PPO's correction before the catch looks). It reads the raw observations, since
VecNormalize sits above it, and marks caught steps in ``info["balance_caught"]``. The settings
travel as a dict (the config's ``balance``; ``policy.json``'s ``balance``), the way
``ppo_shielded``'s do: :data:`KEYS`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from agents.training.residual import _task_view
from agents.training.resume import WRAPPER_STATE
from sar_gym.balance import CATCH_LEVEL, UprightBalance

# level, state_weights, effort_weight: sar_gym.balance.BalanceCatch's; train: the catch in
# training too (default False)
KEYS = ("level", "state_weights", "effort_weight", "train")


def check_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """The catch's settings as given, checked: ValueError on an unknown key or a bad level."""
    unknown = set(settings) - set(KEYS)
    if unknown:
        raise ValueError(f"unknown balance settings {sorted(unknown)}; expected {KEYS}")
    level = settings.get("level", CATCH_LEVEL)
    if isinstance(level, bool) or not isinstance(level, int | float) \
            or not (np.isfinite(level) and level > 0):
        raise ValueError(f"the catch level must be a finite number > 0, got {level!r}")
    if not isinstance(settings.get("train", False), bool):
        raise ValueError(f"balance train must be true or false, got {settings['train']!r}")
    return dict(settings)


def trains_through(settings: dict[str, Any] | None) -> bool:
    """Whether a config's ``balance`` settings put the catch in the training env."""
    return settings is not None and bool(check_settings(settings).get("train", False))


class Catch:
    """The catch bound to one env (any face: single, vector, SB3)."""

    def __init__(self, env: Any, settings: dict[str, Any]) -> None:
        s = check_settings(settings)
        self.level = float(s.get("level", CATCH_LEVEL))
        kwargs = {k: s[k] for k in ("state_weights", "effort_weight") if k in s}
        self.balance = UprightBalance(_task_view(env), **kwargs)

    def apply(self, obs: NDArray, actions: NDArray) -> tuple[NDArray[np.float32], NDArray]:
        """(the actions to apply, which rows were caught): the LQR's on the caught rows,
        ``actions`` clipped to [−1, 1] elsewhere."""
        return self.balance.catch(obs, np.clip(actions, -1.0, 1.0), self.level)

    def action(self, obs: NDArray, actions: NDArray) -> NDArray[np.float32]:
        """The actions to apply (:meth:`apply` without the flags)."""
        return self.apply(obs, actions)[0]


class BalanceCatchVecEnv(VecEnvWrapper):
    """The catch over an SB3 ``VecEnv`` of sar_gym envs (:class:`Catch`, one rule per batch)."""

    def __init__(self, venv: VecEnv, settings: dict[str, Any]) -> None:
        super().__init__(venv)
        self.catch = Catch(venv, settings)
        self._obs: NDArray | None = None
        self._caught: NDArray[np.bool_] | None = None

    def reset(self) -> NDArray:
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions: NDArray) -> None:
        a, self._caught = self.catch.apply(self._obs, actions)
        self.venv.step_async(a)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for info, c in zip(infos, self._caught, strict=True):
            info["balance_caught"] = bool(c)
        self._obs = obs  # after a done this is already the next episode's first observation
        return obs, rewards, dones, infos


# agents.training.resume checkpoints a training chain wrapper by wrapper
WRAPPER_STATE.setdefault("BalanceCatchVecEnv", ("_obs",))
