use std::path::PathBuf;

use clap::Args;
use oodtool::{output::write_scores, scoring::score_file, Alpha};

use super::{progress::Bars, PluginArgs};

/// Score transitions with a detector and write one row per transition.
///
/// The output format follows the extension: .csv (index,score,p_value,ood
/// with ood as 0/1), .jsonl (same keys; +inf written as null), or .npy
/// (float64 [N, 4], same columns). An uncalibrated detector writes index and
/// score only. A row with NaN/Inf values, or that the plugin fails on, is
/// written as OOD with score +inf and p-value 0 (fail closed).
#[derive(Debug, Args)]
pub struct ScoreArgs {
    #[arg(long, value_name = "DIR")]
    pub detector: PathBuf,
    /// Transitions to score (.npz with z, u, z_pred).
    #[arg(long, value_name = "NPZ")]
    pub data: PathBuf,
    /// Threshold level; defaults to the first alpha of the last calibrate call.
    #[arg(long)]
    pub alpha: Option<Alpha>,
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Score at an alpha whose threshold is +inf (calibrated with
    /// --allow-infinite-threshold). Risk: no row is marked OOD at that
    /// alpha, whatever its score.
    #[arg(long)]
    pub allow_infinite_threshold: bool,
    #[command(flatten)]
    pub model: super::ModelArg,
}

pub fn run(args: ScoreArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    oodtool::output::Format::from_path(&args.out)?;
    let table = score_file(
        &args.detector,
        &args.data,
        args.alpha,
        args.allow_infinite_threshold,
        &mut args.model.loader()?,
        &plugins.registry(),
        &Bars::new(),
    )?;
    write_scores(&args.out, &table)?;
    if let Some(note) = &table.version_note {
        eprintln!("note: {note}");
    }
    if let Some(w) = &table.data_warning {
        eprintln!("warning: {w}");
    }
    let s = &table.scored;
    if s.failed_count() > 0 {
        eprintln!(
            "warning: {} of {} rows could not be scored and are marked OOD (score +inf, p-value 0): {} with NaN/Inf values, {} the plugin failed on{}",
            s.failed_count(),
            s.scores.len(),
            s.nonfinite_inputs,
            s.plugin_failures,
            s.first_error.as_deref().map(|e| format!(" (first error: {e})")).unwrap_or_default()
        );
    }
    match (&table.threshold, &table.ood) {
        (Some(t), Some(ood)) => println!(
            "scored {} transitions -> {}; alpha = {} (threshold {}): {} OOD",
            s.scores.len(),
            args.out.display(),
            t.alpha,
            t.tau,
            ood.iter().filter(|o| **o).count()
        ),
        _ => {
            eprintln!("note: the detector is not calibrated: wrote scores only (no p-values, no OOD flags); run `oodtool calibrate` first");
            println!(
                "scored {} transitions -> {}",
                s.scores.len(),
                args.out.display()
            );
        }
    }
    Ok(())
}
