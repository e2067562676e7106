//! The two tasks' rewards and episode ends, driven by scripted policies.

use osteodrill_sim::bone::Layer;
use osteodrill_sim::{AutoresetMode, Batch, Breakthrough, FeedControl, ModelConfig, Seeds, StepInfo, Task};

/// Feed 2 mm/s at 1000 rpm: a = 2/5·2 − 1 = −0.2 and a = 0.10472/0.21·2 − 1 = −0.0026.
const DRILL: [f32; 2] = [-0.2, -0.0026];
const STOP: [f32; 2] = [-1.0, -0.0026];

/// Runs one episode of a one-env batch; `policy` sees the last info. Returns the return,
/// the number of steps and the last step's (terminated, truncated, info).
fn episode<T: Task>(task: T, seed: u64, policy: impl Fn(&StepInfo) -> Vec<f32>) -> (f64, usize, bool, bool, StepInfo) {
    let mut b = Batch::new(task, 1, seed, AutoresetMode::Disabled).unwrap();
    b.reset(Seeds::Base(seed), None).unwrap();
    let mut ret = 0.0;
    for t in 1..=100_000 {
        let info = b.view().info[0];
        b.step(&policy(&info)).unwrap();
        let v = b.view();
        ret += f64::from(v.reward[0]);
        if v.terminated[0] || v.truncated[0] {
            return (ret, t, v.terminated[0], v.truncated[0], v.info[0]);
        }
    }
    panic!("no episode end");
}

#[test]
fn feed_control_stopping_at_completion_succeeds() {
    let cfg = ModelConfig::default();
    for seed in 0..5 {
        let (ret, _, term, _, info) = episode(FeedControl::new(&cfg), seed, |i| if i.breakthrough_complete { STOP.to_vec() } else { DRILL.to_vec() });
        assert!(term && info.success && !info.injury, "seed {seed}: {info:?}");
        // One guide step at 2 mm/s is 0.02 mm: the stop comes within it.
        assert!(info.overshoot_m < 0.03e-3, "{}", info.overshoot_m);
        // Return ≈ 1 per mm of bone (about 20) + 10 bonus − 0.1/s·10 s − thrust excess.
        let mm = info.exit_depth_m * 1e3 + 1.6;
        assert!(ret > 0.5 * mm && ret < mm + 10.0, "seed {seed}: return {ret} for {mm} mm");
    }
}

#[test]
fn feed_control_never_stopping_injures() {
    let cfg = ModelConfig::default();
    let (ret, _, term, trunc, info) = episode(FeedControl::new(&cfg), 1, |_| vec![1.0, -0.0026]);
    assert!(term && !trunc && info.injury && !info.success);
    assert_eq!(info.layer, Layer::Critical as u8);
    // At most 1 per mm up to completion, then −5 per mm of overshoot up to the critical
    // structure and −50 for the injury; the thrust and time penalties only lower it.
    let bound = (info.exit_depth_m * 1e3 + 1.6) - 5.0 * info.overshoot_m * 1e3 - 50.0;
    assert!(ret <= bound + 1e-3 && ret > bound - 30.0, "{ret} vs {bound}");
}

#[test]
fn feed_control_truncates_at_the_time_limit() {
    let mut cfg = ModelConfig::default();
    cfg.feed_control.time_limit_s = 2.0;
    let (_, steps, term, trunc, _) = episode(FeedControl::new(&cfg), 0, |_| DRILL.to_vec());
    assert!(trunc && !term);
    assert_eq!(steps, 200);
}

#[test]
fn feed_control_necrosis_ends_the_episode() {
    // All cutting power into a small heat capacity: 0.3 → 1 and 2 → 0.2 J/K heats by
    // ~100 K/s in cortex, past 47 °C within a fraction of a second.
    let mut cfg = ModelConfig::default();
    cfg.thermal.heat_fraction = 1.0;
    cfg.thermal.capacity_j_per_k = 0.2;
    cfg.thermal.necrosis_time_s = 0.5;
    let (_, _, term, _, info) = episode(FeedControl::new(&cfg), 0, |_| DRILL.to_vec());
    assert!(term && info.necrosis && !info.injury, "{info:?}");
    assert!(info.temperature_c >= 47.0);
}

#[test]
fn breakthrough_without_a_detector_plunges() {
    // The hand alone: it lets go a reaction time (0.15–0.25 s) after the thrust halves,
    // running at F_h/b_h ≈ 30–85 mm/s through soft tissue: millimetres past the exit.
    let cfg = ModelConfig::default();
    let mut plunges = Vec::new();
    for seed in 0..20 {
        let (ret, _, term, _, info) = episode(Breakthrough::new(&cfg), seed, |_| vec![0.0]);
        assert!(term && !info.false_alarm);
        if info.injury {
            assert_eq!(ret, -50.0);
        } else {
            assert!((ret - (-1000.0 * info.overshoot_m)).abs() < 1e-3, "{ret} vs {}", info.overshoot_m);
            plunges.push(info.overshoot_m);
        }
    }
    assert!(!plunges.is_empty());
    assert!(plunges.iter().all(|&p| p > 1e-3 && p < 25e-3), "{plunges:?}");
}

#[test]
fn breakthrough_early_stop_is_a_false_alarm_and_a_good_stop_is_short() {
    let cfg = ModelConfig::default();
    let (ret, _, term, _, info) = episode(Breakthrough::new(&cfg), 4, |_| vec![1.0]);
    assert!(term && info.false_alarm && !info.success);
    assert_eq!(ret, -20.0);
    // An oracle that stops at onset (apex at the exit): the robotic stop (10 ms latency, the
    // motor brakes at 14.8e3 rad/s²) leaves far less than the hand's plunge.
    let (_, _, term, _, info) = episode(Breakthrough::new(&cfg), 4, |i| vec![i.breakthrough_onset as u8 as f32]);
    assert!(term && info.success && !info.false_alarm && !info.injury, "{info:?}");
    assert!(info.overshoot_m < 1e-3, "{}", info.overshoot_m);
}
