//! The proxy score on the CPU, for the training rows scored at fit (the
//! novelty amount), so that fitting never needs ONNX Runtime. It takes the
//! graph's shortcuts (`graph`): the (z, u) part of the first layer computed
//! once, each step's s entering as a bias. The rows are split between
//! threads, each scoring its own rows, so the scores do not depend on the
//! number of threads.

use oodtool_mlp::gemm::{sgemm, View};
use oodtool_mlp::{affine, forward_layers, vexp, Mlp};
use oodtool_sdk::PluginError;

/// 0.5 ||y_L||^2 of each row of `y` [n, dz] given `cond` [n, dc], both
/// standardized, after `steps` Euler steps of the field.
pub fn scores(
    field: &Mlp,
    y: &[f32],
    cond: &[f32],
    dz: usize,
    steps: usize,
    threads: usize,
) -> Result<Vec<f32>, PluginError> {
    let n = y.len() / dz;
    let mut out = vec![0.0; n];
    if n == 0 {
        return Ok(out);
    }
    let dc = cond.len() / n;
    let rows = n.div_ceil(threads.max(1));
    let jobs = out
        .chunks_mut(rows)
        .zip(y.chunks(rows * dz))
        .zip(cond.chunks(rows * dc));
    oodtool_mlp::parallel::run_jobs(jobs, |((o, y), c)| {
        score_rows(field, y, c, dz, steps, o);
        Ok(())
    })?;
    Ok(out)
}

fn score_rows(field: &Mlp, y0: &[f32], cond: &[f32], dz: usize, steps: usize, out: &mut [f32]) {
    let n = out.len();
    let first = &field.layers[0];
    let width = first.n_out;
    let (w_y, rest) = first.w.split_at(dz * width);
    let (w_s, w_c) = rest.split_at(width);
    let mut c_part = Vec::new();
    affine(cond, n, w_c, &first.b, &mut c_part);
    let h = 1.0 / steps as f32;
    let mut y = y0.to_vec();
    let (mut pre, mut a, mut b) = (Vec::new(), Vec::new(), Vec::new());
    for l in 0..steps {
        let s = l as f32 * h;
        pre.clear();
        for r in c_part.chunks_exact(width) {
            pre.extend(r.iter().zip(w_s).map(|(c, w)| c + s * w));
        }
        sgemm(
            View::rows(&y, n, dz),
            View::rows(w_y, dz, width),
            1.0,
            &mut pre,
        );
        vexp::silu(&mut pre);
        let v = forward_layers(&field.layers[1..], &pre, n, &mut a, &mut b);
        for (yk, vk) in y.iter_mut().zip(v) {
            *yk += h * vk;
        }
    }
    for (o, r) in out.iter_mut().zip(y.chunks_exact(dz)) {
        *o = 0.5 * r.iter().map(|v| v * v).sum::<f32>();
    }
}
