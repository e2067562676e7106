# RecurrentPPO (sb3-contrib; the zoo's algo name `ppo_lstm`, osteodrill's `recurrentppo`) on
# Breakthrough, in rl-baselines3-zoo's format (see ppo.yml).
osteodrill_tuned:
  osteodrill/Breakthrough-v5: false

# Untuned: PPO's rollout (ppo.yml) with an LSTM of 64 over a 64-64 MLP; half PPO's budget
# (an LSTM update costs several times an MLP's on 2 cores).
osteodrill/Breakthrough-v5:
  n_envs: 64
  n_timesteps: !!float 1e6
  policy: 'MlpLstmPolicy'
  normalize: false
  n_steps: 256
  batch_size: 4096
  n_epochs: 5
  policy_kwargs: "dict(net_arch=[64, 64], lstm_hidden_size=64)"
