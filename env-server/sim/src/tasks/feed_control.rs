#![doc = include_str!("feed_control.md")]
//!
//! The version history is [`VERSIONS`].

use serde::{Deserialize, Serialize};

use crate::checks::{all_finite, same, within, within_field, Checked, Sentinel};
use crate::error::ConfigError;
use crate::error::SimError;
use crate::physics::params::{FeedMode, MasterMode, PhysicsParams};
use crate::physics::rig::{CycleSample, RigInput};
use crate::tasks::felt::{FeedLaw, Felt, LayerRule, BEHIND, RESISTANCE_BOUNDS};
use crate::tasks::task::{
    bounds, Drilling, Env, EnvSpec, Episode, EpisodeRng, FieldSpec, Space, StepInfo, Task,
    TaskVersion, Transition,
};

/// The newest version, what `FeedControl::new` builds (see the version history above).
pub const VERSION: u32 = 3;

/// Every version, oldest first: the runnable ones keep their own behaviour, each pinned by its
/// golden trajectory (`sim/tests/batch.rs`).
pub const VERSIONS: [TaskVersion; 4] = [
    TaskVersion {
        version: 0,
        change: "initial version (never released)",
        retired: Some("an 11-element observation with no resistance, temperature or felt profile, on the model before calibration; no release ships it"),
    },
    TaskVersion {
        version: 1,
        change: "observation 11 → 22 (resistance, resistance fraction, temperature, felt profile); the dose penalty, the completion bonus, the heat penalty 1 → 5 /s; a stop past the exit ends the episode",
        retired: Some("its physics is the model before calibration, not kept beside the calibrated one; release 0.1.0 reproduces it"),
    },
    TaskVersion {
        version: 2,
        change: "the calibrated model ([calibration report](../../validation/calibration.md)) and the detector benchmark's default bones (`bone.site = \"mixed\"`, half osteoporotic)",
        retired: None,
    },
    TaskVersion {
        version: 3,
        change: "the hard-layer count of Breakthrough-v5: a layer that stands out from what it follows counts, so a pedicle's far wall counts on 95 % / 90 % of normal / osteoporotic pedicles (v2: 83 % / 80 %); physics, rewards and the observation's layout are v2's",
        retired: None,
    },
];

/// The hard-layer count of a runnable version.
fn layer_rule(version: u32) -> LayerRule {
    if version >= 3 {
        LayerRule::Contrast
    } else {
        LayerRule::Peak
    }
}

/// Upper bound of the `hard_layers` observation.
const MAX_HARD_LAYERS: f32 = 8.0;

/// Bounds of the `temperature_c` observation, °C.
const TEMPERATURE_BOUNDS: (f32, f32) = (0.0, 150.0);

/// The `temperature_c` observation: the bone temperature inside its bounds.
fn temperature_reading(temperature_c: f64) -> f32 {
    (temperature_c as f32).clamp(TEMPERATURE_BOUNDS.0, TEMPERATURE_BOUNDS.1)
}

/// Rewards and episode end of `FeedControl`. TOML table `[feed_control]`.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Serialize,
    Deserialize,
    documented::Documented,
    documented::DocumentedFields,
)]
#[serde(default, deny_unknown_fields)]
pub struct FeedControlParams {
    /// Episode length before truncation, s. Default 30.
    pub time_limit_s: f64,
    /// Thrust above which the thrust penalty applies, N. Default 200 (just above the
    /// 176–198 N of a 2 mm/s cortical cut, MacAvelia 2012).
    pub safe_thrust_n: f64,
    /// Largest overshoot past completion that still counts as success, m. Default 2e-3.
    pub overshoot_tolerance_m: f64,
    /// Guide speed below which the drill counts as stopped, m/s. Default 1e-5.
    pub stop_speed_m_s: f64,
    /// How long the drill must stay stopped after completion to succeed, s. Default 0.05.
    pub stop_hold_s: f64,
    /// Reward per metre of progress through bone, 1/m. Default 1000.
    pub progress_per_m: f64,
    /// Penalty per metre of overshoot, 1/m. Default 5000.
    pub overshoot_per_m: f64,
    /// Penalty per second of relative thrust excess, 1/s. Default 10.
    pub thrust_penalty_per_s: f64,
    /// Penalty per second at or above the necrosis threshold, 1/s. Default 5: more than the
    /// progress of the fastest feed (5 mm/s), so that above 47 °C slowing down pays.
    pub heat_penalty_per_s: f64,
    /// Penalty for a whole necrosis dose of CEM43, paid as the dose accrues, 1. Default 20
    /// (as much again as the terminal `necrosis_penalty`).
    pub dose_penalty: f64,
    /// Penalty per second of episode time, 1/s. Default 0.1.
    pub time_penalty_per_s: f64,
    /// Bonus when breakthrough completes, 1. Default 5: past the exit the thrust fades to
    /// nothing over the cone, and without a reward for the last fraction of a millimetre a
    /// policy learns to stop just short of it, where the thrust already reads zero.
    pub completion_bonus: f64,
    /// Bonus on success. Default 10.
    pub success_bonus: f64,
    /// Penalty for a premature stop (held in the exit cone, before completion), 1. Default 10.
    pub premature_stop_penalty: f64,
    /// Penalty on injury. Default 50.
    pub injury_penalty: f64,
    /// Penalty on necrosis. Default 20.
    pub necrosis_penalty: f64,
}

impl Default for FeedControlParams {
    fn default() -> Self {
        Self {
            time_limit_s: 30.0,
            safe_thrust_n: 200.0,
            overshoot_tolerance_m: 2e-3,
            stop_speed_m_s: 1e-5,
            stop_hold_s: 0.05,
            progress_per_m: 1000.0,
            overshoot_per_m: 5000.0,
            thrust_penalty_per_s: 10.0,
            heat_penalty_per_s: 5.0,
            dose_penalty: 20.0,
            time_penalty_per_s: 0.1,
            completion_bonus: 5.0,
            success_bonus: 10.0,
            premature_stop_penalty: 10.0,
            injury_penalty: 50.0,
            necrosis_penalty: 20.0,
        }
    }
}

impl FeedControlParams {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let checks = [
            ("time_limit_s", self.time_limit_s, 0.01, 3600.0),
            ("safe_thrust_n", self.safe_thrust_n, 1.0, 2000.0),
            (
                "overshoot_tolerance_m",
                self.overshoot_tolerance_m,
                0.0,
                0.05,
            ),
            ("stop_speed_m_s", self.stop_speed_m_s, 0.0, 1e-3),
            ("stop_hold_s", self.stop_hold_s, 0.0, 10.0),
            ("progress_per_m", self.progress_per_m, 0.0, 1e6),
            ("overshoot_per_m", self.overshoot_per_m, 0.0, 1e6),
            ("thrust_penalty_per_s", self.thrust_penalty_per_s, 0.0, 1e6),
            ("heat_penalty_per_s", self.heat_penalty_per_s, 0.0, 1e6),
            ("dose_penalty", self.dose_penalty, 0.0, 1e6),
            ("time_penalty_per_s", self.time_penalty_per_s, 0.0, 1e6),
            ("completion_bonus", self.completion_bonus, 0.0, 1e6),
            ("success_bonus", self.success_bonus, 0.0, 1e6),
            (
                "premature_stop_penalty",
                self.premature_stop_penalty,
                0.0,
                1e6,
            ),
            ("injury_penalty", self.injury_penalty, 0.0, 1e6),
            ("necrosis_penalty", self.necrosis_penalty, 0.0, 1e6),
        ];
        crate::physics::params::check_all("feed_control", &checks)
    }
}

/// The `FeedControl` task.
#[derive(Debug, Clone)]
pub struct FeedControl {
    physics: PhysicsParams,
    /// The core every env starts as a clone of, so that they share its constants.
    core: Drilling,
    params: FeedControlParams,
    rule: LayerRule,
    spec: EnvSpec,
}

impl FeedControl {
    /// Builds the newest version from validated parameters (modes are forced, see the docs).
    pub fn new(physics: &PhysicsParams, params: &FeedControlParams) -> Self {
        Self::build(physics, params, VERSION)
    }

    /// Builds `version`, which must be runnable ([`VERSIONS`]).
    pub fn with_version(
        physics: &PhysicsParams,
        params: &FeedControlParams,
        version: u32,
    ) -> Result<Self, SimError> {
        crate::tasks::task::check_version("FeedControl", &VERSIONS, version)?;
        Ok(Self::build(physics, params, version))
    }

    fn build(physics: &PhysicsParams, params: &FeedControlParams, version: u32) -> Self {
        let mut physics = *physics;
        physics.feed.mode = FeedMode::FeedRate;
        physics.master.mode = MasterMode::Position;
        let s = &physics.sensors;
        let p = params;
        let f = FieldSpec::new;
        let thrust = bounds(&s.thrust_n);
        let torque = bounds(&s.torque_nm);
        let speed = bounds(&s.speed_rad_s);
        let span = thrust.1 - thrust.0;
        let kt = physics.haptic.k_torque as f32;
        let kvel = physics.haptic.k_velocity_nm_s_per_rad as f32;
        let tm = (
            kt * torque.0 + kvel * speed.0.min(0.0),
            kt * torque.1 + kvel * speed.1,
        );
        let mut obs = vec![
            f(
                "depth_m",
                "m",
                bounds(&s.position_m),
                "feed position at the end of the period",
            ),
            f(
                "feed_rate_m_s",
                "m/s",
                (0.0, physics.feed.max_feed_rate_m_s as f32),
                "mean guide speed",
            ),
            f("omega_rad_s", "rad/s", speed, "mean encoder speed"),
            f("thrust_n", "N", thrust, "mean thrust reading"),
            f(
                "thrust_change_n",
                "N",
                (-span, span),
                "last minus first thrust reading of the period",
            ),
            f("torque_nm", "N·m", torque, "mean shaft-torque reading"),
            f(
                "current_a",
                "A",
                bounds(&s.current_a),
                "mean motor-current reading",
            ),
            f(
                "haptic_torque_nm",
                "N·m",
                tm,
                "mean haptic torque on the trigger",
            ),
            f("time_s", "s", (0.0, p.time_limit_s as f32), "episode time"),
            f(
                "peak_thrust_n",
                "N",
                thrust,
                "largest mean thrust reading so far",
            ),
            f(
                "hard_layers",
                "1",
                (0.0, MAX_HARD_LAYERS),
                "hard layers felt so far",
            ),
            f(
                "resistance_n_per_m",
                "N/m",
                RESISTANCE_BOUNDS,
                "mean thrust per feed per revolution, held while nearly stopped",
            ),
            f(
                "resistance_fraction",
                "1",
                (-1.0, 1.0),
                "resistance over its peak so far (0 before contact)",
            ),
            f(
                "temperature_c",
                "°C",
                TEMPERATURE_BOUNDS,
                "bone temperature beside the hole",
            ),
        ];
        obs.extend(
            BEHIND
                .iter()
                .map(|&(_, name, doc)| f(name, "1", (-1.0, 1.0), doc)),
        );
        let act = vec![
            f(
                "feed",
                "1",
                (-1.0, 1.0),
                "feed speed command: (a+1)/2 · feed.max_feed_rate_m_s",
            ),
            f(
                "trigger",
                "1",
                (-1.0, 1.0),
                "trigger command: (a+1)/2 · master.theta_max_rad",
            ),
        ];
        let spec = EnvSpec {
            task: "FeedControl",
            version,
            observation: Space::boxed(obs, 1),
            action: Space::boxed(act, 1),
            decision_period_s: physics.timing.decision_period_s,
            max_episode_steps: (p.time_limit_s / physics.timing.decision_period_s).round() as u32,
            info_fields: StepInfo::fields(),
        };
        Self {
            core: Drilling::new(&physics),
            physics,
            params: *params,
            rule: layer_rule(version),
            spec,
        }
    }
}

impl Task for FeedControl {
    type Env = FeedControlEnv;
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn make_env(&self) -> FeedControlEnv {
        FeedControlEnv {
            core: self.core.clone(),
            params: self.params,
            max_steps: self.spec.max_episode_steps,
            cycles: self.physics.timing.cycles_per_decision(),
            max_feed: self.physics.feed.max_feed_rate_m_s,
            theta_max: self.physics.master.theta_max_rad,
            felt: Felt::new(self.rule),
            stopped_s: 0.0,
            dose_limit_min: self.physics.thermal.necrosis_cem43_min,
            input: RigInput::default(),
            before: CycleSample::default(),
            sums: StepSums::default(),
        }
    }
}

/// One `FeedControl` environment.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct FeedControlEnv {
    core: Drilling,
    params: FeedControlParams,
    max_steps: u32,
    cycles: usize,
    max_feed: f64,
    theta_max: f64,
    felt: Felt,
    /// Time the drill has been stopped past the exit, s.
    stopped_s: f64,
    /// CEM43 dose that counts as necrosis, min.
    dose_limit_min: f64,
    /// The step under way: the rig's input (the same every cycle), the sample it started from,
    /// and its running sums.
    input: RigInput,
    before: CycleSample,
    sums: StepSums,
}

/// Sums over the cycles of one step, of what the observation averages (SI units; `excess` is
/// the thrust's excess over the safe thrust, relative, times seconds).
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
struct StepSums {
    v: f64,
    w: f64,
    thrust: f64,
    torque: f64,
    current: f64,
    tm: f64,
    excess: f64,
    /// Measured thrust of the step's first cycle, N.
    first_thrust: f64,
}

impl Env for FeedControlEnv {
    fn reset(&mut self, rng: EpisodeRng, obs: &mut [f32]) -> StepInfo {
        self.core.reset(rng);
        let s = *self.core.rig.last();
        self.felt.reset();
        self.stopped_s = 0.0;
        obs.fill(0.0);
        obs[0] = s.position_meas_m as f32;
        obs[13] = temperature_reading(s.temperature_c);
        self.core.truth()
    }

    fn cycles_per_step(&self) -> usize {
        self.cycles
    }

    fn adopt(&mut self, start: &Self, live: bool) -> Checked {
        // The configuration's: the tables, then what the task derives from them.
        same("params", &self.params, &start.params)?;
        same("max_steps", &self.max_steps, &start.max_steps)?;
        same("cycles", &self.cycles, &start.cycles)?;
        same("max_feed", &self.max_feed, &start.max_feed)?;
        same("theta_max", &self.theta_max, &start.theta_max)?;
        same(
            "dose_limit_min",
            &self.dose_limit_min,
            &start.dose_limit_min,
        )?;
        let episode = Episode {
            live,
            max_steps: start.max_steps,
            cycles: start.cycles,
            max_feed: start.max_feed,
        };
        within_field("core", self.core.adopt(&start.core, &episode))?;
        let thrust_max = start.core.physics.sensors.thrust_n.max;
        within_field(
            "felt",
            self.felt.adopt(&start.felt, self.core.steps, thrust_max),
        )?;
        let s = *self.core.rig.last();
        let period = self.core.rig.period_s();
        within("stopped_s", self.stopped_s, 0.0, s.t_s + period)?;
        if live && self.stopped_s > 0.0 && self.stopped_s + 0.5 * period >= self.params.stop_hold_s
        {
            return Err(format!(
                "stopped_s = {} in an episode still running (a stop held for stop_hold_s ends it)",
                self.stopped_s
            ));
        }
        let truth = self.core.truth();
        if live && (truth.injury || truth.necrosis) {
            return Err(format!(
                "core.rig: {} in an episode still running (it ends the episode)",
                if truth.injury {
                    "an injury"
                } else {
                    "necrosis"
                }
            ));
        }
        // `input`, `before` and `sums` are the step under way's, set again when a step begins.
        all_finite(
            &*self,
            &[("onset_time_s", Sentinel::Never)],
            &["core.physics", "params"],
        )
    }

    fn begin_step(&mut self, action: &[f32]) {
        let feed = 0.5 * (f64::from(action[0]).clamp(-1.0, 1.0) + 1.0) * self.max_feed;
        let trigger = 0.5 * (f64::from(action[1]).clamp(-1.0, 1.0) + 1.0) * self.theta_max;
        self.input = RigInput {
            trigger,
            feed,
            load_torque_nm: 0.0,
        };
        self.before = *self.core.rig.last();
        self.sums = StepSums::default();
    }

    fn cycle_input(&mut self) -> RigInput {
        self.input
    }

    fn after_cycle(&mut self, k: usize, _obs: &mut [f32]) {
        let (s, sums, safe) = (
            self.core.rig.last(),
            &mut self.sums,
            self.params.safe_thrust_n,
        );
        if k == 0 {
            sums.first_thrust = s.thrust_meas_n;
        }
        sums.v += s.feed_rate_m_s;
        sums.w += s.omega_meas_rad_s;
        sums.thrust += s.thrust_meas_n;
        sums.torque += s.torque_meas_nm;
        sums.current += s.current_meas_a;
        sums.tm += s.t_m_nm;
        sums.excess += (s.thrust_n - safe).max(0.0) / safe * self.core.rig.period_s();
    }

    fn core(&mut self) -> &mut Drilling {
        &mut self.core
    }

    fn end_step(&mut self, obs: &mut [f32]) -> Transition {
        let p = &self.params;
        let completion = self.core.bone.completion_depth_m();
        let before = self.before;
        let period = self.core.rig.period_s();
        let StepSums {
            v,
            w,
            thrust,
            torque,
            current,
            tm,
            excess,
            first_thrust,
        } = self.sums;
        self.core.steps += 1;
        let s = *self.core.rig.last();
        let n = self.cycles as f64;
        self.felt.update(
            thrust / n,
            v / n,
            w / n,
            Felt::MIN_FEED_FRACTION * self.max_feed,
            s.position_meas_m,
            FeedLaw::Linear,
        );
        obs[..14].copy_from_slice(&[
            s.position_meas_m as f32,
            (v / n) as f32,
            (w / n) as f32,
            (thrust / n) as f32,
            (s.thrust_meas_n - first_thrust) as f32,
            (torque / n) as f32,
            (current / n) as f32,
            (tm / n) as f32,
            s.t_s as f32,
            self.felt.peak_thrust_n as f32,
            (self.felt.layers as f32).min(MAX_HARD_LAYERS),
            self.felt.resistance_n_per_m as f32,
            self.felt.fraction(self.felt.resistance_n_per_m) as f32,
            temperature_reading(s.temperature_c),
        ]);
        for (o, &(behind, ..)) in obs[14..].iter_mut().zip(&BEHIND) {
            *o = self.felt.behind(s.position_meas_m, behind) as f32;
        }

        let mut info = self.core.truth();
        let progress = s.depth_m.clamp(0.0, completion) - before.depth_m.clamp(0.0, completion);
        let overshoot_before = (before.depth_m - completion).max(0.0);
        let hot = s.time_above_threshold_s - before.time_above_threshold_s;
        // A zero necrosis dose ends the episode at the first dose: nothing to warn about.
        let dose_fraction = if self.dose_limit_min > 0.0 {
            (s.cem43_min - before.cem43_min) / self.dose_limit_min
        } else {
            0.0
        };
        let mut reward = p.progress_per_m * progress
            - p.overshoot_per_m * (info.overshoot_m - overshoot_before)
            - p.thrust_penalty_per_s * excess
            - p.heat_penalty_per_s * hot
            - p.dose_penalty * dose_fraction
            - p.time_penalty_per_s * n * period;
        if before.depth_m < completion && s.depth_m >= completion {
            reward += p.completion_bonus;
        }
        // Past the exit, a stop held for `stop_hold_s` is the decision that the hole is through.
        let stopped = info.breakthrough_onset && s.feed_rate_m_s.abs() < p.stop_speed_m_s;
        self.stopped_s = if stopped {
            self.stopped_s + n * period
        } else {
            0.0
        };
        // Half a cycle of slack: the hold is counted in whole decision periods.
        let decided = stopped && self.stopped_s + 0.5 * period >= p.stop_hold_s;
        info.success =
            decided && info.breakthrough_complete && info.overshoot_m <= p.overshoot_tolerance_m;
        info.false_alarm = decided && !info.breakthrough_complete;
        if info.success {
            reward += p.success_bonus;
        }
        if info.false_alarm {
            reward -= p.premature_stop_penalty;
        }
        if info.injury {
            reward -= p.injury_penalty;
        }
        if info.necrosis {
            reward -= p.necrosis_penalty;
        }
        let terminated = decided || info.injury || info.necrosis;
        Transition {
            reward: reward as f32,
            terminated,
            truncated: !terminated && self.core.steps >= self.max_steps,
            info,
        }
    }
}
