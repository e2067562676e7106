# A2C (stable-baselines3) on osteodrill's tasks, in rl-baselines3-zoo's format (see ppo.yml).
osteodrill_tuned:
  osteodrill/FeedControl-v3: true
  osteodrill/Breakthrough-v5: false

# Tuned: `python -m osteodrill baselines tune --task FeedControl --algo a2c --trials 16
# --timesteps 1000000` (Optuna's TPE, 16 trials of 1 M env steps, each scored on 200
# validation bones; the best scored 0.735). The untuned entry it replaced, whose rows are
# `zoo-untuned` (they never drill: the policy's feed goes to zero before it meets bone):
# n_steps 8, learning_rate 7e-4, gamma 0.999, ent_coef 0.0, the rest as here. PPO's
# environment and network (ppo.yml).
osteodrill/FeedControl-v3:
  n_envs: 64
  n_timesteps: !!float 3e6
  policy: 'MlpPolicy'
  vec_env_wrapper: osteodrill.train.sb3.ScaleObservation
  normalize: false
  env_kwargs:
    bone:
      site: mixed
  n_steps: 5
  learning_rate: !!float 8.076262869884148e-05
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: !!float 2.7323299475945357e-05
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0)"

# Untuned: SB3's defaults at 64 envs (512 samples per update).
osteodrill/Breakthrough-v5:
  n_envs: 64
  n_timesteps: !!float 2e6
  policy: 'MlpPolicy'
  normalize: false
  n_steps: 8
