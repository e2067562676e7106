"""``demo``: the paper's scenarios, then the learned policies the package ships beside the
scripted baselines (FeedControl) and the classic detectors (Breakthrough), on the held-out
seeds ``evaluate`` uses by default, and how to train your own."""

from __future__ import annotations

import pathlib
import subprocess

from ..core.server import Server, find_server_binary
from ..eval.detectors import BUILTIN
from ..eval.tables import HELD_OUT_SEED
from . import evaluate as evaluate_cli
from .common import count, needing_extras, plot, say_missing, table

#: The learned breakthrough detectors the package ships (``osteodrill/models/``), and the
#: commands (docs/training.md) that trained them.
SHIPPED = {
    "shipped_ppo": (
        "breakthrough_ppo.pt",
        "python -m osteodrill train --task Breakthrough --timesteps 8000000 --seed 0",
    ),
    "shipped_supervised": ("breakthrough_mlp.pt", "python -m osteodrill train-detector --episodes 2000 --seed 0"),
}


def demo(args) -> int:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    binary = find_server_binary()
    episodes = args.eval_episodes
    last = HELD_OUT_SEED + episodes - 1
    print(f"[1/3] paper scenarios and one drilled bone with {binary} → {out}/")
    for kind in ("paper-idle", "paper-load"):
        subprocess.run(
            [str(binary), "scenario", kind, "--out", str(out / f"{kind}.csv"), "--plot", str(out / f"{kind}.png")],
            check=True,
            stderr=subprocess.DEVNULL,
        )
    subprocess.run(
        [str(binary), "scenario", "drill", "--seed", "0", "--out", str(out / "drill.csv"), "--plot", str(out / "drill.png")],
        check=True,
        stderr=subprocess.DEVNULL,
    )

    names = list(evaluate_cli.POLICIES)
    learned = list(evaluate_cli.SHIPPED)
    try:
        import torch  # noqa: F401  (the shipped policies' network)
    except ModuleNotFoundError as e:
        say_missing(e, "      the shipped learned policy and detectors left out")
        learned = []
    with Server() as server:
        print(
            f"[2/3] FeedControl: the shipped learned policy beside the scripted baselines on {episodes} held-out bones "
            f"(seeds {HELD_OUT_SEED}…{last}, evaluate's defaults)"
        )
        feed, _ = evaluate_cli.evaluate_named([*names, *learned], episodes, server)
        if learned:
            path = out / "feed_control_ppo.png"
            plot(lambda: _plot_episode(evaluate_cli.load_shipped(learned[0]), path, server), path)
        print(f"[3/3] Breakthrough: the shipped learned detectors beside the classic ones on {episodes} held-out bones")
        bench = _demo_detectors(args, server, with_learned=bool(learned))
    print(f"\nFeedControl, {episodes} bones (generic), seeds {HELD_OUT_SEED}…{last}\n")
    print(table(feed))
    print(f"\nthe same table: python -m osteodrill evaluate {' '.join([*names, *learned])}")
    for name in learned:
        print(f"{name}: shipped with the package, trained by `{evaluate_cli.SHIPPED[name][1]}`")
    print(
        f"\nbreakthrough detection on {bench.summary['kalman']['episodes']} held-out bones (5 sites × normal/osteoporotic), "
        "10 ms stop latency:"
    )
    print(bench.table())
    if learned:
        for name, (_, command) in SHIPPED.items():
            print(f"{name}: shipped with the package, trained by `{command}` (docs/training.md: training a breakthrough detector)")
    print(f"\nplots: {', '.join(str(p) for p in sorted(out.glob('*.png')))}")
    print(
        f"\ntrain your own FeedControl policy (about 3 minutes of training on 2 cores, then its table):\n"
        f"  {evaluate_cli.TRAIN_COMMAND}\n"
        f"  python -m osteodrill evaluate out/train/model.pt {' '.join([*learned, *names])}"
    )
    return 0


def _plot_episode(policy, path, server) -> None:
    from ..train.report import plot_episode

    plot_episode(policy, path, seed=HELD_OUT_SEED, server=server)


def _demo_detectors(args, server, with_learned: bool):
    """The shipped learned detectors (with torch) beside the classic ones."""
    from ..eval import detectors as det

    detectors: list = list(BUILTIN)
    if with_learned:
        from ..train import supervised, vector_ppo

        ppo = vector_ppo.load(evaluate_cli.MODELS / SHIPPED["shipped_ppo"][0], name="shipped_ppo")
        mlp = supervised.load(evaluate_cli.MODELS / SHIPPED["shipped_supervised"][0])
        mlp.name = "shipped_supervised"
        detectors += [ppo, mlp]
    bench = det.benchmark(detectors, episodes=args.eval_episodes, seed=HELD_OUT_SEED, server=server, progress=True)
    path = pathlib.Path(args.out) / "breakthrough.png"
    plot(lambda: det.plot_trace(["kalman", *detectors[len(BUILTIN) :]], path, seed=HELD_OUT_SEED, server=server), path)
    return bench


def add(sub) -> None:
    d = sub.add_parser("demo", help="paper scenarios, and the shipped learned policies beside the baselines on evaluate's held-out seeds")
    d.add_argument("--out", default="out", help="directory for CSVs and plots (default: out)")
    d.add_argument(
        "--eval-episodes",
        type=count(1),
        default=evaluate_cli.EPISODES,
        help=f"held-out bones per table (default: {evaluate_cli.EPISODES}, as evaluate's)",
    )
    d.set_defaults(func=needing_extras(demo))
