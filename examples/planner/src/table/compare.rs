//! Which rows are compared, and how: every regularized model against its
//! vanilla twin of the same seed, by a paired bootstrap over the trials.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// `<variant>_seed<S>` split into (variant, S); `None` for seed 0's names.
fn seed_suffix(model: &str) -> Option<(&str, &str)> {
    model
        .rsplit_once("_seed")
        .filter(|(_, seed)| !seed.is_empty() && seed.bytes().all(|b| b.is_ascii_digit()))
}

/// Model families with a vanilla model of their own, named as the family
/// (`rssm_seed<S>`): the recurrent models of `models/dubins/train_rssm.py`,
/// and those trained longer. The first family a name starts with is its own.
const FAMILIES: &[&str] = &["rssm_long", "rssm"];

/// The vanilla models a model may be compared with, in order of
/// preference: `vanilla` for seed 0's names, `vanilla_seed<S>` for
/// `<variant>_seed<S>`, and for `_seed0` names also `vanilla` (the
/// committed seed-0 model carries no suffix); a model of a family in
/// `FAMILIES` (`rssm_g0.5_seed1`) is compared with its family's vanilla
/// model of the same seed first.
pub fn twins(model: &str) -> Vec<String> {
    let plain = |base: &str| match seed_suffix(model) {
        None => vec![base.to_owned()],
        Some((_, "0")) => vec![format!("{base}_seed0"), base.to_owned()],
        Some((_, seed)) => vec![format!("{base}_seed{seed}")],
    };
    let family = FAMILIES
        .iter()
        .find(|f| variant(model).starts_with(&format!("{f}_")));
    let mut out = family.map(|f| plain(f)).unwrap_or_default();
    out.extend(plain("vanilla"));
    out
}

/// The variant without its seed suffix (the paper's rows are by variant).
pub fn variant(model: &str) -> &str {
    seed_suffix(model).map_or(model, |(v, _)| v)
}

/// "A beats B" when the paired interval of the difference lies above 0.
pub fn verdict(lo: f64, hi: f64) -> &'static str {
    if lo > 0.0 {
        "beats"
    } else if hi < 0.0 {
        "loses to"
    } else {
        "does not separate from"
    }
}

/// A 95% paired-bootstrap interval of rho_succ(a) - rho_succ(b) over the
/// shared trial seeds.
pub fn paired_interval(a: &[bool], b: &[bool]) -> (f64, f64) {
    let mut rng = StdRng::seed_from_u64(11);
    let n = a.len();
    let mut d: Vec<f64> = (0..2000)
        .map(|_| {
            let mut s = 0i64;
            for _ in 0..n {
                let i = rng.gen_range(0..n);
                s += i64::from(a[i]) - i64::from(b[i]);
            }
            s as f64 / n as f64
        })
        .collect();
    d.sort_by(f64::total_cmp);
    (d[(0.025 * 1999.0) as usize], d[(0.975 * 1999.0) as usize])
}

pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_is_compared_with_the_vanilla_model_of_its_seed() {
        assert_eq!(twins("lam10_zu4"), ["vanilla"]);
        assert_eq!(twins("lam10_zu4_seed1"), ["vanilla_seed1"]);
        assert_eq!(twins("regularized_seed12"), ["vanilla_seed12"]);
        assert_eq!(twins("det_g0.5_seed0"), ["vanilla_seed0", "vanilla"]);
        assert_eq!(twins("odd_seedx"), ["vanilla"]);
        assert_eq!(twins("rssm_g0.5_seed1"), ["rssm_seed1", "vanilla_seed1"]);
        assert_eq!(twins("rssm_seed1"), ["vanilla_seed1"]);
        assert_eq!(
            twins("rssm_long_deter_lam30_g0.64_seed1"),
            ["rssm_long_seed1", "vanilla_seed1"]
        );
        assert_eq!(variant("regularized_seed1"), "regularized");
        assert_eq!(variant("lam10_zu4"), "lam10_zu4");
    }

    #[test]
    fn a_difference_holds_only_when_its_interval_excludes_zero() {
        assert_eq!(verdict(0.01, 0.2), "beats");
        assert_eq!(verdict(-0.2, -0.01), "loses to");
        assert_eq!(verdict(-0.01, 0.2), "does not separate from");
        let a = vec![true; 50];
        let b: Vec<bool> = (0..50).map(|i| i % 2 == 0).collect();
        let (lo, hi) = paired_interval(&a, &b);
        assert!(lo > 0.0 && hi <= 1.0, "{lo} {hi}");
    }
}
