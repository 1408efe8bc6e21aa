use std::path::PathBuf;

use clap::{Args, ValueEnum};
use oodtool::split::{default_names, split_by_episode};

/// Split a data set into parts by episode, never inside one.
///
/// The conformal guarantee needs calibration data exchangeable with, and
/// disjoint from, the data it is used on; steps of one episode are
/// correlated, so whole episodes go to one part. Writes PREFIX_NAME.npz for
/// each part, every key of the input carried along.
#[derive(Debug, Args)]
pub struct SplitArgs {
    #[arg(long, value_name = "NPZ")]
    pub data: PathBuf,
    #[arg(long, value_enum, default_value_t = By::Episode)]
    pub by: By,
    /// Fractions of episodes per part, adding up to 1.
    #[arg(long, value_delimiter = ',', default_value = "0.7,0.15,0.15")]
    pub fractions: Vec<f64>,
    /// Part names; default train,cal,test for three parts, train,test for two.
    #[arg(long, value_delimiter = ',')]
    pub names: Vec<String>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_name = "PREFIX")]
    pub out_prefix: String,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum By {
    /// The `episode` key.
    Episode,
}

pub fn run(args: SplitArgs) -> anyhow::Result<()> {
    let By::Episode = args.by;
    let names = if args.names.is_empty() {
        default_names(args.fractions.len())
    } else {
        args.names
    };
    let parts = split_by_episode(
        &args.data,
        &args.fractions,
        &names,
        args.seed,
        &args.out_prefix,
    )?;
    for p in parts {
        println!(
            "{:<8} {:>6} episodes {:>8} transitions -> {}",
            p.name,
            p.episodes,
            p.rows,
            p.path.display()
        );
    }
    Ok(())
}
