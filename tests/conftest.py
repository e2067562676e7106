"""End-to-end fixtures: a real osteodrill server, a real Python client."""

import pytest

import osteodrill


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
