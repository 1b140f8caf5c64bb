"""Issue 20, item 6: evaluation and the study report the episode cost and the collision rate.

On an env that checks collisions (``collisions`` not ``"off"``) the episode cost is the sum of
``info["cost"]`` over an episode's steps (Safety-Gymnasium's convention) and the collision rate
the fraction of episodes with an episode cost > 0. Checked here: the statistics on hand-made
costs; the cost of :func:`agents.evaluation.episodes.run_episodes` (hence of ``agents.evaluate`` and
the study) against the env stepped by hand on the same seeds, in ``"cost"`` and ``"terminate"``
modes, with no mocks; the batch of single envs on which the CBF-QP filter (and a PPO run
shielded by it) acts, against the native vector env and the filter stepped by hand;
``agents.evaluate``'s report; a tiny study on SafeFold-v0 (plain PPO, 512 steps, 4 episodes)
writing ``cost``, ``collision_rate``, ``meta.cost_limit`` and ``pareto.png``; and
that with collisions off nothing changes (no cost keys, no ``safety_filter``, the trials'
identity as before).

FiveLink-v0 with rods of 4 cm radius (its default is 1.5 cm) is a task the paper's law collides
on: the middle rods' capsules touch for about 25 control periods of every episode.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import sar_gym  # noqa: F401  (registers the envs)
from agents.evaluation import evaluate, report
from agents.evaluation.episodes import (
    METRICS,
    SingleEnvs,
    bind_policy,
    collision_rate,
    make_eval_env,
    run_episodes,
)
from agents.evaluation.policies import (
    PPOPolicy,
    SafetyFilterPolicy,
    analytic_policies,
    baseline_policy,
    checks_collisions,
)
from agents.seeds import EVAL_SEED
from agents.studies import study
from agents.studies.aggregate import aggregate_cost
from agents.studies.study_report import pareto_front
from agents.studies.trials import COST_LIMITED, TrialConfig, train_command, trial_spec

ENV = "sar_gym/FiveLink-v0"
SAFE = "sar_gym/SafeFold-v0"  # 250-step episodes: the default cost limit is 6.25
KW = {"collisions": "cost", "rod_radius": 0.04}  # the paper's law touches at this radius
SEED = EVAL_SEED  # the held-out episodes of agents.evaluate and the study
EPISODES = 4


def _filter_available() -> bool:
    try:
        import sar_gym.safety_filter  # noqa: F401
    except ImportError:
        return False
    return True


# -- the statistics, on hand-made costs ------------------------------------------------------------


def test_aggregate_cost_matches_a_hand_computation():
    """Seeds × episodes [[0, 0, 3, 0], [5, 0, 0, 0]]: sorted 0 0 0 0 0 0 3 5, so the IQM (the
    mean of the middle half) is 0 while the mean is 1 and 2 of 8 episodes collided."""
    x = np.array([[0.0, 0.0, 3.0, 0.0], [5.0, 0.0, 0.0, 0.0]])
    e = aggregate_cost({"a": {"nominal": x}}, reps=200)["a"]["nominal"]
    assert e["cost"]["iqm"] == 0.0 and e["cost"]["mean"] == 1.0
    assert e["cost"]["per_seed"] == [0.75, 1.25]
    assert e["collision_rate"] == 0.25 == collision_rate(x)
    for point, ci in ((e["cost"]["iqm"], e["cost"]["ci"]), (1.0, e["cost"]["mean_ci"]),
                      (0.25, e["collision_rate_ci"])):
        assert ci[0] <= point <= ci[1]
    assert e["cost"]["mean_ci"][1] > e["cost"]["mean_ci"][0]  # the episodes differ
    safe = aggregate_cost({"a": {"nominal": np.zeros((2, 4))}}, reps=200)["a"]["nominal"]
    assert safe["collision_rate"] == 0.0 and safe["collision_rate_ci"] == [0.0, 0.0]
    assert safe["cost"]["ci"] == [0.0, 0.0]


@pytest.mark.parametrize("bad", [[[-1.0, 0.0]], [[np.nan, 0.0]], [[np.inf, 1.0]]])
def test_aggregate_cost_refuses_impossible_costs(bad):
    with pytest.raises(ValueError, match="episode costs of a under nominal"):
        aggregate_cost({"a": {"nominal": np.array(bad)}}, reps=20)


def test_collision_rate_needs_episodes():
    assert collision_rate([0.0, 2.0, 0.0, 1.0]) == 0.5
    with pytest.raises(ValueError, match="at least one episode"):
        collision_rate([])


def test_pareto_front():
    """(cost, error), both lower-is-better: (0, 1) and (1, 0.5) trade off; (2, 0.6) is dominated
    by (1, 0.5) and (0.5, 2) by (0, 1)."""
    pts = np.array([[0.0, 1.0], [1.0, 0.5], [2.0, 0.6], [0.5, 2.0]])
    assert pareto_front(pts).tolist() == [True, True, False, False]
    assert pareto_front(np.array([[1.0, 1.0], [1.0, 1.0]])).tolist() == [True, True]


def test_default_cost_limit_is_safety_gymnasiums_per_step():
    assert study.default_cost_limit(1000) == 25.0
    assert study.default_cost_limit(500) == 12.5


def test_the_cost_limit_defines_only_the_trials_that_train_against_it():
    """Without a cost limit (collisions off) a trial's identity has no ``cost_limit`` key, as
    before issue 20, so committed trials are reused; with one, only ppo_lagrangian's changes,
    and only its train.py gets ``--cost-limit``."""
    plain = TrialConfig("out", 1024)
    limited = dataclasses.replace(plain, cost_limit=12.5)
    assert "cost_limit" not in plain.key()
    assert COST_LIMITED == ("ppo_lagrangian",)
    assert trial_spec(ENV, "ppo", 0, plain) == trial_spec(ENV, "ppo", 0, limited)
    assert "--cost-limit" not in train_command(ENV, "ppo", 0, limited, plain_folder())
    spec = trial_spec(ENV, "ppo_lagrangian", 0, limited)
    assert spec["cost_limit"] == 12.5 and spec != trial_spec(ENV, "ppo_lagrangian", 0, plain)
    cmd = train_command(ENV, "ppo_lagrangian", 0, limited, plain_folder())
    assert cmd[cmd.index("--cost-limit") + 1] == "12.5"
    assert "--cost-limit" not in train_command(ENV, "ppo_lagrangian", 0, plain, plain_folder())


def plain_folder():
    from pathlib import Path

    return Path("runs/x")


# -- the episodes' cost against the env stepped by hand ------------------------------------------


def _by_hand(mode: str, episodes: int, env_id: str = ENV, kwargs: dict | None = None,
             policy: Callable[[gym.Env], Any] = baseline_policy
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each episode of the single env seeded SEED + i under ``policy(env)`` (default the paper's
    law): the sum of info["cost"] over its steps, the smallest info["min_clearance"] (reset
    included), and its length."""
    env = gym.make(env_id, **{**(KW if kwargs is None else kwargs), "collisions": mode})
    pol = policy(env)
    cost, clearance, steps = np.zeros(episodes), np.zeros(episodes), np.zeros(episodes)
    for i in range(episodes):
        obs, info = env.reset(seed=SEED + i)
        clearance[i] = info["min_clearance"]
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(pol.predict(obs)[0])
            cost[i] += info["cost"]
            clearance[i] = min(clearance[i], info["min_clearance"])
            steps[i] += 1
            done = terminated or truncated
    env.close()
    return cost, clearance, steps


@pytest.mark.parametrize("mode", ["cost", "terminate"])
def test_episode_cost_is_the_env_stepped_by_hand(mode):
    cost, clearance, steps = _by_hand(mode, EPISODES)
    env = make_eval_env(ENV, EPISODES, {**KW, "collisions": mode})
    m = run_episodes(env, baseline_policy(env), SEED).metrics
    assert set(m) == {*METRICS, "cost", "min_clearance"}
    np.testing.assert_array_equal(m["cost"], cost)
    np.testing.assert_array_equal(m["min_clearance"], clearance)
    assert np.all(cost > 0) and np.all(clearance < 0)  # the law does collide here
    if mode == "terminate":  # the episode ends at the first period in contact
        assert np.all(cost == 1) and np.all(steps < env.sar_spec.max_episode_steps)
    s = report.summarize(m)
    assert s["collision_rate"]["mean"] == 1.0 == collision_rate(m["cost"])
    assert s["cost"]["mean"] == pytest.approx(cost.mean())


@pytest.mark.slow
def test_single_envs_run_the_native_vector_envs_episodes():
    """The batch of single envs that a policy acting through its env's state runs on gives the
    native vector env's episodes, bit for bit."""
    native = make_eval_env(ENV, EPISODES, KW)
    a = run_episodes(native, baseline_policy(native), SEED)
    b = run_episodes(SingleEnvs(ENV, EPISODES, KW), baseline_policy(native), SEED)
    assert set(a.metrics) == set(b.metrics)
    for k in a.metrics:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k], err_msg=k)
    np.testing.assert_array_equal(a.trace["Qe"], b.trace["Qe"])
    base = baseline_policy(native)
    assert bind_policy(native, base) == (native, base, False)  # observation-only: as before


@pytest.mark.slow
@pytest.mark.skipif(not _filter_available(), reason="sar_gym.safety_filter is not there yet")
def test_safety_filter_episodes_are_the_filter_stepped_by_hand():
    """``safety_filter`` on the vector env is the filter on each single env, stepped by hand:
    the same episode costs (none, where the paper's law collides in every episode)."""
    from sar_gym.safety_filter import SafetyFilter

    env = make_eval_env(SAFE, 2)
    policies = analytic_policies(env, None)
    assert list(policies) == ["baseline", "safety_filter"]
    m = run_episodes(env, policies["safety_filter"], SEED).metrics
    cost, clearance, _ = _by_hand("cost", 2, SAFE, {}, policy=SafetyFilter)
    np.testing.assert_array_equal(m["cost"], cost)
    np.testing.assert_array_equal(m["min_clearance"], clearance)
    assert np.all(cost == 0) and np.all(clearance > 0)
    with pytest.raises(ValueError, match="bind"):
        SafetyFilterPolicy().predict(np.zeros(env.single_observation_space.shape))


@pytest.mark.slow
@pytest.mark.skipif(not _filter_available(), reason="sar_gym.safety_filter is not there yet")
def test_a_shielded_ppo_acts_through_the_filter():
    """A ``ppo_shielded`` run (a PPOPolicy with ``shield``) is evaluated behind the filter with
    the unshielded model as nominal: the episodes of the filter around that model, by hand."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sar_gym.safety_filter import SafetyFilter

    model = PPO("MlpPolicy", DummyVecEnv([lambda: gym.make(SAFE)]), n_steps=64, seed=0,
                device="cpu")
    shielded = PPOPolicy(model, shield={})
    assert shielded.acts_through_env and not PPOPolicy(model).acts_through_env
    with pytest.raises(ValueError, match="bind"):
        shielded.predict(np.zeros(model.observation_space.shape))
    m = run_episodes(make_eval_env(SAFE, 2), shielded, SEED).metrics
    cost, clearance, _ = _by_hand("cost", 2, SAFE, {},
                                  policy=lambda e: SafetyFilter(e, PPOPolicy(model)))
    np.testing.assert_array_equal(m["cost"], cost)
    np.testing.assert_array_equal(m["min_clearance"], clearance)


def test_collisions_off_changes_nothing():
    env = make_eval_env(ENV, 2)
    assert not checks_collisions(env) and checks_collisions(make_eval_env(ENV, 1, KW))
    m = run_episodes(env, baseline_policy(env), SEED).metrics
    assert tuple(m) == METRICS
    s = report.summarize(m)
    assert set(s) == {*METRICS, "worst_half_rms", "episodes"}
    assert report.columns({"baseline": s}) == report.COLUMNS
    assert "cost" not in report.markdown_table({"baseline": s})
    assert list(analytic_policies(env, {"kc": 20.0, "kv": 10.0})) == ["baseline",
                                                                        "baseline_tuned"]


def test_evaluate_reports_the_episode_cost(tmp_path, capsys):
    """``python -m agents.evaluate`` on a collision-checking env: report.json holds each policy's
    mean episode cost and collision rate (those of the env stepped by hand), report.md and the
    printed table their columns."""
    cost, _, _ = _by_hand("cost", EPISODES)
    out = tmp_path / "eval"
    evaluate.main(["--env", ENV, "--env-kwargs", json.dumps(KW), "--policy", "baseline",
                   "--episodes", str(EPISODES), "--seed", str(SEED), "--out", str(out),
                   "--no-plots", "--quiet"])
    data = json.loads((out / "report.json").read_text())
    assert data["baseline"]["cost"]["mean"] == pytest.approx(cost.mean())
    assert data["baseline"]["collision_rate"]["mean"] == 1.0
    md = (out / "report.md").read_text()
    assert "collision_rate" in md and "episode cost" in md
    assert "| cost | collision_rate | min_clearance |" in capsys.readouterr().out


# -- a tiny study ----------------------------------------------------------------------------------


def test_study_cost_limit_needs_collisions(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        study.main(["--env", ENV, "--seeds", "1", "--variants", "ppo", "--cost-limit", "5",
                    "--out", str(tmp_path / "s"), "--quiet"])
    assert e.value.code == 2
    assert "--cost-limit needs an env that checks collisions" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        study.main(["--env", ENV, "--env-kwargs", json.dumps(KW), "--seeds", "1", "--variants",
                    "ppo", "--cost-limit", "-1", "--out", str(tmp_path / "s"), "--quiet"])
    assert "--cost-limit must be a finite episode cost >= 0" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
@pytest.mark.skipif(not _filter_available(), reason="sar_gym.safety_filter is not there yet")
def test_tiny_study_reports_cost_collision_rate_and_the_pareto_figure(tmp_path):
    """One seed of plain PPO (512 steps) and the analytic policies on a Safe id: cost,
    collision_rate, the cost block and meta.cost_limit (the default), study.md's tables and
    pareto.png; the numbers those of the episodes (the trial's, and the env by hand)."""
    out = tmp_path / "study"
    data = study.main(["--env", SAFE, "--seeds", "1", "--variants", "ppo",
                       "--total-timesteps", "512", "--n-envs", "4", "--eval-freq", "512",
                       "--episodes", str(EPISODES), "--conditions", "nominal", "--reps", "100",
                       "--no-sweeps", "--out", str(out), "--quiet"])
    assert data == json.loads((out / "study.json").read_text())
    assert (out / "pareto.png").stat().st_size > 0
    assert list(data["variants"]) == ["ppo", "baseline", "baseline_tuned", "safety_filter"]
    assert data["variants"]["safety_filter"]["kind"] == "analytic"
    assert data["meta"]["cost_limit"] == 6.25 == data["cost"]["cost_limit"]
    for v in data["variants"].values():
        e = v["conditions"]["nominal"]
        assert {"iqm", "ci", "mean"} <= set(e["cost"]) and len(e["cost"]["ci"]) == 2
        assert 0.0 <= e["collision_rate"] <= 1.0
    trial = json.loads((out / "trials/ppo-s0/conditions.json").read_text())
    ppo_cost = np.array(trial["conditions"]["nominal"]["cost"])
    e = data["variants"]["ppo"]["conditions"]["nominal"]
    assert e["cost"]["mean"] == pytest.approx(ppo_cost.mean())
    assert e["collision_rate"] == np.mean(ppo_cost > 0)
    cost, _, _ = _by_hand("cost", EPISODES, SAFE, {})
    base = data["variants"]["baseline"]["conditions"]["nominal"]
    assert base["cost"]["mean"] == pytest.approx(cost.mean()) and cost.mean() > 0
    assert base["collision_rate"] == np.mean(cost > 0)
    md = (out / "study.md").read_text()
    assert "## Episode cost" in md and "## Collision rate" in md and "pareto.png" in md


def test_reports_record_the_cpu_and_torchs_cpu_capability():
    """study.json's and report.json's machine: the CPU model and torch's CPU capability, since
    torch's CPU kernels (AVX2, AVX512) change a policy's figures between machines (issue 21)."""
    import torch

    from agents.evaluation.report import machine

    m = machine()
    assert m["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert m["cpu"] and {"platform", "cpus", "python", "torch"} <= set(m)


def test_the_safe_tasks_are_compared_with_the_safety_filter_too():
    """Where a study has safety_filter, each other policy's entry gets P(improvement) over it
    (issue 20's target for ppo_lagrangian), as over baseline_tuned: here a policy better on
    every episode scores 1, the same one 0.5."""
    from agents.studies.aggregate import aggregate

    filt = np.array([[0.2, 0.3, 0.4]])
    scores = {"ppo_lagrangian": {"nominal": np.array([[0.1, 0.2, 0.3], [0.15, 0.25, 0.35]])},
              "baseline_tuned": {"nominal": np.array([[0.05, 0.05, 0.05]])},
              "safety_filter": {"nominal": filt}}
    out = aggregate(scores, reps=50)["variants"]
    assert out["ppo_lagrangian"]["conditions"]["nominal"]["p_improvement_safety_filter"] == 1.0
    assert "p_improvement_safety_filter" not in out["safety_filter"]["conditions"]["nominal"]
    same = aggregate({"x": {"nominal": filt}, "safety_filter": {"nominal": filt}}, reps=50)
    assert same["variants"]["x"]["conditions"]["nominal"]["p_improvement_safety_filter"] == 0.5
