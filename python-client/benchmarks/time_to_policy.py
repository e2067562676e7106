"""Time to a trained policy: the training commands of docs/training.md, as a user runs them, over seeds.

    python python-client/benchmarks/time_to_policy.py --seeds 0 1 2            # all of it (~40 min on 2 cores)
    python python-client/benchmarks/time_to_policy.py --only feedcontrol --seeds 0
    python python-client/benchmarks/time_to_policy.py --only threads

Runs each command in a subprocess (``python -m osteodrill ...``), reads the files it writes
(``run.json``, ``evaluation.json``, ``train_detector.json``) and prints markdown tables: per
seed, and the spread (mean, min–max) over the seeds, which is what docs/training.md quotes (the
rest goes to docs/results/training-history.md).

- ``feedcontrol``: ``train --timesteps 7000000 --seed S`` (the torch route, with its stop head):
  training wall s, the head's s and threshold, held-out success over all sites and on the pedicle;
- ``sb3``: the SB3 route's 12 M steps for seed 0 (64 envs, its tuned size), for the routes' picture;
- ``sb3_wide``: the SB3 route at the torch route's 1024 envs per call, as many steps (7 M);
- ``detector``: ``train-detector --episodes 2000 --seed S``: dataset and fit s, detection,
  false alarms, mean overshoot at 10 ms (1000 held-out bones), detection at 0.2 s;
- ``breakthrough``: ``train --task Breakthrough --timesteps 8000000 --seed S`` (torch PPO, the
  shipped ``breakthrough_ppo.pt`` is seed 0's);
- ``threads``: FeedControl throughput at server/torch threads 1/1, 2/1, 1/2 and auto
  (3 M steps, no curve, no table).

``--out`` (default ``out/ttp``) keeps every run's directory; ``compare`` draws the routes'
curves on one picture (``routes.png`` there).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import time

from osteodrill import TASK_VERSIONS

#: The task ids the tables name, from the versions this client registers.
FEEDCONTROL = f"FeedControl-v{TASK_VERSIONS['FeedControl']}"
BREAKTHROUGH = f"Breakthrough-v{TASK_VERSIONS['Breakthrough']}"

FEEDCONTROL_STEPS = 7_000_000
BREAKTHROUGH_STEPS = 8_000_000


def osteodrill(*args: str) -> float:
    """Runs ``python -m osteodrill ARGS``; returns its wall seconds."""
    t = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "osteodrill", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"osteodrill {' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return time.monotonic() - t


def spread(values: list[float], fmt: str = "{:.3f}") -> str:
    if len(values) == 1:
        return fmt.format(values[0])
    return f"{fmt.format(statistics.mean(values))} ({fmt.format(min(values))}–{fmt.format(max(values))})"


def table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def feedcontrol(out: pathlib.Path, seeds: list[int]) -> str:
    rows, cols = [], {"train s": [], "head s": [], "all": [], "pedicle": []}
    for s in seeds:
        d = out / f"feedcontrol-{s}"
        total = osteodrill("train", "--timesteps", str(FEEDCONTROL_STEPS), "--seed", str(s), "--out", str(d), "--label", f"torch, seed {s}")
        run = json.loads((d / "run.json").read_text())
        t = json.loads((d / "evaluation.json").read_text())["table"]
        vals = [run["wall_s"], run["phases_s"]["stop_head_s"], t["all"]["ppo"]["success_rate"], t["pedicle"]["ppo"]["success_rate"]]
        for k, v in zip(cols, vals):
            cols[k].append(v)
        threshold = run["stop_head"]["threshold"] if run["stop_head"] else "–"
        rows.append([str(s), f"{vals[0]:.0f}", f"{vals[1]:.0f}", f"{total:.0f}", str(threshold), *(f"{v:.3f}" for v in vals[2:])])
    rows.append(
        [
            "spread",
            spread(cols["train s"], "{:.0f}"),
            spread(cols["head s"], "{:.0f}"),
            "",
            "",
            spread(cols["all"]),
            spread(cols["pedicle"]),
        ]
    )
    head = [
        "seed",
        "training s (PPO and head)",
        "stop head s",
        "whole command s (curve and table included)",
        "head's threshold",
        "success, all sites",
        "pedicle",
    ]
    return f"{FEEDCONTROL}, `train --timesteps {FEEDCONTROL_STEPS} --seed S` (torch route), 1000 held-out bones per site:\n\n" + table(
        head, rows
    )


def sb3(out: pathlib.Path) -> str:
    d = out / "feedcontrol-sb3"
    osteodrill(
        "train",
        "--backend",
        "sb3",
        "--timesteps",
        "12000000",
        "--seed",
        "0",
        "--eval-episodes",
        "0",
        "--out",
        str(d),
        "--label",
        "SB3, 64 envs, seed 0",
    )
    run = json.loads((d / "run.json").read_text())
    best = max(r["success_rate"] for r in read_curve(d))
    return f"SB3 route, 64 envs, 12 M steps, seed 0: {run['wall_s']:.0f} s of training ({run['timesteps'] / run['wall_s']:,.0f} steps/s), best validation success {best:.3f}"


def sb3_wide(out: pathlib.Path) -> str:
    """SB3 with the torch route's batch: 1024 envs per call (16-step rollouts, 16384 samples
    per update, as ``ppo`` sizes them), as many steps as ``feedcontrol`` (7 M), seed 0."""
    d = out / "feedcontrol-sb3-1024"
    osteodrill(
        "train", "--backend", "sb3", "--num-envs", "1024", "--timesteps", str(FEEDCONTROL_STEPS), "--seed", "0",
        "--eval-episodes", "0", "--out", str(d), "--label", "SB3, 1024 envs, seed 0",
    )  # fmt: skip
    run = json.loads((d / "run.json").read_text())
    best = max(r["success_rate"] for r in read_curve(d))
    return f"SB3 route at 1024 envs, {FEEDCONTROL_STEPS / 1e6:.0f} M steps, seed 0: {run['wall_s']:.0f} s of training ({run['timesteps'] / run['wall_s']:,.0f} steps/s), best validation success {best:.3f}"


def read_curve(d: pathlib.Path) -> list[dict[str, float]]:
    import csv

    with open(d / "curve.csv", newline="") as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def detector(out: pathlib.Path, seeds: list[int]) -> str:
    rows, cols = [], {"s": [], "det": [], "fa": [], "os": [], "det02": []}
    for s in seeds:
        d = out / f"detector-{s}"
        total = osteodrill("train-detector", "--episodes", "2000", "--seed", str(s), "--out", str(d))
        r = json.loads((d / "train_detector.json").read_text())
        a, b = r["table"]["0.01"]["supervised_mlp"], r["table"]["0.2"]["supervised_mlp"]
        vals = [r["wall_s"], a["detection_rate"], a["false_alarm_rate"], a["overshoot_mean_mm"], b["detection_rate"]]
        for k, v in zip(cols, vals):
            cols[k].append(v)
        rows.append(
            [
                str(s),
                f"{r['wall_s']:.0f}",
                f"{total:.0f}",
                f"{r['threshold']:.6f}",
                *(f"{v:.3f}" for v in vals[1:3]),
                f"{vals[3]:.2f}",
                f"{vals[4]:.3f}",
            ]
        )
    rows.append(
        [
            "spread",
            spread(cols["s"], "{:.0f}"),
            "",
            "",
            spread(cols["det"]),
            spread(cols["fa"]),
            spread(cols["os"], "{:.2f}"),
            spread(cols["det02"]),
        ]
    )
    head = [
        "seed",
        "dataset and fit s",
        "command s (with table)",
        "threshold",
        "detection 10 ms",
        "false alarms",
        "overshoot mean mm",
        "detection 0.2 s",
    ]
    return f"{BREAKTHROUGH}, `train-detector --episodes 2000 --seed S`, 1000 held-out bones:\n\n" + table(head, rows)


def breakthrough(out: pathlib.Path, seeds: list[int]) -> str:
    rows, cols = [], {"s": [], "det": [], "fa": [], "os": [], "det02": []}
    for s in seeds:
        d = out / f"breakthrough-{s}"
        osteodrill("train", "--task", "Breakthrough", "--timesteps", str(BREAKTHROUGH_STEPS), "--seed", str(s), "--out", str(d))
        run = json.loads((d / "run.json").read_text())
        t = json.loads((d / "evaluation.json").read_text())["table"]
        a, b = t["0.01"]["ppo"], t["0.2"]["ppo"]
        vals = [run["wall_s"], a["detection_rate"], a["false_alarm_rate"], a["overshoot_mean_mm"], b["detection_rate"]]
        for k, v in zip(cols, vals):
            cols[k].append(v)
        rows.append([str(s), f"{vals[0]:.0f}", f"{vals[1]:.3f}", f"{vals[2]:.3f}", f"{vals[3]:.2f}", f"{vals[4]:.3f}"])
    rows.append(
        [
            "spread",
            spread(cols["s"], "{:.0f}"),
            spread(cols["det"]),
            spread(cols["fa"]),
            spread(cols["os"], "{:.2f}"),
            spread(cols["det02"]),
        ]
    )
    head = ["seed", "training s", "detection 10 ms", "false alarms", "overshoot mean mm", "detection 0.2 s"]
    return f"{BREAKTHROUGH}, `train --task Breakthrough --timesteps {BREAKTHROUGH_STEPS} --seed S` (torch PPO):\n\n" + table(head, rows)


def threads(out: pathlib.Path) -> str:
    rows = []
    for server, torch_threads in (("1", "1"), ("2", "1"), ("1", "2"), ("0", "0")):
        d = out / f"threads-{server}-{torch_threads}"
        osteodrill(
            "train", "--timesteps", "3000000", "--threads", server, "--torch-threads", torch_threads,
            "--curve-episodes", "0", "--eval-episodes", "0", "--out", str(d),
        )  # fmt: skip
        run = json.loads((d / "run.json").read_text())
        p = run["phases_s"]
        name = "auto" if server == "0" else f"{server} / {torch_threads}"
        rows.append(
            [
                name,
                f"{run['threads']['server']} / {run['threads']['torch_update']}",
                f"{run['timesteps'] / run['wall_s']:,.0f}",
                f"{p['env_s']:.1f}",
                f"{p['update_s']:.1f}",
            ]
        )
    head = ["server / torch threads asked", "got", "env-steps/s", "env s", "update s"]
    return f"{FEEDCONTROL} training throughput (torch route, 3 M steps):\n\n" + table(head, rows)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--only", nargs="+", choices=["feedcontrol", "sb3", "sb3_wide", "detector", "breakthrough", "threads"])
    p.add_argument("--out", default="out/ttp")
    args = p.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = args.only or ["feedcontrol", "sb3", "sb3_wide", "detector", "breakthrough", "threads"]
    for part in parts:
        fn = globals()[part]
        print(fn(out) if part in ("sb3", "sb3_wide", "threads") else fn(out, args.seeds), "\n", flush=True)
    if "feedcontrol" in parts and "sb3" in parts:
        wide = [str(out / "feedcontrol-sb3-1024")] if (out / "feedcontrol-sb3-1024" / "run.json").exists() else []
        runs = [str(out / "feedcontrol-sb3"), *wide, *(str(out / f"feedcontrol-{s}") for s in args.seeds)]
        osteodrill("compare", *runs, "--out", str(out / "routes.png"))
        print(f"the routes' curves: {out / 'routes.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
