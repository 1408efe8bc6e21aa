//! What encoding makes: latent transitions in memory, and the batch size
//! the graphs run at. Apart from `encode` so that sampled successors
//! (`sampling`), which `encode` calls, can use them without importing it.

/// Observations go through the graphs in batches of this many.
pub const BATCH: usize = 1024;

#[derive(Debug, Clone)]
pub struct EncodeSummary {
    pub steps: usize,
    pub transitions: usize,
    pub episodes: usize,
    /// Transitions whose control lies outside the manifest's bounds.
    pub out_of_bounds: usize,
    pub passthrough: Vec<String>,
}

/// Latent transitions in memory.
pub struct Encoded {
    pub z: Vec<f32>,
    pub u: Vec<f32>,
    pub z_pred: Vec<f32>,
    pub z_next: Vec<f32>,
    pub episode: Vec<i64>,
    pub t: Vec<i64>,
    /// Rows of the observation file that became transitions.
    pub rows: Vec<usize>,
    /// With sampled successors: which draw each row is.
    pub sample: Option<Vec<i64>>,
    pub summary: EncodeSummary,
}
