//! The flow-matching surrogate: a conditional vector field v(y, s | z, u),
//! an MLP trained on y_s = (1 - s) z_pred + s eps with target eps - z_pred
//! (s ~ U[0, 1], eps ~ N(0, I)), so that integrating it from s = 0 carries
//! z_pred to the Gaussian base. The score integrates L Euler steps from
//! y_0 = z_pred and returns 0.5 ||y_L||^2 (`proxy`), or the negative
//! log-density, -log N(y_L) - integral of div v along the path, with the
//! divergence by Hutchinson probes (`log_density`). The proxy leaves out that
//! log-determinant term, so it ranks like the density only roughly.
//!
//! Everything is in standardized units (z_pred, z and u each standardized
//! on the training set, as `oodtool_mlp::columns` describes: categorical
//! classes raw by default, columns constant in training held at 0, every
//! value clamped). A query whose z or z_pred differs from a column that was
//! constant in training (a one-hot class never active there) scores
//! `novelty` higher than the network alone gives it: the spread of the
//! network's scores over the training rows, kept in the state. So a row
//! that activates a never-seen class scores exactly that much above the
//! same row without it. Training is `oodtool_mlp`'s backpropagation and
//! AdamW; the proxy score runs as one ONNX graph on ONNX Runtime (the batch
//! split by rows between single-threaded sessions), the log-density mode as
//! a plain forward pass with forward-mode tangents.

pub mod config;
mod graph;
mod proxy_cpu;
mod train;

use oodtool_mlp::bytes::{Reader, Writer};
use oodtool_mlp::{novelty_amount, Columns, Mlp};
use oodtool_sdk::{
    export_plugin, FitContext, LatentLayout, PluginError, PluginInfo, Surrogate, Transitions,
};
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

pub use config::{FmConfig, Mode};

pub struct FlowMatching {
    config: FmConfig,
    /// Per column of z: a class of a categorical part.
    categorical: Vec<bool>,
    fitted: Option<Fitted>,
}

struct Fitted {
    dz: usize,
    du: usize,
    /// How (z, u) and z_pred enter the field.
    c: Columns,
    y: Columns,
    /// Added to the score of a query that differs from a column constant in training.
    novelty: f32,
    field: Mlp,
    bufs: [Vec<f32>; 4],
    input: Vec<f32>,
    /// The proxy graph's session, and its standardized inputs.
    proxy: Option<graph::ProxyRunner>,
    y_buf: Vec<f32>,
    cond: Vec<f32>,
}

/// The state before the novelty amount was kept (read, never written).
const MAGIC_1: &[u8; 8] = b"OODFM001";
const MAGIC: &[u8; 8] = b"OODFM002";

/// Training rows scored at fit for the novelty amount.
const NOVELTY_ROWS: usize = 2048;

/// Probe vectors for one query, seeded by its own values so that its score
/// does not depend on the batch it comes in.
fn probes_for(row: &[f32], dz: usize, count: usize) -> Vec<f32> {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in row {
        h = (h ^ u64::from(v.to_bits())).wrapping_mul(0x0100_0000_01b3);
    }
    let mut rng = StdRng::seed_from_u64(h);
    (0..count * dz)
        .map(|_| rng.sample(StandardNormal))
        .collect()
}

impl Fitted {
    fn new(dz: usize, du: usize, c: Columns, y: Columns, novelty: f32, field: Mlp) -> Fitted {
        Fitted {
            dz,
            du,
            c,
            y,
            novelty,
            field,
            bufs: Default::default(),
            input: Vec::new(),
            proxy: None,
            y_buf: Vec::new(),
            cond: Vec::new(),
        }
    }

    /// Query i differs from a column constant in training.
    fn novel(&self, q: &Transitions<'_>, i: usize) -> bool {
        let z = q.z_row(i);
        self.y.novel(q.z_pred_row(i)) || self.c.novel(z) || self.c.novel_tail(z.len(), q.u_row(i))
    }

    /// Standardized conditioning (z, u) of query i.
    fn condition(&self, q: &Transitions<'_>, i: usize, out: &mut Vec<f32>) {
        out.clear();
        out.extend(
            q.z_row(i)
                .iter()
                .chain(q.u_row(i))
                .enumerate()
                .map(|(j, v)| self.c.value(j, *v)),
        );
    }

    /// The proxy score for the whole batch, through the graph of the
    /// unrolled Euler steps.
    fn score_proxy(
        &mut self,
        q: &Transitions<'_>,
        out: &mut [f32],
        cfg: &FmConfig,
    ) -> Result<(), PluginError> {
        let (n, dz, dc) = (q.len(), self.dz, self.dz + self.du);
        if self.proxy.is_none() {
            self.proxy = Some(graph::ProxyRunner::new(
                &self.field,
                dz,
                dc,
                cfg.steps,
                oodtool_mlp::threads(cfg.threads),
            )?);
        }
        self.y_buf.clear();
        self.y_buf.extend_from_slice(q.z_pred());
        self.y.standardize(&mut self.y_buf);
        self.cond.clear();
        self.cond.reserve(n * dc);
        for i in 0..n {
            for (j, v) in q.z_row(i).iter().chain(q.u_row(i)).enumerate() {
                self.cond.push(self.c.value(j, *v));
            }
        }
        let runner = self.proxy.as_mut().expect("started above");
        runner.run(&self.y_buf, &self.cond, out)
    }

    /// The negative log-density of query i: Euler steps with the divergence
    /// of the field accumulated along the path.
    fn log_density_nll(&mut self, q: &Transitions<'_>, i: usize, cfg: &FmConfig) -> f32 {
        let (dz, steps) = (self.dz, cfg.steps);
        let mut cond = Vec::new();
        self.condition(q, i, &mut cond);
        let mut y = q.z_pred_row(i).to_vec();
        self.y.standardize(&mut y);
        let exact = cfg.probes >= dz;
        let n_probes = if exact { dz } else { cfg.probes };
        let probes = if exact {
            Vec::new()
        } else {
            probes_for(q.z_pred_row(i), dz, n_probes)
        };
        let h = 1.0 / steps as f32;
        let mut divergence = 0.0f64;
        let mut tangent = vec![0.0f32; dz + 1 + cond.len()];
        let mut v = vec![0.0f32; dz];
        for l in 0..steps {
            self.input.clear();
            self.input.extend_from_slice(&y);
            self.input.push(l as f32 * h);
            self.input.extend_from_slice(&cond);
            let mut trace = 0.0f64;
            for p in 0..n_probes {
                tangent.fill(0.0);
                if exact {
                    tangent[p] = 1.0;
                } else {
                    tangent[..dz].copy_from_slice(&probes[p * dz..(p + 1) * dz]);
                }
                let (out, jt) = self
                    .field
                    .forward_tangent(&self.input, &tangent, &mut self.bufs);
                trace += (0..dz)
                    .map(|k| f64::from(tangent[k]) * f64::from(jt[k]))
                    .sum::<f64>();
                if p == 0 {
                    v.copy_from_slice(out);
                }
            }
            divergence += f64::from(h)
                * if exact {
                    trace
                } else {
                    trace / n_probes as f64
                };
            for (yk, vk) in y.iter_mut().zip(&v) {
                *yk += h * vk;
            }
        }
        let sq: f64 = y.iter().map(|v| f64::from(*v) * f64::from(*v)).sum();
        let log_base = -0.5 * sq - 0.5 * dz as f64 * (2.0 * std::f64::consts::PI).ln();
        (-(log_base + divergence)) as f32
    }
}

impl FlowMatching {
    /// The flow-matching loss of the fitted field on `rows`, for judging a
    /// fit on rows it did not see: the mean over values of
    /// (v(y_s, s | z, u) - (eps - y))^2, with y the standardized z_pred and
    /// y_s = (1 - s) y + s eps, for the given times `s` (one per row) and
    /// noise `eps` (Dz per row, in standardized units, where the base is
    /// N(0, I)). Training minimises this loss with fresh s and eps.
    pub fn regression_loss(
        &self,
        rows: &Transitions<'_>,
        s: &[f32],
        eps: &[f32],
    ) -> Result<f64, PluginError> {
        let f = self
            .fitted
            .as_ref()
            .ok_or_else(|| PluginError::score("the flow has not been fitted"))?;
        let (n, dz) = (rows.len(), f.dz);
        if rows.dz() != dz || rows.du() != f.du || s.len() != n || eps.len() != n * dz {
            return Err(PluginError::data(format!(
                "{n} rows with Dz = {}, Du = {}, {} times and {} noise values; the flow takes Dz = {dz}, Du = {}, one time and Dz noise values a row",
                rows.dz(),
                rows.du(),
                s.len(),
                eps.len(),
                f.du
            )));
        }
        let (mut x, mut target) = (Vec::new(), Vec::new());
        let (mut y, mut c) = (Vec::with_capacity(dz), Vec::new());
        for i in 0..n {
            y.clear();
            y.extend_from_slice(rows.z_pred_row(i));
            f.y.standardize(&mut y);
            f.condition(rows, i, &mut c);
            train::push_example(
                &y,
                &c,
                s[i],
                &eps[i * dz..(i + 1) * dz],
                &mut x,
                &mut target,
            );
        }
        Ok(train::loss(&f.field, &x, &target, n))
    }
}

impl Surrogate for FlowMatching {
    type Config = FmConfig;

    fn info() -> PluginInfo {
        PluginInfo {
            name: "fm".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            summary: "flow matching: integrate a conditional vector field from z_pred to the Gaussian base".into(),
            config_keys: FmConfig::keys(),
        }
    }

    fn new(config: FmConfig) -> Result<Self, PluginError> {
        config.validate()?;
        Ok(FlowMatching {
            config,
            categorical: Vec::new(),
            fitted: None,
        })
    }

    fn config(&self) -> &FmConfig {
        &self.config
    }

    fn use_layout(&mut self, layout: &LatentLayout) -> Result<(), PluginError> {
        self.categorical = layout.categorical_columns();
        Ok(())
    }

    fn fit(&mut self, t: &Transitions<'_>, ctx: &mut FitContext<'_>) -> Result<(), PluginError> {
        let (n, dz, du) = (t.len(), t.dz(), t.du());
        if n < 4 {
            return Err(PluginError::data(format!(
                "{n} training transitions are too few"
            )));
        }
        let mut c = Vec::with_capacity(n * (dz + du));
        for i in 0..n {
            c.extend_from_slice(t.z_row(i));
            c.extend_from_slice(t.u_row(i));
        }
        let mode = self.config.categorical;
        let c_cols = Columns::fit(&c, dz + du, &self.categorical, mode);
        let y_cols = Columns::fit(t.z_pred(), dz, &self.categorical, mode);
        c_cols.standardize(&mut c);
        let mut y = t.z_pred().to_vec();
        y_cols.standardize(&mut y);
        let mut rng = StdRng::seed_from_u64(ctx.seed());
        let mut sizes = vec![2 * dz + 1 + du];
        sizes.extend(std::iter::repeat_n(self.config.width, self.config.depth));
        sizes.push(dz);
        oodtool_mlp::check_network(&sizes, 1).map_err(PluginError::data)?;
        let init = Mlp::init(&sizes, &mut rng);
        let epochs = self.config.epochs as u64;
        let mut done = |e: usize| {
            ctx.progress(e as u64 + 1, epochs, "training the vector field");
            ctx.check_cancelled()
        };
        let data = train::Data {
            c,
            y,
            dz,
            dc: dz + du,
        };
        let threads = oodtool_mlp::threads(self.config.threads);
        let field = train::train(init, &data, &self.config, threads, &mut rng, &mut done)?;
        let mut fitted = Fitted::new(dz, du, c_cols, y_cols, 0.0, field);
        // The novelty amount from up to NOVELTY_ROWS training rows, seeded.
        let rows: Vec<usize> = if n <= NOVELTY_ROWS {
            (0..n).collect()
        } else {
            rand::seq::index::sample(&mut rng, n, NOVELTY_ROWS).into_vec()
        };
        let pick = |v: &[f32], w: usize| -> Vec<f32> {
            rows.iter()
                .flat_map(|&i| v[i * w..(i + 1) * w].iter().copied())
                .collect()
        };
        let (ys, cs) = (pick(&data.y, dz), pick(&data.c, dz + du));
        let scores = proxy_cpu::scores(&fitted.field, &ys, &cs, dz, self.config.steps, threads)?;
        fitted.novelty = novelty_amount(&scores);
        self.fitted = Some(fitted);
        Ok(())
    }

    fn score(&mut self, queries: &Transitions<'_>, out: &mut [f32]) -> Result<(), PluginError> {
        let cfg = self.config.clone();
        let f = self
            .fitted
            .as_mut()
            .ok_or_else(|| PluginError::score("the flow has not been fitted"))?;
        if queries.dz() != f.dz || queries.du() != f.du {
            return Err(PluginError::data(format!(
                "queries have Dz = {}, Du = {}; the flow was fitted on Dz = {}, Du = {}",
                queries.dz(),
                queries.du(),
                f.dz,
                f.du
            )));
        }
        match cfg.mode {
            Mode::Proxy => f.score_proxy(queries, out, &cfg)?,
            Mode::LogDensity => {
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot = f.log_density_nll(queries, i, &cfg);
                }
            }
        }
        for (i, slot) in out.iter_mut().enumerate() {
            if f.novel(queries, i) {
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
        let mut w = Writer(MAGIC.to_vec());
        w.u64(f.dz);
        w.u64(f.du);
        for v in [&f.c.mean, &f.c.std, &f.y.mean, &f.y.std] {
            w.vec(v);
        }
        w.vec(&[f.novelty]);
        w.mlp(&f.field);
        Ok(w.0)
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        let (body, with_novelty) = oodtool_mlp::bytes::versioned(bytes, MAGIC, MAGIC_1)
            .ok_or_else(|| PluginError::state("not a flow-matching state (bad magic)"))?;
        let bad = |e: &str| PluginError::state(format!("flow-matching state: {e}"));
        let mut r = Reader(body);
        let (dz, du) = (r.u64().map_err(bad)?, r.u64().map_err(bad)?);
        let (c_mean, c_std, y_mean, y_std) = (
            r.vec().map_err(bad)?,
            r.vec().map_err(bad)?,
            r.vec().map_err(bad)?,
            r.vec().map_err(bad)?,
        );
        let novelty = r.novelty(with_novelty).map_err(bad)?;
        let field = r.mlp().map_err(bad)?;
        // Every size the scorer will index by must agree, so that a state
        // that loads can be scored (the vector field takes [y, s, c]).
        let (c, y) = (
            Columns {
                mean: c_mean,
                std: c_std,
            },
            Columns {
                mean: y_mean,
                std: y_std,
            },
        );
        let consistent = dz.checked_add(du).is_some_and(|w| {
            c.check(w) && field.layers[0].n_in == w.saturating_add(dz).saturating_add(1)
        }) && y.check(dz)
            && field.n_out() == dz;
        if !r.finished() || !consistent {
            return Err(bad("trailing or inconsistent data"));
        }
        self.fitted = Some(Fitted::new(dz, du, c, y, novelty, field));
        Ok(())
    }
}

export_plugin!(FlowMatching);
