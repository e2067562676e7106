#!/usr/bin/env python3
"""Throughput and latency through Python, against the in-process Rust batch, in one run.

    .venv/bin/python python-client/benchmarks/bench.py [--seconds 3] [--async-only]

For 1, 64, 1024 and 16384 envs of FeedControl: env-steps/s of ``OsteodrillVectorEnv.step``
(unary and streaming) and of ``osteodrill-server bench`` (the batch stepped in-process, no
wire), and their ratio. Then single-env ``Env.step`` latency against a bare grpcio round trip
(GetServerInfo, trivial work) to the same server: median and p90 over many calls.

Asynchronous mode (``batch_size``, EnvPool's send/recv): env-steps/s of a recv → send loop
with every group in flight, for 1024 envs in groups of 1024/2, 1024/4 and 1024/8, against
the same in-process figure (measured once more, beside them).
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


ASYNC_ENVS = 1024
ASYNC_GROUPS = (2, 4, 8)


def pipelined(server, n: int, batch_size: int, seconds: float) -> float:
    """Env-steps/s of ``recv`` → ``send`` with every group in flight (the same action as ``through_python``)."""
    envs = gymnasium.make_vec("osteodrill/FeedControl-v1", num_envs=n, batch_size=batch_size, server=server,
                              autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)
    envs.reset(seed=0)
    actions = np.tile(np.array([[-0.2, 0.0]], dtype=np.float32), (batch_size, 1))
    envs.send(np.tile(actions, (n // batch_size, 1)))

    def loop(until: float) -> int:
        done = 0
        while time.perf_counter() < until:
            env_id = envs.recv()[4]["env_id"]
            envs.send(actions, env_id)
            done += batch_size
        return done

    loop(time.perf_counter() + 0.5)
    start = time.perf_counter()
    steps = loop(start + seconds)
    rate = steps / (time.perf_counter() - start)
    envs.close()
    return rate


def async_section(server, seconds: float) -> None:
    print(f"| {ASYNC_ENVS} envs, async | in-process env-steps/s | Python (batch_size) | ratio |")
    print("|---|---|---|---|")
    base = in_process(ASYNC_ENVS, seconds)
    sync = through_python(server, ASYNC_ENVS, seconds, streaming=False)
    print(f"| synchronous step | {base:,.0f} | {sync:,.0f} | {sync / base:.2f} |", flush=True)
    for groups in ASYNC_GROUPS:
        k = ASYNC_ENVS // groups
        rate = pipelined(server, ASYNC_ENVS, k, seconds)
        print(f"| batch_size {k} ({groups} groups) | {base:,.0f} | {rate:,.0f} | {rate / base:.2f} |", flush=True)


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
    p.add_argument("--async-only", action="store_true", help="only the asynchronous-mode section")
    args = p.parse_args()

    if args.async_only:
        with osteodrill.Server() as server:
            async_section(server, args.seconds)
        return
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
        print()
        async_section(server, args.seconds)


if __name__ == "__main__":
    main()
