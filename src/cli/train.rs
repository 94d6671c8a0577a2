//! `cosma train`: trains the network on data in the GALLOP layout
//! (training itself is [`cosma::model::train`]; see [`super::network`]).

use super::network::{self, DataArgs, TrainArgs};
use anyhow::Result;
use std::path::PathBuf;

/// The data, schedule and output of `cosma train`.
#[derive(Debug, clap::Args)]
pub struct TrainModelArgs {
    /// Data and split.
    #[command(flatten)]
    pub data: DataArgs,
    /// Training options.
    #[command(flatten)]
    pub train: TrainArgs,
    /// Model file to write (safetensors; sidecar .json beside it).
    #[arg(long, short, default_value = "models/gallop-r4.safetensors")]
    pub out: PathBuf,
    /// Resume from this model file (its .optim.safetensors beside it).
    #[arg(long)]
    pub resume: Option<PathBuf>,
}

/// Trains (or resumes) and writes the model.
pub fn run(args: &TrainModelArgs) -> Result<()> {
    network::check_resume(args.resume.as_deref(), &args.out)?;
    network::train(&args.data, &args.train, &args.out, args.resume.as_deref())
}
