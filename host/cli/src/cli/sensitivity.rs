use std::path::PathBuf;

use clap::{Args, ValueEnum};
use oodtool::detectability::{self, DetectabilityReport};
use oodtool::world_model::sensitivity::{
    check, Method, Quantiles, Request, SupportIndex, SupportSpace,
};
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool::{Detector, TransitionSet};

use super::{progress::Bars, PluginArgs};

/// Check a world model's control sensitivity ||J_u F||_F^2 on its
/// high-support transitions.
///
/// The high-support set is the beta fraction of samples with the smallest
/// kNN score (mean distance to the k nearest other samples, by default in
/// z_pred space, as the kNN surrogate scores). A model whose prediction
/// barely moves with the control there hides OOD transitions from every
/// surrogate; the report gives the norm's quantiles, the fraction below the
/// margin g, and L_reg = mean(max(0, g - ||J||^2)) over that set, and a
/// scale-free norm (divided by the latent's total variance) beside the raw
/// one, since a model can meet the margin by stretching its latent space.
///
/// Derivatives come from the bundle's JVP graph, or from central finite
/// differences of the dynamics (step 1e-3 of the control range, one-sided at
/// a bound). --check-jvp checks that the JVP graph is the derivative of the
/// dynamics graph: its primal outputs against the dynamics outputs, and its
/// tangent along each control direction against finite differences of the
/// dynamics, as vectors. A tangent agrees within --tolerance plus the
/// finite differences' own round-off floor; one that does not is compared
/// again with the Richardson extrapolation from --fd-step and twice it, and
/// counts as disagreeing only when it is off by more than a few noise floors
/// and more than the two steps differ (otherwise inconclusive: the finite
/// differences cannot judge it). It exits 3 when any sample disagrees.
#[derive(Debug, Args)]
pub struct SensitivityArgs {
    /// The world-model bundle whose dynamics are differentiated.
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// Latent transitions (.npz with z, u, z_pred), e.g. from `oodtool encode`.
    #[arg(long, value_name = "NPZ")]
    pub data: PathBuf,
    /// The high-support fraction: the beta share of samples with the
    /// smallest kNN score.
    #[arg(long, default_value_t = 0.3)]
    pub beta: f64,
    /// Neighbours of the kNN score that ranks the support.
    #[arg(long, default_value_t = 20)]
    pub k: usize,
    /// The margin g on ||J_u F||^2 that the report and L_reg compare with.
    #[arg(long, default_value_t = 8.0)]
    pub g: f64,
    /// Hutchinson probes per sample (with --method hutchinson, or auto when
    /// Du is large).
    #[arg(long, default_value_t = 5)]
    pub probes: usize,
    /// How ||J_u F||^2 is taken: exactly over the Du basis vectors, by
    /// Hutchinson probes, or exactly unless Du exceeds --probes.
    #[arg(long, value_enum, default_value_t = MethodArg::Auto)]
    pub method: MethodArg,
    /// The space the support is ranked in: z_pred (as the kNN surrogate
    /// scores), z, or (z, u).
    #[arg(long, value_enum, default_value_t = SpaceArg::ZPred)]
    pub support_space: SpaceArg,
    /// The kNN plugin's index for that ranking: exact (flat), IVF, or auto
    /// (flat below 250000 samples, IVF from there on). With IVF, 1000
    /// evenly spaced samples are also scored by exact search, and the
    /// report gives the share whose score the index got exactly.
    #[arg(long, value_enum, default_value_t = IndexArg::Auto)]
    pub support_index: IndexArg,
    /// An integer per-sample key of the data (e.g. near/far): report the
    /// high-support set's share of each value.
    #[arg(long, value_name = "KEY")]
    pub group: Option<String>,
    /// Check the JVP graph against the dynamics graph (exit 3 when it disagrees).
    #[arg(long)]
    pub check_jvp: bool,
    /// The largest relative disagreement --check-jvp accepts, for the
    /// tangent vectors and for the primal outputs.
    #[arg(long, default_value_t = 1e-3)]
    pub tolerance: f64,
    /// The finite-difference step of --check-jvp, relative to the control
    /// range (a disagreement is confirmed by extrapolation from this step
    /// and twice it before it is reported).
    #[arg(long, default_value_t = 1e-3)]
    pub fd_step: f64,
    /// Seed of the Hutchinson probes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Per-sample values (.csv or .npz): index, norm2, scale_free, knn_score,
    /// high_support, and fd_norm2 with --check-jvp.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// ONNX Runtime threads for the dynamics and JVP graphs.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// A detector calibrated on this bundle's transitions: estimate how
    /// large a control deviation it can see on these rows.
    #[arg(long, value_name = "DIR")]
    pub detector: Option<PathBuf>,
    /// Sizes to predict detection at, comma-separated (control units).
    #[arg(long, value_delimiter = ',', default_values_t = [0.1f32, 0.25, 0.5, 1.0], requires = "detector")]
    pub du: Vec<f32>,
    /// The deviation the margin recommendation aims to make detectable.
    #[arg(long, default_value_t = 0.5, requires = "detector")]
    pub target_du: f32,
    /// The share of the high-support set it aims to make it detectable on.
    #[arg(long, default_value_t = 0.5, requires = "detector")]
    pub target_fraction: f64,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum MethodArg {
    Exact,
    Hutchinson,
    Auto,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum IndexArg {
    Flat,
    Ivf,
    Auto,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum SpaceArg {
    ZPred,
    Z,
    Zu,
}

fn line(label: &str, q: &Quantiles) {
    println!(
        "{label:<28} min {:.4}  q05 {:.4}  median {:.4}  q95 {:.4}  max {:.4}  mean {:.4}",
        q.min, q.q05, q.median, q.q95, q.max, q.mean
    );
}

pub fn run(args: SensitivityArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    if let Some(out) = &args.out {
        if !matches!(
            out.extension().and_then(|e| e.to_str()),
            Some("csv" | "npz")
        ) {
            anyhow::bail!(oodtool::Error::Usage(format!(
                "{}: use a .csv or .npz extension",
                out.display()
            )));
        }
    }
    let mut bundle = Bundle::open(
        &args.model,
        BundleOptions {
            intra_threads: args.threads,
        },
    )?;
    let set = TransitionSet::load(&args.data)?;
    let group = match &args.group {
        Some(key) => Some(
            oodtool::npz::Npz::open(&args.data)?
                .vector_i64(key)?
                .to_vec(),
        ),
        None => None,
    };
    let req = Request {
        beta: args.beta,
        k: args.k,
        g: args.g,
        probes: args.probes,
        method: match args.method {
            MethodArg::Exact => Method::Exact,
            MethodArg::Hutchinson => Method::Hutchinson,
            MethodArg::Auto => Method::Auto,
        },
        seed: args.seed,
        support_space: match args.support_space {
            SpaceArg::ZPred => SupportSpace::ZPred,
            SpaceArg::Z => SupportSpace::Z,
            SpaceArg::Zu => SupportSpace::Zu,
        },
        support_index: match args.support_index {
            IndexArg::Flat => SupportIndex::Flat,
            IndexArg::Ivf => SupportIndex::Ivf,
            IndexArg::Auto => SupportIndex::Auto,
        },
        check_jvp: args.check_jvp,
        tolerance: args.tolerance,
        fd_step: args.fd_step,
    };
    let (report, samples) = check(
        &mut bundle,
        &set,
        group.as_deref(),
        &req,
        &plugins.registry(),
        &Bars::new(),
    )?;
    let mut samples = samples;
    let detect = match &args.detector {
        Some(dir) => {
            let mut detector = Detector::open(dir, &plugins.registry())?;
            let settings = detectability::Settings {
                sizes: args.du.clone(),
                target_du: args.target_du,
                target_fraction: args.target_fraction,
            };
            let (d, per_row) = detectability::estimate(
                &mut bundle,
                &mut detector,
                &set,
                &samples.high_support,
                &settings,
                &Bars::new(),
            )?;
            for w in &d.warnings {
                eprintln!("warning: {w}");
            }
            samples.deviation = Some(per_row);
            Some(d)
        }
        None => None,
    };
    if let Some(out) = &args.out {
        samples.write(out)?;
    }
    if args.json {
        match &detect {
            Some(d) => {
                let mut v = serde_json::to_value(&report)?;
                v["detectability"] = serde_json::to_value(d)?;
                super::print_json(&v)?;
            }
            None => super::print_json(&report)?,
        }
    } else {
        println!(
            "{} transitions; ||J_u F||_F^2 by {} ({} {}), high-support set: {} samples (beta = {}, k = {}, {:?} space)",
            report.n,
            report.derivative,
            format!("{:?}", report.method).to_lowercase(),
            if matches!(report.method, Method::Exact) { format!("over {} basis vectors", report.probes) } else { format!("with {} probes", report.probes) },
            report.high_support_n,
            report.beta,
            report.k,
            report.support_space
        );
        if let Some(c) = &report.support_check {
            println!(
                "support ranked by the kNN plugin's IVF index ({}): of {} evenly spaced samples also scored by exact search, {:.1}% got the exact kNN score; the others' excess: median {:.2}%, max {:.2}%",
                if c.requested == SupportIndex::Auto { "auto, from 250000 samples" } else { "--support-index ivf" },
                c.rows,
                100.0 * c.exact_share,
                100.0 * c.median_excess.max(0.0),
                100.0 * c.max_excess.max(0.0)
            );
        }
        line("norm, all samples", &report.norm_all);
        line("norm, high-support", &report.norm_high_support);
        line("scale-free, all", &report.scale_free_all);
        line("scale-free, high-support", &report.scale_free_high_support);
        println!(
            "latent total variance       {:.4}",
            report.latent_total_variance
        );
        println!(
            "high-support below g = {}   {:.4}",
            report.g, report.fraction_high_support_below_g
        );
        println!("L_reg                       {:.6}", report.l_reg);
        if let Some(groups) = &report.groups {
            println!(
                "\n{:>8} {:>22} {:>12}",
                "group", "share of high-support", "share of all"
            );
            for g in groups {
                println!(
                    "{:>8} {:>22.4} {:>12.4}",
                    g.value, g.share_high_support, g.share_all
                );
            }
        }
        if let Some(c) = &report.jvp_check {
            println!(
                "\nJVP graph vs dynamics graph: primal outputs disagree on {} samples (max error {:.2e}); tangents vs finite differences \
                 (step {} of the range, tolerance {} plus a round-off floor of {} f32 epsilons of the outputs, confirmed by extrapolation \
                 from twice the step; {} cleared by extrapolation): {} of {} samples disagree, {} inconclusive \
                 (max relative error {:.2e}, {:.2} noise floors past the tolerance)",
                c.primal_disagreeing,
                c.primal_max_error,
                c.fd_step,
                c.tolerance,
                c.noise_factor,
                c.cleared_by_extrapolation,
                c.disagreeing,
                report.n,
                c.inconclusive,
                c.max_relative_error,
                c.max_noise_multiple
            );
        }
        if let Some(d) = &detect {
            print_detectability(d, report.norm_high_support.median);
        }
    }
    if let Some(c) = &report.jvp_check {
        if c.disagreeing > 0 {
            return Err(super::CheckFailed(format!(
                "the JVP graph disagrees with the dynamics graph on {} samples ({} in the primal outputs; worst: {:?}); \
                 {} of them have controls outside the bundle's bounds; control range of the disagreement: {:?}",
                c.disagreeing, c.primal_disagreeing, c.worst, c.outside_bounds, c.control_range_of_disagreement
            ))
            .into());
        }
    }
    Ok(())
}

fn print_detectability(d: &DetectabilityReport, median_norm: f64) {
    println!(
        "\ndetectability by {} (first order, finite-difference step {:.4} along the control, away from the nearer bound), {} transitions:",
        d.plugin, d.step, d.n
    );
    for a in &d.per_alpha {
        let q = &a.deviation;
        println!(
            "alpha {} (tau {}): deviation to be rejected  q05 {:.4}  q25 {:.4}  median {:.4}  q75 {:.4}  q95 {:.4}; already rejected {:.3}",
            a.alpha, a.tau, q.q05, q.q25, q.median, q.q75, q.q95, a.already_rejected
        );
        let pred: Vec<String> = a
            .predicted
            .iter()
            .map(|(du, f)| format!("|du| {du}: {f:.3}"))
            .collect();
        println!("  predicted detection rate     {}", pred.join("  "));
        let m = &a.margin;
        if d.plugin != "knn" {
            // The bound behind the margin (a score grows by at most the
            // successor's move) holds for a kNN score only.
            println!(
                "  margin: computed for kNN detectors only; for {} read the deviations above",
                d.plugin
            );
            continue;
        }
        println!(
            "  margin: for a kNN score to cross tau at |du| = {} on {:.0}% of the {} high-support rows, the successor must move {:.4}: g >= {:.4} (the high-support median ||J_u F||^2 is {:.4}; tau moves when the model is retrained)",
            m.du,
            m.fraction * 100.0,
            m.rows,
            m.required_shift,
            m.required_gain,
            median_norm
        );
    }
}
