use std::path::{Path, PathBuf};

pub type Result<T, E = ReportError> = std::result::Result<T, E>;

/// What making the report can fail with. [`ReportError::is_user_error`]
/// separates bad input (a missing or malformed bundle, data file or run
/// JSON: exit code 2) from failures of the machine.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// An input file or folder that cannot be used; the message names it.
    #[error("{}: {problem}", path.display())]
    Input { path: PathBuf, problem: String },

    /// A setting out of its range.
    #[error("{0}")]
    Config(String),

    /// The host library refused or failed on a bundle.
    #[error("bundle `{label}` ({}): {source}", dir.display())]
    Bundle {
        label: String,
        dir: PathBuf,
        #[source]
        source: oodtool::Error,
    },

    #[error("{}: {what}", path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },

    /// Drawing or encoding a plot failed.
    #[error("{}: cannot draw the plot: {message}", path.display())]
    Plot { path: PathBuf, message: String },
}

impl ReportError {
    pub fn input(path: impl AsRef<Path>, problem: impl Into<String>) -> Self {
        ReportError::Input {
            path: path.as_ref().to_owned(),
            problem: problem.into(),
        }
    }

    pub fn io(path: impl AsRef<Path>, what: &'static str, source: std::io::Error) -> Self {
        ReportError::Io {
            path: path.as_ref().to_owned(),
            what,
            source,
        }
    }

    pub fn is_user_error(&self) -> bool {
        match self {
            ReportError::Input { .. } | ReportError::Config(_) => true,
            ReportError::Bundle { source, .. } => source.is_user_error(),
            ReportError::Io { .. } | ReportError::Plot { .. } => false,
        }
    }
}
