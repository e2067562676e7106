//! The built-in actors of [`super::EpisodeRun`]: what drives an episode when the client's
//! policy is one the simulation knows, so that no observation has to cross to the client.
//!
//! The FeedControl baselines are `osteodrill.eval.baselines.ConstantFeedBaseline` and
//! `ForceLimitedBaseline` at their defaults, ported operation for operation: each reads the
//! float32 observation and computes in float64 as numpy does, except the force-limited feed
//! ratio, which numpy computes in float32 (a float32 column divided by a Python float stays
//! float32), so that the actions — and every record — are the Python policies' bit for bit
//! (tested from the client against its own loop).

use crate::error::SimError;

/// FeedControl observation columns the baselines read (its spec's indices 3 and 5).
const THRUST: usize = 3;
const TORQUE: usize = 5;
/// Decision periods per second at the default timing (10 ms), as the baselines assume.
const DECISION_PERIOD_S: f64 = 0.01;
/// `feed.max_feed_rate_m_s` and `master.theta_max_rad` at their defaults, and ω_ref = K1·θm's
/// K1 (`baselines.MAX_FEED_M_S`, `THETA_MAX_RAD`, `SPEED_REF_GAIN`).
const MAX_FEED_M_S: f64 = 5e-3;
const THETA_MAX_RAD: f64 = 0.21;
const SPEED_REF_GAIN: f64 = 1000.0;
/// 1000 rpm, the baselines' spindle speed, rad/s.
const SPINDLE_RAD_S: f64 = 1000.0 * std::f64::consts::PI / 30.0;

/// Which built-in actor drives the episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActorKind {
    /// Breakthrough: action 0 (no alarm of its own) at every step — the hand alone, with the
    /// session's built-in detector (`[detector] kind`) deciding the stop.
    Hand,
    /// FeedControl: 2 mm/s at 1000 rpm, stopping 0.2 s after the second cortex's thrust fades.
    ConstantFeed,
    /// FeedControl: a proportional feed toward 170 N at 1000 rpm, slowing in the far cortex.
    ForceLimited,
}

impl ActorKind {
    pub fn name(self) -> &'static str {
        match self {
            ActorKind::Hand => "hand",
            ActorKind::ConstantFeed => "constant_feed",
            ActorKind::ForceLimited => "force_limited",
        }
    }

    /// The task this actor drives.
    pub fn task(self) -> &'static str {
        match self {
            ActorKind::Hand => "Breakthrough",
            ActorKind::ConstantFeed | ActorKind::ForceLimited => "FeedControl",
        }
    }

    /// An actor for `slots` envs; refused (naming `actor`) for another task.
    pub fn make(self, task: &str, slots: usize) -> Result<Box<dyn Actor>, SimError> {
        if task != self.task() {
            return Err(SimError::Actor(format!(
                "{} drives {} episodes, not {}",
                self.name(),
                self.task(),
                crate::error::cut(task, 64)
            )));
        }
        Ok(match self {
            ActorKind::Hand => Box::new(Hand),
            ActorKind::ConstantFeed => Box::new(ConstantFeed::new(slots)),
            ActorKind::ForceLimited => Box::new(ForceLimited::new(slots)),
        })
    }
}

/// What drives the envs of an [`super::EpisodeRun`]: per slot, an episode's start and each
/// step's action from that step's observation.
pub trait Actor: Send {
    /// Slot `slot` starts an episode.
    fn reset(&mut self, slot: usize);
    /// Slot `slot`'s action (`action`, the task's action length) from its observation.
    fn act(&mut self, slot: usize, obs: &[f32], action: &mut [f32]);
    /// Slots `i` and `j` trade their memories (the run swapped their envs).
    fn swap(&mut self, i: usize, j: usize);
}

/// The Breakthrough hand alone: action 0.
struct Hand;

impl Actor for Hand {
    fn reset(&mut self, _slot: usize) {}
    fn act(&mut self, _slot: usize, _obs: &[f32], action: &mut [f32]) {
        action.fill(0.0);
    }
    fn swap(&mut self, _i: usize, _j: usize) {}
}

/// numpy's `maximum`: NaN if either is NaN.
pub(super) fn np_maximum(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else if a >= b {
        a
    } else {
        b
    }
}

/// numpy's `clip(x, lo, hi)` = minimum(maximum(x, lo), hi).
fn np_clip(x: f64, lo: f64, hi: f64) -> f64 {
    let m = np_maximum(x, lo);
    if m.is_nan() || m <= hi {
        m
    } else {
        hi
    }
}

/// `baselines.feed_action`: the action that commands `feed_m_s`.
fn feed_action(feed_m_s: f64) -> f64 {
    np_clip(2.0 * feed_m_s / MAX_FEED_M_S - 1.0, -1.0, 1.0)
}

/// `baselines.trigger_action`: the action that sets the spindle to `omega_rad_s`.
fn trigger_action(omega_rad_s: f64) -> f64 {
    np_clip(
        2.0 * omega_rad_s / SPEED_REF_GAIN / THETA_MAX_RAD - 1.0,
        -1.0,
        1.0,
    )
}

/// `baselines._Phases` for one env: near cortex → medulla → far cortex → breakthrough from
/// one reading, with its documented thresholds.
#[derive(Debug, Clone, Copy, Default)]
struct Phases {
    cortices_left: i64,
    in_cortex: bool,
    peak: f64,
    max_seen: f64,
}

/// `_Phases`' thresholds: the entry level (40 N of thrust, 0.04 N·m of torque), then 0.6 of
/// the largest reading to enter, 0.45 of the cortex's peak to leave the first, 0.08 the second.
const ENTER_FRACTION: f64 = 0.6;
const DIP_FRACTION: f64 = 0.45;
const EXIT_FRACTION: f64 = 0.08;

impl Phases {
    /// Whether breakthrough has been felt in `reading` (`_Phases.update`).
    fn update(&mut self, reading: f32, enter_level: f64) -> bool {
        let r = reading as f64;
        self.max_seen = np_maximum(self.max_seen, r);
        let entering = !self.in_cortex
            && r > np_maximum(enter_level, ENTER_FRACTION * self.max_seen)
            && self.cortices_left < 2;
        self.in_cortex |= entering;
        self.peak = if self.in_cortex {
            np_maximum(self.peak, r)
        } else {
            0.0
        };
        let fraction = if self.cortices_left == 0 {
            DIP_FRACTION
        } else {
            EXIT_FRACTION
        };
        let leaving = self.in_cortex && r < fraction * self.peak;
        self.cortices_left += leaving as i64;
        self.in_cortex &= !leaving;
        self.cortices_left >= 2
    }
}

/// `baselines.ConstantFeedBaseline()` at its defaults.
struct ConstantFeed {
    feed: f32,
    trigger: f32,
    delay_steps: i64,
    phases: Vec<Phases>,
    since: Vec<i64>,
}

impl ConstantFeed {
    fn new(slots: usize) -> Self {
        // 2 mm/s; stop 0.2 s (a surgeon's reaction) after the far cortex's thrust fades.
        Self {
            feed: feed_action(2e-3) as f32,
            trigger: trigger_action(SPINDLE_RAD_S) as f32,
            delay_steps: (0.2f64 / DECISION_PERIOD_S).round() as i64,
            phases: vec![Phases::default(); slots],
            since: vec![-1; slots],
        }
    }
}

impl Actor for ConstantFeed {
    fn reset(&mut self, slot: usize) {
        self.phases[slot] = Phases::default();
        self.since[slot] = -1;
    }
    fn swap(&mut self, i: usize, j: usize) {
        self.phases.swap(i, j);
        self.since.swap(i, j);
    }
    fn act(&mut self, slot: usize, obs: &[f32], action: &mut [f32]) {
        let felt = self.phases[slot].update(obs[THRUST], 40.0);
        let since = &mut self.since[slot];
        *since = if felt { (*since).max(0) + 1 } else { -1 };
        action[0] = if *since > self.delay_steps {
            -1.0
        } else {
            self.feed
        };
        action[1] = self.trigger;
    }
}

/// `baselines.ForceLimitedBaseline()` at its defaults.
struct ForceLimited {
    trigger: f32,
    clear_steps: i64,
    phases: Vec<Phases>,
    feed: Vec<f64>,
    since: Vec<i64>,
}

/// Its defaults: the thrust aimed at, N; the feed's ceiling, slow feed and floor, m/s.
const TARGET_THRUST_N: f32 = 170.0;
const MAX_FEED_LIMITED_M_S: f64 = 3e-3;
const SLOW_FEED_M_S: f64 = 1e-3;
const MIN_FEED_M_S: f64 = 0.2e-3;

impl ForceLimited {
    fn new(slots: usize) -> Self {
        Self {
            trigger: trigger_action(SPINDLE_RAD_S) as f32,
            // Feeds 0.3 s more at the slow feed once the far cortex's torque has dropped.
            clear_steps: (0.3f64 / DECISION_PERIOD_S).round() as i64,
            phases: vec![Phases::default(); slots],
            feed: vec![MAX_FEED_LIMITED_M_S; slots],
            since: vec![-1; slots],
        }
    }
}

impl Actor for ForceLimited {
    fn reset(&mut self, slot: usize) {
        self.phases[slot] = Phases::default();
        self.feed[slot] = MAX_FEED_LIMITED_M_S;
        self.since[slot] = -1;
    }
    fn swap(&mut self, i: usize, j: usize) {
        self.phases.swap(i, j);
        self.feed.swap(i, j);
        self.since.swap(i, j);
    }
    fn act(&mut self, slot: usize, obs: &[f32], action: &mut [f32]) {
        let thrust = obs[THRUST];
        let phases = &mut self.phases[slot];
        let felt = phases.update(obs[TORQUE], 0.04);
        // numpy: `target / maximum(thrust, 1.0)` of a float32 column is float32, and so is
        // its clip to [0.8, 1.25] (the bounds rounded to float32).
        let ratio: f32 = if thrust > 1.0 {
            TARGET_THRUST_N / thrust.max(1.0)
        } else {
            2.0
        };
        let ratio = ratio.clamp(0.8f32, 1.25f32);
        let feed = &mut self.feed[slot];
        *feed = np_clip(*feed * ratio as f64, MIN_FEED_M_S, MAX_FEED_LIMITED_M_S);
        let in_far = phases.cortices_left == 1;
        let commanded = if (in_far && phases.in_cortex) || felt {
            feed.min(SLOW_FEED_M_S)
        } else {
            *feed
        };
        let since = &mut self.since[slot];
        *since = if felt { (*since).max(0) + 1 } else { -1 };
        action[0] = if *since > self.clear_steps {
            -1.0
        } else {
            feed_action(commanded) as f32
        };
        action[1] = self.trigger;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_actions_are_the_documented_commands() {
        // 2 mm/s of a 5 mm/s range: (a + 1)/2 · 5 = 2 → a = −0.2; 1000 rpm = 104.72 rad/s,
        // θ = ω/K1 = 0.10472 rad of 0.21: a = 2·0.10472/0.21 − 1 = −0.00267.
        assert!((feed_action(2e-3) + 0.2).abs() < 1e-12);
        assert!((trigger_action(SPINDLE_RAD_S) - (2.0 * 0.104_719_755 / 0.21 - 1.0)).abs() < 1e-8);
        assert_eq!(feed_action(1.0), 1.0);
        assert_eq!(feed_action(-1.0), -1.0);
    }

    #[test]
    fn phases_count_two_cortices_and_feel_the_exit() {
        // Thrust 0 → 100 N (cortex 1) → 30 N (< 0.45 · 100: medulla) → 100 N (cortex 2) →
        // 5 N (< 0.08 · 100: breakthrough).
        let mut p = Phases::default();
        let felt: Vec<bool> = [0.0, 100.0, 30.0, 100.0, 5.0]
            .iter()
            .map(|&r| p.update(r, 40.0))
            .collect();
        assert_eq!(felt, [false, false, false, false, true]);
        // A medulla above 0.45 of the cortex goes unseen: no breakthrough is felt.
        let mut q = Phases::default();
        assert!(![100.0, 50.0, 100.0, 5.0].iter().any(|&r| q.update(r, 40.0)));
    }

    #[test]
    fn constant_feed_stops_past_its_reaction_and_a_wrong_task_is_refused() {
        let mut a = ConstantFeed::new(1);
        let mut obs = [0.0f32; 22];
        let mut act = [0.0f32; 2];
        for thrust in [100.0, 30.0, 100.0] {
            obs[THRUST] = thrust;
            a.act(0, &obs, &mut act);
            assert_eq!(act[0], feed_action(2e-3) as f32);
        }
        obs[THRUST] = 1.0;
        // Felt at this step (since = 1), stopped once since > 20: 20 more steps feed.
        let mut fed = 0;
        while {
            a.act(0, &obs, &mut act);
            act[0] != -1.0
        } {
            fed += 1;
        }
        assert_eq!(fed, 20);
        assert!(ActorKind::Hand.make("FeedControl", 1).is_err());
        assert!(ActorKind::ForceLimited.make("Breakthrough", 1).is_err());
    }
}
