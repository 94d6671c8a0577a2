//! Retriangulating the flat regions of the input that hold slivers (the
//! step between repair and the edge split in [`remesh`](super::remesh())).
//!
//! A sliver costs the remeshing twice: every closest-point query near it
//! visits all the faces whose bounding boxes overlap there (a sliver's box
//! spans its length), and the simplification and fit inherit its shape.
//! Splitting long edges (`split.rs`) shortens slivers but cannot widen
//! them: every piece stays inside its parent face. Where the input is
//! flat, nothing ties the work to the input's faces, though: a region of
//! coplanar faces is the same surface however it is triangulated. So each
//! flat region with a sliver is triangulated anew in its plane, by a
//! constrained Delaunay triangulation of its outline, refined (spade) to
//! angles of at least [`MIN_ANGLE_DEG`] and faces no larger than an
//! equilateral triangle of the edge asked for. Its outline is kept edge
//! for edge, so the faces around it still meet it without T-junctions.
//!
//! The remeshing then runs on the new mesh; only the final anchors go
//! back to the input's faces ([`Flat::to_before`]): a point on a new face
//! of a region lies on the region, and is found among the region's own
//! faces there.
//!
//! A region is faces connected across manifold edges whose corners all lie
//! within [`FLAT_TOLERANCE`] of the bounding box diagonal from the plane of
//! the region's largest face, facing its way. A region is left as it was
//! when its outline is not a valid set of constraints in its plane (edges
//! crossing, two corners at one point) or the new faces do not cover its
//! area exactly (a region that overlaps itself in the plane).

use spade::{AngleLimit, ConstrainedDelaunayTriangulation, Point2, RefinementParameters, Triangulation};

use crate::mesh::geometry::{
    add, area, barycentric, cross, dist2, dot, face_normals, interpolate, normalize, scale, sub, Vec3,
};
use crate::mesh::{Surface, TriMesh};
use crate::semireg::transfer::Anchor;

/// Distance from a region's plane, as a fraction of the mesh's bounding
/// box diagonal, within which a corner counts as on it: above the
/// rounding of positions written in `f32` (about 6e-8 of the coordinates).
pub(super) const FLAT_TOLERANCE: f64 = 1e-6;

/// Smallest angle of a face, in degrees, under which it is a sliver that
/// makes its flat region worth retriangulating.
pub(super) const SLIVER_ANGLE_DEG: f64 = 10.0;

/// Faces a flat region needs to be retriangulated: below this, it is too
/// small to matter for the queries and the base mesh.
pub(super) const MIN_REGION_FACES: usize = 8;

/// Smallest angle the refinement aims at; above about 30 degrees it may
/// not end (spade's documentation), below it leaves thinner faces.
pub(super) const MIN_ANGLE_DEG: f64 = 25.0;

/// Vertices the refinement may add per face of its region, besides its
/// share of [`ADDED_PER_PATCH`]: bounds the new mesh by the input's size.
pub(super) const ADDED_PER_FACE: usize = 4;

/// Vertices the refinement may add per patch asked for, shared among the
/// regions by area.
pub(super) const ADDED_PER_PATCH: usize = 32;

/// Where a face of the retriangulated mesh comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Origin {
    /// A face of the mesh before, unchanged (its corners renumbered).
    Kept(u32),
    /// A new face of flat region `r`.
    Region(u32),
}

/// A mesh with its flat regions retriangulated, and how to carry a point
/// on it back to the mesh it was made from.
#[derive(Debug, Clone)]
pub(super) struct Flat {
    /// The new mesh: the vertices of the mesh before that it still uses,
    /// then the vertices the refinement added.
    pub(super) mesh: TriMesh,
    /// Per face of `mesh`, where it comes from.
    origin: Vec<Origin>,
    /// Per region, its faces in the mesh before.
    regions: Vec<Vec<u32>>,
    /// The faces of all the regions retriangulated, in the mesh before, for
    /// finding where a point on a region lies; `lookup_face` gives each
    /// one's id there.
    lookup: Surface,
    lookup_face: Vec<u32>,
    /// Per face of the mesh before, its region (`u32::MAX`: kept).
    region_of: Vec<u32>,
}

/// What one region became: its new faces (as pairs of 2D points, each a
/// vertex of the region's outline or added) before they are numbered.
struct Retriangulated {
    /// Per point of the triangulation, the vertex of the mesh before it is
    /// (`None`: added by the refinement, at the 3D position given).
    points: Vec<(Option<u32>, Vec3)>,
    faces: Vec<[usize; 3]>,
}

/// Retriangulates the flat regions of `mesh` that hold a sliver (see the
/// module docs), with faces about `edge` long at most; `None` when there is
/// none. `patches` is the number of patches asked for, which bounds the
/// vertices added together with the faces of the regions.
pub(super) fn retriangulate_flat(mesh: &TriMesh, edge: f64, patches: usize) -> Option<Flat> {
    let n_faces = mesh.faces.len();
    let p = &mesh.positions;
    let corners = |f: usize| mesh.faces[f].map(|v| p[v as usize]);
    let normals = face_normals(p, &mesh.faces);
    let areas: Vec<f64> = (0..n_faces)
        .map(|f| {
            let [a, b, c] = corners(f);
            area(a, b, c)
        })
        .collect();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for t in &mesh.faces {
        for &v in t {
            for k in 0..3 {
                lo[k] = lo[k].min(p[v as usize][k]);
                hi[k] = hi[k].max(p[v as usize][k]);
            }
        }
    }
    let tol = FLAT_TOLERANCE * dist2(lo, hi).sqrt();
    let topo = mesh.topology();
    // Largest faces first: their planes are the best defined.
    let mut order: Vec<u32> = (0..n_faces as u32).collect();
    order.sort_by(|&a, &b| areas[b as usize].total_cmp(&areas[a as usize]).then(a.cmp(&b)));
    let mut region_of = vec![u32::MAX; n_faces];
    let mut seen = vec![false; n_faces];
    let mut regions: Vec<Vec<u32>> = Vec::new();
    let total_area: f64 = areas.iter().sum();
    for &seed in &order {
        if seen[seed as usize] || areas[seed as usize] <= 0.0 {
            continue;
        }
        let n = normals[seed as usize];
        let origin = p[mesh.faces[seed as usize][0] as usize];
        let on_plane = |f: u32| {
            dot(normals[f as usize], n) > 0.5
                && mesh.faces[f as usize].iter().all(|&v| dot(sub(p[v as usize], origin), n).abs() <= tol)
        };
        let mut region = vec![seed];
        seen[seed as usize] = true;
        let mut i = 0;
        while i < region.len() {
            let f = region[i];
            i += 1;
            let t = mesh.faces[f as usize];
            for k in 0..3 {
                let across = topo.faces_on_edge(t[k], t[(k + 1) % 3]);
                if across.len() != 2 {
                    continue;
                }
                let g = if across[0] == f { across[1] } else { across[0] };
                if !seen[g as usize] && on_plane(g) {
                    seen[g as usize] = true;
                    region.push(g);
                }
            }
        }
        let slivers = region.iter().any(|&f| {
            let [a, b, c] = corners(f as usize);
            let ang = crate::mesh::geometry::angles_deg(a, b, c);
            ang.iter().copied().fold(180.0, f64::min) < SLIVER_ANGLE_DEG
        });
        if region.len() >= MIN_REGION_FACES && slivers {
            regions.push(region);
        }
    }
    let max_area = 3f64.sqrt() / 4.0 * edge * edge;
    let mut done: Vec<(Vec<u32>, Retriangulated)> = Vec::new();
    for region in regions {
        let region_area: f64 = region.iter().map(|&f| areas[f as usize]).sum();
        let budget = ADDED_PER_FACE * region.len()
            + (ADDED_PER_PATCH as f64 * patches as f64 * region_area / total_area.max(f64::MIN_POSITIVE)).ceil()
                as usize;
        if let Some(r) =
            retriangulate_region(mesh, &topo, &region, normals[region[0] as usize], region_area, max_area, budget)
        {
            done.push((region, r));
        }
    }
    if done.is_empty() {
        return None;
    }
    for (r, (faces, _)) in done.iter().enumerate() {
        for &f in faces {
            region_of[f as usize] = r as u32;
        }
    }
    // Numbering: the vertices still used, in their old order, then the
    // added ones region by region.
    let mut used = vec![false; p.len()];
    for (f, t) in mesh.faces.iter().enumerate() {
        if region_of[f] == u32::MAX {
            t.iter().for_each(|&v| used[v as usize] = true);
        }
    }
    for (_, r) in &done {
        r.points.iter().filter_map(|&(v, _)| v).for_each(|v| used[v as usize] = true);
    }
    let mut new_id = vec![u32::MAX; p.len()];
    let mut positions = Vec::new();
    for v in 0..p.len() {
        if used[v] {
            new_id[v] = positions.len() as u32;
            positions.push(p[v]);
        }
    }
    let mut faces = Vec::new();
    let mut origin = Vec::new();
    for (f, t) in mesh.faces.iter().enumerate() {
        if region_of[f] == u32::MAX {
            faces.push(t.map(|v| new_id[v as usize]));
            origin.push(Origin::Kept(f as u32));
        }
    }
    let mut lookup_faces = Vec::new();
    let mut lookup_face = Vec::new();
    let mut region_faces = Vec::with_capacity(done.len());
    for (r, (before, tri)) in done.into_iter().enumerate() {
        let ids: Vec<u32> = tri
            .points
            .iter()
            .map(|&(v, q)| match v {
                Some(v) => new_id[v as usize],
                None => {
                    positions.push(q);
                    positions.len() as u32 - 1
                }
            })
            .collect();
        for t in &tri.faces {
            faces.push(t.map(|i| ids[i]));
            origin.push(Origin::Region(r as u32));
        }
        for &f in &before {
            lookup_faces.push(mesh.faces[f as usize]);
            lookup_face.push(f);
        }
        region_faces.push(before);
    }
    let lookup = Surface::new(&TriMesh { positions: p.clone(), faces: lookup_faces }).ok()?;
    Some(Flat { mesh: TriMesh { positions, faces }, origin, regions: region_faces, lookup, lookup_face, region_of })
}

/// The constrained Delaunay triangulation of one flat region's outline in
/// its plane (normal `n`), refined; `None` when the outline is no valid
/// set of constraints or the result does not cover `region_area`.
fn retriangulate_region(
    mesh: &TriMesh,
    topo: &crate::mesh::Topology,
    region: &[u32],
    n: Vec3,
    region_area: f64,
    max_area: f64,
    budget: usize,
) -> Option<Retriangulated> {
    let p = &mesh.positions;
    let mut inside = std::collections::HashSet::with_capacity(region.len());
    inside.extend(region.iter().copied());
    // The outline: edges of the region with no region face across them.
    let mut outline: Vec<[u32; 2]> = Vec::new();
    for &f in region {
        let t = mesh.faces[f as usize];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if topo.faces_on_edge(a, b).iter().all(|&g| g == f || !inside.contains(&g)) {
                outline.push([a, b]);
            }
        }
    }
    // Corners kept: the outline's, and any a face outside the region uses
    // (a region touching another part at one corner keeps that corner).
    let mut keep: Vec<u32> = outline.iter().flatten().copied().collect();
    for &f in region {
        for &v in &mesh.faces[f as usize] {
            if topo.vertex_faces(v).iter().any(|g| !inside.contains(g)) {
                keep.push(v);
            }
        }
    }
    keep.sort_unstable();
    keep.dedup();
    let origin = p[keep[0] as usize];
    let u = {
        let axis = if n[0].abs() < 0.6 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        normalize(sub(axis, scale(n, dot(axis, n))))
    };
    let v = cross(n, u);
    let to_2d = |q: Vec3| {
        let d = sub(q, origin);
        Point2::new(dot(d, u), dot(d, v))
    };
    let index = |w: u32| keep.binary_search(&w).expect("outline corners are kept");
    let points: Vec<Point2<f64>> = keep.iter().map(|&w| to_2d(p[w as usize])).collect();
    let edges: Vec<[usize; 2]> = outline.iter().map(|&[a, b]| [index(a), index(b)]).collect();
    let mut conflicts = 0usize;
    let mut cdt =
        ConstrainedDelaunayTriangulation::<Point2<f64>>::try_bulk_load_cdt(points, edges, |_| conflicts += 1).ok()?;
    if conflicts > 0 || cdt.num_vertices() != keep.len() || cdt.num_constraints() != outline.len() {
        return None;
    }
    let result = cdt.refine(
        RefinementParameters::new()
            .with_angle_limit(AngleLimit::from_deg(MIN_ANGLE_DEG))
            .with_max_allowed_area(max_area)
            .with_max_additional_vertices(budget)
            .keep_constraint_edges()
            .exclude_outer_faces(true),
    );
    let excluded: std::collections::HashSet<_> = result.excluded_faces.into_iter().collect();
    let to_3d = |q: Point2<f64>| add(origin, add(scale(u, q.x), scale(v, q.y)));
    let points: Vec<(Option<u32>, Vec3)> = cdt
        .vertices()
        .map(|h| {
            let i = h.fix().index();
            match keep.get(i) {
                Some(&w) => (Some(w), p[w as usize]),
                None => (None, to_3d(h.position())),
            }
        })
        .collect();
    let mut faces = Vec::new();
    let mut covered = 0.0;
    for f in cdt.inner_faces() {
        if excluded.contains(&f.fix()) {
            continue;
        }
        let t = f.vertices().map(|h| h.fix().index());
        let [a, b, c] = t.map(|i| points[i].1);
        covered += area(a, b, c);
        faces.push(t);
    }
    // Spade's faces turn counterclockwise in (u, v), which faces `n`.
    if faces.is_empty() || (covered - region_area).abs() > 1e-6 * region_area {
        return None;
    }
    Some(Retriangulated { points, faces })
}

impl Flat {
    /// The anchor `a` on a face of [`Flat::mesh`] as the same point on the
    /// mesh before, `before`.
    pub(super) fn to_before(&self, a: Anchor, before: &TriMesh) -> Anchor {
        match self.origin[a.face as usize] {
            Origin::Kept(f) => Anchor { face: f, corners: before.faces[f as usize], weights: a.weights },
            Origin::Region(r) => {
                let [x, y, z] = a.corners.map(|c| self.mesh.positions[c as usize]);
                let q = interpolate(a.weights, x, y, z);
                let nearest = |f: u32| {
                    let [x, y, z] = before.faces[f as usize].map(|c| before.positions[c as usize]);
                    let w = barycentric(q, x, y, z);
                    (dist2(q, interpolate(w, x, y, z)), w)
                };
                // The closest face of all the regions is the point's own
                // region's but where two regions touch; then its region's
                // faces are searched one by one.
                let hit = self
                    .lookup
                    .closest_point(q)
                    .map(|c| self.lookup_face[c.face])
                    .filter(|&f| self.region_of[f as usize] == r);
                let face = hit.unwrap_or_else(|| {
                    let faces = &self.regions[r as usize];
                    *faces.iter().min_by(|&&f, &&g| nearest(f).0.total_cmp(&nearest(g).0)).expect("regions have faces")
                });
                Anchor { face, corners: before.faces[face as usize], weights: nearest(face).1 }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::geometry::angles_deg;
    use crate::semireg::remesh::tests::{add_grid, fan};

    fn min_angle(m: &TriMesh) -> f64 {
        m.faces
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| m.positions[v as usize]);
                angles_deg(a, b, c).into_iter().fold(180.0, f64::min)
            })
            .fold(180.0, f64::min)
    }

    fn total_area(m: &TriMesh) -> f64 {
        m.faces
            .iter()
            .map(|t| area(m.positions[t[0] as usize], m.positions[t[1] as usize], m.positions[t[2] as usize]))
            .sum()
    }

    /// Boundary edges as pairs of positions, sorted, to compare meshes with
    /// other vertex ids.
    fn outline(m: &TriMesh) -> Vec<[[u64; 3]; 2]> {
        let key = |v: u32| m.positions[v as usize].map(f64::to_bits);
        let mut e: Vec<[[u64; 3]; 2]> = m
            .topology()
            .boundary_edges()
            .map(|[a, b]| {
                let (a, b) = (key(a), key(b));
                if a < b {
                    [a, b]
                } else {
                    [b, a]
                }
            })
            .collect();
        e.sort_unstable();
        e
    }

    #[test]
    fn a_flat_fan_of_slivers_is_retriangulated_into_wide_faces_over_the_same_disc() {
        let m = fan(200);
        let f = retriangulate_flat(&m, 0.2, 120).expect("the fan is flat and all slivers");
        let new = &f.mesh;
        new.validate().unwrap();
        assert!(min_angle(&m) < 2.0);
        assert!(min_angle(new) > 20.0, "{}", min_angle(new));
        assert!((total_area(new) - total_area(&m)).abs() < 1e-12 * total_area(&m));
        assert!(new.positions.iter().all(|p| p[2] == 0.0));
        // Every face turns the way the fan's do (+z).
        for n in face_normals(&new.positions, &new.faces) {
            assert!(n[2] > 0.999, "{n:?}");
        }
        // The rim is kept edge for edge; the centre, used by no rim edge, goes.
        assert_eq!(outline(new), outline(&m));
        assert!(!new.positions.contains(&[0.0; 3]) || new.topology().valence(0) < 20);
        // No face larger than the equilateral triangle of the edge asked for.
        let largest = new
            .faces
            .iter()
            .map(|t| area(new.positions[t[0] as usize], new.positions[t[1] as usize], new.positions[t[2] as usize]))
            .fold(0.0, f64::max);
        assert!(largest <= 3f64.sqrt() / 4.0 * 0.2 * 0.2 * (1.0 + 1e-9), "{largest}");
    }

    #[test]
    fn a_point_on_a_new_face_goes_back_to_the_input_face_under_it() {
        let m = fan(200);
        let f = retriangulate_flat(&m, 0.2, 120).unwrap();
        for (i, t) in f.mesh.faces.iter().enumerate() {
            for weights in [[1.0 / 3.0; 3], [0.6, 0.3, 0.1], [1.0, 0.0, 0.0]] {
                let a = Anchor { face: i as u32, corners: *t, weights };
                let [x, y, z] = t.map(|v| f.mesh.positions[v as usize]);
                let q = interpolate(weights, x, y, z);
                let b = f.to_before(a, &m);
                assert_eq!(b.corners, m.faces[b.face as usize]);
                let [x, y, z] = b.corners.map(|v| m.positions[v as usize]);
                let back = interpolate(b.weights, x, y, z);
                assert!(dist2(back, q) < 1e-24, "face {i}: {q:?} went to {back:?}");
                assert!(b.weights.iter().all(|&w| w >= 0.0) && (b.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_well_shaped_flat_grid_is_left_as_it_is() {
        let mut m = TriMesh::default();
        add_grid(&mut m, 6, |u, v| [u, v, 0.0]);
        assert!(retriangulate_flat(&m, 0.2, 20).is_none());
    }

    #[test]
    fn a_flat_region_of_fewer_than_eight_faces_is_left_as_it_is() {
        assert!(retriangulate_flat(&fan(7), 0.2, 20).is_none());
    }

    #[test]
    fn a_curved_sheet_of_slivers_is_left_as_it_is() {
        // A quarter cylinder of 60 slivers 20 long and about 0.05 wide
        // along its axis: a cell's two faces are coplanar, no two cells.
        let cells = 30u32;
        let mut m = TriMesh::default();
        for i in 0..=cells {
            let a = 0.5 * std::f64::consts::PI * i as f64 / cells as f64;
            m.positions.push([a.cos(), 0.0, a.sin()]);
            m.positions.push([a.cos(), 20.0, a.sin()]);
        }
        for i in 0..cells {
            let [a, b, c, d] = [2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3];
            m.faces.push([a, c, d]);
            m.faces.push([a, d, b]);
        }
        m.validate().unwrap();
        assert!(min_angle(&m) < 1.0);
        assert!(retriangulate_flat(&m, 0.2, 20).is_none());
    }

    #[test]
    fn the_outline_shared_with_a_curved_part_is_kept_and_the_part_is_unchanged() {
        // The fan's disc with a curved skirt hanging from its rim.
        let n = 120u32;
        let mut m = fan(n);
        let ring = m.positions.len() as u32;
        for i in 0..n {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            m.positions.push([1.1 * a.cos(), 1.1 * a.sin(), -0.3]);
        }
        let skirt_from = m.faces.len();
        for i in 0..n {
            let (a, b) = (1 + i, 1 + (i + 1) % n);
            let (c, d) = (ring + i, ring + (i + 1) % n);
            m.faces.push([a, c, d]);
            m.faces.push([a, d, b]);
        }
        m.validate().unwrap();
        let f = retriangulate_flat(&m, 0.2, 120).expect("the disc is flat and all slivers");
        let new = &f.mesh;
        new.validate().unwrap();
        let topo = new.topology();
        assert_eq!(topo.non_manifold_edges().count(), 0);
        assert_eq!(outline(new), outline(&m), "only the skirt's lower rim is a boundary");
        // The skirt's faces are all there, with their positions.
        let faces_at = |m: &TriMesh, r: std::ops::Range<usize>| {
            let mut s: Vec<[[u64; 3]; 3]> =
                m.faces[r].iter().map(|t| t.map(|v| m.positions[v as usize].map(f64::to_bits))).collect();
            s.sort_unstable();
            s
        };
        let kept: Vec<usize> = (0..new.faces.len()).filter(|&i| matches!(f.origin[i], Origin::Kept(_))).collect();
        assert_eq!(kept.len(), 2 * n as usize);
        let mut skirt = faces_at(&m, skirt_from..m.faces.len());
        let mut now: Vec<[[u64; 3]; 3]> =
            kept.iter().map(|&i| new.faces[i].map(|v| new.positions[v as usize].map(f64::to_bits))).collect();
        skirt.sort_unstable();
        now.sort_unstable();
        assert_eq!(now, skirt);
    }
}
