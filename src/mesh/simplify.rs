//! Coarse base meshes by quadric-error edge collapse (Garland & Heckbert
//! 1997), shaped for semi-regular remeshing rather than for rendering.
//!
//! Every step removes one vertex by moving it onto a neighbour (a
//! *half-edge* collapse): the base vertices are input vertices, so they lie
//! on the surface exactly and are known by id. The cheapest collapse is taken
//! first, by a cost of three parts:
//!
//! - the quadric error of the kept vertex against the planes of all input
//!   faces merged into it (area-weighted), plus planes through boundary and
//!   crease edges perpendicular to their faces, so that a feature line stays
//!   straight where it is straight;
//! - `length_weight · A · |uv|²`, with `A` the mean face area at the target:
//!   plain QEM makes long slivers along cylinders (legs, rails), while a
//!   patch of the semi-regular mesh wants a roughly equilateral base face of
//!   roughly the target size;
//! - divided by the worst shape quality of the faces the collapse creates
//!   ([`geometry::quality`](super::geometry::quality)), so well-shaped
//!   results are preferred.
//!
//! A collapse is refused when it would change the topology (the link
//! condition; a face created twice), turn any face by more than
//! `max_normal_change_deg` (a fold-over), create a face worse than
//! `min_quality` that is also worse than the faces it replaces, or move a
//! feature: a vertex on a boundary or crease line may only slide along its
//! line, and a corner of the feature graph (an end or a junction) never
//! moves. Each connected piece therefore survives (a closed piece keeps at
//! least a tetrahedron, a boundary keeps at least its corners).
//!
//! A feature line is also locked where it turns by more than the crease
//! angle (the corners of a tube's open end); of two such corners closer
//! than a twentieth of the target edge along the line, only the sharper:
//! two turns within a few input edges are noise (the ends of a slit-shaped
//! hole in a hoof's scan), and both kept they make a base edge of a
//! hundredth of the target length.
//!
//! A vertex with more than 32 faces around it neither moves nor takes a
//! collapse until the collapses around it bring it below that: weighing
//! its collapses costs the square of its valence, and every collapse next
//! to it weighs them again (the centre of a fan-triangulated disc, touched
//! by every collapse on its rim), which made the whole cubic in the fan's
//! size. Surfaces meshed for simulation or scanned never come near it
//! (the GALLOP references collapse nothing above 13).
//!
//! Creases are edges whose faces meet at more than `crease_angle_deg`
//! (dihedral angle between normals); chains of crease edges shorter than the
//! target edge length are ignored, so that scan noise does not pin vertices,
//! unless such a chain is the shortest joining two ends of longer ones (a
//! crease split for a few edges by noise stays one line).

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashSet};

use super::geometry::{
    area, area_vector, barycentric, cross, dist2, dot, face_normals, interpolate, norm, normalize, quality, sub,
    vertex_normals, Vec3,
};
use super::{Topology, TriMesh};

/// Parameters of [`simplify`].
#[derive(Debug, Clone, PartialEq)]
pub struct SimplifyOptions {
    /// Stop when this many faces are left (or no collapse is allowed).
    pub target_faces: usize,
    /// Dihedral angle (between face normals, degrees) above which an edge is
    /// a crease; `None` keeps only boundaries as features.
    pub crease_angle_deg: Option<f64>,
    /// Faces worse than this ([`quality`]) are not created unless the faces
    /// they replace are worse still.
    pub min_quality: f64,
    /// Weight of the edge-length term (see the module docs).
    pub length_weight: f64,
    /// Largest change of a face normal a collapse may cause, in degrees.
    pub max_normal_change_deg: f64,
    /// Largest root-mean-square distance (in target edge lengths) between a
    /// collapsed vertex and the planes of the input faces merged into it.
    pub max_error_edges: f64,
    /// Largest angle, in degrees, between a face's normal and the input's
    /// vertex normals at its corners.
    pub max_surface_deviation_deg: f64,
}

impl Default for SimplifyOptions {
    fn default() -> Self {
        Self {
            target_faces: 120,
            crease_angle_deg: Some(80.0),
            min_quality: 0.1,
            length_weight: 0.01,
            max_normal_change_deg: 90.0,
            max_error_edges: 0.5,
            max_surface_deviation_deg: 180.0,
        }
    }
}

/// Why [`simplify`] cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum SimplifyError {
    /// The input is not a valid mesh.
    #[error("{0}")]
    Invalid(super::MeshError),
    /// An edge has more than two faces; run [`super::repair::repair`] first.
    #[error("edge {a}-{b} has {faces} faces; repair the mesh first (non-manifold input)")]
    NonManifold { a: u32, b: u32, faces: usize },
    /// The target is not a positive face count.
    #[error("target face count must be at least 1")]
    ZeroTarget,
}

/// The feature lines of a mesh: boundary edges and creases.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Features {
    /// Feature edges as `[low, high]` vertex ids, sorted.
    pub edges: Vec<[u32; 2]>,
    /// How many of them are boundary edges (the rest are creases).
    pub boundary: usize,
}

impl Features {
    /// Boundary edges, plus crease edges (dihedral angle above
    /// `crease_angle_deg`) in chains at least `min_chain` long.
    pub fn find(mesh: &TriMesh, topo: &Topology, crease_angle_deg: Option<f64>, min_chain: f64) -> Self {
        let normals = face_normals(&mesh.positions, &mesh.faces);
        let cos_crease = crease_angle_deg.map(|a| a.to_radians().cos());
        let mut boundary = Vec::new();
        let mut crease = Vec::new();
        for (e, &edge) in topo.edges().iter().enumerate() {
            match topo.edge_faces(e) {
                [_] => boundary.push(edge),
                &[f, g] => {
                    if let Some(c) = cos_crease {
                        let (n, m) = (normals[f as usize], normals[g as usize]);
                        if n != [0.0; 3] && m != [0.0; 3] && dot(n, m) < c {
                            crease.push(edge);
                        }
                    }
                }
                _ => {}
            }
        }
        let crease = long_chains(&mesh.positions, &crease, min_chain);
        let nb = boundary.len();
        let mut edges = boundary;
        edges.extend(crease);
        edges.sort_unstable();
        edges.dedup();
        Self { edges, boundary: nb }
    }

    /// How many feature edges meet at each vertex.
    pub fn degrees(&self, num_vertices: usize) -> Vec<u8> {
        let mut d = vec![0u8; num_vertices];
        for &[a, b] in &self.edges {
            d[a as usize] = d[a as usize].saturating_add(1);
            d[b as usize] = d[b as usize].saturating_add(1);
        }
        d
    }
}

/// The edges of the chains (maximal paths through vertices of degree 2, or
/// closed loops) of `edges` whose total length is at least `min_len`, and
/// of the shortest short chain between two ends of such chains (a bridge),
/// where those ends have no bridge yet.
fn long_chains(pos: &[Vec3], edges: &[[u32; 2]], min_len: f64) -> Vec<[u32; 2]> {
    if edges.is_empty() {
        return Vec::new();
    }
    let mut adj: std::collections::HashMap<u32, Vec<usize>> = std::collections::HashMap::new();
    for (i, &[a, b]) in edges.iter().enumerate() {
        adj.entry(a).or_default().push(i);
        adj.entry(b).or_default().push(i);
    }
    let mut used = vec![false; edges.len()];
    let mut keep = Vec::new();
    let walk = |start_edge: usize, from: u32, used: &mut Vec<bool>| {
        let mut chain = vec![start_edge];
        used[start_edge] = true;
        let [a, b] = edges[start_edge];
        let mut at = if a == from { b } else { a };
        loop {
            let next = match adj.get(&at) {
                Some(list) if list.len() == 2 => list.iter().copied().find(|&i| !used[i]),
                _ => None,
            };
            let Some(i) = next else { break };
            used[i] = true;
            chain.push(i);
            let [a, b] = edges[i];
            at = if a == at { b } else { a };
        }
        chain
    };
    let mut chains = Vec::new();
    // Open chains start at ends and junctions; what is left are loops.
    let mut starts: Vec<u32> = adj.iter().filter(|(_, l)| l.len() != 2).map(|(&v, _)| v).collect();
    starts.sort_unstable();
    for v in starts {
        for &i in &adj[&v] {
            if !used[i] {
                chains.push(walk(i, v, &mut used));
            }
        }
    }
    for i in 0..edges.len() {
        if !used[i] {
            chains.push(walk(i, edges[i][0], &mut used));
        }
    }
    let length = |chain: &[usize]| -> f64 {
        chain.iter().map(|&i| dist2(pos[edges[i][0] as usize], pos[edges[i][1] as usize]).sqrt()).sum()
    };
    let (long, short): (Vec<_>, Vec<_>) = chains.into_iter().partition(|c| length(c) >= min_len);
    let mut degree: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    for &i in long.iter().flatten() {
        edges[i].iter().for_each(|&v| *degree.entry(v).or_default() += 1);
    }
    keep.extend(long.iter().flatten().map(|&i| edges[i]));
    // A crease that splits for a few edges around a scan's noise is two
    // long chains joined by short ones. Dropping those too would break one
    // line into two whose (locked) ends sit a few input edges apart, and
    // each end becomes a base vertex: a sliver patch (the GALLOP elephant's
    // ear rims). So the shortest short chain joining two ends of long
    // chains is kept, making one line of them again.
    let mut bridges: Vec<(f64, [u32; 2], &Vec<usize>)> = short
        .iter()
        .filter_map(|chain| {
            let mut ends: Vec<u32> = chain.iter().flat_map(|&i| edges[i]).collect();
            ends.sort_unstable();
            let mut once = ends.chunk_by(|a, b| a == b).filter(|r| r.len() == 1).map(|r| r[0]);
            let (a, b) = (once.next()?, once.next()?);
            Some((length(chain), [a, b], chain))
        })
        .collect();
    bridges.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
    for (_, ends, chain) in bridges {
        if ends.iter().all(|v| degree.get(v) == Some(&1)) {
            ends.iter().for_each(|v| *degree.get_mut(v).expect("an end of a long chain") += 1);
            keep.extend(chain.iter().map(|&i| edges[i]));
        }
    }
    keep
}

/// Side of an equilateral triangle of area `a`.
fn equilateral_side(a: f64) -> f64 {
    (4.0 * a / 3f64.sqrt()).sqrt()
}

/// Target edge length of a base mesh of `faces` faces for `mesh`: the side
/// of an equilateral triangle with the mean base-face area. [`simplify`]
/// keeps feature chains and bounds its error in these units.
pub fn target_edge(mesh: &TriMesh, faces: usize) -> f64 {
    let p = &mesh.positions;
    let total: f64 = mesh.faces.iter().map(|t| area(p[t[0] as usize], p[t[1] as usize], p[t[2] as usize])).sum();
    equilateral_side(total / faces.max(1) as f64)
}

/// A simplified mesh and where its vertices come from.
#[derive(Debug, Clone)]
pub struct Simplified {
    /// The coarse mesh. Its vertices are input vertices, in increasing input
    /// id order; faces keep the input orientation.
    pub mesh: TriMesh,
    /// For each vertex of `mesh`, its input vertex id.
    pub vertex_origin: Vec<u32>,
    /// Edges of `mesh` (its own ids, `[low, high]`) that stand for a chain of
    /// input feature edges.
    pub feature_edges: Vec<[u32; 2]>,
    /// The input's feature lines that were kept.
    pub features: Features,
    /// Whether the target face count was reached (otherwise no allowed
    /// collapse was left).
    pub reached_target: bool,
    /// For each input face, the face of `mesh` that stands for it, so the
    /// region of the input each base face covers. Carried collapse by
    /// collapse: the input faces of the faces a collapse changes go to the
    /// nearest face around it that faces their way. `u32::MAX` where no
    /// face was left to take them.
    pub face_owner: Vec<u32>,
}

/// Most faces around either end of a collapse (see the module docs).
const MAX_VALENCE: usize = 32;

/// Symmetric 4×4 quadric `[a², ab, ac, ad, b², bc, bd, c², cd, d²]`.
#[derive(Debug, Clone, Copy, Default)]
struct Quadric([f64; 10]);

impl Quadric {
    /// `w · (n·x + d)²` for the plane through `p` with unit normal `n`.
    fn plane(n: Vec3, p: Vec3, w: f64) -> Self {
        let d = -dot(n, p);
        let [a, b, c] = n;
        Self([a * a, a * b, a * c, a * d, b * b, b * c, b * d, c * c, c * d, d * d].map(|x| x * w))
    }
    fn add(&mut self, o: &Self) {
        for i in 0..10 {
            self.0[i] += o.0[i];
        }
    }
    fn eval(&self, p: Vec3) -> f64 {
        let q = &self.0;
        let [x, y, z] = p;
        q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9]
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Candidate {
    cost: f64,
    u: u32,
    v: u32,
    stamp: u32,
}

impl Eq for Candidate {}
impl Ord for Candidate {
    // Reversed: BinaryHeap is a max-heap and the cheapest collapse goes first;
    // ties broken by vertex ids so that the result is deterministic.
    fn cmp(&self, o: &Self) -> Ordering {
        o.cost.total_cmp(&self.cost).then_with(|| o.u.cmp(&self.u)).then_with(|| o.v.cmp(&self.v))
    }
}
impl PartialOrd for Candidate {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

struct State<'a> {
    pos: &'a [Vec3],
    faces: Vec<[u32; 3]>,
    alive: Vec<bool>,
    vf: Vec<Vec<u32>>,
    quadric: Vec<Quadric>,
    /// Total plane weight merged into each vertex, to turn a quadric error
    /// into a mean squared distance.
    weight: Vec<f64>,
    /// Largest mean squared distance a collapse may cause.
    max_error: f64,
    feature: HashSet<[u32; 2]>,
    fdeg: Vec<u8>,
    locked: Vec<bool>,
    stamp: Vec<u32>,
    opts: &'a SimplifyOptions,
    area_target: f64,
    cos_normal: f64,
    /// Unit vertex normals of the input, and the cosine a new face's normal
    /// must keep with those of its corners.
    input_normals: Vec<Vec3>,
    cos_surface: f64,
    /// Input faces each current face stands for, with their centres and
    /// (unnormalised) smooth normals.
    owned: Vec<Vec<u32>>,
    item_centre: Vec<Vec3>,
    item_normal: Vec<Vec3>,
}

fn key(a: u32, b: u32) -> [u32; 2] {
    [a.min(b), a.max(b)]
}

impl State<'_> {
    fn neighbours(&self, u: u32) -> Vec<u32> {
        let mut n: Vec<u32> =
            self.vf[u as usize].iter().flat_map(|&f| self.faces[f as usize]).filter(|&w| w != u).collect();
        n.sort_unstable();
        n.dedup();
        n
    }

    /// Cost of moving `u` onto `v`, or `None` when the collapse is refused.
    fn evaluate(&self, u: u32, v: u32) -> Option<f64> {
        self.evaluate_with(u, v, &self.neighbours(u))
    }

    /// [`Self::evaluate`] with `u`'s neighbours (sorted) given: [`Self::best`]
    /// tries every neighbour of `u` and lists them once.
    fn evaluate_with(&self, u: u32, v: u32, nu: &[u32]) -> Option<f64> {
        if self.vf[u as usize].len() > MAX_VALENCE || self.vf[v as usize].len() > MAX_VALENCE {
            return None;
        }
        let fd = self.fdeg[u as usize];
        if self.locked[u as usize] || fd != 0 && (fd != 2 || !self.feature.contains(&key(u, v))) {
            return None;
        }
        let fu = &self.vf[u as usize];
        // The corners opposite the edge: two on a manifold edge, one on a
        // boundary; more would be a non-manifold edge, which repair removed.
        let mut opposite = [u32::MAX; 2];
        let mut n_opposite = 0;
        for &f in fu {
            let t = self.faces[f as usize];
            if t.contains(&v) {
                if n_opposite == 2 {
                    return None;
                }
                opposite[n_opposite] = t.into_iter().find(|&w| w != u && w != v).unwrap();
                n_opposite += 1;
            }
        }
        if n_opposite == 0 {
            return None;
        }
        let opposite = &mut opposite[..n_opposite];
        opposite.sort_unstable();
        // Link condition: the only common neighbours are the opposite corners
        // of the faces on the edge, else the collapse pinches the surface.
        let nv = self.neighbours(v);
        let mut common = nu.iter().copied().filter(|w| nv.binary_search(w).is_ok());
        if !opposite.iter().all(|&o| common.next() == Some(o)) || common.next().is_some() {
            return None;
        }
        let (pu, pv) = (self.pos[u as usize], self.pos[v as usize]);
        let mut q_old = f64::INFINITY;
        let mut q_new = f64::INFINITY;
        for &f in fu {
            let t = self.faces[f as usize];
            let old = t.map(|w| self.pos[w as usize]);
            q_old = q_old.min(quality(old[0], old[1], old[2]));
            if t.contains(&v) {
                continue;
            }
            let [a, b] = {
                let k = t.iter().position(|&w| w == u).unwrap();
                [t[(k + 1) % 3], t[(k + 2) % 3]]
            };
            // (v, a, b) must not exist already (a tetrahedron would fold flat).
            if self.vf[v as usize].iter().any(|&g| {
                let s = self.faces[g as usize];
                s.contains(&a) && s.contains(&b)
            }) {
                return None;
            }
            let new = t.map(|w| if w == u { pv } else { self.pos[w as usize] });
            let (n0, n1) = (area_vector(old[0], old[1], old[2]), area_vector(new[0], new[1], new[2]));
            let (l0, l1) = (norm(n0), norm(n1));
            if l1 == 0.0 {
                return None;
            }
            if l0 > 0.0 && dot(n0, n1) < self.cos_normal * l0 * l1 {
                return None;
            }
            // Against the input surface, not only the previous face: a
            // sequence of small turns must not add up to a fold, and a face
            // spanning a thin part (across a leg) would have corners facing
            // away from it.
            let corners = t.map(|w| if w == u { v } else { w });
            if corners.iter().any(|&c| dot(n1, self.input_normals[c as usize]) < self.cos_surface * l1) {
                return None;
            }
            q_new = q_new.min(quality(new[0], new[1], new[2]));
        }
        if q_new < self.opts.min_quality && q_new < q_old {
            return None;
        }
        let mut q = self.quadric[u as usize];
        q.add(&self.quadric[v as usize]);
        let err = q.eval(pv).max(0.0);
        // Past this the collapse would remove a part (a leg) rather than
        // simplify it: better to stop short of the target and say so.
        if err > self.max_error * (self.weight[u as usize] + self.weight[v as usize]) {
            return None;
        }
        let cost = err + self.opts.length_weight * self.area_target * dist2(pu, pv);
        Some(cost / q_new.clamp(0.05, 1.0))
    }

    fn best(&self, u: u32) -> Option<Candidate> {
        if self.vf[u as usize].len() > MAX_VALENCE {
            return None;
        }
        let mut best: Option<Candidate> = None;
        let nu = self.neighbours(u);
        for &v in &nu {
            if let Some(cost) = self.evaluate_with(u, v, &nu) {
                let c = Candidate { cost, u, v, stamp: self.stamp[u as usize] };
                if best.is_none_or(|b| c > b) {
                    best = Some(c);
                }
            }
        }
        best
    }

    fn collapse(&mut self, u: u32, v: u32) -> usize {
        let ring = self.vf[u as usize].clone();
        let items: Vec<u32> = ring.iter().flat_map(|&f| std::mem::take(&mut self.owned[f as usize])).collect();
        let qu = self.quadric[u as usize];
        self.quadric[v as usize].add(&qu);
        self.weight[v as usize] += self.weight[u as usize];
        let mut removed = 0;
        for f in std::mem::take(&mut self.vf[u as usize]) {
            let t = self.faces[f as usize];
            if t.contains(&v) {
                self.alive[f as usize] = false;
                removed += 1;
                for w in t {
                    if w != u {
                        self.vf[w as usize].retain(|&g| g != f);
                    }
                }
            } else {
                self.faces[f as usize] = t.map(|w| if w == u { v } else { w });
                self.vf[v as usize].push(f);
            }
        }
        // Feature lines follow the collapse: u's other feature edge now ends at v.
        let moved: Vec<[u32; 2]> = self.feature.iter().copied().filter(|e| e.contains(&u)).collect();
        for e in moved {
            self.feature.remove(&e);
            e.iter().for_each(|&x| self.fdeg[x as usize] -= 1);
            let w = if e[0] == u { e[1] } else { e[0] };
            if w != v && self.feature.insert(key(v, w)) {
                self.fdeg[v as usize] += 1;
                self.fdeg[w as usize] += 1;
            }
        }
        self.reassign(&ring, v, items);
        removed
    }

    /// Hands the input faces `items` of a collapsed ring to the ring's
    /// surviving faces: each to the nearest one that faces its way (else
    /// the nearest). Only the ring changed, so the region a base face stands
    /// for grows by local steps and never jumps to another sheet (the far
    /// side of an ear) the way a global closest-face assignment does.
    fn reassign(&mut self, ring: &[u32], v: u32, items: Vec<u32>) {
        let mut alive: Vec<u32> = ring.iter().copied().filter(|&f| self.alive[f as usize]).collect();
        if alive.is_empty() {
            // Every face of the ring went (u had faces only on the edge
            // collapsed): the faces now around v take them.
            alive = self.vf[v as usize].clone();
        }
        let faces: Vec<(u32, [Vec3; 3], Vec3)> = alive
            .iter()
            .map(|&f| {
                let t = self.faces[f as usize].map(|w| self.pos[w as usize]);
                (f, t, area_vector(t[0], t[1], t[2]))
            })
            .collect();
        if faces.is_empty() {
            // v has no face left either: nothing stands for these any more;
            // they keep no owner (`u32::MAX` in `face_owner`).
            return;
        }
        for i in items {
            let (c, n) = (self.item_centre[i as usize], self.item_normal[i as usize]);
            let mut best = (false, f64::INFINITY, faces[0].0);
            for &(f, [a, b, d], nf) in &faces {
                let q = interpolate(barycentric(c, a, b, d), a, b, d);
                let cand = (dot(nf, n) > 0.0, dist2(c, q), f);
                if (cand.0 && !best.0) || (cand.0 == best.0 && cand.1 < best.1) {
                    best = cand;
                }
            }
            self.owned[best.2 as usize].push(i);
        }
    }
}

/// Of two corners of a feature line (where it turns by more than the crease
/// angle) closer than `reach` along it, only the sharper stays locked: scan
/// noise turns a line twice within a few input edges (the two ends of a
/// slit-shaped hole in a hoof), and two locked corners that close make a
/// base edge of a hundredth of the target length, with a sliver face on it.
/// `turns` are the corners, each with the cosine of its turn.
fn unlock_noise_corners(pos: &[Vec3], ends: &[Vec<u32>], locked: &mut [bool], mut turns: Vec<(f64, u32)>, reach: f64) {
    turns.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let corner: HashSet<u32> = turns.iter().map(|t| t.1).collect();
    for &(_, v) in &turns {
        if !locked[v as usize] {
            continue;
        }
        for &first in &ends[v as usize] {
            let (mut prev, mut at, mut walked) = (v, first, dist2(pos[v as usize], pos[first as usize]).sqrt());
            while walked <= reach && at != v {
                if corner.contains(&at) {
                    locked[at as usize] = false;
                }
                let [a, b] = match ends[at as usize][..] {
                    [a, b] => [a, b],
                    _ => break,
                };
                let next = if a == prev { b } else { a };
                walked += dist2(pos[at as usize], pos[next as usize]).sqrt();
                (prev, at) = (at, next);
            }
        }
    }
}

/// Simplifies `mesh` (manifold: every edge with one or two faces; see
/// [`super::repair::repair`]) towards `opts.target_faces` faces.
pub fn simplify(mesh: &TriMesh, opts: &SimplifyOptions) -> Result<Simplified, SimplifyError> {
    mesh.validate().map_err(SimplifyError::Invalid)?;
    if opts.target_faces == 0 {
        return Err(SimplifyError::ZeroTarget);
    }
    let topo = mesh.topology();
    if let Some(e) = (0..topo.edges().len()).find(|&e| topo.edge_faces(e).len() > 2) {
        let [a, b] = topo.edges()[e];
        return Err(SimplifyError::NonManifold { a, b, faces: topo.edge_faces(e).len() });
    }
    let pos = &mesh.positions;
    let total_area: f64 =
        mesh.faces.iter().map(|t| area(pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize])).sum();
    let area_target = total_area / opts.target_faces as f64;
    let target_edge = equilateral_side(area_target);
    let features = Features::find(mesh, &topo, opts.crease_angle_deg, target_edge);

    let n = pos.len();
    let mut quadric = vec![Quadric::default(); n];
    let mean_area = total_area / mesh.faces.len() as f64;
    let mut weight = vec![0.0f64; n];
    for t in &mesh.faces {
        let p = t.map(|v| pos[v as usize]);
        let nv = area_vector(p[0], p[1], p[2]);
        let a = 0.5 * norm(nv);
        if a > 0.0 {
            // Every face weighs the same (the mean face area), not its own
            // area: scans and solver meshes use small faces on thin parts,
            // and area weights would make a leg or a flange cheap to remove.
            let q = Quadric::plane(normalize(nv), p[0], mean_area);
            t.iter().for_each(|&v| weight[v as usize] += mean_area);
            t.iter().for_each(|&v| quadric[v as usize].add(&q));
        }
    }
    let feature: HashSet<[u32; 2]> = features.edges.iter().copied().collect();
    for &[a, b] in &features.edges {
        let (pa, pb) = (pos[a as usize], pos[b as usize]);
        for &f in topo.faces_on_edge(a, b) {
            let t = mesh.faces[f as usize].map(|v| pos[v as usize]);
            let nf = normalize(area_vector(t[0], t[1], t[2]));
            let side = normalize(cross(sub(pb, pa), nf));
            if side != [0.0; 3] {
                let q = Quadric::plane(side, pa, dist2(pa, pb));
                quadric[a as usize].add(&q);
                quadric[b as usize].add(&q);
            }
        }
    }
    let mut vf: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (f, t) in mesh.faces.iter().enumerate() {
        t.iter().for_each(|&v| vf[v as usize].push(f as u32));
    }
    // Corners of the feature graph never move: ends, junctions, and feature
    // lines that turn by more than the crease angle (the corners of a
    // rectangular tube's open end).
    let fdeg = features.degrees(n);
    let cos_turn = opts.crease_angle_deg.unwrap_or(60.0).to_radians().cos();
    let mut locked: Vec<bool> = fdeg.iter().map(|&d| d != 0 && d != 2).collect();
    let mut ends: Vec<Vec<u32>> = vec![Vec::new(); n];
    for &[a, b] in &features.edges {
        ends[a as usize].push(b);
        ends[b as usize].push(a);
    }
    let mut turns: Vec<(f64, u32)> = Vec::new();
    for v in 0..n {
        if let [a, b] = ends[v][..] {
            let (d1, d2) = (normalize(sub(pos[v], pos[a as usize])), normalize(sub(pos[b as usize], pos[v])));
            let c = dot(d1, d2);
            if c < cos_turn && !locked[v] {
                locked[v] = true;
                turns.push((c, v as u32));
            }
        }
    }
    unlock_noise_corners(pos, &ends, &mut locked, turns, 0.05 * target_edge);
    let input_normals = vertex_normals(pos, &mesh.faces);
    let item_centre: Vec<Vec3> = mesh
        .faces
        .iter()
        .map(|t| interpolate([1.0 / 3.0; 3], pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]))
        .collect();
    let item_normal: Vec<Vec3> = mesh
        .faces
        .iter()
        .map(|t| t.iter().fold([0.0; 3], |s, &v| super::geometry::add(s, input_normals[v as usize])))
        .collect();
    let mut st = State {
        pos,
        faces: mesh.faces.clone(),
        alive: vec![true; mesh.faces.len()],
        vf,
        quadric,
        weight,
        max_error: (opts.max_error_edges * target_edge).powi(2),
        fdeg,
        locked,
        feature,
        stamp: vec![0; n],
        opts,
        area_target,
        cos_normal: opts.max_normal_change_deg.to_radians().cos(),
        input_normals,
        cos_surface: opts.max_surface_deviation_deg.to_radians().cos(),
        owned: (0..mesh.faces.len() as u32).map(|f| vec![f]).collect(),
        item_centre,
        item_normal,
    };
    let mut heap: BinaryHeap<Candidate> = (0..n as u32).filter_map(|u| st.best(u)).collect();
    let mut faces_left = mesh.faces.len();
    while faces_left > opts.target_faces {
        let Some(c) = heap.pop() else { break };
        let (u, v) = (c.u, c.v);
        if c.stamp != st.stamp[u as usize] || st.vf[u as usize].is_empty() {
            continue;
        }
        // The neighbourhood may have changed without touching u's stamp
        // (a collapse next to v): check again before acting.
        match st.evaluate(u, v) {
            Some(cost) if cost <= c.cost * (1.0 + 1e-9) + 1e-300 => {}
            _ => {
                st.stamp[u as usize] += 1;
                if let Some(b) = st.best(u) {
                    heap.push(b);
                }
                continue;
            }
        }
        faces_left -= st.collapse(u, v);
        st.stamp[u as usize] += 1;
        let mut touched = st.neighbours(v);
        touched.push(v);
        for w in touched {
            st.stamp[w as usize] += 1;
            if let Some(b) = st.best(w) {
                heap.push(b);
            }
        }
    }
    // Compact: kept vertices in input order.
    let mut new_id = vec![u32::MAX; n];
    let mut used = vec![false; n];
    for t in st.faces.iter().zip(&st.alive).filter(|(_, &a)| a).map(|(t, _)| t) {
        t.iter().for_each(|&v| used[v as usize] = true);
    }
    let vertex_origin: Vec<u32> = (0..n as u32).filter(|&v| used[v as usize]).collect();
    for (i, &v) in vertex_origin.iter().enumerate() {
        new_id[v as usize] = i as u32;
    }
    let faces: Vec<[u32; 3]> =
        st.faces.iter().zip(&st.alive).filter(|(_, &a)| a).map(|(t, _)| t.map(|v| new_id[v as usize])).collect();
    let mut face_owner = vec![u32::MAX; mesh.faces.len()];
    for (k, f) in (0..st.faces.len()).filter(|&f| st.alive[f]).enumerate() {
        st.owned[f].iter().for_each(|&i| face_owner[i as usize] = k as u32);
    }
    let mut feature_edges: Vec<[u32; 2]> =
        st.feature.iter().map(|&[a, b]| key(new_id[a as usize], new_id[b as usize])).collect();
    feature_edges.sort_unstable();
    let positions = vertex_origin.iter().map(|&v| pos[v as usize]).collect();
    Ok(Simplified {
        mesh: TriMesh { positions, faces },
        vertex_origin,
        feature_edges,
        features,
        reached_target: faces_left <= opts.target_faces,
        face_owner,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::geometry::dot;
    use crate::mesh::shapes::icosphere;

    fn opts(target: usize) -> SimplifyOptions {
        SimplifyOptions { target_faces: target, ..Default::default() }
    }

    #[test]
    fn quadric_measures_squared_plane_distance() {
        let q = Quadric::plane([0.0, 0.0, 1.0], [0.0, 0.0, 1.0], 2.0);
        assert!((q.eval([3.0, -1.0, 4.0]) - 2.0 * 9.0).abs() < 1e-12);
    }

    #[test]
    fn sphere_reduces_to_target_without_folds() {
        let m = icosphere(3);
        let s = simplify(&m, &opts(80)).unwrap();
        assert!(s.reached_target);
        assert!((79..=80).contains(&s.mesh.faces.len()), "{}", s.mesh.faces.len());
        // Closed and manifold, outward everywhere: a sphere around the origin.
        let topo = s.mesh.topology();
        assert_eq!(topo.boundary_edges().count(), 0);
        assert_eq!(topo.non_manifold_edges().count(), 0);
        for t in &s.mesh.faces {
            let [a, b, c] = t.map(|v| s.mesh.positions[v as usize]);
            assert!(dot(area_vector(a, b, c), a) > 0.0);
            assert!(quality(a, b, c) > 0.3, "quality {}", quality(a, b, c));
        }
        // Vertices are input vertices.
        for (v, &o) in s.vertex_origin.iter().enumerate() {
            assert_eq!(s.mesh.positions[v], m.positions[o as usize]);
        }
    }

    #[test]
    fn each_input_face_is_owned_by_the_base_face_over_it_or_one_next_to_it() {
        let m = icosphere(3);
        let s = simplify(&m, &opts(80)).unwrap();
        let base = &s.mesh;
        // The base face a ray from the centre through `p` crosses.
        let under = |p: Vec3| {
            (0..base.faces.len())
                .find(|&f| {
                    let [a, b, c] = base.faces[f].map(|v| base.positions[v as usize]);
                    // Inside the cone over the face: on the inner side of
                    // the three planes through the centre and an edge.
                    [(a, b), (b, c), (c, a)].iter().all(|&(x, y)| dot(cross(x, y), p) >= 0.0)
                })
                .unwrap()
        };
        let mut owned = vec![0; base.faces.len()];
        let (mut exact, mut next) = (0, 0);
        for (f, t) in m.faces.iter().enumerate() {
            let o = s.face_owner[f] as usize;
            owned[o] += 1;
            let [a, b, c] = t.map(|v| m.positions[v as usize]);
            let u = under(interpolate([1.0 / 3.0; 3], a, b, c));
            if u == o {
                exact += 1;
            } else {
                assert!(base.faces[u].iter().any(|v| base.faces[o].contains(v)), "face {f}: owner {o}, under {u}");
                next += 1;
            }
        }
        assert!(owned.iter().all(|&n| n > 0), "{owned:?}");
        eprintln!("{exact} input faces owned by the base face over them, {next} by one next to it");
        assert!(exact > 9 * next, "{exact} / {next}");
    }

    #[test]
    fn a_crease_split_by_noise_is_joined_by_its_shortest_bridge() {
        // Two long chains along x (0..=5 and 6..=11) whose ends 5 and 6 are
        // joined twice: directly (length 1) and over vertex 12 (length 2.2).
        // A short chain far away (13-14) joins nothing.
        let mut pos: Vec<Vec3> = (0..12).map(|i| [i as f64, 0.0, 0.0]).collect();
        pos.push([5.5, 1.0, 0.0]);
        pos.push([0.0, 9.0, 0.0]);
        pos.push([1.0, 9.0, 0.0]);
        let mut edges: Vec<[u32; 2]> = (0..11).filter(|&i| i != 5).map(|i| [i, i + 1]).collect();
        edges.extend([[5, 6], [5, 12], [6, 12], [13, 14]]);
        let mut kept = long_chains(&pos, &edges, 3.0);
        kept.sort_unstable();
        let mut want: Vec<[u32; 2]> = (0..11).map(|i| [i, i + 1]).collect();
        want.sort_unstable();
        assert_eq!(kept, want);
        // Without the split, the two chains are left as they are.
        let apart: Vec<[u32; 2]> = (0..11).filter(|&i| i != 5).map(|i| [i, i + 1]).collect();
        assert_eq!(long_chains(&pos, &apart, 3.0).len(), 10);
    }

    #[test]
    fn of_two_corners_closer_than_the_reach_only_one_stays_locked() {
        // A line with a step of 0.01 at x = 2 (two right-angle turns, noise)
        // and a real step of 1 at x = 3 (two corners 1 apart).
        let pos: Vec<Vec3> = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 0.01], [3.0, 0.01], [3.0, 1.01], [4.0, 1.01]]
            .iter()
            .map(|&[x, y]| [x, y, 0.0])
            .collect();
        let ends: Vec<Vec<u32>> =
            (0..7u32).map(|v| [v.wrapping_sub(1), v + 1].into_iter().filter(|&w| w < 7).collect()).collect();
        let mut locked = vec![true, false, true, true, true, true, true];
        // Every corner turns by 90 degrees: equal sharpness, the lower id wins.
        let turns = vec![(0.0, 2), (0.0, 3), (0.0, 4), (0.0, 5)];
        unlock_noise_corners(&pos, &ends, &mut locked, turns, 0.05);
        assert_eq!(locked, vec![true, false, true, false, true, true, true]);
    }

    #[test]
    fn tetrahedron_is_the_floor() {
        let s = simplify(&crate::mesh::test_meshes::tetrahedron(), &opts(1)).unwrap();
        assert!(!s.reached_target);
        assert_eq!(s.mesh.faces.len(), 4);
    }

    #[test]
    fn open_square_keeps_its_corners_and_boundary() {
        // A 6×6 grid of the unit square: boundary corners never move, the
        // boundary stays a loop of feature edges.
        let k = 6u32;
        let positions: Vec<Vec3> =
            (0..=k).flat_map(|j| (0..=k).map(move |i| [i as f64 / k as f64, j as f64 / k as f64, 0.0])).collect();
        let id = |i: u32, j: u32| j * (k + 1) + i;
        let mut faces = Vec::new();
        for j in 0..k {
            for i in 0..k {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        let m = TriMesh { positions, faces };
        let s = simplify(&m, &opts(2)).unwrap();
        // The boundary turns by 90° at the corners, so they are locked; the
        // square ends as two triangles over them.
        let corners = [id(0, 0), id(k, 0), id(0, k), id(k, k)];
        for c in corners {
            assert!(s.vertex_origin.contains(&c), "corner {c} lost: {:?}", s.vertex_origin);
        }
        assert_eq!(s.mesh.faces.len(), 2);
        assert_eq!(s.feature_edges.len(), 4);
        for t in &s.mesh.faces {
            let [a, b, c] = t.map(|v| s.mesh.positions[v as usize]);
            assert!(area_vector(a, b, c)[2] > 0.0, "orientation kept");
        }
    }
}
