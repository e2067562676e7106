"""osteodrill on a Ray cluster (the ``ray`` extra): one server per node, shared by every worker
on it, and evaluations and benchmarks sharded over the nodes (:mod:`osteodrill.cluster.nodes`).

Importing this package needs no Ray (Ray is imported when a function here is called); it plugs
the node servers into :func:`osteodrill.core.server.server_or_shared` and the ``ray=`` argument
of :func:`osteodrill.evaluate` from above (``import osteodrill`` imports it).
"""

from .nodes import (
    CONNECT_TIMEOUT_S,
    JOB_POLL_S,
    NAME_PREFIX,
    NAMESPACE,
    SHARD_RETRIES,
    STARTUP_TIMEOUT_S,
    NodeServer,
    NodeServerRef,
    in_ray_worker,
    init,
    node_server,
    node_server_address,
    node_servers,
    run,
    shippable,
    start_node_servers,
    worker_node_server,
)

__all__ = [
    "CONNECT_TIMEOUT_S",
    "JOB_POLL_S",
    "NAME_PREFIX",
    "NAMESPACE",
    "SHARD_RETRIES",
    "STARTUP_TIMEOUT_S",
    "NodeServer",
    "NodeServerRef",
    "in_ray_worker",
    "init",
    "node_server",
    "node_server_address",
    "node_servers",
    "run",
    "shippable",
    "start_node_servers",
    "worker_node_server",
]
