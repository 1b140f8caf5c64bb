"""Issue 12, checkpoints that resume bit for bit (agents/training/resume.py, ``train.py --resume``).

One run of the residual variant under drawn masses, noise, pushes and an uncommunicated leader
force (every wrapper and every piece of condition state a checkpoint must carry) is trained
uninterrupted; a second run starts from the first's middle checkpoint alone and must end with
the same weights, optimizer, learning curve and held-out scores."""

from __future__ import annotations

import json
import pickle
import shutil
import zipfile

import numpy as np
import pytest

import train
from agents.training.resume import CHECKPOINTS, latest

GAINS = '{"kc": 160, "kv": 40}'
HARD = {"mass_range": [0.9, 1.1], "obs_noise": 0.05, "push_force": 1.0, "push_prob": 0.2,
        "leader_feedforward": "none"}


def _argv(out, *extra):
    return ["--env", "sar_gym/TwoLink-v0", "--variant", "ppo_residual", "--total-timesteps",
            "2048", "--n-envs", "4", "--eval-freq", "512", "--eval-episodes", "2", "--no-gifs",
            "--no-progress-bar", "--tuned-gains", GAINS, "--env-kwargs", json.dumps(HARD),
            "--out", str(out), *extra]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(uninterrupted run, run resumed from its 1024-step checkpoint, their summaries)."""
    a, b = tmp_path_factory.mktemp("whole"), tmp_path_factory.mktemp("resumed")
    first = train.main(_argv(a))
    middle = a / CHECKPOINTS / "step-1024"
    assert middle.is_dir() and latest(a).name == "step-1536"
    shutil.copytree(middle, b / CHECKPOINTS / middle.name)
    second = train.main(_argv(b, "--resume"))
    return a, b, first, second


@pytest.mark.slow
def test_a_resumed_run_equals_the_uninterrupted_one(runs):
    a, b, first, second = runs
    for member in ("policy.pth", "policy.optimizer.pth"):
        x, y = (zipfile.ZipFile(d / "model.zip").read(member) for d in (a, b))
        assert x == y, member
    x, y = (pickle.loads((d / "vecnormalize.pkl").read_bytes()) for d in (a, b))
    for rms in ("obs_rms", "ret_rms"):  # the statistics (the pickles' bytes differ in memo)
        for field in ("mean", "var", "count"):
            assert np.array_equal(getattr(getattr(x, rms), field),
                                  getattr(getattr(y, rms), field)), (rms, field)
    curves = [json.loads((d / "report.json").read_text())["meta"]["learning_curve"]["points"]
              for d in (a, b)]
    strip = [[{k: v for k, v in p.items() if k != "wall_time_s"} for p in c] for c in curves]
    assert strip[0] == strip[1] and [p["timesteps"] for p in curves[1]] == [0, 512, 1024,
                                                                            1536, 2048]
    for name in ("ppo", "baseline", "baseline_tuned"):
        assert first[name] == second[name], name


@pytest.mark.slow
def test_a_checkpoint_of_other_settings_is_refused(runs, tmp_path):
    a, *_ = runs
    shutil.copytree(latest(a), tmp_path / CHECKPOINTS / latest(a).name)
    with pytest.raises(SystemExit, match="differs in seed"):
        train.main(_argv(tmp_path, "--resume", "--seed", "7"))


@pytest.mark.slow
def test_a_half_written_checkpoint_is_not_resumed(runs, tmp_path):
    a, *_ = runs
    shutil.copytree(a / CHECKPOINTS / "step-512", tmp_path / CHECKPOINTS / "step-512")
    half = tmp_path / CHECKPOINTS / "step-1024"  # killed while writing: no run.json yet
    shutil.copytree(a / CHECKPOINTS / "step-1024", half)
    (half / "run.json").unlink()
    assert latest(tmp_path).name == "step-512"
    (tmp_path / CHECKPOINTS / ".tmp-1536").mkdir()
    assert latest(tmp_path).name == "step-512"
