# A2C (stable-baselines3) on osteodrill's tasks, in rl-baselines3-zoo's format (see ppo.yml).
osteodrill_tuned:
  osteodrill/FeedControl-v3: false
  osteodrill/Breakthrough-v5: false

# Untuned: PPO's environment and network (ppo.yml), A2C's own update at SB3's learning rate.
osteodrill/FeedControl-v3:
  n_envs: 64
  n_timesteps: !!float 3e6
  policy: 'MlpPolicy'
  vec_env_wrapper: osteodrill.train.sb3.ScaleObservation
  normalize: false
  env_kwargs:
    bone:
      site: mixed
  n_steps: 8
  learning_rate: !!float 7e-4
  gamma: 0.999
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"

# Untuned: SB3's defaults at 64 envs (512 samples per update).
osteodrill/Breakthrough-v5:
  n_envs: 64
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  normalize: false
  n_steps: 8
