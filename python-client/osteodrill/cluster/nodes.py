"""osteodrill on a Ray cluster: one server per node, shared by every worker on that node.

An environment made inside a Ray worker (an RLlib env runner, a Ray task or actor) without
``server=`` or ``address=`` connects to its node's server: a Ray actor named
``osteodrill-server:<job id>:<node id>`` (namespace ``osteodrill``), pinned to the node (``NodeAffinitySchedulingStrategy``,
``soft=False``), holding no CPU, that runs one ``osteodrill-server serve`` on the node's
loopback with as many simulation threads as the node offers Ray CPUs. The first worker of a
job on a node starts it (``get_if_exists``: workers racing to start it get the same one);
the others find it. An explicit ``address=`` or ``server=`` still wins.

Lifetime: the job's servers end with the job. The actor is detached (so that it does not
die with the worker that happened to start it while other workers still step on it) and
watches its job in Ray's job table: once the job is over (its driver ended), it stops its
server and ends itself, within ``JOB_POLL_S``. The server also ends with the actor's process
however that ends (``--stop-on-stdin-eof``: even when Ray SIGKILLs it). The driver functions
here (:func:`start_node_servers`, ``evaluate(..., ray=True)``, ``train --backend rllib``) start
one on every alive node first; a node that joins later gets one from its first worker.

The binary on each node: the installed wheel carries it (``osteodrill/bin``), or
``$OSTEODRILL_SERVER`` names it (pass it to every worker with a runtime env:
``ray.init(runtime_env={"env_vars": {"OSTEODRILL_SERVER": "/opt/osteodrill-server"}})``, or
``{"pip": ["osteodrill-0.6.0-….whl"]}`` to install the wheel on every node).

Requires the ``ray`` extra (``pip install 'osteodrill[ray]'``).
"""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import socket
import sys
import threading
import time
from typing import Any

from ..core.errors import ServerUnavailableError
from ..core.server import Server, register_server_provider
from ..eval.evaluation import episodes, register_remote_runner

NAME_PREFIX = "osteodrill-server"
#: The Ray namespace of the node servers (a detached actor needs a named one).
NAMESPACE = "osteodrill"
#: How long a worker waits for its node's server to answer, s (a first start on a busy node
#: includes spawning the actor's process).
STARTUP_TIMEOUT_S = 120.0


def _ray():
    """The Ray module if Ray itself is imported in this process, else None. A folder named
    ``ray`` in the working directory (Ray's session folder in the temp directory, say) imports
    as a namespace package, which has no ``__file__``: that is not Ray."""
    ray = sys.modules.get("ray")
    return ray if ray is not None and getattr(ray, "__file__", None) is not None else None


def _import_ray():
    """``import ray``, refusing the namespace package a ``ray`` folder on the path makes when
    Ray is not installed (as the ImportError Ray's absence would give)."""
    import ray

    if getattr(ray, "__file__", None) is None:
        raise ModuleNotFoundError(
            f"No module named 'ray' (a folder named ray in {list(getattr(ray, '__path__', []))} is not Ray)", name="ray"
        )
    return ray


def in_ray_worker() -> bool:
    """Whether this process is a Ray worker (a task's or an actor's), not the driver. Ray is
    not imported to answer: a process that never imported it is not one."""
    ray = _ray()
    if ray is None or not ray.is_initialized():
        return False
    from ray._private.worker import WORKER_MODE, global_worker

    return global_worker.mode == WORKER_MODE


def worker_node_server() -> NodeServerRef | None:
    """In a Ray worker, its node's server (the provider :func:`server_or_shared` asks first);
    elsewhere None."""
    return node_server() if in_ray_worker() else None


def init(address: str | None = None, **kwargs) -> bool:
    """``ray.init`` unless Ray is initialised already: ``address`` (``"auto"``, ``host:port``,
    ``ray://…``) or ``$RAY_ADDRESS``; else (or ``"local"``) a new local instance (``"auto"``
    joins the cluster running on this machine). A machine-local Ray stays on loopback:
    a new local instance is pinned to 127.0.0.1, and a driver joining a cluster at a loopback
    address (``ray start --head --node-ip-address 127.0.0.2`` …) takes that address as its
    node's. True if this call initialised Ray (the caller may then ``ray.shutdown()``)."""
    address = address or os.environ.get("RAY_ADDRESS")
    on_loopback = address in (None, "local") or _loopback(address)
    if on_loopback:
        # Ray resolves 127.0.0.1 (and "this node") to the interface's address unless told it
        # runs on one machine; the processes it starts read the variable, this one the constant.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray = _import_ray()

    if ray.is_initialized():
        return False
    if on_loopback:
        from ray._private import ray_constants

        ray_constants.ENABLE_RAY_CLUSTER = os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] != "0"
    if address in (None, "local"):
        kwargs.setdefault("_node_ip_address", "127.0.0.1")
        kwargs.setdefault("include_dashboard", False)
    else:
        _check_reachable(address)
        if on_loopback:
            kwargs.setdefault("_node_ip_address", _host(address))
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no report leaves the machine
    ray.init(address="local" if address is None else address, **kwargs)
    return True


#: How long :func:`init` waits for a cluster's address to accept a connection, s.
CONNECT_TIMEOUT_S = 5.0


def _check_reachable(address: str) -> None:
    """A ``host:port`` nothing listens on is one clear error at once (``ray.init`` would retry
    it for minutes); ``auto`` and ``ray://`` addresses are Ray's to resolve."""
    if address == "auto" or "://" in address or ":" not in address:
        return
    host, port = _host(address), address.rsplit(":", 1)[1]
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except (OSError, ValueError) as e:
        raise ServerUnavailableError(
            f"no Ray cluster at {address} ({e}): start one with `ray start --head`, or check --ray / $RAY_ADDRESS"
        ) from None


def _host(address: str) -> str:
    return address.split("://")[-1].rsplit(":", 1)[0]


def _loopback(address: str) -> bool:
    host = _host(address)
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


#: How often a node's server actor looks whether its job has ended, s.
JOB_POLL_S = 2.0


class NodeServer:
    """A Ray actor owning one node's ``osteodrill-server`` for one job (restarted if it died;
    stopped, with the actor, once the job has ended)."""

    def __init__(self, threads: int | None, job_id: str, extra_args: tuple[str, ...] = ()):
        self._threads, self._extra_args = threads, tuple(extra_args)
        self._server = self._start()
        threading.Thread(target=self._end_with_job, args=(job_id,), daemon=True, name="osteodrill-job-watch").start()

    def _start(self) -> Server:
        # TCP: a node's workers reach it by address, and a worker in a container of its own
        # (a runtime env's image) does not share this actor's temporary directory.
        return Server(threads=self._threads, extra_args=self._extra_args, transport="tcp")

    def _end_with_job(self, job_id: str) -> None:
        ray = _import_ray()
        from ray._private import state  # the job table; Ray's public job API needs the dashboard

        while True:
            time.sleep(JOB_POLL_S)
            try:
                over = any(j["JobID"] == job_id and j["IsDead"] for j in state.jobs())
            except Exception:  # the GCS briefly unreachable: look again
                continue
            if over:
                self._server.close()
                ray.kill(ray.get_runtime_context().current_actor, no_restart=True)
                os._exit(0)  # in case the kill did not take

    def info(self) -> dict[str, Any]:
        """Address, pid, node and thread count of the node's server, and the pid of this actor
        (the server's parent)."""
        ray = _import_ray()

        if not self._server.alive():
            self._server = self._start()
        return {
            "address": self._server.address,
            "pid": self._server.pid,
            "node_id": ray.get_runtime_context().get_node_id(),
            "threads": self._threads,
            "actor_pid": os.getpid(),
        }


_lock = threading.Lock()
_handles: dict[str, Any] = {}  # actor name -> handle: this process's, kept alive while it runs
_actor_class = None


def _actor_name(node_id: str) -> str:
    ray = _import_ray()

    return f"{NAME_PREFIX}:{ray.get_runtime_context().get_job_id()}:{node_id}"


def _node_cpus(node_id: str) -> int | None:
    ray = _import_ray()

    for node in ray.nodes():
        if node["NodeID"] == node_id:
            return max(1, int(node.get("Resources", {}).get("CPU", 1)))
    return None


def _handle(node_id: str, fresh: bool = False):
    """The node's server actor: this process's handle, or found or started by name."""
    ray = _import_ray()
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    global _actor_class
    name = _actor_name(node_id)
    with _lock:
        if fresh:
            _handles.pop(name, None)
        if name not in _handles:
            if _actor_class is None:
                _actor_class = ray.remote(num_cpus=0, max_restarts=0)(NodeServer)
            _handles[name] = _actor_class.options(
                name=name,
                namespace=NAMESPACE,
                get_if_exists=True,
                lifetime="detached",
                scheduling_strategy=NodeAffinitySchedulingStrategy(node_id, soft=False),
            ).remote(_node_cpus(node_id), ray.get_runtime_context().get_job_id())
        return _handles[name]


def _info(node_id: str, timeout_s: float) -> dict[str, Any]:
    ray = _import_ray()

    try:
        return ray.get(_handle(node_id).info.remote(), timeout=timeout_s)
    except ray.exceptions.RayActorError:
        # Its process died (killed, out of memory): start the node's again.
        try:
            return ray.get(_handle(node_id, fresh=True).info.remote(), timeout=timeout_s)
        except ray.exceptions.RayError as e:
            raise ServerUnavailableError(f"the osteodrill server of Ray node {node_id[:12]} did not start: {e}") from e
    except ray.exceptions.GetTimeoutError as e:
        raise ServerUnavailableError(f"the osteodrill server of Ray node {node_id[:12]} did not answer in {timeout_s:g} s") from e


@dataclasses.dataclass(frozen=True)
class NodeServerRef:
    """A node's server as the library holds a :class:`~osteodrill.Server` (``server_or_shared``
    yields it in a Ray worker): its address and pid; its process belongs to the node's actor,
    which restarts it if it dies."""

    address: str
    pid: int

    def alive(self) -> bool:
        return True

    def stderr_tail(self, lines: int = 20) -> str:
        return ""


def node_server(timeout_s: float = STARTUP_TIMEOUT_S) -> NodeServerRef:
    """The server of the node this process runs on (found or started)."""
    ray = _import_ray()

    info = _info(ray.get_runtime_context().get_node_id(), timeout_s)
    return NodeServerRef(info["address"], info["pid"])


def node_server_address(timeout_s: float = STARTUP_TIMEOUT_S) -> str:
    """``host:port`` of the server of the node this process runs on (found or started)."""
    return node_server(timeout_s).address


def start_node_servers(timeout_s: float = STARTUP_TIMEOUT_S) -> list[dict[str, Any]]:
    """Starts (or finds) this job's server on every alive node, so that none starts while
    workers wait for it; returns each one's ``info``."""
    ray = _import_ray()

    nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
    refs = [_handle(node_id).info.remote() for node_id in nodes]
    return ray.get(refs, timeout=timeout_s)


def node_servers(timeout_s: float = 30.0) -> list[dict[str, Any]]:
    """The servers this job runs now, one entry per alive node that has one (diagnostics)."""
    ray = _import_ray()

    found = []
    for node in ray.nodes():
        if not node.get("Alive"):
            continue
        try:
            handle = ray.get_actor(_actor_name(node["NodeID"]), namespace=NAMESPACE)
        except ValueError:
            continue
        found.append(ray.get(handle.info.remote(), timeout=timeout_s))
    return found


def shippable(policy):
    """What of ``policy`` is pickled to the workers: an SB3 model's torch policy (its
    ``predict`` is what the model's calls; the model itself holds its training env and a
    channel), else the policy itself."""
    inner = getattr(policy, "policy", None)
    if hasattr(policy, "predict") and hasattr(inner, "predict"):
        return inner
    return policy


def _shard(pickled_policy: bytes, job, seeds: list[int]) -> list[dict[str, Any]]:
    """A Ray task: ``seeds`` of ``job`` on this node's server, with a fresh copy of the policy
    (unpickled here: an object Ray hands over shares read-only arrays with the object store,
    and a policy with per-env state writes to its own)."""
    import cloudpickle

    return episodes(dataclasses.replace(job, policy=cloudpickle.loads(pickled_policy)), seeds)


#: Each shard is retried this often on a failure of its worker or node, or of its node's server.
SHARD_RETRIES = 5


def run(jobs: list, on_episodes=None, address: str | None = None, shard_size: int | None = None) -> list[list[dict[str, Any]]]:
    """The records of every :class:`~osteodrill.eval.evaluation.Job`, sharded over the cluster:
    slices of ``shard_size`` seeds (default: the job's ``num_envs``, one batch each) as Ray
    tasks spread over the nodes, each stepping a batch of the job's ``num_envs`` on its node's
    server; merged in seed order. Every record depends on its seed and the policy alone, so
    the merged records equal a local run's bit for bit, whatever the nodes, workers and the
    order shards finish in; a shard whose worker or node dies is run again elsewhere."""
    import cloudpickle

    ray = _import_ray()

    init(address)
    start_node_servers()
    task = ray.remote(num_cpus=1, max_retries=SHARD_RETRIES, retry_exceptions=[ServerUnavailableError], scheduling_strategy="SPREAD")(
        _shard
    )
    policies: dict[int, Any] = {}  # id(policy) -> its object ref: one copy per distinct policy
    where: dict[Any, tuple[int, int]] = {}
    for j, job in enumerate(jobs):
        if id(job.policy) not in policies:
            policies[id(job.policy)] = ray.put(cloudpickle.dumps(shippable(job.policy)))
        bare = dataclasses.replace(job, policy=None)  # the policy travels once, as its own object
        size = shard_size or job.num_envs
        for k in range(0, len(job.seeds), size):
            where[task.remote(policies[id(job.policy)], bare, job.seeds[k : k + size])] = (j, k)
    parts: list[dict[int, list]] = [{} for _ in jobs]
    pending = list(where)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            j, k = where[ref]
            parts[j][k] = ray.get(ref)
            if on_episodes:
                on_episodes(len(parts[j][k]))
    return [[r for k in sorted(p) for r in p[k]] for p in parts]


# Plugged in from above: the core asks this module's provider for a Ray worker's node server,
# and evaluation's ``ray=`` runs jobs with this module's init and run; neither imports it.
register_server_provider(worker_node_server)
register_remote_runner(sys.modules[__name__])
