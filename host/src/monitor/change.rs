//! CUSUM and Shiryaev-Roberts on the same p-values, with the simple
//! mixture's calibrator b(p) as the likelihood ratio of "after a change"
//! against uniform (Vovk et al., conformal change detection):
//!
//! - CUSUM: g_t = max(g_{t-1}, 1) b(p_t);
//! - Shiryaev-Roberts: R_t = (1 + R_{t-1}) b(p_t).
//!
//! Both react to a change faster than a test martingale, which must first
//! win back what it lost before the change. Neither has Ville's guarantee
//! over the whole deployment: an alarm at A bounds only the mean time to a
//! false alarm (at least A steps for Shiryaev-Roberts under valid
//! p-values), so over a long deployment a false alarm is expected. They are
//! labelled as such wherever they are reported.

use serde::{Deserialize, Serialize};

use super::martingale::log_mixture_calibrator;

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ChangeStatistics {
    /// ln g_t.
    pub log_cusum: f64,
    /// ln R_t (f64::MIN, standing for -inf, before the first step).
    pub log_shiryaev_roberts: f64,
}

impl ChangeStatistics {
    pub fn new() -> ChangeStatistics {
        ChangeStatistics {
            log_cusum: 0.0,
            // R_0 = 0; the most negative finite log rather than -inf, so
            // that a state saved before the first step is valid JSON.
            log_shiryaev_roberts: f64::MIN,
        }
    }

    pub fn update(&mut self, p: f64) {
        let b = log_mixture_calibrator(p);
        self.log_cusum = self.log_cusum.max(0.0) + b;
        // ln(1 + R) = ln_1p(exp(ln R)), written to stay finite for large R.
        let r = self.log_shiryaev_roberts;
        let log_one_plus = if r > 30.0 {
            r + (-r).exp().ln_1p()
        } else {
            r.exp().ln_1p()
        };
        self.log_shiryaev_roberts = log_one_plus + b;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_statistics_follow_their_recursions() {
        let mut s = ChangeStatistics::new();
        let (mut g, mut r) = (1.0f64, 0.0f64);
        for p in [0.5, 0.01, 0.9, 0.002, 0.3] {
            s.update(p);
            let b = log_mixture_calibrator(p).exp();
            g = g.max(1.0) * b;
            r = (1.0 + r) * b;
            assert!((s.log_cusum - g.ln()).abs() < 1e-12);
            assert!((s.log_shiryaev_roberts - r.ln()).abs() < 1e-12);
        }
    }
}
