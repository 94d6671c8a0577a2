//! `cosma analyze` on the GALLOP elephant with the shipped model: the
//! patch-vs-shape distance (the paper's figure 2b) is highest on the head
//! and lowest on the body and legs.

mod common;

use std::process::Command;

#[test]
fn elephant_patch_vs_shape_is_highest_on_the_head() {
    let Some(data) = common::gallop_dir("elephant_patch_vs_shape_is_highest_on_the_head") else { return };
    let out = tempfile::tempdir().unwrap();
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/gallop-r4.safetensors");
    let run = Command::new(env!("CARGO_BIN_EXE_cosma"))
        .args(["analyze", data.join("runs").to_str().unwrap(), "--component", "elephant", "--base"])
        .arg(data.join("base"))
        .args(["--model", model, "--periodic", "--up", "y", "--json", "--out"])
        .arg(out.path())
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let reports: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let r = &reports[0];
    assert_eq!(r["patches"], 120);
    assert_eq!(r["timesteps"], 48);
    // One run of one animal: nothing to branch.
    assert_eq!(r["branches"], 1);
    let d: Vec<f64> = r["patch_vs_shape"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let z: Vec<f64> = r["patch_centroids"].as_array().unwrap().iter().map(|c| c[2].as_f64().unwrap()).collect();
    // The elephant faces +z in this frame: the front fifth of the patches
    // (by centroid) is the head with trunk and ears.
    let mut by_z: Vec<usize> = (0..120).collect();
    by_z.sort_by(|&a, &b| z[a].total_cmp(&z[b]));
    let head = &by_z[96..];
    let rest = &by_z[..72]; // hind legs, body, fore legs
    let mean = |ix: &[usize]| ix.iter().map(|&p| d[p]).sum::<f64>() / ix.len() as f64;
    let (h, b) = (mean(head), mean(rest));
    eprintln!("patch-vs-shape: head {h:.3}, body and legs {b:.3}");
    assert!(h > 1.5 * b, "head {h:.3} vs body and legs {b:.3}");
    // The 24 closest patches are all on the body and legs.
    let mut by_d: Vec<usize> = (0..120).collect();
    by_d.sort_by(|&a, &b| d[a].total_cmp(&d[b]));
    assert!(by_d[..24].iter().all(|p| !head.contains(p)), "{:?}", &by_d[..24]);
    for f in [
        "embedding.png",
        "embedding.svg",
        "patch_vs_shape.vtk",
        "patch_vs_shape.ply",
        "patch_vs_shape.png",
        "report.json",
    ] {
        assert!(out.path().join("elephant").join(f).is_file(), "{f} missing");
    }
}

#[test]
fn interpolate_decodes_a_blend_of_two_horse_steps() {
    let Some(data) = common::gallop_dir("interpolate_decodes_a_blend_of_two_horse_steps") else { return };
    let dir = tempfile::tempdir().unwrap();
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/gallop-r4.safetensors");
    let steps = data.join("runs/version_0/horse");
    let (a, b) = (steps.join("gallop-00.obj"), steps.join("gallop-10.obj"));
    let read = |p: &std::path::Path| cosma::mesh::io::read_mesh(p).unwrap();
    let mse = |x: &cosma::mesh::TriMesh, y: &cosma::mesh::TriMesh| {
        x.positions
            .iter()
            .zip(&y.positions)
            .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>())
            .sum::<f64>()
            / x.positions.len() as f64
    };
    for (t, name) in [("0", "a.obj"), ("0.5", "mid.obj")] {
        let out = dir.path().join(name);
        let run = Command::new(env!("CARGO_BIN_EXE_cosma"))
            .arg("interpolate")
            .args([&a, &b])
            .arg("--base")
            .arg(data.join("base/horse.obj"))
            .args(["--model", model, "--t", t, "-o"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    }
    let (ma, mb) = (read(&a), read(&b));
    let (at0, mid) = (read(&dir.path().join("a.obj")), read(&dir.path().join("mid.obj")));
    assert_eq!(mid.positions.len(), ma.positions.len());
    // t = 0 is A's own reconstruction (the model's error, about 1e-4 per vertex).
    assert!(mse(&at0, &ma) < 1e-3, "{}", mse(&at0, &ma));
    // The blend lies between the two poses: closer to their vertex average
    // than either pose is.
    let avg = cosma::mesh::TriMesh {
        positions: ma
            .positions
            .iter()
            .zip(&mb.positions)
            .map(|(p, q)| [0, 1, 2].map(|k| (p[k] + q[k]) / 2.0))
            .collect(),
        faces: ma.faces.clone(),
    };
    assert!(mse(&mid, &avg) < mse(&ma, &avg) / 2.0, "{} vs {}", mse(&mid, &avg), mse(&ma, &avg));
}
