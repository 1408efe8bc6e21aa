use std::path::PathBuf;

use clap::{Args, ValueEnum};
use oodtool_dubins::dataset::{Layout, DEFAULT_EPISODES, DEFAULT_STEPS, NEAR_MARGIN};
use oodtool_dubins::policy::Policy;
use oodtool_dubins::render::{RenderConfig, DEFAULT_SIZE, DEFAULT_SUPERSAMPLE};
use oodtool_dubins::sim::{World, SPEED, UNSAFE_RADIUS};
use oodtool_dubins::{write_dataset, GenerateConfig};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PolicyArg {
    /// Random smooth steering with the expert turning away near the
    /// obstacle; colliding episodes are redrawn.
    Demonstrator,
    /// The random smooth steering alone; colliding episodes are cut before
    /// the step into the disk, not redrawn.
    Random,
}

/// Generate a collision-free demonstration data set, split by episode.
///
/// Episodes start either on a ring around the obstacle headed for it, or
/// anywhere in the free arena; random smooth steering drives them, and an
/// expert turns hard away whenever the car is headed for the obstacle.
/// Episodes that would enter the unsafe disk are redrawn whole; an episode
/// ends after --steps steps or before any part of the drawn car would leave
/// the arena.
///
/// Writes DIR/train.npz, DIR/cal.npz and DIR/test.npz (70/15/15 % of the
/// episodes) with the keys image, u, episode, t, state, expert and near, one
/// row per step; test.npz adds du_levels, u_perturbed, image_next and
/// image_next_perturbed. With --single, writes DIR/all.npz instead: every
/// episode in id order, the keys of train.npz, for a deployment log.
/// DIR/meta.json records every setting (the world under "physics", the
/// policy under "policy"). The same seed gives byte-identical files.
///
/// A changed world (--obstacle-radius, --speed) is drawn and simulated as
/// such: the obstacle in the images grows with its radius, the car moves
/// --speed x 0.05 m per step, and the expert and the start ring fit the
/// world (the expert steers around the given disk and looks 1 s of travel
/// ahead; the start ring runs from a quarter of a turning radius, speed /
/// 1.25 rad/s, to one turning radius outside the disk).
///
/// --policy random drops the expert: the random steering alone drives the
/// episodes, and one that would enter the unsafe disk is not redrawn but
/// ends with the last step whose successor is outside the disk, so the data
/// keep the policy's own approach to the obstacle (episodes shorter than 5
/// steps are still redrawn).
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// Folder to write into (created if missing; earlier files are replaced).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Seed of every random choice.
    #[arg(long, value_name = "S")]
    pub seed: u64,
    /// Episodes over all three files.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_EPISODES)]
    pub episodes: usize,
    /// Largest number of steps of an episode (at least 5).
    #[arg(long, value_name = "T", default_value_t = DEFAULT_STEPS)]
    pub steps: usize,
    /// Image width and height in pixels (8 to 1024); the 3 m arena fills it.
    #[arg(long, value_name = "PX", default_value_t = DEFAULT_SIZE)]
    pub size: usize,
    /// Samples per pixel side for anti-aliasing (1 to 16).
    #[arg(long, value_name = "K", default_value_t = DEFAULT_SUPERSAMPLE)]
    pub supersample: usize,
    /// The `near` flag marks steps within this many metres of the origin
    /// (more than the obstacle's radius; default: 0.4 m beyond its edge,
    /// 0.8 at the default radius 0.4).
    #[arg(long, value_name = "R")]
    pub near_radius: Option<f64>,
    /// Control perturbations of test.npz, rad/s, comma-separated, each in
    /// (0, 1.25].
    #[arg(
        long,
        value_name = "D,...",
        value_delimiter = ',',
        default_value = "0.05,0.1,0.25,0.5,1.0"
    )]
    pub du_levels: Vec<f64>,
    /// Radius of the unsafe disk (the obstacle) at the origin, m, 0.1 to
    /// 1.0.
    #[arg(long, value_name = "R", default_value_t = UNSAFE_RADIUS)]
    pub obstacle_radius: f64,
    /// The car's forward speed, m/s, 0.2 to 3.0.
    #[arg(long, value_name = "V", default_value_t = SPEED)]
    pub speed: f64,
    /// The policy that drives the episodes (see above).
    #[arg(long, value_enum, default_value = "demonstrator")]
    pub policy: PolicyArg,
    /// Write every episode into DIR/all.npz (no split, no perturbations)
    /// instead of train/cal/test.npz.
    #[arg(long, conflicts_with = "du_levels")]
    pub single: bool,
}

pub fn run(args: GenerateArgs) -> anyhow::Result<()> {
    // Range-checked with the rest of the settings, before anything is
    // written.
    let world = World {
        speed: args.speed,
        obstacle_radius: args.obstacle_radius,
    };
    let defaults = GenerateConfig::in_world(world);
    let config = GenerateConfig {
        seed: args.seed,
        episodes: args.episodes,
        steps: args.steps,
        render: RenderConfig {
            size: args.size,
            supersample: args.supersample,
        },
        near_radius: args
            .near_radius
            .unwrap_or(args.obstacle_radius + NEAR_MARGIN),
        du_levels: args.du_levels,
        policy: match args.policy {
            PolicyArg::Demonstrator => Policy::Demonstrator,
            PolicyArg::Random => Policy::Random,
        },
        layout: if args.single {
            Layout::Single
        } else {
            Layout::Split
        },
        ..defaults
    };
    let summary = write_dataset(&args.out, &config)?;
    for p in &summary.parts {
        println!(
            "{}: {} steps, {} episodes, near {:.1}%, expert {:.1}%",
            p.path.display(),
            p.steps,
            p.episodes,
            100.0 * p.near_fraction,
            100.0 * p.expert_fraction
        );
    }
    let cut = if config.policy == Policy::Random {
        format!(", {} episodes cut before a collision", summary.cut)
    } else {
        String::new()
    };
    println!(
        "{}: settings; {} draws redrawn for a collision, {} for ending within a few steps{cut}",
        summary.meta.display(),
        summary.collided,
        summary.too_short
    );
    Ok(())
}
