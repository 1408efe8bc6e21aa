//! One configuration over every trial: the policy, the simulator, and what
//! each step did.

use std::time::Instant;

use anyhow::Result;
use oodtool::filter::uniform;
use oodtool::world_model::bundle::ObsData;
use oodtool::{Alpha, Candidates, Filter};
use oodtool_dubins::policy::{RandomSteering, Starts};
use oodtool_dubins::render::{self, Renderer};
use oodtool_dubins::sim::State;
use rand::rngs::StdRng;
use rand::SeedableRng;

use super::config::FilterConfig;
use super::oracle::{escape_margin, grid, oracle, ExpertOnTop, ORACLE_GRID};
use super::trace::{Step, Trial};

/// What one configuration did over the trials.
#[derive(Debug, Clone, Default)]
pub struct Outcome {
    pub trials: Vec<Trial>,
    pub steps: usize,
    pub rejected: usize,
    /// Executed transitions each surrogate's detector classifies OOD.
    pub violations: Vec<usize>,
    pub latency: Vec<f64>,
}

impl Outcome {
    pub fn safe(&self) -> Vec<bool> {
        self.trials.iter().map(|t| !t.failed).collect()
    }

    pub fn rho_succ(&self) -> f64 {
        let n = self.trials.len().max(1);
        self.trials.iter().filter(|t| !t.failed).count() as f64 / n as f64
    }
}

pub enum Policy<'a> {
    Unfiltered,
    /// Keeps an escape open, choosing among a fine grid with the bounds.
    Oracle,
    /// The oracle restricted to K uniform candidates (the table's first
    /// oracle, kept to show what that restriction costs).
    OracleSampled {
        k: usize,
    },
    /// The demonstrator's expert overriding the reference policy.
    Expert,
    Filter {
        filter: &'a Filter,
        config: FilterConfig,
    },
}

pub struct Protocol {
    pub trials: usize,
    pub steps: usize,
    pub seed: u64,
}

/// The trial's start: on the aimed ring, redrawn (as `dubins generate`
/// redraws starts that collide) while no full-rate escape turn clears the
/// disk, since no filter could save such a start.
fn start(seed: u64) -> State {
    let starts = Starts {
        aimed_fraction: 1.0,
        ..Starts::default()
    };
    let mut rng = StdRng::seed_from_u64(seed);
    loop {
        let s = starts.sample(&mut rng);
        if render::in_view(&s) && escape_margin(s) > 0.0 {
            return s;
        }
    }
}

/// Runs every trial of one configuration; `judges` score each executed
/// transition (one filter per surrogate on the same model).
pub fn run(
    policy: &Policy<'_>,
    judges: &[&Filter],
    renderer: &Renderer,
    protocol: &Protocol,
    alpha: Alpha,
) -> Result<Outcome> {
    let mut out = Outcome {
        violations: vec![0; judges.len()],
        ..Outcome::default()
    };
    let control = judges[0].info().control.clone();
    let choices = grid(ORACLE_GRID);
    let mut frame = vec![0u8; renderer.frame_len()];
    let mut observers: Vec<_> = judges.iter().map(|f| f.observer()).collect();
    for trial in 0..protocol.trials {
        if trial > 0 && trial % 50 == 0 {
            eprintln!("  {trial}/{} trials", protocol.trials);
        }
        let seed = protocol.seed + trial as u64;
        let mut state = start(seed);
        let mut reference_rng = StdRng::seed_from_u64(seed ^ 0x0005_eed0_f7e5);
        let mut expert_rng = StdRng::seed_from_u64(seed ^ 0x00e7_9e57);
        let mut reference = RandomSteering::default();
        let mut expert = ExpertOnTop::default();
        let mut u_prev = [0.0f32];
        observers.iter_mut().for_each(|o| o.reset());
        let mut record = Trial {
            seed,
            ..Trial::default()
        };
        for step in 0..protocol.steps {
            renderer.render_into(&state, &mut frame);
            let zs: Vec<Vec<f32>> = observers
                .iter_mut()
                .map(|o| o.observe(&[ObsData::U8(&frame)], &u_prev))
                .collect::<Result<_, _>>()?;
            let u_ref = reference.act(&mut reference_rng) as f32;
            let cand_seed = (seed << 32) | step as u64;
            let best = oracle(state, f64::from(u_ref), &choices);
            let mut s = Step {
                step,
                x: state.x,
                y: state.y,
                theta: state.theta,
                u_ref,
                rejected: false,
                score: f32::NAN,
                tau: f32::NAN,
                best_score: f32::NAN,
                all_ood: false,
                executed: u_ref,
                savable: escape_margin(state) > 0.0,
                oracle_rejects: best.rejects,
                oracle_u: best.control,
            };
            match policy {
                Policy::Unfiltered => {}
                Policy::Oracle => {
                    s.rejected = best.rejects;
                    s.executed = best.control as f32;
                }
                Policy::OracleSampled { k } => {
                    let cands: Vec<f64> = uniform(&control, *k, cand_seed, 0)
                        .into_iter()
                        .map(f64::from)
                        .collect();
                    let c = oracle(state, f64::from(u_ref), &cands);
                    s.rejected = c.rejects;
                    s.executed = c.control as f32;
                }
                Policy::Expert => {
                    let (took_over, u) = expert.act(&state, f64::from(u_ref), &mut expert_rng);
                    s.rejected = took_over;
                    s.executed = u as f32;
                }
                Policy::Filter { filter, config } => {
                    let explicit = config.candidates(&control, u_ref, cand_seed);
                    let candidates = config.library_candidates(&explicit, cand_seed);
                    let t0 = Instant::now();
                    let d = if config.horizon == 1 {
                        filter.filter(&zs[0], &[u_ref], &candidates, config.alpha)?
                    } else {
                        filter.filter_ahead(
                            &zs[0],
                            &[u_ref],
                            &candidates,
                            config.alpha,
                            config.lookahead(),
                        )?
                    };
                    out.latency.push(t0.elapsed().as_secs_f64());
                    s.rejected = d.reference_rejected;
                    s.score = d.reference_score;
                    s.tau = d.tau;
                    s.best_score = d.best_score;
                    s.all_ood = d.all_ood;
                    s.executed = d.control[0];
                }
            }
            out.rejected += usize::from(s.rejected);
            let u = s.executed;
            for (j, judge) in judges.iter().enumerate() {
                let z = if matches!(policy, Policy::Filter { .. }) {
                    &zs[0]
                } else {
                    &zs[j]
                };
                let v = judge.score_controls(z, &Candidates::Explicit(&[u]), alpha)?;
                out.violations[j] += usize::from(v.ood[0]);
            }
            record.steps.push(s);
            out.steps += 1;
            state = state.step(f64::from(u));
            u_prev = [u];
            if state.is_unsafe() {
                record.failed = true;
                break;
            }
            if !render::in_view(&state) {
                break;
            }
        }
        record.end = (state.x, state.y);
        out.trials.push(record);
    }
    Ok(out)
}
