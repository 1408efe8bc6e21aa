//! The ensemble surrogate: M diagonal-Gaussian members, each an MLP from
//! (z, u) to the mean and log-variance of z_pred, trained by Gaussian NLL
//! from independent initialisations on bootstrap resamples. The score is the
//! Jensen-Renyi divergence of order 2 between the members' predictions
//! (`jrd`), in closed form.
//!
//! Inputs and targets enter the members as `oodtool_mlp::columns` describes
//! (categorical classes raw by default, columns constant in training held
//! at 0, every value clamped). A query whose (z, u) differs from a column
//! constant in training scores `novelty` higher than the divergence alone:
//! the spread of the training rows' scores, kept in the state. The
//! divergence is computed in f64 from member outputs clamped to finite
//! ranges (|mean| <= 1e12, log-variance <= 50), so no finite query gives NaN.
//!
//! Training is `oodtool_mlp`'s backpropagation and AdamW, one member after
//! another. Scoring splits the batch by rows over `threads` threads; each
//! runs all members as one ONNX graph (its own ONNX Runtime session, one
//! thread) and then the divergence on its rows.

pub mod config;
mod graph;
pub mod jrd;
mod state;
pub mod train;

use oodtool_sdk::{
    export_plugin, FitContext, LatentLayout, PluginError, PluginInfo, Surrogate, Transitions,
};
use rand::{rngs::StdRng, seq::SliceRandom, Rng, SeedableRng};

pub use config::EnsembleConfig;
use oodtool_mlp::{novelty_amount, Columns, Mlp};

pub struct Ensemble {
    config: EnsembleConfig,
    /// Per column of z: a class of a categorical part.
    categorical: Vec<bool>,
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
    /// How (z, u) and z_pred enter the members.
    pub x_cols: Columns,
    pub y_cols: Columns,
    /// Added to the score of a query that differs from a column constant in training.
    pub novelty: f32,
    pub members: Vec<Mlp>,
    /// Standardized query features, and one worker per scoring thread.
    pub x: Vec<f32>,
    pub workers: Vec<Worker>,
}

/// What one scoring thread owns: its own session over the members' graph
/// (one ONNX Runtime thread; started on first use, so that fitting never
/// needs ONNX Runtime), the members' outputs for its rows [M, rows, 2 dz],
/// and the divergence's buffers.
#[derive(Default)]
pub(crate) struct Worker {
    runner: Option<graph::MembersRunner>,
    outs: Vec<f32>,
    scratch: Scratch,
}

impl Worker {
    /// Scores the rows `x` [rows, din] into `out`.
    fn score(
        &mut self,
        x: &[f32],
        m: usize,
        dz: usize,
        cfg: &EnsembleConfig,
        out: &mut [f32],
    ) -> Result<(), PluginError> {
        let rows = out.len();
        let runner = self.runner.as_mut().expect("started before the threads");
        runner.run(x, rows, &mut self.outs)?;
        let o = Outputs {
            values: &self.outs,
            n: rows,
            m,
            dz,
        };
        score_rows(o, cfg, &mut self.scratch, out);
        Ok(())
    }
}

impl Fitted {
    pub fn new(
        din: usize,
        dz: usize,
        cols: [Columns; 2],
        novelty: f32,
        members: Vec<Mlp>,
    ) -> Fitted {
        let [x_cols, y_cols] = cols;
        Fitted {
            din,
            dz,
            x_cols,
            y_cols,
            novelty,
            members,
            x: Vec::new(),
            workers: Vec::new(),
        }
    }

    /// Refuses rows whose widths are not the fit's; `what` names them.
    fn check_widths(&self, rows: &Transitions<'_>, what: &str) -> Result<(), PluginError> {
        if rows.dz() + rows.du() != self.din || rows.dz() != self.dz {
            return Err(PluginError::data(format!(
                "{what} have Dz = {}, Du = {}; the ensemble was fitted on Dz = {}, Du = {}",
                rows.dz(),
                rows.du(),
                self.dz,
                self.din - self.dz
            )));
        }
        Ok(())
    }
}

/// The largest member mean and log-variance the divergence takes: beyond
/// them the members disagree beyond any threshold anyway, and f64 stays
/// finite (e^50 squared, and 1e24, are far inside its range).
const MEAN_LIMIT: f32 = 1e12;
const LOG_VAR_LIMIT: f32 = 50.0;

/// Training rows scored at fit for the novelty amount.
const NOVELTY_ROWS: usize = 2048;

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

/// Scores every row of the batch `o` into `out`.
fn score_rows(o: Outputs<'_>, cfg: &EnsembleConfig, s: &mut Scratch, out: &mut [f32]) {
    let Outputs { values, n, m, dz } = o;
    // The divergence is invariant to the per-dimension scale of the
    // target, so it is computed in standardized units.
    for (i, slot) in out.iter_mut().enumerate() {
        s.mean.clear();
        s.raw_log_var.clear();
        for k in 0..m {
            let row = &values[(k * n + i) * 2 * dz..(k * n + i + 1) * 2 * dz];
            // NaN.clamp stays NaN: a member output that is not a number
            // reads as the largest disagreement instead.
            let finite = |v: f32, limit: f32| {
                if v.is_nan() {
                    limit
                } else {
                    v.clamp(-limit, limit)
                }
            };
            s.mean
                .extend(row[..dz].iter().map(|&v| finite(v, MEAN_LIMIT)));
            s.raw_log_var
                .extend(row[dz..].iter().map(|&v| finite(v, LOG_VAR_LIMIT)));
        }
        let d = jrd::jrd_floored_with(&mut s.jrd, &s.mean, &s.raw_log_var, cfg.min_log_var, m, dz);
        let score = if cfg.log_score {
            d.max(cfg.eps).ln()
        } else {
            d
        };
        *slot = if score.is_nan() {
            f32::MAX
        } else {
            score.clamp(-f64::from(f32::MAX), f64::from(f32::MAX)) as f32
        };
    }
}

/// The scores of standardized rows `x` on the CPU, with the plain forward
/// pass: what the members' graph and `score_rows` compute, for the training
/// rows at fit.
fn divergences_cpu(f: &Fitted, x: &[f32], cfg: &EnsembleConfig) -> Vec<f32> {
    let (n, dz, m) = (x.len() / f.din, f.dz, f.members.len());
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let mut values = Vec::with_capacity(m * n * 2 * dz);
    for member in &f.members {
        values.extend_from_slice(member.forward(x, n, &mut a, &mut b));
    }
    let mut out = vec![0.0; n];
    let o = Outputs {
        values: &values,
        n,
        m,
        dz,
    };
    score_rows(o, cfg, &mut Scratch::default(), &mut out);
    out
}

fn features(t: &Transitions<'_>, i: usize, out: &mut Vec<f32>) {
    out.extend_from_slice(t.z_row(i));
    out.extend_from_slice(t.u_row(i));
}

/// The (z, u) of every row of `t`, standardized by `cols`, into `out`.
fn standardized_features(t: &Transitions<'_>, cols: &Columns, out: &mut Vec<f32>) {
    out.clear();
    for i in 0..t.len() {
        features(t, i, out);
    }
    cols.standardize(out);
}

impl Ensemble {
    /// The members' Gaussian negative log-likelihood of z_pred given (z, u)
    /// on `rows`, averaged over members, rows and dimensions, in
    /// standardized units: the loss each member is trained on, for judging a
    /// fit on rows it did not see.
    pub fn nll(&self, rows: &Transitions<'_>) -> Result<f64, PluginError> {
        let f = self
            .fitted
            .as_ref()
            .ok_or_else(|| PluginError::score("the ensemble has not been fitted"))?;
        f.check_widths(rows, "rows")?;
        let n = rows.len();
        let mut x = Vec::new();
        standardized_features(rows, &f.x_cols, &mut x);
        let mut y = rows.z_pred().to_vec();
        f.y_cols.standardize(&mut y);
        let data = train::Data {
            x,
            y,
            din: f.din,
            dz: f.dz,
        };
        let idx: Vec<usize> = (0..n).collect();
        let total: f64 = f
            .members
            .iter()
            .map(|m| train::nll(m, &data, &idx, self.config.min_log_var))
            .sum();
        Ok(total / f.members.len() as f64)
    }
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
            categorical: Vec::new(),
            fitted: None,
        })
    }

    fn config(&self) -> &EnsembleConfig {
        &self.config
    }

    fn use_layout(&mut self, layout: &LatentLayout) -> Result<(), PluginError> {
        self.categorical = layout.categorical_columns();
        Ok(())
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
        let x_cols = Columns::fit(&x, din, &self.categorical, cfg.categorical);
        let y_cols = Columns::fit(train.z_pred(), dz, &self.categorical, cfg.categorical);
        x_cols.standardize(&mut x);
        let mut y = train.z_pred().to_vec();
        y_cols.standardize(&mut y);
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
        let mut fitted = Fitted::new(din, dz, [x_cols, y_cols], 0.0, members);
        let rows: Vec<usize> = if n <= NOVELTY_ROWS {
            (0..n).collect()
        } else {
            rand::seq::index::sample(&mut rng, n, NOVELTY_ROWS).into_vec()
        };
        let xs: Vec<f32> = rows
            .iter()
            .flat_map(|&i| data.x[i * din..(i + 1) * din].iter().copied())
            .collect();
        let scores = divergences_cpu(&fitted, &xs, &cfg);
        fitted.novelty = novelty_amount(&scores);
        self.fitted = Some(fitted);
        Ok(())
    }

    fn score(&mut self, queries: &Transitions<'_>, out: &mut [f32]) -> Result<(), PluginError> {
        let cfg = self.config.clone();
        let f = self
            .fitted
            .as_mut()
            .ok_or_else(|| PluginError::score("the ensemble has not been fitted"))?;
        f.check_widths(queries, "queries")?;
        let (n, dz, m) = (queries.len(), f.dz, f.members.len());
        standardized_features(queries, &f.x_cols, &mut f.x);
        let threads = oodtool_mlp::threads(cfg.threads)
            .min(n.div_ceil(ROWS_PER_THREAD))
            .max(1);
        if f.workers.len() < threads {
            f.workers.resize_with(threads, Worker::default);
        }
        for w in &mut f.workers[..threads] {
            if w.runner.is_none() {
                w.runner = Some(graph::MembersRunner::new(&f.members, 1)?);
            }
        }
        // Each thread runs the members and the divergence on its own rows:
        // one session with several intra-op threads would hand each of the
        // graph's small operations across threads, a wake-up each.
        let rows = n.div_ceil(threads).max(1);
        let din = f.din;
        let jobs = f.workers[..threads]
            .iter_mut()
            .zip(out.chunks_mut(rows))
            .zip(f.x.chunks(rows * din));
        let cfg = &cfg;
        oodtool_mlp::parallel::run_jobs(jobs, |((w, o), x)| w.score(x, m, dz, cfg, o))?;
        for (i, slot) in out.iter_mut().enumerate() {
            let z = queries.z_row(i);
            if f.x_cols.novel(z) || f.x_cols.novel_tail(z.len(), queries.u_row(i)) {
                *slot += f.novelty;
            }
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
