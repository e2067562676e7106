"""``python -m osteodrill describe`` prints what the docs site's reference pages hold (both are
the server's ``describe``), and refuses a retired version in one line naming the runnable ones."""

import pathlib
import subprocess
import sys

import pytest

REFERENCE = pathlib.Path(__file__).resolve().parent.parent / "docs" / "reference"


def describe(*args):
    return subprocess.run([sys.executable, "-m", "osteodrill", "describe", *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(
    ("args", "page"),
    [
        (["osteodrill/FeedControl-v3"], "tasks/FeedControl-v3.md"),
        (["Breakthrough-v4"], "tasks/Breakthrough-v4.md"),
        (["Breakthrough"], "tasks/Breakthrough-v5.md"),
        (["--configuration"], "configuration.md"),
        (["--versions"], "versions.md"),
    ],
)
def test_describe_prints_the_committed_page(args, page):
    done = describe(*args)
    assert done.returncode == 0, done.stderr
    assert done.stdout == (REFERENCE / page).read_text()


def test_a_retired_version_is_one_line_naming_the_runnable_ones():
    done = describe("osteodrill/FeedControl-v1")
    assert done.returncode == 2 and done.stdout == ""
    line = done.stderr.strip()
    assert "\n" not in line and "Traceback" not in line
    assert "FeedControl-v1 is retired" in line and "runnable: FeedControl-v2, FeedControl-v3" in line
    assert describe().returncode == 2
