"""A session that survives its server (``resilient=True`` on the envs and the SB3 VecEnv).

Every ``snapshot_every`` steps it takes a snapshot of the whole batch
(:func:`~osteodrill.core.client.snapshot_envs`) and keeps the resets and actions since. When
a call finds the server gone (:class:`~osteodrill.ServerUnavailableError`, or its session
unknown to a server at the same address that came back), it asks its backend for a new
session — a new embedded server, or the address again until it answers — loads the snapshot,
replays what came after it, and makes the call again. Every step depends on the state and the
actions alone, so the caller sees the trajectories it would have seen, and no error.

One session, stepped call by call: not with ``batch_size`` groups or a stream.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..core.connection import SNAPSHOT_EVERY
from ..core.errors import ServerUnavailableError, SessionNotFoundError
from ..core.session import Session
from ..core.snapshots import restore_envs, snapshot_envs


class ResilientSession:
    """Wraps a :class:`~osteodrill.core.client.Session` (every attribute but the calls below is
    the session's). ``reconnect()`` returns a new session of the same task, configuration,
    autoreset mode and size on a live server."""

    def __init__(
        self, session: Session, reconnect: Callable[[], Session], snapshot_every: int = SNAPSHOT_EVERY, recover_timeout_s: float = 60.0
    ):
        if snapshot_every < 1:
            raise ValueError(f"snapshot_every must be at least 1, got {snapshot_every}")
        self._session = session
        self._reconnect = reconnect
        self.snapshot_every = int(snapshot_every)
        self.recover_timeout_s = recover_timeout_s
        self._state: bytes | None = None
        self._log: list[tuple[str, tuple]] = []
        self._steps = 0  # steps in the log
        #: How often the server was lost and the session recovered.
        self.recoveries = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._session, name)

    @property
    def session(self) -> Session:
        return self._session

    def reset(self, seed=None, mask=None):
        return self._call("reset", (seed, None if mask is None else np.array(mask, dtype=bool)))

    def step(self, actions):
        return self._call("step", (np.array(actions, dtype=np.float32),))

    def step_one(self, action):
        return self._call("step_one", (np.array(action, dtype=np.float32),))

    def _call(self, op: str, args: tuple):
        try:
            out = getattr(self._session, op)(*args)
        except (ServerUnavailableError, SessionNotFoundError):
            self._recover()
            out = getattr(self._session, op)(*args)
        self._log.append((op, args))
        self._steps += op != "reset"
        if (op == "reset" and args[0] is not None and args[1] is None) or self._steps >= self.snapshot_every:
            # (A full reseed starts every env afresh: the snapshot is that reset's outcome.)
            self._checkpoint()
        return out

    def _checkpoint(self) -> None:
        self._state = snapshot_envs(self._session)
        self._log.clear()
        self._steps = 0

    def _recover(self) -> None:
        deadline = time.monotonic() + self.recover_timeout_s
        while True:
            try:
                self._session = self._reconnect()
                if self._state is not None:
                    restore_envs(self._session, self._state)
                for op, args in self._log:
                    getattr(self._session, op)(*args)
                self.recoveries += 1
                return
            except (ServerUnavailableError, SessionNotFoundError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
