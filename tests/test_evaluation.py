"""The seeded evaluation as a user's CI would use it (the README's example)."""

import json

import pytest
from osteodrill import evaluate
from osteodrill.eval import baselines


def test_seeded_evaluation_is_reproducible_and_assertable(server):
    a = evaluate(baselines.ConstantFeedBaseline(25), task="FeedControl", seeds=range(50), num_envs=25, server=server)
    b = evaluate(baselines.ConstantFeedBaseline(10), task="FeedControl", seeds=range(50), num_envs=10, server=server)
    # Episode k is episode 0 of seed k, whatever the batch size: the same records, bit for
    # bit (compared as JSON, where NaN equals NaN).
    assert json.dumps(a.records, sort_keys=True) == json.dumps(b.records, sort_keys=True)
    assert [r["seed"] for r in a.records] == list(range(50))
    assert a.summary["success_rate"] >= 0.9
    assert a.summary["overshoot_p95_mm"] <= 1.0
    assert len(a.table().splitlines()) == len(a.summary)


def test_summary_counts_the_records(server):
    ev = evaluate(baselines.ForceLimitedBaseline(8), task="FeedControl", seeds=range(100, 116), num_envs=8, server=server)
    n = len(ev.records)
    assert ev.summary["episodes"] == n == 16
    assert ev.summary["success_rate"] == pytest.approx(sum(r["success"] for r in ev.records) / n)
    assert ev.summary["injury_rate"] == pytest.approx(sum(r["injury"] for r in ev.records) / n)
    assert max(r["peak_thrust_n"] for r in ev.records) <= 300.0 + 1e-6  # the guide's thrust limit
