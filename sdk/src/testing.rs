//! Test support for plugin authors: run a plugin through the real ABI,
//! in-process, with one call.

use crate::{LoadError, NoProgress, PluginError, PluginLibrary, Surrogate, Transitions};

/// The plugin `T` as the host would see it after loading, without building
/// a shared library: the same root module, vtables and error conversion.
pub fn in_process<T: Surrogate>() -> Result<PluginLibrary, LoadError> {
    PluginLibrary::from_module(crate::root_module_for::<T>())
}

/// A fitted plugin's saved state, its scores of some queries, and its
/// configuration as it reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted {
    pub state: Vec<u8>,
    pub scores: Vec<f32>,
    pub config_json: String,
}

/// Creates `T` from `config_json` through the ABI, fits it on `train` with
/// `seed`, scores `queries` and saves its state: for comparing what two
/// configurations (or two seeds) give.
pub fn fit_and_score<T: Surrogate>(
    config_json: &str,
    train: &Transitions<'_>,
    queries: &Transitions<'_>,
    seed: u64,
) -> Result<Fitted, PluginError> {
    let mut fitted = library::<T>()?.create(config_json)?;
    fitted.fit(train, seed, &mut NoProgress)?;
    let mut scores = vec![0.0; queries.len()];
    fitted.score(queries, &mut scores)?;
    Ok(Fitted {
        state: fitted.save()?,
        scores,
        config_json: fitted.config_json()?,
    })
}

/// Creates `T` from `config_json` through the ABI, fits it on `train` with
/// `seed`, and restores its saved state into a plain `T`: for reading what
/// the plugin's own crate offers beyond the ABI (a held-out loss, say) from
/// a fit made the way the host makes it.
pub fn fit_restored<T: Surrogate>(
    config_json: &str,
    train: &Transitions<'_>,
    seed: u64,
) -> Result<T, PluginError> {
    let mut fitted = library::<T>()?.create(config_json)?;
    fitted.fit(train, seed, &mut NoProgress)?;
    let mut plain = T::new(crate::parse_config(config_json)?)?;
    plain.load(&fitted.save()?)?;
    Ok(plain)
}

fn library<T: Surrogate>() -> Result<PluginLibrary, PluginError> {
    in_process::<T>().map_err(|e| PluginError::new(crate::ErrorKind::Other, e.to_string()))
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
    let Fitted {
        state,
        scores,
        config_json: config,
    } = fit_and_score::<T>(config_json, train, queries, seed)?;
    let mut restored = library::<T>()?.create(&config)?;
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
