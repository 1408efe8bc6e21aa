//! A monitor over a filter's own calibration scores (see
//! [`crate::monitor`]): feed it each step's decision.

use super::{Choice, Decision, Filter};
use crate::monitor::{Monitor, MonitorConfig, MonitorState, MonitorUpdate};
use crate::Result;

impl Decision {
    /// The score of the transition this decision executes: the
    /// reference's when it was kept, else the chosen candidate's.
    pub fn executed_score(&self) -> f32 {
        match self.choice {
            Choice::Reference => self.reference_score,
            Choice::Candidate(i) => self.candidate_scores[i],
        }
    }
}

// The monitor knows nothing of the filter; feeding it a decision is the
// filter's side of the bargain.
impl Monitor {
    /// One step from the filter's decision: its executed transition.
    pub fn update_decision(&mut self, d: &Decision) -> MonitorUpdate {
        self.update_score(d.executed_score())
    }
}

impl Filter {
    /// The calibration scores behind the thresholds, ascending.
    pub fn calibration_scores(&self) -> &[f32] {
        self.calibration.scores()
    }

    /// A new monitor of this filter's guarantee. Feed it
    /// `update_decision(&d)` once per control step, with the decision whose
    /// control was executed.
    pub fn monitor(&self, config: MonitorConfig) -> Result<Monitor> {
        Monitor::new(self.calibration_scores(), config)
    }

    /// The state of the filter's own monitor (`FilterOptions::monitor`).
    pub fn own_monitor_state(&self) -> Option<MonitorState> {
        self.monitor.as_ref().map(|m| super::lock(m).state())
    }

    /// Replaces the filter's own monitor by one restored from `state` (after
    /// a reboot); refused when the filter has none or the state is another
    /// calibration's.
    pub fn restore_own_monitor(&self, state: MonitorState) -> Result<()> {
        let Some(m) = &self.monitor else {
            return Err(crate::Error::Usage(
                "this filter owns no monitor (FilterOptions::monitor is None)".into(),
            ));
        };
        let restored = self.restore_monitor(state)?;
        *super::lock(m) = restored;
        Ok(())
    }

    /// Starts the filter's own monitor over (no effect without one).
    pub fn reset_own_monitor(&self) {
        if let Some(m) = &self.monitor {
            super::lock(m).reset();
        }
    }

    /// A monitor restored from a saved state, refused unless the state was
    /// taken over this filter's calibration scores.
    pub fn restore_monitor(&self, state: MonitorState) -> Result<Monitor> {
        Monitor::restore(self.calibration_scores(), state)
    }
}
