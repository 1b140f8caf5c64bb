"""The results pages (``results/``), generated from the committed result files, never typed:

* every ``results/**/study.json`` (``agents.study``): a page with the score's IQM and 95% CI
  per variant × condition (the best in bold), the probability of improvement over the
  reference, the success rate, the episode cost and collision rate where the study has a
  ``cost`` block (the Safe ids), the time to first beat the paper gains, the conditions' env
  kwargs, the committed figures and one row per trial from its ``trials/*/report.json``;
* every other ``results/**/report.json`` (``train.py``, ``agents.evaluate``, ``agents.rllib``;
  not the trials', which their study's page shows): its policies × metrics, with the cost
  columns where present, or one table per condition for an evaluation under conditions;
* ``results/transfer/transfer.json`` (``agents.transfer``): its IQM table, as a study's.

The layouts are those ``agents/studies/study_report.py`` and ``agents/evaluation/report.py`` write
(read there); this script reads only the JSON, so it runs without torch. Whatever is committed at
build time is picked up: a study still running (no ``study.json`` yet) has no page until it lands.
Figures are copied next to the pages (``results/_figures/``, git-ignored with the pages).

Run by ``docs/conf.py`` at every build; ``python docs/_scripts/gen_results.py [RESULTS [OUT]]``
by hand.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path
from typing import Any

from pages import drop_stale, write

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
FIGURES = "_figures"
# the figures a study or a run may have committed, in the order they are shown
STUDY_FIGURES = ("performance_profiles.png", "conditions_iqm.png", "robustness.png",
                 "pareto.png")
RUN_FIGURES = ("learning_curve.png", "tracking.png")
REPORT_COLUMNS = ("return", "rms_edge_error", "worst_half_rms", "final_edge_error", "effort",
                  "peak_lambda", "success", "cost", "collision_rate", "min_clearance")
PERCENT = ("success", "collision_rate")


def _g(x: float | None, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:.{digits}g}"


def _metric(name: str) -> str:
    """``rms_edge_error`` -> ``RMS edge error``."""
    return name.replace("_", " ").replace("rms", "RMS")


def _ci(lo: float, hi: float, digits: int = 4) -> str:
    return f"[{_g(lo, digits)}, {_g(hi, digits)}]"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
            *["| " + " | ".join(r) + " |" for r in rows]]


def _page_name(rel: Path) -> str:
    """``study-TwoLink-v0`` for ``results/study-TwoLink-v0/study.json``; nested folders
    joined by ``-`` (``ray_overhead-ray``)."""
    return "-".join(rel.parent.parts) or rel.stem


def _copy_figures(folder: Path, names: tuple[str, ...], out: Path, page: str) -> list[str]:
    """Copy the committed figures of ``folder`` next to the pages; their MyST image lines."""
    lines = []
    for name in names:
        src = folder / name
        if not src.exists():
            continue
        dst = out / FIGURES / page / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not dst.exists() or dst.read_bytes() != src.read_bytes():
            shutil.copyfile(src, dst)
        rel = src.relative_to(ROOT) if src.is_relative_to(ROOT) else src
        lines += [f"```{{figure}} {FIGURES}/{page}/{name}", f":alt: {name}", "",
                  f"`{rel}`", "```", ""]
    return lines


def _machine(meta: dict[str, Any]) -> str:
    m = meta.get("machine") or {}
    return ", ".join(f"{k} {v}" for k, v in m.items()) if m else "not recorded"


def _gains_line(names: Any, g: dict[str, float]) -> str:
    """The gains each analytic law ran at: on thrust `baseline_tuned` at the tuned gains and
    `baseline` at the paper's; on joint torques (issue 22) `torque_mapped_tuned` and
    `computed_torque` at the tuned ones and `torque_mapped` at the paper's."""
    tuned = f"k_c = {g['kc']:g}, k_v = {g['kv']:g}"
    if "torque_mapped_tuned" in names:
        at_tuned = " and `computed_torque`" if "computed_torque" in names else ""
        return (f"- `torque_mapped_tuned`{at_tuned}: {tuned}; `torque_mapped`: the paper's "
                "k_c = k_v = 10")
    return f"- `baseline_tuned`: {tuned}; `baseline`: the paper's k_c = k_v = 10"


def score_table(variants: dict[str, Any], columns: list[str], lower_is_better: bool = True,
                scale: float = 1.0) -> list[str]:
    """Variants × columns of "IQM [CI]" (``entry["iqm"]``, ``entry["ci"]``), the best IQM of
    each column in bold; a missing cell is "–"."""
    best = {}
    for c in columns:
        vals = [v["conditions"][c]["iqm"] for v in variants.values() if v["conditions"].get(c)]
        if vals:
            best[c] = min(vals) if lower_is_better else max(vals)
    rows = []
    for name, v in variants.items():
        cells = [f"`{name}`"]
        for c in columns:
            e = v["conditions"].get(c)
            if e is None:
                cells.append("–")
                continue
            text = f"{_g(e['iqm'] * scale)} {_ci(e['ci'][0] * scale, e['ci'][1] * scale)}"
            cells.append(f"**{text}**" if e["iqm"] == best.get(c) else text)
        rows.append(cells)
    return _table(["policy", *columns], rows)


def _cell_table(variants: dict[str, Any], columns: list[str], fmt) -> list[str]:
    rows = []
    for name, v in variants.items():
        cells = [fmt(v["conditions"][c]) if v["conditions"].get(c) else "–" for c in columns]
        if any(c != "–" for c in cells):
            rows.append([f"`{name}`", *cells])
    return _table(["policy", *columns], rows) if rows else []


def _trial_rows(folder: Path, study: dict[str, Any]) -> list[str]:
    """One row per committed trial report (``trials/<variant>-s<seed>/report.json``)."""
    rows = []
    for name, v in study["variants"].items():
        for rel in v.get("trials", []):
            path = folder / rel / "report.json"
            if not path.exists():
                continue
            rep = json.loads(path.read_text())
            ppo = rep.get("ppo", {}).get("rms_edge_error")
            base = rep.get("baseline", {}).get("rms_edge_error")
            training = rep.get("meta", {}).get("training", {})
            rows.append([f"`{rel}`", f"`{name}`",
                         f"{_g(ppo['mean'])} {_ci(ppo['ci_low'], ppo['ci_high'])}"
                         if ppo else "–",
                         f"{_g(base['mean'])}" if base else "–",
                         _g(training.get("wall_time_s")),
                         str(training.get("total_timesteps", "–"))])
    if not rows:
        return []
    return ["## Trials", "",
            "Each trial's own held-out evaluation (`report.json`, nominal env, its "
            "`train.py` run): the learned policy's mean RMS edge error [m] [95% bootstrap CI] "
            "beside the paper gains'.", "",
            *_table(["trial", "variant", "learned: RMS edge error [m]", "paper gains [m]",
                     "training wall time [s]", "steps"], rows), ""]


def study_page(path: Path, out: Path) -> tuple[str, str]:
    """The page of one ``study.json``: (page name, text)."""
    study = json.loads(path.read_text())
    folder = path.parent
    rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    page = _page_name(path.relative_to(_results_root(path)))
    variants, meta = study["variants"], study.get("meta", {})
    columns = list(next(iter(variants.values()))["conditions"])
    score = study.get("score", {})
    unit = score.get("unit", "")
    scale = 1.0
    if unit == "m":  # millimetres read better at these errors
        unit, scale = "mm", 1000.0
    ref = score.get("reference", "baseline_tuned")
    budgets = meta.get("budgets", {})
    lines = [f"# {folder.name} (`{study['env_id']}`)", "",
             f"Generated from `{rel}` (`docs/_scripts/gen_results.py`). Seeds "
             f"{', '.join(map(str, study.get('seeds', [])))}; "
             f"{budgets.get('total_timesteps', '–')} training steps per trial; "
             f"{budgets.get('episodes', '–')} held-out episodes per seed and condition (seeds "
             f"{meta.get('eval_seed', '–')} onwards, the same under every condition).", "",
             f"- command: `{meta.get('command', '–')}`",
             f"- study wall time: {_g(meta.get('wall_time_s'))} s",
             f"- machine: {_machine(meta)}"]
    if meta.get("tuned_gains"):
        lines.append(_gains_line(variants, meta["tuned_gains"]))
    lines += ["", f"## IQM of the {_metric(score.get('metric', 'score'))} [{unit}] "
              f"[95% CI]", "",
              f"{'Lower' if score.get('lower_is_better', True) else 'Higher'} is better; the "
              "best of each condition in bold. Over seeds × episodes, "
              f"{score.get('bootstrap', 'stratified bootstrap (rliable)')}. The analytic "
              "policies do not depend on the training seed.", "",
              *score_table(variants, columns, score.get("lower_is_better", True), scale), ""]
    p_imp = _cell_table({k: v for k, v in variants.items() if k != ref}, columns,
                        lambda e: f"{e['p_improvement']:.2f}" if "p_improvement" in e else "–")
    if p_imp:
        lines += [f"## P(improvement over `{ref}`)", "",
                  f"P(a policy's score beats `{ref}`'s on the same episode), rliable's "
                  "probability of improvement; 0.5 is a tie.", "", *p_imp, ""]
    def over(e: dict[str, Any]) -> str:
        if "p_improvement_over" not in e:
            return "–"
        p = e["p_improvement_over"]
        return ", ".join(f"{a} {x:.2f}" for a, x in p.items()) + f"; worst {min(p.values()):.2f}"

    worst = _cell_table(variants, columns, over)
    if worst:
        lines += ["## P(improvement over every analytic policy)", "",
                  "The same against each analytic policy, and the worst of them.", "", *worst, ""]
    success = _cell_table(variants, columns,
                          lambda e: f"{100 * e['success']:.0f}%" if "success" in e else "–")
    if success:
        lines += ["## Success rate", "",
                  "The fraction of seeds × episodes that ran their full length with every "
                  f"rod's RMS edge error over the last second below "
                  f"{100 * meta.get('success_fraction', 0.05):.0f}% of its length.", "",
                  *success, ""]
    if study.get("cost"):
        cost = study["cost"]
        lines += ["## Episode cost", "",
                  "The sum of `info[\"cost\"]` over an episode (control periods with a negative "
                  "clearance): mean [95% CI]; IQM. Cost limit (`train.py --cost-limit`): "
                  f"{_g(cost.get('cost_limit'))}.", "",
                  *_cell_table(variants, columns,
                               lambda e: (f"{_g(e['cost']['mean'], 3)} "
                                          f"{_ci(*e['cost']['mean_ci'], 3)}; "
                                          f"{_g(e['cost']['iqm'], 3)}")
                               if "cost" in e else "–"), "",
                  "## Collision rate", "",
                  "The fraction of episodes with a cost > 0 [95% CI].", "",
                  *_cell_table(variants, columns,
                               lambda e: (f"{100 * e['collision_rate']:.0f}% "
                                          f"[{100 * e['collision_rate_ci'][0]:.0f}, "
                                          f"{100 * e['collision_rate_ci'][1]:.0f}]")
                               if "collision_rate" in e else "–"), ""]
    beat = [[f"`{n}`", f"{t['beaten']} / {t['seeds']}",
             "–" if t.get("median_wall_time_s") is None else
             f"{t['median_wall_time_s']:.1f}" + (" (est.)" if t.get("estimated") else ""),
             "–" if t.get("median_timesteps") is None else f"{t['median_timesteps']:.0f}"]
            for n, v in variants.items() if (t := v.get("time_to_beat_paper"))]
    if beat:
        lines += ["## Time to first beat the paper gains", "",
                  "The first training-time evaluation (validation episodes) below the "
                  "paper-gain law's score; median over the seeds that beat it. (est.): the "
                  "training wall time × steps / total steps.", "",
                  *_table(["variant", "seeds that beat it", "median wall time [s]",
                           "median steps"], beat), ""]
    conditions = meta.get("conditions")
    if conditions:
        lines += ["## Conditions", "", "The env kwargs of each condition "
                  "({py:data}`sar_gym.conditions.CONDITIONS`), on top of the study's "
                  f"env kwargs `{json.dumps(meta.get('env_kwargs', {}))}`.", "",
                  *_table(["condition", "env kwargs"],
                          [[f"`{c}`", f"`{json.dumps(k)}`" if k else "none"]
                           for c, k in conditions.items()]), ""]
    figures = _copy_figures(folder, STUDY_FIGURES, out, page)
    if figures:
        lines += ["## Figures", "", *figures]
    lines += _trial_rows(folder, study)
    return page, "\n".join(lines)


def _summary_table(summary: dict[str, Any]) -> list[str]:
    """report.json's policies × metrics, "mean [CI]"."""
    first = next(iter(summary.values()))
    cols = [c for c in REPORT_COLUMNS if c in first]
    rows = []
    for name, s in summary.items():
        cells = [f"`{name}`"]
        for c in cols:
            e = s[c]
            if c in PERCENT:
                cells.append(f"{100 * e['mean']:.0f}% [{100 * e['ci_low']:.0f}, "
                             f"{100 * e['ci_high']:.0f}]")
            else:
                cells.append(f"{_g(e['mean'])} {_ci(e['ci_low'], e['ci_high'])}")
        rows.append(cells)
    return _table(["policy", *cols], rows)


def report_page(path: Path, out: Path) -> tuple[str, str]:
    """The page of one ``report.json``: (page name, text)."""
    rep = json.loads(path.read_text())
    meta = rep.get("meta", {})
    rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    page = _page_name(path.relative_to(_results_root(path)))
    lines = [f"# {path.parent.name} (`{meta.get('env_id', '')}`)", "",
             f"Generated from `{rel}` (`docs/_scripts/gen_results.py`): "
             f"{int(meta.get('episodes', 0))} held-out episodes per policy (seeds "
             f"{meta.get('seed', '–')} onwards); each cell is the mean over episodes [95% "
             "bootstrap CI].", ""]
    if "conditions" in rep:  # agents.evaluate --conditions: preset -> policy -> summary
        for name, summary in rep["conditions"].items():
            lines += [f"## {name}", "", *_summary_table(summary), ""]
    else:
        lines += [*_summary_table({k: v for k, v in rep.items() if k != "meta"}), ""]
    lines += ["- metrics: `return` (sum of rewards), `rms_edge_error` (RMS of ‖r_ej − r_ej,d‖ "
              "over the episode, m), `worst_half_rms` (the mean RMS of the worst half of the "
              "episodes), `final_edge_error` (m), `effort` (mean ‖u_j‖, m/s²), `peak_lambda` "
              "(max |λ_j|, N/m), `success`; on an env with collisions `cost` (the episode "
              "cost), `collision_rate` and `min_clearance` (m). See "
              "{doc}`../guides/studies`."]
    if meta.get("tuned_gains"):
        lines.append(_gains_line(rep, meta["tuned_gains"]))
    if meta.get("env_kwargs"):
        lines.append(f"- env kwargs: `{json.dumps(meta['env_kwargs'])}`")
    training = {k: v for k, v in (meta.get("training") or {}).items()
                if not isinstance(v, dict | list)}
    if training:
        lines.append("- training: " + ", ".join(f"{k} = {v}" for k, v in training.items()))
    lines += [f"- machine: {_machine(meta)}", ""]
    figures = _copy_figures(path.parent, RUN_FIGURES, out, page)
    if figures:
        lines += ["## Figures", "", *figures]
    return page, "\n".join(lines)


def transfer_page(path: Path, out: Path) -> tuple[str, str]:
    """The page of ``transfer.json`` (``agents.transfer``): its IQM table."""
    t = json.loads(path.read_text())
    meta = t.get("meta", {})
    rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    page = _page_name(path.relative_to(_results_root(path)))
    targets = list(t.get("targets", {}))
    variants = {name: {"conditions": by_target} for name, by_target in t["iqm"].items()}
    rods = {k: v.get("rods") for k, v in t.get("targets", {}).items()}
    lines = [f"# Zero-shot transfer ({path.parent.name})", "",
             f"Generated from `{rel}` (`docs/_scripts/gen_results.py`). The per-rod policy "
             "trained on one task and run unchanged on others (see "
             "{doc}`../guides/multi_agent`).", "",
             f"- command: `{meta.get('command', '–')}`",
             f"- targets (rods): {', '.join(f'{k} ({v})' for k, v in rods.items())}", "",
             "## IQM of the RMS edge error [mm] [95% CI]", "",
             "Over seeds × episodes (rliable, stratified bootstrap); the best of each target "
             "in bold; – where a policy cannot run on the target (an MLP's input is one "
             "tree's).", "", *score_table(variants, targets, scale=1000.0), ""]
    figures = _copy_figures(path.parent, ("transfer.png",), out, page)
    if figures:
        lines += ["## Figures", "", *figures]
    return page, "\n".join(lines)


def _results_root(path: Path) -> Path:
    for parent in path.parents:
        if parent.name == "results":
            return parent
    return path.parent


def main(results: Path | str = ROOT / "results", out: Path | str = DOCS / "results"
         ) -> list[Path]:
    """Write a page per committed result file into ``out`` and their index."""
    results, out = Path(results), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    studies, runs, transfers = [], [], []
    for path in sorted(results.glob("**/study.json")):
        studies.append(study_page(path, out))
    for path in sorted(results.glob("**/report.json")):
        if "trials" in path.relative_to(results).parts:
            continue  # a study's trial: on its study's page
        runs.append(report_page(path, out))
    for path in sorted(results.glob("**/transfer.json")):
        transfers.append(transfer_page(path, out))
    written = []
    for page, text in [*studies, *runs, *transfers]:
        write(out / f"{page}.md", text)
        written.append(out / f"{page}.md")
    index = ["# Results", "",
             "Every page here is generated at build time from the result files committed under "
             "`results/` (`docs/_scripts/gen_results.py`); the commands, machines and wall "
             "times that made them are on each page and in `results/README.md`. How the "
             "numbers are made: {doc}`../guides/studies`.", ""]
    for title, group in (("Multi-seed studies (`study.json`)", studies),
                         ("Single runs (`report.json`)", runs),
                         ("Zero-shot transfer (`transfer.json`)", transfers)):
        if group:
            index += [f"## {title}", "", *[f"- [{p}]({p}.md)" for p, _ in group], ""]
    index += ["```{toctree}", ":hidden:", "", *[p.stem for p in written], "```"]
    write(out / "index.md", "\n".join(index))
    drop_stale(out, written)
    return written


if __name__ == "__main__":
    for p in main(*sys.argv[1:3]):
        print(p)
