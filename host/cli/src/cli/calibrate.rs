use std::path::PathBuf;

use clap::Args;
use oodtool::{fit::calibrate, Alpha};
use serde_json::json;

use super::{progress::Bars, PluginArgs};

/// Calibrate a detector's thresholds by inductive conformal prediction.
///
/// Scores the calibration transitions (in-distribution, disjoint from the
/// training data, e.g. by `oodtool split`) and stores the scores in the
/// detector, replacing any earlier calibration. For each alpha the threshold
/// is the k-th smallest score, k = ceil((n+1)(1-alpha)); then at most an
/// alpha fraction of exchangeable in-distribution transitions is rejected, in
/// expectation.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[arg(long, value_name = "DIR")]
    pub detector: PathBuf,
    /// Calibration transitions (.npz with z, u, z_pred).
    #[arg(long, value_name = "NPZ")]
    pub data: PathBuf,
    /// Miscoverage level in (0, 1), repeatable; the first is the default for `score`.
    #[arg(long, required = true)]
    pub alpha: Vec<Alpha>,
    /// Write the calibration even when an alpha's threshold is +inf (fewer
    /// than 1/alpha - 1 calibration transitions). Risk: at that alpha the
    /// detector rejects nothing, so every transition reads as safe;
    /// `score` and the filter refuse such an alpha without the same flag.
    #[arg(long)]
    pub allow_infinite_threshold: bool,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: super::ModelArg,
}

pub fn run(args: CalibrateArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    let result = calibrate(
        &args.detector,
        &args.data,
        &args.alpha,
        args.allow_infinite_threshold,
        &mut args.model.loader()?,
        &plugins.registry(),
        &Bars::new(),
    )?;
    if let Some(note) = &result.version_note {
        eprintln!("note: {note}");
    }
    for t in result.thresholds.iter().filter(|t| t.is_infinite()) {
        eprintln!(
            "warning: alpha = {} needs rank k = {} but only n = {} calibration scores exist: the threshold is +inf (nothing is rejected at this alpha; written because of --allow-infinite-threshold); use at least {} calibration transitions",
            t.alpha,
            t.k,
            t.n,
            t.min_calibration()
        );
    }
    if args.json {
        let rows: Vec<_> = result
            .thresholds
            .iter()
            .map(|t| json!({"alpha": t.alpha.get(), "tau": if t.tau.is_finite() { json!(t.tau) } else { json!(null) }, "k": t.k, "n": t.n}))
            .collect();
        return super::print_json(&json!({"replaced": result.replaced, "thresholds": rows}));
    }
    if result.replaced {
        println!("replaced the earlier calibration");
    }
    println!("{:>8} {:>14} {:>8} {:>8}", "alpha", "threshold", "k", "n");
    for t in &result.thresholds {
        println!("{:>8} {:>14} {:>8} {:>8}", t.alpha, t.tau, t.k, t.n);
    }
    Ok(())
}
