//! Remeshing an irregular surface into a semi-regular mesh, once per
//! component, with the map that carries every later timestep over.
//!
//! 1. [`repair`] the input (welds, duplicate and degenerate faces,
//!    non-manifold edges, orientation), reported. Pieces too small to be a
//!    patch and handles smaller than a quarter of a base edge are cut out
//!    there too. A degenerate input is refused here, before any work:
//!    one whose faces cover less than [`MIN_AREA_RATIO`] times its bounding
//!    box diagonal squared (collinear or coincident corners:
//!    [`RemeshError::NoArea`]), and one with fewer faces than half the
//!    patches asked for ([`RemeshError::TooFewFaces`]: its base mesh could
//!    have no more faces than it has, so a three-triangle step would become
//!    a template of three patches). Regions where slivers lie are then
//!    triangulated anew over their planes (`retriangulate.rs`), and edges still longer
//!    than half a base edge split (`split.rs`), so that slivers neither
//!    slow every closest-point query near them nor leave the simplification
//!    nothing to work with.
//! 2. [`simplify`] it to the base mesh: quadric-error half-edge collapses,
//!    so base vertices are input vertices and lie on the surface;
//!    boundaries and creases are kept as base edges.
//! 3. Subdivide and fit, one level at a time (`levels.rs`): the new
//!    midpoints are projected onto the input, relaxed, from level 2 on
//!    fitted globally (`semireg::fit`), and every level ends by untangling
//!    the faces still folded (`untangle.rs`), because a fold left at one
//!    level becomes four at the next.
//! 4. Every semi-regular vertex is finally placed exactly on the input
//!    surface and recorded as (input face, barycentric weights): the
//!    [`TransferMap`].
//! 5. The result is measured against the input ([`FitQuality`]: distances
//!    both ways, angles, slivers, folds and where they are).
//!
//! Every projection (the fit, the untangle and the final placement) looks
//! only at the part of the input its patch stands for and the parts around
//! it (`semireg::regions`, `target.rs`): the patch meant for the outside of
//! an elephant's ear otherwise lands on the head behind the ear, and the
//! ear's outside is left to the back of the patch on its inside.
//!
//! The semi-regular mesh has [`subdivide`](super::subdivide)'s numbering, so
//! `subdivide(base, level)` and [`ingest`](super::ingest) both recover its
//! patches.
//!
//! # Files
//!
//! - `mod.rs`: the options, the result, the error, and [`remesh()`], which
//!   runs the steps above in order.
//! - `target.rs`: what a vertex is projected onto (the input surface, its
//!   feature lines, the region of its patch) and the projections.
//! - `levels.rs`: subdivision and fit, level by level (step 3).
//! - `retriangulate.rs`: triangulating the regions where slivers lie
//!   anew, and carrying points on the new faces back to the input's.
//! - `split.rs`: splitting the input's long edges before simplification.
//! - `untangle.rs`: moving the corners of folded faces (and, after the last
//!   level, of slivers) one at a time until fewer fold.
//! - `quality.rs`: the measurements of the result: folds by two tests,
//!   slivers, angle ranges, fold sites.

mod levels;
mod quality;
mod retriangulate;
mod split;
mod target;
#[cfg(test)]
mod tests;
mod untangle;

use rayon::prelude::*;

use super::regions::{vertex_patches, Regions};
use super::transfer::{Anchor, TransferError, TransferMap};
use super::{SemiRegError, SemiRegular};
use crate::mesh::geometry::{barycentric, dist2, dot, face_normals, mean_edge_lengths, sub, vertex_normals};
use crate::mesh::handles::remove_small_handles;
use crate::mesh::repair::{repair, RepairError, RepairReport, ADDED_FACE};
use crate::mesh::simplify::{simplify, target_edge, SimplifyError, SimplifyOptions};
use crate::mesh::{Curves, DistanceError, Surface, Topology, TriMesh};
use levels::{fit_levels, Kind};
pub use quality::{flipped_at_corners, flipped_faces, sliver_faces, FitQuality, FoldSite, SLIVER_DEG};
use target::Target;

/// Parameters of [`remesh`].
#[derive(Debug, Clone, PartialEq)]
pub struct RemeshOptions {
    /// Refinement level of the semi-regular mesh, in
    /// [`LEVELS`](super::LEVELS): each patch has `4^level` faces.
    pub level: u32,
    /// Faces of the base mesh asked for (= patches).
    pub base_faces: usize,
    /// Dihedral angle in degrees above which an edge is a crease to keep;
    /// `None`: only boundaries.
    pub crease_angle_deg: Option<f64>,
    /// Relaxation steps per level after the first projection.
    pub iterations: u32,
}

impl Default for RemeshOptions {
    fn default() -> Self {
        Self { level: 4, base_faces: 120, crease_angle_deg: Some(80.0), iterations: 8 }
    }
}

/// Why a mesh cannot be remeshed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RemeshError {
    /// The input is broken beyond repair.
    #[error("input mesh: {0}")]
    Repair(#[from] RepairError),
    /// The base mesh could not be made.
    #[error("base mesh: {0}")]
    Simplify(#[from] SimplifyError),
    /// The base mesh does not subdivide (level out of range).
    #[error("{0}")]
    SemiReg(#[from] SemiRegError),
    /// A distance query failed (a non-finite position).
    #[error("{0}")]
    Distance(#[from] DistanceError),
    /// The transfer map is inconsistent (a bug: it is built here).
    #[error("transfer map: {0}")]
    Transfer(#[from] TransferError),
    /// The input covers (next to) no area: its faces are collinear or
    /// their corners coincide (see the module docs for the rule).
    #[error(
        "input mesh has no area to remesh: its faces cover {area:.3e}, under {MIN_AREA_RATIO:.0e} of its bounding \
         box diagonal squared ({diagonal:.3e}^2); its faces are collinear or coincident"
    )]
    NoArea {
        /// Total area of the (repaired) faces.
        area: f64,
        /// Diagonal of the bounding box of their corners.
        diagonal: f64,
    },
    /// The input has too few faces to make a base mesh of the patches
    /// asked for (see the module docs for the rule).
    #[error(
        "input mesh has {faces} faces after repair, too few for a template of {base_faces} patches \
         (at least {min} needed: one per two patches)"
    )]
    TooFewFaces {
        /// Faces left after repair.
        faces: usize,
        /// Patches asked for.
        base_faces: usize,
        /// Fewest faces accepted for that many patches.
        min: usize,
    },
}

/// Smallest area of an input, as a fraction of its bounding box diagonal
/// squared (see the module docs).
pub const MIN_AREA_RATIO: f64 = 1e-9;

/// Checks that `mesh` (repaired) is fit to be a template of `base_faces`
/// patches (see the module docs).
fn check_not_degenerate(mesh: &TriMesh, base_faces: usize) -> Result<(), RemeshError> {
    let p = &mesh.positions;
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut area = 0.0;
    for t in &mesh.faces {
        for &v in t {
            for k in 0..3 {
                lo[k] = lo[k].min(p[v as usize][k]);
                hi[k] = hi[k].max(p[v as usize][k]);
            }
        }
        area += crate::mesh::geometry::area(p[t[0] as usize], p[t[1] as usize], p[t[2] as usize]);
    }
    let diagonal = if mesh.faces.is_empty() { 0.0 } else { dist2(lo, hi).sqrt() };
    if area.is_nan() || area <= MIN_AREA_RATIO * diagonal * diagonal {
        return Err(RemeshError::NoArea { area, diagonal });
    }
    let min = base_faces.div_ceil(2);
    if mesh.faces.len() < min {
        return Err(RemeshError::TooFewFaces { faces: mesh.faces.len(), base_faces, min });
    }
    Ok(())
}

/// The result of [`remesh`].
#[derive(Debug, Clone)]
pub struct Remeshed {
    /// What the input needed repaired.
    pub repair: RepairReport,
    /// The base mesh: the simplified input's connectivity, its vertices
    /// where the fit put the semi-regular mesh's corners (on the input
    /// surface; off feature lines they slide away from the input vertices
    /// the simplification kept).
    pub base: TriMesh,
    /// The patch structure of `mesh` over `base`: per base face, the mesh
    /// vertex at each node of its patch grid.
    pub semireg: SemiRegular,
    /// The semi-regular mesh, every vertex on the input surface: `map`
    /// applied to the input gives it back.
    pub mesh: TriMesh,
    /// Input → semi-regular map: carries every later timestep of the
    /// input (same connectivity) onto `mesh`.
    pub map: TransferMap,
    /// How well `mesh` reproduces the input.
    pub quality: FitQuality,
    /// Things the user should know (target missed, flipped faces, …).
    pub warnings: Vec<String>,
}

/// Remeshes `input`; see the module docs.
pub fn remesh(input: &TriMesh, opts: &RemeshOptions) -> Result<Remeshed, RemeshError> {
    if !super::LEVELS.contains(&opts.level) {
        return Err(SemiRegError::Level(opts.level).into());
    }
    let mut warnings = Vec::new();
    let fixed = drop_small_pieces(input, opts, &mut warnings)?;
    check_not_degenerate(&fixed.mesh, opts.base_faces)?;
    // Handles smaller than a quarter of a base edge cannot be patches of
    // their own; kept, each would hold a torus of base vertices.
    let max_radius = 0.25 * target_edge(&fixed.mesh, opts.base_faces);
    let (mut fixed, handles) = remove_small_handles(fixed, max_radius);
    fixed.report.handles_cut = handles.handles;
    fixed.report.handle_faces = handles.faces_removed;
    if handles.genus_left > 0 {
        warnings.push(format!(
            "the surface has {} handle(s) too big to cut as noise: each keeps a ring of base faces",
            handles.genus_left
        ));
    }
    // Regions of slivers are triangulated anew (`retriangulate.rs`), then
    // faces longer than half a base edge are split (`split.rs`).
    let half_edge = 0.5 * target_edge(&fixed.mesh, opts.base_faces);
    let retri = retriangulate::retriangulate(&fixed.mesh, half_edge, opts.base_faces);
    let retri_mesh = retri.as_ref().map_or(&fixed.mesh, |r| &r.mesh);
    let max_faces =
        split::SPLIT_FACES_PER_FACE * retri_mesh.faces.len() + split::SPLIT_FACES_PER_PATCH * opts.base_faces;
    let split = split::split_long_edges(retri_mesh, half_edge, max_faces);
    let mesh = split.as_ref().map_or(retri_mesh, |s| &s.mesh);
    let sopts = SimplifyOptions {
        target_faces: opts.base_faces,
        crease_angle_deg: opts.crease_angle_deg,
        ..SimplifyOptions::default()
    };
    let simple = simplify(mesh, &sopts)?;
    let got = simple.mesh.faces.len();
    if !simple.reached_target {
        warnings.push(format!(
            "base mesh has {got} faces, {} asked: no further collapse keeps the topology, features and face shapes",
            opts.base_faces
        ));
    }
    let base = simple.mesh.clone();
    let target = Target {
        regions: Some(Regions::new(mesh, &simple.face_owner, &simple.mesh.faces, &simple.feature_edges)?),
        base_faces: simple.mesh.faces.len(),
        surface: Surface::new(mesh)?,
        normals: face_normals(&mesh.positions, &mesh.faces),
        curves: Curves::new(&mesh.positions, &simple.features.edges),
        segments: &simple.features.edges,
        points: &mesh.positions,
        vertex_normals: vertex_normals(&mesh.positions, &mesh.faces),
        input: mesh,
    };
    let (pos, faces, kinds, feature_edge) =
        fit_levels(&base, &simple.feature_edges, opts.level, opts.iterations, &target);

    // Final placement on the surface, as anchors of the repaired mesh.
    let topo = mesh.topology();
    let sr_normals = vertex_normals(&pos, &faces);
    let sr_patch = vertex_patches(pos.len(), &faces, base.faces.len());
    let sr_len = mean_edge_lengths(&pos, &nbrs_all(&Topology::new(pos.len(), &faces), pos.len()));
    let anchors: Vec<Anchor> = (0..pos.len())
        .into_par_iter()
        .map(|v| match kinds[v] {
            // A base vertex the fit left in place (on a feature line) is its
            // input vertex; one it moved is snapped like any other vertex.
            Kind::Base if pos[v] == base.positions[v] => {
                let o = simple.vertex_origin[v];
                let f = topo.vertex_faces(o)[0];
                let t = mesh.faces[f as usize];
                Anchor { face: f, corners: t, weights: t.map(|c| if c == o { 1.0 } else { 0.0 }) }
            }
            Kind::Edge(e) if feature_edge[e as usize] && target.curves.is_some() => {
                let (p, s) = target.curves.as_ref().unwrap().closest_point(pos[v]);
                let [a, b] = target.segments[s];
                let (pa, pb) = (mesh.positions[a as usize], mesh.positions[b as usize]);
                let l = dist2(pa, pb);
                let t = if l > 0.0 { (dot(sub(p, pa), sub(pb, pa)) / l).clamp(0.0, 1.0) } else { 0.0 };
                let f = topo.faces_on_edge(a, b)[0];
                let corners = mesh.faces[f as usize];
                let weights = corners.map(|c| {
                    if c == a {
                        1.0 - t
                    } else if c == b {
                        t
                    } else {
                        0.0
                    }
                });
                Anchor { face: f, corners, weights }
            }
            _ => {
                let (point, face) = target
                    .snap(pos[v], sr_normals[v], 2.0 * sr_len[v], sr_patch[v])
                    .expect("fitted positions are finite");
                let corners = mesh.faces[face];
                let [a, b, d] = corners.map(|i| mesh.positions[i as usize]);
                Anchor { face: face as u32, corners, weights: barycentric(point, a, b, d) }
            }
        })
        .collect();
    // Anchors in the caller's ids: faces and corners of the original input
    // (repaired vertices sit exactly where their originals are, split
    // faces lie in their parents and retriangulated regions cover their
    // faces, so the map applied to the input is the fitted mesh).
    let input_anchors = anchors
        .into_iter()
        .map(|a| split.as_ref().map_or(a, |s| s.to_parent(a, &retri_mesh.faces)))
        .map(|a| retri.as_ref().map_or(a, |r| r.to_before(a, &fixed.mesh)))
        .map(|a| Anchor {
            face: fixed.face_origin[a.face as usize],
            corners: a.corners.map(|c| fixed.vertex_origin[c as usize]),
            weights: a.weights,
        })
        .collect();
    let map = TransferMap::new(input, input_anchors, faces)?;
    let mut positions = Vec::new();
    map.apply_positions(&input.positions, &mut positions)?;
    let sr_mesh = TriMesh { positions, faces: map.faces().to_vec() };
    let mut base = base;
    let corners = base.positions.len();
    base.positions.copy_from_slice(&sr_mesh.positions[..corners]);
    let (semireg, check) = super::subdivide(&base, opts.level)?;
    debug_assert_eq!(check.faces, sr_mesh.faces);

    let repaired = retri.as_ref().map(|_| Surface::new(&fixed.mesh)).transpose()?;
    let quality = quality::measure(mesh, input, &target, repaired.as_ref(), &sr_mesh, &base)?;
    if quality.flipped_faces > 0 {
        warnings.push(format!(
            "{} semi-regular faces face against the input surface (folds) at {} site(s), the largest {}; try another --base-faces",
            quality.flipped_faces,
            quality.fold_sites.len(),
            quality.fold_sites.first().map_or_else(String::new, FoldSite::describe)
        ));
    }
    let off = (got as f64 - opts.base_faces as f64).abs() / opts.base_faces as f64;
    if off > 0.05 && simple.reached_target {
        warnings.push(format!("base mesh has {got} faces, {} asked", opts.base_faces));
    }
    Ok(Remeshed { repair: fixed.report, base, semireg, mesh: sr_mesh, map, quality, warnings })
}

/// Repairs `input`, then drops the pieces too small to be a patch (below
/// 2 % of a base face's area): after non-manifold edges are cut, a fin or
/// flap of a few triangles stands alone, and kept it would take a base face
/// (and a patch) of its own. The dropped faces are said in `warnings`; with
/// them gone the repair runs again, so the sheets they were attached to are
/// joined again where they now meet in a manifold way.
fn drop_small_pieces(
    input: &TriMesh,
    opts: &RemeshOptions,
    warnings: &mut Vec<String>,
) -> Result<crate::mesh::repair::Repaired, RemeshError> {
    let fixed = repair(input)?;
    let m = &fixed.mesh;
    let face_area = |t: &[u32; 3]| {
        crate::mesh::geometry::area(m.positions[t[0] as usize], m.positions[t[1] as usize], m.positions[t[2] as usize])
    };
    let piece = crate::mesh::repair::pieces(m);
    let count = piece.iter().map(|&p| p as usize + 1).max().unwrap_or(0);
    let mut area = vec![0.0; count];
    for (t, &p) in m.faces.iter().zip(&piece) {
        area[p as usize] += face_area(t);
    }
    let total: f64 = area.iter().sum();
    let limit = 0.02 * total / opts.base_faces.max(1) as f64;
    let small: Vec<bool> = area.iter().map(|&a| a < limit).collect();
    if !small.contains(&true) || small.iter().all(|&s| s) {
        return Ok(fixed);
    }
    let mut keep = vec![true; input.faces.len()];
    let mut dropped = 0;
    for (f, &p) in piece.iter().enumerate() {
        if small[p as usize] {
            if let Some(k) = keep.get_mut(fixed.face_origin[f] as usize) {
                *k = false;
            }
            dropped += 1;
        }
    }
    let pieces = small.iter().filter(|&&s| s).count();
    warnings.push(format!(
        "dropped {pieces} pieces of {dropped} faces in all, each under 2% of a base face's area (too small for a patch)"
    ));
    // Faces are dropped, not renumbered: keep the original ids by filtering
    // into a mesh with the same vertices and mapping face origins back.
    let kept: Vec<u32> = (0..input.faces.len() as u32).filter(|&f| keep[f as usize]).collect();
    let sub =
        TriMesh { positions: input.positions.clone(), faces: kept.iter().map(|&f| input.faces[f as usize]).collect() };
    // The second pass sees every input face but the dropped ones, so its
    // report counts the degenerate, duplicate and non-manifold faces again:
    // it replaces the first report rather than adding to it.
    let mut again = repair(&sub)?;
    // Faces that close holes (`ADDED_FACE`) are no input face and keep their mark.
    again.face_origin.iter_mut().filter(|f| **f != ADDED_FACE).for_each(|f| *f = kept[*f as usize]);
    Ok(again)
}

fn nbrs_all(topo: &Topology, n: usize) -> Vec<Vec<u32>> {
    (0..n as u32).map(|v| topo.neighbours(v).collect()).collect()
}
