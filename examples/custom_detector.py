"""A breakthrough detector of your own, benchmarked beside the built-ins on seeded bones.

    python examples/custom_detector.py --episodes 1000

The detector sees every 1 kHz sample of the last 10 ms, in SI units, shape (N, 10, 5):
thrust_n, torque_nm, omega_rad_s, current_a, depth_m. It returns one alarm per env. This one
is the naive rule: remember each env's peak thrust and raise the alarm when the thrust falls
below half of it after a real cut (peak over 30 N). The table shows why it is naive: the
drop into the marrow after the first cortex sets it off as well as the exit from the second
(false alarms), which the built-in `kalman` and the learned detectors tell apart.
"""

from __future__ import annotations

import argparse

import numpy as np
from osteodrill.eval.detectors import benchmark

THRUST = 0


class HalfPeakDrop:
    """Alarm when the 10 ms mean thrust falls under ``fraction`` of the peak seen so far."""

    def __init__(self, fraction: float = 0.5, min_peak_n: float = 30.0):
        self.fraction, self.min_peak_n = fraction, min_peak_n
        self.name = f"half_peak_drop({fraction})"
        self.peak = None

    def reset(self, mask):
        # Called with the envs whose episode starts (None: all): forget their peak.
        if mask is None or self.peak is None:
            self.peak = None
        else:
            self.peak[np.asarray(mask, dtype=bool)] = 0.0

    def __call__(self, window):
        thrust = window[:, :, THRUST].mean(axis=1)
        if self.peak is None or len(self.peak) != len(thrust):
            self.peak = np.zeros(len(thrust))
        self.peak = np.maximum(self.peak, thrust)
        return (self.peak > self.min_peak_n) & (thrust < self.fraction * self.peak)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=1000, help="bones per detector, split over 10 site variants")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    result = benchmark(["none", "kalman", HalfPeakDrop()], episodes=args.episodes, seed=args.seed, progress=True)
    print(result.table())
    return result


if __name__ == "__main__":
    main()
