//! The held-out loss after the surrogates benchmark's training, beside
//! JAX's (`models/bench_surrogates_reference.py`): a training time compares
//! only if both sides learn as much. Each trained plugin's `heldout` bench
//! runs it through its own crate, which reads the loss from a fitted state
//! (one plugin crate a binary: each exports the same root module). Both train on
//! the same rows (z_pred a nonlinear function of (z, u) with noise whose
//! scale depends on them, so there is something to learn), standardized by
//! those rows, with the same epochs, batches and optimizer, from their own
//! initialisation and batch order, for SEEDS seeds each; then each side's
//! loss on held-out rows of the same kind (the flow-matching loss with the
//! same times and noise on both sides, or the members' mean NLL).

use std::path::Path;

use ndarray::{Array1, Array2};
use ndarray_npy::NpzWriter;

use crate::Set;
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

const SEEDS: u64 = 3;
const HELD_ROWS: usize = 2048;
/// Flow times and noise draws per held-out row.
const DRAWS: usize = 4;
/// How much higher than JAX's the held-out loss may be, as a fraction of
/// JAX's loss's size (a Gaussian NLL can be negative, so not as a ratio).
const MARGIN: f64 = 0.05;

/// `n` rows with z, u ~ N(0, I) and z_pred = tanh(A (z, u)) + sigma(z, u) n,
/// n ~ N(0, I), sigma between 0.1 and 0.5; A is fixed, the rows are seeded.
fn structured(n: usize, dz: usize, du: usize, seed: u64) -> Set {
    let din = dz + du;
    let mut fixed = StdRng::seed_from_u64(99);
    let a: Vec<f32> = (0..din * dz)
        .map(|_| fixed.sample::<f32, _>(StandardNormal) / (din as f32).sqrt())
        .collect();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut normal = |count: usize| -> Vec<f32> {
        (0..count)
            .map(|_| rng.sample::<f32, _>(StandardNormal))
            .collect()
    };
    let (z, u, noise) = (normal(n * dz), normal(n * du), normal(n * dz));
    let mut z_pred = Vec::with_capacity(n * dz);
    for i in 0..n {
        let x: Vec<f32> = z[i * dz..(i + 1) * dz]
            .iter()
            .chain(&u[i * du..(i + 1) * du])
            .copied()
            .collect();
        let drive = x[0] + if du > 0 { x[dz] } else { 0.0 };
        let sigma = 0.1 + 0.4 / (1.0 + (-drive).exp());
        for k in 0..dz {
            let h: f32 = (0..din).map(|j| x[j] * a[j * dz + k]).sum();
            z_pred.push(h.tanh() + sigma * noise[i * dz + k]);
        }
    }
    Set {
        n,
        dz,
        du,
        z,
        u,
        z_pred,
    }
}

/// Training rows, and held-out rows (each repeated DRAWS times) with a flow
/// time `s` each and noise `eps` (Dz each) for the flow-matching loss.
pub struct Data {
    pub train: Set,
    pub held: Set,
    pub s: Vec<f32>,
    pub eps: Vec<f32>,
}

impl Data {
    pub fn new(n: usize, dz: usize, du: usize) -> Data {
        let unique = structured(HELD_ROWS, dz, du, 11);
        let rows: Vec<usize> = (0..HELD_ROWS * DRAWS).map(|i| i / DRAWS).collect();
        let mut rng = StdRng::seed_from_u64(12);
        Data {
            train: structured(n, dz, du, 10),
            held: unique.rows(&rows),
            s: (0..rows.len()).map(|_| rng.gen()).collect(),
            eps: (0..rows.len() * dz)
                .map(|_| rng.sample(StandardNormal))
                .collect(),
        }
    }

    /// The rows for the JAX reference, under the keys it reads.
    pub fn write(&self, path: &Path) {
        let mut npz = NpzWriter::new(std::fs::File::create(path).unwrap());
        let mut add = |key: &str, v: &[f32], cols: usize| {
            let a = Array2::from_shape_vec((v.len() / cols, cols), v.to_vec()).unwrap();
            npz.add_array(key, &a).unwrap();
        };
        let (t, h) = (&self.train, &self.held);
        add("z", &t.z, t.dz);
        add("u", &t.u, t.du);
        add("z_pred", &t.z_pred, t.dz);
        add("hz", &h.z, h.dz);
        add("hu", &h.u, h.du);
        add("hz_pred", &h.z_pred, h.dz);
        add("eps", &self.eps, h.dz);
        npz.add_array("s", &Array1::from(self.s.clone())).unwrap();
        npz.finish().unwrap();
    }
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1).max(1) as f64;
    (m, var.sqrt())
}

/// Each side's held-out loss, one a seed.
pub struct Comparison {
    pub ours: Vec<f64>,
    /// None when the JAX reference could not run (why is on stderr).
    pub jax: Option<Vec<f64>>,
}

/// `ours(data, seed)` (a fit and its held-out loss) for each seed, and the
/// JAX reference (`jax_args(file, seed)`, FILE holding `data`) for the same
/// seeds.
pub fn compare(
    d: &Data,
    ours: impl Fn(&Data, u64) -> f64,
    jax_args: impl Fn(&str, u64) -> Vec<String>,
) -> Comparison {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("heldout.npz");
    d.write(&file);
    let ours = (0..SEEDS).map(|seed| ours(d, seed)).collect();
    let jax = (0..SEEDS)
        .map(|seed| {
            let args = jax_args(file.to_str().unwrap(), seed);
            crate::python_reference("bench_surrogates_reference.py", &args)?["loss"].as_f64()
        })
        .collect();
    Comparison { ours, jax }
}

impl std::fmt::Display for Comparison {
    /// Both sides' mean and standard deviation over the seeds, and the
    /// difference of means against MARGIN times JAX's.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (m, sd) = mean_sd(&self.ours);
        write!(f, "oodtool {m:.4} (sd {sd:.4})")?;
        let Some(jax) = &self.jax else {
            return write!(f, "   (no JAX reference: set OODTOOL_PYTHON)");
        };
        let (jm, jsd) = mean_sd(jax);
        write!(
            f,
            "   jax {jm:.4} (sd {jsd:.4})   difference {:+.4}, {:+.1}% of JAX's (limit +{:.0}%: {})",
            m - jm,
            100.0 * (m - jm) / jm.abs(),
            100.0 * MARGIN,
            if m - jm <= MARGIN * jm.abs() { "met" } else { "not met" }
        )
    }
}
