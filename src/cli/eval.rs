//! `cosma eval gallop`: the GALLOP table of the spectral CoSMA paper
//! (training with the published protocol first, unless given a model).

use super::network::{self, DataArgs, TrainArgs};
use anyhow::Result;
use clap::Subcommand;
use std::path::PathBuf;

/// The benchmark `cosma eval` runs.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Which benchmark.
    #[command(subcommand)]
    pub what: EvalCommand,
}

/// Benchmarks `cosma eval` knows.
#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// The GALLOP table of the spectral CoSMA paper: without --model, trains
    /// with the published protocol first.
    Gallop {
        /// Data and split (default: the published protocol).
        #[command(flatten)]
        data: DataArgs,
        /// Evaluate this model instead of training one.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Training options.
        #[command(flatten)]
        train: TrainArgs,
        /// Where a model trained here is written.
        #[arg(long, default_value = "models/gallop-r4.safetensors")]
        save: PathBuf,
        /// Write the JSON report here.
        #[arg(long)]
        report: Option<PathBuf>,
    },
}

/// Runs one `cosma eval` benchmark.
pub fn run(args: &EvalArgs) -> Result<()> {
    match &args.what {
        EvalCommand::Gallop { data, model, train, save, report } => {
            network::eval_gallop(data, model.as_deref(), train, save, report.as_deref())
        }
    }
}
