"""osteodrill on a real multi-node Ray cluster on this machine (``ray.cluster_utils.Cluster``,
three nodes of one CPU each, every process on 127.0.0.1): one server per node shared by its
workers, distributed evaluation and benchmarks equal to local runs bit for bit, an RLlib PPO
iteration sampling from every node, and a node killed mid-evaluation."""

import ipaddress
import os
import pathlib
import sys
import threading
import time

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'osteodrill[ray]')")
pytestmark = pytest.mark.ray

import gymnasium  # noqa: E402
import osteodrill  # noqa: E402
import psutil  # noqa: E402
from osteodrill import cluster  # noqa: E402
from osteodrill.eval import baselines  # noqa: E402
from osteodrill.eval import detectors as det  # noqa: E402

NODE = {"num_cpus": 1, "node_ip_address": "127.0.0.1"}
NODES = 3
# FeedControl episodes of at most 40 decisions: shards of a fraction of a second.
SHORT = {"feed_control": {"time_limit_s": 0.4}}


@pytest.fixture(scope="module")
def ray_cluster():
    from ray.cluster_utils import Cluster

    # conftest.py set Ray's loopback-only environment before Ray was imported.
    assert os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] == "0"
    c = Cluster(initialize_head=True, head_node_args={**NODE, "include_dashboard": False}, enable_token_auth=False)
    for _ in range(NODES - 1):
        c.add_node(**NODE)
    ray.init(address=c.address, _node_ip_address="127.0.0.1")
    # The test module's own classes go to the workers by value (they cannot import it).
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield c
    ray.shutdown()
    c.shutdown()


def bits(rows):
    """Records (or a summary) with every float as its exact hex form: equal iff bit for bit
    (NaN equals NaN, 0.0 differs from −0.0)."""
    if isinstance(rows, dict):
        return {k: bits(v) for k, v in rows.items()}
    if isinstance(rows, list):
        return [bits(r) for r in rows]
    return rows.hex() if isinstance(rows, float) else rows


def alive_nodes():
    return sorted(n["NodeID"] for n in ray.nodes() if n["Alive"])


def server_children(pid):
    """The osteodrill-server processes that ``pid`` started."""
    return [c.pid for c in psutil.Process(pid).children() if c.name().startswith("osteodrill-serv")]


@ray.remote(num_cpus=0)
class Worker:
    """A Ray actor that makes its own osteodrill envs (an env runner's part)."""

    def run(self, seed):
        import osteodrill  # noqa: F401  (registers the ids in this worker, as a user's task would)

        envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2)
        obs, _ = envs.reset(seed=seed)
        envs.step(np.zeros((2, 2), dtype=np.float32))
        address = envs.unwrapped.server_address
        envs.close()
        return ray.get_runtime_context().get_node_id(), address, os.getpid()


def test_one_server_per_node_shared_by_its_workers(ray_cluster):
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    nodes = alive_nodes()
    # Two workers (separate processes) per node, each making envs twice.
    workers = [Worker.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n, soft=False)).remote() for n in nodes for _ in range(2)]
    seen = ray.get([w.run.remote(s) for s in range(2) for w in workers])
    by_node = {}
    for node, address, pid in seen:
        by_node.setdefault(node, set()).add((address, pid))
    assert sorted(by_node) == nodes
    for node, uses in by_node.items():
        assert len({pid for _, pid in uses}) == 2, "two worker processes per node"
        assert len({address for address, _ in uses}) == 1, f"node {node[:8]}: its workers used {uses}"
    addresses = {a for uses in by_node.values() for a, _ in uses}
    assert len(addresses) == NODES
    servers = cluster.node_servers()
    assert sorted(s["node_id"] for s in servers) == nodes
    assert {s["address"] for s in servers} == addresses
    assert all(s["threads"] == 1 for s in servers)  # each node offers one CPU
    # On the machine: each node's actor started one server process, and no worker any.
    for s in servers:
        assert server_children(s["actor_pid"]) == [s["pid"]]
    for uses in by_node.values():
        for _, pid in uses:
            assert server_children(pid) == []
    for w in workers:
        ray.kill(w)


def test_node_servers_end_with_their_job(ray_cluster):
    # Another driver (another job) on the same cluster starts its servers and ends: they
    # stop within a few job polls, and this job's go on.
    import subprocess

    ours = {s["pid"] for s in cluster.start_node_servers()}
    code = (
        "import ray, osteodrill; from osteodrill import cluster; "
        f"ray.init(address={ray_cluster.address!r}, _node_ip_address='127.0.0.1'); "
        "print('pids', *(s['pid'] for s in cluster.start_node_servers()), flush=True)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True).stdout
    theirs = {int(p) for line in out.splitlines() if line.startswith("pids ") for p in line.split()[1:]}
    assert len(theirs) == NODES and not theirs & ours
    deadline = time.monotonic() + 10 * cluster.JOB_POLL_S + 10
    while any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE for p in theirs):
        assert time.monotonic() < deadline, "another job's servers outlived it"
        time.sleep(0.2)
    assert {s["pid"] for s in cluster.node_servers()} == ours


def test_a_node_server_outlives_the_worker_that_started_it(ray_cluster):
    # In a job of its own whose driver starts none: worker A starts the node's server, B
    # uses it; A is killed (as Tune ends a trial's actor), and B's session goes on.
    import subprocess

    code = f"""
import time, gymnasium, numpy as np, ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
ray.init(address={ray_cluster.address!r}, _node_ip_address="127.0.0.1")

@ray.remote(num_cpus=0)
class W:
    def make(self):
        import osteodrill
        self.envs = gymnasium.make_vec("osteodrill/FeedControl-v3", num_envs=2)
        self.envs.reset(seed=0)
        return self.envs.unwrapped.server_address
    def step(self):
        return self.envs.step(np.zeros((2, 2), dtype=np.float32))[0].shape

here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
a, b = (W.options(scheduling_strategy=here).remote() for _ in range(2))
first = ray.get(a.make.remote())
assert ray.get(b.make.remote()) == first
ray.kill(a)
time.sleep(1.0)
print("shape", ray.get([b.step.remote() for _ in range(3)])[-1], flush=True)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "shape (2, 22)" in out.stdout, out.stderr[-3000:]


def test_distributed_evaluation_equals_local(ray_cluster):
    seeds = range(1_000_000_000, 1_000_000_000 + 37)  # shards of 8: the last holds 5 (padded)
    local = osteodrill.evaluate(baselines.ForceLimitedBaseline(8), "FeedControl", seeds, num_envs=8, **SHORT)
    spread = osteodrill.evaluate(baselines.ForceLimitedBaseline(8), "FeedControl", seeds, num_envs=8, ray=True, **SHORT)
    assert bits(spread.records) == bits(local.records)
    assert bits(spread.summary) == bits(local.summary)
    assert [r["seed"] for r in spread.records] == list(seeds)
    assert len({r["thrust_n"] for r in local.records}) > 30  # every bone differs: the comparison bites


class SlicePolicy:
    """A torch policy whose rows would differ in another batch size (a 1-row batch goes
    through another kernel): shards pad every batch to the job's num_envs."""

    def __init__(self):
        import torch

        torch.manual_seed(0)
        self.net = torch.nn.Sequential(torch.nn.Linear(22, 64), torch.nn.Tanh(), torch.nn.Linear(64, 2), torch.nn.Tanh())

    def __call__(self, obs):
        import torch

        # On one thread, as in a Ray worker (Ray sets OMP_NUM_THREADS=1): on two, torch's
        # kernels sum in another order and the bits differ from the workers' whatever the
        # batching. The test then does not depend on an earlier test having set it.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with torch.no_grad():
                return self.net(torch.as_tensor(obs / 100.0, dtype=torch.float32)).numpy()
        finally:
            torch.set_num_threads(threads)


def thrust_below_half_of_window(window):
    """A window detector (n, cycles, signals → alarm): the last thrust below half the window's peak."""
    return window[:, -1, 0] < 0.5 * window[:, :, 0].max(axis=1)


def test_distributed_torch_policy_and_benchmark_equal_local(ray_cluster):
    seeds = range(20)
    local = osteodrill.evaluate(SlicePolicy(), "FeedControl", seeds, num_envs=6, **SHORT)
    spread = osteodrill.evaluate(SlicePolicy(), "FeedControl", seeds, num_envs=6, ray=True, **SHORT)
    assert bits(spread.records) == bits(local.records)
    # The detector benchmark: built-ins and a callable detector, over two variants.
    detectors = ["kalman", "cusum", thrust_below_half_of_window]
    kwargs = dict(episodes=12, seed=5, sites=["generic", "pedicle"], osteoporotic=False, num_envs=4)
    a = det.benchmark(detectors, **kwargs)
    b = det.benchmark(detectors, **kwargs, ray=True)
    assert bits(b.records) == bits(a.records) and bits(b.summary) == bits(a.summary)


def test_an_sb3_model_is_shipped_as_its_torch_policy(ray_cluster):
    # A model holds its training env (a session, a channel): the workers get its torch
    # policy, whose predict is the model's, so the records are the local ones.
    pytest.importorskip("stable_baselines3", reason="Stable-Baselines3 is not installed (pip install 'osteodrill[sb3]')")
    from osteodrill.train import sb3 as training

    with osteodrill.Server(threads=1) as server:
        env = training.make_env(2, 0, server)
        model = training.ppo(env, seed=0, log_dir=None)
        policy = training.ScaledPolicy(model, training.observation_space(server=server))
        seeds = range(30, 42)
        local = osteodrill.evaluate(policy, "FeedControl", seeds, num_envs=4, server=server, **SHORT)
        spread = osteodrill.evaluate(policy, "FeedControl", seeds, num_envs=4, ray=True, **SHORT)
        env.close()
    assert bits(spread.records) == bits(local.records)
    assert policy.model is model  # pickling shipped a copy; the caller's policy is untouched


@pytest.mark.slow
def test_rllib_ppo_iteration_samples_from_every_node(ray_cluster):
    from ray.rllib.algorithms.ppo import PPOConfig

    # "module:id": Gymnasium imports osteodrill (which registers the id) in each runner.
    config = (
        PPOConfig()
        .environment("osteodrill:osteodrill/FeedControl-v3", env_config={"feed_control": {"time_limit_s": 0.05}})
        .env_runners(
            num_env_runners=NODES, num_envs_per_env_runner=2, gym_env_vectorize_mode="vector_entry_point", rollout_fragment_length=16
        )
        .training(train_batch_size_per_learner=NODES * 2 * 16, minibatch_size=32, num_epochs=1)
        .learners(num_learners=0)
    )
    cluster.start_node_servers()
    algo = config.build_algo()
    try:
        # Count each runner's batch steps from the first one on (its env is one session).
        def count_steps(runner):
            env = runner.env.unwrapped
            env.counted_steps = 0
            step = env._step

            def counted(actions):
                env.counted_steps += 1
                return step(actions)

            env._step = counted
            return True

        assert all(algo.env_runner_group.foreach_env_runner(count_steps, local_env_runner=False))
        result = algo.train()
        seen = algo.env_runner_group.foreach_env_runner(
            lambda r: (ray.get_runtime_context().get_node_id(), r.env.unwrapped.server_address, r.env.unwrapped.counted_steps),
            local_env_runner=False,
        )
    finally:
        algo.stop()
    assert result["env_runners"]["num_env_steps_sampled"] >= NODES * 2 * 16
    nodes = {node for node, _, _ in seen}
    assert sorted(nodes) == alive_nodes(), "one runner per node (one CPU each)"
    servers = {s["node_id"]: s["address"] for s in cluster.node_servers()}
    for node, address, steps in seen:
        assert address == servers[node]  # the runner stepped on its own node's server
        assert steps >= 16


class SlowPolicy:
    """The force-limited baseline, slowed down, writing which node each shard starts on."""

    def __init__(self, marks: str):
        self.inner, self.marks = baselines.ForceLimitedBaseline(4), marks

    def bind(self, envs):
        node = ray.get_runtime_context().get_node_id()
        (pathlib.Path(self.marks) / f"{node}-{os.getpid()}-{time.monotonic_ns()}").touch()

    def reset(self, mask):
        self.inner.reset(mask)

    def __call__(self, obs):
        time.sleep(0.004)
        return self.inner(obs)


def test_node_killed_mid_evaluation_is_retried_elsewhere(ray_cluster, tmp_path):
    extra = ray_cluster.add_node(**NODE)
    ray_cluster.wait_for_nodes()
    victim = extra.node_id
    seeds = range(100, 148)  # 12 shards of 4
    local = osteodrill.evaluate(baselines.ForceLimitedBaseline(4), "FeedControl", seeds, num_envs=4, **SHORT)
    out = {}
    run = threading.Thread(
        target=lambda: out.update(ev=osteodrill.evaluate(SlowPolicy(str(tmp_path)), "FeedControl", seeds, num_envs=4, ray=True, **SHORT))
    )
    run.start()
    deadline = time.monotonic() + 120
    while not any(p.name.startswith(victim) for p in tmp_path.iterdir()):
        assert time.monotonic() < deadline, "no shard started on the extra node"
        time.sleep(0.02)
    ray_cluster.remove_node(extra, allow_graceful=False)  # mid-shard: its worker dies with it
    run.join(300)
    assert not run.is_alive()
    assert bits(out["ev"].records) == bits(local.records)
    # Shards ran on the other nodes too, after the kill.
    assert len({p.name.split("-")[0] for p in tmp_path.iterdir()}) >= 2


def test_loopback_only(ray_cluster):
    # Last, after the traffic of the tests above: every node's address is 127.0.0.1, and no
    # Ray or osteodrill process holds a TCP connection to an address outside 127.0.0.0/8.
    assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
    for p in psutil.process_iter(["name", "cmdline"]):
        if not any(k in " ".join(p.info["cmdline"] or []) + (p.info["name"] or "") for k in ("ray", "osteodrill")):
            continue
        try:
            conns = p.net_connections(kind="tcp")
        except (psutil.AccessDenied, psutil.NoSuchProcess):
            continue
        for c in conns:
            if c.raddr:
                ip = ipaddress.ip_address(c.raddr.ip)
                assert (getattr(ip, "ipv4_mapped", None) or ip).is_loopback, (p.info["name"], c)
