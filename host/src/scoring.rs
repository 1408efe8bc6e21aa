//! Scoring that fails closed: a transition that cannot be scored (a NaN or
//! infinite input, a plugin error or panic, a NaN score) comes out as
//! +inf, which every threshold rejects.

use oodtool_sdk::{SurrogateInstance, Transitions};

use crate::progress::Report;

/// Rows go to the plugin in batches of this many.
pub const BATCH: usize = 4096;

#[derive(Debug, Clone, Default)]
pub struct Scored {
    /// One per row; +inf where `failed`.
    pub scores: Vec<f32>,
    pub failed: Vec<bool>,
    pub nonfinite_inputs: usize,
    pub plugin_failures: usize,
    /// The first error the plugin returned, for the message.
    pub first_error: Option<String>,
}

impl Scored {
    pub fn failed_count(&self) -> usize {
        self.nonfinite_inputs + self.plugin_failures
    }
}

struct Batch {
    rows: Vec<usize>,
    z: Vec<f32>,
    u: Vec<f32>,
    z_pred: Vec<f32>,
}

impl Batch {
    fn new() -> Self {
        Batch {
            rows: Vec::new(),
            z: Vec::new(),
            u: Vec::new(),
            z_pred: Vec::new(),
        }
    }
    fn push(&mut self, t: &Transitions<'_>, i: usize) {
        self.rows.push(i);
        self.z.extend_from_slice(t.z_row(i));
        self.u.extend_from_slice(t.u_row(i));
        self.z_pred.extend_from_slice(t.z_pred_row(i));
    }
    fn clear(&mut self) {
        self.rows.clear();
        self.z.clear();
        self.u.clear();
        self.z_pred.clear();
    }
    fn view(&self, dz: usize, du: usize) -> Transitions<'_> {
        Transitions::new(self.rows.len(), dz, du, &self.z, &self.u, &self.z_pred)
            .expect("consistent batch")
    }
}

/// True for each row with a NaN or infinite value in `z`, `u` or `z_pred`:
/// the rows `score_all` must not send to the plugin.
pub fn nonfinite_rows(t: &Transitions<'_>) -> Vec<bool> {
    (0..t.len())
        .map(|i| {
            !(t.z_row(i).iter().chain(t.u_row(i)).chain(t.z_pred_row(i))).all(|v| v.is_finite())
        })
        .collect()
}

/// Scores every row of `data`; rows whose `skip` flag is set (non-finite
/// inputs) are not sent to the plugin.
pub fn score_all(
    instance: &mut SurrogateInstance,
    data: &Transitions<'_>,
    skip: &[bool],
    report: &dyn Report,
) -> Scored {
    let n = data.len();
    let mut out = Scored {
        scores: vec![f32::INFINITY; n],
        failed: skip.to_vec(),
        nonfinite_inputs: skip.iter().filter(|s| **s).count(),
        ..Scored::default()
    };
    report.stage("scoring", n as u64);
    let mut batch = Batch::new();
    let mut buf = Vec::new();
    let mut flush = |batch: &mut Batch, out: &mut Scored, buf: &mut Vec<f32>| {
        if batch.rows.is_empty() {
            return;
        }
        buf.resize(batch.rows.len(), 0.0);
        match instance.score(&batch.view(data.dz(), data.du()), buf) {
            Ok(()) => {
                for (&row, &s) in batch.rows.iter().zip(buf.iter()) {
                    record(out, row, Ok(s));
                }
            }
            // Find out which rows the plugin fails on, one at a time.
            Err(_) if batch.rows.len() > 1 => {
                let mut one = [0.0f32];
                for &row in &batch.rows {
                    let single = data.slice(row, row + 1);
                    let r = instance.score(&single, &mut one).map(|()| one[0]);
                    record(out, row, r.map_err(|e| e.to_string()));
                }
            }
            Err(e) => record(out, batch.rows[0], Err(e.to_string())),
        }
        batch.clear();
    };
    for (i, &skipped) in skip.iter().enumerate().take(n) {
        if !skipped {
            batch.push(data, i);
        }
        if batch.rows.len() == BATCH || i + 1 == n {
            flush(&mut batch, &mut out, &mut buf);
            report.position(i as u64 + 1, n as u64, "");
        }
    }
    report.finish();
    out
}

fn record(out: &mut Scored, row: usize, result: Result<f32, String>) {
    match result {
        Ok(s) if !s.is_nan() => out.scores[row] = s,
        Ok(_) => {
            out.plugin_failures += 1;
            out.failed[row] = true;
            out.first_error
                .get_or_insert_with(|| "the plugin returned a NaN score".into());
        }
        Err(e) => {
            out.plugin_failures += 1;
            out.failed[row] = true;
            out.first_error.get_or_insert(e);
        }
    }
}

/// A scored data file: what `oodtool score` writes.
#[derive(Debug, Clone)]
pub struct ScoreTable {
    pub scored: Scored,
    /// Per row, when the detector is calibrated.
    pub p_values: Option<Vec<f64>>,
    pub ood: Option<Vec<bool>>,
    pub threshold: Option<crate::calibration::Threshold>,
    pub version_note: Option<String>,
    /// A bound detector given a file that records no world model.
    pub data_warning: Option<String>,
}

/// Scores a transition file with a detector; rows with non-finite values or
/// that the plugin fails on come out OOD with score +inf and p-value 0. A
/// threshold of +inf at the alpha used is refused unless
/// `allow_infinite_threshold`, and so is a calibration made under another
/// config.
pub fn score_file(
    dir: &std::path::Path,
    data: &std::path::Path,
    alpha: Option<crate::Alpha>,
    allow_infinite_threshold: bool,
    loader: &mut crate::source::Loader,
    registry: &crate::Registry,
    report: &dyn Report,
) -> crate::Result<ScoreTable> {
    let mut det = crate::Detector::open(dir, registry)?;
    loader.check_detector(&det.meta, dir)?;
    det.meta.check_calibration(dir)?;
    let threshold = det.threshold(alpha)?;
    if let Some(t) = threshold.filter(|t| t.is_infinite() && !allow_infinite_threshold) {
        return Err(t.infinite_error("`allow_infinite_threshold`"));
    }
    if alpha.is_some() && threshold.is_none() {
        return Err(crate::Error::Usage(format!(
            "`alpha` needs a calibrated detector; calibrate {} first",
            dir.display()
        )));
    }
    let set = loader.load(data, report)?;
    set.require_dims(det.meta.dz, det.meta.du, "the detector")?;
    let data_warning = crate::source::check_data(&det.meta, dir, &set)?;
    let scored = score_all(
        &mut det.instance,
        &set.view(),
        &set.nonfinite_rows(),
        report,
    );
    let cal = det.meta.calibration()?;
    let p_values = cal.map(|cal| {
        scored
            .scores
            .iter()
            .zip(&scored.failed)
            .map(|(&s, &f)| if f { 0.0 } else { cal.p_value(s) })
            .collect()
    });
    let ood = threshold.map(|t| {
        scored
            .scores
            .iter()
            .zip(&scored.failed)
            .map(|(&s, &f)| f || t.is_ood(s))
            .collect()
    });
    Ok(ScoreTable {
        scored,
        p_values,
        ood,
        threshold,
        version_note: det.version_note,
        data_warning,
    })
}
