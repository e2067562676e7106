"""A vectorised PPO in torch over the native batch: ``train``'s default route (``--backend torch``).

PPO as CleanRL writes it (clipped surrogate, GAE, advantage normalisation per minibatch, Adam,
a global gradient norm of 0.5) with SB3's settings (:func:`config_for`) on one ``gymnasium.make_vec`` batch of many
envs in Gymnasium's same-step autoreset mode: one RPC and one policy forward per batch step
for all envs, and the rollout kept in preallocated tensors. Where SB3 spends its time — a
forward per call of 64 envs, Python per env, small minibatches — this route does one of each
per 1024 envs (the profile: docs/results/training-history.md#where-a-training-runs-time-goes-and-the-routes).

Deterministic: the same seed and the same torch thread count give the same weights, bit for
bit, on one machine (torch's own generator draws the actions and the minibatches; the server's
envs are seeded from the seed).

On FeedControl, PPO trains under a :class:`HeatCap` (the spindle at half speed once the bone
reads 44 °C, ``--heat-cap-c``), and ``main`` then fits the policy's stop head
(:mod:`osteodrill.train.stop_head`, ``--stop-head-episodes``): PPO learns how to feed, a
classifier on the truth when to stop.

The saved model (``model.pt``) holds the weights, the network's shape, the observation
scaling and the stop head if there is one; :func:`load` makes it a policy that :func:`osteodrill.evaluate` and
:func:`osteodrill.benchmark` take (it has ``predict``, as an SB3 model). Requires torch (the
``sb3`` extra brings it).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import pathlib
import time
from typing import Any

import numpy as np
import torch
from torch import nn

from ..core.server import Server
from ..envs.gym import env_id
from ..eval import baselines


@dataclasses.dataclass(frozen=True)
class HeatCap:
    """FeedControl's spindle held at or below ``trigger`` once the bone reads ``from_c``, in the
    rollouts PPO learns from and in the saved policy alike, so that PPO learns what a slowed
    spindle feels like: a policy capped only after training breaks, it stops by what full speed
    feels like. Slower cuts a thicker chip at a lower energy per volume (the size effect,
    docs/model.md), so the same hole heats the bone less. What the cap buys:
    docs/results/training-history.md#necrosis-the-ceiling-and-the-heat-cap."""

    #: Bone temperature from which the cap holds, °C (the observation's ``temperature_c``):
    #: the bone's own 37 °C plus 7, three degrees short of the necrosis threshold's 47.
    from_c: float = 44.0
    #: The trigger's cap, action units in [−1, 1]: 0 is half the master motor's angle,
    #: ω = K1·θmax/2 = 1000 · 0.21 / 2 ≈ 105 rad/s (1000 rpm).
    trigger: float = 0.0

    def apply(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``actions`` (a copy) with the trigger capped on the rows whose bone is hot."""
        a = np.array(actions, np.float32)
        hot = np.asarray(obs)[:, baselines.TEMPERATURE] >= self.from_c
        a[hot, baselines.ACTION_TRIGGER] = np.minimum(a[hot, baselines.ACTION_TRIGGER], self.trigger)
        return a


@dataclasses.dataclass
class PPOConfig:
    """One training run's PPO settings. Defaults are per task (:func:`config_for`)."""

    #: Envs in the one batch; every call steps them all.
    num_envs: int = 1024
    #: Batch steps per update: num_envs × rollout_steps samples per update.
    rollout_steps: int = 16
    #: Passes over each rollout.
    epochs: int = 5
    #: Samples per gradient step.
    minibatch: int = 4096
    #: Adam's step size.
    learning_rate: float = 3e-4
    #: Anneal the step size linearly to 0 over the run (else constant, as SB3's).
    anneal_lr: bool = False
    #: Discount per 10 ms step.
    gamma: float = 0.999
    gae_lambda: float = 0.95
    clip: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    #: The value loss is value_loss_scale · mean((V − R)²), weighed by vf_coef: CleanRL's
    #: ½, or SB3's 1.
    value_loss_scale: float = 1.0
    adam_eps: float = 1e-8
    max_grad_norm: float = 0.5
    #: Hidden layers of the actor and of the critic (separate networks, tanh).
    hidden: tuple[int, ...] = (64, 64)
    #: Initial log standard deviation of the Gaussian actions (Box tasks), in action units.
    log_std_init: float = -1.0
    #: FeedControl: the spindle's cap on a hot bone (:class:`HeatCap`; :func:`config_for`'s
    #: FeedControl default), or None.
    heat_cap: HeatCap | None = None


def config_for(task: str, **overrides) -> PPOConfig:
    """The task's defaults: SB3's PPO settings (those of ``train --backend sb3``) on the
    native batch. FeedControl: gamma 0.999 (the success bonus comes ~500 steps after the
    decisions that decide it) and σ ≈ 0.37 at the start (with σ ≈ 1 the exploring policy
    stops by chance, and its mean never learns to). Breakthrough: gamma 0.99 and 10 passes,
    as SB3's defaults, and an entropy bonus of 0.01 (CleanRL's): without it the untrained
    policy's stops, nearly all false alarms in the first rollouts, can drive the stop's
    probability to near 0 everywhere before a stop past the exit is ever sampled, and the
    policy never learns to stop. The bonus makes that collapse rarer, not impossible.

    SB3's settings rather than CleanRL's variant (3 passes, 1e-3 annealed, a ½ value loss,
    Adam's ε 1e-5): CleanRL's peaks sooner and then wanders, SB3's keeps climbing.

    FeedControl trains under a :class:`HeatCap` (half speed from 44 °C): it takes a few
    necroses off and narrows the spread over seeds.

    The measurements behind each choice: docs/results/training-history.md (the routes,
    the heat cap, and "Breakthrough: the two routes in detail")."""
    base = PPOConfig(heat_cap=HeatCap()) if task == "FeedControl" else PPOConfig(gamma=0.99, epochs=10, ent_coef=0.01)
    return dataclasses.replace(base, **overrides)


def _mlp(inputs: int, hidden: tuple[int, ...], outputs: int, out_gain: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [_init(nn.Linear(inputs, h), np.sqrt(2)), nn.Tanh()]
        inputs = h
    layers.append(_init(nn.Linear(inputs, outputs), out_gain))
    return nn.Sequential(*layers)


def _init(layer: nn.Linear, gain: float) -> nn.Linear:
    # Orthogonal weights, zero biases: SB3's and CleanRL's initialisation.
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """Separate actor and critic MLPs over the scaled observation; a Gaussian with a learned
    state-independent log σ (Box actions) or logits (Discrete)."""

    def __init__(self, obs_dim: int, actions: int, discrete: bool, hidden: tuple[int, ...], log_std_init: float):
        super().__init__()
        self.discrete = discrete
        self.actor = _mlp(obs_dim, hidden, actions, 0.01)
        self.critic = _mlp(obs_dim, hidden, 1, 1.0)
        self.log_std = nn.Parameter(torch.full((actions,), float(log_std_init))) if not discrete else None

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(obs).squeeze(-1)

    def dist(self, obs: torch.Tensor) -> torch.distributions.Distribution:
        out = self.actor(obs)
        if self.discrete:
            return torch.distributions.Categorical(logits=out)
        assert self.log_std is not None
        return torch.distributions.Normal(out, self.log_std.exp().expand_as(out))

    def log_prob(self, d: torch.distributions.Distribution, a: torch.Tensor) -> torch.Tensor:
        lp = d.log_prob(a)
        return lp if self.discrete else lp.sum(-1)

    def entropy(self, d: torch.distributions.Distribution) -> torch.Tensor:
        e = d.entropy()
        return e if self.discrete else e.sum(-1)

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.actor(obs)
        return out.argmax(-1) if self.discrete else out


class Policy:
    """A trained :class:`ActorCritic` over raw observations, acting deterministically:
    ``policy(obs)`` or ``policy.predict(obs)`` (as SB3's) for :func:`osteodrill.evaluate`
    and :func:`osteodrill.benchmark`. Box actions are clipped to the space's [−1, 1].
    ``stop``: FeedControl's :class:`~osteodrill.train.stop_head.StopHead`, which sets the feed
    to stop where it fires (None: the PPO alone); ``heat_cap``: the :class:`HeatCap` it was
    trained under (None: none)."""

    def __init__(
        self, net: ActorCritic, centre: np.ndarray, half: np.ndarray, name: str = "ppo", stop=None, heat_cap: HeatCap | None = None
    ):
        self.net, self.centre, self.half, self.name = net, centre.astype(np.float32), half.astype(np.float32), name
        self.stop, self.heat_cap = stop, heat_cap

    def limit(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Box ``actions`` clipped to [−1, 1] and, with a heat cap, capped on hot bones: what
        the envs get, in training and after."""
        a = np.clip(actions, -1.0, 1.0)
        return a if self.heat_cap is None else self.heat_cap.apply(obs, a)

    def scale(self, obs: np.ndarray) -> np.ndarray:
        return ((np.asarray(obs, np.float32) - self.centre) / self.half).astype(np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            a = self.net.mode(torch.from_numpy(self.scale(obs))).numpy()
        if self.net.discrete:
            return a.astype(np.int64)
        a = self.limit(obs, a)
        return a if self.stop is None else self.stop.apply(obs, a)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        return self(obs), None


def _scaling(space, task: str) -> tuple[np.ndarray, np.ndarray]:
    """FeedControl's observations from their spec bounds to [−1, 1] (fixed, so the saved
    model needs no running statistics); Breakthrough-v5's are of order one already."""
    if task != "FeedControl":
        return np.zeros(space.shape, np.float32), np.ones(space.shape, np.float32)
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    return ((high + low) / 2).astype(np.float32), ((high - low) / 2).astype(np.float32)


@dataclasses.dataclass
class Phases:
    """Where a run's wall time went, s."""

    env_s: float = 0.0
    policy_s: float = 0.0
    update_s: float = 0.0
    curve_s: float = 0.0
    #: FeedControl's stop head: its episodes and fit (:mod:`osteodrill.train.stop_head`).
    stop_head_s: float = 0.0

    def table(self, total_s: float) -> str:
        rows = [
            ("env steps (RPC, server)", self.env_s),
            ("policy forward and sampling", self.policy_s),
            ("PPO updates", self.update_s),
            *([("stop head (episodes and fit)", self.stop_head_s)] if self.stop_head_s else []),
            ("held-out curve", self.curve_s),
        ]
        other = total_s - sum(s for _, s in rows)
        return "\n".join(f"  {name:<30} {s:8.1f} s  {s / total_s:6.1%}" for name, s in [*rows, ("other (bookkeeping)", other)])


def train(
    task: str,
    timesteps: int,
    seed: int = 0,
    server: Server | None = None,
    config: PPOConfig | None = None,
    curve=None,
    progress: bool = True,
    torch_threads: int | None = None,
    **tables,
) -> dict[str, Any]:
    """Trains PPO on ``task`` for at least ``timesteps`` environment steps (whole updates);
    returns the :class:`Policy`, the network, the phases, the steps and the wall time.
    ``tables``: the training envs' configuration (FeedControl trains on ``bone.site =
    "mixed"`` by default, a site preset per episode). ``curve``: a
    :class:`~osteodrill.train.curves.Curve` to add held-out points to."""
    import gymnasium

    from ..core.progress import bar as progress_bar

    cfg = config or config_for(task)
    # torch on one thread while the server steps, torch_threads in the updates (default: the
    # caller's count), and the caller's count again afterwards.
    caller_threads = torch.get_num_threads()
    update_threads = torch_threads or caller_threads
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    if task == "FeedControl":
        tables.setdefault("bone", {}).setdefault("site", "mixed")
    envs = gymnasium.make_vec(
        env_id(task),
        num_envs=cfg.num_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP,
        server=server,
        **tables,
    )
    torch.set_num_threads(1)
    try:
        obs_space, act_space = envs.single_observation_space, envs.single_action_space
        discrete = isinstance(act_space, gymnasium.spaces.Discrete)
        centre, half = _scaling(obs_space, task)
        obs_dim = int(np.prod(obs_space.shape))
        n_act = int(act_space.n) if discrete else int(np.prod(act_space.shape))
        net = ActorCritic(obs_dim, n_act, discrete, tuple(cfg.hidden), cfg.log_std_init)
        policy = Policy(net, centre, half, heat_cap=cfg.heat_cap)
        # foreach (Adam here, the norm clip in _update): one kernel per step for all the
        # tensors, not a loop over them (CPU's default); the same weights, bit for bit, in
        # less update time (benchmarks/training_kernels.py).
        opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps, foreach=True)
        T, N = cfg.rollout_steps, cfg.num_envs
        updates = -(-timesteps // (T * N))
        buf_obs = torch.zeros((T, N, obs_dim))
        buf_act = torch.zeros((T, N) if discrete else (T, N, n_act), dtype=torch.int64 if discrete else torch.float32)
        buf_logp, buf_rew, buf_done, buf_val = (torch.zeros((T, N)) for _ in range(4))
        phases = Phases()
        o, _ = envs.reset(seed=seed)
        obs = torch.from_numpy(policy.scale(o))
        steps = 0
        start = time.monotonic()
        bar = progress_bar(updates * T * N, "train", "step") if progress else None
        for update in range(updates):
            for g in opt.param_groups:
                g["lr"] = cfg.learning_rate * (1.0 - update / updates if cfg.anneal_lr else 1.0)
            for t in range(T):
                t0 = time.monotonic()
                with torch.no_grad():
                    d = net.dist(obs)
                    if discrete:
                        # Categorical.sample takes no generator: by inverse CDF from ours.
                        u = torch.rand((N, 1), generator=gen)
                        a = (d.probs.cumsum(-1) < u).sum(-1).clamp_max(n_act - 1)
                    else:
                        a = torch.normal(d.mean, d.stddev, generator=gen)
                    buf_logp[t] = net.log_prob(d, a)
                    buf_val[t] = net.value(obs)
                buf_obs[t], buf_act[t] = obs, a
                # o: the raw observation obs scales (the heat cap reads its temperature).
                act = a.numpy() if discrete else policy.limit(o, a.numpy())
                t1 = time.monotonic()
                o, r, term, trunc, info = envs.step(act)
                t2 = time.monotonic()
                r = r.astype(np.float32)
                ended = np.flatnonzero(trunc & ~term)
                if ended.size:
                    # A truncated episode is bootstrapped from its final observation's value
                    # (a terminated one is not): SB3's treatment of TimeLimit.truncated.
                    final = np.stack(info["final_obs"][ended])
                    with torch.no_grad():
                        r[ended] += cfg.gamma * net.value(torch.from_numpy(policy.scale(final))).numpy()
                buf_rew[t] = torch.from_numpy(r)
                buf_done[t] = torch.from_numpy((term | trunc).astype(np.float32))
                obs = torch.from_numpy(policy.scale(o))
                phases.env_s += t2 - t1
                phases.policy_s += (t1 - t0) + (time.monotonic() - t2)
            steps += T * N
            t3 = time.monotonic()
            with _threads(update_threads):
                _update(net, opt, cfg, gen, obs, buf_obs, buf_act, buf_logp, buf_rew, buf_done, buf_val)
            phases.update_s += time.monotonic() - t3
            if bar is not None:
                bar.update(T * N)
            if curve is not None and (curve.due(steps) or update == updates - 1):
                t4 = time.monotonic()
                curve.point(lambda: policy, steps)
                phases.curve_s += time.monotonic() - t4
        if bar is not None:
            bar.close()
        wall = time.monotonic() - start
    finally:
        envs.close()
        torch.set_num_threads(caller_threads)
    return {
        "policy": policy,
        "net": net,
        "config": cfg,
        "phases": phases,
        "timesteps": steps,
        "wall_s": wall - phases.curve_s,
        "total_s": wall,
    }


def gae(rew: torch.Tensor, done: torch.Tensor, val: torch.Tensor, next_val: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """Generalised advantage estimates (Schulman et al. 2016) of a (T, N) rollout:
    δ_t = r_t + γ·V_{t+1}·(1 − d_t) − V_t, A_t = δ_t + γλ·(1 − d_t)·A_{t+1}. ``done[t]``: the
    episode ended at step t, so step t + 1 is a new episode's (same-step autoreset);
    ``next_val``: the value of the observation after the last step."""
    T = rew.shape[0]
    adv = torch.zeros_like(rew)
    last = torch.zeros_like(next_val)
    for t in reversed(range(T)):
        nonterminal = 1.0 - done[t]
        nv = next_val if t == T - 1 else val[t + 1]
        delta = rew[t] + gamma * nv * nonterminal - val[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    return adv


@contextlib.contextmanager
def _threads(n: int):
    """torch on ``n`` intra-op threads for a block, then one again. The rollout and the
    update take turns, so the update may use every core; during the rollout the server
    needs them, and an idle torch pool would keep spinning on them."""
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(1)


def _update(net, opt, cfg: PPOConfig, gen, last_obs, obs, act, logp, rew, done, val, foreach: bool = True) -> None:
    """GAE over the rollout, then ``cfg.epochs`` passes of clipped-surrogate minibatches.
    ``foreach``: the gradient norm's clip in one kernel for all the tensors (the same
    result, bit for bit; False: the loop, for ``benchmarks/training_kernels.py`` and the tests)."""
    T, N = rew.shape
    with torch.no_grad():
        adv = gae(rew, done, val, net.value(last_obs), cfg.gamma, cfg.gae_lambda)
        ret = adv + val
    b_obs, b_act, b_logp = obs.reshape(T * N, -1), act.reshape((T * N,) + act.shape[2:]), logp.reshape(-1)
    b_adv, b_ret = adv.reshape(-1), ret.reshape(-1)
    n = T * N
    mb = min(cfg.minibatch, n)
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        for s in range(0, n - mb + 1, mb):
            idx = perm[s : s + mb]
            mb_obs = b_obs[idx]
            d = net.dist(mb_obs)
            new_logp = net.log_prob(d, b_act[idx])
            ratio = (new_logp - b_logp[idx]).exp()
            a = b_adv[idx]
            a = (a - a.mean()) / (a.std() + 1e-8)
            pg = torch.max(-a * ratio, -a * ratio.clamp(1 - cfg.clip, 1 + cfg.clip)).mean()
            v_loss = cfg.value_loss_scale * ((net.value(mb_obs) - b_ret[idx]) ** 2).mean()
            loss = pg + cfg.vf_coef * v_loss - cfg.ent_coef * net.entropy(d).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm, foreach=foreach)
            opt.step()


def save(result: dict[str, Any], path: str | pathlib.Path, task: str) -> None:
    """``model.pt``: the weights, the network's shape, the observation scaling and the task."""
    p, cfg = result["policy"], result["config"]
    torch.save(
        {
            "task": task,
            "state_dict": result["net"].state_dict(),
            "obs_dim": int(p.centre.size),
            "actions": int(result["net"].actor[-1].out_features),
            "discrete": p.net.discrete,
            "hidden": list(cfg.hidden),
            "centre": p.centre,
            "half": p.half,
            "stop_head": None if p.stop is None else p.stop.state(),
            "heat_cap": None if p.heat_cap is None else dataclasses.asdict(p.heat_cap),
        },
        path,
    )


def load(path: str | pathlib.Path, name: str = "ppo") -> Policy:
    """A :class:`Policy` from a ``model.pt`` that :func:`save` wrote."""
    m = torch.load(path, weights_only=False)
    net = ActorCritic(m["obs_dim"], m["actions"], m["discrete"], tuple(m["hidden"]), 0.0)
    net.load_state_dict(m["state_dict"])
    net.eval()
    stop = None
    if m.get("stop_head") is not None:
        from .stop_head import StopHead

        stop = StopHead.from_state(m["stop_head"])
    # A model.pt from before the heat cap has no "heat_cap": trained without one.
    cap = m.get("heat_cap")
    return Policy(net, np.asarray(m["centre"]), np.asarray(m["half"]), name, stop, None if cap is None else HeatCap(**cap))


def fit_stop_head(
    result: dict[str, Any], curve, server: Server, seed: int, episodes: int, threads: int, progress: bool = True
) -> dict[str, Any]:
    """Fits the run's :class:`~osteodrill.train.stop_head.StopHead` on its policy (the best
    PPO weights) and puts it on the policy; its time counts as training time, and the curve
    gets a last point with the head. Returns the head's report and time."""
    from . import stop_head

    t = time.monotonic()
    head, report = stop_head.fit(result["policy"], server, seed, episodes, progress=progress, fit_threads=lambda: _threads(threads))
    result["policy"].stop = head
    took = time.monotonic() - t
    result["phases"].stop_head_s = took
    print(
        f"stop head: threshold {head.threshold}, resume rule {'on' if head.resume else 'off'}, hold rule {'on' if head.hold else 'off'}, "
        f"validation success {report['validation_success']:.3f}",
        flush=True,
    )
    result["wall_s"] += took
    result["total_s"] += took
    curve.point(lambda: result["policy"], result["timesteps"])
    return {**report, "fit_s": took}


def main(args) -> int:
    """``train --backend torch``: trains, saves ``model.pt``, writes the held-out curve
    (``curve.csv``, ``curve.png``, ``run.json``) and the evaluation table."""
    import json

    from .curves import Curve
    from .report import report

    task = args.task
    out = pathlib.Path(args.out or ("out/train" if task == "FeedControl" else "out/train-breakthrough"))
    out.mkdir(parents=True, exist_ok=True)
    cfg = config_for(task, num_envs=args.num_envs)
    if getattr(args, "heat_cap_c", None) is not None:
        cfg = dataclasses.replace(cfg, heat_cap=HeatCap(args.heat_cap_c) if args.heat_cap_c > 0 else None)
    torch.set_num_threads(1)
    best: dict[str, Any] = {}

    def keep(policy: Policy) -> None:
        best["state"] = copy.deepcopy(policy.net.state_dict())

    progress = not getattr(args, "quiet", None)  # --quiet: no progress on stderr (a CI log)
    with Server(threads=args.threads) as server:
        curve = Curve(task, server, every_steps=max(1, args.timesteps // args.curve_points), episodes=args.curve_episodes, on_best=keep)
        result = train(task, args.timesteps, args.seed, server, cfg, curve=curve, torch_threads=args.torch_threads, progress=progress)
        save(result, out / "model_last.pt", task)
        if "state" in best:
            # The run's model is its best point on the validation bones (the table's are others).
            result["net"].load_state_dict(best["state"])
        head: dict[str, Any] | None = None
        if getattr(args, "stop_head_episodes", 0):
            head = fit_stop_head(result, curve, server, args.seed, args.stop_head_episodes, args.torch_threads, progress)
        save(result, out / "model.pt", task)
        label = getattr(args, "label", None) or f"torch PPO, {cfg.num_envs} envs, seed {args.seed}"
        run = {
            "label": label,
            "task": task,
            "backend": "torch",
            "seed": args.seed,
            "timesteps": result["timesteps"],
            "wall_s": result["wall_s"],
            "threads": {"server": args.threads, "torch_update": args.torch_threads},
            "config": dataclasses.asdict(cfg),
            "phases_s": dataclasses.asdict(result["phases"]),
            "model": {"best_validation_point": curve.best, "last": "model_last.pt"},
            "stop_head": head,
        }
        (out / "run.json").write_text(json.dumps(run, indent=2))
        curve.write(out, label)
        print(
            f"trained {result['timesteps']} steps in {result['wall_s']:.0f} s of training "
            f"({result['timesteps'] / result['wall_s']:,.0f} steps/s; the held-out curve took {result['phases'].curve_s:.0f} s more); "
            f"model at {out / 'model.pt'} ({curve.said_best('model_last.pt')})\nwhere the time went:\n{result['phases'].table(result['total_s'])}"
        )
        if args.eval_episodes:
            report(task, result["policy"], result, out, server, args.eval_episodes, getattr(args, "detector", None) or [], progress)
    return 0
