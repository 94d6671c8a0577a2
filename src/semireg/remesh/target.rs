//! What the semi-regular vertices are projected onto: the input surface,
//! its feature lines (boundaries and creases), and per patch the region of
//! the input that patch stands for.

use rayon::prelude::*;

use crate::mesh::geometry::{add, barycentric, dot, scale, sub, Vec3};
use crate::mesh::{Curves, Surface, TriMesh};
use crate::semireg::regions::{Regions, View};

/// What a vertex is projected onto, built once per [`remesh`](super::remesh()).
pub(super) struct Target<'a> {
    /// The whole input surface, for closest points and ray casts.
    pub(super) surface: Surface,
    /// Unit face normals of the input: a projection onto a face whose
    /// normal points away from the vertex's is refused.
    pub(super) normals: Vec<Vec3>,
    /// Unit vertex normals of the input (area-weighted), for the fold test.
    pub(super) vertex_normals: Vec<Vec3>,
    /// The feature lines (boundaries and kept creases) as polylines, for
    /// vertices on a feature base edge; `None` when there are none.
    pub(super) curves: Option<Curves>,
    /// The feature lines' segments as input vertex pairs, indexed like
    /// [`Curves::closest_point`]'s segment.
    pub(super) segments: &'a [[u32; 2]],
    /// The input's vertices, for the reverse pull.
    pub(super) points: &'a [Vec3],
    /// The (repaired) input mesh.
    pub(super) input: &'a TriMesh,
    /// Per base face, the input its vertices are fitted to (`None`: the
    /// whole surface for all).
    pub(super) regions: Option<Regions>,
    /// Faces of the base mesh, so patches are `0..base_faces`.
    pub(super) base_faces: usize,
}

impl Target<'_> {
    /// The surface a vertex of `patch` is fitted to (see [`Regions`]).
    pub(super) fn view(&self, patch: u32) -> View<'_> {
        self.regions.as_ref().and_then(|r| r.part(patch)).unwrap_or(View::All(&self.surface))
    }

    /// Projection of `p` for a vertex of `patch` with normal `n`, `None`
    /// when it would land on a face that faces away.
    pub(super) fn project(&self, p: Vec3, n: Vec3, on_feature: bool, patch: u32) -> Option<Vec3> {
        if on_feature {
            if let Some(c) = &self.curves {
                return Some(c.closest_point(p).0);
            }
        }
        let c = self.view(patch).closest_point(p)?;
        (n == [0.0; 3] || dot(self.normals[c.face], n) >= 0.0).then_some(c.point)
    }

    /// Where a new midpoint `p` with normal `n`, on an edge of length `len`,
    /// first lands: the nearest surface point along its normal line that
    /// faces the same way (the chord of a convex or concave region is
    /// crossed straight, with no sideways slide), else the closest point.
    pub(super) fn place(&self, p: Vec3, n: Vec3, len: f64, on_feature: bool, patch: u32) -> Option<Vec3> {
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
    pub(super) fn snap(&self, p: Vec3, n: Vec3, len: f64, patch: u32) -> Option<(Vec3, usize)> {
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
    pub(super) fn reverse_pull(&self, pos: &[Vec3], faces: &[[u32; 3]]) -> Vec<(Vec3, f64)> {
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
