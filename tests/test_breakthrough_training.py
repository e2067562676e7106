"""Breakthrough-v5 learning: a short PPO lifts the benchmark score (its reproducibility is
tested beside FeedControl's, in test_training.py), dataset labels agree with the ground
truth, the supervised route and both training commands work end to end, and the shipped
detectors still run on this version."""

import json
import pathlib
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import osteodrill  # noqa: E402
from osteodrill.eval import datasets  # noqa: E402
from osteodrill.eval import detectors as det  # noqa: E402
from osteodrill.train import sb3 as training  # noqa: E402
from osteodrill.train import supervised  # noqa: E402


def score(records) -> float:
    """Mean per-episode score (−20 false alarm, −50 miss, −1/mm overshoot): the return, which
    shaping leaves equal to the score."""
    return float(np.mean([r["return"] for r in records]))


def test_v0_is_deprecated_for_v1():
    with pytest.raises(gymnasium.error.DeprecatedEnv, match="Breakthrough-v5"):
        gymnasium.make("osteodrill/Breakthrough-v0")


def test_returns_equal_the_score(server):
    r = det.benchmark(["none", "kalman"], episodes=20, seed=7, server=server)
    for name in ("none", "kalman"):
        for rec in (x for v in r.records[name].values() for x in v):
            expected = -20.0 if rec["false_alarm"] else -50.0 if rec["injury"] else -1000.0 * rec["overshoot_m"]
            assert rec["return"] == pytest.approx(expected, abs=1e-3), rec


@pytest.mark.slow
def test_short_training_lifts_the_benchmark_score(server):
    import torch

    torch.set_num_threads(1)
    env = training.make_env(64, 0, server, task="Breakthrough")
    model = training.ppo(env, 0, None, task="Breakthrough")
    held_out = dict(episodes=40, seed=training.HELD_OUT_SEED, server=server)
    before = det.benchmark([model], **held_out)
    # 600 k steps (~30 s): on v5 this seed had lifted the score by only 2.5 at 400 k (detection
    # 0.375), by 13.7 at 600 k; on v4 400 k had been enough.
    model.learn(total_timesteps=600_000)
    after = det.benchmark([model], **held_out)
    env.close()
    name = type(model).__name__
    b = score([x for v in before.records[name].values() for x in v])
    a = score([x for v in after.records[name].values() for x in v])
    # The untrained policy stops at once or never (−20 or the hand's plunge and misses, about
    # −20 on average either way); 600 k steps must lift it far above that.
    assert a > b + 8.0, (b, a, after.summary[name])
    assert after.summary[name]["detection_rate"] > 0.5, after.summary[name]


def test_dataset_labels_agree_with_the_ground_truth(server):
    data = datasets.build(episodes=20, seed=3, server=server)
    assert data.x.shape[1] == 71 and len(data.feature_names) == 71
    assert 0.0 < data.onset.mean() < 0.5
    # A window labelled "past onset" is: the apex is past the exit, after the onset time; one
    # labelled before is short of the exit.
    on, off = data.onset, ~data.onset
    assert np.all(data.depth_m[on] >= data.exit_depth_m[on]) and np.all(data.time_s[on] >= data.onset_time_s[on])
    assert np.all(data.depth_m[off] < data.exit_depth_m[off]) and np.all(data.time_s[off] < data.onset_time_s[off])
    # The window's last feed-position reading (over its 0.1 m full scale) is the apex depth, to
    # the position sensor's noise (σ = 1 µm).
    last_depth = data.x[:, 49].astype(np.float64) * 0.1
    assert np.max(np.abs(last_depth - data.depth_m)) < 10e-6
    # Within an episode, once past onset always past onset; completion only past onset.
    for e in np.unique(data.episode):
        o = data.onset[data.episode == e]
        assert o.any() and np.all(np.diff(o.astype(int)) >= 0), e
    assert np.all(data.onset[data.complete])
    train, val = data.split(0.25, seed=0)
    assert len(train) + len(val) == len(data) and not set(train.episode) & set(val.episode)


def test_dataset_is_the_same_with_its_variants_stepped_one_at_a_time(server, monkeypatch):
    """The variants' sessions step side by side; their samples are joined in the variants'
    order, so the dataset (and a fit on it) cannot depend on which finished first."""
    side = datasets.build(episodes=20, seed=5, server=server, num_envs=3)
    monkeypatch.setattr(datasets, "VARIANTS_IN_FLIGHT", 1)
    serial = datasets.build(episodes=20, seed=5, server=server, num_envs=3)
    assert side.variants == serial.variants and len(set(side.variants)) == 10
    for field in ("x", "onset", "complete", "depth_m", "exit_depth_m", "time_s", "onset_time_s", "episode"):
        a, b = getattr(side, field), getattr(serial, field)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field


@pytest.mark.slow
def test_supervised_detector_learns_and_round_trips(server, tmp_path):
    import torch

    torch.set_num_threads(1)
    data = datasets.build(episodes=100, seed=0, server=server)
    detector, report = supervised.fit(data, epochs=20, seed=0)
    # The threshold is the lowest at which no held-out episode alarms before its onset: at it
    # none does, and just below it one does (the one whose pre-onset maximum it is).
    _, val = data.split(0.2, 0)
    prob = detector.probability(val.x)
    assert supervised.episode_false_alarms(prob, val, detector.threshold)[0] == 0.0
    assert supervised.episode_false_alarms(prob, val, np.nextafter(detector.threshold, 0.0))[0] > 0.0
    n = report["validation_episodes"]
    assert n == len(np.unique(val.episode)) and report["false_alarm_bound_95"] == pytest.approx(1 - 0.05 ** (1 / n))
    assert report["losses"][-1] < report["losses"][0]
    path = tmp_path / "detector.pt"
    detector.save(path)
    again = supervised.load(path)
    np.testing.assert_array_equal(detector.probability(data.x[:500]), again.probability(data.x[:500]))
    # The same data and seed give the same detector, bit for bit.
    twin, _ = supervised.fit(data, epochs=20, seed=0)
    np.testing.assert_array_equal(detector.probability(data.x[:500]), twin.probability(data.x[:500]))
    assert twin.threshold == detector.threshold
    r = det.benchmark([again], episodes=20, seed=training.HELD_OUT_SEED, server=server)
    m = r.summary[again.name]
    assert m["detection_rate"] > 0.5, m


def run(*args):
    done = subprocess.run([sys.executable, "-m", "osteodrill", *args], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


@pytest.mark.slow
def test_train_breakthrough_command_writes_model_curve_table_and_plots(tmp_path, tiny_detector):
    out = tmp_path / "train-breakthrough"
    stdout = run(
        "train",
        "--backend",
        "sb3",
        "--task",
        "Breakthrough",
        "--timesteps",
        "16384",
        "--num-envs",
        "16",
        "--seed",
        "1",
        "--eval-episodes",
        "10",
        "--detector",
        str(tiny_detector),
        "--out",
        str(out),
    )
    assert "trained 16384 steps" in stdout
    for name in (
        "model.zip",
        "learning_curve.csv",
        "learning_curve.png",
        "evaluation.json",
        "overshoot.png",
        "trace.png",
        "curve.csv",
        "run.json",
    ):
        assert (out / name).stat().st_size > 0, name
    table = json.loads((out / "evaluation.json").read_text())["table"]
    assert set(table) == {"0.01", "0.2"}
    for latency, rows in table.items():
        assert set(rows) == {*det.BUILTIN, "ppo", "supervised_mlp"}, latency
        assert all(rows[n]["episodes"] == 10 for n in rows)


@pytest.fixture(scope="module")
def tiny_detector(tmp_path_factory):
    """``train-detector`` end to end on a few bones: its detector.pt."""
    out = tmp_path_factory.mktemp("train-detector")
    stdout = run(
        "train-detector", "--episodes", "20", "--validation-episodes", "20", "--epochs", "1", "--eval-episodes", "10", "--out", str(out)
    )
    assert "saved" in stdout and "supervised_mlp" in stdout
    report = json.loads((out / "train_detector.json").read_text())
    assert set(report["table"]) == {"0.01", "0.2"}
    assert "supervised_mlp" in report["table"]["0.01"]
    return out / "detector.pt"


@pytest.mark.slow
def test_shipped_detectors_run_on_this_version(server):
    # The package's trained detectors (docs/training.md: training a breakthrough detector) must still fit
    # this task version's observation and detect on held-out bones; a change of the
    # observation breaks them here.
    from osteodrill.train import vector_ppo

    models = pathlib.Path(osteodrill.__file__).parent / "models"
    ppo = vector_ppo.load(models / "breakthrough_ppo.pt")
    mlp = supervised.load(models / "breakthrough_mlp.pt")
    r = det.benchmark([ppo, mlp], episodes=40, seed=training.HELD_OUT_SEED, server=server)
    for name in ("ppo", mlp.name):
        m = r.summary[name]
        assert m["detection_rate"] >= 0.9 and m["false_alarm_rate"] <= 0.05, (name, m)
