//! Training the vector field by the flow-matching regression, with candle.

use candle_core::{Device, Tensor};
use candle_nn::Optimizer;
use oodtool_mlp::{EarlyStopping, Mlp, Params};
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

fn err(e: candle_core::Error) -> PluginError {
    PluginError::fit(format!("candle: {e}"))
}

/// Inputs (y_s, s, c) and targets eps - z_pred for the rows `idx`, with
/// fresh s and eps from `rng`.
fn batch(data: &Data, idx: &[usize], rng: &mut StdRng) -> (Vec<f32>, Vec<f32>) {
    let (dz, dc) = (data.dz, data.dc);
    let mut x = Vec::with_capacity(idx.len() * (dz + 1 + dc));
    let mut target = Vec::with_capacity(idx.len() * dz);
    for &i in idx {
        let s: f32 = rng.gen();
        let y = &data.y[i * dz..(i + 1) * dz];
        let eps: Vec<f32> = (0..dz).map(|_| rng.sample(StandardNormal)).collect();
        x.extend(y.iter().zip(&eps).map(|(a, e)| (1.0 - s) * a + s * e));
        x.push(s);
        x.extend_from_slice(&data.c[i * dc..(i + 1) * dc]);
        target.extend(y.iter().zip(&eps).map(|(a, e)| e - a));
    }
    (x, target)
}

fn loss(
    params: &Params,
    x: Vec<f32>,
    t: Vec<f32>,
    n: usize,
    din: usize,
    dz: usize,
    dev: &Device,
) -> candle_core::Result<Tensor> {
    let x = Tensor::from_vec(x, (n, din), dev)?;
    let t = Tensor::from_vec(t, (n, dz), dev)?;
    (params.forward(&x)? - t)?.sqr()?.mean_all()
}

pub fn train(
    init: Mlp,
    data: &Data,
    cfg: &FmConfig,
    rng: &mut StdRng,
    epoch_done: &mut dyn FnMut(usize) -> Result<(), PluginError>,
) -> Result<Mlp, PluginError> {
    let dev = Device::Cpu;
    let n = data.y.len() / data.dz;
    let din = data.dz + 1 + data.dc;
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(rng);
    let n_held = (cfg.holdout * n as f64).round() as usize;
    let (held, rest) = idx.split_at(n_held);
    // A fixed draw of (s, eps) for the held-out loss, so epochs compare.
    let held_batch = batch(data, held, rng);
    let params = Params::new(&init, &dev).map_err(err)?;
    let mut opt = params.optimizer(cfg.learning_rate).map_err(err)?;
    let mut order = rest.to_vec();
    let mut best = init;
    let mut stopping = EarlyStopping::new(cfg.patience);
    for epoch in 0..cfg.epochs {
        order.shuffle(rng);
        for chunk in order.chunks(cfg.batch) {
            let (x, t) = batch(data, chunk, rng);
            let l = loss(&params, x, t, chunk.len(), din, data.dz, &dev).map_err(err)?;
            opt.backward_step(&l).map_err(err)?;
        }
        if held.is_empty() {
            best = params.to_mlp().map_err(err)?;
        } else {
            let l = loss(
                &params,
                held_batch.0.clone(),
                held_batch.1.clone(),
                held.len(),
                din,
                data.dz,
                &dev,
            )
            .and_then(|l| l.to_scalar::<f32>())
            .map_err(err)?;
            if stopping
                .observe(f64::from(l), epoch)
                .map_err(PluginError::fit)?
            {
                best = params.to_mlp().map_err(err)?;
            }
        }
        epoch_done(epoch)?;
        if stopping.should_stop() {
            break;
        }
    }
    Ok(best)
}
