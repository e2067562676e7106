# QR-DQN (sb3-contrib) on Breakthrough, in rl-baselines3-zoo's format (see ppo.yml).
osteodrill_tuned:
  osteodrill/Breakthrough-v5: false

# Untuned: DQN's settings (dqn.yml) with 25 quantiles: the default 200's loss compares 200 x 200
# quantile pairs per sample, beyond the 2-core budget.
osteodrill/Breakthrough-v5:
  n_envs: 16
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'
  normalize: false
  learning_rate: !!float 1e-4
  buffer_size: 200000
  batch_size: 256
  learning_starts: 10000
  gamma: 0.99
  target_update_interval: 10000
  train_freq: 1
  gradient_steps: 1
  exploration_fraction: 0.1
  exploration_final_eps: 0.02
  policy_kwargs: "dict(net_arch=[64, 64], n_quantiles=25)"
