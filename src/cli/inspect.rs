//! `cosma inspect`: counts, boundary, valences and bounding box of a mesh;
//! with its base mesh, the semi-regular structure and its padded patches;
//! of a d3plot family, its parts and states ([`super::inspect_d3plot`]).

use super::{inspect_d3plot, read, structure};
use anyhow::{bail, Result};
use cosma::mesh::TriMesh;
use cosma::semireg::{PadSource, PatchSet, Rotation, SemiRegular};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What `cosma inspect` reads: a mesh (with its base, the semi-regular structure too) or a d3plot family.
#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// Mesh file (.obj, .ply, .vtk) or a d3plot family member.
    pub mesh: PathBuf,
    /// Base mesh the mesh is semi-regular over.
    #[arg(long)]
    pub base: Option<PathBuf>,
    /// Refinement level (default: implied by the face counts).
    #[arg(long)]
    pub level: Option<u32>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Prints the report of `args.mesh` (JSON with `--json`).
pub fn run(args: &InspectArgs) -> Result<()> {
    let InspectArgs { mesh: mesh_path, base, level, json } = args;
    let (base, level, json) = (base.as_deref(), *level, *json);
    if level.is_some() && base.is_none() {
        bail!("--level needs --base (the base mesh the level refers to)");
    }
    if inspect_d3plot::is_d3plot(mesh_path) {
        if base.is_some() {
            bail!("--base applies to semi-regular mesh files, not to a d3plot family");
        }
        return inspect_d3plot::inspect(mesh_path, json, cosma::config::Config::default().remesh.base_faces);
    }
    let mesh = read(mesh_path)?;
    let mut report = mesh_report(mesh_path, &mesh);
    if let Some(base_path) = base {
        let (_, sr) = structure(&mesh, mesh_path, base_path, level)?;
        report.semi_regular = Some(structure_report(base_path, &sr));
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    Ok(())
}

/// What `cosma inspect` reports about a mesh.
#[derive(Debug, Serialize)]
pub(super) struct MeshReport {
    path: String,
    vertices: usize,
    faces: usize,
    edges: usize,
    boundary_edges: usize,
    non_manifold_edges: usize,
    valence_histogram: BTreeMap<usize, usize>,
    bounding_box: Option<([f64; 3], [f64; 3])>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) semi_regular: Option<StructureReport>,
}

/// The semi-regular part of [`MeshReport`].
#[derive(Debug, Serialize)]
pub(super) struct StructureReport {
    base: String,
    level: u32,
    patches: usize,
    base_vertices: usize,
    unpadded_nodes_per_patch: usize,
    padded_nodes_per_patch: usize,
    network_nodes_per_patch: usize,
    base_valence_histogram: BTreeMap<usize, usize>,
    /// Stored nodes over all patches (rotation 0), by where their value comes from.
    pub(super) padding_sources: BTreeMap<&'static str, usize>,
}

fn source_name(s: PadSource) -> &'static str {
    match s {
        PadSource::Patch => "patch",
        PadSource::Neighbour => "neighbour",
        PadSource::Irregular => "irregular_corner",
        PadSource::Boundary => "boundary",
    }
}

pub(super) fn mesh_report(path: &Path, mesh: &TriMesh) -> MeshReport {
    let topo = mesh.topology();
    MeshReport {
        path: path.display().to_string(),
        vertices: mesh.num_vertices(),
        faces: mesh.num_faces(),
        edges: topo.edges().len(),
        boundary_edges: topo.boundary_edges().count(),
        non_manifold_edges: topo.non_manifold_edges().count(),
        valence_histogram: topo.valence_histogram(),
        bounding_box: mesh.bounding_box(),
        semi_regular: None,
    }
}

pub(super) fn structure_report(base_path: &Path, sr: &SemiRegular) -> StructureReport {
    let set = PatchSet::new(sr, Rotation::ALL[0]);
    let mut padding_sources = BTreeMap::new();
    for p in 0..set.num_patches() {
        for &s in set.sources(p) {
            *padding_sources.entry(source_name(s)).or_default() += 1;
        }
    }
    StructureReport {
        base: base_path.display().to_string(),
        level: sr.level(),
        patches: sr.num_patches(),
        base_vertices: sr.num_base_vertices(),
        unpadded_nodes_per_patch: set.unpadded_len(),
        padded_nodes_per_patch: set.padded_len(),
        network_nodes_per_patch: set.layout().network_map().len(),
        base_valence_histogram: sr.base_topology().valence_histogram(),
        padding_sources,
    }
}

pub(super) fn print_report(r: &MeshReport) {
    println!("{}", r.path);
    println!("  vertices {}, faces {}, edges {}", r.vertices, r.faces, r.edges);
    println!("  boundary edges {}, non-manifold edges {}", r.boundary_edges, r.non_manifold_edges);
    let hist: Vec<String> = r.valence_histogram.iter().map(|(v, c)| format!("{v}: {c}")).collect();
    println!("  valence histogram (valence: vertices): {}", hist.join(", "));
    if let Some((lo, hi)) = r.bounding_box {
        println!("  bounding box {lo:.4?} .. {hi:.4?}");
    }
    if let Some(s) = &r.semi_regular {
        println!(
            "  semi-regular over {}: level {}, {} patches ({} base vertices)",
            s.base, s.level, s.patches, s.base_vertices
        );
        println!(
            "  nodes per patch: {} unpadded, {} padded (stored), {} in the network triangle",
            s.unpadded_nodes_per_patch, s.padded_nodes_per_patch, s.network_nodes_per_patch
        );
        let hist: Vec<String> = s.base_valence_histogram.iter().map(|(v, c)| format!("{v}: {c}")).collect();
        println!("  base valences: {}", hist.join(", "));
        let src: Vec<String> = s.padding_sources.iter().map(|(k, c)| format!("{k} {c}")).collect();
        println!("  stored nodes by source (rotation 0): {}", src.join(", "));
    }
}
