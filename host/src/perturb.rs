//! Control-perturbation evaluation: can a detector see an undemonstrated
//! control? Each logged transition is scored with its control moved by
//! |du| away from the nearer bound (per control dimension: u + du, or u - du
//! where u + du would leave the bounds, as `dubins generate`'s `u_perturbed`
//! does), through the world model's dynamics, and compared with the
//! demonstrated control's score: the detection rate at each calibrated
//! alpha, and the AUROC of perturbed against demonstrated.
//!
//! A row where neither direction fits in some dimension is *clamped*: it is
//! reported, and left out of that size's rates. A transition that cannot be
//! scored counts as detected (it would be rejected), and is counted.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::detectability::{
    deviation_to_cross, fraction_at_most, mean_range, quantile_of, required_margin, score_moved,
    FD_STEP,
};
use crate::metrics::{auroc, rate_above};
use crate::progress::Report;
use crate::scoring::{nonfinite_rows, score_all};
use crate::world_model::encode::encode_observations;
use crate::world_model::manifest::Control;
use crate::world_model::Bundle;
use crate::{Detector, Error, Result};

/// Per group and size.
#[derive(Debug, Clone, Serialize)]
pub struct PerturbRow {
    pub group: String,
    pub du: f32,
    /// Rows scored at this size (clamped rows left out).
    pub n: usize,
    pub clamped: usize,
    /// Perturbed transitions that could not be scored (counted as detected).
    pub unscored: usize,
    pub mean_score: f64,
    /// Median ||F(z, u') - F(z, u)|| over the rows: how far the perturbed
    /// control moves the predicted successor.
    pub median_shift: f64,
    /// Perturbed against demonstrated scores of the same rows.
    pub auroc: f64,
    /// (alpha, fraction of perturbed transitions above tau).
    pub detection: Vec<(f64, f64)>,
    /// The first-order detectability estimate on the same rows, per alpha.
    pub predicted: Vec<Prediction>,
}

/// Per row, the smallest control deviation whose transition crosses tau, to
/// first order: the gap between the score and tau over the rate at which
/// the score grows along the perturbation (a finite difference through the
/// dynamics); 0 where the score is already above tau, +inf where it does
/// not grow.
#[derive(Debug, Clone, Serialize)]
pub struct Prediction {
    pub alpha: f64,
    /// Rows whose estimate is at most |du|: the predicted detection rate.
    pub detection: f64,
    /// Median of the estimates (+inf when most rows never cross).
    pub median_deviation: f64,
    /// How far the predicted successor must move for a kNN score (a mean
    /// of distances, so it grows by at most the move) to cross tau on the
    /// requested fraction of these rows: that quantile of the gaps tau -
    /// score. The model moves it `median_shift`.
    pub required_shift: f64,
    /// (required_shift / |du|)^2: the ||J_u F||^2 a regularizer's margin g
    /// must reach for that, to first order. tau itself moves when the model
    /// is retrained, so it is a target to aim for, not a guarantee.
    pub required_gain: f64,
}

/// The demonstrated transitions of a group.
#[derive(Debug, Clone, Serialize)]
pub struct Baseline {
    pub group: String,
    pub n: usize,
    pub mean_score: f64,
    /// (alpha, fraction of demonstrated transitions above tau): the false
    /// rejection rate the detection rates are set against.
    pub false_rejection: Vec<(f64, f64)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PerturbReport {
    pub plugin: String,
    pub bundle_sha256: String,
    /// (alpha, tau) of the detector's calibration.
    pub thresholds: Vec<(f64, f32)>,
    pub baselines: Vec<Baseline>,
    pub rows: Vec<PerturbRow>,
    pub warnings: Vec<String>,
}

/// `u` moved by `du` away from the nearer bound in every dimension; `None`
/// when some dimension fits neither way.
pub fn perturbed(control: &Control, u: &[f32], du: f32) -> Option<Vec<f32>> {
    u.iter()
        .enumerate()
        .map(|(j, &v)| {
            let (lo, hi) = (control.low[j], control.high[j]);
            if v + du <= hi {
                Some(v + du)
            } else if v - du >= lo {
                Some(v - du)
            } else {
                None
            }
        })
        .collect()
}

fn mean(v: &[f32]) -> f64 {
    let finite: Vec<f64> = v
        .iter()
        .filter(|s| s.is_finite())
        .map(|&s| s as f64)
        .collect();
    if finite.is_empty() {
        f64::NAN
    } else {
        finite.iter().sum::<f64>() / finite.len() as f64
    }
}

/// Evaluates `detector` on the observations in `obs`, encoded by `bundle`,
/// at each perturbation size in `sizes`, per combination of values of the
/// per-step integer keys in `group` (and over all rows). `fraction` is the
/// share of rows the margin recommendation (`Prediction::required_gain`)
/// aims to make detectable.
pub fn evaluate_perturbations(
    bundle: &mut Bundle,
    detector: &mut Detector,
    obs: &Path,
    sizes: &[f32],
    group: &[String],
    fraction: f64,
    report: &dyn Report,
) -> Result<PerturbReport> {
    if !(fraction > 0.0 && fraction <= 1.0) {
        return Err(Error::Usage(format!(
            "the target fraction must lie in (0, 1], got {fraction}"
        )));
    }
    if sizes.is_empty() || sizes.iter().any(|d| !(d.is_finite() && *d > 0.0)) {
        return Err(Error::Usage(format!(
            "`sizes` must be positive perturbation sizes, got {sizes:?}"
        )));
    }
    if bundle.manifest.control.discrete.is_some() {
        return Err(Error::Usage(
            "the bundle declares a discrete control set; a control moved by |du| would leave it"
                .into(),
        ));
    }
    let meta = &detector.meta;
    let mut warnings = Vec::new();
    meta.check_bundle(
        &detector.dir,
        &bundle.sha256,
        &bundle.dir.display().to_string(),
    )?;
    if meta.model_sha256.is_none() {
        warnings.push(format!(
            "{} records no world model: nothing shows its latents come from this bundle",
            detector.dir.display()
        ));
    }
    meta.check_calibration(&detector.dir)?;
    let thresholds = meta.thresholds()?;
    if thresholds.is_empty() {
        return Err(Error::Usage(format!(
            "{} is not calibrated; run `oodtool calibrate` first",
            detector.dir.display()
        )));
    }
    let (enc, mut npz) = encode_observations(bundle, obs, report)?;
    let n = enc.rows.len();
    // A row's group: `key=value` for each grouping key, joined.
    let mut groups: Vec<String> = vec![String::new(); n];
    for key in group {
        let all = npz.vector_i64(key)?;
        if all.len() != enc.summary.steps {
            return Err(Error::input(
                obs,
                format!(
                    "`{key}` has {} entries for {} steps",
                    all.len(),
                    enc.summary.steps
                ),
            ));
        }
        for (g, &i) in groups.iter_mut().zip(&enc.rows) {
            if !g.is_empty() {
                g.push(' ');
            }
            g.push_str(&format!("{key}={}", all[i]));
        }
    }
    if group.is_empty() {
        groups.fill("all".into());
    }
    let (dz, du) = (bundle.dz(), bundle.du());
    let t = oodtool_sdk::Transitions::new(n, dz, du, &enc.z, &enc.u, &enc.z_pred)
        .map_err(|e| Error::Internal(e.message))?;
    let base = score_all(&mut detector.instance, &t, &nonfinite_rows(&t), report);
    let control = bundle.manifest.control.clone();

    let mut keys: Vec<String> = groups.clone();
    keys.sort();
    keys.dedup();
    if !group.is_empty() {
        keys.insert(0, "all".into());
    }
    let members =
        |g: &str| -> Vec<usize> { (0..n).filter(|&i| g == "all" || groups[i] == g).collect() };
    let baselines = keys
        .iter()
        .map(|g| {
            let idx = members(g);
            let s: Vec<f32> = idx.iter().map(|&i| base.scores[i]).collect();
            Baseline {
                group: g.clone(),
                n: idx.len(),
                mean_score: mean(&s),
                false_rejection: thresholds
                    .iter()
                    .map(|th| (th.alpha.get(), rate_above(&s, th.tau)))
                    .collect(),
            }
        })
        .collect();

    let mut rows = Vec::new();
    for &size in sizes {
        let moved: Vec<Option<Vec<f32>>> = (0..n)
            .map(|i| perturbed(&control, &enc.u[i * du..(i + 1) * du], size))
            .collect();
        let kept: Vec<usize> = (0..n).filter(|&i| moved[i].is_some()).collect();
        let z: Vec<f32> = kept
            .iter()
            .flat_map(|&i| enc.z[i * dz..(i + 1) * dz].to_vec())
            .collect();
        let u: Vec<f32> = kept
            .iter()
            .flat_map(|&i| moved[i].clone().expect("kept"))
            .collect();
        let (z_pred, scored) = score_moved(bundle, detector, &z, &u, report)?;
        // The same direction, a small step (never past the perturbation
        // itself, so never out of the bounds): the score's rate of growth.
        let step = (FD_STEP * mean_range(&control)).min(size);
        let u_step: Vec<f32> = kept
            .iter()
            .enumerate()
            .flat_map(|(j, &i)| {
                let u0 = &enc.u[i * du..(i + 1) * du];
                (0..du)
                    .map(|c| {
                        let sign = if u[j * du + c] >= u0[c] { 1.0 } else { -1.0 };
                        u0[c] + sign * step
                    })
                    .collect::<Vec<f32>>()
            })
            .collect();
        let (_, stepped) = score_moved(bundle, detector, &z, &u_step, report)?;
        // Perturbed scores and shifts by original row.
        let mut by_row: BTreeMap<usize, (f32, bool, f64, f32)> = BTreeMap::new();
        for (j, &i) in kept.iter().enumerate() {
            let shift: f64 = (0..dz)
                .map(|c| (z_pred[j * dz + c] - enc.z_pred[i * dz + c]) as f64)
                .map(|d| d * d)
                .sum::<f64>()
                .sqrt();
            by_row.insert(
                i,
                (scored.scores[j], scored.failed[j], shift, stepped.scores[j]),
            );
        }
        for g in &keys {
            let idx = members(g);
            let here: Vec<usize> = idx
                .iter()
                .copied()
                .filter(|i| by_row.contains_key(i))
                .collect();
            let perturbed: Vec<f32> = here.iter().map(|i| by_row[i].0).collect();
            let demonstrated: Vec<f32> = here.iter().map(|&i| base.scores[i]).collect();
            rows.push(PerturbRow {
                group: g.clone(),
                du: size,
                n: here.len(),
                clamped: idx.len() - here.len(),
                unscored: here.iter().filter(|i| by_row[i].1).count(),
                mean_score: mean(&perturbed),
                median_shift: quantile_of(here.iter().map(|i| by_row[i].2).collect(), 0.5),
                auroc: if here.is_empty() {
                    f64::NAN
                } else {
                    auroc(&demonstrated, &perturbed)
                },
                detection: thresholds
                    .iter()
                    .map(|th| (th.alpha.get(), rate_above(&perturbed, th.tau)))
                    .collect(),
                predicted: thresholds
                    .iter()
                    .map(|th| {
                        let estimates: Vec<f64> = here
                            .iter()
                            .map(|&i| {
                                deviation_to_cross(base.scores[i], by_row[&i].3, step, th.tau)
                            })
                            .collect();
                        let gaps: Vec<f64> = here
                            .iter()
                            .map(|&i| (th.tau as f64 - base.scores[i] as f64).max(0.0))
                            .collect();
                        let (required_shift, required_gain) = required_margin(gaps, fraction, size);
                        Prediction {
                            alpha: th.alpha.get(),
                            detection: fraction_at_most(&estimates, size as f64),
                            median_deviation: quantile_of(estimates, 0.5),
                            required_shift,
                            required_gain,
                        }
                    })
                    .collect(),
            });
        }
    }
    Ok(PerturbReport {
        plugin: detector.meta.plugin.name.clone(),
        bundle_sha256: bundle.sha256.clone(),
        thresholds: thresholds.iter().map(|t| (t.alpha.get(), t.tau)).collect(),
        baselines,
        rows,
        warnings,
    })
}

/// Writes a file atomically (the figure the CLI draws).
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::fileio::write_atomic(path, |w| w.write_all(bytes))
}

/// Writes the report as pretty JSON, atomically.
pub fn write_json(path: &Path, report: &PerturbReport) -> Result<()> {
    let json = serde_json::to_vec_pretty(report).map_err(|e| Error::Internal(e.to_string()))?;
    crate::fileio::write_atomic(path, |w| {
        w.write_all(&json)?;
        w.write_all(b"\n")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_control_moves_away_from_the_nearer_bound_or_is_clamped() {
        let c = Control {
            dim: 2,
            low: vec![-1.0, -1.0],
            high: vec![1.0, 1.0],
            discrete: None,
        };
        assert_eq!(perturbed(&c, &[0.0, 0.8], 0.5), Some(vec![0.5, 0.3]));
        assert_eq!(perturbed(&c, &[0.75, 0.0], 0.5), Some(vec![0.25, 0.5]));
        // 0.0 + 1.5 and 0.0 - 1.5 both leave [-1, 1].
        assert_eq!(perturbed(&c, &[-0.9, 0.0], 1.5), None);
    }
}
