//! Cleaning solver and scan meshes before remeshing: what is safe to repair
//! is repaired and counted, what is not is rejected with the element named.
//!
//! Repaired, in this order:
//! - faces that repeat a vertex id are dropped (they have no surface);
//! - vertices at exactly the same position are welded (solvers write one
//!   node per part at shared interfaces; a tolerance would weld a thin
//!   gap shut, so only exact duplicates are merged);
//! - faces over the same three vertices as an earlier face are dropped;
//! - at a non-manifold edge (three or more faces) the faces are paired into
//!   the sheets that touch there and any face left over is cut open, and
//!   vertices where sheets touch (bow-ties) are split, so every edge has one
//!   or two faces: the surface is unchanged, it may gain boundaries;
//! - holes of one missing triangle are closed with it (one way to close
//!   them; bigger holes stay, they may be real);
//! - faces are oriented consistently per connected piece (closed pieces
//!   outward);
//! - vertices used by no face are dropped.
//!
//! Rejected: out-of-range indices, non-finite coordinates, no faces left, and
//! a piece that cannot be oriented (a Möbius strip).
//!
//! The result keeps the provenance of every vertex and face, so that a map
//! built on the repaired mesh can be applied to the original's later
//! timesteps (same connectivity, moved vertices).

use std::collections::HashMap;

use super::geometry::{area, area_vector, cross, dot, normalize, scale, sub};
use super::{MeshError, TriMesh};

/// Why a mesh cannot be repaired.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum RepairError {
    /// An index is out of range or a coordinate is not finite.
    #[error("{0}")]
    Invalid(MeshError),
    /// Nothing is left after dropping degenerate faces.
    #[error("no usable faces: all {faces} faces repeat a vertex")]
    NoFaces { faces: usize },
    /// A piece is not orientable; `face` is an input face of it.
    #[error("the piece containing input face {face} is not orientable (a Möbius strip): cannot be remeshed")]
    NonOrientable { face: usize },
}

/// What [`repair`] changed, for the user to read.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RepairReport {
    /// Faces dropped because they repeat a vertex id (before or after welding).
    pub degenerate_faces: usize,
    /// Vertices merged into an earlier vertex at exactly the same position.
    pub welded_vertices: usize,
    /// Faces dropped because an earlier face has the same three vertices in
    /// the same orientation.
    pub duplicate_faces: usize,
    /// Faces dropped in pairs: the same three vertices in both orientations
    /// (a zero-thickness flap).
    pub flap_faces: usize,
    /// Edges that had three or more faces: their faces are paired into the
    /// sheets that touch there, and faces left unpaired are cut open.
    pub non_manifold_edges: usize,
    /// Faces at non-manifold edges that no sheet claimed, cut open (each
    /// gains a boundary edge).
    pub non_manifold_cut: usize,
    /// Holes of one missing triangle, closed with it.
    pub closed_holes: usize,
    /// Extra vertices created by splitting where sheets touch.
    pub split_vertices: usize,
    /// Small handles (topological noise) cut out and closed with discs; see
    /// [`super::handles`]. Set by the remesher, which knows the scale.
    pub handles_cut: usize,
    /// Input faces removed with them.
    pub handle_faces: usize,
    /// Faces whose orientation was reversed to agree with their piece.
    pub reoriented_faces: usize,
    /// Input vertices used by no face (dropped).
    pub isolated_vertices: usize,
    /// Faces with distinct corners but zero area (kept: they cover a segment).
    pub zero_area_faces: usize,
    /// Faces per connected piece, largest first.
    pub pieces: Vec<usize>,
}

impl RepairReport {
    /// Whether anything was changed (zero-area faces and pieces are
    /// information, not changes).
    pub fn changed(&self) -> bool {
        self.degenerate_faces
            + self.welded_vertices
            + self.duplicate_faces
            + self.flap_faces
            + self.non_manifold_edges
            + self.split_vertices
            + self.closed_holes
            + self.handles_cut
            + self.reoriented_faces
            + self.isolated_vertices
            > 0
    }

    /// One line per change, for logs (empty when nothing changed).
    pub fn lines(&self) -> Vec<String> {
        let handles = format!(
            "small handles (topological noise) cut out, {} faces replaced by discs over their rims",
            self.handle_faces
        );
        let items = [
            (self.degenerate_faces, "faces repeating a vertex dropped"),
            (self.welded_vertices, "duplicate vertices welded"),
            (self.duplicate_faces, "duplicate faces dropped"),
            (self.flap_faces, "faces of zero-thickness flaps (a face in both orientations) dropped"),
            (self.non_manifold_edges, "non-manifold edges resolved into the sheets that touch there"),
            (self.non_manifold_cut, "faces at non-manifold edges claimed by no sheet, cut open"),
            (self.split_vertices, "vertices split where sheets touch"),
            (self.closed_holes, "holes of one missing triangle closed"),
            (self.handles_cut, handles.as_str()),
            (self.reoriented_faces, "faces reoriented"),
            (self.isolated_vertices, "isolated vertices dropped"),
        ];
        items.iter().filter(|(n, _)| *n > 0).map(|(n, what)| format!("{n} {what}")).collect()
    }
}

/// The origin of a face that repair added to close a hole: it is no face of
/// the input, but its corners are input vertices.
pub const ADDED_FACE: u32 = u32::MAX;

/// A repaired mesh with the provenance of its elements.
#[derive(Debug, Clone)]
pub struct Repaired {
    /// The clean mesh: manifold edges, consistent orientation, no unused
    /// vertices.
    pub mesh: TriMesh,
    /// For each vertex of `mesh`, the input vertex it comes from.
    pub vertex_origin: Vec<u32>,
    /// For each face of `mesh`, the input face it comes from, or
    /// [`ADDED_FACE`] for a face that closes a hole.
    pub face_origin: Vec<u32>,
    /// What was changed.
    pub report: RepairReport,
}

/// Union-find over dense ids `0..n`, smallest id as the root.
pub(crate) struct UnionFind(Vec<u32>);

impl UnionFind {
    pub(crate) fn new(n: usize) -> Self {
        Self((0..n as u32).collect())
    }
    pub(crate) fn find(&mut self, mut x: u32) -> u32 {
        while self.0[x as usize] != x {
            let up = self.0[self.0[x as usize] as usize];
            self.0[x as usize] = up;
            x = up;
        }
        x
    }
    pub(crate) fn union(&mut self, a: u32, b: u32) {
        let (a, b) = (self.find(a), self.find(b));
        if a != b {
            self.0[a.max(b) as usize] = a.min(b);
        }
    }
}

/// Repairs `input` as the module docs describe.
pub fn repair(input: &TriMesh) -> Result<Repaired, RepairError> {
    let n = input.positions.len();
    for (vertex, p) in input.positions.iter().enumerate() {
        if let Some(&value) = p.iter().find(|x| !x.is_finite()) {
            return Err(RepairError::Invalid(MeshError::NonFinite { vertex, value }));
        }
    }
    for (face, f) in input.faces.iter().enumerate() {
        if let Some(&index) = f.iter().find(|&&v| v as usize >= n) {
            return Err(RepairError::Invalid(MeshError::IndexOutOfRange { face, index: index as u64, len: n }));
        }
    }
    if input.faces.is_empty() {
        return Err(RepairError::Invalid(MeshError::Empty));
    }
    let mut report = RepairReport::default();

    // Weld exact duplicates (-0.0 and 0.0 are the same position).
    let key = |p: [f64; 3]| p.map(|x| if x == 0.0 { 0u64 } else { x.to_bits() });
    let mut first_at: HashMap<[u64; 3], u32> = HashMap::with_capacity(n);
    let weld: Vec<u32> =
        (0..n as u32).map(|v| *first_at.entry(key(input.positions[v as usize])).or_insert(v)).collect();

    // Faces after welding, without repeated corners or duplicates. A face
    // written twice with opposite orientations is a zero-thickness flap (the
    // two sides of one membrane): both copies go, or their edges would be
    // non-manifold. The same orientation twice is one face.
    let canonical = |w: [u32; 3]| {
        let k = (0..3).min_by_key(|&k| w[k]).unwrap();
        [w[k], w[(k + 1) % 3], w[(k + 2) % 3]]
    };
    let mut welded: Vec<Option<[u32; 3]>> = Vec::with_capacity(input.faces.len());
    let mut first: HashMap<[u32; 3], usize> = HashMap::with_capacity(input.faces.len());
    for t in &input.faces {
        let w = t.map(|v| weld[v as usize]);
        if w[0] == w[1] || w[1] == w[2] || w[0] == w[2] {
            report.degenerate_faces += 1;
            welded.push(None);
            continue;
        }
        let c = canonical(w);
        let mut s = w;
        s.sort_unstable();
        match first.get(&s) {
            Some(&g) => {
                let other = welded[g].map(canonical);
                if other == Some(c) {
                    report.duplicate_faces += 1;
                } else if other.is_some() {
                    report.flap_faces += 2;
                    welded[g] = None;
                }
                welded.push(None);
            }
            None => {
                first.insert(s, welded.len());
                welded.push(Some(w));
            }
        }
    }
    let mut faces: Vec<[u32; 3]> = Vec::with_capacity(input.faces.len());
    let mut origin: Vec<u32> = Vec::with_capacity(input.faces.len());
    for (f, w) in welded.iter().enumerate() {
        if let Some(w) = w {
            faces.push(*w);
            origin.push(f as u32);
        }
    }
    if faces.is_empty() {
        return Err(RepairError::NoFaces { faces: input.faces.len() });
    }
    let used = {
        let mut used = vec![false; n];
        faces.iter().flatten().for_each(|&v| used[v as usize] = true);
        used
    };
    report.welded_vertices = (0..n).filter(|&v| weld[v] as usize != v && used[weld[v] as usize]).count();
    report.isolated_vertices = (0..n).filter(|&v| weld[v] as usize == v && !used[v]).count();

    // Edges -> (face, corner) uses, to find manifold edges.
    let mut uses: Vec<([u32; 2], u32)> = Vec::with_capacity(3 * faces.len());
    for (f, t) in faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            uses.push(([a.min(b), a.max(b)], f as u32));
        }
    }
    uses.sort_unstable();
    // Corner ids: 3 f + k. Corners of one vertex joined across manifold edges
    // become one output vertex; a vertex whose corners stay in several groups
    // is split.
    let mut uf = UnionFind::new(3 * faces.len());
    let corner =
        |faces: &[[u32; 3]], f: u32, v: u32| 3 * f + faces[f as usize].iter().position(|&x| x == v).unwrap() as u32;
    let mut manifold_pairs: Vec<(u32, u32, [u32; 2])> = Vec::new();
    let mut i = 0;
    while i < uses.len() {
        let mut j = i + 1;
        while j < uses.len() && uses[j].0 == uses[i].0 {
            j += 1;
        }
        match j - i {
            2 => {
                let (e, f, g) = (uses[i].0, uses[i].1, uses[i + 1].1);
                for v in e {
                    uf.union(corner(&faces, f, v), corner(&faces, g, v));
                }
                manifold_pairs.push((f, g, e));
            }
            1 => {}
            _ => {
                report.non_manifold_edges += 1;
                let e = uses[i].0;
                let fs: Vec<u32> = uses[i..j].iter().map(|u| u.1).collect();
                let pairs = sheets_around_edge(&input.positions, &faces, e, &fs);
                report.non_manifold_cut += fs.len() - 2 * pairs.len();
                for (f, g) in pairs {
                    for v in e {
                        uf.union(corner(&faces, f, v), corner(&faces, g, v));
                    }
                    manifold_pairs.push((f, g, e));
                }
            }
        }
        i = j;
    }
    // Output vertex per corner group, numbered by first appearance.
    let mut group_vertex: HashMap<u32, u32> = HashMap::new();
    let mut vertex_origin: Vec<u32> = Vec::new();
    let mut out_faces: Vec<[u32; 3]> = Vec::with_capacity(faces.len());
    let mut groups_per_vertex = vec![0u32; n];
    for (f, t) in faces.iter().enumerate() {
        let mut o = [0u32; 3];
        for k in 0..3 {
            let root = uf.find(3 * f as u32 + k as u32);
            o[k] = *group_vertex.entry(root).or_insert_with(|| {
                vertex_origin.push(t[k]);
                groups_per_vertex[t[k] as usize] += 1;
                (vertex_origin.len() - 1) as u32
            });
        }
        out_faces.push(o);
    }
    report.split_vertices = groups_per_vertex.iter().map(|&g| g.saturating_sub(1) as usize).sum();
    report.closed_holes =
        close_triangle_holes(&mut faces, &mut out_faces, &mut origin, &mut manifold_pairs, &vertex_origin);

    // Orientation: breadth-first over manifold edges, per piece.
    let mut adj: Vec<Vec<(u32, [u32; 2])>> = vec![Vec::new(); faces.len()];
    for &(f, g, e) in &manifold_pairs {
        adj[f as usize].push((g, e));
        adj[g as usize].push((f, e));
    }
    let runs_forward = |t: [u32; 3], a: u32, b: u32| (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b);
    let mut flip = vec![false; faces.len()];
    let mut piece = vec![u32::MAX; faces.len()];
    let mut pieces: Vec<Vec<u32>> = Vec::new();
    for start in 0..faces.len() {
        if piece[start] != u32::MAX {
            continue;
        }
        let id = pieces.len() as u32;
        let mut members = vec![start as u32];
        piece[start] = id;
        let mut head = 0;
        while head < members.len() {
            let f = members[head] as usize;
            head += 1;
            for &(g, [a, b]) in &adj[f] {
                let g = g as usize;
                // Faces agree when they run their shared edge in opposite directions.
                let f_fwd = runs_forward(faces[f], a, b) != flip[f];
                let g_fwd_as_is = runs_forward(faces[g], a, b);
                let want_flip_g = g_fwd_as_is == f_fwd;
                if piece[g] == u32::MAX {
                    piece[g] = id;
                    flip[g] = want_flip_g;
                    members.push(g as u32);
                } else if flip[g] != want_flip_g {
                    return Err(RepairError::NonOrientable { face: origin[start] as usize });
                }
            }
        }
        pieces.push(members);
    }
    let positions: Vec<[f64; 3]> = vertex_origin.iter().map(|&v| input.positions[v as usize]).collect();
    for members in &pieces {
        let closed = members.iter().all(|&f| adj[f as usize].len() == 3);
        let flipped = members.iter().filter(|&&f| flip[f as usize]).count();
        // Closed pieces outward (positive signed volume); open ones keep the
        // orientation most of their input faces had.
        let reverse_all = if closed {
            let vol: f64 = members
                .iter()
                .map(|&f| {
                    let mut t = out_faces[f as usize].map(|v| positions[v as usize]);
                    if flip[f as usize] {
                        t.swap(1, 2);
                    }
                    dot(t[0], area_vector(t[0], t[1], t[2]))
                })
                .sum();
            vol < 0.0
        } else {
            2 * flipped > members.len()
        };
        for &f in members {
            let f = f as usize;
            flip[f] ^= reverse_all;
            if flip[f] {
                out_faces[f].swap(1, 2);
                report.reoriented_faces += 1;
            }
        }
    }
    let mut sizes: Vec<usize> = pieces.iter().map(Vec::len).collect();
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    report.pieces = sizes;
    report.zero_area_faces = out_faces
        .iter()
        .filter(|t| {
            let [a, b, c] = t.map(|v| positions[v as usize]);
            area(a, b, c) == 0.0 || sub(a, b) == [0.0; 3]
        })
        .count();
    Ok(Repaired { mesh: TriMesh { positions, faces: out_faces }, vertex_origin, face_origin: origin, report })
}

/// Closes every hole of exactly one missing triangle (three boundary edges
/// `a b`, `b c`, `c a` whose corners have no other boundary edge) with that
/// triangle, added as face [`ADDED_FACE`] of the input. Such a hole has
/// one way to be closed; scans have them where a flap or a fin was cut
/// away, and left open each pins three corners of the base mesh as a
/// boundary that no collapse may remove. Bigger holes stay open: how to
/// close them is a guess, and on solver meshes they are real (bolt holes).
/// Returns the number of holes closed.
fn close_triangle_holes(
    faces: &mut Vec<[u32; 3]>,
    out_faces: &mut Vec<[u32; 3]>,
    origin: &mut Vec<u32>,
    manifold_pairs: &mut Vec<(u32, u32, [u32; 2])>,
    vertex_origin: &[u32],
) -> usize {
    let key = |a: u32, b: u32| [a.min(b), a.max(b)];
    let mut edge_faces: HashMap<[u32; 2], (u32, u32)> = HashMap::with_capacity(3 * out_faces.len());
    for (f, t) in out_faces.iter().enumerate() {
        for k in 0..3 {
            edge_faces.entry(key(t[k], t[(k + 1) % 3])).or_insert((0, f as u32)).0 += 1;
        }
    }
    let mut boundary_nbrs: HashMap<u32, Vec<u32>> = HashMap::new();
    let mut boundary: Vec<[u32; 2]> = edge_faces.iter().filter(|(_, &(n, _))| n == 1).map(|(&e, _)| e).collect();
    boundary.sort_unstable();
    for &[a, b] in &boundary {
        boundary_nbrs.entry(a).or_default().push(b);
        boundary_nbrs.entry(b).or_default().push(a);
    }
    let mut closed = 0;
    for &[a, b] in &boundary {
        let (na, nb) = (&boundary_nbrs[&a], &boundary_nbrs[&b]);
        if na.len() != 2 || nb.len() != 2 {
            continue;
        }
        let Some(&c) = na.iter().find(|&&c| c != b && c > b && nb.contains(&c)) else { continue };
        if boundary_nbrs[&c].len() != 2 {
            continue;
        }
        let sides = [key(a, b), key(b, c), key(c, a)].map(|e| edge_faces[&e].1);
        // A lone triangle has three boundary edges too: they are its own.
        if sides[0] == sides[1] || sides[1] == sides[2] || sides[0] == sides[2] {
            continue;
        }
        // The face on a-b runs it one way; the new face runs it the other.
        let t = out_faces[sides[0] as usize];
        let forward = (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b);
        let new = if forward { [b, a, c] } else { [a, b, c] };
        let f = out_faces.len() as u32;
        out_faces.push(new);
        faces.push(new.map(|v| vertex_origin[v as usize]));
        origin.push(ADDED_FACE);
        for (&g, (x, y)) in sides.iter().zip([(a, b), (b, c), (c, a)]) {
            let (x, y) = (vertex_origin[x as usize], vertex_origin[y as usize]);
            manifold_pairs.push((g, f, key(x, y)));
        }
        closed += 1;
    }
    closed
}

/// Pairs of the faces `fs` around the non-manifold edge `e` that are one
/// surface sheet: sheets that touch along an edge (two parts of a scan
/// pressed together, a lip on a lip) each bring two faces to it, and the
/// faces of one sheet are neighbours around the edge with the material
/// between them. A face's partner is therefore the next face around the
/// edge on its back side (against its normal), and a pair is kept only when
/// the choice is mutual and the two run the edge in opposite directions (as
/// faces of one oriented sheet do). Faces left unpaired are cut open: each
/// keeps the edge as a boundary of its own. The back side is the material
/// side when the input's normals point out of it, as solver and scan
/// output does; with inverted normals the pairs are made across the gap
/// instead, which is as manifold but joins the two parts at the edge.
fn sheets_around_edge(positions: &[[f64; 3]], faces: &[[u32; 3]], e: [u32; 2], fs: &[u32]) -> Vec<(u32, u32)> {
    let [a, b] = e.map(|v| positions[v as usize]);
    let axis = normalize(sub(b, a));
    // Each face as (angle of its third corner around the axis, whether its
    // back side lies towards increasing angle, whether it runs a -> b).
    let perp = |p: [f64; 3]| {
        let d = sub(p, a);
        sub(d, scale(axis, dot(d, axis)))
    };
    let third = |t: [u32; 3]| t.into_iter().find(|&v| v != e[0] && v != e[1]).expect("a face has three corners");
    let u = normalize(perp(positions[third(faces[fs[0] as usize]) as usize]));
    let w = cross(axis, u);
    let mut around: Vec<(f64, bool, bool, u32)> = fs
        .iter()
        .map(|&f| {
            let t = faces[f as usize];
            let d = perp(positions[third(t) as usize]);
            let n = area_vector(positions[t[0] as usize], positions[t[1] as usize], positions[t[2] as usize]);
            // Turning d towards increasing angle is moving along axis x d.
            let back_up = dot(n, cross(axis, d)) < 0.0;
            let forward = (0..3).any(|k| t[k] == e[0] && t[(k + 1) % 3] == e[1]);
            (dot(d, w).atan2(dot(d, u)), back_up, forward, f)
        })
        .collect();
    if around.iter().any(|x| !x.0.is_finite()) || axis == [0.0; 3] {
        return Vec::new();
    }
    around.sort_by(|x, y| x.0.total_cmp(&y.0));
    let m = around.len();
    let partner = |k: usize| if around[k].1 { (k + 1) % m } else { (k + m - 1) % m };
    (0..m)
        .filter(|&k| {
            let p = partner(k);
            k < p && partner(p) == k && around[k].2 != around[p].2
        })
        .map(|k| (around[k].3, around[partner(k)].3))
        .collect()
}

/// Connected pieces of a mesh (faces joined across shared edges): for each
/// face its piece id, pieces numbered by their lowest face.
pub fn pieces(mesh: &TriMesh) -> Vec<u32> {
    let topo = mesh.topology();
    let mut uf = UnionFind::new(mesh.faces.len());
    for e in 0..topo.edges().len() {
        let fs = topo.edge_faces(e);
        for w in fs.windows(2) {
            uf.union(w[0], w[1]);
        }
    }
    let mut id: HashMap<u32, u32> = HashMap::new();
    (0..mesh.faces.len() as u32)
        .map(|f| {
            let r = uf.find(f);
            let next = id.len() as u32;
            *id.entry(r).or_insert(next)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_meshes::*;

    #[test]
    fn clean_mesh_is_unchanged() {
        let m = tetrahedron();
        let r = repair(&m).unwrap();
        assert!(!r.report.changed(), "{:?}", r.report);
        assert_eq!(r.mesh.faces.len(), 4);
        assert_eq!(r.report.pieces, vec![4]);
        assert_eq!(r.mesh, m);
        assert_eq!(r.vertex_origin, vec![0, 1, 2, 3]);
    }

    #[test]
    fn duplicates_are_welded_and_dropped() {
        // Two triangles sharing an edge, written with separate vertices 3, 4
        // at the positions of 1, 2, one face twice and one degenerate face,
        // plus an unused vertex.
        let positions = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
            [5.0; 3],
        ];
        let faces = vec![[0, 1, 2], [3, 5, 4], [0, 1, 2], [0, 0, 1]];
        let r = repair(&TriMesh { positions, faces }).unwrap();
        assert_eq!(r.report.welded_vertices, 2);
        assert_eq!(r.report.duplicate_faces, 1);
        assert_eq!(r.report.degenerate_faces, 1);
        assert_eq!(r.report.isolated_vertices, 1);
        assert_eq!(r.mesh.faces.len(), 2);
        assert_eq!(r.mesh.positions.len(), 4);
        assert_eq!(r.face_origin, vec![0, 1]);
        assert_eq!(r.report.pieces, vec![2]);
        assert_eq!(r.mesh.topology().boundary_edges().count(), 4);
    }

    #[test]
    fn a_face_in_both_orientations_is_a_flap_and_goes() {
        let mut m = tetrahedron();
        let extra = [m.faces[0][0], m.faces[0][2], m.faces[0][1]];
        m.faces.push(extra);
        let r = repair(&m).unwrap();
        assert_eq!(r.report.flap_faces, 2);
        // Both copies go; the hole of one triangle they leave is closed
        // again, as a face repair added.
        assert_eq!(r.report.closed_holes, 1);
        assert_eq!(r.mesh.faces.len(), 4);
        assert_eq!(r.face_origin, vec![1, 2, 3, ADDED_FACE]);
        assert_eq!(r.mesh.topology().boundary_edges().count(), 0);
        assert_eq!(r.report.reoriented_faces, 0);
    }

    #[test]
    fn a_lone_triangle_is_not_closed_into_a_flap() {
        let r = repair(&triangle()).unwrap();
        assert_eq!(r.report.closed_holes, 0);
        assert_eq!(r.mesh.faces.len(), 1);
    }

    #[test]
    fn a_missing_triangle_is_closed_and_bigger_holes_stay() {
        // An octahedron without one face: one hole of three edges.
        let o = double_cone(4); // an octahedron
        let mut m = o.clone();
        let gone = m.faces.remove(3);
        let r = repair(&m).unwrap();
        assert_eq!(r.report.closed_holes, 1);
        assert_eq!(r.mesh.faces.len(), 8);
        assert!(r.mesh.faces.iter().any(|t| {
            let mut a = t.map(|v| r.vertex_origin[v as usize]);
            let mut b = gone;
            a.sort_unstable();
            b.sort_unstable();
            a == b
        }));
        assert_eq!(r.report.reoriented_faces, 0);
        // Without two faces that share an edge the hole has four edges and stays.
        let mut m = o.clone();
        let t = m.faces[0];
        let other = (1..m.faces.len()).find(|&g| m.faces[g].iter().filter(|v| t.contains(v)).count() == 2).unwrap();
        m.faces.remove(other);
        m.faces.remove(0);
        let r = repair(&m).unwrap();
        assert_eq!(r.report.closed_holes, 0);
        assert_eq!(r.mesh.topology().boundary_edges().count(), 4);
    }

    #[test]
    fn touching_sheets_are_paired_not_cut() {
        // Two tetrahedra sharing one edge (0-1): four faces on it. Paired
        // into the two solids, nothing is cut open and no boundary appears.
        let positions = vec![
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.2, 0.5],
            [1.0, -0.2, 0.5],
            [-1.0, 0.2, 0.5],
            [-1.0, -0.2, 0.5],
        ];
        let tet = |a: u32, b: u32, c: u32, d: u32| {
            // Outward for a positive orientation of (a, b, c, d).
            vec![[a, c, b], [a, b, d], [a, d, c], [b, c, d]]
        };
        let mut faces = tet(0, 1, 3, 2);
        faces.extend(tet(0, 1, 4, 5));
        let m = TriMesh { positions, faces };
        assert_eq!(m.topology().non_manifold_edges().count(), 1);
        let r = repair(&m).unwrap();
        assert_eq!(r.report.non_manifold_edges, 1);
        assert_eq!(r.report.non_manifold_cut, 0);
        let topo = r.mesh.topology();
        assert_eq!(topo.non_manifold_edges().count(), 0);
        assert_eq!(topo.boundary_edges().count(), 0);
        assert_eq!(r.report.pieces, vec![4, 4]);
    }

    #[test]
    fn non_manifold_edge_is_cut_into_sheets() {
        // `book`: pages around one spine edge.
        let m = book();
        let spine_faces = m.topology().non_manifold_edges().count();
        assert!(spine_faces > 0);
        let r = repair(&m).unwrap();
        assert_eq!(r.report.non_manifold_edges, spine_faces);
        let topo = r.mesh.topology();
        assert_eq!(topo.non_manifold_edges().count(), 0);
        assert!(r.report.split_vertices > 0);
        // Every output vertex sits where its origin was.
        for (v, &o) in r.vertex_origin.iter().enumerate() {
            assert_eq!(r.mesh.positions[v], m.positions[o as usize]);
        }
    }

    #[test]
    fn orientation_is_made_consistent_and_outward() {
        let mut m = tetrahedron();
        m.faces[1].swap(1, 2);
        let r = repair(&m).unwrap();
        assert_eq!(r.report.reoriented_faces, 1);
        let topo = r.mesh.topology();
        for &[a, b] in topo.edges() {
            let fwd = r.mesh.faces.iter().filter(|t| (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b)).count();
            assert_eq!(fwd, 1, "edge {a}-{b} must run once each way");
        }
        // Inside-out tetrahedron: every face is turned.
        let mut m = tetrahedron();
        m.faces.iter_mut().for_each(|t| t.swap(1, 2));
        assert_eq!(repair(&m).unwrap().report.reoriented_faces, 4);
    }

    #[test]
    fn bad_input_is_rejected_by_element() {
        let mut m = triangle();
        m.faces.push([0, 1, 9]);
        assert!(matches!(repair(&m), Err(RepairError::Invalid(MeshError::IndexOutOfRange { face: 1, .. }))));
        let m = TriMesh { positions: triangle().positions, faces: vec![[0, 0, 1]] };
        assert_eq!(repair(&m).unwrap_err(), RepairError::NoFaces { faces: 1 });
    }

    #[test]
    fn pieces_are_counted() {
        let mut m = tetrahedron();
        let k = m.positions.len() as u32;
        m.positions.extend(triangle().positions.iter().map(|p| [p[0] + 5.0, p[1], p[2]]));
        m.faces.push([k, k + 1, k + 2]);
        let r = repair(&m).unwrap();
        assert_eq!(r.report.pieces, vec![4, 1]);
        let ids = pieces(&r.mesh);
        assert_eq!(ids.iter().filter(|&&p| p == ids[4]).count(), 1);
    }
}
