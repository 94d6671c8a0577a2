//! The `cosma` binary: parses arguments and calls the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = cosma::cli::Cli::parse();
    match cosma::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cosma: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
