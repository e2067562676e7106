//! Every error the service can return, and its one mapping to `tonic::Status`.

use osteodrill_sim::{ConfigError, SimError};
use tonic::Code;
use tonic_types::{ErrorDetails, StatusExt};

/// A request the service refuses, or an internal failure.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A field of the request is wrong; `field` names it (a request field such as
    /// `actions`, or a configuration key such as `slave.current_limit_a`).
    #[error("{field}: {reason}")]
    InvalidArgument { field: String, reason: String },
    #[error("session {0:?} not found (closed, reaped after its lease, or never created)")]
    SessionNotFound(String),
    /// A server limit would be exceeded; `limit` names it.
    #[error("{limit}: {reason}")]
    ResourceExhausted { limit: &'static str, reason: String },
    /// The request is well formed but the session is not in a state to serve it.
    #[error("{0}")]
    FailedPrecondition(String),
    #[error("internal error: {0}")]
    Internal(String),
}

impl ServiceError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ServiceError::InvalidArgument { field: field.into(), reason: reason.into() }
    }
}

impl From<ConfigError> for ServiceError {
    fn from(e: ConfigError) -> Self {
        let field = match &e {
            ConfigError::OutOfRange { field, .. } | ConfigError::Invalid { field, .. } => field.clone(),
            ConfigError::Parse(_) => "config_toml".to_string(),
        };
        ServiceError::invalid(field, e.to_string())
    }
}

impl From<SimError> for ServiceError {
    fn from(e: SimError) -> Self {
        match e {
            SimError::Config(c) => c.into(),
            SimError::NoEnvs => ServiceError::invalid("num_envs", "must be at least 1"),
            SimError::Shape { field, .. } => ServiceError::invalid(field, e.to_string()),
            SimError::NonFiniteAction { .. } | SimError::InvalidDiscreteAction { .. } => ServiceError::invalid("actions", e.to_string()),
            SimError::UnknownTask(_) => ServiceError::invalid("task", e.to_string()),
            SimError::NotReset { .. } | SimError::EpisodeEnded { .. } => ServiceError::FailedPrecondition(e.to_string()),
        }
    }
}

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> Self {
        let message = e.to_string();
        match &e {
            ServiceError::InvalidArgument { field, reason } => {
                tonic::Status::with_error_details(Code::InvalidArgument, message, ErrorDetails::with_bad_request_violation(field.clone(), reason.clone()))
            }
            ServiceError::SessionNotFound(id) => {
                tonic::Status::with_error_details(Code::NotFound, message, ErrorDetails::with_resource_info("session", id.clone(), "", "closed, reaped or never created"))
            }
            ServiceError::ResourceExhausted { limit, reason } => {
                tonic::Status::with_error_details(Code::ResourceExhausted, message, ErrorDetails::with_quota_failure_violation(*limit, reason.clone()))
            }
            ServiceError::FailedPrecondition(reason) => {
                tonic::Status::with_error_details(Code::FailedPrecondition, message, ErrorDetails::with_precondition_failure_violation("STATE", "session", reason.clone()))
            }
            ServiceError::Internal(_) => tonic::Status::internal(message),
        }
    }
}
