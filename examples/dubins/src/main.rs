//! `dubins`: the command line of the Dubins example, one module per
//! subcommand.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            let user = e
                .downcast_ref::<oodtool_dubins::Error>()
                .is_some_and(oodtool_dubins::Error::is_user_error)
                || e.downcast_ref::<oodtool_dubins::report::ReportError>()
                    .is_some_and(oodtool_dubins::report::ReportError::is_user_error);
            ExitCode::from(if user { 2 } else { 1 })
        }
    }
}
