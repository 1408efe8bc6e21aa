use oodtool_sdk::{ConfigKey, PluginError};
use serde::{Deserialize, Serialize};

/// The most OpenMP threads a search may ask for.
pub const MAX_THREADS: usize = oodtool_sdk::limits::MAX_THREADS;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IndexKind {
    /// Exact search.
    Flat,
    /// Inverted file: approximate, for large reference sets.
    Ivf,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KnnConfig {
    pub k: usize,
    pub index: IndexKind,
    /// IVF cells; 0 picks about 4 sqrt(n).
    pub nlist: usize,
    pub nprobe: usize,
    /// Query i is reference transition i (scoring the training set itself):
    /// leave it out of its own neighbours.
    pub exclude_self: bool,
    /// Threads FAISS searches with, set before each search: OpenMP's (for
    /// the calling thread) and OpenBLAS's (process-wide); 0 leaves their
    /// defaults (one per core).
    pub threads: usize,
}

impl Default for KnnConfig {
    fn default() -> Self {
        KnnConfig {
            k: 20,
            index: IndexKind::Flat,
            nlist: 0,
            nprobe: 16,
            exclude_self: false,
            threads: 0,
        }
    }
}

impl KnnConfig {
    pub fn validate(&self) -> Result<(), PluginError> {
        if self.k == 0 {
            return Err(PluginError::config("k", "must be at least 1"));
        }
        if self.k > 2048 {
            return Err(PluginError::config(
                "k",
                "must be at most 2048 (FAISS limit)",
            ));
        }
        if self.threads > MAX_THREADS {
            return Err(PluginError::config(
                "threads",
                format!("must be at most {MAX_THREADS}"),
            ));
        }
        if self.nprobe == 0 {
            return Err(PluginError::config("nprobe", "must be at least 1"));
        }
        Ok(())
    }

    pub fn keys() -> Vec<ConfigKey> {
        vec![
            ConfigKey::new(
                "k",
                "integer",
                "20",
                "number of nearest reference successors averaged",
            ),
            ConfigKey::new(
                "index",
                "\"flat\" | \"ivf\"",
                "\"flat\"",
                "exact flat search, or an IVF index for large reference sets",
            ),
            ConfigKey::new("nlist", "integer", "0", "IVF cells (0: about 4 sqrt(n))"),
            ConfigKey::new("nprobe", "integer", "16", "IVF cells visited per query"),
            ConfigKey::new(
                "exclude_self",
                "boolean",
                "false",
                "queries are the reference set itself: leave each one out of its own neighbours",
            ),
            ConfigKey::new(
                "threads",
                "integer",
                "0",
                "OpenMP and OpenBLAS threads per FAISS search (0: their defaults, one per core)",
            ),
        ]
    }
}
