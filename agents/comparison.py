"""The fair comparison, shared by ``train.py`` and ``python -m agents.evaluate``.

Every policy runs the same held-out episodes of the raw env (seeded ``EVAL_SEED + i`` by default,
:mod:`agents.seeds`); the per-episode metrics (:mod:`agents.episodes`) are summarised as a mean
over episodes with a 95% bootstrap CI, plus ``worst_half_rms``: the mean RMS of the worst half of
the episodes (safe-control-gym's CVaR-style figure). :func:`run_comparison` then writes
``report.json`` (one key per policy, plus ``meta``), ``report.md``, ``tracking.png`` and a GIF
per policy into one folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agents import report
from agents.episodes import SUCCESS_FRACTION, Episodes, make_eval_env, run_episodes
from agents.seeds import EVAL_SEED


def compare(env_id: str, policies: dict[str, Any], episodes: int = 50, seed: int = EVAL_SEED,
            env_kwargs: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Episodes]]:
    """Evaluate every policy on the same episodes; returns (summary per policy, raw episodes)."""
    env = make_eval_env(env_id, episodes, env_kwargs)
    runs = {name: run_episodes(env, pol, seed) for name, pol in policies.items()}
    env.close()
    return {name: report.summarize(run.metrics) for name, run in runs.items()}, runs


def run_comparison(env_id: str, policies: dict[str, Any], out: Path, *, episodes: int = 50,
                   seed: int = EVAL_SEED, meta: dict[str, Any] | None = None,
                   plots: bool = True, gifs: bool = True) -> dict[str, Any]:
    """:func:`compare`, then report.json / report.md (``meta`` added to the comparison's own),
    the tracking plot and the GIFs in ``out``; prints the table and returns the summary."""
    summary, runs = compare(env_id, policies, episodes, seed)
    meta = {"env_id": env_id, "episodes": episodes, "seed": seed,
            "success_fraction": SUCCESS_FRACTION, **(meta or {})}
    report.write(out, summary, meta)
    if plots:
        lengths = make_eval_env(env_id, 1).sar_spec.lengths
        report.tracking_plot(runs, lengths, out / "tracking.png")
    if gifs:
        for name, pol in policies.items():
            report.gif(env_id, pol, out / f"{name}.gif", seed=seed)
    print(report.markdown_table(summary))
    print(f"\nreport written to {out}/report.json and {out}/report.md")
    return summary
