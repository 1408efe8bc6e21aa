//! One configuration over every trial: the policy, the simulator, and what
//! each step did.

use std::time::Instant;

use anyhow::Result;
use oodtool::filter::uniform;
use oodtool::world_model::bundle::ObsData;
use oodtool::{Alpha, Candidates, Filter};
use oodtool_dubins::policy::{RandomSteering, Starts};
use oodtool_dubins::render::{self, Renderer};
use oodtool_dubins::sim::{State, World};
use rand::rngs::StdRng;
use rand::SeedableRng;

use super::config::FilterConfig;
use super::mondrian::Groups;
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
        groups: Option<&'a Groups>,
    },
}

pub struct Protocol {
    pub trials: usize,
    pub steps: usize,
    pub seed: u64,
    /// The world the trials run in (the renderer must draw the same one).
    pub world: World,
}

/// The trial's start: on the aimed ring of `world`, redrawn (as `dubins
/// generate` redraws starts that collide) while no full-rate escape turn
/// clears the disk, since no filter could save such a start.
fn start(seed: u64, world: &World) -> State {
    let starts = Starts {
        aimed_fraction: 1.0,
        ..Starts::for_world(world)
    };
    let mut rng = StdRng::seed_from_u64(seed);
    loop {
        let s = starts.sample(&mut rng);
        if render::in_view(&s) && escape_margin(world, s) > 0.0 {
            return s;
        }
    }
}

/// The reference policy's own generator for a trial.
fn reference_rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed ^ 0x0005_eed0_f7e5)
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
    let world = &protocol.world;
    let choices = grid(ORACLE_GRID);
    let mut frame = vec![0u8; renderer.frame_len()];
    let mut observers: Vec<_> = judges.iter().map(|f| f.observer()).collect();
    for trial in 0..protocol.trials {
        if trial > 0 && trial % 50 == 0 {
            eprintln!("  {trial}/{} trials", protocol.trials);
        }
        let seed = protocol.seed + trial as u64;
        let mut state = start(seed, world);
        let mut reference_rng = reference_rng(seed);
        let mut expert_rng = StdRng::seed_from_u64(seed ^ 0x00e7_9e57);
        let mut reference = RandomSteering::default();
        let mut expert = ExpertOnTop::for_world(world);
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
            let best = oracle(world, state, f64::from(u_ref), &choices);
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
                savable: escape_margin(world, state) > 0.0,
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
                    let c = oracle(world, state, f64::from(u_ref), &cands);
                    s.rejected = c.rejects;
                    s.executed = c.control as f32;
                }
                Policy::Expert => {
                    let (took_over, u) = expert.act(&state, f64::from(u_ref), &mut expert_rng);
                    s.rejected = took_over;
                    s.executed = u as f32;
                }
                Policy::Filter {
                    filter,
                    config,
                    groups,
                } => {
                    let explicit = config.candidates(&control, u_ref, cand_seed);
                    let candidates = config.library_candidates(&explicit, cand_seed);
                    let t0 = Instant::now();
                    let mut d = if config.horizon == 1 {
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
                    if let Some(g) = groups {
                        let tau = g.tau(filter, &zs[0], config.alpha)?;
                        // NaN counts as OOD, as in the library.
                        let ood = |s: f32| s.is_nan() || s > tau;
                        d.tau = tau;
                        d.reference_rejected = ood(d.reference_score);
                        d.all_ood = d.candidate_scores.iter().all(|s| ood(*s));
                        d.control = if d.reference_rejected {
                            vec![d.candidates[d.best_candidate]]
                        } else {
                            vec![u_ref]
                        };
                    }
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
            state = world.step(&state, f64::from(u));
            u_prev = [u];
            if world.is_unsafe(&state) {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The protocol's trials with the simulator alone: the share `policy`
    /// keeps out of the disk.
    fn saved(mut policy: impl FnMut(u64, usize, State, f64) -> f64) -> f64 {
        let mut safe = 0;
        for seed in 0..200 {
            let mut state = start(seed, &World::default());
            let mut rng = reference_rng(seed);
            let mut reference = RandomSteering::default();
            let mut ok = true;
            for step in 0..64 {
                let u_ref = reference.act(&mut rng);
                state = state.step(policy(seed, step, state, u_ref));
                if state.is_unsafe() {
                    ok = false;
                    break;
                }
                if !render::in_view(&state) {
                    break;
                }
            }
            safe += usize::from(ok);
        }
        safe as f64 / 200.0
    }

    #[test]
    fn the_oracle_saves_the_protocol_s_trials_and_k_samples_do_not() {
        let choices = grid(ORACLE_GRID);
        let paper = World::default();
        let full = saved(|_, _, s, u| oracle(&paper, s, u, &choices).control);
        assert!(full >= 0.95, "{full}");
        let control = oodtool::world_model::manifest::Control {
            dim: 1,
            low: vec![-1.25],
            high: vec![1.25],
            discrete: None,
        };
        let sampled = saved(|seed, step, s, u| {
            let c: Vec<f64> = uniform(&control, 16, (seed << 32) | step as u64, 0)
                .into_iter()
                .map(f64::from)
                .collect();
            oracle(&paper, s, u, &c).control
        });
        assert!(sampled < 0.7, "{sampled}");
        let unfiltered = saved(|_, _, _, u| u);
        assert!(unfiltered < 0.3, "{unfiltered}");
    }
}
