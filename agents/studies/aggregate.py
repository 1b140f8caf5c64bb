"""The study's statistics, with rliable: pure functions, arrays in and dicts out.

**The score** is each episode's RMS edge error (m, :mod:`agents.evaluation.episodes`), on the
joint-torque ids (:data:`sar_gym.envs.TORQUE_IDS`, issue 22) its final edge error (m: SwingUp's
final upright error, Reorient's final orientation-and-shape error; tasks judged by where they end,
not by how they get there): :func:`score_metric`. Lower is better. Per policy and preset the
scores form a matrix (seeds, episodes) (analytic policies: (1, episodes)); :func:`aggregate`
computes

- ``iqm``: the interquartile mean (25% trimmed mean) over all seeds × episodes, m;
- ``ci``: its 95% stratified-bootstrap CI, resampling seeds within each episode and the episodes
  themselves (rliable's ``task_bootstrap``), so it holds both the training-seed and the episode
  uncertainty (an analytic policy's CI is the episodes' alone);
- ``per_seed``: each seed's mean score over the episodes (one entry for an analytic policy);
- ``p_improvement_safety_filter``: the same against ``safety_filter``, where a study has it (the
  Safe tasks, issue 20);
- ``p_improvement_over``: for a learned policy, the same against each analytic policy of the
  study ({name: P}; issue 22's target asks the best learned variant to beat every one);
- ``p_improvement``: P(the policy's score < the reference's on the same episode), rliable's
  probability of improvement on the negated scores, averaged over episodes (0.5: a tie); the
  reference is ``baseline_tuned`` (on joint torques ``torque_mapped_tuned``,
  :func:`agents.evaluation.policies.analytic_names`);
- performance profiles: the fraction of (seed, episode) runs with a score ≤ τ, against τ (m), with
  95% stratified-bootstrap bands.

**The episode cost** (issue 20, on an env that checks collisions): each episode's cost, the sum
over its steps of ``info["cost"]`` (:mod:`agents.evaluation.episodes`), forms the same (seeds,
episodes) matrix; :func:`aggregate_cost` gives, by the same stratified bootstrap, its ``iqm`` with
``ci``, its ``mean`` with ``mean_ci`` (the figure Safe RL holds against ``cost_limit``; the IQM
drops the quarter of the episodes that cost most, which may be all that collide), ``per_seed``, and
the ``collision_rate`` (the fraction of seeds × episodes with a cost > 0) with
``collision_rate_ci``.

**Time to first beat the paper gains**, per trial (:func:`time_to_beat`): the first
training-time evaluation (:mod:`agents.training.callbacks`, on the validation episodes) whose RMS is
below the paper-gain controller's on the same episodes (by the env's score; on joint torques
the mapped law at the paper's gains, ``torque_mapped``), at that point's ``wall_time_s`` (or, for
runs that lack it, training ``wall_time_s`` × timesteps / total timesteps, ``estimated: true``); per
variant, the median over the seeds that beat it.

rliable 1.2's bootstrap classes do not run on arch >= 7 (they pass ``random_state``, which arch
renamed ``seed``), so :class:`StratifiedBootstrap` adapts rliable's stratified resampling to
arch's seeded generator; the CIs are reproducible.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from arch.bootstrap import IIDBootstrap
from numpy.typing import NDArray
from rliable import library as rly
from rliable import metrics

# The score by env id, defined beside the metrics (train.py reads it without rliable) and
# re-exported here, with the statistics it feeds.
from agents.evaluation.episodes import SCORE, TORQUE_SCORE, score_metric  # noqa: F401

COST = "cost"
REFERENCE = "baseline_tuned"
REPS = 2000
TAU_POINTS = 101


class StratifiedBootstrap(rly.StratifiedBootstrap):
    """rliable's stratified bootstrap over a (runs, tasks) matrix, on arch's seeded generator."""

    def __init__(self, scores: NDArray, task_bootstrap: bool = True, seed: int = 0) -> None:
        IIDBootstrap.__init__(self, scores, seed=seed)
        self._args_shape = scores.shape
        self._num_tasks = scores.shape[1]
        self._parameters = [self._num_tasks, task_bootstrap]
        self._task_bootstrap = task_bootstrap
        self._strata_indices = self._get_strata_indices()

    def update_indices(self) -> tuple[NDArray, ...]:
        """rliable's indices (runs resampled within each task; tasks too with task_bootstrap),
        drawn from the bootstrap's own generator instead of numpy's global one."""
        g = self._generator
        runs = g.integers(0, self._num_items, size=self._args_shape)
        if self._task_bootstrap:
            tasks = g.integers(0, self._num_tasks, size=self._strata_indices[0].shape)
            return (runs, tasks, *self._strata_indices[1:])
        return (runs, *self._strata_indices)


def interval(scores: NDArray, func: Any, reps: int = REPS, level: float = 0.95,
             seed: int = 0) -> tuple[NDArray, NDArray]:
    """(point estimate, (2, k) percentile CI) of ``func`` (a matrix -> 1-D array)."""
    bs = StratifiedBootstrap(np.asarray(scores, dtype=float), task_bootstrap=True, seed=seed)
    ci = bs.conf_int(func, reps=reps, size=level, method="percentile")
    return np.asarray(func(scores), dtype=float), np.asarray(ci, dtype=float)


def _iqm(x: NDArray) -> NDArray:
    return np.array([metrics.aggregate_iqm(x)])


SAFE_REFERENCE = "safety_filter"  # the analytic safe baseline of the Safe tasks


def aggregate(scores: Mapping[str, Mapping[str, NDArray]], reference: str = REFERENCE,
              reps: int = REPS, level: float = 0.95, seed: int = 0,
              analytic: Sequence[str] = ()) -> dict[str, Any]:
    """The study's statistics from scores[policy][preset], each (seeds, episodes) of scores
    (RMS or final edge errors, :func:`score_metric`: m, lower is better; the same episode
    columns for every policy; ``analytic`` names the analytic ones). See the module docstring for
    each figure. Returns {"variants": {policy: {"conditions": {preset: {"iqm", "ci", "per_seed",
    "mean", "p_improvement"?, "p_improvement_over"?}}}},
    "profiles": {preset: {"tau", "policies": {policy: {"fraction", "ci_low", "ci_high"}}}},
    "reference", "reps", "confidence"}."""
    arrays = {p: {c: np.atleast_2d(np.asarray(v, dtype=float)) for c, v in by.items()}
              for p, by in scores.items()}
    presets = list(dict.fromkeys(c for by in arrays.values() for c in by))
    variants: dict[str, Any] = {p: {"conditions": {}} for p in arrays}
    for p, by in arrays.items():
        for c, x in by.items():
            iqm, ci = interval(x, _iqm, reps, level, seed)
            entry = {"iqm": float(iqm[0]), "ci": [float(ci[0, 0]), float(ci[1, 0])],
                     "per_seed": [float(v) for v in x.mean(axis=1)], "mean": float(x.mean())}
            ref = arrays.get(reference, {}).get(c)
            if ref is not None and p != reference:
                if ref.shape[1] != x.shape[1]:
                    raise ValueError(f"{p} and {reference} under {c} have {x.shape[1]} and "
                                     f"{ref.shape[1]} episodes; they must share the episodes")
                entry["p_improvement"] = float(metrics.probability_of_improvement(-x, -ref))
            safe = arrays.get(SAFE_REFERENCE, {}).get(c)
            if safe is not None and p != SAFE_REFERENCE and safe.shape[1] == x.shape[1]:
                # on a Safe task: against the analytic safe baseline too (issue 20's target)
                entry["p_improvement_safety_filter"] = float(
                    metrics.probability_of_improvement(-x, -safe))
            if p not in analytic:
                over = {a: float(metrics.probability_of_improvement(-x, -arrays[a][c]))
                        for a in analytic if c in arrays.get(a, {})
                        and arrays[a][c].shape[1] == x.shape[1]}
                if over:
                    entry["p_improvement_over"] = over
            variants[p]["conditions"][c] = entry
    profiles: dict[str, Any] = {}
    for c in presets:
        here = {p: by[c] for p, by in arrays.items() if c in by}
        top = max(float(np.max(x)) for x in here.values())
        tau = np.linspace(0.0, 1.05 * top if top > 0 else 1.0, TAU_POINTS)

        def profile(x: NDArray, tau: NDArray = tau) -> NDArray:
            return (x.reshape(-1, 1) <= tau).mean(axis=0)

        curves = {}
        for p, x in here.items():
            frac, ci = interval(x, profile, reps, level, seed)
            curves[p] = {"fraction": frac.tolist(), "ci_low": ci[0].tolist(),
                         "ci_high": ci[1].tolist()}
        profiles[c] = {"tau": tau.tolist(), "policies": curves}
    return {"variants": variants, "profiles": profiles, "reference": reference, "reps": reps,
            "confidence": level}


def _mean(x: NDArray) -> NDArray:
    return np.array([np.mean(x)])


def _hit_rate(x: NDArray) -> NDArray:
    return np.array([np.mean(x > 0)])


def aggregate_cost(costs: Mapping[str, Mapping[str, NDArray]], reps: int = REPS,
                   level: float = 0.95, seed: int = 0) -> dict[str, dict[str, Any]]:
    """The episode cost's statistics from costs[policy][preset], each (seeds, episodes) of
    episode costs (see the module docstring). Returns {policy: {preset: {"cost": {"iqm", "ci",
    "mean", "mean_ci", "per_seed"}, "collision_rate", "collision_rate_ci"}}}.

    Raises:
        ValueError: on a negative or non-finite cost (info["cost"] is 0 or 1 per step).
    """
    out: dict[str, dict[str, Any]] = {}
    for p, by in costs.items():
        out[p] = {}
        for c, v in by.items():
            x = np.atleast_2d(np.asarray(v, dtype=float))
            if x.size == 0 or not np.all(np.isfinite(x)) or np.any(x < 0):
                raise ValueError(f"episode costs of {p} under {c} must be finite and >= 0 (a "
                                 f"sum of info['cost'] over steps), got {x.ravel()[:5]}...")
            iqm, ci = interval(x, _iqm, reps, level, seed)
            mean, mean_ci = interval(x, _mean, reps, level, seed)
            rate, rate_ci = interval(x, _hit_rate, reps, level, seed)
            out[p][c] = {"cost": {"iqm": float(iqm[0]), "ci": [float(ci[0, 0]), float(ci[1, 0])],
                                  "mean": float(mean[0]),
                                  "mean_ci": [float(mean_ci[0, 0]), float(mean_ci[1, 0])],
                                  "per_seed": [float(v) for v in x.mean(axis=1)]},
                         "collision_rate": float(rate[0]),
                         "collision_rate_ci": [float(rate_ci[0, 0]), float(rate_ci[1, 0])]}
    return out


def time_to_beat(curve: Mapping[str, Any], training: Mapping[str, Any],
                 baseline: str = "baseline", metric: str = SCORE) -> dict[str, Any]:
    """When a trial's learning curve first beat ``baseline``'s ``metric`` (see the module
    docstring). The reference's value is ``paper_rms`` for the RMS edge error (as always), else
    ``paper_score`` beside the ``metric``'s name."""
    points = curve.get("points") or []
    ref = (curve.get("baselines") or {}).get(baseline, {}).get(metric)
    out: dict[str, Any] = {"timesteps": None, "wall_time_s": None, "estimated": None}
    out.update({"paper_rms": ref} if metric == SCORE else {"paper_score": ref, "metric": metric})
    if ref is None:
        return out
    for pt in points:
        if pt.get(metric) is not None and pt[metric] < ref:
            steps = float(pt["timesteps"])
            out["timesteps"] = steps
            if pt.get("wall_time_s") is not None:
                out["wall_time_s"], out["estimated"] = float(pt["wall_time_s"]), False
            else:
                total = float(training.get("total_timesteps") or 0) or 1.0
                out["wall_time_s"] = float(training.get("wall_time_s", 0.0)) * steps / total
                out["estimated"] = True
            break
    return out


def summarize_times(times: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per variant: how many seeds beat the paper gains, and the median wall time and steps."""
    hit = [t for t in times if t.get("wall_time_s") is not None]
    med = (lambda k: float(np.median([t[k] for t in hit]))) if hit else (lambda k: None)
    return {"beaten": len(hit), "seeds": len(times), "median_wall_time_s": med("wall_time_s"),
            "median_timesteps": med("timesteps"),
            "estimated": any(t.get("estimated") for t in hit), "per_seed": list(times)}


