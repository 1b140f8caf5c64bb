"""Agents for sar_gym: PPO (stable-baselines3) against the paper's analytic controller.

| module | what |
|---|---|
| :mod:`agents.ppo` | hyperparameters (rl-zoo3 format), vectorised training envs, the PPO factory |
| :mod:`agents.residual` | the residual option: the analytic action plus a learned correction |
| :mod:`agents.policies` | one ``predict(raw_obs)`` for PPO, residual PPO and the baselines |
| :mod:`agents.tuning` | the small documented gain search behind ``baseline_tuned`` |
| :mod:`agents.evaluate` | the fair comparison on held-out seeds (``python -m agents.evaluate``) |
| :mod:`agents.report` | report.json / report.md, bootstrap CIs, plots and GIFs |
"""
