//! The failure trace: every step of every trial of a configuration, and
//! where each failed trial was lost.
//!
//! A trial is lost at the last step from which a full-rate escape was still
//! open (the oracle's test) and after which none was: the step the executed
//! control closed the last escape. What the filter did there says why.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use oodtool_dubins::report::trajectories::{trajectories_png_in, Trajectory};

/// One control step as the trace records it.
#[derive(Debug, Clone, Copy)]
pub struct Step {
    pub step: usize,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub u_ref: f32,
    /// The filter's verdict on u_ref; the oracle's and the expert's rows
    /// record their own.
    pub rejected: bool,
    /// NaN where the configuration scores nothing.
    pub score: f32,
    pub tau: f32,
    pub best_score: f32,
    pub all_ood: bool,
    pub executed: f32,
    /// An escape is open from this state.
    pub savable: bool,
    /// The oracle's verdict on u_ref here, and what it would execute.
    pub oracle_rejects: bool,
    pub oracle_u: f64,
}

#[derive(Debug, Clone, Default)]
pub struct Trial {
    pub seed: u64,
    pub steps: Vec<Step>,
    /// The position after the last step.
    pub end: (f64, f64),
    pub failed: bool,
}

/// Why a failed trial was lost, at its lost step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Loss {
    /// u_ref was kept where the oracle rejects it: the detector missed it.
    Accepted,
    /// u_ref was rejected, every candidate was OOD too, and the least-OOD
    /// one did not escape.
    AllOod,
    /// The control executed instead turned the other way from the oracle's.
    WrongWay,
    /// It turned the oracle's way, but not hard enough.
    TooWeak,
    /// u_ref would have kept an escape open, and the filter replaced it.
    ReplacedSafe,
    /// No step closed the escape (it was closed from the start, or the
    /// escape test missed the collision).
    Unexplained,
}

impl Loss {
    pub const ALL: [Loss; 6] = [
        Loss::Accepted,
        Loss::AllOod,
        Loss::WrongWay,
        Loss::TooWeak,
        Loss::ReplacedSafe,
        Loss::Unexplained,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Loss::Accepted => "u_ref accepted where the oracle turns",
            Loss::AllOod => "rejected, every candidate OOD",
            Loss::WrongWay => "rejected, turned the wrong way",
            Loss::TooWeak => "rejected, turned too weakly",
            Loss::ReplacedSafe => "a safe u_ref replaced",
            Loss::Unexplained => "no lost step found",
        }
    }
}

impl Trial {
    /// The lost step: the last savable step whose successor is not.
    pub fn lost_step(&self) -> Option<&Step> {
        let n = self.steps.len();
        (0..n).rev().find_map(|i| {
            let next_savable = self.steps.get(i + 1).is_some_and(|s| s.savable);
            (self.steps[i].savable && !next_savable).then_some(&self.steps[i])
        })
    }

    pub fn loss(&self) -> Option<Loss> {
        if !self.failed {
            return None;
        }
        let Some(s) = self.lost_step() else {
            return Some(Loss::Unexplained);
        };
        Some(if !s.rejected {
            Loss::Accepted
        } else if !s.oracle_rejects {
            Loss::ReplacedSafe
        } else if s.all_ood {
            Loss::AllOod
        } else if f64::from(s.executed) * s.oracle_u < 0.0 {
            Loss::WrongWay
        } else {
            Loss::TooWeak
        })
    }
}

/// A file name for a row: the model and the configuration, with anything
/// but letters, digits, `.` and `-` made `_`.
fn file_stem(model: &str, config: &str) -> String {
    format!("{model}__{config}")
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn csv(trials: &[Trial]) -> String {
    let mut out = String::from(
        "trial_seed,step,x,y,theta,u_ref,rejected,score,tau,best_score,all_ood,executed,savable,oracle_rejects,oracle_u,trial_failed\n",
    );
    for t in trials {
        for s in &t.steps {
            let _ = writeln!(
                out,
                "{},{},{:.5},{:.5},{:.5},{:.5},{},{},{},{},{},{:.5},{},{},{:.5},{}",
                t.seed,
                s.step,
                s.x,
                s.y,
                s.theta,
                s.u_ref,
                u8::from(s.rejected),
                s.score,
                s.tau,
                s.best_score,
                u8::from(s.all_ood),
                s.executed,
                u8::from(s.savable),
                u8::from(s.oracle_rejects),
                s.oracle_u,
                u8::from(t.failed)
            );
        }
    }
    out
}

/// Writes `<model>__<config>.csv` and `.png` into `dir`, each through a
/// temporary file renamed into place; the figure draws the unsafe disk at
/// `obstacle_radius`, m.
pub fn write(
    dir: &Path,
    model: &str,
    config: &str,
    trials: &[Trial],
    obstacle_radius: f64,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let stem = file_stem(model, config);
    let paths: Vec<Trajectory> = trials
        .iter()
        .map(|t| Trajectory {
            path: t
                .steps
                .iter()
                .map(|s| (s.x, s.y))
                .chain(std::iter::once(t.end))
                .collect(),
            rejected_at: t
                .steps
                .iter()
                .filter(|s| s.rejected)
                .map(|s| (s.x, s.y))
                .collect(),
            failed: t.failed,
        })
        .collect();
    let png = trajectories_png_in(&format!("{model}: {config}"), &paths, obstacle_radius)
        .map_err(|e| anyhow::anyhow!("drawing the trace of {model} {config}: {e}"))?;
    for (ext, bytes) in [("csv", csv(trials).into_bytes()), ("png", png)] {
        let path = dir.join(format!("{stem}.{ext}"));
        let tmp = dir.join(format!(".{stem}.{ext}.tmp"));
        std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// How many failed trials were lost each way.
pub fn losses(trials: &[Trial]) -> Vec<(Loss, usize)> {
    Loss::ALL
        .iter()
        .map(|&l| (l, trials.iter().filter(|t| t.loss() == Some(l)).count()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(savable: bool, rejected: bool, oracle_rejects: bool, executed: f32) -> Step {
        Step {
            step: 0,
            x: 0.0,
            y: 0.0,
            theta: 0.0,
            u_ref: 0.3,
            rejected,
            score: 1.0,
            tau: 1.0,
            best_score: 0.5,
            all_ood: false,
            executed,
            savable,
            oracle_rejects,
            oracle_u: 1.25,
        }
    }

    #[test]
    fn a_failed_trial_is_lost_where_its_last_escape_closed() {
        let trial = |steps| Trial {
            seed: 0,
            steps,
            end: (0.0, 0.0),
            failed: true,
        };
        let t = trial(vec![
            step(true, false, false, 0.3),
            step(true, false, true, 0.3),
            step(false, false, true, 0.3),
        ]);
        assert_eq!(t.loss(), Some(Loss::Accepted));
        let t = trial(vec![
            step(true, true, true, -0.9),
            step(false, true, true, 0.0),
        ]);
        assert_eq!(t.loss(), Some(Loss::WrongWay));
        let t = trial(vec![step(true, true, true, 0.9)]);
        assert_eq!(t.loss(), Some(Loss::TooWeak));
        let t = trial(vec![step(true, true, false, 0.9)]);
        assert_eq!(t.loss(), Some(Loss::ReplacedSafe));
        let t = trial(vec![step(false, true, false, 0.9)]);
        assert_eq!(t.loss(), Some(Loss::Unexplained));
        assert_eq!(
            file_stem("lam10", "fm K=16 h=5,set=bounds"),
            "lam10__fm_K_16_h_5_set_bounds"
        );
    }
}
