//! Recovering the patch grids of a mesh that is already semi-regular.
//!
//! Nothing is read from the face order or from vertex ids beyond the base
//! vertices (ids `0..V0` are the base mesh's vertices). For each base face
//! `(a, b, c)` the patch is *unfolded* from one mesh face at `a`: every
//! further lattice triangle is the mesh face across an edge of a known one.
//! Inside a patch every edge has exactly two faces and every node is reached
//! consistently from all its triangles, so an unfolding that succeeds and
//! lands on corners `b` and `c` is that base face's patch. Finally every mesh
//! face must lie in exactly one patch.

use super::lattice::{grid_index, grid_len, side};
use super::{check_duplicate_faces, for_each_lattice_triangle, SemiRegError, SemiRegular, LEVELS};
use crate::mesh::{Topology, TriMesh};

/// Checks that `mesh` has subdivision connectivity over `base` (at `level`,
/// or the level its face count implies) and returns its patch grids.
pub fn ingest(mesh: &TriMesh, base: &TriMesh, level: Option<u32>) -> Result<SemiRegular, SemiRegError> {
    base.validate().map_err(SemiRegError::Base)?;
    mesh.validate().map_err(SemiRegError::Mesh)?;
    check_duplicate_faces(&base.faces)?;
    let (faces, base_faces) = (mesh.num_faces(), base.num_faces());
    let level = match level {
        Some(l) if !LEVELS.contains(&l) => return Err(SemiRegError::Level(l)),
        Some(l) => {
            let expected = base_faces << (2 * l);
            if faces != expected {
                return Err(SemiRegError::FaceCount { faces, base_faces, level: l, expected });
            }
            l
        }
        None => LEVELS
            .clone()
            .find(|&l| base_faces << (2 * l) == faces)
            .ok_or(SemiRegError::NoLevel { faces, base_faces })?,
    };
    let expected = subdivided_vertex_count(base, level);
    if mesh.num_vertices() != expected {
        return Err(SemiRegError::VertexCount { vertices: mesh.num_vertices(), level, expected });
    }
    let topo = mesh.topology();
    let n = side(level);
    let mut unfolder = Unfolder::new(n, &topo, mesh);
    let mut grids = Vec::with_capacity(base_faces * grid_len(n));
    let nb = base.num_vertices() as u32;
    for (f, &corners) in base.faces.iter().enumerate() {
        let grid = unfolder.patch(corners).map_err(|reason| SemiRegError::Patch { face: f, corners, reason })?;
        for (idx, &v) in grid.iter().enumerate() {
            let w = super::lattice::grid_weights(n, idx);
            if v < nb && w.iter().filter(|&&x| x == 0).count() < 2 {
                return Err(SemiRegError::Patch {
                    face: f,
                    corners,
                    reason: format!("base vertex {v} lies inside the patch at weights {w:?}; base vertices must be ids 0..{nb} at patch corners"),
                });
            }
        }
        grids.extend_from_slice(grid);
    }
    check_coverage(mesh, &topo, n, &grids, base_faces)?;
    Ok(SemiRegular::from_parts(level, mesh.num_vertices(), base.num_vertices(), base.faces.clone(), grids))
}

/// Vertices after `level` rounds: `V' = V + E`, `E' = 2E + 3F`, `F' = 4F`.
fn subdivided_vertex_count(base: &TriMesh, level: u32) -> usize {
    let (mut v, mut e, mut f) = (base.num_vertices(), base.topology().edges().len(), base.num_faces());
    for _ in 0..level {
        (v, e, f) = (v + e, 2 * e + 3 * f, 4 * f);
    }
    v
}

/// Scratch state for unfolding patches, reused across base faces.
struct Unfolder<'a> {
    n: usize,
    topo: &'a Topology,
    mesh: &'a TriMesh,
    grid: Vec<u32>,
    /// `stamp[v] == generation` marks vertex `v` as placed in the current try.
    stamp: Vec<u32>,
    generation: u32,
}

const UNSET: u32 = u32::MAX;

/// How one try at unfolding a patch ended.
enum Unfolded {
    /// A regular patch with corners `a`, `b` and this vertex at `f2`.
    Done(u32),
    /// The row along the first edge is regular but ends at this vertex, not `b`.
    WrongEnd(u32),
    /// Not regular: nodes placed before it stopped, and why.
    Broken(usize, String),
}

impl<'a> Unfolder<'a> {
    fn new(n: usize, topo: &'a Topology, mesh: &'a TriMesh) -> Self {
        Self { n, topo, mesh, grid: vec![UNSET; grid_len(n)], stamp: vec![0; mesh.num_vertices()], generation: 0 }
    }

    /// The grid of base face `(a, b, c)`, trying each mesh face at `a` in
    /// both orientations; the error says how the most promising try failed.
    fn patch(&mut self, [a, b, c]: [u32; 3]) -> Result<&[u32], String> {
        let mut best: Option<(usize, String)> = None;
        let mut found: Option<Vec<u32>> = None;
        let mut ends = Vec::new();
        let (topo, mesh) = (self.topo, self.mesh);
        for &t in topo.vertex_faces(a) {
            let face = mesh.faces[t as usize];
            let k = face.iter().position(|&v| v == a).expect("face at a");
            let (u, w) = (face[(k + 1) % 3], face[(k + 2) % 3]);
            for (u, w) in [(u, w), (w, u)] {
                let (filled, why) = match self.unfold(a, u, w, b) {
                    Unfolded::Done(at_c) if at_c == c => {
                        if found.is_some() {
                            return Err(format!("two different regular patches at base vertex {a} reach corners {b} and {c}"));
                        }
                        found = Some(self.grid.clone());
                        continue;
                    }
                    Unfolded::Done(at_c) => (
                        self.grid.len(),
                        format!("the regular patch from mesh face {t} at base vertex {a} reaches {b} but its third corner is vertex {at_c}, not {c}"),
                    ),
                    Unfolded::WrongEnd(end) => {
                        ends.push(end);
                        continue;
                    }
                    Unfolded::Broken(filled, why) => (filled, format!("unfolding from mesh face {t} at base vertex {a}: {why}")),
                };
                if best.as_ref().is_none_or(|(f, _)| *f < filled) {
                    best = Some((filled, why));
                }
            }
        }
        match found {
            Some(g) => {
                self.grid = g;
                Ok(&self.grid)
            }
            None => Err(match best {
                Some((_, why)) => format!("no level-{} patch: {why}", self.n.trailing_zeros()),
                None => {
                    format!("no regular row of {} mesh edges leads from base vertex {a} to base vertex {b}", self.n)
                }
            }),
        }
    }

    /// Unfolds the patch whose corner-`f0` triangle is `(a, u, w)`, `u`
    /// towards `f1` and `w` towards `f2`, in strips parallel to the edge
    /// `f0 f1`: each new node is the mesh vertex across a known edge. The
    /// first strip ends at corner `f1`, so a wrong start is rejected after
    /// `2n` steps. Nodes are addressed as `(i, j)` = weights of `(f1, f2)`.
    fn unfold(&mut self, a: u32, u: u32, w: u32, b: u32) -> Unfolded {
        let n = self.n as i32;
        self.generation += 1;
        self.grid.fill(UNSET);
        let mut placed = 0usize;
        macro_rules! step {
            ($e:expr) => {
                match $e {
                    Ok(v) => v,
                    Err(why) => return Unfolded::Broken(placed, why),
                }
            };
        }
        for (node, v) in [((0, 0), a), ((1, 0), u), ((0, 1), w)] {
            step!(self.place(node, v));
            placed += 1;
        }
        // Strip 0: alternately the down triangle (gives row 1) and the next
        // up triangle (gives row 0).
        for i in 0..n - 1 {
            let v = step!(self.across((i + 1, 0), (i, 1), (i, 0)));
            step!(self.place((i + 1, 1), v));
            let v = step!(self.across((i + 1, 0), (i + 1, 1), (i, 1)));
            step!(self.place((i + 2, 0), v));
            placed += 2;
        }
        let at_b = self.node((n, 0));
        if at_b != b {
            return Unfolded::WrongEnd(at_b);
        }
        for j in 1..n {
            // The first up triangle of strip j gives its first new node.
            let v = step!(self.across((0, j), (1, j), (1, j - 1)));
            step!(self.place((0, j + 1), v));
            placed += 1;
            for i in 0..n - 1 - j {
                let v = step!(self.across((i + 1, j), (i, j + 1), (i, j)));
                step!(self.place((i + 1, j + 1), v));
                placed += 1;
                // The up triangle after it has all three nodes: it must be a face.
                let (p, q, r) = (self.node((i + 1, j)), self.node((i + 2, j)), self.node((i + 1, j + 1)));
                if !self.topo.faces_on_edge(p, q).iter().any(|&f| self.mesh.faces[f as usize].contains(&r)) {
                    return Unfolded::Broken(
                        placed,
                        format!(
                            "vertices {p}, {q}, {r} should form a mesh face (lattice node {:?})",
                            self.weights((i + 1, j + 1))
                        ),
                    );
                }
            }
        }
        Unfolded::Done(self.node((0, n)))
    }

    fn weights(&self, (i, j): (i32, i32)) -> [i32; 3] {
        [self.n as i32 - i - j, i, j]
    }

    fn node(&self, ij: (i32, i32)) -> u32 {
        self.grid[grid_index(self.n, self.weights(ij))]
    }

    /// The mesh vertex across the edge between nodes `p` and `q` from the
    /// face that holds node `o`. Inside a patch the edge has two faces.
    fn across(&self, p: (i32, i32), q: (i32, i32), o: (i32, i32)) -> Result<u32, String> {
        let (vp, vq, vo) = (self.node(p), self.node(q), self.node(o));
        let faces = self.topo.faces_on_edge(vp, vq);
        if faces.len() != 2 {
            return Err(format!("mesh edge {vp}-{vq} inside the patch has {} faces, not 2", faces.len()));
        }
        faces
            .iter()
            .map(|&g| self.mesh.faces[g as usize])
            .find(|g| !g.contains(&vo))
            .and_then(|g| g.into_iter().find(|&x| x != vp && x != vq))
            .ok_or_else(|| format!("both faces on mesh edge {vp}-{vq} contain vertex {vo}"))
    }

    fn place(&mut self, ij: (i32, i32), v: u32) -> Result<(), String> {
        if self.stamp[v as usize] == self.generation {
            return Err(format!(
                "vertex {v} would sit at two lattice nodes of the patch (again at {:?})",
                self.weights(ij)
            ));
        }
        self.stamp[v as usize] = self.generation;
        let idx = grid_index(self.n, self.weights(ij));
        self.grid[idx] = v;
        Ok(())
    }
}

/// Every mesh face must be a triangle of exactly one patch.
fn check_coverage(
    mesh: &TriMesh,
    topo: &Topology,
    n: usize,
    grids: &[u32],
    base_faces: usize,
) -> Result<(), SemiRegError> {
    let g = grid_len(n);
    let mut owner = vec![u32::MAX; mesh.num_faces()];
    for f in 0..base_faces {
        let grid = &grids[f * g..(f + 1) * g];
        let mut result = Ok(());
        for_each_lattice_triangle(n as i32, |t| {
            if result.is_err() {
                return;
            }
            let [p, q, r] = t.map(|w| grid[grid_index(n, w)]);
            let face = topo.faces_on_edge(p, q).iter().copied().find(|&x| mesh.faces[x as usize].contains(&r));
            // Unfolding only ever follows mesh faces, so the face exists.
            let face = face.expect("patch triangle is a mesh face") as usize;
            if owner[face] != u32::MAX {
                result = Err(SemiRegError::Overlap { face, first: owner[face] as usize, second: f });
            }
            owner[face] = f as u32;
        });
        result?;
    }
    // Counts match (faces = 4^L * base faces) and no face is claimed twice,
    // so every face is claimed.
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::subdivide;
    use super::*;
    use crate::mesh::test_meshes::*;

    #[test]
    fn ingest_recovers_the_subdivision_grids() {
        for base in [triangle(), two_triangles(), tetrahedron(), strip(5), fan(3), fan(7), double_cone(5), book()] {
            for level in 1..=3 {
                let (sr, mesh) = subdivide(&base, level).unwrap();
                let back = ingest(&mesh, &base, None).unwrap();
                assert_eq!(back.level(), level);
                assert_eq!(back.grids, sr.grids, "level {level}, base {:?}", base.faces);
            }
        }
    }

    #[test]
    fn ingest_ignores_face_order_and_orientation() {
        let base = double_cone(4);
        let (sr, mut mesh) = subdivide(&base, 2).unwrap();
        mesh.faces.reverse();
        for f in mesh.faces.iter_mut().step_by(3) {
            f.swap(1, 2);
        }
        assert_eq!(ingest(&mesh, &base, Some(2)).unwrap().grids, sr.grids);
    }

    #[test]
    fn wrong_counts_are_named() {
        let base = tetrahedron();
        let (_, mesh) = subdivide(&base, 2).unwrap();
        assert_eq!(
            ingest(&mesh, &base, Some(3)).unwrap_err(),
            SemiRegError::FaceCount { faces: 64, base_faces: 4, level: 3, expected: 256 }
        );
        let mut fewer = mesh.clone();
        fewer.faces.pop();
        assert_eq!(ingest(&fewer, &base, None).unwrap_err(), SemiRegError::NoLevel { faces: 63, base_faces: 4 });
        let mut more = mesh.clone();
        more.positions.push([0.0; 3]);
        assert_eq!(
            ingest(&more, &base, None).unwrap_err(),
            SemiRegError::VertexCount { vertices: 35, level: 2, expected: 34 }
        );
    }

    #[test]
    fn a_flipped_edge_is_found_and_located() {
        let base = tetrahedron();
        let (_, mut mesh) = subdivide(&base, 2).unwrap();
        // Flip the interior edge shared by the first corner child and the
        // centre child of base face 0 at level 2: it breaks regularity.
        let topo = mesh.topology();
        let e =
            topo.edges().iter().position(|&[a, b]| a >= 4 && b >= 4 && topo.faces_on_edge(a, b).len() == 2).unwrap();
        let [a, b] = topo.edges()[e];
        let [f, g] = [topo.faces_on_edge(a, b)[0] as usize, topo.faces_on_edge(a, b)[1] as usize];
        let c = *mesh.faces[f].iter().find(|&&x| x != a && x != b).unwrap();
        let d = *mesh.faces[g].iter().find(|&&x| x != a && x != b).unwrap();
        mesh.faces[f] = [a, d, c];
        mesh.faces[g] = [b, c, d];
        let err = ingest(&mesh, &base, None).unwrap_err();
        assert!(matches!(err, SemiRegError::Patch { .. }), "{err}");
        let text = err.to_string();
        assert!(text.starts_with("base face "), "{text}");
    }

    #[test]
    fn base_vertex_ids_must_be_the_corners() {
        // Swap ids of a base vertex and a level-1 vertex: connectivity is
        // still semi-regular but the base vertex sits mid-edge.
        let base = tetrahedron();
        let (_, mut mesh) = subdivide(&base, 1).unwrap();
        for f in mesh.faces.iter_mut() {
            for v in f.iter_mut() {
                *v = match *v {
                    0 => 4,
                    4 => 0,
                    x => x,
                };
            }
        }
        let err = ingest(&mesh, &base, None).unwrap_err();
        assert!(matches!(err, SemiRegError::Patch { .. }), "{err}");
    }

    #[test]
    fn duplicate_base_faces_are_rejected() {
        let mut base = two_triangles();
        base.faces.push([1, 2, 0]);
        assert_eq!(
            check_duplicate_faces(&base.faces).unwrap_err(),
            SemiRegError::DuplicateBaseFace { first: 0, second: 2, corners: [1, 2, 0] }
        );
    }
}
