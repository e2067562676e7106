//! The `Breakthrough` task.
//!
//! ## Description
//!
//! A hand drives a 3.2 mm drill through a bone in thrust mode (MODEL.md §2): it pushes with a
//! force F_h, and the drill's feed follows from m_h·v̇ = F_h − F_t(v) − b_h·v. When the far
//! cortex gives way the resistance vanishes and the drill plunges. The agent is a
//! breakthrough detector: each decision period (10 ms) it sees the sensor signals of every
//! haptic cycle (1 kHz) of that period and decides whether to stop. A stop releases the
//! trigger after `stop_latency_s` (the motor brakes; a bit that does not turn does not cut,
//! so the feed stops with it) and the hand lets go after its reaction time. With no stop,
//! the hand stops on its own once it feels the thrust drop, after its reaction time: the
//! hand-held plunge.
//!
//! Each episode draws the bone (`bone.*`) and the hand (`hand.*`): push force and its rise
//! time and slow variation, mass, arm damping, reaction time and spindle speed.
//!
//! ## Action space
//!
//! `Discrete(2)`: 0 continue, 1 stop. After the first stop, actions are ignored.
//!
//! ## Observation space
//!
//! `Box((10, 5), float32)`: one row per haptic cycle of the last decision period
//! (`timing.decision_period_s / timing.haptic_period_s` rows), oldest first; bounds equal
//! to the sensors' measuring ranges:
//!
//! | column | name        | unit  | low   | high | what                     |
//! |--------|-------------|-------|-------|------|--------------------------|
//! | 0      | thrust_n    | N     | −50   | 500  | thrust load cell         |
//! | 1      | torque_nm   | N·m   | −0.5  | 1    | shaft torque sensor      |
//! | 2      | omega_rad_s | rad/s | −50   | 300  | encoder speed            |
//! | 3      | current_a   | A     | −15   | 15   | motor current            |
//! | 4      | depth_m     | m     | −0.01 | 0.1  | feed position            |
//!
//! ## Rewards and score
//!
//! Zero until the episode ends, then one of (weights in `[breakthrough]`):
//!
//! - **false alarm** (the stop came before breakthrough onset): `−false_alarm_penalty` (20);
//! - **miss** (the apex reached the critical structure): `−miss_penalty` (50);
//! - otherwise `−overshoot_per_m` × the depth past breakthrough completion at rest (1 per mm).
//!
//! The per-episode score is in the last step's info: `false_alarm`, `injury` (a miss) and
//! `overshoot_m`.
//!
//! ## Starting state
//!
//! Drill spinning up at the drawn speed, apex 0.5 mm above the bone, the push ramping up.
//!
//! ## Episode end
//!
//! Terminated when the drill has come to rest after a stop or after the hand let go (feed
//! speed below `rest_speed_m_s`), or on a miss. Truncated after `time_limit_s` = 60 s.
//!
//! ## Arguments
//!
//! The whole [`ModelConfig`]; the task forces `feed.mode = "thrust"` and `master.mode = "position"`.
//!
//! ## Version history
//!
//! - v0: initial version.

use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

use crate::detector::Detector;
use crate::error::ConfigError;
use crate::params::{FeedMode, MasterMode, ModelConfig};
use crate::rig::RigInput;
use crate::task::{bounds, Drilling, Env, EnvSpec, EpisodeRng, FieldSpec, Space, StepInfo, Task, Transition};

/// Environment version (see the version history above).
pub const VERSION: u32 = 0;

/// Signals per haptic cycle in the observation window.
pub const SIGNALS: usize = 5;

/// Stop, rewards and episode end of `Breakthrough`. TOML table `[breakthrough]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BreakthroughParams {
    /// Episode length before truncation, s. Default 60.
    pub time_limit_s: f64,
    /// Delay from the stop decision to the trigger's release, s. Default 0.01 (a robotic stop;
    /// set about 0.2 for a human told by an alarm).
    pub stop_latency_s: f64,
    /// Feed speed below which the drill is at rest, m/s. Default 1e-4.
    pub rest_speed_m_s: f64,
    /// Penalty of a stop before onset. Default 20.
    pub false_alarm_penalty: f64,
    /// Penalty of reaching the critical structure. Default 50.
    pub miss_penalty: f64,
    /// Penalty per metre of overshoot past completion, 1/m. Default 1000.
    pub overshoot_per_m: f64,
}

impl Default for BreakthroughParams {
    fn default() -> Self {
        Self {
            time_limit_s: 60.0,
            stop_latency_s: 0.01,
            rest_speed_m_s: 1e-4,
            false_alarm_penalty: 20.0,
            miss_penalty: 50.0,
            overshoot_per_m: 1000.0,
        }
    }
}

impl BreakthroughParams {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let checks = [
            ("time_limit_s", self.time_limit_s, 0.01, 3600.0),
            ("stop_latency_s", self.stop_latency_s, 0.0, 2.0),
            ("rest_speed_m_s", self.rest_speed_m_s, 1e-7, 1e-2),
            ("false_alarm_penalty", self.false_alarm_penalty, 0.0, 1e6),
            ("miss_penalty", self.miss_penalty, 0.0, 1e6),
            ("overshoot_per_m", self.overshoot_per_m, 0.0, 1e6),
        ];
        crate::params::check_all("breakthrough", &checks)
    }
}

/// The `Breakthrough` task.
#[derive(Debug, Clone)]
pub struct Breakthrough {
    config: ModelConfig,
    spec: EnvSpec,
}

impl Breakthrough {
    /// Builds the task from a validated configuration (modes are forced, see the docs).
    pub fn new(config: &ModelConfig) -> Self {
        let mut config = *config;
        config.feed.mode = FeedMode::Thrust;
        config.master.mode = MasterMode::Position;
        let s = &config.sensors;
        let f = FieldSpec::new;
        let signals = vec![
            f("thrust_n", "N", bounds(&s.thrust_n), "thrust load cell"),
            f("torque_nm", "N·m", bounds(&s.torque_nm), "shaft torque sensor"),
            f("omega_rad_s", "rad/s", bounds(&s.speed_rad_s), "encoder speed"),
            f("current_a", "A", bounds(&s.current_a), "motor current"),
            f("depth_m", "m", bounds(&s.position_m), "feed position"),
        ];
        let p = &config.breakthrough;
        let spec = EnvSpec {
            task: "Breakthrough",
            version: VERSION,
            observation: Space::boxed(signals, config.timing.cycles_per_decision()),
            action: Space::Discrete { n: 2, names: vec!["continue", "stop"] },
            decision_period_s: config.timing.decision_period_s,
            max_episode_steps: (p.time_limit_s / config.timing.decision_period_s).round() as u32,
            info_fields: StepInfo::fields(),
        };
        Self { config, spec }
    }
}

impl Task for Breakthrough {
    type Env = BreakthroughEnv;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn make_env(&self) -> BreakthroughEnv {
        BreakthroughEnv {
            core: Drilling::new(&self.config),
            params: self.config.breakthrough,
            max_steps: self.spec.max_episode_steps,
            hand: DrawnHand::default(),
            detector: Detector::new(&self.config.detector, self.config.timing.haptic_period_s),
            alarm_time_s: f64::INFINITY,
            stop_at_s: None,
            false_alarm: false,
            release_at_s: f64::INFINITY,
            peak_thrust_n: 0.0,
        }
    }
}

/// The hand of one episode, drawn from `hand.*`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct DrawnHand {
    pub force_n: f64,
    pub force_rise_s: f64,
    pub wobble: f64,
    pub wobble_hz: f64,
    pub wobble_phase_rad: f64,
    pub mass_kg: f64,
    pub damping_n_s_per_m: f64,
    pub reaction_time_s: f64,
    pub spindle_speed_rad_s: f64,
}

/// One `Breakthrough` environment.
#[derive(Debug, Clone)]
pub struct BreakthroughEnv {
    core: Drilling,
    params: BreakthroughParams,
    max_steps: u32,
    hand: DrawnHand,
    /// The built-in detector (`detector.kind`; `none` leaves stopping to the agent and the hand).
    detector: Detector,
    /// When the stop was decided (agent or detector), s.
    alarm_time_s: f64,
    /// When the stop takes effect (trigger released), s.
    stop_at_s: Option<f64>,
    false_alarm: bool,
    /// When the hand takes its force off, s (∞ until it has felt breakthrough or been stopped).
    release_at_s: f64,
    /// Peak true thrust since the apex entered the far cortex, N (what the hand feels drop).
    peak_thrust_n: f64,
}

impl BreakthroughEnv {
    /// The hand of the current episode.
    pub fn hand(&self) -> &DrawnHand {
        &self.hand
    }

    /// The stop decision (agent or detector), once: the trigger is released after the stop
    /// latency, and the hand, told to stop, lets go after its reaction time.
    fn stop(&mut self) {
        if self.stop_at_s.is_some() {
            return;
        }
        let s = self.core.rig.last();
        self.alarm_time_s = s.t_s;
        self.stop_at_s = Some(s.t_s + self.params.stop_latency_s);
        self.false_alarm = s.depth_m < self.core.bone.exit_depth_m();
        self.release_at_s = self.release_at_s.min(s.t_s + self.hand.reaction_time_s);
    }

    fn write_row(row: &mut [f32], s: &crate::rig::CycleSample) {
        row.copy_from_slice(&[
            s.thrust_meas_n as f32,
            s.torque_meas_nm as f32,
            s.omega_meas_rad_s as f32,
            s.current_meas_a as f32,
            s.position_meas_m as f32,
        ]);
    }
}

impl Env for BreakthroughEnv {
    fn reset(&mut self, rng: EpisodeRng, obs: &mut [f32]) -> StepInfo {
        self.core.reset(rng);
        let h = &self.core.config.hand;
        let r = &mut self.core.rng;
        self.hand = DrawnHand {
            force_n: h.force_n.at(r.random()),
            force_rise_s: h.force_rise_s.at(r.random()),
            wobble: h.force_wobble.at(r.random()),
            wobble_hz: h.force_wobble_hz.at(r.random()),
            wobble_phase_rad: r.random::<f64>() * 2.0 * PI,
            mass_kg: h.mass_kg.at(r.random()),
            damping_n_s_per_m: h.arm_damping_n_s_per_m.at(r.random()),
            reaction_time_s: h.reaction_time_s.at(r.random()),
            spindle_speed_rad_s: h.spindle_speed_rad_s.at(r.random()),
        };
        self.core.rig.set_hand(self.hand.mass_kg, self.hand.damping_n_s_per_m);
        self.stop_at_s = None;
        self.false_alarm = false;
        self.release_at_s = f64::INFINITY;
        self.peak_thrust_n = 0.0;
        self.detector = Detector::new(&self.core.config.detector, self.core.config.timing.haptic_period_s);
        self.alarm_time_s = f64::INFINITY;
        let s = *self.core.rig.last();
        for row in obs.chunks_exact_mut(SIGNALS) {
            Self::write_row(row, &s);
        }
        self.core.truth()
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Transition {
        if action[0] >= 0.5 {
            self.stop();
        }
        let k1 = self.core.config.slave.speed_ref_gain;
        let fraction = self.core.config.hand.perceive_fraction;
        let far_start = self.core.bone.far_cortex_depth_m();
        let exit = self.core.bone.exit_depth_m();
        let hand = self.hand;
        for row in obs.chunks_exact_mut(SIGNALS) {
            let t = self.core.rig.last().t_s;
            let released = t >= self.release_at_s;
            let stopped = released || self.stop_at_s.is_some_and(|at| t >= at);
            let push = if released {
                0.0
            } else {
                let rise = if hand.force_rise_s > 0.0 { (t / hand.force_rise_s).min(1.0) } else { 1.0 };
                hand.force_n * rise * (1.0 + hand.wobble * (2.0 * PI * hand.wobble_hz * t + hand.wobble_phase_rad).sin())
            };
            let trigger = if stopped { 0.0 } else { hand.spindle_speed_rad_s / k1 };
            let s = *self.core.cycle(&RigInput { trigger, feed: push, load_torque_nm: 0.0 });
            Self::write_row(row, &s);
            if self.detector.update(&s) {
                self.stop();
            }
            // The hand feels breakthrough when, with the far cortex giving way, the thrust has
            // fallen to `perceive_fraction` of its peak there; it lets go a reaction time later.
            if s.depth_m >= far_start {
                self.peak_thrust_n = self.peak_thrust_n.max(s.thrust_n);
            }
            if s.depth_m >= exit && s.thrust_n <= fraction * self.peak_thrust_n && self.release_at_s.is_infinite() {
                self.release_at_s = s.t_s + hand.reaction_time_s;
            }
        }
        self.core.steps += 1;
        let s = *self.core.rig.last();
        let mut info = self.core.truth();
        info.false_alarm = self.false_alarm;
        info.alarm_time_s = self.alarm_time_s;
        let stopped = s.t_s >= self.release_at_s || self.stop_at_s.is_some_and(|at| s.t_s >= at);
        let at_rest = stopped && s.feed_rate_m_s.abs() < self.params.rest_speed_m_s;
        let terminated = info.injury || at_rest;
        let reward = if !terminated {
            0.0
        } else if info.injury {
            -self.params.miss_penalty
        } else if self.false_alarm {
            -self.params.false_alarm_penalty
        } else {
            -self.params.overshoot_per_m * info.overshoot_m
        };
        info.success = at_rest && !info.injury && !self.false_alarm;
        Transition { reward: reward as f32, terminated, truncated: !terminated && self.core.steps >= self.max_steps, info }
    }
}
