//! LS-DYNA d3plot families of a shell model, written the way the solver
//! writes them: cosma's demo and tests generate their crash campaigns with
//! this module so that the daemon watches real solver output, state by state.
//!
//! The files are single precision (4-byte words), little endian, laid out as
//! the LS-DYNA Database Manual describes the d3plot and as LS-DYNA R7–R9
//! files look (`shared/data/d3plot/`); lasso-python reads them back.
//!
//! # Control words (64 words, no extra words)
//!
//! Title (10 words), run time stamp, FILETYPE 1 (d3plot, 4-byte ids), release
//! `R920` and version 960.0 as LS-DYNA R9 writes them, NDIM 4 (connectivity
//! unpacked and no material type section: what LS-DYNA writes for a model
//! without rigid materials), NUMNP, ICODE 6, NGLBV = 6 + 7·NMMAT (kinetic,
//! internal and total energy, the 3 velocity components, then per part
//! internal and kinetic energy, 3 velocity components, mass and hourglass
//! energy: LS-DYNA's count when there are no rigid walls), IT 0, IU 1 (current
//! coordinates in every state), IV 0 or 1 ([`WriteOptions::velocities`]),
//! IA 0, NEL8 = NEL2 = NELT = 0, NEL4 and NUMMAT4 = NMMAT (every part is a
//! shell part), NV2D and NEIPS from [`ShellVariables`], MAXINT (written as
//! −(MAXINT + 10000) when element deletion flags are on: MDLOPT 2), NARBS,
//! IOSHL1–4 (1000 where stresses, plastic strain, resultants, thickness and
//! energy are written, else 0), INN 1 (LS-DYNA's default, invariant numbering
//! off), IDTDT 0 (readers infer ISTRN from NV2D, as they must for LS-DYNA's
//! R7 files, `simple_d3plot`).
//! NV3D, NV1D and NV3DT get LS-DYNA's values for the chosen output although
//! there are no solids, beams or thick shells.
//!
//! # Geometry
//!
//! Coordinates (3·NUMNP), shells (4 one-based node numbers and a one-based
//! part number each; a triangle repeats its third node), the user ids (NARBS
//! words: the 16-word header with NSORT negative because part ids follow,
//! node ids, shell ids, then the part ids twice, in definition order and
//! sorted (the same list here), and the cross reference 1..NMMAT), the end
//! mark −999999.0, the part
//! titles (type 90001: count, then id and 18 words of title per part) and a
//! second end mark, exactly as `d3plot_solid_int` has them. The NARBS
//! pointers hold the one-based word address of each id block in the file;
//! readers use only the sign of NSORT and the counts.
//!
//! Parts are written in ascending id order (the part number of a shell is
//! the rank of its part's id), so that the three part-id arrays are the same
//! sorted list and every reader's reading of them (lasso-python takes the
//! first as "part number → id") gives the same ids whatever order the model
//! lists its parts in.
//!
//! # States
//!
//! Each state is one contiguous block written with one call: time, NGLBV
//! globals, coordinates, velocities (IV = 1), NV2D words per shell (per
//! integration point stresses, plastic strain and history variables, then 8
//! resultants, thickness and two element variables, 12 strains, internal
//! energy: the Database Manual's order), one deletion flag per shell (1.0
//! alive, 0.0 deleted) when MDLOPT is 2. The shell words carry the thickness
//! from [`WriteOptions::shell_thickness`] and zeros; the globals carry kinetic
//! energies and velocities derived from the velocities (unit mass per shell).
//!
//! # Family members
//!
//! `d3plot` holds the control words and the geometry; by default nothing
//! else, like the LS-DYNA files in `shared/data/d3plot/`, and the states start
//! in `d3plot01` ([`WriteOptions::states_in_first_member`] puts them right
//! behind the geometry instead). A member holds whole states only. When the
//! next state would make a member larger than
//! [`WriteOptions::member_words`] (LS-DYNA's `x=` family size: 7 × 262144
//! words by default), the member is closed and the state starts the next one.
//! A state larger than the limit gets a member of its own. Members are named
//! `d3plot01` … `d3plot99`, `d3plot100`, … (two digits at least, as LS-DYNA
//! names them).
//!
//! # End marks and padding
//!
//! Every member that holds states is closed with the end mark −999999.0 when
//! the next member starts and when [`FamilyWriter::finish`] ends the run, and
//! then zero-padded to a multiple of 512 words ([`WriteOptions::block_padding`]),
//! as each member of an LS-DYNA family is. The end mark in every member
//! matters: lasso-python counts the states of a member from the position of
//! its last non-zero byte, so a member ending in a state whose last words are
//! zero (a deleted last shell, zero shell words) would lose that state without
//! the mark behind it. The geometry-only `d3plot` ends with the end mark that
//! closes the part titles and gets no second one.
//!
//! While the run goes on, the open member ends at its last complete state,
//! without an end mark: a watcher counts complete states from the member's
//! size (lasso-python reads such a member too), and an end mark says that the
//! member is closed. That the run is over shows in `d3hsp`:
//! [`write_normal_termination`] and [`write_error_termination`] add the lines
//! LS-DYNA ends a run with. Dropping a [`FamilyWriter`] without `finish`
//! leaves the family as a killed solver leaves it.

use std::collections::HashMap;
use std::fmt;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// Bytes per word: the family is single precision.
pub const WORD_BYTES: u64 = 4;
/// The end mark LS-DYNA writes behind the geometry, the part titles and the
/// last state of a member.
pub const END_MARK: f32 = -999_999.0;
/// LS-DYNA's unit of family member size: its `x=` factor counts these words.
pub const FAMILY_SIZE_UNIT_WORDS: u64 = 262_144;
/// LS-DYNA's default `x=` factor.
pub const DEFAULT_SIZE_FACTOR: u64 = 7;
/// The `d3hsp` line of a run that ended normally (LS-DYNA spaces the letters).
pub const NORMAL_TERMINATION: &str = " N o r m a l    t e r m i n a t i o n";
/// The `d3hsp` line of a run that ended with an error.
pub const ERROR_TERMINATION: &str = " E r r o r   t e r m i n a t i o n";

const CONTROL_WORDS: usize = 64;
/// LS-DYNA writes its files in blocks of this many words.
const BLOCK_WORDS: u64 = 512;
const NARBS_HEADER_WORDS: usize = 16;
const TITLE_WORDS: usize = 10;
const PART_TITLE_WORDS: usize = 18;
const PART_TITLES_TYPE: i32 = 90_001;
/// MAXINT is offset by this (and negated) when element deletion flags follow.
const DELETION_OFFSET: u32 = 10_000;
const GLOBALS_BASE: usize = 6;
const GLOBALS_PER_PART: usize = 7;
/// IOSHL value of an output that is on for shells (and solids).
const IOSHL_ON: i32 = 1000;
/// Largest id or count a 4-byte integer word holds.
const MAX_WORD: i64 = i32::MAX as i64;

/// A shell model to write: the geometry of the family.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ShellModel {
    /// The run's title (at most 40 printable ASCII characters).
    pub title: String,
    /// User id of each node (1..=2³¹−1, unique).
    pub node_ids: Vec<i64>,
    /// Initial coordinates, one per node id.
    pub coordinates: Vec<[f64; 3]>,
    /// The four-node shells, written in this order.
    pub shells: Vec<ShellOut>,
    /// The parts the shells refer to by index.
    pub parts: Vec<PartOut>,
}

/// One four-node shell; a triangle has `nodes[2] == nodes[3]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShellOut {
    /// User id (1..=2³¹−1, unique).
    pub id: i64,
    /// Zero-based node indices.
    pub nodes: [u32; 4],
    /// Index into [`ShellModel::parts`].
    pub part: u32,
}

/// One part (material) of [`ShellModel::parts`], with its user id and heading.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PartOut {
    /// User id (1..=2³¹−1, unique).
    pub id: i64,
    /// Heading (at most 72 printable ASCII characters).
    pub title: String,
}

/// Which words each shell carries per state (LS-DYNA's
/// `*DATABASE_EXTENT_BINARY` choices); [`ShellVariables::words`] is NV2D.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShellVariables {
    /// Integration points written per shell (MAXINT, 1..=9999).
    pub integration_points: u32,
    /// History variables per integration point (NEIPS).
    pub history_variables: u32,
    /// Six stresses per integration point (IOSHL1).
    pub stress: bool,
    /// Effective plastic strain per integration point (IOSHL2).
    pub plastic_strain: bool,
    /// Eight force and moment resultants (IOSHL3).
    pub resultants: bool,
    /// Thickness, two element variables and internal energy (IOSHL4).
    pub thickness_and_energy: bool,
    /// Inner and outer strain tensors, 12 words (ISTRN).
    pub strain: bool,
}

impl ShellVariables {
    /// LS-DYNA's default output: 3 integration points with stresses and
    /// plastic strain, resultants, thickness and energy (NV2D 33).
    pub const LSDYNA_DEFAULT: Self = Self {
        integration_points: 3,
        history_variables: 0,
        stress: true,
        plastic_strain: true,
        resultants: true,
        thickness_and_energy: true,
        strain: false,
    };

    /// No shell words at all (NV2D 0): geometry and deletion only.
    pub const NONE: Self = Self {
        integration_points: 3,
        history_variables: 0,
        stress: false,
        plastic_strain: false,
        resultants: false,
        thickness_and_energy: false,
        strain: false,
    };

    /// Words per integration point.
    fn layer_words(&self) -> u64 {
        6 * u64::from(self.stress) + u64::from(self.plastic_strain) + u64::from(self.history_variables)
    }

    /// Words per shell and state (NV2D).
    pub fn words(&self) -> u64 {
        u64::from(self.integration_points) * self.layer_words()
            + 8 * u64::from(self.resultants)
            + 4 * u64::from(self.thickness_and_energy)
            + 12 * u64::from(self.strain)
    }

    /// Words per thick shell and state as LS-DYNA counts them (NV3DT).
    fn thick_shell_words(&self) -> u64 {
        u64::from(self.integration_points) * self.layer_words() + 12 * u64::from(self.strain)
    }
}

impl Default for ShellVariables {
    fn default() -> Self {
        Self::LSDYNA_DEFAULT
    }
}

/// How the family is written.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WriteOptions {
    /// Node velocities in every state (IV 1), derived by [`FamilyWriter`]
    /// from successive coordinates.
    pub velocities: bool,
    /// One deletion flag per shell in every state (MDLOPT 2).
    pub deletion_flags: bool,
    /// The per-shell state words.
    pub shell_variables: ShellVariables,
    /// Largest member size in words, end mark and padding included (a lone
    /// state larger than this still gets a member).
    pub member_words: u64,
    /// Write the first states behind the geometry in `d3plot` instead of
    /// starting them in `d3plot01`.
    pub states_in_first_member: bool,
    /// Zero-pad every closed member to a multiple of 512 words, as LS-DYNA does.
    pub block_padding: bool,
    /// Control word 10, the run's start in seconds since 1970 (LS-DYNA writes
    /// the wall clock; a fixed value keeps the bytes reproducible).
    pub run_timestamp: u32,
    /// The thickness word of every shell (when thickness is written).
    pub shell_thickness: f32,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self {
            velocities: true,
            deletion_flags: true,
            shell_variables: ShellVariables::LSDYNA_DEFAULT,
            member_words: DEFAULT_SIZE_FACTOR * FAMILY_SIZE_UNIT_WORDS,
            states_in_first_member: false,
            block_padding: true,
            run_timestamp: 0,
            shell_thickness: 1.0,
        }
    }
}

impl WriteOptions {
    /// The member size LS-DYNA uses for the command-line factor `x=factor`.
    pub fn with_size_factor(mut self, factor: u64) -> Self {
        self.member_words = factor.saturating_mul(FAMILY_SIZE_UNIT_WORDS);
        self
    }
}

/// One state for [`encode_state`].
#[derive(Debug, Clone, Copy)]
pub struct StateOut<'a> {
    /// Simulation time, in the model's unit: finite in single precision and
    /// later than the previous state's.
    pub time: f64,
    /// Current coordinates, one per node.
    pub coordinates: &'a [[f64; 3]],
    /// Node velocities (zeros when absent); they feed the global energies
    /// and are written when [`WriteOptions::velocities`] is on.
    pub velocities: Option<&'a [[f64; 3]]>,
    /// Which shells are deleted (all alive when absent); needs
    /// [`WriteOptions::deletion_flags`].
    pub deleted: Option<&'a [bool]>,
}

/// The kind of entity an id belongs to, for error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Entity {
    /// The id is one of the model's node ids.
    Node,
    /// The id is one of its shell element ids.
    Shell,
    /// The id is one of its part ids.
    Part,
}

impl fmt::Display for Entity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Entity::Node => "node",
            Entity::Shell => "shell",
            Entity::Part => "part",
        })
    }
}

/// Why a family (or one of its parts) could not be written.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum WriteError {
    /// The file system failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// The model has no nodes.
    #[error("the model has no nodes")]
    NoNodes,
    /// Node ids and coordinates differ in number.
    #[error("{ids} node ids for {coordinates} node coordinates")]
    NodeCountMismatch { ids: usize, coordinates: usize },
    /// An id is not a positive 4-byte integer.
    #[error("{entity} {index} (zero-based): id {id} is not in 1..={max}")]
    IdOutOfRange { entity: Entity, index: usize, id: i64, max: i64 },
    /// Two entities share an id.
    #[error("{entity} id {id} is used twice (at zero-based {first} and {second})")]
    DuplicateId { entity: Entity, id: i64, first: usize, second: usize },
    /// A coordinate or velocity is not finite in single precision.
    #[error("node {node_id}: {what} {value} is not a finite single-precision number")]
    NonFinite { what: &'static str, node_id: i64, value: f64 },
    /// A shell refers to a node that does not exist.
    #[error("shell {shell_id}: node index {node} is out of range ({nodes} nodes)")]
    ShellNodeOutOfRange { shell_id: i64, node: u32, nodes: usize },
    /// A shell refers to a part that does not exist.
    #[error("shell {shell_id}: part index {part} is out of range ({parts} parts)")]
    ShellPartOutOfRange { shell_id: i64, part: u32, parts: usize },
    /// A shell repeats a corner other than a triangle's third one.
    #[error("shell {shell_id}: nodes {nodes:?} repeat a corner (only nodes[2] == nodes[3], a triangle, may)")]
    DegenerateShell { shell_id: i64, nodes: [u32; 4] },
    /// A title does not fit its words.
    #[error("{what}: title has {len} characters, {max} fit")]
    TitleTooLong { what: String, len: usize, max: usize },
    /// A title holds something other than printable ASCII.
    #[error("{what}: title {title:?} holds a character other than printable ASCII")]
    TitleNotAscii { what: String, title: String },
    /// A state's array has the wrong length.
    #[error("state at time {time}: {got} {what} for {expected}")]
    StateLength { time: f64, what: &'static str, expected: usize, got: usize },
    /// A state's time is not finite in single precision.
    #[error("state time {time} is not a finite single-precision number")]
    NonFiniteTime { time: f64 },
    /// States must come in increasing time.
    #[error("state time {time} does not follow the previous state's time {previous}")]
    TimeNotIncreasing { previous: f64, time: f64 },
    /// Deletion flags were given for a family written without them.
    #[error("deletion flags given, but the family is written without them (WriteOptions::deletion_flags)")]
    DeletionFlagsDisabled,
    /// An option is out of range.
    #[error("invalid write option: {reason}")]
    InvalidOption { reason: &'static str },
    /// A count or word address does not fit a 4-byte integer.
    #[error("the model is too large for a single-precision d3plot: {what}")]
    TooLarge { what: &'static str },
    /// A family member from an earlier run is in the way.
    #[error("{}: a d3plot family member is already there", path.display())]
    MemberExists { path: PathBuf },
    /// An earlier write failed, so the open member is incomplete.
    #[error("an earlier write failed; the family cannot be continued")]
    Failed,
}

/// The name of family member `index`: `d3plot`, `d3plot01`, …, `d3plot99`,
/// `d3plot100`, ….
pub fn member_name(index: u32) -> String {
    if index == 0 {
        "d3plot".to_owned()
    } else {
        format!("d3plot{index:02}")
    }
}

/// Words of one state of this model under these options.
pub fn state_words(model: &ShellModel, options: &WriteOptions) -> u64 {
    state_words_of(model.node_ids.len() as u64, model.shells.len() as u64, model.parts.len() as u64, options)
}

/// Bytes of one state (what a test cuts files at).
pub fn state_bytes(model: &ShellModel, options: &WriteOptions) -> u64 {
    state_words(model, options) * WORD_BYTES
}

/// Bytes of the control words and geometry, end marks included: where
/// the first state starts when it follows the geometry in `d3plot`.
pub fn header_and_geometry_bytes(model: &ShellModel) -> u64 {
    geometry_words_of(model.node_ids.len() as u64, model.shells.len() as u64, model.parts.len() as u64) * WORD_BYTES
}

/// The control words and geometry of the family, as `d3plot` starts.
pub fn encode_header_and_geometry(model: &ShellModel, options: &WriteOptions) -> Result<Vec<u8>, WriteError> {
    let layout = Layout::new(model, options)?;
    let mut out = Vec::new();
    layout.encode_geometry(model, options, &mut out)?;
    Ok(out)
}

/// One state as it is written to a member (no end mark).
pub fn encode_state(model: &ShellModel, options: &WriteOptions, state: &StateOut<'_>) -> Result<Vec<u8>, WriteError> {
    let layout = Layout::new(model, options)?;
    let mut out = Vec::new();
    layout.encode_state(options, state, &mut out)?;
    Ok(out)
}

/// Writes a whole family: geometry, the states (all shells alive), end mark.
/// Returns the members in order.
pub fn write_family(
    dir: &Path,
    model: &ShellModel,
    states: &[(f64, Vec<[f64; 3]>)],
    options: &WriteOptions,
) -> Result<Vec<PathBuf>, WriteError> {
    let mut writer = FamilyWriter::create(dir, model, options)?;
    for (time, coordinates) in states {
        writer.append_state(*time, coordinates, None)?;
    }
    writer.finish()
}

fn state_words_of(nodes: u64, shells: u64, parts: u64, options: &WriteOptions) -> u64 {
    let node_words = 3 * nodes * (1 + u64::from(options.velocities));
    let shell_words = shells * (options.shell_variables.words() + u64::from(options.deletion_flags));
    1 + globals_of(parts) + node_words + shell_words
}

fn globals_of(parts: u64) -> u64 {
    GLOBALS_BASE as u64 + GLOBALS_PER_PART as u64 * parts
}

fn narbs_of(nodes: u64, shells: u64, parts: u64) -> u64 {
    NARBS_HEADER_WORDS as u64 + nodes + shells + 3 * parts
}

fn geometry_words_of(nodes: u64, shells: u64, parts: u64) -> u64 {
    let titles = if parts == 0 { 0 } else { 2 + (1 + PART_TITLE_WORDS as u64) * parts + 1 };
    CONTROL_WORDS as u64 + 3 * nodes + 5 * shells + narbs_of(nodes, shells, parts) + 1 + titles
}

/// Rounds a member's size up to LS-DYNA's block size.
fn padded(bytes: u64, padding: bool) -> u64 {
    if padding {
        bytes.div_ceil(BLOCK_WORDS * WORD_BYTES) * BLOCK_WORDS * WORD_BYTES
    } else {
        bytes
    }
}

fn put_i32(out: &mut Vec<u8>, value: i32) {
    out.extend_from_slice(&value.to_le_bytes());
}

fn put_f32(out: &mut Vec<u8>, value: f32) {
    out.extend_from_slice(&value.to_le_bytes());
}

/// Text in `words` words, space padded (titles were checked to fit).
fn put_text(out: &mut Vec<u8>, text: &str, words: usize) {
    let width = words * WORD_BYTES as usize;
    let bytes = &text.as_bytes()[..text.len().min(width)];
    out.extend_from_slice(bytes);
    out.resize(out.len() + (width - bytes.len()), b' ');
}

/// A count or address as a 4-byte integer word.
fn int_word(value: u64, what: &'static str) -> Result<i32, WriteError> {
    i32::try_from(value).map_err(|_| WriteError::TooLarge { what })
}

fn check_title(title: &str, what: impl Fn() -> String, words: usize) -> Result<(), WriteError> {
    if !title.bytes().all(|b| (0x20..=0x7e).contains(&b)) {
        return Err(WriteError::TitleNotAscii { what: what(), title: title.to_owned() });
    }
    let max = words * WORD_BYTES as usize;
    if title.len() > max {
        return Err(WriteError::TitleTooLong { what: what(), len: title.len(), max });
    }
    Ok(())
}

fn check_ids(entity: Entity, ids: impl ExactSizeIterator<Item = i64>) -> Result<(), WriteError> {
    let mut seen: HashMap<i64, usize> = HashMap::with_capacity(ids.len());
    for (index, id) in ids.enumerate() {
        if !(1..=MAX_WORD).contains(&id) {
            return Err(WriteError::IdOutOfRange { entity, index, id, max: MAX_WORD });
        }
        if let Some(first) = seen.insert(id, index) {
            return Err(WriteError::DuplicateId { entity, id, first, second: index });
        }
    }
    Ok(())
}

fn check_options(options: &WriteOptions) -> Result<(), WriteError> {
    let points = options.shell_variables.integration_points;
    if points == 0 || points >= DELETION_OFFSET {
        // 0 reads as "3" to lasso-python; 10000 and up collide with the
        // deletion encoding of MAXINT.
        return Err(WriteError::InvalidOption { reason: "shell integration points must be in 1..=9999" });
    }
    if options.member_words == 0 {
        return Err(WriteError::InvalidOption { reason: "member_words must be positive" });
    }
    if !options.shell_thickness.is_finite() {
        return Err(WriteError::InvalidOption { reason: "shell_thickness must be finite" });
    }
    Ok(())
}

/// Everything about the model a state needs, checked once.
#[derive(Debug)]
struct Layout {
    node_ids: Vec<i64>,
    shell_nodes: Vec<[u32; 4]>,
    /// Part number (zero-based rank of the part's id) of each shell.
    shell_part: Vec<u32>,
    /// Model part indices in ascending id order.
    part_order: Vec<usize>,
    /// Shells per part, in part-number order.
    part_shells: Vec<u32>,
    narbs: u64,
    geometry_words: u64,
    state_words: u64,
    globals: usize,
    /// One shell's state words, as bytes.
    shell_record: Vec<u8>,
}

impl Layout {
    fn new(model: &ShellModel, options: &WriteOptions) -> Result<Self, WriteError> {
        check_options(options)?;
        let nodes = model.node_ids.len();
        if nodes == 0 {
            return Err(WriteError::NoNodes);
        }
        if model.coordinates.len() != nodes {
            return Err(WriteError::NodeCountMismatch { ids: nodes, coordinates: model.coordinates.len() });
        }
        check_title(&model.title, || "model".to_owned(), TITLE_WORDS)?;
        check_ids(Entity::Node, model.node_ids.iter().copied())?;
        check_ids(Entity::Shell, model.shells.iter().map(|s| s.id))?;
        check_ids(Entity::Part, model.parts.iter().map(|p| p.id))?;
        for part in &model.parts {
            check_title(&part.title, || format!("part {}", part.id), PART_TITLE_WORDS)?;
        }

        let (n, e, p) = (nodes as u64, model.shells.len() as u64, model.parts.len() as u64);
        // Every count and NARBS pointer must fit a word; the pointers reach
        // past the id blocks, the farthest point of the geometry they name.
        int_word(geometry_words_of(n, e, p) + 1, "geometry word addresses")?;
        int_word(globals_of(p), "global variables")?;
        int_word(options.shell_variables.words(), "words per shell")?;

        let mut part_order: Vec<usize> = (0..model.parts.len()).collect();
        part_order.sort_unstable_by_key(|&i| model.parts[i].id);
        let mut rank = vec![0u32; model.parts.len()];
        for (r, &i) in part_order.iter().enumerate() {
            // p fits a word, checked above.
            rank[i] = r as u32;
        }

        let mut shell_nodes = Vec::with_capacity(model.shells.len());
        let mut shell_part = Vec::with_capacity(model.shells.len());
        let mut part_shells = vec![0u32; model.parts.len()];
        for shell in &model.shells {
            if let Some(&node) = shell.nodes.iter().find(|&&k| k as usize >= nodes) {
                return Err(WriteError::ShellNodeOutOfRange { shell_id: shell.id, node, nodes });
            }
            let [a, b, c, d] = shell.nodes;
            let corners_distinct = a != b && a != c && b != c && a != d && b != d;
            if !corners_distinct {
                return Err(WriteError::DegenerateShell { shell_id: shell.id, nodes: shell.nodes });
            }
            let Some(&r) = rank.get(shell.part as usize) else {
                return Err(WriteError::ShellPartOutOfRange {
                    shell_id: shell.id,
                    part: shell.part,
                    parts: model.parts.len(),
                });
            };
            shell_nodes.push(shell.nodes);
            shell_part.push(r);
            part_shells[r as usize] += 1;
        }

        let vars = &options.shell_variables;
        let mut shell_record = Vec::new();
        for _ in 0..vars.integration_points {
            for _ in 0..vars.layer_words() {
                put_f32(&mut shell_record, 0.0);
            }
        }
        if vars.resultants {
            for _ in 0..8 {
                put_f32(&mut shell_record, 0.0);
            }
        }
        if vars.thickness_and_energy {
            put_f32(&mut shell_record, options.shell_thickness);
            put_f32(&mut shell_record, 0.0);
            put_f32(&mut shell_record, 0.0);
        }
        if vars.strain {
            for _ in 0..12 {
                put_f32(&mut shell_record, 0.0);
            }
        }
        if vars.thickness_and_energy {
            put_f32(&mut shell_record, 0.0);
        }

        Ok(Self {
            node_ids: model.node_ids.clone(),
            shell_nodes,
            shell_part,
            part_order,
            part_shells,
            narbs: narbs_of(n, e, p),
            geometry_words: geometry_words_of(n, e, p),
            state_words: state_words_of(n, e, p, options),
            globals: globals_of(p) as usize,
            shell_record,
        })
    }

    fn nodes(&self) -> usize {
        self.node_ids.len()
    }

    fn shells(&self) -> usize {
        self.shell_nodes.len()
    }

    fn parts(&self) -> usize {
        self.part_order.len()
    }

    fn encode_control_words(&self, model: &ShellModel, options: &WriteOptions, out: &mut Vec<u8>) {
        let vars = &options.shell_variables;
        let ioshl = |on: bool| if on { IOSHL_ON } else { 0 };
        let maxint = if options.deletion_flags {
            -((vars.integration_points + DELETION_OFFSET) as i32)
        } else {
            vars.integration_points as i32
        };
        // Counts were checked to fit a word in `Layout::new`.
        let (n, e, p) = (self.nodes() as i32, self.shells() as i32, self.parts() as i32);
        put_text(out, &model.title, TITLE_WORDS);
        let words: [i32; CONTROL_WORDS - TITLE_WORDS] = [
            options.run_timestamp as i32,     // 10 run time
            1,                                // 11 FILETYPE: d3plot, 4-byte ids
            0,                                // 12 source version
            i32::from_le_bytes(*b"R920"),     // 13 release
            960.0f32.to_bits() as i32,        // 14 version (a float)
            4,                                // 15 NDIM
            n,                                // 16 NUMNP
            6,                                // 17 ICODE
            self.globals as i32,              // 18 NGLBV
            0,                                // 19 IT
            1,                                // 20 IU
            i32::from(options.velocities),    // 21 IV
            0,                                // 22 IA
            0,                                // 23 NEL8
            0,                                // 24 NUMMAT8
            0,                                // 25 NUMDS
            0,                                // 26 NUMST
            7,                                // 27 NV3D
            0,                                // 28 NEL2
            0,                                // 29 NUMMAT2
            6,                                // 30 NV1D
            e,                                // 31 NEL4
            p,                                // 32 NUMMAT4
            vars.words() as i32,              // 33 NV2D
            0,                                // 34 NEIPH
            vars.history_variables as i32,    // 35 NEIPS
            maxint,                           // 36 MAXINT
            0,                                // 37 NMSPH
            0,                                // 38 NGPSPH
            self.narbs as i32,                // 39 NARBS
            0,                                // 40 NELT
            0,                                // 41 NUMMATT
            vars.thick_shell_words() as i32,  // 42 NV3DT
            ioshl(vars.stress),               // 43 IOSHL1
            ioshl(vars.plastic_strain),       // 44 IOSHL2
            ioshl(vars.resultants),           // 45 IOSHL3
            ioshl(vars.thickness_and_energy), // 46 IOSHL4
            0,                                // 47 IALEMAT
            0,                                // 48 NCFDV1
            0,                                // 49 NCFDV2
            0,                                // 50 NADAPT
            p,                                // 51 NMMAT
            0,                                // 52 NUMFLUID
            1,                                // 53 INN
            0,                                // 54 NPEFG
            0,                                // 55 NEL48
            0,                                // 56 IDTDT
            0,                                // 57 EXTRA
            0,
            0,
            0,
            0,
            0,
            0,
        ];
        for word in words {
            put_i32(out, word);
        }
    }

    fn encode_geometry(&self, model: &ShellModel, options: &WriteOptions, out: &mut Vec<u8>) -> Result<(), WriteError> {
        out.clear();
        out.reserve_exact((self.geometry_words * WORD_BYTES) as usize);
        self.encode_control_words(model, options, out);

        put_node_vectors(out, &model.coordinates, &self.node_ids, "initial coordinate")?;
        for (nodes, &part) in self.shell_nodes.iter().zip(&self.shell_part) {
            for &k in nodes {
                // Node indices are below NUMNP, which fits a word.
                put_i32(out, k as i32 + 1);
            }
            put_i32(out, part as i32 + 1);
        }

        // User ids. Addresses are one-based words from the file's start.
        let (n, e, p) = (self.nodes() as u64, self.shells() as u64, self.parts() as u64);
        let node_ids_at = CONTROL_WORDS as u64 + 3 * n + 5 * e + NARBS_HEADER_WORDS as u64 + 1;
        let shell_ids_at = node_ids_at + n;
        let part_ids_at = shell_ids_at + e;
        let address = |a: u64| int_word(a, "geometry word addresses");
        let header = [
            -address(node_ids_at)?,        // NSORT, negative: part ids follow
            address(shell_ids_at)?,        // NSRH (no solids)
            address(shell_ids_at)?,        // NSRB (no beams)
            address(shell_ids_at)?,        // NSRS
            address(part_ids_at)?,         // NSRT (no thick shells)
            n as i32,                      // NSORTD
            0,                             // NSRHD
            0,                             // NSRBD
            e as i32,                      // NSRSD
            0,                             // NSRTD
            address(part_ids_at + p)?,     // NSRMA
            address(part_ids_at)?,         // NSRMU
            address(part_ids_at + 2 * p)?, // NSRMP
            p as i32,                      // NSRTM
            0,                             // NUMRBS
            p as i32,                      // NMMAT
        ];
        for word in header {
            put_i32(out, word);
        }
        for &id in &self.node_ids {
            // Ids were checked to be in 1..=i32::MAX.
            put_i32(out, id as i32);
        }
        for shell in &model.shells {
            put_i32(out, shell.id as i32);
        }
        for _ in 0..2 {
            for &i in &self.part_order {
                put_i32(out, model.parts[i].id as i32);
            }
        }
        for number in 1..=p {
            put_i32(out, number as i32);
        }

        put_f32(out, END_MARK);
        if p > 0 {
            put_i32(out, PART_TITLES_TYPE);
            put_i32(out, p as i32);
            for &i in &self.part_order {
                put_i32(out, model.parts[i].id as i32);
                put_text(out, &model.parts[i].title, PART_TITLE_WORDS);
            }
            put_f32(out, END_MARK);
        }
        debug_assert_eq!(out.len() as u64, self.geometry_words * WORD_BYTES);
        Ok(())
    }

    /// Encodes one state into `out`.
    fn encode_state(&self, options: &WriteOptions, state: &StateOut<'_>, out: &mut Vec<u8>) -> Result<(), WriteError> {
        let time = state.time;
        let length = |what: &'static str, expected: usize, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(WriteError::StateLength { time, what, expected, got })
            }
        };
        length("coordinates", self.nodes(), state.coordinates.len())?;
        if let Some(v) = state.velocities {
            length("velocities", self.nodes(), v.len())?;
        }
        if let Some(d) = state.deleted {
            if !options.deletion_flags {
                return Err(WriteError::DeletionFlagsDisabled);
            }
            length("deletion flags", self.shells(), d.len())?;
        }
        let time32 = time as f32;
        if !time32.is_finite() {
            return Err(WriteError::NonFiniteTime { time });
        }

        out.clear();
        out.reserve_exact((self.state_words * WORD_BYTES) as usize);
        put_f32(out, time32);
        for value in self.globals(state.velocities) {
            put_f32(out, value as f32);
        }
        put_node_vectors(out, state.coordinates, &self.node_ids, "coordinate")?;
        if options.velocities {
            match state.velocities {
                Some(v) => put_node_vectors(out, v, &self.node_ids, "velocity")?,
                None => out.resize(out.len() + self.nodes() * 3 * WORD_BYTES as usize, 0),
            }
        }
        if !self.shell_record.is_empty() {
            for _ in 0..self.shells() {
                out.extend_from_slice(&self.shell_record);
            }
        }
        if options.deletion_flags {
            match state.deleted {
                Some(deleted) => {
                    out.extend(deleted.iter().flat_map(|&gone| (if gone { 0.0f32 } else { 1.0 }).to_le_bytes()))
                }
                None => out.extend(std::iter::repeat_n(1.0f32.to_le_bytes(), self.shells()).flatten()),
            }
        }
        debug_assert_eq!(out.len() as u64, self.state_words * WORD_BYTES);
        Ok(())
    }

    /// The NGLBV global words: energies and velocities with unit mass per
    /// shell, a shell moving with the mean velocity of its corners. They are
    /// informative only (no reader's layout depends on them), so velocities
    /// beyond single precision are let through here as infinite energies.
    fn globals(&self, velocities: Option<&[[f64; 3]]>) -> Vec<f64> {
        let parts = self.parts();
        let mut kinetic = vec![0.0f64; parts];
        let mut momentum = vec![[0.0f64; 3]; parts];
        if let Some(v) = velocities {
            for (nodes, &part) in self.shell_nodes.iter().zip(&self.shell_part) {
                let corners: &[u32] = if nodes[2] == nodes[3] { &nodes[..3] } else { nodes };
                let mut mean = [0.0f64; 3];
                for &k in corners {
                    for (m, x) in mean.iter_mut().zip(v[k as usize]) {
                        *m += x;
                    }
                }
                let count = corners.len() as f64;
                mean.iter_mut().for_each(|m| *m /= count);
                let part = part as usize;
                kinetic[part] += 0.5 * mean.iter().map(|m| m * m).sum::<f64>();
                for (p, m) in momentum[part].iter_mut().zip(mean) {
                    *p += m;
                }
            }
        }
        let total_mass = self.shells() as f64;
        let total_kinetic: f64 = kinetic.iter().sum();
        let mut global_velocity = [0.0f64; 3];
        if total_mass > 0.0 {
            for m in &momentum {
                for (g, x) in global_velocity.iter_mut().zip(m) {
                    *g += x / total_mass;
                }
            }
        }
        let mut words = Vec::with_capacity(self.globals);
        words.extend([total_kinetic, 0.0, total_kinetic]);
        words.extend(global_velocity);
        words.extend(std::iter::repeat_n(0.0, parts)); // part internal energy
        words.extend(kinetic.iter().copied());
        for (m, &count) in momentum.iter().zip(&self.part_shells) {
            let mass = f64::from(count.max(1));
            words.extend(m.iter().map(|x| x / mass));
        }
        words.extend(self.part_shells.iter().map(|&c| f64::from(c))); // part mass
        words.extend(std::iter::repeat_n(0.0, parts)); // part hourglass energy
        words
    }
}

/// Node vectors as single-precision words. Finiteness is gathered over the
/// whole array and the culprit looked up only on failure, which keeps the
/// loop free of early exits (it is most of a state's encoding time).
fn put_node_vectors(
    out: &mut Vec<u8>,
    vectors: &[[f64; 3]],
    node_ids: &[i64],
    what: &'static str,
) -> Result<(), WriteError> {
    let start = out.len();
    out.resize(start + vectors.len() * 3 * WORD_BYTES as usize, 0);
    let mut finite = true;
    for (words, v) in out[start..].chunks_exact_mut(3 * WORD_BYTES as usize).zip(vectors) {
        for (word, &x) in words.chunks_exact_mut(WORD_BYTES as usize).zip(v) {
            let value = x as f32;
            finite &= value.is_finite();
            word.copy_from_slice(&value.to_le_bytes());
        }
    }
    if finite {
        return Ok(());
    }
    // An f64 beyond the f32 range becomes infinite, so the f32 is checked.
    let bad = vectors.iter().zip(node_ids).find_map(|(v, &node_id)| {
        v.iter().find(|&&x| !(x as f32).is_finite()).map(|&value| WriteError::NonFinite { what, node_id, value })
    });
    Err(bad.unwrap_or(WriteError::NonFinite { what, node_id: 0, value: f64::NAN }))
}

/// The member being written.
#[derive(Debug)]
struct OpenMember {
    file: File,
    path: PathBuf,
    bytes: u64,
    states: u64,
}

/// Writes a d3plot family state by state, as a running solver appends it.
#[derive(Debug)]
pub struct FamilyWriter {
    dir: PathBuf,
    options: WriteOptions,
    layout: Layout,
    open: Option<OpenMember>,
    next_member: u32,
    members: Vec<PathBuf>,
    buffer: Vec<u8>,
    previous_time: Option<f64>,
    previous_coordinates: Vec<[f64; 3]>,
    velocities: Vec<[f64; 3]>,
    states: u64,
    failed: bool,
}

impl FamilyWriter {
    /// Checks the model, creates `dir` if needed and writes `d3plot` with the
    /// control words and geometry (closed at once unless the states go there
    /// too). Refuses to mix with a family already in `dir`.
    pub fn create(dir: &Path, model: &ShellModel, options: &WriteOptions) -> Result<Self, WriteError> {
        let layout = Layout::new(model, options)?;
        let io_error = |path: &Path| {
            let path = path.to_owned();
            move |source| WriteError::Io { path, source }
        };
        fs::create_dir_all(dir).map_err(io_error(dir))?;
        for entry in fs::read_dir(dir).map_err(io_error(dir))? {
            let entry = entry.map_err(io_error(dir))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if let Some(number) = name.strip_prefix("d3plot") {
                if number.bytes().all(|b| b.is_ascii_digit()) {
                    return Err(WriteError::MemberExists { path: entry.path() });
                }
            }
        }

        let mut buffer = Vec::new();
        layout.encode_geometry(model, options, &mut buffer)?;
        let mut writer = Self {
            dir: dir.to_owned(),
            options: *options,
            layout,
            open: None,
            next_member: 0,
            members: Vec::new(),
            buffer: Vec::new(),
            previous_time: None,
            previous_coordinates: Vec::new(),
            velocities: Vec::new(),
            states: 0,
            failed: false,
        };
        writer.open_member()?;
        writer.write_to_open(&buffer)?;
        if !options.states_in_first_member {
            writer.close_member()?;
        }
        writer.buffer = buffer;
        Ok(writer)
    }

    /// Appends one state (all shells alive when `deleted` is `None`): encoded
    /// whole, then written with one call and flushed, in a new member when
    /// the open one would outgrow [`WriteOptions::member_words`]. Velocities
    /// are the coordinate change since the previous state over the time step
    /// (zero for the first state).
    pub fn append_state(
        &mut self,
        time: f64,
        coordinates: &[[f64; 3]],
        deleted: Option<&[bool]>,
    ) -> Result<(), WriteError> {
        if self.failed {
            return Err(WriteError::Failed);
        }
        if !(time as f32).is_finite() {
            return Err(WriteError::NonFiniteTime { time });
        }
        if coordinates.len() != self.layout.nodes() {
            return Err(WriteError::StateLength {
                time,
                what: "coordinates",
                expected: self.layout.nodes(),
                got: coordinates.len(),
            });
        }
        self.velocities.clear();
        match self.previous_time {
            Some(previous) if time <= previous => return Err(WriteError::TimeNotIncreasing { previous, time }),
            Some(previous) => {
                let dt = time - previous;
                self.velocities.extend(
                    coordinates
                        .iter()
                        .zip(&self.previous_coordinates)
                        .map(|(c, p)| [(c[0] - p[0]) / dt, (c[1] - p[1]) / dt, (c[2] - p[2]) / dt]),
                );
            }
            None => self.velocities.resize(coordinates.len(), [0.0; 3]),
        }
        let state = StateOut { time, coordinates, velocities: Some(&self.velocities), deleted };
        let mut buffer = std::mem::take(&mut self.buffer);
        let encoded = self.layout.encode_state(&self.options, &state, &mut buffer);
        let written = encoded.and_then(|()| self.write_state(&buffer));
        self.buffer = buffer;
        written?;

        self.previous_time = Some(time);
        self.previous_coordinates.clear();
        self.previous_coordinates.extend_from_slice(coordinates);
        self.states += 1;
        Ok(())
    }

    /// Ends the run: closes the open member with the end mark (and padding)
    /// and returns every member in order.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, WriteError> {
        if self.failed {
            return Err(WriteError::Failed);
        }
        if self.open.is_some() {
            self.close_member()?;
        }
        Ok(std::mem::take(&mut self.members))
    }

    /// The members written or opened so far, in order.
    pub fn members(&self) -> &[PathBuf] {
        &self.members
    }

    /// States appended so far, over every member.
    pub fn states_written(&self) -> u64 {
        self.states
    }

    /// Bytes of one state, the same for every state of the family (its
    /// words times [`WORD_BYTES`]).
    pub fn state_bytes(&self) -> u64 {
        self.layout.state_words * WORD_BYTES
    }

    /// Bytes of the control words and geometry at the start of `d3plot`.
    pub fn header_and_geometry_bytes(&self) -> u64 {
        self.layout.geometry_words * WORD_BYTES
    }

    fn write_state(&mut self, state: &[u8]) -> Result<(), WriteError> {
        let limit = self.options.member_words.saturating_mul(WORD_BYTES);
        let padding = self.options.block_padding;
        if let Some(open) = &self.open {
            // A member with states (or `d3plot`, whose geometry stands alone)
            // takes the state only if it still fits with its end mark.
            let may_move_on = open.states > 0 || self.members.len() == 1;
            let needed = padded(open.bytes + state.len() as u64 + WORD_BYTES, padding);
            if may_move_on && needed > limit {
                self.close_member()?;
            }
        }
        if self.open.is_none() {
            self.open_member()?;
        }
        self.write_to_open(state)?;
        if let Some(open) = &mut self.open {
            open.states += 1;
        }
        Ok(())
    }

    fn open_member(&mut self) -> Result<(), WriteError> {
        let path = self.dir.join(member_name(self.next_member));
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|source| WriteError::Io { path: path.clone(), source })?;
        self.next_member += 1;
        self.members.push(path.clone());
        self.open = Some(OpenMember { file, path, bytes: 0, states: 0 });
        Ok(())
    }

    fn write_to_open(&mut self, bytes: &[u8]) -> Result<(), WriteError> {
        let Some(open) = &mut self.open else { return Ok(()) };
        let result = open.file.write_all(bytes).and_then(|()| open.file.flush());
        match result {
            Ok(()) => {
                open.bytes += bytes.len() as u64;
                Ok(())
            }
            Err(source) => {
                self.failed = true;
                Err(WriteError::Io { path: open.path.clone(), source })
            }
        }
    }

    /// End mark (when the member holds states), padding, close.
    fn close_member(&mut self) -> Result<(), WriteError> {
        let Some(open) = &self.open else { return Ok(()) };
        let mut tail = Vec::new();
        if open.states > 0 {
            put_f32(&mut tail, END_MARK);
        }
        let end = open.bytes + tail.len() as u64;
        tail.resize(tail.len() + (padded(end, self.options.block_padding) - end) as usize, 0);
        self.write_to_open(&tail)?;
        self.open = None;
        Ok(())
    }
}

/// Appends to `dir/d3hsp` the lines LS-DYNA ends a normal run with: the
/// termination time message and ` N o r m a l    t e r m i n a t i o n`
/// followed by the date (mm/dd/yy hh:mm:ss, here in UTC). Returns the path.
pub fn write_normal_termination(dir: &Path) -> Result<PathBuf, WriteError> {
    let text = format!("\n *** termination time reached ***\n\n{NORMAL_TERMINATION}{:>36}\n", date_stamp());
    append_d3hsp(dir, &text)
}

/// Appends to `dir/d3hsp` an error message (` *** Error …`, continuation
/// lines indented as LS-DYNA indents them) and
/// ` E r r o r   t e r m i n a t i o n` with the date. Returns the path.
pub fn write_error_termination(dir: &Path, message: &str) -> Result<PathBuf, WriteError> {
    let mut text = String::from("\n *** Error ");
    for (i, line) in message.lines().enumerate() {
        if i > 0 {
            text.push_str("\n     ");
        }
        text.push_str(line);
    }
    text.push_str(&format!("\n\n{ERROR_TERMINATION}{:>39}\n", date_stamp()));
    append_d3hsp(dir, &text)
}

fn append_d3hsp(dir: &Path, text: &str) -> Result<PathBuf, WriteError> {
    let path = dir.join("d3hsp");
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut file| file.write_all(text.as_bytes()))
        .map_err(|source| WriteError::Io { path: path.clone(), source })?;
    Ok(path)
}

/// Now as LS-DYNA stamps its messages: `mm/dd/yy hh:mm:ss`.
fn date_stamp() -> String {
    let seconds = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format_stamp(seconds)
}

fn format_stamp(seconds: u64) -> String {
    let (days, of_day) = (seconds / 86_400, seconds % 86_400);
    let (year, month, day) = civil_date(days);
    format!("{month:02}/{day:02}/{:02} {:02}:{:02}:{:02}", year % 100, of_day / 3600, of_day % 3600 / 60, of_day % 60)
}

/// Gregorian (year, month, day) of a day count since 1970-01-01, through
/// 400-year eras of 146097 days.
fn civil_date(days: u64) -> (u64, u64, u64) {
    let z = days + 719_468; // days since 0000-03-01
    let era = z / 146_097;
    let day_of_era = z % 146_097;
    let year_of_era = (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let shifted_month = (5 * day_of_year + 2) / 153; // 0 = March
    let day = day_of_year - (153 * shifted_month + 2) / 5 + 1;
    let month = if shifted_month < 10 { shifted_month + 3 } else { shifted_month - 9 };
    let year = year_of_era + era * 400 + u64::from(month <= 2);
    (year, month, day)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plate of `nx` × `ny` quads, the first `triangles` of them split in
    /// two; parts listed out of id order (the right half is part 20, the left
    /// part 1000).
    fn plate(nx: usize, ny: usize, triangles: usize) -> ShellModel {
        let mut model = ShellModel { title: "plate".to_owned(), ..ShellModel::default() };
        for j in 0..=ny {
            for i in 0..=nx {
                model.node_ids.push(100 + 3 * (j * (nx + 1) + i) as i64);
                model.coordinates.push([i as f64, j as f64, 0.0]);
            }
        }
        model.parts = vec![
            PartOut { id: 1000, title: "left half".to_owned() },
            PartOut { id: 20, title: "right half".to_owned() },
        ];
        let node = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
        let mut next_id = 7;
        for j in 0..ny {
            for i in 0..nx {
                let part = u32::from(i >= nx / 2);
                let (a, b, c, d) = (node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1));
                if model.shells.len() < 2 * triangles && j == 0 {
                    model.shells.push(ShellOut { id: next_id, nodes: [a, b, c, c], part });
                    model.shells.push(ShellOut { id: next_id + 1, nodes: [a, c, d, d], part });
                    next_id += 2;
                } else {
                    model.shells.push(ShellOut { id: next_id, nodes: [a, b, c, d], part });
                    next_id += 1;
                }
            }
        }
        model
    }

    fn moved(model: &ShellModel, t: f64) -> Vec<[f64; 3]> {
        model.coordinates.iter().map(|c| [c[0], c[1] + 0.5 * t, (c[0] * t).sin()]).collect()
    }

    fn word(bytes: &[u8], index: usize) -> i32 {
        i32::from_le_bytes(bytes[4 * index..4 * index + 4].try_into().unwrap())
    }

    fn float(bytes: &[u8], index: usize) -> f32 {
        f32::from_le_bytes(bytes[4 * index..4 * index + 4].try_into().unwrap())
    }

    #[test]
    fn control_words_describe_the_sections() {
        let model = plate(6, 4, 2);
        let options = WriteOptions::default();
        let bytes = encode_header_and_geometry(&model, &options).unwrap();
        let (n, e, p) = (model.node_ids.len(), model.shells.len(), model.parts.len());
        assert_eq!(&bytes[..5], b"plate");
        assert_eq!(word(&bytes, 11), 1);
        assert_eq!(word(&bytes, 15), 4);
        assert_eq!(word(&bytes, 16) as usize, n);
        assert_eq!(word(&bytes, 18) as usize, 6 + 7 * p);
        assert_eq!((word(&bytes, 20), word(&bytes, 21), word(&bytes, 22)), (1, 1, 0));
        assert_eq!(word(&bytes, 31) as usize, e);
        assert_eq!(word(&bytes, 33), 33);
        assert_eq!(word(&bytes, 36), -10_003);
        assert_eq!(word(&bytes, 51) as usize, p);
        let narbs = word(&bytes, 39) as usize;
        assert_eq!(narbs, 16 + n + e + 3 * p);

        let shells_at = 64 + 3 * n;
        let narbs_at = shells_at + 5 * e;
        let titles_at = narbs_at + narbs + 1;
        assert_eq!(bytes.len(), 4 * (titles_at + 2 + 19 * p + 1));
        assert_eq!(bytes.len() as u64, header_and_geometry_bytes(&model));
        assert_eq!(float(&bytes, 64 + 3), model.coordinates[1][0] as f32);
        // Shell 0 is a triangle of the left part, id 1000, the second by id.
        let s = model.shells[0];
        let written: Vec<i32> = (0..5).map(|k| word(&bytes, shells_at + k)).collect();
        let expected = [s.nodes[0] as i32 + 1, s.nodes[1] as i32 + 1, s.nodes[2] as i32 + 1, s.nodes[3] as i32 + 1, 2];
        assert_eq!(written, expected);
        assert!(word(&bytes, narbs_at) < 0);
        assert_eq!(word(&bytes, narbs_at + 5) as usize, n);
        assert_eq!(word(&bytes, narbs_at + 8) as usize, e);
        assert_eq!(word(&bytes, narbs_at + 16), 100);
        assert_eq!(word(&bytes, narbs_at + 16 + n) as i64, model.shells[0].id);
        let parts_at = narbs_at + 16 + n + e;
        let part_words: Vec<i32> = (0..6).map(|k| word(&bytes, parts_at + k)).collect();
        assert_eq!(part_words, [20, 1000, 20, 1000, 1, 2]);
        assert_eq!(float(&bytes, titles_at - 1), END_MARK);
        assert_eq!((word(&bytes, titles_at), word(&bytes, titles_at + 1)), (90_001, 2));
        assert_eq!(word(&bytes, titles_at + 2), 20);
        assert_eq!(&bytes[4 * (titles_at + 3)..4 * (titles_at + 3) + 12], b"right half  ");
        assert_eq!(float(&bytes, bytes.len() / 4 - 1), END_MARK);
    }

    #[test]
    fn state_holds_what_the_header_says() {
        let model = plate(6, 4, 2);
        let (n, e, p) = (model.node_ids.len(), model.shells.len(), model.parts.len());
        let coordinates = moved(&model, 0.25);
        let velocities = vec![[1.0, 0.0, 0.0]; n];
        let mut deleted = vec![false; e];
        deleted[e - 1] = true;
        let vars = ShellVariables { history_variables: 2, strain: true, ..ShellVariables::LSDYNA_DEFAULT };
        let options = WriteOptions { shell_variables: vars, shell_thickness: 1.5, ..WriteOptions::default() };
        let state =
            StateOut { time: 0.25, coordinates: &coordinates, velocities: Some(&velocities), deleted: Some(&deleted) };
        let bytes = encode_state(&model, &options, &state).unwrap();
        let nv2d = 3 * (6 + 1 + 2) + 8 + 4 + 12;
        assert_eq!(vars.words(), nv2d as u64);
        let globals = 6 + 7 * p;
        assert_eq!(bytes.len(), 4 * (1 + globals + 6 * n + nv2d * e + e));
        assert_eq!(bytes.len() as u64, state_bytes(&model, &options));
        assert_eq!(float(&bytes, 0), 0.25);
        assert_eq!(float(&bytes, 1), 0.5 * e as f32); // kinetic energy, unit masses
        assert_eq!(float(&bytes, 4), 1.0); // x velocity
        let coords_at = 1 + globals;
        assert_eq!(float(&bytes, coords_at + 3 * 5 + 2), coordinates[5][2] as f32);
        assert_eq!(float(&bytes, coords_at + 3 * n), 1.0);
        let shells_at = coords_at + 6 * n;
        assert_eq!(float(&bytes, shells_at + 3 * 9 + 8), 1.5); // thickness after the layers and resultants
        let flags_at = shells_at + nv2d * e;
        assert_eq!(float(&bytes, flags_at), 1.0);
        assert_eq!(float(&bytes, flags_at + e - 1), 0.0);

        let bare = WriteOptions {
            velocities: false,
            deletion_flags: false,
            shell_variables: ShellVariables::NONE,
            ..WriteOptions::default()
        };
        let state = StateOut { time: 1.0, coordinates: &coordinates, velocities: None, deleted: None };
        assert_eq!(encode_state(&model, &bare, &state).unwrap().len(), 4 * (1 + globals + 3 * n));
        let header = encode_header_and_geometry(&model, &bare).unwrap();
        assert_eq!((word(&header, 21), word(&header, 33), word(&header, 36)), (0, 0, 3));
    }

    #[test]
    fn member_names_follow_lsdyna() {
        assert_eq!(member_name(0), "d3plot");
        assert_eq!(member_name(1), "d3plot01");
        assert_eq!(member_name(99), "d3plot99");
        assert_eq!(member_name(100), "d3plot100");
        assert_eq!(member_name(1234), "d3plot1234");
    }

    #[test]
    fn streaming_appends_whole_states_and_closes_members_with_end_marks() {
        let dir = tempfile::tempdir().unwrap();
        let model = plate(8, 5, 3);
        let options = WriteOptions { member_words: 1 << 20, ..WriteOptions::default() };
        let mut writer = FamilyWriter::create(dir.path(), &model, &options).unwrap();
        let geometry = std::fs::read(dir.path().join("d3plot")).unwrap();
        assert_eq!(geometry.len() % 2048, 0);
        let encoded = encode_header_and_geometry(&model, &options).unwrap();
        assert_eq!(&geometry[..encoded.len()], encoded.as_slice());
        assert_eq!(encoded.len() as u64, writer.header_and_geometry_bytes());
        assert!(geometry[writer.header_and_geometry_bytes() as usize..].iter().all(|&b| b == 0));

        let member = dir.path().join("d3plot01");
        for k in 0..3u64 {
            let t = 0.1 * (k + 1) as f64;
            let mut deleted = vec![false; model.shells.len()];
            deleted[0] = k > 0;
            writer.append_state(t, &moved(&model, t), Some(&deleted)).unwrap();
            assert_eq!(std::fs::metadata(&member).unwrap().len(), (k + 1) * writer.state_bytes());
        }
        let members = writer.finish().unwrap();
        assert_eq!(members, [dir.path().join("d3plot"), member.clone()]);
        let bytes = std::fs::read(&member).unwrap();
        let state = 3 * state_bytes(&model, &options) as usize;
        assert_eq!(bytes.len() % 2048, 0);
        assert_eq!(float(&bytes, state / 4), END_MARK);
        assert!(bytes[state + 4..].iter().all(|&b| b == 0));
        // Each state ends with the shells' deletion flags: the first shell is
        // alive in the first state and deleted from the second on.
        let (words, e) = (state_words(&model, &options) as usize, model.shells.len());
        assert_eq!(float(&bytes, words), 0.2f32);
        assert_eq!(float(&bytes, words - e), 1.0);
        assert_eq!(float(&bytes, 2 * words - e), 0.0);
        assert_eq!(float(&bytes, 2 * words - e + 1), 1.0);
    }

    #[test]
    fn a_writer_dropped_without_finish_leaves_no_end_mark() {
        let dir = tempfile::tempdir().unwrap();
        let model = plate(3, 3, 0);
        let options = WriteOptions { states_in_first_member: true, ..WriteOptions::default() };
        let mut writer = FamilyWriter::create(dir.path(), &model, &options).unwrap();
        writer.append_state(0.0, &model.coordinates, None).unwrap();
        writer.append_state(0.5, &moved(&model, 0.5), None).unwrap();
        let (geometry, state) = (writer.header_and_geometry_bytes(), writer.state_bytes());
        drop(writer);
        let bytes = std::fs::read(dir.path().join("d3plot")).unwrap();
        assert_eq!(bytes.len() as u64, geometry + 2 * state);
        assert_eq!(float(&bytes, (geometry / WORD_BYTES) as usize), 0.0);
        assert_eq!(float(&bytes, ((geometry + state) / WORD_BYTES) as usize), 0.5);
        assert_ne!(float(&bytes, bytes.len() / 4 - 1), END_MARK);
    }

    #[test]
    fn a_member_is_split_at_the_limit() {
        assert_eq!(WriteOptions::default().member_words, 1_835_008);
        assert_eq!(WriteOptions::default().with_size_factor(100).member_words, 26_214_400);

        let dir = tempfile::tempdir().unwrap();
        let model = plate(4, 3, 1);
        let base = WriteOptions { block_padding: false, states_in_first_member: true, ..WriteOptions::default() };
        let state = state_words(&model, &base);
        let geometry = header_and_geometry_bytes(&model) / WORD_BYTES;
        // d3plot: geometry and two states with the end mark, exactly; later
        // members two states each.
        let options = WriteOptions { member_words: geometry + 2 * state + 1, ..base };
        let times: Vec<f64> = (1..=7).map(|k| k as f64).collect();
        let states: Vec<(f64, Vec<[f64; 3]>)> = times.iter().map(|&t| (t, moved(&model, t))).collect();
        let members = write_family(dir.path(), &model, &states, &options).unwrap();
        let names: Vec<String> =
            members.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(names, ["d3plot", "d3plot01", "d3plot02", "d3plot03"]);
        let sizes: Vec<u64> = members.iter().map(|p| std::fs::metadata(p).unwrap().len() / WORD_BYTES).collect();
        assert_eq!(sizes, [geometry + 2 * state + 1, 2 * state + 1, 2 * state + 1, state + 1]);
        assert!(sizes.iter().all(|&s| s <= options.member_words));

        // With padding the padded size counts, and a state larger than the
        // limit gets a member of its own.
        let dir = tempfile::tempdir().unwrap();
        let options = WriteOptions { member_words: 1, ..WriteOptions::default() };
        let members = write_family(dir.path(), &model, &states[..2], &options).unwrap();
        assert_eq!(members.len(), 3);
    }

    #[test]
    fn members_past_99_get_three_digits() {
        let dir = tempfile::tempdir().unwrap();
        let model = plate(1, 1, 0);
        let options = WriteOptions { member_words: 1, block_padding: false, ..WriteOptions::default() };
        let states: Vec<(f64, Vec<[f64; 3]>)> = (1..=100).map(|k| (k as f64, moved(&model, k as f64))).collect();
        let members = write_family(dir.path(), &model, &states, &options).unwrap();
        assert_eq!(members.len(), 101);
        assert!(dir.path().join("d3plot99").is_file());
        assert_eq!(members[100], dir.path().join("d3plot100"));
        let last = std::fs::read(&members[100]).unwrap();
        assert_eq!(float(&last, 0), 100.0);
        assert_eq!(last.len() as u64, state_bytes(&model, &options) + WORD_BYTES);
    }

    #[test]
    fn invalid_input_is_refused_with_what_is_wrong() {
        let options = WriteOptions::default();
        let check = |edit: &dyn Fn(&mut ShellModel)| {
            let mut model = plate(3, 2, 1);
            edit(&mut model);
            encode_header_and_geometry(&model, &options).unwrap_err()
        };
        assert!(matches!(check(&|m| m.node_ids.clear()), WriteError::NoNodes));
        assert!(matches!(
            check(&|m| {
                m.coordinates.pop();
            }),
            WriteError::NodeCountMismatch { .. }
        ));
        assert!(matches!(
            check(&|m| m.node_ids[2] = 0),
            WriteError::IdOutOfRange { entity: Entity::Node, index: 2, .. }
        ));
        assert!(matches!(check(&|m| m.node_ids[1] = 1 << 31), WriteError::IdOutOfRange { .. }));
        assert!(matches!(
            check(&|m| m.node_ids[3] = m.node_ids[1]),
            WriteError::DuplicateId { entity: Entity::Node, first: 1, second: 3, .. }
        ));
        assert!(matches!(
            check(&|m| m.shells[1].id = m.shells[0].id),
            WriteError::DuplicateId { entity: Entity::Shell, .. }
        ));
        assert!(matches!(check(&|m| m.parts[1].id = -4), WriteError::IdOutOfRange { entity: Entity::Part, .. }));
        assert!(matches!(check(&|m| m.coordinates[4][1] = f64::NAN), WriteError::NonFinite { node_id: 112, .. }));
        assert!(matches!(check(&|m| m.coordinates[0][0] = 1e39), WriteError::NonFinite { .. }));
        let error = check(&|m| m.shells[2].nodes[1] = 99);
        assert!(matches!(error, WriteError::ShellNodeOutOfRange { node: 99, .. }));
        assert!(error.to_string().contains("shell 9"), "{error}");
        assert!(matches!(check(&|m| m.shells[2].part = 2), WriteError::ShellPartOutOfRange { part: 2, .. }));
        assert!(matches!(check(&|m| m.shells[3].nodes = [1, 1, 2, 3]), WriteError::DegenerateShell { .. }));
        assert!(matches!(check(&|m| m.shells[3].nodes = [1, 2, 3, 1]), WriteError::DegenerateShell { .. }));
        assert!(matches!(check(&|m| m.title = "x".repeat(41)), WriteError::TitleTooLong { max: 40, .. }));
        assert!(matches!(check(&|m| m.parts[0].title = "é".to_owned()), WriteError::TitleNotAscii { .. }));
        assert!(matches!(check(&|m| m.parts[0].title = "x".repeat(73)), WriteError::TitleTooLong { max: 72, .. }));

        let model = plate(3, 2, 1);
        let bad = WriteOptions {
            shell_variables: ShellVariables { integration_points: 0, ..ShellVariables::LSDYNA_DEFAULT },
            ..options
        };
        assert!(matches!(encode_header_and_geometry(&model, &bad), Err(WriteError::InvalidOption { .. })));
        let coordinates = moved(&model, 1.0);
        let short = StateOut { time: 1.0, coordinates: &coordinates[1..], velocities: None, deleted: None };
        assert!(matches!(encode_state(&model, &options, &short), Err(WriteError::StateLength { .. })));
        let flags = vec![false; 2];
        let state = StateOut { time: 1.0, coordinates: &coordinates, velocities: None, deleted: Some(&flags) };
        assert!(matches!(encode_state(&model, &options, &state), Err(WriteError::StateLength { .. })));
        let off = WriteOptions { deletion_flags: false, ..options };
        assert!(matches!(encode_state(&model, &off, &state), Err(WriteError::DeletionFlagsDisabled)));
        let late = StateOut { time: 1e40, coordinates: &coordinates, velocities: None, deleted: None };
        assert!(matches!(encode_state(&model, &options, &late), Err(WriteError::NonFiniteTime { .. })));

        let dir = tempfile::tempdir().unwrap();
        let mut writer = FamilyWriter::create(dir.path(), &model, &options).unwrap();
        writer.append_state(1.0, &coordinates, None).unwrap();
        let error = writer.append_state(1.0, &coordinates, None).unwrap_err();
        assert!(matches!(error, WriteError::TimeNotIncreasing { .. }));
        let mut bad = coordinates.clone();
        bad[2][2] = f64::INFINITY;
        assert!(matches!(writer.append_state(2.0, &bad, None), Err(WriteError::NonFinite { what: "coordinate", .. })));
        // The failed states left nothing behind.
        writer.append_state(2.0, &coordinates, None).unwrap();
        let members = writer.finish().unwrap();
        let size = std::fs::read(&members[1]).unwrap().len() as u64;
        assert_eq!(size, padded(2 * state_bytes(&model, &options) + 4, true));
        assert!(matches!(FamilyWriter::create(dir.path(), &model, &options), Err(WriteError::MemberExists { .. })));
    }

    #[test]
    fn d3hsp_ends_as_lsdyna_ends_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_normal_termination(dir.path()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let last = text.lines().last().unwrap();
        assert!(last.starts_with(NORMAL_TERMINATION), "{last}");
        assert_eq!(last.len(), 73);
        write_error_termination(dir.path(), "part 3 inverted\nsee messag").unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(" *** Error part 3 inverted\n     see messag\n"));
        let last = text.lines().last().unwrap();
        assert!(last.starts_with(ERROR_TERMINATION) && last.len() == 73, "{last}");
        assert_eq!(format_stamp(0), "01/01/70 00:00:00");
        assert_eq!(format_stamp(951_827_696), "02/29/00 12:34:56");
        assert_eq!(format_stamp(1_767_225_599), "12/31/25 23:59:59");
    }
}
