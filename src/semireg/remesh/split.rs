//! Splitting the input's long edges before it is simplified (the step
//! between repair and simplification in [`remesh`](super::remesh())).
//!
//! A face much longer than a base edge (the slivers of a fan-triangulated
//! disc, a strip of two triangles) gives the simplification no vertex to
//! keep inside it: the base mesh inherits the slivers, every level of the
//! fit folds along them, and every closest-point query visits all the faces
//! whose bounding boxes overlap there (each sliver's box spans the disc).
//! Splitting every edge longer than half a base edge at its midpoint,
//! longest first, leaves the surface as it was (each new vertex lies on the
//! edge it splits) and gives the simplifier vertices to choose from and the
//! search tree short faces. A mesh finer than that is left alone.
//!
//! The longest edge goes first, so the edges a split makes are shorter than
//! the one split (the median to it is at most √3/2 of it): the splits end,
//! and a cap on the faces made bounds their number whatever the input.

use std::collections::{BinaryHeap, HashMap};

use crate::mesh::geometry::{dist2, Vec3};
use crate::mesh::TriMesh;
use crate::semireg::transfer::Anchor;

/// Faces the split may make per face of its input (besides
/// [`SPLIT_FACES_PER_PATCH`] per patch): the fan of a 1,000-gon, split to
/// half a base edge of 120 patches, needs about 11 per face.
pub(super) const SPLIT_FACES_PER_FACE: usize = 16;

/// Faces the split may make per patch asked for: a mesh of a few faces in
/// all (a strip of two) is split to as many as its patches need.
pub(super) const SPLIT_FACES_PER_PATCH: usize = 64;

/// A mesh with its long edges split, and where each face lies in the mesh
/// it was split from.
#[derive(Debug, Clone)]
pub(super) struct Split {
    /// The split mesh: the vertices of the unsplit mesh with their ids,
    /// then the midpoints.
    pub(super) mesh: TriMesh,
    /// Per face, the face of the unsplit mesh it lies in.
    pub(super) parent: Vec<u32>,
    /// Per face, the barycentric weights of its three corners in its parent.
    pub(super) corners: Vec<[[f64; 3]; 3]>,
}

impl Split {
    /// The anchor `a` on a face of the split mesh as the same point on its
    /// parent face, whose corners are `parent_corners`.
    pub(super) fn to_parent(&self, a: Anchor, parent_faces: &[[u32; 3]]) -> Anchor {
        let p = self.parent[a.face as usize];
        let b = &self.corners[a.face as usize];
        let mut weights = [0.0; 3];
        for (k, w) in a.weights.iter().enumerate() {
            for j in 0..3 {
                weights[j] += w * b[k][j];
            }
        }
        Anchor { face: p, corners: parent_faces[p as usize], weights }
    }
}

fn key(a: u32, b: u32) -> [u32; 2] {
    [a.min(b), a.max(b)]
}

/// An edge in the queue, longest first (ties by ids, so the result does
/// not depend on the order of the heap).
#[derive(PartialEq)]
struct Long(f64, [u32; 2]);

impl Eq for Long {}
impl Ord for Long {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&o.0).then_with(|| o.1.cmp(&self.1))
    }
}
impl PartialOrd for Long {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}

/// Splits the edges of `mesh` (manifold: one or two faces an edge) longer
/// than `max_len` at their midpoints, longest first, until none is left or
/// the mesh has `max_faces` faces; `None` when no edge is that long.
pub(super) fn split_long_edges(mesh: &TriMesh, max_len: f64, max_faces: usize) -> Option<Split> {
    let limit = max_len * max_len;
    let mut pos: Vec<Vec3> = mesh.positions.clone();
    let len2 = |pos: &[Vec3], [a, b]: [u32; 2]| dist2(pos[a as usize], pos[b as usize]);
    let mut edge_faces: HashMap<[u32; 2], [u32; 2]> = HashMap::new();
    let add = |edge_faces: &mut HashMap<[u32; 2], [u32; 2]>, e: [u32; 2], f: u32| {
        let s = edge_faces.entry(e).or_insert([u32::MAX; 2]);
        if s[0] == u32::MAX {
            s[0] = f;
        } else {
            s[1] = f;
        }
    };
    for (f, t) in mesh.faces.iter().enumerate() {
        for k in 0..3 {
            add(&mut edge_faces, key(t[k], t[(k + 1) % 3]), f as u32);
        }
    }
    let mut heap: BinaryHeap<Long> =
        edge_faces.keys().map(|&e| Long(len2(&pos, e), e)).filter(|l| l.0 > limit).collect();
    if heap.is_empty() || mesh.faces.len() + 2 > max_faces {
        return None;
    }
    let mut faces = mesh.faces.clone();
    let mut parent: Vec<u32> = (0..faces.len() as u32).collect();
    let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut corners = vec![identity; faces.len()];
    while let Some(Long(_, e)) = heap.pop() {
        if faces.len() + 2 > max_faces {
            break;
        }
        // An edge split earlier is no longer in the map.
        let Some(on) = edge_faces.remove(&e) else { continue };
        let [a, b] = e;
        let m = pos.len() as u32;
        let (pa, pb) = (pos[a as usize], pos[b as usize]);
        pos.push([0.5 * (pa[0] + pb[0]), 0.5 * (pa[1] + pb[1]), 0.5 * (pa[2] + pb[2])]);
        for f in on.into_iter().filter(|&f| f != u32::MAX) {
            let t = faces[f as usize];
            let k = (0..3).find(|&k| key(t[k], t[(k + 1) % 3]) == e).expect("the face is on the edge");
            let (x, y, c) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
            let w = corners[f as usize];
            let (wx, wy, wc) = (w[k], w[(k + 1) % 3], w[(k + 2) % 3]);
            let wm = [0.5 * (wx[0] + wy[0]), 0.5 * (wx[1] + wy[1]), 0.5 * (wx[2] + wy[2])];
            // Face f keeps x m c; the new face g is m y c, with the same
            // orientation.
            let g = faces.len() as u32;
            faces[f as usize] = [x, m, c];
            corners[f as usize] = [wx, wm, wc];
            faces.push([m, y, c]);
            corners.push([wm, wy, wc]);
            parent.push(parent[f as usize]);
            if let Some(s) = edge_faces.get_mut(&key(y, c)) {
                s.iter_mut().filter(|s| **s == f).for_each(|s| *s = g);
            }
            add(&mut edge_faces, key(x, m), f);
            add(&mut edge_faces, key(m, y), g);
            add(&mut edge_faces, key(m, c), f);
            add(&mut edge_faces, key(m, c), g);
            let mc = key(m, c);
            let l = len2(&pos, mc);
            if l > limit {
                heap.push(Long(l, mc));
            }
        }
        // The halves are shared by the faces on both sides: queued once.
        for h in [key(a, m), key(m, b)] {
            let l = len2(&pos, h);
            if l > limit {
                heap.push(Long(l, h));
            }
        }
    }
    Some(Split { mesh: TriMesh { positions: pos, faces }, parent, corners })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::geometry::{area, interpolate};

    /// A strip of two triangles, 4 long and 1 wide.
    fn strip() -> TriMesh {
        TriMesh {
            positions: vec![[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [4.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    fn total_area(m: &TriMesh) -> f64 {
        m.faces
            .iter()
            .map(|t| area(m.positions[t[0] as usize], m.positions[t[1] as usize], m.positions[t[2] as usize]))
            .sum()
    }

    #[test]
    fn a_mesh_without_long_edges_is_left_alone() {
        assert!(split_long_edges(&strip(), 4.2, 1000).is_none());
    }

    #[test]
    fn every_edge_ends_no_longer_than_asked_and_the_surface_is_unchanged() {
        let m = strip();
        let s = split_long_edges(&m, 1.2, 1000).unwrap();
        s.mesh.validate().unwrap();
        let topo = s.mesh.topology();
        assert_eq!(topo.non_manifold_edges().count(), 0);
        for &[a, b] in topo.edges() {
            assert!(dist2(s.mesh.positions[a as usize], s.mesh.positions[b as usize]) <= 1.2 * 1.2);
        }
        // The strip's four vertices keep their ids; every new one is on
        // the plane, inside the strip, and every face keeps the orientation.
        assert_eq!(s.mesh.positions[..4], m.positions[..]);
        assert!((total_area(&s.mesh) - 4.0).abs() < 1e-12);
        for t in &s.mesh.faces {
            let [a, b, c] = t.map(|v| s.mesh.positions[v as usize]);
            let n = crate::mesh::geometry::area_vector(a, b, c);
            assert!(n[2] > 0.0, "{t:?} turned over");
        }
        // The corners' weights in the parent give the corners back.
        for (f, t) in s.mesh.faces.iter().enumerate() {
            let [a, b, c] = m.faces[s.parent[f] as usize].map(|v| m.positions[v as usize]);
            for (k, &v) in t.iter().enumerate() {
                let p = interpolate(s.corners[f][k], a, b, c);
                assert!(dist2(p, s.mesh.positions[v as usize]) < 1e-24, "face {f} corner {k}");
            }
        }
    }

    #[test]
    fn the_face_cap_stops_the_splits() {
        let s = split_long_edges(&strip(), 0.01, 40).unwrap();
        assert!(s.mesh.faces.len() <= 40 && s.mesh.faces.len() >= 38, "{}", s.mesh.faces.len());
        s.mesh.validate().unwrap();
        assert_eq!(s.mesh.topology().non_manifold_edges().count(), 0);
    }

    #[test]
    fn an_anchor_on_a_split_face_is_the_same_point_on_its_parent() {
        let m = strip();
        let s = split_long_edges(&m, 1.2, 1000).unwrap();
        for f in 0..s.mesh.faces.len() {
            let t = s.mesh.faces[f];
            let w = [0.2, 0.3, 0.5];
            let here = interpolate(
                w,
                s.mesh.positions[t[0] as usize],
                s.mesh.positions[t[1] as usize],
                s.mesh.positions[t[2] as usize],
            );
            let a = s.to_parent(Anchor { face: f as u32, corners: t, weights: w }, &m.faces);
            assert_eq!(a.face, s.parent[f]);
            assert_eq!(a.corners, m.faces[a.face as usize]);
            let [x, y, z] = a.corners.map(|v| m.positions[v as usize]);
            assert!(dist2(interpolate(a.weights, x, y, z), here) < 1e-24);
            assert!((a.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }
}
