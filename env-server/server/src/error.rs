//! Every error the service can return, and its one mapping to `tonic::Status`.

use osteodrill_sim::{ConfigError, SimError};
use tonic::Code;
use tonic_types::{ErrorDetails, StatusExt};

use crate::wire_status::truncate;

/// A request the service refuses, or an internal failure.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A field of the request is wrong; `field` names it (a request field such as
    /// `actions`, or a configuration key such as `slave.current_limit_a`).
    #[error("{field}: {reason}")]
    InvalidArgument { field: String, reason: String },
    /// Not open, or not this client's: another token's session is as unknown as a closed one,
    /// so that ids cannot be probed. The id is quoted cut to a few characters.
    #[error("session {0:?} not found (closed, reaped after its lease, never created, or another client's)")]
    SessionNotFound(String),
    /// A server limit would be exceeded; `limit` names it.
    #[error("{limit}: {reason}")]
    ResourceExhausted { limit: &'static str, reason: String },
    /// The request is well formed but the session is not in a state to serve it.
    #[error("{0}")]
    FailedPrecondition(String),
    /// The call's deadline passed before the work was done.
    #[error("{0}")]
    DeadlineExceeded(String),
    /// The client went away before the work was done.
    #[error("{0}")]
    Cancelled(String),
    /// The server is stopping and could not finish the work (its shutdown grace passed).
    #[error("{0}")]
    Unavailable(String),
    #[error("internal error: {0}")]
    Internal(String),
}

impl ServiceError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ServiceError::InvalidArgument {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl From<ConfigError> for ServiceError {
    /// The field and what is wrong with it, apart: `InvalidArgument` shows them as
    /// `field: reason`, so the reason must not name the field again (`e.to_string()` does).
    fn from(e: ConfigError) -> Self {
        ServiceError::invalid(e.field(), e.reason())
    }
}

impl From<SimError> for ServiceError {
    fn from(e: SimError) -> Self {
        match e {
            SimError::Config(c) => c.into(),
            SimError::NoEnvs => ServiceError::invalid("num_envs", "must be at least 1"),
            SimError::Shape {
                field,
                expected,
                got,
            } => ServiceError::invalid(field, format!("expected {expected} values, got {got}")),
            SimError::NonFiniteAction { .. } | SimError::InvalidDiscreteAction { .. } => {
                ServiceError::invalid("actions", e.to_string())
            }
            SimError::UnknownTask(_) | SimError::TaskVersion { .. } => {
                ServiceError::invalid("task", e.to_string())
            }
            SimError::EnvIndex { index, num_envs } => ServiceError::invalid(
                "env_ids",
                format!("{index} is out of range for {num_envs} envs"),
            ),
            SimError::EnvNamedTwice { index } => {
                ServiceError::invalid("env_ids", format!("{index} is named twice"))
            }
            SimError::State(reason) => ServiceError::invalid("state", reason),
            SimError::Actor(reason) => ServiceError::invalid("actor", reason),
            SimError::NotReset { .. } | SimError::EpisodeEnded { .. } => {
                ServiceError::FailedPrecondition(e.to_string())
            }
        }
    }
}

/// Longest status message, bytes, and longest string in its details: whatever a request
/// carried (a 1 MB session id, a 3 MB TOML value, a 500 000-dimension shape) comes back cut.
pub const MAX_MESSAGE_BYTES: usize = 1024;
pub const MAX_DETAIL_BYTES: usize = 256;
/// How much of a session id an error (or the log) quotes: enough to tell two apart.
pub const ID_PREFIX: usize = 8;

/// A session id as errors and logs quote it: its first characters.
pub fn short_id(id: &str) -> String {
    truncate(id, ID_PREFIX + '…'.len_utf8())
}

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> Self {
        let message = truncate(&e.to_string(), MAX_MESSAGE_BYTES);
        let cut = |s: &str| truncate(s, MAX_DETAIL_BYTES);
        match &e {
            ServiceError::InvalidArgument { field, reason } => tonic::Status::with_error_details(
                Code::InvalidArgument,
                message,
                ErrorDetails::with_bad_request_violation(cut(field), cut(reason)),
            ),
            ServiceError::SessionNotFound(id) => tonic::Status::with_error_details(
                Code::NotFound,
                message,
                ErrorDetails::with_resource_info(
                    "session",
                    cut(id),
                    "",
                    "closed, reaped, never created or another client's",
                ),
            ),
            ServiceError::ResourceExhausted { limit, reason } => tonic::Status::with_error_details(
                Code::ResourceExhausted,
                message,
                ErrorDetails::with_quota_failure_violation(*limit, cut(reason)),
            ),
            ServiceError::FailedPrecondition(reason) => tonic::Status::with_error_details(
                Code::FailedPrecondition,
                message,
                ErrorDetails::with_precondition_failure_violation("STATE", "session", cut(reason)),
            ),
            ServiceError::DeadlineExceeded(_) => tonic::Status::deadline_exceeded(message),
            ServiceError::Cancelled(_) => tonic::Status::cancelled(message),
            ServiceError::Unavailable(_) => tonic::Status::unavailable(message),
            ServiceError::Internal(_) => tonic::Status::internal(message),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use osteodrill_sim::ModelConfig;

    /// A configuration refused as a status: its message and its bad-request detail name the
    /// field exactly once, the message as `field: reason` (the Python client reads the field
    /// from before the first colon).
    #[test]
    fn a_config_error_names_its_field_once() {
        for (doc, field) in [
            (
                "[timing]\nhaptic_period_s = 0.00105\n",
                "timing.haptic_period_s",
            ),
            ("[slave]\ncurrent_limit_a = -1.0\n", "slave.current_limit_a"),
            ("[bone]\nsite = 3\n", "bone.site"),
        ] {
            let e = ServiceError::from(ModelConfig::from_toml(doc).unwrap_err());
            let shown = e.to_string();
            let status = tonic::Status::from(e);
            for msg in [shown.as_str(), status.message()] {
                assert_eq!(msg.matches(field).count(), 1, "{msg}");
                assert!(msg.starts_with(&format!("{field}: ")), "{msg}");
            }
            let bad = status.get_details_bad_request().unwrap();
            let [v] = &bad.field_violations[..] else {
                panic!("{bad:?}")
            };
            assert_eq!(v.field, field);
            assert!(!v.description.contains(field), "{v:?}");
        }
    }

    #[test]
    fn a_shape_error_names_its_field_once() {
        let e = ServiceError::from(SimError::Shape {
            field: "actions",
            expected: 4,
            got: 3,
        });
        assert_eq!(e.to_string(), "actions: expected 4 values, got 3");
    }
}
