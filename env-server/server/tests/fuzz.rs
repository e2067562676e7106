//! Property-based fuzzing of what a client's bytes reach first: the tensor decoder, the
//! configuration parser, the batch's step validation. Bounded (a few hundred cases each) so
//! that it runs in the test suite; `PROPTEST_CASES=100000` runs it longer.

use osteodrill_server::convert::decode_f32;
use osteodrill_server::proto::{DataType, Tensor};
use osteodrill_sim::{make_batch, AutoresetMode, ConfigError, ModelConfig, Seeds};
use proptest::prelude::*;

fn config_cases() -> ProptestConfig {
    ProptestConfig {
        cases: std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|c| c.parse().ok())
            .unwrap_or(300),
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config_cases())]

    /// Any tensor: Ok exactly when dtype, shape and byte count agree, and then the values are
    /// the bytes read as little-endian float32; otherwise an error naming the field, never a panic.
    #[test]
    fn decode_f32_accepts_exactly_the_consistent_tensors(dtype in -2i32..8, shape in proptest::collection::vec(0u32..6, 0..4),
                                                         want in proptest::collection::vec(0u32..6, 0..4), data in proptest::collection::vec(any::<u8>(), 0..200)) {
        let t = Tensor { dtype, shape: shape.clone(), data: data.clone() };
        let n: usize = want.iter().map(|&d| d as usize).product();
        let consistent = dtype == DataType::Float32 as i32 && shape == want && data.len() == 4 * n;
        match decode_f32(Some(&t), "actions", &want) {
            Ok(v) => {
                prop_assert!(consistent);
                let expect: Vec<f32> = data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
                prop_assert_eq!(v.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), expect.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            }
            Err(e) => {
                prop_assert!(!consistent);
                prop_assert!(e.to_string().starts_with("actions"), "{}", e);
            }
        }
    }

    /// Arbitrary text as a configuration: parsed or refused with a message naming a field,
    /// bounded in size whatever the input's, never a panic.
    #[test]
    fn any_text_is_a_config_or_a_bounded_error(doc in "(\\[[a-z_]{0,12}\\]\n)?([a-z_.]{0,16} ?= ?[-0-9.e\"a-z\\[\\], ]{0,24}\n){0,4}") {
        if let Err(e) = ModelConfig::from_toml(&doc) {
            let field = match &e {
                ConfigError::OutOfRange { field, .. } | ConfigError::Invalid { field, .. } | ConfigError::Parse { field, .. } => field.clone(),
            };
            prop_assert!(!field.is_empty());
            prop_assert!(e.to_string().len() < 1000, "{} bytes", e.to_string().len());
        }
    }

    /// A known key with any number: in its range it is taken as given, out of it (or NaN,
    /// infinite) it is refused naming the dotted key.
    #[test]
    fn any_number_for_a_known_key_is_taken_or_refused_by_name(key in prop::sample::select(vec![
            ("slave", "current_limit_a"), ("timing", "dt_s"), ("bone", "cell_m"), ("hand", "perceive_fraction"),
            ("finger", "torque_jnd"), ("breakthrough", "stop_latency_s"), ("sensors", "noise_scale")]),
        value in prop_oneof![any::<f64>(), -10.0f64..10.0, 0.0f64..1e-3]) {
        let (table, name) = key;
        let literal = if value.is_nan() { "nan".to_string() } else if value.is_infinite() { if value > 0.0 { "inf".into() } else { "-inf".into() } } else { format!("{value:e}") };
        let doc = format!("[{table}]\n{name} = {literal}\n");
        match ModelConfig::from_toml(&doc) {
            Ok(cfg) => {
                let back = toml::to_string(&cfg).unwrap();
                prop_assert!(back.contains(name));
            }
            Err(e) => prop_assert!(e.to_string().contains(&format!("{table}.")), "{}: {}", doc, e),
        }
    }

    /// Any actions to a small batch: stepped, or refused naming `actions` with nothing
    /// changed (the next valid step equals a fresh batch's).
    #[test]
    fn any_actions_are_stepped_or_refused_without_a_change(actions in proptest::collection::vec(prop_oneof![any::<f32>(), -1.5f32..1.5], 0..8)) {
        let cfg = ModelConfig::default();
        let mut a = make_batch("FeedControl", &cfg, 2, 3, AutoresetMode::SameStep).unwrap();
        let mut b = make_batch("FeedControl", &cfg, 2, 3, AutoresetMode::SameStep).unwrap();
        a.reset(Seeds::Base(3), None).unwrap();
        b.reset(Seeds::Base(3), None).unwrap();
        if a.step(&actions).is_err() {
            let good = [0.0f32; 4];
            a.step(&good).unwrap();
            b.step(&good).unwrap();
            prop_assert_eq!(a.view().obs, b.view().obs);
        }
    }
}
