//! Point-to-surface distances, for evaluation: the P2S metric of the spectral
//! CoSMA paper is the mean squared distance from the vertices of one mesh to
//! the *surface* (not the vertices) of another.
//!
//! A [`Surface`] is built once from a [`TriMesh`] and answers exact
//! closest-point queries on its triangles through a bounding volume hierarchy
//! (parry's `TriMesh` and its BVH). [`p2s`] is the one-call form; build a
//! [`Surface`] yourself and call [`Surface::p2s`] when many point sets are
//! measured against the same surface (every timestep against one reference).
//!
//! The metric is not symmetric: `p2s(a, b)` measures A's vertices against B's
//! surface, and the reverse direction is `p2s(b, a)`; [`p2s_symmetric`] does
//! both.
//!
//! Everything is `f64` (the `parry3d-f64` build of parry): GALLOP's template
//! lies about 4e-3 from its reference in coordinates of order 1, and in `f32`
//! the rounding of positions alone (about 6e-8) would be a visible fraction of
//! the distance for the points closest to the surface.
//!
//! Distances are unsigned distances to the surface: a point inside a closed
//! mesh is at the distance of its nearest triangle, not at zero.

use parry3d_f64::math::Vector;
use parry3d_f64::query::{PointProjection, PointQueryWithLocation};
use parry3d_f64::shape::TriMesh as BvhMesh;
use serde::Serialize;

use super::{MeshError, TriMesh};

/// Why a distance could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum DistanceError {
    /// The mesh whose surface is measured against is not valid.
    #[error("surface mesh: {0}")]
    Surface(MeshError),
    /// The mesh whose vertices are the query points is not valid.
    #[error("point mesh: {0}")]
    Points(MeshError),
    /// A query point has a NaN or infinite coordinate.
    #[error("query point {index} has a non-finite coordinate {value}")]
    NonFinitePoint {
        /// Index of the point in the slice given.
        index: usize,
        /// The offending coordinate.
        value: f64,
    },
    /// There are no query points, so there is no mean.
    #[error("no query points")]
    NoPoints,
}

/// The point of a surface nearest to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// The nearest point on the surface.
    pub point: [f64; 3],
    /// Index (into the source mesh's `faces`) of a triangle containing it;
    /// when several triangles are equally near (an edge or vertex), any one.
    pub face: usize,
    /// Squared distance from the query point to `point`.
    pub squared_distance: f64,
}

/// Mean and maximum of squared point-to-surface distances over a point set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct P2s {
    /// Mean squared distance (the paper's P2S error).
    pub mean: f64,
    /// Largest squared distance.
    pub max: f64,
    /// Number of points measured.
    pub count: usize,
}

/// P2S in both directions between two meshes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct P2sSymmetric {
    /// A's vertices against B's surface.
    pub a_to_b: P2s,
    /// B's vertices against A's surface.
    pub b_to_a: P2s,
}

/// A triangle surface prepared for closest-point queries.
///
/// Zero-area triangles (collinear or coincident corners, which
/// [`TriMesh::validate`] allows as long as the vertex ids differ) are kept:
/// parry projects onto such a triangle's longest edge, which is exactly the
/// segment the degenerate triangle covers, so they neither panic nor produce
/// NaN. [`Surface::degenerate_faces`] says how many there are.
#[derive(Clone)]
pub struct Surface {
    bvh: BvhMesh,
    degenerate_faces: usize,
}

impl std::fmt::Debug for Surface {
    // parry's own Debug prints every vertex; the counts are what is useful.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Surface")
            .field("vertices", &self.bvh.vertices().len())
            .field("faces", &self.bvh.indices().len())
            .field("degenerate_faces", &self.degenerate_faces)
            .finish()
    }
}

fn vector(p: [f64; 3]) -> Vector {
    Vector::new(p[0], p[1], p[2])
}

fn array(v: Vector) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn check_finite(points: &[[f64; 3]]) -> Result<(), DistanceError> {
    for (index, p) in points.iter().enumerate() {
        if let Some(&value) = p.iter().find(|x| !x.is_finite()) {
            return Err(DistanceError::NonFinitePoint { index, value });
        }
    }
    Ok(())
}

impl Surface {
    /// Validates `mesh` ([`TriMesh::validate`]) and builds the BVH over its
    /// faces; face indices of query results are indices into `mesh.faces`.
    /// Unreferenced vertices play no part.
    pub fn new(mesh: &TriMesh) -> Result<Self, DistanceError> {
        mesh.validate().map_err(DistanceError::Surface)?;
        let vertices: Vec<Vector> = mesh.positions.iter().map(|&p| vector(p)).collect();
        let degenerate_faces = mesh
            .faces
            .iter()
            .filter(|f| {
                let [a, b, c] = f.map(|i| vertices[i as usize]);
                (b - a).cross(c - a) == Vector::ZERO
            })
            .count();
        // No flags: no pseudo-normals, topology or vertex merging. Merging or
        // deleting triangles would renumber faces, and none of the rest is
        // needed for unsigned distances.
        let bvh = BvhMesh::new(vertices, mesh.faces.clone())
            // Unreachable after validate (its only error is "no triangles"),
            // but mapped rather than unwrapped.
            .map_err(|_| DistanceError::Surface(MeshError::Empty))?;
        Ok(Self { bvh, degenerate_faces })
    }

    /// Number of triangles.
    pub fn num_faces(&self) -> usize {
        self.bvh.indices().len()
    }

    /// Number of zero-area triangles (exactly collinear or coincident corners).
    /// They are kept and measured as the segment they cover.
    pub fn degenerate_faces(&self) -> usize {
        self.degenerate_faces
    }

    /// The nearest point of the surface to `p`, or `None` when `p` has a NaN or
    /// infinite coordinate.
    pub fn closest_point(&self, p: [f64; 3]) -> Option<ClosestPoint> {
        if !p.iter().all(|x| x.is_finite()) {
            return None;
        }
        let q = vector(p);
        let (proj, face) = self.project(q);
        Some(ClosestPoint {
            point: array(proj.point),
            face: face as usize,
            squared_distance: q.distance_squared(proj.point),
        })
    }

    /// The first hit of the ray from `origin` along `dir` (any length) within
    /// `max_dist` of `origin` (in units of `|dir|`): the point, its face and
    /// the ray parameter.
    pub fn cast_ray(&self, origin: [f64; 3], dir: [f64; 3], max_dist: f64) -> Option<([f64; 3], usize, f64)> {
        use parry3d_f64::query::{Ray, RayCast};
        let ray = Ray::new(vector(origin), vector(dir));
        let hit = self.bvh.cast_local_ray_and_get_normal(&ray, max_dist, false)?;
        Some((array(ray.point_at(hit.time_of_impact)), hit.subshape as usize, hit.time_of_impact))
    }

    /// The nearer of the first hits of the line through `origin` along
    /// `dir` and `-dir` (within `max_dist`, in units of `|dir|`) that
    /// `accept(face, point)` takes: the point, its face and its distance
    /// parameter. How a point off the surface finds "its" side of it (the
    /// hit whose face agrees with its normal) without jumping sideways.
    pub fn line_hit(
        &self,
        origin: [f64; 3],
        dir: [f64; 3],
        max_dist: f64,
        accept: impl Fn(usize, [f64; 3]) -> bool,
    ) -> Option<([f64; 3], usize, f64)> {
        let back = [-dir[0], -dir[1], -dir[2]];
        [dir, back]
            .into_iter()
            .filter_map(|d| self.cast_ray(origin, d, max_dist))
            .filter(|&(q, face, _)| accept(face, q))
            .min_by(|a, b| a.2.total_cmp(&b.2))
    }

    /// Squared distance from each point to the surface, in order.
    pub fn squared_distances(&self, points: &[[f64; 3]]) -> Result<Vec<f64>, DistanceError> {
        let mut out = Vec::with_capacity(points.len());
        self.squared_distances_into(points, &mut out)?;
        Ok(out)
    }

    /// Like [`Surface::squared_distances`], but appends to a caller's buffer so
    /// that repeated measurements (every timestep) reuse one allocation. On
    /// error nothing is appended.
    pub fn squared_distances_into(&self, points: &[[f64; 3]], out: &mut Vec<f64>) -> Result<(), DistanceError> {
        // Checked up front so that an error leaves `out` untouched.
        check_finite(points)?;
        out.reserve(points.len());
        out.extend(points.iter().map(|&p| self.squared_distance_unchecked(p)));
        Ok(())
    }

    /// Mean and maximum squared distance from `points` to the surface.
    pub fn p2s(&self, points: &[[f64; 3]]) -> Result<P2s, DistanceError> {
        if points.is_empty() {
            return Err(DistanceError::NoPoints);
        }
        check_finite(points)?;
        // Accumulated on the fly: no buffer of distances is needed.
        let (sum, max) = points.iter().fold((0.0_f64, 0.0_f64), |(sum, max), &p| {
            let d = self.squared_distance_unchecked(p);
            (sum + d, max.max(d))
        });
        Ok(P2s { mean: sum / points.len() as f64, max, count: points.len() })
    }

    fn squared_distance_unchecked(&self, p: [f64; 3]) -> f64 {
        let q = vector(p);
        q.distance_squared(self.project(q).0.point)
    }

    /// Projection of a finite point and the triangle it landed on.
    fn project(&self, q: Vector) -> (PointProjection, u32) {
        // `solid = false`: in 3D a triangle has no interior, the flag only
        // matters to parry in 2D. `f64::MAX`: no distance cap.
        match self.bvh.project_local_point_and_get_location_with_max_dist(q, false, f64::MAX) {
            Some((proj, (face, _))) => (proj, face),
            // parry answers `None` only when no candidate beats the cap, which
            // for a finite point and finite triangles does not happen. Rather
            // than panic on an evaluation run, fall back to a linear scan.
            None => self.project_linear(q),
        }
    }

    fn project_linear(&self, q: Vector) -> (PointProjection, u32) {
        let mut best = (PointProjection::new(false, q), 0, f64::INFINITY);
        for face in 0..self.num_faces() as u32 {
            let (proj, _) = self.bvh.triangle(face).project_local_point_and_get_location(q, false);
            let d = q.distance_squared(proj.point);
            if d < best.2 {
                best = (proj, face, d);
            }
        }
        (best.0, best.1)
    }
}

/// Line segments prepared for closest-point queries (boundary and crease
/// lines of a mesh), through parry's polyline BVH.
#[derive(Clone)]
pub struct Curves {
    bvh: parry3d_f64::shape::Polyline,
}

impl std::fmt::Debug for Curves {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Curves").field("segments", &self.bvh.num_segments()).finish()
    }
}

impl Curves {
    /// Segments `[a, b]` between `positions`; `None` when there are none.
    pub fn new(positions: &[[f64; 3]], segments: &[[u32; 2]]) -> Option<Self> {
        if segments.is_empty() {
            return None;
        }
        let vertices = positions.iter().map(|&p| vector(p)).collect();
        Some(Self { bvh: parry3d_f64::shape::Polyline::new(vertices, Some(segments.to_vec())) })
    }

    /// The nearest point to a finite `p` and the index of its segment.
    pub fn closest_point(&self, p: [f64; 3]) -> ([f64; 3], usize) {
        let (proj, (segment, _)) = self.bvh.project_local_point_and_get_location(vector(p), false);
        (array(proj.point), segment as usize)
    }
}

/// Mean and maximum squared distance from the vertices of `a` (all of them,
/// referenced or not) to the surface of `b`. Both meshes are validated. For the
/// reverse direction swap the arguments, or use [`p2s_symmetric`].
pub fn p2s(a: &TriMesh, b: &TriMesh) -> Result<P2s, DistanceError> {
    a.validate().map_err(DistanceError::Points)?;
    Surface::new(b)?.p2s(&a.positions)
}

/// [`p2s`] in both directions: `a` to `b` and `b` to `a`.
pub fn p2s_symmetric(a: &TriMesh, b: &TriMesh) -> Result<P2sSymmetric, DistanceError> {
    // Both surfaces are built before measuring so that an invalid mesh is
    // reported as the surface error, whichever argument it is.
    let sa = Surface::new(a)?;
    let sb = Surface::new(b)?;
    Ok(P2sSymmetric { a_to_b: sb.p2s(&a.positions)?, b_to_a: sa.p2s(&b.positions)? })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }

    fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
        a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    }

    fn lerp3(a: [f64; 3], ab: [f64; 3], ac: [f64; 3], v: f64, w: f64) -> [f64; 3] {
        [a[0] + v * ab[0] + w * ac[0], a[1] + v * ab[1] + w * ac[1], a[2] + v * ab[2] + w * ac[2]]
    }

    /// Ericson, Real-Time Collision Detection, 5.1.5: closest point on
    /// triangle abc to p, by Voronoi regions. Independent of parry's code.
    fn ericson(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
        let ab = sub(b, a);
        let ac = sub(c, a);
        let ap = sub(p, a);
        let d1 = dot(ab, ap);
        let d2 = dot(ac, ap);
        if d1 <= 0.0 && d2 <= 0.0 {
            return a;
        }
        let bp = sub(p, b);
        let d3 = dot(ab, bp);
        let d4 = dot(ac, bp);
        if d3 >= 0.0 && d4 <= d3 {
            return b;
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            return lerp3(a, ab, ac, d1 / (d1 - d3), 0.0);
        }
        let cp = sub(p, c);
        let d5 = dot(ab, cp);
        let d6 = dot(ac, cp);
        if d6 >= 0.0 && d5 <= d6 {
            return c;
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            return lerp3(a, ab, ac, 0.0, d2 / (d2 - d6));
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
            let bc = sub(c, b);
            return [b[0] + w * bc[0], b[1] + w * bc[1], b[2] + w * bc[2]];
        }
        let denom = 1.0 / (va + vb + vc);
        lerp3(a, ab, ac, vb * denom, vc * denom)
    }

    fn sq(a: [f64; 3], b: [f64; 3]) -> f64 {
        let d = sub(a, b);
        dot(d, d)
    }

    fn brute_face(mesh: &TriMesh, face: usize, p: [f64; 3]) -> f64 {
        let [a, b, c] = mesh.faces[face].map(|i| mesh.positions[i as usize]);
        sq(p, ericson(p, a, b, c))
    }

    fn brute(mesh: &TriMesh, p: [f64; 3]) -> f64 {
        (0..mesh.faces.len()).map(|f| brute_face(mesh, f, p)).fold(f64::INFINITY, f64::min)
    }

    fn close(a: f64, b: f64, rel: f64) -> bool {
        // The small absolute floor only matters for points on the surface.
        (a - b).abs() <= rel * a.abs().max(b.abs()) + 1e-24
    }

    fn unit_triangle() -> TriMesh {
        TriMesh::new(vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![[0, 1, 2]]).unwrap()
    }

    fn tetrahedron() -> TriMesh {
        TriMesh::new(
            vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        )
        .unwrap()
    }

    fn assert_close(got: f64, want: f64) {
        assert!(close(got, want, 1e-12), "got {got}, want {want}");
    }

    #[test]
    fn above_the_interior_is_the_height() {
        let s = Surface::new(&unit_triangle()).unwrap();
        let c = s.closest_point([0.25, 0.25, 2.0]).unwrap();
        assert_eq!(c.face, 0);
        assert_close(c.squared_distance, 4.0);
        for (got, want) in c.point.iter().zip([0.25, 0.25, 0.0]) {
            assert_close(*got, want);
        }
        let below = s.closest_point([0.1, 0.2, -0.5]).unwrap();
        assert_close(below.squared_distance, 0.25);
    }

    #[test]
    fn beyond_an_edge_is_the_distance_to_the_segment() {
        let s = Surface::new(&unit_triangle()).unwrap();
        // Beyond the hypotenuse: nearest is its midpoint (0.5, 0.5, 0).
        let c = s.closest_point([1.0, 1.0, 0.5]).unwrap();
        assert_close(c.squared_distance, 0.75);
        for (got, want) in c.point.iter().zip([0.5, 0.5, 0.0]) {
            assert_close(*got, want);
        }
        // Beyond the leg on the x axis, in the plane.
        assert_close(s.closest_point([0.5, -2.0, 0.0]).unwrap().squared_distance, 4.0);
    }

    #[test]
    fn beyond_a_vertex_is_the_distance_to_the_vertex() {
        let s = Surface::new(&unit_triangle()).unwrap();
        let c = s.closest_point([2.0, -1.0, 1.0]).unwrap();
        assert_eq!(c.point, [1.0, 0.0, 0.0]);
        assert_close(c.squared_distance, 3.0);
        let c = s.closest_point([-1.0, -1.0, 0.0]).unwrap();
        assert_eq!(c.point, [0.0; 3]);
        assert_close(c.squared_distance, 2.0);
    }

    #[test]
    fn on_the_surface_is_zero() {
        let s = Surface::new(&unit_triangle()).unwrap();
        for p in [[0.2, 0.3, 0.0], [0.5, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 1.0, 0.0]] {
            assert_eq!(s.squared_distances(&[p]).unwrap(), vec![0.0], "{p:?}");
        }
    }

    #[test]
    fn inside_a_closed_tetrahedron_is_the_distance_to_the_nearest_face() {
        let s = Surface::new(&tetrahedron()).unwrap();
        // 0.1 from each coordinate face, (1 - 0.3) / sqrt 3 from the slanted one.
        assert_close(s.closest_point([0.1, 0.1, 0.1]).unwrap().squared_distance, 0.01);
        // The centroid: 0.25 from the coordinate faces, 0.25 / sqrt 3 from x + y + z = 1.
        let c = s.closest_point([0.25, 0.25, 0.25]).unwrap();
        assert_eq!(c.face, 3);
        assert_close(c.squared_distance, 0.0625 / 3.0);
        // Off-centre towards x: the face x = 0 is not the nearest, y = 0 and z = 0 tie.
        assert_close(s.closest_point([0.3, 0.1, 0.1]).unwrap().squared_distance, 0.01);
    }

    #[test]
    fn degenerate_triangles_are_measured_as_segments() {
        // Collinear corners in every order (so the longest edge is each of the
        // three edges in turn), and three distinct vertices at one position.
        let positions =
            vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [5.0, 5.0, 5.0], [5.0, 5.0, 5.0], [5.0, 5.0, 5.0]];
        for face in [[0, 1, 2], [1, 2, 0], [2, 0, 1], [0, 2, 1]] {
            let mesh = TriMesh::new(positions.clone(), vec![face, [3, 4, 5]]).unwrap();
            let s = Surface::new(&mesh).unwrap();
            assert_eq!(s.degenerate_faces(), 2);
            let d =
                s.squared_distances(&[[1.5, 1.0, 0.0], [3.0, 0.0, 0.0], [-1.0, 0.0, 1.0], [5.0, 5.0, 6.0]]).unwrap();
            assert_eq!(d, vec![1.0, 1.0, 2.0, 1.0], "{face:?}");
            assert_eq!(s.closest_point([1.5, 1.0, 0.0]).unwrap().point, [1.5, 0.0, 0.0]);
        }
    }

    #[test]
    fn slivers_do_not_produce_nan() {
        // Apex heights from ordinary through underflowing normals to zero.
        for h in [1e-8, 1e-100, 1e-160, 1e-170, 1e-200, 1e-320, 0.0] {
            let mesh = TriMesh::new(vec![[0.0; 3], [2.0, 0.0, 0.0], [1.0, h, 0.0]], vec![[0, 1, 2]]).unwrap();
            let s = Surface::new(&mesh).unwrap();
            let pts = [[1.0, -1.0, 0.0], [1.0, 0.0, 1.0], [0.5, 2.0, 0.0], [3.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
            let d = s.squared_distances(&pts).unwrap();
            // Within the sliver's height of the base segment's answer.
            for (got, want) in d.iter().zip([1.0, 1.0, 4.0, 1.0, 0.0]) {
                assert!(got.is_finite() && (got.sqrt() - f64::sqrt(want)).abs() <= 2.0 * h + 1e-15, "h {h}: {d:?}");
            }
        }
    }

    #[test]
    fn invalid_input_is_named() {
        assert_eq!(Surface::new(&TriMesh::default()).unwrap_err(), DistanceError::Surface(MeshError::Empty));
        let s = Surface::new(&unit_triangle()).unwrap();
        let mut out = vec![7.0];
        let err = s.squared_distances_into(&[[0.0; 3], [0.0, f64::NAN, 0.0]], &mut out).unwrap_err();
        assert!(matches!(err, DistanceError::NonFinitePoint { index: 1, .. }), "{err}");
        assert_eq!(out, vec![7.0]);
        assert_eq!(s.closest_point([f64::INFINITY, 0.0, 0.0]), None);
        assert_eq!(s.p2s(&[]), Err(DistanceError::NoPoints));
        assert_eq!(p2s(&TriMesh::default(), &unit_triangle()), Err(DistanceError::Points(MeshError::Empty)));
        assert_eq!(p2s(&unit_triangle(), &TriMesh::default()), Err(DistanceError::Surface(MeshError::Empty)));
        assert_eq!(err.to_string(), "query point 1 has a non-finite coordinate NaN");
    }

    #[test]
    fn p2s_of_a_mesh_to_itself_is_zero() {
        for mesh in [tetrahedron(), crate::mesh::shapes::icosahedron()] {
            assert_eq!(p2s(&mesh, &mesh).unwrap(), P2s { mean: 0.0, max: 0.0, count: mesh.num_vertices() });
        }
    }

    #[test]
    fn p2s_summarises_the_squared_distances() {
        let tri = unit_triangle();
        // The tetrahedron's vertices against the triangle: 0, 0, 0 and 1.
        let r = p2s_symmetric(&tetrahedron(), &tri).unwrap();
        assert_eq!(r.a_to_b, P2s { mean: 0.25, max: 1.0, count: 4 });
        // The triangle lies in the tetrahedron's face z = 0.
        assert_eq!(r.b_to_a, P2s { mean: 0.0, max: 0.0, count: 3 });
        let json = serde_json::to_string(&r.a_to_b).unwrap();
        assert_eq!(json, r#"{"mean":0.25,"max":1.0,"count":4}"#);
    }

    fn coord(r: f64) -> impl Strategy<Value = [f64; 3]> {
        [-r..r, -r..r, -r..r]
    }

    fn small_mesh() -> impl Strategy<Value = TriMesh> {
        (3usize..12)
            .prop_flat_map(|n| {
                let face = proptest::sample::subsequence((0..n as u32).collect::<Vec<_>>(), 3)
                    .prop_map(|v| [v[0], v[1], v[2]]);
                (proptest::collection::vec(coord(1.0), n), proptest::collection::vec(face, 1..20))
            })
            .prop_map(|(positions, faces)| TriMesh { positions, faces })
    }

    proptest! {
        #[test]
        fn bvh_matches_brute_force(mesh in small_mesh(), points in proptest::collection::vec(coord(2.0), 1..20)) {
            let s = Surface::new(&mesh).unwrap();
            let d = s.squared_distances(&points).unwrap();
            for (p, &got) in points.iter().zip(&d) {
                let want = brute(&mesh, *p);
                prop_assert!(close(got, want, 1e-9), "{p:?}: bvh {got}, brute force {want}");
                let c = s.closest_point(*p).unwrap();
                prop_assert_eq!(c.squared_distance, got);
                prop_assert!(close(sq(*p, c.point), got, 1e-12));
                // The reported face is one that attains the minimum.
                prop_assert!(close(brute_face(&mesh, c.face, *p), want, 1e-9));
            }
        }
    }
}
