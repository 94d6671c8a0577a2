//! Padded patches: what the network reads for every base face.
//!
//! A padded patch stores the patch grid plus two rings of nodes beyond it,
//! in the published layout ([`PaddedLayout`]). Every stored node is resolved
//! once, here, to one mesh vertex, so extracting the patches of a timestep
//! is a single gather over a precomputed table ([`PatchSet::gather`]).
//!
//! # How padding nodes are resolved
//!
//! A padding node has negative weights on the patch's base face `(f0, f1, f2)`.
//!
//! - **Across an edge** (one weight `-m`, the other two `>= m`): the node lies
//!   in the base face across that edge, whose patch grid gives the vertex
//!   exactly (weights `w_b - m`, `w_c - m` and `m` on its far corner).
//! - **Around a corner** (the rest: within distance 2 of a base vertex `c`,
//!   outside the patch and its two edge neighbours): the lattice expects `c`
//!   to have valence 6, so it offers three 60-degree sectors beyond the edge
//!   neighbours. The mesh offers the `d - 3` sectors of the other base faces
//!   around `c` (valence `d`). Lattice angles in that free arc are mapped
//!   linearly onto the mesh's free arc and rounded to the nearest vertex of
//!   the same ring (distance 1 or 2 from `c`). At valence 6 this is the exact
//!   regular continuation; at valence 5 the two ring-1 nodes share the one
//!   vertex there; at valence 7 one ring-1 vertex is skipped; at valence 3
//!   the free arc collapses onto the edge between the two edge neighbours.
//! - **No neighbour** (a boundary edge, or a corner fan that opens onto the
//!   boundary): the node takes the value of the nearest boundary vertex: the
//!   patch's own edge node at the same position along the edge (for ring 1
//!   the one nearer the edge's midpoint), or the vertex on the boundary ray
//!   of the fan at the same distance from the corner.
//!
//! The same rules apply in every rotation, so a padding node resolves to the
//! same vertex whichever corner the rotation puts first.

use super::lattice::{distance_outside, PaddedLayout};
use super::{SemiRegError, SemiRegular};

/// One of the three orientations of a patch: rotation `r` makes base corner
/// `f_r` the layout's `f0` (120 degrees per step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Rotation(u8);

impl Rotation {
    /// The three rotations, 0, 120 and 240 degrees.
    pub const ALL: [Rotation; 3] = [Rotation(0), Rotation(1), Rotation(2)];

    /// Rotation `r`, if `r` is 0, 1 or 2.
    pub fn new(r: u8) -> Option<Self> {
        (r < 3).then_some(Rotation(r))
    }

    /// The rotation as 0, 1 or 2, for tables indexed by rotation.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// Where the value of a stored node comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PadSource {
    /// A node of the patch grid itself.
    Patch,
    /// The regular continuation into a neighbouring patch (exact).
    Neighbour,
    /// A corner node at a base vertex of valence other than 6 (mapped).
    Irregular,
    /// No neighbour there: the nearest boundary vertex's value.
    Boundary,
}

/// A corner fan of base faces around base vertex `c`, starting at the patch's
/// face and walking across the edge `(c, p1)` (forward) and `(c, p0)` (back).
struct Fan {
    closed: bool,
    fwd_faces: Vec<usize>,
    fwd_rays: Vec<u32>,
    back_faces: Vec<usize>,
    back_rays: Vec<u32>,
}

/// Lattice directions from a corner, as offsets of (corner, p0, p1) weights,
/// counter to the patch: 0 towards p0, 1 towards p1, 2..5 beyond.
const DIRECTIONS: [[i32; 3]; 6] = [[-1, 1, 0], [-1, 0, 1], [0, -1, 1], [1, -1, 0], [1, 0, -1], [0, 1, -1]];

impl SemiRegular {
    /// The base face across base edge `{a, b}` from face `f` (lowest index
    /// when the edge is non-manifold), if any.
    fn across(&self, f: usize, a: u32, b: u32) -> Option<usize> {
        self.base_topology.faces_on_edge(a, b).iter().map(|&g| g as usize).find(|&g| g != f)
    }

    fn third(&self, g: usize, a: u32, b: u32) -> u32 {
        *self.base_faces[g].iter().find(|&&x| x != a && x != b).expect("face has three distinct corners")
    }

    fn fan(&self, f0: usize, c: u32, p0: u32, p1: u32) -> Fan {
        let mut visited = vec![f0];
        let mut walk = |start: u32, stop: u32| {
            let (mut faces, mut rays, mut closed) = (Vec::new(), Vec::new(), false);
            let (mut cur, mut ray) = (f0, start);
            while let Some(g) = self.across(cur, c, ray) {
                if g == f0 {
                    closed = ray == stop;
                    break;
                }
                if visited.contains(&g) {
                    break;
                }
                visited.push(g);
                ray = self.third(g, c, ray);
                faces.push(g);
                rays.push(ray);
                cur = g;
            }
            (faces, rays, closed)
        };
        let (fwd_faces, fwd_rays, closed) = walk(p1, p0);
        let (back_faces, back_rays) = if closed {
            (Vec::new(), Vec::new())
        } else {
            let (f, r, _) = walk(p0, p1);
            (f, r)
        };
        Fan { closed, fwd_faces, fwd_rays, back_faces, back_rays }
    }

    /// Mesh vertex at distance `rho` from corner `c` and angle `q / rho`
    /// (in sectors, 0 = ray towards p0) around the fan.
    fn fan_vertex(&self, fan: &Fan, f0: usize, [c, p0, p1]: [u32; 3], rho: i32, q: i32) -> u32 {
        let n = self.side() as i32;
        let ray = |m: i32| -> u32 {
            match m {
                0 => p0,
                1 => p1,
                m if m >= 2 => fan.fwd_rays[(m - 2) as usize],
                m => fan.back_rays[(-m - 1) as usize],
            }
        };
        let face = |m: i32| -> usize {
            match m {
                0 => f0,
                m if m >= 1 => fan.fwd_faces[(m - 1) as usize],
                m => fan.back_faces[(-m - 1) as usize],
            }
        };
        let (mut m, mut r) = if fan.closed {
            let d = fan.fwd_faces.len() as i32 + 1;
            let q = q.rem_euclid(d * rho);
            (q / rho, q % rho)
        } else {
            (q.div_euclid(rho), q.rem_euclid(rho))
        };
        if !fan.closed && m == fan.fwd_faces.len() as i32 + 1 && r == 0 {
            // The last forward ray has no wedge after it: read it from the wedge before.
            m -= 1;
            r = rho;
        }
        self.vertex_by_corner(face(m), [(c, n - rho), (ray(m), rho - r), (ray(m + 1), r)])
    }

    /// The mesh vertex that fills the node with weights `w` (which may be
    /// negative, within distance 2) of patch `f`, and where it comes from.
    pub fn resolve(&self, f: usize, w: [i32; 3]) -> (u32, PadSource) {
        let n = self.side() as i32;
        let corners = self.base_faces[f];
        let neg: Vec<usize> = (0..3).filter(|&a| w[a] < 0).collect();
        if neg.is_empty() {
            return (self.vertex(f, w), PadSource::Patch);
        }
        if let [a] = neg[..] {
            let (b, c, m) = ((a + 1) % 3, (a + 2) % 3, -w[a]);
            if w[b] >= m && w[c] >= m {
                let (fb, fc) = (corners[b], corners[c]);
                return match self.across(f, fb, fc) {
                    Some(g) => {
                        let x = self.third(g, fb, fc);
                        (self.vertex_by_corner(g, [(fb, w[b] - m), (fc, w[c] - m), (x, m)]), PadSource::Neighbour)
                    }
                    None => {
                        let mut e = [0i32; 3];
                        if m == 2 {
                            (e[b], e[c]) = (w[b] - 1, w[c] - 1);
                        } else if w[b] > w[c] {
                            (e[b], e[c]) = (w[b] - 1, w[c]);
                        } else {
                            (e[b], e[c]) = (w[b], w[c] - 1);
                        }
                        (self.vertex(f, e), PadSource::Boundary)
                    }
                };
            }
        }
        // Around a corner: the weight above n marks it.
        let k = (0..3).max_by_key(|&a| w[a]).expect("three weights");
        let (k0, k1) = ((k + 1) % 3, (k + 2) % 3);
        let o = [w[k] - n, w[k0], w[k1]];
        let rho = o.iter().map(|x| x.abs()).max().expect("three offsets");
        let theta = (0..6i32)
            .flat_map(|s| (0..rho).map(move |b| (s, b)))
            .find(|&(s, b)| {
                let (d0, d1) = (DIRECTIONS[s as usize], DIRECTIONS[((s + 1) % 6) as usize]);
                (0..3).all(|i| (rho - b) * d0[i] + b * d1[i] == o[i])
            })
            .map(|(s, b)| s * rho + b)
            .expect("every lattice offset lies in one sector");
        let ids = [corners[k], corners[k0], corners[k1]];
        let fan = self.fan(f, ids[0], ids[1], ids[2]);
        let (q, source) = if fan.closed {
            let d = fan.fwd_faces.len() as i32 + 1;
            if d < 3 {
                (2 * rho, PadSource::Irregular)
            } else {
                // Free arc [2, 5] of the lattice onto [2, d - 1] of the mesh;
                // exact integers, and no ties (see the module docs).
                let num = (theta - 2 * rho) * (d - 3);
                let q = 2 * rho + (2 * num + 3).div_euclid(6);
                (q, if d == 6 { PadSource::Neighbour } else { PadSource::Irregular })
            }
        } else {
            let (a, b) = (fan.fwd_faces.len() as i32, fan.back_faces.len() as i32);
            if theta <= (a + 1) * rho {
                (theta, PadSource::Neighbour)
            } else if theta - 6 * rho >= -b * rho {
                (theta - 6 * rho, PadSource::Neighbour)
            } else {
                let (da, db) = (theta - (a + 1) * rho, (6 - b) * rho - theta);
                (if da <= db { (a + 1) * rho } else { -b * rho }, PadSource::Boundary)
            }
        };
        debug_assert!(distance_outside(w) <= 2);
        (self.fan_vertex(&fan, f, ids, rho, q), source)
    }
}

/// `|P_i|` for every mesh vertex: the number of patches whose grid holds it
/// (1 inside a patch, 2 on a manifold base edge, the valence at a base vertex).
pub fn multiplicity(sr: &SemiRegular) -> Vec<u32> {
    let mut m = vec![0u32; sr.num_vertices()];
    for &v in &sr.grids {
        m[v as usize] += 1;
    }
    m
}

/// The padded patches of one semi-regular mesh in one rotation: gather
/// tables from mesh vertices to the network's input layout, and back.
#[derive(Debug, Clone)]
pub struct PatchSet {
    layout: PaddedLayout,
    rotation: Rotation,
    num_vertices: usize,
    /// `patches * layout.len()` vertex ids, stored order.
    padded: Vec<u32>,
    /// `patches * grid_len` vertex ids: the unpadded stored positions, in stored order.
    unpadded: Vec<u32>,
    sources: Vec<PadSource>,
    multiplicity: Vec<u32>,
}

impl PatchSet {
    /// Resolves every stored node of every patch of `sr` in `rotation`.
    pub fn new(sr: &SemiRegular, rotation: Rotation) -> Self {
        let layout = PaddedLayout::new(sr.level());
        let r = rotation.index();
        let mut padded = Vec::with_capacity(sr.num_patches() * layout.len());
        let mut sources = Vec::with_capacity(padded.capacity());
        for f in 0..sr.num_patches() {
            for u in layout.cells() {
                // Layout corner m is base corner (m + r) mod 3.
                let mut w = [0i32; 3];
                for m in 0..3 {
                    w[(m + r) % 3] = u[m];
                }
                let (v, s) = sr.resolve(f, w);
                padded.push(v);
                sources.push(s);
            }
        }
        let unpadded = padded
            .chunks_exact(layout.len())
            .flat_map(|p| layout.unpadded_slots().iter().map(move |&s| p[s as usize]))
            .collect();
        Self {
            multiplicity: multiplicity(sr),
            layout,
            rotation,
            num_vertices: sr.num_vertices(),
            padded,
            unpadded,
            sources,
        }
    }

    /// The stored layout shared by all patches.
    pub fn layout(&self) -> &PaddedLayout {
        &self.layout
    }

    /// The rotation these tables are for.
    pub fn rotation(&self) -> Rotation {
        self.rotation
    }

    /// Number of patches.
    pub fn num_patches(&self) -> usize {
        self.padded.len() / self.layout.len()
    }

    /// Stored nodes per padded patch (267 at level 4).
    pub fn padded_len(&self) -> usize {
        self.layout.len()
    }

    /// Grid nodes per patch (153 at level 4).
    pub fn unpadded_len(&self) -> usize {
        self.layout.unpadded_slots().len()
    }

    /// Mesh vertex ids of the stored nodes of patch `p`, in network input order.
    pub fn padded(&self, p: usize) -> &[u32] {
        let l = self.layout.len();
        &self.padded[p * l..(p + 1) * l]
    }

    /// Mesh vertex ids of the grid nodes of patch `p`, in stored order.
    pub fn unpadded(&self, p: usize) -> &[u32] {
        let l = self.unpadded_len();
        &self.unpadded[p * l..(p + 1) * l]
    }

    /// Where each stored node of patch `p` takes its value from.
    pub fn sources(&self, p: usize) -> &[PadSource] {
        let l = self.layout.len();
        &self.sources[p * l..(p + 1) * l]
    }

    /// `|P_i|` per mesh vertex (see [`multiplicity`]).
    pub fn multiplicity(&self) -> &[u32] {
        &self.multiplicity
    }

    /// Per stored node of every patch, the surface-aware loss weight
    /// `1 / |P_i|` of its vertex, and 0 on padding: `patches * padded_len`.
    pub fn loss_weights(&self) -> Vec<f32> {
        let l = self.layout.len();
        let mut out = vec![0f32; self.padded.len()];
        for (p, chunk) in out.chunks_exact_mut(l).enumerate() {
            for &s in self.layout.unpadded_slots() {
                let v = self.padded[p * l + s as usize];
                chunk[s as usize] = 1.0 / self.multiplicity[v as usize] as f32;
            }
        }
        out
    }

    fn check(what: &'static str, got: usize, expected: usize) -> Result<(), SemiRegError> {
        if got == expected {
            Ok(())
        } else {
            Err(SemiRegError::Length { what, got, expected })
        }
    }

    /// Gathers per-vertex values (`vertices * channels`, row-major) into
    /// padded patches, `out` = `patches * padded_len * channels`.
    pub fn gather(&self, values: &[f32], channels: usize, out: &mut [f32]) -> Result<(), SemiRegError> {
        Self::check("per-vertex values", values.len(), self.num_vertices * channels)?;
        Self::check("padded patch buffer", out.len(), self.padded.len() * channels)?;
        if channels == 3 {
            // The common case (positions): fixed-size copies the compiler unrolls.
            for (o, &v) in out.chunks_exact_mut(3).zip(&self.padded) {
                let v = 3 * v as usize;
                o.copy_from_slice(&values[v..v + 3]);
            }
        } else {
            for (o, &v) in out.chunks_exact_mut(channels).zip(&self.padded) {
                let v = channels * v as usize;
                o.copy_from_slice(&values[v..v + channels]);
            }
        }
        Ok(())
    }

    /// [`PatchSet::gather`], then translates each patch to zero mean over its
    /// stored nodes; `means` receives `patches * channels` means.
    pub fn gather_centred(
        &self,
        values: &[f32],
        channels: usize,
        out: &mut [f32],
        means: &mut [f32],
    ) -> Result<(), SemiRegError> {
        self.gather(values, channels, out)?;
        Self::check("patch means buffer", means.len(), self.num_patches() * channels)?;
        let l = self.layout.len();
        let inv = 1.0 / l as f32;
        for (patch, mean) in out.chunks_exact_mut(l * channels).zip(means.chunks_exact_mut(channels)) {
            if channels == 3 {
                // Positions: a fixed-width accumulator keeps this a tight loop.
                let mut m = [0f32; 3];
                for node in patch.chunks_exact(3) {
                    m[0] += node[0];
                    m[1] += node[1];
                    m[2] += node[2];
                }
                let m = m.map(|x| x * inv);
                for node in patch.chunks_exact_mut(3) {
                    node[0] -= m[0];
                    node[1] -= m[1];
                    node[2] -= m[2];
                }
                mean.copy_from_slice(&m);
            } else {
                mean.fill(0.0);
                for node in patch.chunks_exact(channels) {
                    mean.iter_mut().zip(node).for_each(|(m, x)| *m += x);
                }
                mean.iter_mut().for_each(|m| *m *= inv);
                for node in patch.chunks_exact_mut(channels) {
                    node.iter_mut().zip(mean.iter()).for_each(|(x, m)| *x -= m);
                }
            }
        }
        Ok(())
    }

    /// Appends per-patch values in stored order (`patches * padded_len *
    /// channels`) to `out` in the network's node order (`patches * nodes *
    /// channels`, see [`PaddedLayout::network_map`]).
    pub fn to_network_order(&self, stored: &[f32], channels: usize, out: &mut Vec<f32>) {
        let (l, map) = (self.layout.len(), self.layout.network_map());
        out.reserve(self.num_patches() * map.len() * channels);
        for patch in stored.chunks_exact(l * channels) {
            for &s in map {
                let s = s as usize * channels;
                out.extend_from_slice(&patch[s..s + channels]);
            }
        }
    }

    /// Per-patch values on the grid nodes (`patches * unpadded_len *
    /// channels`, stored order) back to one value per mesh vertex, averaging
    /// over the patches that share a vertex. `out` = `vertices * channels`.
    pub fn reassemble(&self, values: &[f32], channels: usize, out: &mut [f32]) -> Result<(), SemiRegError> {
        Self::check("per-patch grid values", values.len(), self.unpadded.len() * channels)?;
        Self::check("per-vertex buffer", out.len(), self.num_vertices * channels)?;
        // Accumulate in f64: the sum of |P_i| copies of an f32 is then exact,
        // so reassembling identical values gives them back bit for bit.
        let mut acc = vec![0f64; out.len()];
        for (x, &v) in values.chunks_exact(channels).zip(&self.unpadded) {
            let o = &mut acc[channels * v as usize..channels * (v as usize + 1)];
            for (a, &b) in o.iter_mut().zip(x) {
                *a += b as f64;
            }
        }
        for ((o, a), &m) in out.chunks_exact_mut(channels).zip(acc.chunks_exact(channels)).zip(&self.multiplicity) {
            for (o, &a) in o.iter_mut().zip(a) {
                *o = if m > 0 { (a / m as f64) as f32 } else { 0.0 };
            }
        }
        Ok(())
    }

    /// [`PatchSet::reassemble`] from full padded patches (`patches *
    /// padded_len * channels`), ignoring the padding.
    pub fn reassemble_padded(&self, values: &[f32], channels: usize, out: &mut [f32]) -> Result<(), SemiRegError> {
        Self::check("padded patch values", values.len(), self.padded.len() * channels)?;
        let l = self.layout.len();
        let mut grid = Vec::with_capacity(self.unpadded.len() * channels);
        for patch in values.chunks_exact(l * channels) {
            for &s in self.layout.unpadded_slots() {
                grid.extend_from_slice(&patch[s as usize * channels..(s as usize + 1) * channels]);
            }
        }
        self.reassemble(&grid, channels, out)
    }
}

#[cfg(test)]
mod tests {
    use super::super::lattice::{grid_len, grid_weights};
    use super::super::subdivide;
    use super::*;
    use crate::mesh::test_meshes::*;
    use crate::mesh::TriMesh;
    use std::collections::HashSet;

    /// A flat patch of the triangular lattice: all points with hex distance
    /// <= `radius` from the origin, triangulated regularly. Interior vertices
    /// have valence 6.
    fn hexagon(radius: i32) -> TriMesh {
        let mut ids = std::collections::HashMap::new();
        let mut positions = Vec::new();
        let s3 = 3f64.sqrt() / 2.0;
        for a in -radius..=radius {
            for b in -radius..=radius {
                if (a + b).abs() <= radius {
                    ids.insert((a, b), positions.len() as u32);
                    positions.push([a as f64 + 0.5 * b as f64, s3 * b as f64, 0.0]);
                }
            }
        }
        let mut faces = Vec::new();
        for (&(a, b), &v) in &ids {
            if let (Some(&x), Some(&y)) = (ids.get(&(a + 1, b)), ids.get(&(a, b + 1))) {
                faces.push([v, x, y]);
            }
            if let (Some(&x), Some(&y)) = (ids.get(&(a + 1, b)), ids.get(&(a + 1, b - 1))) {
                faces.push([v, y, x]);
            }
        }
        faces.sort();
        TriMesh { positions, faces }
    }

    fn lattice_point(base: &TriMesh, f: usize, n: i32, w: [i32; 3]) -> [f64; 3] {
        let c = base.faces[f].map(|v| base.positions[v as usize]);
        let mut p = [0.0; 3];
        for a in 0..3 {
            for k in 0..3 {
                p[a] += w[k] as f64 / n as f64 * c[k][a];
            }
        }
        p
    }

    #[test]
    fn on_a_flat_regular_tiling_padding_continues_the_lattice() {
        let base = hexagon(2);
        assert_eq!((base.num_vertices(), base.num_faces()), (19, 24));
        for level in 1..=3 {
            let (sr, mesh) = subdivide(&base, level).unwrap();
            let n = sr.side() as i32;
            for rot in Rotation::ALL {
                let ps = PatchSet::new(&sr, rot);
                for f in 0..sr.num_patches() {
                    let interior = base.faces[f].iter().all(|&v| !sr.base_topology().is_boundary_vertex(v));
                    for (s, &u) in ps.layout().cells().iter().enumerate() {
                        let mut w = [0; 3];
                        for m in 0..3 {
                            w[(m + rot.index()) % 3] = u[m];
                        }
                        let src = ps.sources(f)[s];
                        if interior {
                            assert!(
                                matches!(src, PadSource::Patch | PadSource::Neighbour),
                                "face {f} node {w:?}: {src:?}"
                            );
                        }
                        if matches!(src, PadSource::Patch | PadSource::Neighbour) {
                            let got = mesh.positions[ps.padded(f)[s] as usize];
                            let want = lattice_point(&base, f, n, w);
                            let d = (0..3).map(|a| (got[a] - want[a]).abs()).fold(0.0, f64::max);
                            assert!(d < 1e-12, "level {level} face {f} node {w:?}: {got:?} vs {want:?}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn padding_across_an_edge_is_the_neighbours_rows() {
        // Faces (0 1 2) and (2 1 3) share edge {1, 2}; node (-m, w1, w2) of
        // patch 0 is node (w1 - m on 1, w2 - m on 2, m on 3) of patch 1.
        let (sr, _) = subdivide(&two_triangles(), 2).unwrap();
        let n = sr.side() as i32;
        for m in 1..=2 {
            for w1 in m..=n {
                let w = [-m, w1, n + m - w1];
                let (v, src) = sr.resolve(0, w);
                assert_eq!(src, PadSource::Neighbour);
                // Patch 1 is (2, 1, 3): weights (w2 - m, w1 - m, m).
                assert_eq!(v, sr.vertex(1, [w[2] - m, w1 - m, m]), "node {w:?}");
            }
        }
    }

    #[test]
    fn a_lone_triangle_pads_with_its_own_border() {
        let (sr, _) = subdivide(&triangle(), 2).unwrap();
        let ps = PatchSet::new(&sr, Rotation(0));
        let n = sr.side();
        let border: HashSet<u32> =
            (0..grid_len(n)).filter(|&i| grid_weights(n, i).contains(&0)).map(|i| sr.grid(0)[i]).collect();
        for (s, &v) in ps.padded(0).iter().enumerate() {
            if ps.sources(0)[s] != PadSource::Patch {
                assert_eq!(ps.sources(0)[s], PadSource::Boundary);
                assert!(border.contains(&v), "slot {s} takes {v}, not a border vertex");
            }
        }
        // Ring 2 across edge f1 f2 (w0 = -2) is the edge node straight across.
        assert_eq!(sr.resolve(0, [-2, 3, 3]).0, sr.vertex(0, [0, 2, 2]));
        // Ring 1 takes the edge node nearer the edge's midpoint.
        assert_eq!(sr.resolve(0, [-1, 4, 1]).0, sr.vertex(0, [0, 3, 1]));
        assert_eq!(sr.resolve(0, [-1, 1, 4]).0, sr.vertex(0, [0, 1, 3]));
    }

    /// The ring-1 mesh vertex next to base vertex `c` on base edge `{c, r}`.
    fn next_to(sr: &SemiRegular, base: &TriMesh, c: u32, r: u32, rho: i32) -> u32 {
        let g = base.faces.iter().position(|f| f.contains(&c) && f.contains(&r)).unwrap();
        let n = sr.side() as i32;
        let third = *base.faces[g].iter().find(|&&x| x != c && x != r).unwrap();
        sr.vertex_by_corner(g, [(c, n - rho), (r, rho), (third, 0)])
    }

    #[test]
    fn corners_at_irregular_valences_follow_the_angle_map() {
        // Double cone: apex 0 of valence k, patch 0 = (0, 1, 2); the fan goes
        // 2, 3, ..., k, 1. Ring-1 corner nodes beyond the apex are the lattice
        // offsets (1,-1,0) and (1,0,-1) from the apex (angles 3 and 4);
        // they land on rays 2 + round((angle - 2)(k - 3) / 3) = rim vertices
        // ray + 1.
        for (k, rays) in [(3u32, [2, 2]), (4, [2, 3]), (5, [3, 3]), (6, [3, 4]), (7, [3, 5]), (8, [4, 5])] {
            let base = double_cone(k);
            let (sr, _) = subdivide(&base, 2).unwrap();
            let n = sr.side() as i32;
            let ray_vertex = |ray: u32| if ray == k { 1 } else { ray + 1 };
            let (a, sa) = sr.resolve(0, [n + 1, -1, 0]);
            let (b, sb) = sr.resolve(0, [n + 1, 0, -1]);
            assert_eq!(a, next_to(&sr, &base, 0, ray_vertex(rays[0]) % (k + 1), 1), "valence {k}");
            assert_eq!(b, next_to(&sr, &base, 0, ray_vertex(rays[1]) % (k + 1), 1), "valence {k}");
            let expected = if k == 6 { PadSource::Neighbour } else { PadSource::Irregular };
            assert_eq!((sa, sb), (expected, expected), "valence {k}");
            // Ring 2: the straight continuation beyond the apex (angle 3.5)
            // is a wedge interior at valence 6, the ray at valence 5 (angle 3).
            if k == 5 {
                let (v, _) = sr.resolve(0, [n + 2, -1, -1]);
                assert_eq!(v, next_to(&sr, &base, 0, 4, 2));
            }
        }
    }

    #[test]
    fn open_fans_clamp_to_their_boundary_rays() {
        // A fan of 3 around an interior vertex is closed: valence 3, both
        // ring-1 corner nodes collapse onto ray 2 (vertex 3).
        let base = fan(3);
        let (sr, _) = subdivide(&base, 2).unwrap();
        let n = sr.side() as i32;
        assert_eq!(sr.resolve(0, [n + 1, -1, 0]), (next_to(&sr, &base, 0, 3, 1), PadSource::Irregular));
        assert_eq!(sr.resolve(0, [n + 1, 0, -1]), (next_to(&sr, &base, 0, 3, 1), PadSource::Irregular));
        let base = fan(5);
        let mut open = base.clone();
        open.faces.pop(); // (0 5 1): vertex 0 now on the boundary
        let (sr, _) = subdivide(&open, 2).unwrap();
        assert!(sr.base_topology().is_boundary_vertex(0));
        // Patch 0 = (0 1 2): forward 2 -> 3 -> 4 -> 5 (3 wedges), back none.
        // Angles 3 and 4 lie in wedges 2..3: identity.
        assert_eq!(sr.resolve(0, [n + 1, -1, 0]), (next_to(&sr, &open, 0, 4, 1), PadSource::Neighbour));
        assert_eq!(sr.resolve(0, [n + 1, 0, -1]), (next_to(&sr, &open, 0, 5, 1), PadSource::Neighbour));
        // Angle 5 (ray towards 1 from beyond) has no wedge: clamps to ray 4 (vertex 5)
        // or ray 0 (vertex 1); distance 1 each way, the forward ray wins.
        let (v, s) = sr.resolve(0, [n + 2, 0, -2]);
        assert_eq!((v, s), (next_to(&sr, &open, 0, 5, 2), PadSource::Neighbour));
    }

    #[test]
    fn rotations_see_the_same_vertices() {
        for base in [tetrahedron(), double_cone(5), double_cone(7), book(), strip(4)] {
            let (sr, _) = subdivide(&base, 2).unwrap();
            let sets: Vec<PatchSet> = Rotation::ALL.iter().map(|&r| PatchSet::new(&sr, r)).collect();
            for f in 0..sr.num_patches() {
                let mut ids: Vec<Vec<u32>> = sets.iter().map(|s| s.padded(f).to_vec()).collect();
                ids.iter_mut().for_each(|v| v.sort_unstable());
                assert_eq!(ids[0], ids[1]);
                assert_eq!(ids[0], ids[2]);
            }
            // Rotation 1 puts corner f1 first: its stored node of weights u is
            // rotation 0's node of weights (u2, u0, u1).
            let l = sets[0].layout();
            for (s, &u) in l.cells().iter().enumerate() {
                let t = l.cells().iter().position(|&c| c == [u[2], u[0], u[1]]).unwrap();
                assert_eq!(sets[1].padded(0)[s], sets[0].padded(0)[t]);
            }
        }
    }

    #[test]
    fn multiplicities_count_patches() {
        for base in [tetrahedron(), double_cone(5), strip(3), book()] {
            let (sr, _) = subdivide(&base, 2).unwrap();
            let m = multiplicity(&sr);
            assert_eq!(m.iter().map(|&x| x as usize).sum::<usize>(), sr.num_patches() * sr.grid_len());
            let topo = base.topology();
            for v in 0..base.num_vertices() as u32 {
                assert_eq!(m[v as usize] as usize, topo.vertex_faces(v).len());
            }
            assert!(m.iter().all(|&x| x >= 1));
        }
        // Book: the mid-edge vertices of the shared edge are in 3 patches.
        let (sr, _) = subdivide(&book(), 1).unwrap();
        assert_eq!(multiplicity(&sr)[5], 3);
    }

    #[test]
    fn extraction_then_reassembly_reproduces_the_mesh() {
        let (sr, mesh) = subdivide(&double_cone(5), 3).unwrap();
        let values: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32 * 0.37 + 0.1)).collect();
        for rot in Rotation::ALL {
            let ps = PatchSet::new(&sr, rot);
            let mut out = vec![0f32; ps.num_patches() * ps.padded_len() * 3];
            ps.gather(&values, 3, &mut out).unwrap();
            let mut back = vec![1f32; values.len()];
            ps.reassemble_padded(&out, 3, &mut back).unwrap();
            assert_eq!(back, values);
            // Centring: means recorded, patches have zero mean, adding back restores.
            let mut centred = out.clone();
            let mut means = vec![0f32; ps.num_patches() * 3];
            ps.gather_centred(&values, 3, &mut centred, &mut means).unwrap();
            let l = ps.padded_len();
            for p in 0..ps.num_patches() {
                for c in 0..3 {
                    let s: f32 = (0..l).map(|k| centred[(p * l + k) * 3 + c]).sum();
                    assert!(s.abs() < 1e-4, "patch {p} channel {c}: sum {s}");
                    let k = 5;
                    let restored = centred[(p * l + k) * 3 + c] + means[p * 3 + c];
                    assert!((restored - out[(p * l + k) * 3 + c]).abs() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn wrong_buffer_lengths_are_errors() {
        let (sr, _) = subdivide(&triangle(), 1).unwrap();
        let ps = PatchSet::new(&sr, Rotation(0));
        let mut out = vec![0f32; 10];
        assert!(matches!(ps.gather(&[0.0; 18], 3, &mut out), Err(SemiRegError::Length { .. })));
        assert!(matches!(
            ps.gather(&[0.0; 17], 3, &mut vec![0.0; 36 * 3]),
            Err(SemiRegError::Length { what: "per-vertex values", .. })
        ));
    }

    #[test]
    fn network_order_reads_the_mapped_stored_nodes() {
        let (sr, _) = subdivide(&two_triangles(), 1).unwrap();
        let ps = PatchSet::new(&sr, Rotation(0));
        let (l, map) = (ps.padded_len(), ps.layout().network_map().to_vec());
        // Stored value = its flat index, two channels (value, -value).
        let stored: Vec<f32> = (0..ps.num_patches() * l).flat_map(|i| [i as f32, -(i as f32)]).collect();
        let mut out = vec![7.0];
        ps.to_network_order(&stored, 2, &mut out);
        assert_eq!(out.len(), 1 + ps.num_patches() * map.len() * 2);
        assert_eq!(out[0], 7.0, "appends, keeps what was there");
        for p in 0..ps.num_patches() {
            for (q, &s) in map.iter().enumerate() {
                let at = 1 + (p * map.len() + q) * 2;
                assert_eq!(out[at], (p * l + s as usize) as f32);
                assert_eq!(out[at + 1], -((p * l + s as usize) as f32));
            }
        }
    }

    #[test]
    fn loss_weights_on_a_two_patch_mesh() {
        // Two triangles, level 1: the 3 vertices of the shared edge weigh 1/2.
        let (sr, _) = subdivide(&two_triangles(), 1).unwrap();
        let ps = PatchSet::new(&sr, Rotation(0));
        let w = ps.loss_weights();
        let total: f32 = w.iter().sum();
        // Each patch: 6 nodes, 3 on the shared edge (1/2 each) -> 4.5; two patches -> 9.
        assert!((total - 9.0).abs() < 1e-6);
        // Summed over patches, every vertex weighs exactly 1 (7 vertices).
        assert!((total - sr.num_vertices() as f32).abs() < 1e-6);
    }
}
