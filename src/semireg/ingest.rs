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
use super::{for_each_lattice_triangle, SemiRegError, SemiRegular, LEVELS};
use crate::mesh::{Topology, TriMesh};
use std::collections::HashMap;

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

/// Two base faces on the same three vertices would make patches ambiguous.
pub(super) fn check_duplicate_faces(faces: &[[u32; 3]]) -> Result<(), SemiRegError> {
    let mut seen: HashMap<[u32; 3], usize> = HashMap::with_capacity(faces.len());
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

/// Scratch state for unfolding patches, reused across base faces.
struct Unfolder<'a> {
    n: usize,
    topo: &'a Topology,
    mesh: &'a TriMesh,
    grid: Vec<u32>,
    /// `stamp[v] == generation` marks vertex `v` as placed in the current try.
    stamp: Vec<u32>,
    generation: u32,
    queue: Vec<[[i32; 3]; 3]>,
    done: HashMap<[[i32; 3]; 2], ()>,
}

const UNSET: u32 = u32::MAX;

impl<'a> Unfolder<'a> {
    fn new(n: usize, topo: &'a Topology, mesh: &'a TriMesh) -> Self {
        Self {
            n,
            topo,
            mesh,
            grid: vec![UNSET; grid_len(n)],
            stamp: vec![0; mesh.num_vertices()],
            generation: 0,
            queue: Vec::new(),
            done: HashMap::new(),
        }
    }

    /// The grid of base face `(a, b, c)`, trying each mesh face at `a` in
    /// both orientations; the error says how the most promising try failed.
    fn patch(&mut self, [a, b, c]: [u32; 3]) -> Result<&[u32], String> {
        let n = self.n as i32;
        let mut best: Option<(usize, String)> = None;
        let mut found: Option<Vec<u32>> = None;
        let (topo, mesh) = (self.topo, self.mesh);
        for &t in topo.vertex_faces(a) {
            let face = mesh.faces[t as usize];
            let k = face.iter().position(|&v| v == a).expect("face at a");
            let (u, w) = (face[(k + 1) % 3], face[(k + 2) % 3]);
            for (u, w) in [(u, w), (w, u)] {
                match self.unfold(a, u, w) {
                    Ok(()) => {
                        let (at_b, at_c) = (self.grid[grid_index(self.n, [0, n, 0])], self.grid[grid_index(self.n, [0, 0, n])]);
                        if (at_b, at_c) == (b, c) {
                            if found.is_some() {
                                return Err(format!("two different regular patches at base vertex {a} reach corners {b} and {c}"));
                            }
                            found = Some(self.grid.clone());
                        } else if best.as_ref().is_none_or(|(filled, _)| *filled <= self.grid.len()) {
                            best = Some((
                                self.grid.len(),
                                format!("the regular patch starting with mesh face {t} at base vertex {a} ends at vertices {at_b} and {at_c}, not at corners {b} and {c}"),
                            ));
                        }
                    }
                    Err((filled, why)) => {
                        if best.as_ref().is_none_or(|(f, _)| *f < filled) {
                            best = Some((filled, format!("unfolding from mesh face {t} at base vertex {a}: {why}")));
                        }
                    }
                }
            }
        }
        match found {
            Some(g) => {
                self.grid = g;
                Ok(&self.grid)
            }
            None => Err(best.map_or_else(|| format!("base vertex {a} has no mesh face"), |(_, why)| format!("no level-{} patch: {why}", self.n.trailing_zeros()))),
        }
    }

    /// Unfolds the patch whose corner-`f0` triangle is `(a, u, w)`, `u`
    /// towards `f1` and `w` towards `f2`. On failure returns how many nodes
    /// were placed and why it stopped.
    fn unfold(&mut self, a: u32, u: u32, w: u32) -> Result<(), (usize, String)> {
        let n = self.n as i32;
        self.generation += 1;
        self.grid.fill(UNSET);
        self.done.clear();
        self.queue.clear();
        let mut placed = 0usize;
        let start = [[n, 0, 0], [n - 1, 1, 0], [n - 1, 0, 1]];
        for (node, v) in start.iter().zip([a, u, w]) {
            self.place(*node, v).map_err(|e| (placed, e))?;
            placed += 1;
        }
        self.queue.push(start);
        while let Some(tri) = self.queue.pop() {
            for k in 0..3 {
                let (p, q, o) = (tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]);
                // The lattice node across edge pq from o.
                let s = [p[0] + q[0] - o[0], p[1] + q[1] - o[1], p[2] + q[2] - o[2]];
                if s.iter().any(|&x| x < 0) {
                    continue; // edge pq is on the patch border
                }
                let mut key = [p, q];
                key.sort_unstable();
                if self.done.insert(key, ()).is_some() {
                    continue;
                }
                let (vp, vq, vo) = (self.node(p), self.node(q), self.node(o));
                let across = self.topo.faces_on_edge(vp, vq);
                if across.len() != 2 {
                    return Err((placed, format!("mesh edge {vp}-{vq} inside the patch has {} faces, not 2", across.len())));
                }
                let third = across
                    .iter()
                    .map(|&g| self.mesh.faces[g as usize])
                    .find(|g| !g.contains(&vo))
                    .and_then(|g| g.into_iter().find(|&x| x != vp && x != vq))
                    .ok_or_else(|| (placed, format!("both faces on mesh edge {vp}-{vq} contain vertex {vo}")))?;
                let existing = self.grid[grid_index(self.n, s)];
                if existing == UNSET {
                    self.place(s, third).map_err(|e| (placed, e))?;
                    placed += 1;
                } else if existing != third {
                    return Err((placed, format!("lattice node {s:?} is vertex {existing} from one side and {third} from another (a vertex of irregular valence inside the patch)")));
                }
                self.queue.push([q, p, s]);
            }
        }
        Ok(())
    }

    fn node(&self, w: [i32; 3]) -> u32 {
        self.grid[grid_index(self.n, w)]
    }

    fn place(&mut self, w: [i32; 3], v: u32) -> Result<(), String> {
        if self.stamp[v as usize] == self.generation {
            return Err(format!("vertex {v} would sit at two lattice nodes of the patch (again at {w:?})"));
        }
        self.stamp[v as usize] = self.generation;
        self.grid[grid_index(self.n, w)] = v;
        Ok(())
    }
}

/// Every mesh face must be a triangle of exactly one patch.
fn check_coverage(mesh: &TriMesh, topo: &Topology, n: usize, grids: &[u32], base_faces: usize) -> Result<(), SemiRegError> {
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
    use super::super::test_meshes::*;
    use super::*;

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
        assert_eq!(ingest(&more, &base, None).unwrap_err(), SemiRegError::VertexCount { vertices: 35, level: 2, expected: 34 });
    }

    #[test]
    fn a_flipped_edge_is_found_and_located() {
        let base = tetrahedron();
        let (_, mut mesh) = subdivide(&base, 2).unwrap();
        // Flip the interior edge shared by the first corner child and the
        // centre child of base face 0 at level 2: it breaks regularity.
        let topo = mesh.topology();
        let e = topo.edges().iter().position(|&[a, b]| a >= 4 && b >= 4 && topo.faces_on_edge(a, b).len() == 2).unwrap();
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
