use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use oodtool_dubins::report::table::{short, sig};
use oodtool_dubins::report::{
    discover_bundles, make_report, BundleSpec, Config, ReportError, DATA_DIR, OUT_DIR, RUNS_DIR,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Scale {
    Log,
    Linear,
}

/// Report on trained Dubins world models: the paper's section 3 figures
/// and tables.
///
/// For each world-model bundle: a heat map of the squared control-Jacobian
/// norm ||J_u F||^2 over position space, the mean per bin over the training
/// split's demonstrated (z, u) pairs (Figures 3a/b; the JVP graph, exact for
/// the one-dimensional control); and the response curves on the test split
/// (Figures 3c/d): E^F = ||F(z, u') - F(z, u)||^2 with z = enc(o_t) and u'
/// from u_perturbed, against the true response E^O = ||enc(o'_{t+1}) -
/// enc(o_{t+1})||^2 of the rendered successors, per du level, near the
/// obstacle and in the far field.
///
/// Writes OUT/<label>_jacobian.png and OUT/<label>_response.png per bundle,
/// OUT/report.md (a summary table over seeds per variant, each variant
/// against the baseline seed by seed, flags for an E_z more than 10% worse
/// than the baseline's; a table of every model against its vanilla twin,
/// the lambda = 0 run of its seed with the same model settings, for the
/// lever study; then a section per model) and OUT/report.json with
/// the same numbers. Each file is written under a temporary name and
/// renamed into place; OUT is created if missing.
///
/// The run JSON of each bundle (RUNS/<variant>_seed<S>.json, written by
/// models/dubins/train.py; the variant and seed come from the bundle's name
/// dubins-<variant>-seed<S>) gives what the bundle cannot: the
/// reconstruction error, g, the latent scale and the high-support set's
/// make-up. E_z is taken from it and also recomputed from the bundle.
///
/// Run from the repository root: the defaults are the places
/// models/dubins/regenerate.sh writes to. Exit codes: 0 success, 2 a
/// missing or malformed bundle, data file or run JSON (the message names
/// it), 1 other failures.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// A bundle, as LABEL=DIR, or DIR (labelled by its folder name); repeat
    /// for several. The label names its files in OUT. Without --bundle, the
    /// bundles at the standard places are used (see --all).
    #[arg(long, value_name = "LABEL=DIR")]
    pub bundle: Vec<String>,
    /// Use every bundle at the standard places: models/dubins/<name>/
    /// (seed 0, committed) and target/dubins/bundles/<name>/ (other seeds and
    /// the lever runs of models/dubins/levers.sh). The default when no
    /// --bundle is given.
    #[arg(long, conflicts_with = "bundle")]
    pub all: bool,
    /// The data set folder (train.npz and test.npz of `dubins generate`).
    #[arg(long, value_name = "DIR", default_value = DATA_DIR)]
    pub data: PathBuf,
    /// The folder of run JSON, <variant>_seed<S>.json per bundle.
    #[arg(long, value_name = "DIR", default_value = RUNS_DIR)]
    pub runs: PathBuf,
    /// Report without run JSON (no reconstruction error, g, latent scale or
    /// high-support set).
    #[arg(long)]
    pub no_runs: bool,
    /// Output folder (created if missing; the report's files are replaced).
    #[arg(long, value_name = "OUT", default_value = OUT_DIR)]
    pub out: PathBuf,
    /// Heat-map bin side, m (rounded so that the bins tile the 3 m arena).
    #[arg(long, value_name = "M", default_value_t = 0.125)]
    pub bin: f64,
    /// Heat-map bins with fewer training pairs than this are left blank.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub min_count: usize,
    /// Heat-map colour scale.
    #[arg(long, value_enum, default_value = "log")]
    pub color_scale: Scale,
    /// Give each heat map its own colour range (default: one range for all,
    /// so that the maps compare by eye).
    #[arg(long)]
    pub per_model_scale: bool,
    /// ONNX Runtime threads per graph run.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub threads: usize,
    /// At most this many training pairs for the heat map, evenly thinned
    /// (default: all).
    #[arg(long, value_name = "N")]
    pub max_train: Option<usize>,
    /// The variant the others are compared with.
    #[arg(long, value_name = "VARIANT", default_value = "vanilla")]
    pub baseline: String,
    /// No progress lines on stderr.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    let bundles = if args.bundle.is_empty() {
        let found = discover_bundles(Path::new("."));
        if found.is_empty() {
            return Err(ReportError::Config(
                "no bundles found at models/dubins/<name>/bundle.json or \
                 target/dubins/bundles/<name>/bundle.json (run from the repository root, \
                 run models/dubins/regenerate.sh, or pass --bundle LABEL=DIR)"
                    .into(),
            )
            .into());
        }
        found
    } else {
        args.bundle
            .iter()
            .map(|b| BundleSpec::parse(b))
            .collect::<Result<_, _>>()?
    };
    let mut config = Config::new(args.data, bundles, args.out);
    config.runs = (!args.no_runs).then_some(args.runs);
    config.bin = args.bin;
    config.min_count = args.min_count;
    config.log_color = args.color_scale == Scale::Log;
    config.shared_scale = !args.per_model_scale;
    config.threads = args.threads;
    config.max_train = args.max_train;
    config.baseline = args.baseline;

    let show = !args.quiet;
    let tty = std::io::stderr().is_terminal();
    let start = std::time::Instant::now();
    let mut progress = |m: &str| {
        if show {
            let t = start.elapsed().as_secs();
            if tty {
                eprintln!("\x1b[2m[{t:>4}s] {m}\x1b[0m");
            } else {
                eprintln!("[{t:>4}s] {m}");
            }
        }
    };
    let outcome = make_report(&config, &mut progress)?;

    for m in &outcome.models {
        let j = &m.measures.jac_train;
        let mean = |s: Option<oodtool_dubins::report::response::Stats>| {
            s.map_or("-".to_owned(), |s| sig(s.mean))
        };
        let response = m
            .measures
            .levels
            .iter()
            .filter_map(|l| Some(format!("{}: {}", short(l.du), sig(l.near?.ratio()))))
            .collect::<Vec<_>>()
            .join(", ");
        println!(
            "{}: ||J_u F||^2 near {} far {}; E^F/E^O near by |du| {{{}}}; E_z {}",
            m.label,
            mean(j.near),
            mean(j.far),
            response,
            m.ez().map_or("-".to_owned(), sig)
        );
    }
    for f in &outcome.summary.flags {
        println!("FLAG: {f}");
    }
    println!(
        "{}: the report ({} figures, report.json beside it)",
        outcome.report.display(),
        outcome.files.len().saturating_sub(2)
    );
    Ok(())
}
