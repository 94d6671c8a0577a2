//! How well a semi-regular mesh reproduces its input: distances both ways,
//! face angles and slivers, and folds (faces that point against the input
//! surface) by two tests, grouped into the sites where they are.

use rayon::prelude::*;

use super::target::Target;
use super::RemeshError;
use crate::mesh::geometry::{add, angles_deg, area_vector, dot, interpolated_normal, scale, vertex_normals, Vec3};
use crate::mesh::{P2s, Surface, TriMesh};

/// How well the semi-regular mesh reproduces the input, measured as
/// `cosma p2s` does (squared distances to the other mesh's surface).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FitQuality {
    /// Semi-regular vertices to the input surface (they are placed on it, so
    /// this is rounding only).
    pub forward: P2s,
    /// Semi-regular face centres to the input surface: how far the flat
    /// semi-regular faces stand off the surface between their vertices.
    pub face_centres: P2s,
    /// Input vertices to the semi-regular surface: every vertex a face of
    /// the caller's input uses, before any repair, so that material repair
    /// removed (a flap, a handle) counts against the fit.
    pub reverse: P2s,
    /// Largest of the distances above (not squared): the vertex-sampled
    /// Hausdorff distance.
    pub hausdorff: f64,
    /// Smallest and largest interior angle of the semi-regular faces, degrees.
    pub angles_deg: [f64; 2],
    /// Smallest and largest interior angle of the base faces, degrees.
    pub base_angles_deg: [f64; 2],
    /// Semi-regular faces with an angle under [`SLIVER_DEG`]: the worst
    /// angle alone does not say whether one face or a thousand are slivers.
    pub sliver_faces: usize,
    /// Semi-regular faces whose normal points against the input surface's
    /// where the face's centre projects (see [`flipped_faces`]).
    pub flipped_faces: usize,
    /// Semi-regular faces whose normal points against the input surface's
    /// at their corners (see [`flipped_at_corners`]).
    pub flipped_at_corners: usize,
    /// Where they are: the folded faces in groups that share vertices,
    /// largest first, so that a user sees which part of the input folds
    /// (a thin ear, a hoof's rim) and which patches it spoils.
    pub fold_sites: Vec<FoldSite>,
}

/// One group of folded semi-regular faces that share vertices.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FoldSite {
    /// Number of folded faces in the group.
    pub faces: usize,
    /// Mean of their centres, in the input's coordinates.
    pub centre: Vec3,
    /// The patches (base faces) they lie in, ascending.
    pub patches: Vec<u32>,
}

impl FoldSite {
    /// The site in words for a warning: "12 faces around (x, y, z) in
    /// patches 3, 7".
    pub fn describe(&self) -> String {
        let [x, y, z] = self.centre;
        let ids: Vec<String> = self.patches.iter().map(u32::to_string).collect();
        let face = if self.faces == 1 { "face" } else { "faces" };
        let patch = if self.patches.len() == 1 { "patch" } else { "patches" };
        format!("{} {face} around ({x:.3}, {y:.3}, {z:.3}) in {patch} {}", self.faces, ids.join(", "))
    }
}

/// Per face: whether it is flipped (see [`folds`]).
pub(super) fn flipped_mask(
    surface: &Surface,
    input: &TriMesh,
    input_normals: &[Vec3],
    pos: &[Vec3],
    faces: &[[u32; 3]],
) -> Vec<bool> {
    faces.par_iter().map(|t| folds(surface, input, input_normals, t.map(|v| pos[v as usize]))).collect()
}

/// Faces of `mesh` that face against the surface of `input` (folds),
/// measured as [`remesh`](super::remesh()) reports them; for comparing another remesher's
/// output (a published template) with cosma's.
pub fn flipped_faces(input: &TriMesh, mesh: &TriMesh) -> Result<usize, RemeshError> {
    let surface = Surface::new(input)?;
    Ok(flipped(&surface, input, &vertex_normals(&input.positions, &input.faces), mesh))
}

/// A face is flipped when its normal points against the input's smooth
/// (vertex-interpolated) normal where its centre projects: face normals of
/// a scan are too noisy at the scale of one small face.
///
/// The centre of a flat face lies off a curved surface, and where the
/// surface is a sheet thinner than that offset (an elephant's ear, 0.003
/// thick under faces 0.02 wide) the centre's nearest point can be on the
/// sheet's far side: a face lying on the near side, facing its way, counts
/// as flipped. [`flipped_at_corners`] has no such blind spot for a mesh
/// whose vertices lie on the surface; both are reported.
pub(super) fn folds(surface: &Surface, input: &TriMesh, input_normals: &[Vec3], [p, q, r]: [Vec3; 3]) -> bool {
    let c = scale(add(add(p, q), r), 1.0 / 3.0);
    surface.closest_point(c).is_some_and(|cp| {
        let n = interpolated_normal(&input.positions, &input.faces, input_normals, cp.face, cp.point);
        dot(area_vector(p, q, r), n) < 0.0
    })
}

/// How many faces of `mesh` point against the input's smooth normals at
/// their corners (the sum of the normals where the corners' closest points
/// are). For a mesh whose vertices lie on the input, as cosma's do, this
/// judges each face by the sheet its corners are on; [`flipped_faces`]
/// tests by face centres.
pub fn flipped_at_corners(input: &TriMesh, mesh: &TriMesh) -> Result<usize, RemeshError> {
    let surface = Surface::new(input)?;
    let normals = vertex_normals(&input.positions, &input.faces);
    Ok(corner_mask(&surface, input, &normals, &mesh.positions, &mesh.faces).into_iter().filter(|&m| m).count())
}

/// Per face: whether it points against the input's normals at its corners.
pub(super) fn corner_mask(
    surface: &Surface,
    input: &TriMesh,
    input_normals: &[Vec3],
    pos: &[Vec3],
    faces: &[[u32; 3]],
) -> Vec<bool> {
    let at: Vec<Vec3> = pos.par_iter().map(|&p| normal_at(surface, input, input_normals, p)).collect();
    faces.iter().map(|t| folds_at_corners(t.map(|v| pos[v as usize]), t.map(|v| at[v as usize]))).collect()
}

/// The input's unit smooth normal at the closest point to `p` (zero when
/// `p` is not finite).
pub(super) fn normal_at(surface: &Surface, input: &TriMesh, input_normals: &[Vec3], p: Vec3) -> Vec3 {
    surface.closest_point(p).map_or([0.0; 3], |c| {
        crate::mesh::geometry::normalize(interpolated_normal(
            &input.positions,
            &input.faces,
            input_normals,
            c.face,
            c.point,
        ))
    })
}

/// Whether the triangle `corners` points against the sum of the input
/// normals `normals` at them.
pub(super) fn folds_at_corners([p, q, r]: [Vec3; 3], [a, b, c]: [Vec3; 3]) -> bool {
    dot(area_vector(p, q, r), add(add(a, b), c)) < 0.0
}

/// How many faces of `sr` are flipped (see [`folds`]).
pub(super) fn flipped(surface: &Surface, input: &TriMesh, input_normals: &[Vec3], sr: &TriMesh) -> usize {
    flipped_mask(surface, input, input_normals, &sr.positions, &sr.faces).into_iter().filter(|&m| m).count()
}

/// Smallest angle, in degrees, of a face that [`sliver_faces`] does not
/// count.
pub const SLIVER_DEG: f64 = 5.0;

/// How many faces of `mesh` have an interior angle under [`SLIVER_DEG`]
/// (a zero-area face counts).
pub fn sliver_faces(mesh: &TriMesh) -> usize {
    mesh.faces
        .iter()
        .filter(|t| {
            let a = smallest_angle(t.map(|v| mesh.positions[v as usize]));
            a < SLIVER_DEG || a.is_nan()
        })
        .count()
}

/// The smallest interior angle of a triangle, in degrees.
pub(super) fn smallest_angle([a, b, c]: [Vec3; 3]) -> f64 {
    let x = angles_deg(a, b, c);
    x[0].min(x[1]).min(x[2])
}

fn angle_range(mesh: &TriMesh) -> [f64; 2] {
    mesh.faces.iter().fold([180.0f64, 0.0f64], |[lo, hi], t| {
        let a = angles_deg(mesh.positions[t[0] as usize], mesh.positions[t[1] as usize], mesh.positions[t[2] as usize]);
        [lo.min(a[0]).min(a[1]).min(a[2]), hi.max(a[0]).max(a[1]).max(a[2])]
    })
}

/// Fit quality of `sr` against the repaired `input` (and, for the reverse
/// direction, the caller's `original`). Distances to the input are taken
/// to `surface`: the repaired input's own where the mesh the fit ran on
/// (`input`, `target`) has regions triangulated anew, whose faces are
/// chords of it.
pub(super) fn measure(
    input: &TriMesh,
    original: &TriMesh,
    target: &Target,
    surface: Option<&Surface>,
    sr: &TriMesh,
    base: &TriMesh,
) -> Result<FitQuality, RemeshError> {
    let surface = surface.unwrap_or(&target.surface);
    let forward = surface.p2s(&sr.positions)?;
    let centres: Vec<Vec3> = sr
        .faces
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| sr.positions[v as usize]);
            scale(add(add(a, b), c), 1.0 / 3.0)
        })
        .collect();
    let face_centres = surface.p2s(&centres)?;
    let mut used = vec![false; original.positions.len()];
    original.faces.iter().flatten().for_each(|&v| used[v as usize] = true);
    let points: Vec<Vec3> = original.positions.iter().zip(&used).filter(|(_, &u)| u).map(|(&p, _)| p).collect();
    let reverse = Surface::new(sr)?.p2s(&points)?;
    let mask = flipped_mask(&target.surface, input, &target.vertex_normals, &sr.positions, &sr.faces);
    let flipped_faces = mask.iter().filter(|&&m| m).count();
    let flipped_at_corners = corner_mask(&target.surface, input, &target.vertex_normals, &sr.positions, &sr.faces)
        .into_iter()
        .filter(|&m| m)
        .count();
    let fold_sites = fold_sites(&sr.positions, &sr.faces, &mask, base.faces.len());
    Ok(FitQuality {
        forward,
        face_centres,
        reverse,
        hausdorff: forward.max.max(reverse.max).max(face_centres.max).sqrt(),
        angles_deg: angle_range(sr),
        base_angles_deg: angle_range(base),
        sliver_faces: sliver_faces(sr),
        flipped_faces,
        flipped_at_corners,
        fold_sites,
    })
}

/// The faces of `mask` grouped by shared vertices, largest group first (ties
/// by lowest face id). `faces` are in
/// [`refine`](crate::mesh::refine::refine)'s order over `base_faces`
/// base faces, which gives each face's patch.
fn fold_sites(positions: &[Vec3], faces: &[[u32; 3]], mask: &[bool], base_faces: usize) -> Vec<FoldSite> {
    let folded: Vec<usize> = (0..faces.len()).filter(|&f| mask[f]).collect();
    // Folded faces joined through the first folded face seen at each vertex.
    let mut uf = crate::mesh::repair::UnionFind::new(folded.len());
    let mut first_at: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    for (i, &f) in folded.iter().enumerate() {
        for v in faces[f] {
            let j = *first_at.entry(v).or_insert(i as u32);
            uf.union(i as u32, j);
        }
    }
    let mut groups: std::collections::BTreeMap<u32, Vec<usize>> = std::collections::BTreeMap::new();
    for (i, &f) in folded.iter().enumerate() {
        groups.entry(uf.find(i as u32)).or_default().push(f);
    }
    // Groups come in order of their lowest face (the union-find's root is
    // the smallest id), and the stable sort keeps that order among ties.
    let mut sites: Vec<FoldSite> = groups
        .into_values()
        .map(|group| {
            let sum = group.iter().fold([0.0; 3], |s, &f| {
                let [a, b, c] = faces[f].map(|v| positions[v as usize]);
                add(s, scale(add(add(a, b), c), 1.0 / 3.0))
            });
            let mut patches: Vec<u32> =
                group.iter().map(|&f| crate::mesh::refine::patch_of_refined(f, base_faces)).collect();
            patches.sort_unstable();
            patches.dedup();
            FoldSite { faces: group.len(), centre: scale(sum, 1.0 / group.len() as f64), patches }
        })
        .collect();
    sites.sort_by_key(|s| std::cmp::Reverse(s.faces));
    sites
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fold_sites_group_folded_faces_by_shared_vertices() {
        // A strip: face i is (i, i+1, i+2), vertex i at (i, i mod 2, 0); 3
        // base faces, so face f lies in patch f mod 3. Faces 0 and 1 share
        // an edge; 4 and 7 touch nothing folded.
        let positions: Vec<Vec3> = (0..10).map(|i| [i as f64, (i % 2) as f64, 0.0]).collect();
        let faces: Vec<[u32; 3]> = (0..8).map(|i| [i, i + 1, i + 2]).collect();
        let mut mask = vec![false; 8];
        [0, 1, 4, 7].iter().for_each(|&f| mask[f] = true);
        let sites = fold_sites(&positions, &faces, &mask, 3);
        let got: Vec<(usize, Vec<u32>)> = sites.iter().map(|s| (s.faces, s.patches.clone())).collect();
        assert_eq!(got, vec![(2, vec![0, 1]), (1, vec![1]), (1, vec![1])]);
        // Face centres (1, 1/3, 0) and (2, 2/3, 0); then (5, 1/3, 0), (8, 2/3, 0).
        assert_eq!(sites[0].describe(), "2 faces around (1.500, 0.500, 0.000) in patches 0, 1");
        assert_eq!(sites[1].describe(), "1 face around (5.000, 0.333, 0.000) in patch 1");
        assert_eq!(sites[2].centre[0], 8.0);
        assert!(fold_sites(&positions, &faces, &[false; 8], 3).is_empty());
    }

    #[test]
    fn slivers_are_faces_with_an_angle_under_five_degrees() {
        // Apex angles: 90 degrees, atan(0.1 / 1) = 5.71 (kept), atan(0.08)
        // = 4.57 (a sliver), and a zero-area face.
        let mesh = TriMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [1.0, 0.1, 0.0],
                [1.0, 0.08, 0.0],
                [2.0, 0.0, 0.0],
            ],
            faces: vec![[0, 1, 2], [0, 1, 3], [0, 1, 4], [0, 1, 5]],
        };
        assert_eq!(sliver_faces(&mesh), 2);
    }
}
