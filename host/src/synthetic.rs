//! A synthetic latent-transition data set with known structure, for trying
//! the tool and for tests: i.i.d. Gaussian latents `z ~ N(0, I)`, controls
//! `u ~ U[-1, 1]`, and a linear-contracting dynamics
//! `z_pred = 0.9 z + B u`. The OOD set shifts the latents by `shift` (in
//! Euclidean norm) and takes controls from outside the training bounds.

use std::path::Path;

use ndarray::{Array1, Array2};
use ndarray_npy::NpzWriter;
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

use crate::fileio::write_atomic;
use crate::Result;

#[derive(Debug, Clone)]
pub struct Spec {
    pub episodes: usize,
    pub steps: usize,
    pub dz: usize,
    pub du: usize,
    pub shift: f32,
    pub seed: u64,
}

impl Default for Spec {
    fn default() -> Self {
        Spec {
            episodes: 100,
            steps: 50,
            dz: 8,
            du: 2,
            shift: 4.0,
            seed: 0,
        }
    }
}

pub struct Synthetic {
    pub z: Array2<f32>,
    pub u: Array2<f32>,
    pub z_pred: Array2<f32>,
    pub episode: Array1<i64>,
    pub t: Array1<i64>,
}

/// `ood = false` for in-distribution data, `true` for the shifted set; both
/// share the dynamics (drawn from the seed).
pub fn generate(spec: &Spec, ood: bool) -> Synthetic {
    let mut dyn_rng = StdRng::seed_from_u64(spec.seed);
    let b: Vec<f32> = (0..spec.dz * spec.du)
        .map(|_| dyn_rng.sample::<f32, _>(StandardNormal) * 0.5)
        .collect();
    let mut rng = StdRng::seed_from_u64(spec.seed.wrapping_add(if ood { 0x9e37_79b9 } else { 1 }));
    let n = spec.episodes * spec.steps;
    let offset = spec.shift / (spec.dz as f32).sqrt();
    let mut z = Array2::<f32>::zeros((n, spec.dz));
    let mut u = Array2::<f32>::zeros((n, spec.du));
    let mut z_pred = Array2::<f32>::zeros((n, spec.dz));
    for i in 0..n {
        for d in 0..spec.dz {
            z[(i, d)] = rng.sample::<f32, _>(StandardNormal) + if ood { offset } else { 0.0 };
        }
        for d in 0..spec.du {
            u[(i, d)] = if ood {
                rng.gen_range(1.5..2.5)
            } else {
                rng.gen_range(-1.0..1.0)
            };
        }
        for d in 0..spec.dz {
            let bu: f32 = (0..spec.du).map(|j| b[d * spec.du + j] * u[(i, j)]).sum();
            z_pred[(i, d)] = 0.9 * z[(i, d)] + bu;
        }
    }
    let episode = Array1::from_iter((0..n).map(|i| (i / spec.steps) as i64));
    let t = Array1::from_iter((0..n).map(|i| (i % spec.steps) as i64));
    Synthetic {
        z,
        u,
        z_pred,
        episode,
        t,
    }
}

pub fn write(path: &Path, data: &Synthetic) -> Result<()> {
    write_atomic(path, |w| {
        let mut buf = std::io::Cursor::new(Vec::new());
        {
            let mut npz = NpzWriter::new(&mut buf);
            let e = |e: ndarray_npy::WriteNpzError| std::io::Error::other(e.to_string());
            npz.add_array("z", &data.z).map_err(e)?;
            npz.add_array("u", &data.u).map_err(e)?;
            npz.add_array("z_pred", &data.z_pred).map_err(e)?;
            npz.add_array("episode", &data.episode).map_err(e)?;
            npz.add_array("t", &data.t).map_err(e)?;
            npz.finish().map_err(e)?;
        }
        w.write_all(buf.get_ref())
    })
}
