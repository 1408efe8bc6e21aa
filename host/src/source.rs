//! Where transitions come from: a latent-transition file, or an observation
//! file that a world-model bundle encodes on the fly.

use std::path::Path;

use crate::detector::Meta;
use crate::progress::Report;
use crate::world_model::encode::encode_observations;
use crate::world_model::{Bundle, BundleOptions};
use crate::{Error, Result, TransitionSet};

pub struct Loader {
    bundle: Option<Bundle>,
}

impl Loader {
    /// Files are latent transitions (`z`, `u`, `z_pred`).
    pub fn latent() -> Loader {
        Loader { bundle: None }
    }

    /// Files are observations, encoded with the bundle at `model`.
    pub fn with_model(model: Option<&Path>) -> Result<Loader> {
        let bundle = model
            .map(|m| Bundle::open(m, BundleOptions::default()))
            .transpose()?;
        Ok(Loader { bundle })
    }

    pub fn model_sha256(&self) -> Option<&str> {
        self.bundle.as_ref().map(|b| b.sha256.as_str())
    }

    pub fn load(&mut self, path: &Path, report: &dyn Report) -> Result<TransitionSet> {
        let Some(bundle) = self.bundle.as_mut() else {
            return TransitionSet::load(path);
        };
        let (enc, mut npz) = encode_observations(bundle, path, report)?;
        let label = if npz.has("label") {
            let all = npz.vector_i64("label")?;
            Some(enc.rows.iter().map(|&i| all[i]).collect())
        } else {
            None
        };
        Ok(TransitionSet {
            path: path.to_owned(),
            n: enc.rows.len(),
            dz: bundle.dz(),
            du: bundle.du(),
            z: enc.z,
            u: enc.u,
            z_pred: enc.z_pred,
            episode: Some(enc.episode),
            label,
            sample: None,
            bundle_sha256: Some(bundle.sha256.clone()),
            layout: Some(bundle.layout()?),
        })
    }

    /// Refuses to use a detector fitted through another world model.
    pub fn check_detector(&self, meta: &Meta, dir: &Path) -> Result<()> {
        match self.model_sha256() {
            Some(given) => meta.check_bundle(dir, given, "`model`"),
            None => Ok(()),
        }
    }
}

/// Where a data file records the bundle that encoded it, it must be the
/// detector's. A bound detector given a file that records none (made
/// elsewhere than `oodtool encode`) is let through with the warning
/// returned: nothing shows which world model made its latents.
pub fn check_data(meta: &Meta, dir: &Path, set: &TransitionSet) -> Result<Option<String>> {
    // A detector that records no layout was fitted with every column taken
    // as continuous, and scores any data the way it always did.
    let given = set.layout_or_continuous();
    if let Some(fitted) = meta
        .latent_layout
        .as_ref()
        .filter(|f| !f.same_structure(&given))
    {
        return Err(Error::input(
            &set.path,
            format!(
                "its latent layout ({given}{}) is not the one {} was fitted on ({fitted}): \
                 encode the data with the detector's bundle, or refit the detector",
                if set.layout.is_none() {
                    ": none recorded, so all continuous"
                } else {
                    ""
                },
                dir.display()
            ),
        ));
    }
    match (&meta.model_sha256, &set.bundle_sha256) {
        (Some(fitted), Some(encoded)) if fitted != encoded => Err(Error::input(
            &set.path,
            format!(
                "encoded by the world model with sha256 {encoded}, but {} was fitted on transitions of the world model \
                 with sha256 {fitted}: its scores would mean nothing here; encode the data with the detector's bundle, \
                 or refit the detector on this model's latents",
                dir.display()
            ),
        )),
        (Some(fitted), None) => Ok(Some(format!(
            "{} records no world model (it was not written by `oodtool encode`), so nothing shows that it was encoded by \
             the detector's bundle (sha256 {fitted})",
            set.path.display()
        ))),
        _ => Ok(None),
    }
}
