use serde::{de::DeserializeOwned, Serialize};

use crate::{ConfigKey, FitContext, LatentLayout, PluginError, Transitions};

/// What a plugin says about itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PluginInfo {
    /// The name users pass to `oodtool fit --surrogate`.
    pub name: String,
    /// The plugin's own semantic version (not the SDK's).
    pub version: String,
    pub summary: String,
    pub config_keys: Vec<ConfigKey>,
}

/// An OOD surrogate `Psi(z, u)`: larger scores mean less support.
///
/// The SDK calls `new` with the parsed config, then `fit` or `load`, then
/// `score` any number of times. Errors and panics in any of them reach the
/// host as [`PluginError`]s.
pub trait Surrogate: Sized + Send + 'static {
    /// The configuration; use `#[serde(deny_unknown_fields, default)]`.
    type Config: Serialize + DeserializeOwned;

    fn info() -> PluginInfo;

    /// Validates the config (a `PluginError::config` names the bad key).
    fn new(config: Self::Config) -> Result<Self, PluginError>;

    /// The latent's layout (which columns are the classes of categorical
    /// variables), called once after `new` and before `fit` or `load` when
    /// the host knows it. A plugin that ignores it, as the default does,
    /// treats every column as continuous; the host calls it with the layout
    /// recorded at fit time when it restores a detector.
    fn use_layout(&mut self, layout: &LatentLayout) -> Result<(), PluginError> {
        let _ = layout;
        Ok(())
    }

    /// The config in force, defaults filled in; the host stores it in the detector.
    fn config(&self) -> &Self::Config;

    fn fit(&mut self, train: &Transitions<'_>, ctx: &mut FitContext<'_>)
        -> Result<(), PluginError>;

    /// Writes one score per query into `out` (`out.len() == queries.len()`).
    ///
    /// The host never calls `score` on one instance from two threads at
    /// once: a filter shared by a planner's threads serves each instance
    /// behind a lock, so a plugin may keep scratch buffers and lazily
    /// started sessions in `self`. A score must not depend on the other
    /// queries of its batch.
    fn score(&mut self, queries: &Transitions<'_>, out: &mut [f32]) -> Result<(), PluginError>;

    /// The fitted state as bytes; `load` on a fresh instance with the same
    /// config must reproduce identical scores.
    fn save(&self) -> Result<Vec<u8>, PluginError>;

    fn load(&mut self, state: &[u8]) -> Result<(), PluginError>;
}
