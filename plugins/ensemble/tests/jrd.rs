//! The closed-form Jensen-Renyi divergence against a Monte-Carlo estimate
//! of the same quantity.

use oodtool_ensemble::jrd::jrd;
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

fn log_density(x: &[f64], mean: &[f32], log_var: &[f32]) -> f64 {
    x.iter()
        .zip(mean.iter().zip(log_var))
        .map(|(&x, (&m, &lv))| {
            let var = f64::from(lv).exp();
            -0.5 * ((2.0 * std::f64::consts::PI * var).ln() + (x - f64::from(m)).powi(2) / var)
        })
        .sum()
}

/// -log E_{x ~ sample}[density(x)] and its standard error, by sampling.
fn renyi2(
    samples: usize,
    rng: &mut StdRng,
    sample: &mut dyn FnMut(&mut StdRng) -> Vec<f64>,
    density: &dyn Fn(&[f64]) -> f64,
) -> (f64, f64) {
    let values: Vec<f64> = (0..samples).map(|_| density(&sample(rng))).collect();
    let mean = values.iter().sum::<f64>() / samples as f64;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (samples as f64 - 1.0);
    (-mean.ln(), (var / samples as f64).sqrt() / mean)
}

fn monte_carlo(mean: &[f32], log_var: &[f32], m: usize, d: usize, seed: u64) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let draw = |rng: &mut StdRng, i: usize| -> Vec<f64> {
        (0..d)
            .map(|k| {
                f64::from(mean[i * d + k])
                    + (f64::from(log_var[i * d + k]) / 2.0).exp()
                        * rng.sample::<f64, _>(StandardNormal)
            })
            .collect()
    };
    let mix = |x: &[f64]| {
        (0..m)
            .map(|i| log_density(x, &mean[i * d..(i + 1) * d], &log_var[i * d..(i + 1) * d]).exp())
            .sum::<f64>()
            / m as f64
    };
    let (h_mix, se_mix) = renyi2(
        200_000,
        &mut rng,
        &mut |r| {
            let i = r.gen_range(0..m);
            draw(r, i)
        },
        &mix,
    );
    let mut h_members = 0.0;
    let mut se2 = se_mix * se_mix;
    for i in 0..m {
        let own = |x: &[f64]| {
            log_density(x, &mean[i * d..(i + 1) * d], &log_var[i * d..(i + 1) * d]).exp()
        };
        let (h, se) = renyi2(50_000, &mut rng, &mut |r| draw(r, i), &own);
        h_members += h / m as f64;
        se2 += (se / m as f64).powi(2);
    }
    (h_mix - h_members, se2.sqrt())
}

#[test]
fn closed_form_agrees_with_monte_carlo() {
    for (seed, m, d) in [
        (1u64, 2usize, 1usize),
        (2, 3, 2),
        (3, 5, 2),
        (4, 4, 4),
        (5, 10, 3),
    ] {
        let mut rng = StdRng::seed_from_u64(seed);
        let mean: Vec<f32> = (0..m * d)
            .map(|_| rng.sample::<f32, _>(StandardNormal))
            .collect();
        let log_var: Vec<f32> = (0..m * d).map(|_| rng.gen_range(-1.0..0.5)).collect();
        let exact = jrd(&mean, &log_var, m, d);
        let (mc, se) = monte_carlo(&mean, &log_var, m, d, seed + 100);
        assert!(
            (exact - mc).abs() < 4.0 * se + 1e-9,
            "M={m} d={d}: closed form {exact}, MC {mc} +- {se}"
        );
    }
}

#[test]
fn zero_when_members_agree_and_finite_when_far_apart() {
    let mean = [0.3f32, -1.0, 2.0].repeat(4);
    let log_var = [-0.5f32, 0.2, -3.0].repeat(4);
    assert!(jrd(&mean, &log_var, 4, 3).abs() < 1e-12);
    // Members 1e3 apart in 64 dimensions: every cross overlap underflows in f32.
    let (m, d) = (3, 64);
    let mean: Vec<f32> = (0..m * d).map(|i| (i / d) as f32 * 1e3).collect();
    let log_var = vec![-2.0f32; m * d];
    let v = jrd(&mean, &log_var, m, d);
    assert!(v.is_finite() && (v - (m as f64).ln()).abs() < 1e-9, "{v}");
}

#[test]
fn can_be_negative_when_variances_differ_widely() {
    // Two co-located members, one much wider: the order-2 divergence goes below zero.
    let v = jrd(&[0.0, 0.0], &[0.0, 6.0], 2, 1);
    assert!(v < 0.0, "{v}");
}

/// The formula term by term over all M^2 pairs, one logarithm per dimension.
fn jrd_by_the_formula(mean: &[f32], log_var: &[f32], m: usize, d: usize) -> f64 {
    let mut terms = Vec::new();
    for i in 0..m {
        for j in 0..m {
            let a: f64 = (0..d)
                .map(|k| {
                    let s =
                        f64::from(log_var[i * d + k]).exp() + f64::from(log_var[j * d + k]).exp();
                    let diff = f64::from(mean[i * d + k]) - f64::from(mean[j * d + k]);
                    s.ln() + diff * diff / s
                })
                .sum();
            terms.push(-0.5 * a);
        }
    }
    let max = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lse = max + terms.iter().map(|t| (t - max).exp()).sum::<f64>().ln();
    let members: f64 = (0..m * d)
        .map(|i| 0.5 * (std::f64::consts::LN_2 + f64::from(log_var[i])))
        .sum::<f64>()
        / m as f64;
    -(lse - 2.0 * (m as f64).ln()) - members
}

#[test]
fn pairwise_shortcuts_match_the_formula() {
    let mut rng = StdRng::seed_from_u64(11);
    // The last cases have log-variances whose products leave f64's range:
    // over 64 dimensions (the lanes' exponents carried aside), and over 8 in
    // one lane (the per-dimension fallback); 200 dimensions take several
    // blocks of 64.
    for (m, d, spread) in [
        (2, 1, 1.0),
        (3, 7, 2.0),
        (10, 64, 3.0),
        (5, 17, 8.0),
        (3, 200, 6.0),
        (4, 64, 30.0),
        (4, 24, 120.0),
        (3, 64, 120.0),
    ] {
        let mean: Vec<f32> = (0..m * d).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let log_var: Vec<f32> = (0..m * d).map(|_| rng.gen_range(-spread..spread)).collect();
        let (got, want) = (
            jrd(&mean, &log_var, m, d),
            jrd_by_the_formula(&mean, &log_var, m, d),
        );
        assert!(
            (got - want).abs() <= 1e-9 * want.abs().max(1.0),
            "M {m}, d {d}: {got} vs {want}"
        );
    }
}

#[test]
fn floored_form_matches_the_floored_log_variances() {
    use oodtool_ensemble::jrd::{jrd_floored_with, Scratch};
    let mut rng = StdRng::seed_from_u64(12);
    for (m, d, floor, spread) in [
        (3, 5, -8.0f32, 3.0f32),
        (10, 64, -8.0, 12.0),
        (4, 9, -2.0, 40.0),
    ] {
        let mean: Vec<f32> = (0..m * d).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let raw: Vec<f32> = (0..m * d).map(|_| rng.gen_range(-spread..spread)).collect();
        let log_var: Vec<f32> = raw
            .iter()
            .map(|&r| oodtool_mlp::floored(r, floor))
            .collect();
        let want = jrd_by_the_formula(&mean, &log_var, m, d);
        let got = jrd_floored_with(&mut Scratch::default(), &mean, &raw, floor, m, d);
        assert!(
            (got - want).abs() <= 1e-5 * want.abs().max(1.0),
            "M {m}, d {d}: {got} vs {want}"
        );
    }
}
