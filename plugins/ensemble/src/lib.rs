//! The ensemble surrogate: M diagonal-Gaussian members, each an MLP from
//! (z, u) to the mean and log-variance of z_pred, trained by Gaussian NLL
//! from independent initialisations on bootstrap resamples. The score is the
//! Jensen-Renyi divergence of order 2 between the members' predictions
//! (`jrd`), in closed form.
//!
//! Training uses candle (autodiff, AdamW) on the CPU. Scoring runs all
//! members as one ONNX graph on ONNX Runtime, then the divergence with the
//! batch split by rows over `threads` threads.

pub mod config;
mod graph;
pub mod jrd;
mod state;
pub mod train;

use oodtool_sdk::{export_plugin, FitContext, PluginError, PluginInfo, Surrogate, Transitions};
use rand::{rngs::StdRng, seq::SliceRandom, Rng, SeedableRng};

pub use config::EnsembleConfig;
use oodtool_mlp::{moments, standardize, Mlp};

pub struct Ensemble {
    config: EnsembleConfig,
    fitted: Option<Fitted>,
}

/// One scoring thread's buffers.
#[derive(Default)]
pub(crate) struct Scratch {
    mean: Vec<f32>,
    raw_log_var: Vec<f32>,
    jrd: jrd::Scratch,
}

pub(crate) struct Fitted {
    pub din: usize,
    pub dz: usize,
    pub x_mean: Vec<f32>,
    pub x_std: Vec<f32>,
    pub y_mean: Vec<f32>,
    pub y_std: Vec<f32>,
    pub members: Vec<Mlp>,
    /// Standardized query features, the members' outputs [M, n, 2 dz], and
    /// one scratch per scoring thread.
    pub x: Vec<f32>,
    pub outs: Vec<f32>,
    pub scratch: Vec<Scratch>,
    /// The members' graph, started on first use so that fitting never
    /// needs ONNX Runtime.
    pub runner: Option<graph::MembersRunner>,
}

impl Fitted {
    /// `stats` are the means and deviations of (z, u) and of z_pred.
    pub fn new(din: usize, dz: usize, stats: [Vec<f32>; 4], members: Vec<Mlp>) -> Fitted {
        let [x_mean, x_std, y_mean, y_std] = stats;
        Fitted {
            din,
            dz,
            x_mean,
            x_std,
            y_mean,
            y_std,
            members,
            x: Vec::new(),
            outs: Vec::new(),
            scratch: Vec::new(),
            runner: None,
        }
    }
}

/// Batches smaller than this are scored on the calling thread alone: a
/// thread costs more to start than it would save.
const ROWS_PER_THREAD: usize = 16;

/// The members' raw outputs for a batch: [m, n, 2 dz].
#[derive(Clone, Copy)]
struct Outputs<'a> {
    values: &'a [f32],
    n: usize,
    m: usize,
    dz: usize,
}

/// Scores rows `first..first + out.len()` of the batch.
fn score_rows(
    o: Outputs<'_>,
    cfg: &EnsembleConfig,
    first: usize,
    s: &mut Scratch,
    out: &mut [f32],
) {
    let Outputs { values, n, m, dz } = o;
    // The divergence is invariant to the per-dimension scale of the
    // target, so it is computed in standardized units.
    for (r, slot) in out.iter_mut().enumerate() {
        let i = first + r;
        s.mean.clear();
        s.raw_log_var.clear();
        for k in 0..m {
            let row = &values[(k * n + i) * 2 * dz..(k * n + i + 1) * 2 * dz];
            s.mean.extend_from_slice(&row[..dz]);
            s.raw_log_var.extend_from_slice(&row[dz..]);
        }
        let d = jrd::jrd_floored_with(&mut s.jrd, &s.mean, &s.raw_log_var, cfg.min_log_var, m, dz);
        *slot = if cfg.log_score {
            d.max(cfg.eps).ln() as f32
        } else {
            d as f32
        };
    }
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
        oodtool_mlp::check_network(&sizes, cfg.members).map_err(PluginError::data)?;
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
        self.fitted = Some(Fitted::new(
            din,
            dz,
            [x_mean, x_std, y_mean, y_std],
            members,
        ));
        Ok(())
    }

    fn score(&mut self, queries: &Transitions<'_>, out: &mut [f32]) -> Result<(), PluginError> {
        let cfg = self.config.clone();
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
        f.x.clear();
        for i in 0..n {
            features(queries, i, &mut f.x);
        }
        standardize(&mut f.x, &f.x_mean, &f.x_std);
        if f.runner.is_none() {
            f.runner = Some(graph::MembersRunner::new(&f.members, 1)?);
        }
        let runner = f.runner.as_mut().expect("started above");
        runner.run(&f.x, n, &mut f.outs)?;
        let threads = match cfg.threads {
            0 => std::thread::available_parallelism().map_or(1, |t| t.get()),
            t => t,
        }
        .min(n.div_ceil(ROWS_PER_THREAD))
        .max(1);
        f.scratch.resize_with(threads, Scratch::default);
        let rows = n.div_ceil(threads);
        let outs = Outputs {
            values: &f.outs,
            n,
            m,
            dz,
        };
        let mut blocks = out.chunks_mut(rows).zip(f.scratch.iter_mut()).enumerate();
        let first = blocks.next();
        std::thread::scope(|scope| {
            for (b, (o, s)) in blocks {
                let cfg = &cfg;
                scope.spawn(move || score_rows(outs, cfg, b * rows, s, o));
            }
            if let Some((_, (o, s))) = first {
                score_rows(outs, &cfg, 0, s, o);
            }
        });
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
