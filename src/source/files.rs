//! The mesh-file layout: `<root>/<run>/<component>/<step>.{obj,ply,vtk}`,
//! one mesh file per timestep, steps ordered by the number in the file
//! name. Shared by `cosma analyze` (one scan) and the daemon (scan at
//! start-up, then watching).
//!
//! # Symbolic links
//!
//! A link whose target lies inside its root (after resolving every link
//! on the way) is followed like the file or directory it points to. A link
//! that leaves the root (`step-9.obj -> /etc/passwd`, a run directory
//! linked to another disk) is not followed: watching a root must never
//! read files outside it. [`scan`] lists such links in
//! [`Layout::links_not_followed`] (and in [`Layout::skipped`], so the user
//! is told); the daemon's watcher reports each once and skips it.

use super::layout::{classify, Entry};
pub use super::layout::{is_temporary, step_number, LINK_LEAVES_ROOT};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why a directory cannot be read as solver output.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum CampaignError {
    /// The file system failed.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// Two files claim the same step of one run and component.
    #[error("{} and {} are both step {step}", first.display(), second.display())]
    DuplicateStep { step: u64, first: PathBuf, second: PathBuf },
    /// Nothing in the layout.
    #[error("{}: no mesh files in the layout <run>/<component>/<step>.{{obj,ply,vtk}} and no run holding a d3plot family (<run>/d3plot)", root.display())]
    Empty { root: PathBuf },
}

/// One timestep file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepFile {
    /// The number in its name.
    pub step: u64,
    /// Where it is.
    pub path: PathBuf,
}

/// Everything found under a root: run → component → steps (ascending).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Layout {
    /// Runs by name (sorted), each with its components by name.
    pub runs: BTreeMap<String, BTreeMap<String, Vec<StepFile>>>,
    /// Files in the layout's place that are not timesteps (no number in the
    /// name, or not a mesh format), so the user can be told.
    pub skipped: Vec<PathBuf>,
    /// Runs written as d3plot families: run name → run directory (which
    /// holds `d3plot`). Their components are the model's parts, known once
    /// the family is opened ([`crate::source::d3plot::FamilyRun`]).
    pub families: BTreeMap<String, PathBuf>,
    /// Runs written as one whole-model VTK file per state
    /// (`<run>/<name><step>.vtk`, [`crate::source::model_files`]): run name
    /// → its state files, ascending.
    pub model_runs: BTreeMap<String, Vec<StepFile>>,
    /// Symbolic links (files or directories) whose target is outside the
    /// root: not followed (see the module doc). Also in `skipped`.
    pub links_not_followed: Vec<PathBuf>,
}

impl Layout {
    /// Component names over all runs, sorted.
    pub fn components(&self) -> Vec<String> {
        let mut c: Vec<String> = self.runs.values().flat_map(|m| m.keys().cloned()).collect();
        c.sort();
        c.dedup();
        c
    }

    /// The runs that have `component`, with its steps, in run order.
    pub fn runs_of<'a>(&'a self, component: &'a str) -> impl Iterator<Item = (&'a str, &'a [StepFile])> + 'a {
        self.runs.iter().filter_map(move |(r, m)| m.get(component).map(|s| (r.as_str(), s.as_slice())))
    }
}

/// The first symbolic link on the way from `root` down to `path` (`path`
/// itself included) whose target lies outside `root`, or None when every
/// link on the way stays inside (or `path` is not under `root`). `root`
/// must be canonical. A link that cannot be resolved (dangling, or a
/// loop) is not reported here: nothing can be read through it, and the
/// caller's own metadata call fails on it.
pub fn link_leaving_root(root: &Path, path: &Path) -> Option<PathBuf> {
    let rel = path.strip_prefix(root).ok()?;
    let mut at = root.to_path_buf();
    for part in rel.components() {
        at.push(part);
        let Ok(meta) = std::fs::symlink_metadata(&at) else { return None };
        if !meta.file_type().is_symlink() {
            continue;
        }
        match at.canonicalize() {
            Ok(target) if !target.starts_with(root) => return Some(at),
            Ok(_) => {}
            Err(_) => return None,
        }
    }
    None
}

/// The step files directly in `dir` that `keep` takes: regular files, not
/// temporary, with a step number in their name, as `(step, path)` in that
/// order (so `min` is the earliest step). For the pipeline's and the
/// operator's look at one run directory, where [`scan`] would read a
/// whole root.
pub fn step_files(dir: &Path, keep: impl Fn(&Path) -> bool) -> std::io::Result<Vec<(u64, PathBuf)>> {
    let mut steps = Vec::new();
    // An entry that cannot be read is left out, as a file that is not there
    // yet: the watcher reports the directory's trouble.
    for entry in std::fs::read_dir(dir)?.flatten() {
        let p = entry.path();
        if p.is_file() && !is_temporary(&p) && keep(&p) {
            if let Some(n) = step_number(&p) {
                steps.push((n, p));
            }
        }
    }
    Ok(steps)
}

fn read_dir(path: &Path) -> Result<Vec<PathBuf>, CampaignError> {
    let io = |source| CampaignError::Io { path: path.to_path_buf(), source };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(path).map_err(io)? {
        let entry = entry.map_err(io)?;
        out.push(entry.path());
    }
    out.sort();
    Ok(out)
}

/// Scans `root` for the layout, each name judged by
/// [`crate::source::layout::classify`], the rule the watcher follows too.
/// Hidden and temporary names (leading `.`, trailing `~`, `.tmp`, `.part`,
/// `.partial`), files or directories, are never read: solvers and copy
/// tools write there before renaming.
///
/// Symbolic links that leave the root are not followed (see the module
/// doc).
pub fn scan(root: &Path) -> Result<Layout, CampaignError> {
    let mut layout = Layout::default();
    let canonical = root.canonicalize().map_err(|source| CampaignError::Io { path: root.to_path_buf(), source })?;
    // Every path below is read_dir's, under `root` as given: the link test
    // works on the canonical spelling of the same path.
    let inside = |p: &Path, layout: &mut Layout| -> bool {
        let Ok(rel) = p.strip_prefix(root) else { return true };
        match link_leaving_root(&canonical, &canonical.join(rel)) {
            None => true,
            Some(_) => {
                tracing::warn!(path = %p.display(), "{LINK_LEAVES_ROOT}");
                layout.links_not_followed.push(p.to_path_buf());
                layout.skipped.push(p.to_path_buf());
                false
            }
        }
    };
    let runs: Vec<PathBuf> = read_dir(root)?.into_iter().filter(|p| inside(p, &mut layout)).collect();
    // Every name is judged by the layout's one rule; only the family test
    // reads the disk, and it is made before anything inside a run is
    // classified.
    let not_family = |_: &str| false;
    for run in runs.into_iter().filter(|p| p.is_dir()) {
        let run_name = name(&run);
        if classify(Path::new(&run_name), true, None, not_family) != Entry::Dir {
            continue;
        }
        if run.join(super::FAMILY_BASE).is_file() {
            layout.families.insert(run_name, run);
            continue;
        }
        let entries: Vec<PathBuf> = read_dir(&run)?.into_iter().filter(|p| inside(p, &mut layout)).collect();
        let in_run = |p: &Path, is_dir| classify(&Path::new(&run_name).join(name(p)), is_dir, None, not_family);
        let mut states: Vec<StepFile> = entries
            .iter()
            .filter(|p| p.is_file())
            .filter_map(|p| match in_run(p, false) {
                Entry::Step { step, .. } => Some(StepFile { step, path: p.clone() }),
                _ => None,
            })
            .collect();
        if !states.is_empty() {
            states.sort_by_key(|s| s.step);
            layout.model_runs.insert(run_name, states);
            continue;
        }
        for comp in entries.into_iter().filter(|p| p.is_dir()) {
            if in_run(&comp, true) != Entry::Dir {
                continue;
            }
            let comp_name = name(&comp);
            let mut steps: Vec<StepFile> = Vec::new();
            let files: Vec<PathBuf> = read_dir(&comp)?.into_iter().filter(|p| inside(p, &mut layout)).collect();
            for file in files.into_iter().filter(|p| p.is_file()) {
                let rel = Path::new(&run_name).join(&comp_name).join(name(&file));
                match classify(&rel, false, None, not_family) {
                    Entry::Step { step, .. } => steps.push(StepFile { step, path: file }),
                    Entry::Outside { why, .. } if why.is_component_file() => layout.skipped.push(file),
                    _ => {}
                }
            }
            steps.sort_by_key(|s| s.step);
            if let Some(w) = steps.windows(2).find(|w| w[0].step == w[1].step) {
                return Err(CampaignError::DuplicateStep {
                    step: w[0].step,
                    first: w[0].path.clone(),
                    second: w[1].path.clone(),
                });
            }
            if !steps.is_empty() {
                layout.runs.entry(run_name.clone()).or_default().insert(comp_name, steps);
            }
        }
    }
    if layout.runs.is_empty() && layout.families.is_empty() && layout.model_runs.is_empty() {
        return Err(CampaignError::Empty { root: root.to_path_buf() });
    }
    Ok(layout)
}

fn name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_files_are_numbered_regular_files_that_are_kept() {
        let d = tempfile::tempdir().unwrap();
        for f in ["step-3.obj", "step-1.obj", ".step-0.obj.tmp", "notes.txt", "step-2.ply"] {
            std::fs::write(d.path().join(f), b"").unwrap();
        }
        std::fs::create_dir(d.path().join("step-0.obj")).unwrap();
        let mut got = step_files(d.path(), |p| p.extension().is_some_and(|e| e == "obj")).unwrap();
        got.sort();
        assert_eq!(got, [(1, d.path().join("step-1.obj")), (3, d.path().join("step-3.obj"))]);
        assert!(step_files(&d.path().join("none"), |_| true).is_err());
    }

    #[test]
    fn scan_finds_runs_components_and_orders_steps() {
        let dir = tempfile::tempdir().unwrap();
        let touch = |p: &str| {
            let p = dir.path().join(p);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"").unwrap();
        };
        for p in ["r1/rail/s10.obj", "r1/rail/s2.obj", "r1/rail/notes.txt", "r1/rail/.s3.obj", "r1/rail/s4.obj.tmp"] {
            touch(p);
        }
        touch("r0/beam/0.ply");
        touch("r0/rail/1.obj");
        let l = scan(dir.path()).unwrap();
        assert_eq!(l.runs.keys().collect::<Vec<_>>(), vec!["r0", "r1"]);
        assert_eq!(l.components(), vec!["beam", "rail"]);
        let steps: Vec<u64> = l.runs["r1"]["rail"].iter().map(|s| s.step).collect();
        assert_eq!(steps, vec![2, 10]);
        assert_eq!(l.skipped.len(), 1, "{:?}", l.skipped);
        assert_eq!(l.runs_of("rail").map(|(r, s)| (r, s.len())).collect::<Vec<_>>(), vec![("r0", 1), ("r1", 2)]);
        touch("r2/d3plot");
        touch("r2/d3plot01");
        touch("r2/part/1.obj");
        let l = scan(dir.path()).unwrap();
        assert_eq!(l.families.keys().collect::<Vec<_>>(), vec!["r2"], "a d3plot run is not a mesh-file run");
        assert_eq!(l.components(), vec!["beam", "rail"]);
        touch("r0/rail/001.ply");
        let err = scan(dir.path()).unwrap_err().to_string();
        assert!(err.contains("both step 1"), "{err}");
        assert!(scan(&dir.path().join("r0/rail")).is_err());
    }

    #[test]
    fn scan_skips_hidden_and_temporary_directories_as_the_watcher_does() {
        let dir = tempfile::tempdir().unwrap();
        for p in ["r1/rail/1.obj", "r2.tmp/rail/1.obj", ".r3/rail/1.obj", "r1/rail~/1.obj", "r1/.beam/1.obj"] {
            let p = dir.path().join(p);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"").unwrap();
        }
        let l = scan(dir.path()).unwrap();
        assert_eq!(l.runs.keys().collect::<Vec<_>>(), vec!["r1"]);
        assert_eq!(l.components(), vec!["rail"]);
        assert!(l.skipped.is_empty(), "{:?}", l.skipped);
    }

    #[cfg(unix)]
    #[test]
    fn scan_does_not_follow_links_that_leave_the_root() {
        use std::os::unix::fs::symlink;
        let dir = tempfile::tempdir().unwrap();
        let (root, outside) = (dir.path().join("root"), dir.path().join("outside"));
        let put = |p: &Path| {
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"v 0 0 0\n").unwrap();
        };
        put(&root.join("r1/rail/step-1.obj"));
        put(&outside.join("secret"));
        put(&outside.join("run/rail/step-1.obj"));
        symlink(outside.join("secret"), root.join("r1/rail/step-2.obj")).unwrap();
        symlink(outside.join("run"), root.join("r9")).unwrap();
        // Inside the root: followed.
        symlink(root.join("r1/rail/step-1.obj"), root.join("r1/rail/step-3.obj")).unwrap();
        let l = scan(&root).unwrap();
        assert_eq!(l.runs.keys().collect::<Vec<_>>(), vec!["r1"], "{l:?}");
        let steps: Vec<u64> = l.runs["r1"]["rail"].iter().map(|s| s.step).collect();
        assert_eq!(steps, vec![1, 3]);
        let mut links = l.links_not_followed.clone();
        links.sort();
        assert_eq!(links, vec![root.join("r1/rail/step-2.obj"), root.join("r9")]);
    }
}
