//! Conformal test martingales on p-values, kept in log space so that a
//! long deployment neither overflows nor underflows.
//!
//! - Power: M_t = M_{t-1} eps p_t^(eps - 1).
//! - Simple mixture: the average of power martingales over eps on a grid
//!   of (0, 1].
//! - Simple Jumper (Vovk): for eps in {-1, 0, 1}, C_eps <- (1 - J) C_eps +
//!   (J / 3) sum C, then C_eps <- C_eps (1 + eps (p_t - 1/2)); M = sum C.
//!
//! Under exchangeability each is a nonnegative martingale with M_0 = 1,
//! so by Ville's inequality P(sup_t M_t >= 1/delta) <= delta.

use serde::{Deserialize, Serialize};

/// The points of the simple mixture's grid: eps = 1/G, 2/G, ..., 1.
pub const MIXTURE_GRID: usize = 100;

/// The default jump rate of the Simple Jumper.
pub const JUMPER_RATE: f64 = 0.01;

/// Which martingale.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Kind {
    Power {
        eps: f64,
    },
    #[default]
    Mixture,
    Jumper {
        rate: f64,
    },
}

impl Kind {
    /// Refuses parameters outside the martingale's domain.
    pub fn check(&self) -> Result<(), String> {
        match *self {
            Kind::Power { eps } if !(eps > 0.0 && eps <= 1.0) => Err(format!(
                "the power martingale's eps must lie in (0, 1], not {eps}"
            )),
            Kind::Jumper { rate } if !(rate > 0.0 && rate <= 1.0) => Err(format!(
                "the Simple Jumper's jump rate must lie in (0, 1], not {rate}"
            )),
            _ => Ok(()),
        }
    }

    pub fn label(&self) -> String {
        match self {
            Kind::Power { eps } => format!("power (eps = {eps})"),
            Kind::Mixture => "simple mixture".into(),
            Kind::Jumper { rate } => format!("Simple Jumper (J = {rate})"),
        }
    }
}

/// A martingale's state: its log value and what it needs to go on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Martingale {
    pub kind: Kind,
    /// ln M_t.
    pub log_value: f64,
    /// Mixture: ln of each power martingale of the grid. Jumper: the
    /// capital of eps = -1, 0, 1 as fractions of M_t.
    parts: Vec<f64>,
}

/// ln(eps p^(eps - 1)), with p = 0 (an unscorable transition under a
/// calibration-only reference cannot reach it, but a caller's p can) as a
/// large finite bet rather than +inf.
fn log_power(eps: f64, p: f64) -> f64 {
    eps.ln() + (eps - 1.0) * p.max(f64::MIN_POSITIVE).ln()
}

/// The mixture's eps grid and its logarithms, computed once.
fn grid() -> impl Iterator<Item = f64> {
    (1..=MIXTURE_GRID).map(|k| k as f64 / MIXTURE_GRID as f64)
}

fn ln_grid() -> &'static [f64] {
    static LN: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    LN.get_or_init(|| grid().map(f64::ln).collect())
}

/// ln(sum exp(x_i)).
fn log_sum_exp(xs: &[f64]) -> f64 {
    let m = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + xs.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

impl Martingale {
    pub fn new(kind: Kind) -> Martingale {
        let parts = match kind {
            Kind::Power { .. } => Vec::new(),
            Kind::Mixture => vec![0.0; MIXTURE_GRID],
            Kind::Jumper { .. } => vec![1.0 / 3.0; 3],
        };
        Martingale {
            kind,
            log_value: 0.0,
            parts,
        }
    }

    /// Bets on one p-value in [0, 1].
    pub fn update(&mut self, p: f64) {
        let p = p.clamp(0.0, 1.0);
        match self.kind {
            Kind::Power { eps } => self.log_value += log_power(eps, p),
            Kind::Mixture => {
                let lp = p.max(f64::MIN_POSITIVE).ln();
                for ((part, eps), ln_eps) in self.parts.iter_mut().zip(grid()).zip(ln_grid()) {
                    *part += ln_eps + (eps - 1.0) * lp;
                }
                self.log_value = log_sum_exp(&self.parts) - (MIXTURE_GRID as f64).ln();
            }
            Kind::Jumper { rate } => {
                // The fractions sum to one, so the jump's share is rate / 3.
                let mut grown = 0.0;
                for (part, eps) in self.parts.iter_mut().zip([-1.0, 0.0, 1.0]) {
                    *part = ((1.0 - rate) * *part + rate / 3.0) * (1.0 + eps * (p - 0.5));
                    grown += *part;
                }
                for part in &mut self.parts {
                    *part /= grown;
                }
                self.log_value += grown.ln();
            }
        }
    }
}

/// The simple mixture's calibrator, the integral over eps in (0, 1] of
/// eps p^(eps - 1): (1 - p + p ln p) / (p ln^2 p), a fixed likelihood
/// ratio for CUSUM and Shiryaev-Roberts. Returned as its logarithm.
pub fn log_mixture_calibrator(p: f64) -> f64 {
    let p = p.clamp(f64::MIN_POSITIVE, 1.0);
    let l = p.ln();
    if l.abs() < 1e-6 {
        // Near p = 1 the ratio tends to 1/2 (Taylor: 1/2 + (1 - p)/6).
        return (0.5 + (1.0 - p) / 6.0).ln();
    }
    ((1.0 - p + p * l) / (p * l * l)).ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_power_martingale_follows_its_product() {
        let mut m = Martingale::new(Kind::Power { eps: 0.5 });
        let ps = [0.2, 0.9, 0.05, 0.5];
        for p in ps {
            m.update(p);
        }
        let direct: f64 = ps.iter().map(|p| 0.5 * p.powf(-0.5)).product();
        assert!((m.log_value - direct.ln()).abs() < 1e-12);
    }

    #[test]
    fn the_mixture_is_the_mean_of_its_power_martingales() {
        let mut m = Martingale::new(Kind::Mixture);
        let ps = [0.01, 0.3, 0.02, 0.7, 0.001];
        for p in ps {
            m.update(p);
        }
        let mean: f64 = (1..=MIXTURE_GRID)
            .map(|k| {
                let eps = k as f64 / MIXTURE_GRID as f64;
                ps.iter().map(|p| eps * p.powf(eps - 1.0)).product::<f64>()
            })
            .sum::<f64>()
            / MIXTURE_GRID as f64;
        assert!((m.log_value - mean.ln()).abs() < 1e-9);
    }

    #[test]
    fn the_jumper_follows_its_recursion() {
        let mut m = Martingale::new(Kind::Jumper { rate: 0.01 });
        let mut c = [1.0 / 3.0; 3];
        for p in [0.1, 0.2, 0.05, 0.9, 0.01] {
            m.update(p);
            let total: f64 = c.iter().sum();
            for (ci, eps) in c.iter_mut().zip([-1.0, 0.0, 1.0]) {
                *ci = (0.99 * *ci + 0.01 / 3.0 * total) * (1.0 + eps * (p - 0.5));
            }
        }
        let total: f64 = c.iter().sum();
        assert!((m.log_value - total.ln()).abs() < 1e-12);
    }

    #[test]
    fn the_calibrator_is_the_integral_of_the_power_calibrators() {
        for p in [1e-6, 0.01, 0.3, 0.9, 0.999] {
            let n = 200_000;
            let integral: f64 = (0..n)
                .map(|i| {
                    let eps = (i as f64 + 0.5) / n as f64;
                    eps * f64::powf(p, eps - 1.0)
                })
                .sum::<f64>()
                / n as f64;
            let closed = log_mixture_calibrator(p).exp();
            assert!(
                (closed - integral).abs() < 1e-6 * integral,
                "{p}: {closed} vs {integral}"
            );
        }
        let near = log_mixture_calibrator(1.0 - 2e-6).exp();
        let at = log_mixture_calibrator(1.0 - 2e-7).exp();
        assert!((near - at).abs() < 1e-5 && (at - 0.5).abs() < 1e-5);
        assert!(Kind::Power { eps: 0.0 }.check().is_err());
        assert!(Kind::Jumper { rate: 2.0 }.check().is_err());
    }
}
