//! A run written as an LS-DYNA d3plot family: its model split into
//! components ([`super::parts`]) and each complete state read as one
//! timestep of every component.
//!
//! The family is opened once its geometry is on disk; [`FamilyRun::refresh`]
//! finds the states completed since (the reader's rule: every byte of a
//! state written). Reading a component's state gathers only that
//! component's nodes' coordinates from the state, not the whole state.
//!
//! The rest shape of a component (what it is remeshed from, and what a
//! variant is measured on) is the first state in which none of its shells
//! is deleted; a family without deletion flags has its rest at state 0.

use super::parts::{components, ModelComponents, PartComponent, PartInfo, PartSelection, PartsError, ShellRef};
use super::{read_termination, ComponentState, Termination};
use crate::mesh::io::d3plot::{D3plot, D3plotError};
use std::path::{Path, PathBuf};

/// Why a d3plot run cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum FamilyError {
    /// The family itself (header, geometry, a state) cannot be read.
    #[error(transparent)]
    D3plot(#[from] D3plotError),
    /// Its shells do not make components.
    #[error("{}: {source}", path.display())]
    Parts {
        /// The family's first member.
        path: PathBuf,
        /// What is wrong with the shells.
        source: PartsError,
    },
    /// A state or component index beyond what the family has.
    #[error("{}: {what} {index} does not exist ({len} known)", path.display())]
    Index {
        /// The family's first member.
        path: PathBuf,
        /// "state" or "component".
        what: &'static str,
        /// The index asked for.
        index: usize,
        /// How many there are.
        len: usize,
    },
}

impl FamilyError {
    /// Whether the first member is only shorter than its header and
    /// geometry need: the solver is still writing it, and opening again
    /// later may succeed.
    pub fn is_incomplete(&self) -> bool {
        matches!(self, FamilyError::D3plot(D3plotError::Truncated { .. }))
    }
}

/// An open d3plot run.
pub struct FamilyRun {
    path: PathBuf,
    reader: D3plot,
    components: ModelComponents,
}

impl FamilyRun {
    /// Opens the family whose first member is `<dir>/d3plot` and splits its
    /// model into components by `selection`.
    pub fn open(dir: &Path, selection: &PartSelection) -> Result<Self, FamilyError> {
        Self::open_limited(dir, selection, crate::mesh::io::DEFAULT_MAX_FILE_BYTES)
    }

    /// [`FamilyRun::open`] with another per-member limit (see
    /// [`D3plot::open_limited`]).
    pub fn open_limited(dir: &Path, selection: &PartSelection, max_member: u64) -> Result<Self, FamilyError> {
        let path = dir.join(super::FAMILY_BASE);
        let mut reader = D3plot::open_limited(&path, max_member)?;
        reader.refresh()?;
        let model = reader.model();
        let parts: Vec<PartInfo> = model.parts.iter().map(|p| PartInfo { id: p.id, title: p.title.clone() }).collect();
        let shells: Vec<ShellRef> = model.shells.iter().map(|s| ShellRef { nodes: s.nodes, part: s.part }).collect();
        let components = components(&parts, &shells, &model.coordinates, selection)
            .map_err(|source| FamilyError::Parts { path: path.clone(), source })?;
        Ok(Self { path, reader, components })
    }

    /// Whether the model read at opening is final: a state is complete
    /// (so the geometry before it was), a later member exists (the first
    /// is closed), or the solver's log says it ended. Before that, a first
    /// member cut right after its elements parses as a model without part
    /// titles, and the daemon would name the components `part-<id>`.
    pub fn settled(&self) -> bool {
        !self.reader.states().is_empty() || self.reader.members().len() > 1 || self.termination().is_some()
    }

    /// The family's first member.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The components and the parts left out.
    pub fn components(&self) -> &ModelComponents {
        &self.components
    }

    /// Looks for states completed since the last call; returns how many
    /// there are now.
    pub fn refresh(&mut self) -> Result<usize, FamilyError> {
        self.reader.refresh()?;
        Ok(self.reader.states().len())
    }

    /// Complete states found so far.
    pub fn num_states(&self) -> usize {
        self.reader.states().len()
    }

    /// Simulation time of each complete state.
    pub fn times(&self) -> Vec<f64> {
        self.reader.states().iter().map(|s| s.time).collect()
    }

    /// Whether the solver has finished writing: a termination line in its
    /// log, or the end mark after the last state (taken as a normal end).
    /// The end mark alone is not proof while the solver may still open
    /// another member ([`FamilyRun::end_mark`]); the daemon waits a moment
    /// for one before it believes it, `cosma analyze` of a finished
    /// campaign need not.
    pub fn ended(&self) -> Option<Termination> {
        self.termination().or_else(|| self.end_mark().then_some(Termination::Normal))
    }

    /// The termination line of the solver's log (`d3hsp`, `messag`), if any.
    pub fn termination(&self) -> Option<Termination> {
        self.path.parent().and_then(read_termination)
    }

    /// Whether the last member present ends with the end mark. LS-DYNA
    /// writes it when it closes a member, also when it goes on in a new
    /// one, which it opens at once to write the next state.
    pub fn end_mark(&self) -> bool {
        self.reader.ended()
    }

    /// Bytes read from the family so far (geometry and states).
    pub fn bytes_read(&self) -> u64 {
        self.reader.bytes_read()
    }

    fn component(&self, index: usize) -> Result<&PartComponent, FamilyError> {
        self.components.components.get(index).ok_or(FamilyError::Index {
            path: self.path.clone(),
            what: "component",
            index,
            len: self.components.components.len(),
        })
    }

    /// Component `component`'s shape in state `state`.
    pub fn read(&self, state: usize, component: usize) -> Result<ComponentState, FamilyError> {
        let c = self.component(component)?;
        let states = self.reader.states();
        let info = states.get(state).ok_or(FamilyError::Index {
            path: self.path.clone(),
            what: "state",
            index: state,
            len: states.len(),
        })?;
        let positions = self.reader.read_coordinates(state, &c.nodes)?;
        let deleted_area = match self.reader.read_shell_deletion(state)? {
            Some(deleted) => c.deleted_area(&deleted),
            None => 0.0,
        };
        Ok(ComponentState { mesh: c.mesh(positions), time: info.time, deleted_area })
    }

    /// The state a component's rest shape is taken from: the first in
    /// which none of its shells is deleted (state 0 without deletion
    /// flags). None before any such state is complete.
    pub fn rest_state(&self, component: usize) -> Result<Option<usize>, FamilyError> {
        let c = self.component(component)?;
        for state in 0..self.reader.states().len() {
            match self.reader.read_shell_deletion(state)? {
                Some(deleted) if c.deleted_area(&deleted) > 0.0 => continue,
                _ => return Ok(Some(state)),
            }
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::io::d3plot::write::{FamilyWriter, PartOut, ShellModel, ShellOut, WriteOptions};

    /// One quad (part 5, "Panel") and one triangle (part 9).
    fn model() -> ShellModel {
        ShellModel {
            title: "t".into(),
            node_ids: vec![1, 2, 3, 4, 5],
            coordinates: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.0, 0.0]],
            shells: vec![
                ShellOut { id: 1, nodes: [0, 1, 2, 3], part: 0 },
                ShellOut { id: 2, nodes: [1, 4, 2, 2], part: 1 },
            ],
            parts: vec![PartOut { id: 5, title: "Panel".into() }, PartOut { id: 9, title: "Tab".into() }],
        }
    }

    #[test]
    fn a_family_is_settled_once_a_state_is_complete_and_reads_its_components() {
        let dir = tempfile::tempdir().unwrap();
        let m = model();
        let mut w = FamilyWriter::create(dir.path(), &m, &WriteOptions::default()).unwrap();
        let mut run = FamilyRun::open(dir.path(), &PartSelection::default()).unwrap();
        assert!(!run.settled(), "geometry only: the titles may still be coming");
        let moved: Vec<[f64; 3]> = m.coordinates.iter().map(|p| [p[0], p[1], 0.5]).collect();
        w.append_state(0.0, &m.coordinates, None).unwrap();
        w.append_state(0.25, &moved, Some(&[false, true])).unwrap();
        assert_eq!(run.refresh().unwrap(), 2);
        assert!(run.settled());
        let names: Vec<&str> = run.components().components.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["panel", "tab"]);
        let tab = run.read(1, 1).unwrap();
        assert_eq!(tab.time, 0.25);
        assert_eq!(tab.deleted_area, 1.0);
        assert_eq!(tab.mesh.positions[0], [1.0, 0.0, 0.5]);
        assert_eq!(run.read(1, 0).unwrap().deleted_area, 0.0);
        // The tab's rest is the first state without its shell deleted.
        assert_eq!(run.rest_state(1).unwrap(), Some(0));
        assert!(run.ended().is_none());
        w.finish().unwrap();
        run.refresh().unwrap();
        assert_eq!(run.ended(), Some(Termination::Normal), "the end mark, without a log");
        assert!(matches!(run.read(2, 0), Err(FamilyError::Index { what: "state", .. })));
    }
}
