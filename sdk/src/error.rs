use std::fmt;

/// What went wrong inside a plugin, as the host sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// The configuration was rejected (unknown key, bad value).
    Config,
    /// The data handed to the plugin was unusable (shape, size, values).
    Data,
    /// Fitting failed.
    Fit,
    /// Scoring failed.
    Score,
    /// Saved state could not be produced or restored.
    State,
    /// The plugin panicked; the panic was caught at the ABI boundary.
    Panic,
    /// The host asked the plugin to stop.
    Cancelled,
    /// Anything else.
    Other,
}

impl ErrorKind {
    pub(crate) fn code(self) -> u8 {
        match self {
            ErrorKind::Config => 1,
            ErrorKind::Data => 2,
            ErrorKind::Fit => 3,
            ErrorKind::Score => 4,
            ErrorKind::State => 5,
            ErrorKind::Panic => 6,
            ErrorKind::Cancelled => 7,
            ErrorKind::Other => 0,
        }
    }

    /// Codes from a newer SDK that this one does not know map to `Other`,
    /// so an old host never misreads an error from a new plugin.
    pub(crate) fn from_code(code: u8) -> Self {
        match code {
            1 => ErrorKind::Config,
            2 => ErrorKind::Data,
            3 => ErrorKind::Fit,
            4 => ErrorKind::Score,
            5 => ErrorKind::State,
            6 => ErrorKind::Panic,
            7 => ErrorKind::Cancelled,
            _ => ErrorKind::Other,
        }
    }

    fn label(self) -> &'static str {
        match self {
            ErrorKind::Config => "invalid config",
            ErrorKind::Data => "invalid data",
            ErrorKind::Fit => "fit failed",
            ErrorKind::Score => "scoring failed",
            ErrorKind::State => "state error",
            ErrorKind::Panic => "plugin panicked",
            ErrorKind::Cancelled => "cancelled",
            ErrorKind::Other => "plugin error",
        }
    }
}

/// An error raised by a plugin; it crosses the ABI as a value.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PluginError {
    pub kind: ErrorKind,
    pub message: String,
}

impl PluginError {
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        PluginError {
            kind,
            message: message.into(),
        }
    }

    /// A rejected config value; the message names the key.
    pub fn config(key: &str, problem: impl fmt::Display) -> Self {
        Self::new(ErrorKind::Config, format!("`{key}`: {problem}"))
    }

    pub fn data(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Data, message)
    }

    pub fn fit(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Fit, message)
    }

    pub fn score(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Score, message)
    }

    pub fn state(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::State, message)
    }
}

impl fmt::Display for PluginError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.kind.label(), self.message)
    }
}

impl std::error::Error for PluginError {}
