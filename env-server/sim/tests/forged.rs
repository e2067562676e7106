//! Forged states (issue 49, item 1): whoever holds the snapshot key can seal any bytes, so a
//! batch checks a restored state as strictly as a configuration. Each reproduction of the
//! issue is refused naming the env and the field, and nothing is loaded; a property test
//! over mutated states shows no panic, no hang and no accepted non-finite value (bounded:
//! `PROPTEST_CASES=100000` runs it longer).
//!
//! The states are edited as bytes (postcard: floats as 8 little-endian bytes, integers as
//! LEB128 varints), each field found by its known value and checked before it is changed.

use osteodrill_sim::{AnyBatch, AutoresetMode, ModelConfig, Seeds, SimError};
use proptest::prelude::*;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// A batch reset with `seed` and stepped `steps` times, and its snapshot of every env.
fn stepped(
    task: &str,
    cfg: &ModelConfig,
    n: usize,
    seed: u64,
    steps: usize,
    mode: AutoresetMode,
) -> (Box<dyn AnyBatch>, Vec<u8>) {
    let mut b = osteodrill_sim::make_batch(task, cfg, n, seed, mode).unwrap();
    b.reset(Seeds::Base(seed), None).unwrap();
    let act = b.spec().action.flat_len();
    for t in 0..steps {
        let a: Vec<f32> = (0..n * act)
            .map(|i| {
                if task == "FeedControl" {
                    if i % 2 == 0 {
                        0.6
                    } else {
                        0.5
                    }
                } else {
                    f32::from(u8::from(t > 1000))
                }
            })
            .collect();
        b.step(&a).unwrap();
    }
    let ids: Vec<usize> = (0..n).collect();
    let bytes = b.snapshot(&ids).unwrap();
    (b, bytes)
}

/// A fresh batch of the same task and configuration to restore into.
fn target(task: &str, cfg: &ModelConfig, n: usize, mode: AutoresetMode) -> Box<dyn AnyBatch> {
    let mut b = osteodrill_sim::make_batch(task, cfg, n, 99, mode).unwrap();
    b.reset(Seeds::Base(99), None).unwrap();
    b
}

/// Where `pattern` first occurs in `bytes`.
fn find(bytes: &[u8], pattern: &[u8], what: &str) -> usize {
    bytes
        .windows(pattern.len())
        .position(|w| w == pattern)
        .unwrap_or_else(|| panic!("{what} not found in the state"))
}

fn f64_at(bytes: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap())
}

fn put_f64(bytes: &mut [u8], at: usize, v: f64) {
    bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

fn varint(mut v: u64) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return out;
        }
        out.push(b | 0x80);
    }
}

/// The varint at `at`: its value and length (at most 10 bytes, and not past the end).
fn read_varint(bytes: &[u8], at: usize) -> (u64, usize) {
    let (mut v, mut n) = (0u64, 0);
    while at + n < bytes.len() && n < 10 {
        let b = bytes[at + n];
        v |= u64::from(b & 0x7f).checked_shl(7 * n as u32).unwrap_or(0);
        n += 1;
        if b & 0x80 == 0 {
            break;
        }
    }
    (v, n)
}

/// `bytes` with the varint at `at` replaced by `v`.
fn with_varint(bytes: &[u8], at: usize, v: u64) -> Vec<u8> {
    let (_, n) = read_varint(bytes, at);
    [&bytes[..at], &varint(v)[..], &bytes[at + n..]].concat()
}

/// The offset of env 0's `physics.timing.dt_s`: the first field of the first env (after the
/// envs' count).
fn dt_offset(bytes: &[u8], cfg: &ModelConfig) -> usize {
    assert_eq!(f64_at(bytes, 1), cfg.timing.dt_s, "dt_s is the first value");
    1
}

/// The offset of env 0's bone profile (`cell_m`, `inv_cell`, then `n_cells`).
fn profile_offset(bytes: &[u8], cfg: &ModelConfig) -> usize {
    let cell = cfg.bone.cell_m;
    let pattern = [cell.to_le_bytes(), (1.0 / cell).to_le_bytes()].concat();
    find(bytes, &pattern, "the bone's profile")
}

/// The offset of env 0's `core.rig.x`: the first place its value is held.
fn depth_offset(bytes: &[u8], b: &dyn AnyBatch) -> usize {
    let x = b.view().info[0].depth_m;
    assert_ne!(
        x,
        ModelConfig::default().feed.start_depth_m,
        "the drill has moved"
    );
    find(bytes, &x.to_le_bytes(), "the rig's depth")
}

/// The offset of env 0's FeedControl `max_steps` (after its `params`; `cycles` follows).
fn max_steps_offset(bytes: &[u8], cfg: &ModelConfig) -> usize {
    let params = postcard::to_allocvec(&cfg.feed_control).unwrap();
    find(bytes, &params, "the task's table") + params.len()
}

/// Restores `bytes` into `b`: the refusal's message, with nothing loaded and fast.
fn refused(b: &mut dyn AnyBatch, bytes: &[u8]) -> String {
    let ids: Vec<usize> = (0..b.num_envs()).collect();
    let before = b.snapshot(&ids).unwrap();
    let t = Instant::now();
    let e = b
        .restore(&ids, bytes)
        .expect_err("a forged state was accepted");
    assert!(t.elapsed() < Duration::from_secs(2), "{:?}", t.elapsed());
    assert!(matches!(e, SimError::State(_)), "{e:?}");
    assert_eq!(b.snapshot(&ids).unwrap(), before, "nothing is loaded");
    e.to_string()
}

fn assert_names(message: &str, env_and_field: &str) {
    assert!(
        message.starts_with(&format!("state: {env_and_field}")),
        "{message:?} does not name {env_and_field:?}"
    );
}

/// The FeedControl session: 4 envs, seed 13, reset, 3 steps.
fn feed(cfg: &ModelConfig) -> (Box<dyn AnyBatch>, Vec<u8>) {
    stepped("FeedControl", cfg, 4, 13, 3, AutoresetMode::NextStep)
}

#[test]
fn a_genuine_state_still_restores() {
    let cfg = ModelConfig::default();
    for task in ["FeedControl", "Breakthrough"] {
        for mode in [
            AutoresetMode::NextStep,
            AutoresetMode::SameStep,
            AutoresetMode::Disabled,
        ] {
            for steps in [0, 1, 3] {
                let (_, bytes) = stepped(task, &cfg, 3, 5, steps, mode);
                let mut b = target(task, &cfg, 3, mode);
                b.restore(&[0, 1, 2], &bytes).unwrap();
                assert_eq!(b.snapshot(&[0, 1, 2]).unwrap(), bytes, "{task} {mode:?}");
            }
        }
        // Envs never reset load as they are made.
        let fresh = osteodrill_sim::make_batch(task, &cfg, 2, 1, AutoresetMode::NextStep)
            .unwrap()
            .snapshot(&[0, 1])
            .unwrap();
        let mut b = target(task, &cfg, 2, AutoresetMode::NextStep);
        b.restore(&[0, 1], &fresh).unwrap();
        assert_eq!(b.snapshot(&[0, 1]).unwrap(), fresh);
    }
}

#[test]
fn every_state_of_varied_runs_restores_as_it_was() {
    // The checks refuse no state a real run reaches: each step's state of runs under
    // configurations that exercise every branch the checks bound (both tasks, each detector,
    // the finger, the PI controller, the torque observer, no texture, another timing, a hot
    // bone, a short episode's ends), loaded into a fresh batch, is the same bytes.
    let tables = [
        "",
        "[detector]\nkind = \"thrust_threshold\"\n[finger]\nfeels_torque = true\n",
        "[detector]\nkind = \"thrust_derivative\"\nhaptic_cue = true\n[hand]\nexperience = \"novice\"\n",
        "[detector]\nkind = \"torque_drop\"\n[slave]\ncontroller = \"pi\"\n",
        "[detector]\nkind = \"kalman\"\n[haptic]\nsensing = \"observer\"\n",
        "[detector]\nkind = \"cusum\"\n[bone]\ntexture_scale = 0.0\nsite = \"pedicle\"\n",
        "[timing]\ndt_s = 5e-5\nhaptic_period_s = 5e-4\ndecision_period_s = 5e-3\n",
        "[thermal]\ncapacity_j_per_k = 0.2\n[feed_control]\ntime_limit_s = 0.4\n[breakthrough]\ntime_limit_s = 0.5\n",
    ];
    for (k, doc) in tables.iter().enumerate() {
        let cfg = ModelConfig::from_toml(doc).unwrap();
        for (task, mode) in [
            ("FeedControl", AutoresetMode::SameStep),
            ("Breakthrough", AutoresetMode::NextStep),
        ] {
            let n = 4;
            let mut b = osteodrill_sim::make_batch(task, &cfg, n, 21 + k as u64, mode).unwrap();
            b.reset(Seeds::Base(21 + k as u64), None).unwrap();
            let act = b.spec().action.flat_len();
            let ids: Vec<usize> = (0..n).collect();
            let mut into = target(task, &cfg, n, mode);
            for t in 0..100 {
                let a: Vec<f32> = (0..n * act)
                    .map(|i| {
                        let env = (i / act) as f32;
                        if task == "FeedControl" {
                            (0.3 * (t as f32 * 0.05 + env).sin() + 0.1 * env).clamp(-1.0, 1.0)
                        } else {
                            f32::from(u8::from(t as f32 > 40.0 + 12.0 * env))
                        }
                    })
                    .collect();
                b.step(&a).unwrap();
                let bytes = b.snapshot(&ids).unwrap();
                into.restore(&ids, &bytes)
                    .unwrap_or_else(|e| panic!("table {k} {task} step {t}: {e}"));
                assert_eq!(
                    into.snapshot(&ids).unwrap(),
                    bytes,
                    "table {k} {task} step {t}"
                );
            }
        }
    }
}

#[test]
fn a_timing_that_is_not_the_sessions_is_refused() {
    // dt_s = 0 made the next step's substeps usize::MAX (a step that never ends); 1e-9 a
    // step of a thousand times its budget; NaN, +inf and a negative step froze the physics.
    let cfg = ModelConfig::default();
    let (_, good) = feed(&cfg);
    let at = dt_offset(&good, &cfg);
    for dt in [0.0, 1e-9, f64::NAN, f64::INFINITY, -1e-4] {
        let mut bytes = good.clone();
        put_f64(&mut bytes, at, dt);
        let mut b = target("FeedControl", &cfg, 4, AutoresetMode::NextStep);
        let why = refused(b.as_mut(), &bytes);
        assert_names(&why, "env 0: core.physics.timing.dt_s = ");
        assert!(why.contains("give 0.0001"), "{why}");
    }
}

#[test]
fn a_bone_profile_that_is_not_the_episodes_is_refused() {
    // n_cells = 2^62 with inv_cell = 1e30: the cursor walked toward cell 2^62; cell_m = 0
    // with inv_cell = inf was loaded without a word.
    let cfg = ModelConfig::default();
    let (_, good) = feed(&cfg);
    let at = profile_offset(&good, &cfg);
    let mut walk = good.clone();
    put_f64(&mut walk, at + 8, 1e30);
    let walk = with_varint(&walk, at + 16, 1 << 62);
    let mut zero = good.clone();
    put_f64(&mut zero, at, 0.0);
    put_f64(&mut zero, at + 8, f64::INFINITY);
    for bytes in [walk, zero] {
        let mut b = target("FeedControl", &cfg, 4, AutoresetMode::NextStep);
        assert_names(&refused(b.as_mut(), &bytes), "env 0: core.bone.profile.");
    }
}

#[test]
fn a_cycle_count_or_step_limit_that_is_not_the_configurations_is_refused() {
    // FeedControlEnv.cycles = 10^6: a step of 10^5 times its budget; max_steps = 0 was loaded.
    let cfg = ModelConfig::default();
    let (_, good) = feed(&cfg);
    let at = max_steps_offset(&good, &cfg);
    assert_eq!(read_varint(&good, at).0, 3000, "max_steps");
    let (_, n) = read_varint(&good, at);
    assert_eq!(read_varint(&good, at + n).0, 10, "cycles");
    let mut b = target("FeedControl", &cfg, 4, AutoresetMode::NextStep);
    let why = refused(b.as_mut(), &with_varint(&good, at + n, 1_000_000));
    assert_names(&why, "env 0: cycles = 1000000 where");
    let why = refused(b.as_mut(), &with_varint(&good, at, 0));
    assert_names(&why, "env 0: max_steps = 0 where");
}

#[test]
fn a_nan_in_a_breakthrough_state_is_refused_not_a_panic() {
    // Breakthrough, 1 env, seed 3, 5 steps, an f64 NaN at payload offset 607 (a sensor
    // range's end): the next step panicked in Rig::finish_cycle's clamp.
    let cfg = ModelConfig::default();
    let (_, good) = stepped("Breakthrough", &cfg, 1, 3, 5, AutoresetMode::NextStep);
    let mut bytes = good.clone();
    put_f64(&mut bytes, 607, f64::NAN);
    let mut b = target("Breakthrough", &cfg, 1, AutoresetMode::NextStep);
    assert_names(&refused(b.as_mut(), &bytes), "env 0: core.physics.");
}

#[test]
fn non_finite_outputs_and_impossible_depths_are_refused() {
    let cfg = ModelConfig::default();
    let (fed, good) = feed(&cfg);
    // Observations NaN or infinite (Restore answered them back).
    let obs = &fed.view().obs[..fed.spec().observation.flat_len()];
    let pattern: Vec<u8> = obs.iter().flat_map(|v| v.to_le_bytes()).collect();
    let at = find(&good, &pattern, "env 0's observation");
    for v in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut bytes = good.clone();
        bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
        let mut b = target("FeedControl", &cfg, 4, AutoresetMode::NextStep);
        let why = refused(b.as_mut(), &bytes);
        assert_names(&why, "env 0: obs[0] = ");
        assert!(why.contains("is not finite"), "{why}");
    }
    // The rig's depth NaN, a metre above the start, 1e300 m deep.
    let at = depth_offset(&good, fed.as_ref());
    for x in [f64::NAN, -1.0, 1e300] {
        let mut bytes = good.clone();
        put_f64(&mut bytes, at, x);
        let mut b = target("FeedControl", &cfg, 4, AutoresetMode::NextStep);
        assert_names(&refused(b.as_mut(), &bytes), "env 0: core.rig.x = ");
    }
}

#[test]
fn a_state_built_from_another_configuration_than_the_sessions_is_refused() {
    // A header of time_limit_s = 3600 over a payload built for 30 s: the spec claimed
    // 360 000 steps for envs built for 3000.
    let short = ModelConfig::default();
    let mut long = short;
    long.feed_control.time_limit_s = 3600.0;
    let (_, bytes) = feed(&short);
    let mut b = target("FeedControl", &long, 4, AutoresetMode::NextStep);
    let why = refused(b.as_mut(), &bytes);
    assert_names(&why, "env 0: params.time_limit_s = 30 where");
    assert!(why.contains("give 3600"), "{why}");
}

#[test]
fn a_state_loaded_into_other_envs_names_the_snapshots_env() {
    let cfg = ModelConfig::default();
    let (_, good) = stepped("FeedControl", &cfg, 2, 13, 3, AutoresetMode::NextStep);
    let mut bytes = good.clone();
    put_f64(&mut bytes, dt_offset(&good, &cfg), 0.0);
    let mut b = target("FeedControl", &cfg, 4, AutoresetMode::NextStep);
    let e = b.restore(&[3, 1], &bytes).unwrap_err().to_string();
    assert!(
        e.starts_with("state: env 0 (to load into env 3): core.physics.timing.dt_s"),
        "{e}"
    );
}

#[test]
fn an_env_named_twice_is_an_env_ids_error() {
    // Issue 49 item 6: "state: env 0 is named twice" named the wrong field.
    let cfg = ModelConfig::default();
    let (mut b, good) = feed(&cfg);
    let e = b.snapshot(&[0, 0]).unwrap_err();
    assert_eq!(e, SimError::EnvNamedTwice { index: 0 });
    assert_eq!(e.to_string(), "env_ids: 0 is named twice");
    let e = b.restore(&[0, 0, 1, 2], &good).unwrap_err();
    assert_eq!(e.to_string(), "env_ids: 0 is named twice");
}

// ---------------------------------------------------------------- mutated states

/// Episodes of 20 (FeedControl) and 30 (Breakthrough) steps, so that states at their ends
/// are among those mutated.
fn short() -> ModelConfig {
    let mut cfg = ModelConfig::default();
    cfg.feed_control.time_limit_s = 0.2;
    cfg.breakthrough.time_limit_s = 0.3;
    cfg
}

/// The genuine states the property test mutates: (task, mode, its snapshot of 2 envs).
fn genuine() -> &'static [(&'static str, AutoresetMode, Vec<u8>)] {
    static STATES: OnceLock<Vec<(&str, AutoresetMode, Vec<u8>)>> = OnceLock::new();
    STATES.get_or_init(|| {
        let cfg = short();
        // Mid-episode, just ended (truncated), just restarted, just reset.
        [
            ("FeedControl", AutoresetMode::NextStep, 20),
            ("FeedControl", AutoresetMode::SameStep, 25),
            ("FeedControl", AutoresetMode::Disabled, 0),
            ("Breakthrough", AutoresetMode::Disabled, 30),
            ("Breakthrough", AutoresetMode::SameStep, 7),
        ]
        .into_iter()
        .map(|(task, mode, steps)| (task, mode, stepped(task, &cfg, 2, 7, steps, mode).1))
        .collect()
    })
}

/// What a mutation writes.
#[derive(Debug, Clone)]
enum Mutation {
    /// XOR a byte.
    Flip(usize, u8),
    /// A float's 8 bytes, anywhere.
    Float(usize, f64),
    /// A varint of this value in place of the one there (or of a byte, if none starts there).
    Varint(usize, u64),
    /// Cut the bytes short.
    Cut(usize),
}

fn special() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
        Just(-0.0),
        Just(-1.0),
        Just(1e300),
        Just(-1e300),
        Just(1e-300),
        Just(1e30),
        Just(f64::MAX),
        Just(4.611686018427388e18),
        any::<f64>(),
        -1.0f64..1.0,
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let at = any::<prop::sample::Index>();
    prop_oneof![
        3 => (at.clone(), 1u8..=255).prop_map(|(i, x)| Mutation::Flip(i.index(usize::MAX), x)),
        4 => (at.clone(), special()).prop_map(|(i, v)| Mutation::Float(i.index(usize::MAX), v)),
        2 => (at.clone(), prop_oneof![Just(0u64), Just(u64::MAX), Just(1 << 62), Just(1_000_000), 0u64..5000])
            .prop_map(|(i, v)| Mutation::Varint(i.index(usize::MAX), v)),
        1 => at.prop_map(|i| Mutation::Cut(i.index(usize::MAX))),
    ]
}

fn apply(bytes: &[u8], m: &Mutation) -> Vec<u8> {
    let n = bytes.len();
    let mut out = bytes.to_vec();
    if n < 16 {
        return out;
    }
    match *m {
        Mutation::Flip(i, x) => out[i % n] ^= x,
        Mutation::Float(i, v) => {
            let at = i % (n - 8);
            put_f64(&mut out, at, v);
        }
        Mutation::Varint(i, v) => {
            let at = i % (n - 10);
            out = with_varint(&out, at, v);
        }
        Mutation::Cut(i) => out.truncate(i % n),
    }
    out
}

fn cases() -> ProptestConfig {
    ProptestConfig {
        cases: std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|c| c.parse().ok())
            .unwrap_or(400),
        ..ProptestConfig::default()
    }
}

/// Every finite, but the times that are +inf before they come.
fn finite_outputs(b: &dyn AnyBatch) -> Result<(), String> {
    let v = b.view();
    if let Some(x) = v
        .obs
        .iter()
        .chain(v.final_obs)
        .chain(v.reward)
        .find(|x| !x.is_finite())
    {
        return Err(format!("an output is {x}"));
    }
    for info in v.info {
        let values = [
            info.overshoot_m,
            info.depth_m,
            info.thrust_n,
            info.torque_nm,
            info.temperature_c,
            info.cem43_min,
            info.time_s,
            info.exit_depth_m,
        ];
        if let Some(x) = values.iter().find(|x| !x.is_finite()) {
            return Err(format!("an info value is {x}"));
        }
        for t in [info.onset_time_s, info.alarm_time_s] {
            if !(t.is_finite() || t == f64::INFINITY) {
                return Err(format!("a time is {t}"));
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(cases())]

    /// A genuine state with up to three mutations: refused with nothing changed, or loaded
    /// with every output finite, and the next step (after a reset where the mode needs one)
    /// takes its usual time and gives finite outputs too. Never a panic.
    #[test]
    fn a_mutated_state_is_refused_or_steps_finitely(which in 0usize..5, mutations in proptest::collection::vec(mutation(), 1..4)) {
        let (task, mode, good) = &genuine()[which];
        let bytes = mutations.iter().fold(good.clone(), |b, m| apply(&b, m));
        let cfg = short();
        let mut b = target(task, &cfg, 2, *mode);
        let before = b.snapshot(&[0, 1]).unwrap();
        let t = Instant::now();
        match b.restore(&[0, 1], &bytes) {
            Err(e) => {
                prop_assert!(matches!(e, SimError::State(_)), "{:?}", e);
                prop_assert_eq!(b.snapshot(&[0, 1]).unwrap(), before);
            }
            Ok(()) => {
                prop_assert!(t.elapsed() < Duration::from_secs(2), "restore took {:?}", t.elapsed());
                finite_outputs(b.as_ref()).map_err(TestCaseError::fail)?;
                let actions = vec![0.0f32; 2 * b.spec().action.flat_len()];
                if b.validate_step(&actions).is_err() {
                    b.reset(Seeds::Continue, None).unwrap();
                }
                let t = Instant::now();
                b.step(&actions).unwrap();
                prop_assert!(t.elapsed() < Duration::from_secs(2), "the step took {:?}", t.elapsed());
                finite_outputs(b.as_ref()).map_err(TestCaseError::fail)?;
            }
        }
    }
}
