//! A member's network as plain weights, with an allocation-free forward pass
//! for scoring; training goes through candle (see `train`).

use rand::{rngs::StdRng, Rng};

#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub n_in: usize,
    pub n_out: usize,
    /// Row-major [n_in, n_out].
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

/// SiLU hidden layers, linear output.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    pub layers: Vec<Layer>,
}

impl Mlp {
    /// Uniform(-1/sqrt(n_in), 1/sqrt(n_in)) weights and biases, from `rng`.
    pub fn init(sizes: &[usize], rng: &mut StdRng) -> Mlp {
        let layers = sizes
            .windows(2)
            .map(|s| {
                let bound = 1.0 / (s[0] as f32).sqrt();
                Layer {
                    n_in: s[0],
                    n_out: s[1],
                    w: (0..s[0] * s[1])
                        .map(|_| rng.gen_range(-bound..bound))
                        .collect(),
                    b: (0..s[1]).map(|_| rng.gen_range(-bound..bound)).collect(),
                }
            })
            .collect();
        Mlp { layers }
    }

    pub fn n_out(&self) -> usize {
        self.layers.last().map_or(0, |l| l.n_out)
    }

    /// Forward pass for `n` rows of `x`; `a` and `b` are scratch buffers
    /// reused between calls. Returns the output, [n, n_out], inside one of them.
    pub fn forward<'s>(
        &self,
        x: &[f32],
        n: usize,
        a: &'s mut Vec<f32>,
        b: &'s mut Vec<f32>,
    ) -> &'s [f32] {
        a.clear();
        a.extend_from_slice(x);
        let last = self.layers.len() - 1;
        let (mut src, mut dst) = (a, b);
        for (li, l) in self.layers.iter().enumerate() {
            dst.clear();
            dst.resize(n * l.n_out, 0.0);
            for r in 0..n {
                let row = &src[r * l.n_in..(r + 1) * l.n_in];
                let out = &mut dst[r * l.n_out..(r + 1) * l.n_out];
                out.copy_from_slice(&l.b);
                for (k, &xk) in row.iter().enumerate() {
                    let wk = &l.w[k * l.n_out..(k + 1) * l.n_out];
                    for (o, &w) in out.iter_mut().zip(wk) {
                        *o += xk * w;
                    }
                }
                if li < last {
                    for o in out.iter_mut() {
                        *o /= 1.0 + (-*o).exp();
                    }
                }
            }
            std::mem::swap(&mut src, &mut dst);
        }
        src
    }
}

/// The soft floor of the log-variance, as in training: floor + softplus(raw - floor).
pub fn floored(raw: f32, floor: f32) -> f32 {
    let x = raw - floor;
    floor + if x > 20.0 { x } else { x.exp().ln_1p() }
}
