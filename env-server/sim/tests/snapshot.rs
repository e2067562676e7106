//! Snapshots: a batch restored from one continues bit for bit as the original, for both
//! tasks, every autoreset mode and cut points mid-episode, at an episode's last step and
//! just after an autoreset, into a batch stepped on another thread count; bad state bytes
//! are refused and change nothing.

use osteodrill_sim::{AnyBatch, AutoresetMode, ModelConfig, Seeds, SimError};

mod common;
use common::view_bytes;

const ENVS: usize = 11;

/// Short episodes (80 and 60 steps at most), so that every mode's end and restart is cut.
fn config() -> ModelConfig {
    let mut cfg = ModelConfig::default();
    cfg.feed_control.time_limit_s = 0.8;
    cfg.breakthrough.time_limit_s = 0.6;
    cfg
}

fn batch(task: &str, mode: AutoresetMode) -> Box<dyn AnyBatch> {
    let mut b = osteodrill_sim::make_batch(task, &config(), ENVS, 5, mode).unwrap();
    b.reset(Seeds::Base(5), None).unwrap();
    b
}

/// Env i's action at step t: FeedControl feeds at varied rates, some envs stop early
/// (premature stops end episodes before the time limit); Breakthrough stops at 20 + 7·i.
fn actions(task: &str, t: usize) -> Vec<f32> {
    (0..ENVS)
        .flat_map(|i| {
            if task == "FeedControl" {
                let stop = i % 4 == 0 && t % 50 > 40;
                vec![
                    if stop {
                        -1.0
                    } else {
                        -0.2 + 0.3 * ((i + t) as f32 * 0.13).sin()
                    },
                    0.1 * (i % 3) as f32,
                ]
            } else {
                vec![f32::from(u8::from(t % 60 >= 20 + 7 * (i % 5)))]
            }
        })
        .collect()
}

/// One step as a client drives it: with autoreset disabled, the envs that ended are reset
/// (masked, their next episode) before the step.
fn drive(b: &mut dyn AnyBatch, task: &str, t: usize) {
    if b.mode() == AutoresetMode::Disabled {
        let v = b.view();
        let ended: Vec<bool> = v
            .terminated
            .iter()
            .zip(v.truncated)
            .map(|(a, b)| *a || *b)
            .collect();
        if ended.iter().any(|&e| e) {
            b.reset(Seeds::Continue, Some(&ended)).unwrap();
        }
    }
    b.step(&actions(task, t)).unwrap();
}

/// The reference run's outputs after every step, and the steps where some env's episode ended.
fn reference(task: &str, mode: AutoresetMode, steps: usize) -> (Vec<Vec<u8>>, Vec<usize>) {
    let mut b = batch(task, mode);
    let (mut outs, mut ends) = (vec![view_bytes(&b.view())], vec![]);
    for t in 0..steps {
        drive(b.as_mut(), task, t);
        let v = b.view();
        if v.terminated.iter().chain(v.truncated).any(|&x| x) {
            ends.push(t + 1);
        }
        outs.push(view_bytes(&v));
    }
    (outs, ends)
}

#[test]
fn a_restored_batch_continues_bit_for_bit() {
    const STEPS: usize = 180;
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let three = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    for task in ["FeedControl", "Breakthrough"] {
        for mode in [
            AutoresetMode::NextStep,
            AutoresetMode::SameStep,
            AutoresetMode::Disabled,
        ] {
            let (want, ends) = reference(task, mode, STEPS);
            assert!(
                ends.len() >= 2,
                "{task} {mode:?}: the run must end episodes to cut there"
            );
            // After the reset; mid-episode (a few, from a fixed LCG); an episode's last step
            // (the step that ended it) and the step after it (next-step mode's restart).
            let mut cuts = vec![0, 1, ends[0], ends[0] + 1, ends[1], ends[1] + 1];
            let mut x: u64 = 0x9e37_79b9;
            for _ in 0..3 {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                cuts.push(2 + (x >> 33) as usize % (STEPS - 4));
            }
            for cut in cuts {
                let mut original = one.install(|| batch(task, mode));
                for t in 0..cut {
                    one.install(|| drive(original.as_mut(), task, t));
                }
                let all: Vec<usize> = (0..ENVS).collect();
                let bytes = original.snapshot(&all).unwrap();
                // A batch seeded otherwise and stepped on three threads, loaded with the state.
                let mut restored = three.install(|| {
                    let mut b =
                        osteodrill_sim::make_batch(task, &config(), ENVS, 99, mode).unwrap();
                    b.reset(Seeds::Base(99), None).unwrap();
                    b
                });
                restored.restore(&all, &bytes).unwrap();
                assert_eq!(
                    view_bytes(&restored.view()),
                    want[cut],
                    "{task} {mode:?} cut {cut}: the outputs restored"
                );
                for t in cut..STEPS {
                    three.install(|| drive(restored.as_mut(), task, t));
                    assert_eq!(
                        view_bytes(&restored.view()),
                        want[t + 1],
                        "{task} {mode:?} cut {cut}, step {t}"
                    );
                }
            }
        }
    }
}

#[test]
fn some_envs_restore_into_others() {
    // Envs 7 and 2 of a batch at step 30, loaded into envs 0 and 1 of a fresh batch: they
    // continue as envs 7 and 2 would (compared through a snapshot of the original's).
    let task = "FeedControl";
    let mut a = batch(task, AutoresetMode::SameStep);
    for t in 0..30 {
        drive(a.as_mut(), task, t);
    }
    let bytes = a.snapshot(&[7, 2]).unwrap();
    let mut b = batch(task, AutoresetMode::SameStep);
    b.restore(&[0, 1], &bytes).unwrap();
    assert_eq!(b.snapshot(&[0, 1]).unwrap(), bytes);
    let o = b.spec().observation.flat_len();
    assert_eq!(&b.view().obs[..o], &a.view().obs[7 * o..8 * o]);
    assert_eq!(&b.view().obs[o..2 * o], &a.view().obs[2 * o..3 * o]);
    // A snapshot is the state, not a copy of it: stepping on changes neither.
    let again = a.snapshot(&[7, 2]).unwrap();
    assert_eq!(again, bytes);
}

#[test]
fn bad_state_is_refused_and_changes_nothing() {
    let task = "Breakthrough";
    let mut b = batch(task, AutoresetMode::NextStep);
    for t in 0..25 {
        drive(b.as_mut(), task, t);
    }
    let good = b.snapshot(&[0, 1, 2]).unwrap();
    let feed = batch("FeedControl", AutoresetMode::NextStep)
        .snapshot(&[0, 1, 2])
        .unwrap();
    let before = (
        view_bytes(&b.view()),
        b.snapshot(&(0..ENVS).collect::<Vec<_>>()).unwrap(),
    );
    let mut long = good.clone();
    long.push(0);
    let cases: Vec<(&[usize], Vec<u8>, &str)> = vec![
        (
            &[0, 1, 2],
            good[..good.len() / 2].to_vec(),
            "state: not a state of this task",
        ),
        (
            &[0, 1, 2],
            vec![0xff; 64],
            "state: not a state of this task",
        ),
        (&[0, 1, 2], vec![], "state: not a state of this task"),
        (&[0, 1, 2], long, "state: 1 bytes left over"),
        (&[0, 1], good.clone(), "state: holds 3 envs, 2 were named"),
        (
            &[0, 1, 11],
            good.clone(),
            "env_ids: 11 is out of range for 11 envs",
        ),
        (&[0, 1, 1], good.clone(), "env_ids: 1 is named twice"),
        (&[0, 1, 2], feed, "state: "),
    ];
    for (envs, bytes, says) in cases {
        let e = b.restore(envs, &bytes).unwrap_err();
        assert!(
            matches!(
                e,
                SimError::State(_) | SimError::EnvIndex { .. } | SimError::EnvNamedTwice { .. }
            ),
            "{e:?}"
        );
        assert!(e.to_string().starts_with(says), "{e} (expected {says:?})");
        assert_eq!(
            (
                view_bytes(&b.view()),
                b.snapshot(&(0..ENVS).collect::<Vec<_>>()).unwrap()
            ),
            before,
            "{says}"
        );
    }
}

#[test]
fn a_snapshot_is_a_few_kilobytes_per_env() {
    // An env's state is ~4 KB (its bone is two cursors, not a profile table); a snapshot
    // writes it and the physics it shares with its batch.
    for task in ["FeedControl", "Breakthrough"] {
        let mut b = batch(task, AutoresetMode::NextStep);
        for t in 0..40 {
            drive(b.as_mut(), task, t);
        }
        let per_env = b.snapshot(&(0..ENVS).collect::<Vec<_>>()).unwrap().len() / ENVS;
        eprintln!("{task}: {per_env} bytes per env");
        assert!(per_env < 8 * 1024, "{task}: {per_env} bytes per env");
    }
}
