"""Building and training a model: the rl-zoo3 config, the PPO factory, the variants (residual,
robust, Lagrangian), the per-rod policy, checkpoints, a run's files.

| module | role |
|---|---|
| :mod:`agents.training.ppo` | hyperparameters (rl-zoo3 format), vectorised training envs, the PPO |
| | factory |
| :mod:`agents.training.residual` | the residual option (:class:`ResidualSettings`): baseline + |
| | correction |
| :mod:`agents.training.balance` | ``ppo_balanced``'s LQR catch near a held upright (SwingUp) |
| :mod:`agents.training.variants` | ppo, ppo_residual, ppo_robust, ...: what train.py |
| | ``--variant`` trains |
| :mod:`agents.training.lagrangian` | PPO-Lagrangian: PPO under a bound on the expected episode |
| | cost, as OmniSafe's PPOLag |
| :mod:`agents.training.callbacks` | the evaluation during training, beside the analytic |
| | controllers |
| :mod:`agents.training.resume` | checkpoints of the whole training state that resume bit for bit |
| :mod:`agents.training.kwargs_parser` | rl-zoo3's ``policy_kwargs`` string, parsed without |
| | ``eval`` |
| :mod:`agents.training.rod_policy` | one network shared by every rod (``train.py --policy rod``), |
| | any tree |
| :mod:`agents.training.artifacts` | a run's files (model.zip, vecnormalize.pkl, policy.json), |
| | checked |
"""
