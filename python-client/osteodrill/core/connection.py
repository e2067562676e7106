"""How an env reaches its server: one frozen :class:`Connection`, taken by
:class:`~osteodrill.OsteodrillEnv`, :class:`~osteodrill.OsteodrillVectorEnv` and the SB3
``OsteodrillVecEnv`` (as ``connection=``, or its fields as keywords of their own).

    from osteodrill import Connection
    lab = Connection(address="drill.lab:50051", token=os.environ["LAB_TOKEN"], tls="lab-ca.pem")
    env = gymnasium.make("osteodrill/FeedControl-v3", connection=lab)
    envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=64, connection=lab)
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import MutableMapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .server import Server

#: Where the steps may travel (``Connection.data_plane``).
DATA_PLANES = ("auto", "grpc", "shared_memory")

#: ``Connection.snapshot_every``'s default: steps between a resilient session's snapshots (a
#: FeedControl batch of 64 envs snapshots 0.4 MB, and a recovery replays at most this many steps).
SNAPSHOT_EVERY = 1000


@dataclasses.dataclass(frozen=True)
class Connection:
    """Where an env's server is and how to talk to it. Every field is checked on construction
    (a ``TypeError`` or ``ValueError`` naming the field); the object is immutable
    (:meth:`replace` gives a changed copy) and picklable.

    Args:
        address: ``host:port`` (or ``unix:PATH``) of a running server. Default ``None``: the
            process's embedded server, started by the first env that needs it, shared by
            every env of the process that gives neither ``address`` nor ``server``, stopped
            when the last closes (a forked child starts its own); in a Ray worker, the server
            of its node (:mod:`osteodrill.cluster`). Given, it wins over ``server``.
        server: a :class:`~osteodrill.Server` (this process's own) to use instead. Default ``None``.
        threads: simulation threads of the embedded server (envs asking for different counts
            get different servers); ignored with ``address`` or ``server``. Default ``None``:
            the server's own (one per core). Results do not depend on it.
        timeout_s: deadline of each call but a step, s. Default 30 s.
        step_timeout_s: deadline of each step, s. Default ``None``: 5 s plus 0.2 ms per env
            (:func:`~osteodrill.core.client.step_timeout`).
        token: bearer token of a server started with ``--auth-token-file``, with ``address``.
            Default ``None``: the ``OSTEODRILL_TOKEN`` environment variable. Not shown by ``repr``.
        tls: ``True`` (TLS, the system's root certificates) or the root certificate(s) to trust
            (a PEM file's path, or its bytes) of a TLS server, with ``address``. Default
            ``None``: plaintext.
        data_plane: where the steps travel: ``"auto"`` (default: shared memory with the
            embedded server, gRPC with ``address``), ``"shared_memory"`` (a server on this
            host started with ``--shared-memory``, run by this user), or ``"grpc"``. The same
            results, bit for bit.
        resilient: survive the server (:mod:`osteodrill.envs.resilient`): snapshot every
            ``snapshot_every`` steps, and when the server dies start the embedded one again
            (or reconnect to ``address``), restore, replay the steps since, and go on with the
            same trajectory and no error. Default ``False``. Not with ``server``.
        snapshot_every: steps between a resilient session's snapshots, at least 1. Default 1000.

    Pickled, a Connection keeps every field but ``server`` (a process of this one): the
    unpickled one has ``server=None``, so an env made from it in another process uses that
    process's embedded server (or its Ray node's), as an unpickled env always has. Copied
    (``copy.deepcopy``, as ``gymnasium.make`` copies its keywords), it is itself.
    """

    address: str | None = None
    server: Server | None = None
    threads: int | None = None
    timeout_s: float = 30.0
    step_timeout_s: float | None = None
    token: str | None = dataclasses.field(default=None, repr=False)
    tls: bool | str | os.PathLike | bytes | None = None
    data_plane: str = "auto"
    resilient: bool = False
    snapshot_every: int = SNAPSHOT_EVERY

    def __post_init__(self) -> None:
        if self.address is not None and (not isinstance(self.address, str) or not self.address.strip()):
            raise TypeError(f"Connection.address: expected 'host:port' or 'unix:PATH' (a non-empty str) or None, got {self.address!r}")
        if self.server is not None and not isinstance(getattr(self.server, "address", None), str):
            raise TypeError(f"Connection.server: expected an osteodrill.Server or None, got {self.server!r}")
        if self.threads is not None:
            if isinstance(self.threads, bool) or not isinstance(self.threads, int):
                raise TypeError(f"Connection.threads: expected an int or None, got {self.threads!r}")
            if self.threads < 1:
                raise ValueError(f"Connection.threads = {self.threads}: must be at least 1")
        object.__setattr__(self, "timeout_s", _seconds("timeout_s", self.timeout_s))
        if self.step_timeout_s is not None:
            object.__setattr__(self, "step_timeout_s", _seconds("step_timeout_s", self.step_timeout_s))
        if self.token is not None and (not isinstance(self.token, str) or not self.token or any(c.isspace() for c in self.token)):
            raise TypeError("Connection.token: expected a non-empty str without whitespace, or None (default: $OSTEODRILL_TOKEN)")
        if self.tls is not None and not isinstance(self.tls, (bool, str, bytes, os.PathLike)):
            raise TypeError(f"Connection.tls: expected True, a PEM file's path, PEM bytes, or None, got {self.tls!r:.80}")
        if self.data_plane not in DATA_PLANES:
            raise ValueError(f"Connection.data_plane = {self.data_plane!r}: must be one of {list(DATA_PLANES)}")
        if not isinstance(self.resilient, bool):
            raise TypeError(f"Connection.resilient: expected a bool, got {self.resilient!r}")
        if isinstance(self.snapshot_every, bool) or not isinstance(self.snapshot_every, int):
            raise TypeError(f"Connection.snapshot_every: expected an int, got {self.snapshot_every!r}")
        if self.snapshot_every < 1:
            raise ValueError(f"Connection.snapshot_every = {self.snapshot_every}: must be at least 1 (steps)")
        if self.resilient and self.server is not None:
            raise ValueError(
                "Connection.resilient = True restarts the embedded server or reconnects to address: give resilient or server, not both"
            )

    def replace(self, **changes: Any) -> Connection:
        """A copy with ``changes`` (checked as on construction)."""
        return dataclasses.replace(self, **changes)

    def __reduce__(self):
        # Positional, so that unpickling checks the fields again; never the server (a process).
        return (type(self), tuple(None if f.name == "server" else getattr(self, f.name) for f in dataclasses.fields(self)))

    # Immutable, and a Server is one process: every copy is the same connection.
    def __copy__(self) -> Connection:
        return self

    def __deepcopy__(self, memo) -> Connection:
        return self


#: The names of :class:`Connection`'s fields: the keywords the envs take for it.
FIELDS = tuple(f.name for f in dataclasses.fields(Connection))


def _seconds(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"Connection.{name}: expected a number of seconds, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"Connection.{name} = {value!r}: must be a positive, finite number of seconds")
    return float(value)


def take_connection(connection: Connection | None, keywords: MutableMapping[str, Any], owner: str) -> Connection:
    """The connection of an env ``owner`` (its class name) given ``connection=`` or the fields
    as keyword arguments, which are taken out of ``keywords`` (what is left is the env's own).
    Both at once is a ``TypeError``."""
    given = {name: keywords.pop(name) for name in FIELDS if name in keywords}
    if connection is None:
        return Connection(**given)
    if not isinstance(connection, Connection):
        raise TypeError(f"{owner}: connection= expected an osteodrill.Connection, got {connection!r:.80}")
    if given:
        raise TypeError(
            f"{owner}.__init__() got connection= and {', '.join(f'{k}=' for k in sorted(given))}: "
            f"give the connection either as connection=Connection(...) or as its fields as keywords, not both"
        )
    return connection
