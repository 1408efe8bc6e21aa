//! The `oodtool` command line: one module per subcommand, each a thin layer
//! over one library call.

mod cli;
mod flags;

use std::process::ExitCode;

use clap::Parser;

/// The exit code of a run ended by SIGINT or SIGTERM (128 + SIGINT).
const INTERRUPTED: i32 = 130;

/// Signals are the binary's business, not the library's: an interrupted run
/// removes the temporary files and staging folders it was writing (its
/// outputs are renamed into place whole, so none is half-written), and a
/// closed pipe ends the process as it ends `cat`, not with a panic.
fn install_signal_handling() {
    // SAFETY: setting a signal's disposition to the default before any
    // thread is started.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let _ = ctrlc::set_handler(|| {
        oodtool::remove_live_temporaries();
        eprintln!("interrupted");
        std::process::exit(INTERRUPTED);
    });
}

fn main() -> ExitCode {
    install_signal_handling();
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The library names fields; the command line names flags.
            eprintln!("error: {}", flags::cli_wording(&e.to_string()));
            let mut source = e.chain().nth(1);
            while let Some(cause) = source {
                eprintln!("  caused by: {}", flags::cli_wording(&cause.to_string()));
                source = cause.source();
            }
            let code = if e.downcast_ref::<cli::CheckFailed>().is_some() {
                cli::CHECK_FAILED
            } else {
                e.downcast_ref::<oodtool::Error>()
                    .map_or(1, oodtool::Error::exit_code)
            };
            ExitCode::from(code)
        }
    }
}
