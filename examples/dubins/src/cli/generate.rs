use std::path::PathBuf;

use clap::Args;
use oodtool_dubins::dataset::{DEFAULT_EPISODES, DEFAULT_NEAR_RADIUS, DEFAULT_STEPS};
use oodtool_dubins::render::{RenderConfig, DEFAULT_SIZE, DEFAULT_SUPERSAMPLE};
use oodtool_dubins::{write_dataset, GenerateConfig};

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
/// image_next_perturbed. DIR/meta.json records every setting. The same seed
/// gives byte-identical files.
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
    /// (more than the unsafe radius 0.4).
    #[arg(long, value_name = "R", default_value_t = DEFAULT_NEAR_RADIUS)]
    pub near_radius: f64,
    /// Control perturbations of test.npz, rad/s, comma-separated, each in
    /// (0, 1.25].
    #[arg(
        long,
        value_name = "D,...",
        value_delimiter = ',',
        default_value = "0.05,0.1,0.25,0.5,1.0"
    )]
    pub du_levels: Vec<f64>,
}

pub fn run(args: GenerateArgs) -> anyhow::Result<()> {
    let config = GenerateConfig {
        seed: args.seed,
        episodes: args.episodes,
        steps: args.steps,
        render: RenderConfig {
            size: args.size,
            supersample: args.supersample,
        },
        near_radius: args.near_radius,
        du_levels: args.du_levels,
        ..GenerateConfig::default()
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
    println!(
        "{}: settings; {} draws redrawn for a collision, {} for ending within a few steps",
        summary.meta.display(),
        summary.collided,
        summary.too_short
    );
    Ok(())
}
