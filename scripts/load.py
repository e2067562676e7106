#!/usr/bin/env python3
"""Load, soak and fairness figures for one osteodrill server.

    python scripts/load.py --clients 4 --envs 64 --seconds 20            # load
    python scripts/load.py --clients 4 --envs 64 --seconds 60            # soak (RSS over time)
    python scripts/load.py --clients 4 --envs 64 --seconds 20 --heavy    # one adversarial session beside them

N client processes each step a FeedControl session of M envs in lock-step for T seconds and
time every step; the server's RSS is sampled twice a second. ``--heavy`` runs both phases —
quiet, then with one more process stepping the heaviest session the server admits (as many
envs at 10 000 inner steps per env-step as ``max_step_work`` allows) — and prints the ratio of
the other sessions' p99 latency. Prints a table and writes ``--json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time

import numpy as np

HEAVY_TIMING = {"dt_s": 1e-5, "haptic_period_s": 1e-3, "decision_period_s": 0.1}  # 10 000 inner steps per env-step


def worker(address: str, envs: int, seconds: float, config, out, ready, go):
    import osteodrill

    c = osteodrill.Client(address, step_timeout_s=60.0)
    s = c.create_session("FeedControl", envs, config=config)
    s.reset(seed=os.getpid())
    a = np.full((envs, 2), -0.2, dtype=np.float32)
    ready.set()
    go.wait()
    lat, errors, end = [], 0, time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.perf_counter()
        try:
            s.step(a)
        except osteodrill.OsteodrillError:
            errors += 1
        lat.append(time.perf_counter() - t0)
    s.close()
    c.close()
    out.put((np.array(lat), errors))


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def phase(address: str, pid: int, clients: int, envs: int, seconds: float, heavy: bool) -> dict:
    import osteodrill

    ctx = mp.get_context("spawn")
    out, heavy_out = ctx.Queue(), ctx.Queue()
    go = ctx.Event()
    procs, readies = [], []
    for _ in range(clients):
        r = ctx.Event()
        procs.append(ctx.Process(target=worker, args=(address, envs, seconds, None, out, r, go)))
        readies.append(r)
    if heavy:
        limits = osteodrill.Client(address).server_info().limits
        heavy_envs = int(limits.max_step_work // 10_000)
        r = ctx.Event()
        procs.append(ctx.Process(target=worker, args=(address, heavy_envs, seconds, {"timing": HEAVY_TIMING}, heavy_out, r, go)))
        readies.append(r)
    for p in procs:
        p.start()
    for r in readies:
        r.wait(120)
    rss = []
    go.set()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rss.append(round(rss_mb(pid), 1))
        time.sleep(0.5)
    results = [out.get(timeout=seconds + 120) for _ in range(clients)]
    heavy_result = heavy_out.get(timeout=seconds + 120) if heavy else None
    for p in procs:
        p.join(30)
    lat = np.concatenate([r[0] for r in results])
    row = {
        "clients": clients,
        "envs": envs,
        "seconds": seconds,
        "heavy": heavy,
        "env_steps_per_s": float(lat.size * envs / seconds),
        "steps": int(lat.size),
        "p50_ms": float(np.percentile(lat, 50) * 1e3),
        "p99_ms": float(np.percentile(lat, 99) * 1e3),
        "errors": int(sum(r[1] for r in results)),
        "rss_mb_first": rss[0] if rss else None,
        "rss_mb_last": rss[-1] if rss else None,
        "rss_mb_max": max(rss) if rss else None,
        "rss_mb": rss,
    }
    if heavy_result is not None:
        row["heavy_envs"] = heavy_envs
        row["heavy_step_p50_ms"] = float(np.percentile(heavy_result[0], 50) * 1e3)
        row["heavy_errors"] = heavy_result[1]
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--clients", type=int, default=4)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--heavy", action="store_true", help="also run with one adversarial heavy session, and compare")
    p.add_argument("--threads", type=int, default=None, help="server threads (default: the cores)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    import osteodrill

    rows = []
    with osteodrill.Server(threads=args.threads) as server:
        rows.append(phase(server.address, server.pid, args.clients, args.envs, args.seconds, heavy=False))
        if args.heavy:
            rows.append(phase(server.address, server.pid, args.clients, args.envs, args.seconds, heavy=True))
        alive = server.alive()
    print(f"{'phase':<8} {'env-steps/s':>12} {'steps':>7} {'p50 ms':>8} {'p99 ms':>8} {'errors':>6} {'RSS MB first/last/max':>22}")
    for r in rows:
        name = "heavy" if r["heavy"] else "quiet"
        print(
            f"{name:<8} {r['env_steps_per_s']:>12.0f} {r['steps']:>7} {r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} {r['errors']:>6} "
            f"{r['rss_mb_first']:>8}/{r['rss_mb_last']}/{r['rss_mb_max']}"
        )
    if args.heavy:
        q, h = rows
        print(
            f"\nbeside a heavy session of {h['heavy_envs']} envs × 10 000 inner steps (its step p50 {h['heavy_step_p50_ms']:.0f} ms): "
            f"the others' p99 is {h['p99_ms'] / q['p99_ms']:.2f}× the quiet figure, p50 {h['p50_ms'] / q['p50_ms']:.2f}×"
        )
    print(f"server alive at the end: {alive}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0 if alive and all(r["errors"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
