//! Inductive conformal prediction: thresholds and p-values from a held-out
//! set of in-distribution scores.
//!
//! With n calibration scores, `tau_alpha` is the k-th smallest with
//! k = ceil((n + 1)(1 - alpha)). For exchangeable data and continuous scores
//! the expected false-rejection rate is then in [alpha - 1/(n+1), alpha].
//! When k > n no finite threshold has that guarantee and tau is +inf.

use std::fmt;

use crate::{Error, Result};

/// A miscoverage level, always in (0, 1), held as the exact decimal
/// `num / 10^scale` it was written as: the rank k is computed from that
/// decimal, not from its binary rounding (for n = 9, alpha 0.7 gives k = 3,
/// where (n + 1)(1 - 0.7) in binary is 3.0000000000000004).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Alpha {
    value: f64,
    num: u64,
    scale: u32,
}

/// The most significant digits an alpha may be written with: num < 10^19
/// keeps (n + 1) * num within u128 for any n.
pub const MAX_ALPHA_DIGITS: usize = 19;
/// The most decimal places: alphas below 1e-400 mean nothing for ICP.
pub const MAX_ALPHA_SCALE: u32 = 400;

/// `s` as an exact decimal (num, scale), value num / 10^scale, normalised
/// (no trailing zeros); `Err` says what is wrong with it.
fn parse_decimal(s: &str) -> std::result::Result<(u64, u32), String> {
    let t = s.trim();
    let t = t.strip_prefix('+').unwrap_or(t);
    let (mantissa, exp) = match t.find(['e', 'E']) {
        Some(i) => {
            let e: i64 = t[i + 1..]
                .parse()
                .map_err(|_| format!("`{s}` is not a number"))?;
            (&t[..i], e)
        }
        None => (t, 0),
    };
    let (int, frac) = mantissa.split_once('.').unwrap_or((mantissa, ""));
    if int.is_empty() && frac.is_empty()
        || !int.bytes().chain(frac.bytes()).all(|b| b.is_ascii_digit())
    {
        return Err(format!("`{s}` is not a decimal number"));
    }
    let digits: String = int.chars().chain(frac.chars()).collect();
    let digits = digits.trim_start_matches('0');
    let trailing = digits.len() - digits.trim_end_matches('0').len();
    let digits = digits.trim_end_matches('0');
    if digits.is_empty() {
        return Err("alpha must lie strictly between 0 and 1, got 0".into());
    }
    if digits.len() > MAX_ALPHA_DIGITS {
        return Err(format!(
            "`{s}` has {} significant digits; alpha takes at most {MAX_ALPHA_DIGITS}",
            digits.len()
        ));
    }
    let scale = frac.len() as i64 - trailing as i64 - exp.clamp(-1_000_000, 1_000_000);
    if scale <= 0 {
        return Err(format!("alpha must lie strictly between 0 and 1, got {s}"));
    }
    if scale > i64::from(MAX_ALPHA_SCALE) {
        return Err(format!(
            "alpha {s} is below 1e-{MAX_ALPHA_SCALE}; no calibration set is that large"
        ));
    }
    let num: u64 = digits
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    let scale = scale as u32;
    // num / 10^scale < 1 exactly when num has fewer digits than the scale.
    if digits.len() > scale as usize {
        return Err(format!("alpha must lie strictly between 0 and 1, got {s}"));
    }
    Ok((num, scale))
}

impl Alpha {
    /// From a float: its decimal is the shortest one that reads back as
    /// this float (0.1 is 1/10, not the binary 0.1000000000000000055...).
    pub fn new(alpha: f64) -> Result<Alpha> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(Error::Usage(format!(
                "alpha must lie strictly between 0 and 1, got {alpha}"
            )));
        }
        Self::from_decimal(&alpha.to_string())
    }

    /// From the decimal a user wrote ("0.1", "5e-2"), exactly.
    pub fn from_decimal(s: &str) -> Result<Alpha> {
        let (num, scale) = parse_decimal(s).map_err(Error::Usage)?;
        let value = format!("{num}e-{scale}")
            .parse::<f64>()
            .map_err(|e| Error::Internal(e.to_string()))?;
        Ok(Alpha { value, num, scale })
    }

    /// The nearest float (1.0 for a decimal within rounding of 1; the
    /// thresholds never use it).
    pub fn get(self) -> f64 {
        self.value
    }

    /// floor(m * alpha) for m >= 0, exactly.
    fn floor_times(self, m: u128) -> u128 {
        match 10u128.checked_pow(self.scale) {
            Some(p) => m * u128::from(self.num) / p,
            // m * num < 2^128 < 10^39 <= 10^scale.
            None => 0,
        }
    }
}

impl fmt::Display for Alpha {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0.{:0>width$}", self.num, width = self.scale as usize)
    }
}

impl std::str::FromStr for Alpha {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Alpha::from_decimal(s).map_err(|e| e.to_string())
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
        // k <= n exactly when floor((n + 1) alpha) >= 1, i.e. n + 1 >= 1 / alpha.
        let a = self.alpha;
        match 10u128.checked_pow(a.scale) {
            Some(p) => {
                let n1 = p.div_ceil(u128::from(a.num));
                usize::try_from(n1 - 1).unwrap_or(usize::MAX)
            }
            None => usize::MAX,
        }
    }

    /// The refusal of a threshold that is +inf (rank k above the n
    /// calibration scores: the detector would reject nothing at this
    /// alpha). `option` names the setting that accepts it (a field name;
    /// the CLI prints it as its flag).
    pub fn infinite_error(&self, option: &str) -> Error {
        Error::Usage(format!(
            "at alpha {} the threshold is +inf: rank k = {} exceeds the n = {} calibration scores, so nothing would ever be rejected; \
             calibrate on at least {} transitions, or pass {option} to accept a detector that cannot reject at this alpha",
            self.alpha,
            self.k,
            self.n,
            self.min_calibration()
        ))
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

    /// k = ceil((n + 1)(1 - alpha)) = (n + 1) - floor((n + 1) alpha), in
    /// exact integer arithmetic on alpha's decimal. Since alpha < 1, k >= 1.
    pub fn rank(n: usize, alpha: Alpha) -> usize {
        let n1 = n as u128 + 1;
        let k = n1 - alpha.floor_times(n1);
        usize::try_from(k).unwrap_or(usize::MAX)
    }

    pub fn threshold(&self, alpha: Alpha) -> Threshold {
        let n = self.n();
        let k = Self::rank(n, alpha);
        let tau = if k > n {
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
        for a in [0.0, 1.0, -0.1, 1.5, f64::NAN, f64::INFINITY] {
            assert!(Alpha::new(a).is_err(), "{a}");
        }
        for s in [
            "0",
            "1",
            "1.0",
            "-0.1",
            "2e-1x",
            "",
            ".",
            "abc",
            "10e-1",
            "1e-401",
            "0.1.2",
            "0.12345678901234567891",
        ] {
            assert!(s.parse::<Alpha>().is_err(), "{s}");
        }
    }

    fn a(s: &str) -> Alpha {
        s.parse().unwrap()
    }

    #[test]
    fn the_rank_is_exact_on_the_typed_decimal() {
        assert_eq!(Calibration::rank(9, a("0.3")), 7);
        assert_eq!(Calibration::rank(9, a("0.7")), 3);
        assert_eq!(Calibration::rank(9, Alpha::new(0.7).unwrap()), 3);
        // Within rounding of 1: k is 1 (the smallest score), never 0.
        assert_eq!(Calibration::rank(9, a("0.9999999999999")), 1);
        assert_eq!(Calibration::rank(9, a("0.9999999999999999999")), 1);
        assert_eq!(a("0.9999999999999999999").get(), 1.0);
        assert_eq!(
            Calibration::rank(usize::MAX - 1, a("0.5")),
            usize::MAX / 2 + 1
        );
        assert_eq!(Calibration::rank(99, a("1e-400")), 100);
        assert_eq!(Calibration::rank(19, a("5e-2")), 19);
        assert_eq!(Calibration::rank(19, a(".050")), 19);
    }

    #[test]
    fn an_alpha_prints_as_its_decimal() {
        assert_eq!(a("0.10").to_string(), "0.1");
        assert_eq!(a("5e-3").to_string(), "0.005");
        assert_eq!(Alpha::new(0.1).unwrap().to_string(), "0.1");
        assert_eq!(
            a("0.9999999999999999999").to_string(),
            "0.9999999999999999999"
        );
        assert_eq!(a("0.1"), Alpha::new(0.1).unwrap());
    }

    #[test]
    fn the_fewest_calibration_scores_give_a_finite_threshold() {
        for (alpha, n) in [
            ("0.1", 9),
            ("0.05", 19),
            ("0.3", 3),
            ("0.7", 1),
            ("0.15", 6),
        ] {
            let t = Threshold {
                alpha: a(alpha),
                k: 0,
                n: 0,
                tau: 0.0,
            };
            let m = t.min_calibration();
            assert_eq!(m, n, "{alpha}");
            assert!(Calibration::rank(m, a(alpha)) <= m);
            assert!(Calibration::rank(m - 1, a(alpha)) > m - 1);
        }
    }
}
