"""Training a feed-rate policy or a breakthrough detector with Stable-Baselines3, and
evaluating it beside the baselines or the built-in detectors.

    python -m osteodrill train --algo ppo --timesteps 3000000 --num-envs 64 --seed 0
    python -m osteodrill train --task Breakthrough --algo ppo --timesteps 8000000 --num-envs 64 --seed 0

writes, under ``--out`` (default ``out/train``, ``out/train-breakthrough``): TensorBoard logs,
checkpoints, the final model (``model.zip``), the learning curve (``learning_curve.png``,
``learning_curve.csv``), and, with ``--eval-episodes``, the held-out evaluation table
(``evaluation.json``) and one example episode (``episode.png``, FeedControl) or the
detector benchmark at both stop latencies (``evaluation.json``, ``overshoot.png``,
``trace.png``, Breakthrough).

FeedControl observations are scaled affinely from their spec bounds to [−1, 1]
(:class:`ScaleObservation`): fixed, so the saved model needs no running statistics.
Breakthrough-v2's are of order one already and go in as they are. Requires the ``sb3`` extra.
"""

from __future__ import annotations

import csv
import json
import pathlib
import time
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from ..core.progress import bar as progress_bar
from ..core.progress import interactive
from ..core.server import Server, server_or_shared
from ..envs.gym import TASK_VERSIONS
from ..envs.sb3 import OsteodrillVecEnv
from ..eval import baselines
from ..eval.evaluation import evaluate
from ..eval.tables import (
    COLUMNS,
    HELD_OUT_SEED,
    LATENCIES_S,
    SITES,
    detector_benchmarks,
    format_detector_table,
    format_table,
)


class ScaleObservation(VecEnvWrapper):
    """Maps each observation element from its bounds [low, high] to [−1, 1]."""

    def __init__(self, venv):
        super().__init__(venv)
        low, high = venv.observation_space.low.astype(np.float64), venv.observation_space.high.astype(np.float64)
        self.centre = ((high + low) / 2).astype(np.float32)
        self.half = ((high - low) / 2).astype(np.float32)
        import gymnasium

        self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, venv.observation_space.shape, np.float32)

    def scale(self, obs: np.ndarray) -> np.ndarray:
        return ((obs - self.centre) / self.half).astype(np.float32)

    def reset(self):
        return self.scale(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = self.scale(info["terminal_observation"])
        return self.scale(obs), rewards, dones, infos


class ScaledPolicy:
    """A trained model as a policy over raw observations (for :func:`osteodrill.evaluate`)."""

    def __init__(self, model, space):
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.model, self.centre, self.half = model, (high + low) / 2, (high - low) / 2

    def __call__(self, obs):
        return self.model.predict(((obs - self.centre) / self.half).astype(np.float32), deterministic=True)[0]

    def __getstate__(self):
        # Pickled (to Ray workers) with the model's torch policy, whose predict the model's
        # calls: the model itself holds its training env and that env's channel.
        from ..cluster import shippable

        return {**self.__dict__, "model": shippable(self.model)}


def observation_space(task: str = "FeedControl", server: Server | None = None):
    """The raw observation space of ``task`` from the server's spec: what a saved model's
    :class:`ScaledPolicy` scales from."""
    from ..core.client import Client
    from ..envs.gym import space_from_spec

    with server_or_shared(server) as server:
        client = Client(server.address, server=server)
        try:
            return space_from_spec(client.spec(task).observation)
        finally:
            client.close()


def load_policy(path, server: Server | None = None, task: str = "FeedControl") -> ScaledPolicy:
    """A model that :func:`train` saved (``model.zip``), as a policy over raw observations."""
    import stable_baselines3 as sb3

    return ScaledPolicy(sb3.PPO.load(path, device="cpu"), observation_space(task, server))


class LearningCurve(BaseCallback):
    """Records (timesteps, mean return, success rate) of the episodes finished in each rollout."""

    def __init__(self):
        super().__init__()
        self.rows: list[tuple[int, float, float, int]] = []
        self._returns: list[float] = []
        self._success: list[bool] = []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if "episode" in info:
                self._returns.append(info["episode"]["r"])
                self._success.append(bool(info.get("success", False)))
        return True

    def _on_rollout_end(self) -> None:
        if self._returns:
            self.rows.append((self.num_timesteps, float(np.mean(self._returns)), float(np.mean(self._success)), len(self._returns)))
            self.logger.record("osteodrill/success_rate", float(np.mean(self._success)))
        self._returns, self._success = [], []


def make_env(num_envs: int, seed: int, server: Server, site: str = "mixed", task: str = "FeedControl", **tables):
    """The training env: every episode draws its site preset (``bone.site = "mixed"``), so
    one policy serves all five. Breakthrough trains on its defaults, which are the detector
    benchmark's bones (five sites, half osteoporotic): what it is evaluated on."""
    if task == "Breakthrough":
        return OsteodrillVecEnv("Breakthrough", num_envs=num_envs, seed=seed, server=server, **tables)
    tables.setdefault("bone", {}).setdefault("site", site)
    return ScaleObservation(OsteodrillVecEnv("FeedControl", num_envs=num_envs, seed=seed, server=server, **tables))


def ppo(env, seed: int, log_dir: str | None, task: str = "FeedControl", **overrides):
    """The PPO of ``train``; ``overrides`` replace any of its keyword arguments."""
    import stable_baselines3 as sb3

    if task == "Breakthrough":
        # SB3's defaults but for the rollout (16384 samples per update, as FeedControl) and
        # the minibatch (4096: fewer, larger gradient steps).
        kwargs = dict(n_steps=max(16, 16384 // env.num_envs), batch_size=4096, seed=seed, device="cpu", verbose=0, tensorboard_log=log_dir)
        kwargs.update(overrides)
        return sb3.PPO("MlpPolicy", env, **kwargs)

    # n_steps × num_envs = 16384 samples per update (256 steps at 64 envs) over episodes of
    # ~500 steps; a small MLP is enough for 22 features. gamma 0.999: the success bonus comes
    # ~500 steps after the first decisions that decide it. log_std_init −1 (σ ≈ 0.37 in
    # action units): with σ ≈ 1 the exploring policy stops by chance, and its mean never
    # learns to.
    kwargs = dict(
        n_steps=max(16, 16384 // env.num_envs),
        batch_size=4096,
        n_epochs=5,
        learning_rate=3e-4,
        gamma=0.999,
        gae_lambda=0.95,
        ent_coef=0.0,
        clip_range=0.2,
        policy_kwargs={"net_arch": [64, 64], "log_std_init": -1.0},
        seed=seed,
        device="cpu",
        verbose=0,
        tensorboard_log=log_dir,
    )
    kwargs.update(overrides)
    return sb3.PPO("MlpPolicy", env, **kwargs)


class ProgressLines(BaseCallback):
    """SB3's progress bar off a terminal: a few summary lines instead of a redrawn bar."""

    def _on_training_start(self) -> None:
        self.bar = progress_bar(self.locals["total_timesteps"] - self.model.num_timesteps, "train", "step")

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def learn(model, timesteps: int, callbacks=(), progress: bool = True):
    """``model.learn`` with SB3's progress bar on a terminal and :class:`ProgressLines` off it."""
    bar = progress and interactive()
    extra = [ProgressLines()] if progress and not bar else []
    return model.learn(total_timesteps=timesteps, callback=CallbackList([*callbacks, *extra]), progress_bar=bar)


def train(
    timesteps: int,
    num_envs: int = 64,
    seed: int = 0,
    out: str | pathlib.Path = "out/train",
    algo: str = "ppo",
    checkpoint_every: int = 500_000,
    server: Server | None = None,
    progress: bool = True,
    task: str = "FeedControl",
    **ppo_kwargs,
) -> dict[str, Any]:
    """Trains and saves a model; returns the model, its learning curve and the wall time.
    ``ppo_kwargs`` override the PPO settings of :func:`ppo`."""
    import torch

    if algo != "ppo":
        raise ValueError(f"only --algo ppo is supported, got {algo!r}")
    # One intra-op thread: reproducible on the same machine, and the server needs the cores.
    torch.set_num_threads(1)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with server_or_shared(server) as server:
        env = make_env(num_envs, seed, server, task=task)
        model = ppo(env, seed, str(out / "tensorboard"), task=task, **ppo_kwargs)
        curve = LearningCurve()
        checkpoints = CheckpointCallback(
            save_freq=max(1, checkpoint_every // num_envs), save_path=str(out / "checkpoints"), name_prefix=algo
        )
        start = time.monotonic()
        learn(model, timesteps, [curve, checkpoints], progress)
        wall = time.monotonic() - start
        model.save(out / "model.zip")
        env.close()
    with open(out / "learning_curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["timesteps", "mean_return", "success_rate", "episodes"])
        w.writerows(curve.rows)
    plot_learning_curve(curve.rows, out / "learning_curve.png", f"PPO on {task}-v{TASK_VERSIONS[task]}")
    return {"model": model, "curve": curve.rows, "wall_s": wall, "timesteps": model.num_timesteps}


def plot_learning_curve(rows, path, title: str = "PPO on FeedControl-v2") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        return
    t, r, s, _ = zip(*rows)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(np.array(t) / 1e6, r, color="tab:blue")
    ax.set_xlabel("environment steps [millions]")
    ax.set_ylabel("mean episode return", color="tab:blue")
    ax2 = ax.twinx()
    ax2.plot(np.array(t) / 1e6, s, color="tab:green")
    ax2.set_ylabel("success rate (training episodes)", color="tab:green")
    ax2.set_ylim(0, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def evaluation_table(
    model, episodes: int = 1000, sites=SITES, server: Server | None = None, progress: bool = False
) -> dict[str, dict[str, dict]]:
    """Learned policy and both baselines on ``episodes`` held-out seeds per site preset."""
    obs_space = observation_space("FeedControl", server)
    keys = [k for k, _ in COLUMNS]
    table: dict[str, dict[str, dict]] = {}
    seeds = range(HELD_OUT_SEED, HELD_OUT_SEED + episodes)
    n = min(200, episodes)
    for site in sites:
        policies = {"constant_feed": baselines.ConstantFeedBaseline(n), "force_limited": baselines.ForceLimitedBaseline(n)}
        if model is not None:
            policies = {"ppo": ScaledPolicy(model, obs_space), **policies}
        table[site] = {}
        for name, policy in policies.items():
            s = evaluate(policy, "FeedControl", seeds, num_envs=n, server=server, progress=progress, bone={"site": site}).summary
            table[site][name] = {k: s[k] for k in keys}
    if len(sites) > 1:
        # The five presets weighted equally, as training draws them.
        table["all"] = {name: {k: float(np.mean([table[site][name][k] for site in sites])) for k in keys} for name in table[sites[0]]}
    return table


def plot_episode(model, path, seed: int = HELD_OUT_SEED, server: Server | None = None) -> None:
    """One held-out episode of the policy: thrust, torque, feed and trigger against depth,
    the layers the apex was in shaded."""
    import gymnasium
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = gymnasium.make("osteodrill/FeedControl-v2", server=server).unwrapped
    policy = ScaledPolicy(model, env.observation_space) if model is not None else baselines.ConstantFeedBaseline(1)
    obs, info = env.reset(seed=seed)
    rows = []
    while True:
        a = np.asarray(policy(obs[None]))[0]
        obs, _, term, trunc, info = env.step(a)
        rows.append((info["depth_m"] * 1e3, obs[3], obs[5], obs[1] * 1e3, (a[1] + 1) / 2 * 0.21, info["layer"]))
        if term or trunc:
            break
    env.close()
    d, f, m, v, trig, layer = map(np.array, zip(*rows))
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    colours = {2: "#ebe1c8", 3: "#cda56e", 4: "#ebe1c8", 5: "#fac8be", 6: "#c82828"}
    for ax in axes:
        for k in range(len(d) - 1):
            if layer[k] in colours:
                ax.axvspan(d[k], d[k + 1], color=colours[int(layer[k])], alpha=0.5, lw=0)
    for ax, y, label in zip(axes, (f, m, v, trig), ("thrust [N]", "torque [N·m]", "feed [mm/s]", "trigger [rad]")):
        ax.plot(d, y, lw=1.0, color="k")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("depth [mm] (shaded: cortex, medulla, soft tissue, critical structure)")
    axes[0].set_title(f"FeedControl, held-out seed {seed}: success={info['success']}, overshoot {info['overshoot_m'] * 1e3:.2f} mm")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args) -> int:
    task = getattr(args, "task", "FeedControl")
    if getattr(args, "detector", None) and task != "Breakthrough":
        raise SystemExit("--detector adds a breakthrough detector to the Breakthrough table: use it with --task Breakthrough")
    out = pathlib.Path(args.out or ("out/train" if task == "FeedControl" else "out/train-breakthrough"))
    with Server() as server:
        result = train(args.timesteps, args.num_envs, args.seed, out, args.algo, server=server, task=task)
        print(
            f"trained {result['timesteps']} steps in {result['wall_s']:.0f} s "
            f"({result['timesteps'] / result['wall_s']:,.0f} steps/s); model at {out / 'model.zip'}"
        )
        if not args.eval_episodes:
            return 0
        if task == "Breakthrough":
            from ..eval import detectors as det
            from . import supervised

            learned: dict[str, Any] = {"ppo": result["model"]}
            for path in getattr(args, "detector", None) or []:
                d = supervised.load(path)
                learned[d.name] = d
            benchmarks = detector_benchmarks(learned, args.eval_episodes, server=server)
            table = {latency: b.summary for latency, b in benchmarks.items()}
            print(format_detector_table(table))
            (out / "evaluation.json").write_text(
                json.dumps(
                    {"timesteps": result["timesteps"], "wall_s": result["wall_s"], "held_out_seed": HELD_OUT_SEED, "table": table}, indent=2
                )
            )
            # The robotic latency's records: every detector on the same held-out bones.
            det.plot_overshoot(benchmarks[f"{LATENCIES_S[0]:g}"], out / "overshoot.png")
            det.plot_trace(["kalman", *learned.values()], out / "trace.png", seed=HELD_OUT_SEED, server=server)
        else:
            table = evaluation_table(result["model"], args.eval_episodes, server=server, progress=True)
            print(format_table(table))
            (out / "evaluation.json").write_text(
                json.dumps({"timesteps": result["timesteps"], "wall_s": result["wall_s"], "table": table}, indent=2)
            )
            plot_episode(result["model"], out / "episode.png", server=server)
    return 0
