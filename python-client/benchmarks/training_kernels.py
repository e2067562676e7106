#!/usr/bin/env python3
"""What each bit-identical change to the training routes bought, measured in one run.

    .venv/bin/python python-client/benchmarks/training_kernels.py [--rounds 3] [--model out/train/model.pt]

- **PPO update** (``vector_ppo._update``, FeedControl's settings: a 1024 × 16 rollout, 5 passes
  of 4096-sample minibatches, torch on 2 threads): Adam and the gradient-norm clip per tensor
  (CPU's default) against ``foreach`` (one kernel for all the tensors, the route's).
- **Classifier fit** (``supervised.fit_classifier``): ``train-detector``'s 64×64 MLP on
  4096-row minibatches (its default since they replaced 512-row ones) and the stop head's
  128×128 on 1024-row ones, per tensor against ``foreach``, and on 1 against 2 torch threads.
- **Stop head validation** (with ``--model``, a FeedControl ``model.pt`` that has a stop head,
  as ``train`` writes): its thresholds × 500 validation bones one after another against
  side by side (``stop_head._side_by_side``, the route's).

The kernels run on random inputs of the routes' shapes (their time does not depend on the
values). Each pair is timed in turns (A, B, A, B, …: a shared machine's speed drifts), the
medians and their ratio printed; each pair's results are checked equal, bit for bit.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from osteodrill.train import stop_head, supervised, vector_ppo


def timed(fn) -> tuple[float, object]:
    t = time.monotonic()
    out = fn()
    return time.monotonic() - t, out


def in_turns(a, b, rounds: int) -> tuple[float, float, bool]:
    """Medians of ``a()`` and ``b()`` timed in turns, and whether their results are equal."""
    ta, tb, same = [], [], True
    for _ in range(rounds):
        sa, ra = timed(a)
        sb, rb = timed(b)
        ta.append(sa)
        tb.append(sb)
        same &= equal(ra, rb)
    return statistics.median(ta), statistics.median(tb), same


def equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return a == b


def ppo_update(foreach: bool, updates: int) -> dict:
    cfg = vector_ppo.config_for("FeedControl")
    T, N, obs_dim, n_act = cfg.rollout_steps, cfg.num_envs, 22, 2
    torch.manual_seed(0)
    net = vector_ppo.ActorCritic(obs_dim, n_act, False, cfg.hidden, cfg.log_std_init)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps, foreach=foreach)
    g = torch.Generator().manual_seed(0)
    obs = torch.randn((T, N, obs_dim), generator=g)
    act = torch.randn((T, N, n_act), generator=g)
    logp, rew, val = (torch.randn((T, N), generator=g) for _ in range(3))
    done = (torch.rand((T, N), generator=g) < 0.01).float()
    last = torch.randn((N, obs_dim), generator=g)
    gen = torch.Generator().manual_seed(1)
    with vector_ppo._threads(2):
        for _ in range(updates):
            vector_ppo._update(net, opt, cfg, gen, last, obs, act, logp, rew, done, val, foreach=foreach)
    return net.state_dict()


def classifier_fit(hidden: tuple[int, ...], activation: str, batch: int, samples: int, foreach: bool, threads: int) -> dict:
    g = torch.Generator().manual_seed(0)
    x = torch.randn((samples, 71 if activation == "relu" else 22), generator=g)
    y = (torch.rand(samples, generator=g) < 0.3).float()
    torch.manual_seed(0)
    net = supervised.classifier(x.shape[1], hidden, activation)
    gen = torch.Generator().manual_seed(0)
    torch.set_num_threads(threads)
    try:
        supervised.fit_classifier(net, x, y, torch.nn.BCEWithLogitsLoss(), gen, 2, batch, 1e-3, foreach=foreach)
    finally:
        torch.set_num_threads(1)
    return net.state_dict()


def head_validation(model: str, side_by_side: bool) -> list:
    from osteodrill.core.server import Server

    policy = vector_ppo.load(model)
    head = policy.stop
    if head is None:
        raise SystemExit(f"--model {model}: has no stop head (FeedControl's torch route writes one)")
    policy.stop = None
    seeds = list(range(stop_head.STOP_VALIDATION_SEED, stop_head.STOP_VALIDATION_SEED + 500))
    with Server(threads=2) as server:
        return stop_head.validate(policy, head, stop_head.THRESHOLDS, seeds, server, side_by_side)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3, help="turns per pair; the medians are compared (default: 3)")
    p.add_argument("--updates", type=int, default=10, help="PPO updates per timing (default: 10)")
    p.add_argument("--model", help="a FeedControl model.pt with a stop head: also times its validation (each threshold × 500 bones)")
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []

    def pair(what: str, a: str, b: str, fa, fb, rounds: int = args.rounds) -> None:
        sa, sb, same = in_turns(fa, fb, rounds)
        rows.append((what, a, sa, b, sb, same))
        print(f"{what}: {a} {sa:.2f} s, {b} {sb:.2f} s, ratio {sb / sa:.2f}, same result: {same}", flush=True)

    pair(
        f"PPO update ×{args.updates}",
        "per tensor",
        "foreach",
        lambda: ppo_update(False, args.updates),
        lambda: ppo_update(True, args.updates),
    )
    det = ((64, 64), "relu", 4096, 200_000)
    head = ((128, 128), "tanh", 1024, 400_000)
    pair(
        "train-detector fit, 2 passes",
        "per tensor",
        "foreach",
        lambda: classifier_fit(*det, foreach=False, threads=1),
        lambda: classifier_fit(*det, foreach=True, threads=1),
    )
    pair(
        "train-detector fit, 2 passes",
        "1 thread",
        "2 threads",
        lambda: classifier_fit(*det, True, 1),
        lambda: classifier_fit(*det, True, 2),
    )
    pair("stop head fit, 2 passes", "1 thread", "2 threads", lambda: classifier_fit(*head, True, 1), lambda: classifier_fit(*head, True, 2))
    if args.model:
        pair(
            "stop head validation (5 × 500 bones)",
            "one after another",
            "side by side",
            lambda: head_validation(args.model, False),
            lambda: head_validation(args.model, True),
            rounds=1,
        )
    print("\n| what | A | A s | B | B s | B / A | same result |\n|---|---|---|---|---|---|---|")
    for what, a, sa, b, sb, same in rows:
        print(f"| {what} | {a} | {sa:.2f} | {b} | {sb:.2f} | {sb / sa:.2f} | {'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
