//! A sampling planner on the Dubins car guarded by the oodtool safety filter.
//!
//! Every control step the car's bird's-eye image is encoded by the world
//! model, a naive random-steering policy proposes a reference control, and
//! `Filter::filter` keeps it when the model has support for that transition
//! or replaces it with the best of K sampled candidates. The program prints
//! each rejection and, per episode, whether the car entered the unsafe disk.

mod closed_loop;
mod demos;
mod table;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::{Alpha, Filter, FilterOptions};
use oodtool_dubins::policy::Starts;
use oodtool_dubins::render::{self, RenderConfig, Renderer};
use oodtool_dubins::sim::{World, SPEED, UNSAFE_RADIUS};
use rand::rngs::StdRng;
use rand::SeedableRng;

use closed_loop::{End, Settings};

/// Drive a Dubins car with a random steering policy, filtered every step by
/// an OOD detector on a learned world model, and print what was rejected.
///
/// Without --detector, the filter is built in memory first: demonstrations
/// from the Dubins generator are encoded by --model, a kNN detector is
/// fitted on 80 % of the episodes and calibrated at --alpha on the rest.
///
/// --obstacle-radius and --speed change the world the closed loop runs in
/// (here and in `planner table`): the obstacle drawn and avoided, the car's
/// speed, the start ring, the oracle and the expert. The demonstrations the
/// detector is fitted and calibrated on stay in the paper's world (0.4 m,
/// 1 m/s), as the world models were trained there.
#[derive(Debug, Parser)]
#[command(name = "planner", version)]
struct Args {
    /// The world-model bundle (relative paths are from the current folder).
    #[arg(long, value_name = "DIR", default_value = "models/dubins/vanilla")]
    model: PathBuf,
    /// A detector calibrated on this bundle's transitions (`oodtool fit
    /// --model ... && oodtool calibrate ...`), used instead of fitting one.
    #[arg(long, value_name = "DIR", conflicts_with = "demos")]
    detector: Option<PathBuf>,
    /// Miscoverage level: the filter rejects a control whose transition
    /// scores above the (1 - alpha) calibration quantile. Defaults to 0.1
    /// when fitting, and to the detector's first calibrated alpha with
    /// --detector.
    #[arg(long)]
    alpha: Option<Alpha>,
    /// Demonstration episodes to fit and calibrate the detector on.
    #[arg(long, value_name = "N", default_value_t = 150,
          value_parser = clap::value_parser!(u32).range(5..))]
    demos: u32,
    /// Closed-loop episodes to run.
    #[arg(long, value_name = "N", default_value_t = 3)]
    episodes: usize,
    /// Largest number of control steps per episode.
    #[arg(long, value_name = "N", default_value_t = 100)]
    steps: usize,
    /// Candidate controls per step, drawn uniformly within the bundle's
    /// control bounds.
    #[arg(long, value_name = "K", default_value_t = 16,
          value_parser = clap::value_parser!(u16).range(1..))]
    candidates: u16,
    /// Seeds the demonstrations, the start states and the reference policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the plugin libraries are; defaults to the folder of this
    /// executable, where cargo puts them (target/<profile>/).
    #[arg(long, value_name = "DIR")]
    plugin_dir: Option<PathBuf>,
    /// Execute the reference control even when it is rejected, to compare
    /// with the unfiltered policy (rejections are still printed).
    #[arg(long)]
    unfiltered: bool,
    /// Radius of the unsafe disk the closed loop runs with, m (0.1 to 1.0).
    #[arg(long, global = true, value_name = "R", default_value_t = UNSAFE_RADIUS)]
    obstacle_radius: f64,
    /// The car's speed in the closed loop, m/s (0.2 to 3.0).
    #[arg(long, global = true, value_name = "V", default_value_t = SPEED)]
    speed: f64,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// The paper's closed-loop experiment (Table 1): the random policy
    /// unfiltered, filtered by each surrogate on each model, and by an
    /// oracle that knows the true state, over the same trial seeds; prints
    /// rho_succ (with a paired-bootstrap interval against the unfiltered
    /// policy), rho_filt, rho_viol and the step latency beside the paper's
    /// numbers, and every regularized model against its vanilla twin.
    Table(table::TableArgs),
}

fn default_plugin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("finding this executable's folder")?;
    Ok(exe
        .parent()
        .context("this executable has no parent folder")?
        .to_owned())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> Result<()> {
    let plugin_dir = match args.plugin_dir {
        Some(dir) => dir,
        None => default_plugin_dir()?,
    };
    let options = FilterOptions::with_plugin_dirs([&plugin_dir]);
    let world = World::new(args.speed, args.obstacle_radius)?;
    // The demonstrations' world is the paper's; the closed loop's is `world`.
    let renderer = Renderer::new(RenderConfig::default())?;
    let world_renderer = Renderer::for_world(RenderConfig::default(), &world)?;
    if let Some(Command::Table(t)) = &args.command {
        return table::table(t, world, &renderer, &world_renderer, &plugin_dir);
    }

    let filter = match &args.detector {
        Some(detector) => Filter::open(&args.model, detector, &options)
            .with_context(|| format!("opening the detector {}", detector.display()))?,
        None => {
            let bundle = Bundle::open(&args.model, BundleOptions::default())
                .with_context(|| format!("opening the bundle {}", args.model.display()))?;
            let alpha = match args.alpha {
                Some(alpha) => alpha,
                None => Alpha::new(0.1)?,
            };
            demos::fit_filter(
                bundle,
                &renderer,
                &plugin_dir,
                args.demos as usize,
                args.seed,
                alpha,
                &options,
            )?
        }
    };
    for note in filter.notes() {
        eprintln!("note: {note}");
    }
    let alpha = args.alpha.unwrap_or(filter.alphas()[0]);
    let threshold = filter.threshold(alpha)?;
    let info = filter.info();
    println!(
        "filter: {} {} on {} (Dz {}, Du {}), alpha {alpha}: tau {:.4} from {} calibration scores",
        info.plugin,
        info.plugin_version,
        args.model.display(),
        info.dz,
        info.du,
        threshold.tau,
        info.n_calibration
    );

    let settings = Settings {
        steps: args.steps,
        candidates: usize::from(args.candidates),
        alpha,
        unfiltered: args.unfiltered,
        world,
    };
    if !world.is_default() {
        println!(
            "changed world: speed {} m/s, obstacle radius {} m",
            world.speed, world.obstacle_radius
        );
    }
    // Its own stream, so the closed-loop runs do not change with --demos.
    let mut rng = StdRng::seed_from_u64(args.seed ^ 0x9e37_79b9_7f4a_7c15);
    let starts = Starts::for_world(&world);
    let mut observer = filter.observer();
    let mut summaries = Vec::with_capacity(args.episodes);
    for episode in 0..args.episodes {
        let start = loop {
            let s = starts.sample(&mut rng);
            if render::in_view(&s) {
                break s;
            }
        };
        println!(
            "episode {episode}: start x {:+.2} y {:+.2} heading {:+.2} rad, {:.2} m from the obstacle's centre",
            start.x,
            start.y,
            start.theta,
            start.distance_to_origin()
        );
        let summary = closed_loop::run(
            &filter,
            &mut observer,
            &world_renderer,
            &settings,
            episode,
            start,
            &mut rng,
        )?;
        summaries.push(summary);
    }

    println!(
        "summary{}:",
        if args.unfiltered { " (unfiltered)" } else { "" }
    );
    for (episode, s) in summaries.iter().enumerate() {
        println!(
            "  episode {episode}: {} steps, {} rejected ({} with every candidate OOD), ended: {}, unsafe: {}",
            s.steps,
            s.rejected,
            s.all_ood,
            s.end,
            if s.end == End::Unsafe { "yes" } else { "no" }
        );
    }
    Ok(())
}
