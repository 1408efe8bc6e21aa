//! The world model as the report sees it: an encoder of images, the mean
//! dynamics and its control Jacobian. A trait, so that the arithmetic can be
//! checked against a model written out by hand; [`OnnxModel`] is the real
//! one, an oodtool bundle run through the host library.

use std::path::{Path, PathBuf};

use oodtool::world_model::bundle::ObsData;
use oodtool::world_model::manifest::{Dtype, EncoderKind};
use oodtool::world_model::{Bundle, BundleOptions};

use super::error::{ReportError, Result};

/// Rows per graph run: large enough to amortise a run's overhead, small
/// enough that a batch of images stays a few MB.
pub const BATCH: usize = 512;

pub trait LatentModel {
    fn dz(&self) -> usize;
    /// Latents `[n, Dz]` of `n` images given as row-major bytes `[n, H, W, 3]`.
    fn encode(&mut self, n: usize, images: &[u8]) -> Result<Vec<f32>>;
    /// The mean dynamics `F(z, u)`, `[n, Dz]`; `u` is `[n]` (Du = 1).
    fn predict(&mut self, n: usize, z: &[f32], u: &[f32]) -> Result<Vec<f32>>;
    /// `||J_u F(z, u)||^2` per row. With one control dimension a single
    /// directional derivative along `v = 1` is the whole Jacobian, so this is
    /// exact, not a probe estimate.
    fn jacobian_sqnorm(&mut self, n: usize, z: &[f32], u: &[f32]) -> Result<Vec<f64>>;
}

/// Runs `f` over `rows` in batches of [`BATCH`], concatenating its outputs;
/// `f` gets the batch's row indices.
pub fn batched<T>(rows: &[usize], mut f: impl FnMut(&[usize]) -> Result<Vec<T>>) -> Result<Vec<T>> {
    let mut out = Vec::new();
    for chunk in rows.chunks(BATCH) {
        out.extend(f(chunk)?);
    }
    Ok(out)
}

/// Encodes the images `rows` of a contiguous `[N, H, W, 3]` byte array.
pub fn encode_rows(
    model: &mut dyn LatentModel,
    images: &[u8],
    frame: usize,
    rows: &[usize],
) -> Result<Vec<f32>> {
    let mut buf = Vec::with_capacity(BATCH * frame);
    batched(rows, |chunk| {
        buf.clear();
        for &r in chunk {
            buf.extend_from_slice(&images[r * frame..(r + 1) * frame]);
        }
        model.encode(chunk.len(), &buf)
    })
}

/// `F(z_i, u_i)` for all rows of `z` `[n, Dz]` and `u` `[n]`, batched.
pub fn predict_all(model: &mut dyn LatentModel, z: &[f32], u: &[f32]) -> Result<Vec<f32>> {
    let dz = model.dz();
    let rows: Vec<usize> = (0..u.len()).collect();
    batched(&rows, |c| {
        let (a, b) = (c[0], c[c.len() - 1] + 1);
        model.predict(c.len(), &z[a * dz..b * dz], &u[a..b])
    })
}

/// `||J_u F(z_i, u_i)||^2` for all rows, batched.
pub fn jacobian_all(model: &mut dyn LatentModel, z: &[f32], u: &[f32]) -> Result<Vec<f64>> {
    let dz = model.dz();
    let rows: Vec<usize> = (0..u.len()).collect();
    batched(&rows, |c| {
        let (a, b) = (c[0], c[c.len() - 1] + 1);
        model.jacobian_sqnorm(c.len(), &z[a * dz..b * dz], &u[a..b])
    })
}

/// An oodtool bundle: a Markov encoder of one image observation, and a
/// one-dimensional control.
pub struct OnnxModel {
    pub label: String,
    pub dir: PathBuf,
    bundle: Bundle,
    f32_images: bool,
    /// Central-difference step when the bundle has no JVP graph.
    fd_step: f32,
}

impl OnnxModel {
    /// Opens the bundle in `dir` and checks that it fits images of
    /// `image_shape` `[H, W, 3]`.
    pub fn open(label: &str, dir: &Path, image_shape: &[usize], threads: usize) -> Result<Self> {
        let wrap = |source| ReportError::Bundle {
            label: label.to_owned(),
            dir: dir.to_owned(),
            source,
        };
        let bundle = Bundle::open(
            dir,
            BundleOptions {
                intra_threads: threads.max(1),
            },
        )
        .map_err(wrap)?;
        let m = &bundle.manifest;
        let manifest = dir.join("bundle.json");
        if m.encoder.kind != EncoderKind::Markov {
            return Err(ReportError::input(
                &manifest,
                "a recurrent encoder: the report encodes single rendered frames, which needs a Markov (`obs -> z`) encoder",
            ));
        }
        if m.control.dim != 1 {
            return Err(ReportError::input(
                &manifest,
                format!(
                    "control dimension {}, but the Dubins car has one control (the steering rate)",
                    m.control.dim
                ),
            ));
        }
        let [obs] = m.observations.as_slice() else {
            return Err(ReportError::input(
                &manifest,
                format!(
                    "{} observation arrays; the report feeds one, the image",
                    m.observations.len()
                ),
            ));
        };
        if obs.shape != image_shape {
            return Err(ReportError::input(
                &manifest,
                format!(
                    "observation `{}` has shape {:?} but the data's images are {image_shape:?}",
                    obs.name, obs.shape
                ),
            ));
        }
        let f32_images = matches!(obs.dtype, Dtype::Float32);
        let fd_step = 1e-3 * (m.control.high[0] - m.control.low[0]).abs().max(1e-6);
        Ok(OnnxModel {
            label: label.to_owned(),
            dir: dir.to_owned(),
            f32_images,
            fd_step,
            bundle,
        })
    }

    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }

    /// How the Jacobian is taken, for the report.
    pub fn derivative(&self) -> &'static str {
        if self.bundle.has_jvp() {
            "the bundle's JVP graph"
        } else {
            "central differences of the dynamics (the bundle has no JVP graph)"
        }
    }

    fn wrap(&self, source: oodtool::Error) -> ReportError {
        ReportError::Bundle {
            label: self.label.clone(),
            dir: self.dir.clone(),
            source,
        }
    }
}

impl LatentModel for OnnxModel {
    fn dz(&self) -> usize {
        self.bundle.dz()
    }

    fn encode(&mut self, n: usize, images: &[u8]) -> Result<Vec<f32>> {
        // A float32 encoder gets the raw 0-255 values: the manifest declares
        // the dtype, not a scaling, and scaling is the graph's business.
        let floats: Vec<f32>;
        let obs = if self.f32_images {
            floats = images.iter().map(|&b| f32::from(b)).collect();
            ObsData::F32(&floats)
        } else {
            ObsData::U8(images)
        };
        let r = self.bundle.encode(n, &[obs], None);
        r.map_err(|e| self.wrap(e))
    }

    fn predict(&mut self, n: usize, z: &[f32], u: &[f32]) -> Result<Vec<f32>> {
        let r = self.bundle.predict(n, z, u);
        r.map_err(|e| self.wrap(e))
    }

    fn jacobian_sqnorm(&mut self, n: usize, z: &[f32], u: &[f32]) -> Result<Vec<f64>> {
        let dz = self.dz();
        let tangent = if self.bundle.has_jvp() {
            let ones = vec![1.0f32; n];
            let r = self.bundle.jvp(n, z, u, &ones);
            let (_, t) = r
                .map_err(|e| self.wrap(e))?
                .expect("has_jvp: the bundle has the graph");
            t
        } else {
            let h = self.fd_step;
            let up: Vec<f32> = u.iter().map(|v| v + h).collect();
            let down: Vec<f32> = u.iter().map(|v| v - h).collect();
            let a = self.predict(n, z, &up)?;
            let b = self.predict(n, z, &down)?;
            a.iter().zip(&b).map(|(x, y)| (x - y) / (2.0 * h)).collect()
        };
        Ok(tangent
            .chunks_exact(dz)
            .map(|row| row.iter().map(|&t| f64::from(t).powi(2)).sum())
            .collect())
    }
}
