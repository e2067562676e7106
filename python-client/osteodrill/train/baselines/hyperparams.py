"""The shipped hyperparameters (``osteodrill/train/hyperparams/<algo>.yml``, rl-baselines3-zoo's
format, keyed by the Gymnasium id) as the runner builds an algorithm from them.

Two sets per (algorithm, task): ``"zoo"`` (the file's entry as it is: ``"zoo-tuned"`` once an
Optuna study chose it, ``"zoo-untuned"`` before, as the file's ``osteodrill_tuned`` says) and
``"sb3-defaults"`` (the same environment: envs, wrappers, normalisation, ``env_kwargs``,
budget; every algorithm argument at the library's own default).
"""

from __future__ import annotations

import copy
import importlib
import pathlib
from typing import Any

#: Where the YAML files are (in the package, so that ``--conf-file`` can name them).
DIRECTORY = pathlib.Path(__file__).resolve().parent.parent / "hyperparams"

#: osteodrill's algorithm names: (library's distribution, module, class, the zoo's file stem).
ALGORITHMS: dict[str, tuple[str, str, str, str]] = {
    "ppo": ("stable-baselines3", "stable_baselines3", "PPO", "ppo"),
    "a2c": ("stable-baselines3", "stable_baselines3", "A2C", "a2c"),
    "sac": ("stable-baselines3", "stable_baselines3", "SAC", "sac"),
    "td3": ("stable-baselines3", "stable_baselines3", "TD3", "td3"),
    "dqn": ("stable-baselines3", "stable_baselines3", "DQN", "dqn"),
    "tqc": ("sb3-contrib", "sb3_contrib", "TQC", "tqc"),
    "qrdqn": ("sb3-contrib", "sb3_contrib", "QRDQN", "qrdqn"),
    "recurrentppo": ("sb3-contrib", "sb3_contrib", "RecurrentPPO", "ppo_lstm"),
}

#: The learned algorithms of each task (FeedControl's action is continuous, Breakthrough's discrete).
TASK_ALGORITHMS = {
    "FeedControl": ("ppo", "a2c", "sac", "td3", "tqc"),
    "Breakthrough": ("ppo", "a2c", "dqn", "qrdqn", "recurrentppo"),
}

#: The entry's keys that set the environment and the budget, not the algorithm: what
#: ``"sb3-defaults"`` keeps.
ENV_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "env_wrapper", "vec_env_wrapper", "env_kwargs", "frame_stack")

SETS = ("zoo", "sb3-defaults")


def path(algo: str) -> pathlib.Path:
    """The YAML file of ``algo`` (an osteodrill name, a key of :data:`ALGORITHMS`)."""
    return DIRECTORY / f"{ALGORITHMS[algo][3]}.yml"


def _yaml():
    try:
        import yaml
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError("the shipped hyperparameters need PyYAML: pip install 'osteodrill[baselines]'", name="yaml") from e
    return yaml


def entry(algo: str, env_id: str) -> tuple[dict[str, Any], bool]:
    """The file's entry for ``env_id`` (a deep copy) and whether it is tuned."""
    data = _yaml().safe_load(path(algo).read_text())
    if env_id not in data:
        known = ", ".join(k for k in data if k.startswith("osteodrill/"))
        raise ValueError(f"{path(algo).name} has no entry for {env_id} (it has {known}): {algo} is not run on that task")
    return copy.deepcopy(data[env_id]), bool(data.get("osteodrill_tuned", {}).get(env_id, False))


def name_of(algo: str, env_id: str, which: str) -> str:
    """The name a row records for the set ``which`` (one of :data:`SETS`)."""
    if which == "sb3-defaults":
        return which
    if which != "zoo":
        raise ValueError(f"hyperparameters: {which!r} is not one of {', '.join(SETS)}")
    return "zoo-tuned" if entry(algo, env_id)[1] else "zoo-untuned"


def load(algo: str, env_id: str, which: str = "zoo") -> dict[str, Any]:
    """The entry as the YAML says it (the zoo's keys, JSON-able: what a row records)."""
    hp, _ = entry(algo, env_id)
    if which == "sb3-defaults":
        hp = {k: v for k, v in hp.items() if k in ENV_KEYS}
    elif which != "zoo":
        raise ValueError(f"hyperparameters: {which!r} is not one of {', '.join(SETS)}")
    return hp


def _policy_kwargs(text: str) -> dict[str, Any]:
    # The zoo writes them as Python ("dict(net_arch=[64, 64])") and evaluates them; here only
    # dict and torch.nn are in scope.
    import torch

    return eval(text, {"__builtins__": {}}, {"dict": dict, "nn": torch.nn, "True": True, "False": False})


def _schedule(value):
    """``lin_3e-4`` (the zoo's linear schedule from 3e-4 to 0) or a number."""
    if isinstance(value, str):
        kind, start = value.split("_")
        if kind != "lin":
            raise ValueError(f"schedule {value!r}: only lin_<value> is understood")
        initial = float(start)
        return lambda progress_remaining: progress_remaining * initial
    return value


def _import(dotted: str):
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module), name)


def model_kwargs(hp: dict[str, Any], num_actions: int | None = None) -> dict[str, Any]:
    """The algorithm's constructor arguments from an entry (the environment's keys taken
    out): the zoo's strings made objects, as its ``_preprocess_hyperparams`` makes them."""
    kwargs = {k: v for k, v in hp.items() if k not in ENV_KEYS}
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in kwargs:
            kwargs[key] = _schedule(kwargs[key])
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = _policy_kwargs(kwargs["policy_kwargs"])
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    noise = kwargs.pop("noise_type", None)
    std = kwargs.pop("noise_std", None)
    if noise is not None:
        import numpy as np
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        if num_actions is None:
            raise ValueError("noise_type needs the number of actions")
        cls = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}.get(noise.strip())
        if cls is None:
            raise ValueError(f"noise_type {noise!r}: normal or ornstein-uhlenbeck")
        kwargs["action_noise"] = cls(mean=np.zeros(num_actions), sigma=float(std) * np.ones(num_actions))
    for key in ("replay_buffer_class",):
        if isinstance(kwargs.get(key), str):
            kwargs[key] = _import(kwargs[key])
    return kwargs


def algorithm_class(algo: str):
    """The library class of ``algo`` (imported now: sb3-contrib's need the baselines extra)."""
    dist, module, cls, _ = ALGORITHMS[algo]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        extra = "baselines" if dist == "sb3-contrib" else "sb3"
        raise ModuleNotFoundError(f"--algo {algo} needs {dist}: pip install 'osteodrill[{extra}]'", name=module) from e
    return getattr(mod, cls)


def library_version(algo: str) -> tuple[str, str]:
    """The library's distribution name and installed version."""
    import importlib.metadata

    dist = ALGORITHMS[algo][0]
    return dist, importlib.metadata.version(dist)


def wrapper(dotted: str):
    """A ``vec_env_wrapper`` entry's class (``osteodrill.train.sb3.ScaleObservation``)."""
    return _import(dotted)
