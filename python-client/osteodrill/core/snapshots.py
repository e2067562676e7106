"""A session's envs saved and loaded whole, however many: :func:`snapshot_envs` frames the
server's snapshots of at most :data:`SNAPSHOT_CHUNK_ENVS` envs each into one bytes object,
:func:`restore_envs` loads them back (all or nothing)."""

from __future__ import annotations

import struct
from collections.abc import Sequence

from .errors import InvalidArgumentError
from .session import Session

#: Envs per Snapshot and Restore call: a snapshot is about 4-6 KB per env, and a Restore request
#: must stay under the server's max_request_bytes (4 MiB by default).
SNAPSHOT_CHUNK_ENVS = 256
_STATE_MAGIC = b"ODPYSTAT"


def snapshot_envs(session: Session, env_ids: Sequence[int] | None = None) -> bytes:
    """The state of the envs ``env_ids`` (default all) of ``session``, as one bytes object: the
    server's snapshots of at most :data:`SNAPSHOT_CHUNK_ENVS` envs each, framed (magic, then
    per chunk its env count and length)."""
    ids = list(range(session.num_envs)) if env_ids is None else [int(i) for i in env_ids]
    out = [_STATE_MAGIC, struct.pack("<I", -(-len(ids) // SNAPSHOT_CHUNK_ENVS))]
    for k in range(0, len(ids), SNAPSHOT_CHUNK_ENVS):
        part = ids[k : k + SNAPSHOT_CHUNK_ENVS]
        blob = session.snapshot(part)
        out.append(struct.pack("<IQ", len(part), len(blob)))
        out.append(blob)
    return b"".join(out)


def _chunks(state: bytes) -> list[tuple[int, bytes]]:
    view = memoryview(state)
    if bytes(view[:8]) != _STATE_MAGIC or len(view) < 12:
        raise InvalidArgumentError("state: not an osteodrill env state (get_state's bytes)")
    (count,) = struct.unpack_from("<I", view, 8)
    at, chunks = 12, []
    for _ in range(count):
        if len(view) < at + 12:
            raise InvalidArgumentError("state: cut short")
        n, length = struct.unpack_from("<IQ", view, at)
        at += 12
        if len(view) < at + length:
            raise InvalidArgumentError("state: cut short")
        chunks.append((n, bytes(view[at : at + length])))
        at += length
    if at != len(view):
        raise InvalidArgumentError(f"state: {len(view) - at} bytes after its end")
    return chunks


def restore_envs(session: Session, state: bytes, env_ids: Sequence[int] | None = None):
    """Loads :func:`snapshot_envs`' bytes into the envs ``env_ids`` of ``session`` (default
    0 … n − 1 for a state of n envs). Returns every env's (obs, info, episode) after the load.
    All or nothing: the framing is read whole first, and if the server refuses a later chunk
    the envs already loaded get their own state back before the error (an
    :class:`~osteodrill.InvalidArgumentError` naming ``state``) is raised."""
    chunks = _chunks(state)
    total = sum(n for n, _ in chunks)
    ids = list(range(total)) if env_ids is None else [int(i) for i in env_ids]
    if len(ids) != total:
        raise InvalidArgumentError(f"env_ids: {len(ids)} envs named, the state holds {total}")
    if len(chunks) == 1:
        return session.restore(chunks[0][1], ids)
    backup = snapshot_envs(session, ids)
    result, at = None, 0
    try:
        for n, blob in chunks:
            result = session.restore(blob, ids[at : at + n])
            at += n
    except InvalidArgumentError:
        for (n, blob), k in zip(_chunks(backup), range(0, at, SNAPSHOT_CHUNK_ENVS)):
            session.restore(blob, ids[k : k + n])
        raise
    return result
