//! The kNN surrogate: the mean Euclidean distance from a query's predicted
//! successor `z_pred` to its `k` nearest reference successors, searched with
//! FAISS (an exact flat index by default, IVF for large reference sets).
//!
//! The paper takes the neighbours among the calibration successors; here they
//! are the training successors, so that the calibration split stays disjoint
//! from the reference set and the conformal guarantee holds as stated.

// A library never prints: output is the binary's business.
#![deny(clippy::print_stdout, clippy::print_stderr)]

mod config;
pub mod index;
mod state;

use oodtool_sdk::{export_plugin, FitContext, PluginError, PluginInfo, Surrogate, Transitions};

pub use config::{IndexKind, KnnConfig, AUTO_IVF_FROM};
pub use index::KnnIndex;

pub struct KnnSurrogate {
    config: KnnConfig,
    fitted: Option<Fitted>,
}

struct Fitted {
    dz: usize,
    reference: Vec<f32>,
    index: KnnIndex,
    /// Reused between calls so that the hot path allocates nothing new
    /// beyond what FAISS returns.
    scratch: Vec<f32>,
    labels: Vec<i64>,
}

impl KnnSurrogate {
    fn build(
        &mut self,
        dz: usize,
        reference: Vec<f32>,
        centroids: Option<&[f32]>,
    ) -> Result<(), PluginError> {
        let n = reference.len() / dz.max(1);
        if n < self.config.k {
            return Err(PluginError::data(format!(
                "k = {} needs at least that many reference transitions; got {n}",
                self.config.k
            )));
        }
        let index = KnnIndex::build_with(&self.config, dz, n, &reference, centroids)?;
        self.fitted = Some(Fitted {
            dz,
            reference,
            index,
            scratch: Vec::new(),
            labels: Vec::new(),
        });
        Ok(())
    }

    fn fitted(&mut self) -> Result<&mut Fitted, PluginError> {
        self.fitted
            .as_mut()
            .ok_or_else(|| PluginError::score("the kNN surrogate has not been fitted"))
    }
}

impl Surrogate for KnnSurrogate {
    type Config = KnnConfig;

    fn info() -> PluginInfo {
        PluginInfo {
            name: "knn".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            summary:
                "mean Euclidean distance of z_pred to its k nearest training successors (FAISS)"
                    .into(),
            config_keys: KnnConfig::keys(),
        }
    }

    fn new(config: KnnConfig) -> Result<Self, PluginError> {
        config.validate()?;
        Ok(KnnSurrogate {
            config,
            fitted: None,
        })
    }

    fn config(&self) -> &KnnConfig {
        &self.config
    }

    fn fit(
        &mut self,
        train: &Transitions<'_>,
        ctx: &mut FitContext<'_>,
    ) -> Result<(), PluginError> {
        ctx.progress(0, 1, "building index");
        self.build(train.dz(), train.z_pred().to_vec(), None)?;
        ctx.progress(1, 1, "index built");
        Ok(())
    }

    fn score(&mut self, queries: &Transitions<'_>, out: &mut [f32]) -> Result<(), PluginError> {
        let (k, exclude_self, threads) =
            (self.config.k, self.config.exclude_self, self.config.threads);
        let fitted = self.fitted()?;
        if queries.dz() != fitted.dz {
            return Err(PluginError::data(format!(
                "queries have latent dimension {}, the reference set {}",
                queries.dz(),
                fitted.dz
            )));
        }
        if !exclude_self {
            fitted.index.search(
                queries.z_pred(),
                k,
                threads,
                &mut fitted.scratch,
                &mut fitted.labels,
            )?;
            for (i, slot) in out.iter_mut().enumerate() {
                *slot = mean_distance_skipping(&fitted.scratch[i * k..(i + 1) * k], usize::MAX);
            }
            return Ok(());
        }
        let n_ref = fitted.reference.len() / fitted.dz;
        if queries.len() != n_ref {
            return Err(PluginError::data(format!(
                "exclude_self scores the reference set itself: {} queries for {n_ref} reference transitions",
                queries.len()
            )));
        }
        let w = k + 1;
        fitted.index.search(
            queries.z_pred(),
            w,
            threads,
            &mut fitted.scratch,
            &mut fitted.labels,
        )?;
        for (i, slot) in out.iter_mut().enumerate() {
            let (d, l) = (
                &fitted.scratch[i * w..(i + 1) * w],
                &fitted.labels[i * w..(i + 1) * w],
            );
            // Drop the query's own entry, or the farthest if duplicates hid it.
            let own = l.iter().position(|&x| x == i as i64).unwrap_or(k);
            *slot = mean_distance_skipping(d, own);
        }
        Ok(())
    }

    fn save(&self) -> Result<Vec<u8>, PluginError> {
        let fitted = self
            .fitted
            .as_ref()
            .ok_or_else(|| PluginError::state("nothing to save: not fitted"))?;
        let centroids = fitted.index.centroids()?;
        Ok(state::encode(
            fitted.dz,
            centroids.as_deref(),
            &fitted.reference,
        ))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), PluginError> {
        let s = state::decode(bytes)?;
        self.build(s.dz, s.reference, s.centroids.as_deref())
    }
}

/// The mean of the square roots of `squared`, leaving out entry `skip`.
///
/// FAISS returns squared L2 distances, and marks a missing neighbour (an IVF
/// probe that found fewer than k) with a negative label and a huge distance:
/// such a query has no support and scores +inf.
fn mean_distance_skipping(squared: &[f32], skip: usize) -> f32 {
    let mut sum = 0.0f64;
    let mut count = 0usize;
    for (j, &d) in squared.iter().enumerate() {
        if j == skip {
            continue;
        }
        if !d.is_finite() || d >= f32::MAX {
            return f32::INFINITY;
        }
        sum += f64::from(d.max(0.0)).sqrt();
        count += 1;
    }
    (sum / count as f64) as f32
}

export_plugin!(KnnSurrogate);
