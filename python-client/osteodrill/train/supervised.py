"""A supervised breakthrough detector: a small torch classifier over the Breakthrough-v5
observation (the 1 kHz window and the remembered features), trained on labelled windows
from :mod:`osteodrill.eval.datasets`, the way detector papers train.

    python -m osteodrill train-detector --episodes 2000 --seed 0

builds the dataset on training seeds, fits an MLP that says whether the apex is past the
far-cortex exit, picks its alarm threshold on held-out training bones, saves
``detector.pt`` under ``--out`` (default ``out/train-detector``) and benchmarks it beside
every built-in detector on held-out bones. The saved detector is a callable that
:func:`osteodrill.eval.detectors.benchmark` takes:

    from osteodrill.train import supervised
    detector = supervised.load("out/train-detector/detector.pt")
    benchmark(["kalman", detector], episodes=1000, seed=0)

Requires torch (the ``sb3`` extra).
"""

from __future__ import annotations

import json
import pathlib
import time
from typing import Any

import numpy as np

from ..core.progress import bar as progress_bar
from ..core.server import Server, cores
from ..eval import datasets
from ..eval.tables import detector_table, format_detector_table

#: Training bones start at this seed; held-out evaluation uses ``osteodrill.eval.tables.HELD_OUT_SEED``.
TRAIN_SEED = 0


class MLPDetector:
    """Alarm when the classifier's probability of "past onset" exceeds ``threshold``.

    Takes the whole observation (``takes_observation``): the window over the full scales and
    the remembered features, both of order one, so no input scaling is needed.
    """

    takes_observation = True

    def __init__(self, net, threshold: float, obs_dim: int, name: str = "supervised_mlp"):
        self.net, self.threshold, self.obs_dim, self.name = net, float(threshold), int(obs_dim), name

    def probability(self, obs: np.ndarray) -> np.ndarray:
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation has {obs.shape[-1]} elements, the detector was trained on {self.obs_dim}")
        return probability(self.net, obs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.probability(obs) > self.threshold

    def save(self, path) -> None:
        import torch

        torch.save(
            {
                "state_dict": self.net.state_dict(),
                "threshold": self.threshold,
                "obs_dim": self.obs_dim,
                "hidden": hidden_widths(self.net),
                "name": self.name,
            },
            path,
        )


def classifier(inputs: int, hidden: tuple[int, ...], activation: str = "relu"):
    """A binary classifier's MLP: ``inputs`` → ``hidden`` widths (``"relu"`` or ``"tanh"``
    between them) → one logit. The supervised detector's and the stop head's
    (:mod:`osteodrill.train.stop_head`)."""
    import torch.nn as nn

    act = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
    layers: list = []
    width = inputs
    for h in hidden:
        layers += [nn.Linear(width, h), act()]
        width = h
    layers.append(nn.Linear(width, 1))
    return nn.Sequential(*layers)


def hidden_widths(net) -> list[int]:
    """The hidden widths :func:`classifier` built ``net`` with."""
    import torch.nn as nn

    return [m.out_features for m in net if isinstance(m, nn.Linear)][:-1]


def probability(net, x: np.ndarray) -> np.ndarray:
    """The classifier's probability per row of ``x``, in float64: in float32 the sigmoid is
    exactly 1 from a logit of ~17 on, and a threshold picked among such probabilities (the
    no-false-alarm one can be) would tell none of them apart."""
    import torch

    with torch.no_grad():
        logit = net(torch.as_tensor(np.asarray(x, np.float32))).squeeze(-1).numpy()
    return 1.0 / (1.0 + np.exp(-logit.astype(np.float64)))


def fit_classifier(net, x, y, loss_fn, gen, epochs: int, batch_size: int, lr: float, on_epoch=None, foreach: bool = True) -> list[float]:
    """Adam on ``loss_fn`` over shuffled minibatches of (``x``, ``y``) tensors, ``epochs``
    passes in the order ``gen`` draws; ``on_epoch(mean loss)`` after each. Returns the
    passes' mean losses. ``foreach``: Adam's step in one kernel for all the tensors, not
    CPU's default loop over them: the same weights, bit for bit, in less time
    (``benchmarks/training_kernels.py``; False: the loop, for it and the tests)."""
    import torch

    opt = torch.optim.Adam(net.parameters(), lr=lr, foreach=foreach)
    losses = []
    for _ in range(epochs):
        order = torch.randperm(len(y), generator=gen)
        total = 0.0
        for k in range(0, len(y), batch_size):
            idx = order[k : k + batch_size]
            opt.zero_grad()
            loss = loss_fn(net(x[idx]).squeeze(-1), y[idx])
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        losses.append(total / len(y))
        if on_epoch is not None:
            on_epoch(losses[-1])
    return losses


def load(path) -> MLPDetector:
    """A detector saved by :meth:`MLPDetector.save` (``train-detector``'s ``detector.pt``)."""
    import torch

    d = torch.load(path, map_location="cpu", weights_only=True)
    net = classifier(d["obs_dim"], tuple(d["hidden"]))
    net.load_state_dict(d["state_dict"])
    net.eval()
    return MLPDetector(net, d["threshold"], d["obs_dim"], d.get("name", "supervised_mlp"))


def episode_false_alarms(prob: np.ndarray, data: datasets.Dataset, threshold: float) -> tuple[float, float]:
    """Per-episode false-alarm and detection shares of a threshold on ``data``: an episode is a
    false alarm if any sample before onset is above it, a detection if not and any sample
    past onset (up to completion plus a little) is."""
    above = prob > threshold
    fa = np.zeros(data.episode.max() + 1, dtype=bool)
    hit = np.zeros_like(fa)
    np.logical_or.at(fa, data.episode, above & ~data.onset)
    np.logical_or.at(hit, data.episode, above & data.onset)
    present = np.unique(data.episode)
    return float(fa[present].mean()), float((hit & ~fa)[present].mean())


#: First seed of the validation bones the threshold is picked on (training bones start at the
#: ``--seed``, the held-out table's at HELD_OUT_SEED = 10⁹).
VALIDATION_SEED = 500_000_000


def fit(
    data: datasets.Dataset,
    hidden: tuple[int, ...] = (64, 64),
    epochs: int = 20,
    batch_size: int = 4096,
    lr: float = 4e-3,
    seed: int = 0,
    validation: float | datasets.Dataset = 0.2,
    progress: bool = False,
) -> tuple[MLPDetector, dict[str, Any]]:
    """Fits the classifier on ``data`` and picks its alarm threshold on validation bones:
    ``validation``, a dataset of other bones (:func:`validation_set`: every window kept),
    or a share of ``data``'s episodes held out of the fit.

    The threshold is the lowest at which no validation episode alarms before onset: the
    largest probability any of them reached before its onset. A threshold read off a
    false-alarm *rate* (say ≤ 0.5 %) on a few hundred episodes rests on one or two of them,
    and a small change in the weights (another CPU's float kernels) moved such a one into
    six times the false alarms; zero false alarms in n episodes bounds the rate at
    1 − 0.05^(1/n) with 95 % confidence (0.6 % for n = 500: ``false_alarm_bound_95``). A
    share of ``data`` counts only the windows the dataset kept — all of the last second
    before onset, one in ``negative_stride`` before that — so it can miss an alarm on a
    dropped early window; the benchmark's false-alarm rate is the figure to trust.

    The minibatches are 4096 rows at a learning rate of 4e-3: the fit is compute-bound (20
    passes over ~590 k windows), and larger minibatches take it in about half the time of
    512 rows at 1e-3, for detectors inside the same targets (the times:
    docs/results/training-history.md#breakthrough-the-supervised-detector-on-earlier-versions-and-its-time)."""
    import torch

    torch.manual_seed(seed)
    train, val = (data, validation) if isinstance(validation, datasets.Dataset) else data.split(validation, seed)
    x = torch.as_tensor(train.x)
    y = torch.as_tensor(train.onset.astype(np.float32))
    net = classifier(x.shape[1], hidden)
    # Positives are a few percent of the samples: weigh them up to balance the classes.
    pos_weight = torch.tensor((len(y) - y.sum().item()) / max(1.0, y.sum().item()))
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    gen = torch.Generator().manual_seed(seed)
    bar = progress_bar(epochs, "train-detector", "epoch", progress)

    def on_epoch(loss: float) -> None:
        bar.set_postfix(loss=f"{loss:.4f}")
        bar.update(1)

    losses = fit_classifier(net, x, y, loss_fn, gen, epochs, batch_size, lr, on_epoch)
    bar.close()
    net.eval()
    detector = MLPDetector(net, 0.5, x.shape[1])
    prob = detector.probability(val.x)
    before = ~val.onset.astype(bool)
    detector.threshold = float(prob[before].max()) if before.any() else 0.5
    episodes = len(np.unique(val.episode))
    curve = []
    for t in sorted({*np.linspace(0.05, 0.95, 19).tolist(), *(1.0 - np.logspace(-2, -6, 9)).tolist(), detector.threshold}):
        fa, det = episode_false_alarms(prob, val, t)
        curve.append({"threshold": float(t), "false_alarm": fa, "detection": det})
    return detector, {
        "losses": losses,
        "threshold_curve": curve,
        "threshold": detector.threshold,
        "validation_detection": episode_false_alarms(prob, val, detector.threshold)[1],
        "false_alarm_bound_95": 1.0 - 0.05 ** (1.0 / episodes),
        "train_samples": len(train),
        "validation_episodes": int(episodes),
    }


def main(args) -> int:
    import torch

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with Server() as server:
        start = time.monotonic()
        data = datasets.build(episodes=args.episodes, seed=args.seed, server=server, progress=True)
        # The threshold's bones: never trained on, not the table's, every window kept.
        val = datasets.build(
            episodes=args.validation_episodes, seed=VALIDATION_SEED + args.seed, negative_stride=1, server=server, progress=True
        )
        built = time.monotonic() - start
        # The fit on a torch thread per core: the datasets are built, so the server is idle,
        # and 4096-row minibatches are large enough to split across threads (the times:
        # docs/results/training-history.md#breakthrough-the-supervised-detector-on-earlier-versions-and-its-time).
        torch.set_num_threads(cores())
        print(f"fit: {torch.get_num_threads()} torch threads (one per core)", flush=True)
        detector, report = fit(data, epochs=args.epochs, seed=args.seed, validation=val, progress=True)
        wall = time.monotonic() - start
        torch.set_num_threads(1)  # the table's episodes next: the server needs the cores
        detector.save(out / "detector.pt")
        print(
            f"dataset: {len(data)} samples from {len(data.variants)} bones ({data.onset.mean() * 100:.1f} % past onset) in {built:.0f} s; "
            f"trained in {wall - built:.0f} s; threshold {detector.threshold:.4g} (no false alarm on {report['validation_episodes']} "
            f"validation bones: ≤ {report['false_alarm_bound_95']:.1%} with 95 % confidence; they detect {report['validation_detection']:.3f}); "
            f"saved {out / 'detector.pt'}"
        )
        result: dict[str, Any] = {"episodes": args.episodes, "samples": len(data), "wall_s": wall, **report}
        if args.eval_episodes:
            table = detector_table({"supervised_mlp": detector}, episodes=args.eval_episodes, server=server)
            print(format_detector_table(table))
            result["table"] = table
        (out / "train_detector.json").write_text(json.dumps(result, indent=2))
    return 0
