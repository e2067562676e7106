"""Training: a short PPO run improves on the untrained policy; baselines are reproducible."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from osteodrill import baselines, training  # noqa: E402
from osteodrill.evaluation import evaluate  # noqa: E402

SEEDS = range(training.HELD_OUT_SEED, training.HELD_OUT_SEED + 32)


def test_short_training_improves_the_mean_return(server, tmp_path):
    import gymnasium

    space = gymnasium.make("osteodrill/FeedControl-v0", server=server).unwrapped
    obs_space = space.observation_space
    space.close()
    import torch

    torch.set_num_threads(1)
    env = training.make_env(64, 0, server)
    # Short updates and a larger step size than `train`'s, so that ~40 s shows learning.
    model = training.ppo(env, 0, None, n_steps=64, batch_size=1024, n_epochs=10, learning_rate=1e-3)
    before = evaluate(training.ScaledPolicy(model, obs_space), "FeedControl", SEEDS, num_envs=32, server=server).summary["mean_return"]
    model.learn(total_timesteps=500_000)
    after = evaluate(training.ScaledPolicy(model, obs_space), "FeedControl", SEEDS, num_envs=32, server=server).summary["mean_return"]
    env.close()
    # The untrained policy plunges into the critical structure (about −90 with the overshoot
    # penalty); half a million steps must lift the mean return well above seed noise.
    assert after > before + 20.0, (before, after)


def test_baselines_are_reproducible(server):
    for cls in (baselines.ConstantFeedBaseline, baselines.ForceLimitedBaseline):
        a = evaluate(cls(16), "FeedControl", SEEDS, num_envs=16, server=server)
        b = evaluate(cls(16), "FeedControl", SEEDS, num_envs=16, server=server)
        assert json.dumps(a.records, sort_keys=True) == json.dumps(b.records, sort_keys=True)


def test_scale_observation_maps_bounds_to_unit_box(server):
    env = training.make_env(2, 0, server)
    low, high = env.venv.observation_space.low, env.venv.observation_space.high
    np.testing.assert_allclose(env.scale(low[None])[0], -1.0, atol=1e-6)
    np.testing.assert_allclose(env.scale(high[None])[0], 1.0, atol=1e-6)
    obs = env.reset()
    assert obs.shape == (2, 11) and np.all(np.abs(obs) <= 1.0)
    env.close()
