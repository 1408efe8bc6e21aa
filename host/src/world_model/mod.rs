//! World models exported to ONNX: bundles, encoding observations into
//! latent transitions, and the control-sensitivity check.

pub mod bundle;
pub mod encode;
mod encoded;
mod finite_difference;
pub mod jvp_check;
pub mod manifest;
pub mod runtime;
pub mod sampling;
pub mod sensitivity;

pub use bundle::{Bundle, BundleOptions};
pub use manifest::Manifest;
