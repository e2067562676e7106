"""Progress of long work: a tqdm bar on a terminal, a few plain lines in a log.

tqdm redraws its bar with carriage returns, which a log file (CI, ``nohup``, a pipe) keeps
as hundreds of lines; off a terminal this prints one line at the start, one at each quarter
and one at the end instead.
"""

from __future__ import annotations

import sys
import time


def interactive() -> bool:
    """Whether stderr is a terminal (a bar can redraw itself)."""
    return sys.stderr.isatty()


class _Lines:
    """tqdm's ``update``/``set_postfix``/``close`` as a few summary lines on stderr."""

    def __init__(self, total: int, desc: str, unit: str):
        self.total, self.desc, self.unit = max(int(total), 1), desc, unit
        self.n, self.postfix, self.start, self.quarter, self.closed = 0, "", time.monotonic(), 0, False
        self._print()

    def _print(self) -> None:
        elapsed = time.monotonic() - self.start
        eta = f", ~{elapsed * (self.total - self.n) / self.n:.0f} s left" if 0 < self.n < self.total else ""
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


def bar(total: int, desc: str, unit: str, enabled: bool = True):
    """A progress bar of ``total`` ``unit``s: tqdm on a terminal, summary lines off it, nothing
    if not ``enabled`` (a disabled tqdm). Has ``update(n)``, ``set_postfix(**kw)`` and ``close()``."""
    if enabled and not interactive():
        return _Lines(total, desc, unit)
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled)
