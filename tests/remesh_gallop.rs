//! cosma's remesher on GALLOP's irregular reference meshes, against the
//! published semi-regular templates measured the same way, and the shipped
//! model on cosma's own remeshing.

mod common;

use cosma::mesh::io::read_obj;
use cosma::mesh::{p2s, TriMesh};
use cosma::model::codec::MeshCodec;
use cosma::semireg::{
    flipped_at_corners, flipped_faces, ingest, remesh, sliver_faces, subdivide, RemeshOptions, SemiRegular, SLIVER_DEG,
};

/// The published templates measured with `cosma p2s` (README, "Frames"):
/// template → reference and reference → template.
const TEMPLATE: [(&str, usize, f64, f64); 3] =
    [("horse", 115, 1.34e-5, 4.77e-5), ("camel", 100, 2.09e-5, 9.33e-5), ("elephant", 120, 3.72e-5, 1.24e-4)];

#[test]
fn remeshed_references_fit_as_well_as_the_published_templates() {
    let Some(dir) = common::gallop_dir("remeshed_references_fit_as_well_as_the_published_templates") else { return };
    for (animal, faces, forward_bound, reverse_bound) in TEMPLATE {
        let reference = read_obj(dir.join(format!("reference/{animal}.obj"))).unwrap();
        let r = remesh(&reference, &RemeshOptions { level: 4, base_faces: faces, ..Default::default() }).unwrap();
        let forward = p2s(&r.mesh, &reference).unwrap();
        let reverse = p2s(&reference, &r.mesh).unwrap();
        eprintln!(
            "{animal}: {} patches; P2S semireg -> reference {:.3e} (template {forward_bound:.3e}), \
             reference -> semireg {:.3e} (template {reverse_bound:.3e}); warnings {:?}",
            r.base.faces.len(),
            forward.mean,
            reverse.mean,
            r.warnings
        );
        let template = read_obj(dir.join(format!("template/{animal}.obj"))).unwrap();
        let template_folds = flipped_faces(&reference, &template).unwrap();
        let own_folds = flipped_faces(&reference, &r.mesh).unwrap();
        let template_corners = flipped_at_corners(&reference, &template).unwrap();
        let own_corners = flipped_at_corners(&reference, &r.mesh).unwrap();
        eprintln!(
            "{animal}: folded faces {own_folds} ({own_corners} at corners) of {}, template {template_folds} ({template_corners}) of {}",
            r.mesh.faces.len(),
            template.faces.len()
        );
        eprintln!(
            "{animal}: faces with an angle under {SLIVER_DEG} deg: {} (template {})",
            r.quality.sliver_faces,
            sliver_faces(&template)
        );
        let patches = r.base.faces.len() as f64;
        assert!((patches - faces as f64).abs() <= 0.05 * faces as f64, "{animal}: {patches} patches for {faces}");
        assert!(forward.mean <= forward_bound, "{animal}: forward {:.3e}", forward.mean);
        assert!(reverse.mean <= reverse_bound, "{animal}: reverse {:.3e}", reverse.mean);
        // The patches are found again from connectivity alone.
        let sr = ingest(&r.mesh, &r.base, Some(4)).unwrap();
        assert_eq!(sr.num_patches(), r.base.faces.len());
        // A later "timestep": the reference moved by an affine map. The map
        // interpolates linearly, so it must reproduce the moved mesh.
        let moved = |p: [f64; 3]| [1.1 * p[0] - 0.2 * p[1] + 0.3, 0.9 * p[1] + 0.1 * p[2], p[2] - 0.05];
        let step = TriMesh {
            positions: reference.positions.iter().map(|&p| moved(p)).collect(),
            faces: reference.faces.clone(),
        };
        let out = r.map.apply(&step).unwrap();
        for (a, b) in out.positions.iter().zip(&r.mesh.positions) {
            let m = moved(*b);
            assert!((0..3).all(|k| (a[k] - m[k]).abs() < 1e-12), "transfer {a:?} vs {m:?}");
        }
    }
}

/// Positions scaled to the published [-1, 1] frame of the timestep files.
fn normalised(mesh: &TriMesh, dir: &std::path::Path, animal: &str) -> Vec<f32> {
    let text = std::fs::read_to_string(dir.join(format!("reference/{animal}.normalization.txt"))).unwrap();
    let v: Vec<f64> = text.lines().filter(|l| !l.starts_with('#')).map(|l| l.trim().parse().unwrap()).collect();
    let (lo, hi) = (v[0], v[1]);
    mesh.positions.iter().flat_map(|p| p.map(|x| (2.0 * (x - lo) / (hi - lo) - 1.0) as f32)).collect()
}

fn mse(codec: &mut MeshCodec, x: &[f32]) -> f64 {
    let y = codec.reconstruct(x).unwrap();
    x.iter().zip(&y).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>() / (x.len() / 3) as f64
}

#[test]
fn shipped_model_reconstructs_cosmas_remeshing_like_the_published_one() {
    let test = "shipped_model_reconstructs_cosmas_remeshing_like_the_published_one";
    let Some(dir) = common::gallop_dir(test) else { return };
    let model_path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/gallop-r4.safetensors");
    let (model, _, _) = cosma::model::train::load_model(&model_path, 1).unwrap();
    let animal = "horse";
    let template = read_obj(dir.join(format!("template/{animal}.obj"))).unwrap();
    let base = read_obj(dir.join(format!("base/{animal}.obj"))).unwrap();
    let published: SemiRegular = ingest(&template, &base, Some(4)).unwrap();
    let published_mse = mse(&mut MeshCodec::new(&model, &published).unwrap(), &normalised(&template, &dir, animal));

    let reference = read_obj(dir.join(format!("reference/{animal}.obj"))).unwrap();
    let r = remesh(&reference, &RemeshOptions { level: 4, base_faces: 115, ..Default::default() }).unwrap();
    let (own, _) = subdivide(&r.base, 4).unwrap();
    let own_mse = mse(&mut MeshCodec::new(&model, &own).unwrap(), &normalised(&r.mesh, &dir, animal));
    eprintln!("{animal}: reconstruction MSE on the published template {published_mse:.3e}, on cosma's remeshing {own_mse:.3e} (ratio {:.2})", own_mse / published_mse);
    // Reconstruction quality must not depend on whose remesher made the
    // mesh: within 1.5 times the published template's (1.41 measured).
    assert!(own_mse <= 1.5 * published_mse, "own {own_mse:.3e} vs published {published_mse:.3e}");
}
