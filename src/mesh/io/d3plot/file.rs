//! The file layer: a family on disk, its members, and positioned reads of
//! the byte ranges a request needs.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::super::{check_file, DEFAULT_MAX_FILE_BYTES};
use super::control::Layout;
use super::states::{MemberLen, StateScanner};
use super::{parse_model_prefix, D3plotError, Deletion, Model, StateInfo};

/// First read of the first member; the parser asks for more where the
/// geometry is larger.
const FIRST_READ: u64 = 1 << 20;

/// Node gaps up to this many bytes are read through rather than starting a
/// new range: one read of a few kB costs less than another system call.
const GAP_BYTES: u64 = 16 * 1024;

/// Longest single read: longer ranges are read in pieces of this size, so
/// that the buffer stays in cache between the kernel's copy and the
/// conversion (and under the allocator's threshold for fresh pages).
const MAX_READ: u64 = 96 * 1024;

/// Whether `name` is a member of the family `base`: `base` itself, or
/// `base` and two or more digits. The one rule for the reader, the daemon's
/// watcher and `cosma inspect`.
pub fn is_member_name(name: &str, base: &str) -> bool {
    name.strip_prefix(base)
        .is_some_and(|rest| rest.is_empty() || rest.len() >= 2 && rest.bytes().all(|b| b.is_ascii_digit()))
}

/// The members of the family `<dir>/<base>`: `base` itself, then `base`
/// followed by two or more digits, ordered by that number (`d3plot`,
/// `d3plot01`, …, `d3plot99`, `d3plot100`). Other names (`d3plot.bak`,
/// `d3plotx`, `d3plot1`) are not members. Only existing regular files are
/// listed, so the result may not start with `base`.
pub fn family_members(dir: &Path, base: &str) -> std::io::Result<Vec<PathBuf>> {
    let mut found: Vec<(String, String, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let Ok(name) = entry.file_name().into_string() else { continue };
        if !is_member_name(&name, base) {
            continue;
        }
        let rest = &name[base.len()..];
        let path = entry.path();
        if !path.is_file() {
            continue;
        }
        // Numeric order without parsing (any number of digits): shorter
        // numbers first once leading zeros are dropped, then digit order.
        let number = rest.trim_start_matches('0').to_string();
        found.push((number, name, path));
    }
    // `base` itself has the empty number and the shortest name: first.
    found.sort_by(|a, b| (a.0.len(), &a.0, a.1.len(), &a.1).cmp(&(b.0.len(), &b.0, b.1.len(), &b.1)));
    Ok(found.into_iter().map(|(_, _, p)| p).collect())
}

/// An open d3plot family: the model of its first member and the complete
/// states found so far. Reads go to the files each time (no data is kept
/// but the model), so it is cheap to hold many.
#[derive(Debug)]
pub struct D3plot {
    dir: PathBuf,
    base: String,
    origin: String,
    members: Vec<PathBuf>,
    names: Vec<String>,
    /// Member sizes at the last refresh.
    lens: Vec<u64>,
    model: Model,
    scanner: StateScanner,
    bytes_read: AtomicU64,
    /// The largest member read, in bytes: a member is refused whole when
    /// larger, the family may be larger in all.
    max_member: u64,
}

/// Refuses a member that is no regular file or larger than `limit`.
fn check_member(path: &Path, meta: &std::fs::Metadata, limit: u64) -> Result<(), D3plotError> {
    check_file(path, meta, limit).map_err(|e| D3plotError::Member(Box::new(e)))
}

impl D3plot {
    /// Opens the family whose first member is `first_member`, parses its
    /// model (reading only as much of the member as the geometry needs)
    /// and finds the states complete so far (as [`D3plot::refresh`]).
    pub fn open(first_member: &Path) -> Result<Self, D3plotError> {
        Self::open_limited(first_member, DEFAULT_MAX_FILE_BYTES)
    }

    /// [`D3plot::open`] with another per-member limit: a member larger
    /// than `max_member` bytes (or no regular file) is an error, at the
    /// opening and at each [`D3plot::refresh`]. Only the first member's
    /// geometry is read whole, so it bounds what opening holds in memory.
    pub fn open_limited(first_member: &Path, max_member: u64) -> Result<Self, D3plotError> {
        let origin = first_member.display().to_string();
        let io = |source| D3plotError::Io { path: first_member.to_path_buf(), source };
        // Before opening: opening a FIFO waits for a writer.
        check_member(first_member, &std::fs::metadata(first_member).map_err(io)?, max_member)?;
        let file = File::open(first_member).map_err(io)?;
        let meta = file.metadata().map_err(io)?;
        check_member(first_member, &meta, max_member)?;
        let len = meta.len();
        let bytes_read = AtomicU64::new(0);
        let mut buf = Vec::new();
        let mut want = len.min(FIRST_READ);
        let model = loop {
            read_into(&file, &origin, &mut buf, want, &bytes_read)?;
            match parse_model_prefix(&buf, &origin, len) {
                Err(D3plotError::Truncated { needed, .. }) if needed <= len && needed > buf.len() as u64 => {
                    // Geometric growth bounds the number of retries; the
                    // file's size bounds the allocation.
                    want = len.min(needed.max(2 * buf.len() as u64).saturating_add(FIRST_READ));
                }
                other => break other?,
            }
        };
        drop(buf);
        let dir = match first_member.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let base = first_member
            .file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| D3plotError::Io {
                path: first_member.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "the file name is not UTF-8"),
            })?
            .to_string();
        let scanner = StateScanner::new(&model);
        let mut family = Self {
            dir,
            base,
            origin,
            members: vec![first_member.to_path_buf()],
            names: Vec::new(),
            lens: Vec::new(),
            model,
            scanner,
            bytes_read,
            max_member,
        };
        family.refresh()?;
        Ok(family)
    }

    /// The model of the first member.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The members found so far, first member first.
    pub fn members(&self) -> &[PathBuf] {
        &self.members
    }

    /// Looks at the members' sizes again (and for new members) and records
    /// the states completed since; returns how many. Only the words not
    /// looked at before are read, and only the first member and those not
    /// finished are looked up. A known member vanishing, a new one sorting
    /// before a known one, or the first or an unfinished member shrinking is
    /// [`D3plotError::FamilyChanged`] (a new run writes over the old one):
    /// open the family again.
    pub fn refresh(&mut self) -> Result<usize, D3plotError> {
        let listed = family_members(&self.dir, &self.base)
            .map_err(|source| D3plotError::Io { path: self.dir.clone(), source })?;
        // The first member is the one opened, whatever else the directory
        // holds; the listing must extend the known members.
        let listed: Vec<PathBuf> =
            listed.into_iter().filter(|p| p.file_name() != self.members[0].file_name()).collect();
        let known_later = &self.members[1..];
        if listed.len() < known_later.len() || listed[..known_later.len()] != *known_later {
            let what = match known_later.iter().find(|p| !listed.contains(p)) {
                Some(gone) => format!("member {} is gone", gone.display()),
                None => "a member appeared before a known one".to_string(),
            };
            return Err(D3plotError::FamilyChanged { origin: self.origin.clone(), what });
        }
        self.members.extend(listed[known_later.len()..].iter().cloned());
        self.names = self.members.iter().map(|p| p.display().to_string()).collect();

        // Finished members cannot grow: their sizes are not looked up again,
        // except the first member's, whose shrinking shows a new run.
        let finished = self.scanner.finished_members();
        let mut lens = Vec::with_capacity(self.members.len());
        for (i, path) in self.members.iter().enumerate() {
            if i > 0 && i < finished {
                lens.push(MemberLen { origin: &self.names[i], len: self.lens[i] });
                continue;
            }
            let len = match std::fs::metadata(path) {
                Ok(m) => {
                    check_member(path, &m, self.max_member)?;
                    m.len()
                }
                Err(source) if source.kind() == std::io::ErrorKind::NotFound => {
                    return Err(D3plotError::FamilyChanged {
                        origin: self.names[i].clone(),
                        what: "the member is gone".into(),
                    });
                }
                Err(source) => return Err(D3plotError::Io { path: path.clone(), source }),
            };
            lens.push(MemberLen { origin: &self.names[i], len });
        }
        self.lens = lens.iter().map(|m| m.len).collect();
        let mut open: Vec<Option<File>> = (0..self.members.len()).map(|_| None).collect();
        let (members, names, counter) = (&self.members, &self.names, &self.bytes_read);
        self.scanner.update(&lens, |i, offset, buf| {
            let file = match &mut open[i] {
                Some(f) => f,
                slot => slot.insert(
                    File::open(&members[i]).map_err(|source| D3plotError::Io { path: members[i].clone(), source })?,
                ),
            };
            read_exact(file, &names[i], offset, buf, counter)
        })
    }

    /// The complete states found so far, in family order.
    pub fn states(&self) -> &[StateInfo] {
        self.scanner.states()
    }

    /// Whether the last member present is finished by its end mark: the
    /// solver has stopped writing for now. A run that goes on opens another
    /// member, which [`D3plot::refresh`] still finds; the solver's log says
    /// whether the run is over.
    pub fn ended(&self) -> bool {
        self.scanner.ended()
    }

    /// Bytes read from the family's files so far (geometry, state scans and
    /// data reads).
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }

    fn state(&self, state: usize) -> Result<&StateInfo, D3plotError> {
        let states = self.scanner.states();
        states.get(state).ok_or(D3plotError::NoSuchState {
            origin: self.origin.clone(),
            index: state,
            count: states.len(),
        })
    }

    fn layout(&self) -> Layout {
        Layout { word: self.model.control.word_size, little: self.model.control.little_endian }
    }

    fn open_member(&self, member: usize) -> Result<File, D3plotError> {
        let path = &self.members[member];
        File::open(path).map_err(|source| D3plotError::Io { path: path.clone(), source })
    }

    /// Byte offset of word `word` of state `info` in its member.
    fn at(&self, info: &StateInfo, word: u64) -> u64 {
        info.offset + word * self.model.control.word_size as u64
    }

    fn coordinate_word(&self) -> Result<u64, D3plotError> {
        self.model.control.state.coordinates.ok_or_else(|| D3plotError::NoCoordinates { origin: self.origin.clone() })
    }

    /// The coordinates of `nodes` (0-based node indices, in any order,
    /// repeats allowed) in state `state`, in the order of `nodes`. Only the
    /// byte ranges holding them are read: the sorted nodes are grouped into
    /// ranges wherever the gap between neighbours is at most 16 kB, one
    /// positioned read each.
    pub fn read_coordinates(&self, state: usize, nodes: &[u32]) -> Result<Vec<[f64; 3]>, D3plotError> {
        let first = self.coordinate_word()?;
        self.read_triples(state, first, nodes)
    }

    /// The coordinates of every node in state `state`.
    pub fn read_all_coordinates(&self, state: usize) -> Result<Vec<[f64; 3]>, D3plotError> {
        let mut out = Vec::new();
        self.read_all_coordinates_into(state, &mut out)?;
        Ok(out)
    }

    /// As [`D3plot::read_all_coordinates`], into `out` (cleared first), so
    /// that a caller reading state after state reuses one allocation.
    pub fn read_all_coordinates_into(&self, state: usize, out: &mut Vec<[f64; 3]>) -> Result<(), D3plotError> {
        let first = self.coordinate_word()?;
        let info = *self.state(state)?;
        let l = self.layout();
        let file = self.open_member(info.member)?;
        let n = self.model.control.nodes as u64;
        let triple = 3 * l.word as u64;
        let per_read = (MAX_READ / triple).max(1);
        out.clear();
        out.reserve(self.model.control.nodes);
        let mut buf = vec![0u8; (per_read.min(n) * triple) as usize];
        let mut done = 0u64;
        while done < n {
            let count = (n - done).min(per_read);
            let chunk = &mut buf[..(count * triple) as usize];
            read_exact(&file, &self.names[info.member], self.at(&info, first + 3 * done), chunk, &self.bytes_read)?;
            l.push_triples(chunk, out);
            done += count;
        }
        Ok(())
    }

    /// Reads three-component nodal values (coordinates, velocities or
    /// accelerations starting at state word `first`) of `nodes`.
    fn read_triples(&self, state: usize, first: u64, nodes: &[u32]) -> Result<Vec<[f64; 3]>, D3plotError> {
        let info = *self.state(state)?;
        let n_nodes = self.model.control.nodes;
        if let Some(&bad) = nodes.iter().find(|&&n| n as usize >= n_nodes) {
            return Err(D3plotError::NodeOutOfRange { origin: self.origin.clone(), node: bad, nodes: n_nodes });
        }
        let mut sorted = nodes.to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        let l = self.layout();
        let triple = 3 * l.word as u64;
        let gap = GAP_BYTES / triple;
        let longest = (MAX_READ / triple).max(1);
        let file = self.open_member(info.member)?;
        let mut values: Vec<[f64; 3]> = Vec::with_capacity(sorted.len());
        let mut buf = Vec::new();
        let mut range = Vec::new();
        let mut i = 0;
        while i < sorted.len() {
            let start = u64::from(sorted[i]);
            let mut j = i + 1;
            while j < sorted.len() {
                let next = u64::from(sorted[j]);
                if next - u64::from(sorted[j - 1]) > gap + 1 || next - start >= longest {
                    break;
                }
                j += 1;
            }
            let end = u64::from(sorted[j - 1]) + 1;
            buf.resize(((end - start) * triple) as usize, 0);
            read_exact(&file, &self.names[info.member], self.at(&info, first + 3 * start), &mut buf, &self.bytes_read)?;
            range.clear();
            l.push_triples(&buf, &mut range);
            values.extend(sorted[i..j].iter().map(|&n| range[(u64::from(n) - start) as usize]));
            i = j;
        }
        // Back to the caller's order; every node is in `sorted`.
        Ok(nodes.iter().map(|n| sorted.binary_search(n).map_or([0.0; 3], |k| values[k])).collect())
    }

    /// The global variables (NGLBV words after the time) of state `state`.
    pub fn read_globals(&self, state: usize) -> Result<Vec<f64>, D3plotError> {
        let c = &self.model.control;
        self.read_floats(state, c.state.globals, c.global_vars as u64)
    }

    /// Which shells are deleted (true) in state `state`, where the states
    /// carry element deletion flags (None otherwise: no shell is ever
    /// deleted, or only node flags exist). A flag of 0.0 means deleted.
    pub fn read_shell_deletion(&self, state: usize) -> Result<Option<Vec<bool>>, D3plotError> {
        let c = &self.model.control;
        let (Deletion::Elements, Some(first)) = (c.deletion, c.state.deletion) else {
            self.state(state)?;
            return Ok(None);
        };
        let shells_first = first + (c.solids + c.thick_shells) as u64;
        let flags = self.read_floats(state, shells_first, c.shells as u64)?;
        Ok(Some(flags.into_iter().map(|f| f == 0.0).collect()))
    }

    /// Which nodes are deleted (true) in state `state`, where the states
    /// carry node deletion flags (MAXINT < 0 above -10000; None otherwise).
    pub fn read_node_deletion(&self, state: usize) -> Result<Option<Vec<bool>>, D3plotError> {
        let c = &self.model.control;
        let (Deletion::Nodes, Some(first)) = (c.deletion, c.state.deletion) else {
            self.state(state)?;
            return Ok(None);
        };
        let flags = self.read_floats(state, first, c.nodes as u64)?;
        Ok(Some(flags.into_iter().map(|f| f == 0.0).collect()))
    }

    fn read_floats(&self, state: usize, first: u64, count: u64) -> Result<Vec<f64>, D3plotError> {
        let info = *self.state(state)?;
        let l = self.layout();
        let mut buf = vec![0u8; (count * l.word as u64) as usize];
        let file = self.open_member(info.member)?;
        read_exact(&file, &self.names[info.member], self.at(&info, first), &mut buf, &self.bytes_read)?;
        let mut out = Vec::with_capacity(count as usize);
        l.push_floats(&buf, &mut out);
        Ok(out)
    }
}

/// Fills `buf` from `offset` of `file`, counting the bytes.
fn read_exact(file: &File, origin: &str, offset: u64, buf: &mut [u8], counter: &AtomicU64) -> Result<(), D3plotError> {
    file.read_exact_at(buf, offset).map_err(|source| D3plotError::Read {
        origin: origin.to_string(),
        offset,
        len: buf.len() as u64,
        source,
    })?;
    counter.fetch_add(buf.len() as u64, Ordering::Relaxed);
    Ok(())
}

/// Extends `buf` to the first `want` bytes of `file`.
fn read_into(file: &File, origin: &str, buf: &mut Vec<u8>, want: u64, counter: &AtomicU64) -> Result<(), D3plotError> {
    let have = buf.len();
    let want = usize::try_from(want).map_err(|_| D3plotError::Read {
        origin: origin.to_string(),
        offset: have as u64,
        len: want,
        source: std::io::ErrorKind::OutOfMemory.into(),
    })?;
    if want <= have {
        return Ok(());
    }
    buf.resize(want, 0);
    read_exact(file, origin, have as u64, &mut buf[have..], counter)
}
