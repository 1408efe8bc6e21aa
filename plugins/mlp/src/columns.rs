//! How the columns of z, u and z_pred enter the trained surrogates'
//! networks, so that no finite input can blow them up.
//!
//! - A continuous column is standardized, (x - mean) / std, with std floored
//!   at 1e-3 x the median std of the continuous columns that vary: a column
//!   that barely varies in training does not turn a small test difference
//!   into 1e6 standard deviations.
//! - A categorical column (a class of a one-hot or probability part, as the
//!   latent's layout declares it) enters as it is, 0 to 1, with
//!   [`Categorical::Raw`]; [`Categorical::Standardize`] treats it as a
//!   continuous column instead.
//! - A column that is constant in training (a one-hot class that is never
//!   active, a dead unit) carries nothing the network could learn from: it
//!   enters as 0, always, and a query whose value there differs from the
//!   constant is flagged as [`novel`](Columns::novel), which the plugin turns
//!   into a fixed score increase (its "novelty" amount, documented with it).
//! - Every standardized value is clamped to +-[`CLAMP`], so that a network
//!   sees bounded inputs whatever finite value a query holds.
//!
//! A state saved before columns could be constant holds no zero std, and
//! standardizes as it always did (apart from the clamp).

use serde::{Deserialize, Serialize};

/// The largest standardized value a network sees, in either direction.
pub const CLAMP: f32 = 1.0e4;

/// Relative floor of a varying column's std: this times the median std of
/// the columns of its kind.
const FLOOR: f64 = 1e-3;

/// How categorical columns enter the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Categorical {
    /// As they are: probabilities or one-hot values in [0, 1].
    #[default]
    Raw,
    /// Standardized like continuous columns.
    Standardize,
}

/// Per-column mean and scale; a scale of 0 marks a column constant in
/// training, whose mean is that constant.
#[derive(Debug, Clone, PartialEq)]
pub struct Columns {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Columns {
    /// The statistics of the rows of `v`, `w` values each; `categorical[j]`
    /// marks the classes of categorical parts (missing entries: continuous).
    pub fn fit(v: &[f32], w: usize, categorical: &[bool], mode: Categorical) -> Columns {
        let n = (v.len() / w.max(1)) as f64;
        let stats: Vec<(f64, f64, bool)> = (0..w)
            .map(|j| {
                let col = v.iter().skip(j).step_by(w).map(|x| f64::from(*x));
                let (lo, hi) = col
                    .clone()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                        (lo.min(x), hi.max(x))
                    });
                let m = col.clone().sum::<f64>() / n;
                let var = col.map(|x| (x - m).powi(2)).sum::<f64>() / n;
                (m, var.sqrt(), lo == hi)
            })
            .collect();
        let raw = |j: usize| mode == Categorical::Raw && categorical.get(j) == Some(&true);
        let floor = |want_cat: bool| {
            let mut s: Vec<f64> = stats
                .iter()
                .enumerate()
                .filter(|(j, (_, sd, constant))| {
                    !constant && *sd > 0.0 && (categorical.get(*j) == Some(&true)) == want_cat
                })
                .map(|(_, (_, sd, _))| *sd)
                .collect();
            s.sort_by(f64::total_cmp);
            s.get(s.len() / 2).map_or(1e-6, |m| (m * FLOOR).max(1e-12))
        };
        let (floor_cont, floor_cat) = (floor(false), floor(true));
        let (mean, std) = stats
            .iter()
            .enumerate()
            .map(|(j, &(m, sd, constant))| {
                if constant {
                    (m as f32, 0.0)
                } else if raw(j) {
                    (0.0, 1.0)
                } else {
                    let f = if categorical.get(j) == Some(&true) {
                        floor_cat
                    } else {
                        floor_cont
                    };
                    (m as f32, sd.max(f) as f32)
                }
            })
            .unzip();
        Columns { mean, std }
    }

    pub fn width(&self) -> usize {
        self.mean.len()
    }

    /// Column `j` of a query as the network sees it.
    #[inline]
    pub fn value(&self, j: usize, x: f32) -> f32 {
        let s = self.std[j];
        if s > 0.0 {
            ((x - self.mean[j]) / s).clamp(-CLAMP, CLAMP)
        } else {
            0.0
        }
    }

    /// Rows of `v` as the network sees them, in place.
    pub fn standardize(&self, v: &mut [f32]) {
        let w = self.width();
        for (i, x) in v.iter_mut().enumerate() {
            *x = self.value(i % w, *x);
        }
    }

    /// True when a column constant in training holds another value in
    /// `row` (beyond a relative 1e-6), or the row holds a non-finite value.
    /// The row may be shorter than the columns (z of a (z, u) row).
    pub fn novel(&self, row: &[f32]) -> bool {
        row.iter()
            .zip(self.mean.iter().zip(&self.std))
            .any(|(&x, (&m, &s))| {
                !x.is_finite() || (s == 0.0 && (x - m).abs() > 1e-6 * (1.0 + m.abs()))
            })
    }

    /// [`novel`](Self::novel) for values that continue a row at column
    /// `first` (u after z, in a (z, u) row).
    pub fn novel_tail(&self, first: usize, values: &[f32]) -> bool {
        values.iter().enumerate().any(|(k, &x)| {
            let j = first + k;
            !x.is_finite()
                || (self.std.get(j) == Some(&0.0)
                    && (x - self.mean[j]).abs() > 1e-6 * (1.0 + self.mean[j].abs()))
        })
    }

    /// How many columns were constant in training.
    pub fn constant_count(&self) -> usize {
        self.std.iter().filter(|s| **s == 0.0).count()
    }

    /// Checks a restored state: equal lengths, finite means, scales finite
    /// and not negative.
    pub fn check(&self, width: usize) -> bool {
        self.mean.len() == width
            && self.std.len() == width
            && self.mean.iter().all(|m| m.is_finite())
            && self.std.iter().all(|s| s.is_finite() && *s >= 0.0)
    }
}

/// The amount a novel query's score rises by: the spread (largest minus
/// smallest) of the network's scores of the training rows, so that such a
/// query scores at least as high as the highest training row would with the
/// same network score as the lowest; 1 when the spread is 0 or not finite.
pub fn novelty_amount(train_scores: &[f32]) -> f32 {
    let (lo, hi) = train_scores
        .iter()
        .filter(|s| s.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &s| {
            (lo.min(s), hi.max(s))
        });
    let spread = hi - lo;
    if spread.is_finite() && spread > 0.0 {
        spread
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_columns_enter_as_zero_and_mark_novelty() {
        // Column 0 varies, column 1 is a never-active class, column 2 a class
        // active in one row of four, column 3 barely varies.
        let v = [
            0.0, 0.0, 1.0, 5.0, //
            1.0, 0.0, 0.0, 5.0, //
            2.0, 0.0, 0.0, 5.0, //
            3.0, 0.0, 0.0, 5.000001,
        ];
        let cat = [false, true, true, false];
        let c = Columns::fit(&v, 4, &cat, Categorical::Raw);
        assert_eq!(c.std[1], 0.0);
        assert_eq!((c.mean[2], c.std[2]), (0.0, 1.0), "raw class");
        assert!(c.std[3] >= 1e-3 * c.std[0] * 0.99, "relative floor");
        assert_eq!(c.value(1, 1.0), 0.0);
        assert!(c.novel(&[0.0, 1.0, 0.0, 5.0]));
        assert!(!c.novel(&[9.0, 0.0, 1.0, 5.0]));
        assert_eq!(c.value(0, 1e30), CLAMP);
        assert!(c.value(3, 6.0).abs() <= CLAMP);
        let s = Columns::fit(&v, 4, &cat, Categorical::Standardize);
        assert!(s.std[2] > 0.0 && s.mean[2] == 0.25);
    }

    #[test]
    fn novelty_amount_is_the_spread() {
        assert_eq!(novelty_amount(&[1.0, 4.0, f32::NAN, 2.0]), 3.0);
        assert_eq!(novelty_amount(&[2.0, 2.0]), 1.0);
        assert_eq!(novelty_amount(&[]), 1.0);
    }
}
