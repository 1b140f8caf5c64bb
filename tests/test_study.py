"""Issue 9, the study (``python -m agents.study``): the rliable aggregation on synthetic scores
(hand-checked IQM, probability of improvement of dominated/dominating policies, the schema), the
time to beat the paper gains, the CLI's input checks, and one end-to-end study on a tiny budget
(one seed of plain PPO, 1024 steps, 5 episodes, two presets): its files and schema, resume, and a
trial that repeats exactly from its seed.

Issue 12: where Ray is installed, the twin study runs on Ray Tune (``--backend ray``, a local
Ray in a child process), and its trial's training is killed (SIGKILL) after its first
checkpoint: Tune retries it from there, the study completes, and every number equals the
sequential backend's, the resumed trial's weights included, bit for bit.

Issue 23, item 12: the two studies run under other thread settings (the sequential one here
with 2 torch threads and OMP/MKL/OpenBLAS at 2, Ray's workers with the OMP_NUM_THREADS=1 Ray
gives a 1-CPU trial), yet their trials run under the same pinned ones
(:data:`agents.studies.trials.THREAD_ENV`), recorded, and give the same numbers. 5 episodes, a batch
of 5 observations: torch's CPU matmul sums it in another order at 2 threads than at 1 (2
episodes do not show it), which moved the ninth digit before the pin."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

import sar_gym  # noqa: F401  (registers the envs)
from agents.evaluation.comparison import compare
from agents.evaluation.episodes import make_eval_env
from agents.evaluation.policies import analytic_policies
from agents.studies import study, trials
from agents.studies.trials import PID_FILE
from agents.training.artifacts import REPO
from agents.training.resume import latest
from sar_gym.conditions import CONDITIONS

ENV = "sar_gym/TwoLink-v0"
REPS = 200
EPISODES = 5  # a batch size whose matmul depends on the thread count (see above)
RAY = importlib.util.find_spec("ray") is not None
TINY = ["--env", ENV, "--seeds", "1", "--variants", "ppo", "--total-timesteps", "1024",
        "--episodes", str(EPISODES), "--conditions", "nominal,noise", "--n-envs", "4",
        "--eval-freq", "512", "--reps", str(REPS)]


# -- aggregation on synthetic scores ---------------------------------------------------------------


def test_iqm_and_per_seed_match_a_hand_computation():
    """IQM = the mean of the middle half: of 0..7 that is mean(2, 3, 4, 5) = 3.5."""
    x = np.arange(8.0).reshape(2, 4)  # (seeds, episodes)
    agg = study.aggregate({"a": {"nominal": x}}, reps=REPS)
    e = agg["variants"]["a"]["conditions"]["nominal"]
    assert e["iqm"] == pytest.approx(3.5)
    assert e["per_seed"] == [1.5, 5.5]
    assert e["mean"] == pytest.approx(3.5)
    lo, hi = e["ci"]
    assert 0.0 <= lo <= 3.5 <= hi <= 7.0 and lo < hi
    y = np.array([[0.0, 1.0, 2.0, 3.0, 100.0, -100.0, 4.0, 5.0]])  # outliers are trimmed
    iqm = study.aggregate({"a": {"c": y}}, reps=REPS)["variants"]["a"]["conditions"]["c"]["iqm"]
    assert iqm == pytest.approx(np.mean([1.0, 2.0, 3.0, 4.0]))


def test_probability_of_improvement_dominated_dominating_and_tie():
    """Lower RMS is better: a policy below baseline_tuned on every episode has P = 1, one above
    on every episode P = 0, the same scores P = 0.5."""
    rng = np.random.default_rng(0)
    ref = rng.uniform(0.02, 0.05, size=(1, 6))  # analytic: (1, episodes)
    scores = {"baseline_tuned": {"c": ref},
              "better": {"c": np.tile(ref, (3, 1)) - rng.uniform(1e-4, 1e-3, size=(3, 6))},
              "worse": {"c": np.tile(ref, (3, 1)) + rng.uniform(1e-4, 1e-3, size=(3, 6))},
              "same": {"c": np.tile(ref, (3, 1))}}
    v = study.aggregate(scores, reps=REPS)["variants"]
    assert v["better"]["conditions"]["c"]["p_improvement"] == 1.0
    assert v["worse"]["conditions"]["c"]["p_improvement"] == 0.0
    assert v["same"]["conditions"]["c"]["p_improvement"] == 0.5
    assert "p_improvement" not in v["baseline_tuned"]["conditions"]["c"]


def test_p_improvement_over_every_analytic_policy():
    """Against each analytic policy, for the learned ones only; study.md's table lists the worst:
    a variant that beats one law on every episode and ties another is only as good as the tie."""
    from agents.studies.study_report import _every_law_lines

    rng = np.random.default_rng(2)
    weak = rng.uniform(0.5, 0.6, size=(1, 6))
    strong = rng.uniform(0.01, 0.02, size=(1, 6))
    learned = np.tile(strong, (2, 1))  # ties the strong law, beats the weak one everywhere
    scores = {"law_weak": {"c": weak}, "law_strong": {"c": strong}, "ppo": {"c": learned}}
    v = study.aggregate(scores, reference="law_weak", reps=REPS,
                        analytic=("law_weak", "law_strong"))["variants"]
    assert v["ppo"]["conditions"]["c"]["p_improvement_over"] == {"law_weak": 1.0,
                                                                "law_strong": 0.5}
    assert "p_improvement_over" not in v["law_strong"]["conditions"]["c"]
    lines = _every_law_lines(v)
    assert lines[-1] == "| ppo | c | 1.00 | 0.50 | 0.50 |"
    assert _every_law_lines(study.aggregate(scores, reps=REPS)["variants"]) == []


def test_aggregate_schema_profiles_and_determinism():
    rng = np.random.default_rng(1)
    scores = {name: {c: rng.uniform(0.01, 0.1, size=shape) for c in ("nominal", "noise")}
              for name, shape in (("ppo", (3, 5)), ("baseline", (1, 5)),
                                  ("baseline_tuned", (1, 5)))}
    a = study.aggregate(scores, reps=REPS)
    assert a == study.aggregate(scores, reps=REPS)  # seeded bootstrap
    assert set(a["variants"]) == set(scores)
    for name, v in a["variants"].items():
        for c, e in v["conditions"].items():
            assert {"iqm", "ci", "per_seed", "mean"} <= set(e)
            assert len(e["per_seed"]) == scores[name][c].shape[0]
            assert e["ci"][0] <= e["iqm"] <= e["ci"][1]
    for c, prof in a["profiles"].items():
        tau = np.asarray(prof["tau"])
        assert tau[0] == 0.0 and np.all(np.diff(tau) > 0)
        for name, curve in prof["policies"].items():
            f = np.asarray(curve["fraction"])
            assert np.all(np.diff(f) >= 0) and f[0] == 0.0 and f[-1] == 1.0
            x = scores[name][c]
            np.testing.assert_allclose(f, [(x <= t).mean() for t in tau])
            assert np.all(np.asarray(curve["ci_low"]) <= f + 1e-12)
            assert np.all(f <= np.asarray(curve["ci_high"]) + 1e-12)
    json.dumps(a)  # JSON-safe


def test_ci_covers_seeds_and_episodes():
    """The bootstrap resamples seeds too: a seed-to-seed offset widens the CI."""
    rng = np.random.default_rng(2)
    base = rng.normal(1.0, 0.01, size=(4, 20))
    offset = base + np.array([[0.0], [0.5], [1.0], [1.5]])
    w = [np.diff(study.aggregate({"a": {"c": x}}, reps=REPS)["variants"]["a"]["conditions"]["c"]
                 ["ci"])[0] for x in (base, offset)]
    assert w[1] > 10 * w[0]


def test_time_to_beat_the_paper_gains():
    curve = {"points": [{"timesteps": 0, "rms_edge_error": 0.05},
                        {"timesteps": 1000, "rms_edge_error": 0.045},
                        {"timesteps": 2000, "rms_edge_error": 0.03},
                        {"timesteps": 4000, "rms_edge_error": 0.02}],
             "baselines": {"baseline": {"rms_edge_error": 0.04}}}
    t = study.time_to_beat(curve, {"total_timesteps": 4000, "wall_time_s": 10.0})
    assert (t["timesteps"], t["wall_time_s"], t["estimated"]) == (2000, 5.0, True)
    for p, w in zip(curve["points"], (0.5, 2.0, 4.5, 9.0), strict=True):
        p["wall_time_s"] = w
    t = study.time_to_beat(curve, {"total_timesteps": 4000, "wall_time_s": 10.0})
    assert (t["timesteps"], t["wall_time_s"], t["estimated"]) == (2000, 4.5, False)
    curve["baselines"]["baseline"]["rms_edge_error"] = 0.01
    never = study.time_to_beat(curve, {"total_timesteps": 4000, "wall_time_s": 10.0})
    assert never["timesteps"] is None and never["wall_time_s"] is None
    s = study.summarize_times([t, never, {**t, "wall_time_s": 6.5}])
    assert (s["beaten"], s["seeds"], s["median_wall_time_s"]) == (2, 3, 5.5)


def test_parse_seeds():
    assert study.parse_seeds("5") == [0, 1, 2, 3, 4]
    assert study.parse_seeds("0,3,7") == [0, 3, 7]
    assert study.parse_seeds("7,") == [7]
    for bad in ("0", "-1,2", "1,1", "x", "1.5", ""):
        with pytest.raises(ValueError):
            study.parse_seeds(bad)


@pytest.mark.parametrize("argv, says", [
    (["--variants", "ppo,sac"], "ppo_residual"),
    (["--seeds", "0"], "--seeds"),
    (["--conditions", "nominal,windy"], "'windy'"),
    (["--env-kwargs", "{oops"], "JSON"),
    (["--env-kwargs", '{"bogus": 1}'], "bogus"),
    (["--episodes", "0"], "--episodes"),
    (["--jobs", "0"], "--jobs"),
    (["--total-timesteps", "0"], "--total-timesteps"),
    (["--env", "sar_gym/Nope-v0"], "Nope"),
    (["--address", "localhost:6379"], "--backend ray"),
    (["--backend", "ray", "--cpus-per-trial", "0"], "--cpus-per-trial"),
])
def test_study_bad_input_is_a_usage_error(argv, says, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        study.main([*TINY, "--out", str(tmp_path / "s"), *argv])
    assert e.value.code == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_a_trial_pins_its_threads(tmp_path, monkeypatch):
    """train.py's process gets :data:`agents.studies.trials.THREAD_ENV` over the host's variables,
    and the evaluation runs at :data:`agents.studies.trials.THREADS` torch threads, the caller's
    again after (issue 23, item 12)."""
    import torch

    for name in trials.THREAD_ENV:
        monkeypatch.setenv(name, "7")
    names = list(trials.THREAD_ENV)
    probe = f"import json, os; print(json.dumps({{k: os.environ[k] for k in {names}}}))"
    assert trials._train([sys.executable, "-c", probe], tmp_path, None) == 0
    assert json.loads((tmp_path / "train.log").read_text()) == trials.THREAD_ENV
    before = torch.get_num_threads()
    torch.set_num_threads(3)
    try:
        with trials.pinned_threads() as threads:
            assert torch.get_num_threads() == trials.THREADS
        assert threads == trials.thread_settings()
        assert torch.get_num_threads() == 3
    finally:
        torch.set_num_threads(before)


# -- one tiny study, end to end --------------------------------------------------------------------


def _kill_after_first_checkpoint(folder: Path, killed: dict, stop: threading.Event) -> None:
    """SIGKILL the trial's train.py as soon as it has written a checkpoint."""
    while not stop.is_set():
        pid = folder / PID_FILE
        if latest(folder) is not None and pid.is_file():
            try:
                os.kill(int(pid.read_text()), signal.SIGKILL)
            except (ProcessLookupError, ValueError):
                pass  # it has just finished, or the file is being written: look again
            else:
                killed["at"] = latest(folder).name
                return
        time.sleep(0.02)


@pytest.fixture(scope="module")
def twins(tmp_path_factory):
    """The same tiny study twice at once, to save time on 2 cores: ``python -m agents.study``
    in a child process (on Ray, its trial killed once, where Ray is installed; no thread
    variable set, so Ray sets OMP_NUM_THREADS=1 in its workers) and ``study.main`` here, with
    2 torch threads and the thread variables at 2 for what it starts, into two folders.
    Returns (folder, study.main's result, the child's folder, what was killed)."""
    import torch

    out, other = tmp_path_factory.mktemp("study"), tmp_path_factory.mktemp("twin")
    backend = ["--backend", "ray", "--no-sweeps"] if RAY else []
    plain = {k: v for k, v in os.environ.items() if k not in trials.THREAD_ENV}
    child = subprocess.Popen([sys.executable, "-m", "agents.study", *TINY, "--out", str(other),
                              "--no-plots", *backend], cwd=REPO, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True, env=plain)
    killed: dict = {}
    stop = threading.Event()
    if RAY:
        threading.Thread(target=_kill_after_first_checkpoint, daemon=True,
                         args=(other / "trials/ppo-s0", killed, stop)).start()
    threads = torch.get_num_threads()
    try:
        with pytest.MonkeyPatch.context() as mp:
            for name in trials.THREAD_ENV:
                mp.setenv(name, "2")
            torch.set_num_threads(2)
            result = study.main([*TINY, "--out", str(out)])
    finally:
        torch.set_num_threads(threads)
        _, err = child.communicate(timeout=600)
        stop.set()
    assert child.returncode == 0, err[-3000:]
    return out, result, other, killed


@pytest.fixture(scope="module")
def tiny(twins):
    return twins[0], twins[1]


@pytest.mark.slow
def test_study_writes_its_files_and_schema(tiny):
    out, result = tiny
    for name in ("study.json", "study.md", "performance_profiles.png", "conditions_iqm.png",
                 "trials/ppo-s0/conditions.json", "trials/ppo-s0/model.zip"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    data = json.loads((out / "study.json").read_text())
    assert data == json.loads(json.dumps(result))
    assert data["env_id"] == ENV and data["seeds"] == [0]
    assert list(data["variants"]) == ["ppo", "baseline", "baseline_tuned"]
    for name, v in data["variants"].items():
        assert list(v["conditions"]) == ["nominal", "noise"]
        for e in v["conditions"].values():
            assert {"iqm", "ci", "per_seed"} <= set(e) and len(e["ci"]) == 2
            assert len(e["per_seed"]) == 1
            assert ("p_improvement" in e) == (name != "baseline_tuned")
    assert data["variants"]["ppo"]["kind"] == "learned"
    assert data["variants"]["baseline"]["seed_independent"] is True
    t = data["variants"]["ppo"]["time_to_beat_paper"]
    assert t["seeds"] == 1 and t["per_seed"][0]["seed"] == 0
    meta = data["meta"]
    assert meta["budgets"]["total_timesteps"] == 1024 and meta["budgets"]["episodes"] == EPISODES
    assert meta["backend"] == "sequential" and meta["cluster"] is False
    assert meta["conditions"] == json.loads(json.dumps(
        {"nominal": CONDITIONS["nominal"], "noise": CONDITIONS["noise"]}))
    assert meta["command"].startswith("python -m agents.study --env")
    text = (out / "study.json").read_text() + (out / "study.md").read_text() + (
        out / "trials/ppo-s0/conditions.json").read_text()
    for absolute in (str(out), str(REPO), str(Path.home())):
        assert absolute not in text, absolute
    md = (out / "study.md").read_text()
    assert "| ppo |" in md and "P(improvement over baseline_tuned)" in md


@pytest.mark.slow
def test_study_scores_are_the_trial_and_analytic_episodes(tiny):
    """The aggregated numbers are those of the episodes: the trial's conditions.json for PPO,
    and a fresh comparison of the analytic policies on the same seeds (5 episodes: the IQM,
    the 25% trimmed mean, is the mean of the middle three)."""
    out, data = tiny

    def iqm(x):
        return np.sort(x)[1:4].mean()

    trial = json.loads((out / "trials/ppo-s0/conditions.json").read_text())
    for c in ("nominal", "noise"):
        rms = trial["conditions"][c]["rms_edge_error"]
        assert len(rms) == EPISODES
        assert data["variants"]["ppo"]["conditions"][c]["iqm"] == pytest.approx(iqm(rms))
    tuned = json.loads((out / "trials/ppo-s0/policy.json").read_text())["tuned_gains"]
    pols = analytic_policies(make_eval_env(ENV, 1), tuned)
    _, runs = compare(ENV, pols, EPISODES, env_kwargs=CONDITIONS["noise"])
    for name in ("baseline", "baseline_tuned"):
        e = data["variants"][name]["conditions"]["noise"]
        assert e["iqm"] == pytest.approx(iqm(runs[name].metrics["rms_edge_error"]))


@pytest.mark.slow
def test_study_resumes_without_retraining(tiny, capsys):
    out, data = tiny
    before = {p: (out / "trials/ppo-s0" / p).stat().st_mtime_ns
              for p in ("model.zip", "conditions.json", "train.log")}
    again = study.main([*TINY, "--out", str(out), "--no-sweeps", "--no-plots"])
    after = {p: (out / "trials/ppo-s0" / p).stat().st_mtime_ns for p in before}
    assert after == before
    assert again["variants"] == data["variants"]


@pytest.mark.slow
def test_study_refuses_a_trial_of_other_settings(tiny, capsys):
    out, _ = tiny
    with pytest.raises(SystemExit) as e:
        study.main([*TINY, "--out", str(out), "--total-timesteps", "512"])  # the last wins
    assert e.value.code == 2
    assert "--force" in capsys.readouterr().err


@pytest.mark.slow
def test_trial_is_deterministic_in_its_seed(twins):
    """The same (env, variant, seed, config), trained and evaluated in another process into
    another folder, under other inherited thread settings, gives the very same episodes and
    learning curve, under the same recorded thread settings."""
    out, _, other, _ = twins
    first, again = (json.loads((d / "trials/ppo-s0/conditions.json").read_text())
                    for d in (out, other))
    assert again["trial"] == first["trial"]
    assert first["threads"] == again["threads"] == trials.thread_settings()
    assert again["conditions"] == first["conditions"]
    strip = [{k: v for k, v in p.items() if k != "wall_time_s"}
             for p in first["learning_curve"]["points"]]
    assert strip == [{k: v for k, v in p.items() if k != "wall_time_s"}
                     for p in again["learning_curve"]["points"]]
    config = study.TrialConfig(str(other), 1024, EPISODES, ("nominal", "noise"), {}, 4, 512,
                               tuned_gains=again["trial"]["tuned_gains"])
    assert study.run_trial(ENV, "ppo", 0, config) == again  # a pure function: reused as is
    assert not (other / "study.md").read_text() == ""


@pytest.mark.slow
@pytest.mark.skipif(not RAY, reason="Ray is the [distributed] extra")
def test_on_ray_a_killed_trial_resumes_and_the_study_completes(twins):
    _, _, other, killed = twins
    assert killed.get("at", "").startswith("step-"), "the trial was never killed mid-run"
    assert f"resumed from {killed['at']}" in (other / "trials/ppo-s0/train.log").read_text()
    meta = json.loads((other / "study.json").read_text())["meta"]
    assert meta["backend"] == "ray" and meta["cluster"] is False
    assert any((other / "ray").rglob("checkpoint_*")), "Tune stored no checkpoint"


@pytest.mark.slow
@pytest.mark.skipif(not RAY, reason="Ray is the [distributed] extra")
def test_both_backends_give_the_same_numbers(twins):
    """The sequential study and the Ray one (whose trial was killed and resumed)."""
    out, data, other, _ = twins
    on_ray = json.loads((other / "study.json").read_text())
    assert list(on_ray["variants"]) == list(data["variants"])
    for name, v in data["variants"].items():
        for c, entry in v["conditions"].items():
            for key in ("iqm", "ci", "per_seed", "mean", "success", "p_improvement"):
                assert entry.get(key) == on_ray["variants"][name]["conditions"][c].get(key)
    for member in ("policy.pth", "policy.optimizer.pth"):  # the resumed trial's weights
        x, y = (zipfile.ZipFile(d / "trials/ppo-s0/model.zip").read(member) for d in (out, other))
        assert x == y, member
