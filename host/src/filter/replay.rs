//! Open-loop replay of a logged episode file through the filter, for
//! auditing a filter on robot logs before deploying it. The decisions never
//! change the log: each step's reference is the control that was logged.
//!
//! A log is either latent (`z` [N, Dz] and `u` [N, Du]) or observations
//! (one array per manifest observation, `u`, and `episode`), which the
//! filter's observer encodes step by step, restarting at each episode.

use std::path::Path;

use ndarray::{Array2, Array3};

use super::{uniform, Candidates, Decision, Filter, Observer};
use crate::calibration::Alpha;
use crate::npz::Npz;
use crate::progress::Report;
use crate::world_model::bundle::ObsData;
use crate::world_model::encode::read_observations;
use crate::{Error, Result};

/// Which candidates each step gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayCandidates {
    /// K uniform samples within the bounds; step i draws from `(seed, i)`.
    Uniform { k: usize, seed: u64 },
    /// The manifest's discrete control set.
    Discrete,
}

#[derive(Debug, Clone)]
pub struct ReplayStep {
    /// The row of the log.
    pub row: usize,
    pub episode: i64,
    pub t: i64,
    pub decision: Decision,
}

#[derive(Debug, Clone)]
pub struct Replay {
    pub steps: Vec<ReplayStep>,
    pub du: usize,
    /// Whether the log held observations (encoded by the observer).
    pub from_observations: bool,
}

impl Replay {
    pub fn rejected(&self) -> usize {
        self.steps
            .iter()
            .filter(|s| s.decision.reference_rejected)
            .count()
    }

    pub fn all_ood(&self) -> usize {
        self.steps.iter().filter(|s| s.decision.all_ood).count()
    }
}

fn episodes(npz: &mut Npz, n: usize, required: bool) -> Result<(Vec<i64>, Vec<i64>)> {
    let path = npz.path().to_owned();
    let episode = if npz.has("episode") {
        npz.vector_i64("episode")?.to_vec()
    } else if required {
        return Err(Error::input(
            &path,
            "an observation log needs `episode` (int64 [N]) to know where the encoder's state restarts",
        ));
    } else {
        vec![0; n]
    };
    if episode.len() != n {
        return Err(Error::input(
            &path,
            format!("`episode` has {} entries for {n} steps", episode.len()),
        ));
    }
    let mut t = Vec::with_capacity(n);
    for i in 0..n {
        let start = i == 0 || episode[i] != episode[i - 1];
        t.push(if start { 0 } else { t[i - 1] + 1 });
    }
    Ok((episode, t))
}

/// Replays the log at `log` through `filter` at `alpha`.
pub fn replay(
    filter: &Filter,
    log: &Path,
    alpha: Alpha,
    candidates: ReplayCandidates,
    report: &dyn Report,
) -> Result<Replay> {
    filter.threshold(alpha)?;
    let mut npz = Npz::open(log)?;
    let u = npz.matrix_f32("u")?;
    let (n, du) = u.dim();
    if du != filter.info().du {
        return Err(Error::input(
            log,
            format!(
                "`u` has Du = {du}; the filter's control has Du = {}",
                filter.info().du
            ),
        ));
    }
    let u: Vec<f32> = u.as_standard_layout().iter().copied().collect();
    let from_observations = !npz.has("z");
    let latent = if from_observations {
        None
    } else {
        let z = npz.matrix_f32("z")?;
        if z.dim() != (n, filter.info().dz) {
            return Err(Error::input(
                log,
                format!(
                    "`z` has shape {:?}; expected [{n}, {}] (one latent per logged control)",
                    z.shape(),
                    filter.info().dz
                ),
            ));
        }
        Some(z.as_standard_layout().iter().copied().collect::<Vec<f32>>())
    };
    let (episode, t) = episodes(&mut npz, n, from_observations)?;
    let (obs, sizes) = if from_observations {
        let bundle = filter.lock_bundle();
        let sizes = bundle
            .manifest
            .observations
            .iter()
            .map(|o| o.shape.iter().product())
            .collect();
        (read_observations(&mut npz, &bundle, n)?, sizes)
    } else {
        (Vec::new(), Vec::new())
    };
    let mut observer = Observer::new(filter);
    let (dz, control) = (filter.info().dz, filter.info().control.clone());
    report.stage("filtering", n as u64);
    let mut steps = Vec::with_capacity(n);
    for i in 0..n {
        if report.cancelled() {
            return Err(Error::Usage("cancelled".into()));
        }
        let u_i = &u[i * du..(i + 1) * du];
        let z = match &latent {
            Some(z) => z[i * dz..(i + 1) * dz].to_vec(),
            None => {
                if t[i] == 0 {
                    observer.reset();
                }
                let views: Vec<ObsData<'_>> = obs
                    .iter()
                    .zip(&sizes)
                    .map(|(o, &size)| o.row(i, size))
                    .collect();
                let u_prev = if t[i] == 0 {
                    u_i
                } else {
                    &u[(i - 1) * du..i * du]
                };
                observer.observe(&views, u_prev)?
            }
        };
        let set;
        let spec = match candidates {
            ReplayCandidates::Uniform { k, seed } => {
                set = uniform(&control, k, seed, i);
                Candidates::Explicit(&set)
            }
            ReplayCandidates::Discrete => Candidates::Discrete,
        };
        let decision = filter.filter(&z, u_i, &spec, alpha)?;
        steps.push(ReplayStep {
            row: i,
            episode: episode[i],
            t: t[i],
            decision,
        });
        report.position(i as u64 + 1, n as u64, "");
    }
    report.finish();
    Ok(Replay {
        steps,
        du,
        from_observations,
    })
}

/// Every candidate's control and score: `candidates` float32 [N, K, Du],
/// `candidate_scores` float32 [N, K], `reference_score` float32 [N].
pub fn candidate_arrays(replay: &Replay) -> Result<(Array3<f32>, Array2<f32>)> {
    let n = replay.steps.len();
    let k = replay
        .steps
        .first()
        .map_or(0, |s| s.decision.candidate_scores.len());
    let mut controls = Vec::with_capacity(n * k * replay.du);
    let mut scores = Vec::with_capacity(n * k);
    for s in &replay.steps {
        controls.extend_from_slice(&s.decision.candidates);
        scores.extend_from_slice(&s.decision.candidate_scores);
    }
    let controls = Array3::from_shape_vec((n, k, replay.du), controls)
        .map_err(|e| Error::Internal(e.to_string()))?;
    let scores =
        Array2::from_shape_vec((n, k), scores).map_err(|e| Error::Internal(e.to_string()))?;
    Ok((controls, scores))
}
