//! docs/model.md §6 invariants and the §4 default check, against numbers derived by hand.

use osteodrill_sim::physics::bone::{Bone, Layer};
use osteodrill_sim::physics::params::{
    MasterMode, TorqueSensing, VelocityController, CORTICAL_KP_MID_J_PER_M3, CORTICAL_KS_MID_PA,
};
use osteodrill_sim::physics::rig::{CycleSample, Rig, RigInput};
use osteodrill_sim::{scenario, ModelConfig};
use std::f64::consts::PI;

mod common;

/// The hand-checkable configuration ([`common::hand_checkable`]): the default bone, no noise,
/// round cortical constants, eq. 3 linear in f.
fn quiet() -> ModelConfig {
    common::hand_checkable()
}

/// The mean thrust and torque of a drill run over apex depths 2.5–4.5 mm (the whole cone in the
/// default bone's near cortex), from 0.2 s on (the speed settled).
fn cortex_means(run: &scenario::DrillRun) -> (f64, f64) {
    let xs: Vec<&CycleSample> = run
        .samples
        .iter()
        .filter(|s| s.depth_m >= 2.5e-3 && s.depth_m <= 4.5e-3 && s.t_s > 0.2)
        .collect();
    let n = xs.len() as f64;
    (
        xs.iter().map(|s| s.thrust_n).sum::<f64>() / n,
        xs.iter().map(|s| s.torque_nm).sum::<f64>() / n,
    )
}

#[test]
fn calibrated_default_bone_at_the_reference_chip_is_eq3_with_the_fitted_constants() {
    // At f₁ = 0.12 mm/rev (2 mm/s at 1000 rpm = ω₁) both factors are 1: F = f·tan κ·R·K_s with
    // K_s the midpoint of the calibrated human interval; p = K_p·πR²·v, M = (p − F·v)/ω.
    let mut cfg = ModelConfig::default();
    cfg.sensors.noise_scale = 0.0;
    cfg.bone.randomize = false;
    let (ks, kp) = (CORTICAL_KS_MID_PA, CORTICAL_KP_MID_J_PER_M3);
    let run = scenario::drill(&cfg, 0);
    let s = at_depth(&run.samples, 3e-3);
    let f = 2.0 * PI * s.feed_rate_m_s / s.omega_s_rad_s;
    // The speed sits within 0.1 % of 1000 rpm, so f within 0.1 % of f₁ and the factors of 1.
    assert!(near(f, 0.12e-3, 2e-3), "f {f}");
    let want_f = 0.12e-3 * R * ks;
    let want_m = (kp * PI * R * R * 2e-3 - want_f * 2e-3) / (1000.0 * PI / 30.0);
    assert!(
        near(s.thrust_n, want_f, 0.005),
        "thrust {} vs {want_f}",
        s.thrust_n
    );
    assert!(
        near(s.torque_nm, want_m, 0.005),
        "torque {} vs {want_m}",
        s.torque_nm
    );
}

#[test]
fn calibrated_forces_follow_the_size_effect_and_the_strain_rate() {
    // K(f, ω) = K₁·(f/f₁)^(−m)·(ω/ω₁)^s, so at a fixed ω halving the feed gives F × 0.5^(1 − m_s),
    // and doubling ω at a fixed feed speed (f halves) gives F × 0.5^(1 − m_s)·2^(s_s).
    let mut cfg = ModelConfig::default();
    cfg.sensors.noise_scale = 0.0;
    cfg.bone.randomize = false;
    let c = cfg.cutting;
    let rpm = |r: f64| r * PI / 30.0;
    let (f2, m2) = cortex_means(&scenario::drill_at(&cfg, 0, rpm(1000.0), 2e-3));
    let (f1, m1) = cortex_means(&scenario::drill_at(&cfg, 0, rpm(1000.0), 1e-3));
    let (fw, _) = cortex_means(&scenario::drill_at(&cfg, 0, rpm(2000.0), 2e-3));
    let want = 0.5f64.powf(1.0 - c.thrust_size_exponent);
    assert!(near(f1 / f2, want, 0.01), "feed: {} vs {want}", f1 / f2);
    let want = 0.5f64.powf(1.0 - c.thrust_size_exponent) * 2f64.powf(c.thrust_speed_exponent);
    assert!(near(fw / f2, want, 0.01), "speed: {} vs {want}", fw / f2);
    // The torque: M = (p − F·v)/ω with p ∝ v·(f/f₁)^(−m_p) at a fixed ω, so M(1 mm/s)/M(2 mm/s)
    // = (p₁ − F₁·v₁)/(p₂ − F₂·v₂); F·v is 2 % of p, so the ratio is 0.5^(1 − m_p) within 1 %.
    let want = 0.5f64.powf(1.0 - c.power_size_exponent);
    assert!(near(m1 / m2, want, 0.01), "torque: {} vs {want}", m1 / m2);
    // Not linear: the exponents the fit found are not 0 (a linear eq. 3 would give 0.5 and 0.5).
    assert!((f1 / f2 - 0.5).abs() > 0.02);
}

#[test]
fn a_blunt_drill_multiplies_the_thrust_by_its_factor() {
    // The guide's 300 N limit would stall the blunt drill's 480 N: lifted here.
    let mut sharp = quiet();
    sharp.feed.thrust_limit_n = 1000.0;
    let mut blunt = sharp;
    blunt.bit.wear = 1.0;
    blunt.bit.blunt_thrust_factor = 2.5;
    blunt.bit.blunt_power_factor = 1.5;
    let (fs, _) = cortex_means(&scenario::drill(&sharp, 0));
    let (fb, mb) = cortex_means(&scenario::drill(&blunt, 0));
    assert!(near(fb / fs, 2.5, 0.005), "{}", fb / fs);
    // p = 1.5 · 19.30 W; M = (p − F·v)/ω = (28.95 − 2.5·0.384)/104.72 = 0.2673 N·m.
    assert!(
        near(
            mb,
            (1.5 * 1.2e9 * PI * R * R * 2e-3 - 2.5 * 192.0 * 2e-3) / 104.72,
            0.01
        ),
        "{mb}"
    );
    // Half worn: 1 + 0.5·(2.5 − 1) = 1.75.
    blunt.bit.wear = 0.5;
    let (fh, _) = cortex_means(&scenario::drill(&blunt, 0));
    assert!(near(fh / fs, 1.75, 0.005), "{}", fh / fs);
}

fn near(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-12)
}

/// The cycle of `samples` whose depth is closest to `depth_m`.
fn at_depth(samples: &[CycleSample], depth_m: f64) -> CycleSample {
    *samples
        .iter()
        .min_by(|a, b| {
            (a.depth_m - depth_m)
                .abs()
                .total_cmp(&(b.depth_m - depth_m).abs())
        })
        .unwrap()
}

const R: f64 = 1.6e-3; // drill radius, m
const H: f64 = 1.6e-3; // cone height R / tan 45°, m

/// Thrust by eq. 3 with the lips split between materials: F = f·tan κ·Σ w_i K_s,i with f = 2π v/ω.
fn thrust(s: &CycleSample, widths_and_ks: &[(f64, f64)]) -> f64 {
    let f = 2.0 * PI * s.feed_rate_m_s / s.omega_s_rad_s;
    f * widths_and_ks.iter().map(|(w, k)| w * k).sum::<f64>()
}

#[test]
fn default_check_fully_in_cortex() {
    // docs/model.md §4: 3.2 mm, 90°, 1000 rpm, 2 mm/s in cortex.
    // f = 2π·0.002/104.72 = 1.2e-4 m/rev → F = 1.2e-4 · tan 45° · 1.6e-3 · 1e9 = 192 N.
    // p = K_p·πR²·v = 1.2e9 · 8.042e-6 · 0.002 = 19.30 W;
    // M_r = (p − F·v)/ω = (19.30 − 0.384)/104.72 = 0.1806 N·m.
    let run = scenario::drill(&quiet(), 0);
    let s = at_depth(&run.samples, 3e-3);
    assert_eq!(s.layer, Layer::NearCortex as u8);
    assert!(near(s.thrust_n, 192.0, 0.005), "thrust {}", s.thrust_n);
    assert!(near(s.torque_nm, 0.1806, 0.005), "torque {}", s.torque_nm);
    assert!((176.0..=198.0).contains(&s.thrust_n) && (0.14..=0.19).contains(&s.torque_nm));
    // eq. 7: F_c = 2·M_r/D = 2 · 0.1806 / 3.2e-3 = 112.9 N.
    assert!(
        near(s.cutting_force_n, 2.0 * s.torque_nm / 3.2e-3, 1e-12)
            && near(s.cutting_force_n, 112.9, 0.005)
    );
}

#[test]
fn fully_engaged_mrr_and_thrust_are_eq3() {
    let run = scenario::drill(&quiet(), 0);
    for depth in [2.5e-3, 4e-3, 17.5e-3, 19e-3] {
        let s = at_depth(&run.samples, depth);
        // MRR = π R² v, F_t = f·tan κ·R·K_s.
        assert!(
            near(s.mrr_m3_s, PI * R * R * s.feed_rate_m_s, 1e-12),
            "mrr at {depth}"
        );
        assert!(
            near(s.thrust_n, thrust(&s, &[(R, 1e9)]), 2e-3),
            "thrust at {depth}: {}",
            s.thrust_n
        );
    }
    // In the cancellous medulla (10–15 mm from its start): K_s = 0.1 GPa → 19.2 N.
    let s = at_depth(&run.samples, 10e-3);
    assert!(
        near(s.thrust_n, thrust(&s, &[(R, 0.1e9)]), 2e-3),
        "{}",
        s.thrust_n
    );
}

#[test]
fn eq6_power_balance_every_cycle() {
    let run = scenario::drill(&quiet(), 0);
    let mut checked = 0;
    for s in run.samples.iter().filter(|s| s.torque_nm > 0.0) {
        let balance = s.thrust_n * s.feed_rate_m_s + s.torque_nm * s.omega_s_rad_s;
        assert!(
            near(s.power_w, balance, 1e-9),
            "p {} vs F·v + M·ω {}",
            s.power_w,
            balance
        );
        checked += 1;
    }
    assert!(checked > 5000, "only {checked} cutting cycles");
}

#[test]
fn zero_force_in_air() {
    let run = scenario::drill(&quiet(), 0);
    let air: Vec<_> = run.samples.iter().filter(|s| s.depth_m <= 0.0).collect();
    assert!(
        air.len() > 200,
        "the drill starts 0.5 mm above the bone: {} cycles",
        air.len()
    );
    assert!(air
        .iter()
        .all(|s| s.thrust_n == 0.0 && s.torque_nm == 0.0 && s.mrr_m3_s == 0.0));
}

/// The apex depth at the start of a sample's cycle: the material under the lips is read
/// once per haptic cycle, there (the paper's MRR = MR/T). The guide moved v·T since.
fn cycle_start_depth(s: &CycleSample) -> f64 {
    s.depth_m - s.feed_rate_m_s * 1e-3
}

#[test]
fn thrust_ramps_over_the_cone_height_at_each_boundary() {
    let run = scenario::drill(&quiet(), 0);
    for d in [0.2e-3, 0.6e-3, 1.0e-3, 1.4e-3] {
        // Entering the near cortex at 0: the lip is engaged out to r = d·tan κ = d.
        let s = at_depth(&run.samples, d);
        assert!(
            near(
                s.thrust_n,
                thrust(&s, &[(cycle_start_depth(&s), 1e9)]),
                1e-3
            ),
            "entry at {d}: {}",
            s.thrust_n
        );
        // Near cortex → cancellous at 5 mm: the inner d of the lip is in cancellous bone.
        let s = at_depth(&run.samples, 5e-3 + d);
        let w = cycle_start_depth(&s) - 5e-3;
        assert!(
            near(s.thrust_n, thrust(&s, &[(R - w, 1e9), (w, 0.1e9)]), 1e-3),
            "endosteal at {d}: {}",
            s.thrust_n
        );
        // Far-cortex exit at 20 mm: the falling ramp the detector sees.
        let s = at_depth(&run.samples, 20e-3 + d);
        let w = cycle_start_depth(&s) - 20e-3;
        assert!(
            near(s.thrust_n, thrust(&s, &[(R - w, 1e9), (w, 0.005e9)]), 1e-3),
            "exit at {d}: {}",
            s.thrust_n
        );
    }
    // Monotone over the exit ramp, and only soft tissue left past it: 192 N · 0.005 = 0.96 N.
    let ramp: Vec<_> = run
        .samples
        .iter()
        .filter(|s| s.depth_m > 20.05e-3 && s.depth_m < 20e-3 + H)
        .collect();
    assert!(ramp
        .windows(2)
        .all(|w| w[1].thrust_n <= w[0].thrust_n + 1e-9));
    let past = at_depth(&run.samples, 22e-3);
    assert!(near(past.thrust_n, 0.96, 0.01), "{}", past.thrust_n);
}

#[test]
fn haptic_law_holds_every_cycle_for_both_sensings() {
    for sensing in [TorqueSensing::Sensor, TorqueSensing::Observer] {
        let mut cfg = ModelConfig::default(); // with sensor noise
        cfg.haptic.sensing = sensing;
        cfg.haptic.k_torque = 0.7;
        let run = scenario::drill(&cfg, 3);
        for s in &run.samples {
            let want = 0.7 * s.t_ext_nm + 1e-5 * s.omega_meas_rad_s;
            assert!(
                (s.t_m_nm - want).abs() <= 1e-15,
                "{sensing:?}: Tm {} vs {}",
                s.t_m_nm,
                want
            );
        }
    }
}

#[test]
fn speed_settles_at_k1_theta_without_load() {
    let samples = scenario::paper_idle(&quiet());
    // Held segments of the idle input: 0.1 rad over 0.6–1.0 s, 0.2 rad over 1.0–1.4 s,
    // 0.05 rad over 1.8–2.1 s; by the end of each, ω = K1·θm = 100, 200, 50 rad/s.
    for (t, want) in [(0.99, 100.0), (1.39, 200.0), (2.09, 50.0)] {
        let s = samples.iter().find(|s| s.t_s >= t).unwrap();
        assert!(
            (s.omega_s_rad_s - want).abs() < 0.01,
            "t {t}: {} vs {want}",
            s.omega_s_rad_s
        );
        // No external torque: Tm = K_velocity·ω_s.
        assert!((s.t_m_nm - 1e-5 * s.omega_s_rad_s).abs() < 1e-12);
    }
}

#[test]
fn speed_dips_under_load_and_recovers() {
    let samples = scenario::paper_load(&quiet());
    // A 0.1 N·m step at 0.5 s. A proportional loop alone would settle T/(J_n·K_v) =
    // 0.1/(9.1e-5·200) = 5.5 rad/s low; the observer (2 ms time constant) takes the load
    // out, so the dip is real but smaller than that, and the speed comes back.
    let during = samples.iter().filter(|s| s.t_s > 0.5 && s.t_s < 0.6);
    let low = during
        .map(|s| s.omega_s_rad_s)
        .fold(f64::INFINITY, f64::min);
    let dip = 100.0 - low;
    assert!(dip > 0.1 && dip < 5.5, "dip {dip}");
    let later = samples.iter().find(|s| s.t_s >= 0.9).unwrap();
    assert!(
        (later.omega_s_rad_s - 100.0).abs() < 0.01,
        "{}",
        later.omega_s_rad_s
    );
    // Tm follows K_torque·T_ext (+ the small velocity term): 0.1 + 1e-5·100 = 0.101 N·m.
    assert!((later.t_m_nm - 0.101).abs() < 1e-6, "{}", later.t_m_nm);
}

#[test]
fn pi_controller_also_recovers_from_load() {
    let mut cfg = quiet();
    cfg.slave.controller = VelocityController::Pi;
    let samples = scenario::paper_load(&cfg);
    let later = samples.iter().find(|s| s.t_s >= 0.95).unwrap();
    assert!(
        (later.omega_s_rad_s - 100.0).abs() < 0.05,
        "{}",
        later.omega_s_rad_s
    );
}

#[test]
fn current_limit_and_stiction() {
    // With K_t·i_max = 0.135·2 = 0.27 N·m below the 0.4 N·m stiction the shaft never moves.
    let mut cfg = quiet();
    cfg.slave.current_limit_a = 2.0;
    let samples = scenario::paper_idle(&cfg);
    assert!(samples.iter().all(|s| s.omega_s_rad_s == 0.0));
    assert!(samples.iter().all(|s| s.current_a.abs() <= 2.0));
    // At the default limit the spin-up saturates at exactly 10 A.
    let samples = scenario::paper_load(&quiet());
    assert!(samples.iter().all(|s| s.current_a.abs() <= 10.0));
    assert_eq!(samples[0].current_a, 10.0);
}

#[test]
fn observer_shows_friction_identification_error() {
    // Reaction-torque observer: T̂_ext = T̂_dis − identified friction. Identified exactly, it
    // reads the cutting torque (0.1806 N·m in cortex); told 0.3 instead of 0.4 N·m Coulomb
    // friction, it reads 0.1 N·m high.
    for (coulomb, offset) in [(0.4, 0.0), (0.3, 0.1)] {
        let mut cfg = quiet();
        cfg.haptic.sensing = TorqueSensing::Observer;
        cfg.slave.observer_coulomb_nm = coulomb;
        let run = scenario::drill(&cfg, 0);
        let s = at_depth(&run.samples, 3.5e-3);
        assert!(
            (s.t_ext_nm - (s.torque_nm + offset)).abs() < 2e-3,
            "coulomb {coulomb}: {} vs {}",
            s.t_ext_nm,
            s.torque_nm + offset
        );
    }
}

#[test]
fn feed_stalls_at_the_thrust_limit() {
    let mut cfg = quiet();
    cfg.feed.thrust_limit_n = 100.0;
    let run = scenario::drill(&cfg, 0);
    assert!(run
        .samples
        .iter()
        .all(|s| s.thrust_n <= 100.0 * (1.0 + 1e-6)));
    // In full cortex the guide can only give 100/192 of 2 mm/s.
    let s = at_depth(&run.samples, 3e-3);
    assert!(
        near(s.feed_rate_m_s, 2e-3 * 100.0 / 192.0, 0.01),
        "{}",
        s.feed_rate_m_s
    );
}

/// A rig in torque mode held in air (no cutting), pushed by a constant finger torque.
fn trigger_under_finger(finger_nm: f64) -> f64 {
    let mut cfg = quiet();
    cfg.master.mode = MasterMode::Torque;
    let mut rig = Rig::new(&cfg.physics());
    let mut bone = Bone::new(&cfg.bit);
    bone.generate(&cfg.bone, &cfg.bit, &mut osteodrill_sim::episode_rng(0, 0));
    let mut rng = osteodrill_sim::episode_rng(1, 0);
    for _ in 0..3000 {
        rig.step_cycle(
            &mut bone,
            &RigInput {
                trigger: finger_nm,
                feed: 0.0,
                load_torque_nm: 0.0,
            },
            &mut rng,
        );
    }
    rig.last().theta_m_rad
}

#[test]
fn torque_mode_trigger_balances_finger_spring_and_haptic_torque() {
    // At rest: τ_h = k·θ + Tm with Tm = K_velocity·ω = K_velocity·K1·θ, so
    // θ = τ_h / (k + K_velocity·K1) = 0.06 / (0.5 + 1e-5·1000) = 0.11765 rad.
    let theta = trigger_under_finger(0.06);
    assert!((theta - 0.06 / 0.51).abs() < 1e-4, "{theta}");
    // A hard press ends at the upper stop, a pull at the lower one.
    assert_eq!(trigger_under_finger(1.0), 0.21);
    assert_eq!(trigger_under_finger(-0.5), 0.0);
}

#[test]
fn halving_dt_changes_outputs_by_less_than_a_percent() {
    let coarse = quiet();
    let mut fine = quiet();
    fine.timing.dt_s = 5e-5;
    let a = scenario::drill(&coarse, 0);
    let b = scenario::drill(&fine, 0);
    assert_eq!(a.samples.len(), b.samples.len());
    for (x, y) in a.samples.iter().zip(&b.samples).skip(100) {
        assert!((x.depth_m - y.depth_m).abs() < 1e-7);
        assert!(
            (x.thrust_n - y.thrust_n).abs() <= 0.01 * 192.0,
            "t {}: {} vs {}",
            x.t_s,
            x.thrust_n,
            y.thrust_n
        );
        assert!((x.torque_nm - y.torque_nm).abs() <= 0.01 * 0.18);
        assert!((x.temperature_c - y.temperature_c).abs() < 0.01);
    }
    let (a, b) = (scenario::paper_load(&coarse), scenario::paper_load(&fine));
    let worst = a
        .iter()
        .zip(&b)
        .skip(50)
        .map(|(x, y)| (x.omega_s_rad_s - y.omega_s_rad_s).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.5, "speed differs by {worst} rad/s");
}

#[test]
fn heating_follows_the_lumped_model() {
    // In full cortex the heat input is η·(M_r·ω + F_t·v) = 0.3·19.30 = 5.79 W. Over one
    // cycle the exact update is Θ' = Θ0 + (Θ − Θ0)e^{−GT/C} + ηP/G(1 − e^{−GT/C}).
    let run = scenario::drill(&quiet(), 0);
    let i = run.samples.iter().position(|s| s.depth_m >= 3e-3).unwrap();
    let (a, b) = (run.samples[i], run.samples[i + 1]);
    let p = b.torque_nm * b.omega_s_rad_s + b.thrust_n * b.feed_rate_m_s;
    let decay = (-0.4 * 1e-3 / 2.0f64).exp();
    let want = 37.0 + (a.temperature_c - 37.0) * decay + 0.3 * p / 0.4 * (1.0 - decay);
    assert!(
        (b.temperature_c - want).abs() < 1e-5,
        "{} vs {want}",
        b.temperature_c
    );
    assert!(b.temperature_c > a.temperature_c);
    // Irrigated: G = 0.4 + 3 W/K in the same update.
    let mut wet = quiet();
    wet.thermal.irrigation = true;
    wet.thermal.irrigation_conductance_w_per_k = 3.0;
    let run = scenario::drill(&wet, 0);
    let (a, b) = (run.samples[i], run.samples[i + 1]);
    let p = b.torque_nm * b.omega_s_rad_s + b.thrust_n * b.feed_rate_m_s;
    let decay = (-3.4 * 1e-3 / 2.0f64).exp();
    let want = 37.0 + (a.temperature_c - 37.0) * decay + 0.3 * p / 3.4 * (1.0 - decay);
    assert!(
        (b.temperature_c - want).abs() < 1e-5,
        "{} vs {want}",
        b.temperature_c
    );
}

#[test]
fn rigs_stepped_together_are_bit_for_bit_rigs_stepped_alone() {
    // Rig::step_cycles runs the inner loops of L rigs interleaved; each rig's sample must be
    // the one it gets alone, in every mode of the kernel (torque trigger with its stops, both
    // controllers, both feeds, both torque sensings), with rigs that differ in bone, input,
    // hand and noise.
    const L: usize = 4;
    for (controller, sensing, feed) in [
        (
            VelocityController::DisturbanceObserver,
            TorqueSensing::Sensor,
            osteodrill_sim::physics::params::FeedMode::Thrust,
        ),
        (
            VelocityController::Pi,
            TorqueSensing::Observer,
            osteodrill_sim::physics::params::FeedMode::FeedRate,
        ),
    ] {
        let mut cfg = ModelConfig::default();
        cfg.master.mode = MasterMode::Torque;
        (cfg.slave.controller, cfg.haptic.sensing, cfg.feed.mode) = (controller, sensing, feed);
        let physics = cfg.physics();
        let bones: Vec<Bone> = (0..L as u64)
            .map(|i| {
                let mut b = Bone::new(&cfg.bit);
                b.generate(&cfg.bone, &cfg.bit, &mut osteodrill_sim::episode_rng(i, 0));
                b
            })
            .collect();
        let make = || -> Vec<Rig> {
            (0..L)
                .map(|i| {
                    let mut r = Rig::new(&physics);
                    r.set_hand(1.0 + 0.5 * i as f64, 20.0 * i as f64);
                    r
                })
                .collect()
        };
        let (mut together, mut alone) = (make(), make());
        // Each rig its own bone (a bone's cursors move with its rig).
        let (mut bones_t, mut bones_a) = (bones.clone(), bones);
        let rng = |i: usize| osteodrill_sim::episode_rng(100 + i as u64, 0);
        let (mut rngs_t, mut rngs_a): (Vec<_>, Vec<_>) =
            ((0..L).map(rng).collect(), (0..L).map(rng).collect());
        // Finger torques from a pull (lower stop) to a hard press (upper stop); thrust or feed
        // rising; a load torque on one rig.
        let input = |i: usize, k: usize| RigInput {
            trigger: [-0.2, 0.05, 0.08, 1.0][i] * (1.0 + 0.1 * (k as f64 * 0.01).sin()),
            feed: if feed == osteodrill_sim::physics::params::FeedMode::Thrust {
                10.0 * (1 + i) as f64
            } else {
                1e-3 * (1 + i) as f64
            },
            load_torque_nm: if i == 2 { 0.02 } else { 0.0 },
        };
        for k in 0..1500 {
            let inputs: Vec<RigInput> = (0..L).map(|i| input(i, k)).collect();
            let [r0, r1, r2, r3] = &mut together[..] else {
                unreachable!()
            };
            let [g0, g1, g2, g3] = &mut rngs_t[..] else {
                unreachable!()
            };
            let [b0, b1, b2, b3] = &mut bones_t[..] else {
                unreachable!()
            };
            Rig::step_cycles([
                (r0, b0, &inputs[0], g0),
                (r1, b1, &inputs[1], g1),
                (r2, b2, &inputs[2], g2),
                (r3, b3, &inputs[3], g3),
            ]);
            for i in 0..L {
                alone[i].step_cycle(&mut bones_a[i], &inputs[i], &mut rngs_a[i]);
                let (a, b) = (together[i].last(), alone[i].last());
                assert!(
                    format!("{a:?}") == format!("{b:?}")
                        && a.omega_s_rad_s.to_bits() == b.omega_s_rad_s.to_bits(),
                    "rig {i} differs at cycle {k}: {a:?} vs {b:?}"
                );
            }
        }
        // The run went through what it is meant to test: both stops and cutting.
        let theta: Vec<f64> = together.iter().map(|r| r.last().theta_m_rad).collect();
        assert!(
            theta.contains(&0.0) && theta.contains(&cfg.master.theta_max_rad),
            "{theta:?}"
        );
        assert!(
            together.iter().any(|r| r.last().depth_m > 1e-3),
            "no rig reached the bone"
        );
    }
}
