"""Starting the ``osteodrill-server`` binary, or connecting to a running one."""

from __future__ import annotations

import atexit
import contextlib
import os
import pathlib
import secrets
import shutil
import subprocess
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from typing import Any

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from .errors import ServerNotFoundError, ServerUnavailableError

BINARY = "osteodrill-server"
SERVICE = "osteodrill.v1.Osteodrill"


def cores() -> int:
    """The cores this process may run on (its CPU affinity, where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def find_server_binary(explicit: str | os.PathLike | None = None) -> pathlib.Path:
    """Where the server binary is: ``explicit``, ``$OSTEODRILL_SERVER``, one shipped inside the
    package (``osteodrill/bin``), ``target/release`` of the workspace this package sits in (or
    that the working directory is in), or ``PATH``."""
    candidates: list[pathlib.Path] = []
    if explicit:
        candidates.append(pathlib.Path(explicit))
    if os.environ.get("OSTEODRILL_SERVER"):
        candidates.append(pathlib.Path(os.environ["OSTEODRILL_SERVER"]))
    # This module is osteodrill/core/server.py; the wheel's binary is in osteodrill/bin.
    here = pathlib.Path(__file__).resolve().parent.parent
    candidates.append(here / "bin" / BINARY)
    for start in (here, pathlib.Path.cwd().resolve()):
        for parent in (start, *start.parents):
            candidates.append(parent / "target" / "release" / BINARY)
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    on_path = shutil.which(BINARY)
    if on_path:
        return pathlib.Path(on_path)
    raise ServerNotFoundError(
        f"{BINARY} not found: install the wheel that carries it (`bash scripts/wheel.sh` in the "
        "osteodrill repository, then `pip install dist/osteodrill-*.whl`), build it with `cargo "
        "build --release -p osteodrill-cli` and run from the workspace, or set OSTEODRILL_SERVER "
        "to its path"
    )


def _stop(proc: subprocess.Popen, timeout_s: float, owner_pid: int, socket_dir: str | None = None) -> None:
    # A forked child inherits the parent's Server objects; only the process that started the
    # server may stop it.
    if os.getpid() != owner_pid:
        return
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if socket_dir is not None:
        # The server removes its socket on a clean exit; this also covers a killed one.
        shutil.rmtree(socket_dir, ignore_errors=True)


#: What an embedded :class:`Server` serves on when not told: TCP loopback. Over a Unix-domain
#: socket a request or response arrives in more pieces, each waking a thread, which costs more
#: when the cores are busy, so TCP measured as fast or faster on a shared machine (the figures:
#: docs/explanation/latency.md#inline-steps-and-unix-domain-sockets).
DEFAULT_TRANSPORT = "tcp"

#: The transports a :class:`Server` can serve on.
TRANSPORTS = ("uds", "tcp")

# Flags that make a server a network one (an explicit address, TLS): TCP.
_TCP_FLAGS = ("--addr", "--tls-cert", "--tls-key")


def grpc_channel(address: str, options=(), credentials: grpc.ChannelCredentials | None = None) -> grpc.Channel:
    """A grpcio channel to an osteodrill server at ``address`` (``host:port`` or ``unix:PATH``),
    TLS with ``credentials``, plaintext without.

    For a Unix-domain socket the ``:authority`` is ``localhost``: grpcio (since 1.57) sends the
    socket's path, percent-encoded, which the server's HTTP/2 layer refuses as a malformed
    authority (grpc/grpc#38142). A bare ``grpc.insecure_channel("unix:…")`` needs
    ``options=[("grpc.default_authority", "localhost")]`` for the same reason."""
    options = list(options)
    if address.startswith("unix:") and not any(k == "grpc.default_authority" for k, _ in options):
        options.append(("grpc.default_authority", "localhost"))
    if credentials is not None:
        return grpc.secure_channel(address, credentials, options=options)
    return grpc.insecure_channel(address, options=options)


def _socket_dir() -> str:
    """A fresh private directory (0700) for a server's socket, short enough for a socket path
    (at most 107 bytes on Linux): under the temporary directory, or /tmp if that is too deep."""
    d = tempfile.mkdtemp(prefix="osteodrill-")
    if len(os.path.join(d, "osteodrill.sock")) > 100:
        os.rmdir(d)
        d = tempfile.mkdtemp(prefix="osteodrill-", dir="/tmp")
    return d


def snapshot_key_file() -> pathlib.Path:
    """The snapshot key this user's embedded servers are started with:
    ``$OSTEODRILL_SNAPSHOT_KEY_FILE``, else ``~/.cache/osteodrill/snapshot.key`` (32 random
    bytes, mode 0600, made on first use)."""
    if os.environ.get("OSTEODRILL_SNAPSHOT_KEY_FILE"):
        return pathlib.Path(os.environ["OSTEODRILL_SNAPSHOT_KEY_FILE"])
    cache = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache") / "osteodrill"
    path = cache / "snapshot.key"
    if not path.exists():
        cache.mkdir(parents=True, exist_ok=True)
        # Written whole under another name, then linked into place: two processes making it
        # at once agree on one key (the link fails for the second, which keeps the first's).
        tmp = cache / f".snapshot.key.{os.getpid()}.{secrets.token_hex(4)}"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, secrets.token_bytes(32))
        finally:
            os.close(fd)
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass
        finally:
            os.unlink(tmp)
    return path


class Server:
    """An ``osteodrill-server serve`` process of this process's own: on a free loopback port
    (the default), or on a Unix-domain socket in a private temporary directory.

    Started on construction; ready once its health check reports SERVING. Stopped by
    :meth:`close`, on context exit, when garbage-collected, and at interpreter exit (its
    socket and directory removed).

    Args:
        binary: path of the server binary (default: :func:`find_server_binary`).
        threads: simulation threads (default: the server's, one per core). Results do not
            depend on it.
        extra_args: further ``serve`` flags, e.g. ``["--lease-s", "60"]``.
        startup_timeout_s: how long to wait for SERVING, s.
        tls_root: with ``--tls-cert`` among the flags, the root certificate (PEM bytes) the
            health check trusts.
        transport: ``"uds"``: a Unix-domain socket (0600, in a 0700 directory: this user's
            processes on this machine only), ``address`` ``unix:/tmp/osteodrill-…/osteodrill.sock``;
            ``"tcp"``: 127.0.0.1 on a free port, ``address`` ``127.0.0.1:PORT``, for
            whatever needs a TCP address. Default :data:`DEFAULT_TRANSPORT` (the faster
            as measured: ``"tcp"``); ``"tcp"`` whenever ``extra_args`` give ``--addr`` or TLS.
        shared_memory: grant this process's sessions a shared-memory data plane
            (``serve --shared-memory``; :mod:`osteodrill.core.plane`), which a
            :class:`~osteodrill.Client` with ``server=`` this one uses by default. Default
            True, False with TLS among the flags (a TLS server is for other hosts).

    ``address`` is what :class:`~osteodrill.Client`, grpcio and ``--address`` take.
    """

    def __init__(
        self,
        binary=None,
        threads: int | None = None,
        extra_args=(),
        startup_timeout_s: float = 30.0,
        tls_root: bytes | None = None,
        transport: str | None = None,
        shared_memory: bool | None = None,
    ):
        self.tls_root = tls_root
        extra_args = list(extra_args)
        network = any(a.split("=", 1)[0] in _TCP_FLAGS for a in extra_args)
        tls = any(a.split("=", 1)[0] == "--tls-cert" for a in extra_args)
        self.shared_memory = (not tls) if shared_memory is None else bool(shared_memory)
        if self.shared_memory and "--shared-memory" not in extra_args:
            extra_args.append("--shared-memory")
        if transport is None:
            transport = "tcp" if network else DEFAULT_TRANSPORT
        if transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {list(TRANSPORTS)}, got {transport!r}")
        if transport == "uds" and network:
            raise ValueError(
                f"transport='uds' cannot take {[a for a in extra_args if a.split('=', 1)[0] in _TCP_FLAGS]}: "
                "an address or TLS needs transport='tcp'"
            )
        self.transport = transport
        self.binary = find_server_binary(binary)
        self._socket_dir = _socket_dir() if transport == "uds" else None
        given_addr = any(a.split("=", 1)[0] == "--addr" for a in extra_args)
        where = (
            ["--uds", os.path.join(self._socket_dir, "osteodrill.sock")]
            if self._socket_dir
            else []
            if given_addr
            else ["--addr", "127.0.0.1:0"]
        )
        # --stop-on-stdin-eof: the server ends when this process does, however it ends (a
        # SIGKILLed Ray worker included): the pipe's write end closes with the process.
        args = [str(self.binary), "serve", *where, "--stop-on-stdin-eof"]
        if not any(a.split("=", 1)[0] == "--snapshot-key-file" for a in extra_args):
            # This user's embedded servers share one snapshot key: a snapshot (a pickled env, a
            # resilient client's) loads into the next server this user starts.
            args += ["--snapshot-key-file", str(snapshot_key_file())]
        if threads is not None:
            args += ["--threads", str(int(threads))]
        args += extra_args
        self._stderr = tempfile.TemporaryFile()
        env = dict(os.environ)
        env.setdefault("RUST_LOG", "warn")
        self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, env=env)
        self._finalizer = weakref.finalize(self, _stop, self._proc, 5.0, os.getpid(), self._socket_dir)
        atexit.register(self._finalizer)
        self.address = self._read_address(startup_timeout_s)
        self._wait_serving(startup_timeout_s)

    @property
    def socket_path(self) -> str | None:
        """The Unix-domain socket's path (``transport="uds"``), else None."""
        return self.address[len("unix:") :] if self.address.startswith("unix:") else None

    def _read_address(self, timeout_s: float) -> str:
        line: list[bytes] = []
        stdout = self._proc.stdout
        assert stdout is not None  # started with stdout=PIPE
        reader = threading.Thread(target=lambda: line.append(stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout_s)
        text = line[0].decode().strip() if line else ""
        prefix = "osteodrill-server listening on "
        if not text.startswith(prefix):
            _stop(self._proc, 1.0, os.getpid())
            raise ServerUnavailableError(f"{self.binary} did not start (first line {text!r})\n{self.stderr_tail()}")
        return text[len(prefix) :]

    def _wait_serving(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        with grpc_channel(self.address, credentials=grpc.ssl_channel_credentials(self.tls_root) if self.tls_root else None) as channel:
            stub = health_pb2_grpc.HealthStub(channel)
            while True:
                try:
                    r = stub.Check(health_pb2.HealthCheckRequest(service=SERVICE), timeout=1.0)
                    if r.status == health_pb2.HealthCheckResponse.SERVING:
                        return
                except grpc.RpcError:
                    pass
                if self._proc.poll() is not None or time.monotonic() > deadline:
                    raise ServerUnavailableError(f"{self.binary} did not report SERVING\n{self.stderr_tail()}")
                time.sleep(0.02)

    def alive(self) -> bool:
        return self._proc.poll() is None

    @property
    def pid(self) -> int:
        return self._proc.pid

    def stderr_tail(self, lines: int = 20) -> str:
        """The last lines the server wrote to stderr (its log)."""
        try:
            self._stderr.seek(0)
            return "\n".join(self._stderr.read().decode(errors="replace").splitlines()[-lines:])
        except (OSError, ValueError):
            return ""

    def close(self) -> None:
        """Stops the server (SIGTERM, then SIGKILL after 5 s)."""
        self._finalizer()

    # A Server is a handle to one process: Gymnasium deep-copies make() kwargs, and every copy
    # must mean the same server.
    def __copy__(self) -> Server:
        return self

    def __deepcopy__(self, memo) -> Server:
        return self

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Server(address={self.address!r}, transport={self.transport!r}, pid={self._proc.pid}, alive={self.alive()})"


class _Shared:
    """The process's embedded servers, one per ``threads`` value, each with the number of
    environments using it. A forked child starts with none (its parent's belong to the parent)."""

    lock = threading.Lock()
    servers: dict[int | None, list] = {}  # threads -> [Server, users]

    @classmethod
    def forget(cls) -> None:
        cls.lock = threading.Lock()
        cls.servers = {}


os.register_at_fork(after_in_child=_Shared.forget)


def acquire_shared_server(threads: int | None = None) -> Server:
    """The embedded server this process shares among its environments, started on first use.

    Every ``gymnasium.make``/``make_vec`` without ``server=`` or ``address=`` takes it; each
    :func:`release_shared_server` gives one use back and the last stops it. ``threads`` keys
    it: environments asking for different thread counts get different servers. A server that
    died is replaced."""
    with _Shared.lock:
        entry = _Shared.servers.get(threads)
        if entry is None or not entry[0].alive():
            entry = _Shared.servers[threads] = [Server(threads=threads), 0]
        entry[1] += 1
        return entry[0]


def release_shared_server(server: Server) -> None:
    """Gives back one use of a server from :func:`acquire_shared_server`; the last use stops it."""
    with _Shared.lock:
        for threads, entry in list(_Shared.servers.items()):
            if entry[0] is server:
                entry[1] -= 1
                if entry[1] <= 0:
                    del _Shared.servers[threads]
                    server.close()
                return


#: Where a server comes from before the process's shared one, asked in order by
#: :func:`server_or_shared`: each provider returns a server-like object (``address``, ``close``)
#: or None. Integrations above the core register theirs (:mod:`osteodrill.cluster`: a Ray
#: worker's node server), so the core imports none of them and never asks whether Ray is loaded.
_SERVER_PROVIDERS: list[Callable[[], Any]] = []


def register_server_provider(provider: Callable[[], Any]) -> None:
    """Adds ``provider`` to those :func:`server_or_shared` asks first (once per function)."""
    if provider not in _SERVER_PROVIDERS:
        _SERVER_PROVIDERS.append(provider)


@contextlib.contextmanager
def server_or_shared(server: Server | None = None, threads: int | None = None):
    """``server`` itself, or a use of the process's shared server (``threads`` keys it) for
    the ``with`` block: envs and library functions given ``server=None`` run there. A
    registered provider's server comes first (in a Ray worker, its node's server:
    :mod:`osteodrill.cluster`)."""
    if server is not None:
        yield server
        return
    for provider in _SERVER_PROVIDERS:
        provided = provider()
        if provided is not None:
            yield provided
            return
    shared = acquire_shared_server(threads)
    try:
        yield shared
    finally:
        release_shared_server(shared)


def server_processes() -> int:
    """How many ``osteodrill-server`` processes this process has running (its children, read
    from Linux's /proc): what "one server per process" is checked by."""
    me, count = str(os.getpid()), 0
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = f.read().rsplit(")", 1)[1].split()[1]
            with open(f"/proc/{pid}/comm") as f:
                comm = f.read().strip()
        except OSError:
            continue  # ended while we looked
        count += ppid == me and comm.startswith("osteodrill-serv")  # comm is cut at 15 characters
    return count


def shared_servers() -> list[Server]:
    """The shared servers this process runs now (for tests and diagnostics)."""
    with _Shared.lock:
        return [entry[0] for entry in _Shared.servers.values()]
