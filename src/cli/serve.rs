//! `cosma serve`: runs the daemon until SIGINT or SIGTERM.

use anyhow::{Context, Result};
use cosma::api::metrics::Counters;
use cosma::config::Config;
use cosma::daemon::Daemon;
use std::path::Path;
use std::sync::Arc;

/// Where `cosma serve` without `--config` looks first.
pub const DEFAULT_CONFIG: &str = "config/default.toml";

/// The built-in configuration: `config/default.toml` of the source, equal
/// to `Config::default()` (tested in `config.rs`).
pub const BUILTIN_CONFIG: &str = include_str!("../../config/default.toml");

/// Where `cosma serve` takes its configuration from.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Configuration file (default: `config/default.toml` where the
    /// current directory has one, else the same defaults built into
    /// the binary).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
}

/// The configuration `cosma serve` runs with and where it came from: the
/// file given; without one, `config/default.toml` where the current
/// directory has one, else the built-in defaults.
pub fn load_config(config: Option<&Path>) -> Result<(Config, String)> {
    let path = match config {
        Some(p) => p,
        None if Path::new(DEFAULT_CONFIG).exists() => Path::new(DEFAULT_CONFIG),
        None => {
            let origin = "the built-in default configuration".to_string();
            return Ok((Config::from_toml_str(BUILTIN_CONFIG, &origin)?, origin));
        }
    };
    Ok((Config::load(path)?, path.display().to_string()))
}

/// `cosma serve [--config FILE]`.
pub fn run(config: Option<&Path>) -> Result<()> {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Colours only on a terminal: journald and log files get plain text.
    use std::io::IsTerminal;
    let ansi = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi).try_init();
    let (cfg, origin) = load_config(config)?;
    tracing::info!("configuration: {origin}");
    for w in &cfg.warnings {
        tracing::warn!("{origin}: {w}");
    }
    let stop = signals();
    tracing::info!(
        "watching {} for {}; store {}",
        cfg.watch.roots.iter().map(|r| r.display().to_string()).collect::<Vec<_>>().join(", "),
        cosma::config::FILE_LAYOUT,
        cfg.store.path.display()
    );
    let daemon = Daemon::start(&cfg, Arc::new(Counters::default()), |_| {}).context("serving")?;
    let _ = stop.recv();
    let summary = daemon.shutdown();
    println!(
        "cosma serve stopped: {} timesteps stored, {} failed, {} duplicates skipped, {} runs finished, {} alerts",
        summary.ingested, summary.failed, summary.duplicates, summary.runs_finished, summary.alerts
    );
    Ok(())
}

/// Fires at the first SIGINT or SIGTERM: a clean stop (finish the timesteps
/// in flight); a second signal quits at once. Signals are waited for on a
/// small runtime of their own: the daemon itself is threads.
fn signals() -> crossbeam::channel::Receiver<()> {
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
        let mut term =
            rt.block_on(async { tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok() });
        // SIGINT or SIGTERM, whichever comes first (the same both times).
        let mut signal = || {
            rt.block_on(async {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending().await } } => {}
                }
            })
        };
        signal();
        let _ = stop_tx.send(());
        signal();
        eprintln!("cosma: second signal, quitting without finishing");
        std::process::exit(130);
    });
    stop_rx
}
