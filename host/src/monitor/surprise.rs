//! The world model's surprise, ||z_pred - z_next||^2: how far the observed
//! next latent lies from the model's one-step prediction. A detector scores
//! F(z, u), the model's own prediction, which does not depend on what the
//! world then did: a changed dynamics (a faster car, a worn actuator) that
//! leaves the visited states alike is invisible to it. One step later the
//! observed successor is known, and its distance from the prediction is a
//! nonconformity score of its own, exchangeable across episodes like any
//! other, which the monitor can watch.

use std::path::Path;

use crate::npz::Npz;
use crate::{Error, Result};

/// ||z_pred - z_next||^2 per row of the latent file at `path` (written by
/// `encode`, which records `z_next`).
pub fn surprise(path: &Path) -> Result<Vec<f32>> {
    let mut npz = Npz::open(path)?;
    for key in ["z_pred", "z_next"] {
        if !npz.has(key) {
            return Err(Error::input(
                path,
                format!("has no `{key}`: the surprise needs the prediction and the observed next latent, as `encode` writes them"),
            ));
        }
    }
    let pred = npz.matrix_f32("z_pred")?;
    let next = npz.matrix_f32("z_next")?;
    if pred.dim() != next.dim() {
        return Err(Error::input(
            path,
            format!(
                "`z_pred` has shape {:?} and `z_next` {:?}: they must agree",
                pred.shape(),
                next.shape()
            ),
        ));
    }
    Ok(pred
        .outer_iter()
        .zip(next.outer_iter())
        .map(|(p, n)| p.iter().zip(n.iter()).map(|(a, b)| (a - b) * (a - b)).sum())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn the_surprise_is_the_squared_distance_row_by_row() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("z.npz");
        let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(&p).unwrap());
        w.add_array("z_pred", &array![[0.0f32, 1.0], [2.0, 2.0]])
            .unwrap();
        w.add_array("z_next", &array![[1.0f32, 1.0], [0.0, 0.0]])
            .unwrap();
        w.finish().unwrap();
        assert_eq!(surprise(&p).unwrap(), vec![1.0, 8.0]);
        let q = d.path().join("no.npz");
        let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(&q).unwrap());
        w.add_array("z_pred", &array![[0.0f32]]).unwrap();
        w.finish().unwrap();
        let e = surprise(&q).unwrap_err().to_string();
        assert!(e.contains("no.npz") && e.contains("z_next"), "{e}");
    }
}
