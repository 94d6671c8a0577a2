//! `cosma p2s`: mean and max squared distance from the vertices of one
//! mesh to the surface of another (the paper's error measure).

use anyhow::Result;
use std::path::PathBuf;

/// The two meshes `cosma p2s` measures between.
#[derive(Debug, clap::Args)]
pub struct P2sArgs {
    /// Mesh whose vertices are measured.
    pub a: PathBuf,
    /// Mesh whose surface they are measured to.
    pub b: PathBuf,
    /// Print JSON (`{"mean": .., "max": ..}`).
    #[arg(long)]
    pub json: bool,
}

/// Prints the two distances (JSON with `--json`).
pub fn run(args: &P2sArgs) -> Result<()> {
    super::network::p2s(&args.a, &args.b, args.json)
}
