//! Where solver output sits under a root, as one pure rule: given a path
//! relative to a root, [`classify`] says what it is (a timestep, a member
//! of a d3plot family, a run's finish marker, a temporary name, something
//! outside the layout with the line that says why). The daemon's watcher
//! and the one-shot scan of `cosma analyze` ([`super::files::scan`]) both
//! ask it, so they agree on every name. It reads no file: the one fact it
//! needs from the disk, whether a run directory holds a d3plot family, the
//! caller answers.
//!
//! The layouts, decided per run directory (see [`crate::source`]):
//!
//! ```text
//! <root>/<run>/<component>/<step>.{obj,ply,vtk}   one mesh file per component and step
//! <root>/<run>/<name><step>.vtk                    one whole-model file per state
//! <root>/<run>/d3plot, d3plot01, …                 a d3plot family (+ d3hsp, messag)
//! <root>/<run>/<marker>                            the run is finished (when configured)
//! ```
//!
//! Hidden and temporary names (leading `.`, trailing `~`, `.tmp`, `.part`,
//! `.partial`), and everything under one, are never part of the layout:
//! writers put a file there before renaming it into its final name.

use crate::mesh::MeshFormat;
use std::path::{Component, Path, PathBuf};

/// The per-component mesh-file layout under a watched root, as `cosma
/// validate` and the daemon's log name it ([`classify`] is the rule).
pub const FILE_LAYOUT: &str = "<root>/<run>/<component>/<step>.{obj,ply,vtk}";

/// The component name a whole-model state file (one file per state holding
/// every part, [`super::model_files`]) gets: the pipeline splits it into the
/// run's components.
pub const WHOLE_MODEL: &str = "*";

/// The step number of a file name: the last run of digits in its stem
/// (`step-012.obj` is step 12, `gallop-07.obj` step 7, `t1e3.obj` step 3). None if the
/// stem has no digits.
pub fn step_number(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end].rfind(|c: char| !c.is_ascii_digit()).map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// Whether the last name of `p` is one that is still being written by
/// convention (hidden, or a temporary or backup suffix).
pub fn is_temporary(p: &Path) -> bool {
    let n = p.file_name().map(|n| n.to_string_lossy()).unwrap_or_default();
    n.starts_with('.') || n.ends_with('~') || n.ends_with(".tmp") || n.ends_with(".part") || n.ends_with(".partial")
}

/// What the watcher and [`super::files::scan`] say about a symbolic link
/// they do not follow because its target is outside the root.
pub const LINK_LEAVES_ROOT: &str = "symlink leaves the watch root: not followed";

/// Why a path is not in the layout. [`Misplaced::message`] is the one
/// line the operator sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Misplaced {
    /// A file directly in the root.
    InRoot,
    /// A file directly in a run directory that is neither a whole-model
    /// state nor a d3plot family member.
    InRun,
    /// A file in a component directory that is not a mesh format.
    NotMesh,
    /// A mesh file in a component directory with no digits in its name.
    NoStepNumber,
    /// A directory inside a component directory (reported for that
    /// directory, whatever lies below it).
    DirInComponent,
}

impl Misplaced {
    /// The problem line for this path.
    pub fn message(self) -> &'static str {
        match self {
            Misplaced::InRoot => {
                "a file directly in a watch root is not in the layout <run>/<component>/<step>.{obj,ply,vtk}"
            }
            Misplaced::InRun => {
                "a file directly in a run directory is not in the layout <run>/<component>/<step>.{obj,ply,vtk}, \
                 <run>/d3plot or <run>/<name><step>.vtk"
            }
            Misplaced::NotMesh => "not a mesh file (.obj, .ply, .vtk): not a timestep",
            Misplaced::NoStepNumber => "no step number in the file name: not a timestep",
            Misplaced::DirInComponent => {
                "a directory inside a component is not in the layout <run>/<component>/<step>.{obj,ply,vtk}"
            }
        }
    }

    /// Whether this is a file in a component's place that is not a
    /// timestep: what [`super::files::scan`] lists as skipped.
    pub fn is_component_file(self) -> bool {
        matches!(self, Misplaced::NotMesh | Misplaced::NoStepNumber)
    }
}

/// What a path under a root is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Entry {
    /// The root itself, a run directory or a component directory: what is
    /// inside may be in the layout.
    Dir,
    /// A hidden or temporary name, or something under one; also a d3plot
    /// run's other files and directories (time histories, restart dumps):
    /// skipped without a word.
    Ignored,
    /// A timestep file: `<run>/<component>/<step>.{obj,ply,vtk}`, or a
    /// whole-model state `<run>/<name><step>.vtk`, whose component is then
    /// [`WHOLE_MODEL`].
    Step {
        /// The run directory's name.
        run: String,
        /// The component directory's name (or the whole model).
        component: String,
        /// The number in the file name.
        step: u64,
    },
    /// A member of a run's d3plot family, or its solver log
    /// ([`super::TERMINATION_FILES`]): the run's states may have grown.
    Family {
        /// The run directory's name.
        run: String,
    },
    /// The run's finish marker (`<run>/<marker>`).
    Marker {
        /// The run directory's name.
        run: String,
    },
    /// Not in the layout: one problem for `at`, which is the path itself
    /// or, for anything inside a component's sub-directory, that
    /// sub-directory.
    Outside {
        /// The path the problem is about, relative to the root.
        at: PathBuf,
        /// Why the path is not a step of the layout, for the log.
        why: Misplaced,
    },
}

/// What `rel` (a path relative to a root, `is_dir` saying whether it is a
/// directory) is in the layout. `marker` is the name of the finish marker
/// when runs are finished by one. `family_run(run)` answers whether the
/// run directory of that name holds a d3plot family (`<run>/d3plot`); it is
/// asked only for paths inside a run directory.
///
/// A path that is not a plain relative path (`..`, a prefix) is
/// [`Entry::Ignored`].
pub fn classify(rel: &Path, is_dir: bool, marker: Option<&str>, family_run: impl FnOnce(&str) -> bool) -> Entry {
    let mut parts: Vec<String> = Vec::new();
    for c in rel.components() {
        match c {
            Component::Normal(name) => parts.push(name.to_string_lossy().into_owned()),
            Component::CurDir => {}
            _ => return Entry::Ignored,
        }
    }
    let Some((last, above)) = parts.split_last() else { return Entry::Dir };
    if above.iter().any(|p| is_temporary(Path::new(p))) {
        return Entry::Ignored;
    }
    let run = || parts[0].clone();
    // The marker first: a solver may well name it `.done`.
    if let (Some(name), 2, false) = (marker, parts.len(), is_dir) {
        if last == name {
            return Entry::Marker { run: run() };
        }
    }
    if is_temporary(Path::new(last)) {
        return Entry::Ignored;
    }
    // A d3plot run holds the whole model in its family: its other files
    // (solver logs, time histories, restart dumps) and directories are not
    // timesteps, and say nothing the operator needs to hear.
    if parts.len() >= 2 && family_run(&parts[0]) {
        let name = parts[1].as_str();
        if parts.len() == 2
            && !is_dir
            && (super::family_member(name).is_some() || super::TERMINATION_FILES.contains(&name))
        {
            return Entry::Family { run: run() };
        }
        return Entry::Ignored;
    }
    // The family's first file is what makes a run a d3plot run: it is a
    // member even when the caller did not see it yet.
    if let (2, false, Some(0)) = (parts.len(), is_dir, super::family_member(last)) {
        return Entry::Family { run: run() };
    }
    let outside = |at: PathBuf, why| Entry::Outside { at, why };
    match (parts.len(), is_dir) {
        (1 | 2, true) => Entry::Dir,
        (1, false) => outside(rel.to_path_buf(), Misplaced::InRoot),
        // One file per state holding the whole model (anim_to_vtk): the
        // pipeline splits it into the run's components.
        (2, false) => match (is_model_name(last), step_number(Path::new(last))) {
            (true, Some(step)) => Entry::Step { run: run(), component: WHOLE_MODEL.to_string(), step },
            _ => outside(rel.to_path_buf(), Misplaced::InRun),
        },
        (3, false) => match (MeshFormat::from_path(Path::new(last)), step_number(Path::new(last))) {
            (None, _) => outside(rel.to_path_buf(), Misplaced::NotMesh),
            (Some(_), None) => outside(rel.to_path_buf(), Misplaced::NoStepNumber),
            (Some(_), Some(step)) => Entry::Step { run: run(), component: parts[1].clone(), step },
        },
        // A directory in a component, or anything under one: one problem,
        // for that directory.
        _ => outside(parts[..3].iter().collect(), Misplaced::DirInComponent),
    }
}

/// A whole-model state file is a `.vtk` name in a run directory.
fn is_model_name(name: &str) -> bool {
    Path::new(name).extension().is_some_and(|e| e.eq_ignore_ascii_case("vtk"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mesh_run(rel: &str) -> Entry {
        classify(Path::new(rel), false, Some("DONE"), |_| false)
    }

    fn step(run: &str, component: &str, step: u64) -> Entry {
        Entry::Step { run: run.into(), component: component.into(), step }
    }

    fn outside(at: &str, why: Misplaced) -> Entry {
        Entry::Outside { at: at.into(), why }
    }

    #[test]
    fn step_numbers_from_names() {
        assert_eq!(step_number(Path::new("a/step-012.obj")), Some(12));
        assert_eq!(step_number(Path::new("gallop-07.obj")), Some(7));
        assert_eq!(step_number(Path::new("t1e3.ply")), Some(3));
        assert_eq!(step_number(Path::new("42.vtk")), Some(42));
        assert_eq!(step_number(Path::new("rest.obj")), None);
    }

    #[test]
    fn temporary_names() {
        for t in [".step-1.obj", "step-1.obj~", "step-1.obj.tmp", "a/step-1.obj.part", "x.partial"] {
            assert!(is_temporary(Path::new(t)), "{t}");
        }
        for t in ["step-1.obj", "tmp/step-1.obj", "part"] {
            assert!(!is_temporary(Path::new(t)), "{t}");
        }
    }

    #[test]
    fn mesh_file_layout() {
        assert_eq!(mesh_run("r1/rail/step-012.obj"), step("r1", "rail", 12));
        assert_eq!(mesh_run("r1/rail/0.PLY"), step("r1", "rail", 0));
        assert_eq!(mesh_run("r1/rail/notes.txt"), outside("r1/rail/notes.txt", Misplaced::NotMesh));
        assert_eq!(mesh_run("r1/rail/rest.obj"), outside("r1/rail/rest.obj", Misplaced::NoStepNumber));
        assert_eq!(mesh_run("stray.obj"), outside("stray.obj", Misplaced::InRoot));
        assert_eq!(mesh_run("r1/log.txt"), outside("r1/log.txt", Misplaced::InRun));
        assert_eq!(mesh_run("r1/rail/sub/step-1.obj"), outside("r1/rail/sub", Misplaced::DirInComponent));
        assert_eq!(mesh_run("r1/rail/sub/deeper/x"), outside("r1/rail/sub", Misplaced::DirInComponent));
        let dir = |rel: &str| classify(Path::new(rel), true, None, |_| false);
        assert_eq!(dir(""), Entry::Dir);
        assert_eq!(dir("r1"), Entry::Dir);
        assert_eq!(dir("r1/rail"), Entry::Dir);
        assert_eq!(dir("r1/rail/sub"), outside("r1/rail/sub", Misplaced::DirInComponent));
        assert!(Misplaced::NotMesh.is_component_file() && !Misplaced::InRun.is_component_file());
    }

    #[test]
    fn temporary_names_and_what_is_under_them_are_ignored() {
        for rel in ["r1/rail/.step-3.obj", "r1/rail/step-4.obj.tmp", "r1/rail/step-5.obj~", "r1/.rail/step-1.obj"] {
            assert_eq!(mesh_run(rel), Entry::Ignored, "{rel}");
        }
        assert_eq!(mesh_run("../r1/rail/step-1.obj"), Entry::Ignored);
    }

    #[test]
    fn whole_model_states_and_markers_in_a_run_directory() {
        assert_eq!(mesh_run("r1/anim012.vtk"), step("r1", WHOLE_MODEL, 12));
        assert_eq!(mesh_run("r1/anim.vtk"), outside("r1/anim.vtk", Misplaced::InRun));
        assert_eq!(mesh_run("r1/DONE"), Entry::Marker { run: "r1".into() });
        assert_eq!(
            classify(Path::new("r1/.done"), false, Some(".done"), |_| false),
            Entry::Marker { run: "r1".into() }
        );
        assert_eq!(classify(Path::new("r1/DONE"), true, Some("DONE"), |_| false), Entry::Dir);
        assert_eq!(classify(Path::new("r1/DONE"), false, None, |_| false), outside("r1/DONE", Misplaced::InRun));
    }

    #[test]
    fn a_d3plot_run_is_its_family_and_logs() {
        let family = |rel: &str, is_dir| classify(Path::new(rel), is_dir, None, |run| run == "crash");
        let member = Entry::Family { run: "crash".into() };
        for rel in ["crash/d3plot", "crash/d3plot01", "crash/d3hsp", "crash/messag"] {
            assert_eq!(family(rel, false), member, "{rel}");
        }
        for rel in ["crash/d3thdt", "crash/notes.txt", "crash/part/1.obj", "crash/d3plot.tmp"] {
            assert_eq!(family(rel, false), Entry::Ignored, "{rel}");
        }
        assert_eq!(family("crash/part", true), Entry::Ignored);
        // The first member names a d3plot run before the caller knows it.
        assert_eq!(family("other/d3plot", false), Entry::Family { run: "other".into() });
        assert_eq!(family("other/d3plot01", false), outside("other/d3plot01", Misplaced::InRun));
    }

    #[test]
    fn family_run_is_asked_only_inside_a_run() {
        let ask = |rel: &str| {
            let mut asked = None;
            classify(Path::new(rel), false, None, |run| {
                asked = Some(run.to_string());
                false
            });
            asked
        };
        assert_eq!(ask("stray.obj"), None);
        assert_eq!(ask("r1/.hidden"), None);
        assert_eq!(ask("r1/rail/1.obj").as_deref(), Some("r1"));
    }
}
