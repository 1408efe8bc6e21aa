//! Training the vector field by the flow-matching regression.

use oodtool_mlp::{EarlyStopping, Mlp, Trainer};
use oodtool_sdk::PluginError;
use rand::{rngs::StdRng, seq::SliceRandom, Rng};
use rand_distr::StandardNormal;

use crate::FmConfig;

/// Standardized conditioning (z, u) [n, dc] and targets z_pred [n, dz].
pub struct Data {
    pub c: Vec<f32>,
    pub y: Vec<f32>,
    pub dz: usize,
    pub dc: usize,
}

/// Appends the input (y_s, s, c) and the target eps - y of one row, with
/// y_s = (1 - s) y + s eps.
pub fn push_example(
    y: &[f32],
    c: &[f32],
    s: f32,
    eps: &[f32],
    x: &mut Vec<f32>,
    target: &mut Vec<f32>,
) {
    x.extend(y.iter().zip(eps).map(|(a, e)| (1.0 - s) * a + s * e));
    x.push(s);
    x.extend_from_slice(c);
    target.extend(y.iter().zip(eps).map(|(a, e)| e - a));
}

/// Inputs (y_s, s, c) and targets eps - z_pred for the rows `idx`, with
/// fresh s and eps from `rng`.
fn batch(data: &Data, idx: &[usize], rng: &mut StdRng) -> (Vec<f32>, Vec<f32>) {
    let (dz, dc) = (data.dz, data.dc);
    let mut x = Vec::with_capacity(idx.len() * (dz + 1 + dc));
    let mut target = Vec::with_capacity(idx.len() * dz);
    for &i in idx {
        let s: f32 = rng.gen();
        let eps: Vec<f32> = (0..dz).map(|_| rng.sample(StandardNormal)).collect();
        let (y, c) = (&data.y[i * dz..(i + 1) * dz], &data.c[i * dc..(i + 1) * dc]);
        push_example(y, c, s, &eps, &mut x, &mut target);
    }
    (x, target)
}

/// The mean squared error of the field on the inputs `x` against `t`.
pub fn loss(field: &Mlp, x: &[f32], t: &[f32], n: usize) -> f64 {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let out = field.forward(x, n, &mut a, &mut b);
    let sum: f64 = out
        .iter()
        .zip(t)
        .map(|(o, t)| f64::from(o - t).powi(2))
        .sum();
    sum / t.len().max(1) as f64
}

/// The gradient of the batch's mean squared error, for the rows from
/// `first` on.
fn mse_grad(t: &[f32], dz: usize) -> impl Fn(&[f32], usize, &mut [f32]) + Sync + '_ {
    let scale = 2.0 / t.len() as f32;
    move |out: &[f32], first: usize, d: &mut [f32]| {
        let t = &t[first * dz..first * dz + out.len()];
        for ((d, o), t) in d.iter_mut().zip(out).zip(t) {
            *d = scale * (o - t);
        }
    }
}

pub fn train(
    init: Mlp,
    data: &Data,
    cfg: &FmConfig,
    threads: usize,
    rng: &mut StdRng,
    epoch_done: &mut dyn FnMut(usize) -> Result<(), PluginError>,
) -> Result<Mlp, PluginError> {
    let n = data.y.len() / data.dz;
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(rng);
    let n_held = (cfg.holdout * n as f64).round() as usize;
    let (held, rest) = idx.split_at(n_held);
    // A fixed draw of (s, eps) for the held-out loss, so epochs compare.
    let held_batch = batch(data, held, rng);
    let mut trainer = Trainer::new(init, cfg.learning_rate, threads);
    let mut order = rest.to_vec();
    let mut best = None;
    let mut stopping = EarlyStopping::new(cfg.patience);
    for epoch in 0..cfg.epochs {
        order.shuffle(rng);
        for chunk in order.chunks(cfg.batch) {
            let (x, t) = batch(data, chunk, rng);
            trainer.step(&x, chunk.len(), &mse_grad(&t, data.dz));
        }
        let keep = held.is_empty()
            || stopping
                .observe(
                    loss(trainer.mlp(), &held_batch.0, &held_batch.1, held.len()),
                    epoch,
                )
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
