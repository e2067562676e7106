"""``baselines offline``: behaviour cloning and IQL trained on Minari datasets of the table's
references (no environment step while training), evaluated on the tables' held-out bones like
every other row, one JSON line per (algorithm, dataset, seed) in the same results file.

The datasets of each task (:data:`DATASETS`), recorded once by
:func:`~osteodrill.train.baselines.runner.write_dataset` into the datasets root and loaded
from there afterwards:

- ``expert``: every episode of the shipped learned policy (FeedControl: ``feed_control_ppo``;
  Breakthrough: ``shipped_supervised``);
- ``mixed``: the first half of the expert's episodes and as many of a weak policy's
  (FeedControl: ``random``; Breakthrough: ``none``, the hand drilling through unstopped).

The methods (:data:`METHODS`):

- ``bc``: the action regressed on the observation (FeedControl: tanh output, squared error;
  Breakthrough: the stop's logits, cross-entropy).
- ``iql``: implicit Q-learning (Kostrikov et al. 2021) with TorchRL's ``IQLLoss`` (FeedControl)
  and ``DiscreteIQLLoss`` (Breakthrough), at the paper's locomotion settings: expectile 0.7,
  temperature 3, two Q networks with soft-updated targets (τ = 0.005).

Both see observations standardised by the dataset's own mean and deviation (kept with the
policy), through two hidden layers of 256, Adam at 3e-4 on minibatches of 256. IQL's rewards
are scaled as the paper scales locomotion data (:func:`reward_scale`). Each row is
deterministic per seed on one machine (torch on one thread, its seed and the minibatches'
from the row's seed).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ...core.server import Server
from ...envs.gym import env_id
from ...eval.tables import HELD_OUT_SEED
from . import runner

#: The datasets of each task: name → [(reference policy, share of its episodes used)].
DATASETS: dict[str, dict[str, list[tuple[str, float]]]] = {
    "FeedControl": {"expert": [("feed_control_ppo", 1.0)], "mixed": [("feed_control_ppo", 0.5), ("random", 0.5)]},
    "Breakthrough": {"expert": [("shipped_supervised", 1.0)], "mixed": [("shipped_supervised", 0.5), ("none", 0.5)]},
}

METHODS = ("bc", "iql")

#: Episodes recorded per reference policy (the expert dataset's size), and the gradient steps
#: per row (``baselines offline``'s defaults): IQL on FeedControl's expert data reaches the
#: expert's success within them, in about five minutes on one core.
DEFAULT_EPISODES = 200
DEFAULT_STEPS = 10_000

#: How far inside ±1 IQL's actor sees the data's actions.
ACTION_EPS = 1e-4

#: The settings every row shares (recorded in its ``hyperparams_values``).
SETTINGS: dict[str, Any] = {
    "hidden": [256, 256],
    "learning_rate": 3e-4,
    "batch_size": 256,
    "gamma": 0.99,
    "expectile": 0.7,
    "temperature": 3.0,
    "tau": 0.005,
}


# ---------------------------------------------------------------- data


def load_or_record(task: str, policy: str, episodes: int, root: str) -> Any:
    """The Minari dataset of ``episodes`` episodes of ``policy`` on ``task`` under ``root``,
    recorded now if it is not there (episode k from seed k)."""
    from ...eval.datasets import minari_id, use_root

    use_root(root)
    import minari
    from minari.storage import get_dataset_path

    did = minari_id(task, f"{policy}-{episodes}")
    if get_dataset_path(did).exists():
        ds = minari.load_dataset(did)
        if ds.total_episodes != episodes:
            raise ValueError(f"{get_dataset_path(did)} has {ds.total_episodes} episodes, not {episodes}: delete it to record it again")
        return ds
    ds, _ = runner.write_dataset(task, policy, episodes, 0, str(root), did)
    return ds


def transitions(parts: Sequence[tuple[Any, int]]) -> dict[str, np.ndarray]:
    """The transitions of the first ``n`` episodes of each Minari dataset in ``parts``:
    ``obs``, ``action``, ``reward``, ``next_obs``, ``terminated`` (a truncated episode's last
    step bootstraps from its next observation, as any other non-terminal step) and
    ``episode``, the index of the episode each came from; and, one per episode,
    ``episode_success`` (the task's success at its last step)."""
    keys = ("obs", "action", "reward", "next_obs", "terminated", "episode", "episode_success")
    cols: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    episode = 0
    for ds, n in parts:
        for ep in ds.iterate_episodes(list(range(n))):
            obs = np.asarray(ep.observations, dtype=np.float32)
            cols["episode"].append(np.full(len(obs) - 1, episode))
            cols["episode_success"].append(np.array([bool(ep.infos["success"][-1])]))
            episode += 1
            cols["obs"].append(obs[:-1])
            cols["next_obs"].append(obs[1:])
            cols["action"].append(np.asarray(ep.actions))
            cols["reward"].append(np.asarray(ep.rewards, dtype=np.float32))
            cols["terminated"].append(np.asarray(ep.terminations, dtype=bool))
    return {k: np.concatenate(v) for k, v in cols.items()}


def _returns(data: Mapping[str, np.ndarray]) -> np.ndarray:
    """Each episode's return (the sum of its transitions' rewards)."""
    return np.bincount(data["episode"], weights=data["reward"])


def describe(data: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """A dataset's size and score: episodes, transitions, the mean episode return and the
    share of its episodes that were a success."""
    returns = _returns(data)
    return {
        "episodes": len(returns),
        "transitions": len(data["obs"]),
        "mean_return": float(returns.mean()),
        "success_rate": float(np.mean(data["episode_success"])),
    }


def reward_scale(data: Mapping[str, np.ndarray]) -> float:
    """IQL's reward scale for locomotion data (Kostrikov et al. 2021, as CORL and d3rlpy apply
    it): 1000 over the spread of the dataset's episode returns, so that the advantages the
    temperature multiplies are of the same order whatever the task's reward units. 1 where
    every episode returned the same."""
    returns = _returns(data)
    spread = float(returns.max() - returns.min())
    return 1000.0 / spread if spread > 0 else 1.0


def _check_dataset(task: str, name: str) -> None:
    if name not in DATASETS[task]:
        raise ValueError(f"--dataset {name}: {task}'s are {', '.join(DATASETS[task])}")


def dataset(task: str, name: str, episodes: int, root: str) -> tuple[dict[str, np.ndarray], list[str]]:
    """The transitions of the dataset ``name`` of ``task`` (:data:`DATASETS`) and the Minari
    ids they came from."""
    _check_dataset(task, name)
    parts, ids = [], []
    for policy, share in DATASETS[task][name]:
        ds = load_or_record(task, policy, episodes, root)
        parts.append((ds, max(1, int(round(share * episodes)))))
        ids.append(ds.spec.dataset_id)
    return transitions(parts), ids


# ---------------------------------------------------------------- the learners


def _mlp(inputs: int, outputs: int, hidden: Sequence[int]):
    from torch import nn

    layers: list = []
    for h in hidden:
        layers += [nn.Linear(inputs, h), nn.ReLU()]
        inputs = h
    return nn.Sequential(*layers, nn.Linear(inputs, outputs))


class OfflinePolicy:
    """A trained actor as a batch policy over raw observations (for :func:`osteodrill.evaluate`
    and, as ``takes_observation``, a Breakthrough detector): standardise, then the actor's
    deterministic action. FeedControl: tanh of the first ``actions`` outputs (BC's action;
    IQL's TanhNormal location, its scales after it); Breakthrough: the likelier of go on (0)
    and stop (1)."""

    takes_observation = True

    def __init__(self, net, mean: np.ndarray, std: np.ndarray, actions: int | None, name: str):
        self.net, self.mean, self.std, self.actions, self.name = net, mean, std, actions, name

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch

        x = torch.as_tensor((np.asarray(obs, dtype=np.float32) - self.mean) / self.std)
        with torch.no_grad():
            out = self.net(x)
        if self.actions is None:
            return out.argmax(-1).numpy()
        return torch.tanh(out[..., : self.actions]).numpy().astype(np.float32)


def _batches(n: int, steps: int, size: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        yield rng.integers(0, n, size=size)


def train_bc(data: Mapping[str, np.ndarray], discrete: bool, steps: int, seed: int, settings: Mapping[str, Any] = SETTINGS):
    """Behaviour cloning: the actor network (standardised observation → action), trained for
    ``steps`` minibatches."""
    import torch
    import torch.nn.functional as F

    torch.manual_seed(seed)
    obs = torch.as_tensor(data["obs"])
    act = torch.as_tensor(data["action"])
    outputs = 2 if discrete else act.shape[-1]
    net = _mlp(obs.shape[-1], outputs, settings["hidden"])
    opt = torch.optim.Adam(net.parameters(), lr=settings["learning_rate"])
    for idx in _batches(len(obs), steps, settings["batch_size"], seed):
        i = torch.as_tensor(idx)
        out = net(obs[i])
        loss = F.cross_entropy(out, act[i].long().reshape(-1)) if discrete else F.mse_loss(torch.tanh(out), act[i].float())
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net


def train_iql(data: Mapping[str, np.ndarray], discrete: bool, steps: int, seed: int, settings: Mapping[str, Any] = SETTINGS):
    """IQL with TorchRL's losses; returns the actor's network (FeedControl: its outputs are the
    TanhNormal's location, then its scale before NormalParamExtractor's softplus)."""
    import torch
    from tensordict import TensorDict
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.data import Bounded, Categorical
    from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import DiscreteIQLLoss, IQLLoss, SoftUpdate

    torch.manual_seed(seed)
    obs = torch.as_tensor(data["obs"])
    nxt = torch.as_tensor(data["next_obs"])
    reward = torch.as_tensor(data["reward"]).reshape(-1, 1)
    terminated = torch.as_tensor(data["terminated"]).reshape(-1, 1)
    d, hidden = obs.shape[-1], settings["hidden"]
    if discrete:
        act = torch.as_tensor(data["action"]).long().reshape(-1)
        net = _mlp(d, 2, hidden)
        actor = ProbabilisticActor(
            TensorDictModule(net, in_keys=["observation"], out_keys=["logits"]),
            in_keys=["logits"],
            spec=Categorical(2),
            distribution_class=torch.distributions.Categorical,
        )
        qvalue = TensorDictModule(_mlp(d, 2, hidden), in_keys=["observation"], out_keys=["state_action_value"])
        value = ValueOperator(_mlp(d, 1, hidden), in_keys=["observation"], out_keys=["state_value"])
        loss = DiscreteIQLLoss(
            actor, qvalue, value, action_space="categorical", expectile=settings["expectile"], temperature=settings["temperature"]
        )
    else:
        # Inside the TanhNormal's open support: a saturated action (most of a bang-bang
        # expert's) has log-probability -inf at ±1 exactly, and the actor's loss is NaN.
        act = torch.as_tensor(data["action"]).float().clamp(-1 + ACTION_EPS, 1 - ACTION_EPS)
        a = act.shape[-1]
        net = _mlp(d, 2 * a, hidden)
        actor = ProbabilisticActor(
            TensorDictModule(nn.Sequential(net, NormalParamExtractor()), in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=Bounded(-torch.ones(a), torch.ones(a), (a,)),
            distribution_class=TanhNormal,
        )

        class Q(nn.Module):
            def __init__(self):
                super().__init__()
                self.net = _mlp(d + a, 1, hidden)

            def forward(self, o, u):
                return self.net(torch.cat([o, u], -1))

        qvalue = ValueOperator(Q(), in_keys=["observation", "action"], out_keys=["state_action_value"])
        value = ValueOperator(_mlp(d, 1, hidden), in_keys=["observation"], out_keys=["state_value"])
        loss = IQLLoss(actor, qvalue, value, expectile=settings["expectile"], temperature=settings["temperature"])
    loss.make_value_estimator(gamma=settings["gamma"])
    target = SoftUpdate(loss, tau=settings["tau"])
    opt = torch.optim.Adam(loss.parameters(), lr=settings["learning_rate"])
    for idx in _batches(len(obs), steps, settings["batch_size"], seed):
        i = torch.as_tensor(idx)
        n = len(i)
        batch = TensorDict(
            {
                "observation": obs[i],
                "action": act[i],
                ("next", "observation"): nxt[i],
                ("next", "reward"): reward[i],
                ("next", "terminated"): terminated[i],
                ("next", "done"): terminated[i],
            },
            batch_size=[n],
        )
        out = loss(batch)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]
        opt.zero_grad()
        total.backward()
        opt.step()
        target.step()
    return net


LEARNERS: dict[str, Callable[..., Any]] = {"bc": train_bc, "iql": train_iql}


# ---------------------------------------------------------------- rows


def offline_row(
    task: str,
    method: str,
    name: str,
    seed: int,
    server: Server,
    data: Mapping[str, np.ndarray],
    ids: Sequence[str],
    steps: int = DEFAULT_STEPS,
    eval_episodes: int | None = None,
    eval_seed: int = HELD_OUT_SEED,
) -> dict[str, Any]:
    """Trains ``method`` on the transitions ``data`` (the dataset ``name``) and returns its row."""
    import importlib.metadata

    import torch

    torch.set_num_threads(1)
    discrete = task == "Breakthrough"
    mean = data["obs"].mean(axis=0)
    # A constant feature (a sensor that never moved in the data) is left unscaled, not divided by 0.
    sd = data["obs"].std(axis=0)
    std = np.where(sd > 1e-6, sd, 1.0).astype(np.float32)
    scale = reward_scale(data) if method == "iql" else 1.0
    scaled = {**data, "obs": (data["obs"] - mean) / std, "next_obs": (data["next_obs"] - mean) / std, "reward": data["reward"] * scale}
    start = time.monotonic()
    net = LEARNERS[method](scaled, discrete, steps, seed)
    wall = time.monotonic() - start
    policy = OfflinePolicy(net, mean.astype(np.float32), std, None if discrete else data["action"].shape[-1], method)
    episodes = runner.EVAL_EPISODES[task] if eval_episodes is None else eval_episodes
    start = time.monotonic()
    metrics = runner.evaluate_policy(task, lambda n: policy, episodes, server, eval_seed) if episodes else {}
    library = "torchrl" if method == "iql" else "torch"
    return {
        "task": task,
        "env_id": env_id(task),
        "algo": method,
        "kind": "offline",
        "library": library,
        "library_version": importlib.metadata.version(library),
        "hyperparams": name,
        "hyperparams_file": None,
        "hyperparams_values": {**SETTINGS, "reward_scale": scale},
        "datasets": list(ids),
        "dataset": describe(data),
        "seed": seed,
        "timesteps": steps,
        "env_steps": int(len(data["obs"])),
        "finished": True,
        "stopped_by": None,
        "wall_s": wall,
        "eval_wall_s": time.monotonic() - start,
        "curve_wall_s": 0.0,
        "machine": runner.machine(),
        "eval": runner.eval_record(task, episodes, eval_seed),
        "metrics": metrics,
        "curve": [],
        "osteodrill_version": runner._version("osteodrill"),
    }


def run(
    task: str,
    methods: Sequence[str],
    names: Sequence[str],
    seeds: Sequence[int],
    root: str,
    results=runner.RESULTS,
    episodes: int = DEFAULT_EPISODES,
    steps: int = DEFAULT_STEPS,
    eval_episodes: int | None = None,
    server: Server | None = None,
    say: Callable[[str], Any] = print,
    eval_seed: int = HELD_OUT_SEED,
) -> list[dict[str, Any]]:
    """Every (method, dataset, seed) not yet in ``results``, trained and appended as it
    finishes (the same resuming as :func:`runner.run`). Returns the rows written."""
    from contextlib import nullcontext

    for m in methods:
        if m not in METHODS:
            raise ValueError(f"--algo {m}: the offline methods are {', '.join(METHODS)}")
    for name in names:
        _check_dataset(task, name)
    eid = env_id(task)
    done = {runner.key(r) for r in runner.read(results)}
    written: list[dict[str, Any]] = []
    with nullcontext(server) if server is not None else runner.own_server() as srv:
        for name in names:
            data, ids = None, None
            for method in methods:
                for seed in seeds:
                    k = runner.run_key(eid, method, name, seed, steps, eval_seed)
                    if k in done:
                        say(f"{eid} {method} ({name}) seed {seed}: in {results} already, skipped")
                        continue
                    if data is None:
                        data, ids = dataset(task, name, episodes, root)
                    say(f"{eid} {method} ({name}, {len(data['obs']):,} transitions) seed {seed}: {steps} gradient steps")
                    row = offline_row(task, method, name, seed, srv, data, ids, steps, eval_episodes, eval_seed)
                    runner.append(results, row)
                    done.add(runner.key(row))
                    written.append(row)
                    say(f"{eid} {method} ({name}) seed {seed}: {runner.headline(row)} ({row['wall_s']:.0f} s training) → {results}")
    return written
