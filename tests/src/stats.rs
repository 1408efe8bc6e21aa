//! Medians and bootstrap intervals for the benchmarks, which report paired
//! figures (ours against a reference run side by side) as an interval rather
//! than a single reading.

use rand::{rngs::StdRng, Rng, SeedableRng};

pub fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

pub fn median(v: &[f64]) -> f64 {
    quantile(v, 0.5)
}

/// A 95% bootstrap interval of `stat(median a, median b)` over resamples of
/// both (seeded, so a rerun on the same timings gives the same interval).
pub fn interval(a: &[f64], b: &[f64], stat: impl Fn(f64, f64) -> f64) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(3);
    let v: Vec<f64> = (0..1000)
        .map(|_| {
            let ra: Vec<f64> = (0..a.len()).map(|_| a[rng.gen_range(0..a.len())]).collect();
            let rb: Vec<f64> = (0..b.len()).map(|_| b[rng.gen_range(0..b.len())]).collect();
            stat(median(&ra), median(&rb))
        })
        .collect();
    (quantile(&v, 0.025), quantile(&v, 0.975))
}

/// The interval of median(a) / median(b).
pub fn ratio_interval(a: &[f64], b: &[f64]) -> (f64, f64) {
    interval(a, b, |x, y| x / y)
}
