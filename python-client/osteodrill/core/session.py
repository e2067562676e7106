"""A session: a batch of envs on the server, reset, snapshotted and stepped — one unary call
(:meth:`Session.step`, :meth:`Session.step_one`), over a kept stream
(:meth:`Session.step_streamed`), sent ahead (:meth:`Session.step_future`,
:meth:`Session.reset_future`, :meth:`Session.steps_ahead`) or whole episodes run on the server
(:meth:`Session.run_episodes`) — over gRPC or through its shared-memory plane
(:mod:`osteodrill.core.plane`); and :class:`Pending`, a call in flight.

Every call has a deadline, a step's scaled to its batch (:func:`step_timeout`; a streamed
step's too); a dead or stopped server raises
:class:`~osteodrill.core.errors.ServerUnavailableError` within it rather than hanging.
"""

from __future__ import annotations

import queue
import select
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import grpc
import numpy as np

from ..v1 import osteodrill_pb2 as pb
from .codecs import _F32, _Layout, decode, encode_f32
from .errors import (
    FailedPreconditionError,
    InvalidArgumentError,
    OsteodrillError,
    ServerUnavailableError,
    SessionClosedError,
)
from .plane import HANDSHAKE_S, PlaneClosed, SharedPlane, fall_back
from .results import LazyInfo, StepResult

if TYPE_CHECKING:  # (the client makes sessions: a type only, no import at run time)
    from .client import Client

#: The wire protocol's version, which CreateSession and Restore requests carry.
PROTOCOL_VERSION = 1

#: The built-in actors of :meth:`Session.run_episodes`.
ACTORS = {"hand": pb.ACTOR_HAND, "constant_feed": pb.ACTOR_CONSTANT_FEED, "force_limited": pb.ACTOR_FORCE_LIMITED}


def run_timeout(episodes: int) -> float:
    """Default deadline of a :meth:`Session.run_episodes` call, s: a minute, and 50 ms an
    episode (a 30 s FeedControl episode steps in ~10 ms of one core)."""
    return 60.0 + 0.05 * episodes


def step_timeout(num_envs: int) -> float:
    """The default deadline of one step of ``num_envs`` envs, s: 5 s plus 0.2 ms per env
    (a 16384-env step takes tens of milliseconds; 8 s is generous and still quick to notice
    a stopped server)."""
    return 5.0 + 2e-4 * num_envs


class Session:
    """A batch of ``num_envs`` environments on the server."""

    def __init__(self, client: Client, created: pb.CreateSessionResponse, num_envs: int, autoreset_mode: str, plane_fallback: bool = False):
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
        # A region that does not come: over gRPC with a warning (``plane_fallback``: the
        # client asked for "auto"), else the session is closed and the error raised.
        shared = getattr(created, "shared_memory", None)
        self._plane: SharedPlane | None = None
        if shared is not None and created.HasField("shared_memory"):
            try:
                self._plane = SharedPlane(
                    shared, self.id, self.spec, num_envs, autoreset_mode == "same_step", min(client.timeout_s, HANDSHAKE_S)
                )
            except ServerUnavailableError as e:
                if not plane_fallback:
                    self.close()
                    raise
                fall_back(str(e))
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
