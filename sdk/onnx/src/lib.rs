//! ONNX Runtime for oodtool and its plugins. The host runs world-model
//! bundles on it; a plugin may score with it too (a trained network written
//! out as a graph runs on ONNX Runtime's MLAS kernels). Each cdylib links
//! its own copy of `ort`, so each starts the runtime through [`environment`];
//! they all load the same shared library, found the same way.

pub mod graph;
pub mod runtime;
pub mod weights;

pub use graph::{Dim, Graph, Value};
pub use runtime::{environment, session_from_bytes, ORT_ENV, ORT_VERSION};

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The library is missing, foreign, or would not start.
    #[error("{0}")]
    Runtime(String),
    /// A graph built in code was refused by ONNX Runtime.
    #[error("ONNX Runtime refused the graph: {0}")]
    Graph(String),
}
