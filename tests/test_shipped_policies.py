"""The learned FeedControl policy the package ships loads, is the full training run's (its
stop head and heat cap with it), and evaluates by name: the same numbers from the command
line as from Python, and twice the same."""

import json
import subprocess
import sys

import pytest

torch = pytest.importorskip("torch", reason="torch is not installed (pip install 'osteodrill[sb3]')")

from osteodrill.cli import evaluate as evaluate_cli  # noqa: E402
from osteodrill.eval import baselines  # noqa: E402
from osteodrill.eval.evaluation import evaluate  # noqa: E402
from osteodrill.eval.tables import HELD_OUT_SEED  # noqa: E402

SEEDS = range(HELD_OUT_SEED, HELD_OUT_SEED + 6)


@pytest.mark.parametrize("name", list(evaluate_cli.SHIPPED))
def test_the_shipped_file_is_small_and_loads_as_the_full_run(name):
    path = evaluate_cli.MODELS / evaluate_cli.SHIPPED[name][0]
    assert path.stat().st_size < 1 << 20, f"{path} is {path.stat().st_size} bytes"
    policy = evaluate_cli.load_shipped(name)
    assert policy.name == name
    # What `train --timesteps 7000000` saves: the PPO with its stop head and under its heat cap.
    assert policy.stop is not None and policy.heat_cap is not None
    assert not policy.net.discrete and policy.net.actor[-1].out_features == 2


def test_the_shipped_policy_evaluates_the_same_twice_and_drills_through(server):
    policy = evaluate_cli.load_shipped("feed_control_ppo")
    first = evaluate(policy, "FeedControl", SEEDS, num_envs=len(SEEDS), server=server, bone={"site": "generic"})
    again = evaluate(
        evaluate_cli.load_shipped("feed_control_ppo"), "FeedControl", SEEDS, num_envs=len(SEEDS), server=server, bone={"site": "generic"}
    )
    # Bit for bit (repr: a record's NaN, a bone never broken through, is not == itself).
    assert repr(first.records) == repr(again.records)
    # What it was trained for: through the bone and stopped in time, and faster than the
    # scripted constant feed on the same bones (a policy that never stops injures, one that
    # barely feeds is slower).
    base = evaluate(
        baselines.ConstantFeedBaseline(len(SEEDS)), "FeedControl", SEEDS, num_envs=len(SEEDS), server=server, bone={"site": "generic"}
    )
    assert first.summary["success_rate"] >= 4 / 6, first.summary
    assert first.summary["time_to_breakthrough_mean_s"] < base.summary["time_to_breakthrough_mean_s"], (first.summary, base.summary)


def test_evaluate_takes_the_shipped_name_as_a_baseline_name(server, tmp_path):
    out = tmp_path / "summary.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "osteodrill",
            "evaluate",
            "feed_control_ppo",
            "constant_feed",
            "--episodes",
            str(len(SEEDS)),
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    header = next(line for line in r.stdout.splitlines() if "feed_control_ppo" in line)
    assert "constant_feed" in header
    # The command's defaults are the held-out seeds and the generic bone: the Python run's numbers.
    cli = json.loads(out.read_text())["feed_control_ppo"]
    python = evaluate(
        evaluate_cli.load_shipped("feed_control_ppo"), "FeedControl", SEEDS, num_envs=len(SEEDS), server=server, bone={"site": "generic"}
    )
    assert cli == pytest.approx(python.summary, nan_ok=True)
