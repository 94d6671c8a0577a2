//! `cosma example crash`: generate a synthetic crash campaign (cosma's own
//! demo and test data for the branch analysis) and write it to disk.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Subcommand;

use crate::cli::example::crash::{Campaign, CampaignSpec};
use cosma::mesh::io::d3plot::write::WriteOptions;

/// What `cosma example` generates.
#[derive(Debug, Subcommand)]
pub enum ExampleCommand {
    /// A crash campaign: runs x steps of an axially crushed rail (with a
    /// branching dent instability) and a mildly sagging crossmember, written
    /// as LS-DYNA writes a run: one d3plot family per run (DIR/<run>/d3plot,
    /// d3plot01, ..., parts "rail" and "crossmember", and d3hsp with the
    /// normal termination line), or with `--format obj` as irregular OBJ
    /// meshes in DIR/<run>/<component>/step-NNN.obj; plus DIR/truth.json
    /// with the branch of every run and the region.
    Crash {
        /// Simulation runs.
        #[arg(long, default_value_t = 12)]
        runs: usize,
        /// Timesteps per run (step 0 is the rest shape).
        #[arg(long, default_value_t = 20)]
        steps: usize,
        /// Seed of the meshes, the branch labels and the run noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Branches of the rail's instability: 1 (none), 2 (dent out / in)
        /// or 3 (plus an axial shear bump).
        #[arg(long, default_value_t = 2)]
        branches: usize,
        /// Vertices of the rail, roughly (the crossmember gets 40 %).
        #[arg(long, default_value_t = 5000)]
        vertices: usize,
        /// How the runs are written.
        #[arg(long, value_enum, default_value_t = Format::D3plot)]
        format: Format,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
}

/// The layout of a generated campaign on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// One d3plot family per run, the components as its shell parts.
    D3plot,
    /// One OBJ file per run, component and step.
    Obj,
}

/// Which example `cosma example` generates.
#[derive(Debug, clap::Args)]
pub struct ExampleArgs {
    /// Which example.
    #[command(subcommand)]
    pub what: ExampleCommand,
}

/// Runs one `cosma example` command.
pub(super) fn run(args: &ExampleArgs) -> Result<()> {
    match &args.what {
        &ExampleCommand::Crash { runs, steps, seed, branches, vertices, format, ref out } => {
            let start = Instant::now();
            let spec = CampaignSpec { runs, steps, seed, branches, vertices };
            let campaign = Campaign::new(&spec)?;
            let summary = match format {
                Format::D3plot => campaign.write_d3plot(out, &WriteOptions::default()),
                Format::Obj => campaign.write(out),
            }
            .with_context(|| format!("writing the campaign to {}", out.display()))?;
            let seconds = start.elapsed().as_secs_f64();
            let files = match format {
                Format::D3plot => "d3plot family files",
                Format::Obj => "mesh files",
            };
            println!(
                "crash campaign (seed {seed}): {runs} runs x {steps} steps -> {} ({} {files}, {:.1} MB) in {seconds:.2} s",
                out.display(),
                summary.files,
                summary.bytes as f64 / 1e6
            );
            for c in campaign.components() {
                let mut counts = BTreeMap::<usize, usize>::new();
                for r in campaign.runs() {
                    *counts.entry(r.branch.get(&c.name).copied().unwrap_or(0)).or_default() += 1;
                }
                let counts: Vec<String> = counts
                    .iter()
                    .map(|(b, n)| format!("branch {b}: {n} run{}", if *n == 1 { "" } else { "s" }))
                    .collect();
                println!(
                    "  {}: {} vertices, {} faces, {} branch{}: {}",
                    c.name,
                    c.rest.num_vertices(),
                    c.rest.num_faces(),
                    c.branches,
                    if c.branches == 1 { "" } else { "es" },
                    counts.join(", ")
                );
                if let Some(r) = &c.region {
                    println!(
                        "    region core box {:.4?} .. {:.4?}, no dent farther than {:.4} m from it",
                        r.min, r.max, r.influence
                    );
                }
            }
            println!("  ground truth: {}", summary.truth.display());
            Ok(())
        }
    }
}
