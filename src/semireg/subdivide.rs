//! Building a semi-regular mesh from a base mesh by midpoint subdivision.

use super::lattice::{grid_index, grid_len, grid_weights};
use super::{SemiRegError, SemiRegular, LEVELS};
use crate::mesh::refine::refine;
use crate::mesh::TriMesh;

/// Subdivides `base` `level` times (1-to-4, new vertices at edge midpoints)
/// and returns the structure with the refined mesh, numbered as the module
/// docs say. Boundaries and non-manifold edges are allowed.
pub fn subdivide(base: &TriMesh, level: u32) -> Result<(SemiRegular, TriMesh), SemiRegError> {
    if !LEVELS.contains(&level) {
        return Err(SemiRegError::Level(level));
    }
    base.validate().map_err(SemiRegError::Base)?;
    super::check_duplicate_faces(&base.faces)?;
    let mut positions = base.positions.clone();
    let mut faces = base.faces.clone();
    // Level-0 grids: n = 1, grid order is (f1, f0, f2).
    let mut grids: Vec<u32> = base.faces.iter().flat_map(|f| [f[1], f[0], f[2]]).collect();
    for k in 1..=level {
        let offset = positions.len() as u32;
        let (next, topo) = refine(&mut positions, &faces);
        let mid = |a: u32, b: u32| offset + topo.edge_index(a, b).expect("edge of the mesh") as u32;
        faces = next;
        grids = refine_grids(&grids, 1 << (k - 1), &mid);
    }
    let sr = SemiRegular::from_parts(level, positions.len(), base.positions.len(), base.faces.clone(), grids);
    Ok((sr, TriMesh { positions, faces }))
}

/// Grids with `2n` edges per side from grids with `n`: even nodes are the
/// old nodes, odd ones the midpoint vertex of the old edge they split.
fn refine_grids(old: &[u32], n: usize, mid: &impl Fn(u32, u32) -> u32) -> Vec<u32> {
    let (old_len, new_n) = (grid_len(n), 2 * n);
    let weights: Vec<[i32; 3]> = (0..grid_len(new_n)).map(|i| grid_weights(new_n, i)).collect();
    let mut out = Vec::with_capacity(old.len() / old_len * weights.len());
    for g in old.chunks_exact(old_len) {
        for &w in &weights {
            let odd: Vec<usize> = (0..3).filter(|&a| w[a] % 2 == 1).collect();
            let id = match odd[..] {
                [] => g[grid_index(n, w.map(|x| x / 2))],
                [a, b] => {
                    let (mut u, mut v) = (w, w);
                    u[a] -= 1;
                    u[b] += 1;
                    v[a] += 1;
                    v[b] -= 1;
                    mid(g[grid_index(n, u.map(|x| x / 2))], g[grid_index(n, v.map(|x| x / 2))])
                }
                // Weights sum to an even number, so one or three odd is impossible.
                _ => unreachable!("weights {w:?} sum to an even number"),
            };
            out.push(id);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_meshes::*;
    use std::collections::HashSet;

    /// V, E, F after one round: V' = V + E, E' = 2E + 3F, F' = 4F.
    fn closed_form(base: &TriMesh, level: u32) -> (usize, usize) {
        let topo = base.topology();
        let (mut v, mut e, mut f) = (base.num_vertices(), topo.edges().len(), base.num_faces());
        for _ in 0..level {
            (v, e, f) = (v + e, 2 * e + 3 * f, 4 * f);
        }
        (v, f)
    }

    #[test]
    fn counts_match_the_closed_forms() {
        for base in [triangle(), two_triangles(), tetrahedron(), strip(5), fan(5), double_cone(7), book()] {
            for level in 1..=3 {
                let (sr, mesh) = subdivide(&base, level).unwrap();
                let (v, f) = closed_form(&base, level);
                assert_eq!((mesh.num_vertices(), mesh.num_faces()), (v, f));
                assert_eq!(sr.num_vertices(), v);
                assert_eq!(mesh.num_faces(), base.num_faces() * 4usize.pow(level));
                mesh.validate().unwrap();
            }
        }
        // One triangle at level 4: 153 vertices, 256 faces.
        let (sr, mesh) = subdivide(&triangle(), 4).unwrap();
        assert_eq!((mesh.num_vertices(), mesh.num_faces(), sr.grid_len()), (153, 256, 153));
    }

    #[test]
    fn euler_characteristic_is_kept() {
        for base in [tetrahedron(), double_cone(5), strip(4)] {
            let chi = |m: &TriMesh| m.num_vertices() as i64 - m.topology().edges().len() as i64 + m.num_faces() as i64;
            let (_, mesh) = subdivide(&base, 3).unwrap();
            assert_eq!(chi(&mesh), chi(&base));
        }
    }

    #[test]
    fn base_vertices_come_first_and_keep_their_positions() {
        let base = tetrahedron();
        let (_, mesh) = subdivide(&base, 2).unwrap();
        assert_eq!(&mesh.positions[..4], &base.positions[..]);
        // The first new vertex splits the smallest edge {0, 1}.
        assert_eq!(mesh.positions[4], [1.0, 0.0, 0.0]);
    }

    #[test]
    fn grids_are_bijections_onto_their_patches() {
        for base in [two_triangles(), tetrahedron(), double_cone(4), book()] {
            let (sr, mesh) = subdivide(&base, 3).unwrap();
            let faces: HashSet<[u32; 3]> = mesh.faces.iter().map(|f| canonical(*f)).collect();
            for f in 0..sr.num_patches() {
                let grid = sr.grid(f);
                let distinct: HashSet<u32> = grid.iter().copied().collect();
                assert_eq!(distinct.len(), grid.len(), "patch {f} repeats a vertex");
                let corners = base.faces[f];
                let n = sr.side() as i32;
                assert_eq!([sr.vertex(f, [n, 0, 0]), sr.vertex(f, [0, n, 0]), sr.vertex(f, [0, 0, n])], corners);
            }
            // Every generated patch triangle is a face of the refined mesh, and all are.
            let generated: HashSet<[u32; 3]> = sr.faces().into_iter().map(canonical).collect();
            assert_eq!(generated, faces);
        }
    }

    #[test]
    fn grid_positions_are_barycentric() {
        let base = triangle();
        let (sr, mesh) = subdivide(&base, 2).unwrap();
        for idx in 0..sr.grid_len() {
            let w = grid_weights(4, idx);
            let p = mesh.positions[sr.grid(0)[idx] as usize];
            let expect = [w[1] as f64 / 4.0, w[2] as f64 / 4.0, 0.0];
            assert_eq!(p, expect, "node {w:?}");
        }
    }

    #[test]
    fn rejects_bad_levels() {
        assert_eq!(subdivide(&triangle(), 0).unwrap_err(), SemiRegError::Level(0));
        assert_eq!(subdivide(&triangle(), 6).unwrap_err(), SemiRegError::Level(6));
    }

    /// Rotation-invariant key of an oriented face.
    pub(crate) fn canonical(f: [u32; 3]) -> [u32; 3] {
        let k = (0..3).min_by_key(|&k| f[k]).unwrap();
        [f[k], f[(k + 1) % 3], f[(k + 2) % 3]]
    }
}
