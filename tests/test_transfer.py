"""train.py --policy rod, a saved per-rod model on a tree of another size through agents.evaluate,
and the transfer study end to end, on tiny budgets of the same code paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.studies import transfer


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("transfer")
    result = transfer.main(["--seeds", "1", "--total-timesteps", "64", "--episodes", "2",
                            "--targets", "FiveLink,Star20", "--tune-episodes", "1",
                            "--n-envs", "4", "--eval-freq", "1000000",
                            "--mlp", str(out / "none"), "--out", str(out)])
    return out, result


@pytest.mark.slow
def test_the_study_trains_both_sources_and_reports_every_target(study):
    out, _ = study
    for name in ("random5-s0", "fivelink-s0"):
        meta = json.loads((out / "trials" / name / "policy.json").read_text())
        assert meta["policy"] == "rod" and meta["env_kwargs"]["observe_tree"] is True
    assert meta["config"]  # the hyperparameters it trained with
    saved = json.loads((out / "transfer.json").read_text())
    assert set(saved["targets"]) == {"FiveLink", "Star20"}
    for policy in ("rod_random5", "rod_fivelink", "baseline", "baseline_tuned"):
        for target in ("FiveLink", "Star20"):
            entry = saved["iqm"][policy][target]
            assert entry["ci"][0] <= entry["iqm"] <= entry["ci"][1]
    assert "mlp" in saved["targets"]["Star20"]["missing"]
    table = (out / "transfer.md").read_text()
    assert "Star20 (20)" in table and "rod_random5" in table
    assert (out / "transfer.png").stat().st_size > 0
    strings = []

    def walk(x):
        if isinstance(x, dict):
            [walk(v) for v in x.values()]
        elif isinstance(x, list):
            [walk(v) for v in x]
        elif isinstance(x, str):
            strings.append(x)

    walk(saved)
    assert not [s for s in strings if s.startswith("/") or " /" in s]  # no absolute path
    # resumed: the models are there, so nothing trains again
    again = transfer.main(["--seeds", "1", "--total-timesteps", "64", "--episodes", "2",
                           "--targets", "FiveLink", "--tune-episodes", "1",
                           "--mlp", str(out / "none"), "--out", str(out)])
    assert again["meta"]["wall_time_s"]["train"] < 5.0
    # --no-train evaluates the models there are, and says which
    some = transfer.main(["--seeds", "2", "--no-train", "--episodes", "2", "--targets",
                          "FiveLink", "--tune-episodes", "1", "--mlp", str(out / "none"),
                          "--out", str(out)])
    assert some["meta"]["models"] == ["fivelink-s0", "random5-s0"]
    assert "--no-train" in some["meta"]["command"]


@pytest.mark.slow
def test_a_per_rod_model_runs_on_a_tree_of_another_size(study):
    """The issue's command: a model trained on 5-rod trees, evaluated on a 50-link tree."""
    from agents.evaluation import evaluate

    out, _ = study
    summary = evaluate.main(["--env", "sar_gym/RandomTree-v0", "--env-kwargs",
                             '{"n_links": 50}', "--model",
                             str(out / "trials" / "random5-s0" / "model.zip"), "--episodes",
                             "2", "--policy", "ppo", "--no-plots", "--out", str(out / "e50")])
    assert np.isfinite(summary["ppo"]["rms_edge_error"]["mean"])
    report = json.loads((out / "e50" / "report.json").read_text())
    assert report["meta"]["env_kwargs"] == {"n_links": 50, "observe_tree": True}


def test_an_mlp_model_still_refuses_another_env(tmp_path):
    from agents.evaluation import evaluate

    with pytest.raises(SystemExit):
        evaluate.main(["--env", "sar_gym/FiveLink-v0", "--model", "results/TwoLink-v0",
                       "--episodes", "1", "--no-plots", "--out", str(tmp_path / "x")])
