use std::path::PathBuf;

use clap::Args;
use oodtool::synthetic::{generate, write, Spec};

/// Write a synthetic latent-transition data set for trying the tool:
/// Gaussian latents with a linear dynamics (PREFIX.npz), and a shifted OOD
/// set with out-of-range controls (PREFIX_ood.npz).
#[derive(Debug, Args)]
pub struct SynthArgs {
    #[arg(long, value_name = "PREFIX")]
    pub out_prefix: String,
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    #[arg(long, default_value_t = 50)]
    pub steps: usize,
    #[arg(long, default_value_t = 8)]
    pub dz: usize,
    #[arg(long, default_value_t = 2)]
    pub du: usize,
    /// Norm of the latent shift of the OOD set.
    #[arg(long, default_value_t = 4.0)]
    pub shift: f32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    if args.episodes == 0 || args.steps == 0 || args.dz == 0 || args.du == 0 {
        anyhow::bail!(oodtool::Error::Usage(
            "--episodes, --steps, --dz and --du must be positive".into()
        ));
    }
    let spec = Spec {
        episodes: args.episodes,
        steps: args.steps,
        dz: args.dz,
        du: args.du,
        shift: args.shift,
        seed: args.seed,
    };
    let id = PathBuf::from(format!("{}.npz", args.out_prefix));
    let ood = PathBuf::from(format!("{}_ood.npz", args.out_prefix));
    write(&id, &generate(&spec, false))?;
    write(
        &ood,
        &generate(
            &Spec {
                episodes: (args.episodes / 4).max(1),
                ..spec.clone()
            },
            true,
        ),
    )?;
    println!(
        "wrote {} ({} transitions) and {}",
        id.display(),
        args.episodes * args.steps,
        ood.display()
    );
    Ok(())
}
