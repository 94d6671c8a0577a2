//! `cosma encode`: the per-patch latents of one semi-regular mesh.

use anyhow::Result;
use std::path::PathBuf;

/// The mesh and model `cosma encode` encodes with.
#[derive(Debug, clap::Args)]
pub struct EncodeArgs {
    /// Semi-regular mesh.
    pub mesh: PathBuf,
    /// Its base mesh.
    #[arg(long)]
    pub base: PathBuf,
    /// Model file.
    #[arg(long)]
    pub model: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Prints the latents (JSON with `--json`).
pub fn run(args: &EncodeArgs) -> Result<()> {
    super::network::encode(&args.mesh, &args.base, &args.model, args.json)
}
