//! The `aod` command line: sets up logging, parses arguments and hands over to `aod::cli`.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = aod::cli::Cli::parse();
    aod::cli::init_tracing(cli.verbose);
    // `aod run` and `aod stage` block SIGTERM/SIGINT for their signal thread, and the
    // processes they start (stages, recorder, bridge) inherit the mask: cleared here, before
    // any thread exists, so that each takes the signals itself.
    if let Err(e) = aod_pipeline::stop::unblock_termination_signals() {
        eprintln!("aod: error: {e}");
        return std::process::ExitCode::from(1);
    }
    match aod::cli::dispatch(cli.command) {
        Ok(code) => std::process::ExitCode::from(code),
        Err(e) => {
            eprintln!("aod: error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}
