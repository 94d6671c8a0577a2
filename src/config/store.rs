//! `[store]`: the directory the daemon keeps its results in, which must not
//! lie inside a watched root.

use super::check::Check;
use super::paths::Resolved;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `[store]` as written; the key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StoreTable {
    /// Store directory; default `"./cosma-store"`.
    pub path: String,
}

impl Default for StoreTable {
    fn default() -> Self {
        Self { path: "./cosma-store".into() }
    }
}

/// `[store]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Store {
    /// Store directory (relative to the current directory), not inside a
    /// watched root.
    pub path: PathBuf,
}

impl StoreTable {
    /// Checks `[store]` against the roots as written (`roots`) and resolved
    /// (`resolved`, in the same order).
    pub(super) fn check(&self, c: &mut Check, roots: &[String], resolved: &[Resolved], cwd: &Path) -> Store {
        let path = c.path("store.path", &self.path);
        // The daemon writes meshes into its store: inside a root, it would
        // pick up its own output as solver output.
        if !self.path.trim().is_empty() {
            let store = Resolved::new(&path, cwd);
            for (i, root) in resolved.iter().enumerate() {
                if let Some(how) = store.within(root) {
                    c.error(
                        "store.path",
                        format!(
                            "{:?} is inside watch.roots[{i}] {:?}{how}: the daemon would watch its own output",
                            self.path, roots[i]
                        ),
                    );
                }
            }
        }
        Store { path }
    }
}

impl Store {
    pub(super) fn to_table(&self) -> StoreTable {
        StoreTable { path: self.path.display().to_string() }
    }
}
