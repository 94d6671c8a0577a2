//! The `cosma` command line: one file per command, each holding its
//! argument struct (clap) and what the command does with the library.
//! `main.rs` parses, sets up logging and calls [`run`]; errors travel up as
//! `anyhow` with context and are printed once.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use cosma::mesh::{io, TriMesh};
use cosma::semireg::{ingest, SemiRegular};
use std::path::Path;

mod analyze;
mod bench;
mod bench_alerts;
mod bench_analysis;
mod bench_bus;
mod bench_d3plot;
mod bench_ingest;
mod demo;
mod demo_basics;
mod encode;
mod eval;
mod example;
mod example_cmd;
mod inspect;
mod inspect_d3plot;
mod interpolate;
mod network;
mod p2s;
mod patches;
mod query;
mod remesh;
mod retemplate;
mod serve;
mod timing;
mod train;
mod train_campaign;
mod validate;

/// cosma: spectral CoSMA analysis of deforming semi-regular surface meshes.
#[derive(Debug, Parser)]
#[command(name = "cosma", version, about)]
pub struct Cli {
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// cosma's subcommands, one file each under `cli/`.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Counts, boundary, non-manifold edges and valences of a mesh; with a
    /// base mesh, its semi-regular structure. Of an LS-DYNA d3plot family
    /// (`d3plot`, `d3plot01`, …): nodes, shells, other elements, parts and
    /// the components they become, states and their times.
    Inspect(inspect::InspectArgs),
    /// The padded patches of a semi-regular mesh: the mesh vertex ids of
    /// every stored node, in network input order.
    Patches(patches::PatchesArgs),
    /// Analyse a campaign (`DIR/<run>/<component>/<step>.obj`): remesh each
    /// component once, encode every timestep, find deformation branches
    /// without labels, score every patch, write plots and mesh files.
    Analyze(analyze::AnalyzeArgs),
    /// Decode a blend of two timesteps' latents into a mesh (the paper's
    /// generation experiment).
    Interpolate(interpolate::InterpolateArgs),
    /// Run the daemon: watch the configured roots, remesh each component
    /// once, encode and store every new timestep, update branches and
    /// scores as runs finish and raise alerts, until SIGINT or SIGTERM.
    Serve(serve::ServeArgs),
    /// Ask a running daemon what the HTTP API answers (health, metrics,
    /// components, runs, scores, embedding, VTK, alerts, failures) or
    /// follow its alerts as they come.
    Query(query::QueryArgs),
    /// Time the hot paths and print the figures.
    Bench(bench::BenchArgs),
    /// Train the network on data in the GALLOP layout (published protocol:
    /// horse and camel steps 0-33 with three rotations; validation on their
    /// steps 34-47 and the unseen elephant).
    Train(train::TrainModelArgs),
    /// Train the network on solver output in the campaign layout
    /// (`DIR/<run>/<component>/<step>.obj`), each component remeshed once
    /// as the daemon does; the last runs of each directory validate.
    TrainCampaign(train_campaign::TrainCampaignArgs),
    /// Evaluate on a benchmark: `cosma eval gallop`.
    Eval(eval::EvalArgs),
    /// Per-patch latents of one semi-regular mesh.
    Encode(encode::EncodeArgs),
    /// Mean and max squared distance from the vertices of A to the surface of B.
    P2s(p2s::P2sArgs),
    /// Remesh an irregular surface (one solver component) into a
    /// semi-regular mesh: writes base.obj, semireg.obj, transfer.map and
    /// remesh.json into DIR and prints the fit quality.
    Remesh(remesh::RemeshArgs),
    /// Carry one timestep of a remeshed component over to its semi-regular
    /// mesh with the saved map.
    Transfer(remesh::TransferArgs),
    /// Replace a stored component's template by its mesh at a chosen run
    /// and step, keeping its runs (every stored step encoded again), on a
    /// store no daemon holds; a running daemon: `POST
    /// /components/{c}/remesh`.
    Retemplate(retemplate::RetemplateArgs),
    /// Generate example data sets: `cosma example crash` writes a synthetic
    /// crash campaign (runs x steps of irregular meshes and its ground truth).
    Example(example_cmd::ExampleArgs),
    /// Check a daemon configuration file (see config/default.toml): prints
    /// `CONFIG: ok`, warnings and a summary of the effective settings, or
    /// every problem, each naming its key.
    Validate(validate::ValidateArgs),
    /// The daemon on a temporary directory, fed by a simulated solver
    /// writing a generated crash campaign as d3plot families, state by
    /// state; after a few runs a new branch appears and the alert fires.
    Demo(demo::DemoArgs),
}

/// The model the commands use when none is named: the file where the
/// current directory has it, else the copy built into the binary
/// ([`cosma::model::train::ModelSource`]).
pub const DEFAULT_MODEL: &str = "models/gallop-r4.safetensors";

/// The model the daemon and its demo use by default: trained by cosma on
/// generated crash campaigns (models/README.md).
pub const CRASH_MODEL: &str = "models/crash-r4.safetensors";

/// Runs one parsed command.
pub fn run(cli: Cli) -> Result<()> {
    match &cli.command {
        Command::Inspect(args) => inspect::run(args),
        Command::Patches(args) => patches::run(args),
        Command::Analyze(args) => analyze::analyze(args),
        Command::Interpolate(args) => interpolate::run(args),
        Command::Serve(args) => serve::run(args.config.as_deref()),
        Command::Query(args) => query::query(args),
        Command::Bench(args) => bench::run(args),
        Command::Train(args) => train::run(args),
        Command::TrainCampaign(args) => train_campaign::train_campaign(args),
        Command::Eval(args) => eval::run(args),
        Command::Encode(args) => encode::run(args),
        Command::P2s(args) => p2s::run(args),
        Command::Remesh(args) => remesh::run(args),
        Command::Transfer(args) => remesh::run_transfer(args),
        Command::Retemplate(args) => retemplate::run(args),
        Command::Example(args) => example_cmd::run(args),
        Command::Validate(args) => validate::run(args),
        Command::Demo(args) => demo::run_args(args),
    }
}

/// Reads a mesh file (OBJ, PLY or VTK).
pub(crate) fn read(path: &Path) -> Result<TriMesh> {
    Ok(io::read_mesh(path)?)
}

/// Reads `base_path` and the semi-regular structure of `mesh` over it.
pub(crate) fn structure(
    mesh: &TriMesh,
    mesh_path: &Path,
    base_path: &Path,
    level: Option<u32>,
) -> Result<(TriMesh, SemiRegular)> {
    let base = read(base_path)?;
    let sr = ingest(mesh, &base, level)
        .with_context(|| format!("{} is not semi-regular over {}", mesh_path.display(), base_path.display()))?;
    Ok((base, sr))
}
