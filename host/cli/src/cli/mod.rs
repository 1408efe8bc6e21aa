mod calibrate;
mod encode;
mod eval;
mod figure;
mod filter;
mod fit;
mod inspect;
mod monitor;
mod monitor_figure;
mod perturb;
mod plugins;
mod progress;
mod score;
mod sensitivity;
mod split;
mod synth;

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use oodtool::{DiscoveryOptions, Registry};

/// Tells a planner when its learned world model is asked about a transition
/// it has no support for.
///
/// Typical session: `oodtool split` a data set by episode, `oodtool fit` a
/// surrogate on the training part, `oodtool calibrate` its threshold on the
/// calibration part, then `oodtool score` or `oodtool eval` new transitions, and `oodtool filter`
/// to replay logged episodes through the safety filter.
///
/// Exit codes: 0 success; 1 internal failure; 2 bad usage or bad input
/// (every refusal of an input); 3 a check flag's verdict on valid input
/// (`sensitivity --check-jvp` found a disagreement); 130 interrupted
/// (SIGINT or SIGTERM; the run's temporary files are removed).
#[derive(Debug, Parser)]
#[command(name = "oodtool", version, about, long_about)]
pub struct Cli {
    #[command(flatten)]
    pub plugins: PluginArgs,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Args)]
pub struct PluginArgs {
    /// Look for plugins in this folder first (repeatable). Then come
    /// OODTOOL_PLUGIN_PATH, the per-user data folder, and the folder of the
    /// executable.
    #[arg(long, global = true, value_name = "DIR")]
    pub plugin_dir: Vec<PathBuf>,
    /// Load plugins even when the file or its folder is world-writable
    /// (anyone could have replaced the code that runs inside your planner).
    #[arg(long, global = true)]
    pub allow_world_writable: bool,
}

/// The verdict of an explicit check flag on valid input: exit code 3.
#[derive(Debug)]
pub struct CheckFailed(pub String);

impl std::fmt::Display for CheckFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for CheckFailed {}

/// Exit code of a check that found a problem.
pub const CHECK_FAILED: u8 = 3;

impl PluginArgs {
    pub fn registry(&self) -> Registry {
        Registry::discover(&DiscoveryOptions {
            plugin_dirs: self.plugin_dir.clone(),
            allow_world_writable: self.allow_world_writable,
            ..DiscoveryOptions::default()
        })
    }
}

/// `--model`: read observation files and encode them on the fly.
#[derive(Debug, Args)]
pub struct ModelArg {
    /// A world-model bundle: the data files are then observations (as for
    /// `oodtool encode`), encoded on the fly. A detector fitted this way
    /// records the bundle's sha256 and refuses data from another bundle.
    #[arg(long, value_name = "DIR")]
    pub model: Option<PathBuf>,
}

impl ModelArg {
    pub fn loader(&self) -> oodtool::Result<oodtool::source::Loader> {
        oodtool::source::Loader::with_model(self.model.as_deref())
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    Plugins(plugins::PluginsArgs),
    Fit(fit::FitArgs),
    Calibrate(calibrate::CalibrateArgs),
    Score(score::ScoreArgs),
    Eval(eval::EvalArgs),
    Filter(filter::FilterArgs),
    Split(split::SplitArgs),
    Inspect(inspect::InspectArgs),
    Encode(encode::EncodeArgs),
    Sensitivity(sensitivity::SensitivityArgs),
    Perturb(perturb::PerturbArgs),
    Synth(synth::SynthArgs),
    Monitor(monitor::MonitorArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Plugins(a) => plugins::run(a, &cli.plugins),
        Command::Fit(a) => fit::run(a, &cli.plugins),
        Command::Calibrate(a) => calibrate::run(a, &cli.plugins),
        Command::Score(a) => score::run(a, &cli.plugins),
        Command::Eval(a) => eval::run(a, &cli.plugins),
        Command::Filter(a) => filter::run(a, &cli.plugins),
        Command::Split(a) => split::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Encode(a) => encode::run(a),
        Command::Sensitivity(a) => sensitivity::run(a, &cli.plugins),
        Command::Perturb(a) => perturb::run(a, &cli.plugins),
        Command::Synth(a) => synth::run(a),
        Command::Monitor(a) => monitor::run(a, &cli.plugins),
    }
}

/// Prints a value as pretty JSON on stdout.
pub fn print_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}
