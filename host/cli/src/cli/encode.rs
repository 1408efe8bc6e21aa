use std::path::PathBuf;

use clap::Args;
use oodtool::world_model::{encode::encode_file, Bundle, BundleOptions};

use super::progress::Bars;

/// Encode observations into latent transitions with a world-model bundle.
///
/// Runs the encoder over every step and the dynamics on each (z_t, u_t);
/// writes z, u, z_pred, z_next, episode and t, plus every other per-step
/// array of the observation file under its own key. `u[i]` is the control
/// applied at `obs[i]`; the last step of an episode yields no transition.
/// Controls outside the manifest's bounds are encoded and counted in a
/// warning: such transitions are what an OOD check is for.
///
/// The file is read and written a chunk of steps at a time, so memory does
/// not grow with it; archives over 4 GiB (zip64), stored or deflated, read
/// as any other. Temporary columns go beside --out, which is written only
/// once everything succeeded.
#[derive(Debug, Args)]
pub struct EncodeArgs {
    /// World-model bundle folder (with bundle.json).
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// Observations (.npz): one array per manifest observation, `u`, `episode`.
    #[arg(long, value_name = "NPZ")]
    pub obs: PathBuf,
    #[arg(long, value_name = "NPZ")]
    pub out: PathBuf,
    /// Write K successors per transition sampled from the prior the manifest
    /// declares (seeded by --seed), instead of the mean/mode; rows of one
    /// transition are consecutive and numbered by a `sample` key.
    #[arg(long, value_name = "K")]
    pub samples: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads ONNX Runtime may use per graph run.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

pub fn run(args: EncodeArgs) -> anyhow::Result<()> {
    let mut bundle = Bundle::open(
        &args.model,
        BundleOptions {
            intra_threads: args.threads,
        },
    )?;
    let s = encode_file(
        &mut bundle,
        &args.obs,
        &args.out,
        args.samples.map(|k| (k, args.seed)),
        &Bars::new(),
    )?;
    if s.out_of_bounds > 0 {
        eprintln!(
            "warning: {} of {} transitions have a control outside the bundle's bounds",
            s.out_of_bounds, s.transitions
        );
    }
    println!(
        "encoded {} steps of {} episodes into {} transitions (Dz = {}) -> {}",
        s.steps,
        s.episodes,
        s.transitions,
        bundle.dz(),
        args.out.display()
    );
    if !s.passthrough.is_empty() {
        println!("passed through: {}", s.passthrough.join(", "));
    }
    Ok(())
}
