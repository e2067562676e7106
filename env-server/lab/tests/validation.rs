//! The haptic experiment's mechanics (the finger on the trigger, docs/model.md §4) and the
//! validation module's invariants, on a few seeded bones (the report's figures are checked
//! against their published ranges by the Python suite, on the release binary).

use osteodrill_lab::validation::{haptic, run_episodes, wilson};
use osteodrill_sim::ModelConfig;

const SEEDS: std::ops::Range<u64> = 0..24;

fn experiment(k_torque: f64) -> ModelConfig {
    let mut c = haptic::base_config(ModelConfig::default());
    c.haptic.k_torque = k_torque;
    c
}

#[test]
fn a_conventional_drill_gives_the_finger_nothing_to_feel() {
    // K_torque = 0: Tm = K_velocity·ω_s ≈ 1e-5·150 = 1.5e-3 N·m, held by the speed loop; a
    // 12.7 % JND of (1.5e-3 + 0.01 N·m) is 1.5e-3 N·m, the whole signal. Nothing is felt, so
    // every episode is the hand alone, bit for bit.
    let with = run_episodes(&experiment(0.0), SEEDS);
    let mut off = experiment(0.0);
    off.finger.feels_torque = false;
    let without = run_episodes(&off, SEEDS);
    assert!(
        with.iter().all(|o| !o.alarmed()),
        "the finger felt something at K_torque = 0"
    );
    assert_eq!(with, without);
}

#[test]
fn the_gain_changes_nothing_until_the_finger_stops() {
    // The trigger is held in position (Breakthrough forces master.mode = position), so Tm acts
    // on nobody: an episode the finger never stops is the K_torque = 0 episode exactly, and
    // one it stops was stopped before the hand felt the thrust drop there.
    // At K_torque = 4 (the calibrated finger rarely stops at 1: the hand feels the thrust
    // give way first), over twice the bones.
    let seeds = 0..2 * SEEDS.end;
    let base = run_episodes(&experiment(0.0), seeds.clone());
    let fed = run_episodes(&experiment(4.0), seeds.clone());
    let stopped = fed.iter().filter(|o| o.alarmed()).count();
    assert!(
        stopped > 0,
        "the finger never stopped at K_torque = 4 over {} bones",
        seeds.end
    );
    for (b, f) in base.iter().zip(&fed) {
        if f.alarmed() {
            assert!(
                f.alarm_s <= b.thrust_felt_s,
                "seed {}: finger at {} s after the hand's {} s",
                f.seed,
                f.alarm_s,
                b.thrust_felt_s
            );
        } else {
            assert_eq!(b, f, "seed {}", f.seed);
        }
    }
}

#[test]
fn the_experiment_pairs_each_arm_with_its_baseline_and_summarises_it() {
    let arms: Vec<_> = haptic::arms(&haptic::base_config(ModelConfig::default()))
        .into_iter()
        .filter(|a| a.variant == "normal bone" && a.sensing == "sensor")
        .collect();
    assert_eq!(
        arms.iter().map(|a| a.k_torque).collect::<Vec<_>>(),
        haptic::K_TORQUE
    );
    // The filtered arms keep their indices into the full list: renumber the baseline.
    let arms: Vec<_> = arms
        .into_iter()
        .map(|mut a| {
            a.baseline = 0;
            a
        })
        .collect();
    let results = haptic::haptic_experiment(arms, 0, 12, |_, _| {});
    let k0 = &results[0];
    assert_eq!(k0.shortening_mm, 0.0, "the baseline against itself");
    for r in &results {
        assert_eq!(r.episodes, 12);
        assert!(
            (0.0..=1.0).contains(&r.miss_rate)
                && r.miss_ci.0 <= r.miss_rate
                && r.miss_rate <= r.miss_ci.1
        );
        assert!(r.plunge_mm.p2_5 <= r.plunge_mm.p50 && r.plunge_mm.p50 <= r.plunge_mm.p97_5);
        // A false alarm is a finger stop before onset: never without the finger stopping.
        assert!(r.false_alarm_rate <= r.finger_first);
        if r.finger_lead_ms.is_finite() {
            assert!(
                r.finger_lead_ms >= 0.0,
                "the finger stopped after the hand would have: {}",
                r.finger_lead_ms
            );
        }
    }
    assert_eq!(k0.finger_first, 0.0);
    let (lo, hi) = wilson(k0.episodes - 1, k0.episodes);
    assert!(lo < hi && hi <= 1.0);
}
