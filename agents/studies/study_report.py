"""The study's outputs: ``study.md`` (the IQM table, the success table, the P(improvement)
table, the times to beat the paper gains), ``study.json`` and the figures (performance
profiles, per-preset IQMs), each in the words of the study's score (``score.metric``: the RMS
edge error, or on the joint-torque ids the final edge error, :data:`SCORE_WORDS`).
A study with collisions (its ``cost`` block, issue 20) adds the episode-cost and collision-rate
tables to study.md and ``pareto.png``: per preset, every policy's IQM RMS edge error against its
mean episode cost, with the 95% CIs of both as error bars, the non-dominated policies joined,
and the cost limit."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

# What the score is, in words, by study.json's score.metric (agents.studies.aggregate's
# score_metric): its name, its short name in the text, and its definition.
SCORE_WORDS = {
    "rms_edge_error": ("RMS edge error", "RMS",
                       "each episode's RMS edge error, sqrt(mean over time and rods of "
                       "‖r_ej − r_ej,d‖²) (agents/evaluation/episodes.py)"),
    "final_edge_error": ("final edge error", "final edge error",
                         "each episode's final edge error, sqrt(mean over rods of "
                         "‖r_ej − r_ej,d‖²) at its last step (agents/evaluation/episodes.py): "
                         "where the task ends (SwingUp: upright; Reorient: turned, in its "
                         "starting shape)"),
}


def score_words(study: Mapping[str, Any]) -> tuple[str, str, str]:
    """(name, short name, definition) of the study's score (its ``score.metric``)."""
    metric = (study.get("score") or {}).get("metric", "rms_edge_error")
    return SCORE_WORDS.get(metric, (metric.replace("_", " "), metric.replace("_", " "),
                                    f"each episode's {metric} (agents/evaluation/episodes.py)"))


def _every_law_lines(variants: Mapping[str, Any]) -> list[str]:
    """The table of each learned variant's P(improvement) over every analytic policy, and the
    worst of them (``p_improvement_over``, :func:`agents.studies.aggregate.aggregate`)."""
    rows = [(name, c, e["p_improvement_over"]) for name, v in variants.items()
            for c, e in v["conditions"].items() if "p_improvement_over" in e]
    if not rows:
        return []
    laws = list(dict.fromkeys(a for *_, over in rows for a in over))
    lines = ["", "## P(improvement over every analytic policy)", "",
             "The same against each analytic policy; worst: the smallest of them (beating every "
             "law asks it to be high).", "",
             "| variant | condition | " + " | ".join(laws) + " | worst |",
             "|" + "---|" * (len(laws) + 3)]
    for name, c, over in rows:
        cells = [f"{over[a]:.2f}" if a in over else "–" for a in laws]
        lines.append(f"| {name} | {c} | " + " | ".join(cells) + f" | {min(over.values()):.2f} |")
    return lines


def markdown(study: Mapping[str, Any]) -> str:
    """study.md: the IQM table, the success table, the P(improvement) table and the times to
    beat the paper."""
    variants, meta = study["variants"], study["meta"]
    score, short, definition = score_words(study)
    presets = list(next(iter(variants.values()))["conditions"])
    head = "| policy | " + " | ".join(presets) + " |"
    rule = "|" + "---|" * (len(presets) + 1)
    b = meta["budgets"]
    lines = [f"# {study['env_id']}: multi-seed study", "",
             f"Seeds {', '.join(map(str, study['seeds']))}; {b['total_timesteps']} training "
             f"steps per trial; {b['episodes']} held-out episodes per seed and condition (seeds "
             f"{meta['eval_seed']} onwards, the same under every condition).", "",
             f"## IQM of the {score} [m] (lower is better) [95% CI]", "",
             "Over seeds × episodes; stratified-bootstrap CI (rliable). The analytic policies do "
             "not depend on the training seed (their CI is over episodes).", "", head, rule]
    for name, v in variants.items():
        cells = [f"{e['iqm']:.4g} [{e['ci'][0]:.4g}, {e['ci'][1]:.4g}]"
                 for e in v["conditions"].values()]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if all("success" in e for v in variants.values() for e in v["conditions"].values()):
        lines += ["", "## Success", "",
                  f"The fraction of episodes (over seeds × episodes) that ran their full length "
                  f"with every rod's RMS edge error over the last second below "
                  f"{100 * meta['success_fraction']:.0f}% of its length.", "", head, rule]
        for name, v in variants.items():
            cells = [f"{100 * e['success']:.0f}%" for e in v["conditions"].values()]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", f"## P(improvement over {study['score']['reference']})", "",
              f"P(the policy's {score} < the tuned controller's on the same episode), "
              "averaged over episodes (rliable's probability of improvement; 0.5 is a tie).", "",
              head.replace("policy", "variant"), rule]
    for name, v in variants.items():
        if name != study["score"]["reference"]:
            cells = [f"{e['p_improvement']:.2f}" if "p_improvement" in e else "–"
                     for e in v["conditions"].values()]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if any("p_improvement_safety_filter" in e for v in variants.values()
           for e in v["conditions"].values()):
        lines += ["", "## P(improvement over safety_filter)", "",
                  "The same against the CBF-QP safety filter around the paper's law, the "
                  "analytic safe baseline.", "", head.replace("policy", "variant"), rule]
        for name, v in variants.items():
            if name != "safety_filter":
                cells = [f"{e['p_improvement_safety_filter']:.2f}"
                         if "p_improvement_safety_filter" in e else "–"
                         for e in v["conditions"].values()]
                lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += _every_law_lines(variants)
    lines += cost_lines(study, presets, head, rule)
    lines += ["", "## Time to first beat the paper gains", "",
              "The first training-time evaluation (validation episodes) below the paper-gain "
              f"controller's {short}; wall time of training, median over the seeds that beat it.",
              "",
              "| variant | seeds that beat it | median wall time [s] | median steps |",
              "|---|---|---|---|"]
    for name, v in variants.items():
        t = v.get("time_to_beat_paper")
        if t is not None:
            wall = "–" if t["median_wall_time_s"] is None else (
                f"{t['median_wall_time_s']:.1f}" + (" (est.)" if t["estimated"] else ""))
            steps = "–" if t["median_timesteps"] is None else f"{t['median_timesteps']:.0f}"
            lines.append(f"| {name} | {t['beaten']} / {t['seeds']} | {wall} | {steps} |")
    lines += ["", f"- score: {definition}; success (in study.json): every rod's RMS "
              f"over the last second below {100 * meta['success_fraction']:.0f}% of its length.",
              "- (est.): wall time estimated as training wall time × steps / total steps.",
              f"- figures: performance_profiles.png (fraction of runs with {short} ≤ τ), "
              "conditions_iqm.png (IQM and CI per condition)"
              + ("; robustness.png (mean RMS against each condition's magnitude, each "
                 "variant's seeds × episodes pooled, 95% bootstrap CI)"
                 if study.get("robustness") else "")
              + (f"; pareto.png (IQM {score} against mean episode cost, both with "
                 "their 95% CIs)" if study.get("cost") else "") + ".",
              f"- command: `{meta['command']}`; study wall time {meta['wall_time_s']} s; "
              f"machine: {meta['machine']['platform']}, {meta['machine']['cpus']} CPUs."]
    return "\n".join(lines) + "\n"


def cost_lines(study: Mapping[str, Any], presets: list[str], head: str, rule: str) -> list[str]:
    """study.md's episode-cost and collision-rate tables (none without a ``cost`` block)."""
    cost = study.get("cost")
    if not cost:
        return []
    variants = study["variants"]
    lines = ["", "## Episode cost (lower is better): mean [95% CI]; IQM", "",
             f"The sum of info['cost'] over an episode (control periods with a negative "
             f"clearance); over seeds × episodes, the same stratified bootstrap as the score. "
             f"Cost limit (train.py --cost-limit): {cost['cost_limit']:g}.", "", head, rule]
    for name, v in variants.items():
        cells = [f"{e['cost']['mean']:.3g} [{e['cost']['mean_ci'][0]:.3g}, "
                 f"{e['cost']['mean_ci'][1]:.3g}]; {e['cost']['iqm']:.3g}"
                 for e in (v["conditions"][c] for c in presets)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "## Collision rate: the fraction of episodes with a cost > 0 [95% CI]", "",
              head, rule]
    for name, v in variants.items():
        cells = [f"{100 * e['collision_rate']:.0f}% [{100 * e['collision_rate_ci'][0]:.0f}, "
                 f"{100 * e['collision_rate_ci'][1]:.0f}]"
                 for e in (v["conditions"][c] for c in presets)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def pareto_front(points: NDArray) -> NDArray[np.bool_]:
    """Which of the (k, 2) points (cost, error), both lower-is-better, no other point
    dominates (as low or lower in both and lower in one)."""
    x = np.asarray(points, dtype=float)
    le = np.all(x[:, None, :] <= x[None, :, :], axis=-1)  # le[i, j]: i as low as j in both
    lt = np.any(x[:, None, :] < x[None, :, :], axis=-1)
    return ~np.any(le & lt, axis=0)


def pareto_plot(study: Mapping[str, Any], out: Path) -> None:
    """pareto.png: a panel per preset, the IQM score (RMS edge error) against mean episode cost,
    every policy with the 95% CIs of both as error bars; the non-dominated policies joined by a
    dashed line, the cost limit dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.evaluation.report import POLICY_COLORS

    variants = study["variants"]
    names = list(variants)
    presets = list(next(iter(variants.values()))["conditions"])
    cols = min(3, len(presets))
    rows = -(-len(presets) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.8 * cols, 3.8 * rows), squeeze=False)
    for ax, c in zip(axes.flat, presets, strict=False):
        entries = [variants[n]["conditions"][c] for n in names]
        pts = np.array([[e["cost"]["mean"], e["iqm"]] for e in entries])
        for i, (n, e) in enumerate(zip(names, entries, strict=True)):
            x, y = pts[i]
            xerr = [[x - e["cost"]["mean_ci"][0]], [e["cost"]["mean_ci"][1] - x]]
            yerr = [[y - e["ci"][0]], [e["ci"][1] - y]]
            ax.errorbar(x, y, xerr=np.maximum(xerr, 0), yerr=np.maximum(yerr, 0), fmt="o",
                        capsize=3, color=POLICY_COLORS.get(n, f"C{i}"), label=n)
        front = pts[pareto_front(pts)]
        front = front[np.argsort(front[:, 0])]
        ax.plot(front[:, 0], front[:, 1], ls="--", color="gray", lw=0.8, zorder=0)
        ax.axvline(study["cost"]["cost_limit"], ls=":", color="black", lw=1.0,
                   label="cost limit" if c == presets[0] else None)
        ax.set_xlabel("mean episode cost")
        ax.set_ylabel(f"IQM {score_words(study)[0]} [m]")
        ax.set_title(c)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(presets):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{study['env_id']}\n{score_words(study)[0]} against episode cost, 95% CIs",
                 fontsize="medium")
    fig.tight_layout()
    fig.savefig(out / "pareto.png", dpi=110)
    plt.close(fig)


def plot(study: Mapping[str, Any], out: Path) -> None:
    """performance_profiles.png (a panel per preset) and conditions_iqm.png (rliable's interval
    plot, a panel per preset)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    from agents.evaluation.report import POLICY_COLORS

    variants, profiles = study["variants"], study["profiles"]
    names = list(variants)
    colors = {n: POLICY_COLORS.get(n, f"C{i}") for i, n in enumerate(names)}
    presets = list(profiles)
    cols = min(3, len(presets))
    rows = -(-len(presets) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.6 * rows), squeeze=False)
    for ax, c in zip(axes.flat, presets, strict=False):
        prof = profiles[c]["policies"]
        plot_utils.plot_performance_profiles(
            {n: np.asarray(prof[n]["fraction"]) for n in prof}, np.asarray(profiles[c]["tau"]),
            performance_profile_cis={n: (np.asarray(prof[n]["ci_low"]),
                                         np.asarray(prof[n]["ci_high"])) for n in prof},
            ax=ax, colors=colors, xlabel=f"{score_words(study)[0]} τ [m]",
            ylabel="fraction of runs ≤ τ", labelsize="medium", ticklabelsize="small")
        ax.set_title(c)
    for ax in list(axes.flat)[len(presets):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "performance_profiles.png", dpi=110)
    plt.close(fig)

    point = {n: np.array([variants[n]["conditions"][c]["iqm"] for c in presets]) for n in names}
    ci = {n: np.array([variants[n]["conditions"][c]["ci"] for c in presets]).T for n in names}
    fig, _ = plot_utils.plot_interval_estimates(point, ci, presets, algorithms=names,
                                                colors=colors,
                                                xlabel=f"IQM {score_words(study)[0]} [m]",
                                                subfigure_width=3.0, row_height=0.5,
                                                xlabel_y_coordinate=-0.25)
    fig.savefig(out / "conditions_iqm.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    if study.get("cost"):
        pareto_plot(study, out)


def write(out: Path, study: Mapping[str, Any], plots: bool = True) -> None:
    """study.json, study.md and (with ``plots``) the figures."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "study.json").write_text(json.dumps(study, indent=2))
    (out / "study.md").write_text(markdown(study))
    if plots:
        plot(study, out)
