//! Training an [`Mlp`]: backpropagation written out over sgemm, and AdamW.
//!
//! A batch is cut into blocks of [`BLOCK_ROWS`] rows. Each block runs its
//! forward and backward pass on its own (on whichever of `threads` threads
//! is free), and
//! the blocks' gradients are summed in block order, so the weights a run
//! ends with do not depend on the number of threads. The loss is the mean
//! of per-row terms; the caller gives its gradient with respect to the
//! network's output (see [`Trainer::step`]).

use crate::gemm::{sgemm, View};
use crate::{vexp, Mlp};
use std::sync::Mutex;

/// The rows of one block: a batch of 256 keeps two threads busy, and sgemm
/// runs near its peak (at 64 rows a block it is about 15% slower here).
pub const BLOCK_ROWS: usize = 128;

/// AdamW as candle and optax define it (bias-corrected moments, eps added to
/// the root), with the weight decay at 0, as the surrogates train.
#[derive(Debug, Clone, Copy)]
struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f32,
    t: i32,
}

/// One block's activations, output and gradient.
#[derive(Debug, Default)]
struct Block {
    /// The output of each hidden layer after SiLU, and its logistic.
    acts: Vec<Vec<f32>>,
    sigs: Vec<Vec<f32>>,
    out: Vec<f32>,
    delta: Vec<f32>,
    back: Vec<f32>,
    /// Per layer: the gradient of the weights [n_in, n_out] and bias.
    grads: Vec<(Vec<f32>, Vec<f32>)>,
}

pub struct Trainer {
    mlp: Mlp,
    adam: Adam,
    /// Per layer: first and second moments of the weights, then the bias.
    moments: Vec<[Vec<f32>; 4]>,
    blocks: Vec<Block>,
    threads: usize,
}

impl Trainer {
    /// AdamW at `learning_rate` from the weights of `mlp`, the blocks of a
    /// batch shared among `threads` threads (at least 1).
    pub fn new(mlp: Mlp, learning_rate: f64, threads: usize) -> Trainer {
        let moments = mlp
            .layers
            .iter()
            .map(|l| {
                let (w, b) = (l.w.len(), l.b.len());
                [vec![0.0; w], vec![0.0; w], vec![0.0; b], vec![0.0; b]]
            })
            .collect();
        Trainer {
            mlp,
            adam: Adam {
                lr: learning_rate,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                t: 0,
            },
            moments,
            blocks: Vec::new(),
            threads: threads.max(1),
        }
    }

    /// The current weights.
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// One AdamW step on the mean loss over the `n` rows of `x` [n, n_in].
    /// `loss_grad(out, first, dout)` is given the network's output for the
    /// rows `first..first + out.len() / n_out` of the batch and writes into
    /// `dout` the gradient of the batch's loss with respect to it (so it
    /// divides by the batch's size itself). It is called from several
    /// threads at once, on disjoint rows.
    pub fn step<F>(&mut self, x: &[f32], n: usize, loss_grad: &F)
    where
        F: Fn(&[f32], usize, &mut [f32]) + Sync,
    {
        let n_in = self.mlp.layers[0].n_in;
        assert_eq!(x.len(), n * n_in, "a batch of {n} rows of {n_in}");
        if n == 0 {
            return;
        }
        let n_blocks = n.div_ceil(BLOCK_ROWS);
        if self.blocks.len() < n_blocks {
            self.blocks.resize_with(n_blocks, Block::default);
        }
        let mlp = &self.mlp;
        let run = |i: usize, b: &mut Block| {
            let first = i * BLOCK_ROWS;
            let rows = BLOCK_ROWS.min(n - first);
            let xb = &x[first * n_in..(first + rows) * n_in];
            forward(mlp, xb, rows, b);
            b.delta.resize(b.out.len(), 0.0);
            loss_grad(&b.out, first, &mut b.delta);
            backward(mlp, xb, rows, b);
        };
        // Each thread takes the next block when it finishes one, so that a
        // thread that wakes late (the pool's threads sleep between steps) or
        // runs slow takes fewer.
        let queue = Mutex::new(
            self.blocks[..n_blocks]
                .iter_mut()
                .enumerate()
                .rev()
                .collect::<Vec<_>>(),
        );
        let work = || loop {
            let next = queue.lock().map(|mut q| q.pop()).ok().flatten();
            match next {
                Some((i, b)) => run(i, b),
                None => break,
            }
        };
        let workers = 0..self.threads.min(n_blocks);
        crate::parallel::run_jobs(workers, |_| {
            work();
            Ok(())
        })
        .expect("a training thread panicked");
        let blocks = &mut self.blocks[..n_blocks];
        let (head, rest) = blocks.split_at_mut(1);
        let total = &mut head[0].grads;
        vexp::wide(|| {
            for b in rest.iter() {
                for ((tw, tb), (w, bias)) in total.iter_mut().zip(&b.grads) {
                    tw.iter_mut().zip(w).for_each(|(t, g)| *t += g);
                    tb.iter_mut().zip(bias).for_each(|(t, g)| *t += g);
                }
            }
        });
        self.adam.t += 1;
        let a = self.adam;
        let scale_m = (1.0 / (1.0 - a.beta1.powi(a.t))) as f32;
        let scale_v = (1.0 / (1.0 - a.beta2.powi(a.t))) as f32;
        let (b1, b2, lr) = (a.beta1 as f32, a.beta2 as f32, a.lr as f32);
        let update = |theta: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]| {
            vexp::wide(|| {
                for (((p, &g), m), v) in theta.iter_mut().zip(g).zip(m).zip(v) {
                    *m = *m * b1 + g * (1.0 - b1);
                    *v = *v * b2 + g * g * (1.0 - b2);
                    let (m_hat, v_hat) = (*m * scale_m, *v * scale_v);
                    *p -= m_hat / (v_hat.sqrt() + a.eps) * lr;
                }
            })
        };
        for ((l, (gw, gb)), [mw, vw, mb, vb]) in self
            .mlp
            .layers
            .iter_mut()
            .zip(total.iter())
            .zip(&mut self.moments)
        {
            update(&mut l.w, gw, mw, vw);
            update(&mut l.b, gb, mb, vb);
        }
    }
}

/// The block's forward pass, keeping what the backward pass needs.
fn forward(mlp: &Mlp, x: &[f32], rows: usize, b: &mut Block) {
    let hidden = mlp.layers.len() - 1;
    b.acts.resize_with(hidden, Vec::new);
    b.sigs.resize_with(hidden, Vec::new);
    for (li, l) in mlp.layers.iter().enumerate() {
        let (done, rest) = b.acts.split_at_mut(li.min(hidden));
        let src = if li == 0 { x } else { &done[li - 1] };
        let dst = if li == hidden {
            &mut b.out
        } else {
            &mut rest[0]
        };
        l.apply(src, rows, dst);
        if li < hidden {
            vexp::silu_keep(dst, &mut b.sigs[li]);
        }
    }
}

/// The block's backward pass from `b.delta`, the loss gradient at the
/// output, into `b.grads`.
fn backward(mlp: &Mlp, x: &[f32], rows: usize, b: &mut Block) {
    b.grads.resize_with(mlp.layers.len(), Default::default);
    for (li, l) in mlp.layers.iter().enumerate().rev() {
        let src = if li == 0 { x } else { &b.acts[li - 1] };
        let (gw, gb) = &mut b.grads[li];
        gw.resize(l.w.len(), 0.0);
        sgemm(
            View::rows(src, rows, l.n_in).t(),
            View::rows(&b.delta, rows, l.n_out),
            0.0,
            gw,
        );
        gb.clear();
        gb.resize(l.n_out, 0.0);
        for r in b.delta.chunks_exact(l.n_out) {
            gb.iter_mut().zip(r).for_each(|(g, d)| *g += d);
        }
        if li == 0 {
            break;
        }
        b.back.resize(rows * l.n_in, 0.0);
        sgemm(
            View::rows(&b.delta, rows, l.n_out),
            View::rows(&l.w, l.n_in, l.n_out).t(),
            0.0,
            &mut b.back,
        );
        // SiLU'(p) = s + a (1 - s), with s the logistic of p and a = p s.
        let (a, s) = (&b.acts[li - 1], &b.sigs[li - 1]);
        vexp::wide(|| {
            for ((d, &a), &s) in b.back.iter_mut().zip(a).zip(s) {
                *d *= s + a * (1.0 - s);
            }
        });
        std::mem::swap(&mut b.delta, &mut b.back);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::StdRng, Rng, SeedableRng};

    fn mse_grad(t: &[f32], n_total: usize) -> impl Fn(&[f32], usize, &mut [f32]) + Sync + '_ {
        move |out: &[f32], first: usize, d: &mut [f32]| {
            let w = t.len() / n_total;
            let scale = 2.0 / t.len() as f32;
            for (k, (d, o)) in d.iter_mut().zip(out).enumerate() {
                *d = scale * (o - t[first * w + k]);
            }
        }
    }

    fn mse(mlp: &Mlp, x: &[f32], t: &[f32], n: usize) -> f64 {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let out = mlp.forward(x, n, &mut a, &mut b);
        out.iter()
            .zip(t)
            .map(|(o, t)| f64::from(o - t).powi(2))
            .sum::<f64>()
            / t.len() as f64
    }

    /// The weight gradient of the first step equals the difference quotient
    /// of the loss: Adam's first step moves each weight by -lr sign(g), so
    /// the step's direction is checked against central differences.
    #[test]
    fn the_gradient_matches_central_differences() {
        let mut rng = StdRng::seed_from_u64(5);
        let (n, din, dout) = (150, 6, 3);
        let mlp = Mlp::init(&[din, 9, 7, dout], &mut rng);
        let x: Vec<f32> = (0..n * din).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let t: Vec<f32> = (0..n * dout).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut tr = Trainer::new(mlp.clone(), 1e-3, 2);
        tr.step(&x, n, &mse_grad(&t, n));
        let g = &tr.blocks[0].grads;
        for (li, l) in mlp.layers.iter().enumerate() {
            for wi in [0, l.w.len() / 2, l.w.len() - 1] {
                let h = 1e-2f32;
                let (mut up, mut down) = (mlp.clone(), mlp.clone());
                up.layers[li].w[wi] += h;
                down.layers[li].w[wi] -= h;
                let numeric = (mse(&up, &x, &t, n) - mse(&down, &x, &t, n)) / (2.0 * f64::from(h));
                let got = f64::from(g[li].0[wi]);
                assert!(
                    (got - numeric).abs() <= 2e-3 * numeric.abs().max(1e-2),
                    "layer {li} weight {wi}: {got} vs {numeric}"
                );
            }
            let bi = l.b.len() / 2;
            let (mut up, mut down) = (mlp.clone(), mlp.clone());
            up.layers[li].b[bi] += 1e-2;
            down.layers[li].b[bi] -= 1e-2;
            let numeric = (mse(&up, &x, &t, n) - mse(&down, &x, &t, n)) / 2e-2;
            let got = f64::from(g[li].1[bi]);
            assert!((got - numeric).abs() <= 2e-3 * numeric.abs().max(1e-2));
        }
    }

    #[test]
    fn training_lowers_the_loss_and_the_weights_do_not_depend_on_the_threads() {
        let mut rng = StdRng::seed_from_u64(6);
        let (n, din) = (300, 4);
        let mlp = Mlp::init(&[din, 32, 32, 1], &mut rng);
        let x: Vec<f32> = (0..n * din).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let t: Vec<f32> = x
            .chunks(din)
            .map(|r| (r[0] * 3.0).sin() + r[1] * r[2])
            .collect();
        let before = mse(&mlp, &x, &t, n);
        let mut runs = Vec::new();
        for threads in [1, 2, 3] {
            let mut tr = Trainer::new(mlp.clone(), 1e-2, threads);
            for _ in 0..200 {
                tr.step(&x, n, &mse_grad(&t, n));
            }
            runs.push(tr.mlp().clone());
        }
        let after = mse(&runs[0], &x, &t, n);
        assert!(after < 0.2 * before, "{before} -> {after}");
        assert_eq!(runs[0], runs[1]);
        assert_eq!(runs[0], runs[2]);
    }
}
