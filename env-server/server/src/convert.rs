//! Between the simulation's types and the wire's: specs, tensors, step and reset results.

use osteodrill_sim::engine::BatchView;
use osteodrill_sim::episodes::EpisodeRecord;
use osteodrill_sim::tasks::task::FieldSpec;
use osteodrill_sim::{AutoresetMode, EnvSpec, Space, StepInfo};
use std::collections::HashMap;

use crate::error::ServiceError;
use crate::proto;
use crate::proto::DataType;

/// Little-endian encoding of one tensor element.
pub trait Element: Copy {
    const DTYPE: DataType;
    const SIZE: usize;
    fn put(self, out: &mut [u8]);
}

macro_rules! element {
    ($t:ty, $d:expr) => {
        impl Element for $t {
            const DTYPE: DataType = $d;
            const SIZE: usize = std::mem::size_of::<$t>();
            #[inline]
            fn put(self, out: &mut [u8]) {
                out.copy_from_slice(&self.to_le_bytes());
            }
        }
    };
}
element!(f32, DataType::Float32);
element!(f64, DataType::Float64);
element!(u8, DataType::Uint8);
element!(u64, DataType::Uint64);

impl Element for bool {
    const DTYPE: DataType = DataType::Bool;
    const SIZE: usize = 1;
    #[inline]
    fn put(self, out: &mut [u8]) {
        out[0] = self as u8;
    }
}

/// Elements encoded into `out`, one after another (as many as fit or come).
pub fn put_elements<T: Element>(out: &mut [u8], values: impl Iterator<Item = T>) {
    for (chunk, v) in out.chunks_exact_mut(T::SIZE).zip(values) {
        v.put(chunk);
    }
}

/// Little-endian float32 bytes decoded into `out` (cleared first).
pub fn f32s_into(bytes: &[u8], out: &mut Vec<f32>) {
    out.clear();
    out.extend(
        bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
    );
}

/// A tensor of `shape` from its elements.
pub fn tensor<T: Element>(
    shape: Vec<u32>,
    values: impl ExactSizeIterator<Item = T>,
) -> proto::Tensor {
    let mut data = vec![0u8; values.len() * T::SIZE];
    put_elements(&mut data, values);
    proto::Tensor {
        dtype: T::DTYPE as i32,
        shape,
        data,
    }
}

/// Decodes a float32 tensor that must have exactly `shape`, naming `field` in the error.
pub fn decode_f32(
    t: Option<&proto::Tensor>,
    field: &str,
    shape: &[u32],
) -> Result<Vec<f32>, ServiceError> {
    let mut out = Vec::new();
    decode_f32_into(t, field, shape, &mut out)?;
    Ok(out)
}

/// [`decode_f32`] into `out` (cleared first; a buffer kept between steps allocates nothing).
pub fn decode_f32_into(
    t: Option<&proto::Tensor>,
    field: &str,
    shape: &[u32],
    out: &mut Vec<f32>,
) -> Result<(), ServiceError> {
    let t = t.ok_or_else(|| ServiceError::invalid(field, "missing"))?;
    if t.dtype != DataType::Float32 as i32 {
        let got = DataType::try_from(t.dtype)
            .map(|d| d.as_str_name().to_string())
            .unwrap_or_else(|_| t.dtype.to_string());
        return Err(ServiceError::invalid(
            field,
            format!("dtype must be DATA_TYPE_FLOAT32, got {got}"),
        ));
    }
    if t.shape != shape {
        return Err(ServiceError::invalid(
            field,
            format!("shape must be {shape:?}, got {:?}", t.shape),
        ));
    }
    let n: usize = shape.iter().map(|&d| d as usize).product();
    if t.data.len() != n * 4 {
        return Err(ServiceError::invalid(
            field,
            format!(
                "shape {shape:?} needs {} bytes of float32, got {}",
                n * 4,
                t.data.len()
            ),
        ));
    }
    f32s_into(&t.data, out);
    Ok(())
}

fn field(f: &FieldSpec, dtype: DataType) -> proto::Field {
    proto::Field {
        name: f.name.to_string(),
        unit: f.unit.into(),
        low: f.low,
        high: f.high,
        doc: f.doc.into(),
        dtype: dtype as i32,
    }
}

fn space(s: &Space) -> proto::Space {
    let kind = match s {
        Space::Box {
            shape,
            low,
            high,
            fields,
        } => proto::space::Kind::Box(proto::BoxSpace {
            shape: shape.iter().map(|&d| d as u32).collect(),
            low: low.clone(),
            high: high.clone(),
            dtype: DataType::Float32 as i32,
            fields: fields.iter().map(|f| field(f, DataType::Float32)).collect(),
        }),
        Space::Discrete { n, names } => proto::space::Kind::Discrete(proto::DiscreteSpace {
            n: *n,
            names: names.iter().map(|s| s.to_string()).collect(),
        }),
    };
    proto::Space { kind: Some(kind) }
}

/// The element shape of one env in a space (`[]` for Discrete).
pub fn element_shape(s: &Space) -> Vec<u32> {
    match s {
        Space::Box { shape, .. } => shape.iter().map(|&d| d as u32).collect(),
        Space::Discrete { .. } => Vec::new(),
    }
}

pub fn spec(s: &EnvSpec) -> proto::Spec {
    proto::Spec {
        task: s.task.into(),
        version: s.version,
        observation: Some(space(&s.observation)),
        action: Some(space(&s.action)),
        decision_period_s: s.decision_period_s,
        max_episode_steps: s.max_episode_steps,
        info_fields: s
            .info_fields
            .iter()
            .map(|f| field(f, info_dtype(&f.name)))
            .collect(),
    }
}

/// Wire dtype of each info field: flags as BOOL, the layer as UINT8, quantities as FLOAT64.
pub(crate) fn info_dtype(name: &str) -> DataType {
    match name {
        "layer" => DataType::Uint8,
        "breakthrough_onset"
        | "breakthrough_complete"
        | "injury"
        | "necrosis"
        | "success"
        | "false_alarm" => DataType::Bool,
        _ => DataType::Float64,
    }
}

/// One info column as a [num_envs] tensor. Every name of `StepInfo::fields()` is handled
/// (a test walks them all).
pub(crate) fn info_column(name: &str, info: &[StepInfo]) -> proto::Tensor {
    let mut data = vec![0u8; info.len() * info_size(name)];
    put_info_column(name, info, &mut data);
    proto::Tensor {
        dtype: info_dtype(name) as i32,
        shape: vec![info.len() as u32],
        data,
    }
}

/// Bytes of one element of an info field on the wire.
pub(crate) fn info_size(name: &str) -> usize {
    match info_dtype(name) {
        DataType::Float64 | DataType::Uint64 => 8,
        DataType::Float32 => 4,
        _ => 1,
    }
}

/// One info column's bytes into `out` (`info.len()` × [`info_size`]), as [`info_column`]
/// encodes them: what the shared-memory plane writes without a tensor in between.
pub(crate) fn put_info_column(name: &str, info: &[StepInfo], out: &mut [u8]) {
    let flag = |f: fn(&StepInfo) -> bool, out: &mut [u8]| put_elements(out, info.iter().map(f));
    let value = |f: fn(&StepInfo) -> f64, out: &mut [u8]| put_elements(out, info.iter().map(f));
    match name {
        "layer" => put_elements(out, info.iter().map(|i| i.layer)),
        "breakthrough_onset" => flag(|i| i.breakthrough_onset, out),
        "breakthrough_complete" => flag(|i| i.breakthrough_complete, out),
        "injury" => flag(|i| i.injury, out),
        "necrosis" => flag(|i| i.necrosis, out),
        "success" => flag(|i| i.success, out),
        "false_alarm" => flag(|i| i.false_alarm, out),
        "overshoot_m" => value(|i| i.overshoot_m, out),
        "depth_m" => value(|i| i.depth_m, out),
        "thrust_n" => value(|i| i.thrust_n, out),
        "torque_nm" => value(|i| i.torque_nm, out),
        "temperature_c" => value(|i| i.temperature_c, out),
        "cem43_min" => value(|i| i.cem43_min, out),
        "time_s" => value(|i| i.time_s, out),
        "exit_depth_m" => value(|i| i.exit_depth_m, out),
        "onset_time_s" => value(|i| i.onset_time_s, out),
        "alarm_time_s" => value(|i| i.alarm_time_s, out),
        other => unreachable!("info field {other} has no wire encoding"),
    }
}

pub fn info(spec: &EnvSpec, info: &[StepInfo]) -> HashMap<String, proto::Tensor> {
    spec.info_fields
        .iter()
        .map(|f| (f.name.to_string(), info_column(&f.name, info)))
        .collect()
}

/// The records of a RunEpisodes call, one row per episode.
pub fn run_episodes_response(
    spec: &EnvSpec,
    records: &[EpisodeRecord],
    env_steps: u64,
) -> proto::RunEpisodesResponse {
    let shape = vec![records.len() as u32];
    let col = |f: fn(&EpisodeRecord) -> f64| Some(tensor(shape.clone(), records.iter().map(f)));
    let infos: Vec<StepInfo> = records.iter().map(|r| r.info).collect();
    proto::RunEpisodesResponse {
        seed: Some(tensor(shape.clone(), records.iter().map(|r| r.seed))),
        episode_return: col(|r| r.episode_return),
        length: Some(tensor(shape.clone(), records.iter().map(|r| r.length))),
        terminated: Some(tensor(shape.clone(), records.iter().map(|r| r.terminated))),
        truncated: Some(tensor(shape.clone(), records.iter().map(|r| r.truncated))),
        info: info(spec, &infos),
        peak_thrust_n: col(|r| r.peak_thrust_n),
        peak_temperature_c: col(|r| r.peak_temperature_c),
        time_to_breakthrough_s: col(|r| r.time_to_breakthrough_s),
        env_steps,
    }
}

fn obs_shape(spec: &EnvSpec, n: usize) -> Vec<u32> {
    std::iter::once(n as u32)
        .chain(element_shape(&spec.observation))
        .collect()
}

pub fn reset_response(spec: &EnvSpec, v: &BatchView<'_>) -> proto::ResetResponse {
    let n = v.reward.len();
    proto::ResetResponse {
        obs: Some(tensor(obs_shape(spec, n), v.obs.iter().copied())),
        info: info(spec, v.info),
        episode: Some(tensor(vec![n as u32], v.episode.iter().copied())),
    }
}

pub fn step_response(spec: &EnvSpec, v: &BatchView<'_>, same_step: bool) -> proto::StepResponse {
    let n = v.reward.len();
    let shape1 = vec![n as u32];
    proto::StepResponse {
        obs: Some(tensor(obs_shape(spec, n), v.obs.iter().copied())),
        reward: Some(tensor(shape1.clone(), v.reward.iter().copied())),
        terminated: Some(tensor(shape1.clone(), v.terminated.iter().copied())),
        truncated: Some(tensor(shape1.clone(), v.truncated.iter().copied())),
        final_obs: same_step.then(|| tensor(obs_shape(spec, n), v.final_obs.iter().copied())),
        final_mask: same_step.then(|| tensor(shape1.clone(), v.final_mask.iter().copied())),
        info: info(spec, v.info),
        episode: Some(tensor(shape1, v.episode.iter().copied())),
    }
}

pub fn autoreset_mode(raw: i32) -> Result<AutoresetMode, ServiceError> {
    use proto::AutoresetMode as P;
    match P::try_from(raw) {
        Ok(P::Unspecified | P::NextStep) => Ok(AutoresetMode::NextStep),
        Ok(P::SameStep) => Ok(AutoresetMode::SameStep),
        Ok(P::Disabled) => Ok(AutoresetMode::Disabled),
        Err(_) => Err(ServiceError::invalid(
            "autoreset_mode",
            format!("unknown value {raw}"),
        )),
    }
}

pub fn check_protocol(v: u32) -> Result<(), ServiceError> {
    match v {
        0 => Err(ServiceError::invalid("protocol_version", format!("required; this server speaks {}", proto::PROTOCOL_VERSION))),
        v if v < proto::PROTOCOL_VERSION => Err(ServiceError::FailedPrecondition(format!(
            "the client speaks protocol {v} and this server speaks {}: upgrade the client (the osteodrill Python package)",
            proto::PROTOCOL_VERSION
        ))),
        v if v > proto::PROTOCOL_VERSION => Err(ServiceError::FailedPrecondition(format!(
            "the client speaks protocol {v} and this server speaks {}: upgrade osteodrill-server",
            proto::PROTOCOL_VERSION
        ))),
        _ => Ok(()),
    }
}

pub fn mode_name(mode: AutoresetMode) -> &'static str {
    match mode {
        AutoresetMode::NextStep => "next_step",
        AutoresetMode::SameStep => "same_step",
        AutoresetMode::Disabled => "disabled",
    }
}

pub fn mode_from_name(name: &str) -> Result<AutoresetMode, ServiceError> {
    [
        AutoresetMode::NextStep,
        AutoresetMode::SameStep,
        AutoresetMode::Disabled,
    ]
    .into_iter()
    .find(|m| mode_name(*m) == name)
    .ok_or_else(|| ServiceError::invalid("state", "an unknown autoreset mode"))
}

/// Env indices as a request names them (empty: all, in order), each in range and named
/// once, or `env_ids` and what is wrong.
pub fn env_ids(ids: &[u32], num_envs: usize) -> Result<Vec<usize>, ServiceError> {
    if ids.is_empty() {
        return Ok((0..num_envs).collect());
    }
    let mut seen = vec![false; num_envs];
    ids.iter()
        .map(|&i| {
            let i = i as usize;
            if i >= num_envs {
                Err(ServiceError::invalid(
                    "env_ids",
                    format!("{i} is out of range for {num_envs} envs"),
                ))
            } else if std::mem::replace(&mut seen[i], true) {
                Err(ServiceError::invalid(
                    "env_ids",
                    format!("{i} is named twice"),
                ))
            } else {
                Ok(i)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_info_field_has_an_encoding_of_its_dtype() {
        let rows = [StepInfo {
            layer: 4,
            injury: true,
            depth_m: 0.012,
            ..StepInfo::default()
        }; 3];
        for f in StepInfo::fields() {
            let t = info_column(&f.name, &rows);
            let dtype = info_dtype(&f.name);
            assert_eq!(t.dtype, dtype as i32, "{}", f.name);
            let size = match dtype {
                DataType::Float64 | DataType::Uint64 => 8,
                DataType::Float32 => 4,
                _ => 1,
            };
            assert_eq!(t.data.len(), 3 * size, "{}", f.name);
        }
        let depth = info_column("depth_m", &rows);
        assert_eq!(
            f64::from_le_bytes(depth.data[8..16].try_into().unwrap()),
            0.012
        );
        assert_eq!(info_column("injury", &rows).data, vec![1, 1, 1]);
        assert_eq!(info_column("layer", &rows).data, vec![4, 4, 4]);
    }

    #[test]
    fn tensors_round_trip_and_bad_ones_name_the_field() {
        let t = tensor(vec![2, 2], [1.5f32, -2.0, 0.0, f32::MAX].into_iter());
        assert_eq!(
            decode_f32(Some(&t), "actions", &[2, 2]).unwrap(),
            vec![1.5, -2.0, 0.0, f32::MAX]
        );
        let err = decode_f32(Some(&t), "actions", &[4, 2])
            .unwrap_err()
            .to_string();
        assert!(err.contains("actions") && err.contains("shape"), "{err}");
        let wrong = tensor(vec![2, 2], [1.0f64; 4].into_iter());
        assert!(decode_f32(Some(&wrong), "actions", &[2, 2])
            .unwrap_err()
            .to_string()
            .contains("DATA_TYPE_FLOAT32"));
        let short = proto::Tensor {
            dtype: DataType::Float32 as i32,
            shape: vec![2, 2],
            data: vec![0; 15],
        };
        assert!(decode_f32(Some(&short), "actions", &[2, 2])
            .unwrap_err()
            .to_string()
            .contains("16 bytes"));
        assert!(decode_f32(None, "actions", &[1])
            .unwrap_err()
            .to_string()
            .contains("missing"));
    }
}
