"""The fair comparison, shared by ``train.py``, ``python -m agents.evaluate`` and the study.

Every policy runs the same held-out episodes of the raw env (seeded ``EVAL_SEED + i`` by default,
:mod:`agents.seeds`); the per-episode metrics (:mod:`agents.evaluation.episodes`: ``effort`` is the
mean ‖u_j‖ the policy chose, m/s²; ``success`` is every rod's RMS edge error over the last second
below 5% of its length) are summarised as a mean over episodes with a 95% bootstrap CI, plus
``worst_half_rms``: the mean RMS of the worst half of the episodes (safe-control-gym's CVaR-style
figure). :func:`run_comparison` then writes ``report.json`` (one key per policy, plus ``meta``),
``report.md``, ``tracking.png`` and a GIF per policy into one folder.

**Under conditions** (:mod:`sar_gym.conditions`): :func:`compare_conditions` runs the same
comparison once per preset, on the same episode seeds, with env kwargs = the user's kwargs
updated by the preset's (a preset's own keys win), and :func:`run_conditions_report` writes one
table per preset (:mod:`agents.evaluation.robustness` adds the sweeps' figure).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from agents import progress as pg
from agents.evaluation import report
from agents.evaluation.episodes import SUCCESS_FRACTION, Episodes, make_eval_env, run_episodes
from agents.seeds import EVAL_SEED


def compare(env_id: str, policies: dict[str, Any], episodes: int = 50, seed: int = EVAL_SEED,
            env_kwargs: dict[str, Any] | None = None, progress: bool | None = None
            ) -> tuple[dict[str, Any], dict[str, Episodes]]:
    """Evaluate every policy on the same episodes; returns (summary per policy, raw episodes).
    ``progress``: a phase line and a bar over the policies on stderr (:mod:`agents.progress`)."""
    pg.phase(f"held-out evaluation: {_count(len(policies))} x {episodes} episodes on {env_id}",
             progress)
    with pg.bar(len(policies), "evaluating", unit="policy", progress=progress) as bar:
        return compare_counted(env_id, policies, episodes, seed, env_kwargs, bar)


def _count(n: int) -> str:
    return f"{n} polic{'y' if n == 1 else 'ies'}"


def compare_counted(env_id: str, policies: Mapping[str, Any], episodes: int, seed: int,
                    env_kwargs: dict[str, Any] | None, bar: pg.Bar, where: str = ""
                    ) -> tuple[dict[str, Any], dict[str, Episodes]]:
    """:func:`compare`'s work, counting each policy done on ``bar`` (named in its postfix,
    after ``where``)."""
    env = make_eval_env(env_id, episodes, env_kwargs)
    runs: dict[str, Episodes] = {}
    for name, pol in policies.items():
        bar.set_postfix_str(f"{where}{name}", refresh=False)
        runs[name] = run_episodes(env, pol, seed)
        bar.update()
    env.close()
    return {name: report.summarize(run.metrics) for name, run in runs.items()}, runs


def run_comparison(env_id: str, policies: dict[str, Any], out: Path, *, episodes: int = 50,
                   seed: int = EVAL_SEED, meta: dict[str, Any] | None = None,
                   plots: bool = True, gifs: bool = True,
                   env_kwargs: dict[str, Any] | None = None,
                   progress: bool | None = None) -> dict[str, Any]:
    """:func:`compare`, then report.json / report.md (``meta`` added to the comparison's own),
    the tracking plot and the GIFs in ``out``; prints the table and returns the summary.
    ``progress``: the phases and bars on stderr (:mod:`agents.progress`)."""
    summary, runs = compare(env_id, policies, episodes, seed, env_kwargs, progress)
    figures = ", the tracking plot" if plots else ""
    figures += f", {len(policies)} GIFs" if gifs else ""
    pg.phase(f"writing the report: report.json, report.md{figures} -> {out}", progress)
    meta = {"env_id": env_id, "episodes": episodes, "seed": seed,
            "success_fraction": SUCCESS_FRACTION, **(meta or {})}
    if env_kwargs:
        meta.setdefault("env_kwargs", env_kwargs)
    report.write(out, summary, meta)
    if plots:
        env = make_eval_env(env_id, 1, env_kwargs)
        env.reset(seed=seed)  # the plotted episode's rods (its own tree when the tree varies)
        lengths = env.unwrapped.lengths[0]
        report.tracking_plot(runs, lengths, out / "tracking.png")
    if gifs:
        with pg.bar(len(policies), "GIFs", unit="gif", progress=progress) as bar:
            for name, pol in policies.items():
                bar.set_postfix_str(name, refresh=False)
                report.gif(env_id, pol, out / f"{name}.gif", seed=seed, env_kwargs=env_kwargs)
                bar.update()
    print(report.markdown_table(summary))
    print(f"\nreport written to {out}/report.json and {out}/report.md")
    return summary


# -- conditions ----------------------------------------------------------------------------------


def presets() -> dict[str, dict[str, Any]]:
    """The named condition presets of :data:`sar_gym.conditions.CONDITIONS`."""
    from sar_gym.conditions import CONDITIONS

    return dict(CONDITIONS)


def parse_conditions(text: str) -> dict[str, dict[str, Any]]:
    """``"all"`` (every preset, the one named ``all`` included) or a comma list of preset names,
    as {name: kwargs} in the order given. ValueError naming the unknown ones and listing all."""
    known = presets()
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    if names == ["all"]:
        return known
    unknown = [n for n in names if n not in known]
    if not names or unknown:
        what = f"unknown condition(s) {', '.join(map(repr, unknown))}" if unknown else \
            "no condition given"
        raise ValueError(f"{what}; expected 'all' or a comma list of {', '.join(known)}")
    if len(set(names)) != len(names):
        raise ValueError(f"a condition is named twice in {text!r}")
    return {n: known[n] for n in names}


def parse_json_object(text: str | None, flag: str = "--env-kwargs") -> dict[str, Any]:
    """A JSON object given on the command line as ``flag`` (``'{"n_links": 20}'``); ValueError
    naming the flag on bad JSON or another type. None or empty: ``{}``."""
    if text is None or not str(text).strip():
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{flag} is not valid JSON ({e.msg} at character {e.pos}): "
                         f"{text!r}") from e
    if not isinstance(value, dict):
        raise ValueError(f"{flag} must be a JSON object like '{{\"n_links\": 20}}', got "
                         f"{type(value).__name__} {text!r}")
    return value


def parse_env_kwargs(text: str | None) -> dict[str, Any]:
    """``--env-kwargs``: :func:`parse_json_object`."""
    return parse_json_object(text, "--env-kwargs")


def condition_kwargs(env_kwargs: Mapping[str, Any] | None,
                     preset: Mapping[str, Any]) -> dict[str, Any]:
    """The env kwargs of one preset: the user's, updated by the preset's own."""
    return {**(env_kwargs or {}), **preset}


def applicable_conditions(env_id: str, conditions: Mapping[str, Mapping[str, Any]],
                          env_kwargs: Mapping[str, Any] | None = None
                          ) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """(the presets ``env_id`` takes with ``env_kwargs``, {each refused preset: the env's
    ValueError}): every preset on the thrust ids; on joint torques (issue 22) the leader's thrust
    feed-forward presets (``no_feedforward``, ``delayed_feedforward``, ``all``) are refused, there
    being no thrust to feed forward."""
    kept: dict[str, dict[str, Any]] = {}
    refused: dict[str, str] = {}
    for name, preset in conditions.items():
        try:
            make_eval_env(env_id, 1, condition_kwargs(env_kwargs, preset)).close()
        except ValueError as e:
            refused[name] = " ".join(str(e).split())
        else:
            kept[name] = dict(preset)
    return kept, refused


def refused_text(skipped: Mapping[str, str]) -> str:
    """The refused presets of :func:`applicable_conditions` with the env's reasons, for a CLI's
    usage error."""
    return "; ".join(f"{k} ({why})" for k, why in skipped.items())


def compare_conditions(env_id: str, policies: dict[str, Any],
                       conditions: Mapping[str, Mapping[str, Any]], episodes: int = 50,
                       seed: int = EVAL_SEED, env_kwargs: dict[str, Any] | None = None,
                       progress: bool | None = None
                       ) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Episodes]]]:
    """:func:`compare` under each preset (name -> kwargs), on the same episode seeds
    ``seed + i``; returns (summary[preset][policy], episodes[preset][policy]).
    ``progress``: a phase line and one bar over presets x policies (:mod:`agents.progress`)."""
    summaries: dict[str, dict[str, Any]] = {}
    runs: dict[str, dict[str, Episodes]] = {}
    pg.phase(f"held-out evaluation under {len(conditions)} presets: {_count(len(policies))} x "
             f"{episodes} episodes each on {env_id}", progress)
    with pg.bar(len(conditions) * len(policies), "presets", unit="policy",
                progress=progress) as bar:
        for name, kwargs in conditions.items():
            summaries[name], runs[name] = compare_counted(
                env_id, policies, episodes, seed, condition_kwargs(env_kwargs, kwargs), bar,
                f"{name}: ")
    return summaries, runs


def per_episode(runs: Mapping[str, Mapping[str, Episodes]]) -> dict[str, dict[str, Any]]:
    """The per-episode metrics of :func:`compare_conditions` as lists (for JSON)."""
    return {c: {p: {m: [float(x) for x in v] for m, v in run.metrics.items()}
                for p, run in by_policy.items()} for c, by_policy in runs.items()}


def run_conditions_report(env_id: str, policies: dict[str, Any],
                          conditions: Mapping[str, Mapping[str, Any]], out: Path, *,
                          episodes: int = 50, seed: int = EVAL_SEED,
                          env_kwargs: dict[str, Any] | None = None,
                          meta: dict[str, Any] | None = None,
                          progress: bool | None = None) -> dict[str, dict[str, Any]]:
    """:func:`compare_conditions`, then ``report.json`` (``conditions``: summary per preset and
    policy; ``episodes``: the per-episode metrics; ``meta``) and ``report.md`` (a table per
    preset); prints the tables and returns the summaries."""
    out = Path(out)
    summaries, runs = compare_conditions(env_id, policies, conditions, episodes, seed,
                                         env_kwargs, progress)
    meta = {"env_id": env_id, "episodes": episodes, "seed": seed,
            "success_fraction": SUCCESS_FRACTION, "env_kwargs": env_kwargs or {},
            "conditions": {k: dict(v) for k, v in conditions.items()}, **(meta or {})}
    report.write_conditions(out, summaries, per_episode(runs), meta)
    for name, summary in summaries.items():
        print(f"\n## {name}\n\n{report.markdown_table(summary)}")
    print(f"\nreport written to {out}/report.json and {out}/report.md")
    return summaries
