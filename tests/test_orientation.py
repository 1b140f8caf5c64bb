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
    assert set(out["policies"]) == {"ppo", "torque_mapped", "torque_mapped_tuned"}
    ppo, mapped = out["policies"]["ppo"], out["policies"]["torque_mapped"]
    assert ppo["per_seed"][0] == pytest.approx(mapped["episodes"])  # the same law, episode
    for entry in out["policies"].values():
        assert 0.0 <= entry["within"] <= 1.0 and 0.0 <= entry["median_deg"] <= 180.0
    assert json.loads((tmp_path / "orientation.json").read_text()) == out
