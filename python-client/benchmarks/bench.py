#!/usr/bin/env python3
"""Throughput and latency through Python, against the in-process Rust batch, in one run.

    .venv/bin/python python-client/benchmarks/bench.py [--seconds 3]

For 1, 64, 1024 and 16384 envs of FeedControl: env-steps/s of ``OsteodrillVectorEnv.step``
(unary and streaming) and of ``osteodrill-server bench`` (the batch stepped in-process, no
wire), and their ratio. Then single-env ``Env.step`` latency against a bare grpcio round trip
(GetServerInfo, trivial work) to the same server: median and p90 over many calls.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time

import gymnasium
import grpc
import numpy as np

import osteodrill
from osteodrill.v1 import osteodrill_pb2 as pb
from osteodrill.v1 import osteodrill_pb2_grpc as pb_grpc

SIZES = (1, 64, 1024, 16384)


def in_process(n: int, seconds: float) -> float:
    out = subprocess.run([str(osteodrill.find_server_binary()), "bench", "--envs", str(n), "--seconds", str(seconds)],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)["env_steps_per_s"]


def through_python(server, n: int, seconds: float, streaming: bool) -> float:
    envs = gymnasium.make_vec("osteodrill/FeedControl-v1", num_envs=n, server=server, streaming=streaming,
                              autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)
    envs.reset(seed=0)
    actions = np.tile(np.array([[-0.2, 0.0]], dtype=np.float32), (n, 1))
    for _ in range(5):
        envs.step(actions)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        envs.step(actions)
        steps += 1
    rate = steps * n / (time.perf_counter() - start)
    envs.close()
    return rate


def latencies(fn, count: int) -> np.ndarray:
    for _ in range(50):
        fn()
    out = np.empty(count)
    for i in range(count):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=3.0, help="time per measurement, s (default 3)")
    p.add_argument("--calls", type=int, default=3000, help="calls per latency measurement (default 3000)")
    args = p.parse_args()

    with osteodrill.Server() as server:
        print("| envs | in-process env-steps/s | Python unary | ratio | Python streaming | ratio |")
        print("|---|---|---|---|---|---|")
        for n in SIZES:
            base = in_process(n, args.seconds)
            unary = through_python(server, n, args.seconds, streaming=False)
            stream = through_python(server, n, args.seconds, streaming=True)
            print(f"| {n} | {base:,.0f} | {unary:,.0f} | {unary / base:.2f} | {stream:,.0f} | {stream / base:.2f} |", flush=True)

        env = gymnasium.make("osteodrill/FeedControl-v1", server=server).unwrapped
        env.reset(seed=0)
        action = np.array([-0.2, 0.0], dtype=np.float32)
        def one_step():
            if any(env.step(action)[2:4]):
                env.reset()

        step = latencies(one_step, args.calls)
        env.close()
        with grpc.insecure_channel(server.address) as channel:
            stub = pb_grpc.OsteodrillStub(channel)
            bare = latencies(lambda: stub.GetServerInfo(pb.GetServerInfoRequest(), timeout=5.0), args.calls)
        print()
        print("| single env | p50 µs | p90 µs |")
        print("|---|---|---|")
        print(f"| bare grpcio round trip (GetServerInfo) | {np.median(bare) * 1e6:.0f} | {np.percentile(bare, 90) * 1e6:.0f} |")
        print(f"| Env.step | {np.median(step) * 1e6:.0f} | {np.percentile(step, 90) * 1e6:.0f} |")
        print(f"| ratio | {np.median(step) / np.median(bare):.2f} | |")


if __name__ == "__main__":
    main()
