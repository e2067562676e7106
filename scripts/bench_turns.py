#!/usr/bin/env python3
"""Two server builds' in-process batch, measured in turns on one machine.

    python3 scripts/bench_turns.py OLD_BINARY NEW_BINARY [--rounds 5] [--seconds 2]

For FeedControl and Breakthrough at 1, 64, 1024 and 16384 envs on every core, and 1024 envs
on one thread: ``osteodrill-server bench`` of the old binary, then of the new, ``--rounds``
times over; each figure is the median of its rounds (a shared 2-core VM drifts by ±30 % from
one minute to the next, so only figures taken in turns compare). Then each build's
two-thread efficiency at 1024 envs, rate(2 threads) / (2 × rate(1 thread)), and the same
against two one-thread processes side by side (the cores' own limit).

Build the old binary from a worktree, e.g.::

    git worktree add /tmp/old <commit>
    (cd /tmp/old && CARGO_TARGET_DIR=/tmp/old-target cargo build --release --locked -p osteodrill-server)
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess

TASKS = ("FeedControl", "Breakthrough")
# (envs, threads); threads None: every core.
CONFIGS = ((1, None), (64, None), (1024, None), (16384, None), (1024, 1))


def rate(binary: str, task: str, envs: int, threads: int | None, seconds: float) -> float:
    cmd = [binary, "bench", "--task", task, "--envs", str(envs), "--seconds", str(seconds)]
    if threads is not None:
        cmd += ["--threads", str(threads)]
    return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)["env_steps_per_s"]


def two_processes(binary: str, task: str, seconds: float) -> float:
    """Two one-thread processes of 1024 envs side by side: their summed rate."""
    cmd = [binary, "bench", "--task", task, "--envs", "1024", "--threads", "1", "--seconds", str(seconds)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    return sum(json.loads(p.communicate()[0])["env_steps_per_s"] for p in procs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--rounds", type=int, default=5, help="rounds in turns; each figure is their median (default 5)")
    p.add_argument("--seconds", type=float, default=2.0, help="seconds per measurement (default 2)")
    args = p.parse_args()
    builds = {"old": args.old, "new": args.new}
    runs: dict[tuple, list[float]] = {}
    for _ in range(args.rounds):
        for task in TASKS:
            for envs, threads in CONFIGS:
                for name, binary in builds.items():
                    runs.setdefault((name, task, envs, threads), []).append(rate(binary, task, envs, threads, args.seconds))
            for name, binary in builds.items():
                runs.setdefault((name, task, "2proc"), []).append(two_processes(binary, task, args.seconds))
    med = {k: statistics.median(v) for k, v in runs.items()}
    print(f"Medians of {args.rounds} rounds in turns, env-steps/s.\n")
    print("| task | envs | threads | old | new | new / old |")
    print("|---|---|---|---|---|---|")
    for task in TASKS:
        for envs, threads in CONFIGS:
            old, new = med[("old", task, envs, threads)], med[("new", task, envs, threads)]
            print(f"| {task} | {envs} | {threads or 'all'} | {old:,.0f} | {new:,.0f} | {new / old:.2f} |")
    print("\n| task | build | 1024 envs, 2 threads / (2 × 1 thread) | 2 threads / two 1-thread processes |")
    print("|---|---|---|---|")
    for task in TASKS:
        for name in builds:
            two, one, pp = med[(name, task, 1024, None)], med[(name, task, 1024, 1)], med[(name, task, "2proc")]
            print(f"| {task} | {name} | {two / (2 * one):.2f} | {two / pp:.2f} |")


if __name__ == "__main__":
    main()
