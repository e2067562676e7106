"""A detector that looks ahead: at each step where a stop is in question it branches rollouts
from a snapshot of the envs, and stops if stopping now is no false alarm and no later stop
scores better.

    python examples/lookahead_detector.py --episodes 100

It is a planner, not a sensor-only detector: its rollouts run from the *true* state (the bone
ahead included, as a snapshot holds it), so its table is an upper bound on what a detector
could do from the model, not a detector one could deploy. Where the thrust says nothing is
happening (it has not fallen under ``trigger`` × its peak since a real cut), it does not
branch. Where it branches, it runs ``branches`` rollouts in a scratch batch loaded with the
snapshot (``get_state``/``set_state``): "stop now", "stop after 1 step", …, each to the end of
its episode (a stopped drill comes to rest within ``horizon`` steps), and stops if "stop now"
was no false alarm and scored at least as well as every later stop (Breakthrough's return is
its score: −20 a false alarm, −50 a miss, −1 per mm of overshoot). Its cost per decision is
the rollouts' steps, printed with the table.
"""

from __future__ import annotations

import argparse
import time

import gymnasium
import numpy as np
from osteodrill import OsteodrillVectorEnv
from osteodrill.eval.detectors import benchmark, window_scales

THRUST = 0
SIGNALS = 5


class Lookahead:
    """A detector that takes the observation (``takes_observation``) and binds to the
    benchmark's envs, whose snapshots it branches from."""

    takes_observation = True

    def __init__(self, branches: int = 3, horizon: int = 200, trigger: float = 0.85, min_peak_n: float = 30.0):
        self.branches, self.horizon, self.trigger, self.min_peak_n = branches, horizon, trigger, min_peak_n
        self.name = f"lookahead({branches})"
        self.envs = self.scratch = None
        self.decisions = self.rollout_steps = 0
        self.seconds = 0.0

    def bind(self, envs) -> None:
        """The benchmark's envs (to snapshot) and a scratch batch of the same configuration."""
        self.envs = envs
        self.scales = window_scales(envs.session.config_toml)
        if self.scratch is not None:  # the previous job's
            self.scratch.close()
        self.scratch = OsteodrillVectorEnv(
            "Breakthrough", num_envs=envs.num_envs, autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED, config=envs.session.config_toml
        )
        self.peak = np.zeros(envs.num_envs)

    def reset(self, mask) -> None:
        """Envs whose episode starts (None: all) forget their peak."""
        if mask is None:
            self.peak[:] = 0.0
        else:
            self.peak[np.asarray(mask, dtype=bool)] = 0.0

    def _score(self, state: bytes, wait: int, who: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each env's return from the snapshot on, and whether it ended in a false alarm, when
        it stops after ``wait`` steps."""
        self.scratch.set_state(state)
        total = np.zeros(len(who))
        false_alarm = np.zeros(len(who), dtype=bool)
        alive = who.copy()
        for t in range(self.horizon):
            _, reward, term, trunc, info = self.scratch.step(np.full(len(who), float(t >= wait)))
            self.rollout_steps += 1
            total += np.where(alive, reward, 0.0)
            ended = term | trunc
            false_alarm |= alive & ended & info["false_alarm"]
            alive &= ~ended
            if not alive.any():
                break
            if ended.any():  # autoreset is off: an ended env is reset to go on stepping the batch
                self.scratch.reset(options={"reset_mask": ended})
        return total, false_alarm

    def __call__(self, obs):
        n = obs.shape[0]
        window = obs[:, : (obs.shape[1] - 21) // SIGNALS * SIGNALS].reshape(n, -1, SIGNALS) * self.scales
        thrust = window[:, :, THRUST].mean(axis=1)
        self.peak = np.maximum(self.peak if len(self.peak) == n else np.zeros(n), thrust)
        who = (self.peak > self.min_peak_n) & (thrust < self.trigger * self.peak)
        stop = np.zeros(n, dtype=np.int64)
        if who.any():
            start = time.perf_counter()
            state = self.envs.get_state()
            now, false_alarm = self._score(state, 0, who)
            later = [self._score(state, k, who)[0] for k in range(1, self.branches)]
            best_later = np.max(later, axis=0) if later else np.full(n, -np.inf)
            stop = (who & ~false_alarm & (now >= best_later)).astype(np.int64)
            self.decisions += int(who.sum())
            self.seconds += time.perf_counter() - start
        return stop


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=100, help="bones per detector, split over 10 site variants")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--branches", type=int, default=3, help="rollouts per decision: stop now, after 1 step, … (default 3)")
    p.add_argument("--shipped", action="store_true", help="also the shipped learned detectors (needs osteodrill[sb3])")
    args = p.parse_args(argv)
    look = Lookahead(branches=args.branches)
    detectors = ["none", "kalman", look]
    if args.shipped:
        import pathlib

        import osteodrill
        from osteodrill.train import supervised, vector_ppo

        models = pathlib.Path(osteodrill.__file__).parent / "models"
        ppo = vector_ppo.load(models / "breakthrough_ppo.pt", name="shipped_ppo")
        mlp = supervised.load(models / "breakthrough_mlp.pt")
        mlp.name = "shipped_supervised"
        detectors[2:2] = [ppo, mlp]
    start = time.perf_counter()
    result = benchmark(detectors, episodes=args.episodes, seed=args.seed, num_envs=10, progress=True)
    wall = time.perf_counter() - start
    print(result.table())
    per = 1e3 * look.seconds / max(1, look.decisions)
    print(
        f"\n{look.name}: {look.decisions} decisions branched, {look.rollout_steps} rollout steps of the scratch batch, "
        f"{per:.1f} ms per decision ({look.seconds:.0f} of the benchmark's {wall:.0f} s); its rollouts see the true state: an upper bound"
    )
    if look.scratch is not None:
        look.scratch.close()
    return result, look


if __name__ == "__main__":
    main()
