"""The embedded server's transports: TCP loopback (the default, the faster as measured) or a
Unix-domain socket; the same service, the same bits, on either."""

from __future__ import annotations

import os
import signal
import stat

import gymnasium
import numpy as np
import osteodrill
import pytest
from osteodrill.core.errors import UnauthenticatedError


def trajectory(server, steps: int = 30) -> bytes:
    env = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=3, server=server)
    obs, _ = env.reset(seed=4)
    out = [obs.tobytes()]
    for t in range(steps):
        obs, reward, *_ = env.step(np.full((3, 2), -0.3 + 0.01 * t, dtype=np.float32))
        out += [obs.tobytes(), reward.tobytes()]
    env.close()
    return b"".join(out)


def test_the_embedded_server_defaults_to_the_faster_transport():
    with osteodrill.Server(threads=1) as server:
        assert server.transport == osteodrill.core.server.DEFAULT_TRANSPORT == "tcp"
        host, port = server.address.rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0 and server.socket_path is None


def test_a_socket_server_is_private_removed_on_close_and_steps_as_tcp_does():
    server = osteodrill.Server(threads=1, transport="uds")
    assert server.transport == "uds"
    path = server.socket_path
    assert server.address == f"unix:{path}"
    assert stat.S_ISSOCK(os.stat(path).st_mode)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert stat.S_IMODE(os.stat(os.path.dirname(path)).st_mode) == 0o700
    over_socket = trajectory(server)
    server.close()
    assert not os.path.exists(path) and not os.path.exists(os.path.dirname(path))
    # TCP on request, on loopback; the same bits.
    with osteodrill.Server(threads=2, transport="tcp") as tcp:
        assert tcp.transport == "tcp" and tcp.socket_path is None
        host, port = tcp.address.rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        assert trajectory(tcp) == over_socket


def test_envs_without_a_server_use_the_shared_one_on_the_default_transport(one_shared_server):
    env = gymnasium.make("osteodrill/FeedControl-v3")
    assert one_shared_server().transport == osteodrill.core.server.DEFAULT_TRANSPORT
    assert env.unwrapped.server_address == one_shared_server().address
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()


def test_a_killed_server_leaves_no_socket_behind():
    server = osteodrill.Server(threads=1, transport="uds")
    os.kill(server.pid, signal.SIGKILL)
    server._proc.wait(timeout=10)
    assert os.path.exists(server.socket_path)  # nobody removed it yet
    server.close()
    assert not os.path.exists(os.path.dirname(server.socket_path))


def test_tokens_are_required_over_the_socket(tmp_path):
    token = "socket-" + os.urandom(12).hex()
    (tmp_path / "tokens").write_text(token + "\n")
    with osteodrill.Server(threads=1, extra_args=["--auth-token-file", str(tmp_path / "tokens")], transport="uds") as server:
        with pytest.raises(UnauthenticatedError):
            osteodrill.Client(server.address).server_info()
        c = osteodrill.Client(server.address, token=token)
        assert c.server_info().protocol_version == osteodrill.PROTOCOL_VERSION
        c.close()


def test_network_flags_mean_tcp_and_bad_transports_are_refused(tmp_path):
    with pytest.raises(ValueError, match="transport"):
        osteodrill.Server(transport="quic")
    with pytest.raises(ValueError, match="--tls-cert"):
        osteodrill.Server(transport="uds", extra_args=["--tls-cert", "c.pem", "--tls-key", "k.pem"])
    with osteodrill.Server(threads=1, extra_args=["--addr", "127.0.0.1:0"]) as server:
        assert server.transport == "tcp" and server.address.startswith("127.0.0.1:")
