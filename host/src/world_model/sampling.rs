//! Sampled successors for stochastic dynamics (`encode --samples K`): K draws
//! of z_pred per transition from the prior the manifest declares, as the
//! paper samples successors for the surrogates' training sets.

use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

use super::encoded::{Encoded, BATCH};
use super::manifest::Prior;
use super::Bundle;
use crate::{Error, Result};
use oodtool_sdk::limits;

/// Replaces each transition by `k` copies whose z_pred is drawn from the
/// prior (seeded); the copies of one transition are consecutive and `sample`
/// numbers them. Parts without a prior keep their deterministic prediction.
pub fn sample_successors(
    bundle: &mut Bundle,
    enc: Encoded,
    k: usize,
    seed: u64,
) -> Result<Encoded> {
    if k == 0 {
        return Err(Error::Usage("`samples` must be at least 1".into()));
    }
    if bundle.manifest.dynamics.prior.is_empty() {
        return Err(Error::Usage(format!(
            "{} declares no prior in `dynamics.prior`: its dynamics are deterministic, there is nothing to sample",
            bundle.dir.display()
        )));
    }
    let (dz, du, m) = (bundle.dz(), bundle.du(), enc.rows.len());
    // z, u and z_pred for every sampled row, in f32.
    let what = format!("`samples` {k} ({m} transitions x {k} successors)");
    limits::product(&what, &[m, k, 2 * dz + du])
        .and_then(|n| limits::allocation(&what, n, 4))
        .map_err(Error::Usage)?;
    let mut rng = StdRng::seed_from_u64(seed);
    let parts = bundle.manifest.latent.clone();
    let priors = bundle.manifest.dynamics.prior.clone();
    let mut z_pred = Vec::with_capacity(m * k * dz);
    for start in (0..m).step_by(BATCH) {
        let end = (start + BATCH).min(m);
        let (mean, params) = bundle.predict_prior(
            end - start,
            &enc.z[start * dz..end * dz],
            &enc.u[start * du..end * du],
        )?;
        for i in 0..end - start {
            for _ in 0..k {
                let mut row = mean[i * dz..(i + 1) * dz].to_vec();
                let mut offset = 0;
                for p in &parts {
                    let size = p.size();
                    let slot = &mut row[offset..offset + size];
                    match priors.get(&p.name) {
                        Some(Prior::Gaussian { mean, std }) => {
                            let (mu, sd) = (
                                &params[mean][i * size..(i + 1) * size],
                                &params[std][i * size..(i + 1) * size],
                            );
                            for (j, x) in slot.iter_mut().enumerate() {
                                *x = mu[j] + sd[j] * rng.sample::<f32, _>(StandardNormal);
                            }
                        }
                        Some(Prior::Categorical { probs }) => {
                            let classes = p.shape[1];
                            let pr = &params[probs][i * size..(i + 1) * size];
                            for (g, group) in slot.chunks_exact_mut(classes).enumerate() {
                                let dist = &pr[g * classes..(g + 1) * classes];
                                let mut x = rng.gen::<f32>() * dist.iter().sum::<f32>();
                                let mut pick = classes - 1;
                                for (c, &pc) in dist.iter().enumerate() {
                                    if x < pc {
                                        pick = c;
                                        break;
                                    }
                                    x -= pc;
                                }
                                group.fill(0.0);
                                group[pick] = 1.0;
                            }
                        }
                        None => {}
                    }
                    offset += size;
                }
                z_pred.extend(row);
            }
        }
    }
    let repeat_f32 = |v: &[f32], w: usize| -> Vec<f32> {
        v.chunks_exact(w)
            .flat_map(|r| std::iter::repeat_n(r, k).flatten().copied())
            .collect()
    };
    let repeat =
        |v: &[i64]| -> Vec<i64> { v.iter().flat_map(|&x| std::iter::repeat_n(x, k)).collect() };
    let mut summary = enc.summary;
    summary.transitions = m * k;
    Ok(Encoded {
        z: repeat_f32(&enc.z, dz),
        u: repeat_f32(&enc.u, du),
        z_pred,
        z_next: repeat_f32(&enc.z_next, dz),
        episode: repeat(&enc.episode),
        t: repeat(&enc.t),
        rows: enc
            .rows
            .iter()
            .flat_map(|&r| std::iter::repeat_n(r, k))
            .collect(),
        sample: Some((0..m).flat_map(|_| 0..k as i64).collect()),
        summary,
    })
}
