# PPO hyperparameters for sar_gym, in rl-zoo3's format (one entry per registered id).
#   python train.py --env sar_gym/TwoLink-v0
#   python -m rl_zoo3.train --algo ppo --env sar_gym/TwoLink-v0 --gym-packages sar_gym -conf hyperparams/ppo.yml
# Plain PPO (the `ppo` variant). `train.py --variant ppo_residual` adds the residual option (action =
# the paper's controller + a learned correction, agents/training/residual.py); `--variant ppo_robust` trains
# under the `all` conditions (sar_gym/conditions.py). On the Safe ids (collisions cost the robot's
# parts' contacts, issue 20) `--variant ppo_lagrangian` trains PPO-Lagrangian (agents/training/lagrangian.py)
# and `--variant ppo_shielded` PPO behind the CBF-QP filter, with these same hyperparameters; the
# safe-RL settings (cost limit, cost penalty) are train.py's flags, not keys here, which rl-zoo3
# would hand to PPO.
sar_gym/TwoLink-v0: &defaults
  n_envs: 16
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  # norm_reward off: with it, plain PPO settles ~27% of a rod off target (measured, 300k steps)
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  n_steps: 128
  batch_size: 256
  gae_lambda: 0.95
  gamma: 0.99
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: !!float 3e-4
  clip_range: 0.2
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-1.5, ortho_init=True, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

sar_gym/FiveLink-v0:
  <<: *defaults
  n_timesteps: !!float 5e5  # FiveLink's error drops only after ~200k steps

sar_gym/Chain-v0:
  <<: *defaults
  n_timesteps: !!float 1e6

sar_gym/RandomTree-v0:
  <<: *defaults
  n_timesteps: !!float 1e6

sar_gym/Star-v0:
  <<: *defaults
  n_timesteps: !!float 1e6

sar_gym/FiveLink3D-v0:
  <<: *defaults
  n_timesteps: !!float 1e6  # space: 2 inputs per rod on its frame, 18 numbers per rod observed

sar_gym/RandomTree3D-v0:
  <<: *defaults
  n_timesteps: !!float 1e6

sar_gym/CartPendulums-v0:
  <<: *defaults
  n_timesteps: !!float 3e5  # two rods, as TwoLink

sar_gym/SafeFold-v0:  # issue 20: the folding bird; the cost is in info (collisions="cost")
  <<: *defaults
  n_timesteps: !!float 3e5

sar_gym/SafeFold3D-v0:
  <<: *defaults
  n_timesteps: !!float 3e5

sar_gym/SwingUp-v0:  # issue 22: the base's motor alone swings a double pendulum up (the pendubot)
  <<: *defaults
  n_timesteps: !!float 1e6
  gamma: 0.995  # the swing-up pays off seconds after the pumping that earns it
  # std 1: pumping wants full-swing torques (log_std_init -1.5 ended at 0.88 m, 0 at 0.70 m; 300k)
  policy_kwargs: "dict(log_std_init=0.0, ortho_init=True, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

sar_gym/Reorient-v0:  # issue 22: the falling cat, a turn by shape cycles alone
  <<: *defaults
  n_timesteps: !!float 3e5  # its study's; at 1M one residual seed fell from P(improvement) 0.90 to 0.63
  gamma: 0.995
