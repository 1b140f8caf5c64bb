"""The learned variants (agents/training/variants.py) and train.py's --variant, --env-kwargs and
--tuned-gains."""

from __future__ import annotations

import dataclasses
import json

import pytest

import train
from agents.training.ppo import load_config
from agents.training.residual import ResidualSettings
from agents.training.variants import (
    LEARNED,
    RESIDUAL,
    RESIDUAL_BY_ENV,
    ROBUST_TRAINING,
    variant_name,
    variant_setup,
)
from sar_gym.conditions import CONDITIONS

ENV = "sar_gym/TwoLink-v0"


def test_variant_setup_builds_each_variant():
    cfg = load_config(ENV)
    assert cfg.residual is None and variant_name(cfg) == "ppo"  # the yml is plain PPO
    plain, kw = variant_setup(cfg, "ppo", {"dt": 0.01})
    assert plain.residual is None and kw == {"dt": 0.01}
    residual, kw = variant_setup(cfg, "ppo_residual")
    assert residual.residual == RESIDUAL and kw == {} and variant_name(residual) == "ppo_residual"
    robust, kw = variant_setup(cfg, "ppo_robust", {"dt": 0.01})
    assert robust.residual is None and kw == {**ROBUST_TRAINING, "dt": 0.01}
    assert set(ROBUST_TRAINING) <= set(CONDITIONS["all"])  # drawn disturbances only
    assert "action_delay" not in ROBUST_TRAINING and "mass_range" in ROBUST_TRAINING
    assert variant_setup(cfg, None) == (cfg, {})
    with pytest.raises(ValueError, match="unknown variant"):
        variant_setup(cfg, "ppo_magic")
    assert set(LEARNED) == {"ppo", "ppo_residual", "ppo_robust", "ppo_lagrangian", "ppo_shielded"}


def test_residual_settings_per_env():
    """Reorient's residual rides on the tuned mapped law; a config's own settings still win."""
    cfg = load_config("sar_gym/Reorient-v0")
    residual, _ = variant_setup(cfg, "ppo_residual")
    assert residual.residual == RESIDUAL_BY_ENV["sar_gym/Reorient-v0"] != RESIDUAL
    assert (residual.residual.kc, residual.residual.kv) == (640.0, 80.0)
    own = ResidualSettings(scale=0.25)
    mine, _ = variant_setup(dataclasses.replace(cfg, residual=own), "ppo_residual")
    assert mine.residual == own
    assert variant_setup(cfg, "ppo")[0].residual is None


@pytest.mark.parametrize(("flag", "value"), [
    ("--env-kwargs", "{not json"), ("--env-kwargs", "[1, 2]"),
    ("--tuned-gains", '{"kc": 10}'), ("--tuned-gains", '{"kc": -1, "kv": 2}'),
    ("--variant", "ppo_magic"),
])
def test_train_refuses_bad_flags(flag, value, capsys):
    with pytest.raises(SystemExit):
        train.parse_args([flag, value])
    assert flag in capsys.readouterr().err


@pytest.mark.slow
def test_robust_variant_trains_under_the_conditions_and_records_it(tmp_path):
    """--variant ppo_robust trains under ROBUST_TRAINING and compares on the nominal task;
    --tuned-gains skips the search and is what baseline_tuned uses."""
    summary = train.main(["--env", ENV, "--variant", "ppo_robust", "--total-timesteps", "256",
                          "--n-envs", "2", "--eval-episodes", "2", "--eval-freq", "256",
                          "--no-gifs", "--no-progress-bar", "--out", str(tmp_path),
                          "--tuned-gains", '{"kc": 40, "kv": 20}'])
    meta = json.loads((tmp_path / "policy.json").read_text())
    assert meta["variant"] == "ppo_robust"
    assert meta["residual_scale"] is None
    assert json.loads(json.dumps(ROBUST_TRAINING)) == meta["train_env_kwargs"]
    assert meta["env_kwargs"] == {}
    assert (meta["tuned_gains"]["kc"], meta["tuned_gains"]["kv"]) == (40, 20)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["meta"]["training"]["variant"] == "ppo_robust"
    assert set(summary) == {"ppo", "baseline", "baseline_tuned"}
