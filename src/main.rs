//! The `cosma` binary: parses arguments and calls the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    // candle's CPU thread pool spins while it waits; cosma's heavy kernels
    // (the fused Chebyshev op, node maps, gemm) bring their own threads, so
    // candle's remaining small ops run best on one. Set before any candle
    // call; a user's own CANDLE_NUM_THREADS wins.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    let cli = cosma::cli::Cli::parse();
    match cosma::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cosma: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
