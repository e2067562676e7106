"""The detector benchmark: determinism, catches on clean bones, false alarms on textured
ones, and the metrics on hand-made records."""

import json
import math

import numpy as np
import pytest
from osteodrill.eval import detectors as det

CLEAN = {"bone": {"randomize": False}, "sensors": {"noise_scale": 0.0}}


def test_same_seeds_same_table(server):
    a = det.benchmark(["thrust_threshold", "kalman"], episodes=12, seed=5, sites=("generic", "femur"), osteoporotic=False, server=server)
    b = det.benchmark(["thrust_threshold", "kalman"], episodes=12, seed=5, sites=("generic", "femur"), osteoporotic=False, server=server)
    assert json.dumps(a.records, sort_keys=True) == json.dumps(b.records, sort_keys=True) and a.table() == b.table()
    assert a.settings["episodes_per_variant"] == 6


@pytest.mark.parametrize("name", [d for d in det.BUILTIN if d != "none"])
def test_each_builtin_catches_breakthrough_on_a_clean_bone(name, server):
    # The docs/model.md default bone, no texture, no sensor noise: every detector must stop after
    # onset, before the critical structure, well short of the hand's plunge.
    r = det.benchmark([name], episodes=6, seed=0, sites=("generic",), osteoporotic=False, server=server, config=CLEAN)
    m = r.summary[name]
    assert m["detection_rate"] == 1.0 and m["false_alarm_rate"] == 0.0 and m["miss_rate"] == 0.0, m
    assert m["overshoot_max_mm"] < 4.0, m
    hand = det.benchmark(["none"], episodes=6, seed=0, sites=("generic",), osteoporotic=False, server=server, config=CLEAN).summary["none"]
    assert hand["overshoot_mean_mm"] > 2 * m["overshoot_mean_mm"]


def test_a_python_callable_detector(server):
    # A depth gate set just past the default bone's exit (20 mm) from the window's last
    # feed-position reading: it alarms after onset on every clean default bone.
    class DepthGate:
        name = "depth_gate"

        def __call__(self, window):
            return window[:, -1, 4] > 20.4e-3

    r = det.benchmark([DepthGate()], episodes=4, seed=0, sites=("generic",), osteoporotic=False, server=server, config=CLEAN)
    m = r.summary["depth_gate"]
    assert m["detection_rate"] == 1.0 and m["false_alarm_rate"] == 0.0


def test_false_alarms_appear_and_are_counted_on_textured_bones(server):
    rough = {"bone": {"texture_scale": 3.0}, "sensors": {"noise_scale": 3.0}}
    r = det.benchmark(
        ["torque_drop", "thrust_derivative"], episodes=60, seed=1, sites=("generic",), osteoporotic=False, server=server, config=rough
    )
    total = 0
    for name in r.records:
        recs = r.records[name]["generic"]
        counted = sum(bool(x["false_alarm"]) for x in recs)
        assert r.summary[name]["false_alarm_rate"] == pytest.approx(counted / len(recs))
        # A false alarm is a stop before onset: the apex is short of the exit at rest.
        assert all(x["depth_m"] < x["exit_depth_m"] for x in recs if x["false_alarm"])
        total += counted
    assert total > 0


def rec(false_alarm=False, injury=False, overshoot_mm=0.0, alarm=math.inf, onset=math.inf):
    return {"false_alarm": false_alarm, "injury": injury, "overshoot_m": overshoot_mm * 1e-3, "alarm_time_s": alarm, "onset_time_s": onset}


def test_metrics_on_hand_made_records():
    records = [
        rec(overshoot_mm=1.0, alarm=10.5, onset=10.0),  # detected, 500 ms after onset
        rec(overshoot_mm=3.0, alarm=12.2, onset=12.0),  # detected, 200 ms
        rec(false_alarm=True, alarm=4.0),  # stopped in the medulla
        rec(injury=True, overshoot_mm=8.0, onset=9.0),  # missed: reached the critical structure
        rec(overshoot_mm=6.0, onset=8.0),  # no alarm; the hand stopped it
    ]
    m = det.summarize(records)
    assert m["episodes"] == 5
    assert m["detection_rate"] == pytest.approx(2 / 5)
    assert m["false_alarm_rate"] == pytest.approx(1 / 5)
    assert m["miss_rate"] == pytest.approx(1 / 5)
    # Overshoot over the four that were not false alarms: 1, 3, 8, 6.
    assert m["overshoot_mean_mm"] == pytest.approx(4.5)
    assert m["overshoot_max_mm"] == pytest.approx(8.0)
    assert m["overshoot_p50_mm"] == pytest.approx(4.5)
    assert m["latency_mean_ms"] == pytest.approx(350.0)
    assert np.isnan(det.summarize([rec(false_alarm=True, alarm=1.0)])["latency_mean_ms"])


def test_builtin_jobs_side_by_side_and_stepped_ahead_equal_the_plain_loop(server, monkeypatch):
    import threading

    from osteodrill.eval import evaluation

    callers = set()

    def gate(window):  # thread-unsafe as far as run() knows: it must stay on the calling thread
        callers.add(threading.current_thread().name)
        return window[:, -1, 4] > 0.021

    kwargs = dict(episodes=8, seed=3, sites=("generic", "pedicle"), osteoporotic=True, server=server, num_envs=3)
    # The plain loop: one job after another, each step awaited, ended slots reset by the client.
    monkeypatch.setattr(evaluation, "JOBS_IN_FLIGHT", 1)
    monkeypatch.setattr(det._continue, "ignores_observation", False)
    one = det.benchmark(["kalman", "cusum", "none", gate], **kwargs)
    # Built-in jobs side by side, their steps sent ahead with same-step autoreset.
    monkeypatch.setattr(evaluation, "JOBS_IN_FLIGHT", 8)
    monkeypatch.setattr(det._continue, "ignores_observation", True)
    side = det.benchmark(["kalman", "cusum", "none", gate], **kwargs)
    assert json.dumps(side.records, sort_keys=True) == json.dumps(one.records, sort_keys=True) and side.table() == one.table()
    assert callers == {threading.current_thread().name}
