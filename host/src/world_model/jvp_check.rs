//! `sensitivity --check-jvp`: is the bundle's JVP graph the derivative of
//! its dynamics graph? Two checks, so that neither a JVP graph of another
//! model with the same signature nor one with the right norms and wrong
//! directions passes:
//!
//! - **primal**: the JVP graph's primal outputs against the dynamics
//!   graph's outputs, per sample (continuous parts by value, categorical
//!   parts by the class each group picks);
//! - **tangents**: per sample and control basis direction e_j, the JVP
//!   tangent J_u F e_j against central finite differences of the dynamics
//!   graph (categorical parts through the JVP graph's probabilities, since
//!   a one-hot mode has no derivative), compared as vectors.
//!
//! A fixed step misreads sharply curved dynamics (an action embedding with
//! a normalisation near u = 0), so a sample that disagrees at step h is
//! measured again at h/2 and reported only when it still disagrees.

use serde::Serialize;

use super::manifest::PartKind;
use super::sensitivity::finite_difference;
use super::Bundle;
use crate::progress::Report;
use crate::{Error, Result, TransitionSet};

const BATCH: usize = 1024;

#[derive(Debug, Clone, Serialize)]
pub struct JvpCheck {
    pub tolerance: f64,
    /// The finite-difference step, relative to the mean control range.
    pub fd_step: f64,
    /// Samples whose primal or tangent disagreement persists.
    pub disagreeing: usize,
    /// Samples whose JVP primal outputs differ from the dynamics graph's.
    pub primal_disagreeing: usize,
    /// Largest |F_jvp - F_dyn| / (1 + |F_dyn|) over continuous outputs.
    pub primal_max_error: f64,
    /// Largest ||t_jvp - t_fd|| / max(||t_jvp||, ||t_fd||) at the step
    /// that confirmed it (after halving).
    pub max_relative_error: f64,
    /// Samples that disagreed at the step h but not at h/2.
    pub cleared_by_halving: usize,
    /// Disagreeing samples whose control lies outside the bundle's bounds.
    pub outside_bounds: usize,
    /// Up to 10 sample indices with the largest disagreement.
    pub worst: Vec<usize>,
    /// Per control dimension, the range of u over the disagreeing samples.
    pub control_range_of_disagreement: Vec<(f32, f32)>,
}

/// Rows `idx` of a row-major matrix of width `w`.
fn rows(a: &[f32], w: usize, idx: &[usize]) -> Vec<f32> {
    idx.iter()
        .flat_map(|&i| a[i * w..(i + 1) * w].iter().copied())
        .collect()
}

/// The outputs finite differences are taken on: the dynamics graph's, with
/// the categorical dimensions taken from the JVP graph's probabilities.
fn fd_outputs(bundle: &mut Bundle, cat: &[bool], z: &[f32], u: &[f32]) -> Result<Vec<f32>> {
    let dz = bundle.dz();
    let n = z.len() / dz;
    let mut f = bundle.predict(n, z, u)?;
    if cat.iter().any(|&c| c) {
        let zeros = vec![0.0f32; u.len()];
        if let Some((p, _)) = bundle.jvp(n, z, u, &zeros)? {
            for (k, x) in f.iter_mut().enumerate() {
                if cat[k % dz] {
                    *x = p[k];
                }
            }
        }
    }
    Ok(f)
}

/// Per row: the relative error between the two tangents.
fn tangent_errors(jvp: &[f32], fd: &[f32], dz: usize) -> Vec<f64> {
    jvp.chunks_exact(dz)
        .zip(fd.chunks_exact(dz))
        .map(|(a, b)| {
            let (mut d, mut na, mut nb) = (0.0f64, 0.0f64, 0.0f64);
            for (x, y) in a.iter().zip(b) {
                let (x, y) = (f64::from(*x), f64::from(*y));
                d += (x - y) * (x - y);
                na += x * x;
                nb += y * y;
            }
            let scale = na.sqrt().max(nb.sqrt());
            if scale < 1e-12 {
                0.0
            } else {
                d.sqrt() / scale
            }
        })
        .collect()
}

/// The finite-difference tangent along e_j with step `h` (absolute), for
/// the rows of z/u, on the FD outputs.
fn fd_tangent(
    bundle: &mut Bundle,
    cat: &[bool],
    z: &[f32],
    u: &[f32],
    j: usize,
    h: f32,
) -> Result<Vec<f32>> {
    let du = bundle.du();
    let n = u.len() / du;
    let e: Vec<f32> = (0..n * du)
        .map(|i| if i % du == j { 1.0 } else { 0.0 })
        .collect();
    finite_difference(bundle, n, z, u, &e, h, &mut |b, _, z, u| {
        fd_outputs(b, cat, z, u)
    })
}

/// Runs both checks on every sample of `set`. Returns the report and, per
/// sample, ||J_u F||_F^2 by finite differences at the step h.
pub fn check_jvp(
    bundle: &mut Bundle,
    set: &TransitionSet,
    tolerance: f64,
    fd_step: f64,
    report: &dyn Report,
) -> Result<(JvpCheck, Vec<f64>)> {
    if !(fd_step.is_finite() && fd_step > 0.0 && fd_step < 0.5) {
        return Err(Error::Usage(format!(
            "--fd-step is relative to the control range and must lie in (0, 0.5), got {fd_step}"
        )));
    }
    let (n, dz, du) = (set.n, set.dz, set.du);
    let c = bundle.manifest.control.clone();
    let mean_range = (0..du)
        .map(|j| f64::from(c.high[j] - c.low[j]))
        .sum::<f64>()
        / du as f64;
    let h = (fd_step * mean_range) as f32;
    let mut cat = Vec::with_capacity(dz);
    let mut groups: Vec<(usize, usize, usize)> = Vec::new();
    for p in &bundle.manifest.latent {
        let start = cat.len();
        let categorical = p.kind == PartKind::Categorical && p.shape.len() == 2;
        if categorical {
            groups.push((start, p.shape[0], p.shape[1]));
        }
        cat.extend(std::iter::repeat_n(categorical, p.size()));
    }

    let mut primal_err = vec![0.0f64; n];
    let mut primal_bad = vec![false; n];
    let mut tangent_err = vec![0.0f64; n];
    let mut fd_norm2 = vec![0.0f64; n];
    let mut cleared = 0usize;
    report.stage("JVP graph against the dynamics graph", n as u64);
    for start in (0..n).step_by(BATCH) {
        let end = (start + BATCH).min(n);
        let m = end - start;
        let z = &set.z[start * dz..end * dz];
        let u = &set.u[start * du..end * du];
        let zeros = vec![0.0f32; m * du];
        let Some((primal, _)) = bundle.jvp(m, z, u, &zeros)? else {
            return Err(Error::Usage(format!(
                "--check-jvp needs a JVP graph; {} has none",
                bundle.dir.display()
            )));
        };
        let dynamics = bundle.predict(m, z, u)?;
        for r in 0..m {
            let (a, b) = (
                &primal[r * dz..(r + 1) * dz],
                &dynamics[r * dz..(r + 1) * dz],
            );
            let mut e = 0.0f64;
            for d in (0..dz).filter(|&d| !cat[d]) {
                let (x, y) = (f64::from(a[d]), f64::from(b[d]));
                let rel = (x - y).abs() / (1.0 + y.abs());
                e = if rel.is_nan() {
                    f64::INFINITY
                } else {
                    e.max(rel)
                };
            }
            let picks_differ = groups.iter().any(|&(s, g, k)| {
                (0..g).any(|gi| {
                    let argmax = |v: &[f32]| {
                        (0..k)
                            .max_by(|&p, &q| v[s + gi * k + p].total_cmp(&v[s + gi * k + q]))
                            .unwrap_or(0)
                    };
                    argmax(a) != argmax(b)
                })
            });
            primal_err[start + r] = e;
            primal_bad[start + r] = e > tolerance || picks_differ;
        }
        for j in 0..du {
            let v: Vec<f32> = (0..m * du)
                .map(|i| if i % du == j { 1.0 } else { 0.0 })
                .collect();
            let (_, t_jvp) = bundle.jvp(m, z, u, &v)?.expect("checked above");
            let t_fd = fd_tangent(bundle, &cat, z, u, j, h)?;
            let mut err = tangent_errors(&t_jvp, &t_fd, dz);
            for (r, row) in t_fd.chunks_exact(dz).enumerate() {
                fd_norm2[start + r] += row.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>();
            }
            // Confirm each disagreement at half the step.
            let again: Vec<usize> = (0..m).filter(|&r| err[r] > tolerance).collect();
            if !again.is_empty() {
                let (zs, us) = (rows(z, dz, &again), rows(u, du, &again));
                let t_half = fd_tangent(bundle, &cat, &zs, &us, j, 0.5 * h)?;
                let t_jvp_rows = rows(&t_jvp, dz, &again);
                let half = tangent_errors(&t_jvp_rows, &t_half, dz);
                for (k, &r) in again.iter().enumerate() {
                    if half[k] <= tolerance {
                        cleared += 1;
                    }
                    err[r] = err[r].min(half[k]);
                }
            }
            for r in 0..m {
                tangent_err[start + r] = tangent_err[start + r].max(err[r]);
            }
        }
        report.position(end as u64, n as u64, "");
    }
    report.finish();

    let score = |i: usize| tangent_err[i].max(primal_err[i]);
    let bad: Vec<usize> = (0..n)
        .filter(|&i| primal_bad[i] || tangent_err[i] > tolerance)
        .collect();
    let mut worst = bad.clone();
    worst.sort_by(|&a, &b| score(b).total_cmp(&score(a)));
    worst.truncate(10);
    let outside_bounds = bad
        .iter()
        .filter(|&&i| !c.in_bounds(&set.u[i * du..(i + 1) * du]))
        .count();
    let control_range_of_disagreement = (0..du)
        .map(|j| {
            bad.iter()
                .map(|&i| set.u[i * du + j])
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), x| {
                    (lo.min(x), hi.max(x))
                })
        })
        .filter(|(lo, hi)| lo <= hi)
        .collect();
    Ok((
        JvpCheck {
            tolerance,
            fd_step,
            disagreeing: bad.len(),
            primal_disagreeing: primal_bad.iter().filter(|&&b| b).count(),
            primal_max_error: primal_err.iter().copied().fold(0.0, f64::max),
            max_relative_error: tangent_err.iter().copied().fold(0.0, f64::max),
            cleared_by_halving: cleared,
            outside_bounds,
            worst,
            control_range_of_disagreement,
        },
        fd_norm2,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tangents_are_compared_as_vectors() {
        // Same norm, another direction: a disagreement of sqrt(2).
        let e = tangent_errors(&[1.0, 0.0], &[0.0, 1.0], 2);
        assert!((e[0] - 2f64.sqrt()).abs() < 1e-9);
        assert_eq!(tangent_errors(&[0.5, 0.5], &[0.5, 0.5], 2), vec![0.0]);
        assert_eq!(tangent_errors(&[0.0, 0.0], &[0.0, 0.0], 2), vec![0.0]);
    }
}
