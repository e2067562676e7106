"""Progress off a terminal, and the one-line hints for a missing extra."""

import io
import sys

import numpy as np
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


class FakeTime:
    """A monotonic clock that moves only when told."""

    def __init__(self):
        self.now = 0.0

    def monotonic(self):
        return self.now


def timeline(batches, slots, max_steps, monkeypatch, step_s=0.01):
    """Steps ``batches`` (lists of episode lengths, steps) one after another in batches of
    ``slots``, as :func:`osteodrill.eval.evaluation.episodes` does (an ended episode's slot
    takes the next seed; the batch steps until its last episode ends), each batch step
    ``step_s``; yields ``(done, episodes, clock's estimate, the rate of episodes' estimate,
    the true time left)`` after each step that ended an episode."""
    fake = FakeTime()
    monkeypatch.setattr(progress, "time", fake)
    clock = progress.Clock([(len(b), slots) for b in batches])
    total = sum(map(len, batches))
    done, rows = 0, []
    for k, lengths in enumerate(batches):
        n = min(slots, len(lengths))
        age, length, active, waiting = np.zeros(n), np.array(lengths[:n], float), np.ones(n, bool), list(lengths[n:])
        while active.any():
            fake.now += step_s
            age += active
            ended = active & (age >= length)
            clock.step(k, age[active & ~ended], len(waiting), age[ended], max_steps)
            for i in np.flatnonzero(ended):
                done += 1
                if waiting:
                    age[i], length[i] = 0, waiting.pop(0)
                else:
                    active[i] = False
            if ended.any():
                rows.append((done, clock.left_s(), fake.now * (total - done) / done, fake.now))
    end = fake.now
    return [(d, total, left, rate, end - now) for d, left, rate, now in rows]


def at(rows, share):
    """The row at which ``share`` of the episodes had ended."""
    return next(r for r in rows if r[0] >= share * r[1])


# FeedControl's episodes: most end at breakthrough after 4-12 s, some run to the 30 s limit.
# Short episodes end first, and a batch's last ones run on while emptied slots step idle.
MIXED = np.where(np.random.default_rng(0).random(800) < 0.1, 3000, np.random.default_rng(1).integers(400, 1200, 800)).tolist()


@pytest.mark.parametrize(
    ("batches", "slots"),
    [
        ([MIXED[:400]], 64),
        ([MIXED], 64),
        ([MIXED[:200], MIXED[200:400]], 64),
        ([np.random.default_rng(2).integers(300, 3000, 500).tolist()], 32),
    ],
)
def test_the_time_left_holds_where_the_rate_of_episodes_ended_does_not(batches, slots, monkeypatch):
    rows = timeline(batches, slots, 3000, monkeypatch)
    for share in (0.25, 0.5, 0.75, 0.9):
        _, _, left, _, true = at(rows, share)
        assert 0.75 <= left / true <= 1.33, (share, left, true)


def test_the_rate_of_episodes_ended_promises_too_little(monkeypatch):
    # What the bar said before (elapsed × left / done): "150/200, ~6 s left" that took 45 s.
    rows = timeline([MIXED[:200]], 64, 3000, monkeypatch)
    _, _, _, rate, true = at(rows, 0.75)
    assert rate < 0.5 * true, (rate, true)


def test_no_estimate_before_two_steps_and_the_lines_print_the_clocks(monkeypatch):
    fake = FakeTime()
    monkeypatch.setattr(progress, "time", fake)
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    clock = progress.Clock([(8, 4)])
    bar = progress.bar(8, "evaluate", "episode", clock=clock)
    clock.step(0, np.zeros(4), 4, [], 100)
    assert clock.left_s() is None
    for _ in range(50):
        fake.now += 0.1
        clock.step(0, np.full(4, 50.0 + _), 4, [], 100)
    fake.now += 0.1
    clock.step(0, np.full(2, 100.0), 4, [100, 100], 100)  # two ended at the limit: the rest will too
    left = clock.left_s()
    # Two running at the limit end now, then the four waiting run 100 steps of 0.1 s in the four slots.
    assert left == pytest.approx(10.0, rel=0.05)
    bar.update(2)
    bar.close()
    assert f"~{left:.0f} s left" in err.getvalue().splitlines()[1] and "~" not in err.getvalue().splitlines()[0]


def test_makespan_is_set_by_the_slot_that_frees_last():
    assert progress.makespan([5.0, 1.0], []) == 5.0
    assert progress.makespan([0.0, 0.0], [3.0, 3.0, 3.0]) == 6.0
    assert progress.makespan([4.0, 0.0], [3.0, 3.0]) == 6.0  # both waiting go to the slot free first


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
