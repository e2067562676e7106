"""A supervised stop head for a FeedControl policy: the last stage of ``train``'s torch route.

PPO learns when to feed, how fast and how hot, but it learns *when the hole is through* slowly
and unevenly: its policies drill on past a thin far wall (a pedicle's) into the structure
behind it. The information is in the observation: a classifier on the same 22 numbers,
trained on the environment's ground truth along the policy's own episodes, stops within the
tolerance far more often. So the route trains PPO, then fits that classifier — the *stop
head* — and the saved policy is the two together: the PPO's action, with the feed set to stop
(action 0 → −1, no feed) wherever the head's probability is above its threshold (and fed on
where its resume and hold rules, below, say the hole is not through).

- **Data.** The PPO policy drills ``episodes`` training bones (site presets drawn per episode, as
  PPO trained; seeds from :data:`STOP_SEED`) to the end of their first episode. Every 10 ms
  observation is a sample, labelled from the truth at that moment: 1 once the drill is
  :data:`MARGIN_M` past breakthrough completion, 0 before completion (a stop there is
  premature); the ones in between are left out, so the head learns to stop a little past
  completion rather than on its edge.
- **Threshold.** The policy with its head drills ``validation_episodes`` other bones (seeds
  from :data:`STOP_VALIDATION_SEED`) at each of :data:`THRESHOLDS`; the one with the most
  successes is kept; of equals, the one with the smallest mean overshoot, since the highest
  of equals stops latest past the exit, where a pedicle's far wall is thin. Not
  train-detector's rule (the lowest threshold no validation window passes before onset): a
  drill stops only after five periods held still, and the observations just short of
  completion look like those just past it, so that rule puts the threshold where the head
  never fires.
- **Resume.** A PPO sometimes stops in a long bone's medullary canal (no thrust, one hard layer
  felt: to it, a hole that may be through) and waits there until the episode is truncated.
  With ``resume`` on, a drill that is stopped (the last period's mean guide speed below
  :data:`STOPPED_M_S`), in bone, has felt one hard layer only, and that the head is sure is
  not through (probability below :data:`RESUME_BELOW`) is fed on at :data:`RESUME_FEED_M_S`,
  and the PPO takes over once it moves. Such a stop is not a pause that cools: the bone's
  thermal time constant is minutes against a 30 s episode. The hard-layer condition keeps the
  rule off a drill that stops past the far cortex while the head is still unsure (fed on, such
  drills necrose the bone). On by default (``fit(resume=...)``), and the thresholds are
  validated with it: without the stalls the validation batches end sooner (a batch steps
  until its longest episode ends).
- **Hold.** The PPO's own stops come early too: in the far cortex's exit cone, the lips still
  cutting, it sometimes sets the feed to stop where the head leans to "not through". With
  ``hold`` on, a drill in bone that has felt two hard layers or more, with
  ``resistance_fraction`` (about 1 in a cortex, falling to 0 as the lips leave the far one)
  above :data:`HOLD_RESISTANCE_FRACTION` and the head's probability below :data:`HOLD_BELOW`,
  is fed at no less than :data:`RESUME_FEED_M_S` (the resume rule's feed), whatever the PPO's:
  the whole far cortex down to the exit cone (the second layer counts once the resistance is
  back above 75 % of its peak, or above half of it and 3× its lowest since the near cortex),
  not the exit alone. The head's own stop overrides it. On by default, validated with the
  thresholds.
- **Deterministic.** The seeds, torch's generator and the fit's order follow ``seed``: the same
  seed and thread count give the same head, bit for bit, on one machine.

What each rule bought, measured: docs/results/training-history.md#the-stop-heads-rules and
docs/results/training-history.md#7-m-steps-against-8-m-and-the-heads-thresholds.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn

from ..core.server import Server
from ..envs.gym import env_id
from ..eval import baselines
from .supervised import classifier, fit_classifier, hidden_widths, probability

#: First training bone of the head (plus the run's seed × 10⁴): never the PPO's own
#: streams, the curve's or the table's (:data:`~osteodrill.eval.tables.HELD_OUT_SEED` = 10⁹).
STOP_SEED = 700_000_000
#: First validation bone of the head's threshold (plus the run's seed × 10⁴).
STOP_VALIDATION_SEED = 800_000_000
#: How far past breakthrough completion a sample counts as "through", m: the head learns
#: to stop just past completion, not on its edge (the success tolerance is 2 mm).
MARGIN_M = 0.3e-3
#: The feed action's "no feed" value.
NO_FEED = -1.0
#: The thresholds the validation bones choose among (1 − 10⁻ᵏ: the head's probabilities
#: crowd towards 1 past the exit). Below 0.999 premature stops take the place of late ones;
#: above 0.9999 the head stops later and never won; and each threshold costs 500 more
#: validation episodes (docs/results/training-history.md#the-stop-heads-rules).
THRESHOLDS = (0.999, 0.9999)
#: A drill counts as stopped below this mean guide speed over the last period, m/s (FeedControl's
#: ``stop_speed_m_s``, 1e-5).
STOPPED_M_S = 1e-5
#: The head's probability below which a stopped drill with one hard layer felt is resumed:
#: sure that the hole is not through (the thresholds that stop are 0.999 and above).
RESUME_BELOW = 1e-3
#: The feed a stopped drill is resumed at, m/s: a fifth of the largest, slow enough for the
#: PPO to take over before the far cortex.
RESUME_FEED_M_S = 1e-3
#: The head's probability below which the hold rule keeps a drill in the exit cone feeding:
#: more likely not through than through (the thresholds that stop are 0.999 and above).
HOLD_BELOW = 0.5
#: The share of the drill's lips still in bone above which a stop in the far cortex is
#: premature to the hold rule (``resistance_fraction``, the resistance over its peak so far:
#: about 1 in a cortex, falling to 0 as the lips leave the far one, 0 once all are out). Above
#: 0, so that a drill whose lips are all out is left to stop (at 0 the rule holds every drill
#: past two layers, and a held drill heats the bone).
HOLD_RESISTANCE_FRACTION = 0.03


@dataclasses.dataclass
class StopHead:
    """A classifier over the raw observation: standardised (``mean``, ``std``), an MLP, and
    a threshold on its probability; ``resume`` and ``hold``: those rules (the module's docs) on."""

    net: nn.Module
    mean: np.ndarray
    std: np.ndarray
    threshold: float
    resume: bool = False
    hold: bool = False

    def probability(self, obs: np.ndarray) -> np.ndarray:
        """Probability that the drill is past completion, per row, in float64 (where a
        threshold near 1 may sit: :func:`~osteodrill.train.supervised.probability`)."""
        return probability(self.net, ((np.asarray(obs, np.float32) - self.mean) / self.std).astype(np.float32))

    def apply(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``actions`` (a copy) with the feed set to stop on the rows where the head fires
        and, with ``resume`` or ``hold``, to at least :data:`RESUME_FEED_M_S` on the rows
        those rules feed on (where the head fires, its stop wins)."""
        a = np.array(actions, np.float32)
        p = self.probability(obs)
        o = np.asarray(obs)
        in_bone = o[:, baselines.DEPTH] > 0
        # hard_layers is a count (0, 1, 2, …): below 1.5 is "the near cortex only".
        near_only = o[:, baselines.HARD_LAYERS] < 1.5
        fed = np.zeros(len(a), dtype=bool)
        if self.resume:
            fed |= (o[:, baselines.FEED] < STOPPED_M_S) & in_bone & near_only & (p < RESUME_BELOW)
        if self.hold:
            fed |= in_bone & ~near_only & (o[:, baselines.RESISTANCE_FRACTION] > HOLD_RESISTANCE_FRACTION) & (p < HOLD_BELOW)
        a[fed, baselines.ACTION_FEED] = np.maximum(a[fed, baselines.ACTION_FEED], baselines.feed_action(RESUME_FEED_M_S))
        a[p > self.threshold, baselines.ACTION_FEED] = NO_FEED
        return a

    def state(self) -> dict[str, Any]:
        """What ``model.pt`` keeps of the head."""
        return {
            "state_dict": self.net.state_dict(),
            "hidden": hidden_widths(self.net),
            "mean": self.mean,
            "std": self.std,
            "threshold": self.threshold,
            "resume": self.resume,
            "hold": self.hold,
        }

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> StopHead:
        net = classifier(len(s["mean"]), tuple(s["hidden"]), "tanh")
        net.load_state_dict(s["state_dict"])
        net.eval()
        # A model.pt from before the resume or hold rule has no "resume" or "hold": its head
        # without it.
        return cls(
            net,
            np.asarray(s["mean"], np.float32),
            np.asarray(s["std"], np.float32),
            float(s["threshold"]),
            bool(s.get("resume", False)),
            bool(s.get("hold", False)),
        )


def rollouts(policy, seeds: list[int], server: Server, num_envs: int = 500, progress: bool = False) -> dict[str, np.ndarray]:
    """``policy`` on FeedControl's mixed bones, episode 0 of each seed, to its end: every
    observation with the truth at that moment (``x``; ``through``: past completion by
    :data:`MARGIN_M`; ``complete``; ``episode``: the seed's index). The seeds run in batches
    of ``num_envs``, side by side (:func:`_side_by_side`), and come back in seed order."""
    import gymnasium

    from ..core.progress import bar as progress_bar

    n = min(num_envs, len(seeds))
    bar = progress_bar(len(seeds), "stop head", "episode", progress)
    lock = threading.Lock()

    def batch(start: int) -> dict[str, np.ndarray]:
        chunk = seeds[start : start + n]
        envs = gymnasium.make_vec(env_id("FeedControl"), num_envs=n, server=server, bone={"site": "mixed"})
        out: dict[str, list[np.ndarray]] = {"x": [], "through": [], "complete": [], "episode": []}
        try:
            obs, _ = envs.reset(seed=chunk + [chunk[-1]] * (n - len(chunk)))
            active = np.zeros(n, dtype=bool)
            active[: len(chunk)] = True
            ids = np.arange(start, start + n)
            while active.any():
                obs, _, term, trunc, info = envs.step(policy(obs))
                # Next-step autoreset: a row's step after its end is a reset, not recorded.
                out["x"].append(obs[active])
                out["through"].append(info["overshoot_m"][active] > MARGIN_M)
                out["complete"].append(info["breakthrough_complete"][active])
                out["episode"].append(ids[active])
                ended = active & (term | trunc)
                with lock:
                    bar.update(int(ended[: len(chunk)].sum()))
                active &= ~(term | trunc)
        finally:
            envs.close()
        return {k: np.concatenate(v) for k, v in out.items()}

    try:
        parts = _side_by_side(batch, list(range(0, len(seeds), n)))
    finally:
        bar.close()
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _side_by_side(fn: Callable[[Any], Any], items: list) -> list:
    """``[fn(i) for i in items]``, each on its own thread. Each batch waits for its longest
    episode (a stall runs to the 30 s truncation), so one after another the head's batches
    spend most of their time on a few long tails; side by side the server steps them together
    and their tails overlap (the time saved: docs/results/training-history.md). Each result
    depends on its own item alone, so it is the same, bit for bit."""
    with concurrent.futures.ThreadPoolExecutor(max(1, len(items)), thread_name_prefix="osteodrill-stop-head") as pool:
        return list(pool.map(fn, items))


def fit(
    policy,
    server: Server,
    seed: int = 0,
    episodes: int = 2000,
    validation_episodes: int = 500,
    hidden: tuple[int, ...] = (128, 128),
    epochs: int = 5,
    batch_size: int = 1024,
    lr: float = 1e-3,
    resume: bool = True,
    hold: bool = True,
    progress: bool = False,
    fit_threads: Callable[[], contextlib.AbstractContextManager[Any]] = contextlib.nullcontext,
) -> tuple[StopHead, dict[str, Any]]:
    """The stop head of ``policy`` (see the module's docs) and a report: its threshold, the
    validation bones' share it stops within the tolerance of the policy's episodes, samples.
    ``resume``, ``hold``: the head's rules, on while its thresholds are validated.
    ``fit_threads``: the context torch's threads are set in for the fit alone (the episodes
    run in the caller's: the server needs the cores then)."""
    base = STOP_SEED + seed * 10_000
    data = rollouts(policy, list(range(base, base + episodes)), server, progress=progress)
    # Between completion and the margin: neither "stop" nor "go on" (left out of the fit).
    keep = data["through"] | ~data["complete"]
    x_np, y_np = data["x"][keep], data["through"][keep]
    mean = x_np.mean(0).astype(np.float32)
    std = (x_np.std(0) + 1e-6).astype(np.float32)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    net = classifier(x_np.shape[1], hidden, "tanh")
    x = torch.from_numpy(((x_np - mean) / std).astype(np.float32))
    y = torch.from_numpy(y_np.astype(np.float32))
    with fit_threads():
        fit_classifier(net, x, y, nn.BCEWithLogitsLoss(), gen, epochs, batch_size, lr)
    net.eval()
    head = StopHead(net, mean, std, 0.5, resume, hold)
    vbase = STOP_VALIDATION_SEED + seed * 10_000
    tried = validate(policy, head, THRESHOLDS, list(range(vbase, vbase + validation_episodes)), server)
    best = choose(tried)
    head.threshold = best["threshold"]
    return head, {
        "threshold": head.threshold,
        "resume": head.resume,
        "hold": head.hold,
        "validation_success": best["success_rate"],
        "thresholds_tried": tried,
        "samples": int(len(y)),
        "through_share": float(y_np.mean()),
        "episodes": episodes,
        "validation_episodes": validation_episodes,
    }


def choose(tried: list[dict[str, Any]]) -> dict[str, Any]:
    """The row of :func:`validate`'s that the head keeps: the most successes; of equals, the
    smallest mean overshoot (the threshold that stops soonest past the exit: a pedicle's margin
    to the cord is short); of those, the highest threshold."""
    return max(tried, key=lambda r: (r["success_rate"], -r["overshoot_mean_mm"], r["threshold"]))


def validate(policy, head: StopHead, thresholds, seeds: list[int], server: Server, side_by_side: bool = True) -> list[dict[str, Any]]:
    """``policy`` with ``head`` at each of ``thresholds`` on FeedControl's mixed bones
    ``seeds``: the success and premature-stop rates of each, in threshold order. Side by
    side (:func:`_side_by_side`) or, ``side_by_side=False``, one after another (the same
    rates: for ``benchmarks/training_kernels.py``)."""
    from ..eval.evaluation import evaluate

    def one(t: float) -> dict[str, Any]:
        m = evaluate(
            Stopped(policy, dataclasses.replace(head, threshold=t)),
            "FeedControl",
            seeds,
            num_envs=min(500, len(seeds)),
            server=server,
            bone={"site": "mixed"},
        )
        return {"threshold": t, **{k: m.summary[k] for k in ("success_rate", "false_alarm_rate", "overshoot_mean_mm")}}

    return _side_by_side(one, list(thresholds)) if side_by_side else [one(t) for t in thresholds]


class Stopped:
    """``policy`` with ``head`` on it: its actions through :meth:`StopHead.apply`."""

    def __init__(self, policy, head: StopHead):
        self.policy, self.head = policy, head

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.head.apply(obs, self.policy(obs))
