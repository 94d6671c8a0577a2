//! Global least-squares fit of a semi-regular mesh to a surface.
//!
//! Local relaxation (move to the neighbours' mean, project) leaves the
//! vertices where projection bunched them: a lattice pushed onto a curved
//! piece of surface crumples, and the crumples are what a patch
//! autoencoder cannot reproduce. This fit instead minimises, over all free
//! vertices at once,
//!
//! ```text
//! E(x) = α Σ_v |x_v − mean_{w∈N(v)} x_w|²           (umbrella: even spacing)
//!      + Σ_v ((x_v − c_v)·n_v)² + β |x_v − c_v|²     (on the surface)
//!      + γ Σ_r a_r |p_r − y_r(x)|²                   (surface covered)
//!      + ω Σ_f max(0, τ ℓ_f² − A_f(x)·n_f)² / ℓ_f²    (faces kept upright)
//! ```
//!
//! - `c_v` is the closest surface point to `x_v` and `n_v` the surface's
//!   smooth normal there: the plane term lets a vertex slide along the
//!   surface freely (β is small), so its tangential place is set by the
//!   umbrella alone, as in a harmonic (Tutte-like) map of each region,
//!   which on a flat domain cannot fold and on a surface seldom does.
//! - `p_r` are the input's vertices with area weights `a_r` (mean 1) and
//!   `y_r` their closest points on the current mesh, linear in the corners
//!   of the face they fall on: the reverse half of a chamfer distance, which
//!   pulls the mesh over extremities (a hoof, an ear tip) that projection of
//!   the mesh alone never reaches.
//! - `A_f` is face `f`'s doubled area vector, `n_f` the mean of its
//!   corners' surface normals and `ℓ_f` its starting mean edge length: a
//!   hinge that is zero for every face facing the surface's way by more
//!   than the margin τ and pushes back the few that fold (a patch pinched
//!   in a narrow pocket), which the other terms alone leave folded.
//!
//! With `c`, `n` and `y_r`'s faces frozen, `E` is quadratic; each outer step
//! refreshes them and solves the normal equations by conjugate gradients
//! with a block-Jacobi preconditioner (a Gauss–Newton step), matrix-free,
//! and moves each vertex at most [`FitWeights::max_step`] of its edge
//! length. Which side of a thin sheet a vertex (or a reverse point's mesh
//! face) belongs to is judged by the mesh's normals at the start, so that
//! an ear thinner than one edge is not fitted from both sides at once.

use rayon::prelude::*;

use super::regions::{Regions, View};
use crate::mesh::geometry::{
    add, area_vector, barycentric, dist2, dot, interpolate, interpolated_normal, normalize, scale, sub, Vec3,
};
use crate::mesh::{Surface, TriMesh};

/// Weights and iteration counts of [`fit_global`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FitWeights {
    /// Umbrella weight α, relative to the plane term's 1 per vertex.
    pub smooth: f64,
    /// Tangential stiffness β towards the closest point.
    pub tangent: f64,
    /// Total weight of the reverse term relative to the total plane weight.
    pub reverse: f64,
    /// Gauss–Newton steps.
    pub outer: u32,
    /// Conjugate-gradient iterations per step.
    pub inner: u32,
    /// Longest move of a vertex in one step, in units of its mean edge
    /// length: the plane and reverse terms are linearised about the
    /// current closest points, which a longer move leaves behind.
    pub max_step: f64,
    /// Weight of the orientation term (faces kept facing the surface's way).
    pub orient: f64,
    /// Smallest signed area, as a fraction of the face's starting edge
    /// length squared, below which the orientation term pushes back.
    pub orient_margin: f64,
}

impl Default for FitWeights {
    /// Chosen on the GALLOP references (horse, camel, elephant at level
    /// 4): an umbrella of 3 keeps the faces as even as the published
    /// templates' without lifting the mesh off the surface; three short
    /// steps per level do better than a converged fit, which in a narrow
    /// pocket (behind an elephant's ear) stretches a patch across the gap.
    /// The orientation term (weight 10, margin 0.1) acts only on the few
    /// faces near a fold; with remesh's untangle passes it leaves fewer
    /// folds and a closer reconstruction than the fit without it.
    fn default() -> Self {
        Self {
            smooth: 3.0,
            tangent: 0.1,
            reverse: 1.0,
            outer: 3,
            inner: 100,
            max_step: 0.25,
            orient: 10.0,
            orient_margin: 0.1,
        }
    }
}

/// The surface fitted to.
pub(crate) struct FitTarget<'a> {
    /// The whole input surface, for vertices whose patch has no region.
    pub surface: &'a Surface,
    /// The input mesh (for its faces and positions).
    pub mesh: &'a TriMesh,
    /// Unit vertex normals of the input.
    pub vertex_normals: &'a [Vec3],
    /// The regions of the input each patch is fitted to, with each mesh
    /// vertex's patch (see [`super::regions`]); `None`: the whole surface.
    pub regions: Option<(&'a Regions, &'a [u32])>,
}

impl FitTarget<'_> {
    /// The surface mesh vertex `v` is fitted to.
    fn view(&self, v: usize) -> View<'_> {
        self.regions.and_then(|(r, patch)| r.part(patch[v])).unwrap_or(View::All(self.surface))
    }
}

/// Per free vertex: its surface point and the unit normal there. That is
/// the closest point when the surface faces the vertex's way there, else
/// the nearest point along the vertex's normal line that does (the near
/// side of a thin sheet). It is none when neither exists within three
/// edges; the vertex then follows the umbrella alone.
type Anchor = Option<(Vec3, Vec3)>;

/// One reverse residual: input point, its weight, mesh face and weights.
struct Reverse {
    point: Vec3,
    weight: f64,
    face: [u32; 3],
    bary: [f64; 3],
}

/// One active orientation residual: `(τ ℓ² − A·n) / ℓ` of a face whose
/// doubled area vector `A` has too small a component along the surface's
/// normal `n` there; `grad[k]` is its gradient in corner `k`.
struct Orient {
    face: [u32; 3],
    grad: [Vec3; 3],
    residual: f64,
}

struct System<'a> {
    rows: &'a [Vec<u32>],
    free: &'a [bool],
    anchors: Vec<Anchor>,
    reverse: Vec<Reverse>,
    orient: Vec<Orient>,
    w: FitWeights,
}

impl System<'_> {
    /// `Jᵀ(J d + r0)` where `r0` is the residual at `x` when `x` is given;
    /// `JᵀJ d` when it is not.
    fn normal(&self, d: &[Vec3], x: Option<&[Vec3]>, out: &mut [Vec3]) {
        out.iter_mut().for_each(|o| *o = [0.0; 3]);
        let alpha = self.w.smooth;
        for (v, ns) in self.rows.iter().enumerate() {
            if ns.is_empty() {
                continue;
            }
            let inv = 1.0 / ns.len() as f64;
            let mean = scale(ns.iter().fold([0.0; 3], |s, &w| add(s, d[w as usize])), inv);
            let mut u = sub(d[v], mean);
            if let Some(x) = x {
                let m = scale(ns.iter().fold([0.0; 3], |s, &w| add(s, x[w as usize])), inv);
                u = add(u, sub(x[v], m));
            }
            let u = scale(u, alpha);
            out[v] = add(out[v], u);
            for &w in ns {
                out[w as usize] = sub(out[w as usize], scale(u, inv));
            }
        }
        let beta = self.w.tangent;
        for (v, a) in self.anchors.iter().enumerate() {
            if let Some((c, n)) = a {
                let mut e = d[v];
                if let Some(x) = x {
                    e = add(e, sub(x[v], *c));
                }
                out[v] = add(out[v], add(scale(*n, dot(*n, e)), scale(e, beta)));
            }
        }
        for r in &self.reverse {
            let at =
                |p: &[Vec3]| interpolate(r.bary, p[r.face[0] as usize], p[r.face[1] as usize], p[r.face[2] as usize]);
            let mut y = at(d);
            if let Some(x) = x {
                y = add(y, sub(at(x), r.point));
            }
            for k in 0..3 {
                let o = &mut out[r.face[k] as usize];
                *o = add(*o, scale(y, r.weight * r.bary[k]));
            }
        }
        for o in &self.orient {
            let mut s: f64 = (0..3).map(|k| dot(o.grad[k], d[o.face[k] as usize])).sum();
            if x.is_some() {
                s += o.residual;
            }
            for k in 0..3 {
                let e = &mut out[o.face[k] as usize];
                *e = add(*e, scale(o.grad[k], self.w.orient * s));
            }
        }
        for (o, &f) in out.iter_mut().zip(self.free) {
            if !f {
                *o = [0.0; 3];
            }
        }
    }

    /// Inverse 3×3 diagonal blocks of `JᵀJ` (identity for fixed vertices).
    fn preconditioner(&self) -> Vec<[[f64; 3]; 3]> {
        let n = self.free.len();
        let mut diag = vec![0.0f64; n];
        for (v, ns) in self.rows.iter().enumerate() {
            if ns.is_empty() {
                continue;
            }
            let inv = 1.0 / ns.len() as f64;
            diag[v] += self.w.smooth;
            for &w in ns {
                diag[w as usize] += self.w.smooth * inv * inv;
            }
        }
        for r in &self.reverse {
            for k in 0..3 {
                diag[r.face[k] as usize] += r.weight * r.bary[k] * r.bary[k];
            }
        }
        let mut extra = vec![[[0.0; 3]; 3]; n];
        for o in &self.orient {
            for k in 0..3 {
                let g = o.grad[k];
                let m = &mut extra[o.face[k] as usize];
                for (i, row) in m.iter_mut().enumerate() {
                    for (j, e) in row.iter_mut().enumerate() {
                        *e += self.w.orient * g[i] * g[j];
                    }
                }
            }
        }
        (0..n)
            .map(|v| {
                let mut m = extra[v];
                for (i, row) in m.iter_mut().enumerate() {
                    row[i] += diag[v] + self.anchors[v].map_or(0.0, |_| self.w.tangent);
                }
                if let Some((_, nv)) = self.anchors[v] {
                    for (i, row) in m.iter_mut().enumerate() {
                        for (j, e) in row.iter_mut().enumerate() {
                            *e += nv[i] * nv[j];
                        }
                    }
                }
                let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
                if !self.free[v] || m[0][0] <= 0.0 {
                    return identity;
                }
                // A block can be singular: a vertex with no umbrella row and
                // no surface point, held by one face's orientation residual
                // (rank one). Its inverse would make the whole step NaN.
                invert3(m).unwrap_or(identity)
            })
            .collect()
    }
}

/// The inverse of `m`, `None` when it is singular (or not finite).
fn invert3(m: [[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c = |i: usize, j: usize| {
        let (i1, i2, j1, j2) = ((i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3);
        m[i1][j1] * m[i2][j2] - m[i1][j2] * m[i2][j1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    let scale = m.iter().flatten().fold(0.0f64, |s, x| s.max(x.abs()));
    if det.is_nan() || det.abs() <= 1e-12 * scale.powi(3) {
        return None;
    }
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, e) in row.iter_mut().enumerate() {
            *e = c(j, i) / det;
        }
    }
    out.iter().flatten().all(|x| x.is_finite()).then_some(out)
}

fn mul3(m: &[[f64; 3]; 3], v: Vec3) -> Vec3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

fn dot_all(a: &[Vec3], b: &[Vec3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| dot(*x, *y)).sum()
}

/// Fits `pos` (a mesh with `faces`) to `target`; see the module docs.
/// `rows[v]` are the umbrella neighbours of `v` (empty: no umbrella term
/// for `v`); only vertices with `free[v]` move.
pub(crate) fn fit_global(
    pos: &mut [Vec3],
    faces: &[[u32; 3]],
    rows: &[Vec<u32>],
    free: &[bool],
    target: &FitTarget,
    w: FitWeights,
) {
    let n = pos.len();
    let input = target.mesh;
    // Area weights of the input's vertices, mean 1, so a densely sampled
    // region does not pull harder than a coarse one.
    let mut area = vec![0.0f64; input.positions.len()];
    for t in &input.faces {
        let [a, b, c] = t.map(|v| input.positions[v as usize]);
        let s = crate::mesh::geometry::area(a, b, c) / 3.0;
        t.iter().for_each(|&v| area[v as usize] += s);
    }
    let used: Vec<usize> = (0..area.len()).filter(|&v| area[v] > 0.0).collect();
    let mean_area = used.iter().map(|&v| area[v]).sum::<f64>() / used.len().max(1) as f64;
    let free_count = free.iter().filter(|&&f| f).count().max(1);
    let gamma = w.reverse * free_count as f64 / used.len().max(1) as f64;
    // Which side of the surface each vertex belongs to is decided once, by
    // the normals it starts with: re-deciding it from the current normals
    // lets a vertex near the rim of a thin sheet (an ear thinner than one
    // mesh edge) flip to the other side, and the flips feed each other.
    let normals = crate::mesh::geometry::vertex_normals(pos, faces);
    // Mean edge length at each free vertex (its umbrella row is all its
    // neighbours): how far it looks along its normal for its own side
    // (three of them) and moves in one step.
    let edge = crate::mesh::geometry::mean_edge_lengths(pos, rows);
    // Each face's starting size, the scale of its orientation residual.
    let face_len: Vec<f64> = faces
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| pos[v as usize]);
            [(a, b), (b, c), (c, a)].iter().map(|&(x, y)| dist2(x, y).sqrt()).sum::<f64>() / 3.0
        })
        .collect();
    for _ in 0..w.outer {
        let anchors: Vec<Anchor> = (0..n)
            .into_par_iter()
            .map(|v| {
                if !free[v] {
                    return None;
                }
                let view = target.view(v);
                let c = view.closest_point(pos[v])?;
                let smooth_normal = |face: usize, p: Vec3| {
                    normalize(interpolated_normal(&input.positions, &input.faces, target.vertex_normals, face, p))
                };
                let ns = smooth_normal(c.face, c.point);
                if dot(ns, normals[v]) > 0.0 {
                    return Some((c.point, ns));
                }
                // The nearest surface faces away (the other side of a thin
                // sheet): this side is found along the vertex's normal line.
                let n = normals[v];
                let hit = view.line_hit(pos[v], n, 3.0 * edge[v], |face, q| dot(smooth_normal(face, q), n) > 0.0);
                hit.map(|(q, face, _)| (q, smooth_normal(face, q)))
            })
            .collect();
        let current = Surface::new(&TriMesh { positions: pos.to_vec(), faces: faces.to_vec() });
        let reverse: Vec<Reverse> = match &current {
            Ok(s) => used
                .par_iter()
                .filter_map(|&r| {
                    let p = input.positions[r];
                    let c = s.closest_point(p)?;
                    let face = faces[c.face];
                    let [a, b, d] = face.map(|i| pos[i as usize]);
                    // A point on the far side of a thin sheet (an ear) is not
                    // this side's to cover: pulled, the sheet would fold.
                    let fnormal = face.iter().fold([0.0; 3], |s, &i| add(s, normals[i as usize]));
                    if dot(fnormal, target.vertex_normals[r]) <= 0.0 {
                        return None;
                    }
                    Some(Reverse {
                        point: p,
                        weight: gamma * area[r] / mean_area,
                        face,
                        bary: barycentric(c.point, a, b, d),
                    })
                })
                .collect(),
            Err(_) => Vec::new(),
        };
        let orient: Vec<Orient> = if w.orient > 0.0 {
            faces
                .par_iter()
                .zip(&face_len)
                .filter_map(|(t, &len)| {
                    if len <= 0.0 || !t.iter().any(|&v| free[v as usize]) {
                        return None;
                    }
                    let nsum = t.iter().fold([0.0; 3], |s, &v| anchors[v as usize].map_or(s, |(_, n)| add(s, n)));
                    if nsum == [0.0; 3] {
                        return None;
                    }
                    let nf = normalize(nsum);
                    let [p, q, r] = t.map(|v| pos[v as usize]);
                    let g = dot(area_vector(p, q, r), nf);
                    let want = w.orient_margin * len * len;
                    if g >= want {
                        return None;
                    }
                    let c = crate::mesh::geometry::cross;
                    // d(A·n)/dp = (q − r) × n, cyclically; the residual falls as A·n grows.
                    let grad = [c(sub(q, r), nf), c(sub(r, p), nf), c(sub(p, q), nf)].map(|gk| scale(gk, -1.0 / len));
                    Some(Orient { face: *t, grad, residual: (want - g) / len })
                })
                .collect()
        } else {
            Vec::new()
        };
        let sys = System { rows, free, anchors, reverse, orient, w };
        let pre = sys.preconditioner();
        // Preconditioned CG on JᵀJ δ = −Jᵀ r.
        let zero = vec![[0.0; 3]; n];
        let mut r = vec![[0.0; 3]; n];
        sys.normal(&zero, Some(pos), &mut r);
        r.iter_mut().for_each(|e| *e = scale(*e, -1.0));
        let mut delta = vec![[0.0; 3]; n];
        let mut z: Vec<Vec3> = r.iter().zip(&pre).map(|(e, m)| mul3(m, *e)).collect();
        let mut p = z.clone();
        let mut rz = dot_all(&r, &z);
        let r0 = rz;
        let mut ap = vec![[0.0; 3]; n];
        for _ in 0..w.inner {
            if rz <= 1e-20 * r0 || rz == 0.0 {
                break;
            }
            sys.normal(&p, None, &mut ap);
            let pap = dot_all(&p, &ap);
            if pap <= 0.0 {
                break;
            }
            let a = rz / pap;
            for v in 0..n {
                delta[v] = add(delta[v], scale(p[v], a));
                r[v] = sub(r[v], scale(ap[v], a));
                z[v] = mul3(&pre[v], r[v]);
            }
            let rz_new = dot_all(&r, &z);
            let b = rz_new / rz;
            rz = rz_new;
            for v in 0..n {
                p[v] = add(z[v], scale(p[v], b));
            }
        }
        for v in 0..n {
            if free[v] && delta[v].iter().all(|x| x.is_finite()) {
                let mut d = delta[v];
                let (l, m) = (dot(d, d).sqrt(), w.max_step * edge[v]);
                if l > m {
                    d = scale(d, m / l);
                }
                pos[v] = add(pos[v], d);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An `n × n`-cell grid on `[x0, x1] × [y0, y1]` at height `z`, its
    /// faces wound so the normal points along `+z` (or `−z` with `down`).
    fn grid(n: u32, [x0, x1, y0, y1]: [f64; 4], z: f64, down: bool) -> TriMesh {
        let mut m = TriMesh::default();
        for j in 0..=n {
            for i in 0..=n {
                let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                m.positions.push([x0 + u * (x1 - x0), y0 + v * (y1 - y0), z]);
            }
        }
        let id = |i: u32, j: u32| j * (n + 1) + i;
        for j in 0..n {
            for i in 0..n {
                let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                if down {
                    m.faces.extend([[a, c, b], [a, d, c]]);
                } else {
                    m.faces.extend([[a, b, c], [a, c, d]]);
                }
            }
        }
        m
    }

    fn join(a: &TriMesh, b: &TriMesh) -> TriMesh {
        let o = a.positions.len() as u32;
        let mut m = a.clone();
        m.positions.extend(&b.positions);
        m.faces.extend(b.faces.iter().map(|t| t.map(|v| v + o)));
        m
    }

    fn fit(mesh: &mut TriMesh, input: &TriMesh, free: &[bool], w: FitWeights) {
        let topo = mesh.topology();
        let rows: Vec<Vec<u32>> = (0..mesh.positions.len() as u32)
            .map(|v| if free[v as usize] { topo.neighbours(v).collect() } else { Vec::new() })
            .collect();
        let surface = Surface::new(input).unwrap();
        let normals = crate::mesh::geometry::vertex_normals(&input.positions, &input.faces);
        let target = FitTarget { surface: &surface, mesh: input, vertex_normals: &normals, regions: None };
        fit_global(&mut mesh.positions, &mesh.faces, &rows, free, &target, w);
    }

    /// With the border held, the umbrella's minimum on a flat regular grid
    /// is that grid (every interior vertex is the mean of its six
    /// neighbours), and the plane term puts it on the surface: a grid
    /// lifted off the plane and shaken sideways comes back exactly. The
    /// surface below faces away (the underside of a thin sheet) and must
    /// not attract it.
    #[test]
    fn shaken_lifted_grid_returns_to_the_regular_grid_on_the_surface() {
        let n = 6;
        let regular = grid(n, [0.0, 1.0, 0.0, 1.0], 0.0, false);
        let input = join(&grid(4, [-0.5, 1.5, -0.5, 1.5], 0.0, false), &grid(4, [-0.5, 1.5, -0.5, 1.5], -0.02, true));
        let mut mesh = regular.clone();
        let border = |p: Vec3| p[0] == 0.0 || p[0] == 1.0 || p[1] == 0.0 || p[1] == 1.0;
        let free: Vec<bool> = mesh.positions.iter().map(|&p| !border(p)).collect();
        for (v, p) in mesh.positions.iter_mut().enumerate() {
            if free[v] {
                let s = (v as f64 * 12.9898).sin();
                let c = (v as f64 * 78.233).cos();
                *p = [p[0] + 0.04 * s, p[1] + 0.04 * c, 0.03];
            }
        }
        let w = FitWeights {
            smooth: 3.0,
            tangent: 1e-3,
            reverse: 0.0,
            outer: 12,
            inner: 200,
            max_step: 10.0,
            orient: 0.0,
            ..FitWeights::default()
        };
        fit(&mut mesh, &input, &free, w);
        for (p, q) in mesh.positions.iter().zip(&regular.positions) {
            assert!(crate::mesh::geometry::dist2(*p, *q).sqrt() < 1e-6, "{p:?} should be {q:?}");
        }
    }

    /// The reverse term covers what the mesh does not reach: a free grid
    /// over `[0, 1]²` on a surface that goes on to `x = 1.5` is pulled out
    /// towards it; without the term the umbrella alone keeps it within
    /// `[0, 1]` (it only ever shrinks a free border).
    #[test]
    fn reverse_term_pulls_the_mesh_over_uncovered_surface() {
        let input = grid(12, [0.0, 1.5, 0.0, 1.0], 0.0, false);
        let start = grid(4, [0.0, 1.0, 0.0, 1.0], 0.0, false);
        let free = vec![true; start.positions.len()];
        let reach = |reverse: f64| {
            let mut mesh = start.clone();
            let w = FitWeights { reverse, outer: 8, ..FitWeights::default() };
            fit(&mut mesh, &input, &free, w);
            mesh.positions.iter().map(|p| p[0]).fold(f64::MIN, f64::max)
        };
        assert!(reach(0.0) <= 1.0 + 1e-9, "{}", reach(0.0));
        assert!(reach(1.0) > 1.2, "{}", reach(1.0));
    }

    /// Points on the far side of a thin sheet do not pull: a grid lying
    /// exactly on the top of a sheet 0.02 thick stays there with the
    /// reverse term on, where the underside's points, were they counted,
    /// would drag it half-way down.
    #[test]
    fn far_side_of_a_thin_sheet_does_not_pull() {
        let input = join(&grid(8, [0.0, 1.0, 0.0, 1.0], 0.0, false), &grid(8, [0.0, 1.0, 0.0, 1.0], -0.02, true));
        let mut mesh = grid(8, [0.0, 1.0, 0.0, 1.0], 0.0, false);
        let free = vec![true; mesh.positions.len()];
        fit(&mut mesh, &input, &free, FitWeights::default());
        for p in &mesh.positions {
            assert!(p[2].abs() < 1e-9, "{p:?}");
        }
    }

    /// The centre of a flat 2 × 2-cell grid, border held, pushed beyond
    /// the edge between two of its neighbours folds the face they span
    /// (its signed area turns negative). No other term moves it (no
    /// umbrella, no reverse pull, and it already lies on the plane), so it
    /// stays folded without the orientation term; with it, it crosses back
    /// and every face is up again.
    #[test]
    fn orientation_term_unfolds_a_pushed_vertex() {
        let input = grid(4, [-1.0, 2.0, -1.0, 2.0], 0.0, false);
        let mut start = grid(2, [0.0, 1.0, 0.0, 1.0], 0.0, false);
        start.positions[4] = [1.1, 0.7, 0.0];
        let free: Vec<bool> = (0..9).map(|v| v == 4).collect();
        let lowest = |orient: f64| {
            let mut mesh = start.clone();
            let w =
                FitWeights { smooth: 0.0, reverse: 0.0, outer: 20, max_step: 10.0, orient, ..FitWeights::default() };
            fit(&mut mesh, &input, &free, w);
            mesh.faces
                .iter()
                .map(|t| {
                    let [p, q, r] = t.map(|v| mesh.positions[v as usize]);
                    area_vector(p, q, r)[2]
                })
                .fold(f64::MAX, f64::min)
        };
        assert!(lowest(0.0) < 0.0, "{}", lowest(0.0));
        assert!(lowest(FitWeights::default().orient) > 0.0, "{}", lowest(FitWeights::default().orient));
    }

    #[test]
    fn inverse_of_a_symmetric_block() {
        let m = [[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 4.0]];
        let i = invert3(m).unwrap();
        for (a, row) in m.iter().enumerate() {
            let product = mul3(&i, *row);
            for (b, e) in product.iter().enumerate() {
                assert!((e - if a == b { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    /// A block held by one orientation residual alone is `g gᵀ`, rank one:
    /// it has no inverse, and one made by dividing by its zero determinant
    /// turned a whole fit step into NaN.
    #[test]
    fn a_singular_block_has_no_inverse() {
        let g = [0.3, -0.2, 0.5];
        let m = [0, 1, 2].map(|i| [0, 1, 2].map(|j| g[i] * g[j]));
        assert!(invert3(m).is_none());
        assert!(invert3([[0.0; 3]; 3]).is_none());
    }
}
