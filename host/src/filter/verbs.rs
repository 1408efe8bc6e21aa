//! The verbs: score candidate controls, the one-step safety filter (the
//! paper's section 5.1), its batched form for sampling planners, and the
//! avoid-set test of the reachability filter.

use std::fmt;

use oodtool_sdk::Transitions;

use super::{lock, Candidates, Filter, OutOfBounds};
use crate::calibration::{Alpha, Threshold};
use crate::scoring::{nonfinite_rows, Scored};
use crate::{Error, Result};

/// Something the planner should know that does not stop the call.
#[derive(Debug, Clone, PartialEq)]
pub enum Warning {
    /// A control outside the bundle's bounds, where the model never saw
    /// data; `candidate` is `None` for the reference control. `rejected`:
    /// it counts as OOD whatever it scored ([`super::OutOfBounds::Reject`]).
    ControlOutOfBounds {
        state: usize,
        candidate: Option<usize>,
        rejected: bool,
    },
    /// A control holding NaN or an infinity: it cannot be scored and counts
    /// as OOD.
    ControlNotFinite {
        state: usize,
        candidate: Option<usize>,
    },
    /// Transitions that could not be scored (non-finite values, a plugin
    /// error or panic); they scored +inf and count as OOD.
    Unscored {
        count: usize,
        first_error: Option<String>,
    },
    /// The plugin's version differs (minor or patch) from the one that
    /// fitted the detector.
    PluginVersion(String),
    /// The warm-up failed; the first calls may be slower.
    WarmUp(String),
}

fn which(candidate: Option<usize>) -> String {
    candidate.map_or_else(
        || "the reference control".into(),
        |c| format!("candidate {c}"),
    )
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Warning::ControlOutOfBounds {
                state,
                candidate,
                rejected,
            } => write!(
                f,
                "state {state}: {} lies outside the control bounds{}",
                which(*candidate),
                if *rejected {
                    " and counts as OOD"
                } else {
                    " (scored as asked)"
                }
            ),
            Warning::ControlNotFinite { state, candidate } => write!(
                f,
                "state {state}: {} holds NaN or an infinity and counts as OOD",
                which(*candidate)
            ),
            Warning::Unscored { count, first_error } => write!(
                f,
                "{count} transitions could not be scored and count as OOD ({})",
                first_error.as_deref().unwrap_or("non-finite values")
            ),
            Warning::PluginVersion(s) => write!(f, "plugin version: {s}"),
            Warning::WarmUp(s) => write!(f, "warm-up: {s}"),
        }
    }
}

/// Every candidate of one state, scored.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlScores {
    /// The candidate controls, row-major [K, Du].
    pub controls: Vec<f32>,
    /// F(z, u_i), row-major [K, Dz].
    pub z_pred: Vec<f32>,
    /// One per candidate; +inf where the transition could not be scored.
    pub scores: Vec<f32>,
    /// Conformal p-values; 0 where the transition could not be scored.
    pub p_values: Vec<f64>,
    /// Score above tau, or unscored.
    pub ood: Vec<bool>,
    pub threshold: Threshold,
    pub warnings: Vec<Warning>,
}

/// What the filter chose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Choice {
    /// The reference control scored at or below tau and is kept.
    Reference,
    /// The reference was rejected; this candidate scored lowest.
    Candidate(usize),
}

/// One step of the safety filter.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The control to execute: the reference, or the lowest-scoring candidate.
    pub control: Vec<f32>,
    pub choice: Choice,
    pub reference_rejected: bool,
    pub reference_score: f32,
    pub reference_p_value: f64,
    /// The candidate controls, row-major [K, Du].
    pub candidates: Vec<f32>,
    pub candidate_scores: Vec<f32>,
    /// The lowest-scoring candidate (the lowest index among ties), named
    /// even when the reference is kept or every candidate is OOD.
    pub best_candidate: usize,
    pub best_score: f32,
    pub tau: f32,
    /// Every candidate is OOD: the control named is only the least OOD, and
    /// the planner should choose its fallback.
    pub all_ood: bool,
    pub warnings: Vec<Warning>,
    /// The update of the filter's own monitor (`FilterOptions::monitor`),
    /// after this decision's executed transition; `None` without one, and
    /// from the batched and lookahead verbs.
    pub monitor: Option<crate::monitor::MonitorUpdate>,
}

impl Decision {
    /// Whether the planner should take its own fallback (brake, stop,
    /// hand over): the reference was rejected and every candidate is OOD,
    /// so the control named is only the least OOD. A kept reference needs
    /// none, whatever the candidates scored: it is supported itself.
    pub fn needs_fallback(&self) -> bool {
        self.reference_rejected && self.all_ood
    }
}

/// The avoid-set test at one state.
#[derive(Debug, Clone, PartialEq)]
pub struct AvoidCheck {
    /// Every candidate's score is above tau: z is in the avoid set A_alpha.
    pub in_avoid_set: bool,
    pub best_candidate: usize,
    pub best_score: f32,
    pub tau: f32,
    pub warnings: Vec<Warning>,
}

/// The most transitions one `filter_batch` call runs (states x (K + 1)):
/// about 64 MiB of latents at Dz = 16, beyond which a planner should split
/// its batch rather than the process abort on an allocation.
pub const MAX_BATCH_ROWS: usize = 1 << 20;

/// The lowest score's index, the lowest index among ties.
pub(super) fn argmin(scores: &[f32]) -> usize {
    let mut best = 0;
    for (i, &s) in scores.iter().enumerate() {
        if s < scores[best] {
            best = i;
        }
    }
    best
}

/// Rows of (z, u) to run through the dynamics and the surrogate together.
pub(super) struct Rows {
    pub(super) z: Vec<f32>,
    pub(super) u: Vec<f32>,
    pub(super) warnings: Vec<Warning>,
}

/// Rows scored: z_pred and the scores, failures marked, and the rows whose
/// control is outside the bounds and so OOD whatever they scored.
pub(super) struct ScoredRows {
    pub(super) z_pred: Vec<f32>,
    pub(super) scored: Scored,
    pub(super) outside: Vec<bool>,
}

impl ScoredRows {
    /// Whether row `i` is OOD at `threshold`: unscored, outside the bounds
    /// under the rejecting policy, or scored above tau.
    pub(super) fn ood(&self, i: usize, threshold: &Threshold) -> bool {
        self.scored.failed[i] || self.outside[i] || threshold.is_ood(self.scored.scores[i])
    }

    /// Row `i`'s score for ranking: +inf where it is unscored or outside
    /// the bounds under the rejecting policy, so that such a control is
    /// chosen only when nothing else is left.
    pub(super) fn rank(&self, i: usize) -> f32 {
        if self.scored.failed[i] || self.outside[i] || self.scored.scores[i].is_nan() {
            f32::INFINITY
        } else {
            self.scored.scores[i]
        }
    }
}

impl Filter {
    pub(super) fn check_state(&self, z: &[f32], n: usize) -> Result<()> {
        let dz = self.info.dz;
        if z.len() != n * dz {
            return Err(Error::Usage(if n == 1 {
                format!(
                    "z holds {} values; one state of Dz = {dz} holds {dz}",
                    z.len()
                )
            } else {
                format!(
                    "z holds {} values; {n} states of Dz = {dz} hold {}",
                    z.len(),
                    n * dz
                )
            }));
        }
        Ok(())
    }

    /// How many states of Dz a batch's z holds.
    pub(super) fn count_states(&self, z: &[f32]) -> Result<usize> {
        let dz = self.info.dz;
        if !z.len().is_multiple_of(dz) {
            return Err(Error::Usage(format!(
                "z holds {} values, not a whole number of states of Dz = {dz}",
                z.len()
            )));
        }
        Ok(z.len() / dz)
    }

    pub(super) fn check_control(&self, u: &[f32], n: usize, what: &str) -> Result<()> {
        let du = self.info.du;
        if u.len() != n * du {
            return Err(Error::Usage(if n == 1 {
                format!(
                    "{what} holds {} values; one control of Du = {du} holds {du}",
                    u.len()
                )
            } else {
                format!(
                    "{what} holds {} values; z holds {n} states, so {what} needs {n} controls of Du = {du} ({} values)",
                    u.len(),
                    n * du
                )
            }));
        }
        Ok(())
    }

    pub(super) fn push(
        &self,
        rows: &mut Rows,
        z: &[f32],
        u: &[f32],
        state: usize,
        candidate: Option<usize>,
    ) {
        rows.z.extend_from_slice(z);
        rows.u.extend_from_slice(u);
        if !u.iter().all(|x| x.is_finite()) {
            rows.warnings
                .push(Warning::ControlNotFinite { state, candidate });
        } else if !self.info.control.in_bounds(u) {
            rows.warnings.push(Warning::ControlOutOfBounds {
                state,
                candidate,
                rejected: self.out_of_bounds == OutOfBounds::Reject,
            });
        }
    }

    /// Whether `u` counts as OOD for lying outside the bounds.
    pub(super) fn outside(&self, u: &[f32]) -> bool {
        self.out_of_bounds == OutOfBounds::Reject && !self.info.control.in_bounds(u)
    }

    /// The dynamics, then the surrogate, failing closed row by row.
    pub(super) fn run(&self, rows: &Rows) -> Result<ScoredRows> {
        let (dz, du) = (self.info.dz, self.info.du);
        let n = rows.u.len() / du;
        let z_pred = lock(&self.bundle).predict(n, &rows.z, &rows.u)?;
        let t = Transitions::new(n, dz, du, &rows.z, &rows.u, &z_pred)
            .map_err(|e| Error::Internal(e.to_string()))?;
        let skip = nonfinite_rows(&t);
        let scored = self.surrogate.score(&t, &skip);
        let outside = rows.u.chunks_exact(du).map(|u| self.outside(u)).collect();
        Ok(ScoredRows {
            z_pred,
            scored,
            outside,
        })
    }

    pub(super) fn unscored(scored: &Scored, range: std::ops::Range<usize>) -> Option<Warning> {
        let count = scored.failed[range].iter().filter(|f| **f).count();
        (count > 0).then(|| Warning::Unscored {
            count,
            first_error: scored.first_error.clone(),
        })
    }

    pub(super) fn p_values(&self, scored: &Scored, range: std::ops::Range<usize>) -> Vec<f64> {
        range
            .map(|i| {
                if scored.failed[i] {
                    0.0
                } else {
                    self.calibration.p_value(scored.scores[i])
                }
            })
            .collect()
    }

    /// Runs the dynamics on (z, u_i) for every candidate and scores each
    /// transition: scores, p-values and OOD flags at `alpha`.
    pub fn score_controls(
        &self,
        z: &[f32],
        candidates: &Candidates<'_>,
        alpha: Alpha,
    ) -> Result<ControlScores> {
        let threshold = self.threshold(alpha)?;
        self.check_state(z, 1)?;
        let controls = candidates.controls(&self.info.control, 0)?.into_owned();
        let k = controls.len() / self.info.du;
        let mut rows = Rows {
            z: Vec::with_capacity(k * self.info.dz),
            u: Vec::with_capacity(controls.len()),
            warnings: Vec::new(),
        };
        for (i, u) in controls.chunks_exact(self.info.du).enumerate() {
            self.push(&mut rows, z, u, 0, Some(i));
        }
        if k == 0 {
            return Ok(ControlScores {
                controls,
                z_pred: Vec::new(),
                scores: Vec::new(),
                p_values: Vec::new(),
                ood: Vec::new(),
                threshold,
                warnings: rows.warnings,
            });
        }
        let out = self.run(&rows)?;
        let mut warnings = rows.warnings;
        warnings.extend(Self::unscored(&out.scored, 0..k));
        let ood = (0..k).map(|i| out.ood(i, &threshold)).collect();
        Ok(ControlScores {
            controls,
            z_pred: out.z_pred,
            p_values: self.p_values(&out.scored, 0..k),
            scores: out.scored.scores,
            ood,
            threshold,
            warnings,
        })
    }

    /// The one-step safety filter: keeps `u_ref` when its transition scores
    /// at or below tau, and otherwise picks the lowest-scoring candidate
    /// (the lowest index among ties). `u_ref` is scored on its own, not as
    /// a candidate. At least one candidate is needed.
    ///
    /// With a monitor of its own (`FilterOptions::monitor`), the decision's
    /// executed transition is fed to it and the update comes back in
    /// `Decision::monitor`; with ACI on, tau is ACI's for this step.
    pub fn filter(
        &self,
        z: &[f32],
        u_ref: &[f32],
        candidates: &Candidates<'_>,
        alpha: Alpha,
    ) -> Result<Decision> {
        self.check_state(z, 1)?;
        let mut threshold = self.threshold(alpha)?;
        if let Some(tau) = self.monitor.as_ref().and_then(|m| lock(m).aci_tau()) {
            threshold.tau = tau;
        }
        let mut out = self.filter_batch_at(z, u_ref, candidates, threshold)?;
        let mut d = out.pop().expect("one state, one decision");
        if let Some(m) = &self.monitor {
            d.monitor = Some(lock(m).update_decision(&d));
        }
        Ok(d)
    }

    /// The filter over many states at once (MPPI, CEM): `z` [n, Dz], `u_ref`
    /// [n, Du]. With `Candidates::Uniform`, state i draws its own candidates
    /// from `(seed, i)`; an explicit or discrete set is shared by all.
    /// Every transition goes through one dynamics run and one scoring call.
    pub fn filter_batch(
        &self,
        z: &[f32],
        u_ref: &[f32],
        candidates: &Candidates<'_>,
        alpha: Alpha,
    ) -> Result<Vec<Decision>> {
        self.filter_batch_at(z, u_ref, candidates, self.threshold(alpha)?)
    }

    fn filter_batch_at(
        &self,
        z: &[f32],
        u_ref: &[f32],
        candidates: &Candidates<'_>,
        threshold: Threshold,
    ) -> Result<Vec<Decision>> {
        let (dz, du) = (self.info.dz, self.info.du);
        let n = self.count_states(z)?;
        self.check_control(u_ref, n, "u_ref")?;
        let k = candidates.count(&self.info.control)?;
        let total = n.checked_mul(k + 1).filter(|t| *t <= MAX_BATCH_ROWS);
        if total.is_none() {
            return Err(Error::Usage(format!(
                "{n} states with {k} candidates each make more than {MAX_BATCH_ROWS} transitions a call; split the batch"
            )));
        }
        let shared = candidates
            .shared()
            .then(|| candidates.controls(&self.info.control, 0))
            .transpose()?;
        let mut sets = Vec::with_capacity(n);
        for i in 0..n {
            let set = match &shared {
                Some(s) => s.clone(),
                None => candidates.controls(&self.info.control, i)?,
            };
            if set.is_empty() {
                return Err(Error::Usage(
                    "the filter needs at least one candidate control".into(),
                ));
            }
            sets.push(set);
        }
        let total: usize = sets.iter().map(|s| s.len() / du + 1).sum();
        let mut rows = Rows {
            z: Vec::with_capacity(total * dz),
            u: Vec::with_capacity(total * du),
            warnings: Vec::new(),
        };
        for (i, set) in sets.iter().enumerate() {
            let zi = &z[i * dz..(i + 1) * dz];
            self.push(&mut rows, zi, &u_ref[i * du..(i + 1) * du], i, None);
            for (c, u) in set.chunks_exact(du).enumerate() {
                self.push(&mut rows, zi, u, i, Some(c));
            }
        }
        let out = self.run(&rows)?;
        let mut per_state: Vec<Vec<Warning>> = vec![Vec::new(); n];
        for w in rows.warnings {
            if let Warning::ControlOutOfBounds { state, .. }
            | Warning::ControlNotFinite { state, .. } = w
            {
                per_state[state].push(w);
            }
        }
        let mut decisions = Vec::with_capacity(n);
        let mut start = 0;
        for (i, (set, mut warnings)) in sets.into_iter().zip(per_state).enumerate() {
            let k = set.len() / du;
            let s = &out.scored;
            let reference_score = s.scores[start];
            let reference_rejected = out.ood(start, &threshold);
            let range = start + 1..start + 1 + k;
            let candidate_scores = s.scores[range.clone()].to_vec();
            let ranks: Vec<f32> = range.clone().map(|r| out.rank(r)).collect();
            let best = argmin(&ranks);
            let all_ood = range.clone().all(|r| out.ood(r, &threshold));
            warnings.extend(Self::unscored(s, start..range.end));
            let (choice, control) = if reference_rejected {
                (
                    Choice::Candidate(best),
                    set[best * du..(best + 1) * du].to_vec(),
                )
            } else {
                (Choice::Reference, u_ref[i * du..(i + 1) * du].to_vec())
            };
            decisions.push(Decision {
                control,
                choice,
                reference_rejected,
                reference_score,
                reference_p_value: self.p_values(s, start..start + 1)[0],
                best_score: candidate_scores[best],
                best_candidate: best,
                candidate_scores,
                candidates: set.into_owned(),
                tau: threshold.tau,
                all_ood,
                warnings,
                monitor: None,
            });
            start = range.end;
        }
        Ok(decisions)
    }

    /// Whether z lies in the avoid set A_alpha: the smallest candidate
    /// score is above tau, so no candidate has support.
    pub fn in_avoid_set(
        &self,
        z: &[f32],
        candidates: &Candidates<'_>,
        alpha: Alpha,
    ) -> Result<AvoidCheck> {
        let scores = self.score_controls(z, candidates, alpha)?;
        if scores.scores.is_empty() {
            return Err(Error::Usage(
                "the avoid-set test needs at least one candidate control".into(),
            ));
        }
        let ranks: Vec<f32> = scores
            .scores
            .iter()
            .zip(&scores.ood)
            .zip(scores.controls.chunks_exact(self.info.du))
            .map(|((&s, &ood), u)| {
                if ood && self.outside(u) {
                    f32::INFINITY
                } else {
                    s
                }
            })
            .collect();
        let best = argmin(&ranks);
        Ok(AvoidCheck {
            in_avoid_set: scores.ood.iter().all(|o| *o),
            best_candidate: best,
            best_score: scores.scores[best],
            tau: scores.threshold.tau,
            warnings: scores.warnings,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::argmin;

    #[test]
    fn argmin_takes_the_lowest_index_among_ties_and_ranks_inf_last() {
        assert_eq!(argmin(&[3.0, 1.0, 1.0, 2.0]), 1);
        assert_eq!(argmin(&[f32::INFINITY, f32::INFINITY]), 0);
        assert_eq!(argmin(&[f32::INFINITY, 5.0]), 1);
    }
}
