//! Inductive conformal prediction: thresholds and p-values from a held-out
//! set of in-distribution scores.
//!
//! With n calibration scores, `tau_alpha` is the k-th smallest with
//! k = ceil((n + 1)(1 - alpha)). For exchangeable data and continuous scores
//! the expected false-rejection rate is then in [alpha - 1/(n+1), alpha].
//! When k > n no finite threshold has that guarantee and tau is +inf.

use std::fmt;

use crate::{Error, Result};

/// A miscoverage level, always in (0, 1).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Alpha(f64);

impl Alpha {
    pub fn new(alpha: f64) -> Result<Alpha> {
        if alpha > 0.0 && alpha < 1.0 {
            Ok(Alpha(alpha))
        } else {
            Err(Error::Usage(format!(
                "alpha must lie strictly between 0 and 1, got {alpha}"
            )))
        }
    }

    pub fn get(self) -> f64 {
        self.0
    }
}

impl fmt::Display for Alpha {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl std::str::FromStr for Alpha {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
        Alpha::new(v).map_err(|e| e.to_string())
    }
}

/// A threshold read off the calibration scores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Threshold {
    pub alpha: Alpha,
    /// The rank k used, 1-based.
    pub k: usize,
    pub n: usize,
    /// +inf when k > n.
    pub tau: f32,
}

impl Threshold {
    pub fn is_infinite(&self) -> bool {
        self.tau.is_infinite()
    }

    /// The fewest calibration scores that give this alpha a finite
    /// threshold: k <= n holds from n = ceil(1/alpha) - 1 on.
    pub fn min_calibration(&self) -> usize {
        (1.0 / self.alpha.get()).ceil() as usize - 1
    }

    /// A transition is OOD when its score exceeds tau, or when it could not
    /// be scored (a NaN compares as OOD).
    pub fn is_ood(&self, score: f32) -> bool {
        score.is_nan() || score > self.tau
    }
}

/// Sorted calibration scores.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    sorted: Vec<f32>,
}

impl Calibration {
    /// Refuses an empty set or non-finite scores.
    pub fn new(scores: &[f32]) -> Result<Calibration> {
        if scores.is_empty() {
            return Err(Error::Usage("no calibration scores".into()));
        }
        if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
            return Err(Error::Internal(format!(
                "calibration score {i} is not finite ({})",
                scores[i]
            )));
        }
        let mut sorted = scores.to_vec();
        sorted.sort_by(f32::total_cmp);
        Ok(Calibration { sorted })
    }

    pub fn n(&self) -> usize {
        self.sorted.len()
    }

    pub fn scores(&self) -> &[f32] {
        &self.sorted
    }

    /// k = ceil((n + 1)(1 - alpha)), computed so that floating error in
    /// (n + 1)(1 - alpha) cannot push an exact integer up by one.
    pub fn rank(n: usize, alpha: Alpha) -> usize {
        let x = (n as f64 + 1.0) * (1.0 - alpha.get());
        let nearest = x.round();
        if (x - nearest).abs() < 1e-9 {
            nearest as usize
        } else {
            x.ceil() as usize
        }
    }

    pub fn threshold(&self, alpha: Alpha) -> Threshold {
        let n = self.n();
        let k = Self::rank(n, alpha);
        let tau = if k == 0 {
            f32::NEG_INFINITY
        } else if k > n {
            f32::INFINITY
        } else {
            self.sorted[k - 1]
        };
        Threshold { alpha, k, n, tau }
    }

    /// The conformal p-value (1 + #{cal >= s}) / (n + 1); 0 for a score that
    /// could not be computed (NaN), so it is rejected at every alpha.
    pub fn p_value(&self, score: f32) -> f64 {
        if score.is_nan() {
            return 0.0;
        }
        let below = self.sorted.partition_point(|&c| c < score);
        let at_or_above = self.n() - below;
        (1 + at_or_above) as f64 / (self.n() + 1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_matches_the_formula() {
        assert_eq!(Calibration::rank(99, Alpha::new(0.1).unwrap()), 90);
        assert_eq!(Calibration::rank(52, Alpha::new(0.1).unwrap()), 48);
        assert_eq!(Calibration::rank(9, Alpha::new(0.1).unwrap()), 9);
        assert_eq!(Calibration::rank(5, Alpha::new(0.1).unwrap()), 6);
        assert_eq!(Calibration::rank(19, Alpha::new(0.05).unwrap()), 19);
    }

    #[test]
    fn threshold_is_kth_smallest_or_infinite() {
        let cal = Calibration::new(&[5.0, 1.0, 4.0, 2.0, 3.0, 9.0, 8.0, 7.0, 6.0, 10.0]).unwrap();
        let t = cal.threshold(Alpha::new(0.2).unwrap());
        assert_eq!((t.k, t.tau), (9, 9.0));
        let t = cal.threshold(Alpha::new(0.05).unwrap());
        assert!(t.is_infinite());
        assert!(t.is_ood(f32::NAN));
        assert!(!t.is_ood(1e30));
    }

    #[test]
    fn p_values_count_ties_as_at_least() {
        let cal = Calibration::new(&[1.0, 2.0, 2.0, 3.0]).unwrap();
        assert_eq!(cal.p_value(2.0), 4.0 / 5.0);
        assert_eq!(cal.p_value(3.5), 1.0 / 5.0);
        assert_eq!(cal.p_value(0.0), 1.0);
        assert_eq!(cal.p_value(f32::NAN), 0.0);
    }

    #[test]
    fn alpha_outside_unit_interval_is_refused() {
        for a in [0.0, 1.0, -0.1, 1.5, f64::NAN] {
            assert!(Alpha::new(a).is_err(), "{a}");
        }
    }
}
