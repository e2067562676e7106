#!/usr/bin/env python3
"""Throughput and latency through Python, against the in-process Rust batch, in one run.

    .venv/bin/python python-client/benchmarks/bench.py [--seconds 3] [--rounds 3] [--crossover] [--transport-only] [--async-only] [--baseline-server BINARY]

For 1, 64, 1024 and 16384 envs of FeedControl: env-steps/s of ``OsteodrillVectorEnv.step``
(gRPC unary and streaming, and the shared-memory data plane) and of ``osteodrill-server
bench`` (the batch stepped in-process, no wire), and their ratio. Then single-env
``Env.step`` latency over each plane against a bare grpcio round trip (GetServerInfo,
trivial work) to the same server: median and p90 over many calls taken in turns.

Then the transports (a section of its own): the same latencies over a Unix-domain socket and
TCP loopback, measured in turns on two servers, and env-steps/s of 64 and 1024 envs over
each. ``--crossover``: p50 of a ``VectorEnv.step`` of 1…512 envs stepped inline on the I/O
thread against on the simulation pool (``serve --inline-step-work``), where the server's
``INLINE_STEP_WORK`` comes from.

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
import numpy as np
import osteodrill
from osteodrill.v1 import osteodrill_pb2 as pb
from osteodrill.v1 import osteodrill_pb2_grpc as pb_grpc

SIZES = (1, 64, 1024, 16384)


def in_process(n: int, seconds: float) -> float:
    out = subprocess.run(
        [str(osteodrill.find_server_binary()), "bench", "--envs", str(n), "--seconds", str(seconds)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out)["env_steps_per_s"]


def through_python(server, n: int, seconds: float, streaming: bool, data_plane: str = "grpc") -> float:
    envs = gymnasium.make_vec(
        "osteodrill/FeedControl-v3",
        num_envs=n,
        server=server,
        streaming=streaming,
        autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP,
        data_plane=data_plane,
    )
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


def pipelined(server, n: int, batch_size: int, seconds: float, data_plane: str = "grpc") -> float:
    """Env-steps/s of ``recv`` → ``send`` with every group in flight (the same action as ``through_python``)."""
    envs = gymnasium.make_vec(
        "osteodrill/FeedControl-v3",
        num_envs=n,
        batch_size=batch_size,
        server=server,
        autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP,
        data_plane=data_plane,
    )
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
    print(f"| {ASYNC_ENVS} envs, async | in-process env-steps/s | Python gRPC (batch_size) | ratio | Python shared memory | ratio |")
    print("|---|---|---|---|---|---|")
    base = in_process(ASYNC_ENVS, seconds)
    sync = through_python(server, ASYNC_ENVS, seconds, streaming=False)
    shm = through_python(server, ASYNC_ENVS, seconds, streaming=False, data_plane="shared_memory")
    print(f"| synchronous step | {base:,.0f} | {sync:,.0f} | {sync / base:.2f} | {shm:,.0f} | {shm / base:.2f} |", flush=True)
    for groups in ASYNC_GROUPS:
        k = ASYNC_ENVS // groups
        rate = pipelined(server, ASYNC_ENVS, k, seconds)
        rate_shm = pipelined(server, ASYNC_ENVS, k, seconds, data_plane="shared_memory")
        print(
            f"| batch_size {k} ({groups} groups) | {base:,.0f} | {rate:,.0f} | {rate / base:.2f} | {rate_shm:,.0f} | {rate_shm / base:.2f} |",
            flush=True,
        )


def latencies(fn, count: int) -> np.ndarray:
    for _ in range(50):
        fn()
    out = np.empty(count)
    for i in range(count):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return out


# ---------------------------------------------------------------- transports, inline steps

TRANSPORTS = ("uds", "tcp")


def in_turns(fns: dict, count: int, rounds: int = 6) -> dict:
    """Latencies (s) of each of ``fns``, ``count`` calls each, taken in turns of
    ``count // rounds`` calls, so that a busy machine's load falls on all of them alike."""
    out = {k: [] for k in fns}
    for fn in fns.values():
        for _ in range(50):
            fn()
    for _ in range(rounds):
        for k, fn in fns.items():
            out[k].append(latencies(fn, max(1, count // rounds)))
    return {k: np.concatenate(v) for k, v in out.items()}


def single_env_calls(server, data_plane: str = "grpc"):
    """(an ``Env.step`` that resets at episode end, a bare GetServerInfo round trip, closer)."""
    env = gymnasium.make("osteodrill/FeedControl-v3", server=server, data_plane=data_plane).unwrapped
    env.reset(seed=0)
    action = np.array([-0.2, 0.0], dtype=np.float32)

    def one_step():
        if any(env.step(action)[2:4]):
            env.reset()

    channel = osteodrill.grpc_channel(server.address)
    stub = pb_grpc.OsteodrillStub(channel)
    bare = lambda: stub.GetServerInfo(pb.GetServerInfoRequest(), timeout=5.0)  # noqa: E731
    return one_step, bare, lambda: (env.close(), channel.close())


def transport_latency(calls: int, baseline: str | None = None) -> dict:
    """Per transport: (Env.step latencies, bare round-trip latencies), in turns on both servers
    (and on ``baseline``, another server binary on TCP, if given)."""
    servers = {t: osteodrill.Server(transport=t) for t in TRANSPORTS}
    if baseline:
        servers["baseline (tcp)"] = osteodrill.Server(binary=baseline, transport="tcp")
    try:
        made = {t: single_env_calls(s) for t, s in servers.items()}
        fns = {(t, kind): made[t][i] for t in servers for i, kind in enumerate(("step", "bare"))}
        got = in_turns(fns, calls)
        for t in servers:
            made[t][2]()
        return {t: (got[(t, "step")], got[(t, "bare")]) for t in servers}
    finally:
        for s in servers.values():
            s.close()


def transport_throughput(seconds: float, sizes=(64, 1024), rounds: int = 6) -> dict:
    """env-steps/s of a unary ``VectorEnv.step`` of each size over each transport, stepped in
    turns (``rounds`` bursts each) on two servers, as :func:`in_turns` times latencies."""
    servers = {t: osteodrill.Server(transport=t) for t in TRANSPORTS}
    try:
        runs = {}
        for t, server in servers.items():
            for n in sizes:
                envs = gymnasium.make_vec(
                    "osteodrill/FeedControl-v3",
                    num_envs=n,
                    server=server,
                    autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP,
                    data_plane="grpc",
                )
                envs.reset(seed=0)
                runs[(t, n)] = (envs, np.tile(np.array([[-0.2, 0.0]], dtype=np.float32), (n, 1)))
        done = {k: [0, 0.0] for k in runs}
        for _ in range(rounds):
            for k, (envs, actions) in runs.items():
                for _ in range(3):
                    envs.step(actions)
                start = time.perf_counter()
                while time.perf_counter() - start < seconds / rounds:
                    envs.step(actions)
                    done[k][0] += 1
                done[k][1] += time.perf_counter() - start
        for envs, _ in runs.values():
            envs.close()
        return {(t, n): steps * n / secs for (t, n), (steps, secs) in done.items()}
    finally:
        for s in servers.values():
            s.close()


def crossover(calls: int, sizes=(1, 4, 16, 64, 128, 256, 512)) -> dict:
    """p50 (s) of a ``VectorEnv.step`` of n envs, inline (every step on the I/O thread) and
    pooled (every step on the simulation pool), in turns on two servers."""
    servers = {
        "inline": osteodrill.Server(extra_args=["--inline-step-work", "65536"]),
        "pooled": osteodrill.Server(extra_args=["--inline-step-work", "0"]),
    }
    out = {}
    try:
        for n in sizes:
            envs, fns = [], {}
            for k, server in servers.items():
                e = gymnasium.make_vec(
                    "osteodrill/FeedControl-v3",
                    num_envs=n,
                    server=server,
                    autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP,
                    data_plane="grpc",
                )
                e.reset(seed=0)
                actions = np.tile(np.array([[-0.2, 0.0]], dtype=np.float32), (n, 1))
                fns[k] = lambda e=e, a=actions: e.step(a)
                envs.append(e)
            got = in_turns(fns, calls)
            out[n] = {k: float(np.median(v)) for k, v in got.items()}
            for e in envs:
                e.close()
    finally:
        for s in servers.values():
            s.close()
    return out


def transport_section(args) -> None:
    lat = transport_latency(args.calls, args.baseline_server)
    print()
    print("| transport | bare round trip p50 µs | p90 µs | Env.step p50 µs | p90 µs | step / bare (p50) |")
    print("|---|---|---|---|---|---|")
    for t, (step, bare) in lat.items():
        print(
            f"| {t} | {np.median(bare) * 1e6:.0f} | {np.percentile(bare, 90) * 1e6:.0f} | {np.median(step) * 1e6:.0f} | "
            f"{np.percentile(step, 90) * 1e6:.0f} | {np.median(step) / np.median(bare):.2f} |",
            flush=True,
        )
    uds, tcp = (np.median(lat[t][0]) for t in TRANSPORTS)
    print(f"| uds / tcp | | | {uds / tcp:.2f} | | |")
    rates = transport_throughput(args.seconds)
    print()
    print("| envs | uds env-steps/s | tcp env-steps/s | uds / tcp |")
    print("|---|---|---|---|")
    for n in sorted({n for _, n in rates}):
        print(f"| {n} | {rates[('uds', n)]:,.0f} | {rates[('tcp', n)]:,.0f} | {rates[('uds', n)] / rates[('tcp', n)]:.2f} |", flush=True)
    if args.crossover:
        print()
        print("| envs | inline p50 µs | pooled p50 µs | inline / pooled |")
        print("|---|---|---|---|")
        for n, r in crossover(args.calls).items():
            print(f"| {n} | {r['inline'] * 1e6:.0f} | {r['pooled'] * 1e6:.0f} | {r['inline'] / r['pooled']:.2f} |", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=3.0, help="time per measurement, s (default 3)")
    p.add_argument("--calls", type=int, default=3000, help="calls per latency measurement (default 3000)")
    p.add_argument("--rounds", type=int, default=3, help="rounds in turns per batch size; each figure is their median (default 3)")
    p.add_argument("--crossover", action="store_true", help="also time inline against pooled steps of 1-512 envs")
    p.add_argument("--transport-only", action="store_true", help="only the transport section")
    p.add_argument("--baseline-server", metavar="BINARY", help="also time this server binary (e.g. an older build) on TCP")
    p.add_argument("--async-only", action="store_true", help="only the asynchronous-mode section")
    args = p.parse_args()
    if args.async_only:
        with osteodrill.Server() as server:
            async_section(server, args.seconds)
        return
    if not args.transport_only:
        batches(args)
    transport_section(args)


def batches(args) -> None:
    with osteodrill.Server() as server:
        print("| envs | in-process env-steps/s | Python gRPC unary | ratio | gRPC streaming | ratio | shared memory | ratio |")
        print("|---|---|---|---|---|---|---|---|")
        for n in SIZES:
            # In turns, `--rounds` times: the machine's speed drifts (±30 % from one minute to
            # the next on a shared 2-core VM), so each figure is the median of its rounds.
            runs: dict[str, list[float]] = {"base": [], "unary": [], "stream": [], "shm": []}
            for _ in range(args.rounds):
                runs["base"].append(in_process(n, args.seconds))
                runs["unary"].append(through_python(server, n, args.seconds, streaming=False))
                runs["stream"].append(through_python(server, n, args.seconds, streaming=True))
                runs["shm"].append(through_python(server, n, args.seconds, streaming=False, data_plane="shared_memory"))
            base, unary, stream, shm = (float(np.median(runs[k])) for k in ("base", "unary", "stream", "shm"))
            print(
                f"| {n} | {base:,.0f} | {unary:,.0f} | {unary / base:.2f} | {stream:,.0f} | {stream / base:.2f} | {shm:,.0f} | {shm / base:.2f} |",
                flush=True,
            )

        grpc_step, bare_call, close_grpc = single_env_calls(server)
        shm_step, _, close_shm = single_env_calls(server, "shared_memory")
        got = in_turns({"bare": bare_call, "grpc": grpc_step, "shm": shm_step}, args.calls)
        close_grpc()
        close_shm()
        bare = got["bare"]
        print()
        print("| single env (in turns) | p50 µs | p90 µs | p50 / bare round trip |")
        print("|---|---|---|---|")
        print(f"| bare grpcio round trip (GetServerInfo) | {np.median(bare) * 1e6:.0f} | {np.percentile(bare, 90) * 1e6:.0f} | 1.00 |")
        for name, key in (("Env.step, gRPC", "grpc"), ("Env.step, shared memory", "shm")):
            v = got[key]
            print(f"| {name} | {np.median(v) * 1e6:.0f} | {np.percentile(v, 90) * 1e6:.0f} | {np.median(v) / np.median(bare):.2f} |")
        print()
        async_section(server, args.seconds)


if __name__ == "__main__":
    main()
