"""Seeded evaluation: run a policy on given seeds, get per-episode records and a summary.

    result = osteodrill.evaluate(policy, task="FeedControl", seeds=range(100))
    assert result.summary["success_rate"] >= 0.9

Every episode is episode 0 of its seed, so the records depend on the seeds and the policy
alone: the same seeds give the same numbers, bit for bit, on any machine of the same kind
and whatever the server's thread count. ``policy`` is a callable ``obs_batch -> actions``
(optionally with ``reset(mask)`` for per-env state), or a Stable-Baselines3 model (its
``predict`` is used, deterministic). A policy with ``bind(envs)`` is handed the vector env
before the first step (to read its spec or configuration).

Two marks make a policy's evaluation faster without changing a bit of its records (the
built-in detectors' do-nothing policy has both): ``thread_safe = True`` (it keeps no state
and may be called from several threads at once) lets :func:`run` step several of its jobs
side by side; ``ignores_observation = True`` (its actions never depend on the observation)
lets :func:`episodes` send a batch's steps ahead over a stream, when every seed fits in the
one batch, instead of waiting for each answer before the next step.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import threading
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Protocol

import grpc
import gymnasium
import numpy as np

from ..core.errors import OsteodrillError
from ..core.progress import Clock
from ..core.progress import bar as progress_bar
from ..core.server import Server, server_or_shared
from ..envs.gym import OsteodrillVectorEnv


@dataclasses.dataclass
class Evaluation:
    """Per-episode ``records`` (in seed order) and their ``summary``."""

    task: str
    records: list[dict[str, Any]]
    summary: dict[str, float]

    def table(self, title: str | None = None) -> str:
        """The summary as an aligned two-column table."""
        rows = [(k, f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in self.summary.items()]
        width = max(len(k) for k, _ in rows)
        head = [title] if title else []
        return "\n".join(head + [f"{k:<{width}}  {v}" for k, v in rows])


def as_policy(policy) -> Callable[[np.ndarray], np.ndarray]:
    """A batch policy: SB3 models (anything with ``predict``) act deterministically."""
    if hasattr(policy, "predict"):
        return lambda obs: policy.predict(obs, deterministic=True)[0]
    return policy


def _summary(records: list[dict[str, Any]]) -> dict[str, float]:
    def col(k):
        return np.array([r[k] for r in records], dtype=float)

    over = col("overshoot_m") * 1e3
    s: dict[str, float] = {
        "episodes": len(records),
        "success_rate": float(col("success").mean()),
        "injury_rate": float(col("injury").mean()),
        "necrosis_rate": float(col("necrosis").mean()),
        "false_alarm_rate": float(col("false_alarm").mean()),
        "truncated_rate": float(col("truncated").mean()),
        "mean_return": float(col("return").mean()),
        "overshoot_mean_mm": float(over.mean()),
        "overshoot_p50_mm": float(np.percentile(over, 50)),
        "overshoot_p95_mm": float(np.percentile(over, 95)),
        "overshoot_max_mm": float(over.max()),
        "peak_thrust_mean_n": float(col("peak_thrust_n").mean()),
        "peak_temperature_mean_c": float(col("peak_temperature_c").mean()),
    }
    t = col("time_to_breakthrough_s")
    s["time_to_breakthrough_mean_s"] = float(np.nanmean(t)) if np.isfinite(t).any() else float("nan")
    return s


@dataclasses.dataclass
class Job:
    """One seeded evaluation: what :func:`evaluate` runs, and what each Ray shard of it runs a
    slice of. ``num_envs`` is the batch every slice steps (padded with unrecorded envs when a
    slice has fewer seeds), so that a batch policy sees batches of the same size on any
    number of machines (a torch matmul may round a row differently in another batch size)."""

    policy: Any
    task: str
    seeds: list[int]
    num_envs: int
    config: str | Mapping | None = None
    tables: dict[str, Any] = dataclasses.field(default_factory=dict)


#: Seeds per RunEpisodes call of :func:`episodes` (its progress moves a call at a time).
EPISODES_PER_CALL = 4096


def _record(r: Mapping[str, Any], info: Mapping[str, np.ndarray], i: int) -> dict[str, Any]:
    """Row ``i`` of a batch's per-env sums (``seed``, ``return``, ``length``, ``terminated``,
    ``truncated``, the peaks, ``time_to_breakthrough_s``) and its last step's ``info``, as
    the record both routes of :func:`episodes` return: the same keys in the same order."""
    return {
        "seed": int(r["seed"][i]),
        "return": float(r["return"][i]),
        "length": int(r["length"][i]),
        "terminated": bool(r["terminated"][i]),
        "truncated": bool(r["truncated"][i]),
        **{k: info[k][i].item() for k in sorted(info) if not k.startswith("_")},
        "peak_thrust_n": float(r["peak_thrust_n"][i]),
        "peak_temperature_c": float(r["peak_temperature_c"][i]),
        "time_to_breakthrough_s": float(r["time_to_breakthrough_s"][i]),
    }


def _on_server(job: Job, seeds: list[int], actor: str, server, address, on_episode) -> list[dict[str, Any]] | None:
    """The records run on the server by its built-in ``actor`` (``Session.run_episodes``), or
    None from a server without it (an older release), which the caller then steps."""
    # (Its session is never stepped: no shared-memory plane to open for it.)
    envs = OsteodrillVectorEnv(job.task, num_envs=1, server=server, address=address, config=job.config, data_plane="grpc", **job.tables)
    try:
        records: list[dict[str, Any]] = []
        for start in range(0, len(seeds), EPISODES_PER_CALL):
            chunk = seeds[start : start + EPISODES_PER_CALL]
            try:
                r = envs.session.run_episodes(chunk, actor)
            except OsteodrillError as e:
                if e.code == grpc.StatusCode.UNIMPLEMENTED and not records:
                    return None
                raise
            records.extend(_record(r, r["info"], i) for i in range(len(chunk)))
            if on_episode:
                on_episode(len(chunk))
        return records
    finally:
        envs.close()


def episodes(
    job: Job,
    seeds: list[int],
    server: Server | None = None,
    address: str | None = None,
    on_episode: Callable[[int], Any] | None = None,
    on_step: Callable[[np.ndarray, int, np.ndarray, int], Any] | None = None,
) -> list[dict[str, Any]]:
    """The records of episode 0 of each of ``seeds`` under ``job`` (in seed order), stepped in
    one batch of ``job.num_envs``; ``on_episode(k)`` after each ``k``; ``on_step(ages,
    waiting, ended, max_steps)`` after each batch step, before the ``on_episode`` calls of the
    episodes it ended: the running episodes' ages, the seeds waiting for a slot, the ended
    episodes' lengths, all in steps (what a :class:`~osteodrill.core.progress.Clock` takes).

    A policy with ``server_actor`` (the built-in detectors' do-nothing hand, the FeedControl
    baselines at their defaults) is run on the server instead (``Session.run_episodes``):
    the same records, bit for bit, without a round trip per step."""
    policy = job.policy
    actor = getattr(policy, "server_actor", None)
    if actor is not None:
        done = _on_server(job, seeds, actor, server, address, on_episode)
        if done is not None:
            return done
    act = as_policy(policy)
    reset_policy = None if hasattr(policy, "predict") else getattr(policy, "reset", None)
    n = job.num_envs
    # A policy that ignores the observation, with every seed in the one batch (no refills):
    # its steps are sent ahead over a stream, and the server's same-step autoreset starts the
    # unrecorded episodes of ended slots. The records are those of the loop below, bit for bit:
    # they read each slot's episode 0 only, up to its last step, whose infos same-step keeps.
    ahead = getattr(policy, "ignores_observation", False) and len(seeds) <= n
    mode = gymnasium.vector.AutoresetMode.SAME_STEP if ahead else gymnasium.vector.AutoresetMode.DISABLED
    envs = OsteodrillVectorEnv(job.task, num_envs=n, autoreset_mode=mode, server=server, address=address, config=job.config, **job.tables)
    if hasattr(policy, "bind"):
        policy.bind(envs)
    steps: Any = None
    try:
        records: dict[int, dict[str, Any]] = {}
        # Slots beyond the seeds (a short slice) run unrecorded episodes of a seed of the slice.
        # The wire's seeds are 0 … 2⁶⁴ − 1 (a negative one is taken modulo 2⁶⁴, as the server takes it).
        slot_seed = np.array([seeds[i % len(seeds)] % (1 << 64) for i in range(n)], dtype=np.uint64)
        next_seed = min(n, len(seeds))
        active = np.arange(n) < len(seeds)
        obs, _ = envs.reset(seed=slot_seed.tolist())
        if reset_policy:
            reset_policy(None)
        ret = np.zeros(n)
        length = np.zeros(n, dtype=np.int64)
        peak_thrust = np.zeros(n)
        peak_temp = np.zeros(n)
        t_break = np.full(n, np.nan)
        slot_order = np.arange(n)  # slot -> index of its seed in ``seeds``
        if ahead:
            session = envs.session
            # The whole stream's deadline: every step of the longest episode at the step's own.
            steps = session.steps_ahead(np.asarray(act(obs)), timeout_s=session.step_timeout_s * (2 + session.spec.max_episode_steps / 100))
        while active.any():
            if ahead:
                r = next(steps)
                obs, reward, term, trunc, info = r.obs, r.reward, r.terminated, r.truncated, r.info
            else:
                actions = np.asarray(act(obs))
                obs, reward, term, trunc, info = envs.step(actions)
            ret += np.where(active, reward, 0.0)
            length += active
            peak_thrust = np.maximum(peak_thrust, info["thrust_n"])
            peak_temp = np.maximum(peak_temp, info["temperature_c"])
            newly = np.isnan(t_break) & info["breakthrough_complete"]
            t_break = np.where(newly, info["time_s"], t_break)
            ended = term | trunc
            if on_step is not None:
                done = active & ended
                on_step(length[active & ~done], len(seeds) - next_seed, length[done], envs.session.spec.max_episode_steps)
            if not ended.any():
                continue
            done = active & ended
            sums = {
                "seed": slot_seed,
                "return": ret,
                "length": length,
                "terminated": term,
                "truncated": trunc,
                "peak_thrust_n": peak_thrust,
                "peak_temperature_c": peak_temp,
                "time_to_breakthrough_s": t_break,
            }
            for i in np.flatnonzero(done):
                records[int(slot_order[i])] = _record(sums, info, int(i))
                if on_episode:
                    on_episode(1)
            # Finished slots take the next seeds; slots with none left go idle. Autoreset is
            # disabled, so every ended env is reset: idle ones into an unrecorded episode of
            # their own stream, so that the batch can go on stepping.
            refill = np.zeros(n, dtype=bool)
            for i in np.flatnonzero(done):
                if next_seed < len(seeds):
                    slot_seed[i], slot_order[i] = seeds[next_seed] % (1 << 64), next_seed
                    next_seed += 1
                    refill[i] = True
                else:
                    active[i] = False
            for arr, value in ((ret, 0.0), (length, 0), (peak_thrust, 0.0), (peak_temp, 0.0), (t_break, np.nan)):
                arr[done] = value
            if not active.any():
                break
            expand = (-1, *([1] * (obs.ndim - 1)))
            if refill.any():
                obs_new, _ = envs.reset(seed=slot_seed.tolist(), options={"reset_mask": refill})
                obs = np.where(refill.reshape(expand), obs_new, obs)
                if reset_policy:
                    reset_policy(refill)
            idle = ended & ~refill
            if idle.any() and not ahead:
                obs_idle, _ = envs.reset(options={"reset_mask": idle})
                obs = np.where(idle.reshape(expand), obs_idle, obs)
    finally:
        if steps is not None:
            steps.close()
        envs.close()
    return [records[k] for k in range(len(seeds))]


#: Jobs stepped side by side by :func:`run` on one machine (their sessions' steps in flight at
#: once), when their policies are ``thread_safe``.
JOBS_IN_FLIGHT = 4


def _stepped_here(jobs: list[Job], in_flight: int) -> list[int]:
    """The jobs :func:`_run_local` steps on the calling thread, one after another, in order:
    those run neither on the server (``server_actor``) nor side by side (``thread_safe``)."""
    side = in_flight > 1
    return [
        i
        for i, j in enumerate(jobs)
        if getattr(j.policy, "server_actor", None) is None and not (side and getattr(j.policy, "thread_safe", False))
    ]


def _run_local(
    jobs: list[Job], server: Server | None, address: str | None, on_episode, in_flight: int, clock: Clock | None = None
) -> list[list[dict[str, Any]]]:
    """The jobs' records in job order: those whose policy is ``thread_safe`` on up to
    ``in_flight`` threads side by side, the others one after another on this thread. Each
    job's records depend on its own seeds alone, so the order they run in changes nothing."""
    lock = threading.Lock()

    def count(k):
        with lock:
            on_episode(k)

    out: list = [None] * len(jobs)
    side = [i for i, j in enumerate(jobs) if getattr(j.policy, "thread_safe", False)] if in_flight > 1 else []
    with concurrent.futures.ThreadPoolExecutor(max(1, min(in_flight, len(side))), thread_name_prefix="osteodrill-job") as pool:
        try:
            futures = {i: pool.submit(episodes, jobs[i], jobs[i].seeds, server, address, count) for i in side}
            here = _stepped_here(jobs, in_flight)
            for i, job in enumerate(jobs):
                if i not in futures:
                    on_step = functools.partial(clock.step, here.index(i)) if clock is not None and i in here else None
                    out[i] = episodes(job, job.seeds, server, address, count, on_step)
            for i, f in futures.items():
                out[i] = f.result()
        except BaseException:
            pool.shutdown(cancel_futures=True)
            raise
    return out


class RemoteRunner(Protocol):
    """What ``ray=`` runs jobs with: :mod:`osteodrill.cluster` (Ray) registers itself."""

    def init(self, address: str | None = None) -> bool: ...

    def run(self, jobs: list[Job], on_episodes: Callable[[int], Any] | None = None) -> list[list[dict[str, Any]]]: ...


#: Set by :func:`register_remote_runner`; the runner lives above this layer, so evaluation does
#: not import it.
_REMOTE_RUNNER: RemoteRunner | None = None


def register_remote_runner(runner: RemoteRunner) -> None:
    """Makes ``runner`` the one ``ray=`` uses (:func:`run`, :func:`evaluate`, the benchmark)."""
    global _REMOTE_RUNNER
    _REMOTE_RUNNER = runner


def run(
    jobs: list[Job],
    server: Server | None = None,
    address: str | None = None,
    progress: bool = False,
    ray: bool | str = False,
    title: str = "evaluate",
    in_flight: int | None = None,
) -> list[list[dict[str, Any]]]:
    """Every job's records, on this machine (on ``server``/``address`` or the process's shared
    server) or, with ``ray``, sharded over a Ray cluster (:func:`osteodrill.cluster.run`: the
    same records, bit for bit). On this machine, jobs whose policy has ``thread_safe = True``
    (a stateless policy that may be called from several threads at once, as the built-in
    detectors' do-nothing policy) run ``in_flight`` at a time side by side (default
    :data:`JOBS_IN_FLIGHT`), so that the server steps their sessions together instead of
    waiting for one round trip after another; the others run one after another."""
    runner = _REMOTE_RUNNER
    if ray:
        if runner is None:
            raise ModuleNotFoundError("ray=: no remote runner is registered (import osteodrill.cluster)", name="ray")
        # Before any progress line: Ray not installed, or no cluster at the address, is one error.
        runner.init(ray if isinstance(ray, str) else None)
    in_flight = JOBS_IN_FLIGHT if in_flight is None else in_flight
    # The time left is the stepped jobs' (one after another), from their batch steps: the
    # episodes ended so far say little of it (core.progress). Jobs run on the server, or on
    # Ray, move by whole calls; their bar estimates from the episodes, as tqdm does.
    here = [] if ray else _stepped_here(jobs, in_flight)
    clock = Clock([(len(jobs[i].seeds), jobs[i].num_envs) for i in here]) if here and progress else None
    bar = progress_bar(sum(len(j.seeds) for j in jobs), title, "episode", progress, clock)
    try:
        if ray:
            assert runner is not None
            return runner.run(jobs, bar.update)
        with server_or_shared(server) if address is None else contextlib.nullcontext(None) as server:
            return _run_local(jobs, server, address, bar.update, in_flight, clock)
    finally:
        bar.close()


def evaluate(
    policy,
    task: str = "FeedControl",
    seeds: Iterable[int] = range(100),
    num_envs: int = 64,
    server: Server | None = None,
    address: str | None = None,
    progress: bool = False,
    config: str | Mapping | None = None,
    ray: bool | str = False,
    **tables,
) -> Evaluation:
    """Runs one episode per seed with ``policy`` and returns records and summary.

    A policy is called with a whole batch and answers for every row:

    - ``policy(obs) -> actions``: ``obs`` is a float32 array of shape ``(N, 22)`` for
      FeedControl, ``(N, 71)`` for Breakthrough (the task's observation space, one row per env;
      ``N`` is ``min(num_envs, len(seeds))``, every call, rows whose seeds are done
      included). It returns ``(N, 2)`` numbers for FeedControl (feed and trigger, each in
      [-1, 1]; float32, other numbers are converted) or ``(N,)``
      integers 0 or 1 for Breakthrough (1: stop). Another shape is refused with an
      :class:`~osteodrill.InvalidArgumentError` naming the action space and the shape
      expected.
    - ``policy.reset(mask)`` (optional): called with ``None`` before the first step and with a
      bool array of shape ``(N,)`` when the rows in it start a new episode: forget their state.
    - ``policy.bind(envs)`` (optional): handed the vector env before the first step.
    - An SB3 model (anything with ``predict``): ``predict(obs, deterministic=True)[0]``.

    Args:
        policy: a batch policy as above, or an SB3 model.
        task: ``"FeedControl"`` or ``"Breakthrough"``.
        seeds: one episode per seed (episode 0 of that seed).
        num_envs: envs stepped together (does not change the results for a policy that
            treats rows independently).
        server / address: where to run (default: the process's shared embedded server).
        progress: show progress (a tqdm bar on a terminal, a few lines in a log).
        config, tables: model configuration, as for the environments.
        ray: shard the seeds over a Ray cluster (``True``: the one Ray is connected to, or
            ``$RAY_ADDRESS``, or a local one; a string: that address), each shard of
            ``num_envs`` seeds a Ray task on its node's server (:mod:`osteodrill.cluster`);
            the policy is pickled to the workers. The records equal the local run's, bit for bit.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds is empty")
    job = Job(policy, task, seeds, min(num_envs, len(seeds)), config, tables)
    records = run([job], server, address, progress, ray, f"evaluate {task}")[0]
    return Evaluation(task, records, _summary(records))
