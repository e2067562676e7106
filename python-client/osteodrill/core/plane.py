"""The shared-memory data plane of a session (the wire's ``SharedMemory``).

A session created with ``data_plane="shared_memory"`` on a server of this host steps through
a memory region instead of a Step rpc: the client writes the actions into the region, sends
one byte over the session's Unix socket, and reads the outputs once the server's byte comes
back. The region is a memfd the server sealed against shrinking and growing and handed over
the socket; gRPC stays for everything else (reset, snapshots, close). The outputs are the
bytes a StepResponse would carry, so a step's result is the gRPC step's, bit for bit.

The server serves the socket to its own user only (another user's connection is closed at
once) and gives each connection a moment to send the session id, without making any other
wait. A plane that cannot be set up (the server could not open it, or the region did not come
within :data:`HANDSHAKE_S`) is an error when ``data_plane="shared_memory"`` was asked for; with
``"auto"`` the session steps over gRPC instead, with a :class:`PlaneFallbackWarning`.
"""

from __future__ import annotations

import mmap
import os
import socket
import struct
import warnings
from typing import Any, NamedTuple

import grpc
import numpy as np

from ..v1 import osteodrill_pb2 as pb
from .errors import OsteodrillError, ServerUnavailableError, from_code

#: The region's header: magic, status (0 or a gRPC code), message length; the message at 16.
_MAGIC = b"ODSHM\0\0\x01"
_STATUS = struct.Struct("<II")

#: numpy dtypes of the wire's data types.
_DTYPES = {
    pb.DATA_TYPE_FLOAT32: np.float32,
    pb.DATA_TYPE_FLOAT64: np.float64,
    pb.DATA_TYPE_UINT8: np.uint8,
    pb.DATA_TYPE_BOOL: np.bool_,
    pb.DATA_TYPE_UINT64: np.uint64,
}


def socket_address(path: str) -> str:
    """The ``socket`` module's address of a plane's socket: ``@name`` is a name in Linux's
    abstract namespace (a leading NUL byte), anything else a path."""
    return "\0" + path[1:] if path.startswith("@") else path


#: How long a client waits for its region, s (for each of connect, send and receive): the
#: server gives a connection 2 s to send the session id and answers at once.
HANDSHAKE_S = 5.0


class PlaneFallbackWarning(RuntimeWarning):
    """A session asked for with ``data_plane="auto"`` got no shared-memory plane: it steps
    over gRPC (the same results, bit for bit; slower)."""


def fall_back(reason: str) -> None:
    """Warns that a session steps over gRPC because its plane could not be set up."""
    warnings.warn(
        f"the shared-memory plane could not be set up ({reason}): the session steps over gRPC (data_plane='grpc' asks for that)",
        PlaneFallbackWarning,
        stacklevel=4,
    )


def setup_failed(e: OsteodrillError) -> bool:
    """Whether a CreateSession's error is the server failing to set up the plane (INTERNAL
    "shared memory: …") or refusing it (FAILED_PRECONDITION "… no shared-memory plane …")."""
    named = "shared memory" in e.message or "shared-memory" in e.message
    return named and e.code in (grpc.StatusCode.INTERNAL, grpc.StatusCode.FAILED_PRECONDITION)


class PlaneClosed(ServerUnavailableError):
    """The plane's connection ended (the server stopped, or closed the session's plane)."""


class Outputs:
    """A step's outputs, copied out of the region in one block: each array a view of the
    copy (writable, the caller's own, as a gRPC step's decoded arrays are).

    Arrays of one dtype and one env each that lie end to end in the block (the info columns:
    ten float64, six bools) are one 2-D view, made when the first of them is read, whose rows
    are the arrays: a row costs a seventh of a view of its own, and a vector step reads 22."""

    __slots__ = ("block", "groups", "views")

    def __init__(self, block: np.ndarray, groups: dict[str, _Group]):
        self.block, self.groups = block, groups
        self.views: dict[str, np.ndarray] = {}

    def get(self, name: str) -> np.ndarray | None:
        """The array ``name``; None for one this session's mode has not (``final_obs``)."""
        return self[name] if name in self.groups else None

    def infos(self, runs: list[tuple[_Group, tuple[str, ...]]]) -> dict[str, np.ndarray]:
        """The info arrays, by field name: ``runs`` are the groups holding them with each
        row's field name (:attr:`SharedPlane.info_runs`), a view per group."""
        out: dict[str, np.ndarray] = {}
        for g, fields in runs:
            if g.names[0] not in self.views:
                self._fill(g)
            out.update((field, self.views[name]) for field, name in zip(fields, g.names) if field)
        return out

    def __getitem__(self, name: str) -> np.ndarray:
        view = self.views.get(name)
        if view is None:
            self._fill(self.groups[name])
            view = self.views[name]
        return view

    def _fill(self, g: _Group) -> None:
        """The views of group ``g``'s arrays: the group's one view, or its rows."""
        whole = self.block[g.start : g.stop].view(g.dtype).reshape(g.shape)
        if len(g.names) == 1:
            self.views[g.names[0]] = whole
        else:
            self.views.update(zip(g.names, whole))


class _Group(NamedTuple):
    """Arrays lying end to end in an outputs block: (start, stop) in the block, their dtype,
    the view's shape (one row per name when several), and their names."""

    start: int
    stop: int
    dtype: np.dtype
    shape: tuple[int, ...]
    names: tuple[str, ...]


def _groups(spans: dict[str, tuple[int, int, np.dtype, tuple[int, ...]]]) -> dict[str, _Group]:
    """Each array's :class:`_Group`: runs of 1-D arrays of one dtype and length, end to end."""
    runs: list[list[tuple[str, int, int, np.dtype, tuple[int, ...]]]] = []
    for name, (start, stop, dtype, shape) in sorted(spans.items(), key=lambda kv: kv[1][0]):
        last = runs[-1][-1] if runs else None
        if last is not None and len(shape) == 1 and last[4] == shape and last[3] == dtype and last[2] == start:
            runs[-1].append((name, start, stop, dtype, shape))
        else:
            runs.append([(name, start, stop, dtype, shape)])
    out: dict[str, _Group] = {}
    for run in runs:
        names = tuple(r[0] for r in run)
        shape = run[0][4] if len(run) == 1 else (len(run), *run[0][4])
        g = _Group(run[0][1], run[-1][2], run[0][3], shape, names)
        out |= dict.fromkeys(names, g)
    return out


def _info_runs(groups: dict[str, _Group], fields: list[str]) -> list[tuple[_Group, tuple[str, ...]]]:
    """The groups holding the info arrays ``info/<field>``, each with its rows' field names
    ("" for a row that is not an info array, should a group hold one)."""
    runs = dict.fromkeys(groups[f"info/{f}"] for f in fields)
    return [(g, tuple(n[len("info/") :] if n.startswith("info/") else "" for n in g.names)) for g in runs]


class SharedPlane:
    """A session's region and socket: :meth:`send` the actions, :meth:`receive` the outputs."""

    def __init__(self, shared: pb.SharedMemory, session_id: str, spec: pb.Spec, num_envs: int, same_step: bool, timeout_s: float):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self.sock.settimeout(timeout_s)
            self.sock.connect(socket_address(shared.socket_path))
            self.sock.sendall(session_id.encode() + b"\n")
            _, fds, _, _ = socket.recv_fds(self.sock, 1, 1)
            if len(fds) != 1:
                raise ServerUnavailableError("the shared-memory plane sent no region")
            try:
                self.map = mmap.mmap(fds[0], shared.region_bytes)
            finally:
                os.close(fds[0])
        except OSError as e:
            self.sock.close()
            raise ServerUnavailableError(f"the shared-memory plane at {shared.socket_path}: {e}") from None
        if self.map[:8] != _MAGIC:
            self.close()
            raise ServerUnavailableError("the shared-memory region is not the server's (wrong magic)")
        off = {k: int(v) for k, v in shared.offsets.items()}
        n = num_envs
        box = spec.action.WhichOneof("kind") == "box"
        self.actions = np.frombuffer(self.map, np.float32, n * int(np.prod(spec.action.box.shape)) if box else n, off["actions"])
        self.actions = self.actions.reshape((n, *spec.action.box.shape) if box else (n,))
        obs_shape = (n, *spec.observation.box.shape)
        arrays: dict[str, tuple[Any, tuple[int, ...]]] = {
            "obs": (np.float32, obs_shape),
            "reward": (np.float32, (n,)),
            "terminated": (np.bool_, (n,)),
            "truncated": (np.bool_, (n,)),
            "episode": (np.uint64, (n,)),
        }
        if same_step:
            arrays |= {"final_obs": (np.float32, obs_shape), "final_mask": (np.bool_, (n,))}
        arrays |= {f"info/{f.name}": (_DTYPES[f.dtype], (n,)) for f in spec.info_fields}
        # Every output lies in one block after the actions: a step copies the block once.
        self.start = min(off[k] for k in arrays)
        end = max(off[k] + np.dtype(d).itemsize * int(np.prod(shape)) for k, (d, shape) in arrays.items())
        self.size = end - self.start
        # Each array's (start, stop) in the block, dtype and shape, and the runs they make,
        # worked out once.
        spans = {
            k: (off[k] - self.start, off[k] - self.start + np.dtype(d).itemsize * int(np.prod(shape)), np.dtype(d), shape)
            for k, (d, shape) in arrays.items()
        }
        self.groups = _groups(spans)
        self.info_names = [f.name for f in spec.info_fields]
        self.info_runs = _info_runs(self.groups, self.info_names)

    def send(self, actions: np.ndarray) -> None:
        """Writes the actions and asks for a step."""
        self.actions[...] = actions
        try:
            self.sock.sendall(b"\x01")
        except OSError as e:
            raise ServerUnavailableError(f"the shared-memory plane is gone: {e}") from None

    def receive(self, timeout_s: float) -> Outputs:
        """Waits for the step (at most ``timeout_s``) and copies its outputs out of the region
        (the next step overwrites them)."""
        # Sleeps on the socket rather than spinning on the region: a spinning client takes
        # the core the server's pool steps the batch on, which costs a batch far more than
        # the few microseconds it saves a single env (docs/explanation/benchmarks.md).
        self.sock.settimeout(timeout_s)
        try:
            got = self.sock.recv(1)
        except TimeoutError:
            raise ServerUnavailableError(f"no answer to a shared-memory step within {timeout_s:.1f} s (step_timeout_s)") from None
        except OSError as e:
            raise PlaneClosed(f"the shared-memory plane is gone: {e}") from None
        if not got:
            raise PlaneClosed("the server closed the shared-memory plane (it stopped, or the session was closed)")
        code, length = _STATUS.unpack_from(self.map, 8)
        if code:
            message = bytes(self.map[16 : 16 + min(length, 4096)]).decode("utf-8", "replace")
            raise from_code(code, message)
        block = np.empty(self.size, np.uint8)
        block[:] = np.frombuffer(self.map, np.uint8, self.size, self.start)
        return Outputs(block, self.groups)

    def close(self) -> None:
        # The actions' view holds the map's buffer: drop it first, then the map.
        self.actions = None  # type: ignore[assignment]
        try:
            self.map.close()
        except BufferError:  # an array the caller still holds maps it; the OS frees it with them
            pass
        self.sock.close()


__all__ = ["HANDSHAKE_S", "Outputs", "PlaneClosed", "PlaneFallbackWarning", "SharedPlane", "OsteodrillError"]
