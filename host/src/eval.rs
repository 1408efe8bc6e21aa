//! `oodtool eval`: how well a detector separates in-distribution from OOD
//! transitions, and what its calibrated thresholds do on both.

use std::path::Path;

use serde::Serialize;

use crate::calibration::Alpha;
use crate::metrics::{auroc, fpr_at_tpr, rate_above};
use crate::progress::Report;
use crate::scoring::score_all;
use crate::source::Loader;
use crate::{Detector, Error, Registry, Result, TransitionSet};

#[derive(Debug, Clone, Serialize)]
pub struct AlphaRates {
    pub alpha: f64,
    pub tau: f32,
    /// Fraction of in-distribution transitions rejected (false rejections).
    pub id_rejection: f64,
    /// Fraction of OOD transitions rejected.
    pub ood_detection: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub n_id: usize,
    pub n_ood: usize,
    pub auroc: f64,
    pub fpr_at_95_tpr: f64,
    pub alphas: Vec<AlphaRates>,
    /// Rows that could not be scored (counted as OOD, score +inf).
    pub unscorable: usize,
    /// About the data: a bound detector given a file that records no
    /// world model.
    pub warnings: Vec<String>,
}

/// Where the in-distribution and OOD transitions come from.
pub enum EvalData<'a> {
    Separate {
        id: &'a Path,
        ood: &'a Path,
    },
    /// One file with a `label` key: 0 in-distribution, 1 OOD.
    Labelled(&'a Path),
}

pub fn evaluate(
    dir: &Path,
    data: EvalData<'_>,
    alpha: Option<Alpha>,
    loader: &mut Loader,
    registry: &Registry,
    report: &dyn Report,
) -> Result<EvalReport> {
    let mut det = Detector::open(dir, registry)?;
    det.meta.check_calibration(dir)?;
    loader.check_detector(&det.meta, dir)?;
    let mut warnings = Vec::new();
    let mut score = |set: &TransitionSet| {
        set.require_dims(det.meta.dz, det.meta.du, "the detector")?;
        warnings.extend(crate::source::check_data(&det.meta, dir, set)?);
        Ok::<_, Error>(score_all(
            &mut det.instance,
            &set.view(),
            &set.nonfinite_rows(),
            report,
        ))
    };
    let (id, ood, unscorable) = match data {
        EvalData::Separate { id, ood } => {
            let (a, b) = (loader.load(id, report)?, loader.load(ood, report)?);
            let (sa, sb) = (score(&a)?, score(&b)?);
            (
                sa.scores.clone(),
                sb.scores.clone(),
                sa.failed_count() + sb.failed_count(),
            )
        }
        EvalData::Labelled(path) => {
            let set = loader.load(path, report)?;
            let Some(labels) = set.label.clone() else {
                return Err(Error::input(
                    path,
                    "missing key `label` (0 in-distribution, 1 OOD); or give the in-distribution and OOD transitions as two files",
                ));
            };
            if let Some(bad) = labels.iter().find(|&&l| l != 0 && l != 1) {
                return Err(Error::input(
                    path,
                    format!("`label` must be 0 or 1, found {bad}"),
                ));
            }
            let s = score(&set)?;
            let pick = |want: i64| {
                labels
                    .iter()
                    .zip(&s.scores)
                    .filter(|(l, _)| **l == want)
                    .map(|(_, &v)| v)
                    .collect::<Vec<f32>>()
            };
            (pick(0), pick(1), s.failed_count())
        }
    };
    if id.is_empty() || ood.is_empty() {
        return Err(Error::Usage(format!(
            "eval needs both in-distribution and OOD transitions; got {} and {}",
            id.len(),
            ood.len()
        )));
    }
    let thresholds = match alpha {
        Some(a) => match det.threshold(Some(a))? {
            Some(t) => vec![t],
            None => return Err(Error::Usage("`alpha` needs a calibrated detector".into())),
        },
        None => det.meta.thresholds()?,
    };
    Ok(EvalReport {
        n_id: id.len(),
        n_ood: ood.len(),
        auroc: auroc(&id, &ood),
        fpr_at_95_tpr: fpr_at_tpr(&id, &ood, 0.95),
        alphas: thresholds
            .iter()
            .map(|t| AlphaRates {
                alpha: t.alpha.get(),
                tau: t.tau,
                id_rejection: rate_above(&id, t.tau),
                ood_detection: rate_above(&ood, t.tau),
            })
            .collect(),
        unscorable,
        warnings,
    })
}
