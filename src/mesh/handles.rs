//! Topological noise: small handles cut out of a surface before it is
//! simplified.
//!
//! Scans grow tiny tunnels where two parts of the surface nearly touch (an
//! ear against the head, the lips): the camel of the GALLOP references has
//! three, each within a hundredth of its height. A handle cannot be
//! simplified away by collapses that keep the topology, so each one keeps
//! a small torus of base vertices and faces (at least seven vertices) that
//! the rest of the surface then lacks: kept, the camel's handles draw most
//! of its base vertices to the ears and mouth and leave one per foot.
//!
//! A handle is *small* when it lies inside a geodesic disc of radius
//! `max_radius` (a fraction of the base edge length): such a region has
//! genus ≥ 1 and one boundary loop. It is replaced by a disc spanning that
//! loop, triangulated from the loop's own vertices, so that every added face
//! has input vertices as corners and a transfer map can still refer to it.
//! Handles bigger than that (a real hole through a part) are kept.
//!
//! The search only runs on pieces whose genus (from the Euler
//! characteristic) is positive, from seeds spaced half a radius apart, at
//! radii growing to `max_radius`, so the smallest region that holds a
//! handle is the one cut out.

use std::collections::{BinaryHeap, HashMap, HashSet};

use super::geometry::{dist2, quality};
use super::repair::{pieces, Repaired, UnionFind, ADDED_FACE};
use super::{Topology, TriMesh};

/// Most handles cut from one mesh: each cut rebuilds the adjacency, and a
/// mesh with more small handles than this is more noise than surface.
const MAX_CUTS: usize = 64;

/// What [`remove_small_handles`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct HandleReport {
    /// Handles cut out.
    pub handles: usize,
    /// Input faces removed with them.
    pub faces_removed: usize,
    /// Faces added to close the cuts (discs).
    pub faces_added: usize,
    /// Genus left on the surface after the cuts (handles too big to cut).
    pub genus_left: usize,
}

/// Genus of each connected piece of `mesh` (faces joined across edges), from
/// `chi = V - E + F = 2 - 2g - b` with `b` boundary loops.
pub fn genus_per_piece(mesh: &TriMesh, topo: &Topology) -> Vec<usize> {
    genus_of_pieces(mesh, topo, &pieces(mesh))
}

/// [`genus_per_piece`] for the piece ids `piece` of every face (as
/// [`pieces`] numbers them).
fn genus_of_pieces(mesh: &TriMesh, topo: &Topology, piece: &[u32]) -> Vec<usize> {
    let count = piece.iter().map(|&p| p as usize + 1).max().unwrap_or(0);
    let mut chi = vec![0i64; count];
    let mut vertex_piece = vec![u32::MAX; mesh.positions.len()];
    for (t, &p) in mesh.faces.iter().zip(piece) {
        chi[p as usize] += 1;
        for &v in t {
            vertex_piece[v as usize] = p;
        }
    }
    for &p in vertex_piece.iter().filter(|&&p| p != u32::MAX) {
        chi[p as usize] += 1;
    }
    for e in 0..topo.edges().len() {
        chi[piece[topo.edge_faces(e)[0] as usize] as usize] -= 1;
    }
    // Boundary loops: boundary edges joined at their vertices (a vertex on
    // two loops joins them, so the count is then a lower bound).
    let mut uf = UnionFind::new(mesh.positions.len());
    let boundary: Vec<[u32; 2]> = topo.boundary_edges().collect();
    for &[a, b] in &boundary {
        uf.union(a, b);
    }
    let mut roots: Vec<u32> = boundary.iter().map(|&[a, _]| uf.find(a)).collect();
    roots.sort_unstable();
    roots.dedup();
    let mut loops = vec![0i64; count];
    for r in roots {
        loops[vertex_piece[r as usize] as usize] += 1;
    }
    chi.iter().zip(&loops).map(|(&c, &b)| ((2 - c - b) / 2).max(0) as usize).collect()
}

#[derive(PartialEq)]
struct Reached(f64, u32);
impl Eq for Reached {}
impl Ord for Reached {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        o.0.total_cmp(&self.0).then_with(|| o.1.cmp(&self.1))
    }
}
impl PartialOrd for Reached {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}

/// Vertices within geodesic (edge path) distance `radius` of `seed`, with
/// their distances.
fn disc(mesh: &TriMesh, topo: &Topology, seed: u32, radius: f64) -> HashMap<u32, f64> {
    let mut dist: HashMap<u32, f64> = HashMap::from([(seed, 0.0)]);
    let mut heap = BinaryHeap::from([Reached(0.0, seed)]);
    while let Some(Reached(d, v)) = heap.pop() {
        if d > dist[&v] {
            continue;
        }
        for w in topo.neighbours(v) {
            let nd = d + dist2(mesh.positions[v as usize], mesh.positions[w as usize]).sqrt();
            if nd <= radius && dist.get(&w).is_none_or(|&old| nd < old) {
                dist.insert(w, nd);
                heap.push(Reached(nd, w));
            }
        }
    }
    dist
}

/// The faces of a disc region when it holds a handle (one connected piece,
/// genus ≥ 1, a single boundary loop of edges inside the surface), with the
/// loop as region half-edges in order.
fn handle_region(mesh: &TriMesh, topo: &Topology, reached: &HashMap<u32, f64>) -> Option<(Vec<u32>, Vec<u32>)> {
    let mut faces: Vec<u32> = reached
        .keys()
        .flat_map(|&v| topo.vertex_faces(v).iter().copied())
        .filter(|&f| mesh.faces[f as usize].iter().all(|v| reached.contains_key(v)))
        .collect();
    faces.sort_unstable();
    faces.dedup();
    let in_region: HashSet<u32> = faces.iter().copied().collect();
    // Region half-edges whose twin is outside the region: the boundary.
    let mut next: HashMap<u32, u32> = HashMap::new();
    let mut edges = 0i64;
    let mut vertices: HashSet<u32> = HashSet::new();
    for &f in &faces {
        let t = mesh.faces[f as usize];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            vertices.insert(a);
            let on_edge = topo.faces_on_edge(a, b);
            let inside = on_edge.iter().filter(|g| in_region.contains(g)).count();
            edges += if inside == 2 { 1 } else { 2 }; // counted from both sides when inside
            if inside == 1 {
                // A mesh boundary edge is not a cut the disc could close.
                if on_edge.len() != 2 || next.insert(a, b).is_some() {
                    return None;
                }
            }
        }
    }
    let edges = edges / 2;
    let chi = vertices.len() as i64 - edges + faces.len() as i64;
    // One loop through every boundary vertex, else the region is pinched or
    // has several loops (a thin part passing through the disc).
    let &start = next.keys().min()?;
    let mut looped = vec![start];
    let mut at = next[&start];
    while at != start {
        looped.push(at);
        at = *next.get(&at)?;
        if looped.len() > next.len() {
            return None;
        }
    }
    if looped.len() != next.len() {
        return None;
    }
    // One connected piece of faces (across region edges).
    let mut seen: HashSet<u32> = HashSet::from([faces[0]]);
    let mut stack = vec![faces[0]];
    while let Some(f) = stack.pop() {
        let t = mesh.faces[f as usize];
        for k in 0..3 {
            for &g in topo.faces_on_edge(t[k], t[(k + 1) % 3]).iter() {
                if in_region.contains(&g) && seen.insert(g) {
                    stack.push(g);
                }
            }
        }
    }
    if seen.len() != faces.len() {
        return None;
    }
    // chi = 2 - 2g - 1 for one piece with one boundary loop.
    let genus = (1 - chi) / 2;
    (genus >= 1 && (1 - chi) % 2 == 0).then_some((faces, looped))
}

/// Triangulates the loop `poly` (in the order of the region's half-edges,
/// so the disc keeps the region's orientation) by clipping, each time, the
/// ear of best shape whose new edge is not already an edge of the mesh
/// outside; `None` when no such ear is left.
fn disc_faces(mesh: &TriMesh, topo: &Topology, region: &HashSet<u32>, poly: &[u32]) -> Option<Vec<[u32; 3]>> {
    let outside_edge = |a: u32, b: u32| topo.faces_on_edge(a, b).iter().any(|f| !region.contains(f));
    let mut ring = poly.to_vec();
    let mut new_edges: HashSet<[u32; 2]> = HashSet::new();
    let key = |a: u32, b: u32| [a.min(b), a.max(b)];
    let mut out = Vec::with_capacity(poly.len().saturating_sub(2));
    while ring.len() > 3 {
        let n = ring.len();
        let p = |v: u32| mesh.positions[v as usize];
        let best = (0..n)
            .filter(|&i| {
                let (a, c) = (ring[(i + n - 1) % n], ring[(i + 1) % n]);
                !outside_edge(a, c) && !new_edges.contains(&key(a, c))
            })
            .map(|i| {
                let (a, b, c) = (ring[(i + n - 1) % n], ring[i], ring[(i + 1) % n]);
                (quality(p(a), p(b), p(c)), i)
            })
            .max_by(|x, y| x.0.total_cmp(&y.0).then_with(|| y.1.cmp(&x.1)))?;
        let i = best.1;
        let (a, b, c) = (ring[(i + n - 1) % n], ring[i], ring[(i + 1) % n]);
        out.push([a, b, c]);
        new_edges.insert(key(a, c));
        ring.remove(i);
    }
    if ring.len() == 3 {
        out.push([ring[0], ring[1], ring[2]]);
    }
    Some(out)
}

/// Cuts the small handles out of `repaired` (see the module docs): every
/// one that fits in a geodesic disc of radius `max_radius`. Vertices left
/// without a face are dropped; origins follow, and the disc faces get
/// [`ADDED_FACE`].
pub fn remove_small_handles(repaired: Repaired, max_radius: f64) -> (Repaired, HandleReport) {
    let mut report = HandleReport::default();
    let Repaired { mut mesh, mut vertex_origin, mut face_origin, report: repair_report } = repaired;
    let radii = [max_radius / 8.0, max_radius / 4.0, max_radius / 2.0, max_radius];
    'cuts: for _ in 0..MAX_CUTS {
        let topo = mesh.topology();
        let piece = pieces(&mesh);
        let genus = genus_of_pieces(&mesh, &topo, &piece);
        report.genus_left = genus.iter().sum();
        if report.genus_left == 0 || max_radius.is_nan() || max_radius <= 0.0 {
            break;
        }
        let mut candidate = vec![false; mesh.positions.len()];
        for (t, &p) in mesh.faces.iter().zip(&piece) {
            if genus[p as usize] > 0 {
                t.iter().for_each(|&v| candidate[v as usize] = true);
            }
        }
        for &r in &radii {
            // Seeds half a radius apart: a handle within r/2 of a point is
            // within r of the seed that covers the point.
            let mut covered = vec![false; mesh.positions.len()];
            for seed in 0..mesh.positions.len() as u32 {
                if !candidate[seed as usize] || covered[seed as usize] {
                    continue;
                }
                let reached = disc(&mesh, &topo, seed, r);
                for (&v, &d) in &reached {
                    if d <= r / 2.0 {
                        covered[v as usize] = true;
                    }
                }
                let Some((faces, ring)) = handle_region(&mesh, &topo, &reached) else { continue };
                let region: HashSet<u32> = faces.iter().copied().collect();
                let Some(fill) = disc_faces(&mesh, &topo, &region, &ring) else { continue };
                report.handles += 1;
                report.faces_removed += faces.len();
                report.faces_added += fill.len();
                let mut kept_faces = Vec::with_capacity(mesh.faces.len());
                let mut kept_origin = Vec::with_capacity(mesh.faces.len());
                for (f, (&t, &o)) in mesh.faces.iter().zip(&face_origin).enumerate() {
                    if !region.contains(&(f as u32)) {
                        kept_faces.push(t);
                        kept_origin.push(o);
                    }
                }
                kept_origin.extend(std::iter::repeat_n(ADDED_FACE, fill.len()));
                kept_faces.extend(fill);
                // Vertices inside the cut region have no face left.
                let mut used = vec![false; mesh.positions.len()];
                kept_faces.iter().flatten().for_each(|&v| used[v as usize] = true);
                let mut id = vec![u32::MAX; mesh.positions.len()];
                let mut positions = Vec::with_capacity(mesh.positions.len());
                let mut origin = Vec::with_capacity(mesh.positions.len());
                for v in 0..mesh.positions.len() {
                    if used[v] {
                        id[v] = positions.len() as u32;
                        positions.push(mesh.positions[v]);
                        origin.push(vertex_origin[v]);
                    }
                }
                kept_faces.iter_mut().for_each(|t| *t = t.map(|v| id[v as usize]));
                mesh = TriMesh { positions, faces: kept_faces };
                vertex_origin = origin;
                face_origin = kept_origin;
                continue 'cuts;
            }
        }
        break;
    }
    (Repaired { mesh, vertex_origin, face_origin, report: repair_report }, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::repair::repair;

    /// A torus of `n x m` quads (two triangles each), tube radius `r`
    /// around a circle of radius `big`, centred at `c`.
    fn torus(n: usize, m: usize, big: f64, r: f64, c: [f64; 3]) -> TriMesh {
        let mut positions = Vec::new();
        for i in 0..n {
            let u = i as f64 / n as f64 * std::f64::consts::TAU;
            for j in 0..m {
                let v = j as f64 / m as f64 * std::f64::consts::TAU;
                let rho = big + r * v.cos();
                positions.push([c[0] + rho * u.cos(), c[1] + rho * u.sin(), c[2] + r * v.sin()]);
            }
        }
        let id = |i: usize, j: usize| ((i % n) * m + j % m) as u32;
        let mut faces = Vec::new();
        for i in 0..n {
            for j in 0..m {
                faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        TriMesh { positions, faces }
    }

    fn repaired(m: &TriMesh) -> Repaired {
        repair(m).unwrap()
    }

    #[test]
    fn genus_of_sphere_torus_and_open_tube() {
        let sphere = crate::mesh::shapes::icosphere(2);
        assert_eq!(genus_per_piece(&sphere, &sphere.topology()), vec![0]);
        let t = torus(12, 8, 1.0, 0.3, [0.0; 3]);
        assert_eq!(genus_per_piece(&t, &t.topology()), vec![1]);
        // A tube (torus with one ring of quads removed) is an annulus: genus 0.
        let mut tube = t.clone();
        tube.faces.drain(0..16);
        assert_eq!(genus_per_piece(&tube, &tube.topology()), vec![0]);
    }

    #[test]
    fn a_big_handle_is_kept() {
        // The whole torus is the handle: no disc of the allowed radius holds it.
        let t = torus(24, 12, 1.0, 0.3, [0.0; 3]);
        let (out, report) = remove_small_handles(repaired(&t), 0.3);
        assert_eq!(report.handles, 0);
        assert_eq!(report.genus_left, 1);
        assert_eq!(out.mesh.faces.len(), t.faces.len());
    }

    /// A sphere with a tiny handle: a small torus whose outer half has been
    /// cut away along a meridian circle... built instead as a sphere and a
    /// small torus joined by cutting one triangle-ring from each and
    /// stitching is fiddly, so the handle is a torus glued into the sphere:
    /// remove one face of the sphere and one face of the torus and join the
    /// two triangular holes with a prism of three quads.
    fn sphere_with_small_handle() -> (TriMesh, usize) {
        let sphere = crate::mesh::shapes::icosphere(3);
        let ns = sphere.positions.len() as u32;
        // A face of the sphere and its centroid direction.
        let f0 = sphere.faces[0];
        let c: [f64; 3] = {
            let p = f0.map(|v| sphere.positions[v as usize]);
            let m = [0, 1, 2].map(|k| (p[0][k] + p[1][k] + p[2][k]) / 3.0);
            let l = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            m.map(|x| x / l * 1.02)
        };
        // A tiny torus just outside the sphere at that face.
        let t = torus(12, 6, 0.02, 0.006, c);
        let mut positions = sphere.positions.clone();
        positions.extend(&t.positions);
        let mut faces: Vec<[u32; 3]> = sphere.faces[1..].to_vec();
        // Torus faces, offset; drop its face nearest the sphere centre.
        let nearest = (0..t.faces.len())
            .min_by(|&a, &b| {
                let d = |f: usize| t.faces[f].iter().map(|&v| dist2(t.positions[v as usize], [0.0; 3])).sum::<f64>();
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let g0 = t.faces[nearest].map(|v| v + ns);
        faces.extend(t.faces.iter().enumerate().filter(|&(f, _)| f != nearest).map(|(_, f)| f.map(|v| v + ns)));
        // Prism between the sphere's hole (f0, its faces run f0's way on
        // the outside) and the torus's hole (g0): the join must run each
        // hole edge the other way round.
        let a = f0;
        // Pair g0's corners with f0's: the torus hole is seen from the
        // sphere reversed, so walk it backwards.
        let b = [g0[0], g0[2], g0[1]];
        for k in 0..3 {
            let (a0, a1, b0, b1) = (a[k], a[(k + 1) % 3], b[k], b[(k + 1) % 3]);
            faces.push([a1, a0, b0]);
            faces.push([a1, b0, b1]);
        }
        let n = faces.len();
        (TriMesh { positions, faces }, n)
    }

    #[test]
    fn a_small_handle_is_cut_out_and_the_disc_keeps_input_corners() {
        let (m, _) = sphere_with_small_handle();
        let fixed = repaired(&m);
        assert_eq!(genus_per_piece(&fixed.mesh, &fixed.mesh.topology()), vec![1], "{:?}", fixed.report);
        let (out, report) = remove_small_handles(fixed, 0.2);
        assert_eq!(report.handles, 1, "{report:?}");
        assert_eq!(report.genus_left, 0);
        let topo = out.mesh.topology();
        assert_eq!(genus_per_piece(&out.mesh, &topo), vec![0]);
        assert_eq!(topo.boundary_edges().count(), 0);
        assert_eq!(topo.non_manifold_edges().count(), 0);
        // Added faces are marked; every vertex is still an input vertex.
        let added = out.face_origin.iter().filter(|&&f| f == ADDED_FACE).count();
        assert_eq!(added, report.faces_added);
        for (v, &o) in out.vertex_origin.iter().enumerate() {
            assert_eq!(out.mesh.positions[v], m.positions[o as usize]);
        }
        // Only the handle's neighbourhood went: the sphere is intact far away.
        assert!(report.faces_removed < 200, "{report:?}");
        // Orientation stays consistent: every edge runs once each way.
        for &[a, b] in topo.edges() {
            let fwd = out.mesh.faces.iter().filter(|t| (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b)).count();
            assert_eq!(fwd, 1, "edge {a}-{b}");
        }
    }

    #[test]
    fn genus_zero_is_left_alone() {
        let s = crate::mesh::shapes::icosphere(2);
        let fixed = repaired(&s);
        let before = fixed.mesh.clone();
        let (out, report) = remove_small_handles(fixed, 1.0);
        assert_eq!(report, HandleReport::default());
        assert_eq!(out.mesh, before);
    }
}
