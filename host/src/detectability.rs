//! The first-order detectability estimate: per transition, the smallest
//! control deviation whose transition a detector would reject, from the gap
//! between its score and tau and the rate at which the score grows with the
//! control. The rate is a finite difference of the detector's own score
//! through the dynamics, so it holds for every plugin alike; it is a
//! linearisation, and `perturb` sets it against measured detection.
//!
//! The direction is the one `perturb` moves a control in: away from the
//! nearer bound in each dimension (for sizes up to half the range, where
//! `u + du` fits exactly when `u` lies below the middle).

use serde::Serialize;

use crate::progress::{NoReport, Report};
use crate::scoring::{nonfinite_rows, score_all, Scored};
use crate::world_model::manifest::Control;
use crate::world_model::Bundle;
use crate::{Detector, Error, Result, TransitionSet};

/// The finite-difference step along the perturbation, as a fraction of the
/// control range (averaged over dimensions).
pub const FD_STEP: f32 = 0.01;

/// The mean width of the control's bounds.
pub fn mean_range(c: &Control) -> f32 {
    let n = c.low.len().max(1) as f32;
    c.low
        .iter()
        .zip(&c.high)
        .map(|(lo, hi)| hi - lo)
        .sum::<f32>()
        / n
}

/// The first-order deviation for a row scoring `s0`, and `s_step` a step
/// `step` along the perturbation: 0 where the score is already above tau
/// (or cannot be scored: it would be rejected), +inf where it does not grow.
pub fn deviation_to_cross(s0: f32, s_step: f32, step: f32, tau: f32) -> f64 {
    if s0 > tau || s0.is_nan() || s_step.is_infinite() || s_step.is_nan() {
        return 0.0;
    }
    let rate = (s_step as f64 - s0 as f64) / step as f64;
    if rate > 0.0 && rate.is_finite() {
        (tau as f64 - s0 as f64) / rate
    } else {
        f64::INFINITY
    }
}

/// The `q` quantile (nearest rank) of `v`; NaN when empty.
pub fn quantile_of(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The share of `v` at most `bound`; NaN when empty.
pub fn fraction_at_most(v: &[f64], bound: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter().filter(|&&x| x <= bound).count() as f64 / v.len() as f64
}

/// What a regularizer's margin must reach for a kNN score to cross tau at
/// `du` on `fraction` of rows whose gaps to tau are `gaps`: a kNN score is a
/// mean of distances, so it grows by at most the successor's move; the move
/// needed is that quantile of the gaps, and ||J_u F||^2 must reach
/// (move / du)^2 to first order. Returns (move, gain).
pub fn required_margin(gaps: Vec<f64>, fraction: f64, du: f32) -> (f64, f64) {
    let shift = quantile_of(gaps, fraction);
    (shift, (shift / du as f64).powi(2))
}

/// Runs (z, u) through the dynamics in batches and scores the transitions;
/// returns the predicted successors and the scores.
pub fn score_moved(
    bundle: &mut Bundle,
    detector: &mut Detector,
    z: &[f32],
    u: &[f32],
    report: &dyn Report,
) -> Result<(Vec<f32>, Scored)> {
    let (dz, du) = (bundle.dz(), bundle.du());
    let n = u.len() / du.max(1);
    let z_pred = crate::world_model::encode::predict_all(&mut bundle.split().1, z, u, &NoReport)?;
    let t = oodtool_sdk::Transitions::new(n, dz, du, z, u, &z_pred)
        .map_err(|e| Error::Internal(e.message))?;
    let scored = score_all(&mut detector.instance, &t, &nonfinite_rows(&t), report);
    Ok((z_pred, scored))
}

/// `u` moved by `step` away from the nearer bound in every dimension.
pub fn stepped(control: &Control, u: &[f32], step: f32) -> Vec<f32> {
    u.iter()
        .enumerate()
        .map(|(j, &v)| {
            let mid = 0.5 * (control.low[j] + control.high[j]);
            if v <= mid {
                v + step
            } else {
                v - step
            }
        })
        .collect()
}

/// What to estimate: the sizes to predict detection at, and the margin
/// target (a size, and the share of the high-support set to make it
/// detectable on).
#[derive(Debug, Clone)]
pub struct Settings {
    pub sizes: Vec<f32>,
    pub target_du: f32,
    pub target_fraction: f64,
}

/// Quantiles of the per-row estimates (+inf where most rows never cross).
#[derive(Debug, Clone, Serialize)]
pub struct EstimateQuantiles {
    pub q05: f64,
    pub q25: f64,
    pub median: f64,
    pub q75: f64,
    pub q95: f64,
}

/// The margin recommendation at one alpha.
#[derive(Debug, Clone, Serialize)]
pub struct Margin {
    pub du: f32,
    pub fraction: f64,
    /// High-support rows it is computed on.
    pub rows: usize,
    /// How far the predicted successor must move (the gap quantile).
    pub required_shift: f64,
    /// The ||J_u F||^2 the margin g must reach: (required_shift / du)^2.
    pub required_gain: f64,
}

/// The estimate at one calibrated alpha.
#[derive(Debug, Clone, Serialize)]
pub struct AlphaEstimate {
    pub alpha: f64,
    pub tau: f32,
    /// Rows already above tau with their demonstrated control.
    pub already_rejected: f64,
    pub deviation: EstimateQuantiles,
    /// (|du|, share of rows whose estimate is at most |du|): the predicted
    /// detection rate.
    pub predicted: Vec<(f32, f64)>,
    pub margin: Margin,
}

#[derive(Debug, Clone, Serialize)]
pub struct DetectabilityReport {
    pub plugin: String,
    pub n: usize,
    /// The finite-difference step, in control units.
    pub step: f32,
    pub per_alpha: Vec<AlphaEstimate>,
    pub warnings: Vec<String>,
}

/// Estimates, for `detector` on the transitions of `set` through `bundle`,
/// the deviation each row needs to be rejected, at every calibrated alpha,
/// and the margin recommendation on the rows flagged in `high_support`.
/// Returns the report and the per-row estimates at the first alpha.
pub fn estimate(
    bundle: &mut Bundle,
    detector: &mut Detector,
    set: &TransitionSet,
    high_support: &[bool],
    settings: &Settings,
    report: &dyn Report,
) -> Result<(DetectabilityReport, Vec<f64>)> {
    if !(settings.target_fraction > 0.0 && settings.target_fraction <= 1.0) {
        return Err(Error::Usage(format!(
            "the target fraction must lie in (0, 1], got {}",
            settings.target_fraction
        )));
    }
    let sizes_ok = |d: &f32| d.is_finite() && *d > 0.0;
    if !settings.sizes.iter().all(sizes_ok) || !sizes_ok(&settings.target_du) {
        return Err(Error::Usage(format!(
            "perturbation sizes must be positive, got {:?} and a target of {}",
            settings.sizes, settings.target_du
        )));
    }
    if bundle.manifest.control.discrete.is_some() {
        return Err(Error::Usage(
            "the bundle declares a discrete control set; a control moved off it has no meaning"
                .into(),
        ));
    }
    detector.meta.check_bundle(
        &detector.dir,
        &bundle.sha256,
        &bundle.dir.display().to_string(),
    )?;
    let warnings: Vec<String> = crate::source::check_data(&detector.meta, &detector.dir, set)?
        .into_iter()
        .collect();
    detector.meta.check_calibration(&detector.dir)?;
    let thresholds = detector.meta.thresholds()?;
    if thresholds.is_empty() {
        return Err(Error::Usage(format!(
            "{} is not calibrated; run `oodtool calibrate` first",
            detector.dir.display()
        )));
    }
    let (n, du) = (set.n, set.du);
    if high_support.len() != n {
        return Err(Error::Internal(format!(
            "{} high-support flags for {n} transitions",
            high_support.len()
        )));
    }
    let control = bundle.manifest.control.clone();
    let step = FD_STEP * mean_range(&control);
    let base = score_all(
        &mut detector.instance,
        &set.view(),
        &set.nonfinite_rows(),
        report,
    );
    let u_step: Vec<f32> = (0..n)
        .flat_map(|i| stepped(&control, &set.u[i * du..(i + 1) * du], step))
        .collect();
    let (_, moved) = score_moved(bundle, detector, &set.z, &u_step, report)?;

    let mut first = Vec::new();
    let per_alpha = thresholds
        .iter()
        .map(|th| {
            let est: Vec<f64> = (0..n)
                .map(|i| deviation_to_cross(base.scores[i], moved.scores[i], step, th.tau))
                .collect();
            let gaps: Vec<f64> = (0..n)
                .filter(|&i| high_support[i])
                .map(|i| (th.tau as f64 - base.scores[i] as f64).max(0.0))
                .collect();
            let rows = gaps.len();
            let (required_shift, required_gain) =
                required_margin(gaps, settings.target_fraction, settings.target_du);
            let q = |p| quantile_of(est.clone(), p);
            let out = AlphaEstimate {
                alpha: th.alpha.get(),
                tau: th.tau,
                already_rejected: fraction_at_most(&est, 0.0),
                deviation: EstimateQuantiles {
                    q05: q(0.05),
                    q25: q(0.25),
                    median: q(0.5),
                    q75: q(0.75),
                    q95: q(0.95),
                },
                predicted: settings
                    .sizes
                    .iter()
                    .map(|&d| (d, fraction_at_most(&est, d as f64)))
                    .collect(),
                margin: Margin {
                    du: settings.target_du,
                    fraction: settings.target_fraction,
                    rows,
                    required_shift,
                    required_gain,
                },
            };
            if first.is_empty() {
                first = est;
            }
            out
        })
        .collect();
    Ok((
        DetectabilityReport {
            plugin: detector.meta.plugin.name.clone(),
            n,
            step,
            per_alpha,
            warnings,
        },
        first,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_deviation_is_the_gap_over_the_rate() {
        // Score 1 grows to 1.1 over a step of 0.01: rate 10; tau 2 is 1 away.
        assert!((deviation_to_cross(1.0, 1.1, 0.01, 2.0) - 0.1).abs() < 1e-6);
        assert_eq!(deviation_to_cross(3.0, 3.1, 0.01, 2.0), 0.0);
        assert_eq!(deviation_to_cross(1.0, 0.9, 0.01, 2.0), f64::INFINITY);
        assert_eq!(deviation_to_cross(f32::NAN, 1.0, 0.01, 2.0), 0.0);
    }

    #[test]
    fn a_step_moves_away_from_the_nearer_bound() {
        let c = Control {
            dim: 2,
            low: vec![-1.0, 0.0],
            high: vec![1.0, 4.0],
            discrete: None,
        };
        assert_eq!(stepped(&c, &[-0.5, 3.0], 0.1), vec![-0.4, 2.9]);
    }

    #[test]
    fn the_margin_is_the_squared_gap_quantile_over_the_size() {
        let (shift, gain) = required_margin(vec![0.1, 0.2, 0.3], 0.5, 0.5);
        assert!((shift - 0.2).abs() < 1e-12);
        assert!((gain - 0.16).abs() < 1e-12);
    }
}
