"""``python -m osteodrill``: the demo and the command-line tools."""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import time

from . import baselines
from .detectors import BUILTIN, SITES
from .errors import OsteodrillError, ServerNotFoundError
from .evaluation import evaluate
from .server import Server, find_server_binary


def _table(results: dict[str, dict[str, float]]) -> str:
    names = list(results)
    keys = list(next(iter(results.values())))
    width = max(len(k) for k in keys)
    lines = [f"{'':<{width}}  " + "  ".join(f"{n:>14}" for n in names)]
    for k in keys:
        cells = []
        for n in names:
            v = results[n][k]
            cells.append(f"{v:>14.4g}" if isinstance(v, float) else f"{v:>14}")
        lines.append(f"{k:<{width}}  " + "  ".join(cells))
    return "\n".join(lines)


#: What each optional dependency is for, and the extra that installs it.
EXTRAS = {"matplotlib": "plot", "stable_baselines3": "sb3", "torch": "sb3", "ray": "ray"}


def missing_extra(err: ModuleNotFoundError) -> str | None:
    """``pip install 'osteodrill[EXTRA]'`` for an optional dependency that is not installed,
    or None if ``err`` is about something else (then it is a real error)."""
    root = (err.name or "").split(".")[0]
    return f"pip install 'osteodrill[{EXTRAS[root]}]'" if root in EXTRAS else None


def _say_missing(err: ModuleNotFoundError, what: str, file=sys.stdout) -> None:
    """One line saying that ``what`` needs the extra ``err``'s module belongs to; re-raises
    ``err`` when that module is not an optional dependency (a real error)."""
    hint = missing_extra(err)
    if hint is None:
        raise err
    print(f"{what}: {err.name} is not installed ({hint})", file=file)


def _plot(make, path) -> bool:
    """Draws one figure (True), or says in one line which extra draws it (False)."""
    try:
        make()
        return True
    except ModuleNotFoundError as e:
        _say_missing(e, f"no {path}")
        return False


def _needing_extras(run):
    """A command that says in one line which extra it needs instead of a traceback."""
    def command(args) -> int:
        try:
            return run(args)
        except ModuleNotFoundError as e:
            _say_missing(e, f"python -m osteodrill {args.command}", file=sys.stderr)
            return 2
    return command


def demo(args) -> int:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    binary = find_server_binary()
    print(f"[1/4] paper scenarios and one drilled bone with {binary} → {out}/")
    for kind in ("paper-idle", "paper-load"):
        subprocess.run([str(binary), "scenario", kind, "--out", str(out / f"{kind}.csv"), "--plot", str(out / f"{kind}.png")], check=True, stderr=subprocess.DEVNULL)
    subprocess.run([str(binary), "scenario", "drill", "--seed", "0", "--out", str(out / "drill.csv"), "--plot", str(out / "drill.png")], check=True, stderr=subprocess.DEVNULL)

    seeds = range(1_000_000, 1_000_000 + args.eval_episodes)
    results: dict[str, dict[str, float]] = {}
    bench = None
    with Server() as server:
        print(f"[2/4] training PPO on FeedControl for {args.timesteps} steps ({args.num_envs} envs)")
        policy = None
        try:
            from . import training
        except ModuleNotFoundError as e:
            _say_missing(e, "      skipping training")
        else:
            import torch

            torch.set_num_threads(1)
            env = training.make_env(args.num_envs, args.seed, server)
            # `train`'s PPO with short updates and a larger step size, so that a demo-sized run
            # shows learning; `python -m osteodrill train` is the full run.
            model = training.ppo(env, args.seed, None, n_steps=64, batch_size=1024, n_epochs=10, learning_rate=1e-3)
            start = time.monotonic()
            training.learn(model, args.timesteps)
            print(f"      {model.num_timesteps} steps in {time.monotonic() - start:.1f} s")
            policy = training.ScaledPolicy(model, env.venv.observation_space)
            env.close()
        print(f"[3/4] seeded evaluation on {args.eval_episodes} held-out bones (seeds {seeds.start}…{seeds.stop - 1})")
        n = min(64, args.eval_episodes)
        results["constant_feed"] = evaluate(baselines.ConstantFeedBaseline(n), "FeedControl", seeds, num_envs=n, server=server, progress=True).summary
        results["force_limited"] = evaluate(baselines.ForceLimitedBaseline(n), "FeedControl", seeds, num_envs=n, server=server, progress=True).summary
        if policy is not None:
            results["ppo"] = evaluate(policy, "FeedControl", seeds, num_envs=n, server=server, progress=True).summary
        bench = _demo_detectors(args, server)
    print()
    print(_table(results))
    if "ppo" in results:
        print(f"\nppo is a demo-length run ({args.timesteps} steps); `python -m osteodrill train --timesteps 12000000` "
              "(about 8 minutes on 2 cores) reaches 0.99 success, the table in the README")
    if bench is not None:
        print(f"\nbreakthrough detection on {bench.summary['kalman']['episodes']} held-out bones (5 sites × normal/osteoporotic), 10 ms stop latency:")
        print(bench.table())
        for name, (_, command) in SHIPPED.items():
            print(f"{name}: shipped with the package, trained by `{command}` (README: training a breakthrough detector)")
    print(f"\nplots: {', '.join(str(p) for p in sorted(out.glob('*.png')))}")
    return 0


#: The learned breakthrough detectors the package ships (``osteodrill/models/``), and the
#: README commands that trained them.
SHIPPED = {
    "shipped_ppo": ("breakthrough_ppo.zip", "python -m osteodrill train --task Breakthrough --timesteps 8000000 --num-envs 64 --seed 0"),
    "shipped_supervised": ("breakthrough_mlp.pt", "python -m osteodrill train-detector --episodes 2000 --seed 0"),
}


def _demo_detectors(args, server):
    """The shipped learned detectors beside the best classic one and the hand alone."""
    from . import detectors as det

    try:
        import stable_baselines3 as sb3

        from . import supervised
    except ModuleNotFoundError as e:
        _say_missing(e, "[4/4] skipping the learned detectors")
        return None
    models = pathlib.Path(__file__).parent / "models"
    ppo = sb3.PPO.load(models / SHIPPED["shipped_ppo"][0], device="cpu")
    ppo.name = "shipped_ppo"
    mlp = supervised.load(models / SHIPPED["shipped_supervised"][0])
    mlp.name = "shipped_supervised"
    print(f"[4/4] breakthrough detection on {args.eval_episodes} held-out bones: the shipped learned detectors beside kalman and the hand alone")
    bench = det.benchmark(["none", "kalman", ppo, mlp], episodes=args.eval_episodes, seed=1_000_000_000, server=server, progress=True)
    path = pathlib.Path(args.out) / "breakthrough.png"
    _plot(lambda: det.plot_trace(["kalman", ppo, mlp], path, seed=1_000_000_000, server=server), path)
    return bench


def bench_detectors(args) -> int:
    from . import detectors as det

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.detectors or list(BUILTIN)
    sites = args.sites or list(SITES)
    start = time.monotonic()
    with Server() as server:
        result = det.benchmark(names, episodes=args.episodes, seed=args.seed, sites=sites, osteoporotic=not args.no_osteoporotic,
                               stop_latency_s=args.latency, server=server, progress=True, ray=_ray(args))
        print(f"\n{args.episodes} episodes per detector ({result.settings['episodes_per_variant']} per variant: "
              f"{', '.join(result.settings['variants'])}), seed {args.seed}, stop latency {args.latency * 1e3:.0f} ms, "
              f"{time.monotonic() - start:.0f} s\n")
        print(result.table())
        plunge = det.plunge_distribution(episodes=min(500, args.episodes), seed=args.seed, server=server)
        print(f"\nplunge without a detector (generic bone, critical structure out of reach, {plunge['episodes']} hands): "
              f"p5 {plunge['p5_mm']:.1f}, p50 {plunge['p50_mm']:.1f}, p95 {plunge['p95_mm']:.1f}, max {plunge['max_mm']:.1f} mm; "
              f"{plunge['within_5_13_mm'] * 100:.0f} % within the measured 5–13 mm")
        print(f"hand: {plunge['hand']}")
        (out / "detectors.json").write_text(json.dumps({**json.loads(result.to_json()), "plunge": plunge}, indent=2))
        print()
        written = [out / "detectors.json"]
        figures = {out / "overshoot.png": lambda p: det.plot_overshoot(result, p),
                   out / "trace.png": lambda p: det.plot_trace(names, p, seed=args.seed, stop_latency_s=args.latency, server=server)}
        written += [p for p, draw in figures.items() if _plot(lambda: draw(p), p)]
    # Only what this run wrote: a figure left by an earlier run is not this run's.
    print(f"wrote {', '.join(map(str, written))}")
    return 0


def validate_command(args) -> int:
    """The validation report (the server's ``validate``), and its verdicts in a few lines."""
    from .validation import validate

    report = validate(args.out, bones=args.bones, seed=args.seed, config=pathlib.Path(args.config) if args.config else None)
    rows = report["rows"]
    outside = [r for r in rows if not r["inside"]]
    print(f"\n{len(rows) - len(outside)} of {len(rows)} published rows inside their measured range; outside: "
          f"{', '.join(r['id'] for r in outside) or 'none'} (report.md says why)")
    for r in report["haptic"]:
        if r["arm"]["variant"] == "normal bone" and r["arm"]["sensing"] == "sensor":
            print(f"haptic, K_torque = {r['arm']['k_torque']}: median plunge {r['plunge_mm']['p50']:.2f} mm, "
                  f"shorter than K_torque = 0 by {r['shortening_mm']:.2f} mm, misses {100 * r['miss_rate']:.1f} %")
    print(f"wrote {', '.join(str(pathlib.Path(args.out) / f) for f in ('report.md', 'report.json', 'published.png', 'haptic.png'))}")
    return 0


POLICIES = {"constant_feed": baselines.ConstantFeedBaseline, "force_limited": baselines.ForceLimitedBaseline}


def evaluate_command(args) -> int:
    """A FeedControl policy (a baseline, or a model that `train` saved) on seeded bones."""
    results = {}
    n = min(args.num_envs, args.episodes)  # evaluate() steps no more envs than episodes
    with Server() as server:
        for name in args.policy:
            if name in POLICIES:
                policy = POLICIES[name](n)
            else:
                from . import training

                policy = training.load_policy(name, server=server)
            seeds = range(args.seed, args.seed + args.episodes)
            results[name] = evaluate(policy, "FeedControl", seeds, num_envs=n, server=server, progress=True,
                                     bone={"site": args.site}, ray=_ray(args)).summary
    print(f"\nFeedControl, {args.episodes} bones ({args.site}), seeds {args.seed}…{args.seed + args.episodes - 1}\n")
    print(_table(results))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


def _ray(args) -> bool | str:
    """``--ray [ADDRESS]`` as ``evaluate``/``benchmark`` take it: False (this machine), True
    ($RAY_ADDRESS or a local Ray), or the address."""
    if args.ray is None:
        return False
    return True if args.ray == "" else args.ray


def _ray_flag(parser) -> None:
    parser.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                        help="shard the episodes over a Ray cluster at ADDRESS (host:port, ray://…, auto; without one: $RAY_ADDRESS "
                             "or a local Ray), each node stepping on its own server; the same table, bit for bit (needs osteodrill[ray])")


def _count(minimum: int):
    """An argparse type: a whole number ≥ ``minimum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value
    return parse


def _names(known):
    """An argparse type: a comma-separated list of names from ``known``."""
    def parse(text: str) -> list[str]:
        names = [n for n in text.split(",") if n]
        unknown = [n for n in names if n not in known]
        if unknown or not names:
            raise argparse.ArgumentTypeError(f"{', '.join(unknown) or repr(text)}: not one of {', '.join(known)}")
        return names
    return parse


def _file(text: str) -> str:
    """An argparse type: the path of an existing file."""
    if pathlib.Path(text).is_file():
        return text
    raise argparse.ArgumentTypeError(f"{text!r} is not a file")


def _policy(text: str) -> str:
    """An argparse type: a baseline's name or the path of a saved model."""
    if text in POLICIES or pathlib.Path(text).is_file():
        return text
    raise argparse.ArgumentTypeError(f"{text!r} is neither a baseline ({', '.join(POLICIES)}) nor a model file")


def train_command(args, parser) -> int:
    """``train``: the SB3 path (:mod:`osteodrill.training`) or, with ``--backend rllib``,
    RLlib's (:mod:`osteodrill.rllib`); each backend's flags are refused with the other."""
    if args.backend == "sb3":
        given = [flag for flag, value in (("--num-env-runners", args.num_env_runners), ("--num-envs-per-runner", args.num_envs_per_runner),
                                          ("--ray", args.ray)) if value is not None]
        if given:
            parser.error(f"{', '.join(given)}: only with --backend rllib")
        if args.num_envs is None:
            args.num_envs = 64
        return __import__("osteodrill.training", fromlist=["main"]).main(args)
    if args.num_envs is not None:
        parser.error("--num-envs is the sb3 backend's: with --backend rllib give --num-env-runners and --num-envs-per-runner")
    if args.task != "FeedControl" or args.detector:
        parser.error("--backend rllib trains FeedControl only: train a breakthrough detector with --backend sb3")
    args.num_env_runners = 2 if args.num_env_runners is None else args.num_env_runners
    args.num_envs_per_runner = args.num_envs_per_runner or 32
    try:
        from . import rllib
    except ModuleNotFoundError as e:
        if e.name != "ray":
            raise
        print(f"python -m osteodrill train --backend rllib: {e}", file=sys.stderr)
        return 2
    return rllib.main(args)


def versions() -> str:
    """The package's version and the server's that it would start (its own ``--version``)."""
    from . import __version__

    try:
        binary = find_server_binary()
    except ServerNotFoundError as e:
        return f"osteodrill {__version__}\nosteodrill-server: not found ({e})"
    r = subprocess.run([str(binary), "--version"], capture_output=True, text=True, timeout=60)
    server = r.stdout.strip() if r.returncode == 0 else f"osteodrill-server did not run: {r.stderr.strip()[:200]}"
    return f"osteodrill {__version__}\n{server} ({binary})"


class _Version(argparse.Action):
    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="print the package's and the server's versions and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(versions())
        parser.exit()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m osteodrill", description="osteodrill: bone-drilling RL environments")
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="paper scenarios, a short PPO training, and a seeded evaluation table")
    d.add_argument("--out", default="out", help="directory for CSVs and plots (default: out)")
    d.add_argument("--timesteps", type=_count(1), default=500_000, help="PPO training steps (default: 500000, about a minute)")
    d.add_argument("--num-envs", type=_count(1), default=64, help="training envs (default: 64)")
    d.add_argument("--eval-episodes", type=_count(1), default=200, help="evaluation episodes (default: 200)")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_needing_extras(demo))
    b = sub.add_parser("bench-detectors", help="benchmark breakthrough detectors on seeded bones")
    b.add_argument("--episodes", type=_count(1), default=1000, help="episodes per detector, split over the site variants (default: 1000)")
    b.add_argument("--seed", type=int, default=0, help="first seed (default: 0)")
    b.add_argument("--detectors", type=_names(BUILTIN), default=None, help=f"comma-separated built-ins (default: all: {','.join(BUILTIN)})")
    b.add_argument("--sites", type=_names(SITES), default=None, help=f"comma-separated site presets (default: all: {','.join(SITES)})")
    b.add_argument("--no-osteoporotic", action="store_true", help="leave out the osteoporotic variants")
    b.add_argument("--latency", type=float, default=0.01, help="stop latency after an alarm, s (default: 0.01, robotic)")
    b.add_argument("--out", default="out/detectors", help="directory for JSON and plots (default: out/detectors)")
    _ray_flag(b)
    b.set_defaults(func=_needing_extras(bench_detectors))
    e = sub.add_parser("evaluate", help="evaluate FeedControl policies (baselines or trained models) on seeded bones")
    e.add_argument("policy", nargs="+", type=_policy, help=f"{', '.join(POLICIES)}, or the path of a model saved by train (model.zip)")
    e.add_argument("--episodes", type=_count(1), default=200, help="bones (default: 200)")
    e.add_argument("--seed", type=int, default=1_000_000_000, help="first seed (default: 1000000000, held out from training)")
    e.add_argument("--site", default="generic", choices=[*SITES, "mixed"], help="bone site preset (default: generic)")
    e.add_argument("--num-envs", type=_count(1), default=64, help="envs stepped together (default: 64); results do not depend on it")
    e.add_argument("--json", default=None, help="also write the summaries to this JSON file")
    _ray_flag(e)
    e.set_defaults(func=_needing_extras(evaluate_command))
    v = sub.add_parser("validate", help="write the validation report: the model beside published measurements, and the haptic experiment")
    v.add_argument("--out", default="out/validation", help="directory for report.md, report.json and the figures (default: out/validation)")
    v.add_argument("--bones", type=_count(2), default=1000, help="seeded bones per distribution and per haptic arm (default: 1000, about a minute)")
    v.add_argument("--seed", type=int, default=0, help="first seed of the haptic experiment (default: 0)")
    v.add_argument("--config", type=_file, default=None, help="TOML file overriding model parameters (e.g. [finger] torque_jnd = 0.2)")
    v.set_defaults(func=validate_command)
    t = sub.add_parser("train", help="train a feed-rate policy or a breakthrough detector with Stable-Baselines3 (or RLlib) and evaluate it")
    t.add_argument("--backend", default="sb3", choices=["sb3", "rllib"],
                   help="sb3: Stable-Baselines3 PPO over one vector env (default); rllib: RLlib PPO (new API stack) on a Ray cluster, "
                        "FeedControl only, with the same evaluation table")
    t.add_argument("--task", default="FeedControl", choices=["FeedControl", "Breakthrough"],
                   help="FeedControl (table beside the baselines) or Breakthrough (table beside the built-in detectors)")
    t.add_argument("--algo", default="ppo", choices=["ppo"])
    t.add_argument("--timesteps", type=_count(1), default=3_000_000, help="environment steps (default: 3000000)")
    t.add_argument("--num-envs", type=_count(1), default=None, help="sb3: training envs (default: 64)")
    t.add_argument("--num-env-runners", type=_count(0), default=None,
                   help="rllib: Ray env runners, one CPU each; 0 samples on the driver (default: 2). Refused with --backend sb3")
    t.add_argument("--num-envs-per-runner", type=_count(1), default=None,
                   help="rllib: envs of each runner's one vector env, one RPC per batch step (default: 32). Refused with --backend sb3")
    t.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="rllib: the Ray cluster to join (auto, host:port, ray://...; default: $RAY_ADDRESS, else a new local "
                        "instance on 127.0.0.1). Refused with --backend sb3")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--eval-episodes", type=_count(0), default=1000,
                   help="held-out episodes: per site preset (FeedControl), in all (Breakthrough); 0 skips (default: 1000)")
    t.add_argument("--detector", action="append", help="Breakthrough: a supervised detector (train-detector's detector.pt) to add to the table")
    t.add_argument("--out", default=None,
                   help="directory for logs, checkpoints, model and plots (default: out/train, out/train-breakthrough; out/train-rllib)")
    t.set_defaults(func=_needing_extras(lambda a: train_command(a, t)))
    s = sub.add_parser("train-detector", help="fit a supervised breakthrough detector on labelled windows and benchmark it")
    s.add_argument("--episodes", type=_count(1), default=2000, help="training bones, split over the site variants (default: 2000)")
    s.add_argument("--epochs", type=_count(1), default=20, help="passes over the dataset (default: 20)")
    s.add_argument("--seed", type=int, default=0, help="first training seed and the torch seed (default: 0)")
    s.add_argument("--eval-episodes", type=_count(0), default=1000, help="held-out bones for the table; 0 skips (default: 1000)")
    s.add_argument("--out", default="out/train-detector", help="directory for detector.pt and the report (default: out/train-detector)")
    s.set_defaults(func=_needing_extras(lambda a: __import__("osteodrill.supervised", fromlist=["main"]).main(a)))
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except OsteodrillError as e:
        # What the server refused (naming the field) or could not do, and a missing server
        # binary: the user's to fix, so a line, not a traceback.
        print(f"python -m osteodrill {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
