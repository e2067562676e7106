"""Replay: one episode of a benchmark's or an evaluation's records re-simulated bit for bit,
checked against its record (a record that does not match is said so), from the library and
the command line."""

import json
import subprocess
import sys

import pytest
from osteodrill.eval import detectors, replay


@pytest.fixture(scope="module")
def records(tmp_path_factory, server):
    bench = detectors.benchmark(["none", "kalman", "cusum"], episodes=20, seed=3, server=server)
    return replay.write(tmp_path_factory.mktemp("replay") / "records.json", bench.replayable()), bench


def test_every_kind_of_recorded_episode_replays_bit_for_bit(records, server):
    path, bench = records
    doc = json.loads(path.read_text())
    total = sum(len(j["records"]) for j in doc["jobs"])
    assert total == 3 * 20 // 10 * 10
    for k in (0, 7, total // 2, total - 1):
        r = replay.replay(path, k, server=server)
        assert r["identical"], (k, r["differ"])
        assert r["record"]["seed"] == r["replayed"]["seed"]


def test_a_record_that_does_not_match_is_said_so(records, server, tmp_path):
    path, _ = records
    doc = json.loads(path.read_text())
    doc["jobs"][1]["records"][0]["peak_thrust_n"] += 1e-9
    tampered = tmp_path / "tampered.json"
    tampered.write_text(json.dumps(doc))
    k = len(doc["jobs"][0]["records"])
    r = replay.replay(tampered, k, server=server)
    assert not r["identical"] and r["differ"] == ["peak_thrust_n"]
    with pytest.raises(ValueError, match=r"--episode 999: the file holds episodes 0 … \d+"):
        replay.replay(path, 999, server=server)


def test_the_replay_command_checks_and_draws(tmp_path):
    pytest.importorskip("matplotlib")
    run = lambda *a: subprocess.run([sys.executable, "-m", "osteodrill", *a], capture_output=True, text=True, timeout=300)  # noqa: E731
    r = run("evaluate", "constant_feed", "force_limited", "--episodes", "4", "--records", str(tmp_path / "ev.json"))
    assert r.returncode == 0, r.stderr
    r = run("replay", str(tmp_path / "ev.json"), "--episode", "6", "--out", str(tmp_path))
    assert r.returncode == 0 and "the replay equals the record bit for bit" in r.stdout, r.stdout + r.stderr
    assert "force_limited" in r.stdout and (tmp_path / "replay_6.png").stat().st_size > 10_000
    r = run("replay", str(tmp_path / "ev.json"), "--episode", "8")
    assert r.returncode == 2 and "--episode 8: the file holds episodes 0 … 7" in r.stderr.splitlines()[-1], r.stderr
