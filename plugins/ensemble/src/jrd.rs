//! The Jensen-Renyi divergence of order 2 between equally weighted
//! diagonal Gaussians, in closed form.
//!
//! With S_ij = var_i + var_j, the quadratic Renyi entropy of the mixture is
//! -log((1/M^2) sum_ij N(mu_i; mu_j, S_ij)) and that of member i is
//! sum_d 1/2 log(4 pi var_id). Their difference, with the log(2 pi) terms
//! cancelled,
//!
//!   JRD = -log((1/M^2) sum_ij exp(-1/2 sum_d [log S_ijd + (mu_id - mu_jd)^2 / S_ijd]))
//!         - (1/M) sum_i 1/2 sum_d log(2 var_id),
//!
//! is computed with a log-sum-exp over the pairs, so that the overlaps of
//! far-apart members in many dimensions do not underflow. It is zero when all
//! members agree, and can be negative when their variances differ widely
//! (order-2 Renyi entropy is not concave in the mixture weights).

/// `mean` and `log_var` hold M rows of `d` values.
pub fn jrd(mean: &[f32], log_var: &[f32], m: usize, d: usize) -> f64 {
    let mut terms = Vec::with_capacity(m * m);
    for i in 0..m {
        for j in 0..m {
            let mut a = 0.0f64;
            for k in 0..d {
                let s = f64::from(log_var[i * d + k]).exp() + f64::from(log_var[j * d + k]).exp();
                let diff = f64::from(mean[i * d + k]) - f64::from(mean[j * d + k]);
                a += s.ln() + diff * diff / s;
            }
            terms.push(-0.5 * a);
        }
    }
    let max = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lse = max + terms.iter().map(|t| (t - max).exp()).sum::<f64>().ln();
    let mixture = -(lse - 2.0 * (m as f64).ln());
    let members: f64 = (0..m)
        .map(|i| {
            (0..d)
                .map(|k| 0.5 * (std::f64::consts::LN_2 + f64::from(log_var[i * d + k])))
                .sum::<f64>()
        })
        .sum::<f64>()
        / m as f64;
    mixture - members
}
