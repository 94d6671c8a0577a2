//! The daemon's configuration: one TOML file (`config/default.toml` is the
//! shipped, fully documented default), read in two stages.
//!
//! 1. [`raw`]: a serde mirror of the file. Every table denies unknown keys
//!    (a misspelt key is an error naming the key, the file and its line and
//!    column, instead of silently falling back to a default) and fills the
//!    keys left out with typed defaults.
//! 2. [`Config::validate`]: checks ranges and the rules between keys, and
//!    turns the raw tree into typed settings ([`Completion`], [`Finished`],
//!    [`Layout`], [`Duration`]s, a [`SocketAddr`]). All problems are
//!    collected and reported together, one per line, each naming its key by
//!    its full dotted path (`remesh.level: 7 is out of range (1 to 5)`).
//!
//! Paths in the file are relative to the current directory of the process
//! (where `cosma` is started), not to the file. Validation does not require
//! anything to exist: a missing model file is a warning
//! ([`Config::warnings`]), and the directories may well appear later. It
//! does look at what exists when it compares the roots and the store: they
//! are compared after resolving `..` lexically and, where they (or their
//! ancestors) exist, symbolic links, so a root nested in another through
//! `..` or a link is found.

use std::fmt;
use std::net::SocketAddr;
use std::path::{Component, Path, PathBuf};
use std::time::Duration;

/// The environment variable the HTTP bearer token may come from instead of
/// `http.token` (it wins over the file, so a secret need not be written there).
pub const TOKEN_ENV: &str = "COSMA_TOKEN";

/// The mesh file extensions the layout may name: those [`crate::source::files`]
/// recognises as timesteps.
pub const MESH_EXTENSIONS: [&str; 3] = ["obj", "ply", "vtk"];

/// Why a configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    // `cause`, not `source`: the message already includes it, and a source
    // would be printed a second time by error chains (`{:#}`).
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the file system said.
        cause: std::io::Error,
    },
    /// The text is not TOML, or does not have the configuration's shape
    /// (unknown key, wrong type, unknown choice).
    #[error("{}", parse_message(origin, *line, *column, message, excerpt))]
    Parse {
        /// The file (or other origin) of the text.
        origin: String,
        /// 1-based line of the offending text (0 if unknown).
        line: usize,
        /// 1-based column, in characters (0 if unknown).
        column: usize,
        /// What is wrong, as the TOML reader says it (names the key).
        message: String,
        /// The offending source line with a caret under the span (empty if
        /// unknown).
        excerpt: String,
    },
    /// The values are out of range or contradict each other.
    #[error("{origin}: invalid configuration ({} {}):\n{}", problems.len(), plural(problems.len(), "error"), lines(problems))]
    Invalid {
        /// The file (or other origin) of the configuration.
        origin: String,
        /// Every problem found, in file order.
        problems: Vec<Problem>,
    },
}

/// One invalid value: its key's full dotted path and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Dotted path of the key, e.g. `remesh.level`, `webhooks[1].url`.
    pub key: String,
    /// What is wrong, starting with the value where that helps.
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

fn parse_message(origin: &str, line: usize, column: usize, message: &str, excerpt: &str) -> String {
    let mut s = if line > 0 { format!("{origin}:{line}:{column}: {message}") } else { format!("{origin}: {message}") };
    if !excerpt.is_empty() {
        s.push('\n');
        s.push_str(excerpt);
    }
    s
}

fn plural(n: usize, word: &str) -> String {
    if n == 1 {
        word.to_string()
    } else {
        format!("{word}s")
    }
}

fn lines(problems: &[Problem]) -> String {
    problems.iter().map(|p| format!("  {p}")).collect::<Vec<_>>().join("\n")
}

/// The file as written: serde types with the defaults of
/// `config/default.toml`. Only [`Config::validate`] gives them meaning.
pub mod raw {
    use serde::{Deserialize, Serialize};

    /// The whole file.
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    #[allow(missing_docs)] // each table is documented on its type
    pub struct Config {
        pub watch: Watch,
        pub runs: Runs,
        pub model: Model,
        pub remesh: Remesh,
        pub analysis: Analysis,
        pub store: Store,
        pub http: Http,
        pub pipeline: Pipeline,
        pub parts: Parts,
        // Last: TOML writes arrays of tables after the plain tables.
        pub webhooks: Vec<Webhook>,
    }

    /// How a timestep file counts as completely written.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
    #[serde(rename_all = "lowercase")]
    pub enum Complete {
        /// Written to a temporary name and renamed into place.
        Rename,
        /// Unchanged size and modification time for `settle_ms`.
        Settle,
    }

    /// How a run counts as finished.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
    #[serde(rename_all = "lowercase")]
    pub enum Finished {
        /// A marker file appears in the run's directory.
        Marker,
        /// No new step for `timeout_s`.
        Timeout,
    }

    /// `[watch]`: what is watched and when a file is ready.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Watch {
        /// Directories watched.
        pub roots: Vec<String>,
        /// Where timesteps lie under a root.
        pub layout: String,
        /// How a file counts as complete.
        pub complete: Complete,
        /// Settling time with `complete = "settle"`, milliseconds.
        pub settle_ms: u64,
        /// Scan the roots at start-up.
        pub scan_on_start: bool,
        /// Scan the roots again every this many seconds (0: never).
        pub rescan_s: u64,
        /// Events of one file closer than this are merged, milliseconds.
        pub debounce_ms: u64,
    }

    impl Default for Watch {
        fn default() -> Self {
            Self {
                roots: vec!["./runs".into()],
                layout: "<root>/<run>/<component>/<step>.{obj,ply,vtk}".into(),
                complete: Complete::Rename,
                settle_ms: 2000,
                scan_on_start: true,
                rescan_s: 0,
                debounce_ms: 20,
            }
        }
    }

    /// `[runs]`: when a run is finished.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Runs {
        /// The rule.
        pub finished: Finished,
        /// Marker file name in `<root>/<run>/`, with `finished = "marker"`.
        pub marker: String,
        /// Seconds without a new step, with `finished = "timeout"`.
        pub timeout_s: u64,
    }

    impl Default for Runs {
        fn default() -> Self {
            Self { finished: Finished::Marker, marker: "DONE".into(), timeout_s: 600 }
        }
    }

    /// `[model]`: the encoder.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Model {
        /// Model file (safetensors).
        pub path: String,
        /// Threads of the encoder.
        pub threads: usize,
        /// Timesteps per encode batch.
        pub batch: usize,
    }

    impl Default for Model {
        fn default() -> Self {
            Self { path: "models/crash-r4.safetensors".into(), threads: 2, batch: 16 }
        }
    }

    /// `[remesh]`: the once-per-component remeshing.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Remesh {
        /// Refinement level.
        pub level: u32,
        /// Base faces (patches) asked for.
        pub base_faces: usize,
        /// Crease angle, degrees.
        pub crease_angle_deg: f64,
        /// Relative distance (of the bounding-box diagonal) for mapping a
        /// run with other connectivity onto the stored template.
        pub variant_tolerance: f64,
    }

    impl Default for Remesh {
        fn default() -> Self {
            Self { level: 4, base_faces: 100, crease_angle_deg: 80.0, variant_tolerance: 0.01 }
        }
    }

    /// `[analysis]`: branches and alerts.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Analysis {
        /// Late-window fraction of each run's steps.
        pub window: f64,
        /// Finished runs before branches are computed.
        pub min_runs: usize,
        /// Smallest branch separation, in within-branch standard deviations.
        pub min_separation: f64,
        /// Alert distance, in branch radii.
        pub alert_distance: f64,
    }

    impl Default for Analysis {
        fn default() -> Self {
            Self { window: 0.25, min_runs: 4, min_separation: 6.0, alert_distance: 3.0 }
        }
    }

    /// `[store]`: where results are kept.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Store {
        /// Store directory.
        pub path: String,
    }

    impl Default for Store {
        fn default() -> Self {
            Self { path: "./cosma-store".into() }
        }
    }

    /// `[http]`: the HTTP API.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Http {
        /// Listen address, `IP:PORT`.
        pub address: String,
        /// Bearer token; none: no authentication.
        #[serde(skip_serializing_if = "Option::is_none")]
        pub token: Option<String>,
    }

    impl Default for Http {
        fn default() -> Self {
            Self { address: "127.0.0.1:8080".into(), token: None }
        }
    }

    /// One `[[webhooks]]` entry.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Webhook {
        /// Where events are posted (no default: required).
        pub url: String,
        /// Per-attempt timeout, milliseconds.
        #[serde(default = "default_webhook_timeout_ms")]
        pub timeout_ms: u64,
        /// Further attempts after a failed one.
        #[serde(default = "default_webhook_retries")]
        pub retries: u32,
    }

    fn default_webhook_timeout_ms() -> u64 {
        5000
    }

    fn default_webhook_retries() -> u32 {
        5
    }

    impl Webhook {
        /// A webhook to `url` with the default timeout and retries.
        pub fn new(url: impl Into<String>) -> Self {
            Self { url: url.into(), timeout_ms: default_webhook_timeout_ms(), retries: default_webhook_retries() }
        }
    }

    /// `[pipeline]`: the stages between watching and analysis.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Pipeline {
        /// Capacity of the bounded channels between stages.
        pub queue_depth: usize,
        /// Threads that parse timestep files.
        pub workers: usize,
    }

    impl Default for Pipeline {
        fn default() -> Self {
            Self { queue_depth: 64, workers: 2 }
        }
    }

    /// `[parts]`: which shell parts of a d3plot model become components.
    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    pub struct Parts {
        /// Only these part ids (empty: every shell part).
        pub include: Vec<i64>,
        /// Never these part ids.
        pub exclude: Vec<i64>,
        /// Parts analysed together as one component.
        pub groups: Vec<PartGroup>,
    }

    /// One `[[parts.groups]]` entry.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct PartGroup {
        /// The component's name.
        pub name: String,
        /// The part ids it joins.
        pub ids: Vec<i64>,
    }
}

/// A placeholder of the layout pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placeholder {
    /// `<run>`: a directory per simulation run.
    Run,
    /// `<component>`: a directory per component (part) of the model.
    Component,
    /// `<step>`: the timestep file; its number is the last digits of the stem.
    Step,
}

impl Placeholder {
    fn parse(name: &str) -> Option<Self> {
        match name {
            "run" => Some(Self::Run),
            "component" => Some(Self::Component),
            "step" => Some(Self::Step),
            _ => None,
        }
    }

    /// As written in the pattern: `<run>`, `<component>`, `<step>`.
    pub fn tag(self) -> &'static str {
        match self {
            Self::Run => "<run>",
            Self::Component => "<component>",
            Self::Step => "<step>",
        }
    }
}

/// The parsed `watch.layout` pattern. Only the shape
/// `<root>/<run>/<component>/<step>.<ext>` (or `.{ext,ext,..}`) is supported,
/// which is what [`crate::source::files::scan`] reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// The pattern as written.
    pub pattern: String,
    /// The placeholders below `<root>`, in path order.
    pub placeholders: [Placeholder; 3],
    /// Timestep file extensions, lower case, in the pattern's order.
    pub extensions: Vec<String>,
}

impl Layout {
    /// Parses a pattern; the error says what is wrong (without the key).
    pub fn parse(pattern: &str) -> Result<Self, String> {
        const SHAPE: &str = "the supported shape is <root>/<run>/<component>/<step>.{obj,ply,vtk}";
        // Name every missing or unknown placeholder first: that is the
        // likely mistake, and it reads better than a shape complaint.
        let mut found = Vec::new();
        let mut problems = Vec::new();
        let mut rest = pattern;
        while let Some(open) = rest.find('<') {
            let Some(len) = rest[open..].find('>') else {
                problems.push(format!("unclosed '<' in {pattern:?}"));
                break;
            };
            let name = &rest[open + 1..open + len];
            if name != "root" {
                match Placeholder::parse(name) {
                    Some(p) if found.contains(&p) => problems.push(format!("{} appears twice", p.tag())),
                    Some(p) => found.push(p),
                    None => problems
                        .push(format!("unknown placeholder <{name}> (known: <root>, <run>, <component>, <step>)")),
                }
            }
            rest = &rest[open + len + 1..];
        }
        for p in [Placeholder::Run, Placeholder::Component, Placeholder::Step] {
            if !found.contains(&p) {
                problems.push(format!("{pattern:?} has no {}", p.tag()));
            }
        }
        if !problems.is_empty() {
            return Err(problems.join("; "));
        }
        let segments: Vec<&str> = pattern.split('/').collect();
        let [root, run, component, file] = segments[..] else {
            return Err(format!("{pattern:?} has {} path segments, not 4: {SHAPE}", segments.len()));
        };
        if root != "<root>" || run != "<run>" || component != "<component>" {
            return Err(format!("{pattern:?}: {SHAPE}"));
        }
        let Some(ext) = file.strip_prefix("<step>.") else {
            return Err(format!("{pattern:?}: the file name must be <step>.EXT or <step>.{{EXT,..}}"));
        };
        let list = match ext.strip_prefix('{') {
            Some(inner) => match inner.strip_suffix('}') {
                Some(inner) => inner,
                None => return Err(format!("{pattern:?}: unclosed '{{' in the extensions")),
            },
            None => ext,
        };
        let mut extensions: Vec<String> = Vec::new();
        for e in list.split(',').map(str::trim) {
            let e = e.to_ascii_lowercase();
            if e.is_empty() {
                return Err(format!("{pattern:?}: empty extension"));
            }
            if !MESH_EXTENSIONS.contains(&e.as_str()) {
                return Err(format!(
                    "{pattern:?}: .{e} is not a mesh format cosma reads timesteps from ({})",
                    MESH_EXTENSIONS.join(", ")
                ));
            }
            if extensions.contains(&e) {
                return Err(format!("{pattern:?}: .{e} is listed twice"));
            }
            extensions.push(e);
        }
        Ok(Self {
            pattern: pattern.to_string(),
            placeholders: [Placeholder::Run, Placeholder::Component, Placeholder::Step],
            extensions,
        })
    }

    /// Whether `path`'s extension is one of the layout's (case-insensitive).
    pub fn accepts(&self, path: &Path) -> bool {
        let Some(ext) = path.extension().and_then(|e| e.to_str()) else { return false };
        self.extensions.iter().any(|e| e.eq_ignore_ascii_case(ext))
    }
}

/// When a timestep file counts as completely written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Completion {
    /// The solver writes to a temporary name (leading `.`, trailing `~`,
    /// `.tmp`, `.part`; see [`crate::source::files::is_temporary`]) and renames
    /// the file into place: a file under its final name is complete.
    Rename,
    /// Complete once its size and modification time have not changed for
    /// `settle`.
    Settle {
        /// How long the file must stay unchanged.
        settle: Duration,
    },
}

/// When a run counts as finished.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Finished {
    /// This file name appears in the run's directory (`<root>/<run>/NAME`).
    Marker(String),
    /// No new step has arrived for this long.
    Timeout(Duration),
}

/// `[watch]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Watch {
    /// Directories watched (relative to the current directory), at least one,
    /// none inside another.
    pub roots: Vec<PathBuf>,
    /// Where timesteps lie under a root.
    pub layout: Layout,
    /// When a file is complete.
    pub complete: Completion,
    /// Scan the roots at start-up (files already there are processed).
    pub scan_on_start: bool,
    /// Scan the roots again this often (None: only at start-up and when
    /// events were lost), for file systems whose writes from other hosts
    /// raise no events (NFS, Lustre, GPFS).
    pub rescan: Option<Duration>,
    /// File events closer than this are merged.
    pub debounce: Duration,
}

/// `[runs]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Runs {
    /// When a run is finished.
    pub finished: Finished,
}

/// `[model]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Model {
    /// Model file (relative to the current directory).
    pub path: PathBuf,
    /// Encoder threads, at least 1.
    pub threads: usize,
    /// Timesteps per encode batch, at least 1.
    pub batch: usize,
}

/// `[remesh]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Remesh {
    /// Refinement level, 1 to 5.
    pub level: u32,
    /// Base faces asked for, at least 4.
    pub base_faces: usize,
    /// Crease angle in degrees, in (0, 180]; 180 keeps only boundaries.
    pub crease_angle_deg: f64,
    /// Fraction of the bounding-box diagonal, in (0, 1], below which a run
    /// with other connectivity is projected onto the stored template.
    pub variant_tolerance: f64,
}

/// `[analysis]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    /// Late-window fraction, in (0, 1].
    pub window: f64,
    /// Finished runs before branches are computed, at least 2.
    pub min_runs: usize,
    /// Smallest branch separation (within-branch standard deviations), > 0.
    pub min_separation: f64,
    /// A finished run farther than this many branch radii from every branch
    /// raises an alert; > 0.
    pub alert_distance: f64,
}

/// `[store]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Store {
    /// Store directory (relative to the current directory), not inside a
    /// watched root.
    pub path: PathBuf,
}

/// `[http]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Http {
    /// Listen address.
    pub address: SocketAddr,
    /// Bearer token from the file; see [`Http::effective_token`].
    pub token: Option<String>,
}

impl Http {
    /// The token requests must bear: `COSMA_TOKEN` from the environment if
    /// set and not empty, else `http.token`; none means no authentication.
    pub fn effective_token(&self) -> Option<String> {
        std::env::var(TOKEN_ENV).ok().filter(|t| !t.is_empty()).or_else(|| self.token.clone())
    }
}

/// One `[[webhooks]]` entry, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Webhook {
    /// `http://` or `https://` URL.
    pub url: String,
    /// Per-attempt timeout, > 0.
    pub timeout: Duration,
    /// Further attempts after a failed one.
    pub retries: u32,
}

/// `[pipeline]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pipeline {
    /// Capacity of the bounded channels between stages, at least 1.
    pub queue_depth: usize,
    /// Threads that parse timestep files, at least 1.
    pub workers: usize,
}

/// The validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// What is watched and when a file is ready.
    pub watch: Watch,
    /// When a run is finished.
    pub runs: Runs,
    /// The encoder.
    pub model: Model,
    /// Remeshing.
    pub remesh: Remesh,
    /// Branches and alerts.
    pub analysis: Analysis,
    /// Where results are kept.
    pub store: Store,
    /// The HTTP API.
    pub http: Http,
    /// Event receivers.
    pub webhooks: Vec<Webhook>,
    /// Stage capacities and workers.
    pub pipeline: Pipeline,
    /// Which shell parts of a d3plot model become components (the
    /// selection's `min_triangles` is `remesh.base_faces`).
    pub parts: crate::source::parts::PartSelection,
    /// Things that are allowed but probably not meant (a missing model file,
    /// a non-loopback address, a setting without effect).
    pub warnings: Vec<String>,
}

impl Default for Config {
    /// The defaults, equal to loading `config/default.toml` (tested).
    fn default() -> Self {
        // The built-in defaults are valid (tested); should that ever break,
        // the error is the programmer's, so the message names it.
        Self::validate(raw::Config::default()).expect("the built-in configuration defaults are valid")
    }
}

/// Collects problems and warnings during validation.
#[derive(Default)]
struct Check {
    problems: Vec<Problem>,
    warnings: Vec<String>,
}

impl Check {
    fn error(&mut self, key: impl Into<String>, message: impl Into<String>) {
        self.problems.push(Problem { key: key.into(), message: message.into() });
    }

    fn warn(&mut self, message: impl Into<String>) {
        self.warnings.push(message.into());
    }

    /// `lo <= value <= hi`.
    fn range(&mut self, key: &str, value: u64, lo: u64, hi: u64) {
        if !(lo..=hi).contains(&value) {
            self.error(key, format!("{value} is out of range ({lo} to {hi})"));
        }
    }

    fn at_least(&mut self, key: &str, value: u64, min: u64) {
        if value < min {
            self.error(key, format!("{value} must be at least {min}"));
        }
    }

    /// A thread count: at least 1, at most [`MAX_THREADS`].
    fn threads(&mut self, key: &str, value: usize) {
        self.at_least(key, value as u64, 1);
        if value > MAX_THREADS {
            self.error(key, format!("{value} is more than {MAX_THREADS}, the most threads cosma starts for one key"));
        }
    }

    /// `lo < value <= hi`; NaN fails too.
    fn open_closed(&mut self, key: &str, value: f64, lo: f64, hi: f64) {
        if !(value > lo && value <= hi) {
            self.error(key, format!("{value} must be in ({lo}, {hi}]"));
        }
    }

    /// Finite and > 0.
    fn positive(&mut self, key: &str, value: f64) {
        if !(value > 0.0 && value.is_finite()) {
            self.error(key, format!("{value} must be a positive number"));
        }
    }

    fn path(&mut self, key: &str, value: &str) -> PathBuf {
        if value.trim().is_empty() {
            self.error(key, "must not be empty");
        }
        PathBuf::from(value)
    }
}

/// The most threads one key (`model.threads`, `pipeline.workers`) may ask
/// for. Threads are started up front, so a mistyped count (`5000`) would
/// hold the daemon up for seconds before it serves anything.
pub const MAX_THREADS: usize = 256;

/// The names the remesh settings go by where they are checked: the file's
/// keys ([`RemeshNames::KEYS`]) or `cosma remesh`'s flags
/// ([`RemeshNames::FLAGS`]).
#[derive(Debug, Clone, Copy)]
pub struct RemeshNames {
    /// The refinement level.
    pub level: &'static str,
    /// The base faces asked for.
    pub base_faces: &'static str,
    /// The crease angle in degrees.
    pub crease_angle_deg: &'static str,
}

impl RemeshNames {
    /// `[remesh]` in the configuration file.
    pub const KEYS: Self =
        Self { level: "remesh.level", base_faces: "remesh.base_faces", crease_angle_deg: "remesh.crease_angle_deg" };
    /// `cosma remesh`'s flags.
    pub const FLAGS: Self = Self { level: "--level", base_faces: "--base-faces", crease_angle_deg: "--crease-angle" };
}

/// The one range check of the remesh settings, used by [`Config::validate`]
/// for `[remesh]` and by `cosma remesh` for its flags: level 1 to 5, at
/// least 4 base faces, crease angle in (0, 180] (NaN fails). Each problem
/// is named by `names`.
pub fn check_remesh(level: u32, base_faces: usize, crease_angle_deg: f64, names: RemeshNames) -> Vec<Problem> {
    let mut c = Check::default();
    c.range(names.level, level as u64, 1, 5);
    c.at_least(names.base_faces, base_faces as u64, 4);
    c.open_closed(names.crease_angle_deg, crease_angle_deg, 0.0, 180.0);
    c.problems
}

/// `p` without `.` components, for comparing paths as written (the file
/// system is not asked: the directories may not exist yet).
fn lexical(p: &Path) -> PathBuf {
    p.components().filter(|c| !matches!(c, Component::CurDir)).collect()
}

/// A path as the roots and the store are compared: absolute, with `.` and
/// `..` resolved lexically, and, where it or an ancestor exists, with its
/// symbolic links resolved too.
struct Resolved {
    /// As written, without `.` components (the old comparison, whose
    /// messages need no explanation).
    written: PathBuf,
    /// Absolute, `.` and `..` resolved lexically.
    lexical: PathBuf,
    /// The canonical path of the longest existing ancestor with the rest
    /// appended (None if nothing of it can be resolved).
    canonical: Option<PathBuf>,
}

/// `p` made absolute against `cwd`, with `.` and `..` resolved lexically
/// (`..` at the root stays at the root).
fn normalized(p: &Path, cwd: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in cwd.join(p).components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if out.parent().is_some() {
                    out.pop();
                }
            }
            other => out.push(other),
        }
    }
    out
}

/// The canonical form of `raw` (as joined to the current directory), or of
/// the longest existing ancestor of `lexical` with the rest appended.
fn canonical(raw: &Path, lexical: &Path) -> Option<PathBuf> {
    if let Ok(c) = std::fs::canonicalize(raw) {
        return Some(c);
    }
    let mut base = lexical.to_path_buf();
    let mut rest = Vec::new();
    loop {
        if let Ok(c) = std::fs::canonicalize(&base) {
            return Some(rest.iter().rev().fold(c, |acc: PathBuf, name| acc.join(name)));
        }
        rest.push(base.file_name()?.to_owned());
        if !base.pop() {
            return None;
        }
    }
}

impl Resolved {
    fn new(p: &Path, cwd: &Path) -> Self {
        let lexical = normalized(p, cwd);
        Self { written: self::lexical(p), canonical: canonical(&cwd.join(p), &lexical), lexical }
    }

    /// Whether `self` is `other` or inside it: `None` if not, else how that
    /// was found (empty when it shows as written).
    fn within(&self, other: &Self) -> Option<String> {
        if self.written.starts_with(&other.written) {
            return Some(String::new());
        }
        if self.lexical.starts_with(&other.lexical) {
            return Some(format!(
                " (after resolving `..`: {} and {})",
                self.lexical.display(),
                other.lexical.display()
            ));
        }
        match (&self.canonical, &other.canonical) {
            (Some(a), Some(b)) if a.starts_with(b) => {
                Some(format!(" (after resolving symbolic links: {} and {})", a.display(), b.display()))
            }
            _ => None,
        }
    }

    /// Whether both name one directory (after the same resolution).
    fn same(&self, other: &Self) -> Option<String> {
        let a = self.within(other)?;
        let b = other.within(self)?;
        Some(if a.len() >= b.len() { a } else { b })
    }
}

fn secs(d: Duration) -> String {
    format!("{} s", d.as_secs_f64())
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
        let raw = parse_raw(text, origin)?;
        match Self::validate(raw) {
            Err(ConfigError::Invalid { problems, .. }) => {
                Err(ConfigError::Invalid { origin: origin.to_string(), problems })
            }
            other => other,
        }
    }

    /// Checks ranges and the rules between keys and gives the typed
    /// configuration; every problem is reported (origin "configuration";
    /// [`Config::from_toml_str`] names the file instead).
    pub fn validate(raw: raw::Config) -> Result<Self, ConfigError> {
        let mut c = Check::default();
        let defaults = raw::Config::default();

        // [watch]
        let w = &raw.watch;
        if w.roots.is_empty() {
            c.error("watch.roots", "must list at least one directory");
        }
        let roots: Vec<PathBuf> =
            w.roots.iter().enumerate().map(|(i, r)| c.path(&format!("watch.roots[{i}]"), r)).collect();
        // A root inside another would see the inner root's runs twice, once
        // as a run directory of the outer one.
        // Compared after resolving `..` and, where they exist, symbolic
        // links: "runs/../runs" and a link to "runs" are "runs".
        let cwd = std::env::current_dir().unwrap_or_default();
        let resolved: Vec<Resolved> = roots.iter().map(|r| Resolved::new(r, &cwd)).collect();
        for (i, a) in resolved.iter().enumerate() {
            for (j, b) in resolved.iter().enumerate().take(i) {
                if a.written == b.written {
                    c.error(format!("watch.roots[{i}]"), format!("{:?} is listed twice", w.roots[i]));
                } else if let Some(how) = a.same(b) {
                    c.error(
                        format!("watch.roots[{i}]"),
                        format!("{:?} and watch.roots[{j}] {:?} are one directory{how}", w.roots[i], w.roots[j]),
                    );
                } else if let Some(how) = a.within(b).or_else(|| b.within(a)) {
                    c.error(
                        format!("watch.roots[{i}]"),
                        format!("{:?} and watch.roots[{j}] {:?} are inside one another{how}", w.roots[i], w.roots[j]),
                    );
                }
            }
        }
        let layout = Layout::parse(&w.layout).map_err(|m| c.error("watch.layout", m)).ok();
        let complete = match w.complete {
            raw::Complete::Rename => {
                if w.settle_ms != defaults.watch.settle_ms {
                    c.warn(format!(
                        "watch.settle_ms = {} has no effect unless watch.complete = \"settle\"",
                        w.settle_ms
                    ));
                }
                Completion::Rename
            }
            raw::Complete::Settle => {
                c.at_least("watch.settle_ms", w.settle_ms, 1);
                Completion::Settle { settle: Duration::from_millis(w.settle_ms) }
            }
        };
        let debounce = Duration::from_millis(w.debounce_ms);

        // [runs]
        let r = &raw.runs;
        let finished = match r.finished {
            raw::Finished::Marker => {
                let m = &r.marker;
                if m.trim().is_empty() {
                    c.error("runs.marker", "must not be empty");
                } else if m.contains(['/', '\\']) || m == "." || m == ".." {
                    c.error("runs.marker", format!("{m:?} must be a plain file name (it lies in <root>/<run>/)"));
                }
                if r.timeout_s != defaults.runs.timeout_s {
                    c.warn(format!(
                        "runs.timeout_s = {} has no effect unless runs.finished = \"timeout\"",
                        r.timeout_s
                    ));
                }
                Finished::Marker(m.clone())
            }
            raw::Finished::Timeout => {
                c.at_least("runs.timeout_s", r.timeout_s, 1);
                let timeout = Duration::from_secs(r.timeout_s);
                // The last step of a run must count as complete before the
                // run can count as finished, or its last step is lost.
                let settle = match complete {
                    Completion::Settle { settle } => settle,
                    Completion::Rename => Duration::ZERO,
                };
                let lead = debounce + settle;
                if r.timeout_s > 0 && timeout <= lead {
                    c.error(
                        "runs.timeout_s",
                        format!(
                            "{} is not longer than watch.debounce_ms + watch.settle_ms ({}): a run would count \
                             as finished before its last step counts as written",
                            secs(timeout),
                            secs(lead)
                        ),
                    );
                }
                if r.marker != defaults.runs.marker {
                    c.warn(format!("runs.marker = {:?} has no effect unless runs.finished = \"marker\"", r.marker));
                }
                Finished::Timeout(timeout)
            }
        };

        // [model]
        let m = &raw.model;
        let model_path = c.path("model.path", &m.path);
        c.threads("model.threads", m.threads);
        c.at_least("model.batch", m.batch as u64, 1);
        if !m.path.trim().is_empty() && !model_path.exists() {
            c.warn(format!(
                "model.path: {} does not exist (relative to the current directory); nothing can be encoded \
                 until it does",
                model_path.display()
            ));
        }

        // [remesh]
        let rm = &raw.remesh;
        c.problems.extend(check_remesh(rm.level, rm.base_faces, rm.crease_angle_deg, RemeshNames::KEYS));
        c.open_closed("remesh.variant_tolerance", rm.variant_tolerance, 0.0, 1.0);

        // [analysis]
        let a = &raw.analysis;
        c.open_closed("analysis.window", a.window, 0.0, 1.0);
        if a.min_runs < 2 {
            c.error("analysis.min_runs", format!("{} must be at least 2 (branches need two runs)", a.min_runs));
        }
        c.positive("analysis.min_separation", a.min_separation);
        c.positive("analysis.alert_distance", a.alert_distance);

        // [store]
        let store = c.path("store.path", &raw.store.path);
        // The daemon writes meshes into its store: inside a root, it would
        // pick up its own output as solver output.
        let store_resolved = Resolved::new(&store, &cwd);
        for (i, root) in resolved.iter().enumerate() {
            if raw.store.path.trim().is_empty() {
                break;
            }
            if let Some(how) = store_resolved.within(root) {
                c.error(
                    "store.path",
                    format!(
                        "{:?} is inside watch.roots[{i}] {:?}{how}: the daemon would watch its own output",
                        raw.store.path, w.roots[i]
                    ),
                );
            }
        }

        // [http]
        let h = &raw.http;
        let address = match h.address.parse::<SocketAddr>() {
            Ok(addr) => {
                if !addr.ip().is_loopback() {
                    let auth = if h.token.is_none() {
                        format!("; without http.token (or {TOKEN_ENV}) anyone who can reach it can use it")
                    } else {
                        String::new()
                    };
                    c.warn(format!(
                        "http.address: {addr} is not a loopback address, so other machines can reach the API{auth}"
                    ));
                }
                Some(addr)
            }
            Err(_) => {
                c.error("http.address", format!("{:?} is not an IP address and port (e.g. 127.0.0.1:8080)", h.address));
                None
            }
        };
        if let Some(t) = &h.token {
            // The token is a secret: never echo it.
            if t.is_empty() {
                c.error("http.token", "must not be empty (leave the key out for no token)");
            } else if t.chars().any(|ch| ch.is_whitespace() || ch.is_control()) {
                c.error("http.token", "must not contain spaces or control characters");
            }
        }

        // [[webhooks]]
        let mut webhooks = Vec::with_capacity(raw.webhooks.len());
        for (i, wh) in raw.webhooks.iter().enumerate() {
            let key = format!("webhooks[{i}].url");
            let lower = wh.url.to_ascii_lowercase();
            match ["http://", "https://"].iter().find(|s| lower.starts_with(*s)) {
                None => c.error(key, format!("{:?} must start with http:// or https://", wh.url)),
                Some(scheme) if wh.url.len() == scheme.len() => c.error(key, format!("{:?} has no host", wh.url)),
                Some(_) if wh.url.chars().any(|ch| ch.is_whitespace() || ch.is_control()) => {
                    c.error(key, format!("{:?} must not contain spaces", wh.url))
                }
                Some(_) => {}
            }
            c.at_least(&format!("webhooks[{i}].timeout_ms"), wh.timeout_ms, 1);
            webhooks.push(Webhook {
                url: wh.url.clone(),
                timeout: Duration::from_millis(wh.timeout_ms),
                retries: wh.retries,
            });
        }

        // [pipeline]
        let p = &raw.pipeline;
        c.at_least("pipeline.queue_depth", p.queue_depth as u64, 1);
        c.threads("pipeline.workers", p.workers);

        // [parts]
        let pt = &raw.parts;
        let mut grouped: std::collections::HashMap<i64, usize> = std::collections::HashMap::new();
        for (i, g) in pt.groups.iter().enumerate() {
            if g.name.is_empty() || crate::source::parts::slug(&g.name) != g.name {
                c.error(
                    format!("parts.groups[{i}].name"),
                    format!(
                        "{:?} must be a component name: lower-case letters, digits, '_' and '-' ({:?} would do)",
                        g.name,
                        crate::source::parts::slug(&g.name)
                    ),
                );
            }
            if pt.groups[..i].iter().any(|o| o.name == g.name) {
                c.error(format!("parts.groups[{i}].name"), format!("{:?} names two groups", g.name));
            }
            if g.ids.is_empty() {
                c.error(format!("parts.groups[{i}].ids"), "must list at least one part id");
            }
            for &id in &g.ids {
                if let Some(&first) = grouped.get(&id) {
                    c.error(format!("parts.groups[{i}].ids"), format!("part {id} is already in parts.groups[{first}]"));
                }
                grouped.insert(id, i);
            }
        }
        for id in pt.include.iter().filter(|id| pt.exclude.contains(id)) {
            c.warn(format!("parts.include and parts.exclude both list part {id}: it is excluded"));
        }
        let parts = crate::source::parts::PartSelection {
            include: pt.include.clone(),
            exclude: pt.exclude.clone(),
            groups: pt
                .groups
                .iter()
                .map(|g| crate::source::parts::PartGroup { name: g.name.clone(), ids: g.ids.clone() })
                .collect(),
            min_triangles: rm.base_faces,
        };

        let (Some(layout), Some(address), true) = (layout, address, c.problems.is_empty()) else {
            return Err(ConfigError::Invalid { origin: "configuration".into(), problems: c.problems });
        };
        Ok(Config {
            watch: Watch {
                roots,
                layout,
                complete,
                scan_on_start: w.scan_on_start,
                rescan: (w.rescan_s > 0).then(|| Duration::from_secs(w.rescan_s)),
                debounce,
            },
            runs: Runs { finished },
            model: Model { path: model_path, threads: m.threads, batch: m.batch },
            remesh: Remesh {
                level: rm.level,
                base_faces: rm.base_faces,
                crease_angle_deg: rm.crease_angle_deg,
                variant_tolerance: rm.variant_tolerance,
            },
            analysis: Analysis {
                window: a.window,
                min_runs: a.min_runs,
                min_separation: a.min_separation,
                alert_distance: a.alert_distance,
            },
            store: Store { path: store },
            http: Http { address, token: h.token.clone() },
            webhooks,
            pipeline: Pipeline { queue_depth: p.queue_depth, workers: p.workers },
            parts,
            warnings: c.warnings,
        })
    }

    /// The effective configuration in the file's shape: every key, with the
    /// defaults filled in (settings of the unused completion or finish rule
    /// keep their defaults). Validating it gives `self` back.
    pub fn to_raw(&self) -> raw::Config {
        let d = raw::Config::default();
        let (complete, settle_ms) = match self.watch.complete {
            Completion::Rename => (raw::Complete::Rename, d.watch.settle_ms),
            Completion::Settle { settle } => (raw::Complete::Settle, millis(settle)),
        };
        let (finished, marker, timeout_s) = match &self.runs.finished {
            Finished::Marker(m) => (raw::Finished::Marker, m.clone(), d.runs.timeout_s),
            Finished::Timeout(t) => (raw::Finished::Timeout, d.runs.marker.clone(), t.as_secs()),
        };
        raw::Config {
            watch: raw::Watch {
                roots: self.watch.roots.iter().map(|p| p.display().to_string()).collect(),
                layout: self.watch.layout.pattern.clone(),
                complete,
                settle_ms,
                scan_on_start: self.watch.scan_on_start,
                rescan_s: self.watch.rescan.map_or(0, |d| d.as_secs()),
                debounce_ms: millis(self.watch.debounce),
            },
            runs: raw::Runs { finished, marker, timeout_s },
            model: raw::Model {
                path: self.model.path.display().to_string(),
                threads: self.model.threads,
                batch: self.model.batch,
            },
            remesh: raw::Remesh {
                level: self.remesh.level,
                base_faces: self.remesh.base_faces,
                crease_angle_deg: self.remesh.crease_angle_deg,
                variant_tolerance: self.remesh.variant_tolerance,
            },
            analysis: raw::Analysis {
                window: self.analysis.window,
                min_runs: self.analysis.min_runs,
                min_separation: self.analysis.min_separation,
                alert_distance: self.analysis.alert_distance,
            },
            store: raw::Store { path: self.store.path.display().to_string() },
            http: raw::Http { address: self.http.address.to_string(), token: self.http.token.clone() },
            pipeline: raw::Pipeline { queue_depth: self.pipeline.queue_depth, workers: self.pipeline.workers },
            parts: raw::Parts {
                include: self.parts.include.clone(),
                exclude: self.parts.exclude.clone(),
                groups: self
                    .parts
                    .groups
                    .iter()
                    .map(|g| raw::PartGroup { name: g.name.clone(), ids: g.ids.clone() })
                    .collect(),
            },
            webhooks: self
                .webhooks
                .iter()
                .map(|w| raw::Webhook { url: w.url.clone(), timeout_ms: millis(w.timeout), retries: w.retries })
                .collect(),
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

fn millis(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

/// Stage 1: TOML text to the raw tree, with the error located in the text.
fn parse_raw(text: &str, origin: &str) -> Result<raw::Config, ConfigError> {
    toml::from_str::<raw::Config>(text).map_err(|e| {
        let (line, column, excerpt) = match e.span() {
            Some(span) => locate(text, span),
            None => (0, 0, String::new()),
        };
        ConfigError::Parse {
            origin: origin.to_string(),
            line,
            column,
            message: e.message().trim().to_string(),
            excerpt,
        }
    })
}

/// 1-based line and column (in characters) of `span.start`, and its line
/// with carets under the span.
fn locate(text: &str, span: std::ops::Range<usize>) -> (usize, usize, String) {
    let start = span.start.min(text.len());
    // Spans come from the reader and fall on character boundaries; stay
    // safe anyway by backing off to one.
    let start = (0..=start).rev().find(|&i| text.is_char_boundary(i)).unwrap_or(0);
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
    let line_no = text[..start].matches('\n').count() + 1;
    let source = text[line_start..line_end].trim_end_matches('\r');
    let column = text[line_start..start].chars().count() + 1;
    let end = span.end.clamp(start, line_end);
    let width = text.get(start..end).map_or(1, |s| s.chars().count()).max(1);
    let gutter = " ".repeat(line_no.to_string().len());
    let excerpt =
        format!("{gutter} |\n{line_no} | {source}\n{gutter} | {}{}", " ".repeat(column - 1), "^".repeat(width));
    (line_no, column, excerpt)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::from_toml_str(text, "test.toml")
    }

    fn problems(text: &str) -> Vec<String> {
        match parse(text) {
            Err(ConfigError::Invalid { problems, .. }) => problems.iter().map(|p| p.to_string()).collect(),
            other => panic!("expected validation errors, got {other:?}"),
        }
    }

    fn one_problem(text: &str) -> String {
        let p = problems(text);
        assert_eq!(p.len(), 1, "{p:?}");
        p.into_iter().next().unwrap()
    }

    fn parse_error(text: &str) -> String {
        match parse(text) {
            Err(e @ ConfigError::Parse { .. }) => e.to_string(),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn empty_file_is_the_default() {
        assert_eq!(parse("").unwrap(), Config::default());
    }

    #[test]
    fn shipped_default_file_equals_default() {
        let text = include_str!("../config/default.toml");
        let raw: raw::Config = toml::from_str(text).unwrap();
        assert_eq!(raw, raw::Config::default(), "config/default.toml and raw::Config::default() differ");
        assert_eq!(parse(text).unwrap(), Config::default());
    }

    #[test]
    fn defaults_have_the_documented_values() {
        let c = Config::default();
        assert_eq!(c.watch.roots, [PathBuf::from("./runs")]);
        assert_eq!(c.watch.layout.extensions, ["obj", "ply", "vtk"]);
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
    fn part_groups_are_checked_by_key() {
        let ok = parse("[parts]\ninclude = [1, 2]\n[[parts.groups]]\nname = \"rails\"\nids = [1, 2]\n").unwrap();
        assert_eq!(ok.parts.include, [1, 2]);
        assert_eq!(ok.parts.groups[0].name, "rails");
        assert_eq!(ok.parts.min_triangles, ok.remesh.base_faces);
        assert_eq!(Config::validate(ok.to_raw()).unwrap(), ok);
        let bad = problems(
            "[[parts.groups]]\nname = \"Front Rails\"\nids = [1]\n[[parts.groups]]\nname = \"x\"\nids = [1]\n\
             [[parts.groups]]\nname = \"y\"\nids = []\n",
        );
        assert_eq!(bad.len(), 3, "{bad:?}");
        assert!(bad[0].contains("parts.groups[0].name") && bad[0].contains("\"front-rails\""), "{bad:?}");
        assert!(bad[1].contains("parts.groups[1].ids") && bad[1].contains("already in parts.groups[0]"), "{bad:?}");
        assert!(bad[2].contains("parts.groups[2].ids"), "{bad:?}");
        assert!(parse_error("[parts]\ngroup = []\n").contains("group"));
    }

    #[test]
    fn remesh_ranges() {
        assert_eq!(one_problem("[remesh]\nlevel = 7\n"), "remesh.level: 7 is out of range (1 to 5)");
        assert_eq!(one_problem("[remesh]\nlevel = 0\n"), "remesh.level: 0 is out of range (1 to 5)");
        assert_eq!(one_problem("[remesh]\nbase_faces = 3\n"), "remesh.base_faces: 3 must be at least 4");
        assert_eq!(one_problem("[remesh]\ncrease_angle_deg = 0\n"), "remesh.crease_angle_deg: 0 must be in (0, 180]");
        assert_eq!(
            one_problem("[remesh]\ncrease_angle_deg = 181.5\n"),
            "remesh.crease_angle_deg: 181.5 must be in (0, 180]"
        );
        assert!(parse("[remesh]\ncrease_angle_deg = 180\nlevel = 5\nbase_faces = 4\n").is_ok());
        assert_eq!(
            one_problem("[remesh]\nvariant_tolerance = -0.1\n"),
            "remesh.variant_tolerance: -0.1 must be in (0, 1]"
        );
        assert_eq!(
            one_problem("[remesh]\nvariant_tolerance = nan\n"),
            "remesh.variant_tolerance: NaN must be in (0, 1]"
        );
    }

    #[test]
    fn analysis_ranges() {
        assert_eq!(one_problem("[analysis]\nwindow = 0\n"), "analysis.window: 0 must be in (0, 1]");
        assert_eq!(one_problem("[analysis]\nwindow = 1.5\n"), "analysis.window: 1.5 must be in (0, 1]");
        assert!(parse("[analysis]\nwindow = 1\n").is_ok());
        assert_eq!(
            one_problem("[analysis]\nmin_runs = 1\n"),
            "analysis.min_runs: 1 must be at least 2 (branches need two runs)"
        );
        assert_eq!(
            one_problem("[analysis]\nmin_separation = 0\n"),
            "analysis.min_separation: 0 must be a positive number"
        );
        assert_eq!(
            one_problem("[analysis]\nalert_distance = inf\n"),
            "analysis.alert_distance: inf must be a positive number"
        );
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
    fn remesh_flags_are_checked_like_the_config() {
        // The same function checks the file's keys and the flags, with the
        // same words.
        assert!(check_remesh(4, 100, 80.0, RemeshNames::FLAGS).is_empty());
        assert!(check_remesh(5, 4, 180.0, RemeshNames::FLAGS).is_empty());
        let flags: Vec<String> =
            check_remesh(0, 3, f64::NAN, RemeshNames::FLAGS).iter().map(|p| p.to_string()).collect();
        assert_eq!(
            flags,
            [
                "--level: 0 is out of range (1 to 5)",
                "--base-faces: 3 must be at least 4",
                "--crease-angle: NaN must be in (0, 180]",
            ]
        );
        let neg = check_remesh(4, 100, -5.0, RemeshNames::FLAGS);
        assert_eq!(neg.iter().map(|p| p.to_string()).collect::<Vec<_>>(), ["--crease-angle: -5 must be in (0, 180]"]);
        for (text, value) in [("nan", f64::NAN), ("-5", -5.0), ("0", 0.0), ("181.5", 181.5)] {
            let file = one_problem(&format!("[remesh]\ncrease_angle_deg = {text}\n"));
            let flag = check_remesh(4, 100, value, RemeshNames::FLAGS);
            assert_eq!(file.strip_prefix("remesh.crease_angle_deg: "), Some(flag[0].message.as_str()), "{text}");
        }
    }

    #[test]
    fn missing_model_file_is_a_warning_not_an_error() {
        let c = parse("[model]\npath = \"no/such/model.safetensors\"\n").unwrap();
        assert!(c.warnings.iter().any(|w| w.starts_with("model.path: no/such/model.safetensors does not exist")));
        let dir = tempfile::tempdir().unwrap();
        let model = dir.path().join("m.safetensors");
        std::fs::write(&model, b"").unwrap();
        let c = parse(&format!("[model]\npath = {:?}\n", model.display().to_string())).unwrap();
        assert!(c.warnings.iter().all(|w| !w.starts_with("model.path")), "{:?}", c.warnings);
    }

    #[test]
    fn settle_without_settle_ms_gets_the_default() {
        let c = parse("[watch]\ncomplete = \"settle\"\n").unwrap();
        assert_eq!(c.watch.complete, Completion::Settle { settle: Duration::from_millis(2000) });
        let c = parse("[watch]\ncomplete = \"settle\"\nsettle_ms = 750\n").unwrap();
        assert_eq!(c.watch.complete, Completion::Settle { settle: Duration::from_millis(750) });
        assert_eq!(
            one_problem("[watch]\ncomplete = \"settle\"\nsettle_ms = 0\n"),
            "watch.settle_ms: 0 must be at least 1"
        );
    }

    #[test]
    fn settle_ms_with_rename_warns() {
        let c = parse("[watch]\nsettle_ms = 100\n").unwrap();
        assert_eq!(c.watch.complete, Completion::Rename);
        assert!(c.warnings.iter().any(|w| w.contains("watch.settle_ms = 100 has no effect")), "{:?}", c.warnings);
    }

    #[test]
    fn marker_or_timeout() {
        let c = parse("[runs]\nmarker = \"FINISHED\"\n").unwrap();
        assert_eq!(c.runs.finished, Finished::Marker("FINISHED".into()));
        let c = parse("[runs]\nfinished = \"timeout\"\n").unwrap();
        assert_eq!(c.runs.finished, Finished::Timeout(Duration::from_secs(600)));
        let c = parse("[runs]\nfinished = \"timeout\"\ntimeout_s = 30\nmarker = \"X\"\n").unwrap();
        assert_eq!(c.runs.finished, Finished::Timeout(Duration::from_secs(30)));
        assert!(c.warnings.iter().any(|w| w.contains("runs.marker = \"X\" has no effect")), "{:?}", c.warnings);
        assert_eq!(
            one_problem("[runs]\nmarker = \"a/DONE\"\n"),
            "runs.marker: \"a/DONE\" must be a plain file name (it lies in <root>/<run>/)"
        );
        assert_eq!(one_problem("[runs]\nmarker = \"\"\n"), "runs.marker: must not be empty");
        assert_eq!(
            one_problem("[runs]\nfinished = \"timeout\"\ntimeout_s = 0\n"),
            "runs.timeout_s: 0 must be at least 1"
        );
    }

    #[test]
    fn timeout_must_outlast_settling() {
        let p = one_problem(
            "[watch]\ncomplete = \"settle\"\ndebounce_ms = 500\n[runs]\nfinished = \"timeout\"\ntimeout_s = 2\n",
        );
        assert!(
            p.starts_with("runs.timeout_s: 2 s is not longer than watch.debounce_ms + watch.settle_ms (2.5 s)"),
            "{p}"
        );
        assert!(parse("[watch]\ncomplete = \"settle\"\n[runs]\nfinished = \"timeout\"\ntimeout_s = 3\n").is_ok());
    }

    #[test]
    fn webhooks() {
        let c = parse("[[webhooks]]\nurl = \"https://a.example/hook\"\n[[webhooks]]\nurl = \"http://b:9000\"\nretries = 0\ntimeout_ms = 250\n")
            .unwrap();
        assert_eq!(
            c.webhooks,
            [
                Webhook { url: "https://a.example/hook".into(), timeout: Duration::from_millis(5000), retries: 5 },
                Webhook { url: "http://b:9000".into(), timeout: Duration::from_millis(250), retries: 0 },
            ]
        );
        let p = problems(
            "[[webhooks]]\nurl = \"https://ok\"\n[[webhooks]]\nurl = \"ftp://x\"\n[[webhooks]]\nurl = \"http://\"\n\
             timeout_ms = 0\n",
        );
        assert_eq!(
            p,
            [
                "webhooks[1].url: \"ftp://x\" must start with http:// or https://",
                "webhooks[2].url: \"http://\" has no host",
                "webhooks[2].timeout_ms: 0 must be at least 1",
            ]
        );
    }

    #[test]
    fn address_parse_and_loopback_warning() {
        let c = parse("[http]\naddress = \"[::1]:9000\"\n").unwrap();
        assert_eq!(c.http.address, "[::1]:9000".parse().unwrap());
        assert!(c.warnings.iter().all(|w| !w.starts_with("http.address")), "{:?}", c.warnings);
        let c = parse("[http]\naddress = \"0.0.0.0:8080\"\n").unwrap();
        assert!(
            c.warnings.iter().any(|w| w.starts_with("http.address: 0.0.0.0:8080 is not a loopback address")
                && w.contains("without http.token")),
            "{:?}",
            c.warnings
        );
        assert_eq!(
            one_problem("[http]\naddress = \"localhost:8080\"\n"),
            "http.address: \"localhost:8080\" is not an IP address and port (e.g. 127.0.0.1:8080)"
        );
        assert!(one_problem("[http]\naddress = \"127.0.0.1\"\n").starts_with("http.address: \"127.0.0.1\" is not"));
    }

    #[test]
    fn token_is_checked_but_never_echoed() {
        let c = parse("[http]\ntoken = \"s3cret\"\n").unwrap();
        assert_eq!(c.http.token.as_deref(), Some("s3cret"));
        assert_eq!(
            one_problem("[http]\ntoken = \"\"\n"),
            "http.token: must not be empty (leave the key out for no token)"
        );
        let p = one_problem("[http]\ntoken = \"two words\"\n");
        assert!(!p.contains("two words"), "{p}");
    }

    #[test]
    fn layout_is_parsed_and_checked() {
        let l = Layout::parse("<root>/<run>/<component>/<step>.{obj,PLY}").unwrap();
        assert_eq!(l.placeholders, [Placeholder::Run, Placeholder::Component, Placeholder::Step]);
        assert_eq!(l.extensions, ["obj", "ply"]);
        assert!(l.accepts(Path::new("r/c/s01.Ply")) && !l.accepts(Path::new("r/c/s01.vtk")));
        assert_eq!(Layout::parse("<root>/<run>/<component>/<step>.obj").unwrap().extensions, ["obj"]);
        assert_eq!(
            one_problem("[watch]\nlayout = \"<root>/<run>/<step>.obj\"\n"),
            "watch.layout: \"<root>/<run>/<step>.obj\" has no <component>"
        );
        let p = one_problem("[watch]\nlayout = \"<root>/<case>/<component>/<step>.obj\"\n");
        assert!(p.contains("unknown placeholder <case>") && p.contains("has no <run>"), "{p}");
        let p = one_problem("[watch]\nlayout = \"<root>/<component>/<run>/<step>.obj\"\n");
        assert!(p.contains("the supported shape is <root>/<run>/<component>/<step>"), "{p}");
        let p = one_problem("[watch]\nlayout = \"<root>/<run>/<component>/<step>.stl\"\n");
        assert!(p.contains(".stl is not a mesh format"), "{p}");
        assert!(one_problem("[watch]\nlayout = \"<root>/<run>/<component>/<step>.{obj,\"\n").contains("unclosed"));
        assert!(one_problem("[watch]\nlayout = \"<root>/<run>/<run>/<step>.obj\"\n").contains("<run> appears twice"));
    }

    #[test]
    fn roots_and_store_do_not_overlap() {
        assert_eq!(one_problem("[watch]\nroots = []\n"), "watch.roots: must list at least one directory");
        assert_eq!(
            one_problem("[watch]\nroots = [\"./runs\", \"runs\"]\n"),
            "watch.roots[1]: \"runs\" is listed twice"
        );
        assert_eq!(
            one_problem("[watch]\nroots = [\"a\", \"a/b\"]\n"),
            "watch.roots[1]: \"a/b\" and watch.roots[0] \"a\" are inside one another"
        );
        assert_eq!(
            one_problem("[store]\npath = \"runs/store\"\n"),
            "store.path: \"runs/store\" is inside watch.roots[0] \"./runs\": the daemon would watch its own output"
        );
        assert!(parse("[watch]\nroots = [\"/data/a\", \"/data/b\"]\n[store]\npath = \"/data/store\"\n").is_ok());
    }

    #[test]
    fn roots_nested_through_dotdot_or_a_symlink_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().display().to_string();
        std::fs::create_dir_all(dir.path().join("data")).unwrap();
        std::fs::create_dir_all(dir.path().join("other")).unwrap();
        let toml = |roots: &[String], store: &str| {
            let list: Vec<String> = roots.iter().map(|r| format!("{r:?}")).collect();
            format!("[watch]\nroots = [{}]\n[store]\npath = {store:?}\n", list.join(", "))
        };
        let store = format!("{d}/store");
        // Through `..`, nothing of it existing.
        let p = one_problem(&toml(&[format!("{d}/a"), format!("{d}/b/../a/x")], &store));
        assert!(
            p.starts_with(&format!("watch.roots[1]: \"{d}/b/../a/x\" and watch.roots[0] \"{d}/a\" are inside one another (after resolving `..`")),
            "{p}"
        );
        let p = one_problem(&toml(&[format!("{d}/a"), format!("{d}/b/../a")], &store));
        assert!(p.contains("are one directory (after resolving `..`"), "{p}");
        let p = one_problem(&toml(&[format!("{d}/a")], &format!("{d}/a/../a/store")));
        assert!(p.starts_with("store.path: ") && p.contains("is inside watch.roots[0]"), "{p}");
        assert!(p.ends_with(": the daemon would watch its own output"), "{p}");
        // Through a symbolic link (existing or not below it).
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(dir.path().join("data"), dir.path().join("link")).unwrap();
            let p = one_problem(&toml(&[format!("{d}/data"), format!("{d}/link/sub")], &store));
            assert!(p.starts_with("watch.roots[1]: ") && p.contains("are inside one another"), "{p}");
            assert!(p.contains("(after resolving symbolic links: "), "{p}");
            let p = one_problem(&toml(&[format!("{d}/data"), format!("{d}/link")], &store));
            assert!(p.contains("are one directory (after resolving symbolic links"), "{p}");
            let p = one_problem(&toml(&[format!("{d}/data")], &format!("{d}/link/store")));
            assert!(p.starts_with(&format!("store.path: \"{d}/link/store\" is inside watch.roots[0]")), "{p}");
            assert!(p.contains("symbolic links"), "{p}");
        }
        // Siblings stay fine.
        assert!(parse(&toml(&[format!("{d}/data"), format!("{d}/other")], &store)).is_ok());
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
        let mut raw = raw::Config::default();
        raw.pipeline.workers = 0;
        let e = Config::validate(raw).unwrap_err().to_string();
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

    #[test]
    fn locate_handles_multibyte_text() {
        let (line, col, excerpt) = locate("# é\nkéy = 1\n", 5..9);
        assert_eq!((line, col), (2, 1));
        assert!(excerpt.contains("2 | kéy = 1\n  | ^^^"), "{excerpt}");
        // A span past the end does not panic.
        assert_eq!(locate("a", 10..12).0, 1);
    }
}
