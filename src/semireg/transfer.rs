//! The remesh-once, transfer-always map: every vertex of a semi-regular mesh
//! as a point of one face of the solver's mesh (three corner ids and
//! barycentric weights).
//!
//! A later timestep of the same solver mesh (same connectivity, moved
//! vertices) maps to its semi-regular mesh by one weighted gather, O(semi-
//! regular vertices), with no search: this is what the daemon does for every
//! new timestep. The map remembers the input's vertex and face counts and a
//! hash of its faces, so that a file of another mesh is refused instead of
//! silently producing garbage.
//!
//! Files are little-endian binary (`COSMAMAP`, version 1), written and read
//! by [`TransferMap::to_bytes`] / [`TransferMap::from_bytes`]; the caller
//! does the file I/O.

use crate::mesh::TriMesh;

const MAGIC: &[u8; 8] = b"COSMAMAP";
const VERSION: u32 = 1;

/// Why a map cannot be read or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum TransferError {
    /// The bytes are not a cosma transfer map.
    #[error("not a cosma transfer map (bad magic bytes)")]
    Magic,
    /// A map written by another format version.
    #[error("transfer map version {0}, this cosma reads version 1")]
    Version(u32),
    /// The file ends early or has bytes left over.
    #[error("transfer map is {got} bytes, its header promises {expected}")]
    Length { got: usize, expected: usize },
    /// An entry refers to an input vertex that does not exist.
    #[error("entry {entry} uses input vertex {vertex}, the input has {len} vertices")]
    Corner { entry: usize, vertex: u32, len: u32 },
    /// The timestep has another vertex count than the remeshed input.
    #[error("the mesh has {got} vertices, the map was built for {expected}")]
    VertexCount { got: usize, expected: u32 },
    /// The timestep has another face count than the remeshed input.
    #[error("the mesh has {got} faces, the map was built for {expected}")]
    FaceCount { got: usize, expected: u32 },
    /// Same counts, other connectivity.
    #[error("the mesh's faces differ from those of the remeshed input (same counts, other connectivity)")]
    Connectivity,
    /// A semi-regular face refers to a vertex beyond the map's entries.
    #[error("semi-regular face {face} uses vertex {vertex}, the map has {len}")]
    Face { face: usize, vertex: u32, len: usize },
}

/// One semi-regular vertex as a point of an input face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// The input face, or [`crate::mesh::repair::ADDED_FACE`] for a face
    /// that repair added to close a hole (its corners are input vertices).
    pub face: u32,
    /// Its corners (input vertex ids).
    pub corners: [u32; 3],
    /// Barycentric weights of the corners, summing to 1.
    pub weights: [f64; 3],
}

/// The map from a solver mesh to its semi-regular mesh; see the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferMap {
    input_vertices: u32,
    input_faces: u32,
    input_hash: u64,
    anchors: Vec<Anchor>,
    faces: Vec<[u32; 3]>,
}

/// FNV-1a style hash over the face ids, one id per step (hashing byte by
/// byte costs more than the transfer itself); any renumbering changes it.
fn faces_hash(faces: &[[u32; 3]]) -> u64 {
    faces.iter().flatten().fold(0xcbf2_9ce4_8422_2325u64, |h, &v| (h ^ v as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The connectivity of a mesh in one comparable value: vertex and face
/// counts and the hash of the face list that [`TransferMap::check`] uses.
/// Two meshes with equal fingerprints have (up to a hash collision) the
/// same faces; the daemon keys the maps of a component's variants on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Fingerprint {
    /// Vertices of the mesh.
    pub vertices: u32,
    /// Faces of the mesh.
    pub faces: u32,
    /// FNV-1a hash of the face list, id by id: any renumbering changes it.
    pub hash: u64,
}

impl Fingerprint {
    /// The fingerprint of `mesh`'s connectivity (positions play no part).
    pub fn of(mesh: &TriMesh) -> Self {
        Self { vertices: mesh.positions.len() as u32, faces: mesh.faces.len() as u32, hash: faces_hash(&mesh.faces) }
    }
}

impl std::fmt::Display for Fingerprint {
    /// `{vertices}v{faces}f{hash as 16 hex digits}`: short, and safe in a
    /// store key or a file name.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}v{}f{:016x}", self.vertices, self.faces, self.hash)
    }
}

impl TransferMap {
    /// The connectivity of the input this map was built for: a timestep
    /// passes [`TransferMap::check`] exactly when its fingerprint is this.
    pub fn input_fingerprint(&self) -> Fingerprint {
        Fingerprint { vertices: self.input_vertices, faces: self.input_faces, hash: self.input_hash }
    }

    /// A map for `input` (the mesh the anchors refer to) onto a semi-regular
    /// mesh with `faces`, one anchor per semi-regular vertex.
    pub fn new(input: &TriMesh, anchors: Vec<Anchor>, faces: Vec<[u32; 3]>) -> Result<Self, TransferError> {
        let map = Self {
            input_vertices: input.positions.len() as u32,
            input_faces: input.faces.len() as u32,
            input_hash: faces_hash(&input.faces),
            anchors,
            faces,
        };
        map.validate()?;
        Ok(map)
    }

    fn validate(&self) -> Result<(), TransferError> {
        for (entry, a) in self.anchors.iter().enumerate() {
            if let Some(&vertex) = a.corners.iter().find(|&&v| v >= self.input_vertices) {
                return Err(TransferError::Corner { entry, vertex, len: self.input_vertices });
            }
        }
        let len = self.anchors.len();
        for (face, f) in self.faces.iter().enumerate() {
            if let Some(&vertex) = f.iter().find(|&&v| v as usize >= len) {
                return Err(TransferError::Face { face, vertex, len });
            }
        }
        Ok(())
    }

    /// One anchor per semi-regular vertex.
    pub fn anchors(&self) -> &[Anchor] {
        &self.anchors
    }

    /// Faces of the semi-regular mesh.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// Number of semi-regular vertices.
    pub fn len(&self) -> usize {
        self.anchors.len()
    }

    /// Whether the map has no vertices.
    pub fn is_empty(&self) -> bool {
        self.anchors.is_empty()
    }

    /// Checks that `step` has the remeshed input's connectivity.
    pub fn check(&self, step: &TriMesh) -> Result<(), TransferError> {
        if step.positions.len() != self.input_vertices as usize {
            return Err(TransferError::VertexCount { got: step.positions.len(), expected: self.input_vertices });
        }
        if step.faces.len() != self.input_faces as usize {
            return Err(TransferError::FaceCount { got: step.faces.len(), expected: self.input_faces });
        }
        if faces_hash(&step.faces) != self.input_hash {
            return Err(TransferError::Connectivity);
        }
        Ok(())
    }

    /// Semi-regular positions from a timestep's `positions` (the input's
    /// vertex order), written into `out` (cleared first; reuse it across
    /// timesteps). The caller has checked the connectivity once
    /// ([`TransferMap::check`]); only the vertex count is checked here.
    pub fn apply_positions(&self, positions: &[[f64; 3]], out: &mut Vec<[f64; 3]>) -> Result<(), TransferError> {
        if positions.len() != self.input_vertices as usize {
            return Err(TransferError::VertexCount { got: positions.len(), expected: self.input_vertices });
        }
        out.clear();
        out.reserve(self.anchors.len());
        out.extend(self.anchors.iter().map(|a| {
            let [p, q, r] = a.corners.map(|v| positions[v as usize]);
            let [u, v, w] = a.weights;
            [u * p[0] + v * q[0] + w * r[0], u * p[1] + v * q[1] + w * r[1], u * p[2] + v * q[2] + w * r[2]]
        }));
        Ok(())
    }

    /// The semi-regular mesh of timestep `step`, after checking its
    /// connectivity.
    pub fn apply(&self, step: &TriMesh) -> Result<TriMesh, TransferError> {
        self.check(step)?;
        let mut positions = Vec::new();
        self.apply_positions(&step.positions, &mut positions)?;
        Ok(TriMesh { positions, faces: self.faces.clone() })
    }

    /// The map as the bytes of a `COSMAMAP` file (see the module docs),
    /// which [`TransferMap::from_bytes`] reads back.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(self.expected_len());
        b.extend_from_slice(MAGIC);
        for x in [VERSION, self.input_vertices, self.input_faces] {
            b.extend_from_slice(&x.to_le_bytes());
        }
        b.extend_from_slice(&self.input_hash.to_le_bytes());
        b.extend_from_slice(&(self.anchors.len() as u32).to_le_bytes());
        b.extend_from_slice(&(self.faces.len() as u32).to_le_bytes());
        for a in &self.anchors {
            b.extend_from_slice(&a.face.to_le_bytes());
            a.corners.iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
            a.weights.iter().for_each(|w| b.extend_from_slice(&w.to_le_bytes()));
        }
        self.faces.iter().flatten().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
        b
    }

    const HEADER: usize = 8 + 4 * 3 + 8 + 4 * 2;
    const ANCHOR: usize = 4 * 4 + 8 * 3;

    fn expected_len(&self) -> usize {
        Self::HEADER + self.anchors.len() * Self::ANCHOR + self.faces.len() * 12
    }

    /// Reads a map written by [`TransferMap::to_bytes`], checking every
    /// count and index.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, TransferError> {
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(TransferError::Magic);
        }
        if bytes.len() < Self::HEADER {
            return Err(TransferError::Length { got: bytes.len(), expected: Self::HEADER });
        }
        let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
        let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().unwrap());
        let version = u32_at(8);
        if version != VERSION {
            return Err(TransferError::Version(version));
        }
        let (input_vertices, input_faces, input_hash) = (u32_at(12), u32_at(16), u64_at(20));
        let (n, m) = (u32_at(28) as usize, u32_at(32) as usize);
        let expected = Self::HEADER + n * Self::ANCHOR + m * 12;
        if bytes.len() != expected {
            return Err(TransferError::Length { got: bytes.len(), expected });
        }
        let mut o = Self::HEADER;
        let mut anchors = Vec::with_capacity(n);
        for _ in 0..n {
            let face = u32_at(o);
            let corners = [u32_at(o + 4), u32_at(o + 8), u32_at(o + 12)];
            let weights = [0, 1, 2].map(|k| f64::from_bits(u64_at(o + 16 + 8 * k)));
            anchors.push(Anchor { face, corners, weights });
            o += Self::ANCHOR;
        }
        let faces = (0..m).map(|j| [0, 1, 2].map(|k| u32_at(o + 12 * j + 4 * k))).collect();
        let map = Self { input_vertices, input_faces, input_hash, anchors, faces };
        map.validate()?;
        Ok(map)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_meshes::two_triangles;

    fn map() -> TransferMap {
        let input = two_triangles();
        let anchors = vec![
            Anchor { face: 0, corners: [0, 1, 2], weights: [1.0, 0.0, 0.0] },
            Anchor { face: 0, corners: [0, 1, 2], weights: [0.0, 0.5, 0.5] },
            Anchor { face: 1, corners: [2, 1, 3], weights: [0.25, 0.25, 0.5] },
        ];
        TransferMap::new(&input, anchors, vec![[0, 1, 2]]).unwrap()
    }

    #[test]
    fn apply_interpolates_the_moved_corners() {
        let mut step = two_triangles();
        step.positions.iter_mut().for_each(|p| p[2] = p[0] + p[1]);
        let out = map().apply(&step).unwrap();
        assert_eq!(out.positions[0], [0.0, 0.0, 0.0]);
        assert_eq!(out.positions[1], [0.5, 0.5, 1.0]);
        // 0.25 (0,1,1) + 0.25 (1,0,1) + 0.5 (1,1,2) = (0.75, 0.75, 1.5)
        assert_eq!(out.positions[2], [0.75, 0.75, 1.5]);
        assert_eq!(out.faces, vec![[0, 1, 2]]);
    }

    #[test]
    fn other_meshes_are_refused() {
        let m = map();
        let mut step = two_triangles();
        step.faces[1] = [1, 3, 2];
        assert_eq!(m.check(&step), Err(TransferError::Connectivity));
        step.faces.pop();
        assert_eq!(m.check(&step), Err(TransferError::FaceCount { got: 1, expected: 2 }));
        step.positions.pop();
        assert_eq!(m.check(&step), Err(TransferError::VertexCount { got: 3, expected: 4 }));
    }

    #[test]
    fn fingerprint_is_what_check_compares() {
        let m = map();
        let mut step = two_triangles();
        assert_eq!(Fingerprint::of(&step), m.input_fingerprint());
        // Positions play no part, faces do.
        step.positions[3] = [5.0, 5.0, 5.0];
        assert_eq!(Fingerprint::of(&step), m.input_fingerprint());
        step.faces[1] = [1, 3, 2];
        let other = Fingerprint::of(&step);
        assert_ne!(other, m.input_fingerprint());
        assert_eq!((other.vertices, other.faces), (4, 2));
        assert_eq!(m.check(&step), Err(TransferError::Connectivity));
        let shown = m.input_fingerprint().to_string();
        assert!(shown.starts_with("4v2f") && shown.len() == 4 + 16, "{shown}");
    }

    #[test]
    fn bytes_round_trip_and_corruption_is_named() {
        let m = map();
        let b = m.to_bytes();
        assert_eq!(TransferMap::from_bytes(&b).unwrap(), m);
        for cut in [0, 7, 20, b.len() - 1] {
            assert!(TransferMap::from_bytes(&b[..cut]).is_err(), "cut at {cut}");
        }
        let mut bad = b.clone();
        bad[0] = b'X';
        assert_eq!(TransferMap::from_bytes(&bad), Err(TransferError::Magic));
        let mut bad = b.clone();
        bad[8] = 9;
        assert_eq!(TransferMap::from_bytes(&bad), Err(TransferError::Version(9)));
        // Corner 4 of a 4-vertex input.
        let mut bad = b;
        bad[TransferMap::HEADER + 4..TransferMap::HEADER + 8].copy_from_slice(&4u32.to_le_bytes());
        assert_eq!(TransferMap::from_bytes(&bad), Err(TransferError::Corner { entry: 0, vertex: 4, len: 4 }));
    }
}
