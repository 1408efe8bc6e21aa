//! Training one member by Gaussian negative log-likelihood with candle's
//! autodiff and AdamW, with early stopping on the held-out part.

use candle_core::{Device, Tensor};
use candle_nn::Optimizer;
use oodtool_sdk::PluginError;
use rand::{rngs::StdRng, seq::SliceRandom};

use crate::EnsembleConfig;
use oodtool_mlp::{floored, EarlyStopping, Mlp, Params};

/// Standardized training data: inputs (z, u) and targets z_pred, row-major.
pub struct Data {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub din: usize,
    pub dz: usize,
}

fn err(e: candle_core::Error) -> PluginError {
    PluginError::fit(format!("candle: {e}"))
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

/// floor + softplus(raw - floor), stable for large |raw - floor|.
fn soft_floor(raw: &Tensor, floor: f64) -> candle_core::Result<Tensor> {
    let x = raw.affine(1.0, -floor)?;
    let softplus = (x.relu()? + x.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?)?;
    softplus.affine(1.0, floor)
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
    let dev = Device::Cpu;
    let params = Params::new(&mlp, &dev).map_err(err)?;
    let mut opt = params.optimizer(cfg.learning_rate).map_err(err)?;
    let dz = data.dz;
    let floor = f64::from(cfg.min_log_var);
    let mut order = train.to_vec();
    let mut best = mlp;
    let mut stopping = EarlyStopping::new(cfg.patience);
    for epoch in 0..cfg.epochs {
        order.shuffle(rng);
        for chunk in order.chunks(cfg.batch) {
            let x = Tensor::from_vec(
                rows(&data.x, data.din, chunk),
                (chunk.len(), data.din),
                &dev,
            )
            .map_err(err)?;
            let y =
                Tensor::from_vec(rows(&data.y, dz, chunk), (chunk.len(), dz), &dev).map_err(err)?;
            let loss = (|| {
                let out = params.forward(&x)?;
                let mean = out.narrow(1, 0, dz)?;
                let log_var = soft_floor(&out.narrow(1, dz, dz)?, floor)?;
                let sq = (y.clone() - mean)?.sqr()?;
                let nll = (log_var.clone() + (sq * log_var.neg()?.exp()?)?)?;
                nll.affine(0.5, 0.0)?.mean_all()
            })()
            .map_err(err)?;
            opt.backward_step(&loss).map_err(err)?;
        }
        let current = params.to_mlp().map_err(err)?;
        // Without a held-out part the last epoch's weights are kept.
        let keep = held_out.is_empty()
            || stopping
                .observe(nll(&current, data, held_out, cfg.min_log_var), epoch)
                .map_err(PluginError::fit)?;
        if keep {
            best = current;
        }
        epoch_done(epoch)?;
        if stopping.should_stop() {
            break;
        }
    }
    Ok(best)
}
