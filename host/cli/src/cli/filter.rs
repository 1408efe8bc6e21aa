use std::path::PathBuf;

use clap::Args;
use oodtool::filter::audit::write_replay;
use oodtool::filter::replay::{replay, ReplayCandidates};
use oodtool::filter::{FilterOptions, OutOfBounds, PluginSearch, Threads};
use oodtool::{Alpha, Filter};

use super::{progress::Bars, PluginArgs};

/// Replay logged episodes through the safety filter, open loop, to audit it
/// before deploying it.
///
/// At each step the logged control is the reference: the filter keeps it
/// when its transition scores at or below tau, or names the lowest-scoring
/// candidate. Decisions never change the log.
///
/// The log is latent (`z` [N, Dz], `u` [N, Du], optional `episode`) or
/// observations as `oodtool encode` takes them (one array per manifest
/// observation, `u`, `episode`), encoded step by step with the encoder's
/// state carried within each episode.
///
/// Writes one row per step to --out (.csv or .jsonl): row, episode, t,
/// reference_rejected, chosen (`reference` or the candidate's index), the
/// chosen control u_0.., reference_score, best_score, tau, all_ood; and
/// every candidate's control and score to <out stem>.candidates.npz.
#[derive(Debug, Args)]
pub struct FilterArgs {
    /// The world-model bundle.
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// A calibrated detector fitted on this bundle's transitions.
    #[arg(long, value_name = "DIR")]
    pub detector: PathBuf,
    /// The logged episodes (.npz).
    #[arg(long, value_name = "NPZ")]
    pub log: PathBuf,
    /// A calibrated alpha; defaults to the first of the last calibrate call.
    #[arg(long)]
    pub alpha: Option<Alpha>,
    /// Candidates per step: K uniform samples within the control bounds,
    /// step i drawing from (--seed, i).
    #[arg(
        long,
        value_name = "K",
        default_value_t = 16,
        conflicts_with = "discrete"
    )]
    pub candidates: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Use the bundle's declared discrete control set as the candidates.
    #[arg(long)]
    pub discrete: bool,
    /// Threads for ONNX Runtime and for the surrogate.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=256))]
    pub threads: u16,
    /// Accept a detector that records no world-model hash to check against
    /// --model (fitted on latent files made elsewhere than `oodtool
    /// encode`). Risk: nothing shows its latents come from this bundle.
    #[arg(long)]
    pub allow_unbound_detector: bool,
    /// Accept a calibrated alpha whose threshold is +inf. Risk: the filter
    /// then keeps every reference control at that alpha.
    #[arg(long)]
    pub allow_infinite_threshold: bool,
    /// Score a control outside the bundle's bounds like any other. By
    /// default it counts as OOD whatever it scores: the model never saw a
    /// control there.
    #[arg(long)]
    pub score_out_of_bounds: bool,
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

pub fn run(args: FilterArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    oodtool::output::Format::from_path(&args.out)?;
    let threads = usize::from(args.threads);
    let options = FilterOptions::default()
        .plugins(PluginSearch::search_order_after(plugins.plugin_dir.clone()))
        .threads(Threads {
            onnx: threads,
            surrogate: threads,
        })
        .allow_world_writable(plugins.allow_world_writable)
        .allow_unbound_detector(args.allow_unbound_detector)
        .allow_infinite_threshold(args.allow_infinite_threshold)
        .out_of_bounds(if args.score_out_of_bounds {
            OutOfBounds::Score
        } else {
            OutOfBounds::Reject
        });
    let filter = Filter::open(&args.model, &args.detector, &options)?;
    for note in filter.notes() {
        eprintln!("note: {note}");
    }
    let alpha = args.alpha.unwrap_or(filter.alphas()[0]);
    let candidates = if args.discrete {
        ReplayCandidates::Discrete
    } else {
        ReplayCandidates::Uniform {
            k: args.candidates,
            seed: args.seed,
        }
    };
    let result = replay(&filter, &args.log, alpha, candidates, &Bars::new())?;
    let npz = write_replay(&args.out, &result)?;
    let warned = result
        .steps
        .iter()
        .filter(|s| !s.decision.warnings.is_empty())
        .count();
    if warned > 0 {
        let first = result
            .steps
            .iter()
            .find_map(|s| s.decision.warnings.first())
            .expect("counted above");
        eprintln!("warning: {warned} steps carry warnings (first: {first})");
    }
    let tau = filter.threshold(alpha)?.tau;
    println!(
        "filtered {} steps -> {} and {}; alpha = {alpha} (threshold {tau}): reference rejected at {} steps, every candidate OOD at {}",
        result.steps.len(),
        args.out.display(),
        npz.display(),
        result.rejected(),
        result.all_ood()
    );
    Ok(())
}
