"""The command line with bad input: one line naming the argument (or the field the server
refused), exit status 2, no traceback; and a clear error where no server binary is found."""

import os
import subprocess
import sys

import osteodrill
import pytest
from osteodrill.core import server as server_module


def run(*args):
    return subprocess.run([sys.executable, "-m", "osteodrill", *args], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["evaluate", "constant_feed", "--episodes", "0"], "argument --episodes: must be at least 1, got 0"),
        (["evaluate", "constant_feed", "--episodes", "many"], "argument --episodes: must be a whole number, got 'many'"),
        (["evaluate", "constant_feed", "--site", "skull"], "argument --site: invalid choice: 'skull'"),
        (["evaluate", "no_such_model.zip"], "argument policy: 'no_such_model.zip' is neither a baseline"),
        (["bench-detectors", "--detectors", "kalman,psychic"], "argument --detectors: psychic: not one of none,"),
        (["bench-detectors", "--sites", "skull"], "argument --sites: skull: not one of generic,"),
        (["train-detector", "--epochs", "0"], "argument --epochs: must be at least 1, got 0"),
    ],
)
def test_bad_arguments_are_refused_before_any_work(args, names):
    r = run(*args)
    assert r.returncode == 2 and "Traceback" not in r.stderr and names in r.stderr.splitlines()[-1], r.stderr


def test_a_value_the_server_refuses_is_one_line_naming_its_field(server):
    r = run("bench-detectors", "--episodes", "10", "--detectors", "none", "--latency", "-1", "--out", "/tmp/osteodrill-cli-test")
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert last.startswith("python -m osteodrill bench-detectors: breakthrough.stop_latency_s: ") and "[0, 2]" in last


def test_no_server_binary_says_where_to_get_one(monkeypatch, tmp_path):
    # As a source install outside the checkout: nothing beside the package, in the working
    # directory's parents, in the environment or on PATH.
    monkeypatch.setattr(server_module, "__file__", str(tmp_path / "site-packages" / "osteodrill" / "core" / "server.py"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("OSTEODRILL_SERVER", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(osteodrill.ServerNotFoundError, match=r"scripts/wheel.sh.*OSTEODRILL_SERVER") as err:
        osteodrill.find_server_binary()
    assert isinstance(err.value, FileNotFoundError)  # what callers caught before


def test_the_binary_a_wheel_carries_is_found_beside_the_package(monkeypatch, tmp_path):
    # An installed wheel: site-packages/osteodrill/core/server.py finds site-packages/osteodrill/bin.
    package = tmp_path / "site-packages" / "osteodrill"
    (package / "bin").mkdir(parents=True)
    binary = package / "bin" / "osteodrill-server"
    binary.write_text("#!/bin/sh\n")
    binary.chmod(0o755)
    monkeypatch.setattr(server_module, "__file__", str(package / "core" / "server.py"))
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("OSTEODRILL_SERVER", raising=False)
    assert osteodrill.find_server_binary() == binary


def test_ray_address_with_no_cluster_is_one_line_at_once(capsys):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'osteodrill[ray]')")
    from osteodrill.__main__ import main

    # Nothing listens on port 1: refused at once, not after Ray's minutes of retries, and no
    # progress line first.
    assert main(["evaluate", "constant_feed", "--episodes", "2", "--ray", "127.0.0.1:1"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "no Ray cluster at 127.0.0.1:1" in lines[0], captured.err
    assert not ray.is_initialized()


def test_version_names_the_package_and_the_server_it_would_start(tmp_path):
    r = run("--version")
    lines = r.stdout.splitlines()
    binary = osteodrill.find_server_binary()
    assert r.returncode == 0 and lines == [
        f"osteodrill {osteodrill.__version__}",
        f"osteodrill-server {osteodrill.__version__} ({binary})",
    ], r.stdout
    # The second line is what the binary itself says, not the package's number again.
    fake = tmp_path / "osteodrill-server"
    fake.write_text("#!/bin/sh\necho osteodrill-server 9.9.9\n")
    fake.chmod(0o755)
    r = subprocess.run(
        [sys.executable, "-m", "osteodrill", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "OSTEODRILL_SERVER": str(fake)},
    )
    assert r.stdout.splitlines()[1] == f"osteodrill-server 9.9.9 ({fake})", r.stdout


def _table(lines, header):
    """The table under ``header``: its lines up to the next blank one."""
    rows = lines[lines.index(header) :]
    return rows[: next((i for i, line in enumerate(rows) if not line.strip()), len(rows))]


def test_demo_shows_the_shipped_policy_on_evaluates_seeds_and_says_how_to_train_one(tmp_path):
    pytest.importorskip("torch")
    r = run("demo", "--eval-episodes", "8", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.splitlines()
    header = next(line for line in lines if "constant_feed" in line and "force_limited" in line)
    assert "feed_control_ppo" in header.split()
    # The demo's FeedControl table is evaluate's, on its default seeds: the same numbers.
    e = run("evaluate", "constant_feed", "force_limited", "feed_control_ppo", "--episodes", "8")
    assert e.returncode == 0, e.stderr[-2000:]
    assert _table(lines, header) == _table(e.stdout.splitlines(), header) and len(_table(lines, header)) > 10
    # The detector table: the shipped learned detectors beside the classic ones.
    detectors = r.stdout.split("breakthrough detection on", 1)[1]
    assert all(name in detectors for name in ("kalman", "cusum", "shipped_ppo", "shipped_supervised"))
    assert "train --timesteps 7000000 --seed 0" in r.stdout.split("train your own", 1)[1]
    assert "steps in" not in r.stdout  # no demo-length training
    assert (tmp_path / "paper-load.png").stat().st_size > 0
