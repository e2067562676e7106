"""Benchmark drill-breakthrough detectors on seeded bones.

A detector is one of:

- the name of a built-in (:data:`BUILTIN`), run by the server at 1 kHz on the sensor
  readings (parameters: the ``[detector]`` table, documented in the server's
  ``osteodrill_sim::tasks::detector``);
- a Python callable ``detector(window) -> alarm``: ``window`` is shape (N, 10, 5) — every
  1 kHz sample of the last 10 ms of thrust_n, torque_nm, omega_rad_s, current_a, depth_m,
  in SI units (the observation's window times the sensors' full scales) — and ``alarm`` a
  length-N array of bools; with an optional ``reset(mask)`` for per-env state. A callable
  with ``takes_observation = True`` gets the whole Breakthrough-v5 observation (N, 71)
  instead: the window over the full scales and the remembered features (see
  :func:`osteodrill.eval.datasets.feature_names`);
- a policy on the ``Breakthrough`` task (an SB3 model: action 1 is the alarm).

An alarm stops the drill after ``stop_latency_s`` (0.01 s: a robotic stop; 0.2 s: a surgeon
told by an alarm). ``"none"`` is the hand alone: it lets go a reaction time after it feels
the thrust drop.

    from osteodrill.eval.detectors import benchmark
    result = benchmark(["thrust_threshold", "kalman", my_detector], episodes=1000, seed=0)
    print(result.table())

Each (detector, bone variant) runs episode 0 of seeds ``seed … seed + n − 1``: the same seeds
give the same table, bit for bit.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import math

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, as a package
    import tomli as tomllib  # type: ignore[no-redef]
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ..core.client import Client
from ..core.server import Server, server_or_shared
from .evaluation import Job, as_policy, evaluate, run
from .records import BUILTIN, builtin_detector, job_entry

#: Signals per haptic cycle in the window, and remembered features after it (Breakthrough-v5).
SIGNALS = 5
FEATURES = 21

SITES = ("generic", "femur", "tibia", "humerus", "pedicle")
#: The osteoporosis factor range of the osteoporotic variants (docs/model.md §4: 0.5–1).
OSTEOPOROTIC = (0.5, 0.7)

METRICS = (
    "episodes",
    "detection_rate",
    "false_alarm_rate",
    "miss_rate",
    "overshoot_mean_mm",
    "overshoot_p50_mm",
    "overshoot_p95_mm",
    "overshoot_max_mm",
    "latency_mean_ms",
    "latency_p95_ms",
)


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Detector metrics of Breakthrough episode records (as ``evaluate`` returns them).

    - detection: the stop came after breakthrough onset and before the critical structure;
    - false alarm: the stop came before onset;
    - miss: the critical structure was reached;
    - overshoot: depth past breakthrough completion at rest, over all episodes that were not
      false alarms (a miss counts with the depth it reached);
    - latency: stop decision minus onset time, over detections.
    """
    n = len(records)
    fa = np.array([bool(r["false_alarm"]) for r in records])
    miss = np.array([bool(r["injury"]) for r in records])
    alarm = np.array([math.isfinite(r["alarm_time_s"]) for r in records])
    detected = alarm & ~fa & ~miss
    over = np.array([r["overshoot_m"] for r in records])[~fa] * 1e3
    latency = np.array([r["alarm_time_s"] - r["onset_time_s"] for r in records])[detected] * 1e3

    def pct(a, q):
        return float(np.percentile(a, q)) if a.size else float("nan")

    return {
        "episodes": n,
        "detection_rate": float(detected.mean()) if n else float("nan"),
        "false_alarm_rate": float(fa.mean()) if n else float("nan"),
        "miss_rate": float(miss.mean()) if n else float("nan"),
        "overshoot_mean_mm": float(over.mean()) if over.size else float("nan"),
        "overshoot_p50_mm": pct(over, 50),
        "overshoot_p95_mm": pct(over, 95),
        "overshoot_max_mm": float(over.max()) if over.size else float("nan"),
        "latency_mean_ms": float(latency.mean()) if latency.size else float("nan"),
        "latency_p95_ms": pct(latency, 95),
    }


def window_scales(config_toml: str) -> np.ndarray:
    """The full scales FS = max(|min|, |max|) of the five window signals, from a session's
    effective configuration (``Session.config_toml``)."""
    sensors = tomllib.loads(config_toml)["sensors"]
    return np.array(
        [max(abs(sensors[k]["min"]), abs(sensors[k]["max"])) for k in ("thrust_n", "torque_nm", "speed_rad_s", "current_a", "position_m")]
    )


class _CallableDetector:
    """A window → alarm callable as a Breakthrough policy (alarm → action 1)."""

    def __init__(self, fn):
        self.fn = fn
        self.reset = getattr(fn, "reset", None)
        self.scales: np.ndarray | None = None

    def bind(self, envs) -> None:
        """Takes the window's full scales from the environments' session (``evaluate`` calls
        it), and hands the envs to a detector that binds too (one that looks ahead from their
        snapshots: ``examples/lookahead_detector.py``)."""
        self.scales = window_scales(envs.session.config_toml)
        if callable(getattr(self.fn, "bind", None)):
            self.fn.bind(envs)

    def __call__(self, obs):
        if getattr(self.fn, "takes_observation", False):
            return np.asarray(self.fn(obs), dtype=bool).astype(np.int64)
        if self.scales is None:
            raise RuntimeError("a window detector needs bind(envs) before its first call")
        n = obs.shape[0]
        window_len = (obs.shape[1] - FEATURES) // SIGNALS * SIGNALS
        window = obs[:, :window_len].reshape(n, -1, SIGNALS).astype(np.float64) * self.scales
        return np.asarray(self.fn(window), dtype=bool).astype(np.int64)


#: The policy of the built-in detectors' jobs (:func:`~osteodrill.eval.records.builtin_detector`),
#: looked up here when a benchmark runs (benchmarks/episodes.py swaps it for a stepped one).
_continue = builtin_detector


def detector_name(d) -> str:
    if isinstance(d, str):
        return d
    return getattr(d, "name", None) or getattr(d, "__name__", None) or type(d).__name__


@dataclasses.dataclass
class DetectorBenchmark:
    """Records per (detector, variant), and the metrics per detector overall and per variant."""

    records: dict[str, dict[str, list[dict[str, Any]]]]
    summary: dict[str, dict[str, float]]
    by_variant: dict[str, dict[str, dict[str, float]]]
    settings: dict[str, Any]
    #: The configuration tables each (detector, variant) ran with: what replays its records.
    tables: dict[str, dict[str, dict[str, Any]]] = dataclasses.field(default_factory=dict)

    def replayable(self) -> list[dict[str, Any]]:
        """The records as :func:`osteodrill.eval.records.write` takes them: per (detector,
        variant), the task, the detector's name and the tables it ran with."""
        return [
            job_entry("Breakthrough", name, self.tables[name][v], recs, label=f"{name} / {v}")
            for name, by in self.records.items()
            for v, recs in by.items()
        ]

    def table(self) -> str:
        cols = [
            "detection_rate",
            "false_alarm_rate",
            "miss_rate",
            "overshoot_mean_mm",
            "overshoot_p50_mm",
            "overshoot_p95_mm",
            "overshoot_max_mm",
            "latency_mean_ms",
        ]
        short = ["detect", "false_al", "miss", "os_mean", "os_p50", "os_p95", "os_max", "lat_ms"]
        width = max(len(k) for k in self.summary)
        lines = [f"{'detector':<{width}}  {'n':>6}  " + "  ".join(f"{s:>8}" for s in short)]
        for name, m in self.summary.items():
            lines.append(
                f"{name:<{width}}  {m['episodes']:>6}  " + "  ".join(f"{m[c]:>8.3f}" if "rate" in c else f"{m[c]:>8.2f}" for c in cols)
            )
        return "\n".join(lines)

    def to_json(self) -> str:
        return json.dumps({"settings": self.settings, "summary": self.summary, "by_variant": self.by_variant}, indent=2, allow_nan=True)


def variants(sites: Iterable[str], osteoporotic: bool) -> list[tuple[str, dict]]:
    out = []
    for site in sites:
        # Each variant says whether its bones are osteoporotic: the default bones mix both (half each).
        out.append((site, {"site": site, "osteoporotic_share": 0.0}))
        if osteoporotic:
            out.append((f"{site}-osteoporotic", {"site": site, "osteoporosis": list(OSTEOPOROTIC), "osteoporotic_share": 1.0}))
    return out


def benchmark(
    detectors: Iterable = BUILTIN,
    episodes: int = 1000,
    seed: int = 0,
    sites: Iterable[str] = SITES,
    osteoporotic: bool = True,
    stop_latency_s: float = 0.01,
    num_envs: int = 200,
    server: Server | None = None,
    progress: bool = False,
    config: dict | None = None,
    ray: bool | str = False,
) -> DetectorBenchmark:
    """Runs every detector over ``episodes`` seeded bones, split evenly over the site presets
    (and their osteoporotic variants). ``config``: further configuration tables, applied to
    every run (e.g. ``{"sensors": {"noise_scale": 2.0}}``). ``ray``: shard every detector ×
    variant over a Ray cluster, as ``evaluate(..., ray=...)`` (the same records, bit for bit)."""
    detectors = list(detectors)
    vs = variants(sites, osteoporotic)
    per = max(1, episodes // len(vs))
    jobs, names = [], []
    for d in detectors:
        if isinstance(d, str):
            if d not in BUILTIN:
                raise ValueError(f"unknown built-in detector {d!r}; known: {BUILTIN}")
            policy, kind = _continue, d
        elif hasattr(d, "predict"):
            policy, kind = d, "none"
        else:
            policy, kind = _CallableDetector(d), "none"
        for vname, bone in vs:
            tables = {k: dict(v) for k, v in (config or {}).items()}
            tables.setdefault("bone", {}).update(bone)
            tables.setdefault("detector", {})["kind"] = kind
            tables.setdefault("breakthrough", {})["stop_latency_s"] = stop_latency_s
            jobs.append(Job(policy, "Breakthrough", list(range(seed, seed + per)), min(num_envs, per), tables=tables))
            names.append((detector_name(d), vname))
    results = run(jobs, server=server, progress=progress, ray=ray, title="bench-detectors")
    records: dict[str, dict[str, list]] = {}
    by_variant: dict[str, dict[str, dict[str, float]]] = {}
    tables_of: dict[str, dict[str, dict]] = {}
    for (name, vname), recs, job in zip(names, results, jobs):
        records.setdefault(name, {})[vname] = recs
        tables_of.setdefault(name, {})[vname] = job.tables
        by_variant.setdefault(name, {})[vname] = summarize(recs)
    summary = {name: summarize([r for v in recs.values() for r in v]) for name, recs in records.items()}
    settings = {
        "episodes_per_variant": per,
        "seed": seed,
        "variants": [v for v, _ in vs],
        "stop_latency_s": stop_latency_s,
        "config": config or {},
    }
    return DetectorBenchmark(records, summary, by_variant, settings, tables_of)


def plunge_distribution(episodes: int = 500, seed: int = 0, server: Server | None = None) -> dict[str, Any]:
    """The hand alone (no detector) on the generic preset with the critical structure moved
    out of reach (40 mm), so no plunge is cut short: the plunge depth past breakthrough
    completion, and the hand parameters that produce it (docs/model.md §4: 5–13 mm measured for
    experienced hands)."""
    tables = {"bone": {"site": "generic", "osteoporotic_share": 0.0, "critical_distance_m": [0.04, 0.04]}, "detector": {"kind": "none"}}
    with server_or_shared(server) as server:
        # One batch of all the hands (up to 1024): the do-nothing policy gives the same records
        # in any batch, and one batch is one round trip per step instead of one per step per refill.
        ev = evaluate(_continue, "Breakthrough", range(seed, seed + episodes), num_envs=min(1024, episodes), server=server, config=tables)
        # The hand as the server has it (its effective configuration), not a copy of the defaults.
        client = Client(server.address, server=server)
        session = client.create_session("Breakthrough", 1, config=tables)
        hand = tomllib.loads(session.config_toml)["hand"]
        session.close()
        client.close()
    depth = np.array([r["overshoot_m"] for r in ev.records]) * 1e3
    return {
        "episodes": episodes,
        "p5_mm": float(np.percentile(depth, 5)),
        "p50_mm": float(np.percentile(depth, 50)),
        "p95_mm": float(np.percentile(depth, 95)),
        "mean_mm": float(depth.mean()),
        "max_mm": float(depth.max()),
        "within_5_13_mm": float(((depth >= 5) & (depth <= 13)).mean()),
        "hand": hand,
        "depths_mm": depth.tolist(),
    }


def plot_overshoot(result: DetectorBenchmark, path) -> None:
    """Box plot of the overshoot past breakthrough per detector (false alarms left out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result.records)
    data = [[r["overshoot_m"] * 1e3 for v in result.records[n].values() for r in v if not r["false_alarm"]] or [0.0] for n in names]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.boxplot(data, whis=(5, 95), showfliers=True, flierprops={"markersize": 2})
    ax.set_xticks(range(1, len(names) + 1), names, rotation=15)
    ax.set_ylabel("overshoot past breakthrough completion [mm]")
    ax.set_title(
        f"Overshoot per detector ({result.settings['episodes_per_variant']} bones × {len(result.settings['variants'])} variants, "
        f"stop latency {result.settings['stop_latency_s'] * 1e3:.0f} ms; whiskers 5–95 %)"
    )
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_trace(
    detectors: Sequence, path, seed: int = 0, site: str = "generic", stop_latency_s: float = 0.01, server: Server | None = None
) -> None:
    """One bone's thrust against time with no detector, each detector's alarm marked (from its
    own run on the same bone, identical up to its alarm), and the true breakthrough shaded."""
    import gymnasium
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..envs.gym import OsteodrillVectorEnv

    def run(kind, policy):
        envs = OsteodrillVectorEnv(
            "Breakthrough",
            num_envs=1,
            server=server,
            autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED,
            bone={"site": site},
            detector={"kind": kind},
            breakthrough={"stop_latency_s": stop_latency_s},
        )
        obs, _ = envs.reset(seed=[seed])
        if hasattr(policy, "bind"):
            policy.bind(envs)
        if hasattr(policy, "reset") and callable(policy.reset):
            policy.reset(None)
        thrust_fs = window_scales(envs.session.config_toml)[0]
        thrust, times, info_last, complete_t = [], [], None, math.nan
        t = 0.0
        while True:
            a = np.asarray(policy(obs)).astype(np.int64)
            obs, _, term, trunc, info = envs.step(a)
            window = obs[0, : (obs.shape[1] - FEATURES)].reshape(-1, SIGNALS)
            thrust.extend((window[:, 0] * thrust_fs).tolist())
            times.extend(t + 1e-3 * (k + 1) for k in range(window.shape[0]))
            t = float(info["time_s"][0])
            if math.isnan(complete_t) and info["breakthrough_complete"][0]:
                complete_t = t
            info_last = {k: v[0].item() for k, v in info.items() if not k.startswith("_")}
            if term[0] or trunc[0]:
                break
        envs.close()
        return np.array(times), np.array(thrust), info_last, complete_t

    # The hand alone, then each detector on the same bone: the built-ins' runs side by side
    # (their policy keeps no state), any other on this thread.
    plan = [("none", _continue)]
    marked = [d for d in detectors if detector_name(d) != "none"]
    for d in marked:
        plan.append((d, _continue) if isinstance(d, str) else ("none", as_policy(d) if hasattr(d, "predict") else _CallableDetector(d)))
    with concurrent.futures.ThreadPoolExecutor(len(plan), thread_name_prefix="osteodrill-trace") as pool:
        side = [pool.submit(run, kind, policy) if getattr(policy, "thread_safe", False) else None for kind, policy in plan]
        runs = [f.result() if f is not None else run(kind, policy) for f, (kind, policy) in zip(side, plan)]
    t, f, info, complete_t = runs[0]
    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.plot(t, f, lw=0.6, color="0.35", label="thrust reading (no detector)")
    ax.axvspan(
        info["onset_time_s"],
        complete_t if math.isfinite(complete_t) else t[-1],
        color="tab:red",
        alpha=0.15,
        label="breakthrough (onset → completion)",
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (d, (_, _, dinfo, _)) in enumerate(zip(marked, runs[1:])):
        name = detector_name(d)
        if math.isfinite(dinfo["alarm_time_s"]):
            ax.axvline(dinfo["alarm_time_s"], color=colours[k % len(colours)], lw=1.2, ls="--", label=f"{name} alarm")
    lo = max(0.0, info["onset_time_s"] - 3.0)
    ax.set_xlim(lo, t[-1] + 0.05)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("thrust [N]")
    ax.set_title(f"Breakthrough, seed {seed}, {site} bone: alarms against the true breakthrough")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
