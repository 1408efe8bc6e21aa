//! The `oodtool` command line: one module per subcommand, each a thin layer
//! over one library call.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let mut source = e.chain().nth(1);
            while let Some(cause) = source {
                eprintln!("  caused by: {cause}");
                source = cause.source();
            }
            let code = e
                .downcast_ref::<oodtool::Error>()
                .map_or(1, oodtool::Error::exit_code);
            ExitCode::from(code)
        }
    }
}
