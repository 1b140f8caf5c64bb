"""Training checkpoints that resume bit for bit: :class:`ResumableCheckpoint` and :func:`resume`.

A study's trial may be killed mid-run (a node lost, a job pre-empted) and retried from its last
checkpoint (Tune's ``FailureConfig``, :mod:`agents.distributed.tune_backend`). For the retried trial
to give the numbers the uninterrupted one would have, a checkpoint holds the whole training state at
a rollout boundary (after an update, before the next rollout):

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

:func:`resume` reads every file of the newest ``step-<N>`` folder before it changes anything and
raises :class:`CheckpointError` (the folder, the bad file, why) for an incomplete or damaged one;
only with ``fallback`` does it go on from the newest valid one instead, reporting each one it
skipped. A folder whose name is not ``step-<N>`` is not a checkpoint: it is ignored, with a
warning. A run never replaces a checkpoint folder it did not write itself.
"""

from __future__ import annotations

import json
import os
import pickle
import random
import shutil
import zipfile
from collections.abc import Callable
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


class RefusedCallable(pickle.UnpicklingError):
    """A pickle naming a callable :class:`CheckpointUnpickler` does not build."""


class CheckpointUnpickler(pickle.Unpickler):
    """Unpickles what :class:`ResumableCheckpoint` pickles, and refuses any other callable."""

    MODULES = ("numpy", "gymnasium", "stable_baselines3", "sar_gym", "collections", "copyreg")
    BUILTINS = frozenset({"object", "set", "frozenset", "slice", "complex", "range", "bytearray",
                          "tuple", "list", "dict", "int", "float", "str", "bytes", "bool"})

    def find_class(self, module: str, name: str) -> Any:
        root = module.split(".")[0]
        if root in self.MODULES or (module == "builtins" and name in self.BUILTINS):
            return super().find_class(module, name)
        raise RefusedCallable(f"a checkpoint may not hold {module}.{name}")


class CheckpointError(ValueError):
    """A checkpoint folder that cannot be resumed: ``folder``, the bad ``file`` in it (None: the
    folder itself) and ``why``, in one line."""

    def __init__(self, folder: Path, file: str | None, why: str) -> None:
        self.folder, self.file, self.why = Path(folder), file, " ".join(why.split())
        super().__init__(f"{self.folder / file if file else self.folder} {self.why}")


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split())}"


def _read(folder: Path, name: str) -> Any:
    """``folder/name`` unpickled by :class:`CheckpointUnpickler`; CheckpointError otherwise."""
    path = folder / name
    if not path.is_file():
        raise CheckpointError(folder, name, "is missing")
    try:
        with open(path, "rb") as f:
            return CheckpointUnpickler(f).load()
    except RefusedCallable as e:
        raise CheckpointError(folder, name, f"is refused: {e} (a doctored file?)") from e
    except Exception as e:  # truncated or random bytes raise almost anything
        raise CheckpointError(folder, name, f"is damaged ({_one_line(e)})") from e


def _read_json(folder: Path, name: str) -> dict[str, Any]:
    path = folder / name
    if not path.is_file():
        raise CheckpointError(folder, name, "is missing")
    try:
        value = json.loads(path.read_text())
    except (ValueError, OSError) as e:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise CheckpointError(folder, name, f"is not valid JSON ({_one_line(e)})") from e
    if not isinstance(value, dict):
        raise CheckpointError(folder, name, f"is not a JSON object (got {type(value).__name__})")
    return value


def _step(path: Path) -> int | None:
    """N of a ``step-<N>`` name, else None."""
    tail = path.name[len(PREFIX):]
    return int(tail) if path.name.startswith(PREFIX) and tail.isascii() and tail.isdigit() else None


def _steps(out: Path) -> tuple[list[Path], list[Path]]:
    """(the ``step-<N>`` entries of ``out/checkpoints``, newest first; the other ``step-*``)."""
    folder = Path(out) / CHECKPOINTS
    found = sorted(folder.glob(f"{PREFIX}*")) if folder.is_dir() else []
    stray = [p for p in found if _step(p) is None]
    return sorted((p for p in found if _step(p) is not None), key=_step, reverse=True), stray


def latest(out: Path) -> Path | None:
    """The newest complete checkpoint in ``out/checkpoints`` (its ``run.json`` written), or None;
    other names are skipped."""
    return next((p for p in _steps(out)[0] if (p / RUN_FILE).is_file()), None)


class ResumableCheckpoint(BaseCallback):
    """Every ``every`` env steps, at the next rollout boundary, write
    ``out/checkpoints/step-<N>/`` (the module docstring's table). A folder of that name this
    run did not write (an earlier run's, or one a resume skipped) is kept, with a warning.

    Args:
        out: the run folder.
        every: env steps between checkpoints.
        run: the run's settings (JSON), checked by :func:`resume`.
        callbacks: objects with ``state() -> dict`` whose state goes into ``callbacks.json``.
    """

    def __init__(self, out: Path, every: int, run: dict[str, Any],
                 callbacks: dict[str, Any] | None = None,
                 warn: Callable[[str], None] = print) -> None:
        super().__init__()
        self.out, self.every, self.run = Path(out), int(every), run
        self.callbacks = callbacks or {}
        self.warn = warn
        self._last = 0
        self._written: set[str] = set()

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps  # a resumed run does not rewrite its checkpoint

    def _on_rollout_start(self) -> None:
        if self.num_timesteps - self._last >= self.every:
            self._last = self.num_timesteps
            self.save()

    def _on_step(self) -> bool:
        return True

    def save(self) -> Path | None:
        """The checkpoint's folder; None where a folder this run did not write is in its way."""
        folder = self.out / CHECKPOINTS
        final = folder / f"{PREFIX}{self.num_timesteps}"
        if final.exists() and final.name not in self._written:
            self.warn(f"kept {final}: this run did not write it, so it does not replace it "
                      "(remove it to let the run checkpoint there)")
            return None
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
        shutil.rmtree(final, ignore_errors=True)  # only ever this run's own
        os.replace(tmp, final)
        self._written.add(final.name)
        return final


def _incomplete(folder: Path) -> str | None:
    """Why ``folder`` is no complete checkpoint (``run.json`` is written last), or None."""
    if not folder.is_dir():
        return "not a folder"
    if (folder / RUN_FILE).is_file():
        return None
    return f"no {RUN_FILE}" if any(folder.iterdir()) else "empty"


def _check_run(folder: Path, run: dict[str, Any]) -> None:
    """ValueError (not a CheckpointError: never skipped) for a checkpoint of other settings."""
    saved = _read_json(folder, RUN_FILE)
    differs = sorted(k for k in set(saved) | set(run) if k != "timesteps"
                     and saved.get(k) != run.get(k))
    if differs:
        raise ValueError(f"{folder} is a checkpoint of another run (it differs in "
                         f"{', '.join(differs)}); remove it, or train into another --out")


def _check_rng(folder: Path, state: Any) -> None:
    """The generators' states, tried on throwaway generators (the global ones change last)."""
    try:
        random.Random().setstate(state["python"])
        np.random.RandomState().set_state(state["numpy"])
        torch.Generator().set_state(torch.from_numpy(state["torch"]))
    except Exception as e:  # any malformed state
        raise CheckpointError(folder, "rng.pkl", f"holds no generator states "
                                                 f"({_one_line(e)})") from e


def _check_model(folder: Path) -> None:
    """model.zip is an intact zip (every member's CRC) holding SB3's ``data`` and weights."""
    path = folder / "model.zip"
    if not path.is_file():
        raise CheckpointError(folder, "model.zip", "is missing")
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
            names = set(z.namelist())
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise CheckpointError(folder, "model.zip", f"is damaged ({_one_line(e)})") from e
    if bad is not None or not {"data", "policy.pth"} <= names:
        raise CheckpointError(folder, "model.zip", f"is damaged ({bad or 'no data or weights'})")


def _restore(folder: Path, venv: VecEnv, run: dict[str, Any], callbacks: dict[str, Any],
             device: str) -> PPO:
    """Checkpoint ``folder`` into ``venv``, ``callbacks`` (``restore(state)``) and the global
    generators: every file is read and checked before the env and the generators change."""
    if _incomplete(folder):
        raise CheckpointError(folder, None, f"is incomplete ({_incomplete(folder)})")
    _check_run(folder, run)
    _check_model(folder)
    env_state, rng = _read(folder, "env.pkl"), _read(folder, "rng.pkl")
    _check_rng(folder, rng)
    chain = _chain(venv)
    names = [type(e).__name__ for e in chain[:-1]] + ["batch"]
    pairs = isinstance(env_state, list) and all(
        isinstance(x, tuple) and len(x) == 2 for x in env_state)
    if not (pairs and [n for n, _ in env_state] == names
            and all(isinstance(v, dict) for _, v in env_state[:-1])
            and isinstance(env_state[-1][1], type(chain[-1]))):
        raise CheckpointError(folder, "env.pkl", f"does not hold this run's env chain {names}")
    states = _read_json(folder, "callbacks.json")
    for name, cb in callbacks.items():
        try:
            cb.restore(states[name])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(folder, "callbacks.json", f"has no valid {name!r} state "
                                                            f"({_one_line(e)})") from e
    _set_env_state(venv, env_state)
    try:  # force_reset=False keeps the saved last observation: the next rollout goes on from it
        model = PPO.load(folder / "model.zip", env=venv, device=device, force_reset=False)
    except (ValueError, KeyError, AssertionError, RuntimeError, EOFError) as e:
        raise CheckpointError(folder, "model.zip", f"is damaged ({_one_line(e)})") from e
    _set_rng_state(rng)
    return model


def resume(out: Path, venv: VecEnv, run: dict[str, Any], callbacks: dict[str, Any],
           device: str = "cpu", fallback: bool = False,
           warn: Callable[[str], None] = print) -> tuple[PPO, Path] | None:
    """Go on from the newest checkpoint in ``out/checkpoints``: (the model with the training env
    ``venv``, the ``callbacks`` and the global generators restored, its folder); None where
    there is no ``step-<N>`` folder at all (a fresh start).

    Raises:
        CheckpointError: the newest is incomplete or damaged (with ``fallback``: every one is),
            or every folder is incomplete.
        ValueError: the checkpoint was written by a run of other settings.
    """
    steps, stray = _steps(out)
    for p in stray:
        warn(f"ignored {p}: not a checkpoint (the names are {PREFIX}<N>)")
    if not steps:
        return None
    if all(_incomplete(p) for p in steps):
        listed = ", ".join(f"{p.name} ({_incomplete(p)})" for p in steps)
        raise CheckpointError(Path(out) / CHECKPOINTS, None,
                              f"holds no complete checkpoint, only incomplete ones: {listed}; "
                              "remove them to start afresh, or train into another --out")
    skipped = []
    for i, folder in enumerate(steps):
        try:
            model = _restore(folder, venv, run, callbacks, device)
        except CheckpointError as e:
            if not fallback:
                way = ("pass --resume-fallback to go on from an older checkpoint, or remove "
                       if any(not _incomplete(p) for p in steps[i + 1:]) else "remove ")
                raise CheckpointError(e.folder, e.file, f"{e.why}; {way}{e.folder}") from e
            skipped.append(e)
            warn(f"--resume-fallback: skipped {e}")
            continue
        return model, folder
    raise CheckpointError(Path(out) / CHECKPOINTS, None, "holds no valid checkpoint ("
                          + "; ".join(str(e) for e in skipped) + "); remove them to start "
                          "afresh, or train into another --out")
