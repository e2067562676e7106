"""Scripted policies for ``FeedControl``, vectorised over a batch of observations.

Each is a callable ``policy(obs) -> actions`` with ``obs`` of shape (N, 22) and actions of
shape (N, 2) in [-1, 1]; it keeps per-env state, so call :meth:`reset` (or pass
``done``) between episodes. They read only the observation, as a driller would.
"""

from __future__ import annotations

import numpy as np

#: Observation columns of FeedControl (see its spec).
(
    DEPTH,
    FEED,
    OMEGA,
    THRUST,
    THRUST_CHANGE,
    TORQUE,
    CURRENT,
    HAPTIC,
    TIME,
    PEAK_THRUST,
    HARD_LAYERS,
    RESISTANCE,
    RESISTANCE_FRACTION,
    TEMPERATURE,
) = range(14)
FELT_BEHIND = slice(14, 22)
#: Action columns of FeedControl (see its spec): the feed and the trigger (the spindle's speed).
ACTION_FEED, ACTION_TRIGGER = range(2)

MAX_FEED_M_S = 5e-3
THETA_MAX_RAD = 0.21
SPEED_REF_GAIN = 1000.0


def feed_action(feed_m_s: np.ndarray | float) -> np.ndarray:
    """The action value that commands ``feed_m_s`` (inverse of (a+1)/2·5 mm/s)."""
    return np.clip(2.0 * np.asarray(feed_m_s) / MAX_FEED_M_S - 1.0, -1.0, 1.0)


def trigger_action(omega_rad_s: float) -> float:
    """The action value that sets the spindle to ``omega_rad_s`` (ω = K1·θm)."""
    return float(np.clip(2.0 * omega_rad_s / SPEED_REF_GAIN / THETA_MAX_RAD - 1.0, -1.0, 1.0))


class _Phases:
    """Tracks near cortex → medulla → far cortex → breakthrough from one reading (thrust or
    torque) alone.

    A cortex is entered when the reading exceeds ``enter_fraction`` of the largest seen (and
    ``enter_level``: 40 N of thrust, 0.04 N·m of torque — a fifth of a cortex at 2 mm/s,
    1000 rpm). The first cortex is left when the reading dips below ``dip_fraction`` of that
    peak (the medulla, which may be cancellous bone at a third of the cortex); the second
    when it falls below ``exit_fraction`` of its peak (only soft tissue left): that is
    breakthrough. A medulla as hard as ``dip_fraction`` of the cortex goes unseen, and the
    driller then plunges: these are baselines, not oracles.
    """

    def __init__(
        self, n: int, enter_level: float = 40.0, enter_fraction: float = 0.6, dip_fraction: float = 0.45, exit_fraction: float = 0.08
    ):
        self.enter_level, self.enter_fraction, self.dip_fraction, self.exit_fraction = (
            enter_level,
            enter_fraction,
            dip_fraction,
            exit_fraction,
        )
        self.cortices_left = np.zeros(n, dtype=np.int64)
        self.in_cortex = np.zeros(n, dtype=bool)
        self.peak = np.zeros(n)
        self.max_seen = np.zeros(n)

    def defaults(self, enter_level: float = 40.0) -> bool:
        """Whether the thresholds are the documented ones (the server's copy has those)."""
        return (self.enter_level, self.enter_fraction, self.dip_fraction, self.exit_fraction) == (enter_level, 0.6, 0.45, 0.08)

    def reset(self, mask=None):
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.cortices_left[m] = 0
        self.in_cortex[m] = False
        self.peak[m] = 0.0
        self.max_seen[m] = 0.0

    def update(self, reading: np.ndarray) -> np.ndarray:
        """Returns, per env, whether breakthrough has been felt in ``reading``."""
        self.max_seen = np.maximum(self.max_seen, reading)
        entering = (
            ~self.in_cortex & (reading > np.maximum(self.enter_level, self.enter_fraction * self.max_seen)) & (self.cortices_left < 2)
        )
        self.in_cortex |= entering
        self.peak = np.where(self.in_cortex, np.maximum(self.peak, reading), 0.0)
        fraction = np.where(self.cortices_left == 0, self.dip_fraction, self.exit_fraction)
        leaving = self.in_cortex & (reading < fraction * self.peak)
        self.cortices_left += leaving
        self.in_cortex &= ~leaving
        return self.cortices_left >= 2


class ConstantFeedBaseline:
    """Feeds at a constant ``feed_m_s`` (default 2 mm/s) at 1000 rpm, and stops
    ``reaction_s`` (default 0.2 s, a surgeon's reaction) after it feels the thrust of the
    second cortex vanish."""

    def __init__(self, num_envs: int, feed_m_s: float = 2e-3, reaction_s: float = 0.2, decision_period_s: float = 0.01):
        self.feed = float(feed_action(feed_m_s))
        self.trigger = trigger_action(1000 * np.pi / 30)
        self.delay_steps = int(round(reaction_s / decision_period_s))
        self.phases = _Phases(num_envs)
        self.since = np.full(num_envs, -1, dtype=np.int64)

    @property
    def server_actor(self) -> str | None:
        """``"constant_feed"`` while this is the baseline at its defaults (not a subclass, no
        setting changed): the server runs the same policy itself, bit for bit
        (``Session.run_episodes``), and :func:`osteodrill.evaluate` lets it."""
        default = ConstantFeedBaseline(1)
        same = (self.feed, self.trigger, self.delay_steps) == (default.feed, default.trigger, default.delay_steps)
        return "constant_feed" if type(self) is ConstantFeedBaseline and same and self.phases.defaults() else None

    def reset(self, mask=None):
        self.phases.reset(mask)
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.since[m] = -1

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        felt = self.phases.update(obs[:, THRUST])
        self.since = np.where(felt, np.maximum(self.since, 0) + 1, -1)
        stop = self.since > self.delay_steps
        actions = np.empty((obs.shape[0], 2), dtype=np.float32)
        actions[:, ACTION_FEED] = np.where(stop, -1.0, self.feed)
        actions[:, ACTION_TRIGGER] = self.trigger
        return actions


class ForceLimitedBaseline:
    """Keeps the thrust near ``target_thrust_n`` (default 170 N, under the 200 N safe limit)
    with a proportional feed law at 1000 rpm, follows the layers in the shaft *torque*,
    slows to ``slow_feed_m_s`` (1 mm/s) in the far cortex, and once the torque there has
    dropped (below 8 % of its peak) feeds ``clear_s`` (0.3 s: 0.3 mm) more at that speed,
    to clear the cone, and stops."""

    def __init__(
        self,
        num_envs: int,
        target_thrust_n: float = 170.0,
        max_feed_m_s: float = 3e-3,
        slow_feed_m_s: float = 1e-3,
        clear_s: float = 0.3,
        decision_period_s: float = 0.01,
    ):
        self.target = target_thrust_n
        self.max_feed = max_feed_m_s
        self.slow_feed = slow_feed_m_s
        self.clear_steps = int(round(clear_s / decision_period_s))
        self.trigger = trigger_action(1000 * np.pi / 30)
        self.phases = _Phases(num_envs, enter_level=0.04)
        self.feed = np.full(num_envs, max_feed_m_s)
        self.since = np.full(num_envs, -1, dtype=np.int64)

    @property
    def server_actor(self) -> str | None:
        """``"force_limited"`` while this is the baseline at its defaults (as
        :attr:`ConstantFeedBaseline.server_actor`)."""
        settings = (self.target, self.max_feed, self.slow_feed, self.clear_steps, self.trigger)
        default = ForceLimitedBaseline(1)
        same = settings == (default.target, default.max_feed, default.slow_feed, default.clear_steps, default.trigger)
        return "force_limited" if type(self) is ForceLimitedBaseline and same and self.phases.defaults(enter_level=0.04) else None

    def reset(self, mask=None):
        self.phases.reset(mask)
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.feed[m] = self.max_feed
        self.since[m] = -1

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        thrust = obs[:, THRUST]
        felt = self.phases.update(obs[:, TORQUE])
        # Feed scales with the thrust margin: thrust is linear in feed at a given material.
        ratio = np.where(thrust > 1.0, self.target / np.maximum(thrust, 1.0), 2.0)
        self.feed = np.clip(self.feed * np.clip(ratio, 0.8, 1.25), 0.2e-3, self.max_feed)
        in_far = self.phases.cortices_left == 1
        feed = np.where((in_far & self.phases.in_cortex) | felt, np.minimum(self.feed, self.slow_feed), self.feed)
        self.since = np.where(felt, np.maximum(self.since, 0) + 1, -1)
        actions = np.empty((obs.shape[0], 2), dtype=np.float32)
        actions[:, ACTION_FEED] = np.where(self.since > self.clear_steps, -1.0, feed_action(feed))
        actions[:, ACTION_TRIGGER] = self.trigger
        return actions
