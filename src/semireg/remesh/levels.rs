//! Subdividing the base mesh and fitting it to the input, one level at a
//! time (step 3 of [`remesh`](super::remesh())).
//!
//! At each level the new midpoints are placed on the input surface, then
//! relaxed a few times: each vertex moves half-way to the mean of its
//! neighbours and is projected again. A vertex on a base edge only sees its
//! two neighbours along that edge in this relaxation; a vertex on a boundary
//! or crease base edge is projected onto the input's feature lines, not the
//! surface, so boundaries and creases are reproduced exactly. Fitting level
//! by level keeps each projection short: the coarse level already lies on
//! the surface, so a point does not jump to a nearby sheet (the other leg).
//! A projection onto a face facing away from the vertex's normal is refused
//! for that step for the same reason.
//!
//! From level 2 on, a global least-squares fit (`semireg::fit`) follows the
//! relaxation: it spaces the vertices evenly over the whole mesh, base
//! vertices (off feature lines) and patch borders included, so that a
//! sliver of the base mesh does not make `4^level` sliver faces, and it
//! pulls the mesh over the input's extremities. The fitted vertices are put
//! back on the surface along their normal lines, and what still folds is
//! untangled (`untangle.rs`) before the next level quadruples it.

use rayon::prelude::*;

use super::target::Target;
use super::untangle::{untangle, Aim, RESHAPE_ROUNDS, UNTANGLE_ROUNDS};
use crate::mesh::geometry::{add, dist2, dot, mean_edge_lengths, scale, sub, vertex_normals, Vec3};
use crate::mesh::refine::refine;
use crate::mesh::{Topology, TriMesh};
use crate::semireg::fit::{fit_global, FitTarget, FitWeights};
use crate::semireg::regions::vertex_patches;

/// Where a vertex of the refined mesh lies on the base mesh, which decides
/// what it may move along.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Kind {
    /// A base vertex (ids `0..V0`).
    Base,
    /// On base edge `e` (index into the base topology's edges).
    Edge(u32),
    /// Inside a base face.
    Inner,
}

/// Fit–snap–untangle passes at the last level, where no later level pulls
/// back what an untangle gave up.
const FINAL_PASSES: u32 = 3;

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

/// What [`fit_levels`] returns: the fitted positions and faces of the
/// semi-regular mesh, each vertex's [`Kind`], and per base edge whether it
/// is a feature line.
type Fitted = (Vec<Vec3>, Vec<[u32; 3]>, Vec<Kind>, Vec<bool>);

/// Refines `base` `level` times, fitting each level to `target` with
/// `iterations` relaxation steps; `feature_edges` are the base edges on the
/// input's feature lines, sorted.
pub(super) fn fit_levels(
    base: &TriMesh,
    feature_edges: &[[u32; 2]],
    level: u32,
    iterations: u32,
    target: &Target,
) -> Fitted {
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
        // relaxation: starting the fit there does not change the
        // reconstruction measurably, so the coarsest level is spared its
        // cost.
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
                // widen their angles (only then: reshaping after every pass
                // lets the passes after it lose extremities or add folds).
                // The reshaped faces give the untangle new room, so one more
                // untangle and reshape follow.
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
