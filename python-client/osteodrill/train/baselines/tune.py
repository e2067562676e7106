"""``baselines tune``: an Optuna study of one algorithm's hyperparameters on one task, scored on
validation bones (:data:`osteodrill.train.curves.CURVE_SEED` on: never the table's held-out
bones), starting from the shipped entry. It prints the best trial's entry in rl-zoo3's format;
copying it into the shipped file (and setting ``osteodrill_tuned``) is a reviewed change, not
something the study does.

The study is kept in an Optuna journal file: run the command again and it goes on with the
trials it has.
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable
from typing import Any

from ...core.server import Server
from ...envs.gym import env_id
from . import hyperparams as hps

#: Each algorithm's search space around the shipped entry: name → how a trial draws it.
_LR = ("learning_rate", lambda t: t.suggest_float("learning_rate", 1e-5, 3e-3, log=True))
_GAMMA = ("gamma", lambda t: t.suggest_categorical("gamma", [0.99, 0.995, 0.999]))
SPACES: dict[str, list[tuple[str, Callable[[Any], Any]]]] = {
    "ppo": [
        _LR,
        _GAMMA,
        ("n_epochs", lambda t: t.suggest_categorical("n_epochs", [3, 5, 10])),
        ("ent_coef", lambda t: t.suggest_float("ent_coef", 1e-8, 1e-2, log=True)),
        ("clip_range", lambda t: t.suggest_categorical("clip_range", [0.1, 0.2, 0.3])),
        ("batch_size", lambda t: t.suggest_categorical("batch_size", [1024, 2048, 4096])),
    ],
    "a2c": [
        _LR,
        _GAMMA,
        ("n_steps", lambda t: t.suggest_categorical("n_steps", [5, 8, 16, 32])),
        ("ent_coef", lambda t: t.suggest_float("ent_coef", 1e-8, 1e-2, log=True)),
    ],
    "sac": [
        _LR,
        _GAMMA,
        ("gradient_steps", lambda t: t.suggest_categorical("gradient_steps", [1, 2, 4])),
        ("batch_size", lambda t: t.suggest_categorical("batch_size", [128, 256, 512])),
        ("tau", lambda t: t.suggest_categorical("tau", [0.005, 0.01, 0.02])),
    ],
    "td3": [
        _LR,
        _GAMMA,
        ("gradient_steps", lambda t: t.suggest_categorical("gradient_steps", [1, 2, 4])),
        ("noise_std", lambda t: t.suggest_categorical("noise_std", [0.05, 0.1, 0.2])),
    ],
    "dqn": [
        _LR,
        _GAMMA,
        ("exploration_fraction", lambda t: t.suggest_categorical("exploration_fraction", [0.05, 0.1, 0.2])),
        ("target_update_interval", lambda t: t.suggest_categorical("target_update_interval", [1000, 5000, 10000])),
        ("batch_size", lambda t: t.suggest_categorical("batch_size", [64, 128, 256])),
    ],
    "recurrentppo": [
        _LR,
        _GAMMA,
        ("n_epochs", lambda t: t.suggest_categorical("n_epochs", [3, 5, 10])),
        ("ent_coef", lambda t: t.suggest_float("ent_coef", 1e-8, 1e-2, log=True)),
    ],
}
SPACES["tqc"] = SPACES["sac"]
SPACES["qrdqn"] = SPACES["dqn"]


def _optuna():
    try:
        import optuna
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError("baselines tune needs optuna: pip install 'osteodrill[baselines]'", name="optuna") from e
    return optuna


def tune(
    task: str,
    algo: str,
    trials: int,
    timesteps: int,
    storage: str | pathlib.Path,
    seed: int = 0,
    episodes: int = 200,
    server: Server | None = None,
    overrides: dict[str, Any] | None = None,
    say: Callable[[str], Any] = print,
) -> dict[str, Any]:
    """Runs trials until the study in ``storage`` has ``trials`` finished ones; each trains
    ``algo`` for ``timesteps`` (seed ``seed``, the shipped entry with the trial's draws and
    ``overrides``) and is scored (:func:`osteodrill.train.curves.score`: FeedControl's
    success, Breakthrough's episode score) on ``episodes`` validation bones. Returns the best
    trial's value, its draws and the entry they make."""
    from contextlib import nullcontext

    from ..curves import score
    from .runner import train_row

    optuna = _optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = pathlib.Path(storage)
    storage.parent.mkdir(parents=True, exist_ok=True)
    backend = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage)))
    eid = env_id(task)
    study = optuna.create_study(
        study_name=f"{eid}/{algo}/{timesteps}",
        storage=backend,
        load_if_exists=True,
        direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=seed),
    )
    space = SPACES[algo]
    with nullcontext(server) if server is not None else Server() as srv:

        def objective(trial) -> float:
            drawn = {name: draw(trial) for name, draw in space}
            row = train_row(
                task,
                algo,
                seed,
                srv,
                timesteps=timesteps,
                eval_episodes=0,
                curve_points=1,
                curve_episodes=episodes,
                overrides={**(overrides or {}), **drawn},
            )
            last = dict(row["curve"][-1])
            if task == "Breakthrough" and last["overshoot_mean_mm"] != last["overshoot_mean_mm"]:
                last["overshoot_mean_mm"] = 0.0  # every episode a false alarm: no overshoot to count
            value = float(score(task, last))
            say(f"trial {trial.number}: {value:.4f} with {drawn}")
            return value

        done = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
        if done < trials:
            study.optimize(objective, n_trials=trials - done)
    best = study.best_trial
    entry = {**hps.load(algo, eid), **(overrides or {}), **best.params}
    return {"value": best.value, "params": best.params, "entry": entry, "trials": len(study.trials), "study": study.study_name}


def as_yaml(env: str, entry: dict[str, Any]) -> str:
    """``entry`` as the shipped file's entry for ``env`` (rl-zoo3's format)."""
    yaml = hps._yaml()
    return yaml.safe_dump({env: entry}, sort_keys=False, default_flow_style=False)
