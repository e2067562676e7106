//! What the integration tests share (each test crate uses a part: the rest is dead code there).
#![allow(dead_code)]

use osteodrill_sim::physics::params::Interval;
use osteodrill_sim::ModelConfig;

/// The docs/model.md default bone without sensor noise, with round cortical constants (K_s
/// 1 GPa, K_p 1.2 J/mm³), eq. 3 linear in the feed per revolution (no size effect or strain
/// rate) and the thermal constants C = 2 J/K, G = 0.4 W/K, so that the tests' numbers can be
/// derived by hand (the calibrated laws have tests of their own, tests/physics.rs).
pub fn hand_checkable() -> ModelConfig {
    let mut cfg = ModelConfig::default();
    cfg.sensors.noise_scale = 0.0;
    cfg.bone.randomize = false;
    cfg.bone.cortical.ks_pa = Interval::fixed(1e9);
    cfg.bone.cortical.kp_j_per_m3 = Interval::fixed(1.2e9);
    cfg.cutting.thrust_size_exponent = 0.0;
    cfg.cutting.power_size_exponent = 0.0;
    cfg.cutting.thrust_speed_exponent = 0.0;
    cfg.cutting.power_speed_exponent = 0.0;
    cfg.thermal.capacity_j_per_k = 2.0;
    cfg.thermal.conductance_w_per_k = 0.4;
    cfg
}

/// Every output of a batch's last step, as bytes (infos by their Debug form, which tells
/// every float apart that differs in its bits but for NaN payloads).
pub fn view_bytes(v: &osteodrill_sim::BatchView<'_>) -> Vec<u8> {
    let mut out: Vec<u8> = v
        .obs
        .iter()
        .chain(v.final_obs)
        .chain(v.reward)
        .flat_map(|x| x.to_le_bytes())
        .collect();
    out.extend(
        v.terminated
            .iter()
            .chain(v.truncated)
            .chain(v.final_mask)
            .map(|&x| x as u8),
    );
    out.extend(v.episode.iter().flat_map(|k| k.to_le_bytes()));
    out.extend(format!("{:?}", v.info).into_bytes());
    out
}
