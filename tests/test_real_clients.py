"""Real client libraries, used as their own documentation uses them: TorchRL, Stable-Baselines3,
Gymnasium's vector envs, a CleanRL-style loop and RLlib's checker. Each test asserts that the
envs it makes without ``server=`` share one embedded server per process (``one_shared_server``).
A test is skipped only when its library is not installed; ``.ci/run`` installs them all."""

import os

import gymnasium
import numpy as np
import osteodrill  # noqa: F401  (registers the ids)
import pytest
from gymnasium.vector import AutoresetMode

TASKS = ["osteodrill/FeedControl-v3", "osteodrill/Breakthrough-v5"]
# 5 decisions of 10 ms: rollouts of a dozen steps cross an episode's end.
SHORT = {"FeedControl": {"feed_control": {"time_limit_s": 0.05}}, "Breakthrough": {"breakthrough": {"time_limit_s": 0.05}}}


def short(env_id):
    return SHORT[env_id.split("/")[1].split("-")[0]]


def torchrl_envs():
    return pytest.importorskip("torchrl.envs", reason="TorchRL is not installed (pip install torchrl)")


# --- TorchRL ------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", TASKS)
def test_torchrl_gym_env(env_id, one_shared_server):
    envs = torchrl_envs()
    from torchrl.envs.utils import check_env_specs

    # GymEnv passes frameskip= and drops it on Python's own TypeError wording.
    env = envs.GymEnv(env_id)
    check_env_specs(env)
    td = env.rollout(20, break_when_any_done=False)
    assert td.batch_size == (20,) and td["next", "reward"].shape == (20, 1)
    one_shared_server()
    env.close()


@pytest.mark.parametrize("env_id", TASKS)
def test_torchrl_gym_wrapper_single_and_vector(env_id, one_shared_server):
    envs = torchrl_envs()
    from torchrl.envs.utils import check_env_specs

    single = envs.GymWrapper(gymnasium.make(env_id))
    check_env_specs(single)
    single.rollout(10)
    # TorchRL takes a vector env in same-step (or disabled) autoreset mode, and reads the
    # terminal observation from Gymnasium's final_obs.
    vec = envs.GymWrapper(gymnasium.make_vec(env_id, num_envs=4, autoreset_mode=AutoresetMode.SAME_STEP, **short(env_id)))
    check_env_specs(vec)
    td = vec.rollout(12, break_when_any_done=False)
    assert td.batch_size == (4, 12)
    assert td["next", "truncated"][:, 4].all() and not td["next", "truncated"][:, 3].any()
    # The step that ended carries the terminal observation; the next step starts from the reset one.
    assert not np.array_equal(td["next", "observation"][:, 4].numpy(), td["observation"][:, 5].numpy())
    np.testing.assert_array_equal(td["next", "observation"][:, 3].numpy(), td["observation"][:, 4].numpy())
    assert one_shared_server() is not None
    single.close()
    vec.close()


def test_torchrl_gym_env_with_worker_processes(one_shared_server):
    envs = torchrl_envs()
    from torchrl.envs.utils import check_env_specs

    # num_envs= makes TorchRL run an AsyncVectorEnv: each worker process has its own server.
    # The workers are spawned: "osteodrill:" makes gymnasium.make import the package in each.
    env = envs.GymEnv("osteodrill:osteodrill/FeedControl-v3", num_envs=2)
    check_env_specs(env)
    assert env.rollout(8).batch_size == (2, 8)
    addresses = env._env.get_attr("server_address")
    assert len(set(addresses)) == 2
    one_shared_server()
    env.close()


# --- Stable-Baselines3 --------------------------------------------------------------------


def test_sb3_make_vec_env_check_env_and_learn(one_shared_server):
    pytest.importorskip("stable_baselines3", reason="Stable-Baselines3 is not installed (pip install osteodrill[sb3])")
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env
    from stable_baselines3.common.env_util import make_vec_env

    check_env(gymnasium.make("osteodrill/Breakthrough-v5").unwrapped)
    venv = make_vec_env("osteodrill/FeedControl-v3", n_envs=4, seed=0)
    assert len(set(venv.get_attr("server_address"))) == 1
    one_shared_server()
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps >= 256
    venv.close()


# --- Gymnasium's own vector envs ----------------------------------------------------------


def rollout(envs, steps, seed):
    """Every output of ``steps`` steps with a fixed action sequence."""
    rng = np.random.default_rng(seed)
    out = [envs.reset(seed=seed)]
    for _ in range(steps):
        out.append(envs.step(envs.action_space.sample() * 0 + rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)))
    return out


def assert_same_rollouts(a, b):
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x[:-1], y[:-1], strict=True):
            np.testing.assert_array_equal(u, v)
        # The same info keys, each with its mask; final_obs and final_info where an episode ended.
        ia, ib = x[-1], y[-1]
        assert set(ia) == set(ib)
        if "final_obs" in ia:
            assert isinstance(ia["final_info"], dict) and isinstance(ib["final_info"], dict)
            np.testing.assert_array_equal(ia["_final_obs"], ib["_final_obs"])
            for i in np.flatnonzero(ia["_final_obs"]):
                np.testing.assert_array_equal(ia["final_obs"][i], ib["final_obs"][i])
            np.testing.assert_array_equal(ia["final_info"]["depth_m"], ib["final_info"]["depth_m"])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_sync_vector_env_over_make_equals_make_vec(mode, one_shared_server):
    from gymnasium.utils.env_checker import check_env

    env_id, n = "osteodrill/FeedControl-v3", 3
    check_env(gymnasium.make(env_id, **short(env_id)).unwrapped, skip_render_check=True)
    sync = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(env_id, **short(env_id)) for _ in range(n)], autoreset_mode=mode)
    native = gymnasium.make_vec(env_id, num_envs=n, autoreset_mode=mode, **short(env_id))
    assert sync.single_observation_space == native.single_observation_space
    assert sync.observation_space == native.observation_space and sync.action_space == native.action_space
    assert_same_rollouts(rollout(sync, 12, seed=5), rollout(native, 12, seed=5))
    assert len(set(sync.get_attr("server_address"))) == 1
    one_shared_server()
    sync.close()
    native.close()


def test_async_vector_env_workers_each_have_their_own_server(one_shared_server):
    env_id = "osteodrill/FeedControl-v3"
    parent = gymnasium.make(env_id)  # started before the fork: a forked worker must not use it
    parent.reset(seed=0)
    envs = gymnasium.vector.AsyncVectorEnv([lambda: gymnasium.make(env_id, **short(env_id)) for _ in range(2)], context="fork")
    addresses = envs.get_attr("server_address")
    assert len(set(addresses)) == 2 and parent.unwrapped.server_address not in addresses
    native = gymnasium.make_vec(env_id, num_envs=2, **short(env_id))
    assert_same_rollouts(rollout(envs, 8, seed=1), rollout(native, 8, seed=1))
    one_shared_server()
    envs.close()
    native.close()
    parent.step(parent.action_space.sample())  # the parent's server outlived the workers
    parent.close()


# --- CleanRL ------------------------------------------------------------------------------


def test_cleanrl_style_ppo_loop(one_shared_server):
    torch = pytest.importorskip("torch", reason="torch is not installed (pip install osteodrill[sb3])")
    from torch import nn

    env_id, num_envs, num_steps = "osteodrill/FeedControl-v3", 4, 16

    # As cleanrl/ppo_continuous_action.py makes its envs.
    def make_env():
        def thunk():
            env = gymnasium.make(env_id, **short(env_id))
            env = gymnasium.wrappers.FlattenObservation(env)
            env = gymnasium.wrappers.RecordEpisodeStatistics(env)
            env = gymnasium.wrappers.ClipAction(env)
            env = gymnasium.wrappers.NormalizeObservation(env)
            env = gymnasium.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10), env.observation_space)
            env = gymnasium.wrappers.NormalizeReward(env, gamma=0.99)
            return gymnasium.wrappers.TransformReward(env, lambda r: float(np.clip(r, -10, 10)))

        return thunk

    envs = gymnasium.vector.SyncVectorEnv([make_env() for _ in range(num_envs)])
    obs_dim, act_dim = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    torch.manual_seed(0)
    actor = nn.Sequential(nn.Linear(obs_dim, 32), nn.Tanh(), nn.Linear(32, act_dim))
    critic = nn.Sequential(nn.Linear(obs_dim, 32), nn.Tanh(), nn.Linear(32, 1))
    logstd = nn.Parameter(torch.zeros(act_dim))
    optimizer = torch.optim.Adam([*actor.parameters(), *critic.parameters(), logstd], lr=3e-4)
    next_obs, _ = envs.reset(seed=1)
    episodes = 0
    for _ in range(2):
        obs_b, act_b, logp_b, rew_b = [], [], [], []
        for _ in range(num_steps):
            o = torch.as_tensor(next_obs, dtype=torch.float32)
            with torch.no_grad():
                dist = torch.distributions.Normal(actor(o), logstd.exp())
                a = dist.sample()
            next_obs, reward, terminations, truncations, infos = envs.step(a.numpy())
            obs_b.append(o), act_b.append(a), logp_b.append(dist.log_prob(a).sum(-1)), rew_b.append(torch.as_tensor(reward))
            if "episode" in infos:
                episodes += int(infos["_episode"].sum())
                assert (infos["episode"]["l"][infos["_episode"]] == 5).all()
        obs_t, act_t, old_logp = torch.stack(obs_b), torch.stack(act_b), torch.stack(logp_b)
        returns = torch.stack(rew_b).flip(0).cumsum(0).flip(0).float()
        adv = returns - critic(obs_t).squeeze(-1).detach()
        ratio = (torch.distributions.Normal(actor(obs_t), logstd.exp()).log_prob(act_t).sum(-1) - old_logp).exp()
        loss = -(torch.min(ratio * adv, ratio.clamp(0.8, 1.2) * adv)).mean() + ((critic(obs_t).squeeze(-1) - returns) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    # 32 steps of 4 envs; an episode is 5 steps and SyncVectorEnv's next-step autoreset
    # spends one more on the reset: episodes end at steps 5, 11, 17, 23, 29 (5 each).
    assert episodes == num_envs * ((2 * num_steps + 1) // 6)
    one_shared_server()
    envs.close()


# --- RLlib --------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", TASKS)
@pytest.mark.parametrize("mode", ["vector_entry_point", "sync"])
def test_rllib_env_runner_samples(env_id, mode, one_shared_server):
    # RLlib 2.61 has no single-agent check_env: its env runner is the check. It builds the
    # envs with gymnasium.make_vec in the configured vectorize mode, as PPO's runners do.
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no traffic off the loopback
    pytest.importorskip("ray.rllib", reason="RLlib is not installed (pip install 'ray[rllib]')")
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    config = (
        PPOConfig()
        .environment(env_id, env_config=short(env_id))
        .env_runners(num_env_runners=0, num_envs_per_env_runner=3, gym_env_vectorize_mode=mode)
    )
    runner = SingleAgentEnvRunner(config=config)
    episodes = runner.sample(num_timesteps=40, random_actions=False)
    # 3 envs × 14 steps: each env ends an episode of 5 steps twice (next-step autoreset).
    done = [e for e in episodes if e.is_done]
    assert len(done) == 6 and all(len(e) == 5 for e in done)
    one_shared_server()
    runner.stop()
