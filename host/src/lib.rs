//! # oodtool
//!
//! The host of the oodtool toolkit: it discovers OOD surrogate plugins, fits
//! detectors on latent transitions, calibrates their thresholds by inductive
//! conformal prediction (ICP), and scores new transitions, failing closed.
//!
//! The `oodtool` binary is a thin layer over this library; a planner embeds
//! the same [`Detector`] API.

// A library never prints: output is the binary's business.
#![deny(clippy::print_stdout, clippy::print_stderr)]

pub mod calibration;
pub mod data;
pub mod detector;
pub mod discovery;
mod error;
pub mod eval;
pub(crate) mod fileio;
pub mod fit;
pub mod metrics;
pub mod npz;
pub mod output;
pub mod permissions;
pub mod progress;
pub mod scoring;
pub mod source;
pub mod split;
pub mod synthetic;
pub mod world_model;

pub use calibration::{Alpha, Calibration};
pub use data::TransitionSet;
pub use detector::Detector;
pub use discovery::{DiscoveryOptions, Registry};
pub use error::{Error, Result};
pub use progress::{NoReport, Report};

/// Names of the surrogates this project ships as plugins.
pub const BUILTIN_SURROGATES: &[&str] = &["knn", "fm", "ensemble"];
