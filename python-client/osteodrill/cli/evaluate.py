"""``evaluate``: FeedControl policies (baselines, shipped or saved models) on seeded bones."""

from __future__ import annotations

import argparse
import json
import pathlib

from ..core.server import Server
from ..eval import baselines, replay
from ..eval.detectors import SITES
from ..eval.evaluation import evaluate
from ..eval.tables import HELD_OUT_SEED
from .common import count, needing_extras, ray_arg, ray_flag, table

POLICIES = {"constant_feed": baselines.ConstantFeedBaseline, "force_limited": baselines.ForceLimitedBaseline}
#: What writes the model file ``evaluate`` is usually given (docs/training.md).
TRAIN_COMMAND = "python -m osteodrill train --timesteps 7000000 --seed 0"
#: The learned FeedControl policies the package ships (``osteodrill/models/``), by the name
#: ``evaluate`` takes beside the baselines', and the command that trained each.
SHIPPED = {"feed_control_ppo": ("feed_control_ppo.pt", TRAIN_COMMAND)}
MODELS = pathlib.Path(__file__).resolve().parent.parent / "models"


def load_shipped(name: str):
    """The shipped policy ``name`` (a key of :data:`SHIPPED`), named so in tables."""
    from ..train import vector_ppo

    return vector_ppo.load(MODELS / SHIPPED[name][0], name=name)


#: ``evaluate``'s default bones and envs stepped together (the demo's table is ``evaluate``'s defaults).
EPISODES, NUM_ENVS = 200, 64


def named_policy(name: str, num_envs: int, server: Server | None = None):
    """The policy ``evaluate`` takes by ``name``: a baseline (for ``num_envs`` envs), a shipped
    policy, or the path of a model that ``train`` saved."""
    if name in POLICIES:
        return POLICIES[name](num_envs)
    if name in SHIPPED:
        return load_shipped(name)
    from ..train.saved import load_policy

    return load_policy(name, server=server)


def evaluate_named(
    names,
    episodes: int,
    server: Server,
    seed: int = HELD_OUT_SEED,
    site: str = "generic",
    num_envs: int = NUM_ENVS,
    ray: bool | str = False,
):
    """Each of ``names`` (see :func:`named_policy`) on ``episodes`` bones of ``site`` from
    ``seed``: their summaries by name, and their replay jobs."""
    results, jobs = {}, []
    n = min(num_envs, episodes)  # evaluate() steps no more envs than episodes
    seeds = range(seed, seed + episodes)
    for name in names:
        ev = evaluate(
            named_policy(name, n, server), "FeedControl", seeds, num_envs=n, server=server, progress=True, bone={"site": site}, ray=ray
        )
        results[name] = ev.summary
        jobs.append(replay.job_entry("FeedControl", name, {"bone": {"site": site}}, ev.records))
    return results, jobs


def evaluate_command(args) -> int:
    """FeedControl policies (baselines, shipped, or models that `train` saved) on seeded bones."""
    with Server() as server:
        results, jobs = evaluate_named(args.policy, args.episodes, server, args.seed, args.site, args.num_envs, ray_arg(args))
    print(f"\nFeedControl, {args.episodes} bones ({args.site}), seeds {args.seed}…{args.seed + args.episodes - 1}\n")
    print(table(results))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=2))
    if args.records:
        print(f"wrote {replay.write(args.records, jobs)}")
    return 0


def _policy(text: str) -> str:
    """An argparse type: a baseline's or a shipped policy's name, or the path of a saved model."""
    path = pathlib.Path(text)
    if text in POLICIES or text in SHIPPED or path.is_file():
        return text
    why = f"{text} is a directory" if path.is_dir() else f"{text} does not exist"
    raise argparse.ArgumentTypeError(
        f"{text!r} is neither a baseline ({', '.join(POLICIES)}), a shipped policy ({', '.join(SHIPPED)}) nor a model file: "
        f"{why}; train one first: `{TRAIN_COMMAND}` writes out/train/model.pt (with --backend sb3, out/train/model.zip)"
    )


def add(sub) -> None:
    e = sub.add_parser("evaluate", help="evaluate FeedControl policies (baselines or trained models) on seeded bones")
    e.add_argument(
        "policy",
        nargs="+",
        type=_policy,
        help=f"a baseline ({', '.join(POLICIES)}), a policy shipped with the package ({', '.join(SHIPPED)}), "
        "or the path of a model saved by train (model.pt, or model.zip from --backend sb3)",
    )
    e.add_argument("--episodes", type=count(1), default=EPISODES, help=f"bones (default: {EPISODES})")
    e.add_argument("--seed", type=int, default=HELD_OUT_SEED, help=f"first seed (default: {HELD_OUT_SEED}, held out from training)")
    e.add_argument("--site", default="generic", choices=[*SITES, "mixed"], help="bone site preset (default: generic)")
    e.add_argument(
        "--num-envs", type=count(1), default=NUM_ENVS, help=f"envs stepped together (default: {NUM_ENVS}); results do not depend on it"
    )
    e.add_argument("--json", default=None, help="also write the summaries to this JSON file")
    e.add_argument("--records", default=None, metavar="FILE", help="also write every episode's record here, for `replay FILE --episode K`")
    ray_flag(e)
    e.set_defaults(func=needing_extras(evaluate_command))
