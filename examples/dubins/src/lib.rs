//! The paper's running example (section 3 and the appendix "Dubins Obstacle
//! Avoidance"): a constant-speed Dubins car steered around a disk, observed
//! through bird's-eye images, and a generator of collision-free demonstration
//! data split by episode for training a world model, calibrating a detector
//! and testing it on perturbed controls.
//!
//! - [`sim`]: dynamics, unsafe set and arena;
//! - [`render`]: the RGB observations;
//! - [`policy`]: random steering, the expert and the start states;
//! - [`dataset`]: episodes and the split by episode;
//! - [`arrays`] and [`files`]: the `.npz` parts and their atomic writing;
//! - [`stats`]: the coverage and control-spread figures of the paper;
//! - [`report`]: the section 3 figures and tables of trained world models.

pub mod arrays;
pub mod dataset;
mod error;
pub mod files;
pub mod policy;
pub mod render;
pub mod report;
pub mod sim;
pub mod stats;

pub use dataset::GenerateConfig;
pub use error::{Error, Result};
pub use files::{write_dataset, PartSummary, Summary};
