//! A template for third-party oodtool plugins: the Mahalanobis distance of
//! the predicted successor `z_pred` to the Gaussian fitted on the training
//! successors, `sqrt((x - mu)^T Sigma^-1 (x - mu))`, with a ridge on the
//! covariance so that a degenerate latent space still inverts.
//!
//! Copy this crate, rename it, and replace the maths: everything a plugin
//! needs is the `Surrogate` trait and the `export_plugin!` macro.

use ndarray::{Array1, Array2, ArrayView2, Axis};
use ndarray_linalg::{cholesky::*, triangular::*};
use oodtool_sdk::{
    export_plugin, limits, ConfigKey, FitContext, PluginError, PluginInfo, Surrogate, Transitions,
};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Added to the covariance diagonal, relative to its mean variance.
    pub ridge: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config { ridge: 1e-6 }
    }
}

pub struct Mahalanobis {
    config: Config,
    fitted: Option<Fitted>,
}

struct Fitted {
    mean: Array1<f64>,
    /// Lower Cholesky factor L of the covariance, Sigma = L L^T.
    chol: Array2<f64>,
}

impl Surrogate for Mahalanobis {
    type Config = Config;

    fn info() -> PluginInfo {
        PluginInfo {
            name: "mahalanobis".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            summary: "Mahalanobis distance of z_pred to the training successors' Gaussian".into(),
            config_keys: vec![ConfigKey::new(
                "ridge",
                "number",
                "1e-6",
                "added to the covariance diagonal, relative to the mean variance",
            )],
        }
    }

    fn new(config: Config) -> Result<Self, PluginError> {
        if !(config.ridge >= 0.0 && config.ridge.is_finite()) {
            return Err(PluginError::config("ridge", "must be a finite number >= 0"));
        }
        Ok(Mahalanobis {
            config,
            fitted: None,
        })
    }

    fn config(&self) -> &Config {
        &self.config
    }

    fn fit(
        &mut self,
        train: &Transitions<'_>,
        ctx: &mut FitContext<'_>,
    ) -> Result<(), PluginError> {
        let (n, dz) = (train.len(), train.dz());
        if n < 2 {
            return Err(PluginError::data("needs at least two training transitions"));
        }
        // Size every large buffer before making it: an allocation that
        // fails aborts the host process, and a Dz x Dz covariance of a wide
        // latent can exceed the machine. The SDK caps Dz already; this
        // refuses what the cap still lets through on a small machine.
        // The f64 copy of the data and its centred copy, the covariance and
        // its factor.
        let values = limits::product("the fit's buffers", &[2, n, dz])
            .and_then(|a| Ok(a.saturating_add(limits::product("the covariance", &[2, dz, dz])?)))
            .map_err(PluginError::data)?;
        limits::allocation("the fit's buffers", values, std::mem::size_of::<f64>())
            .map_err(PluginError::data)?;
        let x = ArrayView2::from_shape((n, dz), train.z_pred())
            .map_err(|e| PluginError::data(e.to_string()))?
            .mapv(f64::from);
        let mean = x.mean_axis(Axis(0)).expect("n >= 2");
        let centred = &x - &mean;
        let mut cov = centred.t().dot(&centred) / (n as f64 - 1.0);
        let mean_var = cov.diag().sum() / dz as f64;
        let ridge = self.config.ridge * mean_var.max(f64::MIN_POSITIVE);
        cov.diag_mut().mapv_inplace(|v| v + ridge);
        let chol = cov.cholesky(UPLO::Lower).map_err(|e| {
            PluginError::fit(format!(
                "covariance is not positive definite ({e}); raise `ridge`"
            ))
        })?;
        ctx.progress(1, 1, "covariance factored");
        self.fitted = Some(Fitted { mean, chol });
        Ok(())
    }

    fn score(&mut self, queries: &Transitions<'_>, out: &mut [f32]) -> Result<(), PluginError> {
        let f = self
            .fitted
            .as_ref()
            .ok_or_else(|| PluginError::score("not fitted"))?;
        let dz = f.mean.len();
        if queries.dz() != dz {
            return Err(PluginError::data(format!(
                "queries have Dz = {}, the plugin was fitted on {dz}",
                queries.dz()
            )));
        }
        let x = ArrayView2::from_shape((queries.len(), dz), queries.z_pred())
            .map_err(|e| PluginError::data(e.to_string()))?
            .mapv(f64::from);
        // Solve L y = (x - mu)^T for all queries at once; the distance is |y|.
        let centred = (&x - &f.mean).reversed_axes();
        let y = f
            .chol
            .solve_triangular(UPLO::Lower, Diag::NonUnit, &centred)
            .map_err(|e| PluginError::score(e.to_string()))?;
        for (slot, col) in out.iter_mut().zip(y.axis_iter(Axis(1))) {
            *slot = col.dot(&col).sqrt() as f32;
        }
        Ok(())
    }

    fn save(&self) -> Result<Vec<u8>, PluginError> {
        let f = self
            .fitted
            .as_ref()
            .ok_or_else(|| PluginError::state("not fitted"))?;
        let mut out = (f.mean.len() as u64).to_le_bytes().to_vec();
        for v in f.mean.iter().chain(f.chol.iter()) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        Ok(out)
    }

    fn load(&mut self, state: &[u8]) -> Result<(), PluginError> {
        let bad = || PluginError::state("not a Mahalanobis state");
        let dz = u64::from_le_bytes(
            state
                .get(..8)
                .ok_or_else(bad)?
                .try_into()
                .map_err(|_| bad())?,
        ) as usize;
        let values: Vec<f64> = state[8..]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        if dz == 0 || values.len() != dz + dz * dz {
            return Err(bad());
        }
        self.fitted = Some(Fitted {
            mean: Array1::from(values[..dz].to_vec()),
            chol: Array2::from_shape_vec((dz, dz), values[dz..].to_vec()).map_err(|_| bad())?,
        });
        Ok(())
    }
}

export_plugin!(Mahalanobis);

#[cfg(test)]
mod tests {
    use super::*;
    use oodtool_sdk::testing::check_roundtrip;
    use rand::{rngs::StdRng, Rng, SeedableRng};

    #[test]
    fn distance_of_an_axis_aligned_gaussian_matches_the_formula() {
        let mut rng = StdRng::seed_from_u64(3);
        let (n, dz) = (20000, 3);
        let scales = [1.0f32, 2.0, 0.5];
        let zp: Vec<f32> = (0..n * dz)
            .map(|i| (rng.gen::<f32>() * 2.0 - 1.0) * 3f32.sqrt() * scales[i % dz])
            .collect();
        let u = vec![0.0; n];
        let train = Transitions::new(n, dz, 1, &zp, &u, &zp).unwrap();
        let q = [1.0f32, 2.0, 0.5, 0.0, 0.0, 0.0];
        let queries = Transitions::new(2, dz, 1, &q, &[0.0, 0.0], &q).unwrap();
        let rt = check_roundtrip::<Mahalanobis>("{}", &train, &queries, 0).unwrap();
        assert!((rt.scores[0] - 3f32.sqrt()).abs() < 0.05, "{:?}", rt.scores);
        assert!(rt.scores[1] < 0.05, "{:?}", rt.scores);
    }
}
