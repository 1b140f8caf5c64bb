"""Regressions of issue 13 (items 3-6) and issue 8 item 8 on the training side (agents/, train.py).

Each ``test_issue13_*`` fails on the code before the fix. The models are copies of the committed
``results/*/`` runs (trained by an earlier version of train.py), so these tests also show that
those runs still load; nothing here trains.
"""

from __future__ import annotations

import ast
import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch.nn as nn
import yaml
from stable_baselines3.common.vec_env import VecNormalize

import sar_gym  # noqa: F401  (registers the envs)
from agents import seeds
from agents.evaluation import comparison, evaluate, tuning
from agents.evaluation.policies import PPOPolicy
from agents.training import callbacks
from agents.training.artifacts import ModelEnvMismatch, find_run
from agents.training.kwargs_parser import parse_policy_kwargs
from agents.training.ppo import DEFAULT_CONFIG, load_config
from agents.training.residual import ResidualSettings

REPO = Path(__file__).resolve().parents[1]
TWO, FIVE = "sar_gym/TwoLink-v0", "sar_gym/FiveLink-v0"
RESULTS = {TWO: REPO / "results" / "TwoLink-v0", FIVE: REPO / "results" / "FiveLink-v0"}
RUN_FILES = ("model.zip", "vecnormalize.pkl", "policy.json", "report.json")


def _copy_run(env_id: str, dest: Path, files: tuple[str, ...] = RUN_FILES) -> Path:
    """A scratch copy of a committed run (the tests never write into results/)."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in files:
        shutil.copy(RESULTS[env_id] / name, dest / name)
    return dest


@pytest.fixture
def two_run(tmp_path: Path) -> Path:
    return _copy_run(TWO, tmp_path / "twolink")


@pytest.fixture
def no_tuning(monkeypatch):
    """Fail loudly if the evaluation would run the (6-16 s) gain search."""
    def refuse(*args, **kwargs):
        raise AssertionError("the gain search ran")

    monkeypatch.setattr(tuning, "tune_gains", refuse)
    monkeypatch.setattr(evaluate, "tune_gains", refuse, raising=False)  # the old CLI's import


def _usage_error(argv: list[str], capsys) -> str:
    """Run the evaluate CLI, expect a usage error (exit 2), return its message."""
    with pytest.raises(SystemExit) as e:
        evaluate.main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


# -- item 3: nothing in a config or a run folder runs code on load ---------------------------------


RL_ZOO_FORMS = {
    "dict(log_std_init=-1.5, ortho_init=True, net_arch=dict(pi=[64, 64], vf=[64, 64]))":
        {"log_std_init": -1.5, "ortho_init": True, "net_arch": {"pi": [64, 64], "vf": [64, 64]}},
    "dict(activation_fn=nn.ReLU, net_arch=[64, 64])":
        {"activation_fn": nn.ReLU, "net_arch": [64, 64]},
    "dict(activation_fn=nn.Tanh, net_arch=(32,), squash_output=False, x=None, y=+2, z=1e-3)":
        {"activation_fn": nn.Tanh, "net_arch": (32,), "squash_output": False, "x": None, "y": 2,
         "z": 1e-3},
    "{'net_arch': [dict(pi=[8], vf=[8])], 'log_std_init': -2}":
        {"net_arch": [{"pi": [8], "vf": [8]}], "log_std_init": -2},
}


@pytest.mark.parametrize("text", list(RL_ZOO_FORMS))
def test_issue13_policy_kwargs_rl_zoo3_forms_parse(text):
    """The rl-zoo3 forms of policy_kwargs still give the same dict as Python would."""
    assert parse_policy_kwargs(text) == RL_ZOO_FORMS[text]


@pytest.mark.parametrize("text, offending", [
    ("dict(net_arch=[64], x=__import__('os').getcwd())", "__import__('os').getcwd()"),
    ("dict(activation_fn=nn.ReLU())", "nn.ReLU()"),
    ("dict(activation_fn=nn.Module)", "nn.Module"),
    ("dict(activation_fn=torch.nn.ReLU)", "torch.nn.ReLU"),
    ("dict(net_arch=[64] * 2)", "[64] * 2"),
    ("dict(f=lambda: 0)", "lambda: 0"),
    ("dict(**{'a': 1})", "dict(**{'a': 1})"),
    ("dict(a=open('x'))", "open('x')"),
    ("dict(a=b)", "b"),
    ("[1, 2]", "[1, 2]"),
])
def test_issue13_policy_kwargs_other_code_is_refused(text, offending):
    """Anything beyond dict(...), literals, lists/tuples and nn.<Activation> is a ValueError that
    names the offending text; nothing is evaluated."""
    with pytest.raises(ValueError) as e:
        parse_policy_kwargs(text)
    assert offending in str(e.value)


def test_issue13_load_config_does_not_run_policy_kwargs(tmp_path):
    """A yml whose policy_kwargs would write a file (old code: eval) is refused, and the file is
    never written."""
    sentinel = tmp_path / "written_by_eval"
    path = tmp_path / "ppo.yml"
    text = f"dict(net_arch=[64], x=open({str(sentinel)!r}, 'w'))"
    path.write_text(yaml.safe_dump({TWO: {"n_timesteps": 1000, "policy_kwargs": text}}))
    with pytest.raises(ValueError, match="open"):
        load_config(TWO, path)
    assert not sentinel.exists()
    assert load_config(TWO, DEFAULT_CONFIG).ppo_kwargs["policy_kwargs"]["net_arch"] == {
        "pi": [64, 64], "vf": [64, 64]}


def _calls(tree: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name):
                names.add(f.id)
            elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
                names.add(f"{f.value.id}.{f.attr}")
    return names


def test_issue13_no_eval_or_raw_pickle_in_the_training_side():
    """agents/ and train.py call neither eval/exec nor pickle.load(s) (old code did both)."""
    for path in [*sorted((REPO / "agents").rglob("*.py")), REPO / "train.py"]:
        calls = _calls(ast.parse(path.read_text()))
        bad = calls & {"eval", "exec", "pickle.load", "pickle.loads", "cloudpickle.load"}
        assert not bad, f"{path.name} calls {bad}"


@pytest.mark.slow
def test_issue13_vecnormalize_read_by_sb3_loader(two_run, monkeypatch):
    """PPOPolicy.load reads vecnormalize.pkl through VecNormalize.load with a venv of the env's
    spaces (old code: a raw pickle.load, no venv)."""
    seen = []
    original = VecNormalize.load

    def spy(load_path, venv):
        seen.append((Path(load_path).name, venv.observation_space.shape, venv.num_envs))
        return original(load_path, venv)

    monkeypatch.setattr(VecNormalize, "load", staticmethod(spy))
    policy = PPOPolicy.load(two_run, TWO, device="cpu")
    obs_shape = gym.make(TWO).observation_space.shape
    assert seen == [("vecnormalize.pkl", obs_shape, 1)]
    assert isinstance(policy.vecnormalize, VecNormalize) and not policy.vecnormalize.training


def test_issue13_vecnormalize_of_another_env_is_refused_on_load(two_run):
    """A vecnormalize.pkl of FiveLink beside a TwoLink model fails at load with both shapes named
    (old code loaded it and failed later with a numpy broadcast error)."""
    shutil.copy(RESULTS[FIVE] / "vecnormalize.pkl", two_run / "vecnormalize.pkl")
    with pytest.raises(ModelEnvMismatch, match=r"\(50,\).*\(20,\)|\(20,\).*\(50,\)"):
        PPOPolicy.load(two_run, TWO, device="cpu")


# -- item 4: the model must fit the env -----------------------------------------------------------


@pytest.mark.parametrize("policy", ["all", "ppo", "baseline_tuned"])
def test_issue13_model_of_another_env_is_refused(two_run, tmp_path, capsys, no_tuning, policy):
    """A TwoLink model evaluated with --env FiveLink is a usage error naming both envs, before
    anything runs (old code: a numpy broadcast error, or TwoLink's tuned gains on FiveLink)."""
    out = tmp_path / "report"
    err = _usage_error(["--env", FIVE, "--model", str(two_run / "model.zip"), "--policy", policy,
                        "--episodes", "2", "--out", str(out), "--no-plots"], capsys)
    assert TWO in err and FIVE in err
    assert not out.exists()


def test_issue13_model_without_policy_json_is_checked_by_its_spaces(tmp_path):
    """Without policy.json the model's own spaces are compared with the env's."""
    run = _copy_run(TWO, tmp_path / "bare", ("model.zip",))
    with pytest.raises(ModelEnvMismatch, match=FIVE):
        PPOPolicy.load(run, FIVE, device="cpu")
    PPOPolicy.load(run, TWO, device="cpu")  # its own env is fine


def test_issue13_tuned_gains_never_cross_envs(monkeypatch):
    """tuned_gains_for reuses a run's tuned gains on the run's env only, and searches afresh for
    any other env."""
    two_meta = json.loads((RESULTS[TWO] / "policy.json").read_text())
    searched = []
    monkeypatch.setattr(tuning, "tune_gains",
                        lambda env_id: searched.append(env_id) or {"kc": 1.0, "kv": 2.0})
    assert tuning.tuned_gains_for(TWO, two_meta) == two_meta["tuned_gains"]
    assert (two_meta["tuned_gains"]["kc"], two_meta["tuned_gains"]["kv"]) == (160.0, 40.0)
    assert searched == []
    assert tuning.tuned_gains_for(FIVE, two_meta) == {"kc": 1.0, "kv": 2.0}
    assert tuning.tuned_gains_for(FIVE, None) == {"kc": 1.0, "kv": 2.0}
    assert searched == [FIVE, FIVE]


# -- item 5: evaluation never replaces the training report ----------------------------------------


def test_issue13_evaluate_writes_beside_the_training_report(two_run, no_tuning):
    """Without --out the report goes to DIR/evaluate-<env>-<seed>/; train.py's report.json is
    left byte for byte (old code overwrote it)."""
    before = (two_run / "report.json").read_bytes()
    summary = evaluate.main(["--env", TWO, "--model", str(two_run / "model.zip"),
                             "--episodes", "2", "--no-plots"])
    assert (two_run / "report.json").read_bytes() == before
    assert not (two_run / "report.md").exists()
    sub = two_run / f"evaluate-TwoLink-v0-{seeds.EVAL_SEED}"
    rep = json.loads((sub / "report.json").read_text())
    assert set(rep) == {"ppo", "baseline", "baseline_tuned", "meta"}
    assert {k: v for k, v in rep.items() if k != "meta"} == summary
    assert rep["meta"]["model"] == "../model.zip"  # relative to the report, never absolute
    assert rep["meta"]["tuned_gains"]["kc"] == 160.0  # TwoLink's own saved search


def test_issue13_evaluate_refuses_to_overwrite_a_training_report(two_run, capsys, no_tuning):
    """--out pointing at a training run's folder needs --force."""
    before = (two_run / "report.json").read_bytes()
    argv = ["--env", TWO, "--model", str(two_run), "--policy", "baseline", "--episodes", "2",
            "--out", str(two_run), "--no-plots"]
    err = _usage_error(argv, capsys)
    assert "--force" in err and str(two_run) in err
    assert (two_run / "report.json").read_bytes() == before
    evaluate.main([*argv, "--force"])
    assert set(json.loads((two_run / "report.json").read_text())) == {"baseline", "meta"}


# -- item 6: a missing model fails first, with what was expected ----------------------------------


@pytest.mark.parametrize("given", ["missing", "missing/model.zip", "empty_dir"])
def test_issue13_missing_model_fails_before_anything_runs(tmp_path, capsys, no_tuning, given):
    """A missing model (or a folder without one) is a usage error saying what was expected, before
    the gain search (old code: tuned first, then '.../model.zip.zip' or IsADirectoryError)."""
    (tmp_path / "empty_dir").mkdir()
    path = tmp_path / given
    err = _usage_error(["--env", TWO, "--model", str(path), "--episodes", "2",
                        "--out", str(tmp_path / "out"), "--no-plots"], capsys)
    assert "expected" in err and "model.zip" in err and str(path) in err
    assert "model.zip.zip" not in err
    assert not (tmp_path / "out").exists()


def test_issue13_model_path_forms(two_run, no_tuning, tmp_path):
    """--model accepts DIR, DIR/model.zip and DIR/model, all the same run."""
    forms = [two_run, two_run / "model.zip", two_run / "model"]
    assert {find_run(p).model for p in forms} == {two_run / "model.zip"}
    summary = evaluate.main(["--env", TWO, "--model", str(two_run), "--policy", "ppo",
                             "--episodes", "2", "--out", str(tmp_path / "r"), "--no-plots"])
    assert set(summary) == {"ppo"}


# -- issue 8 item 8: one record, one seed module, committed runs still load -----------------------


@pytest.mark.parametrize("env_id", [TWO, FIVE])
def test_committed_runs_still_load(env_id):
    """results/*/ (written with the old policy.json keys) load: residual scale 1.0, paper gains,
    and the policy acts on raw observations."""
    run = find_run(RESULTS[env_id])
    assert run.env_id == env_id and run.residual == ResidualSettings(scale=1.0)
    policy = PPOPolicy.load(RESULTS[env_id], env_id, device="cpu")
    obs, _ = gym.make(env_id).reset(seed=seeds.EVAL_SEED)
    a, _ = policy.predict(obs)
    assert a.shape == gym.make(env_id).action_space.shape and np.all(np.abs(a) <= 1.0)


def test_residual_settings_round_trip_through_policy_json():
    """ResidualSettings <-> policy.json's old keys, and from the yml's wrapper kwargs."""
    s = ResidualSettings.from_kwargs({"scale": 0.25, "kc": 20, "kv": 5, "gate": 0.1})
    assert s == ResidualSettings(0.25, 20.0, 5.0, 0.1)
    assert s.to_meta() == {"residual_scale": 0.25, "residual_gains": {"kc": 20.0, "kv": 5.0},
                           "residual_gate": 0.1}
    assert ResidualSettings.from_meta(s.to_meta()) == s
    assert ResidualSettings.from_meta({"residual_scale": None}) is None
    with pytest.raises(ValueError, match="gain"):
        ResidualSettings.from_kwargs({"gain": 1.0})


def test_seeds_live_in_one_module():
    """Every seed range comes from agents.seeds, and a training seed may not reach them."""
    assert tuning.TUNING_SEED is seeds.TUNING_SEED == 500_000
    assert callbacks.VALIDATION_SEED is seeds.VALIDATION_SEED == 900_000
    assert comparison.EVAL_SEED is seeds.EVAL_SEED == 1_000_000
    seeds.check_training_seed(0, 16)
    with pytest.raises(ValueError, match="500000"):
        seeds.check_training_seed(499_990, 16)


def _agents_imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module == "agents":
            names |= {f"agents.{a.name}" for a in node.names}
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("agents."):
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names |= {a.name for a in node.names if a.name.startswith("agents.")}
    return names


def test_agents_modules_have_no_import_cycle():
    """The import graph of agents/ (top-level and deferred imports alike) is acyclic (old code:
    evaluate <-> tuning)."""
    graph = {f"agents.{p.stem}": _agents_imports(p)
             for p in (REPO / "agents").rglob("*.py") if p.stem != "__init__"}
    state: dict[str, int] = {}

    def visit(node: str, stack: list[str]) -> None:
        if state.get(node) == 2:
            return
        assert state.get(node) != 1, "import cycle: " + " -> ".join([*stack, node])
        state[node] = 1
        for dep in sorted(graph.get(node, ())):
            visit(dep, [*stack, node])
        state[node] = 2

    for node in sorted(graph):
        visit(node, [])


def test_review_bad_counts_and_residual_settings_are_refused(tmp_path):
    """--episodes 0, --total-timesteps 0 / --n-envs 0 and a zero gate fail with a clear message
    instead of running with a fallback or producing NaN actions."""
    import train
    from agents.evaluation import evaluate
    from agents.training.residual import ResidualSettings

    with pytest.raises(SystemExit):
        evaluate.main(["--env", "sar_gym/TwoLink-v0", "--policy", "baseline", "--episodes", "0",
                       "--out", str(tmp_path / "e")])
    for flag in ("--total-timesteps", "--n-envs"):
        with pytest.raises(SystemExit, match=flag):
            train.main([flag, "0", "--out", str(tmp_path / "t")])
    for kwargs in ({"gate": 0.0}, {"scale": -1.0}, {"kc": float("nan")}):
        with pytest.raises(ValueError, match="residual"):
            ResidualSettings(1.0, **kwargs) if "scale" not in kwargs else ResidualSettings(**kwargs)
