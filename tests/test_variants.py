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
    assert set(LEARNED) == {"ppo", "ppo_residual", "ppo_robust", "ppo_lagrangian", "ppo_shielded",
                            "ppo_balanced"}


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


def test_linear_schedules_as_rl_zoo3_writes_them(tmp_path):
    """``lin_<value>`` in the yml is a schedule from value to 0 over training (rl-zoo3's), for
    the learning rate and the clip range; other strings and non-positive values are refused.
    PPO takes it as its learning-rate schedule."""
    from agents.training.ppo import LinearSchedule, make_model, make_vec_env

    table = tmp_path / "ppo.yml"
    table.write_text(f"{ENV}:\n  n_envs: 2\n  learning_rate: lin_3e-4\n")
    cfg = load_config(ENV, table)
    lr = cfg.ppo_kwargs["learning_rate"]
    assert lr == LinearSchedule(3e-4) and lr(1.0) == 3e-4 and lr(0.25) == 0.75e-4
    assert cfg == load_config(ENV, table)  # by value, not a fresh closure each time
    venv = make_vec_env(cfg, 2, seed=0)
    model = make_model(cfg, venv, seed=0, device="cpu")
    assert model.lr_schedule(0.5) == 1.5e-4
    venv.close()
    for bad in ("lin_-1", "lin_x", "lin_0"):
        table.write_text(f"{ENV}:\n  learning_rate: {bad}\n")
        with pytest.raises(ValueError, match="lin_<a number > 0>"):
            load_config(ENV, table)
    table.write_text(f"{ENV}:\n  clip_range: lin_0.2\n")
    assert load_config(ENV, table).ppo_kwargs["clip_range"] == LinearSchedule(0.2)
