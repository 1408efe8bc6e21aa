//! Training one member by Gaussian negative log-likelihood with AdamW, with
//! early stopping on the held-out part.

use oodtool_sdk::PluginError;
use rand::{rngs::StdRng, seq::SliceRandom};

use crate::EnsembleConfig;
use oodtool_mlp::{floored, EarlyStopping, Mlp, Trainer};

/// Standardized training data: inputs (z, u) and targets z_pred, row-major.
pub struct Data {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub din: usize,
    pub dz: usize,
}

fn rows(v: &[f32], w: usize, idx: &[usize]) -> Vec<f32> {
    idx.iter()
        .flat_map(|&i| v[i * w..(i + 1) * w].iter().copied())
        .collect()
}

/// Mean NLL of `idx` under `mlp`, with the plain forward pass.
pub fn nll(mlp: &Mlp, data: &Data, idx: &[usize], floor: f32) -> f64 {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let dz = data.dz;
    let mut total = 0.0f64;
    for chunk in idx.chunks(1024) {
        let x = rows(&data.x, data.din, chunk);
        let out = mlp.forward(&x, chunk.len(), &mut a, &mut b);
        for (r, &i) in chunk.iter().enumerate() {
            for k in 0..dz {
                let mean = out[r * 2 * dz + k];
                let lv = floored(out[r * 2 * dz + dz + k], floor);
                let e = data.y[i * dz + k] - mean;
                total += 0.5 * f64::from(lv + e * e * (-lv).exp());
            }
        }
    }
    total / (idx.len() * dz) as f64
}

/// The gradient of the batch's mean NLL, 0.5 (lv + e^2 e^-lv) with
/// lv = floor + softplus(raw - floor), with respect to the outputs (mean,
/// raw) of the rows from `first` on. One exponential per value gives both
/// the logistic of raw - floor (softplus') and e^-lv = e^-floor (1 - it).
fn nll_grad(y: &[f32], dz: usize, floor: f32) -> impl Fn(&[f32], usize, &mut [f32]) + Sync + '_ {
    let scale = 1.0 / y.len() as f32;
    let e_floor = (-floor).exp();
    move |out: &[f32], first: usize, d: &mut [f32]| {
        let rows = out.chunks_exact(2 * dz).zip(d.chunks_exact_mut(2 * dz));
        for (r, (o, d)) in rows.enumerate() {
            let y = &y[(first + r) * dz..(first + r + 1) * dz];
            let (mean, raw) = o.split_at(dz);
            let (d_mean, d_raw) = d.split_at_mut(dz);
            for k in 0..dz {
                let x = raw[k] - floor;
                let q = oodtool_mlp::vexp::exp(-x.abs());
                let (s, rest) = if x >= 0.0 {
                    (1.0 / (1.0 + q), q / (1.0 + q))
                } else {
                    (q / (1.0 + q), 1.0 / (1.0 + q))
                };
                let inv_var = e_floor * rest;
                let e = y[k] - mean[k];
                d_mean[k] = -e * inv_var * scale;
                d_raw[k] = 0.5 * (1.0 - e * e * inv_var) * s * scale;
            }
        }
    }
}

/// Trains `mlp` on the rows `train` (with repeats, for a bootstrap sample),
/// stopping early on `held_out`; `epoch_done(e)` is called after each epoch
/// and may stop the run with an error.
pub fn train(
    mlp: Mlp,
    data: &Data,
    train: &[usize],
    held_out: &[usize],
    cfg: &EnsembleConfig,
    rng: &mut StdRng,
    epoch_done: &mut dyn FnMut(usize) -> Result<(), PluginError>,
) -> Result<Mlp, PluginError> {
    let threads = oodtool_mlp::threads(cfg.threads);
    let mut trainer = Trainer::new(mlp, cfg.learning_rate, threads);
    let dz = data.dz;
    let mut order = train.to_vec();
    let mut best = None;
    let mut stopping = EarlyStopping::new(cfg.patience);
    for epoch in 0..cfg.epochs {
        order.shuffle(rng);
        for chunk in order.chunks(cfg.batch) {
            let x = rows(&data.x, data.din, chunk);
            let y = rows(&data.y, dz, chunk);
            trainer.step(&x, chunk.len(), &nll_grad(&y, dz, cfg.min_log_var));
        }
        // Without a held-out part the last epoch's weights are kept.
        let keep = held_out.is_empty()
            || stopping
                .observe(nll(trainer.mlp(), data, held_out, cfg.min_log_var), epoch)
                .map_err(PluginError::fit)?;
        if keep {
            best = Some(trainer.mlp().clone());
        }
        epoch_done(epoch)?;
        if stopping.should_stop() {
            break;
        }
    }
    Ok(best.unwrap_or_else(|| trainer.mlp().clone()))
}
