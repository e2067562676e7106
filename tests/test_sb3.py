"""The SB3 VecEnv adapter: the VecEnv contract, and a PPO smoke run."""

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
from osteodrill.envs.sb3 import OsteodrillVecEnv  # noqa: E402


def test_vecenv_contract(server):
    env = OsteodrillVecEnv("Breakthrough", num_envs=3, server=server, seed=4)
    env.seed(4)
    obs = env.reset()
    assert obs.shape == (3, 71)
    done_seen = False
    for _ in range(300):
        env.step_async(np.array([1, 0, 0]))
        obs, rewards, dones, infos = env.step_wait()
        assert rewards.dtype == np.float32 and dones.shape == (3,) and len(infos) == 3
        if dones[0]:
            done_seen = True
            info = infos[0]
            assert info["terminal_observation"].shape == (71,)
            assert info["TimeLimit.truncated"] is False and info["false_alarm"] is True
            assert info["episode"]["r"] == pytest.approx(-20.0)
            break
    assert done_seen
    assert env.get_attr("task") == ["Breakthrough"] * 3
    assert env.env_is_wrapped(object) == [False] * 3
    env.close()


def test_seed_then_reset_is_reproducible(server):
    env = OsteodrillVecEnv("FeedControl", num_envs=2, server=server)
    outs = []
    for _ in range(2):
        env.seed(9)
        env.reset()
        for _ in range(20):
            obs, *_ = env.step(np.zeros((2, 2), dtype=np.float32))
        outs.append(obs)
    np.testing.assert_array_equal(outs[0], outs[1])
    env.close()


@pytest.mark.slow
def test_ppo_smoke(server):
    env = OsteodrillVecEnv("FeedControl", num_envs=16, server=server, seed=0)
    model = sb3.PPO("MlpPolicy", env, n_steps=128, batch_size=256, n_epochs=2, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=4096)
    assert model.num_timesteps >= 4096
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (16, 2)
    env.close()
