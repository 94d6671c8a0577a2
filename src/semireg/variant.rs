//! Variants: a run whose mesh of a component has other connectivity than
//! the mesh the component was remeshed from (the part was meshed again),
//! mapped onto the component's stored template by closest-point projection
//! of its rest shape, if the two shapes agree.
//!
//! [`project`] builds a [`TransferMap`] from the new mesh M to the
//! template's vertices: every template vertex becomes the point of M's
//! surface nearest to it (a face of M and barycentric weights on it), found
//! through [`Surface`]'s BVH. Every timestep of M then maps onto the
//! template by the same O(vertices) gather as the reference's own map, and
//! the network sees the same patch structure. Barycentric weights sum to 1,
//! so a motion of M that is affine on each face carries the template along
//! with the same motion: an affine motion of a planar piece is reproduced
//! exactly.
//!
//! # Agreement
//!
//! Measured on vertices, both ways, as distances to the other surface:
//! template vertices to M (large where M lacks surface the template has: a
//! hole, a shorter part) and M's vertices to the template (large where M
//! has surface the template lacks: a longer part). Only M's vertices used
//! by a face are measured: a solver file may carry nodes of other elements.
//! [`Agreement::judge`] accepts when the larger of the two maxima is at most
//! `tolerance` times the template's bounding-box diagonal.
//!
//! The maximum, not a high quantile: the map is used vertex by vertex, so
//! one template vertex projected far away is one wrong vertex in every
//! timestep of every run of that mesh, and a 99th percentile would let a
//! missing piece smaller than 1 % of the part pass unseen. Solver meshes
//! have no outlier vertices to be robust against (they are not scans), and
//! the template lies on the surface of the reference it was fitted to, so
//! for a part meshed again the maximum is the meshes' own difference (for
//! a flat-sided part, rounding). The means are kept for the logs.
//!
//! Closest points are unambiguous while two sheets of the part (the walls
//! of a thin tube) are farther apart than twice the tolerance; the default
//! tolerance (1 % of the diagonal) is well below that for the parts cosma
//! is meant for.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::transfer::{Anchor, TransferError, TransferMap};
use crate::mesh::geometry::{barycentric, norm, sub};
use crate::mesh::{DistanceError, Surface, TriMesh};

/// Why a mesh cannot be mapped onto the template.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum VariantError {
    /// The template is not a valid surface.
    #[error("template: {0}")]
    Template(DistanceError),
    /// The new mesh is not a valid surface.
    #[error("mesh: {0}")]
    Mesh(DistanceError),
    /// All template vertices coincide: no diagonal to measure against.
    #[error("the template's bounding box has no extent")]
    FlatTemplate,
    /// The map could not be built (unreachable for valid meshes).
    #[error(transparent)]
    Transfer(#[from] TransferError),
    /// The shapes differ by more than the tolerance.
    #[error(
        "its rest shape is {} from the template (tolerance {}: {} % of the template's bounding-box diagonal {}; {} % measured, farthest: {direction})",
        sig(*distance), sig(tolerance * diagonal), sig(tolerance * 100.0), sig(*diagonal), sig(distance / diagonal * 100.0)
    )]
    Disagree { distance: f64, diagonal: f64, tolerance: f64, direction: Direction },
}

/// Which way a distance was measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Direction {
    /// A template vertex from the new mesh's surface.
    TemplateToMesh,
    /// A vertex of the new mesh from the template's surface.
    MeshToTemplate,
}

impl std::fmt::Display for Direction {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Direction::TemplateToMesh => "a template vertex off the mesh's surface",
            Direction::MeshToTemplate => "a mesh vertex off the template's surface",
        })
    }
}

/// Distances from a set of points to a surface (not squared).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Distances {
    /// The largest distance, in the meshes' length unit.
    pub max: f64,
    /// The mean distance, in the meshes' length unit.
    pub mean: f64,
    /// Points measured (vertices that a face uses).
    pub count: usize,
}

impl Distances {
    fn of(d: &[f64]) -> Self {
        let max = d.iter().copied().fold(0.0, f64::max);
        let mean = if d.is_empty() { 0.0 } else { d.iter().sum::<f64>() / d.len() as f64 };
        Self { max, mean, count: d.len() }
    }
}

/// How well a mesh's rest shape agrees with the template (original frame,
/// the units of the meshes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Agreement {
    /// The template's bounding-box diagonal.
    pub diagonal: f64,
    /// Template vertices to the mesh's surface.
    pub template_to_mesh: Distances,
    /// The mesh's vertices (those used by a face) to the template's surface.
    pub mesh_to_template: Distances,
}

impl Agreement {
    /// The larger of the two maxima, and which way it was measured (a NaN
    /// counts as the larger, so that it is never accepted).
    pub fn farthest(&self) -> (f64, Direction) {
        let (t, m) = (self.template_to_mesh.max, self.mesh_to_template.max);
        if m > t || m.is_nan() {
            (m, Direction::MeshToTemplate)
        } else {
            (t, Direction::TemplateToMesh)
        }
    }

    /// [`Agreement::farthest`] as a fraction of the diagonal.
    pub fn relative(&self) -> f64 {
        self.farthest().0 / self.diagonal
    }

    /// Accepts when the farthest distance is at most `tolerance` (a
    /// fraction of the diagonal) times the diagonal; the error names the
    /// distance, the tolerance and the direction.
    pub fn judge(&self, tolerance: f64) -> Result<(), VariantError> {
        let (distance, direction) = self.farthest();
        // Not `distance > tolerance * diagonal`: a NaN must not pass.
        if distance <= tolerance * self.diagonal {
            Ok(())
        } else {
            Err(VariantError::Disagree { distance, diagonal: self.diagonal, tolerance, direction })
        }
    }
}

/// A mesh mapped onto the template: the map (input: the new mesh; output:
/// the template's vertices and faces) and how well the shapes agree.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// New mesh → template positions.
    pub map: TransferMap,
    /// The measured agreement of the rest shapes.
    pub agreement: Agreement,
}

/// Maps `mesh` (a rest shape) onto `template` by closest-point projection
/// of every template vertex and measures the agreement, without judging
/// it (see [`map_variant`]). Both meshes are validated.
pub fn project(template: &TriMesh, mesh: &TriMesh) -> Result<Variant, VariantError> {
    let on_template = Surface::new(template).map_err(VariantError::Template)?;
    let on_mesh = Surface::new(mesh).map_err(VariantError::Mesh)?;
    let (lo, hi) = template.bounding_box().ok_or(VariantError::FlatTemplate)?;
    let diagonal = norm(sub(hi, lo));
    if diagonal.is_nan() || diagonal <= 0.0 {
        return Err(VariantError::FlatTemplate);
    }
    // Validated: every position is finite, so every query has an answer.
    let (anchors, to_mesh): (Vec<Anchor>, Vec<f64>) = template
        .positions
        .par_iter()
        .map(|&p| {
            let c = on_mesh.closest_point(p).expect("validated positions are finite");
            let corners = mesh.faces[c.face];
            let [a, b, d] = corners.map(|v| mesh.positions[v as usize]);
            let anchor = Anchor { face: c.face as u32, corners, weights: barycentric(c.point, a, b, d) };
            (anchor, c.squared_distance.sqrt())
        })
        .unzip();
    let mut used = vec![false; mesh.positions.len()];
    mesh.faces.iter().flatten().for_each(|&v| used[v as usize] = true);
    let to_template: Vec<f64> = mesh
        .positions
        .par_iter()
        .zip(used.par_iter())
        .filter(|(_, &u)| u)
        .map(|(&p, _)| on_template.closest_point(p).expect("validated positions are finite").squared_distance.sqrt())
        .collect();
    let map = TransferMap::new(mesh, anchors, template.faces.clone())?;
    let agreement = Agreement {
        diagonal,
        template_to_mesh: Distances::of(&to_mesh),
        mesh_to_template: Distances::of(&to_template),
    };
    Ok(Variant { map, agreement })
}

/// [`project`], then [`Agreement::judge`] with `tolerance` (a fraction of
/// the template's bounding-box diagonal): the map if the shapes agree.
pub fn map_variant(template: &TriMesh, mesh: &TriMesh, tolerance: f64) -> Result<Variant, VariantError> {
    let v = project(template, mesh)?;
    v.agreement.judge(tolerance)?;
    Ok(v)
}

/// Three significant digits, without an exponent: distances read as the
/// numbers a person compares (0.0600 vs 0.00608).
fn sig(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let decimals = (2 - x.abs().log10().floor() as i64).clamp(0, 17) as usize;
    format!("{x:.decimals$}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::MeshError;

    /// `n x n` squares of side `h` in the plane z = 0 from the origin,
    /// each cut along its `/` diagonal, or `\` with `backslash`; cells for
    /// which `skip(i, j)` holds are left out (a hole). Vertices row by row.
    fn plate(n: u32, h: f64, backslash: bool, skip: impl Fn(u32, u32) -> bool) -> TriMesh {
        let id = |i: u32, j: u32| j * (n + 1) + i;
        let positions = (0..=n).flat_map(|j| (0..=n).map(move |i| [i as f64 * h, j as f64 * h, 0.0])).collect();
        let mut faces = Vec::new();
        for j in 0..n {
            for i in 0..n {
                if skip(i, j) {
                    continue;
                }
                let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                if backslash {
                    faces.extend([[a, b, d], [b, c, d]]);
                } else {
                    faces.extend([[a, b, c], [a, c, d]]);
                }
            }
        }
        TriMesh { positions, faces }
    }

    fn assert_close(got: f64, want: f64) {
        assert!((got - want).abs() <= 1e-12 * want.abs().max(1.0), "got {got}, want {want}");
    }

    fn assert_points(got: &[[f64; 3]], want: &[[f64; 3]]) {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            (0..3).for_each(|k| assert_close(g[k], w[k]));
        }
    }

    fn affine(p: [f64; 3]) -> [f64; 3] {
        [1.0 + p[0] + 0.2 * p[1], 2.0 + 1.5 * p[1] - 0.3 * p[2], 3.0 + 0.3 * p[0] - 0.1 * p[1] + p[2]]
    }

    #[test]
    fn a_plate_triangulated_another_way_maps_exactly_also_when_moved_affinely() {
        // Template: 2 x 2 unit squares cut `/` (9 vertices). The new mesh:
        // the same square, 4 x 4 squares of side 0.5 cut `\` (25 vertices):
        // every template vertex lies on it, so all distances are 0.
        let template = plate(2, 1.0, false, |_, _| false);
        let mesh = plate(4, 0.5, true, |_, _| false);
        let v = map_variant(&template, &mesh, 0.01).unwrap();
        assert_close(v.agreement.diagonal, 8f64.sqrt());
        assert_eq!((v.agreement.template_to_mesh.count, v.agreement.mesh_to_template.count), (9, 25));
        assert_close(v.agreement.relative(), 0.0);
        assert_eq!(v.map.len(), 9);
        assert_eq!(v.map.faces(), template.faces.as_slice());
        let mut out = Vec::new();
        v.map.apply_positions(&mesh.positions, &mut out).unwrap();
        assert_points(&out, &template.positions);
        // An affine motion of the new mesh moves the template the same way.
        let moved: Vec<[f64; 3]> = mesh.positions.iter().map(|&p| affine(p)).collect();
        v.map.apply_positions(&moved, &mut out).unwrap();
        assert_points(&out, &template.positions.iter().map(|&p| affine(p)).collect::<Vec<_>>());
        // Its own connectivity, not the template's, is what the map checks.
        assert!(v.map.check(&mesh).is_ok() && v.map.check(&template).is_err());
    }

    #[test]
    fn a_plate_shifted_beyond_the_tolerance_is_refused_with_the_distances() {
        // 2 x 2 square: diagonal 2√2 = 2.828, 1 % of it 0.0283.
        let template = plate(2, 1.0, false, |_, _| false);
        let shifted = |dz: f64| {
            let mut m = plate(4, 0.5, true, |_, _| false);
            m.positions.iter_mut().for_each(|p| p[2] += dz);
            m
        };
        // 0.05 off: 1.77 % of the diagonal.
        let err = map_variant(&template, &shifted(0.05), 0.01).unwrap_err();
        let VariantError::Disagree { distance, diagonal, tolerance, .. } = err else { panic!("{err}") };
        assert_close(distance, 0.05);
        assert_close(diagonal, 8f64.sqrt());
        assert_eq!(tolerance, 0.01);
        assert_eq!(
            err.to_string(),
            "its rest shape is 0.0500 from the template (tolerance 0.0283: 1.00 % of the template's bounding-box \
             diagonal 2.83; 1.77 % measured, farthest: a template vertex off the mesh's surface)"
        );
        // 0.02 off (0.71 %) passes, and the rest shape maps to the template
        // raised by 0.02: each vertex's nearest point is straight above it.
        let v = map_variant(&template, &shifted(0.02), 0.01).unwrap();
        assert_close(v.agreement.template_to_mesh.mean, 0.02);
        assert_close(v.agreement.mesh_to_template.max, 0.02);
        let mut out = Vec::new();
        v.map.apply_positions(&shifted(0.02).positions, &mut out).unwrap();
        assert_points(&out, &template.positions.iter().map(|p| [p[0], p[1], 0.02]).collect::<Vec<_>>());
    }

    #[test]
    fn a_hole_where_the_template_has_surface_is_refused() {
        // Template: 4 x 4 unit squares (25 vertices). The mesh: the same
        // squares but the four around the centre, so the centre vertex
        // (2, 2) is 1 from the hole's rim; every other template vertex
        // lies on the mesh. The mesh's centre vertex is used by no face and
        // not measured, nor is a stray node far away.
        let template = plate(4, 1.0, false, |_, _| false);
        let mut mesh = plate(4, 1.0, true, |i, j| (1..3).contains(&i) && (1..3).contains(&j));
        mesh.positions.push([100.0, 0.0, 0.0]);
        let v = project(&template, &mesh).unwrap();
        let a = v.agreement;
        assert_close(a.template_to_mesh.max, 1.0);
        assert_close(a.template_to_mesh.mean, 1.0 / 25.0);
        assert_eq!((a.template_to_mesh.count, a.mesh_to_template.count), (25, 24));
        assert_close(a.mesh_to_template.max, 0.0);
        assert_eq!(a.farthest().1, Direction::TemplateToMesh);
        // 1 / (4√2) = 17.7 % of the diagonal.
        assert_close(a.relative(), 1.0 / 32f64.sqrt());
        let err = a.judge(0.01).unwrap_err().to_string();
        assert!(
            err.contains("is 1.00 from the template (tolerance 0.0566") && err.contains("17.7 % measured"),
            "{err}"
        );
        // A tolerance above 17.7 % would take it.
        assert!(a.judge(0.18).is_ok());
    }

    #[test]
    fn a_longer_part_is_refused_by_the_mesh_to_template_distances() {
        // The template lies inside a 3 x 2 plate (distance 0 that way), but
        // the plate's vertices at x = 3 are 1 from the template's edge x = 2.
        let template = plate(2, 1.0, false, |_, _| false);
        let mut longer = plate(2, 1.0, true, |_, _| false);
        longer.positions.iter_mut().for_each(|p| p[0] *= 1.5);
        let a = project(&template, &longer).unwrap().agreement;
        assert_close(a.template_to_mesh.max, 0.0);
        assert_close(a.mesh_to_template.max, 1.0);
        // Vertices at x = 0, 1.5 and 3: 0, 0 and 1, three of each.
        assert_close(a.mesh_to_template.mean, 1.0 / 3.0);
        let err = a.judge(0.01).unwrap_err();
        assert!(matches!(err, VariantError::Disagree { direction: Direction::MeshToTemplate, .. }), "{err}");
    }

    #[test]
    fn invalid_meshes_are_named() {
        let template = plate(1, 1.0, false, |_, _| false);
        let err = project(&template, &TriMesh::default()).unwrap_err();
        assert_eq!(err, VariantError::Mesh(DistanceError::Surface(MeshError::Empty)));
        assert_eq!(err.to_string(), "mesh: surface mesh: mesh has no faces");
        let point = TriMesh { positions: vec![[1.0; 3]; 3], faces: vec![[0, 1, 2]] };
        assert_eq!(project(&point, &template).unwrap_err(), VariantError::FlatTemplate);
        // A NaN distance is never accepted, whichever way it was measured.
        let a = project(&template, &template).unwrap().agreement;
        let mut t = a;
        t.template_to_mesh.max = f64::NAN;
        let mut m = a;
        m.mesh_to_template.max = f64::NAN;
        assert!(a.judge(1.0).is_ok() && t.judge(1.0).is_err() && m.judge(1.0).is_err());
    }

    #[test]
    fn three_significant_digits() {
        assert_eq!(sig(0.06), "0.0600");
        assert_eq!(sig(0.006083), "0.00608");
        assert_eq!(sig(2.828427), "2.83");
        assert_eq!(sig(1234.4), "1234");
        assert_eq!(sig(0.0), "0");
    }
}
