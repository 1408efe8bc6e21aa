use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything the library can fail with. [`Error::is_user_error`] separates
/// bad settings (the caller can fix them) from failures of the machine.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A setting out of its range; the message names it.
    #[error("{0}")]
    Config(String),

    #[error("{}: {what}", path.display())]
    Io {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: std::io::Error,
    },

    #[error("{}: cannot write the archive", path.display())]
    Npz {
        path: PathBuf,
        #[source]
        source: ndarray_npy::WriteNpzError,
    },

    /// The sampler kept drawing episodes that collide or end at once; only
    /// settings far from the defaults get here.
    #[error(
        "gave up after {attempts} draws without a collision-free episode of at least {min_steps} steps"
    )]
    NoEpisode { attempts: usize, min_steps: usize },
}

impl Error {
    pub fn config(message: impl Into<String>) -> Self {
        Error::Config(message.into())
    }

    pub fn io(path: impl Into<PathBuf>, what: &'static str, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            what,
            source,
        }
    }

    pub fn is_user_error(&self) -> bool {
        matches!(self, Error::Config(_) | Error::NoEpisode { .. })
    }
}
