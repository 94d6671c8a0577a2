//! `cosma bench`: times the hot paths and prints the figures (the
//! library's [`crate::cli::timing`] measures; this module picks the inputs).

use super::timing;
use super::{bench_alerts, bench_analysis, bench_bus, bench_d3plot, bench_ingest, network, read};
use anyhow::{bail, Context, Result};
use clap::Subcommand;
use std::path::{Path, PathBuf};

/// What `cosma bench` times.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// What to time.
    #[command(subcommand)]
    pub what: BenchCommand,
}

/// What `cosma bench` times.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The daemon's ingest from outside: timesteps/s of ~1 MB OBJ files
    /// published all at once, and rename-to-stored latency one at a time.
    Ingest(bench_ingest::BenchIngestArgs),
    /// The analysis of one component as campaigns grow: seconds per stage
    /// (branches, per-patch scores, judging a run) and peak memory, on
    /// latents generated in memory.
    Analysis(bench_analysis::BenchAnalysisArgs),
    /// Alerts on generated campaigns through the daemon, runs written
    /// state by state: false alarms, new branches alerted, and how soon
    /// the early alert came, against the generator's truth.
    Alerts(bench_alerts::BenchAlertsArgs),
    /// The cluster transport against a running nats-server: states
    /// published, taken and acked, latents written; per-state costs.
    Bus(bench_bus::BenchBusArgs),
    /// Reading d3plot families: cosma against lasso-python on a generated
    /// family (open and every state's coordinates), and one part of one
    /// state of a large model by byte ranges.
    D3plot(bench_d3plot::BenchD3plotArgs),
    /// Remeshing one irregular mesh and transferring a timestep with its map.
    Remesh {
        /// Irregular input mesh (default: the GALLOP elephant reference, under --data).
        input: Option<PathBuf>,
        /// GALLOP data directory.
        #[arg(long, default_value_os_t = cosma::gallop::default_dir())]
        data: PathBuf,
        /// Refinement level.
        #[arg(long, default_value_t = 4)]
        level: u32,
        /// Base faces asked for.
        #[arg(long, default_value_t = 120)]
        base_faces: usize,
        /// Timed repetitions of the transfer.
        #[arg(long, default_value_t = 200)]
        iterations: usize,
        /// Remesh a flat disc of N long slivers around one centre vertex
        /// (a fan-triangulated N-gon) instead of a file: the worst case of
        /// issue 20.
        #[arg(long, value_name = "N", conflicts_with = "input", value_parser = clap::value_parser!(u32).range(3..))]
        ngon: Option<u32>,
        /// With --ngon: lift the centre vertex to this height, making the
        /// disc a cone (slivers on a curved surface, none coplanar).
        #[arg(long, value_name = "H", requires = "ngon", default_value_t = 0.0)]
        apex: f64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Extraction of all padded patches of one timestep (3 rotations).
    Patches {
        /// Semi-regular mesh (default: the GALLOP horse, step 0, under --data).
        #[arg(long, requires = "base")]
        mesh: Option<PathBuf>,
        /// Its base mesh.
        #[arg(long)]
        base: Option<PathBuf>,
        /// GALLOP data directory.
        #[arg(long, default_value_os_t = cosma::gallop::default_dir())]
        data: PathBuf,
        /// Timed repetitions.
        #[arg(long, default_value_t = 200)]
        iterations: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// One Chebyshev layer, forward and backward: the engine's convolution
    /// against the candle oracle (dense Laplacian) and index-based candle ops.
    Cheb {
        /// Patches per batch.
        #[arg(long, default_value_t = 100)]
        batch: usize,
        /// Input channels.
        #[arg(long, default_value_t = 32)]
        cin: usize,
        /// Output channels.
        #[arg(long, default_value_t = 32)]
        cout: usize,
        /// Timed repetitions.
        #[arg(long, default_value_t = 10)]
        iterations: usize,
    },
    /// Encoding one timestep of a semi-regular mesh with a model.
    Encode {
        /// Model file.
        #[arg(long, default_value = "models/gallop-r4.safetensors")]
        model: PathBuf,
        /// GALLOP data directory (the horse, step 0, is encoded).
        #[arg(long, default_value_os_t = cosma::gallop::default_dir())]
        data: PathBuf,
        /// Timed repetitions.
        #[arg(long, default_value_t = 50)]
        iterations: usize,
        /// Threads of the network's blocks (the daemon's `model.threads`).
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
    /// Training epochs of the paper's network on the GALLOP protocol.
    Train {
        /// GALLOP data directory.
        #[arg(long, default_value_os_t = cosma::gallop::default_dir())]
        data: PathBuf,
        /// Epochs to time.
        #[arg(long, default_value_t = 1)]
        epochs: usize,
        /// Threads of the dense products.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Runs one `cosma bench` command.
pub fn run(args: &BenchArgs) -> Result<()> {
    match &args.what {
        BenchCommand::Ingest(args) => bench_ingest::bench_ingest(args),
        BenchCommand::D3plot(args) => bench_d3plot::bench_d3plot(args),
        BenchCommand::Analysis(args) => bench_analysis::bench_analysis(args),
        BenchCommand::Alerts(args) => bench_alerts::bench_alerts(args),
        BenchCommand::Bus(args) => bench_bus::bench_bus(args),
        BenchCommand::Patches { mesh, base, data, iterations, json } => {
            patches(mesh.clone(), base.clone(), data, *iterations, *json)
        }
        BenchCommand::Train { data, epochs, threads, json } => {
            let gallop = cosma::gallop::Gallop::load(data)
                .with_context(|| format!("loading the GALLOP data from {}", data.display()))?;
            let b = timing::train(&gallop, *epochs, *threads)?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&b)?);
            } else {
                println!("{b}");
            }
            Ok(())
        }
        BenchCommand::Remesh { input, data, level, base_faces, iterations, ngon, apex, json } => {
            let (path, mesh) = match ngon {
                Some(n) if *apex != 0.0 => {
                    if !apex.is_finite() {
                        bail!("--apex {apex} is not a finite height");
                    }
                    let mut m = fan(*n);
                    m.positions[0][2] = *apex;
                    (PathBuf::from(format!("fan-triangulated cone of {n} slivers, apex at height {apex}")), m)
                }
                Some(n) => (PathBuf::from(format!("fan-triangulated {n}-gon")), fan(*n)),
                None => {
                    let path = input.clone().unwrap_or_else(|| data.join("reference/elephant.obj"));
                    let mesh = read(&path)?;
                    (path, mesh)
                }
            };
            let opts = cosma::semireg::RemeshOptions { level: *level, base_faces: *base_faces, ..Default::default() };
            let b =
                timing::remesh(&mesh, &opts, *iterations).with_context(|| format!("remeshing {}", path.display()))?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&b)?);
            } else {
                println!("{}: {b}", path.display());
            }
            Ok(())
        }
        BenchCommand::Cheb { batch, cin, cout, iterations } => {
            println!("{}", timing::cheb(*batch, *cin, *cout, 6, *iterations)?);
            Ok(())
        }
        BenchCommand::Encode { model, data, iterations, threads } => {
            network::bench_encode(model, data, *iterations, *threads)
        }
    }
}

/// A flat unit disc of `n` triangles around one centre vertex.
fn fan(n: u32) -> cosma::mesh::TriMesh {
    let mut m = cosma::mesh::TriMesh { positions: vec![[0.0; 3]], faces: Vec::new() };
    for i in 0..n {
        let a = std::f64::consts::TAU * i as f64 / n as f64;
        m.positions.push([a.cos(), a.sin(), 0.0]);
        m.faces.push([0, 1 + i, 1 + (i + 1) % n]);
    }
    m
}

fn patches(mesh: Option<PathBuf>, base: Option<PathBuf>, data: &Path, iterations: usize, json: bool) -> Result<()> {
    let (mesh_path, base_path) = match (mesh, base) {
        (Some(m), Some(b)) => (m, b),
        (None, None) => (data.join("runs/version_0/horse/gallop-00.obj"), data.join("base/horse.obj")),
        _ => bail!("give both --mesh and --base, or neither (then the GALLOP horse under --data is used)"),
    };
    if !mesh_path.exists() {
        bail!("{} does not exist: pass --data DIR (the GALLOP directory) or --mesh and --base", mesh_path.display());
    }
    let mesh = read(&mesh_path)?;
    let base = read(&base_path)?;
    let b = timing::patches(&mesh, &base, iterations)
        .with_context(|| format!("{} is not semi-regular over {}", mesh_path.display(), base_path.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&b)?);
    } else {
        println!("bench patches: {}", mesh_path.display());
        println!("{b}");
    }
    Ok(())
}
