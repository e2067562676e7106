//! Deterministic experiments: the paper's §IV(i) and §IV(ii) (docs/model.md §1) and one bone
//! drilled at constant feed. Each returns the per-haptic-cycle samples; the binary writes
//! them as CSV and plots.

use std::f64::consts::PI;

use crate::config::ModelConfig;
use crate::physics::bone::Bone;
use crate::physics::params::{FeedMode, MasterMode};
use crate::physics::rig::{CycleSample, Rig, RigInput};
use crate::tasks::task::episode_rng;

/// The trigger input of `paper-idle` (the paper's Fig. 4 is lost; this is ours), rad:
/// rest, a ramp to 0.1 rad, a step to 0.2 rad, a ramp down to 0.05 rad, release.
pub fn idle_trigger_rad(t_s: f64) -> f64 {
    match t_s {
        t if t < 0.2 => 0.0,
        t if t < 0.6 => 0.1 * (t - 0.2) / 0.4,
        t if t < 1.0 => 0.1,
        t if t < 1.4 => 0.2,
        t if t < 1.8 => 0.2 - 0.15 * (t - 1.4) / 0.4,
        t if t < 2.1 => 0.05,
        _ => 0.0,
    }
}

/// Length of `paper-idle`, s.
pub const IDLE_DURATION_S: f64 = 2.5;

/// The trigger angle held in `paper-load`, rad (→ 100 rad/s with K1 = 1000).
pub const LOAD_TRIGGER_RAD: f64 = 0.1;

/// The external torque of `paper-load`, N·m: none while the drill spins up, a 0.1 N·m step,
/// a ramp to 0.3 N·m (above a cortical cut, below the drive's margin), then none again.
pub fn load_torque_nm(t_s: f64) -> f64 {
    match t_s {
        t if t < 0.5 => 0.0,
        t if t < 1.0 => 0.1,
        t if t < 1.5 => 0.1 + 0.2 * (t - 1.0) / 0.5,
        t if t < 2.0 => 0.3,
        _ => 0.0,
    }
}

/// Length of `paper-load`, s.
pub const LOAD_DURATION_S: f64 = 2.5;

/// A rig in position mode with its apex held in air (no cutting), for the paper scenarios.
fn air_rig(config: &ModelConfig) -> (Rig, Bone) {
    let mut cfg = config.physics();
    cfg.master.mode = MasterMode::Position;
    cfg.feed.mode = FeedMode::FeedRate;
    let mut bone = Bone::new(&cfg.bit);
    let mut bone_cfg = cfg.bone;
    bone_cfg.randomize = false;
    bone.generate(&bone_cfg, &cfg.bit, &mut episode_rng(0, 0));
    (Rig::new(&cfg), bone)
}

fn run(config: &ModelConfig, duration_s: f64, input: impl Fn(f64) -> RigInput) -> Vec<CycleSample> {
    let (mut rig, mut bone) = air_rig(config);
    let mut rng = episode_rng(0, 0);
    let cycles = (duration_s / config.timing.haptic_period_s).round() as usize;
    let mut out = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let t = rig.last().t_s;
        out.push(*rig.step_cycle(&mut bone, &input(t), &mut rng));
    }
    out
}

/// §IV(i): zero external torque, master position varied ([`idle_trigger_rad`]).
/// ω_s follows K1·θm and Tm follows K_velocity·ω_s.
pub fn paper_idle(config: &ModelConfig) -> Vec<CycleSample> {
    run(config, IDLE_DURATION_S, |t| RigInput {
        trigger: idle_trigger_rad(t),
        feed: 0.0,
        load_torque_nm: 0.0,
    })
}

/// §IV(ii): master position constant, external torque varied ([`load_torque_nm`]).
/// Tm follows K_torque·T_ext; ω_s dips under each load change and recovers.
pub fn paper_load(config: &ModelConfig) -> Vec<CycleSample> {
    run(config, LOAD_DURATION_S, |t| RigInput {
        trigger: LOAD_TRIGGER_RAD,
        feed: 0.0,
        load_torque_nm: load_torque_nm(t),
    })
}

/// Spindle speed of the `drill` scenario, rad/s (1000 rpm).
pub const DRILL_SPEED_RAD_S: f64 = 1000.0 * PI / 30.0;
/// Feed of the `drill` scenario, m/s (2 mm/s).
pub const DRILL_FEED_M_S: f64 = 2e-3;

/// One bone drilled at constant feed.
#[derive(Debug, Clone)]
pub struct DrillRun {
    pub samples: Vec<CycleSample>,
    pub bone: Bone,
}

/// Draws one bone from `config.bone` with episode 0 of `seed` and drills it at 2 mm/s and
/// 1000 rpm (feed-rate mode) from the start position until 5 mm past breakthrough
/// completion or the critical structure, whichever comes first.
pub fn drill(config: &ModelConfig, seed: u64) -> DrillRun {
    drill_at(config, seed, DRILL_SPEED_RAD_S, DRILL_FEED_M_S)
}

/// [`drill`] at another spindle speed (rad/s) and feed speed (m/s).
pub fn drill_at(config: &ModelConfig, seed: u64, speed_rad_s: f64, feed_m_s: f64) -> DrillRun {
    drill_to(config, seed, speed_rad_s, feed_m_s, |b| {
        (b.completion_depth_m() + 5e-3).min(b.critical_depth_m())
    })
}

/// [`drill_at`] until the apex reaches `end(&bone)`, m.
pub fn drill_to(
    config: &ModelConfig,
    seed: u64,
    speed_rad_s: f64,
    feed_m_s: f64,
    end: impl Fn(&Bone) -> f64,
) -> DrillRun {
    let mut cfg = config.physics();
    cfg.master.mode = MasterMode::Position;
    cfg.feed.mode = FeedMode::FeedRate;
    let mut rng = episode_rng(seed, 0);
    let mut bone = Bone::new(&cfg.bit);
    bone.generate(&cfg.bone, &cfg.bit, &mut rng);
    let mut rig = Rig::new(&cfg);
    let end = end(&bone);
    let input = RigInput {
        trigger: speed_rad_s / cfg.slave.speed_ref_gain,
        feed: feed_m_s,
        load_torque_nm: 0.0,
    };
    // Long enough for the whole path at the commanded feed, with room for stalls.
    let max_cycles = ((end - cfg.feed.start_depth_m) / feed_m_s * 3.0 / cfg.timing.haptic_period_s)
        as usize
        + 1000;
    let mut samples = Vec::with_capacity(max_cycles.min(200_000));
    while rig.last().depth_m < end && samples.len() < max_cycles {
        samples.push(*rig.step_cycle(&mut bone, &input, &mut rng));
    }
    DrillRun { samples, bone }
}
