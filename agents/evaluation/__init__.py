"""Running and scoring policies on held-out episodes: the policies' one ``predict``, episodes and
metrics, the gain search, the fair comparison, reports, the robustness figure.

| module | role |
|---|---|
| :mod:`agents.evaluation.comparison` | the fair comparison on held-out seeds (train.py and |
| | evaluate) |
| :mod:`agents.evaluation.episodes` | episodes of one policy on the raw env and their metrics |
| :mod:`agents.evaluation.policies` | one ``predict(raw_obs)`` for PPO, residual PPO and the |
| | baselines |
| :mod:`agents.evaluation.report` | report.json / report.md, bootstrap CIs, plots and GIFs |
| :mod:`agents.evaluation.robustness` | error against each condition's magnitude (the robustness |
| | figure) |
| :mod:`agents.evaluation.tuning` | the small documented gain search behind ``baseline_tuned`` |
| :mod:`agents.evaluation.evaluate` | its CLI for a saved run (``python -m agents.evaluate``) |
| :mod:`agents.evaluation.orientation` | Reorient-v0's final orientation error and settle time |
| | (``python -m agents.evaluation.orientation``) |
"""
