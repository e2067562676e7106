"""What every ``train`` route ends with: the learned policy beside the baselines (FeedControl)
or the built-in detectors (Breakthrough) on held-out bones, written as ``evaluation.json``
with its plots. The routes hand over a policy over raw observations, whatever trained it."""

from __future__ import annotations

import json
import pathlib
from typing import Any

import numpy as np

from ..core.server import Server
from ..envs.gym import env_id
from ..eval import baselines
from ..eval.evaluation import evaluate
from ..eval.tables import (
    COLUMNS,
    HELD_OUT_SEED,
    LATENCIES_S,
    SITES,
    detector_benchmarks,
    format_detector_table,
    format_table,
)


def evaluation_table(
    policy, episodes: int = 1000, sites=SITES, server: Server | None = None, progress: bool = False
) -> dict[str, dict[str, dict]]:
    """The learned ``policy`` (over raw observations; None: the baselines only) and both
    baselines on ``episodes`` held-out seeds per site preset."""
    keys = [k for k, _ in COLUMNS]
    table: dict[str, dict[str, dict]] = {}
    seeds = range(HELD_OUT_SEED, HELD_OUT_SEED + episodes)
    n = min(200, episodes)
    for site in sites:
        policies = {"constant_feed": baselines.ConstantFeedBaseline(n), "force_limited": baselines.ForceLimitedBaseline(n)}
        if policy is not None:
            policies = {"ppo": policy, **policies}
        table[site] = {}
        for name, p in policies.items():
            s = evaluate(p, "FeedControl", seeds, num_envs=n, server=server, progress=progress, bone={"site": site}).summary
            table[site][name] = {k: s[k] for k in keys}
    if len(sites) > 1:
        # The five presets weighted equally, as training draws them.
        table["all"] = {name: {k: float(np.mean([table[site][name][k] for site in sites])) for k in keys} for name in table[sites[0]]}
    return table


def plot_episode(policy, path, seed: int = HELD_OUT_SEED, server: Server | None = None) -> None:
    """One held-out episode of ``policy`` (over raw observations; None: the constant-feed
    baseline): thrust, torque, feed and trigger against depth, the layers the apex was in shaded."""
    import gymnasium
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = gymnasium.make(env_id("FeedControl"), server=server).unwrapped
    policy = policy if policy is not None else baselines.ConstantFeedBaseline(1)
    obs, info = env.reset(seed=seed)
    rows = []
    while True:
        a = np.asarray(policy(obs[None]))[0]
        obs, _, term, trunc, info = env.step(a)
        rows.append((info["depth_m"] * 1e3, obs[3], obs[5], obs[1] * 1e3, (a[1] + 1) / 2 * 0.21, info["layer"]))
        if term or trunc:
            break
    env.close()
    d, f, m, v, trig, layer = map(np.array, zip(*rows))
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    colours = {2: "#ebe1c8", 3: "#cda56e", 4: "#ebe1c8", 5: "#fac8be", 6: "#c82828"}
    for ax in axes:
        for k in range(len(d) - 1):
            if layer[k] in colours:
                ax.axvspan(d[k], d[k + 1], color=colours[int(layer[k])], alpha=0.5, lw=0)
    for ax, y, label in zip(axes, (f, m, v, trig), ("thrust [N]", "torque [N·m]", "feed [mm/s]", "trigger [rad]")):
        ax.plot(d, y, lw=1.0, color="k")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("depth [mm] (shaded: cortex, medulla, soft tissue, critical structure)")
    axes[0].set_title(f"FeedControl, held-out seed {seed}: success={info['success']}, overshoot {info['overshoot_m'] * 1e3:.2f} mm")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report(
    task: str, policy, result: dict[str, Any], out: pathlib.Path, server: Server, episodes: int, detectors=(), progress: bool = True
) -> None:
    """Prints and writes the held-out table of ``policy`` (over raw observations) after a
    run (``result``: its ``timesteps`` and ``wall_s``): FeedControl beside the baselines, per
    site preset, with one example episode; Breakthrough beside the built-in detectors and
    the supervised ``detectors`` (paths of ``detector.pt``) at both stop latencies, with the
    overshoot distribution and a trace. ``progress``: the evaluations' progress on stderr."""
    head = {"timesteps": result["timesteps"], "wall_s": result["wall_s"]}
    if task == "Breakthrough":
        from ..eval import detectors as det
        from . import supervised

        learned: dict[str, Any] = {"ppo": policy}
        for path in detectors:
            d = supervised.load(path)
            learned[d.name] = d
        benchmarks = detector_benchmarks(learned, episodes, server=server, progress=progress)
        table = {latency: b.summary for latency, b in benchmarks.items()}
        print(format_detector_table(table))
        (out / "evaluation.json").write_text(json.dumps({**head, "held_out_seed": HELD_OUT_SEED, "table": table}, indent=2))
        # The robotic latency's records: every detector on the same held-out bones.
        det.plot_overshoot(benchmarks[f"{LATENCIES_S[0]:g}"], out / "overshoot.png")
        det.plot_trace(["kalman", *learned.values()], out / "trace.png", seed=HELD_OUT_SEED, server=server)
    else:
        fc = evaluation_table(policy, episodes, server=server, progress=progress)
        print(format_table(fc))
        (out / "evaluation.json").write_text(json.dumps({**head, "table": fc}, indent=2))
        plot_episode(policy, out / "episode.png", server=server)
