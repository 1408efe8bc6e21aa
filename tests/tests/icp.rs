//! The conformal guarantee, measured: on exchangeable Gaussian latents the
//! mean false-rejection rate over many random calibration/test splits lies
//! in [alpha - 1/(n+1), alpha], and the kNN detector separates a shifted set.
//! Scores come from the real kNN plugin loaded from its cdylib.

use oodtool::metrics::auroc;
use oodtool::{Alpha, Calibration};
use oodtool_sdk::{NoProgress, SurrogateInstance};
use oodtool_tests::{profile_dir, registry_in, Set};
use rand::{rngs::StdRng, seq::index::sample, SeedableRng};

fn knn() -> SurrogateInstance {
    let reg = registry_in(&[&profile_dir()]);
    let mut inst = reg.get("knn").unwrap().create("").unwrap();
    inst.fit(
        &Set::gaussian(3000, 4, 2, 0.0, 10).view(),
        0,
        &mut NoProgress,
    )
    .unwrap();
    inst
}

fn scores(inst: &mut SurrogateInstance, set: &Set) -> Vec<f32> {
    let mut out = vec![0.0; set.n];
    inst.score(&set.view(), &mut out).unwrap();
    out
}

/// Mean false-rejection rate and its standard error over `trials` random
/// draws of n calibration and m test scores from an i.i.d. pool.
fn mean_frr(pool: &[f32], n: usize, m: usize, alpha: f64, trials: usize, seed: u64) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let alpha = Alpha::new(alpha).unwrap();
    let rates: Vec<f64> = (0..trials)
        .map(|_| {
            let idx = sample(&mut rng, pool.len(), n + m).into_vec();
            let cal: Vec<f32> = idx[..n].iter().map(|&i| pool[i]).collect();
            let t = Calibration::new(&cal).unwrap().threshold(alpha);
            idx[n..].iter().filter(|&&i| t.is_ood(pool[i])).count() as f64 / m as f64
        })
        .collect();
    let mean = rates.iter().sum::<f64>() / trials as f64;
    let var = rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (trials as f64 - 1.0);
    (mean, (var / trials as f64).sqrt())
}

#[test]
fn false_rejection_rate_lies_between_alpha_minus_one_over_n_plus_one_and_alpha() {
    let mut inst = knn();
    let pool = scores(&mut inst, &Set::gaussian(20_000, 4, 2, 0.0, 11));
    // n = 52, alpha = 0.1: k = 48, expected rate 1 - 48/53 = 0.0943. A rank
    // one lower gives 0.113 (> alpha), one higher 0.0755 (< alpha - 1/53).
    for (n, alpha, seed) in [(52usize, 0.1f64, 1u64), (199, 0.05, 2), (30, 0.2, 3)] {
        let (mean, se) = mean_frr(&pool, n, 500, alpha, 3000, seed);
        let lower = alpha - 1.0 / (n as f64 + 1.0);
        println!("n={n} alpha={alpha}: mean false-rejection rate {mean:.4} (se {se:.4}), bounds [{lower:.4}, {alpha}]");
        assert!(
            mean <= alpha + 3.0 * se,
            "n={n} alpha={alpha}: mean FRR {mean:.4} > alpha (se {se:.4})"
        );
        assert!(
            mean >= lower - 3.0 * se,
            "n={n} alpha={alpha}: mean FRR {mean:.4} < {lower:.4} (se {se:.4})"
        );
        let k = Calibration::rank(n, Alpha::new(alpha).unwrap());
        let exact = 1.0 - k as f64 / (n as f64 + 1.0);
        assert!(
            (mean - exact).abs() < 4.0 * se,
            "n={n}: {mean:.4} vs the exact expectation {exact:.4}"
        );
    }
}

#[test]
fn knn_separates_a_shifted_set() {
    let mut inst = knn();
    let id = scores(&mut inst, &Set::gaussian(2000, 4, 2, 0.0, 12));
    let ood = scores(&mut inst, &Set::gaussian(2000, 4, 2, 2.5, 13));
    let a = auroc(&id, &ood);
    println!("kNN AUROC on the shifted set: {a:.4}");
    assert!(a > 0.97, "AUROC {a}");
}

/// Why `calibrate` refuses the training file: calibration scores of
/// reference points are biased low (each is its own nearest neighbour), so
/// tau drops and new in-distribution transitions are rejected more often
/// than alpha.
#[test]
fn calibrating_on_training_rows_rejects_more_than_alpha() {
    let mut inst = knn();
    let train = Set::gaussian(3000, 4, 2, 0.0, 10);
    let on_train = scores(&mut inst, &train.rows(&(0..1000).collect::<Vec<_>>()));
    let fresh = scores(&mut inst, &Set::gaussian(1000, 4, 2, 0.0, 11));
    let test = scores(&mut inst, &Set::gaussian(20000, 4, 2, 0.0, 12));
    let alpha = Alpha::new(0.1).unwrap();
    let frr = |cal: &[f32]| {
        let t = Calibration::new(cal).unwrap().threshold(alpha);
        test.iter().filter(|&&s| t.is_ood(s)).count() as f64 / test.len() as f64
    };
    let (biased, sound) = (frr(&on_train), frr(&fresh));
    println!("false-rejection rate at alpha 0.1: calibrated on training rows {biased:.4}, on fresh rows {sound:.4}");
    assert!(sound <= 0.1 + 0.02, "{sound}");
    assert!(biased > 0.1 + 0.02, "{biased}");
}
