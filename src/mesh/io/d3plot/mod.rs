//! LS-DYNA d3plot families: the model (nodes, four-node shells, parts) and
//! each state's nodal data, read while the solver is still appending.
//!
//! A family is the first member `d3plot` and the members `d3plot01`,
//! `d3plot02`, …, `d3plot100`, … (two or more digits, in numeric order, so
//! `d3plot100` follows `d3plot99`; `d3plot.bak` or `d3plotx` are not
//! members, see [`family_members`]). The first member holds the control
//! words and the geometry; the states follow it, in the first member right
//! after the geometry and in every later member from its first byte.
//!
//! # Layers
//!
//! - Pure parsing over bytes, every error starting with an `origin` label:
//!   [`parse_model`] / [`parse_model_prefix`] (control words, geometry,
//!   user ids, part titles) and [`StateScanner`] / [`list_states`] (which
//!   states of a family are complete, given the members' current sizes and
//!   a way to read their bytes).
//! - A thin file layer, [`D3plot`]: opens a family, finds new states with
//!   [`D3plot::refresh`], and reads only the byte ranges a request needs:
//!   a node subset's coordinates in ranges of nearby nodes (gaps under
//!   16 kB read through), a whole state's coordinates in 96 kB pieces, one
//!   positioned read each, converted without per-value allocation;
//!   [`D3plot::bytes_read`] counts every byte read.
//!
//! # Format notes
//!
//! Words are 4 bytes (single precision) or 8 (double precision), in either
//! byte order; both are detected as the first layout in which the file-type
//! word (word 11) is an LS-DYNA database type and NDIM (word 15) is 2 to 9;
//! the type must then be 1 (d3plot). A state is, in words:
//! the time, NGLBV global variables, the nodal arrays (coordinates when
//! IU = 1, then temperatures, heat flux, mass scaling, dT/dt, residual
//! forces and moments as IT / IDTDT announce them, then velocities when
//! IV = 1 and accelerations when IA = 1), NT3D thermal words per solid,
//! NV3D words per solid, NV3DT per thick shell, NV1D per beam, NV2D per
//! shell (rigid shells of the material type section have none), then the
//! deletion flags (MAXINT < 0: one per node; MAXINT <= -10000: one per
//! solid, thick shell, shell and beam, in that order). The end mark is the
//! float -999999.0.
//!
//! # The streaming rule
//!
//! A state is reported only when every one of its bytes is inside the
//! member's current size; nothing of a partial state is ever returned. A
//! member is scanned from where its states start (the end of the geometry
//! in the first member, byte 0 in the others), one state size at a time,
//! and is **finished** — no more states will come in it, scanning moves on
//! to the next member — when:
//!
//! 1. the word where the next state would start is the end mark -999999.0
//!    (LS-DYNA writes it when it closes a member, whether the run goes on in
//!    a new member or has ended); or
//! 2. a later member exists and what remains is shorter than one state or
//!    is zero padding (a whole state's worth of zero bytes). LS-DYNA closes
//!    a member before it creates the next one, so a later member's existence
//!    proves this one will not grow; the first member of a family whose
//!    states all live in later members is finished this way or by rule 1.
//!
//! Otherwise the member may still grow: the tail (a partial state, or
//! nothing yet) is left for the next [`D3plot::refresh`], which looks at the
//! sizes again and at members that appeared since. Zero padding without a
//! later member is also waited on rather than read as a state, because a
//! state of zeros is what a pre-extended or not yet flushed file looks
//! like. [`D3plot::ended`] is true when the last member present is finished
//! by its end mark: LS-DYNA has stopped writing *for now*; a run that goes
//! on opens another member, which the next refresh finds, so a caller that
//! must know the run is over should also look at the solver's log.
//!
//! # Refused features
//!
//! Anything in the header that would change the layout in a way this
//! reader does not implement is an [`D3plotError::Unsupported`] error
//! naming it, never a guess: FEMZIP compression ([`D3plotError::Femzip`]),
//! file types other than d3plot, 2D models (NDIM 2), packed connectivity
//! (NDIM 3), rigid road surfaces (NDIM 6, 7, 9), rigid body data (NDIM 8,
//! 9), 10-node solids (NEL8 < 0), SPH (NMSPH), airbag particles (NPEFG),
//! ALE materials (IALEMAT, NUMFLUID), CFD / multi-solver data (NCFDV1),
//! adaptive meshing (NADAPT), higher-order solids (NEL20, NEL27, NEL21P,
//! NEL15T, NEL20T, NEL40P, NEL64), contact penetration / energy nodal
//! output (PENOUT, ENGOUT), unknown IT / IDTDT / IU / IV / IA values and
//! 64-bit user ids in a single-precision file. Eight-node shells (NEL48)
//! are read as their four corner nodes.

mod control;
mod file;
mod geometry;
mod states;
#[cfg(test)]
mod tests;
pub mod write;

use std::path::PathBuf;

pub use file::{family_members, is_member_name, D3plot};
pub use geometry::{is_femzip, parse_model, parse_model_prefix};
pub use states::{list_states, state_coordinates, MemberEnd, MemberLen, StateList, StateScanner};

/// Why a d3plot family, or part of one, could not be read.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum D3plotError {
    /// A member is no regular file, or is larger than the per-file limit.
    #[error(transparent)]
    Member(Box<super::IoError>),
    /// The file system failed while opening or listing a member.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory concerned.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// Reading a byte range of a member failed (or the member shrank).
    #[error("{origin}: reading {len} bytes at byte {offset}: {source}")]
    Read {
        /// The member read (its path, or the label given to the parser).
        origin: String,
        /// Byte offset of the range in the member.
        offset: u64,
        /// Length of the range in bytes.
        len: u64,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The file is FEMZIP-compressed, which this reader does not decode.
    #[error("{origin}: FEMZIP-compressed d3plot is not supported (uncompress it with FEMZIP's tools first)")]
    Femzip {
        /// The file or label given to the parser.
        origin: String,
    },
    /// The control words are not those of a d3plot in any word size or
    /// byte order.
    #[error("{origin}: not a d3plot file: {reason}")]
    NotD3plot {
        /// The file or label given to the parser.
        origin: String,
        /// Which control words were looked for and did not fit, for a human.
        reason: String,
    },
    /// A section needs bytes beyond the end of the data. Where `needed` is
    /// at most the member's real size, the caller passed a prefix and can
    /// retry with more (see [`parse_model_prefix`]).
    #[error("{origin}: {what} at byte {offset} needs the data to reach byte {needed}, it has {len} bytes")]
    Truncated {
        /// The file or label given to the parser.
        origin: String,
        /// The section being read (`control words`, an array of a state, ...).
        what: String,
        /// Byte offset where the section starts.
        offset: u64,
        /// Byte offset the data must reach to hold the whole section.
        needed: u64,
        /// Bytes there are: the data given, or the member's real size where
        /// the section runs past it.
        len: u64,
    },
    /// The header announces something this reader does not implement.
    #[error("{origin}: unsupported d3plot feature: {feature}")]
    Unsupported {
        /// The file or label given to the parser.
        origin: String,
        /// The feature and the control word announcing it.
        feature: String,
    },
    /// A value in the file is impossible.
    #[error("{origin}: at byte {offset}: {what}")]
    Invalid {
        /// The file or label given to the parser.
        origin: String,
        /// Byte offset of the value in the member.
        offset: u64,
        /// What is wrong with it (naming the element or word).
        what: String,
    },
    /// The states carry no nodal coordinates (IU = 0).
    #[error("{origin}: the states carry no nodal coordinates (IU = 0); only the initial geometry has them")]
    NoCoordinates {
        /// The family's first member.
        origin: String,
    },
    /// A state index beyond the complete states found.
    #[error("{origin}: state {index} does not exist ({count} complete states)")]
    NoSuchState {
        /// The family's first member.
        origin: String,
        /// The 0-based state index asked for.
        index: usize,
        /// How many complete states there are.
        count: usize,
    },
    /// A node index beyond the model's nodes.
    #[error("{origin}: node index {node} is out of range (the model has {nodes} nodes)")]
    NodeOutOfRange {
        /// The family's first member.
        origin: String,
        /// The 0-based index asked for.
        node: u32,
        /// How many nodes the model has.
        nodes: usize,
    },
    /// The family changed under the reader in a way appending cannot
    /// explain (a member shrank or vanished, a member appeared before a
    /// known one): the run was restarted or rewritten; open it again.
    #[error("{origin}: the family was rewritten: {what}")]
    FamilyChanged {
        /// The member or family concerned.
        origin: String,
        /// What changed (a member gone, or shrunk from and to how many bytes).
        what: String,
    },
}

impl D3plotError {
    /// Whether the data ended before a section it needs: for a first
    /// member that the solver is still writing, opening again later may
    /// succeed; for a finished file it is truncated for good.
    pub fn is_truncated(&self) -> bool {
        matches!(self, D3plotError::Truncated { .. })
    }
}

/// Which deletion flags each state carries (from the sign of MAXINT).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Deletion {
    /// No deletion flags (MAXINT >= 0).
    None,
    /// One flag per node (MAXINT < 0, MDLOPT 1).
    Nodes,
    /// One flag per solid, thick shell, shell and beam (MAXINT <= -10000,
    /// MDLOPT 2).
    Elements,
}

/// Where each array of a state lies, in words from the state's first word
/// (the time).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StateLayout {
    /// Size of one state in words.
    pub words: u64,
    /// First global variable (always 1, right after the time).
    pub globals: u64,
    /// Nodal coordinates (3 per node), where IU = 1.
    pub coordinates: Option<u64>,
    /// Nodal temperatures (one per node, three with temperature layers),
    /// where IT announces them.
    pub temperatures: Option<u64>,
    /// Nodal velocities (3 per node), where IV = 1.
    pub velocities: Option<u64>,
    /// Nodal accelerations (3 per node), where IA = 1.
    pub accelerations: Option<u64>,
    /// First word of the solid element data.
    pub solids: u64,
    /// First word of the thick shell element data.
    pub thick_shells: u64,
    /// First word of the beam element data.
    pub beams: u64,
    /// First word of the shell element data.
    pub shells: u64,
    /// First deletion flag, where the file has them.
    pub deletion: Option<u64>,
}

/// The control words of a family, as far as a reader of shells and nodal
/// data needs them, and the state layout they imply.
#[derive(Debug, Clone, PartialEq)]
pub struct Control {
    /// Bytes per word: 4 (single precision) or 8 (double precision).
    pub word_size: usize,
    /// Byte order of every word: true for little-endian, false for big.
    pub little_endian: bool,
    /// The run's title (control words 0–9), trimmed.
    pub title: String,
    /// LS-DYNA's release text (word 13), trimmed.
    pub release: String,
    /// The database version word (word 14).
    pub version: f64,
    /// NDIM as written (4, or 5 with a material type section).
    pub ndim: i64,
    /// NUMNP: number of nodes.
    pub nodes: usize,
    /// NGLBV: global variables per state.
    pub global_vars: usize,
    /// IT: whether states carry nodal temperatures.
    pub has_temperatures: bool,
    /// IU: whether states carry nodal coordinates.
    pub has_coordinates: bool,
    /// IV: whether states carry nodal velocities.
    pub has_velocities: bool,
    /// IA: whether states carry nodal accelerations.
    pub has_accelerations: bool,
    /// Words per node in each state, all nodal arrays together.
    pub node_words: u64,
    /// NEL8: number of solids.
    pub solids: usize,
    /// NV3D: words per solid in each state.
    pub solid_vars: usize,
    /// NT3D: thermal words per solid in each state.
    pub solid_thermal_vars: usize,
    /// NELT: number of thick shells.
    pub thick_shells: usize,
    /// NV3DT: words per thick shell in each state.
    pub thick_shell_vars: usize,
    /// NEL2: number of beams.
    pub beams: usize,
    /// NV1D: words per beam in each state.
    pub beam_vars: usize,
    /// NEL4: number of four-node shells (eight-node shells included).
    pub shells: usize,
    /// NV2D: words per shell in each state.
    pub shell_vars: usize,
    /// NEL48: how many of the shells have eight nodes.
    pub eight_node_shells: usize,
    /// Shells of rigid materials, which have no state data (NUMRBE of the
    /// material type section; 0 without one).
    pub rigid_shells: usize,
    /// NEIPH: extra history variables per solid.
    pub solid_history_vars: usize,
    /// NEIPS: extra history variables per shell integration point.
    pub shell_history_vars: usize,
    /// Integration points through the shell thickness (|MAXINT|, less the
    /// deletion encoding).
    pub integration_points: usize,
    /// IOSHL(1..4) as written (1000 or 999: stresses, plastic strain,
    /// forces, extra variables written or not).
    pub ioshl: [i64; 4],
    /// Which deletion flags the states carry.
    pub deletion: Deletion,
    /// NARBS: words of the user id section (0: no user ids).
    pub numbering_words: usize,
    /// Number of parts (NMMAT, or the NUMMAT* sum where NMMAT is 0).
    pub parts: usize,
    /// Control words in all (64 plus the EXTRA count).
    pub header_words: usize,
    /// Where a state's arrays lie and its size.
    pub state: StateLayout,
    /// Words from the start of the first member to where its states start
    /// (control words, geometry, user ids, titles).
    pub geometry_words: u64,
}

impl Control {
    /// Size of one state in bytes.
    pub fn state_bytes(&self) -> u64 {
        self.state.words.saturating_mul(self.word_size as u64)
    }
}

/// A part (LS-DYNA material number) of the model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Part {
    /// The user part id where the file has user ids
    /// ([`Model::has_part_ids`]), else the 1-based material number.
    pub id: i64,
    /// The part's title from the title section, where the file has one.
    pub title: Option<String>,
}

/// A four-node shell; a triangle repeats its third node as its fourth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shell {
    /// The user element id, else the 1-based position among the shells.
    pub id: i64,
    /// Corner nodes, 0-based indices into [`Model::coordinates`].
    pub nodes: [u32; 4],
    /// The shell's part, a 0-based index into [`Model::parts`].
    pub part: u32,
}

impl Shell {
    /// Whether the shell is a degenerate quad (third node equals fourth),
    /// i.e. a triangle.
    pub fn is_triangle(&self) -> bool {
        self.nodes[2] == self.nodes[3]
    }
}

/// What the first member of a family describes: control words, nodes and
/// their initial coordinates, shells, parts and the other elements' counts.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// The control words and the state layout.
    pub control: Control,
    /// User node ids (1-based positions where the file has none).
    pub node_ids: Vec<i64>,
    /// Whether `node_ids` and the shell ids come from the file.
    pub has_user_ids: bool,
    /// Initial coordinates of every node.
    pub coordinates: Vec<[f64; 3]>,
    /// The four-node shells, in file order.
    pub shells: Vec<Shell>,
    /// The parts, indexed by material number - 1.
    pub parts: Vec<Part>,
    /// Whether the part ids are user part ids (else material numbers).
    pub has_part_ids: bool,
    /// Number of solids (read past, not kept).
    pub solids: usize,
    /// Number of thick shells (read past, not kept).
    pub thick_shells: usize,
    /// Number of beams (read past, not kept).
    pub beams: usize,
    /// Byte offset in the first member where its states would start.
    pub geometry_end: u64,
}

impl Model {
    /// How many shells are degenerate quads (triangles).
    pub fn triangle_count(&self) -> usize {
        self.shells.iter().filter(|s| s.is_triangle()).count()
    }
}

/// One complete state of a family and where it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateInfo {
    /// 0-based position among the family's states.
    pub index: usize,
    /// Simulation time (the state's first word).
    pub time: f64,
    /// Index of the member holding it (0 is the first member).
    pub member: usize,
    /// Byte offset of its first word in that member.
    pub offset: u64,
}
