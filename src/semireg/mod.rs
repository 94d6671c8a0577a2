//! Semi-regular meshes: a base mesh refined `level` times by 1-to-4 midpoint
//! subdivision, cut into one regular patch per base face.
//!
//! - [`subdivide`] builds the semi-regular mesh of a base mesh with cosma's
//!   vertex numbering (below); [`ingest`] recovers the patch grids of a mesh
//!   that is already semi-regular (the GALLOP files), from its connectivity
//!   alone, and says where it is not.
//! - [`SemiRegular`] holds the structure: for every base face the mesh vertex
//!   id at each node of its patch grid (grid order: see [`lattice`]).
//! - [`remesh()`] makes a semi-regular mesh of an irregular one (a solver's
//!   component), with the [`TransferMap`] that carries its later timesteps;
//!   [`variant`] maps a mesh of the same part with other connectivity onto
//!   that semi-regular mesh by closest points, if the shapes agree.
//! - [`PatchSet`] turns it into the padded patches the network reads, for one
//!   of three rotations, as precomputed gather tables.
//!
//! # Vertex numbering
//!
//! Base vertices keep their ids `0..V0` (the GALLOP convention). Level `k`
//! appends one vertex per edge of the level-`k-1` mesh, in the order of its
//! sorted edges `(low, high)`. Level-`k` faces: child `c` of face `j` is face
//! `c * F(k-1) + j`, `c = 0..2` the corner children (corner `c` first), `3`
//! the centre.
//!
//! The base mesh may have boundaries and non-manifold edges. Where a base
//! edge has more than two faces, "the face across" it is the other face of
//! lowest index.

mod fit;
mod ingest;
pub mod lattice;
mod patches;
mod regions;
pub mod remesh;
mod subdivide;
pub mod transfer;
pub mod variant;

pub use ingest::ingest;
pub use lattice::PaddedLayout;
pub use patches::{multiplicity, PadSource, PatchSet, Rotation};
pub use remesh::{
    flipped_at_corners, flipped_faces, remesh, sliver_faces, FitQuality, FoldSite, RemeshError, RemeshOptions,
    Remeshed, SLIVER_DEG,
};
pub use subdivide::subdivide;
pub use transfer::{Anchor, Fingerprint, TransferError, TransferMap};
pub use variant::{map_variant, Agreement, Variant, VariantError};

use crate::mesh::{MeshError, Topology};
use lattice::{grid_index, grid_len, side};

/// Lowest and highest refinement level cosma accepts.
pub const LEVELS: std::ops::RangeInclusive<u32> = 1..=5;

/// Why a mesh is not a semi-regular mesh over a base mesh, or a request
/// cannot be met.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum SemiRegError {
    /// The refinement level is outside [`LEVELS`].
    #[error("refinement level {0} is out of range (1 to 5)")]
    Level(u32),
    /// The base mesh itself is invalid.
    #[error("base mesh: {0}")]
    Base(MeshError),
    /// Two base faces use the same three vertices.
    #[error("base mesh: faces {first} and {second} have the same corners {a} {b} {c}", a = .corners[0], b = .corners[1], c = .corners[2])]
    DuplicateBaseFace { first: usize, second: usize, corners: [u32; 3] },
    /// The semi-regular mesh is invalid.
    #[error("mesh: {0}")]
    Mesh(MeshError),
    /// The face count is not `4^level` times the base face count.
    #[error("mesh has {faces} faces; level {level} over a base of {base_faces} faces needs {expected}")]
    FaceCount { faces: usize, base_faces: usize, level: u32, expected: usize },
    /// No level in [`LEVELS`] explains the face count.
    #[error("mesh has {faces} faces, not 4^L x {base_faces} (the base face count) for any level L from 1 to 5")]
    NoLevel { faces: usize, base_faces: usize },
    /// The vertex count differs from the subdivision's.
    #[error("mesh has {vertices} vertices; subdividing the base mesh {level} times gives {expected}")]
    VertexCount { vertices: usize, level: u32, expected: usize },
    /// A base face has no regular patch in the mesh.
    #[error("base face {face} ({a} {b} {c}): {reason}", a = .corners[0], b = .corners[1], c = .corners[2])]
    Patch { face: usize, corners: [u32; 3], reason: String },
    /// A fine face lies in two patches.
    #[error("mesh face {face} lies in the patches of base faces {first} and {second}")]
    Overlap { face: usize, first: usize, second: usize },
    /// Values for a per-vertex operation have the wrong length.
    #[error("{what}: got {got} values, expected {expected}")]
    Length { what: &'static str, got: usize, expected: usize },
}

/// The semi-regular structure of a mesh: base faces and, per base face, the
/// mesh vertex at every node of its regular patch grid.
#[derive(Debug, Clone)]
pub struct SemiRegular {
    level: u32,
    num_vertices: usize,
    num_base_vertices: usize,
    base_faces: Vec<[u32; 3]>,
    base_topology: Topology,
    /// `base_faces.len() * grid_len` vertex ids, patch by patch, grid order.
    grids: Vec<u32>,
}

impl SemiRegular {
    fn from_parts(
        level: u32,
        num_vertices: usize,
        num_base_vertices: usize,
        base_faces: Vec<[u32; 3]>,
        grids: Vec<u32>,
    ) -> Self {
        let base_topology = Topology::new(num_base_vertices, &base_faces);
        Self { level, num_vertices, num_base_vertices, base_faces, base_topology, grids }
    }

    /// Refinement level: each base face is split into `4^level` faces.
    pub fn level(&self) -> u32 {
        self.level
    }

    /// Edges per patch side, `2^level`.
    pub fn side(&self) -> usize {
        side(self.level)
    }

    /// Nodes per unpadded patch, `(n+1)(n+2)/2` (153 at level 4).
    pub fn grid_len(&self) -> usize {
        grid_len(self.side())
    }

    /// Number of patches: one per base face.
    pub fn num_patches(&self) -> usize {
        self.base_faces.len()
    }

    /// Number of vertices of the semi-regular mesh.
    pub fn num_vertices(&self) -> usize {
        self.num_vertices
    }

    /// Number of base vertices (ids `0..` of the mesh).
    pub fn num_base_vertices(&self) -> usize {
        self.num_base_vertices
    }

    /// The base faces, one per patch.
    pub fn base_faces(&self) -> &[[u32; 3]] {
        &self.base_faces
    }

    /// The adjacency of the base mesh.
    pub fn base_topology(&self) -> &Topology {
        &self.base_topology
    }

    /// Mesh vertex ids of patch `f` in grid order.
    pub fn grid(&self, f: usize) -> &[u32] {
        let g = self.grid_len();
        &self.grids[f * g..(f + 1) * g]
    }

    /// Mesh vertex at weights `w` (of the base face's corners, all `>= 0`).
    pub fn vertex(&self, f: usize, w: [i32; 3]) -> u32 {
        self.grid(f)[grid_index(self.side(), w)]
    }

    /// The mesh vertex of base face `g` whose weights are given per base
    /// vertex id: `pairs` names each corner of `g` once.
    fn vertex_by_corner(&self, g: usize, pairs: [(u32, i32); 3]) -> u32 {
        let corners = self.base_faces[g];
        let mut w = [0i32; 3];
        for (v, weight) in pairs {
            let k = corners.iter().position(|&c| c == v).expect("fan vertex is a corner of its face");
            w[k] += weight;
        }
        self.vertex(g, w)
    }

    /// The faces of the semi-regular mesh, generated from the patch grids in
    /// the orientation of their base faces (`4^level` per base face).
    pub fn faces(&self) -> Vec<[u32; 3]> {
        let n = self.side() as i32;
        let mut out = Vec::with_capacity(self.num_patches() * (n * n) as usize);
        for f in 0..self.num_patches() {
            for_each_lattice_triangle(n, |t| out.push(t.map(|w| self.vertex(f, w))));
        }
        out
    }
}

/// Calls `visit` with the three weight vectors of every small triangle of a
/// patch with `n` edges per side, each ordered like the base face's corners
/// (so the triangles keep the base face's orientation).
fn for_each_lattice_triangle(n: i32, mut visit: impl FnMut([[i32; 3]; 3])) {
    for w1 in 0..n {
        for w2 in 0..n - w1 {
            let w0 = n - w1 - w2;
            // "Up" triangle: corners towards f0, f1, f2 from (w0, w1, w2).
            visit([[w0, w1, w2], [w0 - 1, w1 + 1, w2], [w0 - 1, w1, w2 + 1]]);
            if w0 >= 2 {
                // "Down" triangle, in the same rotational sense.
                visit([[w0 - 1, w1 + 1, w2], [w0 - 2, w1 + 1, w2 + 1], [w0 - 1, w1, w2 + 1]]);
            }
        }
    }
}

/// Two base faces on the same three vertices would make patches ambiguous.
pub(crate) fn check_duplicate_faces(faces: &[[u32; 3]]) -> Result<(), SemiRegError> {
    let mut seen: std::collections::HashMap<[u32; 3], usize> = std::collections::HashMap::with_capacity(faces.len());
    for (f, &corners) in faces.iter().enumerate() {
        let mut key = corners;
        key.sort_unstable();
        if let Some(&first) = seen.get(&key) {
            return Err(SemiRegError::DuplicateBaseFace { first, second: f, corners });
        }
        seen.insert(key, f);
    }
    Ok(())
}
