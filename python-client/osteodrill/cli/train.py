"""``train``: the vectorised torch PPO (default), SB3 or RLlib, and the evaluation table."""

from __future__ import annotations

import sys

from ..core.server import cores
from .common import cap_temperature_c, count, needing_extras

#: Envs per batch of each route: the torch route steps them all in one call; SB3 is tuned
#: for (and its shipped figures were made at) 64.
NUM_ENVS = {"torch": 1024, "sb3": 64}


def pick_threads(args) -> str:
    """Fills ``args.threads`` (the server's) and ``args.torch_threads`` (torch's during
    the updates) where they are auto (0), and says what it picked. The server and torch take
    turns (a rollout, then an update), so by default each may use every core: torch goes
    back to one thread while the server steps. SB3 keeps one torch thread by default, as its
    shipped figures were made."""
    n = cores()
    auto = []
    if not args.threads:
        args.threads = n
        auto.append("server")
    if not args.torch_threads:
        args.torch_threads = n if args.backend == "torch" else 1
        auto.append("torch")
    why = f" (auto on {n} core{'s' * (n != 1)}: {', '.join(auto)})" if auto else ""
    return f"threads: server {args.threads}, torch {args.torch_threads} in the updates{why}"


def train_command(args, parser) -> int:
    """``train``: the torch route (:mod:`osteodrill.train.vector_ppo`), SB3's
    (:mod:`osteodrill.train.sb3`) or, with ``--backend rllib``, RLlib's
    (:mod:`osteodrill.train.rllib`); each backend's flags are refused with the others."""
    if args.detector and args.task != "Breakthrough":
        parser.error("--detector adds a breakthrough detector to the Breakthrough table: use it with --task Breakthrough")
    if args.backend in NUM_ENVS:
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
        args.curve_points = args.curve_points or 12
        args.curve_episodes = 200 if args.curve_episodes is None else args.curve_episodes
        if args.num_envs is None:
            args.num_envs = NUM_ENVS[args.backend]
        head_applies = args.backend == "torch" and args.task == "FeedControl"
        if args.stop_head_episodes is not None and not head_applies:
            parser.error("--stop-head-episodes: the torch backend's, for FeedControl")
        if args.stop_head_episodes is None:
            args.stop_head_episodes = 2000 if head_applies else 0
        if args.heat_cap_c is not None and not head_applies:
            parser.error("--heat-cap-c: the torch backend's, for FeedControl")
        if args.progress_bar and args.backend != "sb3":
            parser.error("--progress-bar: SB3's, with --backend sb3 (the torch route draws a bar on a terminal)")
        if args.progress_bar and args.quiet:
            parser.error("--progress-bar, --quiet: give one")
        # Imported first: a missing extra is then the one line needing_extras prints.
        route = __import__(f"osteodrill.train.{'vector_ppo' if args.backend == 'torch' else 'sb3'}", fromlist=["main"])
        print(pick_threads(args), file=sys.stderr)
        return route.main(args)
    given = [
        flag
        for flag in (
            "num_envs",
            "threads",
            "torch_threads",
            "curve_points",
            "curve_episodes",
            "label",
            "stop_head_episodes",
            "heat_cap_c",
            "quiet",
            "progress_bar",
        )
        if getattr(args, flag) is not None
    ]
    if given:
        flags = ", ".join("--" + flag.replace("_", "-") for flag in given)
        parser.error(f"{flags}: the torch and sb3 backends' (with --backend rllib give --num-env-runners and --num-envs-per-runner)")
    if args.task != "FeedControl" or args.detector:
        parser.error("--backend rllib trains FeedControl only: train a breakthrough detector with --backend torch or sb3")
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
        "train", help="train a feed-rate policy or a breakthrough detector (a vectorised torch PPO, SB3 or RLlib) and evaluate it"
    )
    t.add_argument(
        "--backend",
        default="torch",
        choices=["torch", "sb3", "rllib"],
        help="torch: a vectorised PPO over one batch of 1024 envs, model.pt (default, the fastest: docs/training.md); "
        "sb3: Stable-Baselines3 PPO over one vector env, model.zip; rllib: RLlib PPO (new API stack) on a Ray cluster, "
        "FeedControl only; all with the same evaluation table",
    )
    t.add_argument(
        "--task",
        default="FeedControl",
        choices=["FeedControl", "Breakthrough"],
        help="FeedControl (table beside the baselines) or Breakthrough (table beside the built-in detectors)",
    )
    t.add_argument("--algo", default="ppo", choices=["ppo"])
    t.add_argument("--timesteps", type=count(1), default=3_000_000, help="environment steps (default: 3000000)")
    t.add_argument("--num-envs", type=count(1), default=None, help="torch, sb3: training envs (default: torch 1024, sb3 64)")
    t.add_argument("--threads", type=count(0), default=None, help="torch, sb3: the embedded server's threads; 0: one per core (default: 0)")
    t.add_argument(
        "--torch-threads",
        type=count(0),
        default=None,
        help="torch, sb3: torch's threads in the PPO updates (one while the server steps); 0: auto, one per core for "
        "--backend torch, 1 for sb3 (default: 0)",
    )
    t.add_argument(
        "--curve-points",
        type=count(1),
        default=None,
        help="torch, sb3: points of the held-out learning curve (curve.csv, curve.png) over the run (default: 12)",
    )
    t.add_argument(
        "--curve-episodes",
        type=count(0),
        default=None,
        help="torch, sb3: validation bones per curve point, never trained on and not the table's; 0: no curve (default: 200)",
    )
    t.add_argument(
        "--stop-head-episodes",
        type=count(0),
        default=None,
        help="torch, FeedControl: bones the supervised stop head is fitted on after PPO (osteodrill.train.stop_head); "
        "0: the PPO alone (default: 2000)",
    )
    t.add_argument(
        "--heat-cap-c",
        type=cap_temperature_c,
        default=None,
        help="torch, FeedControl: bone temperature in °C from which the spindle is held at or below half speed "
        "(105 rad/s), in training and in the saved policy (osteodrill.train.vector_ppo.HeatCap); 0: no cap (default: 44)",
    )
    t.add_argument(
        "--quiet",
        action="store_true",
        default=None,
        help="torch, sb3: no progress on stderr, for a CI log (default: a bar on a terminal, a few lines off it)",
    )
    t.add_argument(
        "--progress-bar",
        action="store_true",
        default=None,
        help="sb3: SB3's progress bar (tqdm and rich) even when stderr is not a terminal (default: on a terminal only)",
    )
    t.add_argument("--label", default=None, help="the run's name in run.json and on compare's plot (default: backend, envs, seed)")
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
