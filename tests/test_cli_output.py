"""What the command line prints for a newcomer to read: the hand configuration of
``bench-detectors`` as lines, SB3's progress, a missing model file's way out."""

import json
import math
import re
import subprocess
import sys

import pytest


def run(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "osteodrill", *args], capture_output=True, text=True, timeout=600, **kwargs)


def test_bench_detectors_prints_the_hand_as_name_value_unit_lines(tmp_path, server):
    r = run("bench-detectors", "--episodes", "10", "--detectors", "none", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-2000:]
    hand = json.loads((tmp_path / "detectors.json").read_text())["plunge"]["hand"]
    lines = [line.strip() for line in r.stdout.splitlines() if line.strip().startswith("hand.")]
    assert len(lines) == len(hand), r.stdout
    assert "{'" not in r.stdout and not re.search(r"\d\.\d{6,}", r.stdout)  # no raw dict, no 16-digit floats
    for line in lines:
        key, value = line.removeprefix("hand.").split(" = ")
        shown, want = re.findall(r"-?\d[\d.e+-]*", value), hand[key.strip()]
        want = want if isinstance(want, list) else [want]
        if all(isinstance(w, (int, float)) for w in want):
            assert len(shown) == len(want) and all(math.isclose(float(s), w, rel_tol=5e-4) for s, w in zip(shown, want)), line
    values = {k.strip(): v for k, v in (line.removeprefix("hand.").split(" = ") for line in lines)}
    assert values["force_n"].endswith("] N") and values["arm_damping_n_s_per_m"].endswith("] N·s/m"), values


@pytest.mark.slow
def test_sb3_training_shows_progress_unless_quiet(tmp_path):
    pytest.importorskip("stable_baselines3")
    args = ("train", "--backend", "sb3", "--timesteps", "1", "--eval-episodes", "0", "--curve-episodes", "0", "--out", str(tmp_path))
    # Off a terminal (this pipe): a few lines, counting the steps SB3 takes (a whole rollout
    # of 256 steps in each of 64 envs), not the one asked.
    r = run(*args)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [line for line in r.stderr.splitlines() if line.startswith("train: ")]
    assert lines[0].startswith("train: 0/16384 steps (0 %)") and lines[-1].startswith("train: 16384/16384 steps (100 %)"), r.stderr
    # Asked for: SB3's own bar (rich, which draws on stdout), even off a terminal.
    r = run(*args, "--progress-bar")
    assert r.returncode == 0 and "16,384" in r.stdout and "━" in r.stdout, r.stdout + r.stderr[-2000:]
    assert not any(line.startswith("train: ") for line in r.stderr.splitlines())
    # --quiet: nothing but the result.
    r = run(*args, "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    assert not any(line.startswith("train") for line in r.stderr.splitlines()) and "━" not in r.stdout, r.stdout + r.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--progress-bar"], "--progress-bar: SB3's, with --backend sb3"),
        (["--backend", "sb3", "--progress-bar", "--quiet"], "--progress-bar, --quiet: give one"),
        (["--backend", "rllib", "--quiet"], "--quiet: the torch and sb3 backends'"),
    ],
)
def test_progress_flags_are_refused_where_they_do_nothing(args, message):
    r = run("train", *args)
    assert r.returncode == 2 and message in r.stderr.splitlines()[-1], r.stderr


def test_evaluate_a_missing_model_file_says_so_and_how_to_make_one(tmp_path):
    from osteodrill.cli.evaluate import POLICIES, TRAIN_COMMAND

    (tmp_path / "out" / "train").mkdir(parents=True)
    for given, why in (("out/train/model.pt", "out/train/model.pt does not exist"), ("out/train", "out/train is a directory")):
        r = run("evaluate", given, cwd=tmp_path)
        last = r.stderr.strip().splitlines()[-1]
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert f"argument policy: {given!r} is neither a baseline" in last and why in last, last
        assert all(name in last for name in POLICIES) and f"`{TRAIN_COMMAND}` writes out/train/model.pt" in last, last
    assert TRAIN_COMMAND.split()[:4] == ["python", "-m", "osteodrill", "train"]
    # The command it gives is one the CLI takes (checked without training: --help).
    r = subprocess.run([sys.executable, *TRAIN_COMMAND.split()[1:], "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "--timesteps" in r.stdout and "--seed" in r.stdout, r.stderr
