//! # oodtool-sdk
//!
//! The plugin SDK of oodtool. An OOD surrogate is a shared library (a Rust
//! `cdylib`) that implements [`Surrogate`] and exports it with
//! [`export_plugin!`]. The host loads it through a stable ABI (built on
//! `abi_stable`), checks the SDK version and the layout of every type that
//! crosses the boundary, and talks to it through [`PluginLibrary`] and
//! [`SurrogateInstance`].
//!
//! Plugin authors never write FFI: the macro generates the `extern "C"` glue,
//! and every panic or error inside the plugin becomes a [`PluginError`] value
//! on the host's side of the boundary.
//!
//! ```text
//! use oodtool_sdk::{export_plugin, ConfigKey, FitContext, PluginError, PluginInfo, Surrogate, Transitions};
//!
//! #[derive(serde::Serialize, serde::Deserialize, Default)]
//! #[serde(deny_unknown_fields, default)]
//! pub struct Config { /* keys */ }
//!
//! pub struct MySurrogate { /* fitted state */ }
//!
//! impl Surrogate for MySurrogate {
//!     type Config = Config;
//!     fn info() -> PluginInfo { /* name, version, config keys */ }
//!     fn new(config: Config) -> Result<Self, PluginError> { /* validate */ }
//!     /* config, fit, score, save, load */
//! }
//!
//! export_plugin!(MySurrogate);
//! ```
//!
//! [`testing::check_roundtrip`] runs a plugin through the real ABI in-process.
//!
//! Threads: a planner shares one opened filter between its threads, and the
//! host serves each surrogate instance behind a lock, so `score` keeps its
//! `&mut self` and is never entered twice at once on one instance. Plugins
//! built against this SDK (0.1) therefore load and are shared unchanged. A
//! plugin that declares a `threads` config key gets the filter's thread
//! count written into it; it should then run no thread pool that spins
//! between calls.

// A library never prints: output is the binary's business.
#![deny(clippy::print_stdout, clippy::print_stderr)]

pub mod abi;
mod config;
mod error;
mod export;
mod layout;
mod library;
pub mod limits;
mod progress;
mod surrogate;
pub mod testing;
mod transitions;

pub use config::{parse_config, ConfigKey};
pub use error::{ErrorKind, PluginError};
pub use layout::{LatentLayout, LatentPart, PartKind};
pub use library::{LoadError, PluginLibrary, SurrogateInstance};
pub use progress::{FitContext, NoProgress, ProgressSink};
pub use surrogate::{PluginInfo, Surrogate};
pub use transitions::Transitions;

#[doc(hidden)]
pub use export::root_module_for;

/// The version of this SDK, as recorded by plugins built against it.
pub const SDK_VERSION: &str = env!("CARGO_PKG_VERSION");
