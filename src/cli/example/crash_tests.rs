//! Tests of the crash campaign generator ([`super::crash`]), kept apart
//! from it because integration tests include `crash.rs` itself as a
//! fixture and must not run these again.

use super::crash::*;
use cosma::mesh::geometry::dist2;
use cosma::mesh::geometry::{area_vector, dot, face_normals, norm, normalize, sub};
use cosma::mesh::io::d3plot::write::WriteOptions;
use cosma::mesh::TriMesh;
use std::collections::BTreeMap;
use std::collections::{BTreeSet, HashSet};

fn small() -> CampaignSpec {
    CampaignSpec { runs: 6, steps: 8, seed: 7, branches: 2, vertices: 2000 }
}

/// Number of connected pieces of the boundary, each a simple loop.
fn boundary_loops(mesh: &TriMesh) -> usize {
    let topo = mesh.topology();
    let mut next: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
    for [a, b] in topo.boundary_edges() {
        next.entry(a).or_default().push(b);
        next.entry(b).or_default().push(a);
    }
    assert!(next.values().all(|n| n.len() == 2), "a boundary vertex without exactly two boundary edges");
    let mut seen = BTreeSet::new();
    let mut loops = 0;
    for &start in next.keys() {
        if seen.insert(start) {
            loops += 1;
            let mut stack = vec![start];
            while let Some(v) = stack.pop() {
                stack.extend(next[&v].iter().copied().filter(|&w| seen.insert(w)));
            }
        }
    }
    loops
}

#[test]
fn rail_rest_mesh_is_an_oriented_manifold_tube_with_creases() {
    let c = Campaign::new(&CampaignSpec::default()).unwrap();
    let tube = &c.tubes[RAIL];
    let m = &c.components()[RAIL].rest;
    m.validate().unwrap();
    let topo = m.topology();
    assert_eq!(topo.non_manifold_edges().count(), 0);
    let n = m.num_vertices() as f64;
    assert!((n / 5000.0 - 1.0).abs() < 0.15, "{n} vertices for 5000 asked");
    // Each directed edge once: consistently oriented.
    let mut directed = HashSet::new();
    for f in &m.faces {
        for k in 0..3 {
            assert!(directed.insert((f[k], f[(k + 1) % 3])), "directed edge twice: face {f:?}");
        }
    }
    let unique: HashSet<[u32; 3]> = m
        .faces
        .iter()
        .map(|f| {
            let mut s = *f;
            s.sort_unstable();
            s
        })
        .collect();
    assert_eq!(unique.len(), m.num_faces(), "duplicate faces");
    // Outward: the section is centred on the axis.
    let normals = face_normals(&m.positions, &m.faces);
    for (f, nrm) in m.faces.iter().zip(&normals) {
        let c: [f64; 3] = std::array::from_fn(|a| f.iter().map(|&v| m.positions[v as usize][a]).sum::<f64>() / 3.0);
        assert!(dot(*nrm, [0.0, c[1], c[2]]) > 0.0, "face {f:?} points inward");
    }
    assert_eq!(boundary_loops(m), 2);
    // The 90° edges are exactly the four corner lines.
    let mut creases = 0;
    for (e, &[a, b]) in topo.edges().iter().enumerate() {
        let fs = topo.edge_faces(e);
        if fs.len() != 2 {
            continue;
        }
        let angle = dot(normals[fs[0] as usize], normals[fs[1] as usize]).clamp(-1.0, 1.0).acos().to_degrees();
        let corner = |v: u32| tube.material[v as usize].u == 0.0;
        if angle > 45.0 {
            assert!((angle - 90.0).abs() < 1e-3, "edge {a}-{b}: dihedral {angle}");
            assert!(corner(a) && corner(b));
            creases += 1;
        } else {
            // acos near 1 resolves only ~1e-6 degrees.
            assert!(angle < 1e-3, "wall edge {a}-{b} bends by {angle} degrees");
        }
    }
    assert_eq!(creases, 4 * (tube.rows - 1));
    // Mixed valences away from the ends, as in a solver's free mesh.
    let valences: BTreeSet<usize> =
        (0..m.num_vertices() as u32).filter(|&v| !topo.is_boundary_vertex(v)).map(|v| topo.valence(v)).collect();
    assert!(valences.len() >= 4, "valences {valences:?}");
    assert!(valences.iter().all(|v| (4..=10).contains(v)), "valences {valences:?}");
    // No sliver: every rest triangle has a reasonable shape.
    let worst = m
        .faces
        .iter()
        .map(|f| {
            let p = f.map(|v| m.positions[v as usize]);
            cosma::mesh::geometry::quality(p[0], p[1], p[2])
        })
        .fold(1.0, f64::min);
    assert!(worst > 0.2, "worst rest triangle quality {worst}");
}

#[test]
fn crossmember_is_an_open_tube_of_forty_percent_size() {
    let c = Campaign::new(&small()).unwrap();
    let m = &c.components()[CROSSMEMBER].rest;
    m.validate().unwrap();
    assert_eq!(m.topology().non_manifold_edges().count(), 0);
    assert_eq!(boundary_loops(m), 2);
    let n = m.num_vertices() as f64;
    assert!((n / 800.0 - 1.0).abs() < 0.15, "{n} vertices");
    let (lo, hi) = m.bounding_box().unwrap();
    assert!((hi[1] - lo[1] - CROSS_L).abs() < 1e-9 && (hi[0] - lo[0] - CROSS_W).abs() < 1e-9);
    assert_eq!(c.components()[CROSSMEMBER].branches, 1);
    assert!(c.components()[CROSSMEMBER].region.is_none());
}

#[test]
fn same_seed_same_positions_other_seed_other_positions() {
    let a = Campaign::new(&small()).unwrap();
    let b = Campaign::new(&small()).unwrap();
    let other = Campaign::new(&CampaignSpec { seed: 8, ..small() }).unwrap();
    for comp in 0..2 {
        assert_eq!(a.positions(3, comp, 5), b.positions(3, comp, 5));
        assert_ne!(a.positions(3, comp, 5), other.positions(3, comp, 5));
        assert_eq!(a.positions(2, comp, 0), a.components()[comp].rest.positions);
    }
    assert_eq!(a.runs(), b.runs());
    // No two runs alike.
    let last: Vec<_> = (0..6).map(|r| a.positions(r, RAIL, 7)).collect();
    for i in 0..6 {
        for j in i + 1..6 {
            assert_ne!(last[i], last[j]);
        }
    }
}

#[test]
fn remeshed_is_the_same_motion_on_other_meshes() {
    let a = Campaign::new(&small()).unwrap();
    let r = a.remeshed(99);
    assert_eq!(a.runs(), r.runs());
    assert_eq!(a.truth().runs, r.truth().runs);
    for comp in 0..2 {
        let (m, n) = (&a.components()[comp].rest, &r.components()[comp].rest);
        assert_ne!(m.faces, n.faces);
        // The same tube: the bounding boxes agree.
        assert_eq!(m.bounding_box(), n.bounding_box());
        // The corners of the two end rows are vertices of both meshes
        // (the same material points), and they move the same way.
        let shared: Vec<(usize, usize)> = (m.positions.iter().enumerate())
            .filter_map(|(i, p)| n.positions.iter().position(|q| q == p).map(|j| (i, j)))
            .collect();
        assert!(shared.len() >= 8, "{shared:?}");
        let (pa, pr, rest) = (a.positions(3, comp, 5), r.positions(3, comp, 5), a.positions(3, comp, 0));
        assert!(shared.iter().all(|&(i, j)| pa[i] == pr[j]));
        assert!(shared.iter().any(|&(i, _)| pa[i] != rest[i]));
    }
    let same = a.remeshed(small().seed);
    assert_eq!(same.mesh(2, RAIL, 4), a.mesh(2, RAIL, 4));
}

#[test]
fn branches_are_balanced_and_one_branch_means_none() {
    for (runs, k) in [(12, 2), (7, 3), (5, 2)] {
        let c = Campaign::new(&CampaignSpec { runs, branches: k, ..small() }).unwrap();
        let mut count = vec![0; k];
        for r in c.runs() {
            count[r.branch["rail"]] += 1;
            assert_eq!(r.branch["crossmember"], 0);
        }
        assert!(count.iter().max().unwrap() - count.iter().min().unwrap() <= 1, "{count:?}");
    }
    let one = Campaign::new(&CampaignSpec { branches: 1, ..small() }).unwrap();
    assert!(one.runs().iter().all(|r| r.branch["rail"] == 0 && r.onset.is_empty()));
    assert!(one.components()[RAIL].region.is_none());
    // No dent in any run: the same seed with two branches differs from
    // it only inside the region's reach (regression: with one branch
    // every run used to dent outward).
    let two = Campaign::new(&CampaignSpec { branches: 2, ..small() }).unwrap();
    let region = two.components()[RAIL].region.clone().unwrap();
    let last = small().steps - 1;
    for r in 0..one.runs().len() {
        assert_eq!(dent_growth(&one.params[r], last, small().steps), 0.0);
        let (a, b) = (one.positions(r, RAIL, last), two.positions(r, RAIL, last));
        let rest = &one.components()[RAIL].rest.positions;
        let mut differs = false;
        for v in 0..a.len() {
            if a[v] != b[v] {
                differs = true;
                assert!(region.distance(rest[v]) <= region.influence, "vertex {v} moved outside the region");
            }
        }
        assert!(differs, "run {r}: the two-branch campaign has no dent");
    }
}

/// The rail vertex nearest to the centre of the region.
fn centre_vertex(c: &Campaign) -> usize {
    let centre = c.components()[RAIL].region.as_ref().unwrap().centre();
    let rest = &c.components()[RAIL].rest.positions;
    (0..rest.len()).min_by(|&a, &b| dist2(rest[a], centre).total_cmp(&dist2(rest[b], centre))).unwrap()
}

#[test]
fn dent_goes_out_for_branch_0_and_in_for_branch_1() {
    let c = Campaign::new(&small()).unwrap();
    let v = centre_vertex(&c);
    let tube = &c.tubes[RAIL];
    let steps = c.spec.steps;
    let p0 = RunParams { branch: 0, ..c.params[0] };
    let p1 = RunParams { branch: 1, ..p0 };
    let p2 = RunParams { branch: 2, ..p0 };
    let last = steps - 1;
    let [r0, r1, r2] = [p0, p1, p2].map(|p| rail_positions(tube, &p, last, steps));
    // The dent wall faces -y: outward is more negative y.
    let outward = sub(r0[v], r1[v])[1];
    assert!(outward < -1.5 * DENT_AMPLITUDE, "outward - inward = {outward}");
    assert!(r2[v][0] - r0[v][0] > 0.5 * DENT_AMPLITUDE, "axial bump {}", r2[v][0] - r0[v][0]);
    for p in [p0, p1, p2] {
        assert_eq!(rail_positions(tube, &p, 0, steps), c.components()[RAIL].rest.positions);
        assert_eq!(dent_growth(&p, p.onset.floor() as usize, steps), 0.0);
        assert!((dent_growth(&p, last, steps) - p.dent_amplitude).abs() < 1e-15);
    }
    // Every run's own dent has the sign of its branch.
    let rest = c.components()[RAIL].rest.positions[v];
    for (r, info) in c.runs().iter().enumerate() {
        let dy = c.positions(r, RAIL, last)[v][1] - rest[1];
        let bend = c.params[r].bend[0] * (rest[0] / RAIL_L).powi(2);
        match info.branch["rail"] {
            0 => assert!(dy - bend < -0.5 * DENT_AMPLITUDE, "run {r}: {dy}"),
            _ => assert!(dy - bend > 0.5 * DENT_AMPLITUDE, "run {r}: {dy}"),
        }
    }
}

#[test]
fn far_from_the_region_the_branches_move_identically() {
    let c = Campaign::new(&CampaignSpec { branches: 3, ..small() }).unwrap();
    let region = c.components()[RAIL].region.clone().unwrap();
    let rest = &c.components()[RAIL].rest;
    let tube = &c.tubes[RAIL];
    let steps = c.spec.steps;
    let p0 = RunParams { branch: 0, ..c.params[0] };
    let runs: Vec<Vec<Vec<[f64; 3]>>> = (0..3)
        .map(|b| (0..steps).map(|s| rail_positions(tube, &RunParams { branch: b, ..p0 }, s, steps)).collect())
        .collect();
    let far: Vec<bool> = rest.positions.iter().map(|&p| region.distance(p) > region.influence).collect();
    assert!(far.iter().filter(|&&f| f).count() > rest.num_vertices() / 2);
    let mut near_moved = 0;
    for (s, ((out, inward), shear)) in runs[0].iter().zip(&runs[1]).zip(&runs[2]).enumerate() {
        for (v, &is_far) in far.iter().enumerate() {
            if is_far {
                assert_eq!(out[v], inward[v], "vertex {v} step {s}");
                assert_eq!(out[v], shear[v], "vertex {v} step {s}");
            } else if out[v] != inward[v] {
                near_moved += 1;
            }
        }
    }
    assert!(near_moved > 0);
    // A face whose centroid is far has every corner unmoved by the dent.
    for f in &rest.faces {
        let c: [f64; 3] = std::array::from_fn(|a| f.iter().map(|&v| rest.positions[v as usize][a]).sum::<f64>() / 3.0);
        if region.distance(c) > region.influence {
            for &v in f {
                assert_eq!(runs[0][steps - 1][v as usize], runs[1][steps - 1][v as usize]);
            }
        }
    }
    // The core box really is where the dent is large.
    let last = steps - 1;
    let amplitude = dent_growth(&p0, last, steps);
    for (v, &p) in rest.positions.iter().enumerate() {
        if region.distance(p) == 0.0 {
            let d = norm(dent_displacement(0, amplitude, tube.material[v]));
            assert!(d >= CORE_FRACTION * amplitude * (1.0 - 1e-9), "vertex {v}: {d}");
        }
    }
    // The crush front never reaches the region's influence.
    let slowest_front = RAIL_L - (1.0 - CRUSH_END) * RAIL_L * 1.05;
    assert!(region.max[0] + region.influence < slowest_front);
}

#[test]
fn no_face_inverts() {
    let c = Campaign::new(&CampaignSpec { branches: 3, runs: 3, ..small() }).unwrap();
    for comp in 0..2 {
        let rest = &c.components()[comp].rest;
        for run in 0..3 {
            for step in [c.spec.steps / 2, c.spec.steps - 1] {
                let p = c.positions(run, comp, step);
                for f in &rest.faces {
                    let [a, b, d] = f.map(|v| rest.positions[v as usize]);
                    let rest_area = area_vector(a, b, d);
                    let [a2, b2, d2] = f.map(|v| p[v as usize]);
                    // The deformed face projected on its rest plane keeps
                    // a good share of its area with the same sign.
                    let kept = dot(area_vector(a2, b2, d2), normalize(rest_area)) / norm(rest_area);
                    assert!(kept > 0.1, "component {comp} run {run} step {step} face {f:?}: {kept}");
                }
            }
        }
    }
}

#[test]
fn crush_shortens_the_rail_and_folds_the_walls() {
    let c = Campaign::new(&small()).unwrap();
    let last = c.spec.steps - 1;
    let (_, hi) = TriMesh { positions: c.positions(0, RAIL, last), faces: vec![] }.bounding_box().unwrap();
    assert!(hi[0] < 0.5, "rail still {} long", hi[0]);
    let cross = c.positions(0, CROSSMEMBER, last);
    let rest = &c.components()[CROSSMEMBER].rest.positions;
    let sag = cross.iter().zip(rest).map(|(p, r)| r[2] - p[2]).fold(0.0, f64::max);
    assert!(sag > 0.5 * CROSS_SAG && sag < 2.0 * CROSS_SAG, "crossmember sag {sag}");
}

#[test]
fn write_lays_out_runs_and_a_truth_that_loads_back() {
    let spec = CampaignSpec { runs: 2, steps: 3, seed: 3, branches: 2, vertices: 500 };
    let c = Campaign::new(&spec).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary = c.write(dir.path()).unwrap();
    assert_eq!(summary.files, 2 * 3 * 2);
    assert!(summary.bytes > 0);
    for run in c.runs() {
        for (ci, comp) in c.components().iter().enumerate() {
            for step in 0..3 {
                let path =
                    dir.path().join(&run.name).join(&comp.name).join(format!("{}.obj", Campaign::step_name(step)));
                let m = cosma::mesh::io::read_mesh(&path).unwrap();
                let r: usize = run.name[4..].parse().unwrap();
                assert_eq!(m, c.mesh(r, ci, step), "{}", path.display());
            }
        }
    }
    assert_eq!(summary.truth, dir.path().join("truth.json"));
    let truth = Truth::load(&summary.truth).unwrap();
    assert_eq!(truth, c.truth());
    assert_eq!(truth.runs[0].name, "run-000");
    assert_eq!(truth.components[0].vertices, c.components()[0].rest.num_vertices());
    assert!(truth.components[0].region.is_some());
    assert!(matches!(Truth::load(dir.path().join("nope.json")), Err(CrashError::Io { .. })));
}

#[test]
fn d3plot_runs_read_back_as_the_same_components() {
    let spec = CampaignSpec { runs: 2, steps: 3, seed: 3, branches: 2, vertices: 500 };
    let c = Campaign::new(&spec).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary = c.write_d3plot(dir.path(), &WriteOptions::default()).unwrap();
    assert!(summary.bytes > 0 && summary.files >= 4, "{summary:?}");
    let selection = cosma::source::parts::PartSelection::default();
    for (r, run) in c.runs().iter().enumerate() {
        let family = cosma::source::d3plot::FamilyRun::open(&dir.path().join(&run.name), &selection).unwrap();
        assert_eq!(family.num_states(), 3);
        assert_eq!(family.ended(), Some(cosma::source::Termination::Normal));
        let names: Vec<&str> = family.components().components.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["crossmember", "rail"]);
        for (k, ci) in [(0, CROSSMEMBER), (1, RAIL)] {
            for step in 0..3 {
                let got = family.read(step, k).unwrap();
                let want = c.mesh(r, ci, step);
                assert_eq!(got.mesh.faces, want.faces);
                assert_eq!(got.time, (step as f64 * STATE_INTERVAL) as f32 as f64);
                for (a, b) in got.mesh.positions.iter().zip(&want.positions) {
                    for i in 0..3 {
                        // Single precision on disk.
                        assert!((a[i] - b[i]).abs() <= 1e-6 * b[i].abs().max(1.0), "{a:?} {b:?}");
                    }
                }
            }
        }
    }
}

#[test]
fn bad_specs_name_the_field() {
    for (spec, field) in [
        (CampaignSpec { runs: 0, ..small() }, "runs"),
        (CampaignSpec { steps: 1, ..small() }, "steps"),
        (CampaignSpec { branches: 0, ..small() }, "branches"),
        (CampaignSpec { branches: 4, ..small() }, "branches"),
        (CampaignSpec { vertices: 499, ..small() }, "vertices"),
    ] {
        let e = Campaign::new(&spec).unwrap_err();
        assert!(matches!(&e, CrashError::Spec { field: f, .. } if *f == field), "{e}");
        assert!(e.to_string().contains(field), "{e}");
    }
    // The smallest valid campaign works.
    let c = Campaign::new(&CampaignSpec { runs: 1, steps: 2, branches: 3, vertices: 500, seed: 0 }).unwrap();
    assert_eq!(c.positions(0, RAIL, 0), c.components()[RAIL].rest.positions);
    assert_ne!(c.positions(0, RAIL, 1), c.components()[RAIL].rest.positions);
}
