//! The small MLPs of oodtool's trained surrogates (ensemble, flow
//! matching): weights initialised from a seeded RNG, trained as candle
//! variables, and scored with a plain forward pass.

pub mod bytes;
mod mlp;
mod params;

pub use mlp::{floored, Layer, Mlp};
pub use params::Params;

/// Per-column mean and standard deviation (floored at 1e-6) of the rows of
/// `v`, `w` values each: the standardization the surrogates train in.
pub fn moments(v: &[f32], w: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (v.len() / w) as f64;
    (0..w)
        .map(|j| {
            let col = v.iter().skip(j).step_by(w).map(|x| f64::from(*x));
            let m = col.clone().sum::<f64>() / n;
            let var = col.map(|x| (x - m).powi(2)).sum::<f64>() / n;
            (m as f32, (var.sqrt() as f32).max(1e-6))
        })
        .unzip()
}
