"""``demo``: the paper's scenarios, a short PPO run, a seeded evaluation, the shipped detectors."""

from __future__ import annotations

import pathlib
import subprocess

from ..core.server import Server, cores, find_server_binary
from ..eval import baselines
from ..eval.evaluation import evaluate
from .common import count, needing_extras, plot, say_missing, table


def demo(args) -> int:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    binary = find_server_binary()
    print(f"[1/4] paper scenarios and one drilled bone with {binary} → {out}/")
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

    seeds = range(1_000_000, 1_000_000 + args.eval_episodes)
    results: dict[str, dict[str, float]] = {}
    bench = None
    with Server() as server:
        print(f"[2/4] training PPO (train's torch route) on FeedControl for {args.timesteps} steps ({args.num_envs} envs)")
        policy = None
        try:
            from ..train import vector_ppo
        except ModuleNotFoundError as e:
            say_missing(e, "      skipping training")
        else:
            cfg = vector_ppo.config_for("FeedControl", num_envs=args.num_envs)
            trained = vector_ppo.train("FeedControl", args.timesteps, args.seed, server, cfg, torch_threads=cores())
            print(
                f"      {trained['timesteps']} steps in {trained['wall_s']:.1f} s ({trained['timesteps'] / trained['wall_s']:,.0f} steps/s)"
            )
            policy = trained["policy"]
        print(f"[3/4] seeded evaluation on {args.eval_episodes} held-out bones (seeds {seeds.start}…{seeds.stop - 1})")
        n = min(64, args.eval_episodes)
        results["constant_feed"] = evaluate(
            baselines.ConstantFeedBaseline(n), "FeedControl", seeds, num_envs=n, server=server, progress=True
        ).summary
        results["force_limited"] = evaluate(
            baselines.ForceLimitedBaseline(n), "FeedControl", seeds, num_envs=n, server=server, progress=True
        ).summary
        if policy is not None:
            results["ppo"] = evaluate(policy, "FeedControl", seeds, num_envs=n, server=server, progress=True).summary
        bench = _demo_detectors(args, server)
    print()
    print(table(results))
    if "ppo" in results:
        print(
            f"\nppo is a demo-length run ({args.timesteps} steps, its last weights, no stop head); `python -m osteodrill train --timesteps 7000000` "
            "(2 to 6 minutes of training on 2 cores, by machine: the best of its validation points and its stop head) is the full run: the table in docs/training.md"
        )
    if bench is not None:
        print(
            f"\nbreakthrough detection on {bench.summary['kalman']['episodes']} held-out bones (5 sites × normal/osteoporotic), 10 ms stop latency:"
        )
        print(bench.table())
        for name, (_, command) in SHIPPED.items():
            print(f"{name}: shipped with the package, trained by `{command}` (docs/training.md: training a breakthrough detector)")
    print(f"\nplots: {', '.join(str(p) for p in sorted(out.glob('*.png')))}")
    return 0


#: The learned breakthrough detectors the package ships (``osteodrill/models/``), and the
#: commands (docs/training.md) that trained them.
SHIPPED = {
    "shipped_ppo": (
        "breakthrough_ppo.pt",
        "python -m osteodrill train --task Breakthrough --timesteps 8000000 --seed 0",
    ),
    "shipped_supervised": ("breakthrough_mlp.pt", "python -m osteodrill train-detector --episodes 2000 --seed 0"),
}


def _demo_detectors(args, server):
    """The shipped learned detectors beside the best classic one and the hand alone."""
    from ..eval import detectors as det

    try:
        from ..train import supervised, vector_ppo
    except ModuleNotFoundError as e:
        say_missing(e, "[4/4] skipping the learned detectors")
        return None
    models = pathlib.Path(__file__).parent.parent / "models"
    ppo = vector_ppo.load(models / SHIPPED["shipped_ppo"][0], name="shipped_ppo")
    mlp = supervised.load(models / SHIPPED["shipped_supervised"][0])
    mlp.name = "shipped_supervised"
    print(
        f"[4/4] breakthrough detection on {args.eval_episodes} held-out bones: the shipped learned detectors beside kalman and the hand alone"
    )
    bench = det.benchmark(["none", "kalman", ppo, mlp], episodes=args.eval_episodes, seed=1_000_000_000, server=server, progress=True)
    path = pathlib.Path(args.out) / "breakthrough.png"
    plot(lambda: det.plot_trace(["kalman", ppo, mlp], path, seed=1_000_000_000, server=server), path)
    return bench


def add(sub) -> None:
    d = sub.add_parser("demo", help="paper scenarios, a short PPO training, and a seeded evaluation table")
    d.add_argument("--out", default="out", help="directory for CSVs and plots (default: out)")
    d.add_argument("--timesteps", type=count(1), default=4_000_000, help="PPO training steps (default: 4000000, under a minute)")
    d.add_argument("--num-envs", type=count(1), default=1024, help="training envs (default: 1024)")
    d.add_argument("--eval-episodes", type=count(1), default=200, help="evaluation episodes (default: 200)")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=needing_extras(demo))
