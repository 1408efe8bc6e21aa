use std::path::PathBuf;

use clap::Args;
use oodtool::perturb::{evaluate_perturbations, PerturbReport};
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::Detector;

use super::{progress::Bars, PluginArgs};

/// How large a control deviation a detector can see: each logged transition
/// scored with its control moved by |du|, against the demonstrated control.
///
/// Every transition of the observation file (as `oodtool encode` takes it)
/// is encoded; its control u is moved by each --du away from the nearer
/// bound, in every control dimension (u + du, or u - du where u + du would
/// leave the bounds; a row where neither fits is reported as clamped and
/// left out), run through the dynamics, and scored. Per |du| and per value
/// of --group: the detection rate at each calibrated alpha (the demonstrated
/// transitions' false-rejection rate beside it), the AUROC of perturbed
/// against demonstrated, the mean score, and how far the predicted
/// successor moved. A transition that cannot be scored counts as detected.
///
/// Beside each measured detection rate (det@alpha) stands the first-order
/// prediction (pred@alpha): per row, the gap between its score and tau over
/// the rate at which the score grows along the perturbation (a finite
/// difference of 1% of the control range through the dynamics), and the
/// fraction of rows whose estimate is at most |du|. When the two agree, the
/// estimate can tell, before any closed-loop run, whether a filter on this
/// model can see a deviation of a given size.
#[derive(Debug, Args)]
pub struct PerturbArgs {
    /// The world-model bundle the detector was fitted through.
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// A calibrated detector.
    #[arg(long, value_name = "DIR")]
    pub detector: PathBuf,
    /// Observations (.npz), as `oodtool encode` takes them.
    #[arg(long, value_name = "NPZ")]
    pub obs: PathBuf,
    /// Perturbation sizes, comma-separated (in control units).
    #[arg(long, value_delimiter = ',', required = true)]
    pub du: Vec<f32>,
    /// Per-step integer keys of the observation file to report by,
    /// comma-separated (for example `near,expert`: one group per
    /// combination of values), besides all rows.
    #[arg(long, value_name = "KEY", value_delimiter = ',')]
    pub group: Vec<String>,
    /// The share of rows the kNN margin recommendation aims to make
    /// detectable at the largest --du (printed last, and in the JSON per
    /// size: required_shift, required_gain).
    #[arg(long, default_value_t = 0.5)]
    pub fraction: f64,
    /// Write the report as JSON here.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Draw the paper's Figure 4 here (PNG): the mean score against |du|
    /// per group, with each calibrated threshold.
    #[arg(long, value_name = "PNG")]
    pub figure: Option<PathBuf>,
}

fn print(report: &PerturbReport, fraction: f64) {
    let alphas: Vec<String> = report
        .thresholds
        .iter()
        .map(|(a, _)| format!("{:>8} {:>8}", format!("det@{a}"), format!("pred@{a}")))
        .collect();
    println!(
        "{:<18} {:>6} {:>6} {:>7} {:>9} {:>9} {:>7} {}",
        "group",
        "|du|",
        "n",
        "clamped",
        "mean",
        "shift",
        "AUROC",
        alphas.join(" ")
    );
    for b in &report.baselines {
        let rates: Vec<String> = b
            .false_rejection
            .iter()
            .map(|(_, r)| format!("{r:>8.3} {:>8}", ""))
            .collect();
        println!(
            "{:<18} {:>6} {:>6} {:>7} {:>9.4} {:>9} {:>7} {}",
            b.group,
            "0",
            b.n,
            "",
            b.mean_score,
            "",
            "",
            rates.join(" ")
        );
    }
    for r in &report.rows {
        let rates: Vec<String> = r
            .detection
            .iter()
            .zip(&r.predicted)
            .map(|((_, d), p)| format!("{d:>8.3} {:>8.3}", p.detection))
            .collect();
        println!(
            "{:<18} {:>6} {:>6} {:>7} {:>9.4} {:>9.4} {:>7.3} {}",
            r.group,
            r.du,
            r.n,
            r.clamped,
            r.mean_score,
            r.median_shift,
            r.auroc,
            rates.join(" ")
        );
    }
    let taus: Vec<String> = report
        .thresholds
        .iter()
        .map(|(a, t)| format!("alpha {a}: tau {t}"))
        .collect();
    println!(
        "thresholds: {} (|du| = 0 rows: the demonstrated controls' false-rejection rate)",
        taus.join(", ")
    );
    // The margin a regularizer would need, from the first alpha and the
    // largest size, for every group.
    // Only a kNN score grows by at most the successor's move.
    let knn = report.plugin == "knn";
    if let Some(size) = report
        .rows
        .iter()
        .map(|r| r.du)
        .reduce(f32::max)
        .filter(|_| knn)
    {
        for r in report.rows.iter().filter(|r| r.du == size) {
            if let Some(p) = r.predicted.first() {
                println!(
                    "{}: for a kNN score to cross tau (alpha {}) at |du| = {size} on {:.0}% of the rows, the predicted successor must move {:.4} (it moves {:.4}): ||J_u F||^2 >= {:.4}",
                    r.group,
                    p.alpha,
                    fraction * 100.0,
                    p.required_shift,
                    r.median_shift,
                    p.required_gain
                );
            }
        }
    }
}

pub fn run(args: PerturbArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    let mut bundle = Bundle::open(&args.model, BundleOptions::default())?;
    let mut detector = Detector::open(&args.detector, &plugins.registry())?;
    let report = evaluate_perturbations(
        &mut bundle,
        &mut detector,
        &args.obs,
        &args.du,
        &args.group,
        args.fraction,
        &Bars::new(),
    )?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(out) = &args.out {
        oodtool::perturb::write_json(out, &report)?;
    }
    if let Some(fig) = &args.figure {
        super::figure::write(fig, &report)?;
    }
    print(&report, args.fraction);
    Ok(())
}
