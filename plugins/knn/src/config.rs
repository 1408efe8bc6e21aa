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
    /// Flat below `AUTO_IVF_FROM` reference transitions, IVF from there on
    /// with `nlist` about 4 sqrt(n) and k-means on 64 rows per cell.
    Auto,
}

/// Where `index = "auto"` switches to IVF. In tests/BENCHMARKS.md (kNN at
/// scale, both cores) a flat search of 64 queries took 0.5-0.95 s over 1M
/// references of Dz = 64, beyond a 10 Hz loop, and IVF with the default
/// cells and probes 1/50-1/77 of that at recall@20 1.0; over 82k encoded
/// Dubins latents flat took a few milliseconds to tens of them.
pub const AUTO_IVF_FROM: usize = 250_000;

/// k-means rows per IVF cell when `index = "auto"` picks IVF. FAISS's own
/// sample keeps up to 256 per cell, which at 1M references and 4000 cells
/// is every row; 64 per cell trained 4096 cells in 36 s there and found
/// every neighbour with the default probes.
pub const AUTO_TRAIN_PER_CELL: usize = 64;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KnnConfig {
    pub k: usize,
    pub index: IndexKind,
    /// IVF cells; 0 picks about 4 sqrt(n).
    pub nlist: usize,
    pub nprobe: usize,
    /// Rows the IVF quantizer's k-means trains on, evenly spaced over the
    /// reference set, at least 39 per cell; 0 leaves it to FAISS (at most
    /// 256 per cell), or to `auto`'s 64 per cell.
    pub train_size: usize,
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
            train_size: 0,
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
                "\"flat\" | \"ivf\" | \"auto\"",
                "\"flat\"",
                "exact flat search, an IVF index for large reference sets, or auto: IVF from 250000 reference transitions",
            ),
            ConfigKey::new("nlist", "integer", "0", "IVF cells (0: about 4 sqrt(n))"),
            ConfigKey::new("nprobe", "integer", "16", "IVF cells visited per query"),
            ConfigKey::new(
                "train_size",
                "integer",
                "0",
                "rows the IVF k-means trains on, evenly spaced, at least 39 per cell (0: FAISS's sample of at most 256 per cell; 64 per cell under auto)",
            ),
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
