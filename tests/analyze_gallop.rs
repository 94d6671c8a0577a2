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
    for f in ["embedding.png", "embedding.svg", "patch_vs_shape.vtk", "patch_vs_shape.ply", "patch_vs_shape.png", "report.json"] {
        assert!(out.path().join("elephant").join(f).is_file(), "{f} missing");
    }
}
