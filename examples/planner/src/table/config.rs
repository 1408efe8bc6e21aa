//! A filter configuration of the closed-loop table, and the levers that
//! vary it: the candidate set, K, alpha and the imagined lookahead.
//!
//! `--lever` takes comma-separated `key=value` overrides of the base
//! configuration (`set=bounds`, `k=64`, `alpha=0.2`, `h=5`,
//! `rollout=least`, `set=gauss0.3`); each lever is one more row per
//! surrogate, named after it.

use anyhow::{bail, Context, Result};
use oodtool::filter::{uniform, Lookahead, Rollout};
use oodtool::world_model::manifest::Control;
use oodtool::{Alpha, Candidates};
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// The largest K a row may ask for.
pub const MAX_K: usize = 1024;

/// Which candidate controls the filter chooses among.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CandidateSet {
    /// K uniform samples within the bounds (the library's `Uniform`).
    Uniform,
    /// K uniform samples and both bounds.
    Bounds,
    /// K controls evenly spaced over the bounds, both included.
    Grid,
    /// K samples of u_ref + N(0, sigma^2), clipped to the bounds.
    Gauss(f32),
}

#[derive(Debug, Clone, PartialEq)]
pub struct FilterConfig {
    pub k: usize,
    pub set: CandidateSet,
    pub alpha: Alpha,
    pub horizon: usize,
    pub rollout: Rollout,
    /// Support groups with a tau of their own (0: one tau for all).
    pub groups: usize,
    /// The lever's spec, empty for the base configuration.
    pub label: String,
}

impl FilterConfig {
    pub fn base(k: usize, alpha: Alpha, set: CandidateSet, horizon: usize) -> FilterConfig {
        FilterConfig {
            k,
            set,
            alpha,
            horizon,
            rollout: Rollout::Held,
            groups: 0,
            label: String::new(),
        }
    }

    /// The base configuration with a lever's overrides.
    pub fn with_lever(&self, spec: &str) -> Result<FilterConfig> {
        let mut c = self.clone();
        for pair in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (key, value) = pair
                .split_once('=')
                .with_context(|| format!("lever `{spec}`: `{pair}` is not key=value"))?;
            match key {
                "k" => {
                    c.k = value
                        .parse()
                        .with_context(|| format!("lever `{spec}`: k"))?
                }
                "alpha" => {
                    c.alpha = value
                        .parse()
                        .map_err(|e: String| anyhow::anyhow!("lever `{spec}`: alpha: {e}"))?
                }
                "h" => {
                    c.horizon = value
                        .parse()
                        .with_context(|| format!("lever `{spec}`: h"))?
                }
                "rollout" => {
                    c.rollout = match value {
                        "held" => Rollout::Held,
                        "least" => Rollout::LeastOod,
                        _ => bail!("lever `{spec}`: rollout is held or least, not {value}"),
                    }
                }
                "groups" => {
                    c.groups = value
                        .parse()
                        .with_context(|| format!("lever `{spec}`: groups"))?
                }
                "set" => c.set = parse_set(value).with_context(|| format!("lever `{spec}`"))?,
                _ => bail!("lever `{spec}`: unknown key {key} (k, alpha, h, rollout, set, groups)"),
            }
        }
        c.check()?;
        c.label = spec.to_owned();
        Ok(c)
    }

    pub fn check(&self) -> Result<()> {
        if self.k == 0 || self.k > MAX_K {
            bail!("K must lie in 1..={MAX_K}, not {}", self.k);
        }
        Lookahead::new(self.horizon, self.rollout)?;
        if self.groups > 64 || (self.groups > 0 && self.horizon > 1) {
            bail!("groups must lie in 0..=64, with a horizon of 1");
        }
        Ok(())
    }

    pub fn lookahead(&self) -> Lookahead {
        Lookahead {
            horizon: self.horizon,
            rollout: self.rollout,
        }
    }

    /// The row's name: `knn K=16`, and the lever after it.
    pub fn name(&self, surrogate: &str) -> String {
        if self.label.is_empty() {
            format!("{surrogate} K={}", self.k)
        } else {
            format!("{surrogate} K={} {}", self.k, self.label)
        }
    }

    /// The candidates at one step; `seed` is the step's own.
    pub fn candidates(&self, control: &Control, u_ref: f32, seed: u64) -> Vec<f32> {
        let (lo, hi) = (control.low[0], control.high[0]);
        match self.set {
            CandidateSet::Uniform => uniform(control, self.k, seed, 0),
            CandidateSet::Bounds => {
                let mut c = uniform(control, self.k, seed, 0);
                c.extend([lo, hi]);
                c
            }
            CandidateSet::Grid => oodtool::filter::grid(control, self.k),
            CandidateSet::Gauss(sigma) => {
                let mut rng = StdRng::seed_from_u64(oodtool::filter::stream_seed(seed, 0));
                let n = Normal::new(0.0f32, sigma).expect("sigma checked positive");
                (0..self.k)
                    .map(|_| (u_ref + n.sample(&mut rng)).clamp(lo, hi))
                    .collect()
            }
        }
    }

    /// What the library is given: its own uniform draw where that is the set.
    pub fn library_candidates<'a>(&self, explicit: &'a [f32], seed: u64) -> Candidates<'a> {
        match self.set {
            CandidateSet::Uniform => Candidates::Uniform { k: self.k, seed },
            CandidateSet::Grid => Candidates::Grid { per_dim: self.k },
            _ => Candidates::Explicit(explicit),
        }
    }
}

pub fn parse_set(value: &str) -> Result<CandidateSet> {
    Ok(match value {
        "uniform" => CandidateSet::Uniform,
        "bounds" => CandidateSet::Bounds,
        "grid" => CandidateSet::Grid,
        _ => match value.strip_prefix("gauss").map(str::parse::<f32>) {
            Some(Ok(s)) if s.is_finite() && s > 0.0 => CandidateSet::Gauss(s),
            _ => bail!(
                "the candidate set is uniform, bounds, grid or gauss<sigma> (gauss0.3), not {value}"
            ),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn control() -> Control {
        Control {
            dim: 1,
            low: vec![-1.25],
            high: vec![1.25],
            discrete: None,
        }
    }

    #[test]
    fn levers_override_the_base_and_name_the_row() {
        let base = FilterConfig::base(16, Alpha::new(0.1).unwrap(), CandidateSet::Uniform, 1);
        let l = base.with_lever("h=5,rollout=least,set=bounds").unwrap();
        assert_eq!((l.k, l.horizon, l.rollout), (16, 5, Rollout::LeastOod));
        assert_eq!(l.set, CandidateSet::Bounds);
        assert_eq!(l.name("fm"), "fm K=16 h=5,rollout=least,set=bounds");
        assert_eq!(base.name("knn"), "knn K=16");
        assert!(base.with_lever("k=0").is_err());
        assert!(base.with_lever("h=100").is_err());
        assert!(base.with_lever("set=gauss-1").is_err());
        assert!(base.with_lever("colour=red").is_err());
    }

    #[test]
    fn candidate_sets_hold_what_they_say() {
        let c = control();
        let mut cfg = FilterConfig::base(5, Alpha::new(0.1).unwrap(), CandidateSet::Grid, 1);
        assert_eq!(
            cfg.candidates(&c, 0.0, 1),
            [-1.25, -0.625, 0.0, 0.625, 1.25]
        );
        cfg.set = CandidateSet::Bounds;
        let b = cfg.candidates(&c, 0.0, 1);
        assert_eq!(b.len(), 7);
        assert_eq!(&b[5..], [-1.25, 1.25]);
        cfg.set = CandidateSet::Gauss(0.2);
        let g = cfg.candidates(&c, 1.2, 1);
        assert!(g.iter().all(|u| (0.0..=1.25).contains(u)), "{g:?}");
        assert_eq!(g, cfg.candidates(&c, 1.2, 1));
    }
}
