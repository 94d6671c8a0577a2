//! The daemon's configuration: one TOML file (`config/default.toml` is the
//! shipped, fully documented default), read in two stages.
//!
//! 1. **Tables**: [`ConfigFile`], a serde mirror of the file, one table type
//!    per section. Every table denies unknown keys (a misspelt key is an
//!    error naming the key, the file and its line and column, instead of
//!    silently falling back to a default) and fills the keys left out with
//!    the defaults `config/default.toml` documents (a test holds them equal).
//! 2. **Validation**: [`Config::validate`] runs each section's check, which
//!    tests ranges and the rules between keys and turns the table into its
//!    typed settings ([`Completion`], [`Finished`], [`Duration`]s, a
//!    [`SocketAddr`]). All problems are collected and reported together,
//!    one per line, each naming its key by its full dotted path
//!    (`remesh.level: 7 is out of range (1 to 5)`).
//!
//! # Sections
//!
//! One file per section, each with its table, its validated type and its
//! check, in file order: `watch.rs` (`[watch]`), `runs.rs`, `model.rs`,
//! `remesh.rs`, `analysis.rs`, `store.rs`, `http.rs`, `webhooks.rs`
//! (`[[webhooks]]`), `pipeline.rs`, `parts.rs`, `cluster.rs` (`[cluster]`,
//! absent by default). Beside them: `error.rs`
//! (the errors, and locating a shape error in the text), `check.rs` (where
//! the checks record problems) and `paths.rs` (comparing roots and store).
//!
//! Where solver output lies under a root is not configured: the layouts are
//! fixed and known by [`crate::source`]. The old `watch.layout` key is an
//! error saying so.
//!
//! Paths in the file are relative to the current directory of the process
//! (where `cosma` is started), not to the file. Validation does not require
//! anything to exist: a missing model file is a warning
//! ([`Config::warnings`]), and the directories may well appear later. It
//! does look at what exists when it compares the roots and the store: they
//! are compared after resolving `..` lexically and, where they (or their
//! ancestors) exist, symbolic links, so a root nested in another through
//! `..` or a link is found.
//!
//! [`Duration`]: std::time::Duration
//! [`SocketAddr`]: std::net::SocketAddr

mod analysis;
mod check;
mod cluster;
mod error;
mod http;
mod model;
mod parts;
mod paths;
mod pipeline;
mod remesh;
mod runs;
mod store;
mod watch;
mod webhooks;

pub use analysis::{Analysis, AnalysisTable, Classifier};
pub use check::MAX_THREADS;
pub use cluster::{Cluster, ClusterTable, MAX_PREFIX_LEN};
pub use error::{ConfigError, Problem};
pub use http::{Http, HttpTable, Limits, HEADER_TIMEOUT, IDLE_TIMEOUT, MAX_CONNECTIONS, TOKEN_ENV, WRITE_TIMEOUT};
pub use model::{Model, ModelTable};
pub use parts::{PartGroupTable, PartsTable};
pub use pipeline::{Pipeline, PipelineTable};
pub use remesh::{check_remesh, Remesh, RemeshNames, RemeshTable};
pub use runs::{Finished, FinishedRule, Runs, RunsTable};
pub use store::{Store, StoreTable};
pub use watch::{Complete, Completion, Watch, WatchTable, FILE_LAYOUT};
pub use webhooks::{Webhook, WebhookTable};

use check::Check;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The whole file as written, one table per section; only
/// [`Config::validate`] gives it meaning.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[allow(missing_docs)] // each table is documented on its type
pub struct ConfigFile {
    pub watch: WatchTable,
    pub runs: RunsTable,
    pub model: ModelTable,
    pub remesh: RemeshTable,
    pub analysis: AnalysisTable,
    pub store: StoreTable,
    pub http: HttpTable,
    pub pipeline: PipelineTable,
    pub parts: PartsTable,
    // Absent is a single machine: written back only when present.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cluster: Option<ClusterTable>,
    // Last: TOML writes arrays of tables after the plain tables.
    pub webhooks: Vec<WebhookTable>,
}

/// The validated configuration, as the daemon and the commands read it.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// What is watched and when a file is ready.
    pub watch: Watch,
    /// When a run is finished.
    pub runs: Runs,
    /// The network that encodes every timestep, and its threads.
    pub model: Model,
    /// How each component is remeshed into its template.
    pub remesh: Remesh,
    /// Branches and alerts.
    pub analysis: Analysis,
    /// Where results are kept.
    pub store: Store,
    /// Where the HTTP API listens, and its token.
    pub http: Http,
    /// Where alerts are posted.
    pub webhooks: Vec<Webhook>,
    /// Queue depth between the stages, and parser threads.
    pub pipeline: Pipeline,
    /// Which shell parts of a d3plot model become components (the
    /// selection's `min_triangles` is `remesh.base_faces`).
    pub parts: crate::source::parts::PartSelection,
    /// The NATS JetStream servers shared with other nodes; `None` (no
    /// `[cluster]` section) runs on this machine alone.
    pub cluster: Option<Cluster>,
    /// Things that are allowed but probably not meant (a missing model file,
    /// a non-loopback address, a setting without effect).
    pub warnings: Vec<String>,
}

impl Default for Config {
    /// The defaults, equal to loading `config/default.toml` (tested).
    fn default() -> Self {
        // The built-in defaults are valid (tested); should that ever break,
        // the error is the programmer's, so the message names it.
        Self::validate(ConfigFile::default()).expect("the built-in configuration defaults are valid")
    }
}

impl Config {
    /// Reads and validates a configuration file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text =
            std::fs::read_to_string(path).map_err(|cause| ConfigError::Io { path: path.to_path_buf(), cause })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates TOML text; `origin` (usually the file name)
    /// starts every error message.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let file = error::parse_file(text, origin)?;
        match Self::validate(file) {
            Err(ConfigError::Invalid { problems, .. }) => {
                Err(ConfigError::Invalid { origin: origin.to_string(), problems })
            }
            other => other,
        }
    }

    /// Checks every section, in file order, and gives the typed
    /// configuration; every problem is reported (origin "configuration";
    /// [`Config::from_toml_str`] names the file instead).
    pub fn validate(file: ConfigFile) -> Result<Self, ConfigError> {
        let mut c = Check::default();
        let cwd = std::env::current_dir().unwrap_or_default();
        let (watch, roots) = file.watch.check(&mut c, &cwd);
        let runs = file.runs.check(&mut c, &watch);
        let model = file.model.check(&mut c);
        let remesh = file.remesh.check(&mut c);
        let analysis = file.analysis.check(&mut c);
        let store = file.store.check(&mut c, &file.watch.roots, &roots, &cwd);
        let http = file.http.check(&mut c);
        let webhooks = webhooks::check(&file.webhooks, &mut c);
        let pipeline = file.pipeline.check(&mut c);
        let parts = file.parts.check(&mut c, remesh.base_faces);
        let cluster = file.cluster.as_ref().map(|t| t.check(&mut c));
        let (Some(http), true) = (http, c.problems.is_empty()) else {
            return Err(ConfigError::Invalid { origin: "configuration".into(), problems: c.problems });
        };
        Ok(Config {
            watch,
            runs,
            model,
            remesh,
            analysis,
            store,
            http,
            webhooks,
            pipeline,
            parts,
            cluster,
            warnings: c.warnings,
        })
    }

    /// The effective configuration in the file's shape: every key, with the
    /// defaults filled in (settings of the unused completion or finish rule
    /// keep their defaults). Validating it gives `self` back.
    pub fn to_raw(&self) -> ConfigFile {
        ConfigFile {
            watch: self.watch.to_table(),
            runs: self.runs.to_table(),
            model: self.model.to_table(),
            remesh: self.remesh.to_table(),
            analysis: self.analysis.to_table(),
            store: self.store.to_table(),
            http: self.http.to_table(),
            pipeline: self.pipeline.to_table(),
            parts: parts::to_table(&self.parts),
            cluster: self.cluster.as_ref().map(Cluster::to_table),
            webhooks: self.webhooks.iter().map(Webhook::to_table).collect(),
        }
    }

    /// The effective configuration as TOML (see [`Config::to_raw`]); it
    /// includes `http.token` if the file had one.
    pub fn to_toml(&self) -> String {
        // Serialising plain strings, numbers and tables cannot fail; the
        // fallback keeps this infallible without a panic.
        toml::to_string_pretty(&self.to_raw()).unwrap_or_else(|e| format!("# cannot serialise: {e}\n"))
    }
}

/// What the sections' tests share: parse a text and look at its problems.
#[cfg(test)]
pub(crate) mod testing {
    use super::{Config, ConfigError};

    pub(crate) fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::from_toml_str(text, "test.toml")
    }

    pub(crate) fn problems(text: &str) -> Vec<String> {
        match parse(text) {
            Err(ConfigError::Invalid { problems, .. }) => problems.iter().map(|p| p.to_string()).collect(),
            other => panic!("expected validation errors, got {other:?}"),
        }
    }

    pub(crate) fn one_problem(text: &str) -> String {
        let p = problems(text);
        assert_eq!(p.len(), 1, "{p:?}");
        p.into_iter().next().unwrap()
    }

    pub(crate) fn parse_error(text: &str) -> String {
        match parse(text) {
            Err(e @ ConfigError::Parse { .. }) => e.to_string(),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::testing::{parse, parse_error, problems};
    use super::*;
    use std::path::PathBuf;
    use std::time::Duration;

    #[test]
    fn empty_file_is_the_default() {
        assert_eq!(parse("").unwrap(), Config::default());
    }

    #[test]
    fn shipped_default_file_equals_default() {
        let text = include_str!("../../config/default.toml");
        let file: ConfigFile = toml::from_str(text).unwrap();
        assert_eq!(file, ConfigFile::default(), "config/default.toml and ConfigFile::default() differ");
        assert_eq!(parse(text).unwrap(), Config::default());
    }

    #[test]
    fn defaults_have_the_documented_values() {
        let c = Config::default();
        assert_eq!(c.watch.roots, [PathBuf::from("./runs")]);
        assert_eq!(c.watch.complete, Completion::Rename);
        assert!(c.watch.scan_on_start);
        assert_eq!(c.watch.debounce, Duration::from_millis(20));
        assert_eq!(c.runs.finished, Finished::Marker("DONE".into()));
        assert_eq!((c.model.threads, c.model.batch), (2, 16));
        assert_eq!((c.remesh.level, c.remesh.base_faces), (4, 100));
        assert_eq!((c.remesh.crease_angle_deg, c.remesh.variant_tolerance), (80.0, 0.01));
        assert_eq!((c.analysis.window, c.analysis.min_runs), (0.25, 4));
        assert_eq!((c.analysis.min_separation, c.analysis.alert_distance), (6.0, 3.0));
        assert_eq!(c.store.path, PathBuf::from("./cosma-store"));
        assert_eq!(c.http.address, "127.0.0.1:8080".parse().unwrap());
        assert_eq!(c.http.token, None);
        assert!(c.webhooks.is_empty());
        assert_eq!((c.pipeline.queue_depth, c.pipeline.workers), (64, 2));
    }

    #[test]
    fn unknown_top_level_key_is_named_with_its_line() {
        let e = parse_error("colour = \"red\"\n");
        assert!(e.starts_with("test.toml:1:1: unknown field `colour`"), "{e}");
        assert!(e.contains("1 | colour = \"red\"\n  | ^^^^^^"), "{e}");
    }

    #[test]
    fn unknown_nested_key_is_named() {
        let e = parse_error("[remesh]\nlevel = 3\nlevle = 4\n");
        assert!(e.starts_with("test.toml:3:1: unknown field `levle`, expected one of `level`"), "{e}");
        let e = parse_error("[[webhooks]]\nurl = \"http://a\"\nretry = 2\n");
        assert!(e.contains("unknown field `retry`"), "{e}");
        let e = parse_error("[metrics]\nport = 1\n");
        assert!(e.contains("unknown field `metrics`"), "{e}");
    }

    #[test]
    fn wrong_type_and_unknown_choice_are_parse_errors() {
        let e = parse_error("[remesh]\nlevel = \"four\"\n");
        assert!(e.starts_with("test.toml:2:9:"), "{e}");
        let e = parse_error("[watch]\ncomplete = \"poll\"\n");
        assert!(e.contains("unknown variant `poll`") && e.contains("`rename`"), "{e}");
        let e = parse_error("[model]\nthreads = -1\n");
        assert!(e.starts_with("test.toml:2:11:"), "{e}");
        let e = parse_error("[[webhooks]]\ntimeout_ms = 10\n");
        assert!(e.contains("missing field `url`"), "{e}");
    }

    #[test]
    fn integers_are_accepted_for_real_keys() {
        let c = parse("[remesh]\ncrease_angle_deg = 90\n[analysis]\nmin_separation = 4\n").unwrap();
        assert_eq!((c.remesh.crease_angle_deg, c.analysis.min_separation), (90.0, 4.0));
    }

    #[test]
    fn model_and_pipeline_minimums() {
        let p = problems("[model]\nthreads = 0\nbatch = 0\npath = \"\"\n[pipeline]\nqueue_depth = 0\nworkers = 0\n");
        assert_eq!(
            p,
            [
                "model.path: must not be empty",
                "model.threads: 0 must be at least 1",
                "model.batch: 0 must be at least 1",
                "pipeline.queue_depth: 0 must be at least 1",
                "pipeline.workers: 0 must be at least 1",
            ]
        );
    }

    #[test]
    fn thread_counts_are_bounded() {
        let p = problems("[model]\nthreads = 5000\n[pipeline]\nworkers = 257\n");
        assert_eq!(
            p,
            [
                "model.threads: 5000 is more than 256, the most threads cosma starts for one key",
                "pipeline.workers: 257 is more than 256, the most threads cosma starts for one key",
            ]
        );
        assert!(parse(&format!("[model]\nthreads = {MAX_THREADS}\n[pipeline]\nworkers = {MAX_THREADS}\n")).is_ok());
    }

    #[test]
    fn several_errors_are_reported_together() {
        let text = "[remesh]\nlevel = 7\n[analysis]\nwindow = 0\n[[webhooks]]\nurl = \"ftp://x\"\n";
        let e = parse(text).unwrap_err().to_string();
        assert_eq!(
            e,
            "test.toml: invalid configuration (3 errors):\n\
             \x20 remesh.level: 7 is out of range (1 to 5)\n\
             \x20 analysis.window: 0 must be in (0, 1]\n\
             \x20 webhooks[0].url: \"ftp://x\" must start with http:// or https://"
        );
    }

    #[test]
    fn validate_alone_names_no_file() {
        let mut file = ConfigFile::default();
        file.pipeline.workers = 0;
        let e = Config::validate(file).unwrap_err().to_string();
        assert_eq!(e, "configuration: invalid configuration (1 error):\n  pipeline.workers: 0 must be at least 1");
    }

    #[test]
    fn load_names_the_file() {
        let e = Config::load("no/such/cosma.toml").unwrap_err().to_string();
        assert!(e.starts_with("no/such/cosma.toml: "), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.toml");
        std::fs::write(&path, "[remesh]\nlevel = 9\n").unwrap();
        let e = Config::load(&path).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: invalid configuration", path.display())), "{e}");
    }

    #[test]
    fn to_toml_round_trips() {
        let text = "[watch]\nroots = [\"/a\", \"b\"]\ncomplete = \"settle\"\nsettle_ms = 900\n\
                    [runs]\nfinished = \"timeout\"\ntimeout_s = 60\n[http]\ntoken = \"t\"\n\
                    [[webhooks]]\nurl = \"https://h\"\nretries = 1\n";
        let c = parse(text).unwrap();
        let back = parse(&c.to_toml()).unwrap();
        assert_eq!(back, c, "{}", c.to_toml());
        let d = Config::default();
        assert_eq!(parse(&d.to_toml()).unwrap(), d);
    }
}
