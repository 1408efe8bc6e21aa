use std::path::PathBuf;

use clap::Args;
use oodtool::{
    fit::{calibrate, CalibrateOptions},
    Alpha,
};
use serde_json::json;

use super::{progress::Bars, PluginArgs};

/// Calibrate a detector's thresholds by inductive conformal prediction.
///
/// Scores the calibration transitions (in-distribution, disjoint from the
/// training data, e.g. by `oodtool split`) and stores the scores in the
/// detector, replacing any earlier calibration. For each alpha the threshold
/// is the k-th smallest score, k = ceil((n+1)(1-alpha)); then at most an
/// alpha fraction of in-distribution transitions is rejected, in expectation
/// over calibration and test data that are exchangeable (whole episodes
/// split apart, one row per transition).
///
/// Refused, with nothing written: the training file, or data sharing rows
/// with it; data that `oodtool encode` recorded as encoded by another world
/// model than the detector's; several sampled successors per transition
/// (unless --allow-sampled-rows); an alpha whose threshold is +inf (unless
/// --allow-infinite-threshold).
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
    /// Calibrate on several sampled successors of each transition (a
    /// `sample` key, from `encode --samples`). Risk: draws of one
    /// transition are correlated, so the calibration scores are not
    /// exchangeable with test transitions and the false-rejection bound no
    /// longer holds; calibrate on encoded means or one draw per transition
    /// instead.
    #[arg(long)]
    pub allow_sampled_rows: bool,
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
        CalibrateOptions {
            allow_infinite_threshold: args.allow_infinite_threshold,
            allow_sampled_rows: args.allow_sampled_rows,
        },
        &mut args.model.loader()?,
        &plugins.registry(),
        &Bars::new(),
    )?;
    if let Some(note) = &result.version_note {
        eprintln!("note: {note}");
    }
    for w in &result.warnings {
        eprintln!("warning: {w}");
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
