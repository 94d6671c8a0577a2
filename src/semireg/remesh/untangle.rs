//! Untangling: the corners of faces still folded after a level's fit move
//! one at a time, towards their neighbours' mean or to the centre of their
//! ring's kernel, a move kept only when it leaves fewer of the vertex's
//! faces folded. After the last level the same moves reshape slivers.
//!
//! What stays folded sits where the surface is thinner than one
//! semi-regular edge (a hoof's slit, the rim of an ear) or folds into a
//! groove narrower than that (between an elephant's hind legs); fold counts
//! there are sensitive to rounding alone.

use rayon::prelude::*;

use super::quality::{flipped_mask, folds, folds_at_corners, normal_at, smallest_angle, SLIVER_DEG};
use super::target::Target;
use crate::mesh::geometry::{add, barycentric, dist2, dot, interpolated_normal, scale, sub, Vec3};
use crate::mesh::{Surface, Topology, TriMesh};
use crate::semireg::regions::vertex_patches;

/// Untangle rounds per pass at most: a pass stops early once a round lowers
/// no count, so this only bounds the worst case.
pub(super) const UNTANGLE_ROUNDS: u32 = 40;

/// Reshaping rounds after the last pass: fewer leave more slivers, more
/// gain little for their time.
pub(super) const RESHAPE_ROUNDS: u32 = 8;

/// What [`untangle`] works for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Aim {
    /// Fewer folded faces.
    Untangle,
    /// Wider angles where no fold is added (after the last pass).
    Reshape,
}

/// Untangles folds left by the fit (faces folded at their centre or at
/// their corners, see [`flipped_at_corners`](super::flipped_at_corners)).
/// Each free corner of a folded face in turn tries a full, half and quarter
/// step towards its neighbours' mean in its tangent plane, and the centre
/// of its ring's kernel (see [`chebyshev_centre`]), each put back on its
/// own side of the surface; it takes the one that leaves fewest of its
/// faces folded, if that is fewer (or, while some still fold, as many).
/// Vertices of no folded face never move, so coverage the fit reached (a
/// hoof, a tail tip) is not given up to smoothing where nothing folds.
/// Stops when a round lowers no count, or after `rounds`.
///
/// With [`Aim::Reshape`], it reshapes instead: the corners of folded faces
/// and of faces with an angle under [`SLIVER_DEG`] try the same moves, and one is
/// taken when it leaves fewer folds around the vertex, or as many and a
/// wider worst angle (by 0.1 degree at least), and when no input point its
/// faces covered ends farther than a fiftieth of an edge from them.
pub(super) fn untangle(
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
    // other's count.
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

#[cfg(test)]
mod tests {
    use super::super::quality::{flipped, sliver_faces};
    use super::super::tests::add_grid;
    use super::*;
    use crate::mesh::geometry::{face_normals, vertex_normals};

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
}
