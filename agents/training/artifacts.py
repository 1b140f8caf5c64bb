"""The files a training run leaves in its folder, found and checked before anything runs.

| file | written by | read with |
|---|---|---|
| ``model.zip`` | SB3's ``PPO.save`` | ``PPO.load`` (holds cloudpickle: trusted files only) |
| ``vecnormalize.pkl`` | ``VecNormalize.save`` | ``VecNormalize.load`` (a pickle: the same) |
| ``policy.json`` | :func:`write_meta` | :func:`find_run` (plain JSON) |
| ``rllib.json``, ``checkpoint/`` | ``python -m agents.rllib`` | :func:`is_rllib_run`, then
``agents.distributed.rllib.RLlibPolicy.load`` (``checkpoint/module.pt``, a torch state_dict read
with ``weights_only=True``, and ``module.json``; an older run's RLlib checkpoint holds pickles:
trusted files only) |

``policy.json`` holds ``env_id``, the residual settings (``residual_scale``, ``residual_gains``,
``residual_gate``: :meth:`ResidualSettings.to_meta`), ``tuned_gains``, ``config``, ``seed`` and
``policy`` (``"mlp"``, or ``"rod"``: a per-rod model, which acts on any tree), and for
``ppo_balanced`` ``balance`` (the LQR catch's settings). A run whose
``config`` normalised the observations (``norm_obs``) cannot be evaluated without its
``vecnormalize.pkl`` (:attr:`SavedRun.norm_obs`).
"""

from __future__ import annotations

import ast
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.training.residual import ResidualSettings

MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.pkl"
META_FILE = "policy.json"
RLLIB_META_FILE = "rllib.json"  # an agents.rllib run folder: this file and RLLIB_CHECKPOINT/
RLLIB_CHECKPOINT = "checkpoint"
REPO = Path(__file__).resolve().parents[2]


class ModelEnvMismatch(ValueError):
    """A saved model evaluated on an env it was not trained on."""


@dataclass(frozen=True)
class SavedRun:
    """A training run's folder: its ``model.zip`` and what ``policy.json`` says about it."""

    model: Path
    meta: dict[str, Any]

    @property
    def folder(self) -> Path:
        return self.model.parent

    @property
    def env_id(self) -> str | None:
        return self.meta.get("env_id")

    @property
    def residual(self) -> ResidualSettings | None:
        return ResidualSettings.from_meta(self.meta)

    @property
    def per_rod(self) -> bool:
        """A per-rod model (agents/training/rod_policy.py): it acts on any tree that observes
        itself."""
        return self.meta.get("policy") == "rod"

    def env_kwargs(self, env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
        """The env kwargs this run's model needs on top of ``env_kwargs``: a per-rod model reads
        the tree from the observation (``observe_tree=True``)."""
        kwargs = dict(env_kwargs or {})
        if self.per_rod:
            kwargs.setdefault("observe_tree", True)
        return kwargs

    @property
    def norm_obs(self) -> bool:
        """Whether the model saw normalised observations: its config's ``normalize`` (rl-zoo3's
        forms, as :func:`agents.training.ppo.load_config` reads them) has ``norm_obs`` on,
        VecNormalize's default. A per-rod model never does
        (:func:`agents.training.ppo.with_policy`)."""
        if self.per_rod:
            return False
        config = self.meta.get("config")
        value = config.get("normalize", False) if isinstance(config, dict) else False
        try:
            value = ast.literal_eval(value) if isinstance(value, str) else value
        except (ValueError, SyntaxError) as e:
            raise ValueError(f"{self.folder / META_FILE}: config.normalize {value!r} is not a "
                             f"literal ({e})") from e
        if isinstance(value, dict):
            return bool(value.get("norm_obs", True))
        return value is True

    @property
    def vecnormalize(self) -> Path | None:
        path = self.folder / VECNORMALIZE_FILE
        return path if path.is_file() else None

    def check_env(self, env_id: str) -> None:
        """ModelEnvMismatch unless ``policy.json`` names ``env_id`` (or names no env); a per-rod
        model fits every env."""
        if self.env_id is not None and self.env_id != env_id and not self.per_rod:
            raise ModelEnvMismatch(
                f"{self.model} was trained on {self.env_id} (its {META_FILE}), not on {env_id}: "
                f"evaluate it with --env {self.env_id}, or pass a model trained on {env_id}")


def find_run(path: str | Path) -> SavedRun:
    """The run at ``path``: a train.py folder ``DIR``, ``DIR/model.zip`` or ``DIR/model`` (SB3's
    name without ``.zip``). FileNotFoundError saying what was expected otherwise."""
    path = Path(path)
    if path.is_dir():
        model = path / MODEL_FILE
        if not model.is_file():
            raise FileNotFoundError(f"{path} is a folder without {MODEL_FILE}; expected a "
                                    f"train.py output folder (holding {MODEL_FILE}, "
                                    f"{VECNORMALIZE_FILE} and {META_FILE}) or a model's .zip")
    elif path.is_file():
        model = path
    elif path.suffix != ".zip" and path.with_name(path.name + ".zip").is_file():
        model = path.with_name(path.name + ".zip")
    else:
        raise FileNotFoundError(f"no model at {path}; expected a train.py output folder DIR, "
                                f"DIR/{MODEL_FILE} or DIR/model")
    meta_path = model.parent / META_FILE
    return SavedRun(model, read_json(meta_path) if meta_path.is_file() else {})


def read_json(path: Path) -> dict[str, Any]:
    """The JSON object in ``path``; ValueError naming the file otherwise."""
    try:
        value = json.loads(Path(path).read_text())
    except ValueError as e:  # JSONDecodeError, UnicodeDecodeError
        raise ValueError(f"{path} is not valid JSON ({' '.join(str(e).split())})") from e
    if not isinstance(value, dict):
        raise ValueError(f"{path} must hold a JSON object, not {type(value).__name__}")
    return value


def is_rllib_run(path: str | Path) -> bool:
    """Whether ``path`` is an ``agents.rllib`` run folder (``rllib.json`` and ``checkpoint/``),
    told apart without importing Ray."""
    path = Path(path)
    return (path / RLLIB_META_FILE).is_file() and (path / RLLIB_CHECKPOINT).is_dir()


def write_meta(folder: Path, env_id: str, residual: ResidualSettings | None,
               tuned_gains: dict[str, Any] | None, config: dict[str, Any], seed: int,
               variant: str | None = None, env_kwargs: dict[str, Any] | None = None,
               train_env_kwargs: dict[str, Any] | None = None, policy: str = "mlp",
               balance: dict[str, Any] | None = None) -> Path:
    """``policy.json``: what evaluating the run's model needs besides the model itself, and
    what it was trained as (``variant``, ``policy``, the task's ``env_kwargs``, the training
    env's; ``balance``: the LQR catch a ``ppo_balanced`` run acts through, only where set)."""
    residual_keys = (residual.to_meta() if residual is not None else
                     {"residual_scale": None, "residual_gains": {}, "residual_gate": None})
    meta = {"env_id": env_id, **residual_keys, "tuned_gains": tuned_gains, "config": config,
            "seed": seed, "variant": variant, "env_kwargs": env_kwargs or {},
            "train_env_kwargs": train_env_kwargs or {}, "policy": policy}
    if balance is not None:
        meta["balance"] = dict(balance)
    path = Path(folder) / META_FILE
    path.write_text(json.dumps(meta, indent=2))
    return path


def portable_path(path: str | Path, out: str | Path) -> str:
    """``path`` for a report in ``out``, never absolute: relative to ``out`` when inside it, else
    to the repository when inside it, else relative to ``out`` (``../..``)."""
    p, base = Path(path).resolve(), Path(out).resolve()
    for root in (base, REPO):
        if p.is_relative_to(root):
            return p.relative_to(root).as_posix()
    return Path(os.path.relpath(p, base)).as_posix()
