"""Episodes run on the server (``RunEpisodes``) against the same episodes stepped from Python.

    .venv/bin/python python-client/benchmarks/episodes.py [--episodes 1000] [--rounds 2]

In turns on one server, so that what else the machine does falls on both alike:

- the detector benchmark of the six built-ins (``detectors.benchmark``, 10 variants): the
  server's route against the route before it (the do-nothing hand's steps sent ahead over a
  stream, four jobs side by side);
- ``evaluate`` of the two FeedControl baselines on the default bones: the server's route
  against the baselines stepped from Python.

Each pair is checked to give the same records, and the table gives the wall seconds (best of
the rounds), the env-steps each route simulated per second, and the ratio.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import osteodrill
from osteodrill.eval import baselines, detectors


def _hand_ahead(obs):
    """The hand as the benchmark stepped it before: observation ignored, steps sent ahead."""
    return np.zeros(obs.shape[0], dtype=np.int64)


_hand_ahead.thread_safe = True  # type: ignore[attr-defined]
_hand_ahead.ignores_observation = True  # type: ignore[attr-defined]


class _SteppedConstantFeed(baselines.ConstantFeedBaseline):
    """The baseline stepped from Python (a subclass has no ``server_actor``)."""


class _SteppedForceLimited(baselines.ForceLimitedBaseline):
    pass


def bench_detectors(server, episodes: int, server_route: bool):
    records = {}
    for kind in detectors.BUILTIN:
        # One detector at a time through `benchmark`'s own jobs: the built-in's name runs on
        # the server; the stepped route swaps the policy of the same jobs.
        if server_route:
            b = detectors.benchmark([kind], episodes=episodes, server=server)
        else:
            saved = detectors._continue
            detectors._continue = _hand_ahead
            try:
                b = detectors.benchmark([kind], episodes=episodes, server=server)
            finally:
                detectors._continue = saved
        records[kind] = b.records[kind]
    return records


def evaluate_baselines(server, episodes: int, server_route: bool):
    n = 64
    pols = (
        (baselines.ConstantFeedBaseline(n), baselines.ForceLimitedBaseline(n))
        if server_route
        else (_SteppedConstantFeed(n), _SteppedForceLimited(n))
    )
    seeds = range(10**9, 10**9 + episodes)
    return [osteodrill.evaluate(p, "FeedControl", seeds, num_envs=n, server=server).records for p in pols]


def env_steps(records) -> int:
    if isinstance(records, dict):
        return sum(r["length"] for by in records.values() for recs in by.values() for r in recs)
    return sum(r["length"] for recs in records for r in recs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    rows = []
    with osteodrill.Server() as server:
        for name, fn in (("bench-detectors (6 built-ins)", bench_detectors), ("evaluate constant_feed force_limited", evaluate_baselines)):
            best = {True: float("inf"), False: float("inf")}
            out = {}
            for _ in range(args.rounds):
                for route in (False, True):
                    t = time.perf_counter()
                    out[route] = fn(server, args.episodes, route)
                    best[route] = min(best[route], time.perf_counter() - t)
            assert json.dumps(out[True]) == json.dumps(out[False]), f"{name}: the routes' records differ"
            steps = env_steps(out[True])
            rows.append((name, best[False], best[True], steps))
    print(f"{args.episodes} episodes per policy, best of {args.rounds} rounds in turns; the same records on both routes\n")
    print("| what | stepped s | on the server s | ratio | recorded env-steps | server's env-steps/s |")
    print("|---|---|---|---|---|---|")
    for name, slow, fast, steps in rows:
        print(f"| {name} | {slow:.1f} | {fast:.1f} | {slow / fast:.1f}× | {steps:,} | {steps / fast / 1e6:.2f} M |")


if __name__ == "__main__":
    main()
