//! Mesh files: OBJ, PLY and legacy VTK in and out; LS-DYNA d3plot families
//! ([`d3plot`]) in, and written by [`d3plot::write`] for cosma's own demo and
//! test data.
//!
//! The parsers ([`parse_obj`], [`parse_ply`]) are pure functions of the
//! file's bytes plus an `origin` (a path or any label) that every error
//! message starts with; the `read_*` / [`write_mesh`] helpers add the file
//! system. Every mesh a parser returns has passed [`TriMesh::validate`], and
//! no input makes a parser panic (`tests/mesh_io_fuzz.rs` checks this).
//!
//! Vertex order is preserved exactly, unreferenced vertices included, because
//! semi-regular meshes store their base vertices first and cosma finds them by
//! position in the file. That is why OBJ has a hand-written parser: `tobj`
//! renumbers vertices by first use and drops unreferenced ones. Polygons are
//! fan-triangulated from their first corner, so a quad `a b c d` becomes the
//! faces `a b c` and `a c d`.
//!
//! Per-vertex or per-face values ([`Scalars`]) can be attached to PLY and VTK
//! output so that a viewer colours the mesh by them: ParaView reads them from
//! `.vtk` (its PLY reader skips unknown properties), MeshLab and CloudCompare
//! from `.ply`.

pub mod d3plot;
mod obj;
mod ply;
mod vtk;
pub mod vtk_read;

use std::fs::{File, Metadata};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use super::{MeshError, TriMesh};

pub use obj::{parse_obj, write_obj};
pub use ply::{parse_ply, write_ply};
pub use vtk::write_vtk;

/// Why a mesh file could not be read or written.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum IoError {
    /// The file system failed (open, read, create, write).
    #[error("{}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// Writing to a caller-supplied stream failed.
    #[error("writing {format}: {source}")]
    Write {
        /// The format being written (`"OBJ"`, `"PLY"`, `"VTK"`).
        format: &'static str,
        /// What the stream (or the format library) said.
        source: std::io::Error,
    },
    /// A text line of a file is malformed (OBJ; PLY header lines).
    #[error("{origin}:{line}: {msg}")]
    Syntax {
        /// The file or label given to the parser.
        origin: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong with the line.
        msg: String,
    },
    /// A PLY header or element is malformed or unusable.
    #[error("{origin}: {element}: {msg}")]
    Ply {
        /// The file or label given to the parser.
        origin: String,
        /// Where: `"header"`, or an element and its 0-based index in the
        /// file such as `"face 12"`.
        element: String,
        /// What is wrong there.
        msg: String,
    },
    /// The file parsed but the mesh it describes is not valid.
    #[error("{origin}: {source}")]
    Mesh {
        /// The file or label given to the parser.
        origin: String,
        /// The validation failure, naming the vertex or face.
        source: MeshError,
    },
    /// The file extension names no format this operation supports.
    #[error("{}: unsupported file extension, expected {supported}", path.display())]
    UnsupportedFormat {
        /// The file concerned.
        path: PathBuf,
        /// The extensions that would have worked, e.g. `".obj or .ply"`.
        supported: &'static str,
    },
    /// A scalar field has the wrong number of values for its mesh.
    #[error("scalar field `{name}` has {len} values, the mesh has {expected} {location}")]
    ScalarLength {
        /// The field's name.
        name: String,
        /// Whether it is per vertex or per face.
        location: ScalarLocation,
        /// Number of values given.
        len: usize,
        /// Number of vertices or faces of the mesh.
        expected: usize,
    },
    /// A scalar field's name cannot be written into a PLY / VTK header.
    #[error("scalar field name `{name}` is unusable: {reason}")]
    ScalarName {
        /// The field's name.
        name: String,
        /// Why it cannot be used.
        reason: &'static str,
    },
    /// The mesh exceeds what the output format can represent.
    #[error("{format}: {msg}")]
    TooLarge {
        /// The format being written.
        format: &'static str,
        /// Which limit was exceeded.
        msg: String,
    },
    /// A legacy VTK file could not be parsed (the message names the file
    /// and the line or byte).
    #[error(transparent)]
    Vtk(#[from] vtk_read::VtkError),
    /// The file is larger than the per-file limit: not read at all.
    #[error(
        "{}: {size} bytes, more than the limit of {limit} bytes ({FILE_LIMIT_KEY} = {}): not read",
        path.display(),
        mib(*limit)
    )]
    TooLargeFile {
        /// The file concerned.
        path: PathBuf,
        /// Its size when it was looked at.
        size: u64,
        /// The limit in bytes.
        limit: u64,
    },
    /// The file grew past the per-file limit while it was read: reading
    /// stopped there.
    #[error(
        "{}: grew past the limit of {limit} bytes ({FILE_LIMIT_KEY} = {}) while it was read: reading stopped there",
        path.display(),
        mib(*limit)
    )]
    GrewPastLimit {
        /// The file concerned.
        path: PathBuf,
        /// The limit in bytes.
        limit: u64,
    },
    /// The path is not a regular file (a FIFO, a device, a socket, a
    /// directory): refused before reading, which could wait or go on for ever.
    #[error("{}: a {kind}, not a regular file: not read", path.display())]
    NotRegular {
        /// The file concerned.
        path: PathBuf,
        /// What it is instead (`"FIFO"`, `"character device"`, ...).
        kind: &'static str,
    },
}

/// The configuration key of the per-file limit, named in its errors.
pub const FILE_LIMIT_KEY: &str = "watch.max_file_mb";

/// The per-file limit of the readers that are given none
/// ([`read_mesh`] and the other `read_*` helpers, the CLI): 512 MiB, the
/// default of [`FILE_LIMIT_KEY`].
pub const DEFAULT_MAX_FILE_BYTES: u64 = 512 << 20;

/// A limit in bytes as the key writes it: MiB, with three decimals when
/// the limit is not a whole number of them (tests set small limits).
fn mib(bytes: u64) -> String {
    if bytes.is_multiple_of(1 << 20) {
        (bytes >> 20).to_string()
    } else {
        format!("{:.3}", bytes as f64 / (1u64 << 20) as f64)
    }
}

/// Where the values of a [`Scalars`] field live.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScalarLocation {
    /// One value per vertex (PLY vertex property, VTK `POINT_DATA`).
    Vertex,
    /// One value per face (PLY face property, VTK `CELL_DATA`).
    Face,
}

impl std::fmt::Display for ScalarLocation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ScalarLocation::Vertex => "vertices",
            ScalarLocation::Face => "faces",
        })
    }
}

/// A named scalar field on a mesh, written next to the geometry so that a
/// viewer can colour by it.
#[derive(Debug, Clone, PartialEq)]
pub struct Scalars {
    /// Field name: a PLY property name and VTK array name, so it must match
    /// `[A-Za-z_][A-Za-z0-9_-]*` and not be `x`, `y`, `z` or
    /// `vertex_indices` (checked by [`Scalars::check`]).
    pub name: String,
    /// Per vertex or per face.
    pub location: ScalarLocation,
    /// One value per vertex or per face, in mesh order.
    pub values: Vec<f64>,
}

impl Scalars {
    /// A per-vertex field.
    pub fn per_vertex(name: impl Into<String>, values: Vec<f64>) -> Self {
        Self { name: name.into(), location: ScalarLocation::Vertex, values }
    }

    /// A per-face field.
    pub fn per_face(name: impl Into<String>, values: Vec<f64>) -> Self {
        Self { name: name.into(), location: ScalarLocation::Face, values }
    }

    /// Checks the field against `mesh`: one value per vertex or face, and a
    /// name that the PLY and VTK headers can carry.
    pub fn check(&self, mesh: &TriMesh) -> Result<(), IoError> {
        let name_error = |reason| Err(IoError::ScalarName { name: self.name.clone(), reason });
        let mut chars = self.name.chars();
        match chars.next() {
            None => return name_error("it is empty"),
            Some(c) if !(c.is_ascii_alphabetic() || c == '_') => {
                return name_error("it must start with an ASCII letter or `_`")
            }
            Some(_) => {}
        }
        // The PLY header grammar (and the whitespace-separated VTK legacy
        // header) accepts nothing else in a property name.
        if !chars.all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return name_error("only ASCII letters, digits, `_` and `-` are allowed");
        }
        if matches!(self.name.as_str(), "x" | "y" | "z" | "vertex_indices" | "vertex_index") {
            return name_error("it collides with a geometry property");
        }
        let expected = match self.location {
            ScalarLocation::Vertex => mesh.num_vertices(),
            ScalarLocation::Face => mesh.num_faces(),
        };
        if self.values.len() != expected {
            return Err(IoError::ScalarLength {
                name: self.name.clone(),
                location: self.location,
                len: self.values.len(),
                expected,
            });
        }
        Ok(())
    }
}

/// The file formats cosma knows, chosen by file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    /// Wavefront OBJ (read and write).
    Obj,
    /// Stanford PLY (read and write).
    Ply,
    /// Legacy VTK (POLYDATA written; POLYDATA and UNSTRUCTURED_GRID read).
    Vtk,
}

impl MeshFormat {
    /// The format named by `path`'s extension (case-insensitive), if any.
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?;
        [("obj", Self::Obj), ("ply", Self::Ply), ("vtk", Self::Vtk)]
            .into_iter()
            .find(|(e, _)| ext.eq_ignore_ascii_case(e))
            .map(|(_, f)| f)
    }
}

/// A piece of a file quoted in an error message: control characters
/// escaped, at most [`QUOTE_CHARS`] characters, so that an error (which
/// the daemon stores and serves) never carries more of a file than that.
pub fn quote(text: &str) -> String {
    quote_at_most(text, QUOTE_CHARS)
}

/// [`quote`] with another length: at most `max` characters of `text` (then
/// `…`), control characters escaped.
pub fn quote_at_most(text: &str, max: usize) -> String {
    let mut out = String::new();
    for (n, c) in text.chars().enumerate() {
        if n == max {
            out.push('…');
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// Longest quote of file content in an error message.
pub const QUOTE_CHARS: usize = 40;

fn origin_of(path: &Path) -> String {
    path.display().to_string()
}

/// What a file that is not a regular file is (`"FIFO (named pipe)"`,
/// `"character device"`, ...), as [`IoError::NotRegular`] says it; None
/// for a regular file.
pub fn not_regular(meta: &Metadata) -> Option<&'static str> {
    let t = meta.file_type();
    if t.is_file() {
        return None;
    }
    if t.is_dir() {
        return Some("directory");
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return Some("FIFO (named pipe)");
        }
        if t.is_char_device() {
            return Some("character device");
        }
        if t.is_block_device() {
            return Some("block device");
        }
        if t.is_socket() {
            return Some("socket");
        }
    }
    Some("special file")
}

/// Refuses what is not a regular file of at most `limit` bytes
/// ([`IoError::NotRegular`], [`IoError::TooLargeFile`]).
pub fn check_file(path: &Path, meta: &Metadata, limit: u64) -> Result<(), IoError> {
    if let Some(kind) = not_regular(meta) {
        return Err(IoError::NotRegular { path: path.to_path_buf(), kind });
    }
    if meta.len() > limit {
        return Err(IoError::TooLargeFile { path: path.to_path_buf(), size: meta.len(), limit });
    }
    Ok(())
}

/// Opens `path` for reading without waiting: opening a FIFO for reading
/// blocks until a writer comes, and the name may have been replaced by one
/// since it was looked at. On a regular file the flag changes nothing.
fn open_for_reading(path: &Path) -> std::io::Result<File> {
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK);
    }
    options.open(path)
}

/// The bytes of the regular file `path`, if it has at most `limit` of
/// them. Its size is checked before it is opened and again on the open
/// file (the name may have been replaced meanwhile), and the read stops at
/// `limit + 1` bytes, so a file that grows while it is read costs at most
/// the limit: whatever lies at `path` (a FIFO, `/dev/zero`, a file being
/// appended to), no more than `limit` bytes are read, and nothing waits
/// for a writer.
pub fn read_limited(path: &Path, limit: u64) -> Result<Vec<u8>, IoError> {
    let io = |source| IoError::Io { path: path.to_path_buf(), source };
    check_file(path, &std::fs::metadata(path).map_err(io)?, limit)?;
    let file = open_for_reading(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    check_file(path, &meta, limit)?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(limit.saturating_add(1)).read_to_end(&mut bytes).map_err(io)?;
    if bytes.len() as u64 > limit {
        return Err(IoError::GrewPastLimit { path: path.to_path_buf(), limit });
    }
    Ok(bytes)
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, IoError> {
    read_limited(path, DEFAULT_MAX_FILE_BYTES)
}

/// Reads an OBJ, PLY or legacy VTK file, chosen by extension (`.obj`,
/// `.ply`, `.vtk`), of at most [`DEFAULT_MAX_FILE_BYTES`].
pub fn read_mesh(path: impl AsRef<Path>) -> Result<TriMesh, IoError> {
    read_mesh_limited(path, DEFAULT_MAX_FILE_BYTES)
}

/// [`read_mesh`] with another per-file limit (see [`read_limited`]).
pub fn read_mesh_limited(path: impl AsRef<Path>, limit: u64) -> Result<TriMesh, IoError> {
    let path = path.as_ref();
    let format = MeshFormat::from_path(path)
        .ok_or_else(|| IoError::UnsupportedFormat { path: path.to_path_buf(), supported: ".obj, .ply or .vtk" })?;
    let (bytes, origin) = (read_limited(path, limit)?, origin_of(path));
    match format {
        MeshFormat::Obj => parse_obj(&bytes, &origin),
        MeshFormat::Ply => parse_ply(&bytes, &origin),
        MeshFormat::Vtk => vtk_mesh(&vtk_read::parse_vtk(&bytes, &origin)?, &origin),
    }
}

/// Reads a legacy VTK file (POLYDATA or UNSTRUCTURED_GRID, ASCII or
/// binary; see [`vtk_read`]) as one mesh: every point, the triangles, and
/// each quad split along its shorter diagonal; other cells are left out.
/// A whole model with parts is split by part in `crate::source` instead.
pub fn read_vtk(path: impl AsRef<Path>) -> Result<TriMesh, IoError> {
    let path = path.as_ref();
    let model = vtk_read::parse_vtk(&read_bytes(path)?, &origin_of(path))?;
    vtk_mesh(&model, &origin_of(path))
}

/// The mesh of a parsed VTK file (see [`read_vtk`]), validated.
pub fn vtk_mesh(model: &vtk_read::VtkModel, origin: &str) -> Result<TriMesh, IoError> {
    let mut faces = Vec::with_capacity(2 * model.faces.len());
    for f in &model.faces {
        let n = f.nodes;
        if f.triangle {
            faces.push([n[0], n[1], n[2]]);
        } else {
            let p = n.map(|v| model.points[v as usize]);
            for t in super::geometry::quad_triangles(p) {
                faces.push(t.map(|i| n[i]));
            }
        }
    }
    TriMesh::new(model.points.clone(), faces).map_err(|source| IoError::Mesh { origin: origin.to_string(), source })
}

/// Reads an OBJ file whatever its extension; see [`parse_obj`].
pub fn read_obj(path: impl AsRef<Path>) -> Result<TriMesh, IoError> {
    let path = path.as_ref();
    parse_obj(&read_bytes(path)?, &origin_of(path))
}

/// Reads a PLY file whatever its extension; see [`parse_ply`].
pub fn read_ply(path: impl AsRef<Path>) -> Result<TriMesh, IoError> {
    let path = path.as_ref();
    parse_ply(&read_bytes(path)?, &origin_of(path))
}

/// Writes `mesh` to `path` in the format named by its extension (`.obj`,
/// `.ply`, `.vtk`), with `scalars` attached where the format allows (OBJ
/// ignores them).
pub fn write_mesh(path: impl AsRef<Path>, mesh: &TriMesh, scalars: Option<&Scalars>) -> Result<(), IoError> {
    let path = path.as_ref();
    let Some(format) = MeshFormat::from_path(path) else {
        return Err(IoError::UnsupportedFormat { path: path.to_path_buf(), supported: ".obj, .ply or .vtk" });
    };
    // Checked before creating the file so that a bad field leaves no
    // truncated file behind.
    if let Some(s) = scalars {
        s.check(mesh)?;
    }
    let io_error = |source| IoError::Io { path: path.to_path_buf(), source };
    let mut out = BufWriter::new(File::create(path).map_err(io_error)?);
    let written = match format {
        MeshFormat::Obj => write_obj(mesh, &mut out),
        MeshFormat::Ply => write_ply(mesh, scalars, &mut out),
        MeshFormat::Vtk => write_vtk(mesh, scalars, &mut out),
    };
    // Stream errors carry no path; here we know it.
    match written {
        Err(IoError::Write { source, .. }) => Err(io_error(source)),
        other => other,
    }?;
    out.flush().map_err(io_error)
}

/// Shortens a third-party message to one line of bounded length: the PLY
/// library quotes whole input lines, which for a binary file can be the
/// entire payload.
fn one_line(msg: &str, max_chars: usize) -> String {
    let mut out = String::new();
    for (i, word) in msg.split_whitespace().enumerate() {
        if i > 0 {
            out.push(' ');
        }
        out.push_str(word);
        if out.chars().count() > max_chars {
            let cut: String = out.chars().take(max_chars).collect();
            return cut + "…";
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::mesh::test_meshes::triangle as tri;

    #[test]
    fn format_follows_extension_case_insensitively() {
        assert_eq!(MeshFormat::from_path(Path::new("a/b.OBJ")), Some(MeshFormat::Obj));
        assert_eq!(MeshFormat::from_path(Path::new("b.ply")), Some(MeshFormat::Ply));
        assert_eq!(MeshFormat::from_path(Path::new("b.vtk")), Some(MeshFormat::Vtk));
        assert_eq!(MeshFormat::from_path(Path::new("b.stl")), None);
        assert_eq!(MeshFormat::from_path(Path::new("obj")), None);
    }

    #[test]
    fn quotes_of_file_content_are_short_and_escaped() {
        assert_eq!(quote("abc"), "abc");
        assert_eq!(quote("a\u{1b}[2Jb"), "a\\u{1b}[2Jb");
        let q = quote(&"x".repeat(600));
        assert_eq!(q.chars().count(), QUOTE_CHARS + 1);
        assert!(q.ends_with('…'));
    }

    #[test]
    fn unsupported_extension_names_path_and_choices() {
        let e = read_mesh("some/mesh.stl").unwrap_err().to_string();
        assert!(e.contains("some/mesh.stl") && e.contains(".obj, .ply or .vtk"), "{e}");
        // VTK is read now: a missing file is an I/O error naming it.
        let e = read_mesh("some/mesh.vtk").unwrap_err().to_string();
        assert!(e.contains("some/mesh.vtk") && !e.contains("unsupported"), "{e}");
        let e = write_mesh("x.stl", &tri(), None).unwrap_err().to_string();
        assert!(e.contains("x.stl") && e.contains(".vtk"), "{e}");
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = read_mesh("/nonexistent/dir/m.obj").unwrap_err();
        assert!(matches!(e, IoError::Io { .. }));
        assert!(e.to_string().starts_with("/nonexistent/dir/m.obj: "), "{e}");
    }

    #[test]
    fn scalars_are_checked_against_the_mesh() {
        let m = tri();
        assert!(Scalars::per_vertex("error", vec![0.0; 3]).check(&m).is_ok());
        assert!(Scalars::per_face("err-1", vec![0.0]).check(&m).is_ok());
        let e = Scalars::per_face("err", vec![0.0; 2]).check(&m).unwrap_err().to_string();
        assert_eq!(e, "scalar field `err` has 2 values, the mesh has 1 faces");
        let e = Scalars::per_vertex("err", vec![]).check(&m).unwrap_err().to_string();
        assert_eq!(e, "scalar field `err` has 0 values, the mesh has 3 vertices");
        for bad in ["", "two words", "1st", "x", "vertex_indices", "é"] {
            let r = Scalars::per_vertex(bad, vec![0.0; 3]).check(&m);
            assert!(matches!(r, Err(IoError::ScalarName { .. })), "{bad:?}: {r:?}");
        }
    }

    #[test]
    fn write_mesh_round_trips_through_files() {
        let dir = std::env::temp_dir().join(format!("cosma-io-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let m = TriMesh {
            positions: vec![[0.1, 0.2, 0.3], [1.0, 0.0, -0.0], [0.0, 1e-300, 7.0], [1.5, 2.5, 3.5]],
            faces: vec![[0, 1, 2], [2, 1, 3]],
        };
        let s = Scalars::per_vertex("err", vec![1.0, 2.0, 3.0, 4.0]);
        for name in ["m.obj", "m.PLY"] {
            let p = dir.join(name);
            write_mesh(&p, &m, Some(&s)).unwrap();
            assert_eq!(read_mesh(&p).unwrap(), m, "{name}");
        }
        let p = dir.join("m.vtk");
        write_mesh(&p, &m, Some(&s)).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.contains("SCALARS err double 1"), "{text}");
        // A bad field is refused before the file is created.
        let p = dir.join("bad.ply");
        assert!(write_mesh(&p, &m, Some(&Scalars::per_face("err", vec![1.0]))).is_err());
        assert!(!p.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_over_the_limit_is_refused_by_its_size_before_it_is_opened() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.obj");
        std::fs::write(&p, "v 0 0 0\n".repeat(1000)).unwrap();
        let e = read_mesh_limited(&p, 7999).unwrap_err();
        assert!(matches!(e, IoError::TooLargeFile { size: 8000, limit: 7999, .. }), "{e:?}");
        let e = e.to_string();
        assert!(e.starts_with(&p.display().to_string()) && e.contains("8000 bytes"), "{e}");
        assert!(e.contains("limit of 7999 bytes (watch.max_file_mb = 0.008)"), "{e}");
        assert!(read_limited(&p, 8000).is_ok_and(|b| b.len() == 8000));
        let e = read_mesh_limited(&p, 1 << 20).unwrap_err().to_string();
        assert!(!e.contains("limit"), "within the limit it is parsed: {e}");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_file_that_reads_longer_than_its_size_stops_at_the_limit() {
        // /proc files say they are empty and hold more: as a file that
        // grows while it is read.
        let status = Path::new("/proc/self/status");
        assert_eq!(std::fs::metadata(status).unwrap().len(), 0);
        let e = read_limited(status, 100).unwrap_err();
        assert!(matches!(e, IoError::GrewPastLimit { limit: 100, .. }), "{e:?}");
        assert!(e.to_string().contains("grew past the limit of 100 bytes"), "{e}");
        assert!(read_limited(status, 1 << 20).is_ok());
    }

    #[cfg(unix)]
    #[test]
    fn devices_and_directories_are_not_regular_files() {
        let dir = tempfile::tempdir().unwrap();
        let zero = dir.path().join("zero.obj");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let e = read_mesh(&zero).unwrap_err();
        assert!(matches!(e, IoError::NotRegular { kind: "character device", .. }), "{e:?}");
        assert_eq!(e.to_string(), format!("{}: a character device, not a regular file: not read", zero.display()));
        let e = read_limited(dir.path(), 10).unwrap_err();
        assert!(matches!(e, IoError::NotRegular { kind: "directory", .. }), "{e:?}");
    }

    #[test]
    fn one_line_flattens_and_bounds() {
        assert_eq!(one_line("a\n\tb  c", 80), "a b c");
        assert_eq!(one_line("abcdef", 3), "abc…");
    }
}
