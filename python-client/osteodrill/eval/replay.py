"""Records that can be replayed: one episode of a benchmark or an evaluation re-simulated bit
for bit from the file its run wrote, checked against its record, and drawn.

    python -m osteodrill bench-detectors --episodes 100 --records out/records.json
    python -m osteodrill evaluate constant_feed --episodes 50 --records out/records.json
    python -m osteodrill replay out/records.json --episode 17

A records file (:mod:`.records`: its format) holds, per job (a policy on a task under some
configuration tables), the records of its episodes; episode K counts through the jobs in
order. An episode is episode 0 of its seed, so replaying it needs the job and the seed alone.
Policies that can be named replay: the built-in detectors, the FeedControl baselines, and a
model file saved by ``train`` (the path as given then; the command line loads it, a library
caller passes it).
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any

import gymnasium
import numpy as np

from ..core.server import Server, server_or_shared
from ..envs.gym import OsteodrillVectorEnv
from . import baselines
from .evaluation import Job, as_policy, episodes
from .records import BUILTIN, builtin_detector
from .records import FORMAT as FORMAT  # (the format's names, as they were here: re-exported)
from .records import episode_of as episode_of
from .records import job_entry as job_entry
from .records import write as write

BASELINES = {"constant_feed": baselines.ConstantFeedBaseline, "force_limited": baselines.ForceLimitedBaseline}


def make_policy(job: dict):
    """The policy a job names, made again: a built-in detector or a FeedControl baseline. A
    saved model is the caller's to load (``osteodrill.train.sb3.load_policy``: this layer does
    not import the learners); None then."""
    name, task = job["policy"], job["task"]
    if task == "Breakthrough" and name in BUILTIN:
        return builtin_detector  # the detector runs in the server (tables: detector.kind)
    if task == "FeedControl" and name in BASELINES:
        return BASELINES[name](1)
    return None


def same(a, b) -> bool:
    """Equal as JSON values, NaN equal to NaN (a record's time to breakthrough is NaN when none came)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return a == b


def replay(path, episode: int, out=None, server: Server | None = None, policy=None) -> dict[str, Any]:
    """Re-simulates episode ``episode`` of the records file ``path``: its record again (as the
    run computed it), whether it equals the file's bit for bit, the fields that differ, and
    with ``out`` the episode's trace drawn there (``replay_<K>.png``; needs matplotlib).
    ``policy``: the job's policy when it was a saved model (loaded by the caller)."""
    job, record = episode_of(path, episode)
    policy = policy if policy is not None else make_policy(job)
    if policy is None:
        raise ValueError(
            f"policy {job['policy']!r} of this record is not a built-in detector or baseline: load it and pass it as policy= "
            "(python -m osteodrill replay loads a saved model file itself)"
        )
    with server_or_shared(server) as server:
        seed = int(record["seed"])
        again = episodes(Job(policy, job["task"], [seed], 1, tables=job["tables"]), [seed], server=server)[0]
        # As the file holds it: through JSON (floats round-trip exactly).
        again = json.loads(json.dumps(again, allow_nan=True))
        differ = sorted(k for k in set(record) | set(again) if not same(record.get(k), again.get(k)))
        result = {
            "job": {k: job[k] for k in ("task", "policy", "label", "tables")},
            "record": record,
            "replayed": again,
            "identical": not differ,
            "differ": differ,
        }
        if out is not None:
            result["trace"] = str(draw(job, policy, seed, pathlib.Path(out) / f"replay_{episode}.png", server, record.get("alarm_time_s")))
    return result


def trace(job: dict, policy, seed: int, server: Server) -> dict[str, np.ndarray]:
    """Every step's ground truth of the episode (depth, thrust, torque, temperature, time)."""
    envs = OsteodrillVectorEnv(
        job["task"], num_envs=1, server=server, autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED, **job["tables"]
    )
    act = as_policy(policy)
    if hasattr(policy, "bind"):
        policy.bind(envs)
    if hasattr(policy, "reset") and callable(policy.reset) and not hasattr(policy, "predict"):
        policy.reset(None)
    try:
        obs, info = envs.reset(seed=[seed])
        rows = [info]
        while True:
            obs, _, term, trunc, info = envs.step(np.asarray(act(obs)))
            rows.append(info)
            if term[0] or trunc[0]:
                break
    finally:
        envs.close()
    keys = ("time_s", "depth_m", "thrust_n", "torque_nm", "temperature_c", "breakthrough_complete")
    return {k: np.array([float(r[k][0]) for r in rows]) for k in keys if k in rows[0]}


def draw(job: dict, policy, seed: int, path: pathlib.Path, server: Server | None, alarm_s: float | None = None) -> pathlib.Path:
    """The episode's thrust and depth against time, breakthrough completion and the alarm marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with server_or_shared(server) as server:
        t = trace(job, policy, seed, server)
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a.plot(t["time_s"], t["thrust_n"], lw=1, label="thrust, N")
    a.set_ylabel("thrust, N")
    b.plot(t["time_s"], 1e3 * t["depth_m"], lw=1, color="tab:orange")
    b.set_ylabel("depth, mm")
    b.set_xlabel("time, s")
    done = np.flatnonzero(t["breakthrough_complete"] > 0)
    if done.size:
        for ax in (a, b):
            ax.axvline(t["time_s"][done[0]], color="k", ls="--", lw=0.8, label="breakthrough complete")
    if alarm_s is not None and math.isfinite(alarm_s):
        for ax in (a, b):
            ax.axvline(alarm_s, color="tab:red", lw=0.8, label="alarm")
    a.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{job['task']}, {job['label']}, seed {seed} (replayed)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
