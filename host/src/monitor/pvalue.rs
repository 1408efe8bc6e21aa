//! The monitor's p-values: smoothed conformal p-values with their own
//! seeded uniforms, against the calibration scores and (by default) every
//! score the monitor has seen since.
//!
//! p = (#{s_i > s} + U (#{s_i = s} + 1)) / (n + 1), U ~ Uniform(0, 1).
//!
//! The `+ 1` counts the new score itself among the ties; dropping it (as
//! MAPIE's issue #984 did) makes p too small on ties and costs the test its
//! level. Against the fixed calibration set alone (`Reference::Calibration`)
//! the p-values of one deployment share that set: given it they are i.i.d.
//! but not uniform, off by O(1/sqrt(n)), and a martingale over 10^4 steps
//! bets on exactly that and can alarm on an unchanged world. Against the
//! calibration set and every earlier deployment score (`Reference::Online`,
//! the default) they are independent and uniform under exchangeability
//! (Vovk, Nouretdinov and Gammerman), which is what Ville's inequality
//! needs.

use serde::{Deserialize, Serialize};

/// What a new score is ranked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Reference {
    /// The calibration scores and every score seen since: valid for the
    /// martingale's guarantee.
    #[default]
    Online,
    /// The calibration scores only (the filter's own p-value, smoothed):
    /// offered to measure what it costs.
    Calibration,
}

/// The smoothed p-value of `score` among `sorted` (ascending, +inf last),
/// with tie-breaking uniform `u` in [0, 1).
pub fn smoothed(sorted: &[f32], score: f32, u: f64) -> f64 {
    let below_or_equal = sorted.partition_point(|&c| c <= score);
    let below = sorted.partition_point(|&c| c < score);
    let greater = sorted.len() - below_or_equal;
    let equal = below_or_equal - below;
    (greater as f64 + u * (equal as f64 + 1.0)) / (sorted.len() as f64 + 1.0)
}

/// The ranked set: sorted scores, grown online.
#[derive(Debug, Clone, PartialEq)]
pub struct Ranked {
    sorted: Vec<f32>,
    reference: Reference,
}

impl Ranked {
    pub fn new(calibration: &[f32], reference: Reference) -> Ranked {
        let mut sorted = calibration.to_vec();
        sorted.sort_by(f32::total_cmp);
        Ranked { sorted, reference }
    }

    /// The p-value of `score` (NaN ranks as +inf: it fails closed), then
    /// `score` joins the set when ranking online.
    pub fn p_value(&mut self, score: f32, u: f64) -> f64 {
        let s = if score.is_nan() { f32::INFINITY } else { score };
        let p = smoothed(&self.sorted, s, u);
        if self.reference == Reference::Online {
            let at = self.sorted.partition_point(|&c| c <= s);
            self.sorted.insert(at, s);
        }
        p
    }

    pub fn len(&self) -> usize {
        self.sorted.len()
    }

    pub fn is_empty(&self) -> bool {
        self.sorted.is_empty()
    }

    pub fn scores(&self) -> &[f32] {
        &self.sorted
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The formula written out with loops.
    fn direct(cal: &[f32], s: f32, u: f64) -> f64 {
        let greater = cal.iter().filter(|&&c| c > s).count() as f64;
        let equal = cal.iter().filter(|&&c| c == s).count() as f64;
        (greater + u * (equal + 1.0)) / (cal.len() as f64 + 1.0)
    }

    #[test]
    fn the_smoothed_p_value_matches_the_formula_on_ties() {
        let cal = [1.0f32, 2.0, 2.0, 2.0, 3.0, 5.0];
        let mut sorted = cal.to_vec();
        sorted.sort_by(f32::total_cmp);
        for s in [0.5f32, 1.0, 2.0, 2.5, 3.0, 5.0, 9.0] {
            for u in [0.0, 0.3, 0.999] {
                assert!((smoothed(&sorted, s, u) - direct(&cal, s, u)).abs() < 1e-15);
            }
        }
        // A score tied with three calibration scores: the tie band holds
        // four places (the three and itself), so p runs over
        // [2, 6) / 7 as U runs over [0, 1). Without the `+ 1` (MAPIE #984)
        // it would stop at 5 / 7, and P(p <= a) would exceed a.
        assert!((smoothed(&sorted, 2.0, 0.0) - 2.0 / 7.0).abs() < 1e-15);
        assert!((smoothed(&sorted, 2.0, 1.0) - 6.0 / 7.0).abs() < 1e-15);
    }

    #[test]
    fn with_heavy_ties_the_p_value_is_still_uniform() {
        // Scores from {0, 1} only: every new score ties with about half the
        // set. P(p <= a) must be a for every a, which the smoothing gives.
        use rand::{rngs::StdRng, Rng, SeedableRng};
        let mut rng = StdRng::seed_from_u64(4);
        let draw = |rng: &mut StdRng| if rng.gen::<bool>() { 1.0f32 } else { 0.0 };
        let cal: Vec<f32> = (0..50).map(|_| draw(&mut rng)).collect();
        let mut r = Ranked::new(&cal, Reference::Online);
        let ps: Vec<f64> = (0..40_000)
            .map(|_| {
                let s = draw(&mut rng);
                r.p_value(s, rng.gen())
            })
            .collect();
        for a in [0.05, 0.1, 0.3, 0.5, 0.9] {
            let f = ps.iter().filter(|&&p| p <= a).count() as f64 / ps.len() as f64;
            assert!((f - a).abs() < 0.01, "P(p <= {a}) = {f}");
        }
    }

    #[test]
    fn an_unscorable_transition_ranks_above_every_score() {
        let mut r = Ranked::new(&[1.0, 2.0, 3.0], Reference::Calibration);
        let p = r.p_value(f32::NAN, 0.5);
        assert!((p - 0.5 / 4.0).abs() < 1e-15);
        assert_eq!(r.len(), 3, "the calibration reference does not grow");
    }
}
