# TQC (sb3-contrib) on FeedControl, in rl-baselines3-zoo's format (see ppo.yml).
osteodrill_tuned:
  osteodrill/FeedControl-v3: false

# Untuned: SAC's settings (sac.yml) with TQC's default critics (5 nets of 25 quantiles).
osteodrill/FeedControl-v3:
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  vec_env_wrapper: osteodrill.train.sb3.ScaleObservation
  normalize: false
  env_kwargs:
    bone:
      site: mixed
  learning_rate: !!float 3e-4
  buffer_size: 500000
  batch_size: 256
  learning_starts: 10000
  gamma: 0.999
  tau: 0.005
  train_freq: 1
  gradient_steps: 2
  # PPO's network (ppo.yml): 22 features need no more, and the gradient steps are most of
  # the run's time (a 256-256 net's cost several times as much).
  policy_kwargs: "dict(net_arch=[64, 64])"
