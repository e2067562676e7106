"""Native vector environments: shapes, dtypes, autoreset modes, info masks, seeding."""

import gymnasium
import numpy as np
import osteodrill
import pytest
from gymnasium.vector import AutoresetMode


def test_make_vec_is_native_with_spaces_from_the_spec(server):
    envs = gymnasium.make_vec("osteodrill/Breakthrough-v5", num_envs=8, server=server)
    assert isinstance(envs.unwrapped, osteodrill.OsteodrillVectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert envs.single_observation_space.shape == (71,)
    assert envs.observation_space.shape == (8, 71)
    assert envs.single_action_space == gymnasium.spaces.Discrete(2)
    obs, info = envs.reset(seed=5)
    assert obs.shape == (8, 71) and obs.dtype == np.float32
    obs, reward, term, trunc, info = envs.step(np.zeros(8, dtype=np.int64))
    assert reward.shape == (8,) and reward.dtype == np.float32
    assert term.dtype == bool and trunc.dtype == bool
    assert info["depth_m"].shape == (8,) and info["_depth_m"].all()
    assert info["layer"].dtype == np.uint8 and info["injury"].dtype == bool
    assert envs.observation_space.contains(obs)
    envs.close()


def test_reset_seeds_int_and_list_agree(server):
    envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=3, server=server)
    a, _ = envs.reset(seed=40)
    act = np.tile([[0.0, 0.0]], (3, 1)).astype(np.float32)
    sa = [envs.step(act)[0] for _ in range(30)]
    b, _ = envs.reset(seed=[40, 41, 42])
    sb = [envs.step(act)[0] for _ in range(30)]
    np.testing.assert_array_equal(np.stack(sa), np.stack(sb))
    c, _ = envs.reset(seed=[40, 41, 99])
    assert not np.array_equal(envs.step(act)[0][2], sa[0][2])
    envs.close()


def test_same_step_final_obs_and_reset_mask(server):
    envs = gymnasium.make_vec("osteodrill/Breakthrough-v5", num_envs=2, server=server, autoreset_mode=AutoresetMode.SAME_STEP)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    envs.reset(seed=0)
    for _ in range(500):
        obs, reward, term, trunc, info = envs.step(np.array([1, 0]))
        if term[0]:
            break
    assert term[0] and not term[1]
    assert info["_final_obs"].tolist() == [True, False]
    assert info["final_obs"][0].shape == (71,)
    assert info["final_info"]["false_alarm"].tolist()[0] is True and info["final_info"]["_false_alarm"].tolist() == [True, False]
    # The new episode starts at the start position (the window's depth column, over 0.1 m).
    assert obs[0, 4:50:5] * 0.1 == pytest.approx(-0.5e-3, abs=1e-5)
    before = obs[1].copy()
    obs, _ = envs.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs[1], before)
    envs.close()


def test_next_step_autoreset_returns_the_first_observation(server):
    envs = gymnasium.make_vec("osteodrill/Breakthrough-v5", num_envs=1, server=server)
    envs.reset(seed=2)
    for _ in range(500):
        _, _, term, _, _ = envs.step(np.array([1]))
        if term[0]:
            break
    obs, reward, term, trunc, _ = envs.step(np.array([1]))
    assert reward[0] == 0.0 and not term[0] and not trunc[0]
    assert obs[0, 4:50:5] * 0.1 == pytest.approx(-0.5e-3, abs=1e-5)
    envs.close()


def test_streaming_equals_unary(server):
    def run(streaming):
        envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=4, server=server, streaming=streaming)
        envs.reset(seed=8)
        out = [envs.step(np.full((4, 2), -0.2, dtype=np.float32))[0] for _ in range(40)]
        envs.close()
        return np.stack(out)

    np.testing.assert_array_equal(run(False), run(True))


def test_max_episode_steps_sets_the_servers_time_limit(server):
    envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2, server=server, max_episode_steps=7)
    envs.reset(seed=0)
    truncs = [envs.step(np.zeros((2, 2), dtype=np.float32))[3].all() for _ in range(7)]
    assert truncs == [False] * 6 + [True]
    envs.close()


def test_vector_env_has_gymnasiums_vector_attributes(server):
    sync = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make("osteodrill/FeedControl-v3", server=server) for _ in range(2)])
    envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2, server=server, autoreset_mode="SameStep", disable_env_checker=True)
    # SyncVectorEnv's own sub-env machinery (the env functions, the envs, copying, observation
    # mode) has no counterpart in one session; everything else must be there.
    public = {a for a in dir(sync) if not a.startswith("_")} - {"env_fns", "envs", "copy", "observation_mode"}
    assert sorted(public - set(dir(envs))) == []
    assert envs.autoreset_mode == envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert envs.num_envs == 2 and envs.spec.id == "osteodrill/FeedControl-v3" and envs.render_mode is None
    assert isinstance(envs.np_random, np.random.Generator)
    assert envs.get_attr("num_envs") == (2, 2)
    assert envs.call("render") == (None, None)
    envs.set_attr("note", ["a", "a"])
    assert envs.get_attr("note") == ("a", "a")
    with pytest.raises(ValueError, match="equal"):
        envs.set_attr("note", ["a", "b"])
    with pytest.raises(ValueError, match="2 envs"):
        envs.set_attr("note", ["a"])
    sync.close()
    envs.close()
