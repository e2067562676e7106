"""The examples a user copies from run as written (examples/test_*.py run in pytest itself).
Each uses the process's shared server, and leaves none behind."""

import importlib.util
import pathlib

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_cleanrl_ppo_runs_and_reports(capsys, one_shared_server):
    pytest.importorskip("torch", reason="torch is not installed (pip install osteodrill[sb3])")
    result = load("cleanrl_ppo").main(["--total-timesteps", "2048", "--num-envs", "8", "--num-steps", "32"])
    out = capsys.readouterr().out
    # 2048 steps in batches of 8 × 32: 8 updates, the first and the last reported.
    assert "update 1/8: 256 steps" in out and "update 8/8: 2048 steps" in out
    assert result["episodes"] == 0  # episodes last up to 3000 steps: none ends in 256 per env


def test_torchrl_example(one_shared_server):
    pytest.importorskip("torchrl", reason="TorchRL is not installed (pip install torchrl)")
    result = load("torchrl_env").main()
    assert result == {"single": (100,), "batch": (16, 50)}


def test_custom_detector_example_shows_what_the_naive_rule_misses(one_shared_server):
    result = load("custom_detector").main(["--episodes", "10"])
    naive, kalman = result.summary["half_peak_drop(0.5)"], result.summary["kalman"]
    assert naive["episodes"] == kalman["episodes"] == 10
    # As its docstring says: the marrow's drop sets the naive rule off.
    assert naive["false_alarm_rate"] > kalman["false_alarm_rate"]


@pytest.mark.ray
def test_tune_sweep_over_a_detector_threshold(tmp_path):
    pytest.importorskip("ray.tune", reason="Ray Tune is not installed (pip install 'osteodrill[ray]')")
    import ray

    assert not ray.is_initialized()
    result = load("tune_sweep").main(["--episodes", "20", "--out", str(tmp_path)])
    assert not ray.is_initialized()  # the example shut down the Ray it started
    rows = result["rows"]
    thresholds = [t for t, _ in rows]
    assert thresholds == sorted(thresholds) and len(rows) == len(load("tune_sweep").THRESHOLDS_N)
    # Every trial drilled the same bones, and a bone's trajectory is the same up to the first
    # alarm: a higher alarm level alarms later or never, so false alarms cannot rise with it,
    # nor misses fall.
    false_alarms = [m["false_alarm_rate"] for _, m in rows]
    misses = [m["miss_rate"] for _, m in rows]
    assert false_alarms == sorted(false_alarms, reverse=True) and misses == sorted(misses)
    overshoot = [m["overshoot_mean_mm"] for _, m in rows]
    # The sweep spans a trade-off: a lower level alarms earlier (less overshoot, fewer misses)
    # at the price of false alarms.
    assert false_alarms[0] > false_alarms[-1] or misses[0] < misses[-1] or overshoot[0] < overshoot[-1]
    ok = [(m["overshoot_mean_mm"], t) for t, m in rows if m["false_alarm_rate"] <= 0.1]
    assert result["best_threshold_n"] == (min(ok)[1] if ok else None)


def test_lookahead_detector_branches_from_snapshots_and_runs(one_shared_server):
    result, look = load("lookahead_detector").main(["--episodes", "10"])
    row, hand = result.summary[look.name], result.summary["none"]
    assert row["episodes"] == 10 and look.decisions > 0 and look.rollout_steps >= look.decisions // 10
    # Its rollouts see the true state: it stops before the hand alone would (an upper bound).
    assert row["overshoot_mean_mm"] < hand["overshoot_mean_mm"] and row["false_alarm_rate"] == 0.0
