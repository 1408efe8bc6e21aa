//! Finite differences of a graph's outputs along a control direction, with
//! the round-off they carry: the sensitivity estimate (when a bundle has no
//! JVP graph) and the JVP check both take their derivatives from here.

use super::Bundle;
use crate::Result;

pub(crate) type Outputs<'f> =
    dyn FnMut(&mut Bundle, usize, &[f32], &[f32]) -> Result<Vec<f32>> + 'f;

/// A finite-difference derivative, per row.
pub(crate) struct Differences {
    pub tangent: Vec<f32>,
    /// sum_k |c_k| ||F(u_k)|| over the stencil's coefficients c_k and
    /// evaluations F(u_k): times the outputs' relative round-off, the
    /// round-off the difference carries (it grows as 1/h).
    pub spread: Vec<f64>,
}

/// Central differences of `f` along v with step `h`; a row where one side
/// would leave the control bounds takes the one-sided second-order
/// difference on the other side, so it stays inside them.
pub(crate) fn finite_difference(
    bundle: &mut Bundle,
    n: usize,
    z: &[f32],
    u: &[f32],
    v: &[f32],
    h: f32,
    f: &mut Outputs<'_>,
) -> Result<Differences> {
    let c = bundle.manifest.control.clone();
    let du = c.dim;
    let shifted = |s: f32| -> Vec<f32> { u.iter().zip(v).map(|(a, b)| a + s * b).collect() };
    let f_plus = f(bundle, n, z, &shifted(h))?;
    let f_minus = f(bundle, n, z, &shifted(-h))?;
    let dz = bundle.dz();
    let norm = |a: &[f32], i: usize| -> f64 {
        a[i * dz..(i + 1) * dz]
            .iter()
            .map(|x| f64::from(*x).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let mut out = vec![0.0f32; n * dz];
    let mut spread = vec![0.0f64; n];
    let outside = |i: usize, s: f32| {
        (0..du).any(|j| {
            let x = u[i * du + j] + s * v[i * du + j];
            x > c.high[j] || x < c.low[j]
        })
    };
    let mut one_sided: Vec<(usize, f32)> = Vec::new();
    for i in 0..n {
        match (outside(i, h), outside(i, -h)) {
            (true, false) => one_sided.push((i, -1.0)),
            (false, true) => one_sided.push((i, 1.0)),
            _ => {
                for d in 0..dz {
                    out[i * dz + d] = (f_plus[i * dz + d] - f_minus[i * dz + d]) / (2.0 * h);
                }
                spread[i] = (norm(&f_plus, i) + norm(&f_minus, i)) / (2.0 * f64::from(h));
            }
        }
    }
    if !one_sided.is_empty() {
        // (-3 F(u) + 4 F(u + s h v) - F(u + 2 s h v)) / (2 s h), rows at a bound only.
        let idx: Vec<usize> = one_sided.iter().map(|(i, _)| *i).collect();
        let rows = |a: &[f32], w: usize| -> Vec<f32> {
            idx.iter()
                .flat_map(|&i| a[i * w..(i + 1) * w].to_vec())
                .collect()
        };
        let (zs, us, vs) = (rows(z, dz), rows(u, du), rows(v, du));
        let step = |k: f32| -> Vec<f32> {
            one_sided
                .iter()
                .enumerate()
                .flat_map(|(r, (_, s))| (0..du).map(move |j| (r, j, *s)))
                .map(|(r, j, s)| us[r * du + j] + k * s * h * vs[r * du + j])
                .collect()
        };
        let m = idx.len();
        let f0 = f(bundle, m, &zs, &us)?;
        let f1 = f(bundle, m, &zs, &step(1.0))?;
        let f2 = f(bundle, m, &zs, &step(2.0))?;
        for (r, (i, s)) in one_sided.iter().enumerate() {
            for d in 0..dz {
                let k = r * dz + d;
                out[i * dz + d] = (-3.0 * f0[k] + 4.0 * f1[k] - f2[k]) / (2.0 * s * h);
            }
            spread[*i] =
                (3.0 * norm(&f0, r) + 4.0 * norm(&f1, r) + norm(&f2, r)) / (2.0 * f64::from(h));
        }
    }
    Ok(Differences {
        tangent: out,
        spread,
    })
}
