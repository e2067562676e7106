"""FeedControl's supervised stop head (osteodrill.train.stop_head): its labels follow the
episode's truth, it overrides exactly the feed of the rows where it fires, it survives a save,
and the same seed fits the same head."""

import dataclasses

import numpy as np
import osteodrill
import pytest

torch = pytest.importorskip("torch")
from osteodrill.train import stop_head, vector_ppo  # noqa: E402


def full_feed(obs):
    # Full feed at mid trigger: through every bone, never a stop of its own.
    return np.tile(np.array([1.0, 0.0], np.float32), (len(obs), 1))


def test_the_labels_are_the_truth_past_completion(server):
    d = stop_head.rollouts(full_feed, list(range(40)), server, num_envs=20)
    assert len(d["x"]) == len(d["through"]) == len(d["complete"]) == len(d["episode"])
    assert set(np.unique(d["episode"])) == set(range(40))
    # Through (0.3 mm past completion) implies complete; full feed gets every bone through.
    assert not (d["through"] & ~d["complete"]).any()
    for e in range(40):
        rows = d["episode"] == e
        c, t = d["complete"][rows], d["through"][rows]
        assert c.any() and t.any()
        # Once complete, complete (the feed never backs out), and "through" comes after it.
        first = np.argmax(c)
        assert c[first:].all() and np.argmax(t) >= first
        # Depth (obs 0, the feed position) advances past completion by more than the margin
        # between the first complete and the first through row.
        x = d["x"][rows]
        assert x[np.argmax(t), 0] > x[first, 0]


def tiny_policy(server):
    r = vector_ppo.train(
        "FeedControl", 512, 0, server, vector_ppo.config_for("FeedControl", num_envs=16, minibatch=64, epochs=1), progress=False
    )
    return r


@pytest.mark.slow
def test_the_head_sets_the_feed_to_stop_where_it_fires_and_nowhere_else(server):
    r = tiny_policy(server)
    policy = r["policy"]
    n = policy.centre.size
    # A head that fires on depth (obs 0) beyond 10 mm: a linear layer on the standardised depth.
    net = torch.nn.Sequential(torch.nn.Linear(n, 1))
    with torch.no_grad():
        net[0].weight.zero_()
        net[0].weight[0, 0] = 1000.0
        net[0].bias.fill_(-10.0)  # depth 0.01 m × 1000 − 10 = 0: p = 0.5 there
    head = stop_head.StopHead(net, np.zeros(n, np.float32), np.ones(n, np.float32), 0.5)
    obs = np.tile(policy.centre, (4, 1))
    obs[:, 0] = [0.0, 0.009, 0.011, 0.05]
    alone = policy(obs)
    policy.stop = head
    both = policy(obs)
    assert np.array_equal(both[:2], alone[:2])
    assert np.all(both[2:, 0] == -1.0) and np.array_equal(both[2:, 1], alone[2:, 1])


@pytest.mark.slow
def test_a_saved_policy_keeps_its_head(server, tmp_path):
    r = tiny_policy(server)
    head, report = stop_head.fit(r["policy"], server, seed=0, episodes=12, validation_episodes=6)
    r["policy"].stop = head
    vector_ppo.save(r, tmp_path / "model.pt", "FeedControl")
    loaded = vector_ppo.load(tmp_path / "model.pt")
    assert loaded.stop is not None and loaded.stop.threshold == head.threshold == report["threshold"]
    obs = np.random.default_rng(0).uniform(-1, 1, (64, r["policy"].centre.size)).astype(np.float32) * r["policy"].half + r["policy"].centre
    assert np.array_equal(loaded.stop.probability(obs), head.probability(obs))
    assert np.array_equal(loaded(obs), r["policy"](obs))


@pytest.mark.slow
def test_the_same_seed_fits_the_same_head_and_another_seed_another(server):
    torch.set_num_threads(1)
    r = tiny_policy(server)

    def fit(seed):
        head, _ = stop_head.fit(r["policy"], server, seed=seed, episodes=12, validation_episodes=6)
        return head

    a, b, c = fit(3), fit(3), fit(4)
    sa, sb, sc = (h.net.state_dict() for h in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa) and a.threshold == b.threshold
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


@pytest.mark.slow
def test_the_threshold_is_the_validation_bones_best(server):
    head, report = stop_head.fit(full_feed, server, seed=0, episodes=60, validation_episodes=20)
    tried = report["thresholds_tried"]
    assert [t["threshold"] for t in tried] == list(stop_head.THRESHOLDS)
    best = max(t["success_rate"] for t in tried)
    assert report["validation_success"] == best and head.threshold == report["threshold"]
    assert head.resume and report["resume"] and head.hold and report["hold"]  # on by default, and validated with them
    assert head.threshold == stop_head.choose(tried)["threshold"]
    seeds = range(stop_head.STOP_VALIDATION_SEED, stop_head.STOP_VALIDATION_SEED + 20)
    kept = osteodrill.evaluate(stop_head.Stopped(full_feed, head), "FeedControl", seeds, server=server, bone={"site": "mixed"})
    chosen = next(t for t in tried if t["threshold"] == head.threshold)
    assert kept.summary["overshoot_mean_mm"] == chosen["overshoot_mean_mm"]
    # Full feed never stops by itself: every success on the validation bones is the head's.
    alone = osteodrill.evaluate(full_feed, "FeedControl", seeds, server=server, bone={"site": "mixed"})
    assert alone.summary["success_rate"] == 0.0 and best > 0.5


def test_of_equal_successes_the_head_keeps_the_threshold_that_overshoots_least():
    def row(t, success, overshoot_mm):
        return {"threshold": t, "success_rate": success, "false_alarm_rate": 0.0, "overshoot_mean_mm": overshoot_mm}

    # More successes win whatever the overshoot.
    assert stop_head.choose([row(0.999, 0.990, 0.1), row(0.9999, 0.994, 0.4)])["threshold"] == 0.9999
    # Equal successes: the smaller mean overshoot, wherever it sits among the thresholds.
    assert stop_head.choose([row(0.999, 0.998, 0.19), row(0.9999, 0.998, 0.21), row(0.99999, 0.998, 0.23)])["threshold"] == 0.999
    assert stop_head.choose([row(0.999, 0.998, 0.30), row(0.9999, 0.998, 0.21), row(0.99999, 0.996, 0.10)])["threshold"] == 0.9999
    # Equal on both: the highest threshold, the head that overrides least.
    assert stop_head.choose([row(0.999, 0.5, 0.2), row(0.9999, 0.5, 0.2)])["threshold"] == 0.9999


def test_batches_run_side_by_side_come_back_as_one_after_another(server):
    # Four batches of 10 on four threads: the same samples, in the same order, as each batch
    # rolled out alone and joined in seed order (so the fit that follows is the same).
    seeds = list(range(100, 140))
    together = stop_head.rollouts(full_feed, seeds, server, num_envs=10)
    alone = [stop_head.rollouts(full_feed, seeds[k : k + 10], server, num_envs=10) for k in range(0, 40, 10)]
    for k, part in enumerate(alone):
        part["episode"] = part["episode"] + 10 * k
    for key in ("x", "through", "complete", "episode"):
        assert np.array_equal(together[key], np.concatenate([p[key] for p in alone])), key


def constant_head(n, probability, resume, hold=False):
    # A head whose probability is ``probability`` on every row (a bias-only logit).
    net = torch.nn.Sequential(torch.nn.Linear(n, 1))
    with torch.no_grad():
        net[0].weight.zero_()
        net[0].bias.fill_(float(np.log(probability / (1 - probability))))
    return stop_head.StopHead(net, np.zeros(n, np.float32), np.ones(n, np.float32), 0.99, resume, hold)


def test_the_resume_rule_feeds_on_a_drill_stopped_after_one_hard_layer_only():
    n = 22
    # Rows: stopped in the canal (5 mm deep, guide still, one hard layer felt); the same after
    # two hard layers (past the far cortex); the same moving (2 mm/s); the same above the bone
    # (apex 0.5 mm short); stopped in the canal with the PPO feeding faster than the rule would.
    obs = np.zeros((5, n), np.float32)
    obs[:, 0] = [5e-3, 5e-3, 5e-3, -0.5e-3, 5e-3]
    obs[:, 1] = [0.0, 0.0, 2e-3, 0.0, 0.0]
    obs[:, 10] = [1, 2, 1, 1, 1]
    ppo = np.array([[-1.0, 0.3]] * 4 + [[0.6, 0.3]], np.float32)
    sure_not = constant_head(n, 1e-4, resume=True)
    out = sure_not.apply(obs, ppo)
    # 1 mm/s on the feed's (a + 1)/2 · 5 mm/s: a = 2 · 1/5 − 1 = −0.6; the trigger untouched.
    assert out[0, 0] == pytest.approx(-0.6) and out[0, 1] == pytest.approx(0.3)
    assert np.array_equal(out[1:4], ppo[1:4])
    assert out[4, 0] == pytest.approx(0.6)  # never slower than the PPO's own feed
    # Off, or the head not sure enough (probability 0.01 ≥ 10⁻³): the PPO's action.
    assert np.array_equal(constant_head(n, 1e-4, resume=False).apply(obs, ppo), ppo)
    assert np.array_equal(constant_head(n, 1e-2, resume=True).apply(obs, ppo), ppo)
    # A head that fires (0.999 > 0.99) stops every row, the resume rule or not.
    assert np.all(constant_head(n, 0.999, resume=True).apply(obs, ppo)[:, 0] == -1.0)


def test_the_hold_rule_keeps_a_drill_in_the_exit_cone_feeding():
    n = 22
    # Rows, the PPO stopping (feed −1) on the first four: 20 mm deep, two hard layers felt,
    # the resistance at 10 % of its peak (lips still in the far cortex); the same at 2 % (the
    # lips all but out: below the rule's 3 %); the same after one hard layer (the canal: the
    # resume rule's, not this one's); the same above the bone (apex 1 mm short). Then, at 4 %
    # (just above the 3 %), the PPO feeding 0.5 mm/s (a = −0.8) and 4 mm/s (a = 0.6).
    obs = np.zeros((6, n), np.float32)
    obs[:, 0] = [20e-3, 20e-3, 20e-3, -1e-3, 20e-3, 20e-3]
    obs[:, 1] = 2e-3  # moving: the resume rule, were it on, would not touch any row
    obs[:, 10] = [2, 2, 1, 2, 2, 2]
    obs[:, 12] = [0.10, 0.02, 0.10, 0.10, 0.04, 0.04]
    ppo = np.array([[-1.0, 0.3]] * 4 + [[-0.8, 0.3], [0.6, 0.3]], np.float32)
    out = constant_head(n, 0.1, resume=False, hold=True).apply(obs, ppo)
    # 1 mm/s: a = 2 · 1/5 − 1 = −0.6, the trigger untouched; a slower feed is raised to it.
    assert out[0, 0] == pytest.approx(-0.6) and out[0, 1] == pytest.approx(0.3)
    assert out[4, 0] == pytest.approx(-0.6) and out[4, 1] == pytest.approx(0.3)
    assert np.array_equal(out[1:4], ppo[1:4])
    assert out[5, 0] == pytest.approx(0.6)  # never slower than the PPO's own feed
    # Off, or the head leaning to "through" (0.6 ≥ 0.5): the PPO's action stands.
    assert np.array_equal(constant_head(n, 0.1, resume=True, hold=False).apply(obs, ppo), ppo)
    assert np.array_equal(constant_head(n, 0.6, resume=False, hold=True).apply(obs, ppo), ppo)
    # A head that fires stops every row; at a threshold below the hold's 0.5 both rules
    # take the same rows, and the stop wins.
    assert np.all(constant_head(n, 0.999, resume=True, hold=True).apply(obs, ppo)[:, 0] == -1.0)
    low = dataclasses.replace(constant_head(n, 0.1, resume=False, hold=True), threshold=0.05)
    assert np.all(low.apply(obs, ppo)[:, 0] == -1.0)


def test_a_saved_head_keeps_its_rules_and_an_older_one_has_none():
    head = constant_head(22, 1e-4, resume=True, hold=True)
    back = stop_head.StopHead.from_state(head.state())
    assert back.resume and back.hold
    old = head.state()
    del old["resume"], old["hold"]
    back = stop_head.StopHead.from_state(old)
    assert not back.resume and not back.hold
