mod generate;
mod report;

use clap::{Parser, Subcommand};

/// The Dubins obstacle-avoidance example: a constant-speed car steered
/// around a disk at the origin, seen from above.
///
/// Exit codes: 0 success, 2 bad usage, settings or input files, 1 other
/// failures.
#[derive(Debug, Parser)]
#[command(name = "dubins", version, about, long_about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    Generate(generate::GenerateArgs),
    Report(report::ReportArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Generate(args) => generate::run(args),
        Command::Report(args) => report::run(args),
    }
}
