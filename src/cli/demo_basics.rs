//! `cosma demo --basics`: example meshes refined, written, read back and
//! encoded; a fine rail remeshed and a timestep carried over; a generated
//! crash campaign analysed end to end.

use super::inspect::{mesh_report, print_report, structure_report};
use super::timing;
use super::{analyze, network, read, remesh, structure, DEFAULT_MODEL};
use crate::cli::example;
use anyhow::{Context, Result};
use cosma::mesh::{io, Scalars, TriMesh};
use cosma::semireg::subdivide;
use std::path::{Path, PathBuf};

/// Runs the basic demos into `out` (default: cosma-demo in the temp dir).
pub fn run(out: Option<PathBuf>, level: u32) -> Result<()> {
    // The model first: a missing one is said before anything is written.
    cosma::model::train::load_model(Path::new(DEFAULT_MODEL), 1).with_context(|| format!("loading {DEFAULT_MODEL}"))?;
    let out = out.unwrap_or_else(|| std::env::temp_dir().join("cosma-demo"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let examples =
        [("icosahedron", cosma::mesh::shapes::icosahedron()), ("rail", example::rail(0.12, 0.08, 0.6, 8, 8))];
    for (name, base) in examples {
        let (sr, mesh) = subdivide(&base, level)?;
        let base_path = out.join(format!("{name}-base.obj"));
        let mesh_path = out.join(format!("{name}-level{level}.obj"));
        io::write_mesh(&base_path, &base, None)?;
        io::write_mesh(&mesh_path, &mesh, None)?;
        // Per-vertex |P_i| and per-face patch id, to look at in ParaView.
        let multiplicity = cosma::semireg::multiplicity(&sr).iter().map(|&m| m as f64).collect();
        let vtk_path = out.join(format!("{name}-multiplicity.vtk"));
        io::write_mesh(&vtk_path, &mesh, Some(&Scalars::per_vertex("patches_per_vertex", multiplicity)))?;
        let patch_of_face: Vec<f64> =
            (0..sr.num_patches()).flat_map(|p| std::iter::repeat_n(p as f64, 1 << (2 * level))).collect();
        let ply_path = out.join(format!("{name}-patches.ply"));
        io::write_mesh(
            &ply_path,
            &TriMesh { positions: mesh.positions.clone(), faces: sr.faces() },
            Some(&Scalars::per_face("patch", patch_of_face)),
        )?;
        // Read the files back, as a user's files would be, and inspect them.
        let read_back = read(&mesh_path)?;
        let (_, sr2) = structure(&read_back, &mesh_path, &base_path, Some(level))?;
        let mut report = mesh_report(&mesh_path, &read_back);
        report.semi_regular = Some(structure_report(&base_path, &sr2));
        print_report(&report);
        let b = timing::patches(&read_back, &read(&base_path)?, 50)?;
        println!("  extracting all padded patches (3 rotations) of one timestep: {:.1} us", b.extract_us);
        network::demo_encode(&sr2, &read_back, Path::new(DEFAULT_MODEL))?;
        println!("  wrote {}, {}, {}", base_path.display(), vtk_path.display(), ply_path.display());
        println!();
    }
    // Remesh a fine, irregular-sized rail (a solver's component: open ends,
    // sharp corners) into a semi-regular mesh, as the daemon does once per
    // component, and carry a "later timestep" over with the map.
    let fine = example::rail(0.12, 0.08, 0.6, 48, 60);
    let fine_path = out.join("rail-fine.obj");
    io::write_mesh(&fine_path, &fine, None)?;
    let opts = cosma::semireg::RemeshOptions { level: level.min(3), base_faces: 48, ..Default::default() };
    remesh::remesh(&fine_path, &opts, &out.join("rail-remeshed"), false)?;
    let step = TriMesh {
        positions: fine.positions.iter().map(|p| [p[0] * 0.9, p[1] + 0.2 * p[0] * p[0], p[2]]).collect(),
        faces: fine.faces.clone(),
    };
    let step_path = out.join("rail-fine-step.obj");
    io::write_mesh(&step_path, &step, None)?;
    remesh::transfer(&out.join("rail-remeshed"), &step_path, &out.join("rail-remeshed-step.obj"))?;
    println!();
    // What an engineer reads: a generated crash campaign (12 runs of a rail
    // that dents outward or inward, and a crossmember that never branches)
    // analysed end to end with the shipped model.
    let campaign = out.join("campaign");
    if campaign.exists() {
        std::fs::remove_dir_all(&campaign).with_context(|| format!("clearing {}", campaign.display()))?;
    }
    let spec = example::crash::CampaignSpec { runs: 12, steps: 20, seed: 7, ..Default::default() };
    let written = example::crash::Campaign::new(&spec)?.write(&campaign)?;
    println!("generated a crash campaign: {} files in {}", written.files, campaign.display());
    analyze::analyze(&analyze::AnalyzeArgs {
        dir: campaign,
        model: PathBuf::from(DEFAULT_MODEL),
        components: Vec::new(),
        out: out.join("analysis"),
        base: None,
        base_faces: 100,
        frame: analyze::FrameArg::Auto,
        window: 0.25,
        periodic: false,
        truth: None,
        up: analyze::Up::Z,
        batch: 16,
        json: false,
    })
}
