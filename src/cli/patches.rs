//! `cosma patches`: the padded patches of a semi-regular mesh, as the
//! mesh vertex ids of every stored node in network input order.

use super::inspect::structure_report;
use super::{read, structure};
use anyhow::{Context, Result};
use cosma::semireg::{PatchSet, Rotation};
use serde::Serialize;
use std::path::PathBuf;

/// The semi-regular mesh whose padded patches `cosma patches` lists.
#[derive(Debug, clap::Args)]
pub struct PatchesArgs {
    /// Semi-regular mesh file.
    pub mesh: PathBuf,
    /// Its base mesh.
    #[arg(long)]
    pub base: PathBuf,
    /// Refinement level.
    #[arg(long)]
    pub level: Option<u32>,
    /// Rotation 0, 1 or 2 (by 0, 120, 240 degrees).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..3))]
    pub rotation: u8,
    /// Print JSON (`{"patches": [{"base_face", "padded", "unpadded"}]}`);
    /// without it, a summary.
    #[arg(long)]
    pub json: bool,
}

/// One entry of `cosma patches --json`.
#[derive(Debug, Serialize)]
struct PatchEntry<'a> {
    base_face: usize,
    padded: &'a [u32],
    unpadded: &'a [u32],
}

/// Prints a summary of the patches, or every patch's vertex ids as JSON.
pub fn run(args: &PatchesArgs) -> Result<()> {
    let PatchesArgs { mesh: mesh_path, base: base_path, level, rotation, json } = args;
    let (level, rotation, json) = (*level, *rotation, *json);
    let mesh = read(mesh_path)?;
    let (_, sr) = structure(&mesh, mesh_path, base_path, level)?;
    let rotation = Rotation::new(rotation).context("rotation must be 0, 1 or 2")?;
    let set = PatchSet::new(&sr, rotation);
    if json {
        let entries: Vec<PatchEntry> = (0..set.num_patches())
            .map(|p| PatchEntry { base_face: p, padded: set.padded(p), unpadded: set.unpadded(p) })
            .collect();
        let out = serde_json::json!({ "patches": entries });
        println!("{}", serde_json::to_string(&out)?);
    } else {
        let r = structure_report(base_path, &sr);
        println!(
            "{}: {} patches at level {}, rotation {}: {} padded nodes each ({} on the grid)",
            mesh_path.display(),
            set.num_patches(),
            sr.level(),
            rotation.index(),
            set.padded_len(),
            set.unpadded_len()
        );
        for (k, c) in &r.padding_sources {
            println!("  {k}: {c} stored nodes");
        }
        println!("  (--json prints the vertex ids)");
    }
    Ok(())
}
