"""PPO in the style of CleanRL's ppo_continuous_action.py, on osteodrill's native vector env.

    python examples/cleanrl_ppo.py --total-timesteps 500000 --num-envs 64

One file, no RL library: the batch of envs is one server session (`gymnasium.make_vec`, one
RPC per batch step), the agent a small torch actor–critic, GAE advantages and the clipped
objective. Needs torch (`pip install "osteodrill[sb3]"`).
"""

from __future__ import annotations

import argparse
import time

import gymnasium
import numpy as np
import osteodrill  # noqa: F401  (registers the ids)
import torch
from torch import nn


def layer(n_in, n_out, std=np.sqrt(2)):
    lin = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.zeros_(lin.bias)
    return lin


class Agent(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.critic = nn.Sequential(layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, 1, 1.0))
        self.actor = nn.Sequential(layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, act_dim, 0.01))
        self.logstd = nn.Parameter(torch.zeros(act_dim))

    def value(self, x):
        return self.critic(x).squeeze(-1)

    def act(self, x, action=None):
        dist = torch.distributions.Normal(self.actor(x), self.logstd.exp())
        if action is None:
            action = dist.sample()
        return action, dist.log_prob(action).sum(-1), dist.entropy().sum(-1), self.value(x)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-id", default="osteodrill/FeedControl-v3")
    p.add_argument("--total-timesteps", type=int, default=500_000)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--num-steps", type=int, default=64, help="steps per env per rollout")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--update-epochs", type=int, default=4)
    p.add_argument("--num-minibatches", type=int, default=4)
    p.add_argument("--clip-coef", type=float, default=0.2)
    args = p.parse_args(argv)

    torch.manual_seed(args.seed)
    torch.set_num_threads(1)  # the server needs the cores
    envs = gymnasium.make_vec(args.env_id, num_envs=args.num_envs)
    # Observations have physical units; the spec's bounds scale them to [-1, 1].
    low, high = envs.single_observation_space.low, envs.single_observation_space.high
    centre, half = (high + low) / 2, (high - low) / 2
    scale = lambda o: torch.as_tensor((o - centre) / half, dtype=torch.float32)  # noqa: E731
    obs_dim, act_dim = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    act_low, act_high = envs.single_action_space.low, envs.single_action_space.high
    agent = Agent(obs_dim, act_dim)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    n, t = args.num_envs, args.num_steps
    obs_buf, act_buf = torch.zeros(t, n, obs_dim), torch.zeros(t, n, act_dim)
    logp_buf, rew_buf, done_buf, val_buf = (torch.zeros(t, n) for _ in range(4))
    next_obs, _ = envs.reset(seed=args.seed)
    next_obs, next_done = scale(next_obs), torch.zeros(n)
    returns_now, finished, start = np.zeros(n), [], time.monotonic()
    updates = max(1, args.total_timesteps // (n * t))
    for update in range(updates):
        for step in range(t):
            obs_buf[step], done_buf[step] = next_obs, next_done
            with torch.no_grad():
                action, logp, _, value = agent.act(next_obs)
            act_buf[step], logp_buf[step], val_buf[step] = action, logp, value
            o, r, term, trunc, _ = envs.step(np.clip(action.numpy(), act_low, act_high))
            returns_now += r
            for i in np.flatnonzero(term | trunc):
                finished.append(returns_now[i])
                returns_now[i] = 0.0
            rew_buf[step] = torch.as_tensor(r, dtype=torch.float32)
            next_obs, next_done = scale(o), torch.as_tensor(term | trunc, dtype=torch.float32)
        # GAE. With next-step autoreset the step after an episode's end is the reset (reward 0):
        # the done flag cuts the bootstrap there, as in CleanRL.
        with torch.no_grad():
            next_value = agent.value(next_obs)
            adv = torch.zeros(t, n)
            last = torch.zeros(n)
            for s in reversed(range(t)):
                nonterminal = 1.0 - (next_done if s == t - 1 else done_buf[s + 1])
                nv = next_value if s == t - 1 else val_buf[s + 1]
                delta = rew_buf[s] + args.gamma * nv * nonterminal - val_buf[s]
                adv[s] = last = delta + args.gamma * args.gae_lambda * nonterminal * last
            ret = adv + val_buf
        b_obs, b_act, b_logp = obs_buf.reshape(-1, obs_dim), act_buf.reshape(-1, act_dim), logp_buf.reshape(-1)
        b_adv, b_ret = adv.reshape(-1), ret.reshape(-1)
        size = n * t
        mb = size // args.num_minibatches
        for _ in range(args.update_epochs):
            for idx in torch.randperm(size).split(mb):
                _, logp, entropy, value = agent.act(b_obs[idx], b_act[idx])
                ratio = (logp - b_logp[idx]).exp()
                a = (b_adv[idx] - b_adv[idx].mean()) / (b_adv[idx].std() + 1e-8)
                pg = torch.max(-a * ratio, -a * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)).mean()
                loss = pg + 0.5 * ((value - b_ret[idx]) ** 2).mean() - 0.0 * entropy.mean()
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                optimizer.step()
        if update % 10 == 0 or update == updates - 1:
            steps, recent = (update + 1) * size, finished[-100:]
            returns = f"mean return of the last {len(recent)} episodes {np.mean(recent):.2f}" if recent else "no episode ended yet"
            print(
                f"update {update + 1}/{updates}: {steps} steps, {returns}, {steps / (time.monotonic() - start):.0f} steps/s, "
                f"loss {loss.item():.3f}"
            )
    envs.close()
    return {"episodes": len(finished), "mean_return": float(np.mean(finished[-100:])) if finished else float("nan")}


if __name__ == "__main__":
    main()
