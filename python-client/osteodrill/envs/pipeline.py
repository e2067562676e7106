"""Pipelined stepping over groups of sessions: the machinery of
:class:`~osteodrill.envs.OsteodrillVectorEnv`'s asynchronous mode (``batch_size``; the
semantics are in that class's docstring).

The ``num_envs`` envs are ``num_envs / batch_size`` server sessions ("groups") of
``batch_size`` envs each: group g holds envs ``g·K … g·K + K − 1`` (K = ``batch_size``) and is
created with base seed ``s + g·K``, so that env i has the seed and the episodes it has in one
session of all the envs (the engine seeds env i of a session seeded s with s + i). Each
group's calls are unary gRPC futures: several groups are in flight at once and the server
steps them side by side, while the caller works on the group it received last.
"""

from __future__ import annotations

import queue
from collections.abc import Sequence

import gymnasium
import numpy as np

from ..core.errors import InvalidArgumentError, ServerUnavailableError
from ..core.results import StepResult
from ..core.session import Pending, Session


def concat_steps(results: Sequence[StepResult]) -> StepResult:
    """The groups' step results as one, in env order."""
    if len(results) == 1:
        return results[0]
    first = results[0]
    cat = np.concatenate
    return StepResult(
        obs=cat([r.obs for r in results]),
        reward=cat([r.reward for r in results]),
        terminated=cat([r.terminated for r in results]),
        truncated=cat([r.truncated for r in results]),
        info={k: cat([r.info[k] for r in results]) for k in first.info},
        episode=cat([r.episode for r in results]),
        final_obs=None if first.final_obs is None else cat([r.final_obs for r in results]),
        final_mask=None if first.final_mask is None else cat([r.final_mask for r in results]),
    )


class Groups:
    """The sessions of one vector env, group g = envs ``[g·K, (g+1)·K)``, and their calls in flight.

    Args:
        sessions: the groups' sessions, in env order, each of ``batch_size`` envs.
        batch_size: K, envs per group.
    """

    def __init__(self, sessions: Sequence[Session], batch_size: int):
        self.sessions = list(sessions)
        self.batch_size = int(batch_size)
        self.num_envs = self.batch_size * len(self.sessions)
        # Sent and not yet received: group -> (kind, call). A group is in at most once.
        self._pending: dict[int, tuple[str, Pending]] = {}
        # Groups whose answer has arrived, in arrival order (put by gRPC's callback thread).
        self._answered: queue.SimpleQueue[int] = queue.SimpleQueue()
        # recv() gives up on an answer after the longest deadline of a call plus a margin (s).
        self._wait_s = max(max(s.step_timeout_s, s.client.timeout_s) for s in self.sessions) + 5.0

    def envs_of(self, groups) -> str:
        k = self.batch_size
        return ", ".join(f"{g} (envs {g * k}…{g * k + k - 1})" for g in groups)

    def in_flight(self) -> list[int]:
        """The groups sent and not yet received, ascending."""
        return sorted(self._pending)

    def check_idle(self, what: str) -> None:
        """Raises ``AlreadyPendingCallError`` if any group is in flight."""
        if self._pending:
            raise gymnasium.error.AlreadyPendingCallError(
                f"{what}: group(s) {self.envs_of(self.in_flight())} are in flight: recv() them first", what
            )

    # --- synchronous: every group at once, results in env order ---

    def _wait_all(self, calls: list[Pending]) -> list:
        # Every call is awaited before the first error is raised: no group is left in flight.
        out, error = [], None
        for c in calls:
            try:
                out.append(c.result())
            except Exception as e:  # noqa: BLE001 - re-raised below
                error = error or e
        if error is not None:
            raise error
        return out

    def step_all(self, actions) -> StepResult:
        """Steps every env (all groups side by side); the results in env order."""
        self.check_idle("step()")
        a = self._rows(actions, self.num_envs, "actions")
        k = self.batch_size
        return concat_steps(self._wait_all([s.step_future(a[g * k : (g + 1) * k]) for g, s in enumerate(self.sessions)]))

    def reset_all(self, seed, mask):
        """Resets every env (or those in ``mask``) as one session would; (obs, info) in env order."""
        self.check_idle("reset()")
        results = self._wait_all([s.reset_future(*self._reset_args(g, seed, mask)) for g, s in enumerate(self.sessions)])
        return np.concatenate([r[0] for r in results]), {k: np.concatenate([r[1][k] for r in results]) for k in results[0][1]}

    def _reset_args(self, g: int, seed, mask):
        n, k = self.num_envs, self.batch_size
        if seed is not None and not isinstance(seed, (int, np.integer)):
            seed = list(seed)
            if len(seed) != n:
                raise InvalidArgumentError(f"seed: {len(seed)} seeds for {n} envs")
            seed = seed[g * k : (g + 1) * k]
        elif seed is not None:
            seed = int(seed) + g * k
        if mask is not None:
            mask = np.asarray(mask, dtype=bool).reshape(-1)
            if mask.size != n:
                raise InvalidArgumentError(f"reset_mask: {mask.size} values for {n} envs")
            mask = mask[g * k : (g + 1) * k]
        return seed, mask

    # --- pipelined: send, async_reset, recv ---

    def _rows(self, actions, rows: int, field: str) -> np.ndarray:
        """``actions`` as float32 rows, one per env, checked against the action shape."""
        a = np.asarray(actions, dtype=np.float32)
        per_env = int(np.prod(self.sessions[0].action_shape[1:], dtype=np.int64))
        if a.size != rows * per_env:
            raise InvalidArgumentError(f"{field}: shape {a.shape} for {rows} envs of action shape {self.sessions[0].action_shape[1:]}")
        return a.reshape(rows, *self.sessions[0].action_shape[1:])

    def groups_of(self, env_id) -> tuple[np.ndarray, np.ndarray]:
        """The whole groups ``env_id`` names (ascending) and each env's row in it;
        an :class:`InvalidArgumentError` (a ``ValueError``) naming ``env_id`` for anything else."""
        n, k = self.num_envs, self.batch_size
        if env_id is None:
            ids = np.arange(n)
        else:
            ids = np.asarray(env_id)
            if ids.ndim != 1 or ids.size == 0 or not np.issubdtype(ids.dtype, np.integer):
                raise InvalidArgumentError(
                    f"env_id: must be a non-empty 1-D array of env indices (integers in 0…{n - 1}), got {env_id!r:.80}"
                )
            outside = ids[(ids < 0) | (ids >= n)]
            if outside.size:
                raise InvalidArgumentError(f"env_id: {outside[:8].tolist()} are not envs of this vector env (0…{n - 1})")
        counts = np.bincount(ids, minlength=n)
        if (counts > 1).any():
            raise InvalidArgumentError(f"env_id: env(s) {np.flatnonzero(counts > 1)[:8].tolist()} given more than once")
        per_group = counts.reshape(-1, k).sum(axis=1)
        partial = np.flatnonzero((per_group > 0) & (per_group < k))
        if partial.size:
            raise InvalidArgumentError(
                f"env_id: envs are sent in whole groups of batch_size = {k}; group(s) {self.envs_of(partial[:4])} are only partly given"
            )
        groups = np.flatnonzero(per_group == k)
        busy = [int(g) for g in groups if int(g) in self._pending]
        if busy:
            raise InvalidArgumentError(
                f"env_id: group(s) {self.envs_of(busy)} are already in flight: recv() them before sending them again"
            )
        row = np.empty(n, dtype=np.intp)
        row[ids] = np.arange(ids.size)
        return groups, row

    def _submit(self, g: int, kind: str, call: Pending) -> None:
        self._pending[g] = (kind, call)
        call.add_done_callback(lambda _: self._answered.put(g))

    def send(self, actions, env_id=None) -> None:
        """Steps the groups ``env_id`` names with ``actions`` (row j for env ``env_id[j]``),
        without waiting. Everything is checked before anything is sent."""
        groups, row = self.groups_of(env_id)
        a = self._rows(actions, groups.size * self.batch_size, "actions")
        k = self.batch_size
        for g in groups:
            rows = row[g * k : (g + 1) * k]
            self._submit(int(g), "step", self.sessions[g].step_future(a[rows]))

    def async_reset(self, seed=None) -> None:
        """Resets every env without waiting; ``recv`` gives the first observations group by group."""
        self.check_idle("async_reset()")
        args = [self._reset_args(g, seed, None) for g in range(len(self.sessions))]
        for g, s in enumerate(self.sessions):
            self._submit(g, "reset", s.reset_future(*args[g]))

    def recv(self):
        """The first group to be answered: (kind ``"step"``/``"reset"``, group, result); its
        error (typed, as a synchronous call's) if it failed: the group is then no longer in flight."""
        if not self._pending:
            raise gymnasium.error.NoAsyncCallError("recv(): nothing is in flight: send(actions, env_id) or async_reset() first", "recv")
        try:
            g = self._answered.get(timeout=self._wait_s)
        except queue.Empty:
            raise ServerUnavailableError(f"no answer from the server within {self._wait_s:.0f} s for groups {self.in_flight()}") from None
        kind, call = self._pending.pop(g)
        return kind, g, call.result()

    def cancel(self) -> None:
        """Gives up every call in flight (on close)."""
        pending, self._pending = self._pending, {}
        for _, call in pending.values():
            call.cancel()
