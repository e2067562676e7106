"""A thin client of the osteodrill gRPC service: :class:`Client`, a connection that makes
sessions (:class:`~osteodrill.core.session.Session`, which reset and step).

A shared server: ``Client("lab-host:50051", token="...", tls="ca.pem")`` (or the
``OSTEODRILL_TOKEN`` environment variable) sends ``authorization: Bearer <token>`` with every
call and verifies the server's certificate against ``ca.pem`` (``tls=True``: the system's
roots).

The names that lived here before the client was split keep importing from here: the codecs
(:mod:`.codecs`), a step's results (:mod:`.results`), the session (:mod:`.session`) and
snapshot chunking (:mod:`.snapshots`).
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Mapping

import grpc

from ..v1 import osteodrill_pb2 as pb
from ..v1 import osteodrill_pb2_grpc as pb_grpc
from .codecs import config_toml
from .codecs import decode as decode
from .codecs import encode_f32 as encode_f32
from .errors import OsteodrillError, ServerUnavailableError, from_rpc_error
from .plane import fall_back, setup_failed
from .results import LazyInfo as LazyInfo
from .results import StepResult as StepResult
from .server import Server, grpc_channel
from .session import ACTORS as ACTORS
from .session import PROTOCOL_VERSION, Session
from .session import Pending as Pending
from .session import run_timeout as run_timeout
from .session import step_timeout as step_timeout
from .snapshots import SNAPSHOT_CHUNK_ENVS as SNAPSHOT_CHUNK_ENVS
from .snapshots import restore_envs as restore_envs
from .snapshots import snapshot_envs as snapshot_envs

#: Where a session's steps travel (:meth:`Client.create_session`'s ``data_plane``).
DATA_PLANES = {"grpc": pb.DATA_PLANE_GRPC, "shared_memory": pb.DATA_PLANE_SHARED_MEMORY}

AUTORESET_MODES = {
    "next_step": pb.AUTORESET_MODE_NEXT_STEP,
    "same_step": pb.AUTORESET_MODE_SAME_STEP,
    "disabled": pb.AUTORESET_MODE_DISABLED,
}


def _root_certificates(tls: bool | str | os.PathLike | bytes) -> bytes | None:
    if tls is True:
        return None  # grpc's default roots
    if isinstance(tls, bytes):
        return tls
    assert tls is not False  # callers pass tls only when it is set
    return pathlib.Path(tls).read_bytes()


class Client:
    """A connection to an osteodrill server at ``address``.

    Args:
        address: the server: ``host:port``, or ``unix:/path/to/socket`` for one serving a
            Unix-domain socket (``serve --uds``; an embedded :class:`Server` with ``transport="uds"``).
        timeout_s: deadline of each call but a step, s. Creating and resetting 16384 envs
            takes about a second.
        step_timeout_s: deadline of each step, s; default :func:`step_timeout` of the batch.
        server: the :class:`Server` process behind ``address``, if this process started it
            (its log is attached to errors when it dies).
        token: bearer token for a server started with ``--auth-token-file``; default the
            ``OSTEODRILL_TOKEN`` environment variable.
        tls: ``None`` (plaintext), ``True`` (TLS, the system's root certificates), or the root
            certificate(s) to trust: a PEM file's path or its bytes.
    """

    def __init__(
        self,
        address: str,
        timeout_s: float = 30.0,
        server: Server | None = None,
        token: str | None = None,
        tls: bool | str | os.PathLike | bytes | None = None,
        step_timeout_s: float | None = None,
    ):
        self.address = address
        self.timeout_s = timeout_s
        self.step_timeout_s = step_timeout_s
        self.server = server
        token = token if token is not None else os.environ.get("OSTEODRILL_TOKEN") or None
        self.metadata = (("authorization", f"Bearer {token}"),) if token else ()
        # The Python default receive limit (4 MB) is below a 16384-env Breakthrough step
        # (~5 MB, ~10 MB same-step: CreateSessionResponse.step_response_bytes).
        options = [("grpc.max_receive_message_length", 256 << 20), ("grpc.max_send_message_length", 64 << 20)]
        credentials = grpc.ssl_channel_credentials(root_certificates=_root_certificates(tls)) if tls else None
        self._channel = grpc_channel(address, options, credentials)
        self._stub = pb_grpc.OsteodrillStub(self._channel)

    def call(self, method: str, request, timeout_s: float | None = None):
        try:
            return getattr(self._stub, method)(request, timeout=timeout_s or self.timeout_s, metadata=self.metadata)
        except grpc.RpcError as err:
            raise self.error(err) from None

    def error(self, err: grpc.RpcError) -> OsteodrillError:
        log = self.server.stderr_tail() if self.server is not None and not self.server.alive() else None
        e = from_rpc_error(err, log)
        if isinstance(e, ServerUnavailableError) and self.server is not None and not self.server.alive():
            e.message = f"the osteodrill server (pid {self.server.pid}) died: {e.message}"
            e.args = (e.message,)
        return e

    def server_info(self) -> pb.GetServerInfoResponse:
        return self.call("GetServerInfo", pb.GetServerInfoRequest())

    def spec(self, task: str, config: str | Mapping | None = None) -> pb.Spec:
        """The spec a session of ``task`` with ``config`` would have."""
        req = pb.GetSpecRequest(task=pb.TaskQuery(task=task, config_toml=config_toml(config)))
        return self.call("GetSpec", req).spec

    def create_session(
        self,
        task: str,
        num_envs: int,
        seed: int = 0,
        autoreset_mode: str = "next_step",
        config: str | Mapping | None = None,
        data_plane: str = "auto",
    ) -> Session:
        """A new session. ``data_plane``: where its steps travel — ``"grpc"`` (the Step rpc),
        ``"shared_memory"`` (a region shared with a server on this host, run by this user:
        :mod:`osteodrill.core.plane`; a server started without ``--shared-memory`` refuses
        it), or ``"auto"`` (the default: shared memory with this process's embedded server,
        gRPC otherwise). Either gives the same results, bit for bit. A plane that cannot be
        set up raises with ``"shared_memory"``; with ``"auto"`` the session steps over gRPC
        instead, with a :class:`~osteodrill.core.plane.PlaneFallbackWarning`."""
        if autoreset_mode not in AUTORESET_MODES:
            raise ValueError(f"autoreset_mode must be one of {sorted(AUTORESET_MODES)}, got {autoreset_mode!r}")
        if data_plane not in (*DATA_PLANES, "auto"):
            raise ValueError(f"data_plane must be one of {sorted((*DATA_PLANES, 'auto'))}, got {data_plane!r}")
        auto = data_plane == "auto"
        if auto:
            # (a Ray node's server reference has no plane to offer: gRPC.)
            data_plane = "shared_memory" if getattr(self.server, "shared_memory", False) else "grpc"
        req = pb.CreateSessionRequest(
            protocol_version=PROTOCOL_VERSION,
            task=task,
            num_envs=int(num_envs),
            seed=int(seed) % (1 << 64),
            autoreset_mode=AUTORESET_MODES[autoreset_mode],
            config_toml=config_toml(config),
            data_plane=DATA_PLANES[data_plane],
        )
        try:
            created = self.call("CreateSession", req)
        except OsteodrillError as e:
            if not (auto and data_plane == "shared_memory" and setup_failed(e)):
                raise
            fall_back(e.message)
            req.data_plane = DATA_PLANES["grpc"]
            created = self.call("CreateSession", req)
        return Session(self, created, int(num_envs), autoreset_mode, plane_fallback=auto)

    def restore_session(self, state: bytes) -> tuple[Session, tuple]:
        """A new session loaded with a snapshot (:meth:`Session.snapshot`, from this server or
        one started with the same snapshot key): the snapshot's task, configuration,
        autoreset mode and envs. Returns the session and its (obs, info, episode)."""
        r = self.call("Restore", pb.RestoreRequest(protocol_version=PROTOCOL_VERSION, state=bytes(state)))
        mode = next(k for k, v in AUTORESET_MODES.items() if v == r.autoreset_mode)
        session = Session(self, r, int(r.num_envs), mode)
        return session, session._reset_result(r.outputs)

    def close(self) -> None:
        self._channel.close()
