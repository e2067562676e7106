"""Snapshots measured: bytes and time per env of get_state and set_state, and what
``resilient=True`` costs a SB3-style stepping loop at the default snapshot interval.

    .venv/bin/python python-client/benchmarks/snapshot.py [--rounds 3] [--seconds 3]

The two stepping loops (plain and resilient) run in turns on one server, so that what else
the machine does falls on both alike; the overhead is the ratio of their medians.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import osteodrill
from osteodrill.envs.resilient import SNAPSHOT_EVERY


def per_env(server, task: str, n: int, repeats: int = 5) -> dict:
    env = osteodrill.OsteodrillVectorEnv(task, num_envs=n, server=server, seed=1)
    env.reset(seed=1)
    act = np.zeros((n, 2), np.float32) if task == "FeedControl" else np.zeros(n, np.float32)
    for _ in range(50):
        env.step(act)
    snap, load = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        state = env.get_state()
        snap.append(time.perf_counter() - t)
        t = time.perf_counter()
        env.set_state(state)
        load.append(time.perf_counter() - t)
    env.close()
    return {
        "task": task,
        "envs": n,
        "bytes_per_env": len(state) / n,
        "snapshot_us_per_env": 1e6 * min(snap) / n,
        "restore_us_per_env": 1e6 * min(load) / n,
    }


def steps_per_s(resilient: bool, seconds: float, n: int = 64) -> float:
    from osteodrill.envs.sb3 import OsteodrillVecEnv

    env = OsteodrillVecEnv("FeedControl", num_envs=n, seed=0, resilient=resilient)
    env.reset()
    act = np.zeros((n, 2), np.float32)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step_async(act)
        env.step_wait()
        steps += 1
    rate = steps * n / (time.perf_counter() - start)
    env.close()
    return rate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seconds", type=float, default=3.0)
    args = p.parse_args()
    with osteodrill.Server() as server:
        print("| task | envs | bytes per env | snapshot, µs per env | restore, µs per env |")
        print("|---|---|---|---|---|")
        for task in ("FeedControl", "Breakthrough"):
            for n in (64, 1024):
                r = per_env(server, task, n)
                print(f"| {task} | {n} | {r['bytes_per_env']:.0f} | {r['snapshot_us_per_env']:.1f} | {r['restore_us_per_env']:.1f} |")
        plain, resilient = [], []
        for _ in range(args.rounds):
            plain.append(steps_per_s(False, args.seconds))
            resilient.append(steps_per_s(True, args.seconds))
    p50, r50 = statistics.median(plain), statistics.median(resilient)
    print(
        f"\nSB3 VecEnv, FeedControl, 64 envs, {args.rounds} rounds in turns: plain {p50:,.0f} env-steps/s, "
        f"resilient (a snapshot every {SNAPSHOT_EVERY} steps) {r50:,.0f}: overhead {100 * (1 - r50 / p50):.1f} %"
    )


if __name__ == "__main__":
    main()
