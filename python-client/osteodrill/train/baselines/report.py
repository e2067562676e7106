"""``baselines report``: the results file as the docs' table and figures.

Each row of a table is one (algorithm, hyperparameters, budget) over its seeds: the
interquartile mean (IQM, the mean of the middle half of the seeds' values: 25 % cut from each
end, as ``scipy.stats.trim_mean``) with a 95 % stratified-bootstrap percentile interval, as
rliable computes them (``rliable.library.get_interval_estimates`` with
``rliable.metrics.aggregate_iqm``; one task per metric, so the strata are the one task's
seeds). Where rliable does not import, the same statistics are computed with numpy (and the
page says so). The bootstrap's generator is seeded per (row, metric): the page is the same
for the same file.
"""

from __future__ import annotations

import pathlib
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ...eval.tables import LATENCIES_S
from .runner import RESULTS, read

#: Bootstrap replications per interval (rliable's default for its profiles; its 50000 for
#: intervals costs ~10 s per interval with five seeds, for a change in the third decimal).
REPS = 2000
CONFIDENCE = 0.95

FAST, SLOW = (f"{latency:g}" for latency in LATENCIES_S)

#: Each task's columns: (heading, the value in a row's metrics, digits).
COLUMNS: dict[str, list[tuple[str, Callable[[Mapping[str, Any]], float], int]]] = {
    "FeedControl": [
        ("success", lambda m: m["success_rate"], 3),
        ("injury", lambda m: m["injury_rate"], 3),
        ("necrosis", lambda m: m["necrosis_rate"], 3),
        ("overshoot mm", lambda m: m["overshoot_mean_mm"], 2),
    ],
    "Breakthrough": [
        (f"detection {LATENCIES_S[0] * 1e3:.0f} ms", lambda m: m[FAST]["detection_rate"], 3),
        (f"false alarms {LATENCIES_S[0] * 1e3:.0f} ms", lambda m: m[FAST]["false_alarm_rate"], 3),
        (f"overshoot mm {LATENCIES_S[0] * 1e3:.0f} ms", lambda m: m[FAST]["overshoot_mean_mm"], 2),
        (f"detection {LATENCIES_S[1]:g} s", lambda m: m[SLOW]["detection_rate"], 3),
        (f"false alarms {LATENCIES_S[1]:g} s", lambda m: m[SLOW]["false_alarm_rate"], 3),
        (f"overshoot mm {LATENCIES_S[1]:g} s", lambda m: m[SLOW]["overshoot_mean_mm"], 2),
        (f"score {LATENCIES_S[0] * 1e3:.0f} ms", lambda m: m[FAST]["score"], 2),
    ],
}

#: The score each task's performance profile is drawn over (a rate in [0, 1]).
PROFILE = {
    "FeedControl": ("held-out success rate", lambda m: m["success_rate"]),
    "Breakthrough": (f"held-out detection rate at {LATENCIES_S[0] * 1e3:.0f} ms", lambda m: m[FAST]["detection_rate"]),
}


# ---------------------------------------------------------------- statistics


def _rliable():
    """rliable's ``library`` and ``metrics``, or None where it does not import (not installed,
    or its ``arch`` < 8 with pandas 3, which fails at import)."""
    try:
        from rliable import library, metrics

        return library, metrics
    except (ImportError, TypeError):
        return None


def iqm(scores: Sequence[float]) -> float:
    """The interquartile mean: ``int(n / 4)`` values cut from each end of the sorted scores,
    the rest averaged (``scipy.stats.trim_mean(scores, 0.25)``)."""
    x = np.sort(np.asarray(scores, dtype=float).ravel())
    k = int(0.25 * len(x))
    return float(x[k : len(x) - k].mean())


def _numpy_interval(scores: np.ndarray, reps: int, size: float, seed: int) -> tuple[float, float]:
    """The percentile bootstrap interval of the IQM, seeds resampled with replacement."""
    rng = np.random.RandomState(seed)
    n = len(scores)
    samples = np.sort(scores[rng.randint(n, size=(reps, n))], axis=1)
    k = int(0.25 * n)
    stats = samples[:, k : n - k].mean(axis=1)
    tail = (1 - size) / 2 * 100
    lo, hi = np.percentile(stats, [tail, 100 - tail])
    return float(lo), float(hi)


def interval(scores: Sequence[float], reps: int = REPS, size: float = CONFIDENCE, seed: int = 0, use_rliable: bool | None = None):
    """``(iqm, low, high, by)``: the IQM of ``scores`` (one per seed) and its ``size``
    stratified-bootstrap percentile interval, computed ``by`` ``"rliable"`` or ``"numpy"``
    (``use_rliable``: None, rliable where it imports)."""
    x = np.asarray(scores, dtype=float).ravel()
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan"), "none"
    lib = _rliable() if use_rliable in (None, True) else None
    if use_rliable is True and lib is None:
        raise ModuleNotFoundError("rliable does not import: pip install 'osteodrill[baselines]'", name="rliable")
    if len(x) == 1 or np.all(x == x[0]):
        v = float(x[0]) if len(x) == 1 else iqm(x)
        return v, v, v, "rliable" if lib is not None else "numpy"
    if lib is None:
        return (iqm(x), *_numpy_interval(x, reps, size, seed), "numpy")
    library, metrics = lib
    # rliable's StratifiedBootstrap draws its resamples from numpy's global generator (its
    # random_state goes to arch, which its update_indices does not use): seeded here, and
    # given back as it was, so that the page is the same for the same file.
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # arch: random_state is deprecated
            point, ci = library.get_interval_estimates(
                {"row": x[:, None]},
                lambda s: np.array([metrics.aggregate_iqm(s)]),
                reps=reps,
                confidence_interval_size=size,
                random_state=np.random.RandomState(seed),
            )
    finally:
        np.random.set_state(state)
    return float(point["row"][0]), float(ci["row"][0][0]), float(ci["row"][1][0]), "rliable"


# ---------------------------------------------------------------- grouping


def label(row: Mapping[str, Any]) -> str:
    if row.get("kind") == "reference":
        return row["algo"]
    return f"{row['algo']} ({row['hyperparams']})"


def groups(rows: Iterable[Mapping[str, Any]], task: str) -> dict[tuple, list[Mapping[str, Any]]]:
    """Rows of ``task`` by (env id, algorithm, hyperparameters, asked timesteps), learned
    rows first in the file's order, then the references; each group's rows by seed."""
    out: dict[tuple, list[Mapping[str, Any]]] = {}
    for r in rows:
        if r["task"] != task:
            continue
        out.setdefault((r["env_id"], r["algo"], r["hyperparams"], int(r["timesteps"])), []).append(r)
    for k in out:
        out[k] = sorted(out[k], key=lambda r: r["seed"])
    learned = [k for k in out if out[k][0].get("kind") != "reference"]
    refs = [k for k in out if out[k][0].get("kind") == "reference"]
    return {k: out[k] for k in learned + refs}


def _cell(v: tuple[float, float, float, str], digits: int, n: int) -> str:
    point, lo, hi, _ = v
    if not np.isfinite(point):
        return "–"
    if n == 1:
        return f"{point:.{digits}f}"
    return f"{point:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def table(rows: Sequence[Mapping[str, Any]], task: str, reps: int = REPS, use_rliable: bool | None = None) -> tuple[str, set[str]]:
    """The task's markdown table and the methods (``rliable``/``numpy``) that computed it."""
    heads = [h for h, _, _ in COLUMNS[task]]
    lines = [
        "| row | env id | library | seeds | env steps | wall s (median) | " + " | ".join(heads) + " |",
        "|" + "---|" * (6 + len(heads)),
    ]
    by: set[str] = set()
    for i, ((eid, _algo, _hp, _asked), rs) in enumerate(groups(rows, task).items()):
        n = len(rs)
        cells = []
        for j, (_, get, digits) in enumerate(COLUMNS[task]):
            v = interval([get(r["metrics"]) for r in rs], reps=reps, seed=1000 * i + j, use_rliable=use_rliable)
            by.add(v[3])
            cells.append(_cell(v, digits, n))
        steps = sorted({int(r["env_steps"]) for r in rs})
        unfinished = sum(not r.get("finished", True) for r in rs)
        budget = "–" if rs[0].get("kind") == "reference" else (f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,}–{steps[-1]:,}")
        if unfinished:
            budget += f" ({unfinished} stopped by the wall-time limit)"
        wall = "–" if rs[0].get("kind") == "reference" else f"{np.median([r['wall_s'] for r in rs]):.0f}"
        seeds = f"{n}" if rs[0].get("kind") != "reference" or rs[0]["algo"] == "random" else "1 (deterministic)"
        lib = f"{rs[0]['library']} {rs[0]['library_version']}"
        lines.append(f"| {label(rs[0])} | {eid} | {lib} | {seeds} | {budget} | {wall} | " + " | ".join(cells) + " |")
    return "\n".join(lines), by - {"none"}


def per_site(rows: Sequence[Mapping[str, Any]]) -> str:
    """FeedControl's held-out success per site preset: the IQM over each row's seeds."""
    gs = groups(rows, "FeedControl")
    if not gs:
        return ""
    sites = list(next(iter(gs.values()))[0]["metrics"]["per_site"])
    lines = ["| row | " + " | ".join(sites) + " |", "|" + "---|" * (1 + len(sites))]
    for rs in gs.values():
        lines.append(
            f"| {label(rs[0])} | "
            + " | ".join(f"{iqm([r['metrics']['per_site'][s]['success_rate'] for r in rs]):.3f}" for s in sites)
            + " |"
        )
    return "\n".join(lines)


def datasets_table(rows: Sequence[Mapping[str, Any]], task: str) -> str:
    """The datasets the task's offline rows trained on: their Minari ids, size and score
    (from the first row of each dataset); empty if the task has none."""
    seen: dict[str, Mapping[str, Any]] = {}
    for r in rows:
        if r["task"] == task and r.get("kind") == "offline" and "dataset" in r:
            seen.setdefault(r["hyperparams"], r)
    if not seen:
        return ""
    lines = ["| dataset | Minari ids | episodes | transitions | mean return | success |", "|---|---|---|---|---|---|"]
    for name, r in seen.items():
        d = r["dataset"]
        ids = ", ".join(f"`{i}`" for i in r["datasets"])
        lines.append(f"| {name} | {ids} | {d['episodes']} | {d['transitions']:,} | {d['mean_return']:.2f} | {d['success_rate']:.3f} |")
    return "\n".join(lines)


# ---------------------------------------------------------------- figures


def plot_profile(rows: Sequence[Mapping[str, Any]], task: str, path: pathlib.Path) -> bool:
    """The performance profile (share of a row's runs scoring above τ, for τ in [0, 1]) of
    each row with runs, drawn by ``rliable.plot_utils``; False where rliable is missing."""
    lib = _rliable()
    if lib is None:
        return False
    library, _ = lib
    import matplotlib
    from rliable import plot_utils

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    what, get = PROFILE[task]
    taus = np.linspace(0.0, 1.0, 101)
    profiles = {}
    for rs in groups(rows, task).values():
        scores = np.array([get(r["metrics"]) for r in rs])[:, None]
        # The point estimate only (rliable's run_score_deviation): no bootstrap band, so the
        # figure, like the table, is the same for the same file.
        profiles[label(rs[0])] = np.array([library.run_score_deviation(scores, tau) for tau in taus])
    if not profiles:
        return False
    fig, ax = plt.subplots(figsize=(9, 5))
    colours = dict(zip(profiles, plt.rcParams["axes.prop_cycle"].by_key()["color"] * 10))
    plot_utils.plot_performance_profiles(
        profiles, taus, ax=ax, colors=colours, xlabel=f"{what} (τ)", ylabel="fraction of runs with score > τ", figsize=None
    )
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title(f"{task}: performance profiles over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return True


def plot_curves(rows: Sequence[Mapping[str, Any]], task: str, path: pathlib.Path) -> bool:
    """Held-out validation curves (:mod:`osteodrill.train.curves`) of the rows that recorded
    them: per row the IQM over seeds at each point, against env steps (left) and training wall
    seconds (right). False if no row has a curve."""
    from ..curves import METRICS

    metric = METRICS[task][0]
    series = []
    for rs in groups(rows, task).values():
        curves = [r["curve"] for r in rs if r.get("curve")]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        steps = [float(np.mean([c[i]["steps"] for c in curves])) for i in range(n)]
        wall = [float(np.mean([c[i]["wall_s"] for c in curves])) for i in range(n)]
        y = [iqm([c[i][metric] for c in curves]) for i in range(n)]
        series.append((f"{label(rs[0])}, {len(curves)} seed{'' if len(curves) == 1 else 's'}", steps, wall, y))
    if not series:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for name, steps, wall, y in series:
        left.plot(np.array(steps) / 1e6, y, marker=".", label=name)
        right.plot(wall, y, marker=".", label=name)
    left.set_xlabel("environment steps [millions]")
    right.set_xlabel("training wall time [s]")
    left.set_ylabel(f"{metric.replace('_', ' ')} (validation bones, IQM over seeds)")
    for ax in (left, right):
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 1.02)
    left.legend(fontsize=7)
    fig.suptitle(f"{task}: learning curves")
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return True


# ---------------------------------------------------------------- the page


def report(
    results: str | pathlib.Path = RESULTS, out: str | pathlib.Path = "docs/results/baselines.md", reps: int = REPS, figures: bool = True
) -> dict[str, Any]:
    """Writes the page ``out`` (and its figures beside it, ``baselines-<task>-profile.png``,
    ``baselines-<task>-curves.png``) from ``results``; returns what it wrote and how."""
    rows = read(results)
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    parts = [
        "# Baselines",
        "",
        f"Generated by `python -m osteodrill baselines report` from `{pathlib.Path(results).as_posix()}` "
        f"({len(rows)} rows); do not edit by hand.",
        "",
        "Each row: the interquartile mean over its seeds and, in brackets, its 95 % stratified-bootstrap "
        f"interval ({reps} replications), on the tables' held-out bones. The commands: "
        "[Run the baselines](../how-to/baselines.md).",
    ]
    methods: set[str] = set()
    written = [out]
    for task in COLUMNS:
        if not any(r["task"] == task for r in rows):
            continue
        text, by = table(rows, task, reps)
        methods |= by
        parts += ["", f"## {task}", "", text]
        if task == "FeedControl":
            parts += ["", "Success per site preset (IQM over seeds):", "", per_site(rows)]
        offline = datasets_table(rows, task)
        if offline:
            parts += [
                "",
                "The offline rows (`bc`, `iql`) trained on these datasets, without stepping the env; their env steps "
                "are the dataset's transitions:",
                "",
                offline,
            ]
        if figures:
            for kind, draw in (("profile", plot_profile), ("curves", plot_curves)):
                fig = out.parent / f"baselines-{task}-{kind}.png"
                try:
                    drew = draw(rows, task, fig)
                except ModuleNotFoundError:
                    drew = False
                if drew:
                    parts += ["", f"![{task} {kind}]({fig.name})"]
                    written.append(fig)
    if not rows:
        parts += ["", "No rows yet: the table is still to be run (`python -m osteodrill baselines run`)."]
    else:
        parts += [
            "",
            f"Intervals computed with {' and '.join(sorted(methods))}"
            + (" (rliable did not import here: the same IQM and percentile bootstrap in numpy)." if methods == {"numpy"} else "."),
        ]
    out.write_text("\n".join(parts) + "\n")
    return {"written": written, "rows": len(rows), "methods": sorted(methods)}
