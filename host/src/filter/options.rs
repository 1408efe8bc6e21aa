//! The options of a filter, one type for every binding: how it finds its
//! plugins, how many threads it may use, the risks it accepts, and what it
//! does with a control outside the bounds. Start from
//! [`FilterOptions::default()`] and change what differs with the builder
//! methods:
//!
//! ```no_run
//! use oodtool::filter::{FilterOptions, Threads};
//!
//! let options = FilterOptions::default()
//!     .plugin_dirs(["/opt/oodtool/plugins"])
//!     .threads(Threads { onnx: 2, surrogate: 2 });
//! ```
//!
//! The CLI (`oodtool filter`), the C library (`ood_filter_open`) and the
//! Python package (`oodtool.Filter.open`) each build this type from their
//! arguments and nothing else.
//!
//! # Plugin search
//!
//! The one rule by which a filter finds its plugin, in every binding, is
//! documented once, in `host/EMBEDDING.md` ("Finding plugins"): folders
//! given explicitly ([`PluginSearch::Dirs`]) are the only ones searched;
//! otherwise the search order of [`crate::discovery`]
//! ([`PluginSearch::SearchOrder`], the default) runs after the folders the
//! binding puts first. [`FilterOptions::allow_world_writable`] is the one
//! switch for world-writable plugins, whichever search a filter uses.

use std::path::PathBuf;

use crate::discovery::{DiscoveryOptions, Registry};

/// Where the filter looks for the detector's plugin (the rule:
/// `host/EMBEDDING.md`, "Finding plugins").
#[derive(Debug, Clone)]
pub enum PluginSearch {
    /// Only these folders, in this order. Nothing from the environment, the
    /// user's data folder or the executable's folder is loaded.
    Dirs(Vec<PathBuf>),
    /// The documented search order of [`crate::discovery`]: the given
    /// folders, then `OODTOOL_PLUGIN_PATH`, the per-user data folder and the
    /// executable's folder (each can be switched off in the options). The
    /// options' `allow_world_writable` is not read: the caller of
    /// [`PluginSearch::registry`] decides (for a filter,
    /// [`FilterOptions::allow_world_writable`]).
    SearchOrder(DiscoveryOptions),
}

impl Default for PluginSearch {
    /// The search order with no folders ahead of it.
    fn default() -> Self {
        PluginSearch::SearchOrder(DiscoveryOptions::default())
    }
}

impl PluginSearch {
    /// The search order, with `first` searched ahead of it.
    pub fn search_order_after(first: impl IntoIterator<Item = impl Into<PathBuf>>) -> PluginSearch {
        PluginSearch::SearchOrder(DiscoveryOptions {
            plugin_dirs: first.into_iter().map(Into::into).collect(),
            ..DiscoveryOptions::default()
        })
    }

    /// The plugins this search finds (for building a filter in memory with
    /// [`crate::Filter::fit`] from the same folders); `allow_world_writable`
    /// alone decides whether world-writable plugins load.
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
                allow_world_writable,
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

/// Everything [`crate::Filter::open`] and [`crate::Filter::fit`] take
/// besides the files or arrays. [`FilterOptions::default()`] is the
/// documented plugin search order, one thread each, no risks accepted, a
/// warm-up of 65 rows, no deadline, and out-of-bounds controls rejected.
#[derive(Debug, Clone)]
pub struct FilterOptions {
    /// Where the detector's plugin is looked for (the rule:
    /// `host/EMBEDDING.md`, "Finding plugins").
    pub plugins: PluginSearch,
    pub threads: Threads,
    /// Load plugins even when they or their folder are world-writable. The
    /// one switch for a filter, whichever [`PluginSearch`] it uses.
    pub allow_world_writable: bool,
    /// Accept a detector that records no world-model hash (fitted on latent
    /// files rather than through a bundle), trusting the caller that its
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
    /// A monitor the filter owns (`None`, the default: none). Each
    /// single-state `filter` call then feeds it the decision's executed
    /// transition, and the decision carries the monitor's update; with ACI
    /// configured, the call thresholds at ACI's level instead of the
    /// calibrated alpha's. Batched and lookahead calls, whose decisions are
    /// not all executed, leave it alone. See `crate::monitor`.
    pub monitor: Option<crate::monitor::MonitorConfig>,
}

impl Default for FilterOptions {
    fn default() -> Self {
        FilterOptions {
            plugins: PluginSearch::default(),
            threads: Threads::default(),
            allow_world_writable: false,
            allow_unbound_detector: false,
            allow_infinite_threshold: false,
            warm_up_rows: 65,
            deadline: None,
            out_of_bounds: OutOfBounds::Reject,
            monitor: None,
        }
    }
}

impl FilterOptions {
    /// Plugins from these folders only, the other options at their
    /// defaults: `FilterOptions::default().plugin_dirs(dirs)`.
    pub fn with_plugin_dirs(dirs: impl IntoIterator<Item = impl Into<PathBuf>>) -> FilterOptions {
        FilterOptions::default().plugin_dirs(dirs)
    }

    /// Where the plugin is looked for.
    pub fn plugins(mut self, search: PluginSearch) -> Self {
        self.plugins = search;
        self
    }

    /// A monitor the filter owns ([`FilterOptions::monitor`]).
    pub fn monitor(mut self, config: crate::monitor::MonitorConfig) -> Self {
        self.monitor = Some(config);
        self
    }

    /// Plugins from these folders only ([`PluginSearch::Dirs`]).
    pub fn plugin_dirs(self, dirs: impl IntoIterator<Item = impl Into<PathBuf>>) -> Self {
        self.plugins(PluginSearch::Dirs(
            dirs.into_iter().map(Into::into).collect(),
        ))
    }

    pub fn threads(mut self, threads: Threads) -> Self {
        self.threads = threads;
        self
    }

    pub fn allow_world_writable(mut self, allow: bool) -> Self {
        self.allow_world_writable = allow;
        self
    }

    pub fn allow_unbound_detector(mut self, allow: bool) -> Self {
        self.allow_unbound_detector = allow;
        self
    }

    pub fn allow_infinite_threshold(mut self, allow: bool) -> Self {
        self.allow_infinite_threshold = allow;
        self
    }

    pub fn warm_up_rows(mut self, rows: usize) -> Self {
        self.warm_up_rows = rows;
        self
    }

    pub fn deadline(mut self, deadline: Option<std::time::Duration>) -> Self {
        self.deadline = deadline;
        self
    }

    pub fn out_of_bounds(mut self, out_of_bounds: OutOfBounds) -> Self {
        self.out_of_bounds = out_of_bounds;
        self
    }

    /// The plugins these options find: [`FilterOptions::plugins`] under
    /// [`FilterOptions::allow_world_writable`].
    pub fn registry(&self) -> Registry {
        self.plugins.registry(self.allow_world_writable)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_the_documented_ones_and_the_builder_sets_each_field() {
        let d = FilterOptions::default();
        assert!(
            matches!(&d.plugins, PluginSearch::SearchOrder(o) if o.plugin_dirs.is_empty()
            && o.env_path.is_none() && !o.skip_user_dir && !o.skip_exe_dir)
        );
        assert_eq!(
            d.threads,
            Threads {
                onnx: 1,
                surrogate: 1
            }
        );
        assert!(
            !d.allow_world_writable && !d.allow_unbound_detector && !d.allow_infinite_threshold
        );
        assert_eq!(d.warm_up_rows, 65);
        assert_eq!(d.deadline, None);
        assert_eq!(d.out_of_bounds, OutOfBounds::Reject);

        let b = FilterOptions::default()
            .plugin_dirs(["/a", "/b"])
            .threads(Threads {
                onnx: 2,
                surrogate: 3,
            })
            .allow_world_writable(true)
            .allow_unbound_detector(true)
            .allow_infinite_threshold(true)
            .warm_up_rows(9)
            .deadline(Some(std::time::Duration::from_millis(5)))
            .out_of_bounds(OutOfBounds::Score);
        assert!(
            matches!(&b.plugins, PluginSearch::Dirs(d) if d == &[PathBuf::from("/a"), PathBuf::from("/b")])
        );
        assert_eq!(
            b.threads,
            Threads {
                onnx: 2,
                surrogate: 3
            }
        );
        assert!(b.allow_world_writable && b.allow_unbound_detector && b.allow_infinite_threshold);
        assert_eq!(b.warm_up_rows, 9);
        assert_eq!(b.deadline, Some(std::time::Duration::from_millis(5)));
        assert_eq!(b.out_of_bounds, OutOfBounds::Score);

        let w = FilterOptions::with_plugin_dirs(["/a"]);
        assert!(matches!(&w.plugins, PluginSearch::Dirs(d) if d == &[PathBuf::from("/a")]));
        assert!(matches!(
            PluginSearch::search_order_after(["/x"]),
            PluginSearch::SearchOrder(o) if o.plugin_dirs == [PathBuf::from("/x")] && o.env_path.is_none()
        ));
    }
}
