//! ONNX Runtime, started through `oodtool-onnx` (the same search order the
//! plugins use), with its errors as the host's.

use ort::environment::Environment;

pub use oodtool_onnx::runtime::candidates;
pub use oodtool_onnx::{ORT_ENV, ORT_VERSION};

use crate::{Error, Result};

/// The process-wide ONNX Runtime environment, started on first use.
pub fn environment() -> Result<&'static Environment> {
    oodtool_onnx::environment().map_err(|e| Error::Runtime(e.to_string()))
}
