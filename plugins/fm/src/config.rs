use oodtool_sdk::{ConfigKey, PluginError};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// 0.5 ||y_L||^2 after L Euler steps from y_0 = z_pred.
    Proxy,
    /// The negative log-density, with the divergence integrated along the path.
    LogDensity,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FmConfig {
    pub width: usize,
    pub depth: usize,
    pub epochs: usize,
    pub learning_rate: f64,
    pub batch: usize,
    /// Euler steps L from s = 0 to s = 1.
    pub steps: usize,
    pub mode: Mode,
    /// Hutchinson probes for the divergence; the exact trace when probes >= Dz.
    pub probes: usize,
    pub holdout: f64,
    pub patience: usize,
    /// Threads for training (the blocks of a batch split between them) and
    /// for the proxy score (the rows of a batch split between ONNX Runtime
    /// sessions of one thread each); 0 = one per core.
    pub threads: usize,
    /// How the classes of categorical latent parts enter the networks.
    pub categorical: oodtool_mlp::Categorical,
}

impl Default for FmConfig {
    fn default() -> Self {
        FmConfig {
            width: 128,
            depth: 3,
            epochs: 60,
            learning_rate: 1e-3,
            batch: 256,
            steps: 10,
            mode: Mode::Proxy,
            probes: 16,
            holdout: 0.1,
            patience: 8,
            threads: 0,
            categorical: oodtool_mlp::Categorical::Raw,
        }
    }
}

impl FmConfig {
    pub fn validate(&self) -> Result<(), PluginError> {
        oodtool_mlp::check_training(
            &[
                ("width", self.width),
                ("depth", self.depth),
                ("epochs", self.epochs),
                ("batch", self.batch),
                ("steps", self.steps),
                ("probes", self.probes),
            ],
            self.learning_rate,
            self.holdout,
        )
        .map_err(|(key, problem)| PluginError::config(key, problem))?;
        oodtool_sdk::limits::threads("threads", self.threads)
            .map_err(|e| PluginError::config("threads", e))?;
        Ok(())
    }

    pub fn keys() -> Vec<ConfigKey> {
        vec![
            ConfigKey::new(
                "width",
                "integer",
                "128",
                "hidden width of the vector field's MLP",
            ),
            ConfigKey::new(
                "depth",
                "integer",
                "3",
                "hidden layers of the vector field's MLP",
            ),
            ConfigKey::new("epochs", "integer", "60", "most training epochs"),
            ConfigKey::new("learning_rate", "number", "0.001", "AdamW learning rate"),
            ConfigKey::new("batch", "integer", "256", "minibatch size"),
            ConfigKey::new(
                "steps",
                "integer",
                "10",
                "Euler steps L from z_pred to the base",
            ),
            ConfigKey::new(
                "mode",
                "\"proxy\" | \"log_density\"",
                "\"proxy\"",
                "0.5 ||y_L||^2, or the negative log-density",
            ),
            ConfigKey::new(
                "probes",
                "integer",
                "16",
                "Hutchinson probes of the divergence (exact trace when >= Dz)",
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
                "threads",
                "integer",
                "0",
                "threads for training and the proxy score (0: one per core; the trained weights do not depend on it)",
            ),
            ConfigKey::new(
                "categorical",
                "\"raw\" | \"standardize\"",
                "\"raw\"",
                "classes of categorical latent parts: as they are (0 to 1), or standardized like continuous columns",
            ),
        ]
    }
}
