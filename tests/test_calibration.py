"""The calibration (``osteodrill-server calibrate``): the committed defaults are still the fit of
the committed measurements (a quick re-fit from them lands inside the bootstrap intervals), the
report shows the rows and the cross-validation, bad input is a one-line error; and the retired task
ids (FeedControl-v0/-v1, Breakthrough-v0 to -v2), whose physics is gone, are Gymnasium's DeprecatedEnv."""

import json
import pathlib
import subprocess

import gymnasium
import osteodrill  # noqa: F401  (registers the envs)
import pytest
import tomllib
from osteodrill.core.server import find_server_binary

ROOT = pathlib.Path(__file__).resolve().parent.parent
COMMITTED = ROOT / "docs" / "validation"
MEASUREMENTS = COMMITTED / "measurements.toml"


def calibrate(*args):
    return subprocess.run([str(find_server_binary()), "calibrate", *args], capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_a_quick_refit_from_the_defaults_lands_inside_the_intervals(tmp_path):
    committed = json.loads((COMMITTED / "calibration.json").read_text())
    done = calibrate(
        "--measurements",
        str(MEASUREMENTS),
        "--out",
        str(tmp_path),
        "--bones",
        str(committed["budget"]["bones"]),
        "--iterations",
        "15",
        "--replicates",
        "0",
        "--refit-iterations",
        "0",
        "--held-out-iterations",
        "0",
        "--from-defaults",
    )
    assert done.returncode == 0, done.stderr
    refit = json.loads((tmp_path / "calibration.json").read_text())
    # The defaults are (near) the optimum: a re-fit from them lowers no stage's loss by more
    # than 10 % ...
    for (name, _, fitted), (_, start, after) in zip(committed["losses"], refit["losses"]):
        assert abs(start - fitted) <= 1e-3 * max(1.0, fitted), (name, start, fitted)  # the constants round the fit
        assert after >= 0.9 * start, (name, start, after)
    # ... and lands inside each interval spanned with the fit and the control (the few
    # bootstrap replicates may all fall on one side of the fit; and a short refit from the fit
    # on its own bones, which this is, moves as the control did), give or take 5 % of the
    # bounds: the cutting stage's exponents lie along a shallow valley (the size and the
    # strain-rate exponents trade off in the speed rows), where a simplex's first steps still
    # move them a little.
    for old, new in zip(committed["params"], refit["params"]):
        assert old["key"] == new["key"]
        if not old["fitted"]:
            continue
        span = (*old["interval"], old["value"], old["control"])
        lo, hi = min(span), max(span)
        slack = 0.05 * (old["bounds"][1] - old["bounds"][0])
        assert lo - slack <= new["value"] <= hi + slack, (old["key"], new["value"], (lo, hi))
    for name in ("calibration.md", "calibrated.toml"):
        assert (tmp_path / name).stat().st_size > 0


def test_the_committed_report_shows_the_fit_and_the_cross_validation():
    rep = json.loads((COMMITTED / "calibration.json").read_text())
    rows = rep["rows"]
    assert len(rows) >= 35 and len({r["source"] for r in rows}) >= 10
    md = (COMMITTED / "calibration.md").read_text()
    assert "bootstrap" in md and "held out" in md
    why = {r["id"]: r.get("model_outside") for r in tomllib.loads(MEASUREMENTS.read_text())["row"]}
    for r in rows:
        assert r["inside"] == (r["measured"][0] <= r["fitted"] <= r["measured"][1]), r["id"]
        assert r["id"] in md
        # A row the fit leaves outside is named with the reason the model cannot reach it: a
        # row the fit moved outside without one fails here, and measurements.toml must follow.
        if not r["inside"]:
            assert why[r["id"]], r["id"]
            line = next(x for x in md.splitlines() if f"`{r['id']}`" in x)
            assert line.rstrip().endswith(f"| {why[r['id']]} |"), r["id"]
    for p in rep["params"]:
        assert p["bounds"][0] <= p["value"] <= p["bounds"][1], p["key"]


def test_bad_arguments_are_one_line_errors(tmp_path):
    done = calibrate("--measurements", str(tmp_path / "missing.toml"), "--out", str(tmp_path))
    assert done.returncode != 0 and "missing.toml" in done.stderr and "panicked" not in done.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(MEASUREMENTS.read_text().replace('quantity = "thrust_n"', 'quantity = "thrust_newtons"', 1))
    done = calibrate("--measurements", str(bad), "--out", str(tmp_path / "out"))
    assert done.returncode != 0 and "thrust_newtons" in done.stderr and str(bad) in done.stderr, done.stderr
    done = calibrate("--measurements", str(MEASUREMENTS), "--out", str(tmp_path), "--bones", "1")
    assert done.returncode != 0 and "--bones" in done.stderr


@pytest.mark.parametrize(
    ("task", "old", "current"),
    [("FeedControl", old, 3) for old in (0, 1)] + [("Breakthrough", old, 5) for old in (0, 1, 2)],
)
def test_an_old_version_is_deprecated_for_the_current_one(task, old, current):
    with pytest.raises(gymnasium.error.DeprecatedEnv, match=f"{task}-v{current}"):
        gymnasium.make(f"osteodrill/{task}-v{old}")
