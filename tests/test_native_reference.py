"""The compiled kernel (sar_gym._core) against the numba kernel it replaced (issue 24).

``tests/data/native_reference.npz`` was recorded from the numba kernel by
``tests/data/make_native_reference.py`` (the commit is in the file). The compiled arithmetic
differs from numba's in the last bits (no FMA on a generic x86-64 target, another libm), so the
comparison is to a tolerance relative to each array's scale,
|x - x_ref| <= tol · max(1, max|x_ref|):

- 500-step rollouts under the analytic controller (eq. (proposed_future_control)) from each id's
  default start, at the recorded checkpoints: tol = 1e-10;
- single transitions under random actions from recorded states: tol = 1e-13 (a chaotic
  trajectory may drift later, so steps are compared rather than long runs).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
import make_native_reference as ref  # noqa: E402

sys.path.pop(0)
REFERENCE = np.load(DATA / "native_reference.npz")
ROLLOUT_TOL = 1e-10
TRANSITION_TOL = 1e-13


def scaled_error(x: np.ndarray, x_ref: np.ndarray) -> float:
    """max |x - x_ref| / max(1, max |x_ref|)."""
    return float(np.max(np.abs(x - x_ref)) / max(1.0, float(np.max(np.abs(x_ref)))))


@pytest.mark.parametrize("name", list(ref.CASES))
def test_rollouts_agree_with_numba(name):
    env_id, kwargs = ref.CASES[name]
    got = ref.rollout(env_id, kwargs)
    for key in ("roll_Q", "roll_Qdot", "roll_t", "roll_reward"):
        err = scaled_error(got[key], REFERENCE[f"{name}/{key}"])
        assert err <= ROLLOUT_TOL, f"{name} {key}: {err:.3g}"


@pytest.mark.parametrize("name", list(ref.CASES))
def test_transitions_agree_with_numba(name):
    env_id, kwargs = ref.CASES[name]
    starts = (REFERENCE[f"{name}/tr_{k}"] for k in ("Q0", "Qdot0", "t0", "action"))
    got = ref.transitions(env_id, kwargs, *starts)  # from the numba run's own states
    for key in ("tr_Q1", "tr_Qdot1", "tr_reward"):
        x, x_ref = got[key], REFERENCE[f"{name}/{key}"]
        errs = [scaled_error(x[i], x_ref[i]) for i in range(len(x))]
        assert max(errs) <= TRANSITION_TOL, f"{name} {key}: {max(errs):.3g}"
