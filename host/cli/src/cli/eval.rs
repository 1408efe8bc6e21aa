use std::path::PathBuf;

use clap::Args;
use oodtool::{
    eval::{evaluate, EvalData},
    Alpha,
};

use super::{progress::Bars, PluginArgs};

/// Evaluate a detector on in-distribution and OOD transitions: AUROC, FPR at
/// 95% TPR, and at each calibrated alpha the in-distribution rejection rate
/// and the OOD detection rate.
#[derive(Debug, Args)]
pub struct EvalArgs {
    #[arg(long, value_name = "DIR")]
    pub detector: PathBuf,
    /// In-distribution transitions.
    #[arg(long, value_name = "NPZ", requires = "ood", conflicts_with = "data")]
    pub id: Option<PathBuf>,
    /// OOD transitions.
    #[arg(long, value_name = "NPZ", requires = "id")]
    pub ood: Option<PathBuf>,
    /// One file with a `label` key (0 in-distribution, 1 OOD), instead of --id/--ood.
    #[arg(long, value_name = "NPZ", required_unless_present = "id")]
    pub data: Option<PathBuf>,
    /// Only this alpha, instead of every alpha of the last calibrate call.
    #[arg(long)]
    pub alpha: Option<Alpha>,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: super::ModelArg,
}

pub fn run(args: EvalArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    let data = match (&args.id, &args.ood, &args.data) {
        (Some(id), Some(ood), _) => EvalData::Separate { id, ood },
        (_, _, Some(d)) => EvalData::Labelled(d),
        _ => anyhow::bail!(oodtool::Error::Usage(
            "give --id and --ood, or --data".into()
        )),
    };
    let report = evaluate(
        &args.detector,
        data,
        args.alpha,
        &mut args.model.loader()?,
        &plugins.registry(),
        &Bars::new(),
    )?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    if report.unscorable > 0 {
        eprintln!(
            "warning: {} rows could not be scored and count as OOD",
            report.unscorable
        );
    }
    if args.json {
        return super::print_json(&report);
    }
    println!("in-distribution: {}   OOD: {}", report.n_id, report.n_ood);
    println!("AUROC            {:.4}", report.auroc);
    println!("FPR at 95% TPR   {:.4}", report.fpr_at_95_tpr);
    if report.alphas.is_empty() {
        println!("(not calibrated: no thresholds to evaluate)");
    } else {
        println!(
            "\n{:>8} {:>14} {:>16} {:>15}",
            "alpha", "threshold", "ID rejection", "OOD detection"
        );
        for a in &report.alphas {
            println!(
                "{:>8} {:>14} {:>16.4} {:>15.4}",
                a.alpha, a.tau, a.id_rejection, a.ood_detection
            );
        }
    }
    Ok(())
}
