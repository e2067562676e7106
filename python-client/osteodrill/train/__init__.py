"""Learners (optional extras): Stable-Baselines3 PPO and the learned detectors' training
(:mod:`.sb3`), the supervised detector (:mod:`.supervised`), RLlib (:mod:`.rllib`)."""
