"""Only for the platform wheel and the sdist's server build: the metadata is in pyproject.toml.

A wheel built by ``scripts/wheel.sh`` carries the ``osteodrill-server`` binary in
``osteodrill/bin/``. It is tagged for a platform, not as pure Python, so that pip installs it
only where the binary runs: ``OSTEODRILL_WHEEL_PLATFORM`` names the tag (wheel.sh sets the
manylinux tag its zig-linked binary meets, which ``scripts/release_check.py`` proves with
auditwheel); without it the tag is this machine's (``linux_x86_64``).

The sdist carries the Rust workspace in ``rust/`` (wheel.sh stages it; a checkout has none).
Built from it (``pip install osteodrill-X.tar.gz``), ``build_py`` runs
``cargo build --release`` and puts the binary where the wheel has it. Without cargo the
build stops with one line saying so. Without the binary and without ``rust/`` (an editable
install from the checkout, which finds ``target/release``) the wheel is pure as before.
"""

import os
import pathlib
import shutil
import subprocess
import sys

from setuptools import Distribution, setup
from setuptools.command.bdist_wheel import bdist_wheel
from setuptools.command.build_py import build_py

HERE = pathlib.Path(__file__).resolve().parent
BINARY_NAME = "osteodrill-server"
# The Cargo package whose binary that is (the server's library crate is osteodrill-server).
CARGO_PACKAGE = "osteodrill-cli"
BINARY = HERE / "osteodrill" / "bin" / BINARY_NAME
RUST = HERE / "rust"
NO_CARGO = (
    "osteodrill: building the server from this source distribution needs Rust's cargo on PATH "
    "(https://rustup.rs); or install a wheel: pip install --only-binary osteodrill osteodrill"
)


def builds_server() -> bool:
    return not BINARY.exists() and (RUST / "Cargo.toml").exists()


def has_binary() -> bool:
    return BINARY.exists() or builds_server()


def build_server(dest: pathlib.Path) -> None:
    cargo = shutil.which("cargo")
    if cargo is None:
        sys.exit(NO_CARGO)
    env = dict(os.environ)
    env.setdefault("CARGO_TARGET_DIR", str(HERE / "build" / "cargo"))
    subprocess.run(
        [cargo, "build", "--release", "--locked", "--manifest-path", str(RUST / "Cargo.toml"), "-p", CARGO_PACKAGE],
        check=True,
        env=env,
    )
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(pathlib.Path(env["CARGO_TARGET_DIR"]) / "release" / BINARY_NAME, dest)


class BuildPy(build_py):
    def run(self):
        super().run()
        if builds_server():
            build_server(pathlib.Path(self.build_lib) / "osteodrill" / "bin" / BINARY_NAME)


class BinaryDistribution(Distribution):
    # The binary is not an extension module, but it makes the wheel a platform wheel: its
    # files go to platlib (auditwheel refuses a binary in purelib) and the root is not pure.
    def has_ext_modules(self):
        return has_binary()


class PlatformWheel(bdist_wheel):
    def get_tag(self):
        python, abi, platform = super().get_tag()
        if not has_binary():
            return python, abi, platform
        # The binary does not depend on the Python version or ABI, only on the platform.
        return "py3", "none", os.environ.get("OSTEODRILL_WHEEL_PLATFORM", platform)


setup(distclass=BinaryDistribution, cmdclass={"build_py": BuildPy, "bdist_wheel": PlatformWheel})
