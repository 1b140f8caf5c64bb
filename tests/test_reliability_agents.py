"""Regression tests of issue 23, items 1-3 and 9, on the training side (train.py, agents/).

Each test fails on the code before the fix (commit ac39ac1): 1 a run without its
``vecnormalize.pkl`` was evaluated on raw observations; 2 ``--resume`` over incomplete
checkpoints trained from step 0 over them; 3 a damaged checkpoint gave a raw traceback (or a
stray ``step-latest/`` a ValueError) and nothing could resume past it; 9 ``agents.evaluate``
(and train.py) answered bad inputs with tracebacks. One tiny training run serves them all.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path

import pytest

import train
from agents import cli
from agents.evaluation import evaluate
from agents.studies import transfer
from agents.training.resume import CHECKPOINTS, latest

ENV = "sar_gym/TwoLink-v0"
GAINS = '{"kc": 160, "kv": 40}'


def _argv(out: Path, *extra: str) -> list[str]:
    return ["--env", ENV, "--total-timesteps", "1536", "--n-envs", "4", "--eval-freq", "512",
            "--eval-episodes", "2", "--no-gifs", "--no-progress-bar", "--tuned-gains", GAINS,
            "--out", str(out), *extra]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """One uninterrupted run: model.zip, vecnormalize.pkl, policy.json, checkpoints at steps
    512 and 1024."""
    out = tmp_path_factory.mktemp("run")
    train.main(_argv(out))
    assert sorted(p.name for p in (out / CHECKPOINTS).iterdir()) == ["step-1024", "step-512"]
    return out


def _checkpoints(run: Path, dest: Path) -> Path:
    """A copy of the run's checkpoints in ``dest`` (a fresh run folder)."""
    shutil.copytree(run / CHECKPOINTS, dest / CHECKPOINTS)
    return dest / CHECKPOINTS


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _usage_error(main, argv: list[str], capsys) -> str:
    """``main(argv)`` must exit with status 2 and one line, ``prog: error: ...``; returns it."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if ": error: " in line]
    assert len(lines) == 1, err
    return lines[0]


# -- item 1: no silent evaluation without the normalisation statistics ----------------------------


@pytest.mark.slow
def test_evaluate_refuses_a_run_without_its_vecnormalize(run, tmp_path, capsys):
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("model.zip", "policy.json"):
        shutil.copy(run / name, bare / name)
    err = _usage_error(evaluate.main, ["--env", ENV, "--model", str(bare), "--episodes", "1",
                                       "--no-plots", "--out", str(tmp_path / "r")], capsys)
    assert str(bare / "vecnormalize.pkl") in err and "missing" in err and "norm_obs" in err
    assert not (tmp_path / "r").exists()


# -- item 2: --resume over incomplete checkpoints refuses and keeps them --------------------------


def test_resume_refuses_when_every_checkpoint_is_incomplete(run, tmp_path, capsys):
    folder = _checkpoints(run, tmp_path)
    (folder / "step-512" / "run.json").unlink()
    shutil.rmtree(folder / "step-1024")
    (folder / "step-1024").mkdir()
    before = _tree(folder)
    err = _usage_error(train.main, _argv(tmp_path, "--resume"), capsys)
    assert "no complete checkpoint" in err
    assert "step-512 (no run.json)" in err and "step-1024 (empty)" in err
    assert _tree(folder) == before and sorted(p.name for p in folder.iterdir()) == [
        "step-1024", "step-512"]
    assert not (tmp_path / "model.zip").exists()


# -- item 3: a damaged checkpoint is named, with the way out --------------------------------------


class _System:
    """A pickle that would run a shell command (the restricted unpickler refuses it)."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


def _damage(folder: Path, how: str, tmp_path: Path) -> str:
    """Damage checkpoint ``folder``; returns the bad file's name."""
    if how == "truncated env.pkl":
        data = (folder / "env.pkl").read_bytes()
        (folder / "env.pkl").write_bytes(data[:len(data) // 2])
        return "env.pkl"
    if how == "random env.pkl":
        (folder / "env.pkl").write_bytes(os.urandom(4096))
        return "env.pkl"
    if how == "missing rng.pkl":
        (folder / "rng.pkl").unlink()
        return "rng.pkl"
    if how == "empty callbacks.json":
        (folder / "callbacks.json").write_text("{}")
        return "callbacks.json"
    if how == "os.system in rng.pkl":
        (folder / "rng.pkl").write_bytes(pickle.dumps(_System(f"touch {tmp_path / 'ran'}")))
        return "rng.pkl"
    if how == "malformed run.json":
        (folder / "run.json").write_text('{"seed": 0,')
        return "run.json"
    if how == "malformed callbacks.json":
        (folder / "callbacks.json").write_text("[1, 2")
        return "callbacks.json"
    raise AssertionError(how)


@pytest.mark.parametrize("how", ["truncated env.pkl", "random env.pkl", "missing rng.pkl",
                                 "empty callbacks.json", "os.system in rng.pkl",
                                 "malformed run.json", "malformed callbacks.json"])
def test_a_damaged_checkpoint_is_one_line_naming_it(run, tmp_path, capsys, how):
    folder = _checkpoints(run, tmp_path) / "step-1024"
    bad = _damage(folder, how, tmp_path)
    err = _usage_error(train.main, _argv(tmp_path, "--resume"), capsys)
    assert str(folder / bad) in err and "--resume-fallback" in err and f"remove {folder}" in err
    assert not (tmp_path / "ran").exists() and not (tmp_path / "model.zip").exists()


@pytest.mark.slow
def test_resume_fallback_skips_the_damaged_and_keeps_it(run, tmp_path, capsys):
    """--resume-fallback goes on from step-512, names what it skipped and why, never replaces
    the damaged step-1024 (this run did not write it), ignores a stray step-latest/ with a
    warning, and ends with the uninterrupted run's weights."""
    folder = _checkpoints(run, tmp_path)
    _damage(folder / "step-1024", "truncated env.pkl", tmp_path)
    (folder / "step-latest").mkdir()
    damaged = _tree(folder / "step-1024")
    assert latest(tmp_path).name == "step-1024"  # complete, though damaged (old code: ValueError)
    train.main(_argv(tmp_path, "--resume", "--resume-fallback"))
    out, err = capsys.readouterr()
    assert "resumed from step-512" in out
    assert f"skipped {folder / 'step-1024' / 'env.pkl'} is damaged" in err
    assert f"ignored {folder / 'step-latest'}" in err
    assert f"kept {folder / 'step-1024'}" in err
    assert _tree(folder / "step-1024") == damaged
    x, y = (zipfile.ZipFile(d / "model.zip").read("policy.pth") for d in (run, tmp_path))
    assert x == y


def test_resume_fallback_needs_resume(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        train.main(_argv(tmp_path, "--resume-fallback"))
    assert e.value.code == 2 and "--resume-fallback needs --resume" in capsys.readouterr().err


# -- item 9: one error path for every CLI ---------------------------------------------------------


def _not_a_model(tmp_path: Path, run: Path, how: str) -> Path:
    folder = tmp_path / "m"
    folder.mkdir()
    for name in ("vecnormalize.pkl", "policy.json"):
        shutil.copy(run / name, folder / name)
    if how == "random bytes":
        (folder / "model.zip").write_bytes(os.urandom(2048))
    else:  # a zip, but not SB3's
        with zipfile.ZipFile(folder / "model.zip", "w") as z:
            z.writestr("notes.txt", "hello")
    return folder


@pytest.mark.parametrize("case", ["unknown env", "negative seed", "random bytes",
                                  "a zip of something else", "malformed policy.json"])
def test_evaluate_bad_input_is_one_line(run, tmp_path, capsys, case):
    argv = ["--episodes", "1", "--no-plots", "--out", str(tmp_path / "r")]
    if case == "unknown env":
        argv += ["--env", "sar_gym/Nope-v0", "--policy", "baseline"]
        says = ["sar_gym/Nope-v0", "doesn't exist"]
    elif case == "negative seed":
        argv += ["--env", ENV, "--policy", "baseline", "--seed", "-1"]
        says = ["--seed", "-1"]
    elif case == "malformed policy.json":
        folder = tmp_path / "m"
        shutil.copytree(run, folder, ignore=shutil.ignore_patterns(CHECKPOINTS, "tb"))
        (folder / "policy.json").write_text('{"env_id": ')
        argv += ["--env", ENV, "--model", str(folder)]
        says = [str(folder / "policy.json"), "not valid JSON"]
    else:
        folder = _not_a_model(tmp_path, run, case)
        argv += ["--env", ENV, "--model", str(folder)]
        says = [str(folder / "model.zip"), "is not a model"]
    err = _usage_error(evaluate.main, argv, capsys)
    assert err.startswith("python -m agents.evaluate: error: ")
    assert all(s in err for s in says), err
    assert not (tmp_path / "r").exists()


def test_train_unknown_env_is_one_line(tmp_path, capsys):
    err = _usage_error(train.main, ["--env", "sar_gym/Nope-v0", "--out", str(tmp_path)], capsys)
    assert err.startswith("train.py: error: --env sar_gym/Nope-v0")


@pytest.mark.parametrize("argv, says", [(["--env", "sar_gym/Nope-v0"], "Nope"),
                                        (["--seed", "-1"], "--seed"),
                                        (["--jobs", "0"], "--jobs")])
def test_transfer_bad_input_is_a_usage_error(argv, says, capsys):
    with pytest.raises(SystemExit) as e:
        transfer.parse_args(argv)
    assert e.value.code == 2 and says in capsys.readouterr().err


def test_the_shared_error_path_catches_only_expected_errors(capsys):
    with pytest.raises(SystemExit) as e, cli.user_errors("prog", "--x: "):
        json.loads("{")
    assert e.value.code == 2 and str(e.value).startswith("--x: Expecting")
    assert capsys.readouterr().err.startswith("prog: error: --x: Expecting")
    with pytest.raises(KeyError), cli.user_errors("prog"):  # a bug keeps its traceback
        {}["missing"]
