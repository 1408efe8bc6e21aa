//! Adaptive conformal inference (Gibbs and Candes, 2021): the level moves
//! after each step by alpha_{t+1} = alpha_t + gamma (alpha - err_t), where
//! err_t is 1 when step t's executed transition scored above tau(alpha_t).
//! Over T steps |mean(err) - alpha| <= (max(alpha_1, 1 - alpha_1) + gamma)
//! / (gamma T), whatever the data do.
//!
//! That is a different guarantee from the filter's: a long-run frequency of
//! rejections near alpha, not a bound on the false-rejection probability of
//! an exchangeable transition. When the world changes, ACI keeps the
//! rejection rate at alpha by raising tau, so it hides exactly the drift a
//! test martingale alarms on; it is opt-in, and the monitor still reports
//! the martingale on the same steps. tau at any alpha_t is read from the
//! stored calibration scores: nothing is refitted.

use serde::{Deserialize, Serialize};

/// The largest step size: beyond it the level jumps across [0, 1] in one
/// step and the bound above says nothing useful.
pub const MAX_GAMMA: f64 = 0.5;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Aci {
    /// The target level.
    pub alpha: f64,
    pub gamma: f64,
    /// The level the next step is thresholded at.
    pub alpha_t: f64,
    pub steps: u64,
    pub errors: u64,
}

impl Aci {
    pub fn new(alpha: f64, gamma: f64) -> Result<Aci, String> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(format!(
                "the ACI target alpha must lie in (0, 1), not {alpha}"
            ));
        }
        if !(gamma > 0.0 && gamma <= MAX_GAMMA) {
            return Err(format!(
                "the ACI step size gamma must lie in (0, {MAX_GAMMA}], not {gamma}"
            ));
        }
        Ok(Aci {
            alpha,
            gamma,
            alpha_t: alpha,
            steps: 0,
            errors: 0,
        })
    }

    /// tau at level `a` from the sorted calibration scores: the k-th
    /// smallest with k = ceil((n + 1)(1 - a)); +inf when k > n (or a <= 0),
    /// -inf when a >= 1 (every transition is rejected).
    pub fn tau(sorted: &[f32], a: f64) -> f32 {
        if a >= 1.0 {
            return f32::NEG_INFINITY;
        }
        if a <= 0.0 {
            return f32::INFINITY;
        }
        let n = sorted.len();
        let k = ((n as f64 + 1.0) * (1.0 - a)).ceil() as usize;
        if k == 0 {
            f32::NEG_INFINITY
        } else if k > n {
            f32::INFINITY
        } else {
            sorted[k - 1]
        }
    }

    /// Records whether the step's transition (scored `score`) was an error
    /// at the current level, and moves the level.
    pub fn update(&mut self, sorted: &[f32], score: f32) -> bool {
        let tau = Self::tau(sorted, self.alpha_t);
        let err = score.is_nan() || score > tau;
        self.steps += 1;
        self.errors += u64::from(err);
        self.alpha_t += self.gamma * (self.alpha - f64::from(u8::from(err)));
        err
    }

    /// The long-run error so far, and the bound it must lie within.
    pub fn long_run(&self, alpha_1: f64) -> (f64, f64) {
        let t = self.steps.max(1) as f64;
        let bound = (alpha_1.max(1.0 - alpha_1) + self.gamma) / (self.gamma * t);
        (self.errors as f64 / t, bound)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tau_at_any_level_is_the_calibrated_rank() {
        let sorted: Vec<f32> = (1..=99).map(|i| i as f32).collect();
        assert_eq!(Aci::tau(&sorted, 0.1), 90.0);
        assert_eq!(Aci::tau(&sorted, 0.0), f32::INFINITY);
        assert_eq!(Aci::tau(&sorted, 1.0), f32::NEG_INFINITY);
        assert_eq!(Aci::tau(&sorted, 0.005), f32::INFINITY);
        assert!(Aci::new(0.1, 0.0).is_err() && Aci::new(1.0, 0.01).is_err());
    }

    #[test]
    fn on_a_shifted_stream_the_long_run_error_stays_within_the_bound() {
        use rand::{rngs::StdRng, Rng, SeedableRng};
        use rand_distr::StandardNormal;
        let mut rng = StdRng::seed_from_u64(9);
        let mut cal: Vec<f32> = (0..500).map(|_| rng.sample(StandardNormal)).collect();
        cal.sort_by(f32::total_cmp);
        let mut aci = Aci::new(0.1, 0.01).unwrap();
        let mut fixed = 0u64;
        let tau = Aci::tau(&cal, 0.1);
        let t = 20_000;
        for i in 0..t {
            // Half-way the scores shift up by one standard deviation.
            let shift = if i < t / 2 { 0.0 } else { 1.0 };
            let s = rng.sample::<f32, _>(StandardNormal) + shift;
            aci.update(&cal, s);
            fixed += u64::from(s > tau);
        }
        let (err, bound) = aci.long_run(0.1);
        assert!((err - 0.1).abs() <= bound, "{err} vs 0.1 +- {bound}");
        let drift = fixed as f64 / t as f64;
        assert!(drift > 0.2, "without ACI the error drifts: {drift}");
    }
}
