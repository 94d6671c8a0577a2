//! How the watched roots and the store are compared for overlap: as
//! written, after resolving `.` and `..` lexically, and, where they (or an
//! ancestor) exist, after resolving symbolic links, so a root nested in
//! another through `..` or a link is found. Nothing needs to exist.

use std::path::{Component, Path, PathBuf};

/// `p` without `.` components, for comparing paths as written (the file
/// system is not asked: the directories may not exist yet).
fn lexical(p: &Path) -> PathBuf {
    p.components().filter(|c| !matches!(c, Component::CurDir)).collect()
}

/// A path as the roots and the store are compared, in the three forms.
pub(super) struct Resolved {
    /// As written, without `.` components (the plain comparison, whose
    /// messages need no explanation).
    pub(super) written: PathBuf,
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
    /// `p` (relative to `cwd` unless absolute) in the three forms.
    pub(super) fn new(p: &Path, cwd: &Path) -> Self {
        let lexical = normalized(p, cwd);
        Self { written: self::lexical(p), canonical: canonical(&cwd.join(p), &lexical), lexical }
    }

    /// Whether `self` is `other` or inside it: `None` if not, else how that
    /// was found (empty when it shows as written).
    pub(super) fn within(&self, other: &Self) -> Option<String> {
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
    pub(super) fn same(&self, other: &Self) -> Option<String> {
        let a = self.within(other)?;
        let b = other.within(self)?;
        Some(if a.len() >= b.len() { a } else { b })
    }
}
