//! Triangle meshes: the plain data type every other module works on, its
//! adjacency queries ([`Topology`]) and file I/O ([`io`]).
//!
//! Vertex ids are `u32` (a solver component never has 4 billion vertices, and
//! halving the index tables matters for the gather tables of `semireg`).
//! Positions are `f64` for geometry; the network converts to `f32` itself.

pub mod distance;
pub mod geometry;
pub mod handles;
pub mod io;
pub mod refine;
pub mod repair;
pub mod shapes;
pub mod simplify;
#[cfg(test)]
pub(crate) mod test_meshes;
mod topology;

pub use distance::{p2s, p2s_symmetric, ClosestPoint, Curves, DistanceError, P2s, P2sSymmetric, Surface};
pub use io::{IoError, MeshFormat, ScalarLocation, Scalars};

pub use topology::{EdgeFaces, Topology, ValenceHistogram};

/// A triangle mesh: vertex positions and faces as triples of vertex ids.
///
/// The vertex order is meaningful (semi-regular meshes store their base
/// vertices first), so nothing in cosma reorders or drops vertices behind the
/// caller's back; an unreferenced vertex is kept.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TriMesh {
    /// One `[x, y, z]` per vertex.
    pub positions: Vec<[f64; 3]>,
    /// One triple of vertex ids per face, counter-clockwise seen from outside
    /// when the mesh is oriented.
    pub faces: Vec<[u32; 3]>,
}

/// Why a mesh is not valid: found by [`TriMesh::validate`], named by element.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum MeshError {
    /// A face refers to a vertex that does not exist.
    #[error("face {face} uses vertex {index}, mesh has {len} vertices")]
    IndexOutOfRange { face: usize, index: u64, len: usize },
    /// A coordinate is NaN or infinite.
    #[error("vertex {vertex} has a non-finite coordinate {value}")]
    NonFinite { vertex: usize, value: f64 },
    /// The same vertex appears twice in one face.
    #[error("face {face} repeats vertex {index}: {a} {b} {c}", a = .corners[0], b = .corners[1], c = .corners[2])]
    DegenerateFace { face: usize, index: u32, corners: [u32; 3] },
    /// There are no faces (or no vertices) at all.
    #[error("mesh has no faces")]
    Empty,
}

impl TriMesh {
    /// A mesh from positions and faces, checked with [`TriMesh::validate`].
    pub fn new(positions: Vec<[f64; 3]>, faces: Vec<[u32; 3]>) -> Result<Self, MeshError> {
        let mesh = Self { positions, faces };
        mesh.validate()?;
        Ok(mesh)
    }

    /// Number of vertices.
    pub fn num_vertices(&self) -> usize {
        self.positions.len()
    }

    /// Number of faces.
    pub fn num_faces(&self) -> usize {
        self.faces.len()
    }

    /// Checks what every consumer relies on: at least one face, indices in
    /// range, finite coordinates, three distinct corners per face.
    pub fn validate(&self) -> Result<(), MeshError> {
        if self.faces.is_empty() {
            return Err(MeshError::Empty);
        }
        for (vertex, p) in self.positions.iter().enumerate() {
            if let Some(&value) = p.iter().find(|x| !x.is_finite()) {
                return Err(MeshError::NonFinite { vertex, value });
            }
        }
        let len = self.positions.len();
        for (face, f) in self.faces.iter().enumerate() {
            if let Some(&index) = f.iter().find(|&&v| v as usize >= len) {
                return Err(MeshError::IndexOutOfRange { face, index: index as u64, len });
            }
            if f[0] == f[1] || f[1] == f[2] || f[0] == f[2] {
                let index = if f[0] == f[1] || f[0] == f[2] { f[0] } else { f[1] };
                return Err(MeshError::DegenerateFace { face, index, corners: *f });
            }
        }
        Ok(())
    }

    /// The adjacency structure of this mesh (edges, boundary, valences, face
    /// neighbours). Built in O(faces); build it once and keep it.
    pub fn topology(&self) -> Topology {
        Topology::new(self.positions.len(), &self.faces)
    }

    /// Axis-aligned bounding box `(min, max)`, or `None` for a mesh without
    /// vertices.
    pub fn bounding_box(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.positions.first()?;
        Some(self.positions.iter().fold((first, first), |(mut lo, mut hi), p| {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
            (lo, hi)
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use super::test_meshes::triangle as tri;

    #[test]
    fn validate_accepts_a_triangle() {
        assert_eq!(tri().validate(), Ok(()));
    }

    #[test]
    fn validate_names_the_bad_element() {
        let mut m = tri();
        m.faces.push([0, 1, 7]);
        assert_eq!(m.validate(), Err(MeshError::IndexOutOfRange { face: 1, index: 7, len: 3 }));
        let mut m = tri();
        m.positions[2][1] = f64::NAN;
        assert!(matches!(m.validate(), Err(MeshError::NonFinite { vertex: 2, .. })));
        let mut m = tri();
        m.faces[0] = [0, 2, 2];
        assert!(matches!(m.validate(), Err(MeshError::DegenerateFace { face: 0, index: 2, .. })));
        assert_eq!(TriMesh::default().validate(), Err(MeshError::Empty));
    }

    #[test]
    fn bounding_box_spans_the_vertices() {
        assert_eq!(tri().bounding_box(), Some(([0.0; 3], [1.0, 1.0, 0.0])));
    }
}
