//! A per-episode handle that turns raw observations into latents, carrying
//! a recurrent encoder's state from step to step.

use std::ops::Deref;

use super::{lock, Filter};
use crate::world_model::bundle::ObsData;
use crate::world_model::manifest::Dtype;
use crate::{Error, Result};

/// Made from a filter with [`Filter::observer`] (borrowing it) or
/// [`Observer::new`] (from an `Arc<Filter>`, say). One observer per episode
/// and per thread; many observers can share one filter.
pub struct Observer<F: Deref<Target = Filter>> {
    filter: F,
    /// The previous step's latent; `None` at the start of an episode.
    previous: Option<Vec<f32>>,
}

impl Filter {
    pub fn observer(&self) -> Observer<&Filter> {
        Observer::new(self)
    }
}

impl<F: Deref<Target = Filter>> Observer<F> {
    pub fn new(filter: F) -> Self {
        Observer {
            filter,
            previous: None,
        }
    }

    pub fn filter(&self) -> &Filter {
        &self.filter
    }

    /// Starts a new episode: the next step starts from the zero state.
    pub fn reset(&mut self) {
        self.previous = None;
    }

    /// Encodes one step's observations (one slice per manifest observation,
    /// in manifest order) into z [Dz]. `u_prev` is the control applied at
    /// the previous step. A recurrent encoder takes the previous latent and
    /// `u_prev`; on the first step of an episode both are zeros, as in
    /// `oodtool encode`, and `u_prev` is not used. A Markov encoder ignores
    /// both.
    pub fn observe(&mut self, obs: &[ObsData<'_>], u_prev: &[f32]) -> Result<Vec<f32>> {
        let f: &Filter = &self.filter;
        let (dz, du) = (f.info.dz, f.info.du);
        if u_prev.len() != du {
            return Err(Error::Usage(format!(
                "u_prev holds {} values; the control has Du = {du}",
                u_prev.len()
            )));
        }
        let mut bundle = lock(&f.bundle);
        let declared = &bundle.manifest.observations;
        if obs.len() != declared.len() {
            return Err(Error::Usage(format!(
                "{} observation arrays given; the bundle declares {} ({})",
                obs.len(),
                declared.len(),
                declared
                    .iter()
                    .map(|o| o.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        for (o, data) in declared.iter().zip(obs) {
            let size: usize = o.shape.iter().product();
            let (len, dtype) = match data {
                ObsData::F32(d) => (d.len(), Dtype::Float32),
                ObsData::U8(d) => (d.len(), Dtype::Uint8),
            };
            if len != size || dtype != o.dtype {
                return Err(Error::Usage(format!(
                    "observation `{}`: {len} {dtype:?} values given; the bundle expects {size} {:?} (shape {:?})",
                    o.name, o.dtype, o.shape
                )));
            }
        }
        let zeros = (vec![0.0f32; dz], vec![0.0f32; du]);
        let previous = bundle.is_recurrent().then(|| match &self.previous {
            Some(z) => (&z[..], u_prev),
            None => (&zeros.0[..], &zeros.1[..]),
        });
        let z = bundle.encode(1, obs, previous)?;
        drop(bundle);
        self.previous = Some(z.clone());
        Ok(z)
    }
}
