//! End-to-end tests of [`remesh`](super::remesh()) on small meshes with known
//! shapes (a sphere, a cube, an open cylinder, a plate of slivers).

use super::*;
use crate::mesh::geometry::{dot, Vec3};
use crate::mesh::shapes::icosphere;

/// A grid of `n × n` cells on the square `[-1, 1]²` mapped by `f`,
/// appended to `m`.
pub(super) fn add_grid(m: &mut TriMesh, n: u32, f: impl Fn(f64, f64) -> Vec3) {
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

/// A flat disc of radius 1 made of `n` triangles around one centre vertex
/// (`n` rim vertices): long slivers, a centre of valence `n`.
pub(super) fn fan(n: u32) -> TriMesh {
    use std::f64::consts::TAU;
    let mut m = TriMesh { positions: vec![[0.0; 3]], faces: Vec::new() };
    for i in 0..n {
        let a = TAU * i as f64 / n as f64;
        m.positions.push([a.cos(), a.sin(), 0.0]);
        m.faces.push([0, 1 + i, 1 + (i + 1) % n]);
    }
    m
}

/// A fan of slivers is the worst case of two costs that grow faster than
/// the input: simplification around a vertex of high valence, and
/// closest-point queries against slivers whose boxes span the disc. The
/// bound is generous, so that it cannot flake; `cosma bench remesh --ngon
/// 1000` prints the figure.
#[test]
fn a_fan_triangulated_1000_gon_remeshes_in_bounded_time() {
    let m = fan(1000);
    let opts = RemeshOptions::default();
    let t = std::time::Instant::now();
    let r = remesh(&m, &opts).unwrap();
    let seconds = t.elapsed().as_secs_f64();
    assert!(seconds < 120.0, "{seconds:.1} s");
    let patches = r.base.faces.len();
    assert!((patches as f64 - 120.0).abs() <= 6.0, "{patches} patches");
    assert_eq!(r.semireg.num_patches(), patches);
    assert!(r.mesh.positions.iter().all(|p| p[2] == 0.0 && p[0].hypot(p[1]) <= 1.0 + 1e-12), "on the disc");
    // The disc is retriangulated before the fit (`retriangulate.rs`): no
    // fold, no sliver, and the base mesh as even as a well-shaped disc's.
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    assert_eq!((r.quality.flipped_faces, r.quality.sliver_faces), (0, 0), "{:?}", r.quality);
    assert!(r.quality.angles_deg[0] > 5.0 && r.quality.base_angles_deg[0] > 15.0, "{:?}", r.quality);
    assert!(r.quality.reverse.max < 1e-6, "{:?}", r.quality.reverse);
    check_map_reproduces(&r, &m);
}

/// The fan with its centre lifted: the slivers lie on a cone, none
/// coplanar, so they are retriangulated over the cone's plane and lifted
/// back onto it rather than taken as a flat region.
#[test]
fn a_fan_triangulated_cone_of_1000_slivers_remeshes_onto_the_cone_without_folds() {
    let mut m = fan(1000);
    m.positions[0][2] = 0.3;
    let r = remesh(&m, &RemeshOptions::default()).unwrap();
    assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    assert_eq!((r.quality.flipped_faces, r.quality.sliver_faces), (0, 0), "{:?}", r.quality);
    assert!(r.quality.base_angles_deg[0] > 15.0, "{:?}", r.quality);
    // Every semi-regular vertex on the cone, measured against the input.
    assert!(r.quality.forward.max < 1e-20, "{:?}", r.quality.forward);
    assert!(r.quality.reverse.max < 1e-4, "{:?}", r.quality.reverse);
    check_map_reproduces(&r, &m);
}

/// Issue 20: vertices on a line "remeshed" into 512 zero-area faces with
/// exit 0, and that step became the component's template.
#[test]
fn an_all_collinear_mesh_is_rejected_not_remeshed_into_zero_area_faces() {
    let positions: Vec<Vec3> = (0..400).map(|i| [0.01 * i as f64, 0.02 * i as f64, -0.005 * i as f64]).collect();
    let faces: Vec<[u32; 3]> =
        (0..398u32).map(|i| if i % 2 == 0 { [i, i + 1, i + 2] } else { [i + 1, i, i + 2] }).collect();
    let m = TriMesh { positions, faces };
    m.validate().unwrap();
    match remesh(&m, &RemeshOptions::default()) {
        Err(e @ RemeshError::NoArea { area, diagonal }) => {
            assert!(
                area < 1e-9
                    && (diagonal - (0.01f64.powi(2) + 0.02f64.powi(2) + 0.005f64.powi(2)).sqrt() * 399.0).abs() < 1e-9
            );
            let text = e.to_string();
            assert!(text.contains("no area") && text.contains("collinear"), "{text}");
        }
        other => panic!("expected NoArea, got {:?}", other.map(|r| r.mesh.faces.len())),
    }
}

/// Issue 20: a step of three triangles became the template (three
/// patches), and every later, valid run was refused as a new variant.
#[test]
fn a_three_triangle_mesh_is_rejected_as_too_small_for_a_template() {
    let m = TriMesh {
        positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2]],
    };
    match remesh(&m, &RemeshOptions::default()) {
        // Repair closes the three-edge hole: four faces.
        Err(e @ RemeshError::TooFewFaces { faces: 4, base_faces: 120, min: 60 }) => {
            assert!(e.to_string().contains("4 faces"), "{e}");
        }
        other => panic!("expected TooFewFaces, got {:?}", other.map(|r| r.base.faces.len())),
    }
    // Half the patches asked for is enough.
    let small = icosphere(1);
    assert_eq!(small.faces.len(), 80);
    let r = remesh(&small, &RemeshOptions { level: 2, base_faces: 160, ..Default::default() });
    assert!(!matches!(r, Err(RemeshError::TooFewFaces { .. } | RemeshError::NoArea { .. })), "{:?}", r.err());
    assert!(matches!(
        remesh(&small, &RemeshOptions { level: 2, base_faces: 161, ..Default::default() }),
        Err(RemeshError::TooFewFaces { faces: 80, min: 81, .. })
    ));
}
