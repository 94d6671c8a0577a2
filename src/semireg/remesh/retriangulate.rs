//! Retriangulating the regions of the input where slivers lie (the step
//! between repair and the edge split in [`remesh`](super::remesh())).
//!
//! A sliver costs the remeshing twice: every closest-point query near it
//! visits all the faces whose bounding boxes overlap there (a sliver's box
//! spans its length), and the simplification inherits its shape, so the
//! base mesh gets slivers too and every level of the fit folds along them.
//! Splitting long edges (`split.rs`) shortens slivers but cannot widen
//! them: every piece stays inside its parent face. Nothing ties the
//! remeshing to the input's faces, though, only to its surface. So a
//! region where slivers lie is triangulated anew over its plane, by a
//! constrained Delaunay triangulation (spade) of its vertices and outline,
//! refined to angles of at least [`MIN_ANGLE_DEG`] and faces no larger
//! than an equilateral triangle of the edge asked for. Each added vertex is
//! lifted from the plane onto the region's faces, so every vertex of the
//! new faces lies on the input surface; the outline is kept edge for edge,
//! so the faces around it still meet it without T-junctions.
//!
//! The regions are of two kinds:
//!
//! - a **flat** region: faces connected across manifold edges whose corners
//!   all lie within [`FLAT_TOLERANCE`] of the bounding box diagonal from
//!   the plane of the region's largest face, with a sliver among them;
//! - a **sliver** region: slivers connected across manifold edges where
//!   the surface is smooth (neighbours' normals within [`SMOOTH_DEG`]),
//!   whose normals lie within [`SLIVER_CONE_DEG`] of the first one's (a fan
//!   around a cone's apex, a curved strip of long faces).
//!
//! Each is taken when it has [`MIN_REGION_FACES`] faces or more and lies
//! over the plane of its mean normal without folding over itself: every face
//! keeps its orientation there, the outline is a valid set of constraints
//! (no edges crossing, no two corners at one point), and the new faces cover
//! exactly the area the old ones do in the plane. Otherwise it is left as
//! it was.
//!
//! The remeshing then runs on the new mesh; only the final anchors go back
//! to the input's faces ([`Retriangulated::to_before`]): a point on a new
//! face goes to the old face under it in the region's plane.

use spade::{AngleLimit, ConstrainedDelaunayTriangulation, Point2, RefinementParameters, Triangulation};

use crate::mesh::geometry::{
    add, angles_deg, area, barycentric, cross, dist2, dot, face_normals, interpolate, normalize, scale, sub, Vec3,
};
use crate::mesh::{Surface, Topology, TriMesh};
use crate::semireg::transfer::Anchor;

/// Distance from a region's plane, as a fraction of the mesh's bounding
/// box diagonal, within which a corner counts as on it: above the
/// rounding of positions written in `f32` (about 6e-8 of the coordinates).
pub(super) const FLAT_TOLERANCE: f64 = 1e-6;

/// Smallest angle of a face, in degrees, under which it is a sliver.
pub(super) const SLIVER_ANGLE_DEG: f64 = 10.0;

/// Largest angle, in degrees, between the normals of a sliver region's
/// faces and its first face's: the region must lie over one plane.
pub(super) const SLIVER_CONE_DEG: f64 = 45.0;

/// Largest angle, in degrees, between the normals of two neighbouring
/// faces of a sliver region: where the surface bends faster (an ear's rim,
/// a hoof), slivers follow its shape and a chord across them would not.
pub(super) const SMOOTH_DEG: f64 = 5.0;

/// Faces a region needs to be retriangulated. Scanned and organic surfaces
/// hold groups of slivers (up to 33 faces in GALLOP's references, some in
/// flat spots) that cost little and follow the shape; the fans and strips
/// of slivers that cost the remeshing its time hold hundreds.
pub(super) const MIN_REGION_FACES: usize = 64;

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
    /// A new face of region `r`.
    Region(u32),
}

/// A plane with an orthonormal frame, for a region's 2D triangulation.
#[derive(Debug, Clone, Copy)]
struct Plane {
    origin: Vec3,
    u: Vec3,
    v: Vec3,
}

impl Plane {
    /// The plane through `origin` with unit normal `n`; `(u, v, n)` is
    /// right-handed, so counterclockwise in `(u, v)` faces `n`.
    fn new(origin: Vec3, n: Vec3) -> Self {
        let axis = if n[0].abs() < 0.6 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let u = normalize(sub(axis, scale(n, dot(axis, n))));
        Self { origin, u, v: cross(n, u) }
    }

    fn to_2d(self, p: Vec3) -> [f64; 2] {
        let d = sub(p, self.origin);
        [dot(d, self.u), dot(d, self.v)]
    }
}

/// One region: its faces in the mesh before, its plane, and those faces
/// laid into the plane (`z = 0`) for finding the face under a point.
#[derive(Debug, Clone)]
struct Region {
    faces: Vec<u32>,
    plane: Plane,
    laid: Surface,
}

impl Region {
    /// The face of the mesh before under `p` in the plane, and the weights
    /// of `p` there.
    fn under(&self, before: &TriMesh, p: Vec3) -> (u32, [f64; 3]) {
        let [x, y] = self.plane.to_2d(p);
        let c = self.laid.closest_point([x, y, 0.0]).expect("a point on a new face is finite");
        let f = self.faces[c.face];
        let [a, b, d] = before.faces[f as usize].map(|w| {
            let [x, y] = self.plane.to_2d(before.positions[w as usize]);
            [x, y, 0.0]
        });
        (f, barycentric(c.point, a, b, d))
    }
}

/// A mesh with its sliver regions retriangulated, and how to carry a point
/// on it back to the mesh it was made from.
#[derive(Debug, Clone)]
pub(super) struct Retriangulated {
    /// The new mesh: the vertices of the mesh before, then the vertices
    /// the refinement added.
    pub(super) mesh: TriMesh,
    /// Per face of `mesh`, where it comes from.
    origin: Vec<Origin>,
    regions: Vec<Region>,
}

/// One region's new faces, before they join the mesh: per point of its
/// triangulation the vertex of the mesh before it is (`None`: added, at
/// the position given), and the faces over those points.
struct NewFaces {
    points: Vec<(Option<u32>, Vec3)>,
    faces: Vec<[usize; 3]>,
}

/// The smallest interior angle of a triangle, in degrees.
fn smallest_angle([a, b, c]: [Vec3; 3]) -> f64 {
    angles_deg(a, b, c).into_iter().fold(180.0, f64::min)
}

/// Retriangulates the regions of `mesh` where slivers lie (see the module
/// docs), with faces about `edge` long at most; `None` when there is none
/// to take. `patches` is the number of patches asked for, which bounds the
/// vertices added together with the faces of the regions.
pub(super) fn retriangulate(mesh: &TriMesh, edge: f64, patches: usize) -> Option<Retriangulated> {
    let n_faces = mesh.faces.len();
    let p = &mesh.positions;
    let corners = |f: u32| mesh.faces[f as usize].map(|v| p[v as usize]);
    let normals = face_normals(p, &mesh.faces);
    let areas: Vec<f64> = (0..n_faces as u32)
        .map(|f| {
            let [a, b, c] = corners(f);
            area(a, b, c)
        })
        .collect();
    let sliver: Vec<bool> =
        (0..n_faces as u32).map(|f| areas[f as usize] > 0.0 && smallest_angle(corners(f)) < SLIVER_ANGLE_DEG).collect();
    if !sliver.contains(&true) {
        return None;
    }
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
    let mut taken = vec![false; n_faces];
    let mut found: Vec<Vec<u32>> = Vec::new();
    // Flat regions first, from the largest faces (their planes are the
    // best defined); then what is left of the slivers.
    let mut order: Vec<u32> = (0..n_faces as u32).collect();
    order.sort_by(|&a, &b| areas[b as usize].total_cmp(&areas[a as usize]).then(a.cmp(&b)));
    let mut seen = vec![false; n_faces];
    for &seed in &order {
        if seen[seed as usize] || areas[seed as usize] <= 0.0 {
            continue;
        }
        let (n, o) = (normals[seed as usize], p[mesh.faces[seed as usize][0] as usize]);
        let region = grow(&topo, mesh, seed, &mut seen, |_, g| {
            dot(normals[g as usize], n) > 0.5
                && mesh.faces[g as usize].iter().all(|&v| dot(sub(p[v as usize], o), n).abs() <= tol)
        });
        if region.len() >= MIN_REGION_FACES && region.iter().any(|&f| sliver[f as usize]) {
            region.iter().for_each(|&f| taken[f as usize] = true);
            found.push(region);
        }
    }
    let cone = SLIVER_CONE_DEG.to_radians().cos();
    let smooth = SMOOTH_DEG.to_radians().cos();
    let mut seen = taken.clone();
    for seed in 0..n_faces as u32 {
        if seen[seed as usize] || !sliver[seed as usize] {
            continue;
        }
        let n = normals[seed as usize];
        let region = grow(&topo, mesh, seed, &mut seen, |f, g| {
            sliver[g as usize]
                && dot(normals[g as usize], n) >= cone
                && dot(normals[g as usize], normals[f as usize]) >= smooth
        });
        if region.len() >= MIN_REGION_FACES {
            found.push(region);
        }
    }
    let total_area: f64 = areas.iter().sum();
    let max_area = 3f64.sqrt() / 4.0 * edge * edge;
    let mut done: Vec<(Region, NewFaces)> = Vec::new();
    for faces in found {
        let region_area: f64 = faces.iter().map(|&f| areas[f as usize]).sum();
        let share = ADDED_PER_PATCH as f64 * patches as f64 * region_area / total_area.max(f64::MIN_POSITIVE);
        let budget = ADDED_PER_FACE * faces.len() + share.ceil() as usize;
        if let Some(r) = retriangulate_region(mesh, &topo, faces, &normals, &areas, max_area, budget) {
            done.push(r);
        }
    }
    if done.is_empty() {
        return None;
    }
    let mut in_region = vec![false; n_faces];
    for (r, _) in &done {
        r.faces.iter().for_each(|&f| in_region[f as usize] = true);
    }
    let mut positions = p.clone();
    let mut faces = Vec::new();
    let mut origin = Vec::new();
    for (f, t) in mesh.faces.iter().enumerate() {
        if !in_region[f] {
            faces.push(*t);
            origin.push(Origin::Kept(f as u32));
        }
    }
    let mut regions = Vec::with_capacity(done.len());
    for (r, (region, new)) in done.into_iter().enumerate() {
        let ids: Vec<u32> = new
            .points
            .iter()
            .map(|&(v, q)| {
                v.unwrap_or_else(|| {
                    positions.push(q);
                    positions.len() as u32 - 1
                })
            })
            .collect();
        for t in &new.faces {
            faces.push(t.map(|i| ids[i]));
            origin.push(Origin::Region(r as u32));
        }
        regions.push(region);
    }
    Some(Retriangulated { mesh: TriMesh { positions, faces }, origin, regions })
}

/// The faces connected to `seed` across manifold edges that `join` takes,
/// each not `seen` before (marked now).
fn grow(topo: &Topology, mesh: &TriMesh, seed: u32, seen: &mut [bool], join: impl Fn(u32, u32) -> bool) -> Vec<u32> {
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
            if !seen[g as usize] && join(f, g) {
                seen[g as usize] = true;
                region.push(g);
            }
        }
    }
    region
}

/// The constrained Delaunay triangulation of one region's vertices and
/// outline in the plane of its mean normal, refined, the added vertices
/// lifted onto its faces; `None` when the region does not lie over the
/// plane without folding (see the module docs).
fn retriangulate_region(
    mesh: &TriMesh,
    topo: &Topology,
    faces: Vec<u32>,
    normals: &[Vec3],
    areas: &[f64],
    max_area: f64,
    budget: usize,
) -> Option<(Region, NewFaces)> {
    let p = &mesh.positions;
    let n = normalize(faces.iter().fold([0.0; 3], |s, &f| add(s, scale(normals[f as usize], areas[f as usize]))));
    let mut inside = std::collections::HashSet::with_capacity(faces.len());
    inside.extend(faces.iter().copied());
    let mut verts: Vec<u32> = faces.iter().flat_map(|&f| mesh.faces[f as usize]).collect();
    verts.sort_unstable();
    verts.dedup();
    let plane = Plane::new(p[verts[0] as usize], n);
    let flat2 = |w: u32| plane.to_2d(p[w as usize]);
    // Every face keeps its orientation in the plane, and their areas there
    // add up to what the new faces must cover.
    let mut laid_area = 0.0;
    for &f in &faces {
        let [a, b, c] = mesh.faces[f as usize].map(flat2);
        let twice = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if twice <= 0.0 {
            return None;
        }
        laid_area += 0.5 * twice;
    }
    // The outline: edges of the region with no region face across them.
    let mut outline: Vec<[u32; 2]> = Vec::new();
    for &f in &faces {
        let t = mesh.faces[f as usize];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if topo.faces_on_edge(a, b).iter().all(|&g| g == f || !inside.contains(&g)) {
                outline.push([a, b]);
            }
        }
    }
    let index = |w: u32| verts.binary_search(&w).expect("region vertices are listed");
    let points: Vec<Point2<f64>> = verts
        .iter()
        .map(|&w| {
            let [x, y] = flat2(w);
            Point2::new(x, y)
        })
        .collect();
    let edges: Vec<[usize; 2]> = outline.iter().map(|&[a, b]| [index(a), index(b)]).collect();
    let mut conflicts = 0usize;
    let mut cdt =
        ConstrainedDelaunayTriangulation::<Point2<f64>>::try_bulk_load_cdt(points, edges, |_| conflicts += 1).ok()?;
    if conflicts > 0 || cdt.num_vertices() != verts.len() || cdt.num_constraints() != outline.len() {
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
    let laid_faces: Vec<[u32; 3]> = faces.iter().map(|&f| mesh.faces[f as usize].map(|w| index(w) as u32)).collect();
    let laid_points: Vec<Vec3> = verts
        .iter()
        .map(|&w| {
            let [x, y] = flat2(w);
            [x, y, 0.0]
        })
        .collect();
    let laid = Surface::new(&TriMesh { positions: laid_points, faces: laid_faces }).ok()?;
    let region = Region { faces, plane, laid };
    let points: Vec<(Option<u32>, Vec3)> = cdt
        .vertices()
        .map(|h| match verts.get(h.fix().index()) {
            Some(&w) => (Some(w), p[w as usize]),
            None => {
                // Lifted onto the face under it.
                let q = h.position();
                let on = add(region.plane.origin, add(scale(region.plane.u, q.x), scale(region.plane.v, q.y)));
                let (f, w) = region.under(mesh, on);
                let [a, b, c] = mesh.faces[f as usize].map(|v| p[v as usize]);
                (None, interpolate(w, a, b, c))
            }
        })
        .collect();
    let mut new_faces = Vec::new();
    let mut covered = 0.0;
    for f in cdt.inner_faces() {
        if excluded.contains(&f.fix()) {
            continue;
        }
        let [a, b, c] = f.vertices().map(|h| h.position());
        covered += 0.5 * ((b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x));
        // Spade's faces turn counterclockwise in (u, v), which faces `n`.
        new_faces.push(f.vertices().map(|h| h.fix().index()));
    }
    if new_faces.is_empty() || (covered - laid_area).abs() > 1e-9 * laid_area {
        return None;
    }
    Some((region, NewFaces { points, faces: new_faces }))
}

impl Retriangulated {
    /// The anchor `a` on a face of [`Retriangulated::mesh`] as the same
    /// point on the mesh before, `before`: on a new face, the old face under
    /// it in its region's plane.
    pub(super) fn to_before(&self, a: Anchor, before: &TriMesh) -> Anchor {
        match self.origin[a.face as usize] {
            Origin::Kept(f) => Anchor { face: f, corners: before.faces[f as usize], weights: a.weights },
            Origin::Region(r) => {
                let [x, y, z] = a.corners.map(|c| self.mesh.positions[c as usize]);
                let (face, weights) = self.regions[r as usize].under(before, interpolate(a.weights, x, y, z));
                Anchor { face, corners: before.faces[face as usize], weights }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::icosphere;
    use crate::semireg::remesh::tests::{add_grid, fan};

    fn min_angle(m: &TriMesh) -> f64 {
        (0..m.faces.len()).map(|f| smallest_angle(m.faces[f].map(|v| m.positions[v as usize]))).fold(180.0, f64::min)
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

    /// Every anchor on a new face goes back to a point on the mesh before,
    /// on one of its faces, with weights that sum to one: a vertex to
    /// itself, a point inside a new face to the point under it, within
    /// `inside` (squared; zero where the region is flat).
    fn check_anchors_go_back(r: &Retriangulated, before: &TriMesh, inside: f64) {
        for (i, t) in r.mesh.faces.iter().enumerate() {
            for weights in [[1.0 / 3.0; 3], [0.6, 0.3, 0.1], [1.0, 0.0, 0.0]] {
                let a = Anchor { face: i as u32, corners: *t, weights };
                let [x, y, z] = t.map(|v| r.mesh.positions[v as usize]);
                let q = interpolate(weights, x, y, z);
                let b = r.to_before(a, before);
                assert_eq!(b.corners, before.faces[b.face as usize]);
                let [x, y, z] = b.corners.map(|v| before.positions[v as usize]);
                let back = interpolate(b.weights, x, y, z);
                // On a vertex, exactly; inside a new face, the old face under it.
                let tol = if weights[0] == 1.0 { 1e-24 } else { inside.max(1e-24) };
                assert!(dist2(back, q) < tol, "face {i}: {q:?} went to {back:?}");
                assert!(b.weights.iter().all(|&w| w >= 0.0) && (b.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_flat_fan_of_slivers_is_retriangulated_into_wide_faces_over_the_same_disc() {
        let m = fan(200);
        let r = retriangulate(&m, 0.2, 120).expect("the fan is flat and all slivers");
        let new = &r.mesh;
        new.validate().unwrap();
        assert!(min_angle(&m) < 2.0);
        assert!(min_angle(new) > 20.0, "{}", min_angle(new));
        assert!((total_area(new) - total_area(&m)).abs() < 1e-12 * total_area(&m));
        assert!(new.positions.iter().all(|p| p[2] == 0.0));
        // Every face turns the way the fan's do (+z).
        for n in face_normals(&new.positions, &new.faces) {
            assert!(n[2] > 0.999, "{n:?}");
        }
        // The rim is kept edge for edge; the centre stays, with few neighbours.
        assert_eq!(outline(new), outline(&m));
        assert_eq!(new.positions[0], [0.0; 3]);
        assert!(new.topology().valence(0) < 12, "{}", new.topology().valence(0));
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
        let r = retriangulate(&m, 0.2, 120).unwrap();
        check_anchors_go_back(&r, &m, 0.0);
    }

    #[test]
    fn a_well_shaped_flat_grid_is_left_as_it_is() {
        let mut m = TriMesh::default();
        add_grid(&mut m, 6, |u, v| [u, v, 0.0]);
        assert!(retriangulate(&m, 0.2, 20).is_none());
    }

    #[test]
    fn a_well_shaped_curved_mesh_is_left_as_it_is() {
        assert!(retriangulate(&icosphere(3), 0.2, 20).is_none());
    }

    #[test]
    fn a_flat_region_of_fewer_than_64_faces_is_left_as_it_is() {
        assert!(retriangulate(&fan(63), 0.2, 20).is_none());
    }

    #[test]
    fn a_curved_group_of_fewer_than_64_slivers_is_left_as_it_is() {
        let mut m = fan(63);
        m.positions[0][2] = 0.01;
        assert!(min_angle(&m) < 10.0);
        assert!(retriangulate(&m, 0.2, 20).is_none());
    }

    #[test]
    fn a_cone_of_slivers_is_retriangulated_with_every_vertex_on_it() {
        // The fan with its centre lifted: curved, no two faces coplanar.
        let mut m = fan(300);
        m.positions[0][2] = 0.3;
        let r = retriangulate(&m, 0.2, 120).expect("the slivers lie over one plane");
        let new = &r.mesh;
        new.validate().unwrap();
        assert!(min_angle(new) > 15.0, "{}", min_angle(new));
        assert_eq!(outline(new), outline(&m));
        assert_eq!(new.positions[0], [0.0, 0.0, 0.3], "the apex stays");
        let surface = Surface::new(&m).unwrap();
        for (v, p) in new.positions.iter().enumerate() {
            let d = surface.closest_point(*p).unwrap().squared_distance;
            assert!(d < 1e-24, "vertex {v} is {d:e} off the cone");
        }
        for n in face_normals(&new.positions, &new.faces) {
            assert!(n[2] > 0.9, "{n:?}");
        }
        // A new face is a chord of the cone: inside, up to a twentieth of the
        // edge asked for off it (near the apex, where it bends fastest).
        check_anchors_go_back(&r, &m, (0.05 * 0.2f64).powi(2));
    }

    #[test]
    fn the_outline_shared_with_other_faces_is_kept_and_they_are_unchanged() {
        // The fan's disc with a skirt of well-shaped faces hanging from its rim.
        let n = 120u32;
        let mut m = fan(n);
        let ring = m.positions.len() as u32;
        for i in 0..n {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            m.positions.push([a.cos(), a.sin(), -0.05]);
        }
        let skirt_from = m.faces.len();
        for i in 0..n {
            let (a, b) = (1 + i, 1 + (i + 1) % n);
            let (c, d) = (ring + i, ring + (i + 1) % n);
            m.faces.push([a, c, d]);
            m.faces.push([a, d, b]);
        }
        m.validate().unwrap();
        let r = retriangulate(&m, 0.2, 120).expect("the disc is flat and all slivers");
        let new = &r.mesh;
        new.validate().unwrap();
        assert_eq!(new.topology().non_manifold_edges().count(), 0);
        assert_eq!(outline(new), outline(&m), "only the skirt's lower rim is a boundary");
        let kept: Vec<[u32; 3]> =
            (0..new.faces.len()).filter(|&i| matches!(r.origin[i], Origin::Kept(_))).map(|i| new.faces[i]).collect();
        assert_eq!(kept, m.faces[skirt_from..].to_vec(), "the skirt's faces, ids and all");
        check_anchors_go_back(&r, &m, 0.0);
    }
}
