//! The hand-written backward pass and AdamW of `Trainer` against candle's
//! autodiff and AdamW (an independent implementation): the same
//! initial weights and batches, the two losses the surrogates train, and the
//! networks compared after training.

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use oodtool_mlp::{Layer, Mlp, Trainer};
use rand::{rngs::StdRng, Rng, SeedableRng};

/// One `Var` pair (weights [n_in, n_out], bias [n_out]) per layer.
struct Params {
    vars: Vec<(Var, Var)>,
}

impl Params {
    fn new(mlp: &Mlp, dev: &Device) -> candle_core::Result<Params> {
        let vars = mlp
            .layers
            .iter()
            .map(|l| {
                Ok((
                    Var::from_slice(&l.w, (l.n_in, l.n_out), dev)?,
                    Var::from_slice(&l.b, l.n_out, dev)?,
                ))
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Params { vars })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let last = self.vars.len() - 1;
        let mut h = x.clone();
        for (i, (w, b)) in self.vars.iter().enumerate() {
            h = h.matmul(w.as_tensor())?.broadcast_add(b.as_tensor())?;
            if i < last {
                h = h.silu()?;
            }
        }
        Ok(h)
    }

    fn to_mlp(&self) -> candle_core::Result<Mlp> {
        let layers = self
            .vars
            .iter()
            .map(|(w, b)| {
                let (n_in, n_out) = w.as_tensor().dims2()?;
                Ok(Layer {
                    n_in,
                    n_out,
                    w: w.as_tensor().flatten_all()?.to_vec1()?,
                    b: b.as_tensor().to_vec1()?,
                })
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Mlp { layers })
    }

    fn all(&self) -> Vec<Var> {
        self.vars
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect()
    }

    /// AdamW over every parameter, without weight decay.
    fn optimizer(&self, learning_rate: f64) -> candle_core::Result<AdamW> {
        AdamW::new(
            self.all(),
            ParamsAdamW {
                lr: learning_rate,
                weight_decay: 0.0,
                ..ParamsAdamW::default()
            },
        )
    }
}

const FLOOR: f32 = -8.0;

/// floor + softplus(raw - floor), as the ensemble trained it in candle.
fn soft_floor(raw: &Tensor, floor: f64) -> candle_core::Result<Tensor> {
    let x = raw.affine(1.0, -floor)?;
    let softplus = (x.relu()? + x.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?)?;
    softplus.affine(1.0, floor)
}

#[derive(Clone, Copy)]
enum Loss {
    Mse,
    Nll,
}

fn candle_loss(loss: Loss, out: &Tensor, t: &Tensor, dz: usize) -> candle_core::Result<Tensor> {
    match loss {
        Loss::Mse => (out - t)?.sqr()?.mean_all(),
        Loss::Nll => {
            let mean = out.narrow(1, 0, dz)?;
            let log_var = soft_floor(&out.narrow(1, dz, dz)?, f64::from(FLOOR))?;
            let sq = (t.clone() - mean)?.sqr()?;
            let nll = (log_var.clone() + (sq * log_var.neg()?.exp()?)?)?;
            nll.affine(0.5, 0.0)?.mean_all()
        }
    }
}

/// The loss gradient `Trainer::step` takes, written from the formulas.
fn loss_grad(loss: Loss, t: &[f32], dz: usize) -> impl Fn(&[f32], usize, &mut [f32]) + Sync + '_ {
    let count = t.len() as f32;
    move |out: &[f32], first: usize, d: &mut [f32]| match loss {
        Loss::Mse => {
            for (k, (d, o)) in d.iter_mut().zip(out).enumerate() {
                *d = 2.0 * (o - t[first * dz + k]) / count;
            }
        }
        Loss::Nll => {
            for (r, (o, d)) in out.chunks(2 * dz).zip(d.chunks_mut(2 * dz)).enumerate() {
                for k in 0..dz {
                    let x = f64::from(o[dz + k] - FLOOR);
                    let lv = f64::from(FLOOR) + x.exp().ln_1p();
                    let s = 1.0 / (1.0 + (-x).exp());
                    let e = f64::from(t[(first + r) * dz + k] - o[k]);
                    let inv_var = (-lv).exp();
                    d[k] = (-e * inv_var) as f32 / count;
                    d[dz + k] = (0.5 * (1.0 - e * e * inv_var) * s) as f32 / count;
                }
            }
        }
    }
}

/// Trains one network both ways on the same batches, and returns the
/// largest difference of their outputs on fresh inputs, relative to the
/// outputs' spread, and the two final training losses.
fn train_both(loss: Loss, sizes: &[usize], dz: usize, steps: usize, n: usize) -> (f32, f64, f64) {
    let mut rng = StdRng::seed_from_u64(11);
    let init = Mlp::init(sizes, &mut rng);
    let (din, dout) = (sizes[0], *sizes.last().unwrap());
    let dt = if matches!(loss, Loss::Nll) {
        dout / 2
    } else {
        dout
    };
    let dev = Device::Cpu;
    let params = Params::new(&init, &dev).unwrap();
    let mut opt = params.optimizer(1e-3).unwrap();
    let mut trainer = Trainer::new(init, 1e-3, 2);
    let (mut last_candle, mut last_ours) = (0.0, 0.0);
    for _ in 0..steps {
        let x: Vec<f32> = (0..n * din).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let t: Vec<f32> = x
            .chunks(din)
            .flat_map(|r| (0..dt).map(move |k| (r[k % din] * (k + 1) as f32).sin() * 0.5))
            .collect();
        let xt = Tensor::from_vec(x.clone(), (n, din), &dev).unwrap();
        let tt = Tensor::from_vec(t.clone(), (n, dt), &dev).unwrap();
        let l = candle_loss(loss, &params.forward(&xt).unwrap(), &tt, dz).unwrap();
        last_candle = f64::from(l.to_scalar::<f32>().unwrap());
        opt.backward_step(&l).unwrap();
        let mine = Params::new(trainer.mlp(), &dev).unwrap();
        let lm = candle_loss(loss, &mine.forward(&xt).unwrap(), &tt, dz).unwrap();
        last_ours = f64::from(lm.to_scalar::<f32>().unwrap());
        trainer.step(&x, n, &loss_grad(loss, &t, dt));
    }
    let theirs = params.to_mlp().unwrap();
    let q: Vec<f32> = (0..500 * din).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let (mut a, mut b, mut c, mut d) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let want = theirs.forward(&q, 500, &mut a, &mut b);
    let got = trainer.mlp().forward(&q, 500, &mut c, &mut d);
    let spread = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let worst = got
        .iter()
        .zip(want)
        .fold(0.0f32, |m, (g, w)| m.max((g - w).abs()));
    (worst / spread, last_candle, last_ours)
}

#[test]
fn mse_training_follows_candle() {
    // Batches of 200: three full blocks and a partial one.
    let (diff, theirs, ours) = train_both(Loss::Mse, &[20, 64, 64, 8], 8, 150, 200);
    assert!(diff < 1e-4, "outputs differ by {diff} of their spread");
    assert!(
        (theirs - ours).abs() < 1e-3 * theirs,
        "losses {theirs} and {ours}"
    );
}

#[test]
fn gaussian_nll_training_follows_candle() {
    let (diff, theirs, ours) = train_both(Loss::Nll, &[12, 32, 32, 16], 8, 150, 256);
    assert!(diff < 1e-4, "outputs differ by {diff} of their spread");
    assert!(
        (theirs - ours).abs() < 1e-3 * theirs.abs(),
        "losses {theirs} and {ours}"
    );
}
