"""Reorient-v0's final orientation error (issue 22's 10° target): the measure, and the CLI's
per-episode runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.evaluation import orientation
from sar_gym.scenarios import reorient
from sar_gym.shape_cycle import orientation_error

SC = reorient()


def _rotate(Q, phi):
    c, s = np.cos(phi), np.sin(phi)
    return Q @ np.array([[c, -s], [s, c]]).T


@settings(max_examples=40, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-5, 5), st.floats(-5, 5))
def test_a_turned_and_moved_shape_is_off_by_the_turn(phi, dx, dy):
    Q = np.array(SC.Q0)
    moved = _rotate(Q, phi) + np.array([dx, dy])
    assert orientation_error(SC.system, moved, Q) == pytest.approx(abs(phi), abs=1e-9)


def test_another_shape_at_the_same_orientation_is_off_by_little():
    """A small change of shape (one joint bent 0.05 rad) moves the best rotation by less than
    the bend."""
    Q = np.array(SC.Q0)
    Qe = SC.system.edge_coordinates(Q)
    c, s = np.cos(0.05), np.sin(0.05)
    Qe[2] = Qe[2] @ np.array([[c, -s], [s, c]]).T
    bent = SC.system.tree.nodes_from_edges(Qe)
    assert 0 < orientation_error(SC.system, bent, Q) < 0.05


def test_settle_time_is_when_the_error_stops_changing():
    t = np.arange(6) * 0.5
    assert orientation.settle_time(t, np.full(6, 0.3)) == 0.0  # never moved
    assert orientation.settle_time(t, [0.7, 0.5, 0.31, 0.3004, 0.3, 0.3]) == 1.5
    assert orientation.settle_time(t, [0.7, 0.5, 0.4, 0.3, 0.2, 0.1]) == 2.5  # still going
    assert orientation.settle_time(t, [0.3, 0.3, 0.3, 0.3, 0.5, 0.3]) == 2.5  # moved, back


def test_episode_ends_of_the_hand_made_cycle_match_its_kernel_run():
    """The env face (episode_ends: env steps, the reference from the observation) against
    net_turn (the kernel driven directly, the turn unwrapped from the start): the cycle turns
    the chain by net_turn's turn, so it ends |turn − 90°| off the target; it comes to rest once
    its move back ends (8 s), and an idle chain never moves and ends 90° off."""
    import gymnasium as gym

    from sar_gym.shape_cycle import REORIENT_CYCLE, ShapeCycleController, net_turn

    kwargs = {"torque_max": REORIENT_CYCLE["torque_max"]}
    system = gym.make("sar_gym/Reorient-v0", **kwargs).unwrapped.config.scenario.system
    run = net_turn(system, ShapeCycleController(system), 10.0)
    end = orientation.episode_ends("sar_gym/Reorient-v0", ShapeCycleController(system), 2,
                                   env_kwargs=kwargs, options={"initial_state": "paper"})
    assert end.orientation_deg == pytest.approx([abs(np.degrees(run.turn) - 90.0)] * 2,
                                                abs=1e-6)
    assert all(7.5 < s <= REORIENT_CYCLE["seconds"] for s in end.settle_s)

    class Idle:
        def predict(self, obs, **_):
            return np.zeros(2, dtype=np.float32), None  # two motors, the joints

    idle = orientation.episode_ends("sar_gym/Reorient-v0", Idle(), 1,
                                    options={"initial_state": "paper"})
    assert idle.orientation_deg == pytest.approx([90.0], abs=1e-5)
    assert idle.settle_s == [0.0]


@pytest.mark.slow
def test_the_cli_measures_every_learned_trial_and_the_laws(tmp_path, monkeypatch):
    """The CLI on a study folder: each learned trial's episodes and the laws', the fraction
    within the tolerance; the trials' models are stood in for by the mapped law (the policy
    loading is PPOPolicy.load's, tested elsewhere)."""
    import gymnasium as gym

    from sar_gym.torque_control import TorqueMappedController

    law = TorqueMappedController(gym.make("sar_gym/Reorient-v0"))
    monkeypatch.setattr("agents.evaluation.policies.PPOPolicy.load",
                        classmethod(lambda cls, *a, **k: law))
    study = {"env_id": "sar_gym/Reorient-v0",
             "meta": {"budgets": {"episodes": 1}, "tuned_gains": {"kc": 20.0, "kv": 5.0}},
             "variants": {"ppo": {"kind": "learned", "trials": ["trials/ppo-s0"]},
                          "torque_mapped": {"kind": "analytic"}}}
    (tmp_path / "study.json").write_text(json.dumps(study))
    out = orientation.main(["--study", str(tmp_path)])
    assert set(out["policies"]) == {"ppo", "torque_mapped", "torque_mapped_tuned", "shape_cycle",
                                    "shape_cycle_feedback"}
    ppo, mapped = out["policies"]["ppo"], out["policies"]["torque_mapped"]
    assert ppo["per_seed"][0] == pytest.approx(mapped["episodes"])  # the same law, episode
    assert ppo["settle_s_per_seed"][0] == pytest.approx(mapped["settle_s"])
    for entry in out["policies"].values():
        assert 0.0 <= entry["within"] <= 1.0 and 0.0 <= entry["median_deg"] <= 180.0
        assert 0.0 <= entry["median_settle_s"] <= entry["max_settle_s"] <= 10.0
    assert json.loads((tmp_path / "orientation.json").read_text()) == out
