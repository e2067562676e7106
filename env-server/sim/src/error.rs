//! Error types of the simulation library.

use thiserror::Error;

/// A configuration that cannot be simulated. Every variant names the field (as a dotted TOML
/// path, e.g. `slave.current_limit_a`) so that a user can find it in their config file.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// A number outside the range the model is valid for.
    #[error("{field} = {value} is out of range [{min}, {max}]")]
    OutOfRange {
        field: String,
        value: f64,
        min: f64,
        max: f64,
    },
    /// A value that is in range by itself but inconsistent with another one.
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    /// The TOML document could not be read (syntax, unknown key, wrong type, missing value):
    /// `field` is the dotted key at the error (`config_toml` when none can be named), and the
    /// message quotes the line.
    #[error("{field}: {message}")]
    Parse { field: String, message: String },
}

impl ConfigError {
    /// The dotted TOML path of the field the error is about (`slave.current_limit_a`).
    pub fn field(&self) -> &str {
        match self {
            ConfigError::OutOfRange { field, .. }
            | ConfigError::Invalid { field, .. }
            | ConfigError::Parse { field, .. } => field,
        }
    }

    /// What is wrong with the field, without naming it: for a caller that shows the field
    /// separately (the server's `field: reason` statuses), so that the field is named once.
    /// The `Display` form is the field followed by this.
    pub fn reason(&self) -> String {
        match self {
            ConfigError::OutOfRange {
                value, min, max, ..
            } => format!("{value} is out of range [{min}, {max}]"),
            ConfigError::Invalid { reason, .. } => reason.clone(),
            ConfigError::Parse { message, .. } => message.clone(),
        }
    }
}

/// A request to the batch engine that cannot be carried out. Nothing has been changed when
/// one of these is returned: the engine validates the whole request before it steps anything.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    #[error("invalid configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("num_envs must be at least 1")]
    NoEnvs,
    #[error("env_ids: {index} is out of range for {num_envs} envs")]
    EnvIndex { index: usize, num_envs: usize },
    /// An env index given twice where each env may be named once (a snapshot's, a restore's).
    #[error("env_ids: {index} is named twice")]
    EnvNamedTwice { index: usize },
    /// A snapshot's state that cannot be loaded (the reason, without the field: `state`).
    #[error("state: {0}")]
    State(String),
    #[error("{field}: expected {expected} values, got {got}")]
    Shape {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("actions[{env}][{index}] = {value} is not finite")]
    NonFiniteAction {
        env: usize,
        index: usize,
        value: f32,
    },
    #[error(
        "actions[{env}] = {value} is not a valid discrete action (expected an integer in 0..{n})"
    )]
    InvalidDiscreteAction { env: usize, value: f32, n: u32 },
    #[error("env {env} is stepped before its first reset")]
    NotReset { env: usize },
    #[error("env {env} ended its episode and autoreset is disabled: reset it (reset mask) before stepping it again")]
    EpisodeEnded { env: usize },
    /// A built-in actor that cannot drive the episodes asked for (the reason; the field is
    /// the request's `actor`).
    #[error("actor: {0}")]
    Actor(String),
    #[error("unknown task {0:?} (known: FeedControl, Breakthrough, each as `NAME` for its newest version or `NAME-vN`)")]
    UnknownTask(String),
    /// A version of a known task that this server cannot run: unknown, or retired.
    #[error("{task}-v{version} {}; runnable: {runnable}", match retired { Some(why) => format!("is retired: {why}"), None => "does not exist".to_string() })]
    TaskVersion {
        task: &'static str,
        version: u32,
        /// Why it was retired (the version history's reason); `None` for a version never made.
        retired: Option<&'static str>,
        /// The runnable versions, `FeedControl-v2, FeedControl-v3`.
        runnable: String,
    },
}

/// `s` cut to at most `max` bytes at a character boundary, with "…" when cut: what an error
/// quotes of a value it was given (a task name may be megabytes long). The server cuts its
/// statuses with it too.
pub fn cut(s: &str, max: usize) -> String {
    if s.len() <= max {
        return s.to_string();
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &s[..end])
}
