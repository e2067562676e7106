"""osteodrill: Gymnasium environments of orthopaedic bone drilling.

```python
import gymnasium, osteodrill

env = gymnasium.make("osteodrill/FeedControl-v3")  # the process's server, started on first use
envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=1024)

with osteodrill.Server(threads=2) as server:  # one server, shared
    a = gymnasium.make("osteodrill/Breakthrough-v5", server=server)

client = osteodrill.connect("127.0.0.1:50051")  # a running server

result = osteodrill.evaluate(policy, task="FeedControl", seeds=range(100))  # seeded evaluation
```

The package's floors, each importing only those below it: :mod:`osteodrill.core` (errors, the
server process, the wire client) → :mod:`osteodrill.envs` (Gymnasium, SB3) →
:mod:`osteodrill.eval` (evaluation, detectors, datasets, validation) → :mod:`osteodrill.cluster`
(Ray) → :mod:`osteodrill.train` (SB3, supervised, RLlib) → :mod:`osteodrill.cli`.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.metadata
import importlib.util
import sys
import warnings

import gymnasium

from . import cluster as cluster  # plugs the Ray node servers and runner in (no Ray import)
from .core.client import Client
from .core.connection import Connection
from .core.errors import (
    FailedPreconditionError,
    InvalidArgumentError,
    OsteodrillError,
    ResourceExhaustedError,
    ServerNotFoundError,
    ServerUnavailableError,
    SessionClosedError,
    SessionNotFoundError,
    UnauthenticatedError,
    VersionMismatchError,
)
from .core.results import StepResult
from .core.server import Server, find_server_binary, grpc_channel
from .core.session import PROTOCOL_VERSION, Session
from .envs import TASK_VERSIONS, OsteodrillEnv, OsteodrillVectorEnv
from .envs import env_id as _env_id
from .envs.gym import RUNNABLE_VERSIONS as _RUNNABLE_VERSIONS
from .eval.evaluation import Evaluation, evaluate

try:
    # One version for the package and the server it ships: pyproject.toml's, which a test
    # checks against the Cargo workspace's and the server's GetServerInfo.
    __version__ = importlib.metadata.version("osteodrill")
except importlib.metadata.PackageNotFoundError:  # imported from a source tree, not installed
    __version__ = "0+unknown"

__all__ = [
    "PROTOCOL_VERSION",
    "TASK_VERSIONS",
    "Client",
    "Connection",
    "Session",
    "StepResult",
    "OsteodrillEnv",
    "OsteodrillVectorEnv",
    "Server",
    "grpc_channel",
    "evaluate",
    "Evaluation",
    "find_server_binary",
    "connect",
    "OsteodrillError",
    "InvalidArgumentError",
    "SessionNotFoundError",
    "ResourceExhaustedError",
    "FailedPreconditionError",
    "VersionMismatchError",
    "ServerUnavailableError",
    "ServerNotFoundError",
    "SessionClosedError",
    "UnauthenticatedError",
]


def connect(address: str, timeout_s: float = 30.0, token: str | None = None, tls=None) -> Client:
    """A client of the osteodrill server running at ``address`` (``host:port`` or ``unix:PATH``); ``token`` and
    ``tls`` as :class:`Client`'s."""
    return Client(address, timeout_s=timeout_s, token=token, tls=tls)


#: Steps to truncation at the defaults (30 s and 60 s at 10 ms); the server enforces them.
_MAX_STEPS = {"FeedControl": 3000, "Breakthrough": 6000}

# Every runnable version side by side (docs/reference/versions.md); a retired one (not
# registered, below a registered one) raises Gymnasium's DeprecatedEnv.
for _task, _name in (("FeedControl", "feed_control"), ("Breakthrough", "breakthrough")):
    for _version in _RUNNABLE_VERSIONS[_task]:
        _id = _env_id(_task, _version)
        if _id not in gymnasium.registry:
            gymnasium.register(
                id=_id,
                entry_point=f"osteodrill.envs.gym:make_{_name}",
                vector_entry_point=f"osteodrill.envs.gym:make_{_name}_vec",
                max_episode_steps=_MAX_STEPS[_task],
                kwargs={"version": _version},
            )


#: The modules that were flat in ``osteodrill/`` before the layers, and where they are now:
#: ``import osteodrill.server`` and ``from osteodrill import training`` give the moved module
#: itself (the same object: its private names and monkeypatching work as before), with one
#: ``DeprecationWarning`` per name and process saying where it lives now.
MOVED = {
    "errors": "core.errors",
    "progress": "core.progress",
    "server": "core.server",
    "client": "core.client",
    "pipeline": "envs.pipeline",
    "render": "envs.render",
    "sb3": "envs.sb3",
    "evaluation": "eval.evaluation",
    "baselines": "eval.baselines",
    "detectors": "eval.detectors",
    "datasets": "eval.datasets",
    "validation": "eval.validation",
    "training": "train.sb3",
    "supervised": "train.supervised",
    "rllib": "train.rllib",
}

_warned: set[str] = set()


def _warn_moved(name: str) -> None:
    """Warns once per process that ``osteodrill.<name>`` moved, at the line that imported it."""
    if name in _warned:
        return
    _warned.add(name)
    # The line to blame is the first frame outside this file and the import machinery (the
    # ``import`` statement, ``from osteodrill import ...`` or ``importlib.import_module``):
    # attributed there, the default filters show it when that is ``__main__``, as for any
    # deprecation the user's own code triggers.
    frame = sys._getframe(1)
    while frame.f_back is not None and (
        frame.f_code.co_filename in (__file__, importlib.__file__) or frame.f_code.co_filename.startswith("<frozen importlib")
    ):
        frame = frame.f_back
    new = f"{__name__}.{MOVED[name]}"
    warnings.warn_explicit(
        f"{__name__}.{name} moved to {new}; import it from there",
        DeprecationWarning,
        frame.f_code.co_filename,
        frame.f_lineno,
        module=frame.f_globals.get("__name__", "<unknown>"),
        registry=frame.f_globals.setdefault("__warningregistry__", {}),
    )


class _MovedModule(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``osteodrill.<old name>`` and loads it as the module it moved to."""

    def find_spec(self, fullname, path, target=None):
        package, _, name = fullname.rpartition(".")
        if package != __name__ or name not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        name = spec.name.rpartition(".")[2]
        _warn_moved(name)
        module = importlib.import_module(f"{__name__}.{MOVED[name]}")
        spec.loader_state = module.__spec__  # the import system sets the old name's spec on it next
        return module

    def exec_module(self, module):
        # Already executed, under its own name; its own spec back, so that its relative imports
        # and importlib.reload see the module it is, not the old name.
        module.__spec__ = module.__spec__.loader_state


if not any(isinstance(f, _MovedModule) for f in sys.meta_path):
    sys.meta_path.append(_MovedModule())


def __getattr__(name: str):
    # ``osteodrill.client`` without importing it first, as when it was a flat module.
    if name in MOVED:
        _warn_moved(name)
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
