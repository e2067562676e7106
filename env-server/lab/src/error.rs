//! The lab's errors: each names the file or the step that failed, in one line.

use std::path::{Path, PathBuf};

/// Why a report, a plot or a calibration could not be written.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// Reading or writing a file (or creating a directory) failed.
    #[error("{what} {}: {source}", path.display())]
    Io {
        /// What was being done: "reading", "writing", "creating".
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    /// A file was read but its contents were refused (e.g. a measurements table).
    #[error("in {}: {source}", path.display())]
    Config {
        path: PathBuf,
        source: osteodrill_sim::ConfigError,
    },
    /// A file is larger than the lab reads.
    #[error("{} is larger than the {max} bytes it may hold", path.display())]
    TooLarge { path: PathBuf, max: u64 },
    /// A CSV row could not be written.
    #[error("writing {}: {source}", path.display())]
    Csv { path: PathBuf, source: csv::Error },
    /// A value given to the lab is outside its range.
    #[error("{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    /// plotters could not draw a figure (no font, a backend error).
    #[error("plotting: {0}")]
    Plot(String),
    /// The optimiser stopped with an error.
    #[error("the fit failed: {0}")]
    Fit(String),
}

impl LabError {
    /// The error of an I/O operation `what` on `path`.
    pub fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.to_path_buf();
        move |source| Self::Io { what, path, source }
    }
}

/// The lab's results.
pub type Result<T, E = LabError> = std::result::Result<T, E>;

impl<E: std::error::Error + Send + Sync> From<plotters::drawing::DrawingAreaErrorKind<E>>
    for LabError
{
    fn from(e: plotters::drawing::DrawingAreaErrorKind<E>) -> Self {
        Self::Plot(e.to_string())
    }
}
