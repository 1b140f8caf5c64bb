"""Issue 22, item 6's machinery: the agents' CLIs and the study on joint torques.

- :func:`agents.evaluation.policies.analytic_names` maps an env to its analytic policies:
  ``baseline``/``baseline_tuned`` on the rods' thrust, ``torque_mapped``/``torque_mapped_tuned``
  (and ``computed_torque`` at a pinned or railed root only) on joint torques; the policies built
  are the laws of :mod:`sar_gym.torque_control` at the stated gains.
- The score is a function of the env id (:func:`agents.studies.aggregate.score_metric`), and the
  time to beat the paper reads that metric of that law.
- ``agents.evaluate --policy`` refuses an analytic name the env does not have (computed torque on
  Reorient's free root, ``baseline`` on joint torques); the study refuses bad ``--tuned-gains``
  and a named preset the env refuses (the leader's thrust feed-forward, on joint torques; ``all``
  keeps the others);
  train.py's closing line names the laws of the actuation (the thrust's line as it always was).
- The training-time evaluation (CompareCallback) logs and prints the env's score beside the RMS
  error: the final edge error on the torque ids, nothing more where the score is the RMS.
- The residual rule on joint torques gates each motor's correction by the rod it drives
  (``actuated_rods``), checked on an observation where only one rod is on target.
- One tiny study on ``sar_gym/SwingUp-v0`` (2 seeds of ppo and ppo_residual, 1024 steps, 2
  episodes, the nominal preset, the tuned gains given): study.json names the torque laws,
  scores by the final edge error against ``torque_mapped_tuned``, and its numbers are those of
  the episodes.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import sar_gym  # noqa: F401  (registers the envs)
import train
from agents.evaluation import evaluate
from agents.evaluation.comparison import applicable_conditions, compare, presets
from agents.evaluation.episodes import make_eval_env, run_episodes
from agents.evaluation.policies import analytic_names, analytic_policies
from agents.studies import study
from agents.studies.aggregate import SCORE, TORQUE_SCORE, score_metric, time_to_beat
from agents.training.residual import Residual, ResidualSettings, error_gate
from sar_gym.baselines import DecentralizedController
from sar_gym.envs import ENV_IDS, TORQUE_IDS, SB3VecEnv
from sar_gym.torque_control import ComputedTorqueController, TorqueMappedController

SWING, REORIENT = "sar_gym/SwingUp-v0", "sar_gym/Reorient-v0"
TUNED = {"kc": 40.0, "kv": 20.0}  # given to the study, so it runs no gain search (~1 min)


# -- names, policies, score ------------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "kwargs", "expected"), [
    ("sar_gym/TwoLink-v0", {}, ("baseline", "baseline_tuned")),
    ("sar_gym/FiveLink3D-v0", {}, ("baseline", "baseline_tuned")),
    (SWING, {}, ("torque_mapped", "torque_mapped_tuned", "computed_torque")),
    # free root: no computed torque; Reorient's own hand-made cycle, open and closed loop
    (REORIENT, {}, ("torque_mapped", "torque_mapped_tuned", "shape_cycle",
                    "shape_cycle_feedback")),
    ("sar_gym/TwoLink-v0", {"action_mode": "joint_torque", "root": "pinned"},
     ("torque_mapped", "torque_mapped_tuned", "computed_torque")),
    ("sar_gym/TwoLink-v0", {"action_mode": "joint_torque"},  # the paper's free root
     ("torque_mapped", "torque_mapped_tuned")),
])
def test_analytic_names_follow_the_actuation_and_the_root(env_id, kwargs, expected):
    env = make_eval_env(env_id, 1, kwargs)
    names = analytic_names(env)
    assert names.names == expected
    assert names.joint_torque == (kwargs.get("action_mode") == "joint_torque"
                                  or env_id in TORQUE_IDS)
    assert analytic_names(env.sar_spec) == names  # the spec says the same as the env
    assert analytic_names(gym.make(env_id, **kwargs)) == names  # and the single env
    pols = analytic_policies(env, TUNED)
    assert tuple(pols) == expected
    # no tuned gains: the paper's, and the gain-free cycle where there is one
    assert tuple(analytic_policies(env, None)) == (expected[0], *(
        n for n in expected if n.startswith("shape_cycle")))


def test_analytic_names_refuse_what_is_no_sar_gym_env():
    with pytest.raises(ValueError, match="sar_gym environment"):
        analytic_names(object())


def test_the_torque_policies_are_the_laws_at_their_gains():
    env = make_eval_env(SWING, 1)
    spec = env.sar_spec
    pols = analytic_policies(env, TUNED)
    assert type(pols["torque_mapped"]) is TorqueMappedController
    assert type(pols["torque_mapped_tuned"]) is TorqueMappedController
    assert type(pols["computed_torque"]) is ComputedTorqueController
    np.testing.assert_array_equal(pols["torque_mapped"].kc, spec.kc)
    np.testing.assert_array_equal(pols["torque_mapped"].kv, spec.kv)
    for name in ("torque_mapped_tuned", "computed_torque"):
        np.testing.assert_array_equal(pols[name].kc, TUNED["kc"])
        np.testing.assert_array_equal(pols[name].kv, TUNED["kv"])
    obs, _ = env.reset(seed=3)  # they act: distinct laws give distinct torques here
    a = {k: p.predict(obs)[0] for k, p in pols.items()}
    assert a["torque_mapped"].shape == (1, *env.single_action_space.shape) == (1, 1)  # one motor
    assert not np.allclose(a["torque_mapped"], a["torque_mapped_tuned"])
    assert not np.allclose(a["torque_mapped_tuned"], a["computed_torque"])
    thrust = analytic_policies(make_eval_env("sar_gym/TwoLink-v0", 1), TUNED)
    assert all(type(p) is DecentralizedController for p in thrust.values())


def test_score_metric_is_the_final_error_on_the_torque_ids_only():
    assert TORQUE_IDS and all(score_metric(i) == TORQUE_SCORE == "final_edge_error"
                              for i in TORQUE_IDS)
    others = [i for i in ENV_IDS if i not in TORQUE_IDS]
    assert others and all(score_metric(i) == SCORE == "rms_edge_error" for i in others)


def test_time_to_beat_reads_the_metric_of_the_named_law():
    curve = {"points": [{"timesteps": 0, "rms_edge_error": 0.1, "final_edge_error": 0.9},
                        {"timesteps": 100, "rms_edge_error": 0.3, "final_edge_error": 0.4,
                         "wall_time_s": 2.0},
                        {"timesteps": 200, "rms_edge_error": 0.05, "final_edge_error": 0.3,
                         "wall_time_s": 4.0}],
             "baselines": {"torque_mapped": {"rms_edge_error": 0.2, "final_edge_error": 0.5}}}
    t = time_to_beat(curve, {"total_timesteps": 200}, "torque_mapped", TORQUE_SCORE)
    assert (t["timesteps"], t["wall_time_s"], t["estimated"]) == (100.0, 2.0, False)
    assert t["paper_score"] == 0.5 and t["metric"] == TORQUE_SCORE and "paper_rms" not in t
    rms = time_to_beat(curve, {"total_timesteps": 200, "wall_time_s": 10.0}, "torque_mapped")
    assert rms["timesteps"] == 0.0 and rms["paper_rms"] == 0.2 and "metric" not in rms
    assert time_to_beat(curve, {}, "baseline", TORQUE_SCORE)["timesteps"] is None  # absent law


# -- the CLIs --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "policy", "names"), [
    (REORIENT, "computed_torque", "torque_mapped, torque_mapped_tuned"),  # a free root
    (SWING, "baseline", "torque_mapped, torque_mapped_tuned, computed_torque"),
    ("sar_gym/TwoLink-v0", "torque_mapped_tuned", "baseline, baseline_tuned"),
])
def test_evaluate_refuses_an_analytic_name_the_env_does_not_have(env_id, policy, names,
                                                                 capsys):
    with pytest.raises(SystemExit) as e:
        evaluate.main(["--env", env_id, "--policy", policy, "--episodes", "1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"--policy {policy} does not apply" in err and names in err


def test_evaluate_under_all_conditions_names_the_presets_it_skips(tmp_path):
    """``agents.evaluate --conditions all`` on joint torques runs the presets the env takes and
    names the others, with the env's reason, in the report's ``meta.conditions_skipped``."""
    out = tmp_path / "ev"
    evaluate.main(["--env", SWING, "--policy", "torque_mapped", "--conditions", "all",
                   "--episodes", "1", "--no-sweeps", "--no-plots", "--out", str(out)])
    report = json.loads((out / "report.json").read_text())
    skipped = report["meta"]["conditions_skipped"]
    assert set(skipped) == set(FEEDFORWARD)
    assert all("leader_feedforward" in why for why in skipped.values())
    kept, _ = applicable_conditions(SWING, presets())
    assert list(report["conditions"]) == list(kept) and "nominal" in kept


@pytest.mark.parametrize("gains", ['{"kc": -1, "kv": 2}', '{"kc": 1}', '[1, 2]',
                                   '{"kc": 1, "kv": 2, "ki": 3}', '{"kc": true, "kv": 2}'])
def test_study_refuses_bad_tuned_gains(gains, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        study.main(["--env", SWING, "--seeds", "1", "--variants", "ppo", "--tuned-gains", gains,
                    "--out", str(tmp_path / "s")])
    assert e.value.code == 2
    assert "--tuned-gains" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()  # refused before anything ran


FEEDFORWARD = ("no_feedforward", "delayed_feedforward", "all")  # presets of the leader's thrust


@pytest.mark.parametrize("env_id", [SWING, REORIENT])
def test_conditions_on_joint_torques_are_those_the_env_takes(env_id):
    kept, refused = applicable_conditions(env_id, presets())
    assert set(refused) == set(FEEDFORWARD)
    assert all("leader_feedforward" in why for why in refused.values())
    assert list(kept) == [c for c in presets() if c not in FEEDFORWARD]
    kept, refused = applicable_conditions("sar_gym/TwoLink-v0", presets())
    assert refused == {} and kept == presets()


def test_study_refuses_a_named_preset_the_env_does_not_take(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        study.main(["--env", SWING, "--seeds", "1", "--variants", "ppo", "--conditions",
                    "nominal,no_feedforward", "--tuned-gains", json.dumps(TUNED),
                    "--out", str(tmp_path / "s")])
    assert e.value.code == 2
    assert "refuses no_feedforward" in capsys.readouterr().err


def _summary(**means):
    return {k: {m: {"mean": v} for m in ("rms_edge_error", "final_edge_error")}
            for k, v in means.items()}


def test_train_closing_line_names_the_laws_of_the_actuation():
    thrust = train.comparison_line(_summary(ppo=0.02, baseline=0.03, baseline_tuned=0.01),
                                   analytic_names(make_eval_env("sar_gym/TwoLink-v0", 1)),
                                   "rms_edge_error", 12.0, 50)
    assert thrust == ("\ntrained in 12 s on 50 held-out episodes per policy: RMS edge error PPO "
                      "0.0200 m, paper gains 0.0300 m, tuned gains 0.0100 m -> PPO is better "
                      "than the paper's gains and worse than the tuned gains.")  # as always
    torque = train.comparison_line(
        _summary(ppo=0.5, torque_mapped=0.9, torque_mapped_tuned=0.4, computed_torque=0.6),
        analytic_names(make_eval_env(SWING, 1)), "final_edge_error", 3.0, 8)
    assert torque.endswith("final edge error PPO 0.5000 m, torque_mapped 0.9000 m, "
                           "torque_mapped_tuned 0.4000 m, computed_torque 0.6000 m -> PPO is "
                           "better than torque_mapped, worse than torque_mapped_tuned, better "
                           "than computed_torque.")


# -- the residual rule on joint torques ------------------------------------------------------------


def _on_target(obs, layout, rod):
    """``obs`` with ``rod`` exactly on its desired direction and rate (the others as they are)."""
    o = np.array(obs, dtype=np.float32)
    r = layout.rods(o)
    for have, want in (("direction", "desired_direction"), ("rate", "desired_rate")):
        r[..., rod, layout.slice(have)] = r[..., rod, layout.slice(want)]
    return o


def test_residual_gates_each_motor_by_the_rod_it_drives():
    """Reorient's motors sit at rods (1, 2) of 3: with rod 1 on target, motor 0's correction
    vanishes (w_1 = 0) while motor 1's is weighted by rod 2's own w_2 (a per-rod gate read by
    row index would weigh motor 0 by rod 0's error, which is large here)."""
    env = make_eval_env(REORIENT, 4)
    spec = env.sar_spec
    assert spec.actuated_rods == (1, 2) and spec.n_edges == 3
    obs, _ = env.reset(seed=11)
    obs = _on_target(obs, spec.obs, rod=1)
    settings = ResidualSettings(scale=0.3, gate=0.05)
    residual = Residual(env, settings)
    w = error_gate(obs, spec.obs, settings.gate)
    assert np.all(w[:, 1] == 0) and np.all(w[:, [0, 2]] > 0.1)
    base, _ = TorqueMappedController(env).predict(obs)
    c = np.full((4, 2), 0.8, dtype=np.float32)
    c[:, 1] *= -np.sign(base[:, 1])  # toward zero: never lost to the clip at ±1
    got = residual.action(obs, c)
    np.testing.assert_array_equal(got[:, 0], base[:, 0])  # rod 1's motor: no correction
    want = np.clip(base[:, 1] + settings.scale * w[:, 2] * c[:, 1], -1, 1)
    np.testing.assert_allclose(got[:, 1], want, rtol=1e-6, atol=1e-7)
    assert not np.allclose(got[:, 1], base[:, 1])
    one = residual.action(obs[0], c[0])  # one observation: the same rule
    np.testing.assert_array_equal(one, got[0])


def test_residual_on_swingup_corrects_the_mapped_law_through_the_sb3_batch():
    """On SwingUp's one motor (the base's, rod 0) through SB3's adapter of the native batch (the
    training env): zero correction is the mapped law; the gate is rod 0's."""
    venv = SB3VecEnv(SWING, num_envs=3, seed=0)
    obs = venv.reset()
    residual = Residual(venv, ResidualSettings(scale=1.0, kc=40.0, kv=20.0, gate=0.1))
    law, _ = TorqueMappedController(make_eval_env(SWING, 1), 40.0, 20.0).predict(obs)
    np.testing.assert_array_equal(residual.action(obs, np.zeros((3, 1))), law)
    w = error_gate(obs, venv.sar_spec.obs, 0.1)[:, 0]
    np.testing.assert_allclose(residual.action(obs, np.full((3, 1), -0.5))[:, 0],
                               np.clip(law[:, 0] - 0.5 * w, -1, 1), rtol=1e-6, atol=1e-7)


def test_effort_on_joint_torques_is_the_mean_motor_torque():
    env = make_eval_env(REORIENT, 2)

    class Constant:
        def predict(self, obs, deterministic=True):
            return np.tile(np.array([0.5, -2.0], dtype=np.float32), (len(obs), 1)), None

    effort = run_episodes(env, Constant(), 0).metrics["effort"]
    # |τ| = torque_max (0.5, 1 after the clip), averaged over the two motors
    np.testing.assert_allclose(effort, env.sar_spec.u_max * 0.75, rtol=1e-12)


# -- a tiny study on SwingUp -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def swing_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("swing-study")
    argv = ["--env", SWING, "--seeds", "2", "--variants", "ppo,ppo_residual",
            "--total-timesteps", "1024", "--episodes", "2", "--conditions", "nominal",
            "--n-envs", "4", "--eval-freq", "1024", "--reps", "200", "--no-sweeps",
            "--no-plots", "--quiet", "--tuned-gains", json.dumps(TUNED), "--out", str(out)]
    return out, study.main(argv)


@pytest.mark.slow
def test_swingup_study_names_the_torque_laws_and_scores_the_final_error(swing_study):
    out, result = swing_study
    data = json.loads((out / "study.json").read_text())
    assert data == json.loads(json.dumps(result))
    assert list(data["variants"]) == ["ppo", "ppo_residual", "torque_mapped",
                                      "torque_mapped_tuned", "computed_torque"]
    assert data["score"]["metric"] == "final_edge_error"
    assert data["score"]["reference"] == "torque_mapped_tuned"
    assert data["meta"]["tuned_gains"] == TUNED
    for name, v in data["variants"].items():
        e = v["conditions"]["nominal"]
        assert ("p_improvement" in e) == (name != "torque_mapped_tuned")
        assert v["kind"] == ("learned" if name.startswith("ppo") else "analytic")
    for v in ("ppo", "ppo_residual"):
        t = data["variants"][v]["time_to_beat_paper"]
        assert t["seeds"] == 2
        for s in t["per_seed"]:
            assert s["metric"] == "final_edge_error" and s["paper_score"] > 0
    md = (out / "study.md").read_text()
    assert "## IQM of the final edge error [m]" in md and "## Success" in md
    assert "P(improvement over torque_mapped_tuned)" in md and "| computed_torque |" in md


@pytest.mark.slow
def test_swingup_study_scores_are_the_final_errors_of_the_episodes(swing_study):
    """The IQM of 2 seeds × 2 episodes is the mean of the middle two of the trials' final edge
    errors; the analytic laws', over their 2 episodes, are a fresh comparison's."""
    out, data = swing_study
    for v in ("ppo", "ppo_residual"):
        finals = np.concatenate([
            json.loads((out / f"trials/{v}-s{s}/conditions.json").read_text())
            ["conditions"]["nominal"]["final_edge_error"] for s in (0, 1)])
        assert finals.shape == (4,)
        assert data["variants"][v]["conditions"]["nominal"]["iqm"] == pytest.approx(
            np.sort(finals)[1:3].mean())
    pols = analytic_policies(make_eval_env(SWING, 1), TUNED)
    _, runs = compare(SWING, pols, 2)
    for name, run in runs.items():
        assert data["variants"][name]["conditions"]["nominal"]["mean"] == pytest.approx(
            run.metrics["final_edge_error"].mean())


@pytest.mark.parametrize("env_id, logged", [("sar_gym/Reorient-v0", True),
                                             ("sar_gym/TwoLink-v0", False)])
def test_the_learning_curve_logs_the_envs_score(env_id, logged, capsys):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.training.callbacks import CompareCallback

    model = PPO("MlpPolicy", DummyVecEnv([lambda: gym.make(env_id)]), n_steps=64, seed=0)
    model.set_logger(Logger(None, []))
    cb = CompareCallback(env_id, {"law": {}}, eval_freq=1000, episodes=2, verbose=1)
    cb.init_callback(model)
    point = cb.evaluate_now()
    logged_values = model.logger.name_to_value
    assert logged_values["eval/ppo_rms_edge_error"] == point["rms_edge_error"]
    assert ("eval/ppo_final_edge_error" in logged_values) is logged
    assert ("eval/law_final_edge_error" in logged_values) is logged
    printed = capsys.readouterr().out
    if logged:
        assert logged_values["eval/ppo_final_edge_error"] == point["final_edge_error"]
        assert f"PPO final edge error {point['final_edge_error']:.4f} m" in printed
        assert f"law {cb.baselines['law']['final_edge_error']:.4f} m" in printed
    else:
        assert f"PPO rms {point['rms_edge_error']:.4f} m" in printed
