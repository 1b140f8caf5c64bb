"""The robustness figure: each policy's error as one condition grows.

For every sweep of :data:`sar_gym.conditions.SWEEPS` (``mass``: masses drawn in ±x of nominal,
x = 0 .. 0.5; ``noise``: observation noise σ; ``delay``: action delay 0 .. 3 control periods;
``push``: the push force on 5% of steps), each policy runs the same held-out episodes (seeds
``seed + i``) at each magnitude, with env kwargs = the user's updated by the sweep point's. The
figure plots the **mean RMS edge error** (m, :mod:`agents.evaluation.episodes`) over those episodes
(and over a study's seeds, whose episodes are pooled) against
the magnitude, with its 95% bootstrap CI as a band, one line per policy, one panel per sweep
(``robustness.png``, 2 × 2 for the four sweeps); ``robustness.json`` holds the numbers. Magnitude
0 is the nominal env in every sweep and is evaluated once.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from agents import progress as pg
from agents.evaluation.comparison import compare_counted, condition_kwargs
from agents.evaluation.report import POLICY_COLORS, POLICY_LABELS, bootstrap_ci
from agents.seeds import EVAL_SEED
from agents.studies.aggregate import interval

METRIC = "rms_edge_error"


def sweep(env_id: str, policies: Mapping[str, Any], episodes: int = 50, seed: int = EVAL_SEED,
          env_kwargs: dict[str, Any] | None = None,
          sweeps: Mapping[str, list[tuple[float, dict[str, Any]]]] | None = None,
          progress: bool | None = None) -> dict[str, Any]:
    """Mean (and 95% bootstrap CI) of the RMS edge error of every policy at every sweep point.

    ``policies``: name -> a policy, or a list of policies (a study's seeds) whose episodes are
    pooled: the mean is then over seeds × episodes, its CI rliable's stratified bootstrap.
    Returns {sweep: {"label", "magnitudes", "kwargs", "policies": {name: {"mean", "ci_low",
    "ci_high"}}}}, each list over the sweep's magnitudes. ``progress``: a phase line and one bar
    over the evaluations (distinct sweep points x policies) on stderr (:mod:`agents.progress`).
    """
    from sar_gym.conditions import SWEEP_UNITS, SWEEPS

    sweeps = SWEEPS if sweeps is None else sweeps
    groups = {name: list(p) if isinstance(p, list | tuple) else [p]
              for name, p in policies.items()}
    flat = {f"{name}#{k}": pol for name, pols in groups.items() for k, pol in enumerate(pols)}
    cache: dict[str, dict[str, Any]] = {}  # one evaluation per distinct kwargs (nominal once)
    out: dict[str, Any] = {}

    def key_of(kw: dict[str, Any]) -> tuple[dict[str, Any], str]:
        kwargs = condition_kwargs(env_kwargs, kw)
        return kwargs, json.dumps(kwargs, sort_keys=True, default=list)

    points_to_run = len({key_of(kw)[1] for points in sweeps.values() for _, kw in points})
    pg.phase(f"robustness sweeps ({', '.join(sweeps)}): {points_to_run} sweep points x "
             f"{len(flat)} policies x {episodes} episodes on {env_id}", progress)
    with pg.bar(points_to_run * len(flat), "sweeps", unit="policy", progress=progress) as bar:
        for name, points in sweeps.items():
            curve: dict[str, Any] = {"label": SWEEP_UNITS.get(name, name),
                                     "magnitudes": [float(m) for m, _ in points],
                                     "kwargs": [dict(kw) for _, kw in points],
                                     "policies": {p: {"mean": [], "ci_low": [], "ci_high": []}
                                                  for p in groups}}
            for m, kw in points:
                kwargs, key = key_of(kw)
                if key not in cache:
                    _, runs = compare_counted(env_id, flat, episodes, seed, kwargs, bar,
                                              f"{name} {m:g}: ")
                    cache[key] = {g: np.stack([runs[f"{g}#{k}"].metrics[METRIC]
                                               for k in range(len(pols))])
                                  for g, pols in groups.items()}
                for p, scores in cache[key].items():  # (seeds, episodes)
                    if scores.shape[0] == 1:  # one policy: the bootstrap over episodes
                        lo, hi = bootstrap_ci(scores[0])
                    else:  # seeds too: rliable's stratified bootstrap, as the study's CIs
                        _, ci = interval(scores, lambda x: np.array([np.mean(x)]))
                        lo, hi = float(ci[0, 0]), float(ci[1, 0])
                    v = curve["policies"][p]
                    v["mean"].append(float(np.mean(scores)))
                    v["ci_low"].append(lo)
                    v["ci_high"].append(hi)
            out[name] = curve
    return out


def plot(curves: Mapping[str, Any], path: Path) -> None:
    """One panel per sweep (two columns): mean RMS edge error against magnitude, a line and a
    CI band per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(len(curves), 1)
    rows = (n + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(10, 3.6 * rows), squeeze=False)
    for ax, (name, c) in zip(axes.flat, curves.items(), strict=False):
        x = np.asarray(c["magnitudes"])
        for p, v in c["policies"].items():
            color = POLICY_COLORS.get(p, None)
            ax.plot(x, v["mean"], "o-", color=color, label=POLICY_LABELS.get(p, p), lw=1.4,
                    ms=4)
            ax.fill_between(x, v["ci_low"], v["ci_high"], color=color, alpha=0.15, lw=0)
        ax.set_title(name)
        ax.set_xlabel(c["label"])
        ax.set_ylabel("RMS edge error [m]")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(curves):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle("Robustness: mean RMS edge error over the held-out episodes [95% CI]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(curves: Mapping[str, Any], out: Path) -> None:
    """``robustness.json`` and ``robustness.png`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.json").write_text(json.dumps(curves, indent=2, default=list))
    plot(curves, out / "robustness.png")
