"""Episodes run on the server (``RunEpisodes``): the records of the stepped loop, bit for bit.

The built-in detectors' do-nothing hand and the FeedControl baselines at their defaults are
run by the server itself (``osteodrill.eval.evaluation.episodes`` hands them over); the same
policy stepped from Python — a plain function, a subclass — is the reference.
"""

from __future__ import annotations

import json

import numpy as np
import osteodrill
import pytest
from osteodrill.core.errors import InvalidArgumentError, ResourceExhaustedError
from osteodrill.eval import baselines, detectors
from osteodrill.eval.evaluation import Job, episodes


def _stepped_hand(obs):
    """The hand alone, stepped from Python: no ``server_actor``, no stream ahead."""
    return np.zeros(obs.shape[0], dtype=np.int64)


class SteppedConstantFeed(baselines.ConstantFeedBaseline):
    """The same baseline; a subclass, so it is stepped from Python."""


class SteppedForceLimited(baselines.ForceLimitedBaseline):
    pass


def same(a: list[dict], b: list[dict]) -> bool:
    # JSON of the records: every key, in order, every float to the last bit (repr), NaN too.
    return json.dumps(a) == json.dumps(b)


@pytest.mark.parametrize("kind", detectors.BUILTIN)
def test_built_in_detectors_give_the_stepped_records(server, kind):
    seeds = list(range(40, 52))
    for latency, bone in ((0.01, {"site": "pedicle", "osteoporosis": [0.5, 0.7], "osteoporotic_share": 1.0}), (0.2, {"site": "femur"})):
        tables = {"bone": bone, "detector": {"kind": kind}, "breakthrough": {"stop_latency_s": latency}}
        # Five envs per batch for the stepped loop (refills), the server's own width for its run.
        ran = episodes(Job(detectors._continue, "Breakthrough", seeds, 5, tables=tables), seeds, server)
        stepped = episodes(Job(_stepped_hand, "Breakthrough", seeds, 5, tables=tables), seeds, server)
        assert same(ran, stepped), (kind, latency)
        assert [r["seed"] for r in ran] == seeds
    if kind == "none":  # the hand alone never alarms; some bones are plunged through
        assert all(r["alarm_time_s"] == float("inf") for r in ran)


@pytest.mark.parametrize(("policy", "reference"), [("constant_feed", SteppedConstantFeed), ("force_limited", SteppedForceLimited)])
def test_feedcontrol_baselines_give_the_stepped_records(server, policy, reference):
    cls = {"constant_feed": baselines.ConstantFeedBaseline, "force_limited": baselines.ForceLimitedBaseline}[policy]
    seeds = [3, 1_000_000_007, 3, 2**63 + 5] + list(range(100, 136))
    tables = {"bone": {"site": "mixed"}}
    assert cls(4).server_actor == policy and reference(4).server_actor is None
    ran = episodes(Job(cls(8), "FeedControl", seeds, 8, tables=tables), seeds, server)
    stepped = episodes(Job(reference(8), "FeedControl", seeds, 8, tables=tables), seeds, server)
    assert same(ran, stepped)
    # A repeated seed is the same episode; the outcomes are not all alike (the test has teeth).
    assert same([ran[0]], [ran[2]])
    assert len({(r["success"], r["injury"], r["necrosis"], r["length"]) for r in ran}) > 3


def test_a_baseline_off_its_defaults_is_stepped_from_python():
    assert baselines.ConstantFeedBaseline(2, feed_m_s=3e-3).server_actor is None
    assert baselines.ForceLimitedBaseline(2, target_thrust_n=150.0).server_actor is None
    b = baselines.ForceLimitedBaseline(2)
    b.phases.exit_fraction = 0.1  # changed after construction: no longer the server's copy
    assert b.server_actor is None


def test_run_episodes_reports_its_steps_and_refuses_bad_requests(client):
    s = client.create_session("FeedControl", 1)
    r = s.run_episodes([5, 6, 7], "force_limited")
    assert r["env_steps"] == int(r["length"].sum()) > 0
    assert r["seed"].tolist() == [5, 6, 7] and r["info"]["time_s"].shape == (3,)
    # Another task's actor, no seeds, and too many are refused, naming the field or limit.
    with pytest.raises(InvalidArgumentError, match="actor: hand drives Breakthrough episodes, not FeedControl"):
        s.run_episodes([1], "hand")
    with pytest.raises(InvalidArgumentError, match="seeds: at least one"):
        s.run_episodes([], "constant_feed")
    limit = client.server_info().limits.max_episodes_per_call
    with pytest.raises(ResourceExhaustedError, match="max_episodes_per_call"):
        s.run_episodes(range(limit + 1), "constant_feed")
    with pytest.raises(ValueError, match="actor must be one of"):
        s.run_episodes([1], "kalman")
    s.close()


def test_evaluate_and_the_benchmark_use_the_server_and_their_tables_hold(server, monkeypatch):
    calls = []
    run = osteodrill.Session.run_episodes

    def counted(self, seeds, actor, timeout_s=None):
        calls.append((actor, len(seeds)))
        return run(self, seeds, actor, timeout_s)

    monkeypatch.setattr(osteodrill.Session, "run_episodes", counted)
    # The table a user gets from `evaluate` of a baseline is the stepped one's, field by field.
    seeds = range(1_000, 1_030)
    fast = osteodrill.evaluate(baselines.ForceLimitedBaseline(10), "FeedControl", seeds, num_envs=10, server=server)
    slow = osteodrill.evaluate(SteppedForceLimited(10), "FeedControl", seeds, num_envs=10, server=server)
    assert json.dumps(fast.summary) == json.dumps(slow.summary)
    assert calls == [("force_limited", 30)]
    # The benchmark's built-ins: one call per (detector, variant), all of its seeds at once.
    detectors.benchmark(["kalman", "none"], episodes=20, seed=0, server=server)
    assert calls[1:] and all(c == ("hand", 2) for c in calls[1:]) and len(calls) == 1 + 2 * 10
