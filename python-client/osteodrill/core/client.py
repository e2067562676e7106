"""A thin client of the osteodrill gRPC service: sessions, batched reset and step.

Tensors arrive as raw little-endian bytes and are decoded with ``np.frombuffer``; there is
no per-element Python work. Every call has a deadline, a step's scaled to its batch (a
streamed step's too); a dead or stopped server raises
:class:`~osteodrill.core.errors.ServerUnavailableError` within it rather than hanging.

A shared server: ``Client("lab-host:50051", token="...", tls="ca.pem")`` (or the
``OSTEODRILL_TOKEN`` environment variable) sends ``authorization: Bearer <token>`` with every
call and verifies the server's certificate against ``ca.pem`` (``tls=True``: the system's
roots).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import queue
import select
import struct
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import grpc
import numpy as np
import tomli_w

from ..v1 import osteodrill_pb2 as pb
from ..v1 import osteodrill_pb2_grpc as pb_grpc
from .errors import (
    FailedPreconditionError,
    InvalidArgumentError,
    OsteodrillError,
    ServerUnavailableError,
    SessionClosedError,
    from_rpc_error,
)
from .server import Server, grpc_channel
from .shared import PlaneClosed, SharedPlane

PROTOCOL_VERSION = 1

_DTYPES: dict[int, np.dtype] = {
    pb.DATA_TYPE_FLOAT32: np.dtype("<f4"),
    pb.DATA_TYPE_FLOAT64: np.dtype("<f8"),
    pb.DATA_TYPE_UINT8: np.dtype("u1"),
    pb.DATA_TYPE_BOOL: np.dtype("?"),
    pb.DATA_TYPE_UINT64: np.dtype("<u8"),
}

#: Where a session's steps travel (:meth:`Client.create_session`'s ``data_plane``).
DATA_PLANES = {"grpc": pb.DATA_PLANE_GRPC, "shared_memory": pb.DATA_PLANE_SHARED_MEMORY}

#: The built-in actors of :meth:`Session.run_episodes`.
ACTORS = {"hand": pb.ACTOR_HAND, "constant_feed": pb.ACTOR_CONSTANT_FEED, "force_limited": pb.ACTOR_FORCE_LIMITED}


def run_timeout(episodes: int) -> float:
    """Default deadline of a :meth:`Session.run_episodes` call, s: a minute, and 50 ms an
    episode (a 30 s FeedControl episode steps in ~10 ms of one core)."""
    return 60.0 + 0.05 * episodes


AUTORESET_MODES = {
    "next_step": pb.AUTORESET_MODE_NEXT_STEP,
    "same_step": pb.AUTORESET_MODE_SAME_STEP,
    "disabled": pb.AUTORESET_MODE_DISABLED,
}


def decode(t: pb.Tensor, writable: bool = False) -> np.ndarray:
    """A Tensor as a numpy array of its dtype and shape: a read-only view of the message's
    bytes, or a writable copy."""
    a = np.frombuffer(t.data, dtype=_DTYPES[t.dtype]).reshape(tuple(t.shape))
    return a.copy() if writable else a


_F32 = struct.Struct("<f")


class _Layout:
    """The dtype and shape the wire contract gives one of a step's tensors (``obs``,
    ``reward``, ...): decoding it needs neither read from the message."""

    __slots__ = ("code", "dtype", "shape", "nbytes")

    def __init__(self, code: int, shape: tuple[int, ...]):
        self.code, self.dtype, self.shape = code, _DTYPES[code], shape
        self.nbytes = self.dtype.itemsize * int(np.prod(shape, dtype=np.int64))

    def decode(self, t: pb.Tensor, writable: bool = False) -> np.ndarray:
        """:func:`decode` of ``t``, which has this layout (anything else goes to :func:`decode`)."""
        data = t.data
        if t.dtype != self.code or len(data) != self.nbytes:
            return decode(t, writable)
        # A bytearray copy is a writable buffer: one copy, no read-only array in between.
        return np.frombuffer(bytearray(data) if writable else data, self.dtype).reshape(self.shape)


def encode_f32(a: np.ndarray) -> pb.Tensor:
    a = np.ascontiguousarray(a, dtype="<f4")
    return pb.Tensor(dtype=pb.DATA_TYPE_FLOAT32, shape=list(a.shape), data=a.tobytes())


def config_toml(config: str | Mapping[str, Any] | None) -> str:
    """A model configuration as the TOML document the server takes. ``config`` is a TOML
    string, or a mapping of tables: ``{"bone": {"site": "pedicle"}, "sensors": {...}}``."""
    if config is None:
        return ""
    if isinstance(config, str):
        return config

    def plain(v):
        if isinstance(v, Mapping):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (tuple, list, np.ndarray)):
            return [plain(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        return v

    return tomli_w.dumps(plain(dict(config)))


class _Pending:
    """The value of an info field not decoded yet (never handed out: see :class:`LazyInfo`)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<not decoded>"


_PENDING = _Pending()


class LazyInfo(dict):
    """A step's infos: a ``dict`` whose values are decoded when first read.

    Decoding every info field (17 of them, each a numpy view or a Python scalar) costs more
    than the rest of a small step's Python work; most callers read a few fields or none. The
    keys are there from the start, in the spec's order (``in``, ``len``, iteration and
    ``keys()`` decode nothing); a value is decoded by ``fetch(name)`` on its first read
    (``info[name]``, ``get``) and kept. Whatever hands out many values at once (``items()``,
    ``values()``, ``copy()``, ``==``, ``repr``, ``|``, ``dict(info)``, pickling) decodes
    the rest first, so it sees exactly what eager decoding gave. It is a ``dict`` (Gymnasium's
    checker requires one) and can be written to like one (wrappers add ``"episode"``).

    Args:
        names: the keys whose values ``fetch`` gives, in order.
        fetch: decodes the value of one of ``names``.
        eager: further keys with their values, after ``names``.
        fetch_all: decodes every one of ``names`` at once (a mapping from each to its value),
            where that is cheaper than one by one; used when everything is decoded.
    """

    __slots__ = ("_fetch", "_fetch_all")

    def __init__(
        self,
        names: Iterable[str] = (),
        fetch: Callable[[str], Any] | None = None,
        eager: Mapping[str, Any] | None = None,
        fetch_all: Callable[[], Mapping[str, Any]] | None = None,
    ):
        dict.__init__(self, dict.fromkeys(names, _PENDING))
        if eager:
            dict.update(self, eager)
        self._fetch = fetch
        self._fetch_all = fetch_all

    def __getitem__(self, key):
        value = dict.__getitem__(self, key)
        if value is _PENDING:
            value = self._fetch(key)
            dict.__setitem__(self, key, value)
        return value

    def get(self, key, default=None):
        return self[key] if key in self else default

    def pending(self) -> list[str]:
        """The names not decoded yet."""
        return [k for k, v in dict.items(self) if v is _PENDING]

    def _decode_all(self) -> LazyInfo:
        pending = self.pending()
        if pending and self._fetch_all is not None:
            values = self._fetch_all()
            for key in pending:
                dict.__setitem__(self, key, values[key])
        else:
            for key in pending:
                self[key]
        return self

    def as_dict(self) -> dict:
        """A plain ``dict`` of every value (decoded first): what ``dict(info)`` gives, without
        a Python-level call per key."""
        return dict(dict.items(self._decode_all()))

    # A Python-level __iter__ also makes dict(info), {**info} and dict.update(info) go through
    # keys() and __getitem__ (CPython copies a dict subclass's storage directly only when
    # it keeps dict's own iterator), so they never see a pending value.
    def __iter__(self):
        return dict.__iter__(self)

    def items(self):
        return dict.items(self._decode_all())

    def values(self):
        return dict.values(self._decode_all())

    def copy(self) -> dict:
        return self.as_dict()

    def pop(self, key, *default):
        if key in self:
            self[key]
        return dict.pop(self, key, *default)

    def popitem(self):
        return dict.popitem(self._decode_all())

    def setdefault(self, key, default=None):
        return self[key] if key in self else dict.setdefault(self, key, default)

    def __eq__(self, other):
        if isinstance(other, LazyInfo):
            other._decode_all()
        return dict.__eq__(self._decode_all(), other)

    def __ne__(self, other):
        eq = self.__eq__(other)
        return eq if eq is NotImplemented else not eq

    __hash__ = None

    def __or__(self, other):
        return dict.__or__(self._decode_all(), other)

    def __repr__(self) -> str:
        return dict.__repr__(self._decode_all())

    def __reduce__(self):
        # A copy or a pickle is a plain dict of the decoded values (fetch reads a message
        # that does not travel).
        return (dict, (self.copy(),))


@dataclasses.dataclass(frozen=True)
class StepResult:
    """One batched step. Arrays are env-major; ``info`` maps ground-truth names to arrays
    (a :class:`LazyInfo`: each is decoded when first read)."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: Mapping[str, np.ndarray]  # a LazyInfo, or a plain dict (pipelined groups merged)
    episode: np.ndarray
    final_obs: np.ndarray | None = None
    final_mask: np.ndarray | None = None


def step_timeout(num_envs: int) -> float:
    """The default deadline of one step of ``num_envs`` envs, s: 5 s plus 0.2 ms per env
    (a 16384-env step takes tens of milliseconds; 8 s is generous and still quick to notice
    a stopped server)."""
    return 5.0 + 2e-4 * num_envs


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
        :mod:`osteodrill.core.shared`; a server started without ``--shared-memory`` refuses
        it), or ``"auto"`` (the default: shared memory with this process's embedded server,
        gRPC otherwise). Either gives the same results, bit for bit."""
        if autoreset_mode not in AUTORESET_MODES:
            raise ValueError(f"autoreset_mode must be one of {sorted(AUTORESET_MODES)}, got {autoreset_mode!r}")
        if data_plane not in (*DATA_PLANES, "auto"):
            raise ValueError(f"data_plane must be one of {sorted((*DATA_PLANES, 'auto'))}, got {data_plane!r}")
        if data_plane == "auto":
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
        return Session(self, self.call("CreateSession", req), int(num_envs), autoreset_mode)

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


class Session:
    """A batch of ``num_envs`` environments on the server."""

    def __init__(self, client: Client, created: pb.CreateSessionResponse, num_envs: int, autoreset_mode: str):
        self.client = client
        self.id = created.session_id
        self.spec = created.spec
        self.config_toml = created.effective_config_toml
        self.num_envs = num_envs
        self.autoreset_mode = autoreset_mode
        box = self.spec.action.WhichOneof("kind") == "box"
        self.action_shape = (num_envs, *self.spec.action.box.shape) if box else (num_envs,)
        obs = self.spec.observation
        self._obs = _Layout(pb.DATA_TYPE_FLOAT32, (num_envs, *obs.box.shape) if obs.WhichOneof("kind") == "box" else (num_envs,))
        self._reward = _Layout(pb.DATA_TYPE_FLOAT32, (num_envs,))
        self._flags = _Layout(pb.DATA_TYPE_BOOL, (num_envs,))
        self._episode = _Layout(pb.DATA_TYPE_UINT64, (num_envs,))
        # Protobuf maps have no order: info dicts follow the spec's order instead.
        self.info_names = [f.name for f in self.spec.info_fields]
        self._stream: tuple[queue.Queue, Any, queue.Queue] | None = None
        self.closed = False
        # Every tensor of a step response has a fixed size, which the server reports.
        self.step_response_bytes = created.step_response_bytes
        self.estimated_memory_bytes = created.estimated_memory_bytes
        self.step_timeout_s = client.step_timeout_s or step_timeout(num_envs)
        # The shared-memory plane, when the server granted one (a restored session has none).
        shared = getattr(created, "shared_memory", None)
        self._plane: SharedPlane | None = None
        if shared is not None and created.HasField("shared_memory"):
            self._plane = SharedPlane(shared, self.id, self.spec, num_envs, autoreset_mode == "same_step", client.timeout_s)
        self._plane_pending = False

    def _check_open(self) -> None:
        if self.closed:
            raise SessionClosedError(f"session {self.id[:8]}… is closed: create a new one (or a new env)")

    def reset(self, seed: int | Sequence[int] | None = None, mask: Sequence[bool] | np.ndarray | None = None):
        """New episodes. ``seed``: an int (env i gets seed + i), one seed per env, or None (each
        env continues its own stream). ``mask``: which envs to reset (default all).
        Returns (obs, info, episode)."""
        self._check_open()
        return self._reset_result(self.client.call("Reset", self._reset_request(seed, mask)))

    def snapshot(self, env_ids: Sequence[int] | None = None) -> bytes:
        """The complete state of the envs ``env_ids`` (default all), as bytes that
        :meth:`restore` or :meth:`Client.restore_session` load: physics, bone, generators,
        the task's memory, seeds, episode counters, autoreset phase and last outputs (about
        4-6 KB per env). Versioned and sealed with the server's snapshot key."""
        self._check_open()
        req = pb.SnapshotRequest(session_id=self.id, env_ids=[] if env_ids is None else [int(i) for i in env_ids])
        return self.client.call("Snapshot", req).state

    def restore(self, state: bytes, env_ids: Sequence[int] | None = None):
        """Loads a snapshot into the envs ``env_ids`` (default 0 … n − 1 of the snapshot's n),
        which then continue bit for bit as the snapshotted envs would have. The session must
        be of the snapshot's task, configuration and autoreset mode. Returns every env's
        (obs, info, episode) after the load."""
        self._check_open()
        req = pb.RestoreRequest(
            protocol_version=PROTOCOL_VERSION,
            session_id=self.id,
            state=bytes(state),
            env_ids=[] if env_ids is None else [int(i) for i in env_ids],
        )
        return self._reset_result(self.client.call("Restore", req).outputs)

    def run_episodes(self, seeds: Sequence[int], actor: str, timeout_s: float | None = None) -> dict[str, Any]:
        """Episode 0 of each of ``seeds`` run to its end on the server by a built-in
        ``actor`` (:data:`ACTORS`: ``"hand"`` for Breakthrough, with the session's built-in
        detector; ``"constant_feed"`` or ``"force_limited"``, the FeedControl baselines at
        their defaults), on this session's task and configuration; its own envs are not
        touched. No observation crosses the wire, and ended slots stop stepping.

        Returns one row per seed, in order: ``seed``, ``return`` (the float32 rewards summed
        in float64), ``length``, ``terminated``, ``truncated``, ``peak_thrust_n``,
        ``peak_temperature_c``, ``time_to_breakthrough_s`` (NaN if never) as arrays, ``info``
        (the last step's, one array per field) and ``env_steps``. ``timeout_s``: the call's
        deadline, default :func:`run_timeout` of the seeds (the server stops there)."""
        self._check_open()
        if actor not in ACTORS:
            raise ValueError(f"actor must be one of {sorted(ACTORS)}, got {actor!r}")
        seeds = [int(s) % (1 << 64) for s in seeds]
        req = pb.RunEpisodesRequest(session_id=self.id, seeds=seeds, actor=ACTORS[actor])
        r = self.client.call("RunEpisodes", req, timeout_s=timeout_s or run_timeout(len(seeds)))
        columns = (
            "seed",
            "episode_return",
            "length",
            "terminated",
            "truncated",
            "peak_thrust_n",
            "peak_temperature_c",
            "time_to_breakthrough_s",
        )
        out: dict[str, Any] = {("return" if k == "episode_return" else k): decode(getattr(r, k)) for k in columns}
        out["info"] = {k: decode(r.info[k]) for k in self.info_names}
        out["env_steps"] = int(r.env_steps)
        return out

    def _reset_request(self, seed, mask) -> pb.ResetRequest:
        req = pb.ResetRequest(session_id=self.id)
        if seed is not None:
            if isinstance(seed, (int, np.integer)):
                req.base_seed = int(seed) % (1 << 64)
            else:
                req.seeds.values.extend(int(s) % (1 << 64) for s in seed)
        if mask is not None:
            req.reset_mask.extend(bool(m) for m in np.asarray(mask).reshape(-1))
        return req

    def _reset_result(self, r: pb.ResetResponse):
        return decode(r.obs, writable=True), self._info(r.info), decode(r.episode)

    def _request(self, actions) -> pb.StepRequest:
        a = np.asarray(actions, dtype=np.float32)
        if a.shape != self.action_shape and a.size == int(np.prod(self.action_shape)):
            a = a.reshape(self.action_shape)
        return pb.StepRequest(session_id=self.id, actions=encode_f32(a))

    def _info(self, info) -> LazyInfo:
        # Each field a read-only view of the message's bytes, made when it is first read
        # (`decode` is looked up then, which the tests count calls of).
        return LazyInfo(self.info_names, lambda k: decode(info[k]))

    def _result(self, r: pb.StepResponse) -> StepResult:
        has_final = r.HasField("final_obs")
        flags = self._flags
        return StepResult(
            # Observations, rewards and flags are handed to user code, which may change them in
            # place (normalise, mask; torch.as_tensor warns on a read-only array): copies. The
            # infos are read-only views of the message's bytes.
            obs=self._obs.decode(r.obs, writable=True),
            reward=self._reward.decode(r.reward, writable=True),
            terminated=flags.decode(r.terminated, writable=True),
            truncated=flags.decode(r.truncated, writable=True),
            info=self._info(r.info),
            episode=self._episode.decode(r.episode),
            final_obs=self._obs.decode(r.final_obs, writable=True) if has_final else None,
            final_mask=flags.decode(r.final_mask) if has_final else None,
        )

    @property
    def data_plane(self) -> str:
        """``"shared_memory"`` while the session steps through its region, else ``"grpc"``."""
        return "grpc" if self._plane is None else "shared_memory"

    def _plane_send(self, actions) -> bool:
        """Sends a step through the plane; False if the plane turned out to be gone (nothing
        was stepped: the caller steps over gRPC, which answers what happened to the session)."""
        a = np.asarray(actions, dtype=np.float32)
        if a.shape != self.action_shape:
            if a.size != int(np.prod(self.action_shape)):
                raise InvalidArgumentError(f"actions: expected shape {self.action_shape}, got {a.shape}")
            a = a.reshape(self.action_shape)
        assert self._plane is not None
        if self._plane_pending:
            raise FailedPreconditionError("a shared-memory step of this session is in flight: take its result first")
        try:
            self._plane.send(a)
        except ServerUnavailableError:
            self._drop_plane()
            return False
        self._plane_pending = True
        return True

    def _plane_result(self) -> StepResult:
        assert self._plane is not None
        self._plane_pending = False
        try:
            out = self._plane.receive(self.step_timeout_s)
        except PlaneClosed as e:
            # The plane is spent (its step's answer is lost): gRPC from here on. What ended it
            # is asked over gRPC: a session closed or reaped meanwhile is NOT_FOUND there, a
            # dead server is unavailable (its log attached, as a gRPC call's error has it).
            self._drop_plane()
            self.client.call("GetSpec", pb.GetSpecRequest(session_id=self.id), timeout_s=min(5.0, self.client.timeout_s))
            raise e from None
        except ServerUnavailableError:
            # No answer within the step deadline: the plane is given up (gRPC from here on).
            self._drop_plane()
            raise
        names, runs = self.info_names, self._plane.info_runs
        return StepResult(
            obs=out["obs"],
            reward=out["reward"],
            terminated=out["terminated"],
            truncated=out["truncated"],
            info=LazyInfo(names, lambda k: out[f"info/{k}"], fetch_all=lambda: out.infos(runs)),
            episode=out["episode"],
            final_obs=out.get("final_obs"),
            final_mask=out.get("final_mask"),
        )

    def _drop_plane(self) -> None:
        if self._plane is not None:
            self._plane.close()
            self._plane = None
            self._plane_pending = False

    def step(self, actions) -> StepResult:
        """One batched step (one unary call, within ``step_timeout_s``; through the session's
        shared memory when it has a plane)."""
        self._check_open()
        if self._plane is not None and self._plane_send(actions):
            return self._plane_result()
        return self._result(self.client.call("Step", self._request(actions), timeout_s=self.step_timeout_s))

    def step_one(self, action) -> tuple[np.ndarray, float, bool, bool, LazyInfo]:
        """One step of a one-env session as ``gymnasium.Env.step`` returns it: the observation
        (a writable copy), the reward, terminated, truncated, and the infos as Python scalars
        (each decoded when read). The values of :meth:`step`'s env 0, with less Python work
        per call (no arrays for the scalars)."""
        if self.num_envs != 1:
            raise ValueError(f"step_one steps a session of one env; this one has {self.num_envs}: use step()")
        self._check_open()
        if self._plane is not None:
            return self._env_0(self.step(action))
        r = self.client.call("Step", self._request(action), timeout_s=self.step_timeout_s)
        reward, term, trunc = r.reward, r.terminated, r.truncated
        if (
            reward.dtype == pb.DATA_TYPE_FLOAT32
            and term.dtype == trunc.dtype == pb.DATA_TYPE_BOOL
            and len(reward.data) == 4
            and len(term.data) == len(trunc.data) == 1
        ):
            info = r.info
            return (
                self._obs.decode(r.obs, writable=True)[0],
                _F32.unpack(reward.data)[0],
                term.data != b"\0",
                trunc.data != b"\0",
                LazyInfo(self.info_names, lambda k: decode(info[k])[0].item()),
            )
        return self._env_0(self._result(r))  # not the contract's layout: the general decoding says what it is

    def _env_0(self, res: StepResult) -> tuple[np.ndarray, float, bool, bool, LazyInfo]:
        """Env 0 of a step, as :meth:`step_one` returns it."""
        return (
            res.obs[0],
            float(res.reward[0]),
            bool(res.terminated[0]),
            bool(res.truncated[0]),
            LazyInfo(self.info_names, lambda k: res.info[k][0].item()),
        )

    def step_streamed(self, actions) -> StepResult:
        """One batched step over a bidirectional stream kept open between calls: less overhead
        per step than :meth:`step` for small batches. Each answer is awaited within
        ``step_timeout_s`` (a reader thread takes them off the stream); an error, or no
        answer in time, closes the stream (the next call opens another)."""
        self._check_open()
        if self._plane is not None:
            return self.step(actions)
        if self._stream is None:
            requests: queue.Queue = queue.Queue()
            answers: queue.Queue = queue.Queue()
            responses = self.client._stub.StepStream(iter(requests.get, None), metadata=self.client.metadata)

            def read():
                try:
                    for r in responses:
                        answers.put(r)
                    answers.put(StopIteration())
                except grpc.RpcError as err:
                    answers.put(err)

            threading.Thread(target=read, name=f"osteodrill-stream-{self.id[:8]}", daemon=True).start()
            self._stream = (requests, responses, answers)
        requests, responses, answers = self._stream
        requests.put(self._request(actions))
        try:
            got = answers.get(timeout=self.step_timeout_s)
        except queue.Empty:
            self._close_stream()
            raise ServerUnavailableError(
                f"no answer to a streamed step within {self.step_timeout_s:.1f} s (step_timeout_s): "
                f"the server at {self.client.address} is stopped, overloaded or unreachable"
            ) from None
        if isinstance(got, grpc.RpcError):
            self._close_stream()
            raise self.client.error(got) from None
        if isinstance(got, StopIteration):
            self._close_stream()
            raise ServerUnavailableError("the step stream ended") from None
        return self._result(got)

    def step_future(self, actions) -> Pending:
        """One batched step sent without waiting for its answer (a unary call within
        ``step_timeout_s``): the steps of several sessions can be in flight at once, and the
        server steps them side by side. :meth:`Pending.result` gives the :class:`StepResult`."""
        self._check_open()
        if self._plane is not None and self._plane_send(actions):
            # Sent now, answered when asked: the server steps this session while the caller
            # sends another's (as the gRPC futures are).
            return _PlanePending(self)
        call = self.client._stub.Step.future(self._request(actions), timeout=self.step_timeout_s, metadata=self.client.metadata)
        return Pending(self.client, call, self._result)

    def reset_future(self, seed: int | Sequence[int] | None = None, mask: Sequence[bool] | np.ndarray | None = None) -> Pending:
        """:meth:`reset` sent without waiting (within the client's ``timeout_s``);
        :meth:`Pending.result` gives (obs, info, episode)."""
        self._check_open()
        call = self.client._stub.Reset.future(self._reset_request(seed, mask), timeout=self.client.timeout_s, metadata=self.client.metadata)
        return Pending(self.client, call, self._reset_result)

    def steps_ahead(self, actions, ahead: int = 8, timeout_s: float | None = None):
        """Steps with the same ``actions`` again and again over a step stream of its own,
        ``ahead`` steps sent before the first answer is read (the server steps them one after
        another without waiting for the client): an iterator of :class:`StepResult`. Closing it
        (or leaving it) ends the stream; the steps sent beyond the last one read are stepped and
        dropped. ``timeout_s``: deadline of the whole stream, s (default ``step_timeout_s``)."""
        self._check_open()
        req = self._request(actions)
        requests: queue.SimpleQueue = queue.SimpleQueue()
        for _ in range(ahead):
            requests.put(req)
        responses = self.client._stub.StepStream(
            iter(requests.get, None), timeout=timeout_s or self.step_timeout_s, metadata=self.client.metadata
        )
        try:
            for r in responses:
                requests.put(req)
                yield self._result(r)
        except grpc.RpcError as err:
            raise self.client.error(err) from None
        finally:
            requests.put(None)
            responses.cancel()

    def _close_stream(self) -> None:
        if self._stream is not None:
            self._stream[0].put(None)
            self._stream[1].cancel()
            self._stream = None

    def close(self) -> None:
        """Closes the session on the server (idempotent; errors of a dead server are ignored)."""
        if self.closed:
            return
        self.closed = True
        self._close_stream()
        self._drop_plane()
        try:
            self.client.call("CloseSession", pb.CloseSessionRequest(session_id=self.id), timeout_s=5.0)
        except OsteodrillError:
            pass


class Pending:
    """A call in flight (:meth:`Session.step_future`, :meth:`Session.reset_future`):
    ``result()`` waits for the decoded answer or raises the server's error as a typed
    exception; ``add_done_callback(fn)`` calls ``fn(self)`` once it is answered (at once if it
    is; on a gRPC thread otherwise: keep ``fn`` short); ``cancel()`` gives it up."""

    def __init__(self, client: Client, call, decode_answer):
        self._client = client
        self._call = call
        self._decode = decode_answer

    def done(self) -> bool:
        return self._call.done()

    def add_done_callback(self, fn) -> None:
        self._call.add_done_callback(lambda _: fn(self))

    def cancel(self) -> bool:
        return self._call.cancel()

    def result(self):
        try:
            answer = self._call.result()
        except grpc.RpcError as err:
            raise self._client.error(err) from None
        except grpc.FutureCancelledError:
            raise SessionClosedError("the call was cancelled (its env was closed)") from None
        return self._decode(answer)


class _PlanePending(Pending):
    """A shared-memory step sent and not yet taken (:meth:`Session.step_future` of a session
    with a plane), with :class:`Pending`'s interface."""

    def __init__(self, session: Session):  # (no gRPC call behind it: Pending.__init__ is not run)
        self._session = session
        self._plane = session._plane
        self._taken: Any = None

    def done(self) -> bool:
        plane = self._plane
        return plane is None or bool(select.select([plane.sock], [], [], 0)[0])

    def add_done_callback(self, fn) -> None:
        def wait():
            plane = self._plane
            if plane is not None:
                try:
                    select.select([plane.sock], [], [], self._session.step_timeout_s)
                except (OSError, ValueError):  # the plane was closed meanwhile
                    pass
            fn(self)

        threading.Thread(target=wait, name=f"osteodrill-plane-{self._session.id[:8]}", daemon=True).start()

    def cancel(self) -> bool:
        # The server steps a sent step whatever happens: the plane is given up instead.
        self._session._drop_plane()
        return True

    def result(self):
        if self._taken is None:
            if self._session._plane is not self._plane or self._plane is None:
                raise SessionClosedError("the step was given up (its env was closed)")
            self._taken = self._session._plane_result()
        return self._taken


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
