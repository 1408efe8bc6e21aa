//! The ensemble surrogate: M diagonal-Gaussian members, each an MLP from
//! (z, u) to the mean and log-variance of z_pred, trained by Gaussian NLL
//! from independent initialisations on bootstrap resamples. The score is the
//! Jensen-Renyi divergence of order 2 between the members' predictions
//! (`jrd`), in closed form.
//!
//! Training uses candle (autodiff, AdamW) on the CPU; scoring uses a plain
//! forward pass over the fitted weights, with buffers reused between calls.

pub mod config;
pub mod jrd;
mod state;
pub mod train;

use oodtool_sdk::{export_plugin, FitContext, PluginError, PluginInfo, Surrogate, Transitions};
use rand::{rngs::StdRng, seq::SliceRandom, Rng, SeedableRng};

pub use config::EnsembleConfig;
use oodtool_mlp::{floored, moments, standardize, Mlp};

pub struct Ensemble {
    config: EnsembleConfig,
    fitted: Option<Fitted>,
}

#[derive(Default)]
pub(crate) struct Scratch {
    x: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    /// Per member, [n, 2 dz] outputs.
    outs: Vec<Vec<f32>>,
    mean: Vec<f32>,
    log_var: Vec<f32>,
}

pub(crate) struct Fitted {
    pub din: usize,
    pub dz: usize,
    pub x_mean: Vec<f32>,
    pub x_std: Vec<f32>,
    pub y_mean: Vec<f32>,
    pub y_std: Vec<f32>,
    pub members: Vec<Mlp>,
    pub scratch: Scratch,
}

fn features(t: &Transitions<'_>, i: usize, out: &mut Vec<f32>) {
    out.extend_from_slice(t.z_row(i));
    out.extend_from_slice(t.u_row(i));
}

impl Surrogate for Ensemble {
    type Config = EnsembleConfig;

    fn info() -> PluginInfo {
        PluginInfo {
            name: "ensemble".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            summary:
                "Jensen-Renyi divergence (order 2) between M diagonal-Gaussian dynamics members"
                    .into(),
            config_keys: EnsembleConfig::keys(),
        }
    }

    fn new(config: EnsembleConfig) -> Result<Self, PluginError> {
        config.validate()?;
        Ok(Ensemble {
            config,
            fitted: None,
        })
    }

    fn config(&self) -> &EnsembleConfig {
        &self.config
    }

    fn fit(
        &mut self,
        train: &Transitions<'_>,
        ctx: &mut FitContext<'_>,
    ) -> Result<(), PluginError> {
        let cfg = self.config.clone();
        let (n, dz, din) = (train.len(), train.dz(), train.dz() + train.du());
        if n < 4 {
            return Err(PluginError::data(format!(
                "{n} training transitions are too few"
            )));
        }
        let mut x = Vec::with_capacity(n * din);
        for i in 0..n {
            features(train, i, &mut x);
        }
        let (x_mean, x_std) = moments(&x, din);
        let (y_mean, y_std) = moments(train.z_pred(), dz);
        standardize(&mut x, &x_mean, &x_std);
        let mut y = train.z_pred().to_vec();
        standardize(&mut y, &y_mean, &y_std);
        let data = train::Data { x, y, din, dz };

        let mut rng = StdRng::seed_from_u64(ctx.seed());
        let mut idx: Vec<usize> = (0..n).collect();
        idx.shuffle(&mut rng);
        let n_held = (cfg.holdout * n as f64).round() as usize;
        let (held_out, rest) = idx.split_at(n_held);
        let mut sizes = vec![din];
        sizes.extend(std::iter::repeat_n(cfg.width, cfg.depth));
        sizes.push(2 * dz);
        let total = (cfg.members * cfg.epochs) as u64;
        let mut members = Vec::with_capacity(cfg.members);
        for m in 0..cfg.members {
            let mut member_rng = StdRng::seed_from_u64(rng.gen());
            let sample: Vec<usize> = if cfg.bootstrap {
                (0..rest.len())
                    .map(|_| rest[member_rng.gen_range(0..rest.len())])
                    .collect()
            } else {
                rest.to_vec()
            };
            let init = Mlp::init(&sizes, &mut member_rng);
            let base = (m * cfg.epochs) as u64;
            let mut done = |epoch: usize| {
                ctx.progress(
                    base + epoch as u64 + 1,
                    total,
                    &format!("member {} of {}", m + 1, cfg.members),
                );
                ctx.check_cancelled()
            };
            members.push(train::train(
                init,
                &data,
                &sample,
                held_out,
                &cfg,
                &mut member_rng,
                &mut done,
            )?);
        }
        ctx.progress(total, total, "trained");
        self.fitted = Some(Fitted {
            din,
            dz,
            x_mean,
            x_std,
            y_mean,
            y_std,
            members,
            scratch: Scratch::default(),
        });
        Ok(())
    }

    fn score(&mut self, queries: &Transitions<'_>, out: &mut [f32]) -> Result<(), PluginError> {
        let (log_score, eps, floor) = (
            self.config.log_score,
            self.config.eps,
            self.config.min_log_var,
        );
        let f = self
            .fitted
            .as_mut()
            .ok_or_else(|| PluginError::score("the ensemble has not been fitted"))?;
        if queries.dz() + queries.du() != f.din || queries.dz() != f.dz {
            return Err(PluginError::data(format!(
                "queries have Dz = {}, Du = {}; the ensemble was fitted on Dz = {}, Du = {}",
                queries.dz(),
                queries.du(),
                f.dz,
                f.din - f.dz
            )));
        }
        let (n, dz, m) = (queries.len(), f.dz, f.members.len());
        let s = &mut f.scratch;
        s.x.clear();
        for i in 0..n {
            features(queries, i, &mut s.x);
        }
        standardize(&mut s.x, &f.x_mean, &f.x_std);
        s.outs.resize_with(m, Vec::new);
        for (member, o) in f.members.iter().zip(s.outs.iter_mut()) {
            let y = member.forward(&s.x, n, &mut s.a, &mut s.b);
            o.clear();
            o.extend_from_slice(y);
        }
        // The divergence is invariant to the per-dimension scale of the
        // target, so it is computed in standardized units.
        for (i, slot) in out.iter_mut().enumerate() {
            s.mean.clear();
            s.log_var.clear();
            for o in &s.outs {
                let row = &o[i * 2 * dz..(i + 1) * 2 * dz];
                s.mean.extend_from_slice(&row[..dz]);
                s.log_var
                    .extend(row[dz..].iter().map(|&r| floored(r, floor)));
            }
            let d = jrd::jrd(&s.mean, &s.log_var, m, dz);
            *slot = if log_score {
                d.max(eps).ln() as f32
            } else {
                d as f32
            };
        }
        Ok(())
    }

    fn save(&self) -> Result<Vec<u8>, PluginError> {
        let f = self
            .fitted
            .as_ref()
            .ok_or_else(|| PluginError::state("nothing to save: not fitted"))?;
        Ok(state::encode(f))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        self.fitted = Some(state::decode(bytes)?);
        Ok(())
    }
}

export_plugin!(Ensemble);
