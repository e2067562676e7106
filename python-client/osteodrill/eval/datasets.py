"""Labelled breakthrough windows from the environment's ground truth, for supervised detectors.

    from osteodrill.eval import datasets
    data = datasets.build(episodes=500, seed=0)          # 5 sites × normal/osteoporotic
    data.x.shape, data.onset.mean()                       # (n, 71) observations, share past onset

Each sample is one decision period (10 ms) of a ``Breakthrough-v5`` episode drilled by the
hand alone (no stop, so that every bone is driven through its far cortex): the observation
the detector would have seen at the end of that period — the 1 kHz window over the sensors'
full scales and the remembered features — and the ground truth at that moment:

- ``onset``: the apex is past the far-cortex exit (breakthrough onset, ``info.breakthrough_onset``);
- ``complete``: the full diameter is through (``info.breakthrough_complete``);
- ``depth_m``, ``exit_depth_m``, ``time_s``, ``onset_time_s``: the truth behind the labels.

A detector that alarms on the first ``onset`` window stops in the exit cone, before the
overshoot counts. Samples long before onset are many and alike (the near cortex, the
medulla): ``negative_stride`` keeps one in so many of those older than ``keep_before_s``
before onset; every later sample is kept. Episodes are cut ``keep_after_s`` after
breakthrough completion (the plunge that follows says nothing more about when to stop).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import threading
from collections.abc import Iterable, Mapping

import gymnasium
import numpy as np

from ..core.progress import bar as progress_bar
from ..core.server import Server, server_or_shared
from ..envs.gym import OsteodrillVectorEnv
from .detectors import SITES, variants

#: Variants' sessions stepped side by side by :func:`build` (the benchmark's ten: all at once).
VARIANTS_IN_FLIGHT = 10


@dataclasses.dataclass
class Dataset:
    """Samples in rows: observations ``x`` (float32) and their ground truth."""

    x: np.ndarray
    onset: np.ndarray
    complete: np.ndarray
    depth_m: np.ndarray
    exit_depth_m: np.ndarray
    time_s: np.ndarray
    onset_time_s: np.ndarray
    #: Index of the episode each sample came from (0 … episodes − 1, in build order).
    episode: np.ndarray
    #: Variant name of each episode (``"femur"``, ``"femur-osteoporotic"``, …).
    variants: list[str]
    feature_names: list[str]

    def __len__(self) -> int:
        return len(self.onset)

    def split(self, fraction: float, seed: int = 0) -> tuple[Dataset, Dataset]:
        """Two datasets by whole episodes (a validation set never shares a bone with training)."""
        episodes = np.unique(self.episode)
        rng = np.random.default_rng(seed)
        held = set(rng.choice(episodes, size=max(1, int(round(len(episodes) * fraction))), replace=False).tolist())
        mask = np.array([e in held for e in self.episode])
        return self._take(~mask), self._take(mask)

    def _take(self, mask: np.ndarray) -> Dataset:
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for k, v in fields.items():
            if isinstance(v, np.ndarray):
                fields[k] = v[mask]
        return Dataset(**fields)


def feature_names(server: Server | None = None, address: str | None = None, **tables) -> list[str]:
    """Names of the Breakthrough observation's elements, from the server's spec."""
    envs = OsteodrillVectorEnv("Breakthrough", num_envs=1, server=server, address=address, **tables)
    try:
        return [f.name for f in envs.spec_proto.observation.box.fields]
    finally:
        envs.close()


def _episodes(
    seeds: list[int], tables: Mapping, num_envs: int, server: Server | None, keep: tuple[int, float, float], bar
) -> list[dict[str, np.ndarray]]:
    """Runs one episode per seed with no stop; returns each episode's kept samples."""
    stride, before_s, after_s = keep
    n = min(num_envs, len(seeds))
    envs = OsteodrillVectorEnv(
        "Breakthrough", num_envs=n, autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED, server=server, config=dict(tables)
    )
    out: list[dict[str, np.ndarray]] = []
    try:
        for start in range(0, len(seeds), n):
            chunk = seeds[start : start + n]
            obs, _ = envs.reset(seed=chunk + [chunk[-1]] * (n - len(chunk)))
            # Every step's batch is kept whole and each episode's rows cut out at the end: a
            # Python loop over the envs at every step was most of a dataset's time.
            steps: list[tuple[np.ndarray, ...]] = []
            active = np.zeros(n, dtype=bool)
            active[: len(chunk)] = True
            last = np.full(n, -1, dtype=np.int64)  # each recorded episode's last kept step
            completed = np.full(n, np.nan)
            while active.any():
                obs, _, term, trunc, info = envs.step(np.zeros(n, dtype=np.int64))
                complete = info["breakthrough_complete"]
                completed = np.where(active & complete & np.isnan(completed), info["time_s"], completed)
                steps.append(
                    (obs, info["breakthrough_onset"], complete, info["depth_m"], info["exit_depth_m"], info["time_s"], info["onset_time_s"])
                )
                ended_here = active & (term | trunc | (info["time_s"] - completed > after_s))
                last[ended_here] = len(steps) - 1
                for _ in range(int(ended_here.sum())):
                    bar.update(1)
                active &= ~ended_here
                ended = term | trunc
                if active.any() and ended.any():
                    # Autoreset is disabled: ended envs (recorded above, or padding) start an
                    # unrecorded episode so that the batch can go on stepping.
                    fresh, _ = envs.reset(options={"reset_mask": ended})
                    obs = np.where(ended[:, None], fresh, obs)
            x_all, onset_all, complete_all, depth_all, exit_all, t_all, onset_t_all = (np.stack(col) for col in zip(*steps))
            for i in range(len(chunk)):
                rows = slice(0, last[i] + 1)
                x, onset, complete, depth, exit_depth, t, onset_t = (
                    a[rows, i] for a in (x_all, onset_all, complete_all, depth_all, exit_all, t_all, onset_t_all)
                )
                # Final onset time of the episode (the per-step one is +inf before onset).
                final_onset = onset_t[-1]
                age = final_onset - t
                k = np.arange(len(t))
                kept = (age <= before_s) | (k % stride == 0)
                out.append(
                    {
                        "x": x[kept].astype(np.float32),
                        "onset": onset[kept],
                        "complete": complete[kept],
                        "depth_m": depth[kept],
                        "exit_depth_m": exit_depth[kept],
                        "time_s": t[kept],
                        "onset_time_s": np.full(kept.sum(), final_onset),
                    }
                )
    finally:
        envs.close()
    return out


def build(
    episodes: int = 1000,
    seed: int = 0,
    sites: Iterable[str] = SITES,
    osteoporotic: bool = True,
    config: Mapping | None = None,
    negative_stride: int = 10,
    keep_before_s: float = 1.0,
    keep_after_s: float = 0.05,
    num_envs: int = 200,
    server: Server | None = None,
    progress: bool = False,
) -> Dataset:
    """Samples from ``episodes`` bones split evenly over the site presets (and their
    osteoporotic variants), as :func:`osteodrill.eval.detectors.benchmark` splits them: episode 0 of
    seeds ``seed … seed + episodes/variants − 1`` per variant. ``config``: further tables."""
    vs = variants(sites, osteoporotic)
    per = max(1, episodes // len(vs))
    bar = progress_bar(per * len(vs), "dataset", "episode", progress)
    parts: list[dict[str, np.ndarray]] = []
    names: list[str] = []
    lock = threading.Lock()

    class _Bar:  # the variants' threads share one progress bar
        def update(self, k: int) -> None:
            with lock:
                bar.update(k)

    def one(bone: Mapping) -> list[dict[str, np.ndarray]]:
        tables = {k: dict(v) for k, v in (config or {}).items()}
        tables.setdefault("bone", {}).update(bone)
        tables.setdefault("detector", {})["kind"] = "none"
        return _episodes(list(range(seed, seed + per)), tables, num_envs, server, (negative_stride, keep_before_s, keep_after_s), _Bar())

    with server_or_shared(server) as server:
        # The variants' sessions step side by side (as evaluation's jobs do), so that the
        # server steps one while the client handles another's answer; each variant's episodes
        # depend on its own seeds alone, and they are joined in the variants' order.
        with concurrent.futures.ThreadPoolExecutor(VARIANTS_IN_FLIGHT, thread_name_prefix="osteodrill-dataset") as pool:
            for (vname, _), eps in zip(vs, pool.map(one, [bone for _, bone in vs])):
                parts.extend(eps)
                names.extend([vname] * len(eps))
        fields = feature_names(server=server, **{k: v for k, v in (config or {}).items()})
    bar.close()
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    episode = np.concatenate([np.full(len(p["onset"]), e) for e, p in enumerate(parts)])
    return Dataset(**cat, episode=episode, variants=names, feature_names=fields)


# ---------------------------------------------------------------- offline-RL datasets (Minari)


def minari_id(task: str, policy: str, version: int = 0) -> str:
    """The Minari dataset id of ``policy``'s episodes on the newest ``task``:
    ``osteodrill/FeedControl-v3/random-v0``."""
    from ..envs.gym import env_id

    return f"{env_id(task)}/{policy}-v{version}"


def use_root(out: str | os.PathLike | None) -> None:
    """Make ``out`` (or, when it is None, a ``MINARI_DATASETS_PATH`` already set) Minari's
    datasets root, as an absolute path. Minari reads its root from the environment, when it
    writes and when it loads; a relative root breaks its recorder, which joins the root to a
    temporary directory already under it (``out/datasets/tmpXXX/out/datasets/tmpXXX``)."""
    root = os.environ.get("MINARI_DATASETS_PATH") if out is None else out
    if root:
        os.environ["MINARI_DATASETS_PATH"] = os.path.abspath(root)


def write_minari(
    policy,
    task: str = "FeedControl",
    episodes: int = 10,
    seed: int = 0,
    dataset_id: str | None = None,
    name: str = "policy",
    out: str | None = None,
    tables: Mapping | None = None,
    description: str | None = None,
):
    """A Minari dataset of ``episodes`` episodes of ``policy`` on the newest ``task``, recorded
    by ``minari.DataCollector`` over the Gymnasium env (``gymnasium.make`` of the task's id,
    with ``tables`` as its configuration keyword arguments: they are in the env's spec, so
    ``minari.load_dataset(id).recover_environment()`` makes the same env again). Episode ``k``
    is episode 0 of seed ``seed + k``: replaying its actions from ``reset(seed=seed + k)``
    gives its observations again, bit for bit. Every step's ``info`` is recorded (the ground
    truth: depth, layer, breakthrough onset, alarm time, ...).

    ``policy``: a batch policy as :func:`osteodrill.evaluate` takes (called with one row,
    ``obs[None]``; ``reset(mask)`` and ``bind(envs)`` are not used: ``reset(None)`` before each
    episode). ``out``: the datasets' root (``MINARI_DATASETS_PATH``; default Minari's own,
    ``~/.minari/datasets``). Requires the ``baselines`` extra (Minari)."""
    import warnings

    try:
        import minari
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError("a Minari dataset needs minari: pip install 'osteodrill[baselines]'", name="minari") from e
    from ..envs.gym import env_id

    use_root(out)
    from minari.data_collector.callbacks import StepDataCallback

    class _PlainInfo(StepDataCallback):
        # A step's info is a lazy mapping (osteodrill.core.client.LazyInfo): Minari stores dicts.
        def __call__(self, env, obs, info, *args, **kwargs):
            return super().__call__(env, obs, dict(info), *args, **kwargs)

    from minari.storage import get_dataset_path

    dataset_id = dataset_id or minari_id(task, name)
    if get_dataset_path(dataset_id).exists():
        # Before recording: Minari refuses to write over a dataset only once it has the episodes.
        raise FileExistsError(f"a Minari dataset {dataset_id} is in {get_dataset_path()} already: give another id (…-v1) or delete it")
    env = minari.DataCollector(gymnasium.make(env_id(task), **dict(tables or {})), step_data_callback=_PlainInfo, record_infos=True)
    reset = getattr(policy, "reset", None)
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            if callable(reset):
                reset(None)
            while True:
                action = np.asarray(policy(np.asarray(obs)[None]))[0]
                obs, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    break
        with warnings.catch_warnings():
            # Minari asks for a permalink, an e-mail and an evaluation env (the recording one is used).
            warnings.filterwarnings("ignore", category=UserWarning, module="minari")
            return env.create_dataset(
                dataset_id=dataset_id,
                algorithm_name=name,
                author="osteodrill",
                description=description
                or f"{episodes} episodes of {name} on {env_id(task)}, episode k from reset(seed={seed} + k); infos are the ground truth.",
            )
    finally:
        env.close()
