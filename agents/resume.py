"""Training checkpoints that resume bit for bit: :class:`ResumableCheckpoint` and :func:`resume`.

A study's trial may be killed mid-run (a node lost, a job pre-empted) and retried from its last
checkpoint (Tune's ``FailureConfig``, :mod:`agents.tune_backend`). For the retried trial to give
the numbers the uninterrupted one would have, a checkpoint holds the whole training state at a
rollout boundary (after an update, before the next rollout):

| file | what |
|---|---|
| ``model.zip`` | SB3's save: the weights, the optimizer's moments, ``num_timesteps``, the |
| | last observation and episode starts (SB3 pickles ``_last_obs``) |
| ``env.pkl`` | the native batch (:class:`sar_gym.envs.sb3.SB3VecEnv`): every sub-env's state, |
| | generator and condition state (delay lines, pushes, drawn masses), and the state |
| | of each wrapper above it (VecNormalize's statistics *and* its running returns) |
| ``vecnormalize.pkl`` | VecNormalize's statistics as SB3 saves them, for evaluation |
| ``rng.pkl`` | Python's, NumPy's and torch's global generators (action sampling, minibatches) |
| ``callbacks.json`` | the training-time evaluations so far (``CompareCallback.state``) |
| ``run.json`` | the run's settings; a checkpoint of other settings is refused |

A checkpoint is written to a temporary folder and renamed, so a kill never leaves half of one.
``env.pkl`` and ``rng.pkl`` are read back by :class:`CheckpointUnpickler`, which builds only
numpy, gymnasium, stable-baselines3, sar_gym and plain containers: a doctored checkpoint cannot
name any other callable (``model.zip`` is SB3's loader's, as for every run).
Resumed, ``learn`` continues with the same schedule (SB3 counts the progress from
``num_timesteps``) and the run's model, statistics and report equal the uninterrupted run's
(``tests/test_resume.py``); only wall times differ.
"""

from __future__ import annotations

import json
import os
import pickle
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

CHECKPOINTS = "checkpoints"
PREFIX = "step-"
RUN_FILE = "run.json"
# What each wrapper of the training chain carries from step to step (agents/ppo.make_vec_env);
# the rest of a wrapper is rebuilt from the settings.
WRAPPER_STATE = {"VecNormalize": ("obs_rms", "ret_rms", "returns"),
                 "VecMonitor": ("episode_returns", "episode_lengths", "episode_count"),
                 "ResidualVecEnv": ("_obs",)}


def _chain(venv: VecEnv) -> list[VecEnv]:
    """The wrappers from the outermost in, ending with the native batch."""
    chain = [venv]
    while isinstance(chain[-1], VecEnvWrapper):
        chain.append(chain[-1].venv)
    return chain


def _env_state(venv: VecEnv) -> list[tuple[str, Any]]:
    state = []
    for env in _chain(venv)[:-1]:
        name = type(env).__name__
        if name not in WRAPPER_STATE:
            raise ValueError(f"cannot checkpoint a training env wrapped in {name}; the known "
                             f"wrappers are {sorted(WRAPPER_STATE)}")
        state.append((name, {k: getattr(env, k) for k in WRAPPER_STATE[name]}))
    state.append(("batch", _chain(venv)[-1]))  # SB3VecEnv pickles whole (sar_gym's state)
    return state


def _set_env_state(venv: VecEnv, state: list[tuple[str, Any]]) -> None:
    chain = _chain(venv)
    names = [type(e).__name__ for e in chain[:-1]] + ["batch"]
    if names != [n for n, _ in state]:
        raise ValueError(f"the checkpoint's env chain {[n for n, _ in state]} is not this "
                         f"run's {names}")
    for env, (_, values) in zip(chain[:-1], state[:-1], strict=True):
        for k, v in values.items():
            setattr(env, k, v)
    # the wrappers hold the batch object itself, so its state is replaced in place
    chain[-1].__dict__.update(state[-1][1].__dict__)


def _rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(),  # noqa: NPY002 (SB3 draws from it)
            "torch": torch.get_rng_state().numpy()}


def _set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(torch.from_numpy(state["torch"]))


class CheckpointUnpickler(pickle.Unpickler):
    """Unpickles what :class:`ResumableCheckpoint` pickles, and refuses any other callable."""

    MODULES = ("numpy", "gymnasium", "stable_baselines3", "sar_gym", "collections", "copyreg")
    BUILTINS = frozenset({"object", "set", "frozenset", "slice", "complex", "range", "bytearray",
                          "tuple", "list", "dict", "int", "float", "str", "bytes", "bool"})

    def find_class(self, module: str, name: str) -> Any:
        root = module.split(".")[0]
        if root in self.MODULES or (module == "builtins" and name in self.BUILTINS):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"a checkpoint may not hold {module}.{name}")


def _read(path: Path) -> Any:
    with open(path, "rb") as f:
        return CheckpointUnpickler(f).load()


def latest(out: Path) -> Path | None:
    """The newest complete checkpoint in ``out/checkpoints``, or None."""
    folder = Path(out) / CHECKPOINTS
    done = [p for p in folder.glob(f"{PREFIX}*") if (p / RUN_FILE).is_file()] \
        if folder.is_dir() else []
    return max(done, key=lambda p: int(p.name[len(PREFIX):]), default=None)


class ResumableCheckpoint(BaseCallback):
    """Every ``every`` env steps, at the next rollout boundary, write
    ``out/checkpoints/step-<N>/`` (the module docstring's table).

    Args:
        out: the run folder.
        every: env steps between checkpoints.
        run: the run's settings (JSON), checked by :func:`resume`.
        callbacks: objects with ``state() -> dict`` whose state goes into ``callbacks.json``.
    """

    def __init__(self, out: Path, every: int, run: dict[str, Any],
                 callbacks: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.out, self.every, self.run = Path(out), int(every), run
        self.callbacks = callbacks or {}
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps  # a resumed run does not rewrite its checkpoint

    def _on_rollout_start(self) -> None:
        if self.num_timesteps - self._last >= self.every:
            self._last = self.num_timesteps
            self.save()

    def _on_step(self) -> bool:
        return True

    def save(self) -> Path:
        folder = self.out / CHECKPOINTS
        final = folder / f"{PREFIX}{self.num_timesteps}"
        tmp = folder / f".tmp-{self.num_timesteps}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.model.save(tmp / "model.zip")
        venv = self.model.get_env()
        if hasattr(venv, "obs_rms"):
            venv.save(str(tmp / "vecnormalize.pkl"))
        with open(tmp / "env.pkl", "wb") as f:
            pickle.dump(_env_state(venv), f)
        with open(tmp / "rng.pkl", "wb") as f:
            pickle.dump(_rng_state(), f)
        (tmp / "callbacks.json").write_text(json.dumps(
            {k: cb.state() for k, cb in self.callbacks.items()}))
        (tmp / RUN_FILE).write_text(json.dumps({**self.run, "timesteps": self.num_timesteps},
                                               indent=2))  # last: it marks the folder complete
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        return final


def resume(folder: Path, venv: VecEnv, run: dict[str, Any], device: str = "cpu"
           ) -> tuple[PPO, dict[str, Any]]:
    """(the model with the training env and generators of checkpoint ``folder`` restored,
    the callbacks' states). ``venv`` is the run's freshly built training env.

    Raises:
        ValueError: if the checkpoint was written by a run of other settings.
    """
    saved = json.loads((folder / RUN_FILE).read_text())
    differs = sorted(k for k in set(saved) | set(run) if k != "timesteps"
                     and saved.get(k) != run.get(k))
    if differs:
        raise ValueError(f"{folder} is a checkpoint of another run (it differs in "
                         f"{', '.join(differs)}); remove it, or train into another --out")
    _set_env_state(venv, _read(folder / "env.pkl"))
    # force_reset=False keeps the saved last observation: the next rollout goes on from it
    model = PPO.load(folder / "model.zip", env=venv, device=device, force_reset=False)
    _set_rng_state(_read(folder / "rng.pkl"))
    return model, json.loads((folder / "callbacks.json").read_text())
