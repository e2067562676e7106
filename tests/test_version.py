"""One version number: the Python package's (pyproject.toml), the Cargo workspace's, and the
one the server binary reports."""

import pathlib
import tomllib

import osteodrill

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_package_cargo_and_server_report_one_version(client):
    pyproject = tomllib.loads((ROOT / "python-client" / "pyproject.toml").read_text())["project"]["version"]
    cargo = tomllib.loads((ROOT / "Cargo.toml").read_text())["workspace"]["package"]["version"]
    assert pyproject == cargo == osteodrill.__version__
    assert client.server_info().server_version == osteodrill.__version__
