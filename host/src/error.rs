use std::path::PathBuf;

use oodtool_sdk::{ErrorKind, PluginError};

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything the host library can fail with. [`Error::is_user_error`]
/// separates problems with what the user gave us (exit code 2) from
/// internal failures (exit code 1).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An input file that cannot be used; the message names the problem.
    #[error("{}: {problem}", path.display())]
    Input { path: PathBuf, problem: String },

    /// A bad argument or combination of arguments.
    #[error("{0}")]
    Usage(String),

    #[error("plugin `{plugin}`: {source}")]
    Plugin {
        plugin: String,
        #[source]
        source: PluginError,
    },

    #[error("no usable plugin named `{name}`{hint}")]
    PluginNotFound { name: String, hint: String },

    #[error("{}: {what}: {source}", path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },

    #[error("{0}")]
    Internal(String),

    /// A filter was asked for an alpha its detector was not calibrated at.
    #[error("alpha {alpha} is not calibrated: this detector is calibrated at {}; calibrate it at alpha {alpha} to add it", list(calibrated))]
    AlphaNotCalibrated { alpha: f64, calibrated: Vec<f64> },

    /// ONNX Runtime is missing, of the wrong version, or failed to start.
    #[error("{0}")]
    Runtime(String),
}

impl Error {
    pub fn input(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        Error::Input {
            path: path.into(),
            problem: problem.into(),
        }
    }

    pub fn io(path: impl Into<PathBuf>, what: &'static str, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            what,
            source,
        }
    }

    pub fn plugin(plugin: &str, source: PluginError) -> Self {
        Error::Plugin {
            plugin: plugin.to_owned(),
            source,
        }
    }

    pub fn is_user_error(&self) -> bool {
        match self {
            Error::Input { .. }
            | Error::Usage(_)
            | Error::PluginNotFound { .. }
            | Error::AlphaNotCalibrated { .. } => true,
            Error::Plugin { source, .. } => {
                matches!(source.kind, ErrorKind::Config | ErrorKind::Data)
            }
            // A path the user chose that cannot be written there (no such
            // folder, read-only, a file where a folder should be) is bad
            // input; a full disk or a failing device is not.
            Error::Io { source, .. } => {
                use std::io::ErrorKind as K;
                matches!(
                    source.kind(),
                    K::NotFound
                        | K::PermissionDenied
                        | K::ReadOnlyFilesystem
                        | K::NotADirectory
                        | K::IsADirectory
                        | K::AlreadyExists
                        | K::InvalidFilename
                        | K::InvalidInput
                )
            }
            Error::Internal(_) | Error::Runtime(_) => false,
        }
    }

    /// 2 for bad usage or input, 1 for an internal failure.
    pub fn exit_code(&self) -> u8 {
        if self.is_user_error() {
            2
        } else {
            1
        }
    }
}

fn list(alphas: &[f64]) -> String {
    let parts: Vec<String> = alphas.iter().map(f64::to_string).collect();
    parts.join(", ")
}
