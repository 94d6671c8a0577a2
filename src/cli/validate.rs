//! `cosma validate CONFIG [--json]`: checks a daemon configuration file and
//! says what the daemon would do with it, without starting anything.

use anyhow::Result;
use cosma::config::{Completion, Config, Finished, TOKEN_ENV};
use cosma::model::train::ModelSource;
use std::path::{Path, PathBuf};

/// The configuration file `cosma validate` checks.
#[derive(Debug, clap::Args)]
pub struct ValidateArgs {
    /// Configuration file (TOML).
    pub config: PathBuf,
    /// Print the effective configuration (defaults filled in) as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Checks `args.config` ([`check`]).
pub fn run(args: &ValidateArgs) -> Result<()> {
    check(&args.config, args.json)
}

/// Loads and validates `path`; prints `PATH: ok`, the warnings and a summary
/// (or, with `json`, the effective configuration as JSON, warnings on
/// stderr). An invalid file is an error listing every problem.
pub fn check(path: &Path, json: bool) -> Result<()> {
    let config = Config::load(path)?;
    if json {
        let mut raw = config.to_raw();
        // The JSON is for looking at and for scripts, which may log it:
        // a secret does not belong there.
        if raw.http.token.is_some() {
            raw.http.token = Some("<redacted>".into());
        }
        for w in &config.warnings {
            eprintln!("warning: {w}");
        }
        println!("{}", serde_json::to_string_pretty(&raw)?);
        return Ok(());
    }
    println!("{}: ok", path.display());
    for w in &config.warnings {
        println!("warning: {w}");
    }
    println!("{}", summary(&config));
    Ok(())
}

/// One paragraph: what is watched, when files and runs are done, the model,
/// the store, the address and the webhooks.
fn summary(c: &Config) -> String {
    let roots: Vec<String> = c.watch.roots.iter().map(|r| r.display().to_string()).collect();
    let complete = match c.watch.complete {
        Completion::Rename => "complete once renamed into place, temporary names skipped".to_string(),
        Completion::Settle { settle } => {
            format!("complete once unchanged for {} ms", settle.as_millis())
        }
    };
    let mut scan =
        if c.watch.scan_on_start { "existing files are processed at start-up" } else { "only new files count" }
            .to_string();
    if let Some(every) = c.watch.rescan {
        scan.push_str(&format!(", and the roots are scanned again every {} s", every.as_secs()));
    }
    let finished = match &c.runs.finished {
        Finished::Marker(m) => format!("a run is finished when <root>/<run>/{m} appears"),
        Finished::Timeout(t) => format!("a run is finished after {} s without a new step", t.as_secs()),
    };
    let token = if std::env::var(TOKEN_ENV).is_ok_and(|t| !t.is_empty()) {
        format!("token from {TOKEN_ENV}")
    } else if c.http.token.is_some() {
        "token from the file".to_string()
    } else {
        "no token".to_string()
    };
    // Which model serves, not only the path: outside the checkout the
    // default path is the copy built into the binary.
    let model = match c.model.source() {
        ModelSource::Builtin(name) => format!("the model built into cosma ({name}; no such file here)"),
        ModelSource::File(p) if !p.exists() => format!("{} (missing: cosma serve refuses to start)", p.display()),
        ModelSource::File(p) => p.display().to_string(),
    };
    let hooks = match c.webhooks.len() {
        0 => "no webhooks".to_string(),
        1 => "1 webhook".to_string(),
        n => format!("{n} webhooks"),
    };
    format!(
        "Watches {} for {} ({complete}; {scan}); {finished}. Encodes with {} ({} threads, batches of {}, {} \
         parser{}), remeshing at level {} with {} base faces. Keeps results in {}. Serves HTTP on {} ({token}; at \
         most {} connections, heads within {} s, idle connections closed after {} s, clients that stop reading \
         after {} s); {hooks}.",
        roots.join(", "),
        cosma::config::FILE_LAYOUT,
        model,
        c.model.threads,
        c.model.batch,
        c.pipeline.workers,
        if c.pipeline.workers == 1 { "" } else { "s" },
        c.remesh.level,
        c.remesh.base_faces,
        c.store.path.display(),
        c.http.address,
        c.http.limits.max_connections,
        c.http.limits.header_timeout.as_secs(),
        c.http.limits.idle_timeout.as_secs(),
        c.http.limits.write_timeout.as_secs(),
    )
}
