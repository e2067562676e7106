#!/usr/bin/env python3
"""Env-steps/s of the standard ways of making a batch of 8 FeedControl envs, in one run.

    .venv/bin/python python-client/benchmarks/bench_clients.py [--envs 8] [--seconds 3]

- ``make_vec``: ``gymnasium.make_vec(id, num_envs=N)``, one session, one RPC per batch step;
- ``SyncVectorEnv``: CleanRL's ``SyncVectorEnv([lambda: gymnasium.make(id)] * N)``, N sessions
  stepped one after another;
- ``make_vec_env``: Stable-Baselines3's ``make_vec_env(id, n_envs=N)`` (a ``DummyVecEnv``), if SB3
  is installed.

Each row also gives how many ``osteodrill-server`` processes the batch started (children of
this process): one per process is the default.
"""

from __future__ import annotations

import argparse
import time

import gymnasium
import numpy as np
import osteodrill  # noqa: F401  (registers the ids)
from osteodrill.core.server import server_processes

ID = "osteodrill/FeedControl-v3"


def rate(step, reset, n: int, seconds: float) -> float:
    reset()
    for _ in range(5):
        step()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        steps += 1
    return steps * n / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    n = args.envs
    rows = []
    actions = np.tile(np.array([[-0.2, 0.0]], dtype=np.float32), (n, 1))

    envs = gymnasium.make_vec(ID, num_envs=n)
    rows.append(("make_vec", rate(lambda: envs.step(actions), lambda: envs.reset(seed=0), n, args.seconds), server_processes()))
    envs.close()

    envs = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(ID) for _ in range(n)])
    rows.append(("SyncVectorEnv", rate(lambda: envs.step(actions), lambda: envs.reset(seed=0), n, args.seconds), server_processes()))
    envs.close()

    try:
        from stable_baselines3.common.env_util import make_vec_env
    except ImportError:
        pass
    else:
        venv = make_vec_env(ID, n_envs=n, seed=0)
        rows.append(("make_vec_env (SB3)", rate(lambda: venv.step(actions), venv.reset, n, args.seconds), server_processes()))
        venv.close()

    base = rows[0][1]
    print(f"| {n} envs | env-steps/s | / make_vec | osteodrill-server processes |")
    print("|---|---|---|---|")
    for name, r, s in rows:
        print(f"| {name} | {r:,.0f} | {r / base:.2f} | {s} |")


if __name__ == "__main__":
    main()
