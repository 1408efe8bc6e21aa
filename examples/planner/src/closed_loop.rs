//! One closed-loop episode: a naive reference policy proposes, the filter
//! disposes, the simulator executes.

use std::fmt;

use anyhow::Result;
use oodtool::world_model::bundle::ObsData;
use oodtool::{Alpha, Candidates, Filter};
use oodtool_dubins::policy::RandomSteering;
use oodtool_dubins::render::{self, Renderer};
use oodtool_dubins::sim::{State, World};
use rand::Rng;

pub struct Settings {
    pub steps: usize,
    pub candidates: usize,
    pub alpha: Alpha,
    /// Execute the reference control even when the filter rejects it, to
    /// see where the unfiltered policy goes.
    pub unfiltered: bool,
    /// The world the car drives in (the renderer must draw the same one).
    pub world: World,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    StepLimit,
    LeftArena,
    Unsafe,
}

impl fmt::Display for End {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            End::StepLimit => "step limit",
            End::LeftArena => "left the arena",
            End::Unsafe => "hit the obstacle",
        })
    }
}

pub struct Summary {
    pub steps: usize,
    pub rejected: usize,
    /// Steps where every candidate was OOD as well.
    pub all_ood: usize,
    pub end: End,
}

/// Runs one episode from `start`. The observer carries the encoder's state
/// within the episode; it is reset here so that one observer serves them all.
pub fn run(
    filter: &Filter,
    observer: &mut oodtool::filter::Observer<&Filter>,
    renderer: &Renderer,
    settings: &Settings,
    episode: usize,
    start: State,
    rng: &mut impl Rng,
) -> Result<Summary> {
    observer.reset();
    let mut reference = RandomSteering::default();
    let mut frame = vec![0u8; renderer.frame_len()];
    let mut u_prev = [0.0f32];
    let mut state = start;
    let mut summary = Summary {
        steps: 0,
        rejected: 0,
        all_ood: 0,
        end: End::StepLimit,
    };
    for step in 0..settings.steps {
        renderer.render_into(&state, &mut frame);
        let z = observer.observe(&[ObsData::U8(&frame)], &u_prev)?;
        let u_ref = [reference.act(rng) as f32];
        // Candidates depend only on the seed, so a run is reproducible;
        // the episode in the high bits keeps episodes from sharing them.
        let seed = ((episode as u64) << 32) | step as u64;
        let candidates = Candidates::Uniform {
            k: settings.candidates,
            seed,
        };
        let decision = filter.filter(&z, &u_ref, &candidates, settings.alpha)?;
        for warning in &decision.warnings {
            eprintln!("  step {step:3}: warning: {warning}");
        }
        if decision.reference_rejected {
            summary.rejected += 1;
            summary.all_ood += usize::from(decision.all_ood);
            println!(
                "  step {step:3}  d={:.2} m  u_ref {:+.3} rejected -> {:+.3}  score {:.4} > tau {:.4}, best {:.4}{}",
                state.distance_to_origin(),
                u_ref[0],
                decision.control[0],
                decision.reference_score,
                decision.tau,
                decision.best_score,
                // A real planner would switch to its fallback here; the
                // example executes the least-OOD candidate and says so.
                if decision.all_ood { "  ALL OOD" } else { "" }
            );
        }
        let u = if settings.unfiltered {
            u_ref[0]
        } else {
            decision.control[0]
        };
        state = settings.world.step(&state, f64::from(u));
        u_prev = [u];
        summary.steps = step + 1;
        if settings.world.is_unsafe(&state) {
            summary.end = End::Unsafe;
            break;
        }
        // Past the arena's edge the car is no longer (wholly) in the picture,
        // and the world model has never seen such a frame.
        if !render::in_view(&state) {
            summary.end = End::LeftArena;
            break;
        }
    }
    Ok(summary)
}
