use oodtool_sdk::{ConfigKey, PluginError};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnsembleConfig {
    /// Number of members M.
    pub members: usize,
    /// Hidden width of each member's MLP.
    pub width: usize,
    /// Hidden layers of each member's MLP.
    pub depth: usize,
    pub epochs: usize,
    pub learning_rate: f64,
    pub batch: usize,
    /// Soft floor of the predicted log-variance (in standardized units):
    /// successors from a deterministic model would otherwise drive the
    /// variances to zero.
    pub min_log_var: f32,
    /// Train each member on a bootstrap resample of the training part.
    pub bootstrap: bool,
    /// Fraction of the training set held out for early stopping.
    pub holdout: f64,
    /// Epochs without improvement on the held-out part before stopping.
    pub patience: usize,
    /// Score log(max(JRD, eps)) instead of JRD.
    pub log_score: bool,
    pub eps: f64,
    /// Threads for training (the blocks of a batch split between them) and
    /// scoring (the rows of a batch); 0 = one per core.
    pub threads: usize,
    /// How the classes of categorical latent parts enter the networks.
    pub categorical: oodtool_mlp::Categorical,
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        EnsembleConfig {
            members: 10,
            width: 64,
            depth: 2,
            epochs: 60,
            learning_rate: 1e-3,
            batch: 256,
            min_log_var: -8.0,
            bootstrap: true,
            holdout: 0.1,
            patience: 8,
            log_score: false,
            eps: 1e-12,
            threads: 0,
            categorical: oodtool_mlp::Categorical::Standardize,
        }
    }
}

impl EnsembleConfig {
    pub fn validate(&self) -> Result<(), PluginError> {
        if self.members < 2 {
            return Err(PluginError::config(
                "members",
                format!(
                    "M = {} members cannot disagree; use at least 2",
                    self.members
                ),
            ));
        }
        oodtool_mlp::check_training(
            &[
                ("members", self.members),
                ("width", self.width),
                ("depth", self.depth),
                ("epochs", self.epochs),
                ("batch", self.batch),
            ],
            self.learning_rate,
            self.holdout,
        )
        .map_err(|(key, problem)| PluginError::config(key, problem))?;
        oodtool_sdk::limits::threads("threads", self.threads)
            .map_err(|e| PluginError::config("threads", e))?;
        if !self.min_log_var.is_finite() {
            return Err(PluginError::config("min_log_var", "must be finite"));
        }
        if self.eps.is_nan() || self.eps <= 0.0 {
            return Err(PluginError::config("eps", "must be positive"));
        }
        Ok(())
    }

    pub fn keys() -> Vec<ConfigKey> {
        vec![
            ConfigKey::new(
                "members",
                "integer",
                "10",
                "ensemble members M (at least 2)",
            ),
            ConfigKey::new(
                "width",
                "integer",
                "64",
                "hidden width of each member's MLP",
            ),
            ConfigKey::new(
                "depth",
                "integer",
                "2",
                "hidden layers of each member's MLP",
            ),
            ConfigKey::new("epochs", "integer", "60", "most training epochs per member"),
            ConfigKey::new("learning_rate", "number", "0.001", "AdamW learning rate"),
            ConfigKey::new("batch", "integer", "256", "minibatch size"),
            ConfigKey::new(
                "min_log_var",
                "number",
                "-8.0",
                "soft floor of the log-variance (standardized units)",
            ),
            ConfigKey::new(
                "bootstrap",
                "boolean",
                "true",
                "train each member on a bootstrap resample",
            ),
            ConfigKey::new(
                "holdout",
                "number",
                "0.1",
                "fraction held out for early stopping",
            ),
            ConfigKey::new(
                "patience",
                "integer",
                "8",
                "epochs without held-out improvement before stopping",
            ),
            ConfigKey::new(
                "log_score",
                "boolean",
                "false",
                "score log(max(JRD, eps)) instead of JRD",
            ),
            ConfigKey::new(
                "eps",
                "number",
                "1e-12",
                "floor inside the log of log_score",
            ),
            ConfigKey::new(
                "threads",
                "integer",
                "0",
                "threads for training and scoring, the batch split by rows (0: one per core; the trained weights do not depend on it)",
            ),
            ConfigKey::new(
                "categorical",
                "\"raw\" | \"standardize\"",
                "\"standardize\"",
                "classes of categorical latent parts: as they are (0 to 1), or standardized like continuous columns",
            ),
        ]
    }
}
