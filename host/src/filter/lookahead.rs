//! The filter with an imagined lookahead: a control is rejected when its
//! own transition, or any transition of the H-step rollout that follows it
//! through the world model's dynamics, is OOD. H = 1 is the one-step
//! filter.
//!
//! The one-step filter asks whether the model has support for this step;
//! near an obstacle, a control can be supported now and still lead, a few
//! steps on, to states from which nothing the demonstrations did applies.
//! The rollout makes that visible before it is too late to turn, at the
//! price of H dynamics-and-scoring calls a step (one batched call each, for
//! the reference and every candidate together).

use super::verbs::{argmin, Rows};
use super::{Candidates, Choice, Decision, Filter};
use crate::calibration::Alpha;
use crate::{Error, Result};

/// The longest rollout a filter call imagines.
pub const MAX_HORIZON: usize = 64;

/// The most transitions one imagined step may run: a least-OOD rollout runs
/// (K + 1) K of them, which a large explicit set would make unbounded.
pub const MAX_STEP_ROWS: usize = 1 << 16;

/// How an imagined rollout continues after its first control.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rollout {
    /// The first control is held for every step.
    Held,
    /// Each later step takes the least-OOD of the candidate controls at
    /// the imagined state (K transitions a rollout a step).
    LeastOod,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lookahead {
    /// Steps imagined, the first included: 1 is the one-step filter.
    pub horizon: usize,
    pub rollout: Rollout,
}

impl Lookahead {
    pub fn new(horizon: usize, rollout: Rollout) -> Result<Lookahead> {
        if horizon == 0 || horizon > MAX_HORIZON {
            return Err(Error::Usage(format!(
                "the lookahead horizon must lie in 1..={MAX_HORIZON} steps, not {horizon}"
            )));
        }
        Ok(Lookahead { horizon, rollout })
    }
}

impl Filter {
    /// The safety filter over an imagined rollout: each control's score is
    /// the largest score along its rollout (+inf where a transition could
    /// not be scored, or its control is outside the bounds under
    /// [`super::OutOfBounds::Reject`]), and the decision follows the one-step rule on those
    /// scores: `u_ref` is kept when its rollout stays at or below tau,
    /// otherwise the candidate whose rollout scores lowest is named. The
    /// reference's p-value is that of its rollout's worst transition.
    pub fn filter_ahead(
        &self,
        z: &[f32],
        u_ref: &[f32],
        candidates: &Candidates<'_>,
        alpha: Alpha,
        lookahead: Lookahead,
    ) -> Result<Decision> {
        let lookahead = Lookahead::new(lookahead.horizon, lookahead.rollout)?;
        let threshold = self.threshold(alpha)?;
        let (dz, du) = (self.info.dz, self.info.du);
        self.check_state(z, 1)?;
        self.check_control(u_ref, 1, "u_ref")?;
        let set = candidates.controls(&self.info.control, 0)?.into_owned();
        let k = set.len() / du;
        if k == 0 {
            return Err(Error::Usage(
                "the filter needs at least one candidate control".into(),
            ));
        }
        let per_step = match lookahead.rollout {
            Rollout::Held => k + 1,
            Rollout::LeastOod => (k + 1).saturating_mul(k),
        };
        if per_step > MAX_STEP_ROWS {
            return Err(Error::Usage(format!(
                "{k} candidates make {per_step} transitions an imagined step; at most {MAX_STEP_ROWS}"
            )));
        }
        // Rollout 0 starts with the reference, rollout j > 0 with candidate j - 1.
        let mut first = Vec::with_capacity((k + 1) * du);
        first.extend_from_slice(u_ref);
        first.extend_from_slice(&set);
        let m = k + 1;
        let mut rows = Rows {
            z: Vec::with_capacity(m * dz),
            u: Vec::with_capacity(m * du),
            warnings: Vec::new(),
        };
        for (j, u) in first.chunks_exact(du).enumerate() {
            self.push(&mut rows, z, u, 0, j.checked_sub(1));
        }
        let out = self.run(&rows)?;
        let mut warnings = rows.warnings;
        warnings.extend(Self::unscored(&out.scored, 0..m));
        let mut risk: Vec<f32> = (0..m).map(|j| out.rank(j)).collect();
        let mut states = out.z_pred;
        for _ in 1..lookahead.horizon {
            let mut rows = Rows {
                z: Vec::new(),
                u: Vec::new(),
                warnings: Vec::new(),
            };
            let per = match lookahead.rollout {
                Rollout::Held => 1,
                Rollout::LeastOod => k,
            };
            for j in 0..m {
                let zj = &states[j * dz..(j + 1) * dz];
                match lookahead.rollout {
                    Rollout::Held => {
                        rows.z.extend_from_slice(zj);
                        rows.u.extend_from_slice(&first[j * du..(j + 1) * du]);
                    }
                    Rollout::LeastOod => {
                        for _ in 0..k {
                            rows.z.extend_from_slice(zj);
                        }
                        rows.u.extend_from_slice(&set);
                    }
                }
            }
            let out = self.run(&rows)?;
            warnings.extend(Self::unscored(&out.scored, 0..m * per));
            let mut next = Vec::with_capacity(m * dz);
            for (j, r) in risk.iter_mut().enumerate() {
                let range = j * per..(j + 1) * per;
                let scores: Vec<f32> = range.clone().map(|i| out.rank(i)).collect();
                let pick = range.start + argmin(&scores);
                *r = r.max(scores[pick - range.start]);
                next.extend_from_slice(&out.z_pred[pick * dz..(pick + 1) * dz]);
            }
            states = next;
        }
        let reference_score = risk[0];
        let candidate_scores = risk[1..].to_vec();
        let best = argmin(&candidate_scores);
        let reference_rejected = threshold.is_ood(reference_score);
        let (choice, control) = if reference_rejected {
            (
                Choice::Candidate(best),
                set[best * du..(best + 1) * du].to_vec(),
            )
        } else {
            (Choice::Reference, u_ref.to_vec())
        };
        Ok(Decision {
            control,
            choice,
            reference_rejected,
            reference_score,
            reference_p_value: if reference_score.is_finite() {
                self.calibration.p_value(reference_score)
            } else {
                0.0
            },
            best_candidate: best,
            best_score: candidate_scores[best],
            all_ood: candidate_scores.iter().all(|s| threshold.is_ood(*s)),
            candidate_scores,
            candidates: set,
            tau: threshold.tau,
            warnings,
            monitor: None,
        })
    }
}
