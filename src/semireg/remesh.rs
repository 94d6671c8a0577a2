//! Remeshing an irregular surface into a semi-regular mesh, once per
//! component, with the map that carries every later timestep over.
//!
//! 1. [`repair`] the input (welds, duplicate
//!    and degenerate faces, non-manifold edges, orientation), reported.
//! 2. [`simplify`] it to the base mesh:
//!    quadric-error half-edge collapses, so base vertices are input vertices
//!    and lie on the surface; boundaries and creases are kept as base edges.
//! 3. Subdivide and fit, one level at a time: the new midpoints are
//!    projected onto the input surface, then relaxed a few times (each
//!    vertex moves half-way to the mean of its neighbours and is projected
//!    again). A vertex on a base edge only sees its two neighbours along
//!    that edge in this relaxation; a vertex on a boundary or crease base
//!    edge is projected onto the input's feature lines, not the surface, so
//!    boundaries and creases are reproduced exactly. Fitting level by level
//!    keeps each projection short: the coarse level already lies on the
//!    surface, so a point does not jump to a nearby sheet (the other leg).
//!    A projection onto a face facing away from the vertex's normal is
//!    refused for that step for the same reason. Every projection (here,
//!    in the fit, the untangle and the final placement) looks only at the
//!    part of the input its patch stands for and the parts around it
//!    (`semireg::regions`, from the simplification's record of which base
//!    face each input face went to): the patch meant for the outside of an
//!    elephant's ear otherwise landed on the head behind the ear, and the
//!    ear's outside was left to the back of the patch on its inside.
//!
//!    From level 2 on, a global least-squares fit (`semireg::fit`) follows
//!    the relaxation: it spaces the vertices evenly over the whole mesh,
//!    base vertices (off feature lines) and patch borders included, so a
//!    sliver of the base mesh no longer makes 256 sliver faces, and it pulls
//!    the mesh over the input's extremities. The fitted vertices are put
//!    back on the surface along their normal lines. Without it, the shipped
//!    model reconstructed cosma's horse 2.26 times worse than the published
//!    template; with it, 1.40 times.
//!
//!    Each level ends with an untangle pass: the corners of faces still
//!    folded move one at a time, towards their neighbours' mean or to the
//!    centre of their ring's kernel, a move kept only when it leaves fewer
//!    of the vertex's faces folded. A fold left at one level becomes four
//!    at the next, so it is removed where it is still small. With the
//!    fit's orientation term this took the folds on horse / camel /
//!    elephant from 105 / 73 / 1878 to 3 / 3 / 647 (3 / 3 / 331 once
//!    `mesh::simplify` kept the elephant's ear rims whole). With the
//!    regions below they were 2 / 1 / 407 by face centres and 8 / 10 / 337
//!    by corners (without: 3 / 3 / 331 and 8 / 12 / 475; see
//!    [`flipped_at_corners`] for why the two differ on a thin ear); with
//!    the untangle judging by both tests, 3 / 1 / 535 and 2 / 0 / 251.
//!    What remains sits where the surface is thinner than one semi-regular
//!    edge (a hoof's slit, the ears' rims) or folds into a narrow groove
//!    (between the elephant's hind legs). The counts move by tens of
//!    percent with rounding alone. The untangle leaves such faces barely
//!    upright, often as slivers; after the last pass the same moves widen
//!    them where that folds nothing and keeps the coverage, and one more
//!    untangle and reshape follow: faces under 5 degrees ([`sliver_faces`])
//!    88 / 89 / 1077 -> 44 / 59 / 905 (the templates have 33 / 157 / 19),
//!    folds 2 / 1 / 506, 2 / 0 / 221 by corners.
//! 4. Every semi-regular vertex is finally placed exactly on the input
//!    surface and recorded as (input face, barycentric weights): the
//!    [`TransferMap`].
//!
//! The semi-regular mesh has [`subdivide`](super::subdivide)'s numbering, so
//! `subdivide(base, level)` and [`ingest`](super::ingest) both recover its
//! patches.

use rayon::prelude::*;

use super::fit::{fit_global, FitTarget, FitWeights};
use super::regions::{vertex_patches, Regions, View};
use super::subdivide::refine;
use super::transfer::{Anchor, TransferError, TransferMap};
use super::{SemiRegError, SemiRegular};
use crate::mesh::geometry::{
    add, angles_deg, area_vector, barycentric, dist2, dot, face_normals, interpolated_normal, mean_edge_lengths, scale,
    sub, vertex_normals, Vec3,
};
use crate::mesh::handles::remove_small_handles;
use crate::mesh::repair::{repair, RepairError, RepairReport, ADDED_FACE};
use crate::mesh::simplify::{simplify, target_edge, SimplifyError, SimplifyOptions};
use crate::mesh::{Curves, DistanceError, P2s, Surface, Topology, TriMesh};

/// Parameters of [`remesh`].
#[derive(Debug, Clone, PartialEq)]
pub struct RemeshOptions {
    /// Refinement level of the semi-regular mesh.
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
}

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
    /// Folded faces in the group.
    pub faces: usize,
    /// Mean of their centres.
    pub centre: Vec3,
    /// The patches (base faces) they lie in, ascending.
    pub patches: Vec<u32>,
}

impl FoldSite {
    /// "12 faces around (x, y, z) in patches 3, 7".
    pub fn describe(&self) -> String {
        let [x, y, z] = self.centre;
        let ids: Vec<String> = self.patches.iter().map(u32::to_string).collect();
        let face = if self.faces == 1 { "face" } else { "faces" };
        let patch = if self.patches.len() == 1 { "patch" } else { "patches" };
        format!("{} {face} around ({x:.3}, {y:.3}, {z:.3}) in {patch} {}", self.faces, ids.join(", "))
    }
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
    /// The patch structure.
    pub semireg: SemiRegular,
    /// The semi-regular mesh, fitted.
    pub mesh: TriMesh,
    /// Input → semi-regular map for later timesteps.
    pub map: TransferMap,
    /// Fit measurements.
    pub quality: FitQuality,
    /// Things the user should know (target missed, flipped faces, …).
    pub warnings: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Base,
    /// On base edge `e` (index into the base topology's edges).
    Edge(u32),
    Inner,
}

/// What a vertex is projected onto.
struct Target<'a> {
    surface: Surface,
    normals: Vec<Vec3>,
    /// Unit vertex normals of the input (area-weighted), for the fold test.
    vertex_normals: Vec<Vec3>,
    curves: Option<Curves>,
    segments: &'a [[u32; 2]],
    /// The input's vertices, for the reverse pull.
    points: &'a [Vec3],
    /// The input mesh.
    input: &'a TriMesh,
    /// Per base face, the input its vertices are fitted to (`None`: the
    /// whole surface for all).
    regions: Option<Regions>,
    /// Faces of the base mesh (patches).
    base_faces: usize,
}

impl Target<'_> {
    /// The surface a vertex of `patch` is fitted to (see [`Regions`]).
    fn view(&self, patch: u32) -> View<'_> {
        self.regions.as_ref().and_then(|r| r.part(patch)).unwrap_or(View::All(&self.surface))
    }

    /// Projection of `p` for a vertex of `patch` with normal `n`, `None`
    /// when it would land on a face that faces away.
    fn project(&self, p: Vec3, n: Vec3, on_feature: bool, patch: u32) -> Option<Vec3> {
        if on_feature {
            if let Some(c) = &self.curves {
                return Some(c.closest_point(p).0);
            }
        }
        let c = self.view(patch).closest_point(p)?;
        (n == [0.0; 3] || dot(self.normals[c.face], n) >= 0.0).then_some(c.point)
    }
}

/// Remeshes `input`; see the module docs.
pub fn remesh(input: &TriMesh, opts: &RemeshOptions) -> Result<Remeshed, RemeshError> {
    if !super::LEVELS.contains(&opts.level) {
        return Err(SemiRegError::Level(opts.level).into());
    }
    let mut warnings = Vec::new();
    let fixed = drop_small_pieces(input, opts, &mut warnings)?;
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
    let mesh = &fixed.mesh;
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
    let (pos, faces, kinds, feature_edge) = fit(&base, &simple.feature_edges, opts.level, opts.iterations, &target);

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
    // (repaired vertices sit exactly where their originals are, so the map
    // applied to the input is the fitted mesh).
    let input_anchors = anchors
        .into_iter()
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

    let quality = measure(mesh, input, &target, &sr_mesh, &base)?;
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

/// Which base edge (index into `base_edges`) the edge `a b` of a refined
/// mesh lies on, if any.
fn on_base_edge(kind: &[Kind], base_topo: &Topology, a: u32, b: u32) -> Option<u32> {
    let ends = |e: u32| base_topo.edges()[e as usize];
    match (kind[a as usize], kind[b as usize]) {
        (Kind::Base, Kind::Base) => base_topo.edge_index(a, b).map(|e| e as u32),
        (Kind::Base, Kind::Edge(e)) => ends(e).contains(&a).then_some(e),
        (Kind::Edge(e), Kind::Base) => ends(e).contains(&b).then_some(e),
        (Kind::Edge(e), Kind::Edge(f)) => (e == f).then_some(e),
        _ => None,
    }
}

type Fitted = (Vec<Vec3>, Vec<[u32; 3]>, Vec<Kind>, Vec<bool>);

impl Target<'_> {
    /// Where a new midpoint `p` with normal `n`, on an edge of length `len`,
    /// first lands: the nearest surface point along its normal line that
    /// faces the same way (the chord of a convex or concave region is
    /// crossed straight, with no sideways slide), else the closest point.
    fn place(&self, p: Vec3, n: Vec3, len: f64, on_feature: bool, patch: u32) -> Option<Vec3> {
        if on_feature || n == [0.0; 3] {
            return self.project(p, n, on_feature, patch);
        }
        self.view(patch)
            .line_hit(p, n, len, |face, _| dot(self.normals[face], n) > 0.0)
            .map(|h| h.0)
            .or_else(|| self.project(p, n, false, patch))
    }

    /// Where a fitted vertex `p` with normal `n` lands on the surface: the
    /// nearest hit along its normal line within `len` on a face facing the
    /// same way, else the closest point. Closest-point projection alone
    /// would squeeze every point of a wedge above a convex input edge onto
    /// that edge (degenerate faces); the normal line of a smooth mesh does
    /// not.
    ///
    /// A point already on the surface stays where it is: a ray cast from a
    /// point on a thin sheet can hit the sheet's far side.
    fn snap(&self, p: Vec3, n: Vec3, len: f64, patch: u32) -> Option<(Vec3, usize)> {
        let view = self.view(patch);
        if let Some(c) = view.closest_point(p).filter(|c| c.squared_distance <= 1e-18 * len * len) {
            return Some((c.point, c.face));
        }
        let hit =
            (n != [0.0; 3]).then(|| view.line_hit(p, n, len, |face, _| dot(self.normals[face], n) > 0.0)).flatten();
        hit.map(|h| (h.0, h.1)).or_else(|| view.closest_point(p).map(|c| (c.point, c.face)))
    }

    /// Pull of every vertex of the current mesh towards the input vertices
    /// that are nearer to it than to any other part of the mesh (the reverse
    /// half of a chamfer distance): covers what closest-point projection of
    /// the mesh alone never reaches (a hoof beyond the coarse cage).
    fn reverse_pull(&self, pos: &[Vec3], faces: &[[u32; 3]]) -> Vec<(Vec3, f64)> {
        let mut pull = vec![([0.0; 3], 0.0); pos.len()];
        let Ok(current) = Surface::new(&TriMesh { positions: pos.to_vec(), faces: faces.to_vec() }) else {
            return pull;
        };
        let hits: Vec<(usize, Vec3, Vec3)> = self
            .points
            .par_iter()
            .filter_map(|&r| {
                let c = current.closest_point(r)?;
                Some((c.face, c.point, r))
            })
            .collect();
        for (f, c, r) in hits {
            let t = faces[f];
            let w = barycentric(c, pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
            let d = sub(r, c);
            for k in 0..3 {
                let e = &mut pull[t[k] as usize];
                e.0 = add(e.0, scale(d, w[k]));
                e.1 += w[k];
            }
        }
        pull
    }
}

fn fit(base: &TriMesh, feature_edges: &[[u32; 2]], level: u32, iterations: u32, target: &Target) -> Fitted {
    let base_topo = base.topology();
    let feature_edge: Vec<bool> = base_topo.edges().iter().map(|e| feature_edges.binary_search(e).is_ok()).collect();
    let mut pos = base.positions.clone();
    let mut faces = base.faces.clone();
    let mut kind = vec![Kind::Base; pos.len()];
    let mut base_on_feature = vec![false; base.positions.len()];
    for (e, &[a, b]) in base_topo.edges().iter().enumerate() {
        if feature_edge[e] {
            base_on_feature[a as usize] = true;
            base_on_feature[b as usize] = true;
        }
    }
    for lvl in 0..level {
        let old_len = pos.len();
        let (next, old_topo) = refine(&mut pos, &faces);
        for &[a, b] in old_topo.edges() {
            let k = on_base_edge(&kind, &base_topo, a, b).map_or(Kind::Inner, Kind::Edge);
            kind.push(k);
        }
        faces = next;
        let topo = Topology::new(pos.len(), &faces);
        let is_feature = |k: Kind| matches!(k, Kind::Edge(e) if feature_edge[e as usize]);
        let patch = vertex_patches(pos.len(), &faces, target.base_faces);
        // First placement of the new midpoints.
        let normals = vertex_normals(&pos, &faces);
        let placed: Vec<Vec3> = (old_len..pos.len())
            .into_par_iter()
            .map(|v| {
                let [a, b] = old_topo.edges()[v - old_len];
                let len = dist2(pos[a as usize], pos[b as usize]).sqrt();
                target.place(pos[v], normals[v], len, is_feature(kind[v]), patch[v]).unwrap_or(pos[v])
            })
            .collect();
        pos[old_len..].copy_from_slice(&placed);
        // Smoothing neighbours: along the base edge for edge vertices, all
        // for inner ones, none for base vertices (they stay put).
        let nbrs: Vec<Vec<u32>> = (0..pos.len() as u32)
            .map(|v| match kind[v as usize] {
                Kind::Base => Vec::new(),
                Kind::Edge(e) => {
                    topo.neighbours(v).filter(|&w| on_base_edge(&kind, &base_topo, v, w) == Some(e)).collect()
                }
                Kind::Inner => topo.neighbours(v).collect(),
            })
            .collect();
        for _ in 0..iterations {
            let normals = vertex_normals(&pos, &faces);
            let pull = target.reverse_pull(&pos, &faces);
            let prev = pos.clone();
            pos.par_iter_mut().enumerate().for_each(|(v, p)| {
                let k = kind[v];
                let ns = &nbrs[v];
                if k == Kind::Base || ns.is_empty() {
                    return;
                }
                let n = normals[v];
                let mean = scale(ns.iter().fold([0.0; 3], |s, &w| add(s, prev[w as usize])), 1.0 / ns.len() as f64);
                let mut d = sub(mean, prev[v]);
                // Inner vertices slide in their tangent plane only: the
                // normal part of the umbrella would shrink the surface.
                if k == Kind::Inner {
                    d = sub(d, scale(n, dot(d, n)));
                }
                let mut q = add(prev[v], scale(d, 0.5));
                let (pv, w) = pull[v];
                if w > 0.0 && !is_feature(k) {
                    // A quarter of the mean pull per step: enough to reach a hoof in
                    // a few steps, gentle enough not to bunch vertices.
                    q = add(q, scale(pv, 0.25 / w.max(1.0)));
                }
                *p = target.project(q, n, is_feature(k), patch[v]).unwrap_or(q);
            });
        }
        // From level 2 on, a global fit evens the vertices out over the
        // whole mesh (see `super::fit`). Base vertices off feature lines
        // and the vertices on base edges take part with all their
        // neighbours: patch borders and corners slide along the surface
        // wherever that makes the faces more even, as in the published
        // templates; feature lines stay put. Level 1 is left to the local
        // relaxation: starting the fit there measured the same on GALLOP
        // (reconstruction ratios 1.39 / 1.61 / 2.48 against 1.40 / 1.68 /
        // 2.46), so the coarsest level is spared its cost.
        if lvl >= 1 {
            let free: Vec<bool> = kind
                .iter()
                .enumerate()
                .map(|(v, &k)| !is_feature(k) && (k != Kind::Base || !base_on_feature[v]))
                .collect();
            let rows: Vec<Vec<u32>> = (0..pos.len() as u32)
                .map(|v| if free[v as usize] { topo.neighbours(v).collect() } else { nbrs[v as usize].clone() })
                .collect();
            // No level follows the last one to pull back what its untangle
            // gave up (a tail tip it retracted), so there the fit, snap and
            // untangle run again.
            let passes = if lvl + 1 == level { FINAL_PASSES } else { 1 };
            let ft = FitTarget {
                surface: &target.surface,
                mesh: target.input,
                vertex_normals: &target.vertex_normals,
                regions: target.regions.as_ref().map(|r| (r, &patch[..])),
            };
            for pass in 0..passes {
                fit_global(&mut pos, &faces, &rows, &free, &ft, FitWeights::default());
                let normals = vertex_normals(&pos, &faces);
                let len = mean_edge_lengths(&pos, &rows);
                let snapped: Vec<Vec3> = (0..pos.len())
                    .into_par_iter()
                    .map(|v| {
                        if free[v] {
                            target.snap(pos[v], normals[v], 2.0 * len[v], patch[v]).map_or(pos[v], |s| s.0)
                        } else {
                            pos[v]
                        }
                    })
                    .collect();
                pos = snapped;
                // What the fit left folded (a patch pinched in a narrow pocket,
                // a ribbon's rim) is untangled before the next level quadruples it.
                untangle(&mut pos, &faces, &topo, &free, target, UNTANGLE_ROUNDS, Aim::Untangle);
                // The untangle leaves faces barely upright, many of them
                // slivers; once nothing follows to undo it, the same moves
                // widen their angles. Measured on GALLOP (horse / camel /
                // elephant), faces under 5 degrees 88 / 89 / 1077 -> 44 /
                // 59 / 904, folds 3 / 1 / 535 -> 2 / 1 / 519, coverage as
                // before; reshaping after every pass lost the camel's and the
                // elephant's tips to the passes after it, or added folds.
                // The reshaped faces give the untangle new room: one more
                // untangle and reshape took the folds, summed over five base
                // sizes each, from 15 / 2594 to 8 / 2543 (camel / elephant)
                // for 0.5 s on the elephant; a third pair gained 11 more there.
                if lvl + 1 == level && pass + 1 == passes {
                    untangle(&mut pos, &faces, &topo, &free, target, RESHAPE_ROUNDS, Aim::Reshape);
                    untangle(&mut pos, &faces, &topo, &free, target, UNTANGLE_ROUNDS, Aim::Untangle);
                    untangle(&mut pos, &faces, &topo, &free, target, RESHAPE_ROUNDS, Aim::Reshape);
                }
            }
        }
    }
    (pos, faces, kind, feature_edge)
}

/// Per face: whether it is flipped (see [`folds`]).
fn flipped_mask(
    surface: &Surface,
    input: &TriMesh,
    input_normals: &[Vec3],
    pos: &[Vec3],
    faces: &[[u32; 3]],
) -> Vec<bool> {
    faces.par_iter().map(|t| folds(surface, input, input_normals, t.map(|v| pos[v as usize]))).collect()
}

/// Fit–snap–untangle passes at the last level. Measured on GALLOP
/// (horse / camel / elephant): 1 pass left 6 / 0 / 726 folds and the
/// elephant's reverse P2S at 9.0e-5; 3 passes 3 / 3 / 647 and 4.1e-5, for
/// 1.1 s more on the elephant.
const FINAL_PASSES: u32 = 3;

/// Untangle rounds per pass; a pass stops early once a round lowers no
/// count (on GALLOP after 1–7 rounds).
const UNTANGLE_ROUNDS: u32 = 40;

/// Reshaping rounds after the last pass. On the elephant: 3 rounds left
/// 935 faces under 5 degrees, 8 rounds 904, 40 rounds 896 for 0.6 s more
/// than 8.
const RESHAPE_ROUNDS: u32 = 8;

/// What [`untangle`] works for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Aim {
    /// Fewer folded faces.
    Untangle,
    /// Wider angles where no fold is added (after the last pass).
    Reshape,
}

/// Untangles folds left by the fit (faces folded at their centre or at
/// their corners, see [`flipped_at_corners`]). Each free corner of a folded face in
/// turn tries a full, half and quarter step towards its neighbours' mean
/// in its tangent plane, and the centre of its ring's kernel (see
/// [`chebyshev_centre`]), each put back on its own side of the surface;
/// it takes the one that leaves fewest of its faces folded, if that is
/// fewer (or, while some still fold, as many). Vertices of no folded face
/// never move, so coverage the fit reached (a hoof, a tail tip) is not
/// given up to smoothing where nothing folds. Stops when a round lowers no
/// count, or after `rounds`.
///
/// With [`Aim::Reshape`], it reshapes instead: the corners of folded faces and of
/// faces with an angle under [`SLIVER_DEG`] try the same moves, and one is
/// taken when it leaves fewer folds around the vertex, or as many and a
/// wider worst angle (by 0.1 degree at least), and when no input point its
/// faces covered ends farther than a fiftieth of an edge from them.
fn untangle(
    pos: &mut [Vec3],
    faces: &[[u32; 3]],
    topo: &Topology,
    free: &[bool],
    target: &Target,
    rounds: u32,
    aim: Aim,
) {
    let shape = aim == Aim::Reshape;
    let input = target.input;
    let patch = vertex_patches(pos.len(), faces, target.base_faces);
    let smooth = |face: usize, p: Vec3| {
        crate::mesh::geometry::normalize(interpolated_normal(
            &input.positions,
            &input.faces,
            &target.vertex_normals,
            face,
            p,
        ))
    };
    let mut incident: Vec<Vec<u32>> = vec![Vec::new(); pos.len()];
    for (f, t) in faces.iter().enumerate() {
        t.iter().for_each(|&v| incident[v as usize].push(f as u32));
    }
    // The input's smooth normal where a point's closest point is, kept
    // per vertex for the test at corners.
    let normal_at = |p: Vec3| normal_at(&target.surface, input, &target.vertex_normals, p);
    let mut corner_normal: Vec<Vec3> = pos.par_iter().map(|&p| normal_at(p)).collect();
    // Whether face `f` folds with corner `v` at `at` (input normal there
    // `n_at`) by either test that remesh reports: at its centre or at its
    // corners. Each has faces the other misses (a thin sheet, a face
    // across a crease), and untangling for one alone moves faces into the
    // other's count: on GALLOP at five base sizes each, faces folded by
    // either test fell from 63 / 73 / 2973 (horse / camel / elephant) when
    // only the centre test was untangled to 35 / 21 / 2946.
    let folded = |pos: &[Vec3], corner_normal: &[Vec3], f: u32, v: usize, at: Vec3, n_at: Vec3| {
        let t = faces[f as usize];
        let corners = t.map(|w| if w as usize == v { at } else { pos[w as usize] });
        let normals = t.map(|w| if w as usize == v { n_at } else { corner_normal[w as usize] });
        folds_at_corners(corners, normals) || folds(&target.surface, input, &target.vertex_normals, corners)
    };
    let mut mask = flipped_mask(&target.surface, input, &target.vertex_normals, pos, faces);
    for (m, t) in mask.iter_mut().zip(faces) {
        *m |= folds_at_corners(t.map(|v| pos[v as usize]), t.map(|v| corner_normal[v as usize]));
    }
    let min_angle = |pos: &[Vec3], f: u32, v: usize, at: Vec3| {
        smallest_angle(faces[f as usize].map(|w| if w as usize == v { at } else { pos[w as usize] }))
    };
    // Reshaping, the input points each face covers (nearest to it): a move
    // that leaves them farther from the vertex's faces gives up coverage
    // the fit reached (a trunk's tip), which no later pass wins back.
    let mut covered: Vec<Vec<u32>> = vec![Vec::new(); if shape { faces.len() } else { 0 }];
    if shape {
        if let Ok(current) = Surface::new(&TriMesh { positions: pos.to_vec(), faces: faces.to_vec() }) {
            let hits: Vec<Option<usize>> =
                target.points.par_iter().map(|&r| current.closest_point(r).map(|c| c.face)).collect();
            for (i, h) in hits.into_iter().enumerate() {
                if let Some(f) = h {
                    covered[f].push(i as u32);
                }
            }
        }
    }
    let gap = |pos: &[Vec3], v: usize, at: Vec3| {
        let mut worst = 0.0f64;
        for &f in &incident[v] {
            for &i in &covered[f as usize] {
                let r = target.points[i as usize];
                let d = incident[v]
                    .iter()
                    .map(|&g| {
                        let [a, b, c] = faces[g as usize].map(|w| if w as usize == v { at } else { pos[w as usize] });
                        dist2(r, crate::mesh::geometry::interpolate(barycentric(r, a, b, c), a, b, c))
                    })
                    .fold(f64::INFINITY, f64::min);
                worst = worst.max(d);
            }
        }
        worst.sqrt()
    };
    let mut sliver: Vec<bool> = if shape {
        (0..faces.len() as u32).map(|f| min_angle(pos, f, usize::MAX, [0.0; 3]) < SLIVER_DEG).collect()
    } else {
        vec![false; faces.len()]
    };
    for _ in 0..rounds {
        let mut hot: Vec<u32> =
            faces.iter().enumerate().filter(|&(f, _)| mask[f] || sliver[f]).flat_map(|(_, t)| *t).collect();
        hot.retain(|&v| free[v as usize]);
        hot.sort_unstable();
        hot.dedup();
        let mut moved = false;
        // One vertex at a time (Gauss–Seidel): two neighbours moved at once
        // can each undo what the other's move was judged by.
        for &v in &hot {
            let v = v as usize;
            let before = incident[v].iter().filter(|&&f| mask[f as usize]).count();
            let worst = |at: Vec3| incident[v].iter().map(|&f| min_angle(pos, f, v, at)).fold(180.0, f64::min);
            let before_angle = if shape { worst(pos[v]) } else { 0.0 };
            let before_gap = if shape { gap(pos, v, pos[v]) } else { 0.0 };
            if before == 0 && !(shape && before_angle < SLIVER_DEG) {
                continue;
            }
            let ns: Vec<u32> = topo.neighbours(v as u32).collect();
            let view = target.view(patch[v]);
            let Some(c0) = view.closest_point(pos[v]) else { continue };
            let n0 = smooth(c0.face, c0.point);
            let m = scale(ns.iter().fold([0.0; 3], |s, &w| add(s, pos[w as usize])), 1.0 / ns.len().max(1) as f64);
            let len = ns.iter().map(|&w| dist2(pos[w as usize], pos[v]).sqrt()).sum::<f64>() / ns.len().max(1) as f64;
            let d = sub(m, pos[v]);
            let d = sub(d, scale(n0, dot(d, n0)));
            let mut best: Option<(usize, f64, Vec3, Vec3)> = None;
            let mut cands: Vec<Vec3> = [1.0, 0.5, 0.25].iter().map(|&st| add(pos[v], scale(d, st))).collect();
            // Each incident face's area along the surface normal at its
            // centre is linear in this corner, zero on the line through the
            // other two: upright on one side of it. The ring's kernel (where
            // all are upright) is found in the tangent plane; its centre is
            // one more candidate, which the umbrella's steps often miss
            // where the ring itself is skewed (a hoof's rim, a ribbon).
            let half_planes: Vec<(Vec3, Vec3)> = incident[v]
                .iter()
                .filter_map(|&f| {
                    let t = faces[f as usize];
                    let k = t.iter().position(|&w| w as usize == v)?;
                    let [b, c] = [t[(k + 1) % 3], t[(k + 2) % 3]].map(|w| pos[w as usize]);
                    let centre = scale(add(add(pos[v], b), c), 1.0 / 3.0);
                    let cp = target.surface.closest_point(centre)?;
                    let nf =
                        interpolated_normal(&input.positions, &input.faces, &target.vertex_normals, cp.face, cp.point);
                    // d(area·nf)/dx = (b − c) × nf, in the tangent plane.
                    let g = crate::mesh::geometry::cross(sub(b, c), nf);
                    let g = sub(g, scale(n0, dot(g, n0)));
                    let gl = dot(g, g).sqrt();
                    (gl > 0.0).then(|| (scale(g, 1.0 / gl), b))
                })
                .collect();
            cands.extend(chebyshev_centre(pos[v], n0, &half_planes, len));
            for t in cands {
                let own_side = |f: usize, q: Vec3| dot(smooth(f, q), n0) > 0.0;
                // A point already on the surface (a flat region) may give no
                // ray hit; its closest point is then itself.
                let hit = view
                    .line_hit(t, n0, 2.0 * len, own_side)
                    .map(|h| h.0)
                    .or_else(|| view.closest_point(t).filter(|c| own_side(c.face, c.point)).map(|c| c.point));
                let Some(h) = hit else { continue };
                let nh = normal_at(h);
                let after = incident[v].iter().filter(|&&f| folded(pos, &corner_normal, f, v, h, nh)).count();
                let angle = if shape { worst(h) } else { 0.0 };
                if shape && gap(pos, v, h) > before_gap + 0.02 * len {
                    continue;
                }
                if best.is_none_or(|(b, a, _, _)| after < b || (after == b && angle > a)) {
                    best = Some((after, angle, h, nh));
                }
            }
            if let Some((after, angle, at, nh)) = best {
                // Untangling, a move that keeps as many folds is taken too
                // (it may open the way to the next); reshaping, a move must
                // widen the worst angle around the vertex.
                let take = if shape {
                    after < before || (after == before && angle > before_angle + 0.1)
                } else {
                    after < before || (after == before && before > 0)
                };
                if take {
                    pos[v] = at;
                    corner_normal[v] = nh;
                    moved |= after < before || shape;
                    for &f in &incident[v] {
                        mask[f as usize] = folded(pos, &corner_normal, f, v, at, nh);
                        if shape {
                            sliver[f as usize] = min_angle(pos, f, usize::MAX, [0.0; 3]) < SLIVER_DEG;
                        }
                    }
                }
            }
        }
        if !moved {
            break;
        }
    }
}

/// The point of the plane through `origin` normal to `n` farthest inside
/// all half-planes `g·(x − b) ≥ 0` (unit `g` in the plane) and the square
/// of half-width `reach` around `origin`: the centre of the largest disc in
/// the kernel of a vertex's ring (kept near the vertex), where every face
/// around it is upright by the widest margin. The optimum of this 2-D
/// linear programme is where three constraints (sides, or the reach box)
/// are equally tight, so every triple is tried; the kernel of a ring has a
/// handful of sides. None when the half-planes are fewer than three.
fn chebyshev_centre(origin: Vec3, n: Vec3, half_planes: &[(Vec3, Vec3)], reach: f64) -> Option<Vec3> {
    let seed = if n[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let e1 = crate::mesh::geometry::normalize(sub(seed, scale(n, dot(seed, n))));
    let e2 = crate::mesh::geometry::cross(n, e1);
    // Rows a·u − c ≥ t in plane coordinates u, plus the reach box.
    let mut rows: Vec<([f64; 2], f64)> =
        half_planes.iter().map(|(g, b)| ([dot(*g, e1), dot(*g, e2)], dot(*g, sub(*b, origin)))).collect();
    if rows.len() < 3 {
        return None;
    }
    rows.extend([([1.0, 0.0], -reach), ([-1.0, 0.0], -reach), ([0.0, 1.0], -reach), ([0.0, -1.0], -reach)]);
    let det3 = |c: [[f64; 3]; 3]| {
        c[0][0] * (c[1][1] * c[2][2] - c[1][2] * c[2][1]) - c[0][1] * (c[1][0] * c[2][2] - c[1][2] * c[2][0])
            + c[0][2] * (c[1][0] * c[2][1] - c[1][1] * c[2][0])
    };
    let mut best: Option<(f64, [f64; 2])> = None;
    for i in 0..rows.len() {
        for j in i + 1..rows.len() {
            for k in j + 1..rows.len() {
                // a_r·u − t = c_r for r in {i, j, k}, by Cramer's rule.
                let m = [rows[i], rows[j], rows[k]];
                let a = m.map(|(g, _)| [g[0], g[1], -1.0]);
                let rhs = m.map(|(_, c)| c);
                let d = det3(a);
                if d.abs() < 1e-12 {
                    continue;
                }
                let col = |q: usize| {
                    let mut c = a;
                    for r in 0..3 {
                        c[r][q] = rhs[r];
                    }
                    det3(c) / d
                };
                let (u, t) = ([col(0), col(1)], col(2));
                let feasible = rows.iter().all(|(g, c)| g[0] * u[0] + g[1] * u[1] - c >= t - 1e-12);
                if feasible && best.is_none_or(|(bt, _)| t > bt) {
                    best = Some((t, u));
                }
            }
        }
    }
    best.map(|(_, u)| add(origin, add(scale(e1, u[0]), scale(e2, u[1]))))
}

fn nbrs_all(topo: &Topology, n: usize) -> Vec<Vec<u32>> {
    (0..n as u32).map(|v| topo.neighbours(v).collect()).collect()
}

/// Faces of `mesh` that face against the surface of `input` (folds),
/// measured as [`remesh`] reports them; for comparing another remesher's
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
fn folds(surface: &Surface, input: &TriMesh, input_normals: &[Vec3], [p, q, r]: [Vec3; 3]) -> bool {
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
fn corner_mask(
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
fn normal_at(surface: &Surface, input: &TriMesh, input_normals: &[Vec3], p: Vec3) -> Vec3 {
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
fn folds_at_corners([p, q, r]: [Vec3; 3], [a, b, c]: [Vec3; 3]) -> bool {
    dot(area_vector(p, q, r), add(add(a, b), c)) < 0.0
}

/// How many faces of `sr` are flipped (see [`folds`]).
fn flipped(surface: &Surface, input: &TriMesh, input_normals: &[Vec3], sr: &TriMesh) -> usize {
    flipped_mask(surface, input, input_normals, &sr.positions, &sr.faces).into_iter().filter(|&m| m).count()
}

/// Smallest angle, in degrees, of a face that [`sliver_faces`] does not
/// count. The published GALLOP templates have 33 / 157 / 19 faces under it
/// (horse / camel / elephant).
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
fn smallest_angle([a, b, c]: [Vec3; 3]) -> f64 {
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
/// direction, the caller's `original`).
fn measure(
    input: &TriMesh,
    original: &TriMesh,
    target: &Target,
    sr: &TriMesh,
    base: &TriMesh,
) -> Result<FitQuality, RemeshError> {
    let forward = target.surface.p2s(&sr.positions)?;
    let centres: Vec<Vec3> = sr
        .faces
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| sr.positions[v as usize]);
            scale(add(add(a, b), c), 1.0 / 3.0)
        })
        .collect();
    let face_centres = target.surface.p2s(&centres)?;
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
/// by lowest face id). `faces` are in [`refine`]'s order over `base_faces`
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
                group.iter().map(|&f| super::subdivide::patch_of_refined(f, base_faces)).collect();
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
    use crate::example::icosphere;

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

    /// A grid of `n × n` cells on the square `[-1, 1]²` mapped by `f`,
    /// appended to `m`.
    fn add_grid(m: &mut TriMesh, n: u32, f: impl Fn(f64, f64) -> Vec3) {
        let o = m.positions.len() as u32;
        for j in 0..=n {
            for i in 0..=n {
                m.positions.push(f(2.0 * i as f64 / n as f64 - 1.0, 2.0 * j as f64 / n as f64 - 1.0));
            }
        }
        let id = |i: u32, j: u32| o + j * (n + 1) + i;
        for j in 0..n {
            for i in 0..n {
                m.faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                m.faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
    }

    /// The closed cube `[-1, 1]³`, `n × n` cells a side, outward, welded by
    /// repair (the six grids share their border vertices by position).
    fn cube(n: u32) -> TriMesh {
        let mut m = TriMesh::default();
        add_grid(&mut m, n, |u, v| [u, v, 1.0]);
        add_grid(&mut m, n, |u, v| [v, u, -1.0]);
        add_grid(&mut m, n, |u, v| [1.0, u, v]);
        add_grid(&mut m, n, |u, v| [-1.0, v, u]);
        add_grid(&mut m, n, |u, v| [v, 1.0, u]);
        add_grid(&mut m, n, |u, v| [u, -1.0, v]);
        repair(&m).unwrap().mesh
    }

    /// A flat `n × n` grid on `[0, 1]²` at `z = 0`, facing `+z`.
    fn flat(n: u32) -> TriMesh {
        let mut m = TriMesh::default();
        add_grid(&mut m, n, |u, v| [(u + 1.0) / 2.0, (v + 1.0) / 2.0, 0.0]);
        m
    }

    /// A target that fits to the whole of `input` (no regions, no feature
    /// lines), for a mesh of `base_faces` patches.
    fn whole_surface(input: &TriMesh, base_faces: usize) -> Target<'_> {
        Target {
            surface: Surface::new(input).unwrap(),
            normals: face_normals(&input.positions, &input.faces),
            curves: None,
            segments: &[],
            points: &input.positions,
            vertex_normals: vertex_normals(&input.positions, &input.faces),
            input,
            regions: None,
            base_faces,
        }
    }

    /// The flat 4 × 4 grid with its centre vertex (0.5, 0.5) moved to `to`:
    /// the grid, that vertex and its grid place.
    fn grid_with_centre_at(to: Vec3) -> (TriMesh, usize, Vec3) {
        let mut grid = flat(4);
        let v = grid.positions.iter().position(|p| p[0] == 0.5 && p[1] == 0.5).unwrap();
        let home = grid.positions[v];
        grid.positions[v] = to;
        (grid, v, home)
    }

    /// Every vertex off the boundary is free to move.
    fn interior(topo: &Topology, vertices: usize) -> Vec<bool> {
        (0..vertices as u32).map(|w| !topo.is_boundary_vertex(w)).collect()
    }

    /// A vertex of a flat regular grid pushed past its neighbours folds
    /// faces; the untangle pass slides it (and the other corners of the
    /// folded faces) back towards their neighbours' means, which on a
    /// regular grid are their grid places, until nothing folds.
    #[test]
    fn untangle_slides_a_pushed_vertex_back_into_its_ring() {
        let input = flat(8);
        let (mut grid, v, home) = grid_with_centre_at([0.85, 0.55, 0.0]);
        let target = whole_surface(&input, grid.faces.len());
        let folds = |m: &TriMesh| flipped(&target.surface, &input, &target.vertex_normals, m);
        assert!(folds(&grid) >= 2, "the push folds faces: {}", folds(&grid));
        let mask = flipped_mask(&target.surface, &input, &target.vertex_normals, &grid.positions, &grid.faces);
        let mut near_fold = vec![false; grid.positions.len()];
        grid.faces
            .iter()
            .zip(&mask)
            .filter(|(_, &m)| m)
            .for_each(|(t, _)| t.iter().for_each(|&w| near_fold[w as usize] = true));
        let before = grid.positions.clone();
        let topo = grid.topology();
        let free = interior(&topo, grid.positions.len());
        untangle(&mut grid.positions, &grid.faces, &topo, &free, &target, UNTANGLE_ROUNDS, Aim::Untangle);
        assert_eq!(folds(&grid), 0);
        // Back inside its ring (the grid spacing is 0.25), on the plane.
        assert!(dist2(grid.positions[v], home) < 0.05f64.powi(2), "{:?}", grid.positions[v]);
        assert!(grid.positions.iter().all(|p| p[2].abs() < 1e-12));
        // Vertices of no folded face are left where they were.
        for (w, (p, q)) in grid.positions.iter().zip(&before).enumerate() {
            if !near_fold[w] {
                assert_eq!(p, q, "vertex {w} moved");
            }
        }
    }

    /// A vertex of a flat grid moved next to the far side of its ring
    /// folds nothing but makes a sliver (an angle of 1.9 degrees); the
    /// reshaping pass moves it back towards its neighbours' mean, and
    /// leaves every vertex of no sliver face where it was.
    #[test]
    fn reshaping_widens_a_sliver_without_folding() {
        let input = flat(8);
        let (mut grid, v, home) = grid_with_centre_at([0.6, 0.745, 0.0]);
        let target = whole_surface(&input, grid.faces.len());
        let folds = |m: &TriMesh| flipped(&target.surface, &input, &target.vertex_normals, m);
        assert_eq!(folds(&grid), 0);
        assert!(sliver_faces(&grid) >= 1);
        let before = grid.positions.clone();
        let topo = grid.topology();
        let free = interior(&topo, grid.positions.len());
        // The untangle alone leaves it: nothing folds.
        untangle(&mut grid.positions, &grid.faces, &topo, &free, &target, UNTANGLE_ROUNDS, Aim::Untangle);
        assert_eq!(grid.positions, before);
        untangle(&mut grid.positions, &grid.faces, &topo, &free, &target, UNTANGLE_ROUNDS, Aim::Reshape);
        assert_eq!(folds(&grid), 0);
        assert_eq!(sliver_faces(&grid), 0);
        assert!(dist2(grid.positions[v], home) < 0.1f64.powi(2), "{:?}", grid.positions[v]);
        assert!(grid.positions.iter().all(|p| p[2].abs() < 1e-12));
        let ring: Vec<u32> = topo.neighbours(v as u32).collect();
        for (w, (p, q)) in grid.positions.iter().zip(&before).enumerate() {
            if w != v && !ring.contains(&(w as u32)) {
                assert_eq!(p, q, "vertex {w} moved");
            }
        }
    }

    /// The largest disc inside the triangle x ≥ 0, y ≥ 0, 3x + 4y ≤ 12
    /// is its incircle: radius (3 + 4 − 5) / 2 = 1, centre (1, 1). Inside
    /// the unit square it is the square's centre; with a reach of 0.2 the
    /// box [−0.2, 0.2]² around the origin is part of the region, whose
    /// largest disc is then centred at (0.1, 0.1).
    #[test]
    fn chebyshev_centre_is_the_centre_of_the_largest_inscribed_disc() {
        let z = [0.0, 0.0, 1.0];
        let o = [0.0; 3];
        let triangle = [([1.0, 0.0, 0.0], o), ([0.0, 1.0, 0.0], o), ([-0.6, -0.8, 0.0], [4.0, 0.0, 0.0])];
        let c = chebyshev_centre(o, z, &triangle, 10.0).unwrap();
        assert!(dist2(c, [1.0, 1.0, 0.0]) < 1e-20, "{c:?}");
        let square = [
            ([1.0, 0.0, 0.0], o),
            ([0.0, 1.0, 0.0], o),
            ([-1.0, 0.0, 0.0], [1.0, 1.0, 0.0]),
            ([0.0, -1.0, 0.0], [1.0, 1.0, 0.0]),
        ];
        let c = chebyshev_centre(o, z, &square, 10.0).unwrap();
        assert!(dist2(c, [0.5, 0.5, 0.0]) < 1e-20, "{c:?}");
        let c = chebyshev_centre(o, z, &square, 0.2).unwrap();
        assert!(dist2(c, [0.1, 0.1, 0.0]) < 1e-20, "{c:?}");
        assert!(chebyshev_centre(o, z, &square[..2], 10.0).is_none());
    }

    fn check_map_reproduces(r: &Remeshed, input: &TriMesh) {
        assert_eq!(r.map.apply(input).unwrap(), r.mesh);
    }

    #[test]
    fn open_cylinder_keeps_both_boundary_loops() {
        use std::f64::consts::TAU;
        let (around, along) = (48u32, 16u32);
        let mut m = TriMesh::default();
        for j in 0..=along {
            for i in 0..around {
                let a = TAU * i as f64 / around as f64;
                m.positions.push([a.cos(), a.sin(), 2.0 * j as f64 / along as f64]);
            }
        }
        let id = |i: u32, j: u32| j * around + i % around;
        for j in 0..along {
            for i in 0..around {
                m.faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                m.faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        let r = remesh(&m, &RemeshOptions { level: 3, base_faces: 48, ..Default::default() }).unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        let topo = r.mesh.topology();
        let boundary: Vec<[u32; 2]> = topo.boundary_edges().collect();
        // Every boundary vertex lies on one of the two rims, and both rims
        // are there.
        let mut rims = [0usize; 2];
        for &v in boundary.iter().flatten() {
            let p = r.mesh.positions[v as usize];
            assert!(p[2].abs() < 1e-9 || (p[2] - 2.0).abs() < 1e-9, "boundary vertex off the rims: {p:?}");
            rims[(p[2] > 1.0) as usize] += 1;
        }
        assert!(rims[0] > 0 && rims[1] > 0);
        // On the surface: radius within the chord sag of the 48-gon.
        for p in &r.mesh.positions {
            let radius = (p[0] * p[0] + p[1] * p[1]).sqrt();
            assert!(radius <= 1.0 + 1e-9 && radius > (TAU / 96.0).cos() - 1e-9, "radius {radius}");
        }
        assert!(r.quality.reverse.mean < 1e-4, "{:?}", r.quality.reverse);
        assert_eq!(r.quality.flipped_faces, 0);
        assert!(r.quality.fold_sites.is_empty());
        check_map_reproduces(&r, &m);
    }

    #[test]
    fn two_pieces_stay_two_pieces() {
        let a = icosphere(3);
        let mut m = a.clone();
        let k = m.positions.len() as u32;
        m.positions.extend(a.positions.iter().map(|p| [p[0] + 3.0, p[1], p[2]]));
        m.faces.extend(a.faces.iter().map(|t| t.map(|v| v + k)));
        let r = remesh(&m, &RemeshOptions { level: 2, base_faces: 60, ..Default::default() }).unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        assert_eq!(r.repair.pieces, vec![a.faces.len(), a.faces.len()]);
        let pieces = crate::mesh::repair::pieces(&r.base);
        assert_eq!(pieces.iter().max(), Some(&1), "two pieces in the base mesh");
        // Each sphere gets about half the patches.
        let first = pieces.iter().filter(|&&p| p == 0).count();
        assert!((20..=40).contains(&first), "{first} of {}", pieces.len());
        for p in &r.mesh.positions {
            let c = if p[0] > 1.5 { 3.0 } else { 0.0 };
            let radius = ((p[0] - c).powi(2) + p[1] * p[1] + p[2] * p[2]).sqrt();
            assert!((radius - 1.0).abs() < 1e-2, "radius {radius}");
        }
        assert_eq!(r.quality.flipped_faces, 0);
        check_map_reproduces(&r, &m);
    }

    #[test]
    fn box_creases_and_corners_survive() {
        let m = cube(8);
        let r = remesh(&m, &RemeshOptions { level: 2, base_faces: 48, ..Default::default() }).unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        // The 8 corners are base vertices.
        for c in 0..8 {
            let corner = [c & 1, (c >> 1) & 1, (c >> 2) & 1].map(|b| if b == 1 { 1.0 } else { -1.0 });
            assert!(r.base.positions.iter().any(|&p| dist2(p, corner) < 1e-18), "corner {corner:?} lost");
        }
        // Every vertex on the cube; points along the 12 edges are on the
        // semi-regular surface (a rounded crease would miss them).
        for p in &r.mesh.positions {
            let m = p.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            assert!((m - 1.0).abs() < 1e-9, "off the cube: {p:?}");
        }
        let sr = Surface::new(&r.mesh).unwrap();
        for axis in 0..3 {
            for (s1, s2) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                for t in [-0.75, -0.3, 0.1, 0.6] {
                    let mut p = [0.0; 3];
                    p[axis] = t;
                    p[(axis + 1) % 3] = s1;
                    p[(axis + 2) % 3] = s2;
                    let d = sr.closest_point(p).unwrap().squared_distance;
                    assert!(d < 1e-12, "edge point {p:?} is {:.2e} off the remeshed box", d.sqrt());
                }
            }
        }
        assert_eq!(r.quality.flipped_faces, 0);
        assert!(r.quality.reverse.max < 1e-12, "{:?}", r.quality.reverse);
        check_map_reproduces(&r, &m);
    }

    #[test]
    fn slivers_are_handled() {
        // A flat plate where every fourth cell diagonal carries a vertex a
        // hair off its midpoint, so each such cell is two slivers.
        let mut m = TriMesh::default();
        add_grid(&mut m, 12, |u, v| [u, v, 0.0]);
        let faces = std::mem::take(&mut m.faces);
        for (f, t) in faces.iter().enumerate() {
            if f % 8 == 0 {
                let (a, c) = (m.positions[t[0] as usize], m.positions[t[2] as usize]);
                let mid = [0.5 * (a[0] + c[0]) + 1e-7, 0.5 * (a[1] + c[1]), 0.0];
                let x = m.positions.len() as u32;
                m.positions.push(mid);
                m.faces.push([t[0], t[1], x]);
                m.faces.push([t[1], t[2], x]);
                // The neighbour across the diagonal a-c is face f + 1.
            } else if f % 8 == 1 {
                let x = m.positions.len() as u32 - 1;
                m.faces.push([t[0], x, t[2]]);
                m.faces.push([x, t[1], t[2]]);
            } else {
                m.faces.push(*t);
            }
        }
        m.validate().unwrap();
        let r = remesh(&m, &RemeshOptions { level: 3, base_faces: 20, ..Default::default() }).unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        assert!(r.mesh.positions.iter().all(|p| p[2].abs() < 1e-12), "plate stays flat");
        assert_eq!(r.quality.flipped_faces, 0);
        assert!(r.quality.base_angles_deg[0] > 10.0, "{:?}", r.quality.base_angles_deg);
        assert!(r.quality.reverse.max < 1e-12);
        check_map_reproduces(&r, &m);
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

    #[test]
    fn sphere_remeshes_to_a_sphere() {
        let input = icosphere(4);
        let opts = RemeshOptions { level: 3, base_faces: 40, ..Default::default() };
        let r = remesh(&input, &opts).unwrap();
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        assert!((38..=42).contains(&r.base.faces.len()));
        assert_eq!(r.semireg.num_patches(), r.base.faces.len());
        for p in &r.mesh.positions {
            let radius = dot(*p, *p).sqrt();
            assert!((radius - 1.0).abs() < 2e-3, "radius {radius}");
        }
        assert!(r.quality.reverse.mean < 1e-5, "{:?}", r.quality.reverse);
        assert_eq!(r.quality.flipped_faces, 0);
        assert!(r.quality.angles_deg[0] > 15.0, "{:?}", r.quality.angles_deg);
        assert_eq!(r.quality.sliver_faces, 0);
        // The map reproduces the fitted mesh on the input itself.
        let again = r.map.apply(&input).unwrap();
        assert_eq!(again, r.mesh);
    }
}
