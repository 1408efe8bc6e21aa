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
//! A finite difference in f32 carries round-off of about eps |F| / h, which
//! on a direction whose tangent is small (an action embedding normalised by
//! RMSNorm barely moves along u itself) exceeds any relative tolerance; and
//! it carries truncation of order h^2 where the dynamics curve sharply. So
//! a tangent agrees at step h when it lies within the relative tolerance
//! plus that noise floor, and one that does not is looked at again by
//! Richardson extrapolation from the steps h and 2h, which cancels the h^2
//! term without shrinking the step (halving it would double the round-off).
//! What remains beyond a few noise floors and beyond the gap between the two
//! steps is a disagreement; what lies in between is inconclusive: the finite
//! differences cannot judge it at this step.

use serde::Serialize;

use super::finite_difference::{finite_difference, Differences};
use super::manifest::PartKind;
use super::Bundle;
use crate::progress::Report;
use crate::{Error, Result, TransitionSet};

mod compare;

pub use compare::Verdict;
use compare::{confirm, first_look, settled, Judged};

const BATCH: usize = 1024;

/// The relative round-off assumed of each output the finite differences
/// take, in units of the f32 epsilon. On the committed Dubins bundles the
/// right tangents' gaps past the tolerance stay within a third of the floor
/// it gives (host/WORLD_MODELS.md), so a model that rounds off more than
/// they do is not flagged for it; the price is resolution: at the default
/// step on a control range of 2 the floor is about 5e-4 ||F||, and a 5%
/// error is confirmed on tangents above about 3% of ||F||.
pub const NOISE_FACTOR: f64 = 8.0;

#[derive(Debug, Clone, Serialize)]
pub struct JvpCheck {
    pub tolerance: f64,
    /// The finite-difference step, relative to the mean control range.
    pub fd_step: f64,
    /// The relative round-off assumed of the dynamics' outputs, in units of
    /// the f32 epsilon: the noise floor of a difference is this times
    /// epsilon times sum_k |c_k| ||F(u_k)|| over its stencil.
    pub noise_factor: f64,
    /// Samples whose primal or tangent disagreement is confirmed.
    pub disagreeing: usize,
    /// Samples that do not disagree, with a tangent the finite differences
    /// cannot judge: beyond the tolerance, but within a few noise floors or
    /// within the gap between the steps h and 2h.
    pub inconclusive: usize,
    /// Samples whose JVP primal outputs differ from the dynamics graph's.
    pub primal_disagreeing: usize,
    /// Largest |F_jvp - F_dyn| / (1 + |F_dyn|) over continuous outputs.
    pub primal_max_error: f64,
    /// Largest ||t_jvp - t_fd|| / max(||t_jvp||, ||t_fd||), against the
    /// reference that decided it (the step h, or the extrapolation).
    pub max_relative_error: f64,
    /// Largest (||t_jvp - t_fd|| - tolerance max(||t_jvp||, ||t_fd||)) over
    /// the noise floor, at the same reference: at most 1 where a tangent
    /// agrees.
    pub max_noise_multiple: f64,
    /// Samples that agree only once extrapolated from the steps h and 2h.
    pub cleared_by_extrapolation: usize,
    /// Disagreeing samples whose control lies outside the bundle's bounds.
    pub outside_bounds: usize,
    /// Up to 10 sample indices with the largest disagreement.
    pub worst: Vec<usize>,
    /// Per control dimension, the range of u over the disagreeing samples.
    pub control_range_of_disagreement: Vec<(f32, f32)>,
}

/// Per-sample results of the check.
#[derive(Debug, Clone)]
pub struct JvpSamples {
    /// ||J_u F||_F^2 by finite differences at the step h.
    pub fd_norm2: Vec<f64>,
    pub verdict: Vec<Verdict>,
}

/// Rows `idx` of a row-major matrix of width `w`.
fn rows<T: Copy>(a: &[T], w: usize, idx: &[usize]) -> Vec<T> {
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

fn basis(n: usize, du: usize, j: usize) -> Vec<f32> {
    (0..n * du)
        .map(|i| if i % du == j { 1.0 } else { 0.0 })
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
) -> Result<Differences> {
    let n = u.len() / bundle.du();
    let e = basis(n, bundle.du(), j);
    finite_difference(bundle, n, z, u, &e, h, &mut |b, _, z, u| {
        fd_outputs(b, cat, z, u)
    })
}

/// Per sample of a batch: the primal error and whether it disagrees.
fn primal_errors(
    primal: &[f32],
    dynamics: &[f32],
    cat: &[bool],
    groups: &[(usize, usize, usize)],
    tolerance: f64,
) -> Vec<(f64, bool)> {
    let dz = cat.len();
    primal
        .chunks_exact(dz)
        .zip(dynamics.chunks_exact(dz))
        .map(|(a, b)| {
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
            (e, e > tolerance || picks_differ)
        })
        .collect()
}

/// The tangents of one batch along e_j, judged at the step h and, where
/// that does not settle them, by extrapolation from h and 2h.
fn judge_direction(
    bundle: &mut Bundle,
    cat: &[bool],
    z: &[f32],
    u: &[f32],
    j: usize,
    h: f32,
    tolerance: f64,
) -> Result<(Vec<Judged>, Vec<f32>)> {
    let (dz, du) = (bundle.dz(), bundle.du());
    let m = u.len() / du;
    let (_, t_jvp) = bundle.jvp(m, z, u, &basis(m, du, j))?.ok_or_else(|| {
        Error::Usage(format!(
            "checking the JVP graph needs one; {} has none",
            bundle.dir.display()
        ))
    })?;
    let d1 = fd_tangent(bundle, cat, z, u, j, h)?;
    let row = |a: &[f32], r: usize| a[r * dz..(r + 1) * dz].to_vec();
    let mut judged: Vec<Option<Judged>> = (0..m)
        .map(|r| {
            first_look(
                &row(&t_jvp, r),
                &row(&d1.tangent, r),
                d1.spread[r],
                tolerance,
            )
        })
        .collect();
    let again: Vec<usize> = (0..m).filter(|&r| judged[r].is_none()).collect();
    if again.is_empty() {
        return Ok((judged.into_iter().flatten().collect(), d1.tangent));
    }
    let (za, ua) = (rows(z, dz, &again), rows(u, du, &again));
    let d2 = fd_tangent(bundle, cat, &za, &ua, j, 2.0 * h)?;
    let mut rejected = Vec::new();
    for (k, &r) in again.iter().enumerate() {
        let jd = confirm(
            &row(&t_jvp, r),
            &row(&d1.tangent, r),
            &row(&d2.tangent, k),
            (d1.spread[r], d2.spread[k]),
            tolerance,
        );
        // A NaN tangent is wrong at any step.
        if jd.verdict == Verdict::Disagrees && jd.relative.is_finite() {
            rejected.push(k);
        }
        judged[r] = Some(jd);
    }
    if !rejected.is_empty() {
        // A third step, only where a rejection is at stake.
        let d4 = fd_tangent(
            bundle,
            cat,
            &rows(&za, dz, &rejected),
            &rows(&ua, du, &rejected),
            j,
            4.0 * h,
        )?;
        for (q, &k) in rejected.iter().enumerate() {
            let r = again[k];
            let trusted = settled(
                [
                    &row(&d1.tangent, r),
                    &row(&d2.tangent, k),
                    &row(&d4.tangent, q),
                ],
                [d1.spread[r], d2.spread[k], d4.spread[q]],
                tolerance,
            );
            if let (false, Some(jd)) = (trusted, judged[r].as_mut()) {
                jd.verdict = Verdict::Inconclusive;
            }
        }
    }
    Ok((judged.into_iter().flatten().collect(), d1.tangent))
}

/// Runs both checks on every sample of `set`.
pub fn check_jvp(
    bundle: &mut Bundle,
    set: &TransitionSet,
    tolerance: f64,
    fd_step: f64,
    report: &dyn Report,
) -> Result<(JvpCheck, JvpSamples)> {
    if !(fd_step.is_finite() && fd_step > 0.0 && fd_step < 0.5) {
        return Err(Error::Usage(format!(
            "the finite-difference step is relative to the control range and must lie in (0, 0.5), got {fd_step}"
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
    let mut tangent = vec![Judged::default(); n];
    let mut extrapolated = vec![false; n];
    let mut fd_norm2 = vec![0.0f64; n];
    report.stage("JVP graph against the dynamics graph", n as u64);
    for start in (0..n).step_by(BATCH) {
        let end = (start + BATCH).min(n);
        let m = end - start;
        let z = &set.z[start * dz..end * dz];
        let u = &set.u[start * du..end * du];
        let Some((primal, _)) = bundle.jvp(m, z, u, &vec![0.0f32; m * du])? else {
            return Err(Error::Usage(format!(
                "checking the JVP graph needs one; {} has none",
                bundle.dir.display()
            )));
        };
        let dynamics = bundle.predict(m, z, u)?;
        for (r, (e, bad)) in primal_errors(&primal, &dynamics, &cat, &groups, tolerance)
            .into_iter()
            .enumerate()
        {
            primal_err[start + r] = e;
            primal_bad[start + r] = bad;
        }
        for j in 0..du {
            let (judged, t_fd) = judge_direction(bundle, &cat, z, u, j, h, tolerance)?;
            for (r, (jd, row)) in judged.into_iter().zip(t_fd.chunks_exact(dz)).enumerate() {
                fd_norm2[start + r] += row.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>();
                extrapolated[start + r] |= jd.extrapolated;
                tangent[start + r] = tangent[start + r].worse(jd);
            }
        }
        report.position(end as u64, n as u64, "");
    }
    report.finish();

    let verdict: Vec<Verdict> = (0..n)
        .map(|i| {
            if primal_bad[i] {
                Verdict::Disagrees
            } else {
                tangent[i].verdict
            }
        })
        .collect();
    let bad: Vec<usize> = (0..n)
        .filter(|&i| verdict[i] == Verdict::Disagrees)
        .collect();
    let score = |i: usize| tangent[i].relative.max(primal_err[i]);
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
    let count = |v: Verdict| verdict.iter().filter(|&&x| x == v).count();
    Ok((
        JvpCheck {
            tolerance,
            fd_step,
            noise_factor: NOISE_FACTOR,
            disagreeing: bad.len(),
            inconclusive: count(Verdict::Inconclusive),
            primal_disagreeing: primal_bad.iter().filter(|&&b| b).count(),
            primal_max_error: primal_err.iter().copied().fold(0.0, f64::max),
            max_relative_error: tangent.iter().map(|t| t.relative).fold(0.0, f64::max),
            max_noise_multiple: tangent.iter().map(|t| t.noise_multiple).fold(0.0, f64::max),
            cleared_by_extrapolation: (0..n)
                .filter(|&i| extrapolated[i] && verdict[i] == Verdict::Agrees)
                .count(),
            outside_bounds,
            worst,
            control_range_of_disagreement,
        },
        JvpSamples { fd_norm2, verdict },
    ))
}
