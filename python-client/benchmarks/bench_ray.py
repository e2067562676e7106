#!/usr/bin/env python3
"""The overhead of distributed evaluation, in one run: env-steps/s of ``osteodrill.evaluate``
on this machine, then with ``ray=True`` on a 1-node and on a 2-node local Ray cluster
(``ray.cluster_utils.Cluster``, every process on 127.0.0.1), the same seeds each time.

    .venv/bin/python python-client/benchmarks/bench_ray.py [--episodes 512] [--num-envs 64]

A machine of 2 cores cannot show a speed-up: the nodes share the cores, so the figures are
what sharding, pickling the policy, Ray's scheduling and a server per node cost. Prints one
table and one JSON line; checks that every run's records are equal bit for bit.
"""

from __future__ import annotations

import argparse
import json
import os
import time

# One machine: loopback only (../../../shared/design/TOOLCHAIN.md), read by Ray at import.
for key, value in {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"}.items():
    os.environ.setdefault(key, value)

import osteodrill  # noqa: E402
import ray  # noqa: E402
from osteodrill.eval import baselines  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402


def timed(episodes: int, num_envs: int, use_ray: bool) -> tuple[float, list]:
    seeds = range(1_000_000_000, 1_000_000_000 + episodes)
    start = time.perf_counter()
    ev = osteodrill.evaluate(baselines.ForceLimitedBaseline(num_envs), "FeedControl", seeds, num_envs=num_envs, ray=use_ray)
    wall = time.perf_counter() - start
    return sum(r["length"] for r in ev.records) / wall, ev.records


def on_cluster(cpus_per_node: list[int], episodes: int, num_envs: int) -> tuple[float, list]:
    c = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": cpus_per_node[0], "node_ip_address": "127.0.0.1", "include_dashboard": False},
        enable_token_auth=False,
    )
    for cpus in cpus_per_node[1:]:
        c.add_node(num_cpus=cpus, node_ip_address="127.0.0.1")
    ray.init(address=c.address, _node_ip_address="127.0.0.1")
    try:
        osteodrill.cluster.start_node_servers()  # started before the clock, as a long run amortises them
        return timed(episodes, num_envs, True)
    finally:
        ray.shutdown()
        c.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=512, help="FeedControl bones (default: 512)")
    parser.add_argument("--num-envs", type=int, default=64, help="envs per batch, and seeds per shard (default: 64)")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    rows = {
        "local (no Ray)": timed(args.episodes, args.num_envs, False),
        f"Ray, 1 node × {cores} CPUs": on_cluster([cores], args.episodes, args.num_envs),
        f"Ray, 2 nodes × {max(1, cores // 2)} CPU": on_cluster([max(1, cores // 2)] * 2, args.episodes, args.num_envs),
    }
    (base, records), *_ = rows.values()
    same = all(r == records or json.dumps(r, sort_keys=True) == json.dumps(records, sort_keys=True) for _, r in rows.values())
    print(f"FeedControl, {args.episodes} bones, batches of {args.num_envs}, {cores} cores; records equal in every run: {same}")
    print(f"{'run':<26} {'env-steps/s':>12} {'× local':>8}")
    for name, (rate, _) in rows.items():
        print(f"{name:<26} {rate:>12,.0f} {rate / base:>8.2f}")
    print(
        json.dumps(
            {name: rate for name, (rate, _) in rows.items()} | {"episodes": args.episodes, "num_envs": args.num_envs, "records_equal": same}
        )
    )


if __name__ == "__main__":
    main()
