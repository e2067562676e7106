"""Progress of long work: a tqdm bar on a terminal, a few plain lines in a log.

tqdm redraws its bar with carriage returns, which a log file (CI, ``nohup``, a pipe) keeps
as hundreds of lines; off a terminal this prints one line at the start, one at each quarter
and one at the end instead.

Episodes stepped in a batch are counted as they end, but the time they take is the batch's
steps: short episodes end first, and the last ones of a batch run on while the slots that
ran out of seeds step idle beside them, so a rate of episodes ended promises far too little
time for the rest. A :class:`Clock` estimates the time left from the batch steps instead.
"""

from __future__ import annotations

import heapq
import sys
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np


def interactive() -> bool:
    """Whether stderr is a terminal (a bar can redraw itself)."""
    return sys.stderr.isatty()


def _survival(ended: np.ndarray, running: np.ndarray, max_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The Kaplan-Meier survival of episode lengths, steps, from the ``ended`` episodes'
    lengths and the ``running`` ones' ages (each at least that long): ``(t, s)``, ``s[j]`` the
    share of episodes longer than ``t[j]`` (``t[0] = 0``, ``s[0] = 1``). Past the longest
    length seen, the episodes left run to ``max_steps`` (where they are truncated): without
    data the estimate is the longest there can be, not the shortest."""
    times = np.concatenate([ended, running]).astype(float)
    died = np.concatenate([np.ones(len(ended)), np.zeros(len(running))])
    order = np.lexsort((-died, times))  # at a tie, the ends before the ages
    times, died = times[order], died[order]
    at_risk = len(times) - np.arange(len(times))
    factors = np.where(died > 0, 1.0 - 1.0 / np.maximum(at_risk, 1), 1.0)
    t = np.minimum(np.concatenate([[0.0], times, [float(max_steps)]]), max_steps)
    return t, np.concatenate([[1.0], np.cumprod(factors), [0.0]])


def _draw(t: np.ndarray, s: np.ndarray, below: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Lengths drawn from the survival ``(t, s)``, each given that it is longer than the age
    whose survival is ``below`` (1: any episode)."""
    u = rng.random(below.shape) * below
    # The first time the survival falls to u or under: where that episode ends.
    return t[np.minimum(np.searchsorted(-s, -u, side="left"), len(t) - 1)]


def makespan(free: Sequence[float] | np.ndarray, lengths: Sequence[float] | np.ndarray) -> float:
    """Steps until the last episode ends: slots that free up after ``free`` steps each, and
    episodes of ``lengths`` steps waiting, each taking the first slot to free up."""
    if len(free) == 0:
        return 0.0
    heap = sorted(float(f) for f in free)
    for length in lengths:
        heapq.heapreplace(heap, heap[0] + float(length))
    return max(heap)


class Clock:
    """The time left of episodes stepped in batches, from the batch steps they will take.

    ``batches`` are the ``(episodes, slots)`` of the batches to step, in the order they run,
    one after another. Each batch step reports (:meth:`step`) the ages of the episodes
    running, how many wait for a slot, and the lengths of those that ended. A batch step
    costs about the same whatever its episodes do, so the time left is the steps left times
    the time a step took so far; and the steps left are set by the longest episodes, not the
    average one (a batch ends when its last episode does): :meth:`left_s` plays the rest out
    a few times with lengths drawn from those seen (the running episodes count as at least
    their age) and takes the mean of the steps each play needed."""

    #: Plays of the rest per estimate, and the waiting episodes played one by one in each (the
    #: others, further from the end, only add their mean length over the slots).
    PLAYS, PLAYED = 16, 1024

    def __init__(self, batches: Sequence[tuple[int, int]]):
        self.batches = [(int(e), int(n)) for e, n in batches]
        self._lock = threading.Lock()
        self._batch = -1
        self._ended: list[int] = []
        self._running = np.zeros(0)
        self._queued = 0
        self._max_steps = 1
        self._steps, self._stepping_s = 0, 0.0
        self._last: float | None = None
        #: Called (without arguments) by :meth:`step` about once a second: a bar's redraw.
        self.on_second: Callable[[], object] | None = None
        self._second = time.monotonic()

    def step(self, batch: int, running: np.ndarray, queued: int, ended: Sequence[int], max_steps: int) -> None:
        """Before a step of batch ``batch``: the ``running`` episodes' ages, steps; ``queued``
        episodes waiting for a slot; the lengths of those ``ended`` since the last call."""
        now = time.monotonic()
        with self._lock:
            if batch != self._batch:  # a new batch: the time since the last one's step is not a step
                self._batch, self._last = batch, None
            if self._last is not None:
                self._steps += 1
                self._stepping_s += now - self._last
            self._last = now
            self._ended.extend(int(x) for x in ended)
            self._running = np.asarray(running, dtype=float)
            self._queued, self._max_steps = int(queued), max(int(max_steps), 1)
            tick = self.on_second is not None and now - self._second >= 1.0
            if tick:
                self._second = now
        if tick and self.on_second is not None:
            self.on_second()

    def left_s(self) -> float | None:
        """The seconds left, or None before two steps have been timed."""
        with self._lock:
            if self._steps < 2:
                return None
            per_step = self._stepping_s / self._steps
            t, s = _survival(np.asarray(self._ended), self._running, self._max_steps)
            ages = np.minimum(self._running, self._max_steps)
            alive = s[np.searchsorted(t, ages, side="right") - 1]
            mean = float(np.sum(s[:-1] * np.diff(t)))  # the expected length
            episodes, slots = self.batches[self._batch] if self._batch < len(self.batches) else (0, len(ages))
            idle = max(min(slots, episodes) - len(ages), 0)  # ended slots, which the waiting seeds take
            later = self.batches[self._batch + 1 :]
            queued = self._queued
        rng = np.random.default_rng(0)  # the same state gives the same estimate
        plays = []
        for _ in range(self.PLAYS):
            left = np.concatenate([np.where(alive > 0, _draw(t, s, alive, rng) - ages, 0.0), np.zeros(idle if queued else 0)])
            played = min(queued, self.PLAYED)
            free = left + (queued - played) * mean / max(len(left), 1)
            steps = makespan(free, _draw(t, s, np.ones(played), rng)) if queued else float(left.max(initial=0.0))
            for episodes, slots in later:
                first = min(slots, episodes)
                played = min(episodes - first, self.PLAYED)
                free = _draw(t, s, np.ones(first), rng) + (episodes - first - played) * mean / max(first, 1)
                steps += makespan(free, _draw(t, s, np.ones(played), rng))
            plays.append(steps)
        return float(np.mean(plays)) * per_step


class _Lines:
    """tqdm's ``update``/``set_postfix``/``close`` as a few summary lines on stderr."""

    def __init__(self, total: int, desc: str, unit: str, clock: Clock | None = None):
        self.total, self.desc, self.unit, self.clock = max(int(total), 1), desc, unit, clock
        self.n, self.postfix, self.start, self.quarter, self.closed = 0, "", time.monotonic(), 0, False
        self._print()

    def _print(self) -> None:
        elapsed = time.monotonic() - self.start
        eta = ""
        if 0 < self.n < self.total:
            left = elapsed * (self.total - self.n) / self.n if self.clock is None else self.clock.left_s()
            eta = "" if left is None else f", ~{left:.0f} s left"
        post = f", {self.postfix}" if self.postfix else ""
        print(
            f"{self.desc}: {self.n}/{self.total} {self.unit}s ({100 * self.n // self.total} %), {elapsed:.0f} s{eta}{post}",
            file=sys.stderr,
            flush=True,
        )

    def update(self, n: int = 1) -> None:
        self.n += n
        quarter = 4 * self.n // self.total
        if quarter > self.quarter and self.n < self.total:
            self.quarter = quarter
            self._print()

    def set_postfix(self, **kwargs) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in kwargs.items())

    def close(self) -> None:
        if not self.closed:
            self._print()
            self.closed = True


def bar(total: int, desc: str, unit: str, enabled: bool = True, clock: Clock | None = None):
    """A progress bar of ``total`` ``unit``s: tqdm on a terminal, summary lines off it, nothing
    if not ``enabled`` (a disabled tqdm). Has ``update(n)``, ``set_postfix(**kw)`` and ``close()``.
    With a ``clock``, the time left is the clock's (:class:`Clock`), not the rate of ``unit``s."""
    if enabled and not interactive():
        return _Lines(total, desc, unit, clock)
    from tqdm.auto import tqdm

    if clock is None:
        return tqdm(total=total, desc=desc, unit=unit, disable=not enabled)
    return _clocked_tqdm()(clock, total=total, desc=desc, unit=unit, disable=not enabled, bar_format=_CLOCKED_FORMAT)


#: tqdm's format with the clock's estimate (in the postfix) for tqdm's own.
_CLOCKED_FORMAT = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"


def _clocked_tqdm():
    from tqdm.auto import tqdm

    class ClockedTqdm(tqdm):
        """tqdm whose time left is a :class:`Clock`'s, redrawn about once a second as the
        batch steps (a batch's last episodes may take long to end)."""

        def __init__(self, clock: Clock, **kwargs):
            super().__init__(**kwargs)
            clock.on_second = self.tick
            self.clock = clock

        def tick(self) -> None:
            left = self.clock.left_s()
            self.set_postfix_str("" if left is None else f"~{left:.0f} s left")

    return ClockedTqdm
