"""Progress off a terminal, and the one-line hints for a missing extra."""

import io
import sys

import pytest
from osteodrill.__main__ import missing_extra
from osteodrill.core import progress


def test_off_a_terminal_progress_is_a_few_lines(monkeypatch):
    err = io.StringIO()  # not a tty
    monkeypatch.setattr(sys, "stderr", err)
    bar = progress.bar(1000, "bench", "episode")
    for _ in range(1000):
        bar.update(1)
    bar.set_postfix(loss="0.1")
    bar.close()
    bar.close()  # idempotent, as tqdm's
    lines = err.getvalue().splitlines()
    # The start, the quarters 25/50/75 %, the end: five lines for a thousand updates.
    assert len(lines) == 5 and "\r" not in err.getvalue()
    assert lines[0].startswith("bench: 0/1000 episodes (0 %)")
    assert lines[2].startswith("bench: 500/1000 episodes (50 %)")
    assert lines[-1].startswith("bench: 1000/1000 episodes (100 %)") and lines[-1].endswith("loss=0.1")


def test_disabled_progress_is_silent_and_a_terminal_gets_tqdm(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    bar = progress.bar(10, "x", "step", enabled=False)
    bar.update(10)
    bar.close()
    assert err.getvalue() == ""
    monkeypatch.setattr(progress, "interactive", lambda: True)
    from tqdm.auto import tqdm

    bar = progress.bar(10, "x", "step")
    assert isinstance(bar, tqdm)
    bar.close()


@pytest.mark.parametrize(
    ("name", "hint"),
    [
        ("matplotlib", "pip install 'osteodrill[plot]'"),
        ("matplotlib.pyplot", "pip install 'osteodrill[plot]'"),
        ("stable_baselines3", "pip install 'osteodrill[sb3]'"),
        ("torch", "pip install 'osteodrill[sb3]'"),
        ("grpc", None),
    ],
)
def test_a_missing_optional_dependency_names_its_extra(name, hint):
    assert missing_extra(ModuleNotFoundError(f"No module named {name!r}", name=name)) == hint
