//! # oodtool
//!
//! The host of the oodtool toolkit: it discovers OOD surrogate plugins, fits
//! detectors on latent transitions, calibrates their thresholds by inductive
//! conformal prediction (ICP), and scores new transitions, failing closed.
//!
//! A planner links this library and calls a [`Filter`] every control step;
//! the `oodtool` binary (the `oodtool-cli` crate beside it) is a thin layer
//! over the same library. The library never prints and carries no
//! command-line dependencies.

// A library never prints: output is the binary's business.
#![deny(clippy::print_stdout, clippy::print_stderr)]

pub mod calibration;
pub mod data;
pub mod detectability;
pub mod detector;
pub mod discovery;
#[cfg(target_os = "linux")]
mod elfcheck;
mod error;
pub mod eval;
pub(crate) mod fileio;
pub mod filter;
pub mod fit;
pub mod metrics;
pub mod monitor;
pub mod npz;
mod npz_guard;
pub mod npz_stream;
pub mod output;
pub mod permissions;
pub mod perturb;
pub mod progress;
pub mod rowhash;
pub mod scoring;
pub mod seeds;
pub mod source;
pub mod split;
pub mod synthetic;
pub mod world_model;

pub use calibration::{Alpha, Calibration};
pub use data::TransitionSet;
pub use detector::Detector;
pub use discovery::{DiscoveryOptions, Registry};
pub use error::{Error, Result};
pub use fileio::remove_live_temporaries;
pub use filter::{Candidates, Decision, Filter, FilterOptions};
pub use progress::{NoReport, Report};

/// The embedding guide's examples compile as doctests.
#[cfg(doctest)]
#[doc = include_str!("../EMBEDDING.md")]
pub struct EmbeddingGuide;

/// Names of the surrogates this project ships as plugins.
pub const BUILTIN_SURROGATES: &[&str] = &["knn", "fm", "ensemble"];
