"""Agents for sar_gym: PPO (stable-baselines3) against the paper's analytic controller.

| module | what |
|---|---|
| :mod:`agents.cli` | one error path for every CLI: ``prog: error: ...``, exit status 2 |
| :mod:`agents.progress` | what the long waits print on stderr: a phase line, then a bar |
| :mod:`agents.seeds` | every seed range (training, tuning, validation, evaluation), disjoint |
| :mod:`agents.kwargs_parser` | rl-zoo3's ``policy_kwargs`` string, parsed without ``eval`` |
| :mod:`agents.ppo` | hyperparameters (rl-zoo3 format), vectorised training envs, the PPO factory |
| :mod:`agents.residual` | the residual option (:class:`ResidualSettings`): baseline + correction |
| :mod:`agents.variants` | ppo, ppo_residual, ppo_robust: what train.py ``--variant`` trains |
| :mod:`agents.artifacts` | a run's files (model.zip, vecnormalize.pkl, policy.json), checked |
| :mod:`agents.policies` | one ``predict(raw_obs)`` for PPO, residual PPO and the baselines |
| :mod:`agents.episodes` | episodes of one policy on the raw env and their metrics |
| :mod:`agents.tuning` | the small documented gain search behind ``baseline_tuned`` |
| :mod:`agents.callbacks` | the evaluation during training, beside the analytic controllers |
| :mod:`agents.resume` | checkpoints of the whole training state that resume bit for bit |
| :mod:`agents.comparison` | the fair comparison on held-out seeds (train.py and evaluate) |
| :mod:`agents.evaluate` | its CLI for a saved run (``python -m agents.evaluate``) |
| :mod:`agents.report` | report.json / report.md, bootstrap CIs, plots and GIFs |
| :mod:`agents.robustness` | error against each condition's magnitude (the robustness figure) |
| :mod:`agents.study` | the multi-seed study (``python -m agents.study``), aggregated with rliable |
| :mod:`agents.trials` | one trial of a study (train, then evaluate); the sequential backend |
| :mod:`agents.tune_backend` | the study's trials as Ray Tune trials (``--backend ray``) |
| :mod:`agents.rllib` | RLlib PPO on the native vector env, or one policy per rod |
| :mod:`agents.rod_policy` | one network shared by every rod (``train.py --policy rod``), any tree |
| :mod:`agents.transfer` | zero-shot transfer of the per-rod policy (``python -m agents.transfer``)|
"""
