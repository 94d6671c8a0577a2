//! Runs written as one legacy VTK file per state for the whole model
//! (`<root>/<run>/<name><step>.vtk`), as OpenRadioss users get them from
//! `anim_to_vtk`: each file holds every part, told apart by its part-id
//! cell array, and is split into components like a d3plot model
//! ([`super::parts`]; parts have no titles there, so they are named
//! `part-<id>`).
//!
//! The split is made once per run, from its first state (the rest shape
//! decides the quad diagonals), and applied to every state, so every state
//! of a component has the same connectivity. A cell whose `EROSION_STATUS`
//! is 0 is deleted (the animation file's deletion flag; 1 is alive).

use super::parts::{components, ModelComponents, PartInfo, PartSelection, ShellRef};
use super::ComponentState;
use crate::mesh::io::vtk_read::{parse_vtk, part_ids, VtkError, VtkModel};
use crate::mesh::io::{read_limited, IoError, DEFAULT_MAX_FILE_BYTES};
use std::path::{Path, PathBuf};

pub use super::layout::WHOLE_MODEL;

/// Why a whole-model state file cannot be read.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum ModelFileError {
    /// The file cannot be read: the file system failed, it is no regular
    /// file, or it is larger than the per-file limit.
    #[error(transparent)]
    File(#[from] IoError),
    /// The file is not legacy VTK as the reader understands it.
    #[error(transparent)]
    Vtk(#[from] VtkError),
    /// No cell array names the parts.
    #[error("{}: no part-id cell array (PART_ID) to split the model into components by", path.display())]
    NoPartIds { path: PathBuf },
    /// A part id is not an integer.
    #[error("{}: cell {cell} has part id {value}, not an integer", path.display())]
    BadPartId { path: PathBuf, cell: usize, value: f64 },
    /// The shells do not make components.
    #[error("{}: {source}", path.display())]
    Parts { path: PathBuf, source: super::parts::PartsError },
    /// A state has other points or cells than the run's first state.
    #[error("{}: {what}: {got}, the run's first state {} has {expected}", path.display(), first.display())]
    Mismatch { path: PathBuf, first: PathBuf, what: &'static str, got: usize, expected: usize },
}

/// The components of a whole-model run, made from its first state.
#[derive(Debug, Clone)]
pub struct ModelSplit {
    /// The state file they were made from.
    pub first: PathBuf,
    /// Points and cells of that file: every state must have the same.
    pub points: usize,
    /// Cells of that file.
    pub cells: usize,
    /// The largest state file read, in bytes (see
    /// [`crate::mesh::io::read_limited`]).
    pub max_file_bytes: u64,
    /// The components and the parts left out.
    pub components: ModelComponents,
}

/// Whether `path` is a whole-model state file in a run directory: a `.vtk`
/// name with a step number.
pub fn is_model_file(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("vtk")) && super::layout::step_number(path).is_some()
}

fn read(path: &Path, limit: u64) -> Result<VtkModel, ModelFileError> {
    let bytes = read_limited(path, limit)?;
    Ok(parse_vtk(&bytes, &path.display().to_string())?)
}

/// Parts and shells of a parsed file: part index per face from the
/// part-id array.
fn shells(model: &VtkModel, path: &Path) -> Result<(Vec<PartInfo>, Vec<ShellRef>), ModelFileError> {
    let (_, ids) = part_ids(model).ok_or_else(|| ModelFileError::NoPartIds { path: path.to_path_buf() })?;
    let mut parts: Vec<i64> = Vec::new();
    let mut part_of_cell = Vec::with_capacity(ids.len());
    for (cell, &v) in ids.iter().enumerate() {
        if v.fract() != 0.0 || !v.is_finite() || v.abs() > 9.0e15 {
            return Err(ModelFileError::BadPartId { path: path.to_path_buf(), cell, value: v });
        }
        part_of_cell.push(v as i64);
        parts.push(v as i64);
    }
    parts.sort_unstable();
    parts.dedup();
    let shells = model
        .faces
        .iter()
        .map(|f| {
            let id = part_of_cell.get(f.cell).copied().unwrap_or(0);
            let part = parts.binary_search(&id).unwrap_or(0) as u32;
            let mut nodes = f.nodes;
            if f.triangle {
                nodes[3] = nodes[2];
            }
            ShellRef { nodes, part }
        })
        .collect();
    Ok((parts.into_iter().map(|id| PartInfo { id, title: None }).collect(), shells))
}

/// Splits the run's first state file into components; state files of at
/// most [`DEFAULT_MAX_FILE_BYTES`] are read.
pub fn split(first: &Path, selection: &PartSelection) -> Result<ModelSplit, ModelFileError> {
    split_limited(first, selection, DEFAULT_MAX_FILE_BYTES)
}

/// [`split`] with another per-file limit, which [`read_state`] keeps to.
pub fn split_limited(first: &Path, selection: &PartSelection, limit: u64) -> Result<ModelSplit, ModelFileError> {
    let model = read(first, limit)?;
    let (parts, shells) = shells(&model, first)?;
    let components = components(&parts, &shells, &model.points, selection)
        .map_err(|source| ModelFileError::Parts { path: first.to_path_buf(), source })?;
    Ok(ModelSplit {
        first: first.to_path_buf(),
        points: model.points.len(),
        cells: model.num_cells,
        max_file_bytes: limit,
        components,
    })
}

/// Every component's shape in the state file `path`, by the run's split.
pub fn read_state(path: &Path, split: &ModelSplit) -> Result<Vec<ComponentState>, ModelFileError> {
    let model = read(path, split.max_file_bytes)?;
    let mismatch = |what, got, expected| ModelFileError::Mismatch {
        path: path.to_path_buf(),
        first: split.first.clone(),
        what,
        got,
        expected,
    };
    if model.points.len() != split.points {
        return Err(mismatch("points", model.points.len(), split.points));
    }
    if model.num_cells != split.cells {
        return Err(mismatch("cells", model.num_cells, split.cells));
    }
    // Deleted faces (by their cell's erosion flag), in face order as the
    // split's shells are.
    let erosion = model.cell_array("EROSION_STATUS").filter(|a| a.components == 1);
    let deleted: Vec<bool> = match erosion {
        Some(a) => model.faces.iter().map(|f| a.values.get(f.cell).is_some_and(|&v| v == 0.0)).collect(),
        None => Vec::new(),
    };
    let time = model.time().unwrap_or(f64::NAN);
    Ok(split
        .components
        .components
        .iter()
        .map(|c| {
            let positions = c.nodes.iter().map(|&n| model.points[n as usize]).collect();
            ComponentState { mesh: c.mesh(positions), time, deleted_area: c.deleted_area(&deleted) }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two parts: a unit quad (part 7) and a triangle (part 3), the second
    /// cell eroded when `eroded`.
    fn file(dir: &Path, name: &str, z: f64, eroded: bool) -> PathBuf {
        let text = format!(
            "# vtk DataFile Version 3.0\nvtk output\nASCII\nDATASET UNSTRUCTURED_GRID\nFIELD FieldData 1\n\
             TIME 1 1 double\n{z}\nPOINTS 6 float\n0 0 {z}\n1 0 {z}\n1 1 {z}\n0 1 {z}\n2 0 0\n2 1 0\n\
             CELLS 2 9\n4 0 1 2 3\n3 1 4 5\nCELL_TYPES 2\n9\n5\nCELL_DATA 2\nSCALARS PART_ID int 1\n\
             LOOKUP_TABLE default\n7\n3\nSCALARS EROSION_STATUS int 1\nLOOKUP_TABLE default\n1\n{}\n",
            if eroded { 0 } else { 1 }
        );
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn a_whole_model_file_splits_by_part_id_and_every_state_follows_the_first() {
        let dir = tempfile::tempdir().unwrap();
        let first = file(dir.path(), "crashA001.vtk", 0.0, false);
        let later = file(dir.path(), "crashA002.vtk", 0.5, true);
        assert!(is_model_file(&first) && !is_model_file(Path::new("notes.vtk")));
        let split = split(&first, &PartSelection::default()).unwrap();
        let names: Vec<&str> = split.components.components.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["part-3", "part-7"]);
        let states = read_state(&later, &split).unwrap();
        let quad = &states[1];
        assert_eq!(quad.mesh.faces, [[0, 1, 2], [0, 2, 3]]);
        assert_eq!(quad.mesh.positions[2], [1.0, 1.0, 0.5]);
        assert_eq!(quad.time, 0.5);
        assert_eq!(quad.deleted_area, 0.0);
        // The triangle's cell is eroded in the later state.
        assert_eq!(states[0].deleted_area, 1.0);
        assert_eq!(states[0].mesh.positions, [[1.0, 0.0, 0.5], [2.0, 0.0, 0.0], [2.0, 1.0, 0.0]]);
    }

    #[test]
    fn a_state_with_other_points_or_no_part_ids_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let first = file(dir.path(), "s1.vtk", 0.0, false);
        let split = split(&first, &PartSelection::default()).unwrap();
        let other = dir.path().join("s2.vtk");
        std::fs::write(
            &other,
            "# vtk DataFile Version 3.0\nx\nASCII\nDATASET UNSTRUCTURED_GRID\nPOINTS 3 float\n0 0 0\n1 0 0\n0 1 0\n\
             CELLS 1 4\n3 0 1 2\nCELL_TYPES 1\n5\n",
        )
        .unwrap();
        let e = read_state(&other, &split).unwrap_err().to_string();
        assert!(e.contains("s2.vtk") && e.contains("points: 3") && e.contains("has 6"), "{e}");
        let e = super::split(&other, &PartSelection::default()).unwrap_err().to_string();
        assert!(e.contains("s2.vtk") && e.contains("PART_ID"), "{e}");
    }

    #[test]
    fn whole_model_files_over_the_limit_are_refused_split_and_states_alike() {
        let dir = tempfile::tempdir().unwrap();
        let first = file(dir.path(), "s1.vtk", 0.0, false);
        let size = std::fs::metadata(&first).unwrap().len();
        let e = split_limited(&first, &PartSelection::default(), size - 1).unwrap_err();
        assert!(matches!(e, ModelFileError::File(IoError::TooLargeFile { .. })), "{e:?}");
        let split = split_limited(&first, &PartSelection::default(), size).unwrap();
        let later = dir.path().join("s2.vtk");
        std::fs::write(&later, format!("{}\n", std::fs::read_to_string(&first).unwrap())).unwrap();
        let e = read_state(&later, &split).unwrap_err().to_string();
        assert!(e.contains("s2.vtk") && e.contains("watch.max_file_mb"), "{e}");
    }
}
