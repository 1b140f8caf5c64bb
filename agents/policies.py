"""Policies behind one interface: ``predict(raw_obs) -> (actions, None)`` on un-normalised obs.

The evaluation harness steps the raw environment, so every policy sees the same observations:
the analytic controllers read them directly, and a trained PPO model sees them through the
VecNormalize statistics it was trained with (and, for the residual option, adds its correction
to the paper's controller).
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from agents.residual import residual_action
from sar_gym.baselines import DecentralizedController

VECNORMALIZE_FILE = "vecnormalize.pkl"
META_FILE = "policy.json"


class PPOPolicy:
    """A trained PPO model acting on raw observations.

    Args:
        model: the SB3 PPO model.
        obs_rms: VecNormalize's observation statistics (None: the model saw raw observations).
        residual: the baseline it corrects, with ``residual_scale``, for the residual option.
    """

    def __init__(self, model: PPO, obs_rms: Any = None, clip_obs: float = 10.0,
                 epsilon: float = 1e-8, residual: DecentralizedController | None = None,
                 residual_scale: float | None = None, residual_gate: float | None = None) -> None:
        self.model = model
        self.obs_rms = obs_rms
        self.clip_obs = clip_obs
        self.epsilon = epsilon
        self.residual = residual
        self.residual_scale = residual_scale
        self.residual_gate = residual_gate

    def normalize(self, obs: NDArray) -> NDArray[np.float32]:
        if self.obs_rms is None:
            return np.asarray(obs, dtype=np.float32)
        o = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(o, -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        a, _ = self.model.predict(self.normalize(observation), deterministic=deterministic)
        if self.residual is not None:
            a = residual_action(self.residual, observation, a, self.residual_scale,
                                self.residual_gate)
        return np.asarray(a, dtype=np.float32), None

    @classmethod
    def load(cls, model_path: str | Path, env: Any, device: str = "auto") -> PPOPolicy:
        """Load ``model.zip`` with the ``vecnormalize.pkl`` and ``policy.json`` saved beside it."""
        model_path = Path(model_path)
        folder = model_path.parent
        model = PPO.load(model_path, device=device)
        obs_rms, clip_obs, eps = None, 10.0, 1e-8
        vn_path = folder / VECNORMALIZE_FILE
        if vn_path.exists():
            with open(vn_path, "rb") as f:  # VecNormalize's own pickle, read without a venv
                vn: VecNormalize = pickle.load(f)
            if vn.norm_obs:
                obs_rms, clip_obs, eps = vn.obs_rms, vn.clip_obs, vn.epsilon
        meta = json.loads((folder / META_FILE).read_text()) if (folder / META_FILE).exists() else {}
        scale = meta.get("residual_scale")
        gains = meta.get("residual_gains") or {}
        residual = DecentralizedController(env, **gains) if scale is not None else None
        return cls(model, obs_rms, clip_obs, eps, residual, scale, meta.get("residual_gate"))


def baseline_policy(env: Any, kc: float | None = None, kv: float | None = None):
    """The paper's decentralized controller (kc, kv default to the paper's gains)."""
    return DecentralizedController(env, kc=kc, kv=kv)
