//! Test support for plugin authors: run a plugin through the real ABI,
//! in-process, with one call.

use crate::{LoadError, NoProgress, PluginError, PluginLibrary, Surrogate, Transitions};

/// The plugin `T` as the host would see it after loading, without building
/// a shared library: the same root module, vtables and error conversion.
pub fn in_process<T: Surrogate>() -> Result<PluginLibrary, LoadError> {
    PluginLibrary::from_module(crate::root_module_for::<T>())
}

/// What [`check_roundtrip`] measured.
#[derive(Debug, Clone)]
pub struct Roundtrip {
    pub scores: Vec<f32>,
    pub state_bytes: usize,
    pub config_json: String,
}

/// Creates `T` from `config_json` through the ABI, fits it on `train` with
/// `seed`, scores `queries`, saves, restores into a fresh instance, scores
/// again, and fails unless both score vectors are bit-identical.
pub fn check_roundtrip<T: Surrogate>(
    config_json: &str,
    train: &Transitions<'_>,
    queries: &Transitions<'_>,
    seed: u64,
) -> Result<Roundtrip, PluginError> {
    let lib =
        in_process::<T>().map_err(|e| PluginError::new(crate::ErrorKind::Other, e.to_string()))?;
    let mut fitted = lib.create(config_json)?;
    fitted.fit(train, seed, &mut NoProgress)?;
    let mut scores = vec![0.0; queries.len()];
    fitted.score(queries, &mut scores)?;
    let state = fitted.save()?;
    let config = fitted.config_json()?;

    let mut restored = lib.create(&config)?;
    restored.load(&state)?;
    let mut again = vec![0.0; queries.len()];
    restored.score(queries, &mut again)?;
    if let Some(i) = (0..scores.len()).find(|&i| scores[i].to_bits() != again[i].to_bits()) {
        return Err(PluginError::state(format!(
            "restored plugin scores query {i} as {} where the fitted one gave {}",
            again[i], scores[i]
        )));
    }
    Ok(Roundtrip {
        scores,
        state_bytes: state.len(),
        config_json: config,
    })
}
