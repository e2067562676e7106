"""A seeded evaluation in pytest, as a CI would run it: `pytest examples/test_seeded_evaluation.py`.

`osteodrill.evaluate` runs episode 0 of each seed; the same seeds give the same numbers, bit
for bit, whatever the machine's thread count, so a test can assert on them.
"""

import numpy as np
from osteodrill import evaluate
from osteodrill.eval import baselines
from osteodrill.eval.baselines import THRUST, feed_action, trigger_action

SEEDS = range(1_000_000, 1_000_032)


class FeedUntilItGives:
    """A driller of your own: 2 mm/s at 1000 rpm until the thrust falls under 40 % of its
    peak after a real cut (over 50 N), then stop. Per-env state, forgotten on reset(mask).

    As ``osteodrill.evaluate`` calls a policy: ``obs`` float32 of shape (N, 22), one row per
    env; the answer (N, 2) in [-1, 1], feed then trigger; ``reset(mask)`` with None first,
    then a bool (N,) of the rows starting a new episode."""

    def __init__(self, num_envs: int):
        self.peak = np.zeros(num_envs)
        self.feed, self.trigger = float(feed_action(2e-3)), trigger_action(1000 * np.pi / 30)

    def reset(self, mask=None):
        self.peak[slice(None) if mask is None else np.asarray(mask, dtype=bool)] = 0.0

    def __call__(self, obs):
        thrust = obs[:, THRUST]
        self.peak = np.maximum(self.peak, thrust)
        stop = (self.peak > 50.0) & (thrust < 0.4 * self.peak)
        return np.stack([np.where(stop, -1.0, self.feed), np.full(len(obs), self.trigger)], axis=1).astype(np.float32)


def test_the_same_seeds_give_the_same_numbers():
    a = evaluate(FeedUntilItGives(len(SEEDS)), task="FeedControl", seeds=SEEDS)
    b = evaluate(FeedUntilItGives(len(SEEDS)), task="FeedControl", seeds=SEEDS)
    np.testing.assert_equal(a.records, b.records)  # equal bits (NaN where a time never came)


def test_my_driller_against_the_constant_feed_baseline():
    mine = evaluate(FeedUntilItGives(len(SEEDS)), task="FeedControl", seeds=SEEDS).summary
    base = evaluate(baselines.ConstantFeedBaseline(len(SEEDS)), task="FeedControl", seeds=SEEDS).summary
    # It stops on the first drop, which the medulla also gives: never more overshoot than
    # the baseline, which waits for the exit and a reaction time.
    assert mine["overshoot_mean_mm"] <= base["overshoot_mean_mm"]
    assert base["success_rate"] >= 0.9
