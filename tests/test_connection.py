"""One :class:`osteodrill.Connection` for every env class: each of its fields, given as
``connection=Connection(...)`` or as a keyword of its own, reaches the backend of
``OsteodrillEnv``, ``OsteodrillVectorEnv`` and the SB3 ``OsteodrillVecEnv`` alike; its values
are checked naming the field; it pickles as one unit."""

from __future__ import annotations

import copy
import dataclasses
import os
import pickle

import gymnasium
import numpy as np
import osteodrill
import pytest
from certs import make_cert
from osteodrill import Connection
from osteodrill.core.connection import FIELDS
from osteodrill.core.errors import ServerUnavailableError, UnauthenticatedError
from osteodrill.core.server import _Shared

ID = "osteodrill/FeedControl-v3"


def _sb3(**kw):
    pytest.importorskip("stable_baselines3")
    from osteodrill.envs.sb3 import OsteodrillVecEnv

    return OsteodrillVecEnv("FeedControl", num_envs=2, **kw)


#: Each env class, made the way users make it.
MAKERS = {
    "OsteodrillEnv": lambda **kw: gymnasium.make(ID, **kw),
    "OsteodrillVectorEnv": lambda **kw: gymnasium.make_vec(ID, num_envs=2, **kw),
    "OsteodrillVecEnv": _sb3,
}


def make(kind: str, form: str, **options):
    """An env of class ``kind`` with the connection ``options`` as keywords or as ``connection=``."""
    if form == "connection":
        return MAKERS[kind](connection=Connection(**options))
    return MAKERS[kind](**options)


def steps(env) -> None:
    """Resets and steps ``env`` once (a Gymnasium env, a vector env or an SB3 VecEnv)."""
    if isinstance(env, gymnasium.Env):
        env.reset(seed=0)
        env.step(env.action_space.sample())
    elif isinstance(env, gymnasium.vector.VectorEnv):
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    else:
        env.reset()
        env.step(np.zeros((env.num_envs, *env.action_space.shape), dtype=np.float32))


both = pytest.mark.parametrize("form", ["keywords", "connection"])
every_class = pytest.mark.parametrize("kind", list(MAKERS))


def test_the_options_tested_here_are_every_field():
    # A field added to Connection without a test here fails this first.
    assert set(FIELDS) == {
        "address",
        "server",
        "threads",
        "timeout_s",
        "step_timeout_s",
        "token",
        "tls",
        "data_plane",
        "resilient",
        "snapshot_every",
    }


def test_each_field_is_documented_once_and_the_envs_refer_to_it():
    doc = Connection.__doc__ or ""
    for name in FIELDS:
        assert doc.count(f"        {name}: ") == 1, name
    pytest.importorskip("stable_baselines3")
    from osteodrill.envs.sb3 import OsteodrillVecEnv

    for cls in (osteodrill.OsteodrillEnv, osteodrill.OsteodrillVectorEnv, OsteodrillVecEnv):
        assert "Connection" in (cls.__doc__ or ""), cls
        # The options are documented in Connection, not again in each class.
        assert "step_timeout_s: " not in (cls.__doc__ or "") and "data_plane: " not in (cls.__doc__ or ""), cls


@every_class
@both
def test_server_timeouts_and_data_plane_reach_the_backend(server, kind, form):
    env = make(kind, form, server=server, timeout_s=7.5, step_timeout_s=3.25, data_plane="grpc")
    try:
        u = env.unwrapped
        assert u.connection == Connection(server=server, timeout_s=7.5, step_timeout_s=3.25, data_plane="grpc")
        assert u._backend.client.address == server.address and u._backend.client.server is server
        assert u.session.client.timeout_s == 7.5
        assert u.session.step_timeout_s == 3.25
        assert u.session.data_plane == "grpc"
        steps(env)
    finally:
        env.close()
    # The default plane with this process's own server is shared memory; with its address, gRPC.
    env = make(kind, form, server=server)
    try:
        assert env.unwrapped.session.data_plane == "shared_memory"
    finally:
        env.close()
    env = make(kind, form, address=server.address, data_plane="auto")
    try:
        assert env.unwrapped._backend.client.address == server.address and env.unwrapped._backend.client.server is None
        assert env.unwrapped.session.data_plane == "grpc"
        steps(env)
    finally:
        env.close()


@every_class
@both
def test_threads_resilient_and_snapshot_every_reach_the_backend(kind, form):
    from osteodrill.envs.resilient import ResilientSession

    env = make(kind, form, threads=1, resilient=True, snapshot_every=7)
    try:
        u = env.unwrapped
        # The embedded server of one thread, shared by this process's envs asking for one.
        assert _Shared.servers[1][0].address == u._backend.client.address
        assert isinstance(u.session, ResilientSession) and u.session.snapshot_every == 7
        steps(env)
    finally:
        env.close()
    assert 1 not in _Shared.servers  # given back


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A server as a lab runs one: a bearer token and TLS. Yields (server, token, root PEM, its path)."""
    pytest.importorskip("cryptography")
    d = tmp_path_factory.mktemp("lab")
    token = "lab-" + os.urandom(12).hex()
    (d / "tokens").write_text(token + "\n")
    root = make_cert(d)
    args = ["--auth-token-file", str(d / "tokens"), "--tls-cert", str(d / "cert.pem"), "--tls-key", str(d / "key.pem")]
    with osteodrill.Server(threads=1, extra_args=args, tls_root=root) as server:
        yield server, token, root, str(d / "cert.pem")


@every_class
@both
def test_a_token_and_tls_server_refuses_an_env_without_them_and_takes_one_with_them(lab, kind, form, monkeypatch):
    server, token, root, root_path = lab
    monkeypatch.delenv("OSTEODRILL_TOKEN", raising=False)
    with pytest.raises(UnauthenticatedError):
        make(kind, form, address=server.address, tls=root)
    with pytest.raises(UnauthenticatedError):
        make(kind, form, address=server.address, tls=root, token="mallory-0123456789abcdef")
    # Plaintext against a TLS server does not get through.
    with pytest.raises(ServerUnavailableError):
        make(kind, form, address=server.address, token=token, timeout_s=3)
    for tls in (root, root_path):  # the PEM bytes, or its path
        env = make(kind, form, address=server.address, token=token, tls=tls)
        try:
            steps(env)
        finally:
            env.close()
    # This process's own server given as server=: the token and the roots go with it too.
    env = make(kind, form, server=server, token=token, tls=root)
    try:
        steps(env)
    finally:
        env.close()


@every_class
def test_connection_and_its_fields_as_keywords_together_are_a_typeerror(kind):
    with pytest.raises(TypeError, match=r"got connection= and address=, timeout_s=: give the connection either"):
        MAKERS[kind](connection=Connection(), address="127.0.0.1:1", timeout_s=2)
    with pytest.raises(TypeError, match=r"connection= expected an osteodrill.Connection"):
        MAKERS[kind](connection={"address": "127.0.0.1:1"})


@pytest.mark.parametrize(
    ("field", "value", "error", "match"),
    [
        ("address", "", TypeError, r"Connection\.address: expected 'host:port'"),
        ("address", 50051, TypeError, r"Connection\.address"),
        ("server", "127.0.0.1:50051", TypeError, r"Connection\.server: expected an osteodrill\.Server"),
        ("threads", 0, ValueError, r"Connection\.threads = 0: must be at least 1"),
        ("threads", 1.5, TypeError, r"Connection\.threads: expected an int"),
        ("timeout_s", 0, ValueError, r"Connection\.timeout_s = 0: must be a positive, finite number of seconds"),
        ("timeout_s", float("inf"), ValueError, r"Connection\.timeout_s"),
        ("timeout_s", "30", TypeError, r"Connection\.timeout_s: expected a number of seconds"),
        ("step_timeout_s", -1.0, ValueError, r"Connection\.step_timeout_s = -1\.0"),
        ("token", "", TypeError, r"Connection\.token"),
        ("token", "abc\n", TypeError, r"Connection\.token: expected a non-empty str without whitespace"),
        ("tls", 3, TypeError, r"Connection\.tls: expected True, a PEM file's path, PEM bytes, or None"),
        ("data_plane", "shm", ValueError, r"Connection\.data_plane = 'shm': must be one of \['auto', 'grpc', 'shared_memory'\]"),
        ("resilient", "yes", TypeError, r"Connection\.resilient: expected a bool"),
        ("snapshot_every", 0, ValueError, r"Connection\.snapshot_every = 0: must be at least 1"),
        ("snapshot_every", 2.0, TypeError, r"Connection\.snapshot_every: expected an int"),
    ],
)
def test_bad_values_are_refused_naming_the_field(field, value, error, match):
    with pytest.raises(error, match=match):
        Connection(**{field: value})
    # The same check for the keyword of an env, before any server is asked.
    with pytest.raises(error, match=match):
        osteodrill.OsteodrillEnv(**{field: value})


def test_resilient_is_not_with_server(server):
    with pytest.raises(ValueError, match=r"Connection\.resilient = True .* give resilient or server, not both"):
        Connection(server=server, resilient=True)


def test_a_connection_pickles_as_one_unit_and_copies_as_itself(server):
    lab = Connection(
        address="127.0.0.1:1",
        threads=3,
        timeout_s=4,
        step_timeout_s=2.5,
        token="t0ken",
        tls=b"-----BEGIN CERTIFICATE-----",
        data_plane="grpc",
        resilient=True,
        snapshot_every=5,
    )
    assert pickle.loads(pickle.dumps(lab)) == lab
    assert "t0ken" not in repr(lab)  # the token stays out of logs
    # The server is a process of this one: an unpickled Connection has none (the embedded one).
    own = Connection(server=server, timeout_s=9.0)
    assert pickle.loads(pickle.dumps(own)) == own.replace(server=None)
    # gymnasium.make deep-copies its keywords: the copy keeps the server.
    assert copy.deepcopy(own) is own and copy.copy(own) is own
    with pytest.raises(dataclasses.FrozenInstanceError):
        own.timeout_s = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("kind", ["OsteodrillEnv", "OsteodrillVectorEnv"])
def test_an_env_s_connection_round_trips_through_pickle(server, kind):
    env = make(kind, "keywords", server=server, timeout_s=9.0, step_timeout_s=4.0, data_plane="grpc")
    try:
        u = env.unwrapped
        assert pickle.loads(pickle.dumps(u.connection)) == u.connection.replace(server=None)
        steps(env)
        # The pickled env carries its Connection (without server or token) and is made again
        # from it on this process's embedded server.
        again = pickle.loads(pickle.dumps(u))
        try:
            assert again.connection == Connection(timeout_s=9.0, step_timeout_s=4.0, data_plane="grpc")
            assert again.session.step_timeout_s == 4.0 and again.session.data_plane == "grpc"
        finally:
            again.close()
    finally:
        env.close()
