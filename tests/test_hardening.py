"""The hardening suite: a hostile or careless client against a real server.

Each class of attack the server was found open to is replayed here and its answer asserted:
the status code, a status that stays small, the server alive and healthy, and a witness
session (stepped between the attacks) bit-identical to an untouched reference. Fuzzing of
the wire (hypothesis over the requests) is at the end; the Rust side fuzzes the decoders
(`env-server/server/tests/fuzz.rs`).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time

import grpc
import numpy as np
import osteodrill
import pytest
from certs import make_cert
from osteodrill.core.errors import (
    FailedPreconditionError,
    ServerUnavailableError,
    SessionClosedError,
    SessionNotFoundError,
    UnauthenticatedError,
)
from osteodrill.v1 import osteodrill_pb2 as pb

METHOD = "/osteodrill.v1.Osteodrill/"
#: Largest status a client may see, bytes: message plus details (the server caps both).
MAX_STATUS_BYTES = 8 << 10


def raw(channel, method: str):
    """A method taking and returning raw bytes (so that anything can be sent)."""
    return channel.unary_unary(METHOD + method, request_serializer=lambda b: b, response_deserializer=lambda b: b)


def status_size(err: grpc.RpcError) -> int:
    trailing = err.trailing_metadata() or ()
    return len(err.details() or "") + sum(len(k) + len(v) for k, v in trailing)


def expect(call, code: grpc.StatusCode, needle: str | None = None):
    with pytest.raises(grpc.RpcError) as info:
        call()
    err = info.value
    assert err.code() == code, (err.code(), (err.details() or "")[:300])
    assert status_size(err) <= MAX_STATUS_BYTES, status_size(err)
    if needle is not None:
        assert needle in err.details(), err.details()[:300]
    return err


def raw_socket(server, timeout: float | None = None) -> socket.socket:
    """A plain stream socket to ``server`` on its transport (a Unix-domain socket or TCP)."""
    if server.socket_path is not None:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(timeout)
        s.connect(server.socket_path)
        return s
    host, port = server.address.rsplit(":", 1)
    return socket.create_connection((host, int(port)), timeout=timeout)


def healthy(server) -> bool:
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    with osteodrill.grpc_channel(server.address) as ch:
        r = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service="osteodrill.v1.Osteodrill"), timeout=5)
        return server.alive() and r.status == health_pb2.HealthCheckResponse.SERVING


class Witness:
    """A session stepped a little after every attack; at the end its trajectory must equal a
    reference session's on an untouched server, bit for bit (the witness over shared memory,
    the reference over gRPC)."""

    STEPS = 3

    def __init__(self, address: str):
        self.client = osteodrill.Client(address)
        # The witness steps through the shared-memory plane, its reference over gRPC: the
        # attacks must disturb neither, and the two planes must agree.
        self.session = self.client.create_session("FeedControl", 4, seed=7, autoreset_mode="same_step", data_plane="shared_memory")
        assert self.session.data_plane == "shared_memory"
        self.session.reset(seed=7)
        self.trace: list[bytes] = []
        self.t = 0

    def step(self):
        for _ in range(self.STEPS):
            a = np.full((4, 2), -0.2 + 0.01 * (self.t % 7), dtype=np.float32)
            r = self.session.step(a)
            self.trace.append(r.obs.tobytes() + r.reward.tobytes())
            self.t += 1

    def reference(self) -> list[bytes]:
        with osteodrill.Server(threads=1) as s:
            c = osteodrill.Client(s.address)
            ses = c.create_session("FeedControl", 4, seed=7, autoreset_mode="same_step", data_plane="grpc")
            ses.reset(seed=7)
            out = []
            for t in range(self.t):
                r = ses.step(np.full((4, 2), -0.2 + 0.01 * (t % 7), dtype=np.float32))
                out.append(r.obs.tobytes() + r.reward.tobytes())
            c.close()
        return out


@pytest.fixture(scope="module")
def target():
    """The server under attack (small budgets so that the attacks are cheap to make) and its witness."""
    args = ["--max-memory-bytes", str(1 << 30), "--handshake-timeout-s", "1", "--idle-timeout-s", "2", "--max-connections", "32"]
    with osteodrill.Server(threads=2, extra_args=args) as server:
        witness = Witness(server.address)
        witness.step()
        yield server, witness
        # After every attack: alive, healthy, and the witness never disturbed.
        assert healthy(server)
        witness.step()
        assert witness.trace == witness.reference(), "the witness session's trajectory changed under the attacks"
        witness.client.close()


@pytest.fixture
def channel(target):
    server, witness = target
    with osteodrill.grpc_channel(
        server.address, options=[("grpc.max_send_message_length", 64 << 20), ("grpc.max_receive_message_length", 64 << 20)]
    ) as ch:
        yield ch
    witness.step()
    assert server.alive()


def create(ch, task="FeedControl", n=2, config="", version=1):
    req = pb.CreateSessionRequest(protocol_version=version, task=task, num_envs=n, config_toml=config)
    return raw(ch, "CreateSession")(req.SerializeToString(), timeout=30)


# ------------------------------------------------------------------ malformed protobuf


@pytest.mark.parametrize(
    "body",
    [
        os.urandom(64),  # random bytes
        b"\x0a\xff\xff\xff\xff\x0f" + b"x" * 16,  # field 1, length 4 GiB − 1, 16 bytes follow
        b"\x0b\x0c",  # start/end group wire types
        b"\x0f",  # wire type 7 (invalid)
        b"\x12\x05\x08",  # a nested message cut short
    ],
    ids=["random", "4GiB-length", "groups", "wire-type-7", "truncated"],
)
@pytest.mark.parametrize("method", ["CreateSession", "Step", "Reset", "RunEpisodes"])
def test_undecodable_protobuf_is_invalid_argument(channel, method, body):
    expect(lambda: raw(channel, method)(body, timeout=10), grpc.StatusCode.INVALID_ARGUMENT)


def test_size_is_checked_on_the_encoded_message(channel):
    # A small Step padded with an unknown field (number 15, bytes) past 4 MiB: refused before
    # decoding, naming the limit; 4 MiB − 64 of padding is decoded (and then not found).
    def padded(total):
        body = pb.StepRequest(session_id="0" * 32).SerializeToString()
        pad = total - len(body) - 1 - 4
        return body + b"\x7a" + bytes([0x80 | (pad & 0x7F), 0x80 | (pad >> 7 & 0x7F), 0x80 | (pad >> 14 & 0x7F), pad >> 21]) + b"\0" * pad

    expect(lambda: raw(channel, "Step")(padded((4 << 20) + 1), timeout=10), grpc.StatusCode.RESOURCE_EXHAUSTED, "max_request_bytes")
    expect(lambda: raw(channel, "Step")(padded((16 << 20) - 64), timeout=10), grpc.StatusCode.RESOURCE_EXHAUSTED, "max_request_bytes")
    expect(lambda: raw(channel, "Step")(padded((4 << 20) - 64), timeout=10), grpc.StatusCode.NOT_FOUND)


# ------------------------------------------------------------------ echo amplification


def test_echoed_values_are_cut(channel):
    expect(lambda: create(channel, task="T" * 10_000), grpc.StatusCode.INVALID_ARGUMENT, "task")
    err = expect(
        lambda: create(channel, config='[bone]\nsite = "' + "x" * (3 << 20) + '"\n'), grpc.StatusCode.INVALID_ARGUMENT, "bone.site"
    )
    assert len(err.details()) < 1200
    err = expect(
        lambda: raw(channel, "Step")(pb.StepRequest(session_id="s" * (1 << 20)).SerializeToString(), timeout=10), grpc.StatusCode.NOT_FOUND
    )
    assert len(err.details()) < 300
    sid = pb.CreateSessionResponse.FromString(create(channel)).session_id
    try:
        shape = pb.Tensor(dtype=pb.DATA_TYPE_FLOAT32, shape=[1] * 500_000, data=b"")
        expect(
            lambda: raw(channel, "Step")(pb.StepRequest(session_id=sid, actions=shape).SerializeToString(), timeout=10),
            grpc.StatusCode.INVALID_ARGUMENT,
            "actions",
        )
    finally:
        raw(channel, "CloseSession")(pb.CloseSessionRequest(session_id=sid).SerializeToString(), timeout=10)


def test_config_errors_name_the_dotted_key(channel):
    err = expect(lambda: create(channel, config="[bone]\nsite = \n"), grpc.StatusCode.INVALID_ARGUMENT, "bone.site")
    assert err.details().split(":")[0] == "bone.site"
    expect(lambda: create(channel, config='[slave]\ncurrent_limit_a = "ten"\n'), grpc.StatusCode.INVALID_ARGUMENT, "slave.current_limit_a")


# ------------------------------------------------------------------ resources by configuration


def test_memory_is_estimated_and_budgeted_before_the_batch_is_built(channel, target):
    server, _ = target
    expect(lambda: create(channel, n=16, config="[bone]\ncell_m = 1e-6\n"), grpc.StatusCode.INVALID_ARGUMENT, "bone.cell_m")
    # An env's state is ~4 KB whatever the bone (its cells are made as the drill reaches
    # them), so the budget is met by many envs or by large observations: on a server of
    # 32 MB, 16384 FeedControl envs (~4.2 KB each with their outputs and a response's
    # buffers: ~69 MB), and 1000 Breakthrough envs with a 1 s decision period (a window of
    # 1000 cycles × 5 signals, twice for the final observations: ~40 KB of outputs each).
    window = "[timing]\ndt_s = 1e-3\ndecision_period_s = 1.0\n"
    with osteodrill.Server(threads=1, extra_args=["--max-memory-bytes", str(32 << 20)]) as small:
        ch = grpc.insecure_channel(small.address)
        err = expect(lambda: create(ch, n=16384), grpc.StatusCode.RESOURCE_EXHAUSTED, "max_memory_bytes")
        assert "MB" in err.details()
        expect(lambda: create(ch, task="Breakthrough", n=1000, config=window), grpc.StatusCode.RESOURCE_EXHAUSTED, "max_memory_bytes")
        assert pb.CreateSessionResponse.FromString(create(ch, n=1000)).estimated_memory_bytes < 32 << 20
        ch.close()
    # The estimate is an upper bound of what a session really takes: RSS after building and
    # resetting 400 of those Breakthrough envs (then closing them).
    import psutil

    proc = psutil.Process(server.pid)
    before = proc.memory_info().rss
    created = pb.CreateSessionResponse.FromString(create(channel, task="Breakthrough", n=400, config=window))
    raw(channel, "Reset")(pb.ResetRequest(session_id=created.session_id).SerializeToString(), timeout=30)
    grown = proc.memory_info().rss - before
    raw(channel, "CloseSession")(pb.CloseSessionRequest(session_id=created.session_id).SerializeToString(), timeout=10)
    assert 0 < created.estimated_memory_bytes and grown <= created.estimated_memory_bytes, (grown, created.estimated_memory_bytes)


def test_a_configuration_whose_step_is_too_much_work_is_refused(channel):
    # The finding's configuration: 10 000 inner steps per haptic cycle is refused as a range.
    absurd = "[timing]\ndt_s = 1e-6\nhaptic_period_s = 1e-2\ndecision_period_s = 1.0\n"
    expect(lambda: create(channel, n=96, config=absurd), grpc.StatusCode.INVALID_ARGUMENT, "timing.haptic_period_s")
    # Legal timing, but 1000 substeps × 100 cycles = 1e5 inner steps in one env-step: more than
    # the 10 000 a server steps at once (the unit it interleaves sessions by), even for one env.
    long = "[timing]\ndt_s = 1e-5\nhaptic_period_s = 1e-2\ndecision_period_s = 1.0\n"
    err = expect(lambda: create(channel, n=1, config=long), grpc.StatusCode.RESOURCE_EXHAUSTED, "max_env_step_work")
    assert "100000 inner steps" in err.details() and "timing.dt_s" in err.details()
    # The heaviest env-step, 1000 substeps × 10 cycles = 1e4; × 3000 envs = 3e7 > 2.6e7.
    heavy = "[timing]\ndt_s = 1e-5\nhaptic_period_s = 1e-2\ndecision_period_s = 0.1\n"
    err = expect(lambda: create(channel, n=3000, config=heavy), grpc.StatusCode.RESOURCE_EXHAUSTED, "max_step_work")
    assert "10000 per env-step" in err.details()
    admitted = pb.CreateSessionResponse.FromString(create(channel, n=2000, config=heavy))  # 2e7: under the limit
    raw(channel, "CloseSession")(pb.CloseSessionRequest(session_id=admitted.session_id).SerializeToString(), timeout=10)


def test_a_step_stops_at_its_deadline_and_the_session_says_so(channel, target):
    server, _ = target
    c = osteodrill.Client(server.address)
    # 2000 envs × 10 000 inner steps: 2e7 (under the 2.6e7 limit), about a second on two cores.
    s = c.create_session("FeedControl", 2000, config={"timing": {"dt_s": 1e-5, "haptic_period_s": 1e-3, "decision_period_s": 0.1}})
    s.reset(seed=0)
    a = np.zeros((2000, 2), dtype=np.float32)
    t0 = time.monotonic()
    with pytest.raises(ServerUnavailableError):  # DEADLINE_EXCEEDED
        c.call("Step", s._request(a), timeout_s=0.05)
    # The server stopped between chunks: another session's step is not stuck behind it.
    quick = c.create_session("FeedControl", 1)
    quick.reset(seed=0)
    quick.step(np.zeros((1, 2), dtype=np.float32))
    assert time.monotonic() - t0 < 1.0
    with pytest.raises(FailedPreconditionError, match="reset every env"):
        s.step(a)
    s.reset(seed=0)  # a full reset makes it whole again
    s.close()
    quick.close()
    c.close()


def test_a_run_of_episodes_stops_at_its_deadline_without_holding_up_others(channel, target):
    server, _ = target
    c = osteodrill.Client(server.address)
    # 4096 FeedControl episodes (~4 M env-steps, seconds of work on two cores): inside every
    # limit, and stopped at its deadline.
    s = c.create_session("FeedControl", 1)
    t0 = time.monotonic()
    with pytest.raises(ServerUnavailableError):  # DEADLINE_EXCEEDED
        s.run_episodes(range(4096), "constant_feed", timeout_s=0.3)
    # Another session's step meanwhile, and after: not stuck behind the run.
    quick = c.create_session("FeedControl", 1)
    quick.reset(seed=0)
    quick.step(np.zeros((1, 2), dtype=np.float32))
    assert time.monotonic() - t0 < 2.0
    # The run's session is whole (its own envs were never touched) and runs again.
    assert s.run_episodes([1], "constant_feed")["length"][0] > 0
    s.close()
    quick.close()
    c.close()


def sixteen_big_runs(ch, sids: list[str], timeout_s: float) -> list[grpc.StatusCode]:
    """Sixteen RunEpisodes calls of 65 536 seeds at once, one on each of ``sids``: their codes."""
    import concurrent.futures

    call = raw(ch, "RunEpisodes")

    def run(k: int) -> grpc.StatusCode:
        req = pb.RunEpisodesRequest(session_id=sids[k], seeds=range(k * 65_536, (k + 1) * 65_536), actor=pb.ACTOR_CONSTANT_FEED)
        try:
            call(req.SerializeToString(), timeout=timeout_s)
        except grpc.RpcError as e:
            return e.code()
        return grpc.StatusCode.OK

    with concurrent.futures.ThreadPoolExecutor(16) as pool:
        return list(pool.map(run, range(16)))


def test_concurrent_runs_end_at_their_deadline(channel, target):
    # Sixteen calls of 65 536 seeds, each far more than its 4 s: every one answers
    # DEADLINE_EXCEEDED (tonic's own "Timeout expired" would be CANCELLED).
    sids = [pb.CreateSessionResponse.FromString(create(channel, n=1)).session_id for _ in range(16)]
    assert sixteen_big_runs(channel, sids, 4.0) == [grpc.StatusCode.DEADLINE_EXCEEDED] * 16
    for sid in sids:
        raw(channel, "CloseSession")(pb.CloseSessionRequest(session_id=sid).SerializeToString(), timeout=10)


def test_runs_stopped_at_their_deadline_leave_no_memory_behind():
    # A run's memory grows with the episodes it ran, not with the seeds it was sent: sixteen
    # calls of 65 536 seeds stopped after 2 s ran a few thousand episodes between them. Had
    # each kept a record (~230 bytes) for every seed it was sent, as it once did, the server
    # would hold 16 × 65 536 × 230 B ≈ 240 MB while they ran, and glibc would keep much of it.
    # On a server of its own, after one large session built and closed (as a shared server
    # has had): glibc then serves large blocks from its arenas instead of mapping them apart.
    import psutil

    options = [("grpc.max_receive_message_length", 64 << 20)]
    with osteodrill.Server(threads=2) as server, osteodrill.grpc_channel(server.address, options=options) as ch:
        big = pb.CreateSessionResponse.FromString(
            create(ch, task="Breakthrough", n=400, config="[timing]\ndt_s = 1e-3\ndecision_period_s = 1.0\n")
        )
        raw(ch, "Reset")(pb.ResetRequest(session_id=big.session_id).SerializeToString(), timeout=30)
        raw(ch, "CloseSession")(pb.CloseSessionRequest(session_id=big.session_id).SerializeToString(), timeout=10)
        sids = [pb.CreateSessionResponse.FromString(create(ch, n=1)).session_id for _ in range(16)]
        one = pb.RunEpisodesRequest(session_id=sids[0], seeds=[0], actor=pb.ACTOR_CONSTANT_FEED)
        raw(ch, "RunEpisodes")(one.SerializeToString(), timeout=30)
        proc = psutil.Process(server.pid)
        before = proc.memory_info().rss
        assert set(sixteen_big_runs(ch, sids, 2.0)) == {grpc.StatusCode.DEADLINE_EXCEEDED}
        grown_mb = (proc.memory_info().rss - before) / 2**20
        # Measured: 80-145 MB kept with a record per seed sent, 8-13 MB since.
        assert grown_mb < 32, grown_mb


def test_run_episodes_checks_its_fields(channel):
    sid = pb.CreateSessionResponse.FromString(create(channel, n=1)).session_id
    call = raw(channel, "RunEpisodes")
    for req, needle in (
        (pb.RunEpisodesRequest(session_id=sid, seeds=[1]), "actor: 0 is not an actor"),
        (pb.RunEpisodesRequest(session_id=sid, seeds=[1], actor=99), "actor: 99 is not an actor"),
        (pb.RunEpisodesRequest(session_id=sid, seeds=[1], actor=pb.ACTOR_HAND), "actor: hand drives Breakthrough"),
        (pb.RunEpisodesRequest(session_id=sid, actor=pb.ACTOR_CONSTANT_FEED), "seeds: at least one"),
    ):
        expect(lambda req=req: call(req.SerializeToString(), timeout=10), grpc.StatusCode.INVALID_ARGUMENT, needle)
    big = pb.RunEpisodesRequest(session_id=sid, seeds=range(70_000), actor=pb.ACTOR_CONSTANT_FEED)
    expect(lambda: call(big.SerializeToString(), timeout=10), grpc.StatusCode.RESOURCE_EXHAUSTED, "max_episodes_per_call")
    gone = pb.RunEpisodesRequest(session_id="0" * 32, seeds=[1], actor=pb.ACTOR_CONSTANT_FEED)
    expect(lambda: call(gone.SerializeToString(), timeout=10), grpc.StatusCode.NOT_FOUND)
    raw(channel, "CloseSession")(pb.CloseSessionRequest(session_id=sid).SerializeToString(), timeout=10)


# ------------------------------------------------------------------ connections


def test_sockets_that_never_speak_are_closed_and_the_cap_holds(target):
    server, _ = target
    socks = [raw_socket(server, timeout=5) for _ in range(40)]
    t0 = time.monotonic()
    closed = 0
    for s in socks:
        # The server speaks first (its HTTP/2 SETTINGS); read until it closes.
        s.settimeout(3.0)
        try:
            while s.recv(4096):
                pass
            closed += 1
        except ConnectionResetError:
            closed += 1
        except TimeoutError:
            pass
        s.close()
    # 8 above the cap of 32 were closed at once, the rest after the 1 s handshake timeout.
    assert closed == 40 and time.monotonic() - t0 < 3.0
    assert healthy(server)


def test_an_idle_connection_is_closed_and_the_client_reconnects(target):
    server, _ = target
    c = osteodrill.Client(server.address)
    assert c.server_info().protocol_version == 1
    time.sleep(3.0)  # past the 2 s idle timeout: the server has closed the connection
    assert c.server_info().protocol_version == 1
    c.close()


@pytest.mark.parametrize("transport", ["uds", "tcp"])
def test_sigterm_exits_promptly_with_idle_sockets_open(transport):
    server = osteodrill.Server(threads=1, transport=transport)
    socks = [raw_socket(server) for _ in range(20)]
    t0 = time.monotonic()
    os.kill(server.pid, signal.SIGTERM)
    server._proc.wait(timeout=10)
    assert time.monotonic() - t0 < 2.0 and server._proc.returncode == 0
    for s in socks:
        s.close()


# ------------------------------------------------------------------ flags


@pytest.mark.parametrize(
    "flags, needle",
    [
        (["--lease-s", "1e20"], "--lease-s"),
        (["--max-envs-per-session", "0"], "--max-envs-per-session"),
        (["--max-request-bytes", "0"], "--max-request-bytes"),
        (["--threads", "0"], "--threads"),
        (["--idle-timeout-s", "nan"], "--idle-timeout-s"),
        (["--addr", "0.0.0.0:0"], "--auth-token-file"),
    ],
)
def test_bad_flags_are_refused_at_start_with_a_clean_error(flags, needle):
    binary = osteodrill.find_server_binary()
    args = [str(binary), "serve"] + (["--addr", "127.0.0.1:0"] if "--addr" not in flags else []) + flags
    done = subprocess.run(args, capture_output=True, text=True, timeout=30)
    assert done.returncode == 2 and needle in done.stderr and "panicked" not in done.stderr, (done.returncode, done.stderr)
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


# ------------------------------------------------------------------ protocol version


def test_the_protocol_version_is_checked_at_creation(channel):
    expect(lambda: create(channel, version=2), grpc.StatusCode.FAILED_PRECONDITION, "upgrade osteodrill-server")
    expect(lambda: create(channel, version=0), grpc.StatusCode.INVALID_ARGUMENT, "protocol_version")
    proto = osteodrill.find_server_binary().parents[2] / "proto/osteodrill/v1/osteodrill.proto"
    if proto.exists():
        assert "Protocol version: checked once, at CreateSession" in proto.read_text()


# ------------------------------------------------------------------ tokens, ownership, TLS


def test_tokens_own_sessions_over_tls(tmp_path, monkeypatch):
    alice, bob = "alice-" + os.urandom(12).hex(), "bob-" + os.urandom(12).hex()
    (tmp_path / "tokens").write_text(f"# lab\n{alice}\n{bob}\n")
    root = make_cert(tmp_path)
    args = [
        "--auth-token-file",
        str(tmp_path / "tokens"),
        "--tls-cert",
        str(tmp_path / "cert.pem"),
        "--tls-key",
        str(tmp_path / "key.pem"),
        "--no-reflection",
    ]
    with osteodrill.Server(threads=1, extra_args=args, tls_root=root) as server:
        a = osteodrill.Client(server.address, token=alice, tls=root)
        mine = a.create_session("FeedControl", 2)
        mine.reset(seed=1)
        mine.step(np.zeros((2, 2), dtype=np.float32))
        # Bob cannot see, step, reset or close Alice's session: it is not found for him.
        b = osteodrill.Client(server.address, token=bob, tls=root)
        with pytest.raises(SessionNotFoundError):
            b.call("Step", mine._request(np.zeros((2, 2), dtype=np.float32)))
        with pytest.raises(SessionNotFoundError):
            b.call("CloseSession", pb.CloseSessionRequest(session_id=mine.id))
        # No token, or an unknown one: UNAUTHENTICATED; the token from the environment works.
        with pytest.raises(UnauthenticatedError):
            osteodrill.Client(server.address, tls=root).server_info()
        with pytest.raises(UnauthenticatedError):
            osteodrill.Client(server.address, token="mallory-0123456789abcdef", tls=root).server_info()
        monkeypatch.setenv("OSTEODRILL_TOKEN", alice)
        env_client = osteodrill.Client(server.address, tls=root)
        env_client.call("Step", mine._request(np.zeros((2, 2), dtype=np.float32)))
        # Plaintext against a TLS server does not get through.
        with pytest.raises(ServerUnavailableError):
            osteodrill.Client(server.address, token=alice, timeout_s=3).server_info()
        # Gymnasium over TLS with a token, as a lab user would.
        import gymnasium

        env = gymnasium.make("osteodrill/FeedControl-v3", address=server.address, token=bob, tls=root)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
        # Health stays open (no token); reflection is off.
        from grpc_health.v1 import health_pb2, health_pb2_grpc

        with grpc.secure_channel(server.address, grpc.ssl_channel_credentials(root)) as ch:
            assert (
                health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(), timeout=5).status
                == health_pb2.HealthCheckResponse.SERVING
            )
            from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

            stub = reflection_pb2_grpc.ServerReflectionStub(ch)
            with pytest.raises(grpc.RpcError) as info:
                list(stub.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=5))
            assert info.value.code() == grpc.StatusCode.UNIMPLEMENTED
        mine.close()
        for c in (a, b, env_client):
            c.close()
    assert "alice" not in server.stderr_tail(200) and mine.id not in server.stderr_tail(200)


# ------------------------------------------------------------------ the Python client


def test_a_closed_session_or_env_raises_a_typed_error(target):
    server, _ = target
    env = osteodrill.OsteodrillEnv("FeedControl", address=server.address)
    env.reset(seed=0)
    env.close()
    with pytest.raises(SessionClosedError):
        env.step(env.action_space.sample())
    with pytest.raises(SessionClosedError):
        env.reset(seed=0)
    assert issubclass(SessionClosedError, FailedPreconditionError)


def _wait_stopped(pid: int, timeout_s: float = 5.0) -> None:
    """Until the kernel reports ``pid`` stopped: SIGSTOP is delivered asynchronously, and on a
    loaded machine a server thread can still answer a request before every thread has stopped."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with open(f"/proc/{pid}/stat") as f:
            if f.read().rsplit(")", 1)[1].split()[0] == "T":
                # Every thread, not just the main one.
                tasks = os.listdir(f"/proc/{pid}/task")
                states = []
                for t in tasks:
                    try:
                        with open(f"/proc/{pid}/task/{t}/stat") as g:
                            states.append(g.read().rsplit(")", 1)[1].split()[0])
                    except FileNotFoundError:
                        continue
                if all(st == "T" for st in states):
                    return
        time.sleep(0.01)
    raise AssertionError(f"the server {pid} did not stop within {timeout_s} s")


def test_a_stopped_server_is_noticed_within_the_step_deadline():
    with osteodrill.Server(threads=1) as server:
        c = osteodrill.Client(server.address, step_timeout_s=1.0)
        s = c.create_session("FeedControl", 4)
        s.reset(seed=0)
        a = np.zeros((4, 2), dtype=np.float32)
        s.step(a)
        s.step_streamed(a)
        os.kill(server.pid, signal.SIGSTOP)
        try:
            _wait_stopped(server.pid)
            for step in (s.step, s.step_streamed):
                t0 = time.monotonic()
                with pytest.raises(ServerUnavailableError):
                    step(a)
                assert time.monotonic() - t0 < 3.0, step
        finally:
            os.kill(server.pid, signal.SIGCONT)
        s.step(a)  # and goes on once the server does
        c.close()


# ------------------------------------------------------------------ snapshots


def sealed(header: dict, payload: bytes, key_file) -> bytes:
    """A snapshot envelope made by hand (the layout of env-server/server/src/snapshot.rs),
    sealed with the key of ``key_file``: a real snapshot of another version, not a forgery."""
    import hashlib
    import hmac
    import json
    import struct

    head = json.dumps(header).encode()
    body = b"ODSNAP\r\n" + struct.pack("<II", 2, len(head)) + head + struct.pack("<Q", len(payload)) + payload
    key = hashlib.sha256(open(key_file, "rb").read()).digest()
    return body + hmac.new(key, body, hashlib.sha256).digest()


def test_bad_snapshots_are_refused_and_nothing_is_loaded(channel, target, tmp_path):
    server, _ = target
    sid = pb.CreateSessionResponse.FromString(create(channel, n=3)).session_id
    raw(channel, "Reset")(pb.ResetRequest(session_id=sid).SerializeToString(), timeout=10)
    snap = lambda ids=(): (
        pb.SnapshotResponse.FromString(  # noqa: E731
            raw(channel, "Snapshot")(pb.SnapshotRequest(session_id=sid, env_ids=list(ids)).SerializeToString(), timeout=10)
        ).state
    )
    good = snap()

    def restore(state, session_id="", env_ids=()):
        req = pb.RestoreRequest(protocol_version=1, session_id=session_id, state=state, env_ids=list(env_ids))
        return raw(channel, "Restore")(req.SerializeToString(), timeout=30)

    header = json_header(good)
    other_key = tmp_path / "other.key"
    other_key.write_bytes(os.urandom(32))
    with osteodrill.Server(threads=1, extra_args=["--snapshot-key-file", str(other_key)]) as other:
        oc = osteodrill.Client(other.address)
        foreign = oc.create_session("FeedControl", 3)
        foreign.reset(seed=1)
        from_other_key = foreign.snapshot()
        oc.close()
    from osteodrill.core.server import snapshot_key_file

    key = snapshot_key_file()
    invalid = {
        "garbage": (os.urandom(256), "no ODSNAP magic"),
        "empty": (b"", "no ODSNAP magic"),
        "truncated": (good[: len(good) // 2], "cut short"),
        "bit flipped": (good[:100] + bytes([good[100] ^ 1]) + good[101:], "checksum does not match"),
        "another key": (from_other_key, "another snapshot key"),
        "another server version": (sealed({**header, "server_version": "0.1.0"}, b"", key), "made by osteodrill-server 0.1.0"),
        "a retired task version": (
            sealed({**header, "task_version": 1}, b"", key),
            "FeedControl-v1; this server runs FeedControl-v2, FeedControl-v3",
        ),
        "a sealed but empty state": (sealed(header, b"", key), "state: "),
    }
    for name, (state, says) in invalid.items():
        err = expect(lambda: restore(state), grpc.StatusCode.INVALID_ARGUMENT, says)  # noqa: B023
        assert err.details().startswith("state: "), (name, err.details())
        expect(lambda: restore(state, sid), grpc.StatusCode.INVALID_ARGUMENT, "state")  # noqa: B023
    # Over max_request_bytes: refused before it is decoded.
    expect(lambda: restore(b"\0" * ((4 << 20) + 1)), grpc.StatusCode.RESOURCE_EXHAUSTED, "max_request_bytes")
    # A session of another configuration does not take it; nothing was loaded anywhere.
    other_cfg = pb.CreateSessionResponse.FromString(create(channel, n=3, config="[sensors]\nnoise_scale = 2.0\n")).session_id
    expect(lambda: restore(good, other_cfg), grpc.StatusCode.INVALID_ARGUMENT, "another configuration")
    assert snap() == good
    assert pb.RestoreResponse.FromString(restore(good, sid)).session_id == sid
    for s in (sid, other_cfg):
        raw(channel, "CloseSession")(pb.CloseSessionRequest(session_id=s).SerializeToString(), timeout=10)


def json_header(state: bytes) -> dict:
    import json

    (length,) = __import__("struct").unpack_from("<I", state, 12)
    return json.loads(state[16 : 16 + length])


# ------------------------------------------------------------------ fuzzing the wire


def test_fuzzed_requests_get_a_clean_code(channel):
    pytest.importorskip("hypothesis")
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    clean = {
        grpc.StatusCode.INVALID_ARGUMENT,
        grpc.StatusCode.NOT_FOUND,
        grpc.StatusCode.RESOURCE_EXHAUSTED,
        grpc.StatusCode.FAILED_PRECONDITION,
    }
    sid = pb.CreateSessionResponse.FromString(create(channel, n=3)).session_id

    tensors = st.builds(
        lambda d, shape, data: pb.Tensor(dtype=d, shape=shape, data=data),
        st.integers(-3, 8),
        st.lists(st.integers(0, 10), max_size=4),
        st.binary(max_size=64),
    )
    requests = st.one_of(
        st.builds(lambda t: ("Step", pb.StepRequest(session_id=sid, actions=t)), tensors),
        st.builds(
            lambda m, seeds: ("Reset", pb.ResetRequest(session_id=sid, reset_mask=m, seeds=pb.SeedList(values=seeds))),
            st.lists(st.booleans(), max_size=5),
            st.lists(st.integers(0, 2**64 - 1), max_size=5),
        ),
        st.builds(
            lambda task, n, mode, cfg, v: (
                "CreateSession",
                pb.CreateSessionRequest(protocol_version=v, task=task, num_envs=n, autoreset_mode=mode, config_toml=cfg),
            ),
            st.sampled_from(["FeedControl", "Breakthrough", "", "x"]),
            st.integers(0, 70000),
            st.integers(-1, 5),
            st.text(max_size=80),
            st.integers(0, 3),
        ),
        st.builds(
            lambda ids, state: ("Restore", pb.RestoreRequest(protocol_version=1, session_id=sid, state=state, env_ids=ids)),
            st.lists(st.integers(0, 10), max_size=4),
            st.binary(max_size=200).map(lambda b: b"ODSNAP\r\n" + b),
        ),
        st.builds(lambda ids: ("Snapshot", pb.SnapshotRequest(session_id=sid, env_ids=ids)), st.lists(st.integers(0, 5), max_size=4)),
        st.builds(
            lambda seeds, actor: ("RunEpisodes", pb.RunEpisodesRequest(session_id=sid, seeds=seeds, actor=actor)),
            st.lists(st.integers(0, 2**64 - 1), max_size=3),
            st.integers(-2, 5),
        ),
        st.builds(
            lambda b, m: (m, b),
            st.binary(max_size=200),
            st.sampled_from(["Step", "Reset", "CreateSession", "GetSpec", "Snapshot", "Restore", "RunEpisodes"]),
        ),
    )

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
    @given(requests)
    def one(req):
        method, msg = req
        body = msg if isinstance(msg, bytes) else msg.SerializeToString()
        try:
            out = raw(channel, method)(body, timeout=30)
        except grpc.RpcError as err:
            assert err.code() in clean, (method, err.code(), (err.details() or "")[:200])
            assert status_size(err) <= MAX_STATUS_BYTES
            return
        if method == "CreateSession":  # a session the fuzzer made: close it
            made = pb.CreateSessionResponse.FromString(out)
            raw(channel, "CloseSession")(pb.CloseSessionRequest(session_id=made.session_id).SerializeToString(), timeout=10)

    one()
    raw(channel, "CloseSession")(pb.CloseSessionRequest(session_id=sid).SerializeToString(), timeout=10)
