"""Issue 9, the agents side: the metric definitions (effort, success) and the evaluation under
conditions (``python -m agents.evaluate --conditions ... --env-kwargs ...``, the robustness
sweeps). Everything runs the real env on a couple of episodes; nothing trains."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import sar_gym  # noqa: F401  (registers the envs)
from agents import seeds
from agents.evaluation import comparison, episodes, evaluate, robustness
from agents.evaluation.policies import baseline_policy
from sar_gym.conditions import CONDITIONS, SWEEPS

ENV = "sar_gym/TwoLink-v0"
TUNED = (160.0, 40.0)  # TwoLink's tuned gains (results/TwoLink-v0/policy.json), not searched here


class Constant:
    """A policy that always plays the same action."""

    def __init__(self, env, value: float) -> None:
        self.shape = env.single_action_space.shape
        self.value = value

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.full((len(obs), *self.shape), self.value, dtype=np.float32), None


def _usage_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        evaluate.main(argv)
    assert e.value.code == 2
    return capsys.readouterr().err


# -- the metrics -----------------------------------------------------------------------------------


def test_effort_of_zero_action_is_zero():
    env = episodes.make_eval_env(ENV, 2)
    m = episodes.run_episodes(env, Constant(env, 0.0), seeds.EVAL_SEED).metrics
    np.testing.assert_array_equal(m["effort"], 0.0)


@pytest.mark.parametrize("a", [0.3, -0.7, 1.0, 2.5])
def test_effort_of_constant_tangential_action_is_u_max_times_a(a):
    """‖u_j‖ = u_max·|clip(a)|, in m/s² (old code: the mean ‖f_i‖ in N, gravity included)."""
    env = episodes.make_eval_env(ENV, 2)
    u_max = env.sar_spec.u_max
    m = episodes.run_episodes(env, Constant(env, a), seeds.EVAL_SEED).metrics
    a32 = float(np.float32(min(abs(a), 1.0)))  # the policy's float32 action, as the env reads it
    np.testing.assert_allclose(m["effort"], u_max * a32, rtol=1e-12)


def test_effort_of_projected_action_drops_the_component_along_the_rod():
    """Projected actions: ‖P_j u_max a_j‖, so a along the rod costs nothing and a ⊥ the rod
    costs u_max‖a‖."""
    env = episodes.make_eval_env(ENV, 3, {"action_mode": "projected"})
    spec = env.sar_spec
    obs, _ = env.reset(seed=seeds.EVAL_SEED)
    r = spec.obs.field(obs, "direction").astype(float)  # (B, n-1, 2), unit vectors
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    normal = np.stack([-r[..., 1], r[..., 0]], axis=-1)
    B = len(obs)
    along = episodes.action_effort(spec, obs, (0.5 * r).reshape(B, -1))
    across = episodes.action_effort(spec, obs, (0.5 * normal).reshape(B, -1))
    np.testing.assert_allclose(along, 0.0, atol=1e-6)
    np.testing.assert_allclose(across, 0.5 * spec.u_max, rtol=1e-6)


def test_success_of_tuned_baseline_on_nominal_twolink():
    env = episodes.make_eval_env(ENV, 2)
    m = episodes.run_episodes(env, baseline_policy(env, *TUNED), seeds.EVAL_SEED).metrics
    np.testing.assert_array_equal(m["success"], 1.0)
    idle = episodes.run_episodes(env, Constant(env, 0.0), seeds.EVAL_SEED).metrics
    np.testing.assert_array_equal(idle["success"], 0.0)  # no control: the rods never settle


def _last_second_ratio(seed: int) -> float:
    """max over rods of (RMS edge error over the last round(1/dt) samples) / ℓ_j, from a single
    env stepped by hand under the paper-gain controller."""
    env = gym.make(ENV)
    spec = env.unwrapped.sar_spec
    ctrl = baseline_policy(env)
    obs, info = env.reset(seed=seed)
    errs = [info["edge_error"]]
    done = False
    while not done:
        action, _ = ctrl.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        errs.append(info["edge_error"])
        done = terminated or truncated
    k = round(1.0 / spec.dt)
    rms = np.sqrt(np.mean(np.square(errs[-k:]), axis=0))
    return float(np.max(rms / spec.lengths))


def test_success_is_the_last_second_rms_against_the_threshold(monkeypatch):
    """success flips exactly where the last second's RMS (per rod, over ℓ_j) crosses
    SUCCESS_FRACTION, computed independently from a hand-stepped single env."""
    ratio = _last_second_ratio(seeds.EVAL_SEED)
    env = episodes.make_eval_env(ENV, 1)
    for fraction, expected in ((ratio * 1.001, 1.0), (ratio * 0.999, 0.0)):
        monkeypatch.setattr(episodes, "SUCCESS_FRACTION", fraction)
        m = episodes.run_episodes(env, baseline_policy(env), seeds.EVAL_SEED).metrics
        assert m["success"][0] == expected, (fraction, ratio)


# -- conditions ------------------------------------------------------------------------------------


def test_parse_conditions_and_env_kwargs():
    assert list(comparison.parse_conditions("all")) == list(CONDITIONS)
    assert comparison.parse_conditions("noise, nominal") == {"noise": CONDITIONS["noise"],
                                                            "nominal": {}}
    assert list(comparison.parse_conditions("nominal,all")) == ["nominal", "all"]  # the preset
    for bad in ("bogus", "nominal,bogus", "", "noise,noise"):
        with pytest.raises(ValueError):
            comparison.parse_conditions(bad)
    assert comparison.parse_env_kwargs('{"n_links": 20}') == {"n_links": 20}
    assert comparison.parse_env_kwargs(None) == {}
    for bad in ("{n_links: 20}", "[1, 2]", '"x"'):
        with pytest.raises(ValueError):
            comparison.parse_env_kwargs(bad)
    assert comparison.condition_kwargs({"obs_noise": 0.1, "dt": 0.01}, {"obs_noise": 0.05}) == {
        "obs_noise": 0.05, "dt": 0.01}


def test_evaluate_cli_conditions_baseline(tmp_path):
    """--conditions nominal,noise: one table per preset, the same episodes under each; nominal
    equals the plain comparison, noise differs; the per-episode metrics are in report.json."""
    out = tmp_path / "r"
    summaries = evaluate.main(["--env", ENV, "--policy", "baseline", "--episodes", "2",
                               "--conditions", "nominal,noise", "--no-sweeps", "--out", str(out)])
    rep = json.loads((out / "report.json").read_text())
    assert set(rep) == {"conditions", "episodes", "meta"}
    assert list(rep["conditions"]) == ["nominal", "noise"] == list(summaries)
    assert rep["conditions"] == summaries
    assert rep["meta"]["conditions"] == {"nominal": {}, "noise": CONDITIONS["noise"]}
    plain, runs = comparison.compare(ENV, {"baseline": baseline_policy(
        episodes.make_eval_env(ENV, 1))}, 2)
    assert rep["conditions"]["nominal"] == plain
    per = rep["episodes"]
    assert per["nominal"]["baseline"]["rms_edge_error"] == runs["baseline"].metrics[
        "rms_edge_error"].tolist()
    assert len(per["noise"]["baseline"]["effort"]) == 2
    assert per["noise"]["baseline"]["rms_edge_error"] != per["nominal"]["baseline"][
        "rms_edge_error"]
    text = (out / "report.md").read_text()
    assert "## nominal" in text and "## noise" in text and "m/s²" in text
    assert not (out / "robustness.png").exists()  # --no-sweeps


def test_evaluate_env_kwargs_compose_with_conditions(tmp_path):
    """--env-kwargs reaches every env: {"obs_noise": 0.05} under nominal is the noise preset."""
    a = evaluate.main(["--env", ENV, "--policy", "baseline", "--episodes", "2", "--conditions",
                       "nominal", "--no-sweeps", "--out", str(tmp_path / "a"),
                       "--env-kwargs", json.dumps(CONDITIONS["noise"])])
    b = evaluate.main(["--env", ENV, "--policy", "baseline", "--episodes", "2", "--conditions",
                       "noise", "--no-sweeps", "--out", str(tmp_path / "b")])
    assert a["nominal"] == b["noise"]
    rep = json.loads((tmp_path / "a" / "report.json").read_text())
    assert rep["meta"]["env_kwargs"] == CONDITIONS["noise"]


@pytest.mark.slow
def test_evaluate_cli_sweeps(tmp_path):
    """With sweeps (the default), the robustness figure: one curve per sweep and policy, over
    the sweep's magnitudes, nominal (magnitude 0) first and equal to the nominal preset."""
    out = tmp_path / "r"
    evaluate.main(["--env", ENV, "--policy", "baseline", "--episodes", "1", "--conditions",
                   "nominal", "--out", str(out)])
    rep = json.loads((out / "report.json").read_text())
    assert rep["meta"]["robustness"] == {"figure": "robustness.png", "data": "robustness.json"}
    curves = json.loads((out / "robustness.json").read_text())
    assert set(curves) == set(SWEEPS) == {"mass", "noise", "delay", "push"}
    nominal = rep["conditions"]["nominal"]["baseline"]["rms_edge_error"]["mean"]
    for name, c in curves.items():
        assert c["magnitudes"] == [m for m, _ in SWEEPS[name]] and c["magnitudes"][0] == 0
        mean = c["policies"]["baseline"]["mean"]
        assert len(mean) == len(c["magnitudes"])
        assert mean[0] == pytest.approx(nominal, rel=1e-12)
    assert (out / "robustness.png").stat().st_size > 0


@pytest.mark.slow
def test_robustness_plot_has_a_panel_per_sweep(tmp_path):
    probe = episodes.make_eval_env(ENV, 1)
    pols = {"baseline": baseline_policy(probe), "baseline_tuned": baseline_policy(probe, *TUNED)}
    sweeps = {"delay": [SWEEPS["delay"][0], SWEEPS["delay"][-1]], "noise": SWEEPS["noise"][:2]}
    curves = robustness.sweep(ENV, pols, episodes=1, sweeps=sweeps)
    assert set(curves["delay"]["policies"]) == set(pols)
    delay = curves["delay"]["policies"]["baseline_tuned"]["mean"]
    assert delay[1] > delay[0]  # the longest delay hurts the high-gain controller
    robustness.write(curves, tmp_path)
    assert json.loads((tmp_path / "robustness.json").read_text()) == json.loads(
        json.dumps(curves))
    assert (tmp_path / "robustness.png").stat().st_size > 0


@pytest.mark.parametrize("argv, says", [
    (["--conditions", "bogus"], "nominal"),
    (["--conditions", "nominal,windy"], "'windy'"),
    (["--env-kwargs", "{n_links: 20}"], "JSON"),
    (["--env-kwargs", "[1, 2]"], "JSON object"),
    (["--env-kwargs", '{"bogus": 1}'], "bogus"),
])
def test_evaluate_bad_conditions_or_env_kwargs_are_usage_errors(argv, says, capsys, tmp_path):
    err = _usage_error(["--env", ENV, "--policy", "baseline", "--episodes", "1", "--out",
                        str(tmp_path / "r"), *argv], capsys)
    assert says in err
    assert not (tmp_path / "r").exists()
