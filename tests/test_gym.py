"""Single environments: both env checkers, Python scalars, seeding, rendering."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import osteodrill  # noqa: F401  (registers the ids)

TASKS = ["osteodrill/FeedControl-v1", "osteodrill/Breakthrough-v1"]


@pytest.mark.parametrize("env_id", TASKS)
def test_gymnasium_check_env(env_id, server):
    env = gymnasium.make(env_id, server=server)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", TASKS)
def test_sb3_check_env(env_id, server):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gymnasium.make(env_id, server=server)
    sb3_checker.check_env(env.unwrapped, warn=True)
    env.close()


def test_step_returns_python_scalars_and_ground_truth(server):
    env = gymnasium.make("osteodrill/FeedControl-v1", server=server)
    obs, info = env.reset(seed=3)
    assert obs.shape == (22,) and obs.dtype == np.float32
    assert isinstance(info["depth_m"], float) and isinstance(info["injury"], bool) and isinstance(info["layer"], int)
    obs, reward, terminated, truncated, info = env.step(np.array([-0.2, 0.0], dtype=np.float32))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert info["depth_m"] == pytest.approx(-0.5e-3 + 0.002 * 0.01, abs=1e-6)
    env.close()


def test_same_seed_same_episode_and_spaces_from_the_server(server):
    env = gymnasium.make("osteodrill/Breakthrough-v1", server=server)
    assert env.observation_space.shape == (71,)
    assert env.action_space == gymnasium.spaces.Discrete(2)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=11)
        trace = [obs]
        for _ in range(50):
            trace.append(env.step(0)[0])
        runs.append(np.stack(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    obs_other, _ = env.reset(seed=12)
    env.close()


def test_configuration_as_keyword_arguments(server):
    env = gymnasium.make("osteodrill/FeedControl-v1", server=server, feed_control={"time_limit_s": 0.05}, sensors={"noise_scale": 0.0})
    env.reset(seed=0)
    ends = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(5)]
    assert ends == [False, False, False, False, True]
    assert "noise_scale = 0.0" in env.unwrapped.session.config_toml
    env.close()


def test_render_rgb_array(server):
    env = gymnasium.make("osteodrill/FeedControl-v1", server=server, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(300):
        env.step(np.array([0.2, 0.0], dtype=np.float32))
    frame = env.render()
    assert frame.shape == (360, 480, 3) and frame.dtype == np.uint8
    # The drill (grey) and the thrust trace (blue) are on it; the bone met so far is painted.
    assert (frame == (90, 90, 100)).all(axis=-1).any()
    assert (frame == (30, 90, 200)).all(axis=-1).any()
    assert (frame == (235, 225, 200)).all(axis=-1).any()
    env.close()


def test_embedded_default_starts_and_stops_its_own_server():
    env = gymnasium.make("osteodrill/FeedControl-v1")
    backend = env.unwrapped._backend
    own = backend.own_server
    assert own is not None and own.alive()
    env.reset(seed=0)
    env.close()
    assert not own.alive()
