//! The input surface cut into the regions the base faces stand for, so that
//! a patch of the semi-regular mesh is never fitted to a part of the input
//! that lies elsewhere on the surface.
//!
//! Closest-point projection onto the whole input cannot tell apart two
//! sheets that lie closer together than a patch is wide. A patch meant for
//! the outside of an elephant's ear lands on the head in the pocket behind
//! the ear (it faces the same way and is nearer), and the ear's outside is
//! left to the back of the patch on its inside, a sheet's thickness away. The
//! simplification knows better: it carries every input face, collapse by
//! collapse, to the base face that stands for it
//! ([`Simplified::face_owner`](crate::mesh::simplify::Simplified::face_owner)).
//!
//! A vertex of patch `f` is projected onto the input faces owned by `f` and
//! by the base faces around it (those sharing a corner with `f`), never
//! onto a region farther away. The neighbours' regions are the slack patch
//! borders need: the fit slides them, and the owned regions' borders are
//! ragged. A neighbour across a feature edge of `f` (a crease, an ear's
//! rim) is left out: the feature line is reproduced exactly, so nothing of
//! `f` lies beyond it, and the far side of a thin ear is exactly what the
//! projection must not reach.

use std::collections::HashMap;

use rayon::prelude::*;

use crate::mesh::geometry::Vec3;
use crate::mesh::{ClosestPoint, DistanceError, Surface, Topology, TriMesh};

/// Some faces of a mesh, for closest-point queries, with their ids in the
/// whole mesh.
pub(crate) struct Part {
    surface: Surface,
    ids: Vec<u32>,
}

impl Part {
    /// The faces `ids` (sorted, not empty) of the mesh `positions`, `faces`.
    fn new(positions: &[Vec3], faces: &[[u32; 3]], ids: Vec<u32>) -> Result<Self, DistanceError> {
        let mut local = HashMap::new();
        let mut points = Vec::new();
        let part_faces: Vec<[u32; 3]> = ids
            .iter()
            .map(|&f| {
                faces[f as usize].map(|v| {
                    *local.entry(v).or_insert_with(|| {
                        points.push(positions[v as usize]);
                        points.len() as u32 - 1
                    })
                })
            })
            .collect();
        let surface = Surface::new(&TriMesh { positions: points, faces: part_faces })?;
        Ok(Self { surface, ids })
    }
}

/// What a query is answered on: the whole surface or one region of it.
/// Face ids in answers (and given to `accept`) are the whole mesh's.
#[derive(Clone, Copy)]
pub(crate) enum View<'a> {
    /// The whole input surface (no regions, or a patch without one).
    All(&'a Surface),
    /// The input faces one patch is fitted to: its own and its neighbours'.
    Part(&'a Part),
}

impl View<'_> {
    /// See [`Surface::closest_point`].
    pub fn closest_point(&self, p: Vec3) -> Option<ClosestPoint> {
        match self {
            View::All(s) => s.closest_point(p),
            View::Part(part) => {
                part.surface.closest_point(p).map(|c| ClosestPoint { face: part.ids[c.face] as usize, ..c })
            }
        }
    }

    /// See [`Surface::line_hit`].
    pub fn line_hit(
        &self,
        origin: Vec3,
        dir: Vec3,
        max_dist: f64,
        accept: impl Fn(usize, Vec3) -> bool,
    ) -> Option<(Vec3, usize, f64)> {
        match self {
            View::All(s) => s.line_hit(origin, dir, max_dist, accept),
            View::Part(part) => part
                .surface
                .line_hit(origin, dir, max_dist, |f, q| accept(part.ids[f] as usize, q))
                .map(|(q, f, t)| (q, part.ids[f] as usize, t)),
        }
    }
}

/// Per base face, the input it may be fitted to (see the module docs).
pub(crate) struct Regions {
    parts: Vec<Option<Part>>,
}

impl Regions {
    /// The regions of `mesh` for a base mesh with `base_faces` whose edges
    /// `features` (sorted `[low, high]` pairs of base vertex ids) are
    /// feature lines; `owner[f]` is the base face input face `f` belongs to.
    pub fn new(
        mesh: &TriMesh,
        owner: &[u32],
        base_faces: &[[u32; 3]],
        features: &[[u32; 2]],
    ) -> Result<Self, DistanceError> {
        let owner = without_islands(mesh, owner);
        let around = neighbourhoods(base_faces, features);
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); base_faces.len()];
        // `around` is symmetric: the faces owned by `o` belong to every
        // region whose neighbourhood holds `o`.
        for (f, &o) in owner.iter().enumerate() {
            for &p in around.get(o as usize).map_or(&[][..], |a| &a[..]) {
                members[p as usize].push(f as u32);
            }
        }
        let parts = members
            .into_par_iter()
            .map(|ids| (!ids.is_empty()).then(|| Part::new(&mesh.positions, &mesh.faces, ids)).transpose())
            .collect::<Result<_, _>>()?;
        Ok(Self { parts })
    }

    /// The surface a vertex of base face `patch` is fitted to (`None`: no
    /// such face, or no input around it).
    pub fn part(&self, patch: u32) -> Option<View<'_>> {
        self.parts.get(patch as usize).and_then(|p| p.as_ref()).map(View::Part)
    }
}

/// Per base face, itself and the faces sharing a corner with it, less
/// those across one of its feature edges.
fn neighbourhoods(faces: &[[u32; 3]], features: &[[u32; 2]]) -> Vec<Vec<u32>> {
    let vertices = faces.iter().flatten().map(|&v| v as usize + 1).max().unwrap_or(0);
    let topo = Topology::new(vertices, faces);
    faces
        .iter()
        .enumerate()
        .map(|(f, t)| {
            let across: Vec<u32> = (0..3)
                .map(|k| [t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3])])
                .filter(|e| features.binary_search(e).is_ok())
                .flat_map(|[a, b]| topo.faces_on_edge(a, b).iter().copied().filter(|&g| g as usize != f))
                .collect();
            let mut a: Vec<u32> =
                t.iter().flat_map(|&v| topo.vertex_faces(v).iter().copied()).filter(|g| !across.contains(g)).collect();
            a.sort_unstable();
            a.dedup();
            a
        })
        .collect()
}

/// `owner` with every island (a connected piece of a region other than
/// its largest) handed to the region it borders most. Reassigning faces
/// within each collapsed ring leaves a few percent of them in islands, some
/// far from their region.
fn without_islands(mesh: &TriMesh, owner: &[u32]) -> Vec<u32> {
    let topo = Topology::new(mesh.positions.len(), &mesh.faces);
    let mut across: Vec<Vec<u32>> = vec![Vec::new(); mesh.faces.len()];
    for e in 0..topo.edges().len() {
        if let [f, g] = topo.edge_faces(e)[..] {
            across[f as usize].push(g);
            across[g as usize].push(f);
        }
    }
    let mut owner = owner.to_vec();
    // An island handed over can join its new region's main piece or make
    // another island of it; a few rounds settle every case met on GALLOP.
    for _ in 0..8 {
        let pieces = pieces_of(&owner, &across);
        let mut largest: HashMap<u32, usize> = HashMap::new();
        for (i, (o, faces)) in pieces.iter().enumerate() {
            let e = largest.entry(*o).or_insert(i);
            if pieces[*e].1.len() < faces.len() {
                *e = i;
            }
        }
        let mut changed = false;
        for (i, (o, faces)) in pieces.iter().enumerate() {
            if largest[o] == i {
                continue;
            }
            let mut votes: HashMap<u32, usize> = HashMap::new();
            for &f in faces {
                for &g in &across[f as usize] {
                    if owner[g as usize] != *o {
                        *votes.entry(owner[g as usize]).or_insert(0) += 1;
                    }
                }
            }
            // Most shared edges; ties to the lower id, for determinism.
            if let Some((&to, _)) = votes.iter().max_by_key(|(&k, &n)| (n, std::cmp::Reverse(k))) {
                faces.iter().for_each(|&f| owner[f as usize] = to);
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    owner
}

/// The connected pieces of equal owner, each with its owner, in order of
/// their lowest face.
fn pieces_of(owner: &[u32], across: &[Vec<u32>]) -> Vec<(u32, Vec<u32>)> {
    let mut piece = vec![false; owner.len()];
    let mut pieces = Vec::new();
    for s in 0..owner.len() {
        if piece[s] {
            continue;
        }
        piece[s] = true;
        let (mut stack, mut faces) = (vec![s as u32], Vec::new());
        while let Some(f) = stack.pop() {
            faces.push(f);
            for &g in &across[f as usize] {
                if !piece[g as usize] && owner[g as usize] == owner[s] {
                    piece[g as usize] = true;
                    stack.push(g);
                }
            }
        }
        pieces.push((owner[s], faces));
    }
    pieces
}

/// Per vertex of a mesh refined from `base_faces` faces by
/// [`refine`](crate::mesh::refine::refine), the patch of its lowest-numbered
/// face: the region it is fitted to. A vertex on a patch border belongs to
/// several patches; each one's region holds the others'.
pub(crate) fn vertex_patches(vertices: usize, faces: &[[u32; 3]], base_faces: usize) -> Vec<u32> {
    let mut patch = vec![u32::MAX; vertices];
    for (f, t) in faces.iter().enumerate().rev() {
        let p = crate::mesh::refine::patch_of_refined(f, base_faces);
        t.iter().for_each(|&v| patch[v as usize] = p);
    }
    patch
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A strip of four triangles in a row, 0–3, each sharing an edge with
    /// the next: 0 and 3 share no corner.
    fn strip() -> Vec<[u32; 3]> {
        vec![[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4]]
    }

    #[test]
    fn a_face_reaches_the_faces_at_its_corners_but_not_across_a_feature() {
        assert_eq!(
            neighbourhoods(&strip(), &[]),
            vec![vec![0, 1, 2], vec![0, 1, 2, 3], vec![0, 1, 2, 3], vec![1, 2, 3]]
        );
        // Edge 2–3 (between faces 1 and 2) is a crease: 1 and 2 no longer
        // see each other; 1 still sees 3 through corner 3.
        assert_eq!(
            neighbourhoods(&strip(), &[[2, 3]]),
            vec![vec![0, 1, 2], vec![0, 1, 3], vec![0, 2, 3], vec![1, 2, 3]]
        );
    }

    #[test]
    fn an_island_goes_to_the_region_around_it() {
        // A 3 × 1 row of squares (two triangles each): faces 0–5 left to
        // right. Region 7 owns 0, 1, 4, 5 and region 9 owns 2, 3, so 7 has
        // two pieces; the right one (4, 5) borders 9 only and goes to it.
        let positions: Vec<Vec3> = (0..8).map(|i| [(i / 2) as f64, (i % 2) as f64, 0.0]).collect();
        let mut faces = Vec::new();
        for s in 0..3u32 {
            let (a, b, c, d) = (2 * s, 2 * s + 2, 2 * s + 3, 2 * s + 1);
            faces.push([a, b, c]);
            faces.push([a, c, d]);
        }
        let mesh = TriMesh { positions, faces };
        // Faces meet across edges as 0–1, 0–3, 2–3, 2–5, 4–5. Region 7's
        // pieces are {0, 1} and {4, 5}, the same size: the one found first
        // (lowest face) is kept.
        assert_eq!(without_islands(&mesh, &[7, 7, 9, 9, 7, 7]), vec![7, 7, 9, 9, 9, 9]);
        // Here 7's pieces are {0, 1} and {2, 4, 5}: the smaller borders 9
        // only (across 0–3).
        assert_eq!(without_islands(&mesh, &[7, 7, 7, 9, 7, 7]), vec![9, 9, 7, 9, 7, 7]);
    }

    #[test]
    fn a_vertex_takes_the_patch_of_its_lowest_face() {
        // Two base faces refined once: 8 faces, face j of the refined mesh
        // in patch j % 2.
        let base = TriMesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]],
            faces: vec![[0, 1, 2], [1, 3, 2]],
        };
        let mut pos = base.positions.clone();
        let (faces, _) = crate::mesh::refine::refine(&mut pos, &base.faces);
        let patch = vertex_patches(pos.len(), &faces, 2);
        // Refined faces 0, 2, 4 are the corner triangles of base face 0 at
        // its corners 0, 1, 2; 1, 3, 5 those of base face 1 at 1, 3, 2. So
        // corner 1's lowest face is 1 (patch 1), corner 2's is 4 (patch 0),
        // and the midpoint of the shared edge 1–2 is first in face 1.
        assert_eq!(patch[..4], [0, 1, 0, 1]);
        let shared_mid = (4..pos.len()).find(|&v| pos[v] == [0.5, 0.5, 0.0]).unwrap();
        assert_eq!(patch[shared_mid], 1);
    }

    #[test]
    fn a_region_answers_in_the_whole_mesh_s_face_ids() {
        // Two parallel unit squares 0.01 apart, each two triangles; a
        // base mesh of two faces owning one square each, with no corner in
        // common: a point just above the upper square, projected within
        // the lower square's region, lands on the lower square.
        let mut positions = Vec::new();
        for z in [0.0, 0.01] {
            positions.extend([[0.0, 0.0, z], [1.0, 0.0, z], [1.0, 1.0, z], [0.0, 1.0, z]]);
        }
        let faces = vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]];
        let mesh = TriMesh { positions, faces };
        let base = [[0, 1, 2], [3, 4, 5]];
        let r = Regions::new(&mesh, &[0, 0, 1, 1], &base, &[]).unwrap();
        let near = |p: Vec3, q: Vec3| crate::mesh::geometry::dist2(p, q) < 1e-24;
        let c = r.part(0).unwrap().closest_point([0.7, 0.2, 0.02]).unwrap();
        assert!(c.face == 0 && near(c.point, [0.7, 0.2, 0.0]), "{c:?}");
        let c = r.part(1).unwrap().closest_point([0.7, 0.2, -0.01]).unwrap();
        assert!(c.face == 2 && near(c.point, [0.7, 0.2, 0.01]), "{c:?}");
        assert!(r.part(2).is_none());
    }
}
