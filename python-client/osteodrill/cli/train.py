"""``train``: SB3 (default) or RLlib, and the evaluation table."""

from __future__ import annotations

import sys

from .common import count, needing_extras


def train_command(args, parser) -> int:
    """``train``: the SB3 path (:mod:`osteodrill.train.sb3`) or, with ``--backend rllib``,
    RLlib's (:mod:`osteodrill.train.rllib`); each backend's flags are refused with the other."""
    if args.backend == "sb3":
        given = [
            flag
            for flag, value in (
                ("--num-env-runners", args.num_env_runners),
                ("--num-envs-per-runner", args.num_envs_per_runner),
                ("--ray", args.ray),
            )
            if value is not None
        ]
        if given:
            parser.error(f"{', '.join(given)}: only with --backend rllib")
        if args.num_envs is None:
            args.num_envs = 64
        return __import__("osteodrill.train.sb3", fromlist=["main"]).main(args)
    if args.num_envs is not None:
        parser.error("--num-envs is the sb3 backend's: with --backend rllib give --num-env-runners and --num-envs-per-runner")
    if args.task != "FeedControl" or args.detector:
        parser.error("--backend rllib trains FeedControl only: train a breakthrough detector with --backend sb3")
    args.num_env_runners = 2 if args.num_env_runners is None else args.num_env_runners
    args.num_envs_per_runner = args.num_envs_per_runner or 32
    try:
        from ..train import rllib
    except ModuleNotFoundError as e:
        if e.name != "ray":
            raise
        print(f"python -m osteodrill train --backend rllib: {e}", file=sys.stderr)
        return 2
    return rllib.main(args)


def add(sub) -> None:
    t = sub.add_parser(
        "train", help="train a feed-rate policy or a breakthrough detector with Stable-Baselines3 (or RLlib) and evaluate it"
    )
    t.add_argument(
        "--backend",
        default="sb3",
        choices=["sb3", "rllib"],
        help="sb3: Stable-Baselines3 PPO over one vector env (default); rllib: RLlib PPO (new API stack) on a Ray cluster, "
        "FeedControl only, with the same evaluation table",
    )
    t.add_argument(
        "--task",
        default="FeedControl",
        choices=["FeedControl", "Breakthrough"],
        help="FeedControl (table beside the baselines) or Breakthrough (table beside the built-in detectors)",
    )
    t.add_argument("--algo", default="ppo", choices=["ppo"])
    t.add_argument("--timesteps", type=count(1), default=3_000_000, help="environment steps (default: 3000000)")
    t.add_argument("--num-envs", type=count(1), default=None, help="sb3: training envs (default: 64)")
    t.add_argument(
        "--num-env-runners",
        type=count(0),
        default=None,
        help="rllib: Ray env runners, one CPU each; 0 samples on the driver (default: 2). Refused with --backend sb3",
    )
    t.add_argument(
        "--num-envs-per-runner",
        type=count(1),
        default=None,
        help="rllib: envs of each runner's one vector env, one RPC per batch step (default: 32). Refused with --backend sb3",
    )
    t.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="rllib: the Ray cluster to join (auto, host:port, ray://...; default: $RAY_ADDRESS, else a new local "
        "instance on 127.0.0.1). Refused with --backend sb3",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument(
        "--eval-episodes",
        type=count(0),
        default=1000,
        help="held-out episodes: per site preset (FeedControl), in all (Breakthrough); 0 skips (default: 1000)",
    )
    t.add_argument(
        "--detector", action="append", help="Breakthrough: a supervised detector (train-detector's detector.pt) to add to the table"
    )
    t.add_argument(
        "--out",
        default=None,
        help="directory for logs, checkpoints, model and plots (default: out/train, out/train-breakthrough; out/train-rllib)",
    )
    t.set_defaults(func=needing_extras(lambda a: train_command(a, t)))
