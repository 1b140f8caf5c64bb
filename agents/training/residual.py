"""The residual option: the env receives the analytic controller's action plus a learned correction.

a_env = clip(a_baseline(obs) + scale * w(obs) * a_agent, -1, 1). With a zero correction the agent
*is* the paper's controller, so PPO starts from it and only has to learn what improves on it.
With ``gate`` set, each rod's correction is weighted by w_j = tanh(e_j / gate), where
e_j = sqrt(‖e_c,j‖²/ℓ_j² + (‖e_v,j‖/ℓ_j / GATE_RATE)²) is the rod's normalised tracking error:
the correction fades out on target, so a network's small constant output cannot bias the
steady state.

On joint torques (``action_mode="joint_torque"``, issue 22) the analytic action is the law
mapped onto the motors (:class:`sar_gym.torque_control.TorqueMappedController`, through
:func:`sar_gym.baselines.analytic_controller`), and the action has a row per motor, not per rod:
the motor of row i sits at the tail of rod ``sar_spec.actuated_rods[i]`` and turns it, so its
entries are gated by that rod's w_j (:func:`motor_gate`).

The settings travel as one record, :class:`ResidualSettings` (from the yml's ``env_wrapper``
kwargs, into and out of ``policy.json``); :class:`Residual` binds them to an env. The same rule
serves a single Gymnasium env (:class:`ResidualActionWrapper`, usable as rl-zoo3's
``env_wrapper``) and the native batch (:class:`ResidualVecEnv`, an SB3 ``VecEnvWrapper``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from sar_gym.baselines import analytic_controller
from sar_gym.envs.spec import ObsLayout
from sar_gym.wrappers import ObservedActionWrapper

GATE_RATE = 10.0  # rad/s of rate error that weigh like one rod length of position error


@dataclass(frozen=True)
class ResidualSettings:
    """The residual option's settings.

    Attributes:
        scale: the correction's authority, as a fraction of u_max.
        kc, kv: the baseline's gains (None: the scenario's, the paper's 10 and 10).
        gate: fade the correction out on target (see the module docstring); None: never.
    """

    scale: float = 0.5
    kc: float | None = None
    kv: float | None = None
    gate: float | None = None

    def __post_init__(self) -> None:
        for name in ("scale", "kc", "kv", "gate"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, float(v))
        for name, low in (("scale", 0.0), ("kc", 0.0), ("kv", 0.0), ("gate", 0.0)):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and (v > low if name == "gate" else v >= low)):
                bound = "> 0" if name == "gate" else ">= 0"
                raise ValueError(f"residual {name} must be finite and {bound}, got {v!r}")

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any] | None) -> ResidualSettings:
        """From the yml's
        ``env_wrapper: - agents.training.residual.ResidualActionWrapper: {...}``."""
        kwargs = dict(kwargs or {})
        unknown = set(kwargs) - {"scale", "kc", "kv", "gate"}
        if unknown:
            raise ValueError(f"unknown residual settings {sorted(unknown)}; "
                             "expected scale, kc, kv, gate")
        return cls(**kwargs)

    @classmethod
    def from_meta(cls, meta: dict[str, Any]) -> ResidualSettings | None:
        """From ``policy.json`` (keys ``residual_scale``, ``residual_gains``, ``residual_gate``);
        None for plain PPO."""
        if meta.get("residual_scale") is None:
            return None
        gains = meta.get("residual_gains") or {}
        return cls(meta["residual_scale"], gains.get("kc"), gains.get("kv"),
                   meta.get("residual_gate"))

    def to_meta(self) -> dict[str, Any]:
        """The ``policy.json`` keys :meth:`from_meta` reads."""
        gains = {k: v for k, v in (("kc", self.kc), ("kv", self.kv)) if v is not None}
        return {"residual_scale": self.scale, "residual_gains": gains,
                "residual_gate": self.gate}


def error_gate(obs: NDArray, layout: ObsLayout, gate: float) -> NDArray:
    """w_j = tanh(e_j / gate) per rod, (B, n-1), from the observation's own error terms."""
    o = np.asarray(obs, dtype=float).reshape(-1, layout.size)
    e_c = np.sum((layout.field(o, "direction") - layout.field(o, "desired_direction")) ** 2, -1)
    e_v = np.sum((layout.field(o, "rate") - layout.field(o, "desired_rate")) ** 2, -1)
    return np.tanh(np.sqrt(e_c + e_v / GATE_RATE**2) / gate)


def motor_gate(w: NDArray, actuated_rods: tuple[int, ...] | None) -> NDArray:
    """The gate of each action row: per rod, w (B, n-1), as it is; on joint torques the gate of
    the rod each motor drives, w[:, actuated_rods] (B, len(actuated_rods)). ``actuated_rods``:
    the env's ``sar_spec.actuated_rods`` on joint torques, None on the rods' thrust."""
    return w if actuated_rods is None else w[:, list(actuated_rods)]


def _task_view(env: Any) -> Any:
    """``env``, or for SB3's adapter of the native batch (:class:`sar_gym.envs.SB3VecEnv`, which
    has no ``config`` of its own) its first sub-env's view, which reads like an SAREnv: the
    joint-torque laws read the task's SARSystem from ``unwrapped.config`` (every sub-env shares
    the task)."""
    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "config") and hasattr(env, "get_attr"):
        return env.get_attr("unwrapped", [0])[0]
    return env


class Residual:
    """The residual rule bound to one env (any face: single, vector, SB3): its baseline
    controller and its observation layout."""

    def __init__(self, env: Any, settings: ResidualSettings) -> None:
        self.settings = settings
        spec = env.unwrapped.sar_spec
        self.layout = spec.obs
        # on joint torques a row per motor, each gated by the rod it drives
        self.actuated_rods = (tuple(int(j) for j in spec.actuated_rods)
                              if spec.action_mode == "joint_torque" else None)
        self.baseline = analytic_controller(_task_view(env), settings.kc, settings.kv)

    def action(self, obs: NDArray, correction: NDArray) -> NDArray[np.float32]:
        """clip(baseline(obs) + scale * w * correction, -1, 1), for one observation or a batch."""
        base, _ = self.baseline.predict(obs)
        c = np.clip(np.asarray(correction, dtype=np.float32), -1.0, 1.0)
        s = self.settings
        if s.gate is not None:
            w = motor_gate(error_gate(obs, self.layout, s.gate), self.actuated_rods)
            c = (c.reshape(*w.shape, -1) * w[..., None]).reshape(c.shape)
        return np.clip(base + s.scale * c, -1.0, 1.0).astype(np.float32)


class ResidualActionWrapper(ObservedActionWrapper):
    """Single-env residual wrapper (rl-zoo3's ``env_wrapper``); kwargs as :class:`ResidualSettings`.
    """

    def __init__(self, env: gym.Env, scale: float = 0.5, kc: float | None = None,
                 kv: float | None = None, gate: float | None = None) -> None:
        super().__init__(env)
        self.residual = Residual(env, ResidualSettings(scale, kc, kv, gate))

    def act(self, obs: NDArray, action: NDArray) -> tuple[NDArray, dict[str, Any]]:
        return self.residual.action(obs, action), {}


class ResidualVecEnv(VecEnvWrapper):
    """Batched residual wrapper over an SB3 ``VecEnv`` of sar_gym envs (same rule)."""

    def __init__(self, venv: VecEnv, settings: ResidualSettings) -> None:
        super().__init__(venv)
        self.residual = Residual(venv, settings)
        self._obs: NDArray | None = None

    def reset(self) -> NDArray:
        self._obs = self.venv.reset()
        return self._obs

    def step_async(self, actions: NDArray) -> None:
        self.venv.step_async(self.residual.action(self._obs, actions))

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self._obs = obs  # after a done this is already the next episode's first observation
        return obs, rewards, dones, infos
