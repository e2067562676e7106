"""A Ray Tune sweep over a breakthrough detector's threshold: every trial benchmarks CUSUM
with one alarm level (``detector.cusum.threshold_n``, N; default 1000) on the same seeded
bones, in a session of its own on its node's osteodrill server, and the sweep picks the
level with the smallest mean overshoot among those whose false-alarm rate stays at or
below ``--max-false-alarm`` (default 0.1). On 100 bones (seed 0) CUSUM's false alarms stay at
6 % from 10 N to 1280 N (on these bones they do not depend on the level), while the mean overshoot falls from 2.4 mm at 1280 N to 0.7 mm at 10 N and misses
from 12 % to none: the default of 1000 N is conservative for these bones.

    python examples/tune_sweep.py --episodes 200            # a local Ray on 127.0.0.1
    python examples/tune_sweep.py --ray 127.0.0.1:6379      # a running cluster

Needs ``pip install 'osteodrill[ray]'``.
"""

from __future__ import annotations

import argparse
import pathlib

THRESHOLDS_N = [10.0, 20.0, 40.0, 80.0, 160.0, 320.0, 640.0, 1280.0]


def trial(config: dict) -> None:
    """One Tune trial: CUSUM at ``config["threshold_n"]`` on ``config["episodes"]`` bones."""
    from osteodrill.eval import detectors as det
    from ray import tune

    bench = det.benchmark(
        ["cusum"], episodes=config["episodes"], seed=config["seed"], config={"detector": {"cusum": {"threshold_n": config["threshold_n"]}}}
    )
    s = bench.summary["cusum"]
    tune.report({k: s[k] for k in ("false_alarm_rate", "miss_rate", "detection_rate", "overshoot_mean_mm", "overshoot_p95_mm")})


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=200, help="bones per trial, split over the site variants (default: 200)")
    parser.add_argument("--seed", type=int, default=0, help="first seed: every trial drills the same bones (default: 0)")
    parser.add_argument("--max-false-alarm", type=float, default=0.1, help="largest acceptable false-alarm rate (default: 0.1)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help="a running Ray cluster (default: $RAY_ADDRESS or a local Ray)")
    parser.add_argument("--out", default="out/tune", help="Tune's storage directory (default: out/tune)")
    args = parser.parse_args(argv)

    import ray
    from osteodrill import cluster

    started = cluster.init(args.ray)
    try:
        return sweep(args)
    finally:
        if started:
            ray.shutdown()


def sweep(args) -> dict:
    from osteodrill import cluster
    from ray import tune

    cluster.start_node_servers()  # one per node before the trials start, rather than by the first trial there
    tuner = tune.Tuner(
        trial,
        param_space={"threshold_n": tune.grid_search(THRESHOLDS_N), "episodes": args.episodes, "seed": args.seed},
        tune_config=tune.TuneConfig(metric="overshoot_mean_mm", mode="min"),
        run_config=tune.RunConfig(name="cusum_threshold", storage_path=str(pathlib.Path(args.out).absolute()), verbose=0),
    )
    grid = tuner.fit()
    rows = sorted(((r.config["threshold_n"], r.metrics) for r in grid if r.error is None), key=lambda row: row[0])
    if len(rows) != len(THRESHOLDS_N):
        raise SystemExit(f"{len(THRESHOLDS_N) - len(rows)} trials failed: {[str(r.error) for r in grid if r.error]}")
    print(f"{'threshold_n':>11}  {'false_al':>8}  {'miss':>6}  {'os_mean_mm':>10}  {'os_p95_mm':>9}")
    for t, m in rows:
        print(
            f"{t:>11g}  {m['false_alarm_rate']:>8.3f}  {m['miss_rate']:>6.3f}  {m['overshoot_mean_mm']:>10.2f}  {m['overshoot_p95_mm']:>9.2f}"
        )
    ok = [(m["overshoot_mean_mm"], t) for t, m in rows if m["false_alarm_rate"] <= args.max_false_alarm]
    best = min(ok)[1] if ok else None
    print(f"best threshold_n with false alarms ≤ {args.max_false_alarm:g}: {best if best is not None else 'none'}")
    return {"rows": rows, "best_threshold_n": best}


if __name__ == "__main__":
    main()
