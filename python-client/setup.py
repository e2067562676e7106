"""Only for the platform wheel: the metadata is in pyproject.toml.

A wheel built by ``scripts/wheel.sh`` carries the ``osteodrill-server`` binary in
``osteodrill/bin/``: it is tagged for this platform (``py3-none-linux_x86_64``), not as pure
Python, so that pip installs it only where the binary runs. Without the binary (a source
install, an editable install) the wheel is pure as before.
"""

import pathlib

from setuptools import setup
from setuptools.command.bdist_wheel import bdist_wheel

BINARY = pathlib.Path(__file__).parent / "osteodrill" / "bin" / "osteodrill-server"


class PlatformWheel(bdist_wheel):
    def finalize_options(self):
        super().finalize_options()
        if BINARY.exists():
            self.root_is_pure = False

    def get_tag(self):
        python, abi, platform = super().get_tag()
        # The binary does not depend on the Python version or ABI, only on the platform.
        return ("py3", "none", platform) if BINARY.exists() else (python, abi, platform)


setup(cmdclass={"bdist_wheel": PlatformWheel})
