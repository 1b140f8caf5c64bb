"""Safety-Gymnasium's step on sar_gym's envs: the cost as a separate return value.

Safety-Gymnasium 1.0 (and so OmniSafe, FSRL) steps an env as
``obs, reward, cost, terminated, truncated, info = env.step(action)``. Its own conversion wrapper,
``safety_gymnasium.wrappers.Gymnasium2SafetyGymnasium`` (``wrappers/gymnasium_conversion.py``),
takes the cost from ``info["cost"]`` of a Gymnasium env's 5-tuple and leaves ``info`` as it is;
:class:`SafetyStep` does exactly that. Safety-Gymnasium itself pins gymnasium 0.28.1 and cannot be
installed beside gymnasium 1.x, so it is not imported here.

sar_gym's envs report ``info["cost"]`` (1.0 when any rod pair or rod-obstacle clearance was
negative at any RK4 substep of the control period, else 0.0) when they are made with
``collisions="cost"`` (the default on the ``Safe*`` ids) or ``"terminate"``; with
``collisions="off"`` (the default elsewhere) there is no cost, and :class:`SafetyStep` refuses
the env. :class:`SafetyVectorStep` is the same for a Gymnasium vector env
(:class:`~sar_gym.envs.SARVectorEnv`), whose ``info["cost"]`` is a (B,) array.

    env = SafetyStep(gym.make("sar_gym/FiveLink-v0", collisions="cost"))
    obs, info = env.reset(seed=0)
    obs, reward, cost, terminated, truncated, info = env.step(env.action_space.sample())

:class:`ObservedActionWrapper` is the other kind of step wrapper here: one whose action depends
on the observation it answers (Gymnasium's ``ActionWrapper`` does not see it). The LQR catch
(:class:`sar_gym.balance.BalanceCatch`) and the residual option
(``agents.training.residual.ResidualActionWrapper``) are two.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

__all__ = ["ObservedActionWrapper", "SafetyStep", "SafetyVectorStep"]

NO_COST = ("the env reports no info['cost']: make it with collisions='cost' (or 'terminate'), "
           "e.g. gym.make('sar_gym/FiveLink-v0', collisions='cost'); the sar_gym/Safe* ids "
           "have it by default")


def _check_collisions(env: Any, what: str) -> None:
    """ValueError for a sar_gym env made with ``collisions="off"`` (no cost to return): its
    ``collisions``, or its config's (the vector env's). An env with neither (not a sar_gym env)
    is checked at its first step instead."""
    u = getattr(env, "unwrapped", env)
    mode = getattr(u, "collisions", None) or getattr(getattr(u, "config", None), "collisions",
                                                     None)
    if isinstance(mode, str) and mode == "off":
        raise ValueError(f"{what} needs a cost, but the env has collisions='off': {NO_COST}")


class SafetyStep(gym.Wrapper):
    """A Gymnasium env stepped as Safety-Gymnasium steps: ``step`` returns the 6-tuple
    ``(obs, reward, cost, terminated, truncated, info)`` with ``cost = info["cost"]`` (and
    ``info`` unchanged), as Safety-Gymnasium 1.0's ``Gymnasium2SafetyGymnasium``; ``reset`` is
    Gymnasium's ``(obs, info)``.

    Args:
        env: an env whose ``info`` has ``"cost"``: a sar_gym env made with ``collisions="cost"``
            or ``"terminate"``.

    Raises:
        ValueError: at construction for a sar_gym env with ``collisions="off"``, and at a step
            whose ``info`` has no ``"cost"``; both say to pass ``collisions="cost"``.
    """

    def __init__(self, env: gym.Env) -> None:
        _check_collisions(env, "SafetyStep")
        super().__init__(env)

    def step(self, action: Any) -> tuple[Any, float, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        try:
            cost = info["cost"]
        except KeyError as e:
            raise ValueError(f"SafetyStep: {NO_COST}") from e
        return obs, reward, cost, terminated, truncated, info


class SafetyVectorStep(gym.vector.VectorWrapper):
    """:class:`SafetyStep` for a Gymnasium vector env: ``step`` returns
    ``(obs, rewards, costs, terminations, truncations, infos)`` with ``costs = infos["cost"]``,
    a (B,) float64 array, as Safety-Gymnasium's vector envs return them.

    Raises:
        ValueError: as :class:`SafetyStep`.
    """

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        _check_collisions(env, "SafetyVectorStep")
        super().__init__(env)

    def step(self, actions: Any) -> tuple[Any, Any, np.ndarray, Any, Any, dict[str, Any]]:
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        try:
            costs = np.asarray(infos["cost"], dtype=np.float64)
        except KeyError as e:
            raise ValueError(f"SafetyVectorStep: {NO_COST}") from e
        return obs, rewards, costs, terminations, truncations, infos


class ObservedActionWrapper(gym.Wrapper):
    """A wrapper whose action is a function of the policy's action and of the observation it
    answers: subclasses define ``act(obs, action) -> (the env's action, keys to add to info)``.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._obs: NDArray | None = None

    def act(self, obs: NDArray, action: NDArray) -> tuple[NDArray, dict[str, Any]]:
        raise NotImplementedError

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: NDArray):
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a, extra = self.act(self._obs, action)
        obs, reward, terminated, truncated, info = self.env.step(a)
        self._obs = obs
        return obs, reward, terminated, truncated, {**info, **extra} if extra else info
