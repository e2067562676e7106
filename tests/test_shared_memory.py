"""The shared-memory data plane: the gRPC path's results, bit for bit, and a plane a hostile
or dying client cannot turn against the server."""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import pathlib
import re
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings

import gymnasium
import numpy as np
import osteodrill
import pytest
from osteodrill.core import plane as plane_module
from osteodrill.core.errors import (
    FailedPreconditionError,
    InvalidArgumentError,
    OsteodrillError,
    ServerUnavailableError,
    SessionNotFoundError,
)
from osteodrill.core.plane import PlaneFallbackWarning, SharedPlane, socket_address
from osteodrill.v1 import osteodrill_pb2 as pb


def _actions(task: str, rng, n: int) -> np.ndarray:
    if task == "FeedControl":
        return rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    return (rng.random(n) < 0.01).astype(np.int64)  # an alarm now and then


def _trace(envs, task: str, steps: int, seed: int) -> list[bytes]:
    """Every output of ``steps`` steps from ``reset(seed)``, as bytes (infos in key order)."""
    rng = np.random.default_rng(seed)
    obs, info = envs.reset(seed=seed)
    out = [obs.tobytes()]
    for _ in range(steps):
        obs, reward, term, trunc, info = envs.step(_actions(task, rng, envs.num_envs))
        out.append(obs.tobytes() + reward.tobytes() + term.tobytes() + trunc.tobytes())
        out.append(_bytes(info))
    return out


def _bytes(v) -> bytes:
    """Every value's dtype and bytes, through dicts (``final_info``) and object arrays
    (``final_obs``: an array per env that ended, None elsewhere)."""
    if v is None:
        return b"None"
    if isinstance(v, dict):
        return b"".join(k.encode() + _bytes(v[k]) for k in sorted(v))
    a = np.asarray(v)
    if a.dtype == object:
        return b"".join(_bytes(x) for x in a.ravel())
    return a.dtype.str.encode() + a.tobytes()


def _golden(task: str) -> tuple[str, int]:
    """The golden hash env-server/sim/tests/batch.rs records for ``task`` and the steps its run
    takes (the one source of both)."""
    src = (pathlib.Path(__file__).parents[1] / "env-server/sim/tests/batch.rs").read_text()
    name = {"FeedControl": "GOLDEN_FEED_CONTROL", "Breakthrough": "GOLDEN_BREAKTHROUGH"}[task]
    run = {"FeedControl": r"feed_run\(4, 7, 2, (\d+)\)", "Breakthrough": r"breakthrough_run\(3, 7, 2, (\d+)\)"}[task]
    golden = re.search(name + r': \(u32, &str\) = \(\s*\d+,\s*"([0-9a-f]{64})"', src).group(1)
    return golden, int(re.search(r"hash\(" + run + r"\)", src).group(1))


_sinf = ctypes.CDLL("libm.so.6").sinf  # Rust's f32::sin: the golden actions' own sine
_sinf.restype, _sinf.argtypes = ctypes.c_float, [ctypes.c_float]


@pytest.mark.parametrize("data_plane", ["grpc", "shared_memory"])
@pytest.mark.parametrize("task", ["FeedControl", "Breakthrough"])
def test_the_golden_trajectories_over_either_plane(client, task, data_plane):
    # batch.rs's golden_trajectory, through the wire: FeedControl 4 envs seeded 7 in same-step
    # mode for 1500 steps of env i's feed -0.3 + 0.2·sin(0.01·(7i' + t)) (i' = 7 + i, float32);
    # Breakthrough 3 envs seeded 7, next-step, 600 steps, env i stopping from step 300 + 50·i'.
    # Each record: the observations, rewards, flags, and depth, thrust and temperature per env.
    golden, steps = _golden(task)
    n, mode = (4, "same_step") if task == "FeedControl" else (3, "next_step")
    session = client.create_session(task, n, seed=7, autoreset_mode=mode, data_plane=data_plane)
    assert (session._plane is not None) == (data_plane == "shared_memory")
    out = hashlib.sha256()

    def record(obs, reward, term, trunc, info):
        out.update(np.ascontiguousarray(obs, "<f4").tobytes() + np.asarray(reward, "<f4").tobytes())
        out.update(np.asarray(term, np.uint8).tobytes() + np.asarray(trunc, np.uint8).tobytes())
        out.update(np.stack([info["depth_m"], info["thrust_n"], info["temperature_c"]], axis=1).astype("<f8").tobytes())

    obs, info, _ = session.reset(seed=7)
    record(obs, np.zeros(n, np.float32), np.zeros(n, bool), np.zeros(n, bool), info)
    for t in range(steps):
        if task == "FeedControl":
            a = np.zeros((n, 2), np.float32)
            for i in range(n):
                phase = np.float32((7 + i) * 7 + t) * np.float32(0.01)
                a[i, 0] = np.float32(-0.3) + np.float32(0.2) * np.float32(_sinf(phase))
        else:
            a = np.array([float(t >= 300 + 50 * (7 + i)) for i in range(n)], np.float32)
        r = session.step(a)
        record(r.obs, r.reward, r.terminated, r.truncated, r.info)
    session.close()
    assert out.hexdigest() == golden


@pytest.mark.parametrize("task", ["FeedControl", "Breakthrough"])
@pytest.mark.parametrize("mode", ["next_step", "same_step"])
@pytest.mark.parametrize("batch_size", [None, 4])
def test_shared_memory_steps_are_the_grpc_steps_bit_for_bit(server, task, mode, batch_size):
    kw = dict(num_envs=8, autoreset_mode=mode, server=server, batch_size=batch_size, bone={"site": "mixed"}, seed=11)
    a = osteodrill.OsteodrillVectorEnv(task, data_plane="shared_memory", **kw)
    b = osteodrill.OsteodrillVectorEnv(task, data_plane="grpc", **kw)
    try:
        assert {s.data_plane for s in a._backend.sessions} == {"shared_memory"}
        assert {s.data_plane for s in b._backend.sessions} == {"grpc"}
        # 400 steps: episodes end and autoreset in every env of both tasks (Breakthrough's
        # alarms end them early).
        ta, tb = _trace(a, task, 400, 11), _trace(b, task, 400, 11)
        assert ta == tb
    finally:
        a.close()
        b.close()


def test_disabled_autoreset_and_its_errors_are_the_same(client):
    rng = np.random.default_rng(1)
    a = client.create_session("Breakthrough", 6, seed=2, autoreset_mode="disabled", data_plane="shared_memory")
    b = client.create_session("Breakthrough", 6, seed=2, autoreset_mode="disabled", data_plane="grpc")
    for s in (a, b):
        s.reset(seed=2)
    for _ in range(3000):
        act = (rng.random(6) < 0.02).astype(np.float32)
        try:
            ra = a.step(act)
        except FailedPreconditionError as e:  # an ended env stepped again: the same refusal
            with pytest.raises(FailedPreconditionError, match="autoreset is disabled") as eb:
                b.step(act)
            assert str(e) == str(eb.value)
            break
        rb = b.step(act)
        assert ra.obs.tobytes() == rb.obs.tobytes() and ra.reward.tobytes() == rb.reward.tobytes()
        assert all(ra.info[k].tobytes() == rb.info[k].tobytes() for k in rb.info)
    else:
        pytest.fail("no episode ended")
    # Bad actions are refused as Step refuses them, naming the field; the session goes on.
    a.reset(seed=2)
    with pytest.raises(InvalidArgumentError, match="actions"):
        a.step(np.full(6, np.nan, dtype=np.float32))
    a.step(np.zeros(6, dtype=np.float32))
    assert a.data_plane == "shared_memory"
    a.close()
    b.close()


def test_the_default_is_shared_memory_with_the_embedded_server_only(server):
    env = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=4)
    assert env.unwrapped.session.data_plane == "shared_memory"
    env.close()
    # A client of an address (not this process's server) steps over gRPC unless it asks.
    c = osteodrill.Client(server.address)
    assert c.create_session("FeedControl", 1).data_plane == "grpc"
    assert c.create_session("FeedControl", 1, data_plane="shared_memory").data_plane == "shared_memory"
    c.close()
    # A server not started with --shared-memory refuses it, saying why.
    with osteodrill.Server(shared_memory=False) as plain:
        c = osteodrill.Client(plain.address, server=plain)
        assert c.create_session("FeedControl", 1).data_plane == "grpc"
        with pytest.raises(FailedPreconditionError, match="--shared-memory"):
            c.create_session("FeedControl", 1, data_plane="shared_memory")
        c.close()


def _plane(client, n=2):
    r = client.call(
        "CreateSession",
        pb.CreateSessionRequest(protocol_version=1, task="FeedControl", num_envs=n, data_plane=pb.DATA_PLANE_SHARED_MEMORY),
    )
    return r, r.shared_memory


def test_a_hostile_client_cannot_take_the_region_or_harm_the_server(client, server):
    r, shm = _plane(client)
    # An abstract socket (nothing on the file system to leave behind), named at random.
    assert shm.socket_path.startswith("@osteodrill-") and r.session_id not in shm.socket_path
    address = socket_address(shm.socket_path)
    # A wrong session id gets no region (the connection is closed) ...
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(address)
    s.sendall(b"0" * 32 + b"\n")
    assert s.recv(1) == b""
    s.close()
    # ... the right one does, and the region cannot be shrunk (the server's writes would fault)
    # or grown.
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(address)
    s.sendall(r.session_id.encode() + b"\n")
    _, fds, _, _ = socket.recv_fds(s, 1, 1)
    with pytest.raises(PermissionError):
        os.ftruncate(fds[0], 16)
    with pytest.raises(PermissionError):
        os.ftruncate(fds[0], shm.region_bytes * 2)
    # Garbage in the actions is validated as a Step's are: an error status, no crash.
    client.call("Reset", pb.ResetRequest(session_id=r.session_id, base_seed=0))
    os.pwrite(fds[0], np.full(4, np.inf, np.float32).tobytes(), shm.offsets["actions"])
    s.sendall(b"\x01")
    assert s.recv(1) == b"\x01"
    code, length = np.frombuffer(os.pread(fds[0], 8, 8), np.uint32)
    assert code == 3 and b"actions" in os.pread(fds[0], int(length), 16)  # INVALID_ARGUMENT
    os.close(fds[0])
    s.close()
    assert server.alive()
    # The session is still there over gRPC (the plane's end is not the session's).
    client.call("GetSpec", pb.GetSpecRequest(session_id=r.session_id))
    client.call("CloseSession", pb.CloseSessionRequest(session_id=r.session_id))


# Issue 49 item 3: the plane served one connection at a time and gave each read 5 s, so any
# local process (the socket's name is in /proc/net/unix; an abstract socket has no file
# permissions) that connected first delayed the owner 5 s by staying silent, and kept it out
# altogether by sending a byte every 3 s. Now another user's connection is closed at once, and
# each of the server's user's has its own thread and 2 s in all for its hello.


def _owner(r, shm) -> tuple[SharedPlane, float]:
    """The session's owner taking its region (the client's own handshake), and how long it took."""
    t = time.monotonic()
    plane = SharedPlane(shm, r.session_id, r.spec, 2, False, 5.0)
    return plane, time.monotonic() - t


def _step_and_close(client, r, plane: SharedPlane) -> None:
    """One step through the owner's plane, then the session closed."""
    client.call("Reset", pb.ResetRequest(session_id=r.session_id, base_seed=0))
    plane.send(np.zeros((2, 2), np.float32))
    assert plane.receive(5.0)["obs"].shape == (2, *r.spec.observation.box.shape)
    plane.close()
    client.call("CloseSession", pb.CloseSessionRequest(session_id=r.session_id))


def _connect(shm) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(socket_address(shm.socket_path))
    return s


def test_silent_connections_made_first_delay_the_owner_not_at_all(client):
    r, shm = _plane(client)
    silent = [_connect(shm) for _ in range(3)]
    time.sleep(0.2)  # (the plane has accepted them: the owner comes after)
    plane, took = _owner(r, shm)
    assert took < 1.0  # was 5 s a silent connection
    _step_and_close(client, r, plane)
    # Each silent one is closed at its hello's deadline (2 s after it connected), no region.
    t = time.monotonic()
    for s in silent:
        msg, fds, _, _ = socket.recv_fds(s, 1, 1)
        assert (msg, fds) == (b"", [])
        s.close()
    assert time.monotonic() - t < 3.0


def test_a_connection_sending_a_byte_now_and_then_delays_nobody_and_is_cut_off(client):
    r, shm = _plane(client)
    slow = _connect(shm)
    hello = r.session_id.encode() + b"\n"  # the right id even, a byte every 0.3 s
    sent, cut = [0], []

    def trickle():
        t0 = time.monotonic()
        for b in hello:
            try:
                slow.send(bytes([b]))
            except OSError:  # the plane closed it
                cut.append(time.monotonic() - t0)
                return
            sent[0] += 1
            time.sleep(0.3)

    th = threading.Thread(target=trickle)
    th.start()
    time.sleep(0.5)
    plane, took = _owner(r, shm)
    assert took < 1.0  # was: kept out until the plane gave up, 66 s
    _step_and_close(client, r, plane)
    th.join(timeout=15)
    # Cut off at 2 s in all (not 5 s a read, which a byte every 3 s never reached).
    assert cut and cut[0] < 3.5 and sent[0] < len(hello), (cut, sent)
    slow.close()


_INTRUDER = """
import json, socket, sys, time
address, hello = sys.argv[1], sys.argv[2].encode() + b"\\n"
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.settimeout(5)
s.connect("\\0" + address[1:])
t = time.monotonic()
try:
    s.sendall(hello)
    msg, fds, _, _ = socket.recv_fds(s, 1, 1)
    got = msg.decode("latin-1")
except OSError as e:
    fds, got = [], type(e).__name__
print(json.dumps({"fds": len(fds), "got": got, "s": time.monotonic() - t}))
"""


def _nobody_python() -> str | None:
    """A Python that uid 65534 can run (the intruder needs only the standard library)."""
    for exe in (sys.executable, os.path.realpath(sys.executable), "/usr/bin/python3"):
        try:
            subprocess.run([exe, "-I", "-c", "pass"], user=65534, group=65534, extra_groups=[], check=True, timeout=30)
            return exe
        except (OSError, subprocess.CalledProcessError):
            pass
    return None


@pytest.mark.skipif(os.geteuid() != 0, reason="runs a process of another user (uid 65534): needs root")
def test_another_user_is_refused_at_once_even_with_the_session_id(client):
    exe = _nobody_python()
    if exe is None:
        pytest.skip("no Python that uid 65534 can run")
    r, shm = _plane(client)
    out = subprocess.run(
        [exe, "-I", "-c", _INTRUDER, shm.socket_path, r.session_id],
        user=65534,
        group=65534,
        extra_groups=[],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    got = json.loads(out.stdout)
    # Closed at once (end of file, or a reset: it had sent bytes the plane never read).
    assert got["fds"] == 0 and got["got"] in ("", "ConnectionResetError", "BrokenPipeError") and got["s"] < 1.0, got
    plane, took = _owner(r, shm)
    assert took < 1.0
    _step_and_close(client, r, plane)


def test_an_auto_env_whose_plane_cannot_be_had_steps_over_grpc_with_a_warning(server, monkeypatch):
    # The region cannot be had (the socket is not there): "auto" falls back to gRPC, warning.
    monkeypatch.setattr(plane_module, "socket_address", lambda path: "\0osteodrill-no-such-plane")
    with pytest.warns(PlaneFallbackWarning, match="steps over gRPC"):
        env = osteodrill.OsteodrillVectorEnv("FeedControl", num_envs=2, server=server)
    try:
        assert {s.data_plane for s in env._backend.sessions} == {"grpc"}
        env.reset(seed=0)
        env.step(np.zeros((2, 2), np.float32))
    finally:
        env.close()
    # Asked for by name, it is an error (no warning), and the session is closed.
    c = osteodrill.Client(server.address, server=server)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ServerUnavailableError, match="shared-memory plane"):
            c.create_session("FeedControl", 1, data_plane="shared_memory")
    c.close()


def _lowest_free_fd(pid: int) -> int:
    used = {int(f) for f in os.listdir(f"/proc/{pid}/fd")}
    return next(i for i in range(len(used) + 1) if i not in used)


def test_a_server_that_cannot_open_a_plane_gives_auto_sessions_grpc_with_a_warning():
    with osteodrill.Server(threads=1) as srv:
        c = osteodrill.Client(srv.address, server=srv)
        c.server_info()  # (connected: the calls below need no new descriptor)
        soft, hard = resource.prlimit(srv.pid, resource.RLIMIT_NOFILE)
        # No descriptor left for the plane's socket or region: CreateSession cannot open it.
        resource.prlimit(srv.pid, resource.RLIMIT_NOFILE, (_lowest_free_fd(srv.pid), hard))
        try:
            with pytest.raises(OsteodrillError, match="shared memory: "):
                c.create_session("FeedControl", 2, data_plane="shared_memory")
            with pytest.warns(PlaneFallbackWarning, match="shared memory: "):
                s = c.create_session("FeedControl", 2)
            assert s.data_plane == "grpc"
            s.reset(seed=0)
            s.step(np.zeros((2, 2), np.float32))
            s.close()
        finally:
            resource.prlimit(srv.pid, resource.RLIMIT_NOFILE, (soft, hard))
        assert c.create_session("FeedControl", 2).data_plane == "shared_memory"
        c.close()


def test_a_session_closed_behind_the_plane_is_not_found(client):
    s = client.create_session("FeedControl", 1, data_plane="shared_memory")
    s.reset(seed=0)
    s.step(np.zeros((1, 2), np.float32))
    client.call("CloseSession", pb.CloseSessionRequest(session_id=s.id))
    with pytest.raises(SessionNotFoundError):
        s.step(np.zeros((1, 2), np.float32))


def test_a_dead_client_is_reaped_by_its_lease_and_a_dead_server_is_unavailable():
    with osteodrill.Server(extra_args=["--lease-s", "1"]) as srv:
        code = (
            "import osteodrill, os, numpy as np\n"
            f"c = osteodrill.Client({srv.address!r})\n"
            "s = c.create_session('FeedControl', 2, data_plane='shared_memory')\n"
            "s.reset(seed=0); s.step(np.zeros((2, 2), np.float32))\n"
            "print(s.id, flush=True); os._exit(0)\n"
        )
        sid = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60).stdout.split()[0]
        c = osteodrill.Client(srv.address)
        # (Asking about the session would renew its lease: wait it out first, then ask once.)
        time.sleep(3.0)
        with pytest.raises(SessionNotFoundError):
            c.call("GetSpec", pb.GetSpecRequest(session_id=sid))
        c.close()
    # A server that stops mid-session: the next step says so at once (not at its deadline).
    srv = osteodrill.Server()
    c = osteodrill.Client(srv.address, server=srv)
    s = c.create_session("FeedControl", 2)
    assert s.data_plane == "shared_memory"
    s.reset(seed=0)
    os.kill(srv.pid, signal.SIGKILL)
    t = time.monotonic()
    with pytest.raises(ServerUnavailableError):
        s.step(np.zeros((2, 2), np.float32))
    assert time.monotonic() - t < s.step_timeout_s
    srv.close()


def test_a_stopped_server_is_noticed_within_the_step_deadline_over_the_plane():
    with osteodrill.Server(threads=1) as srv:
        c = osteodrill.Client(srv.address, server=srv, step_timeout_s=1.0)
        s = c.create_session("FeedControl", 4)
        assert s.data_plane == "shared_memory"
        s.reset(seed=0)
        a = np.zeros((4, 2), dtype=np.float32)
        s.step(a)
        os.kill(srv.pid, signal.SIGSTOP)
        try:
            _wait_stopped(srv.pid)
            t0 = time.monotonic()
            with pytest.raises(ServerUnavailableError, match="within 1.0 s"):
                s.step(a)
            assert time.monotonic() - t0 < 3.0
        finally:
            os.kill(srv.pid, signal.SIGCONT)
        s.step(a)  # and goes on once the server does (over gRPC: the plane was given up)
        assert s.data_plane == "grpc"
        c.close()


def _wait_stopped(pid: int) -> None:
    """Until every thread of ``pid`` is stopped (a SIGSTOP reaches each as it next runs)."""
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        states = [open(f"/proc/{pid}/task/{t}/stat").read().rsplit(")", 1)[1].split()[0] for t in os.listdir(f"/proc/{pid}/task")]
        if all(st in "Tt" for st in states):
            return
        time.sleep(0.01)
    raise AssertionError(f"server {pid} did not stop")
