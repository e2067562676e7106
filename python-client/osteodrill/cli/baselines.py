"""``baselines``: the standard algorithms over seeds beside the references (``run``), the docs'
table and figures from the results (``report``), the shipped hyperparameters (``hyperparams``),
an Optuna study of them (``tune``), offline methods on Minari datasets of the references
(``offline``); and ``dataset``: a Minari dataset of a reference policy's episodes."""

from __future__ import annotations

import argparse
import json
import sys

from .common import count, needing_extras

TASKS = ("FeedControl", "Breakthrough")


def _seeds(text: str) -> list[int]:
    from ..train.baselines.runner import parse_seeds

    try:
        return parse_seeds(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE``, the value read as YAML (``n_envs=8``, ``learning_rate=1e-4``, ``policy_kwargs="dict(...)"``)."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"{text!r}: give KEY=VALUE")
    k, v = text.split("=", 1)
    try:
        import yaml

        value = yaml.safe_load(v)
    except ModuleNotFoundError:
        value = json.loads(v) if v[:1] in "[{0123456789-" else v
    return k.strip(), value


def _listed(values: list[str]) -> list[str]:
    """A flag's names, given space- or comma-separated (``--algo bc iql``, ``--algo bc,iql``)."""
    return [name for text in values for name in text.split(",") if name]


def _algorithms(task: str) -> tuple[str, ...]:
    from ..train.baselines.hyperparams import TASK_ALGORITHMS

    return TASK_ALGORITHMS[task]


def run_command(args) -> int:
    from ..train.baselines import runner

    try:
        names = runner.expand_algos(args.task, _listed(args.algo))
    except ValueError as e:
        print(f"python -m osteodrill baselines run: {e}", file=sys.stderr)
        return 2
    if args.keep == "best" and not args.curve_points:
        print("python -m osteodrill baselines run: --keep best picks the best validation point: give --curve-points", file=sys.stderr)
        return 2
    overrides = {a: dict(args.set) for a in names} if args.set else None
    runner.run(
        args.task,
        names,
        args.seeds,
        results=args.results,
        which=args.hyperparams,
        timesteps=args.timesteps,
        eval_episodes=args.eval_episodes,
        curve_points=args.curve_points,
        curve_episodes=args.curve_episodes,
        overrides=overrides,
        max_wall_s=args.max_wall_s,
        torch_threads=args.torch_threads,
        threads=args.threads or None,
        progress=not args.quiet,
        eval_seed=args.eval_seed,
        keep=args.keep,
    )
    return 0


def offline_command(args) -> int:
    from ..train.baselines import offline

    methods, names = _listed(args.algo), _listed(args.dataset)
    try:
        offline.run(
            args.task,
            methods,
            names,
            args.seeds,
            args.data,
            results=args.results,
            episodes=args.episodes,
            steps=args.steps,
            eval_episodes=args.eval_episodes,
            eval_seed=args.eval_seed,
            say=(lambda _: None) if args.quiet else (lambda text: print(text, file=sys.stderr)),
        )
    except ValueError as e:
        print(f"python -m osteodrill baselines offline: {e}", file=sys.stderr)
        return 2
    return 0


def report_command(args) -> int:
    from ..train.baselines import report

    r = report.report(args.results, args.out, reps=args.reps, figures=not args.no_figures)
    # No rows, no intervals: the page then says the table is still to be run.
    by = f", intervals by {', '.join(r['methods'])}" if r["methods"] else ""
    print(f"{r['rows']} rows{by}; wrote {', '.join(map(str, r['written']))}")
    return 0


def hyperparams_command(args) -> int:
    from ..envs.gym import env_id
    from ..train.baselines import hyperparams as hps

    algos = args.algo or [a for task in TASKS for a in hps.TASK_ALGORITHMS[task]]
    for algo in dict.fromkeys(algos):
        tasks = [t for t in TASKS if algo in hps.TASK_ALGORITHMS[t]]
        ids = ", ".join(f"{env_id(t)} ({hps.name_of(algo, env_id(t), 'zoo')})" for t in tasks)
        print(f"{algo:<13} {hps.path(algo)}  {ids}")
    return 0


def tune_command(args) -> int:
    from ..envs.gym import env_id
    from ..train.baselines import tune

    storage = args.storage or f"out/tune/{args.task}-{args.algo}.log"
    best = tune.tune(
        args.task,
        args.algo,
        args.trials,
        args.timesteps,
        storage,
        seed=args.seed,
        episodes=args.curve_episodes,
        overrides=dict(args.set or []),
    )
    print(f"\nbest of {best['trials']} trials ({best['study']}, {storage}): {best['value']:.4f} with {best['params']}")
    print("its entry (copy it into the shipped file and set osteodrill_tuned to true there):\n")
    print(tune.as_yaml(env_id(args.task), best["entry"]))
    return 0


def dataset_command(args) -> int:
    from ..train.baselines import runner

    if args.policy not in runner.DATASET_POLICIES[args.task]:
        print(
            f"python -m osteodrill dataset: --policy {args.policy}: {args.task}'s are {', '.join(runner.DATASET_POLICIES[args.task])}",
            file=sys.stderr,
        )
        return 2
    try:
        _, summary = runner.write_dataset(args.task, args.policy, args.episodes, args.seed, args.out, args.dataset_id)
    except FileExistsError as e:
        print(f"python -m osteodrill dataset: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    where = f"MINARI_DATASETS_PATH={args.out} " if args.out else ""
    print(f"load it with: {where}python -c \"import minari; minari.load_dataset('{summary['dataset_id']}')\"")
    return 0


def add(sub) -> None:
    from ..eval.tables import HELD_OUT_SEED

    b = sub.add_parser("baselines", help="standard RL algorithms over seeds beside the references: run, report, hyperparams, tune")
    bsub = b.add_subparsers(dest="action", required=True)

    r = bsub.add_parser("run", help="train and evaluate (algorithm, seed) rows, appending each to the results file; rows in it are skipped")
    r.add_argument("--task", choices=TASKS, required=True)
    r.add_argument(
        "--algo",
        nargs="+",
        required=True,
        help="FeedControl: ppo a2c sac td3 tqc; Breakthrough: ppo a2c dqn qrdqn recurrentppo; both: torchppo (train's own torch PPO); the references (random, the scripted "
        "baselines, the classic detectors, the shipped policies); or learned, references, all (comma- or space-separated)",
    )
    r.add_argument("--seeds", type=_seeds, default=[0, 1, 2, 3, 4], help="0-4, 0,3,7 or 2 (default: 0-4)")
    r.add_argument("--timesteps", type=count(1), default=None, help="env steps per run (default: the hyperparameter file's n_timesteps)")
    r.add_argument(
        "--results", default="docs/results/baselines.jsonl", help="the JSON-lines results file (default: docs/results/baselines.jsonl)"
    )
    r.add_argument(
        "--hyperparams",
        choices=["zoo", "sb3-defaults"],
        default="zoo",
        help="zoo: the shipped rl-zoo3 file's entry; sb3-defaults: its environment and budget, every algorithm argument at "
        "the library's default (default: zoo)",
    )
    r.add_argument(
        "--set",
        type=_setting,
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="replace an entry of the hyperparameters (YAML value); the row's hyperparameters' name says so",
    )
    r.add_argument(
        "--eval-episodes",
        type=count(1),
        default=None,
        help=f"held-out bones from seed {HELD_OUT_SEED}: per site for FeedControl (default 200), in all for Breakthrough (default 1000)",
    )
    r.add_argument(
        "--eval-seed",
        type=int,
        default=HELD_OUT_SEED,
        help=f"first held-out seed (default: {HELD_OUT_SEED}, the tables'; another is part of the row's key)",
    )
    r.add_argument("--curve-points", type=count(0), default=0, help="held-out validation points during training (default: 0, no curve)")
    r.add_argument(
        "--keep",
        choices=("last", "best"),
        default="last",
        help="the weights evaluated: last, those training ended with; best, those of the best validation point "
        "(needs --curve-points; named +keep=best in the row) (default: last)",
    )
    r.add_argument("--curve-episodes", type=count(1), default=100, help="validation bones per curve point (default: 100)")
    r.add_argument(
        "--max-wall-s",
        type=float,
        default=None,
        help="end a run after this many training seconds; its row says it was stopped (default: none)",
    )
    r.add_argument("--threads", type=count(0), default=0, help="the embedded server's threads; 0: one per core (default: 0)")
    r.add_argument("--torch-threads", type=count(1), default=1, help="torch's threads (default: 1, the server keeps the cores)")
    r.add_argument("--quiet", action="store_true", help="no progress on stderr")
    r.set_defaults(func=needing_extras(run_command))

    p = bsub.add_parser("report", help="the docs' table (IQM over seeds, 95 %% stratified-bootstrap intervals) and figures")
    p.add_argument("--results", default="docs/results/baselines.jsonl", help="the results file (default: docs/results/baselines.jsonl)")
    p.add_argument(
        "--out", default="docs/results/baselines.md", help="the page; its figures go beside it (default: docs/results/baselines.md)"
    )
    p.add_argument("--reps", type=count(100), default=2000, help="bootstrap replications per interval (default: 2000)")
    p.add_argument("--no-figures", action="store_true", help="the table only")
    p.set_defaults(func=needing_extras(report_command))

    h = bsub.add_parser("hyperparams", help="where the shipped rl-zoo3 hyperparameter files are (for rl_zoo3.train --conf-file)")
    h.add_argument("--algo", nargs="*", default=None, help="the algorithms (default: all)")
    h.set_defaults(func=needing_extras(hyperparams_command))

    t = bsub.add_parser("tune", help="an Optuna study of one algorithm's hyperparameters, scored on validation bones (resumable)")
    t.add_argument("--task", choices=TASKS, required=True)
    t.add_argument("--algo", required=True, choices=sorted({a for task in TASKS for a in _algorithms(task)}))
    t.add_argument("--trials", type=count(1), required=True, help="finished trials the study should have")
    t.add_argument("--timesteps", type=count(1), required=True, help="env steps per trial")
    t.add_argument("--curve-episodes", type=count(1), default=200, help="validation bones scoring each trial (default: 200)")
    t.add_argument("--seed", type=int, default=0, help="the trials' training seed and the sampler's (default: 0)")
    t.add_argument("--storage", default=None, help="the study's Optuna journal file (default: out/tune/<task>-<algo>.log)")
    t.add_argument("--set", type=_setting, action="append", default=None, metavar="KEY=VALUE", help="replace an entry in every trial")
    t.set_defaults(func=needing_extras(tune_command))

    o = bsub.add_parser(
        "offline", help="behaviour cloning and IQL on Minari datasets of the references, one row per (method, dataset, seed)"
    )
    o.add_argument("--task", choices=TASKS, required=True)
    o.add_argument("--algo", nargs="+", default=["bc", "iql"], help="bc, iql (comma- or space-separated; default: both)")
    o.add_argument(
        "--dataset",
        nargs="+",
        default=["expert", "mixed"],
        help="expert: the shipped learned policy's episodes; mixed: half of them, half a weak policy's (FeedControl: random; "
        "Breakthrough: none, the hand unstopped) (default: both)",
    )
    o.add_argument("--seeds", type=_seeds, default=[0, 1, 2, 3, 4], help="0-4, 0,3,7 or 2 (default: 0-4)")
    o.add_argument("--episodes", type=count(2, 100_000), default=200, help="episodes recorded per policy (default: 200)")
    o.add_argument("--steps", type=count(1, 10_000_000), default=10_000, help="gradient steps per row (default: 10000)")
    o.add_argument(
        "--data", default="out/datasets", help="the Minari datasets' root: recorded there once, then loaded (default: out/datasets)"
    )
    o.add_argument(
        "--results", default="docs/results/baselines.jsonl", help="the JSON-lines results file (default: docs/results/baselines.jsonl)"
    )
    o.add_argument(
        "--eval-episodes",
        type=count(1),
        default=None,
        help="held-out bones: per site for FeedControl (default 200), in all for Breakthrough (default 1000)",
    )
    o.add_argument("--eval-seed", type=int, default=HELD_OUT_SEED, help=f"first held-out seed (default: {HELD_OUT_SEED}, the tables')")
    o.add_argument("--quiet", action="store_true", help="no progress on stderr")
    o.set_defaults(func=needing_extras(offline_command))

    d = sub.add_parser("dataset", help="a Minari dataset of a reference policy's episodes (offline RL)")
    d.add_argument("--task", choices=TASKS, required=True)
    d.add_argument(
        "--policy",
        required=True,
        help="FeedControl: random, constant_feed, force_limited, feed_control_ppo; Breakthrough: random, the classic detectors "
        "(none, thrust_threshold, thrust_derivative, torque_drop, kalman, cusum), shipped_ppo, shipped_supervised",
    )
    d.add_argument("--episodes", type=count(1), required=True)
    d.add_argument("--seed", type=int, default=0, help="episode k is episode 0 of seed SEED + k (default: 0)")
    d.add_argument("--out", default=None, help="the datasets' root directory (MINARI_DATASETS_PATH; default: Minari's, ~/.minari/datasets)")
    d.add_argument("--dataset-id", default=None, help="default: osteodrill/<Task>-v<N>/<policy>-v0")
    d.set_defaults(func=needing_extras(dataset_command))
