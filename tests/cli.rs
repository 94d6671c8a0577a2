//! The `cosma` binary end to end on meshes it generates itself: the demo
//! writes files, `inspect` and `patches` read them back, bad input fails
//! with a message naming the file and line.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn cosma(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cosma")).args(args).output().expect("cosma runs")
}

fn ok(args: &[&str]) -> String {
    let out = cosma(args);
    assert!(out.status.success(), "cosma {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn demo(dir: &Path) {
    let text = ok(&["demo", "--basics", "--out", dir.to_str().unwrap(), "--level", "2"]);
    assert!(text.contains("level 2, 20 patches"), "{text}");
    assert!(text.contains("level 2, 128 patches"), "{text}");
}

#[test]
fn inspect_reports_counts_and_structure() {
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let mesh = dir.path().join("icosahedron-level2.obj");
    let base = dir.path().join("icosahedron-base.obj");
    let json: Value = serde_json::from_str(&ok(&["inspect", mesh.to_str().unwrap(), "--json"])).unwrap();
    // Level 2 icosahedron: V = 10 * 4^2 + 2, F = 20 * 16, E = 30 * 16.
    assert_eq!(
        (json["vertices"].as_u64(), json["faces"].as_u64(), json["edges"].as_u64()),
        (Some(162), Some(320), Some(480))
    );
    assert_eq!(json["boundary_edges"], 0);
    assert_eq!(json["valence_histogram"]["5"], 12);
    assert_eq!(json["valence_histogram"]["6"], 150);
    assert!(json.get("semi_regular").is_none());
    let json: Value = serde_json::from_str(&ok(&[
        "inspect",
        mesh.to_str().unwrap(),
        "--base",
        base.to_str().unwrap(),
        "--level",
        "2",
        "--json",
    ]))
    .unwrap();
    let s = &json["semi_regular"];
    assert_eq!((s["level"].as_u64(), s["patches"].as_u64()), (Some(2), Some(20)));
    // n = 4: 15 grid nodes, (n+7)(n+8)/2 - 9 = 57 stored, 66 in the network triangle.
    assert_eq!(s["unpadded_nodes_per_patch"], 15);
    assert_eq!(s["padded_nodes_per_patch"], 57);
    assert_eq!(s["network_nodes_per_patch"], 66);
    let text = ok(&["inspect", mesh.to_str().unwrap(), "--base", base.to_str().unwrap()]);
    assert!(text.contains("semi-regular over"), "{text}");
}

#[test]
fn patches_json_lists_every_patch_in_base_face_order() {
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let mesh = dir.path().join("rail-level2.obj");
    let base = dir.path().join("rail-base.obj");
    for rotation in ["0", "1", "2"] {
        let out = ok(&[
            "patches",
            mesh.to_str().unwrap(),
            "--base",
            base.to_str().unwrap(),
            "--level",
            "2",
            "--rotation",
            rotation,
            "--json",
        ]);
        let json: Value = serde_json::from_str(&out).unwrap();
        let patches = json["patches"].as_array().unwrap();
        assert_eq!(patches.len(), 128);
        for (k, p) in patches.iter().enumerate() {
            assert_eq!(p["base_face"], k);
            let (padded, unpadded) = (p["padded"].as_array().unwrap(), p["unpadded"].as_array().unwrap());
            assert_eq!((padded.len(), unpadded.len()), (57, 15));
            // Every grid vertex also appears among the padded ids.
            assert!(unpadded.iter().all(|v| padded.contains(v)));
        }
    }
    let out = cosma(&["patches", mesh.to_str().unwrap(), "--base", base.to_str().unwrap(), "--rotation", "3"]);
    assert!(!out.status.success());
}

#[test]
fn bad_input_names_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nv 1 0 0\nv 0 1 zero\nf 1 2 3\n").unwrap();
    let out = cosma(&["inspect", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.obj:3:"), "{err}");
    let missing = dir.path().join("missing.ply");
    let out = cosma(&["inspect", missing.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("missing.ply"), "{err}");
    // A mesh that is not semi-regular over the given base says so.
    demo(dir.path());
    let mesh = dir.path().join("rail-level2.obj");
    let base = dir.path().join("icosahedron-base.obj");
    let out = cosma(&["inspect", mesh.to_str().unwrap(), "--base", base.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("is not semi-regular over"), "{err}");
}

#[test]
fn p2s_of_a_mesh_to_itself_is_zero_and_to_a_coarser_one_is_not() {
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let fine = dir.path().join("icosahedron-level2.obj");
    let base = dir.path().join("icosahedron-base.obj");
    let json: Value =
        serde_json::from_str(&ok(&["p2s", fine.to_str().unwrap(), fine.to_str().unwrap(), "--json"])).unwrap();
    assert_eq!((json["mean"].as_f64(), json["max"].as_f64()), (Some(0.0), Some(0.0)));
    // Midpoint subdivision stays on the base's flat faces: distance 0 too.
    let json: Value =
        serde_json::from_str(&ok(&["p2s", fine.to_str().unwrap(), base.to_str().unwrap(), "--json"])).unwrap();
    assert!(json["max"].as_f64().unwrap() < 1e-20);
    // A shifted copy is off the surface.
    let mut moved = cosma::mesh::io::read_obj(&base).unwrap();
    moved.positions.iter_mut().for_each(|p| p[0] += 0.5);
    let moved_path = dir.path().join("moved.obj");
    cosma::mesh::io::write_mesh(&moved_path, &moved, None).unwrap();
    let json: Value =
        serde_json::from_str(&ok(&["p2s", moved_path.to_str().unwrap(), base.to_str().unwrap(), "--json"])).unwrap();
    assert!(json["mean"].as_f64().unwrap() > 1e-3);
}

#[test]
fn encode_prints_one_latent_per_patch_with_the_shipped_model() {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gallop-r4.safetensors");
    let dir = tempfile::tempdir().unwrap();
    let text = ok(&["demo", "--basics", "--out", dir.path().to_str().unwrap(), "--level", "4"]);
    assert!(text.contains("level 4, 20 patches"));
    let mesh = dir.path().join("icosahedron-level4.obj");
    let base = dir.path().join("icosahedron-base.obj");
    let out = ok(&[
        "encode",
        mesh.to_str().unwrap(),
        "--base",
        base.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--json",
    ]);
    let json: Value = serde_json::from_str(&out).unwrap();
    assert_eq!((json["patches"].as_u64(), json["latent"].as_u64()), (Some(20), Some(10)));
    let latents = json["latents"].as_array().unwrap();
    assert_eq!(latents.len(), 20);
    assert!(latents.iter().all(|z| z.as_array().unwrap().len() == 10));
    // A missing model is an error naming the file.
    let out =
        cosma(&["encode", mesh.to_str().unwrap(), "--base", base.to_str().unwrap(), "--model", "nope.safetensors"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("nope"), "{err}");
}

/// An open tube (48 × 12 quads split in two), written as OBJ.
fn write_tube(path: &Path, twist: f64) {
    use std::fmt::Write;
    let (around, along) = (48usize, 12usize);
    let mut s = String::new();
    for j in 0..=along {
        for i in 0..around {
            let a = std::f64::consts::TAU * i as f64 / around as f64 + twist * j as f64;
            writeln!(s, "v {} {} {}", a.cos(), a.sin(), 3.0 * j as f64 / along as f64).unwrap();
        }
    }
    let id = |i: usize, j: usize| j * around + i % around + 1;
    for j in 0..along {
        for i in 0..around {
            writeln!(s, "f {} {} {}", id(i, j), id(i + 1, j), id(i + 1, j + 1)).unwrap();
            writeln!(s, "f {} {} {}", id(i, j), id(i + 1, j + 1), id(i, j + 1)).unwrap();
        }
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn remesh_writes_the_map_and_transfer_applies_it() {
    let dir = tempfile::tempdir().unwrap();
    let tube = dir.path().join("tube.obj");
    write_tube(&tube, 0.0);
    let out = dir.path().join("remeshed");
    let report: Value = serde_json::from_str(&ok(&[
        "remesh",
        tube.to_str().unwrap(),
        "--level",
        "3",
        "--base-faces",
        "40",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    let patches = report["base_faces"].as_u64().unwrap();
    assert!((38..=42).contains(&patches), "{report}");
    assert_eq!(report["semireg_faces"].as_u64(), Some(patches * 64));
    assert!(report["quality"]["reverse"]["mean"].as_f64().unwrap() < 1e-3, "{report}");
    for f in ["base.obj", "semireg.obj", "transfer.map", "remesh.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // The written semi-regular mesh is semi-regular over the written base.
    let text =
        ok(&["inspect", out.join("semireg.obj").to_str().unwrap(), "--base", out.join("base.obj").to_str().unwrap()]);
    assert!(text.contains(&format!("level 3, {patches} patches")), "{text}");
    // A later timestep (the tube twisted) goes through the map.
    let step = dir.path().join("step.obj");
    write_tube(&step, 0.02);
    let moved = dir.path().join("step-sr.obj");
    let text = ok(&["transfer", out.to_str().unwrap(), step.to_str().unwrap(), "-o", moved.to_str().unwrap()]);
    assert!(text.contains("semi-regular vertices"), "{text}");
    let text = ok(&["inspect", moved.to_str().unwrap(), "--base", out.join("base.obj").to_str().unwrap()]);
    assert!(text.contains(&format!("level 3, {patches} patches")), "{text}");
    // Another mesh is refused, naming the mismatch.
    let other = dir.path().join("other.obj");
    std::fs::write(&other, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let res = cosma(&["transfer", out.to_str().unwrap(), other.to_str().unwrap(), "-o", moved.to_str().unwrap()]);
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("other.obj") && err.contains("3 vertices") && err.contains("built for 624"), "{err}");
}

#[test]
fn demo_once_runs_the_daemon_on_a_simulated_campaign_and_alerts() {
    let dir = tempfile::tempdir().unwrap();
    let text = ok(&["demo", "--once", "--out", dir.path().to_str().unwrap()]);
    assert!(text.contains("component rail remeshed once"), "{text}");
    // 8 runs without the dent, then 8 with it: the first dented run
    // raises the one alert, and the final clustering has the two branches.
    assert!(text.contains("ALERT run run-008"), "{text}");
    assert!(text.contains("16 runs finished, 1 alert(s)") && text.contains("0 failed, 0 duplicates"), "{text}");
    for r in 0..16 {
        assert!(text.contains(&format!("run-{r:03}: branch {}", usize::from(r >= 8))), "run {r}: {text}");
    }
    assert!(dir.path().join("daemon/analysis/rail/embedding.png").is_file());
}

#[test]
fn inspect_reads_a_generated_d3plot_family_and_names_a_femzip_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c");
    let text =
        ok(&["example", "crash", "--runs", "1", "--steps", "3", "--vertices", "600", "--out", out.to_str().unwrap()]);
    assert!(text.contains("d3plot family files"), "{text}");
    let member = out.join("run-000/d3plot01");
    let report: serde_json::Value =
        serde_json::from_str(&ok(&["inspect", member.to_str().unwrap(), "--json"])).unwrap();
    assert_eq!(report["states"], 3, "{report}");
    assert_eq!(report["word_size"], 4);
    assert_eq!(report["shells"], report["shells_triangular"], "the campaign's shells are all triangles");
    let parts: Vec<(i64, String)> = report["parts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_i64().unwrap(), p["title"].as_str().unwrap().to_string()))
        .collect();
    assert_eq!(parts, [(1, "rail".to_string()), (2, "crossmember".to_string())]);
    assert_eq!(report["times"].as_array().unwrap().len(), 3);
    let text = ok(&["inspect", out.join("run-000/d3plot").to_str().unwrap()]);
    assert!(text.contains("component rail") && text.contains("ended"), "{text}");
    // FEMZIP content is named, whatever the file is called.
    let fz = dir.path().join("model.fz");
    let mut bytes = vec![0u8; 4 * 64];
    bytes[4 * 11..4 * 12].copy_from_slice(&1i32.to_le_bytes());
    bytes[4 * 51..4 * 52].copy_from_slice(&76_893_465i32.to_le_bytes());
    std::fs::write(&fz, &bytes).unwrap();
    let res = cosma(&["inspect", fz.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success(), "{err}");
    assert!(err.contains("model.fz") && err.contains("FEMZIP"), "{err}");
}

#[test]
fn bench_analysis_finds_the_generated_branches_and_prints_each_stage() {
    let out = ok(&["bench", "analysis", "--runs", "8,10", "--steps", "8", "--patches", "40", "--json"]);
    let rows: serde_json::Value = serde_json::from_str(&out).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for (row, runs) in rows.iter().zip([8, 10]) {
        assert_eq!(row["runs"], runs);
        assert_eq!(row["found"], 2, "{row}");
        assert_eq!(row["ari"], 1.0, "{row}");
        // The region's patches tell the branches apart, the others do not.
        assert!(row["region_min"].as_f64().unwrap() > 0.9 && row["others_max"].as_f64().unwrap() <= 0.7, "{row}");
        let stages = [&row["branches"], &row["scores"], &row["judge"], &row["update"]["cold"], &row["update"]["warm"]];
        for stage in stages {
            assert!(stage["seconds"].as_f64().is_some_and(|s| s >= 0.0), "{stage}: {row}");
            assert!(stage["steps"].as_object().is_some_and(|m| !m.is_empty()), "{stage}: {row}");
        }
        // The branch search's steps are timed by name, its null included.
        assert!(row["branches"]["steps"]["branches.shape_null"].as_f64().is_some(), "{row}");
    }
    let err = String::from_utf8_lossy(&cosma(&["bench", "analysis", "--runs", "3"]).stderr).into_owned();
    assert!(err.contains("at least 4 runs"), "{err}");
}
