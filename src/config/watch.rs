//! `[watch]`: which directories are watched, and when a timestep file
//! counts as completely written. Where files lie under a root is not a
//! setting: [`crate::source`] knows the layouts ([`FILE_LAYOUT`] and the
//! d3plot and whole-model families beside it).

use super::check::{millis, Check};
use super::paths::Resolved;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

pub use crate::source::layout::FILE_LAYOUT;

/// `[watch]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchTable {
    /// Directories watched; default `["./runs"]`.
    pub roots: Vec<String>,
    /// The removed `layout` key, kept only so that a file still setting it
    /// is told why it is refused (a fixed layout) instead of meeting a bare
    /// "unknown field". Never written back.
    #[serde(skip_serializing)]
    pub layout: Option<toml::Value>,
    /// How a file counts as complete; default `"rename"`.
    pub complete: Complete,
    /// Quiet time a file needs with `complete = "settle"`, milliseconds;
    /// default 2000.
    pub settle_ms: u64,
    /// Whether files already under the roots are processed at start-up;
    /// default true.
    pub scan_on_start: bool,
    /// Seconds between full scans of the roots (0: never); default 0.
    pub rescan_s: u64,
    /// Events of one file closer than this are merged, milliseconds;
    /// default 20.
    pub debounce_ms: u64,
    /// Largest input file read, MiB; default 512.
    pub max_file_mb: u64,
}

impl Default for WatchTable {
    fn default() -> Self {
        Self {
            roots: vec!["./runs".into()],
            layout: None,
            complete: Complete::Rename,
            settle_ms: 2000,
            scan_on_start: true,
            rescan_s: 0,
            debounce_ms: 20,
            max_file_mb: DEFAULT_MAX_FILE_MB,
        }
    }
}

/// `watch.max_file_mb`'s default, the readers' own limit
/// ([`crate::mesh::io::DEFAULT_MAX_FILE_BYTES`]) in MiB.
const DEFAULT_MAX_FILE_MB: u64 = crate::mesh::io::DEFAULT_MAX_FILE_BYTES >> 20;

/// The largest `watch.max_file_mb`: 1 TiB, so that the limit in bytes
/// cannot overflow and a typo of many digits is caught.
const MAX_FILE_MB: u64 = 1 << 20;

/// `watch.complete` as written: the choice behind [`Completion`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Complete {
    /// Written to a temporary name and renamed into place.
    Rename,
    /// Unchanged size and modification time for `settle_ms`.
    Settle,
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

/// `[watch]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Watch {
    /// Directories watched (relative to the current directory), at least one,
    /// none inside another.
    pub roots: Vec<PathBuf>,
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
    /// The largest input file read, in bytes: larger files (by their size,
    /// or by what reading them gives) are refused and recorded as failed.
    pub max_file_bytes: u64,
}

impl WatchTable {
    /// Checks `[watch]`; also gives the roots resolved against `cwd`, which
    /// `[store]` is compared with.
    pub(super) fn check(&self, c: &mut Check, cwd: &Path) -> (Watch, Vec<Resolved>) {
        if self.roots.is_empty() {
            c.error("watch.roots", "must list at least one directory");
        }
        let roots: Vec<PathBuf> =
            self.roots.iter().enumerate().map(|(i, r)| c.path(&format!("watch.roots[{i}]"), r)).collect();
        // A root inside another would see the inner root's runs twice, once
        // as a run directory of the outer one. Compared after resolving `..`
        // and, where they exist, symbolic links: "runs/../runs" and a link
        // to "runs" are "runs".
        let resolved: Vec<Resolved> = roots.iter().map(|r| Resolved::new(r, cwd)).collect();
        for (i, a) in resolved.iter().enumerate() {
            for (j, b) in resolved.iter().enumerate().take(i) {
                let (ri, rj) = (&self.roots[i], &self.roots[j]);
                if a.written == b.written {
                    c.error(format!("watch.roots[{i}]"), format!("{ri:?} is listed twice"));
                } else if let Some(how) = a.same(b) {
                    c.error(
                        format!("watch.roots[{i}]"),
                        format!("{ri:?} and watch.roots[{j}] {rj:?} are one directory{how}"),
                    );
                } else if let Some(how) = a.within(b).or_else(|| b.within(a)) {
                    c.error(
                        format!("watch.roots[{i}]"),
                        format!("{ri:?} and watch.roots[{j}] {rj:?} are inside one another{how}"),
                    );
                }
            }
        }
        if self.layout.is_some() {
            c.error(
                "watch.layout",
                format!(
                    "this key is gone: the layout of solver output is fixed ({FILE_LAYOUT}, or \
                     <root>/<run>/d3plot* for a d3plot family), as described under [watch] in \
                     config/default.toml; remove the key"
                ),
            );
        }
        let complete = match self.complete {
            Complete::Rename => {
                if self.settle_ms != Self::default().settle_ms {
                    c.warn(format!(
                        "watch.settle_ms = {} has no effect unless watch.complete = \"settle\"",
                        self.settle_ms
                    ));
                }
                Completion::Rename
            }
            Complete::Settle => {
                c.at_least("watch.settle_ms", self.settle_ms, 1);
                Completion::Settle { settle: Duration::from_millis(self.settle_ms) }
            }
        };
        c.range("watch.max_file_mb", self.max_file_mb, 1, MAX_FILE_MB);
        let watch = Watch {
            roots,
            complete,
            scan_on_start: self.scan_on_start,
            rescan: (self.rescan_s > 0).then(|| Duration::from_secs(self.rescan_s)),
            debounce: Duration::from_millis(self.debounce_ms),
            max_file_bytes: self.max_file_mb.clamp(1, MAX_FILE_MB) << 20,
        };
        (watch, resolved)
    }
}

impl Watch {
    /// In the file's shape; `settle_ms` keeps its default under `"rename"`.
    pub(super) fn to_table(&self) -> WatchTable {
        let (complete, settle_ms) = match self.complete {
            Completion::Rename => (Complete::Rename, WatchTable::default().settle_ms),
            Completion::Settle { settle } => (Complete::Settle, millis(settle)),
        };
        WatchTable {
            roots: self.roots.iter().map(|p| p.display().to_string()).collect(),
            layout: None,
            complete,
            settle_ms,
            scan_on_start: self.scan_on_start,
            rescan_s: self.rescan.map_or(0, |d| d.as_secs()),
            debounce_ms: millis(self.debounce),
            max_file_mb: self.max_file_bytes >> 20,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::testing::{one_problem, parse};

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
    fn max_file_mb_is_a_limit_in_mib_from_1_to_1_tib() {
        assert_eq!(parse("").unwrap().watch.max_file_bytes, 512 << 20);
        assert_eq!(parse("[watch]\nmax_file_mb = 3\n").unwrap().watch.max_file_bytes, 3 << 20);
        assert_eq!(one_problem("[watch]\nmax_file_mb = 0\n"), "watch.max_file_mb: 0 is out of range (1 to 1048576)");
        assert_eq!(
            one_problem("[watch]\nmax_file_mb = 1048577\n"),
            "watch.max_file_mb: 1048577 is out of range (1 to 1048576)"
        );
        let c = parse("[watch]\nmax_file_mb = 7\n").unwrap();
        assert_eq!(c.watch.to_table().max_file_mb, 7);
    }

    #[test]
    fn settle_ms_with_rename_warns() {
        let c = parse("[watch]\nsettle_ms = 100\n").unwrap();
        assert_eq!(c.watch.complete, Completion::Rename);
        assert!(c.warnings.iter().any(|w| w.contains("watch.settle_ms = 100 has no effect")), "{:?}", c.warnings);
    }

    #[test]
    fn watch_layout_is_refused_because_the_layout_is_fixed() {
        // Whatever it says (even the old default), the key is an error that
        // names it, says the layout is fixed and where it is described.
        for value in ["\"<root>/<run>/<component>/<step>.{obj,ply,vtk}\"", "\"<root>/<run>/<step>.obj\"", "3"] {
            let p = one_problem(&format!("[watch]\nlayout = {value}\n"));
            assert_eq!(
                p,
                "watch.layout: this key is gone: the layout of solver output is fixed \
                 (<root>/<run>/<component>/<step>.{obj,ply,vtk}, or <root>/<run>/d3plot* for a d3plot family), \
                 as described under [watch] in config/default.toml; remove the key",
                "{value}"
            );
        }
        // Not written back.
        assert!(!crate::config::Config::default().to_toml().contains("layout"));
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
}
