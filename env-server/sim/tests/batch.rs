//! The batch engine: determinism across threads and splits, seeding, autoreset modes,
//! validation, and a golden trajectory.

use osteodrill_sim::tasks::breakthrough::{self, BreakthroughParams};
use osteodrill_sim::tasks::detector::DetectorParams;
use osteodrill_sim::tasks::feed_control::{self, FeedControlParams};
use osteodrill_sim::{
    AutoresetMode, Batch, Breakthrough, FeedControl, ModelConfig, PhysicsParams, Seeds, SimError,
    Space, Task,
};
use sha2::{Digest, Sha256};

mod common;
use common::view_bytes;

/// A deterministic action for env `i` at step `t` (varied, so that envs differ).
fn feed_action(i: usize, t: usize) -> [f32; 2] {
    let phase = (i * 7 + t) as f32 * 0.01;
    [-0.3 + 0.2 * phase.sin(), 0.0]
}

fn feed_actions(n: usize, t: usize, first_env: usize) -> Vec<f32> {
    (0..n).flat_map(|i| feed_action(first_env + i, t)).collect()
}

/// Everything a batch returned over `steps` steps, as bytes.
fn trajectory<T: Task>(
    batch: &mut Batch<T>,
    steps: usize,
    first_env: usize,
    actions: impl Fn(usize, usize, usize) -> Vec<f32>,
) -> Vec<u8> {
    let mut out = Vec::new();
    let record = |out: &mut Vec<u8>, b: &Batch<T>| {
        let v = b.view();
        out.extend(v.obs.iter().flat_map(|x| x.to_le_bytes()));
        out.extend(v.reward.iter().flat_map(|x| x.to_le_bytes()));
        out.extend(v.terminated.iter().map(|&x| x as u8));
        out.extend(v.truncated.iter().map(|&x| x as u8));
        out.extend(v.info.iter().flat_map(|i| {
            [
                i.depth_m.to_le_bytes(),
                i.thrust_n.to_le_bytes(),
                i.temperature_c.to_le_bytes(),
            ]
            .concat()
        }));
    };
    record(&mut out, batch);
    for t in 0..steps {
        batch
            .step(&actions(batch.num_envs(), t, first_env))
            .unwrap();
        record(&mut out, batch);
    }
    out
}

fn feed_run(n: usize, seed: u64, threads: usize, steps: usize) -> Vec<u8> {
    feed_run_of(feed_control::VERSION, n, seed, threads, steps)
}

fn feed_run_of(version: u32, n: usize, seed: u64, threads: usize, steps: usize) -> Vec<u8> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut b = Batch::new(
            FeedControl::with_version(
                &PhysicsParams::default(),
                &FeedControlParams::default(),
                version,
            )
            .unwrap(),
            n,
            seed,
            AutoresetMode::SameStep,
        )
        .unwrap();
        b.reset(Seeds::Base(seed), None).unwrap();
        trajectory(&mut b, steps, seed as usize, feed_actions)
    })
}

fn breakthrough_run(n: usize, seed: u64, threads: usize, steps: usize) -> Vec<u8> {
    breakthrough_run_of(breakthrough::VERSION, n, seed, threads, steps)
}

fn breakthrough_run_of(version: u32, n: usize, seed: u64, threads: usize, steps: usize) -> Vec<u8> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut b = Batch::new(
            Breakthrough::with_version(
                &PhysicsParams::default(),
                &BreakthroughParams::default(),
                &DetectorParams::default(),
                version,
            )
            .unwrap(),
            n,
            seed,
            AutoresetMode::NextStep,
        )
        .unwrap();
        b.reset(Seeds::Base(seed), None).unwrap();
        // Env i stops at step 300 + 50·i: some false alarms, some late stops.
        trajectory(&mut b, steps, seed as usize, |n, t, first| {
            (0..n)
                .map(|i| ((t >= 300 + 50 * (first + i)) as u8) as f32)
                .collect()
        })
    })
}

#[test]
fn bit_identical_for_1_2_and_4_threads() {
    let one = feed_run(37, 5, 1, 150);
    assert_eq!(one, feed_run(37, 5, 2, 150));
    assert_eq!(one, feed_run(37, 5, 4, 150));
    let one = breakthrough_run(19, 2, 1, 400);
    assert_eq!(one, breakthrough_run(19, 2, 2, 400));
    assert_eq!(one, breakthrough_run(19, 2, 4, 400));
}

#[test]
fn bit_identical_across_batch_splits() {
    // A batch of 12 seeded 100 is env seeds 100..112; batches of 5 seeded 100 and 7 seeded
    // 105 hold the same envs. Their outputs, env by env, must be the same bits.
    let steps = 120;
    let cfg = ModelConfig::default();
    let run = |n: usize, seed: u64| {
        let mut b = Batch::new(
            FeedControl::new(&cfg.physics(), &cfg.feed_control),
            n,
            seed,
            AutoresetMode::SameStep,
        )
        .unwrap();
        b.reset(Seeds::Base(seed), None).unwrap();
        let mut obs = Vec::new();
        for t in 0..steps {
            b.step(&feed_actions(n, t, (seed - 100) as usize)).unwrap();
            obs.push((b.view().obs.to_vec(), b.view().reward.to_vec()));
        }
        obs
    };
    let whole = run(12, 100);
    let (a, b) = (run(5, 100), run(7, 105));
    let obs_len = FeedControl::new(&cfg.physics(), &cfg.feed_control)
        .spec()
        .observation
        .flat_len();
    for t in 0..steps {
        let joined: Vec<f32> = a[t].0.iter().chain(&b[t].0).copied().collect();
        assert_eq!(whole[t].0, joined, "obs differ at step {t}");
        let joined: Vec<f32> = a[t].1.iter().chain(&b[t].1).copied().collect();
        assert_eq!(whole[t].1, joined, "rewards differ at step {t}");
        assert_eq!(whole[t].0.len(), 12 * obs_len);
    }
}

#[test]
fn different_seeds_differ_and_per_env_seeds_match_base_seeds() {
    assert_ne!(feed_run(4, 1, 1, 50), feed_run(4, 2, 1, 50));
    let cfg = ModelConfig::default();
    let obs_after = |seeds: Seeds| {
        let mut b = Batch::new(
            FeedControl::new(&cfg.physics(), &cfg.feed_control),
            3,
            0,
            AutoresetMode::SameStep,
        )
        .unwrap();
        b.reset(seeds, None).unwrap();
        for t in 0..80 {
            b.step(&feed_actions(3, t, 0)).unwrap();
        }
        b.view().obs.to_vec()
    };
    assert_eq!(
        obs_after(Seeds::Base(40)),
        obs_after(Seeds::PerEnv(&[40, 41, 42]))
    );
    assert_ne!(
        obs_after(Seeds::Base(40)),
        obs_after(Seeds::PerEnv(&[40, 41, 43]))
    );
}

#[test]
fn golden_trajectory() {
    // A change that moves a hash must bump that task's VERSION (and its version history)
    // and record the new hash beside the new version here.
    let hash = |bytes: Vec<u8>| format!("{:x}", Sha256::digest(bytes));
    let (version, golden) = GOLDEN_FEED_CONTROL;
    assert_eq!(
        osteodrill_sim::tasks::feed_control::VERSION,
        version,
        "FeedControl's version moved: record its golden hash"
    );
    // 1500 steps (15 s at ~1.75 mm/s): through both cortices of the default bones, so that a
    // change to what the far cortex reads moves it (v2's 300 steps ended in the near cortex and
    // did not see v3's layer rule).
    assert_eq!(
        hash(feed_run(4, 7, 2, 1500)),
        golden,
        "FeedControl-v{version} trajectory moved: bump its version"
    );
    let (version, golden) = GOLDEN_BREAKTHROUGH;
    assert_eq!(
        osteodrill_sim::tasks::breakthrough::VERSION,
        version,
        "Breakthrough's version moved: record its golden hash"
    );
    assert_eq!(
        hash(breakthrough_run(3, 7, 2, 600)),
        golden,
        "Breakthrough-v{version} trajectory moved: bump its version"
    );
}

/// (task version, SHA-256 of a fixed trajectory's observations and rewards).
const GOLDEN_FEED_CONTROL: (u32, &str) = (
    3,
    "734c8f847b118f39dc6732dda64a7a8cd5308698f5290d3d51da11b4aba444c1",
);
const GOLDEN_BREAKTHROUGH: (u32, &str) = (
    5,
    "642f2333c137a425f9467921fa884706f90cc6baa6f56d90d1507568e2afe1a7",
);

/// The older runnable versions' golden trajectories: (version, steps, SHA-256), each the hash
/// its version recorded when it was the newest (FeedControl-v2's run was 300 steps then), so
/// that a version kept runnable is the version that was released.
const OLDER_FEED_CONTROL: [(u32, usize, &str); 1] = [(
    2,
    300,
    "9259ac9209b5b7963644d54a8b699d07d5d5e7d7ac8b20cba52ec35f932012d9",
)];
const OLDER_BREAKTHROUGH: [(u32, usize, &str); 2] = [
    (
        3,
        600,
        "6e9c3bbece6c756c663bf4a82548c6093fd0d4cf284493c796a0d55ad19f880e",
    ),
    (
        4,
        600,
        "ebd45acc509c52a669633ffd092ce93f06e452d9beea750de8f5fe6e1ac4e440",
    ),
];

#[test]
fn every_runnable_version_keeps_its_golden_trajectory() {
    let hash = |bytes: Vec<u8>| format!("{:x}", Sha256::digest(bytes));
    let runnable = |versions: &[osteodrill_sim::TaskVersion]| -> Vec<u32> {
        versions
            .iter()
            .filter(|v| v.runnable())
            .map(|v| v.version)
            .collect()
    };
    // Every runnable version has a golden run here (the newest in `golden_trajectory`).
    let mut recorded: Vec<u32> = OLDER_FEED_CONTROL.iter().map(|g| g.0).collect();
    recorded.push(GOLDEN_FEED_CONTROL.0);
    assert_eq!(runnable(&feed_control::VERSIONS), recorded);
    let mut recorded: Vec<u32> = OLDER_BREAKTHROUGH.iter().map(|g| g.0).collect();
    recorded.push(GOLDEN_BREAKTHROUGH.0);
    assert_eq!(runnable(&breakthrough::VERSIONS), recorded);
    for (version, steps, golden) in OLDER_FEED_CONTROL {
        assert_eq!(
            hash(feed_run_of(version, 4, 7, 2, steps)),
            golden,
            "FeedControl-v{version} trajectory moved"
        );
    }
    for (version, steps, golden) in OLDER_BREAKTHROUGH {
        assert_eq!(
            hash(breakthrough_run_of(version, 3, 7, 2, steps)),
            golden,
            "Breakthrough-v{version} trajectory moved"
        );
    }
}

#[test]
fn a_retired_or_unknown_version_is_refused_with_its_reason() {
    let p = PhysicsParams::default();
    let err = FeedControl::with_version(&p, &FeedControlParams::default(), 1)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("FeedControl-v1 is retired: "), "{err}");
    assert!(
        err.contains("runnable: FeedControl-v2, FeedControl-v3"),
        "{err}"
    );
    let err = Breakthrough::with_version(
        &p,
        &BreakthroughParams::default(),
        &DetectorParams::default(),
        9,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("Breakthrough-v9 does not exist"), "{err}");
    // The engine's names: the bare name is the newest version.
    assert_eq!(
        osteodrill_sim::parse_task("Breakthrough").unwrap(),
        ("Breakthrough", breakthrough::VERSION)
    );
    assert_eq!(
        osteodrill_sim::parse_task("FeedControl-v2").unwrap(),
        ("FeedControl", 2)
    );
    for bad in ["FeedControl-v", "FeedControl-vx", "Feed-v2", "feedcontrol"] {
        assert!(osteodrill_sim::parse_task(bad).is_err(), "{bad}");
    }
    let cfg = ModelConfig::default();
    let b =
        osteodrill_sim::make_batch("FeedControl-v2", &cfg, 1, 0, AutoresetMode::NextStep).unwrap();
    assert_eq!((b.spec().task, b.spec().version), ("FeedControl", 2));
}

fn one_env_batch<T: Task>(task: T, mode: AutoresetMode) -> Batch<T> {
    let mut b = Batch::new(task, 1, 3, mode).unwrap();
    b.reset(Seeds::Base(3), None).unwrap();
    b
}

/// Steps a one-env Breakthrough batch with "stop" until its episode ends; returns the steps.
fn stop_until_done<T: Task>(b: &mut Batch<T>) -> usize {
    for t in 1..=10_000 {
        b.step(&[1.0]).unwrap();
        if b.view().terminated[0] || b.view().truncated[0] {
            return t;
        }
    }
    panic!("episode did not end");
}

#[test]
fn same_step_autoreset_keeps_the_final_observation() {
    let cfg = ModelConfig::default();
    let mut b = one_env_batch(
        Breakthrough::new(&cfg.physics(), &cfg.breakthrough, &cfg.detector),
        AutoresetMode::SameStep,
    );
    stop_until_done(&mut b);
    let v = b.view();
    assert!(v.final_mask[0]);
    assert!(v.info[0].false_alarm, "a stop at once is a false alarm");
    assert_eq!(v.reward[0], -cfg.breakthrough.false_alarm_penalty as f32);
    // The final observation is the stopped drill; obs is the next episode's start (drill at
    // the start position, 0.5 mm above the bone, in every row of the window).
    assert_ne!(v.final_obs, v.obs);
    assert_eq!(v.episode[0], 1);
    // The window's depth column reads the position over its 0.1 m full scale.
    let depth = v.obs[4];
    assert!((depth - (-0.5e-3 / 0.1)).abs() < 1e-4, "{depth}");
    b.step(&[0.0]).unwrap();
    assert!(!b.view().final_mask[0]);
}

#[test]
fn next_step_autoreset_resets_on_the_following_step() {
    let cfg = ModelConfig::default();
    let mut b = one_env_batch(
        Breakthrough::new(&cfg.physics(), &cfg.breakthrough, &cfg.detector),
        AutoresetMode::NextStep,
    );
    stop_until_done(&mut b);
    let terminal_obs = b.view().obs.to_vec();
    assert!(!b.view().final_mask[0]);
    b.step(&[1.0]).unwrap(); // ignored: this step resets
    let v = b.view();
    assert_eq!(
        (v.reward[0], v.terminated[0], v.truncated[0]),
        (0.0, false, false)
    );
    assert_ne!(v.obs, &terminal_obs[..]);
    assert_eq!(v.episode[0], 1);
    // The new episode is episode 1 of seed 3, the same as a fresh batch's second episode.
    let mut c = one_env_batch(
        Breakthrough::new(&cfg.physics(), &cfg.breakthrough, &cfg.detector),
        AutoresetMode::NextStep,
    );
    stop_until_done(&mut c);
    c.step(&[0.0]).unwrap();
    assert_eq!(b.view().obs, c.view().obs);
}

#[test]
fn disabled_autoreset_refuses_ended_envs_until_a_masked_reset() {
    let cfg = ModelConfig::default();
    let task = Breakthrough::new(&cfg.physics(), &cfg.breakthrough, &cfg.detector);
    let len = task.spec().observation.flat_len();
    let mut b = Batch::new(task, 2, 0, AutoresetMode::Disabled).unwrap();
    b.reset(Seeds::Base(0), None).unwrap();
    let mut ended = false;
    for _ in 0..10_000 {
        b.step(&[1.0, 0.0]).unwrap();
        if b.view().terminated[0] {
            ended = true;
            break;
        }
    }
    assert!(ended);
    let other = b.view().obs[len..].to_vec();
    assert_eq!(b.step(&[0.0, 0.0]), Err(SimError::EpisodeEnded { env: 0 }));
    // Nothing moved: env 1's observation is as it was.
    assert_eq!(&b.view().obs[len..], &other[..]);
    b.reset(Seeds::Continue, Some(&[true, false])).unwrap();
    assert_eq!(
        &b.view().obs[len..],
        &other[..],
        "env 1 is outside the mask"
    );
    assert_eq!(b.view().episode, &[1, 0]);
    b.step(&[0.0, 0.0]).unwrap();
}

#[test]
fn bad_requests_are_refused_and_change_nothing() {
    let cfg = ModelConfig::default();
    let mut fresh = Batch::new(
        FeedControl::new(&cfg.physics(), &cfg.feed_control),
        2,
        0,
        AutoresetMode::SameStep,
    )
    .unwrap();
    assert_eq!(fresh.step(&[0.0; 4]), Err(SimError::NotReset { env: 0 }));
    assert!(matches!(
        Batch::new(
            FeedControl::new(&cfg.physics(), &cfg.feed_control),
            0,
            0,
            AutoresetMode::SameStep
        ),
        Err(SimError::NoEnvs)
    ));

    let mut a = Batch::new(
        FeedControl::new(&cfg.physics(), &cfg.feed_control),
        2,
        0,
        AutoresetMode::SameStep,
    )
    .unwrap();
    let mut b = Batch::new(
        FeedControl::new(&cfg.physics(), &cfg.feed_control),
        2,
        0,
        AutoresetMode::SameStep,
    )
    .unwrap();
    a.reset(Seeds::Base(0), None).unwrap();
    b.reset(Seeds::Base(0), None).unwrap();
    assert_eq!(
        a.step(&[0.0; 3]),
        Err(SimError::Shape {
            field: "actions",
            expected: 4,
            got: 3
        })
    );
    assert!(matches!(
        a.step(&[0.0, 0.0, f32::NAN, 0.0]),
        Err(SimError::NonFiniteAction {
            env: 1,
            index: 0,
            ..
        })
    ));
    assert!(matches!(
        a.step(&[0.0, f32::INFINITY, 0.0, 0.0]),
        Err(SimError::NonFiniteAction {
            env: 0,
            index: 1,
            ..
        })
    ));
    assert!(matches!(
        a.reset(Seeds::PerEnv(&[1]), None),
        Err(SimError::Shape { field: "seeds", .. })
    ));
    assert!(matches!(
        a.reset(Seeds::Base(1), Some(&[true])),
        Err(SimError::Shape {
            field: "reset_mask",
            ..
        })
    ));
    // After all the refusals, `a` steps exactly like `b`, which saw none of them.
    for t in 0..30 {
        a.step(&feed_actions(2, t, 0)).unwrap();
        b.step(&feed_actions(2, t, 0)).unwrap();
    }
    assert_eq!(a.view().obs, b.view().obs);

    let mut d = one_env_batch(
        Breakthrough::new(&cfg.physics(), &cfg.breakthrough, &cfg.detector),
        AutoresetMode::SameStep,
    );
    for bad in [0.5f32, 2.0, -1.0] {
        assert!(
            matches!(
                d.step(&[bad]),
                Err(SimError::InvalidDiscreteAction { env: 0, n: 2, .. })
            ),
            "{bad}"
        );
    }
}

#[test]
fn observations_stay_inside_the_declared_bounds() {
    let cfg = ModelConfig::default();
    fn check<T: Task>(mut b: Batch<T>, steps: usize, action: impl Fn(usize) -> Vec<f32>) {
        let (low, high) = match &b.spec().observation {
            Space::Box { low, high, .. } => (low.clone(), high.clone()),
            Space::Discrete { .. } => unreachable!(),
        };
        b.reset(Seeds::Base(11), None).unwrap();
        let n = low.len();
        for t in 0..steps {
            b.step(&action(t)).unwrap();
            for (j, &o) in b.view().obs.iter().enumerate() {
                assert!(
                    o >= low[j % n] && o <= high[j % n],
                    "obs[{j}] = {o} outside [{}, {}]",
                    low[j % n],
                    high[j % n]
                );
            }
        }
    }
    check(
        Batch::new(
            FeedControl::new(&cfg.physics(), &cfg.feed_control),
            8,
            0,
            AutoresetMode::SameStep,
        )
        .unwrap(),
        1500,
        |t| feed_actions(8, t, 0),
    );
    check(
        Batch::new(
            Breakthrough::new(&cfg.physics(), &cfg.breakthrough, &cfg.detector),
            4,
            0,
            AutoresetMode::SameStep,
        )
        .unwrap(),
        1500,
        |_| vec![0.0; 4],
    );
}

/// Every output of env `i` over `steps` steps, as bytes: obs, reward, flags, final obs when
/// set, episode index and every info field.
fn env_outputs<T: Task>(b: &Batch<T>, i: usize, out: &mut Vec<u8>) {
    let v = b.view();
    let len = v.obs.len() / b.num_envs();
    out.extend(
        v.obs[i * len..(i + 1) * len]
            .iter()
            .flat_map(|x| x.to_le_bytes()),
    );
    out.extend(v.reward[i].to_le_bytes());
    out.extend([
        v.terminated[i] as u8,
        v.truncated[i] as u8,
        v.final_mask[i] as u8,
    ]);
    if v.final_mask[i] {
        out.extend(
            v.final_obs[i * len..(i + 1) * len]
                .iter()
                .flat_map(|x| x.to_le_bytes()),
        );
    }
    out.extend(v.episode[i].to_le_bytes());
    out.extend(format!("{:?}", v.info[i]).bytes());
}

/// Env by env, a batch of `n` (whole lanes, a short lane, restarts inside lanes) against each
/// env alone in a batch of one (which steps it by itself, not in a lane).
fn lanes_match_envs_alone<T: Task>(
    task: impl Fn() -> T,
    n: usize,
    steps: usize,
    mode: AutoresetMode,
    action: impl Fn(usize, usize) -> Vec<f32>,
) {
    let mut whole = Batch::new(task(), n, 50, mode).unwrap();
    whole.reset(Seeds::Base(50), None).unwrap();
    let mut alone: Vec<_> = (0..n)
        .map(|i| Batch::new(task(), 1, 50 + i as u64, mode).unwrap())
        .collect();
    let (mut got, mut want) = (vec![Vec::new(); n], vec![Vec::new(); n]);
    let mut ends = 0;
    for (i, b) in alone.iter_mut().enumerate() {
        b.reset(Seeds::Base(50 + i as u64), None).unwrap();
    }
    for t in 0..steps {
        // Env i starts a new episode at step 10 + 3i, so that episodes end at staggered steps.
        let mask: Vec<bool> = (0..n).map(|i| t == 10 + 3 * i).collect();
        if mask.contains(&true) {
            whole.reset(Seeds::Continue, Some(&mask)).unwrap();
            alone[(t - 10) / 3].reset(Seeds::Continue, None).unwrap();
        }
        whole
            .step(&(0..n).flat_map(|i| action(i, t)).collect::<Vec<_>>())
            .unwrap();
        for (i, b) in alone.iter_mut().enumerate() {
            b.step(&action(i, t)).unwrap();
            env_outputs(&whole, i, &mut got[i]);
            env_outputs(b, 0, &mut want[i]);
            ends += usize::from(b.view().terminated[0] || b.view().truncated[0]);
        }
    }
    for i in 0..n {
        assert!(
            got[i] == want[i],
            "env {i} of {n} differs from the same env alone"
        );
    }
    assert!(ends >= 3, "the run must end episodes inside lanes ({ends})");
}

#[test]
fn lanes_step_bit_for_bit_as_each_env_alone() {
    let n = 2 * osteodrill_sim::engine::LANES + 3;
    // The lane kernel's branches the tasks reach: observer and PI controller, feed-rate
    // (FeedControl) and thrust (Breakthrough) feed, torque sensor and reaction-torque
    // observer. (Both tasks impose the trigger's position; tests/physics.rs has the torque mode.)
    let mut variant = ModelConfig::default();
    variant.slave.controller = osteodrill_sim::physics::params::VelocityController::Pi;
    variant.haptic.sensing = osteodrill_sim::physics::params::TorqueSensing::Observer;
    variant.feed_control.time_limit_s = 0.6;
    for mut cfg in [ModelConfig::default(), variant] {
        cfg.feed_control.time_limit_s = cfg.feed_control.time_limit_s.min(0.8);
        let feed = || FeedControl::new(&cfg.physics(), &cfg.feed_control);
        // Episodes of 80 and 60 steps (time limits), started at staggered steps.
        let feed_action = |i: usize, t: usize| {
            vec![
                if i.is_multiple_of(3) {
                    1.0
                } else {
                    -0.3 + 0.1 * ((i + t) as f32 * 0.1).sin()
                },
                0.2 * (i % 4) as f32 - 0.3,
            ]
        };
        lanes_match_envs_alone(feed, n, 250, AutoresetMode::NextStep, feed_action);
        lanes_match_envs_alone(feed, n, 120, AutoresetMode::SameStep, feed_action);
        let drill = || Breakthrough::new(&cfg.physics(), &cfg.breakthrough, &cfg.detector);
        lanes_match_envs_alone(drill, n, 400, AutoresetMode::NextStep, |i, t| {
            vec![f32::from(u8::from(t >= 40 + 25 * i))]
        });
    }
}

#[test]
fn the_serial_step_is_the_parallel_step_bit_for_bit() {
    // Breakthrough env i stops at step 300 + 50·i and its episode ends: both autoreset
    // modes' reset branches run. The serial side is stepped in two ranges, the parallel one
    // whole on a pool of two threads.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for mode in [AutoresetMode::SameStep, AutoresetMode::NextStep] {
        let make = || {
            let task = Breakthrough::new(
                &PhysicsParams::default(),
                &BreakthroughParams::default(),
                &DetectorParams::default(),
            );
            let mut b = Batch::new(task, 11, 4, mode).unwrap();
            b.reset(Seeds::Base(4), None).unwrap();
            b
        };
        let (mut par, mut serial) = (make(), make());
        for t in 0..900 {
            let a: Vec<f32> = (0..11)
                .map(|i| ((t >= 300 + 50 * i) as u8) as f32)
                .collect();
            pool.install(|| par.step_range(&a, 0..11));
            serial.step_range_serial(&a, 0..4);
            serial.step_range_serial(&a, 4..11);
            assert_eq!(
                view_bytes(&par.view()),
                view_bytes(&serial.view()),
                "{mode:?}, step {t}"
            );
        }
        assert!(
            par.view().episode.iter().all(|&k| k >= 1),
            "{mode:?}: every env should have ended an episode"
        );
    }
}

#[test]
fn an_env_state_fits_in_4_5_kib_at_the_defaults() {
    // The bone is made by cursors as the drill reaches it (no profile table), the physics and
    // the task's tables are shared by a batch's envs, and the felt profile keeps a 24 mm
    // window: what stays in cache per env. Breakthrough's includes its cortex counter's window
    // of 50 feed positions on the heap (rate_window_s 0.05 s at 1 ms cycles: 400 bytes) and,
    // since v4, the resistance's 300 ms of period positions and thrusts (61 × 8 = 488 bytes,
    // 440 more than v3's 50 ms of positions): 4.4 KiB, where v3 fitted in 4 KiB; since
    // Breakthrough-v5 the count's layer peak and trough (16 bytes, in both tasks' memory).
    let cfg = ModelConfig::default();
    for task in ["FeedControl", "Breakthrough"] {
        let cost = osteodrill_sim::batch_cost(task, &cfg, 1024).unwrap();
        assert!(
            cost.env_state_bytes <= 4608,
            "{task}: {} bytes",
            cost.env_state_bytes
        );
        assert!(cost.bytes >= 1024 * cost.env_state_bytes);
    }
    let bt = osteodrill_sim::batch_cost("Breakthrough", &cfg, 1).unwrap();
    let mut longer = cfg;
    longer.detector.rate_window_s = 0.1;
    let bt_longer = osteodrill_sim::batch_cost("Breakthrough", &longer, 1).unwrap();
    assert_eq!(
        bt_longer.env_state_bytes - bt.env_state_bytes,
        50 * 8,
        "the window's heap counts"
    );
}
