//! How a filter finds its plugins, how many threads it may use, and what it
//! does with a control outside the bounds.

use std::path::PathBuf;

use crate::discovery::{DiscoveryOptions, Registry};

/// Where the filter looks for the detector's plugin.
#[derive(Debug, Clone)]
pub enum PluginSearch {
    /// Only these folders, in this order. Nothing from the environment, the
    /// user's data folder or the executable's folder is loaded.
    Dirs(Vec<PathBuf>),
    /// The documented search order of [`crate::discovery`]: the given
    /// folders, then `OODTOOL_PLUGIN_PATH`, the per-user data folder and the
    /// executable's folder (each can be switched off in the options).
    SearchOrder(DiscoveryOptions),
}

impl PluginSearch {
    /// The plugins this search finds (for building a filter in memory with
    /// [`crate::Filter::fit`] from the same folders).
    pub fn registry(&self, allow_world_writable: bool) -> Registry {
        match self {
            PluginSearch::Dirs(dirs) => Registry::discover(&DiscoveryOptions {
                plugin_dirs: dirs.clone(),
                env_path: Some(String::new()),
                skip_user_dir: true,
                skip_exe_dir: true,
                allow_world_writable,
            }),
            PluginSearch::SearchOrder(opts) => Registry::discover(&DiscoveryOptions {
                allow_world_writable: opts.allow_world_writable || allow_world_writable,
                ..opts.clone()
            }),
        }
    }
}

/// Thread counts. The defaults (one each) never oversubscribe a robot's
/// CPU: no thread pool is started, every call runs on the caller's thread,
/// and nothing is left spinning between control steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Threads {
    /// ONNX Runtime intra-op threads for the world model's graphs.
    pub onnx: usize,
    /// Written into the surrogate's `threads` config key, when its plugin
    /// declares one (FAISS's OpenMP threads for kNN, ONNX Runtime threads
    /// for fm, scoring workers for the ensemble); 0 leaves the detector's
    /// recorded value.
    pub surrogate: usize,
}

impl Threads {
    /// Refuses a count above the SDK's cap: ONNX Runtime starts every
    /// intra-op thread it is asked for, at once and unbounded.
    pub fn check(&self) -> crate::Result<()> {
        use oodtool_sdk::limits::threads;
        threads("the ONNX Runtime thread count", self.onnx).map_err(crate::Error::Usage)?;
        threads("the surrogate thread count", self.surrogate).map_err(crate::Error::Usage)?;
        Ok(())
    }
}

impl Default for Threads {
    fn default() -> Self {
        Threads {
            onnx: 1,
            surrogate: 1,
        }
    }
}

/// What the verbs do with a control outside the bundle's bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutOfBounds {
    /// Count it as OOD whatever it scores: the model never saw a control
    /// there, so no surrogate's low score is evidence of support (a kNN
    /// distance in latent space can be small for a control the dynamics
    /// extrapolate wildly). The reference is rejected, a candidate is
    /// never chosen over an in-bounds one.
    #[default]
    Reject,
    /// Score it like any other control, with a warning.
    Score,
}

#[derive(Debug, Clone)]
pub struct FilterOptions {
    pub plugins: PluginSearch,
    pub threads: Threads,
    /// Load plugins even when they or their folder are world-writable.
    pub allow_world_writable: bool,
    /// Accept a detector that records no world-model hash (fitted on latent
    /// files rather than through `--model`), trusting the caller that its
    /// latents came from this bundle.
    pub allow_unbound_detector: bool,
    /// Accept a calibrated alpha whose threshold is +inf (too few
    /// calibration scores): such a filter never rejects anything.
    pub allow_infinite_threshold: bool,
    /// The largest batch the warm-up runs through the graphs and the
    /// surrogate (the reference plus the candidates of one `filter` call).
    pub warm_up_rows: usize,
    /// The longest a verb waits for the surrogate. `None` (the default)
    /// scores on the caller's thread. With a deadline, one worker thread
    /// scores (started when the filter opens); a call that misses it fails
    /// closed and the plugin instance is unusable from then on. A stuck
    /// plugin call cannot be preempted in-process (see `filter::deadline`).
    pub deadline: Option<std::time::Duration>,
    pub out_of_bounds: OutOfBounds,
}

impl FilterOptions {
    /// Plugins from these folders only, default threads and checks.
    pub fn with_plugin_dirs(dirs: impl IntoIterator<Item = impl Into<PathBuf>>) -> FilterOptions {
        FilterOptions {
            plugins: PluginSearch::Dirs(dirs.into_iter().map(Into::into).collect()),
            threads: Threads::default(),
            allow_world_writable: false,
            allow_unbound_detector: false,
            allow_infinite_threshold: false,
            warm_up_rows: 65,
            deadline: None,
            out_of_bounds: OutOfBounds::Reject,
        }
    }
}
