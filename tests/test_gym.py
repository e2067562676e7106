"""Single environments: both env checkers, Python scalars, seeding, rendering."""

import gymnasium
import numpy as np
import osteodrill  # noqa: F401  (registers the ids)
import pytest
from gymnasium.utils.env_checker import check_env

TASKS = ["osteodrill/FeedControl-v3", "osteodrill/Breakthrough-v5"]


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
    env = gymnasium.make("osteodrill/FeedControl-v3", server=server)
    obs, info = env.reset(seed=3)
    assert obs.shape == (22,) and obs.dtype == np.float32
    assert isinstance(info["depth_m"], float) and isinstance(info["injury"], bool) and isinstance(info["layer"], int)
    obs, reward, terminated, truncated, info = env.step(np.array([-0.2, 0.0], dtype=np.float32))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert info["depth_m"] == pytest.approx(-0.5e-3 + 0.002 * 0.01, abs=1e-6)
    env.close()


def test_same_seed_same_episode_and_spaces_from_the_server(server):
    env = gymnasium.make("osteodrill/Breakthrough-v5", server=server)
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
    env = gymnasium.make("osteodrill/FeedControl-v3", server=server, feed_control={"time_limit_s": 0.05}, sensors={"noise_scale": 0.0})
    env.reset(seed=0)
    ends = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(5)]
    assert ends == [False, False, False, False, True]
    assert "noise_scale = 0.0" in env.unwrapped.session.config_toml
    env.close()


def test_render_rgb_array(server):
    env = gymnasium.make("osteodrill/FeedControl-v3", server=server, render_mode="rgb_array")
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


def test_envs_without_a_server_share_one_and_the_last_close_stops_it(one_shared_server):
    from osteodrill.core.server import shared_servers

    a = gymnasium.make("osteodrill/FeedControl-v3")
    b = gymnasium.make_vec("osteodrill/Breakthrough-v5", num_envs=2)
    (server,) = shared_servers()
    assert a.unwrapped.server_address == b.server_address == server.address
    a.close()
    assert server.alive()  # b still uses it
    b.reset(seed=0)
    b.close()
    assert not server.alive() and shared_servers() == []
    # The next env starts a new one; one dropped unclosed gives its use back when collected.
    c = gymnasium.make("osteodrill/FeedControl-v3")
    (again,) = shared_servers()
    assert again is not server
    del c
    import gc

    gc.collect()
    assert not again.alive()


def test_a_dead_shared_server_is_replaced(one_shared_server):
    from osteodrill.core.server import shared_servers

    a = gymnasium.make("osteodrill/FeedControl-v3")
    (server,) = shared_servers()
    server.close()  # as if it had crashed
    b = gymnasium.make("osteodrill/FeedControl-v3")
    assert b.unwrapped.server_address != server.address
    b.reset(seed=0)
    a.close()
    b.close()


def test_a_forked_child_starts_its_own_server_and_leaves_the_parents_alone(one_shared_server):
    import multiprocessing

    parent = gymnasium.make("osteodrill/FeedControl-v3")
    parent.reset(seed=0)

    def child(conn):
        from osteodrill.core.server import shared_servers

        inherited = shared_servers()
        env = gymnasium.make("osteodrill/FeedControl-v3")
        env.reset(seed=0)
        conn.send((len(inherited), env.unwrapped.server_address))
        env.close()
        parent.close()  # the parent's env, copied by the fork: must not close the parent's session

    a, b = multiprocessing.get_context("fork").Pipe()
    p = multiprocessing.get_context("fork").Process(target=child, args=(b,))
    p.start()
    inherited, address = a.recv()
    p.join(30)
    assert p.exitcode == 0 and inherited == 0 and address != parent.unwrapped.server_address
    parent.step(np.zeros(2, dtype=np.float32))  # session and server still the parent's
    parent.close()


def test_unknown_keywords_raise_typeerror_in_pythons_wording(server):
    # TorchRL drops frameskip= only on this wording.
    with pytest.raises(TypeError, match=r"OsteodrillEnv\.__init__\(\) got an unexpected keyword argument 'frameskip'; .*'bone'"):
        gymnasium.make("osteodrill/FeedControl-v3", server=server, frameskip=4)
    with pytest.raises(TypeError, match=r"OsteodrillVectorEnv\.__init__\(\) got an unexpected keyword argument 'frameskip'"):
        gymnasium.make_vec("osteodrill/Breakthrough-v5", num_envs=2, server=server, frameskip=4)


def test_render_modes_as_gymnasium_make_handles_them(server):
    from gymnasium.wrappers import HumanRendering, RenderCollection

    env = gymnasium.make("osteodrill/FeedControl-v3", server=server, render_mode="rgb_array_list")
    assert isinstance(env, RenderCollection)
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    frames = env.render()
    assert len(frames) == 2 and frames[0].shape == (360, 480, 3)
    env.close()
    # "human" becomes rgb_array under Gymnasium's window wrapper (opened only on render).
    env = gymnasium.make("osteodrill/FeedControl-v3", server=server, render_mode="human")
    assert isinstance(env, HumanRendering) and env.unwrapped.render_mode == "rgb_array"
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        osteodrill.OsteodrillEnv(server=server, render_mode="ansi")


def test_max_episode_steps_is_a_time_limit_wrapper_and_the_checker_can_be_disabled(server):
    from gymnasium.wrappers import PassiveEnvChecker

    env = gymnasium.make("osteodrill/FeedControl-v3", server=server, max_episode_steps=7, disable_env_checker=True)
    assert not any(isinstance(w, PassiveEnvChecker) for w in _wrappers(env))
    env.reset(seed=0)
    ends = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(7)]
    assert ends == [False] * 6 + [True]
    env.close()


def _wrappers(env):
    while isinstance(env, gymnasium.Wrapper):
        yield env
        env = env.env
