"""``evaluate``: FeedControl policies (baselines or saved models) on seeded bones."""

from __future__ import annotations

import argparse
import json
import pathlib

from ..core.server import Server
from ..eval import baselines, replay
from ..eval.detectors import SITES
from ..eval.evaluation import evaluate
from .common import count, needing_extras, ray_arg, ray_flag, table

POLICIES = {"constant_feed": baselines.ConstantFeedBaseline, "force_limited": baselines.ForceLimitedBaseline}


def evaluate_command(args) -> int:
    """A FeedControl policy (a baseline, or a model that `train` saved) on seeded bones."""
    results, jobs = {}, []
    n = min(args.num_envs, args.episodes)  # evaluate() steps no more envs than episodes
    with Server() as server:
        for name in args.policy:
            if name in POLICIES:
                policy = POLICIES[name](n)
            else:
                from ..train.saved import load_policy

                policy = load_policy(name, server=server)
            seeds = range(args.seed, args.seed + args.episodes)
            ev = evaluate(
                policy, "FeedControl", seeds, num_envs=n, server=server, progress=True, bone={"site": args.site}, ray=ray_arg(args)
            )
            results[name] = ev.summary
            jobs.append(replay.job_entry("FeedControl", name, {"bone": {"site": args.site}}, ev.records))
    print(f"\nFeedControl, {args.episodes} bones ({args.site}), seeds {args.seed}…{args.seed + args.episodes - 1}\n")
    print(table(results))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=2))
    if args.records:
        print(f"wrote {replay.write(args.records, jobs)}")
    return 0


#: What writes the model file ``evaluate`` is usually given (docs/training.md).
TRAIN_COMMAND = "python -m osteodrill train --timesteps 7000000 --seed 0"


def _policy(text: str) -> str:
    """An argparse type: a baseline's name or the path of a saved model."""
    path = pathlib.Path(text)
    if text in POLICIES or path.is_file():
        return text
    why = f"{text} is a directory" if path.is_dir() else f"{text} does not exist"
    raise argparse.ArgumentTypeError(
        f"{text!r} is neither a baseline ({', '.join(POLICIES)}) nor a model file: {why}; "
        f"train one first: `{TRAIN_COMMAND}` writes out/train/model.pt (with --backend sb3, out/train/model.zip)"
    )


def add(sub) -> None:
    e = sub.add_parser("evaluate", help="evaluate FeedControl policies (baselines or trained models) on seeded bones")
    e.add_argument(
        "policy",
        nargs="+",
        type=_policy,
        help=f"{', '.join(POLICIES)}, or the path of a model saved by train (model.pt, or model.zip from --backend sb3)",
    )
    e.add_argument("--episodes", type=count(1), default=200, help="bones (default: 200)")
    e.add_argument("--seed", type=int, default=1_000_000_000, help="first seed (default: 1000000000, held out from training)")
    e.add_argument("--site", default="generic", choices=[*SITES, "mixed"], help="bone site preset (default: generic)")
    e.add_argument("--num-envs", type=count(1), default=64, help="envs stepped together (default: 64); results do not depend on it")
    e.add_argument("--json", default=None, help="also write the summaries to this JSON file")
    e.add_argument("--records", default=None, metavar="FILE", help="also write every episode's record here, for `replay FILE --episode K`")
    ray_flag(e)
    e.set_defaults(func=needing_extras(evaluate_command))
