//! The `aod` command line: sets up logging, parses arguments and hands over to `aod::cli`.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = aod::cli::Cli::parse();
    aod::cli::init_tracing(cli.verbose);
    match aod::cli::dispatch(cli.command) {
        Ok(code) => std::process::ExitCode::from(code),
        Err(e) => {
            eprintln!("aod: error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}
