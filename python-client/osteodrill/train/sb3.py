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
Breakthrough-v5's are of order one already and go in as they are. Requires the ``sb3`` extra.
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
from ..envs.gym import env_id
from ..envs.sb3 import OsteodrillVecEnv

# Re-exported: the table's sites, columns and held-out seeds under the old name osteodrill.training too.
from ..eval.tables import COLUMNS, HELD_OUT_SEED, SITES  # noqa: F401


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
        # SB3 steps whole rollouts (n_steps in each env): the steps it will take, not those asked.
        rollout = getattr(self.model, "n_steps", 1) * self.training_env.num_envs
        total = -(-(self.locals["total_timesteps"] - self.model.num_timesteps) // rollout) * rollout
        self.bar = progress_bar(total, "train", "step")

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class HeldOutCurve(BaseCallback):
    """Adds a point to a :class:`~osteodrill.train.curves.Curve` at the end of each rollout
    where one is due (and at the end of training)."""

    def __init__(self, curve, policy):
        super().__init__()
        self.curve, self.policy = curve, policy

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if self.curve.due(self.num_timesteps):
            self.curve.point(lambda: self.policy(self.model), self.num_timesteps)

    def _on_training_end(self) -> None:
        if not self.curve.rows or self.curve.rows[-1]["steps"] < self.num_timesteps:
            self.curve.point(lambda: self.policy(self.model), self.num_timesteps)


def learn(model, timesteps: int, callbacks=(), progress: bool | str = True):
    """``model.learn`` with progress: ``True``, SB3's progress bar (tqdm and rich, in the sb3
    extra) on a terminal and :class:`ProgressLines` off it (a log keeps a redrawn bar as
    hundreds of lines); ``"bar"``, SB3's bar wherever stderr goes; ``False``, none."""
    if progress not in (True, False, "bar"):
        raise ValueError(f"progress must be True, False or 'bar', got {progress!r}")
    bar = progress == "bar" or (progress is True and interactive())
    extra = [ProgressLines()] if progress is True and not bar else []
    return model.learn(total_timesteps=timesteps, callback=CallbackList([*callbacks, *extra]), progress_bar=bar)


def train(
    timesteps: int,
    num_envs: int = 64,
    seed: int = 0,
    out: str | pathlib.Path = "out/train",
    algo: str = "ppo",
    checkpoint_every: int = 500_000,
    server: Server | None = None,
    progress: bool | str = True,
    task: str = "FeedControl",
    curve=None,
    torch_threads: int = 1,
    **ppo_kwargs,
) -> dict[str, Any]:
    """Trains and saves a model; returns the model, its learning curve and the wall time.
    ``ppo_kwargs`` override the PPO settings of :func:`ppo`. ``curve``: a
    :class:`~osteodrill.train.curves.Curve` to add held-out points to (its evaluations are
    not counted in ``wall_s``). ``torch_threads``: torch's threads in the updates (one
    while the server steps)."""
    import torch

    from .vector_ppo import _threads

    if algo != "ppo":
        raise ValueError(f"only --algo ppo is supported, got {algo!r}")
    # One intra-op thread while the server steps (it needs the cores); reproducible on the
    # same machine for a given torch_threads.
    torch.set_num_threads(1)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with server_or_shared(server) as server:
        env = make_env(num_envs, seed, server, task=task)
        model = ppo(env, seed, str(out / "tensorboard"), task=task, **ppo_kwargs)
        rollouts = LearningCurve()
        checkpoints = CheckpointCallback(
            save_freq=max(1, checkpoint_every // num_envs), save_path=str(out / "checkpoints"), name_prefix=algo
        )
        if torch_threads != 1:
            update = model.train

            def train_threaded() -> None:
                with _threads(torch_threads):
                    update()

            model.train = train_threaded  # type: ignore[method-assign]
        callbacks: list[BaseCallback] = [rollouts, checkpoints]
        if curve is not None:
            obs_space = observation_space(task, server)
            callbacks.append(HeldOutCurve(curve, lambda m: m if task == "Breakthrough" else ScaledPolicy(m, obs_space)))
            # The run's model is its best point on the validation bones (the table's are others).
            curve.on_best = lambda _: model.save(out / "model.zip")
        start = time.monotonic()
        learn(model, timesteps, callbacks, progress)
        wall = time.monotonic() - start - (curve.paused_s if curve is not None else 0.0)
        steps = model.num_timesteps
        model.save(out / "model_last.zip")
        if curve is None or curve.best is None:
            model.save(out / "model.zip")
        env.close()
    with open(out / "learning_curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["timesteps", "mean_return", "success_rate", "episodes"])
        w.writerows(rollouts.rows)
    plot_learning_curve(rollouts.rows, out / "learning_curve.png", f"PPO on {env_id(task)}")
    if curve is not None and curve.best is not None:
        import stable_baselines3 as sb3

        model = sb3.PPO.load(out / "model.zip", device="cpu")
    return {"model": model, "curve": rollouts.rows, "wall_s": wall, "timesteps": steps}


def plot_learning_curve(rows, path, title: str = f"PPO on {env_id('FeedControl')}") -> None:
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


def evaluation_table(model, episodes: int = 1000, sites=SITES, server: Server | None = None, progress: bool = False):
    """:func:`osteodrill.train.report.evaluation_table` of an SB3 model (or anything with
    ``predict`` over *scaled* FeedControl observations)."""
    from .report import evaluation_table as table

    return table(ScaledPolicy(model, observation_space("FeedControl", server)), episodes, sites, server, progress)


def progress_of(args) -> bool | str:
    """The progress ``train``'s flags ask for (:func:`learn`): none with ``--quiet``, SB3's bar
    with ``--progress-bar``, else the bar on a terminal and a few lines off it."""
    if getattr(args, "quiet", None):
        return False
    return "bar" if getattr(args, "progress_bar", None) else True


def main(args) -> int:
    from .curves import Curve
    from .report import report

    task = getattr(args, "task", "FeedControl")
    out = pathlib.Path(args.out or ("out/train" if task == "FeedControl" else "out/train-breakthrough"))
    with Server(threads=args.threads) as server:
        curve = Curve(task, server, every_steps=max(1, args.timesteps // args.curve_points), episodes=args.curve_episodes)
        result = train(
            args.timesteps,
            args.num_envs,
            args.seed,
            out,
            args.algo,
            server=server,
            task=task,
            curve=curve,
            torch_threads=args.torch_threads,
            progress=progress_of(args),
        )
        label = args.label or f"SB3 PPO, {args.num_envs} envs, seed {args.seed}"
        run = {
            "label": label,
            "task": task,
            "backend": "sb3",
            "seed": args.seed,
            "timesteps": result["timesteps"],
            "wall_s": result["wall_s"],
            "threads": {"server": args.threads, "torch_update": args.torch_threads},
        }
        (out / "run.json").write_text(json.dumps(run, indent=2))
        curve.write(out, label)
        print(
            f"trained {result['timesteps']} steps in {result['wall_s']:.0f} s "
            f"({result['timesteps'] / result['wall_s']:,.0f} steps/s); model at {out / 'model.zip'} ({curve.said_best('model_last.zip')})"
        )
        if args.eval_episodes:
            model = result["model"]
            policy = model if task == "Breakthrough" else ScaledPolicy(model, observation_space(task, server))
            report(
                task, policy, result, out, server, args.eval_episodes, getattr(args, "detector", None) or [], progress_of(args) is not False
            )
    return 0
