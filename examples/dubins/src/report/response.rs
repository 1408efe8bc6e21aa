//! The model's response to a perturbed control against the true response
//! (the paper's eq. for E^F and E^O, Figures 3c/d): for a test step with
//! `z = enc(o_t)`,
//!
//! - `E^F = ||F(z, u') - F(z, u)||^2`, what the model predicts the change of
//!   control does;
//! - `E^O = ||enc(o'_{t+1}) - enc(o_{t+1})||^2`, what it does: the rendered
//!   successors under `u'` and `u`, embedded by the same encoder.
//!
//! Their ratio of means per level is the response relative to the true one.

use serde::Serialize;

/// Summary statistics of one set of per-sample values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    pub n: usize,
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    pub q25: f64,
    pub median: f64,
    pub q75: f64,
}

impl Stats {
    /// `None` for no values. Quantiles interpolate linearly between order
    /// statistics (NumPy's default), so they match a check in Python.
    pub fn of(values: &[f64]) -> Option<Stats> {
        if values.is_empty() {
            return None;
        }
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        Some(Stats {
            n,
            mean,
            std: var.sqrt(),
            q25: quantile(&sorted, 0.25),
            median: quantile(&sorted, 0.5),
            q75: quantile(&sorted, 0.75),
        })
    }
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The values of the rows `mask` keeps, and of the rest.
pub fn split_by<T: Copy>(values: &[T], mask: &[bool]) -> (Vec<T>, Vec<T>) {
    let mut yes = Vec::new();
    let mut no = Vec::new();
    for (&v, &m) in values.iter().zip(mask) {
        if m {
            yes.push(v);
        } else {
            no.push(v);
        }
    }
    (yes, no)
}

/// A value over the near-obstacle rows and over the far-field rows; `None`
/// where a group has no rows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NearFar<T> {
    pub near: Option<T>,
    pub far: Option<T>,
}

impl NearFar<Stats> {
    pub fn of(values: &[f64], near: &[bool]) -> Self {
        let (n, f) = split_by(values, near);
        NearFar {
            near: Stats::of(&n),
            far: Stats::of(&f),
        }
    }
}

/// One group's response at one level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Group {
    /// E^F over the group's rows.
    pub model: Stats,
    /// E^O over the same rows.
    pub truth: Stats,
    /// Share of rows whose rendered successor differs at all under `u'`: a
    /// small perturbation moves the heading by less than a pixel's worth in
    /// many rows, and there the true response is exactly zero.
    pub changed: f64,
}

impl Group {
    /// `mean E^F / mean E^O`; infinite when no row's image changed.
    pub fn ratio(&self) -> f64 {
        self.model.mean / self.truth.mean
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Level {
    /// |u' - u|, rad/s.
    pub du: f64,
    pub near: Option<Group>,
    pub far: Option<Group>,
}

/// The perturbation level g is measured at by default (`train.py --g-du`):
/// the tables report the response there.
pub const REFERENCE_DU: f64 = 0.25;

/// The index of the level whose |du| is nearest `du`.
pub fn nearest_level(levels: &[Level], du: f64) -> Option<usize> {
    levels
        .iter()
        .enumerate()
        .min_by(|a, b| (a.1.du - du).abs().total_cmp(&(b.1.du - du).abs()))
        .map(|(k, _)| k)
}

/// `||a_i - b_i||^2` per row of two `[n, dz]` arrays.
pub fn squared_distances(a: &[f32], b: &[f32], dz: usize) -> Vec<f64> {
    assert_eq!(a.len(), b.len(), "arrays of one shape");
    a.chunks_exact(dz)
        .zip(b.chunks_exact(dz))
        .map(|(x, y)| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (f64::from(*p) - f64::from(*q)).powi(2))
                .sum()
        })
        .collect()
}

/// The statistics of one level from its per-row E^F, E^O and changed
/// flags, split by `near`.
pub fn level(du: f64, model: &[f64], truth: &[f64], changed: &[bool], near: &[bool]) -> Level {
    let group = |keep: bool| -> Option<Group> {
        let rows: Vec<usize> = (0..near.len()).filter(|&i| near[i] == keep).collect();
        let pick = |v: &[f64]| rows.iter().map(|&i| v[i]).collect::<Vec<_>>();
        Some(Group {
            model: Stats::of(&pick(model))?,
            truth: Stats::of(&pick(truth))?,
            changed: rows.iter().filter(|&&i| changed[i]).count() as f64 / rows.len() as f64,
        })
    };
    Level {
        du,
        near: group(true),
        far: group(false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_match_numpy() {
        // np.mean/std/percentile of [4, 1, 3, 2, 10]
        let s = Stats::of(&[4.0, 1.0, 3.0, 2.0, 10.0]).unwrap();
        assert_eq!(s.n, 5);
        assert!((s.mean - 4.0).abs() < 1e-12);
        assert!((s.std - 10f64.sqrt()).abs() < 1e-12);
        assert_eq!((s.q25, s.median, s.q75), (2.0, 3.0, 4.0));
        let s = Stats::of(&[0.0, 1.0]).unwrap();
        assert_eq!((s.q25, s.median, s.q75), (0.25, 0.5, 0.75));
        assert!(Stats::of(&[]).is_none());
    }

    #[test]
    fn responses_are_squared_latent_distances_split_by_near() {
        let a = [1.0, 2.0, 0.0, 0.0, 3.0, 4.0];
        let b = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(squared_distances(&a, &b, 2), vec![4.0, 0.0, 25.0]);

        let model = [2.0, 4.0, 1.0, 1.0];
        let truth = [1.0, 1.0, 0.0, 0.5];
        let changed = [true, true, false, true];
        let near = [true, true, false, false];
        let l = level(0.25, &model, &truth, &changed, &near);
        let n = l.near.unwrap();
        assert_eq!((n.model.mean, n.truth.mean, n.changed), (3.0, 1.0, 1.0));
        assert_eq!(n.ratio(), 3.0);
        let f = l.far.unwrap();
        assert_eq!((f.model.mean, f.truth.mean, f.changed), (1.0, 0.25, 0.5));
        assert_eq!(f.ratio(), 4.0);
        // No far rows: no far group, rather than a mean of nothing.
        let l = level(0.1, &model[..2], &truth[..2], &changed[..2], &near[..2]);
        assert!(l.far.is_none() && l.near.is_some());
        // Unchanged images everywhere: the true response is zero and the
        // ratio infinite, which the report prints as such.
        let l = level(0.05, &[1.0], &[0.0], &[false], &[true]);
        assert!(l.near.unwrap().ratio().is_infinite());
    }
}
