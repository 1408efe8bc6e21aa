//! The network as plain weights, with an allocation-free forward pass for
//! scoring; training is in `trainer`.

use rand::{rngs::StdRng, Rng};

use crate::gemm::{sgemm, View};
use crate::vexp;

#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub n_in: usize,
    pub n_out: usize,
    /// Row-major [n_in, n_out].
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

impl Layer {
    /// `out` = `x` [rows, n_in] . w + b, [rows, n_out].
    pub fn apply(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        affine(x, rows, &self.w, &self.b, out);
    }
}

/// `out` = `x` [rows, n_in] . `w` [n_in, n_out] + `b` [n_out], row-major,
/// n_out being `b`'s length: a layer, or a slice of a layer's rows.
pub fn affine(x: &[f32], rows: usize, w: &[f32], b: &[f32], out: &mut Vec<f32>) {
    let n_out = b.len();
    let n_in = w.len().checked_div(n_out).unwrap_or(0);
    out.clear();
    for _ in 0..rows {
        out.extend_from_slice(b);
    }
    sgemm(
        View::rows(x, rows, n_in),
        View::rows(w, n_in, n_out),
        1.0,
        out,
    );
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
        forward_layers(&self.layers, x, n, a, b)
    }
}

/// The forward pass through `layers` (SiLU between them, none after the
/// last), as [`Mlp::forward`].
pub fn forward_layers<'s>(
    layers: &[Layer],
    x: &[f32],
    n: usize,
    a: &'s mut Vec<f32>,
    b: &'s mut Vec<f32>,
) -> &'s [f32] {
    a.clear();
    a.extend_from_slice(x);
    let last = layers.len().saturating_sub(1);
    let (mut src, mut dst) = (a, b);
    for (li, l) in layers.iter().enumerate() {
        l.apply(src, n, dst);
        if li < last {
            vexp::silu(dst);
        }
        std::mem::swap(&mut src, &mut dst);
    }
    src
}

impl Mlp {
    /// Forward pass of one row with a forward-mode tangent: returns the
    /// output and J t, the Jacobian of the output times `t` (the input
    /// tangent). `bufs` are four scratch buffers reused between calls.
    pub fn forward_tangent<'s>(
        &self,
        x: &[f32],
        t: &[f32],
        bufs: &'s mut [Vec<f32>; 4],
    ) -> (&'s [f32], &'s [f32]) {
        let [xa, ta, xb, tb] = bufs;
        xa.clear();
        xa.extend_from_slice(x);
        ta.clear();
        ta.extend_from_slice(t);
        let last = self.layers.len() - 1;
        let (mut xs, mut ts, mut xd, mut td) = (xa, ta, xb, tb);
        for (li, l) in self.layers.iter().enumerate() {
            xd.clear();
            xd.extend_from_slice(&l.b);
            td.clear();
            td.resize(l.n_out, 0.0);
            for k in 0..l.n_in {
                let wk = &l.w[k * l.n_out..(k + 1) * l.n_out];
                let (xk, tk) = (xs[k], ts[k]);
                for ((o, d), &w) in xd.iter_mut().zip(td.iter_mut()).zip(wk) {
                    *o += xk * w;
                    *d += tk * w;
                }
            }
            if li < last {
                for (o, d) in xd.iter_mut().zip(td.iter_mut()) {
                    let sig = 1.0 / (1.0 + (-*o).exp());
                    *d *= sig * (1.0 + *o * (1.0 - sig));
                    *o *= sig;
                }
            }
            std::mem::swap(&mut xs, &mut xd);
            std::mem::swap(&mut ts, &mut td);
        }
        (xs, ts)
    }
}

/// The soft floor of the log-variance, as in training: floor + softplus(raw - floor).
pub fn floored(raw: f32, floor: f32) -> f32 {
    let x = raw - floor;
    floor + if x > 20.0 { x } else { x.exp().ln_1p() }
}
