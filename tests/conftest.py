"""End-to-end fixtures: a real osteodrill server, a real Python client."""

import os

# Ray (tests/test_cluster.py, the RLlib tests) keeps every node on 127.0.0.1, asks for no
# token and reports no usage (../shared/design/TOOLCHAIN.md). Ray reads the first at import,
# so it is set here, before any test module imports Ray.
for _key in ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "RAY_AUTH_MODE", "RAY_USAGE_STATS_ENABLED"):
    os.environ.setdefault(_key, {"RAY_AUTH_MODE": "disabled"}.get(_key, "0"))

import osteodrill  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def server():
    try:
        osteodrill.find_server_binary()
    except FileNotFoundError as e:
        pytest.exit(str(e), returncode=2)
    with osteodrill.Server(threads=2) as s:
        yield s


@pytest.fixture
def client(server):
    c = osteodrill.Client(server.address, server=server)
    yield c
    c.close()


@pytest.fixture
def one_shared_server():
    """Asserts, around a test, that the envs it made without ``server=`` shared one embedded
    server: at most one more server process than before, and none left once they are closed."""
    from osteodrill.core.server import server_processes, shared_servers

    assert shared_servers() == [], "an earlier test left a shared server running"
    before = server_processes()
    seen = []

    def check():
        now = shared_servers()
        assert len(now) <= 1 and server_processes() <= before + 1, f"{len(now)} shared servers, {server_processes() - before} new processes"
        seen.extend(now)
        return now[0] if now else None

    yield check
    check()
    import gc

    gc.collect()  # envs that a library built and dropped unclosed give their use back here
    assert shared_servers() == [] and not any(s.alive() for s in seen), "the shared server outlived its envs"
