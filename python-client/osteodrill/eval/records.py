"""Records files, below the detector benchmark and the replay that both use them: the format
(:data:`FORMAT`, :func:`job_entry`, :func:`write`, :func:`episode_of`), the built-in
detectors' names (:data:`BUILTIN`) and the policy their jobs run (:func:`builtin_detector`).

A records file holds, per job (a policy on a task under some configuration tables), the
records of its episodes; episode K counts through the jobs in order. An episode is episode 0
of its seed, so replaying it needs the job and the seed alone.
"""

from __future__ import annotations

import json
import pathlib
from typing import Any

import numpy as np

FORMAT = "osteodrill-records/1"

#: The built-in detectors, run by the server (a job's ``[detector] kind``); ``"none"`` is the hand alone.
BUILTIN = ("none", "thrust_threshold", "thrust_derivative", "torque_drop", "kalman", "cusum")


def builtin_detector(obs):
    """The policy of a built-in detector's job: never the alarm (action 0, drill on), for the
    detector runs in the server (the job's tables: ``detector.kind``)."""
    return np.zeros(obs.shape[0], dtype=np.int64)


# The built-in detectors run in the server: their jobs' policy keeps no state, so their
# sessions can be stepped side by side, and never looks at the observation, so their steps
# can be sent ahead (evaluation.run, evaluation.episodes).
builtin_detector.thread_safe = True  # type: ignore[attr-defined]
builtin_detector.ignores_observation = True  # type: ignore[attr-defined]
# ... and the server runs it itself, whole episodes at a time (Session.run_episodes).
builtin_detector.server_actor = "hand"  # type: ignore[attr-defined]


def job_entry(task: str, policy: str, tables: dict, records: list[dict[str, Any]], label: str = "") -> dict[str, Any]:
    """One job of a records file: what re-runs it (task, the policy's name, the tables) and its records."""
    return {"task": task, "policy": policy, "tables": tables, "label": label or policy, "records": records}


def write(path, jobs: list[dict[str, Any]]) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"format": FORMAT, "jobs": jobs}, indent=1, allow_nan=True))
    return path


def _find(doc: dict, k: int) -> tuple[dict, dict]:
    if doc.get("format") != FORMAT:
        raise ValueError(f"not an osteodrill records file (format {doc.get('format')!r}, expected {FORMAT!r})")
    total = sum(len(j["records"]) for j in doc["jobs"])
    if not 0 <= k < total:
        raise ValueError(f"--episode {k}: the file holds episodes 0 … {total - 1}")
    for job in doc["jobs"]:
        if k < len(job["records"]):
            return job, job["records"][k]
        k -= len(job["records"])
    raise AssertionError("unreachable")


def episode_of(path, episode: int) -> tuple[dict, dict]:
    """The job and the record of episode ``episode`` of the records file ``path``."""
    return _find(json.loads(pathlib.Path(path).read_text()), int(episode))
