//! `cosma interpolate`: decodes a blend of two timesteps' latents into a
//! mesh (the paper's generation experiment).

use anyhow::Result;
use std::path::PathBuf;

/// The two timesteps `cosma interpolate` blends, the model and the blend.
#[derive(Debug, clap::Args)]
pub struct InterpolateArgs {
    /// First semi-regular timestep.
    pub a: PathBuf,
    /// Second semi-regular timestep (same connectivity).
    pub b: PathBuf,
    /// Their base mesh.
    #[arg(long)]
    pub base: PathBuf,
    /// Model file (default: the GALLOP model, built in where no
    /// models/gallop-r4.safetensors is in the current directory).
    #[arg(long, default_value = "models/gallop-r4.safetensors")]
    pub model: PathBuf,
    /// Blend: 0 gives A's latents, 1 B's, 0.5 their average.
    #[arg(long, default_value_t = 0.5)]
    pub t: f64,
    /// Output mesh.
    #[arg(long, short)]
    pub out: PathBuf,
}

/// Writes the decoded blend to `args.out`.
pub fn run(args: &InterpolateArgs) -> Result<()> {
    super::analyze::interpolate(&args.a, &args.b, &args.base, &args.model, args.t, &args.out)
}
