//! `cosma bench ingest`: the daemon's ingest measured from outside, the way
//! a solver sees it. A generated rail of ~15k vertices (about 1 MB per OBJ)
//! is written to a staging directory first, so the bench times the daemon
//! and not the generator; files are then published into the watched root by
//! rename, as a solver with rename-on-close does.
//!
//! - **Throughput**: every file of several runs published at once; steps
//!   per second from the first rename to the last step stored.
//! - **Latency**: one file at a time at a rate the daemon keeps up with;
//!   from each rename to its latents stored and flushed (the report the
//!   pipeline sends after the flush), p50/p95/max. The watcher's debounce
//!   is part of it: notify holds every event for `watch.debounce_ms`.

use crate::cli::example::crash::{Campaign, CampaignSpec};
use anyhow::{bail, Context, Result};
use cosma::api::metrics::Counters;
use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::serve;
use cosma::mesh::io;
use crossbeam::channel::{unbounded, Receiver};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Arguments of `cosma bench ingest`.
#[derive(Debug, clap::Args)]
pub struct BenchIngestArgs {
    /// Vertices of the generated rail (15,000 gives ~1 MB OBJ files).
    #[arg(long, default_value_t = 15_000)]
    pub vertices: usize,
    /// Runs published at once in the throughput phase.
    #[arg(long, default_value_t = 4)]
    pub runs: usize,
    /// Timesteps per run.
    #[arg(long, default_value_t = 50)]
    pub steps: usize,
    /// Interval between files in the latency phase, in milliseconds.
    #[arg(long, default_value_t = 50)]
    pub interval_ms: u64,
    /// The watcher's debounce window (`watch.debounce_ms`).
    #[arg(long, default_value_t = 20)]
    pub debounce_ms: u64,
    /// Timesteps per encode batch (`model.batch`).
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Parse workers (`pipeline.workers`).
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Threads of the network's dense products (`model.threads`).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Model file.
    #[arg(long, default_value = super::CRASH_MODEL)]
    pub model: PathBuf,
    /// Working directory, cleared first and removed after (default:
    /// cosma-bench-ingest in the system temp dir).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// What the bench measured.
#[derive(Debug, serde::Serialize)]
pub struct IngestBench {
    /// Vertices of a timestep mesh.
    pub vertices: usize,
    /// Mean OBJ file size in bytes.
    pub file_bytes: u64,
    /// Patches of the remeshed component.
    pub patches: usize,
    /// Remeshing the component (first file only).
    pub remesh_s: f64,
    /// Timesteps in the throughput phase.
    pub throughput_steps: usize,
    /// Seconds from the first rename to the last step stored.
    pub throughput_s: f64,
    /// Timesteps per second.
    pub steps_per_s: f64,
    /// Latency samples (one file at a time).
    pub latency_steps: usize,
    /// Rename → stored, median, seconds.
    pub latency_p50_s: f64,
    /// Rename → stored, 95th percentile, seconds.
    pub latency_p95_s: f64,
    /// Rename → stored, worst, seconds.
    pub latency_max_s: f64,
    /// The pipeline's own part (taken from the watcher → stored), p95.
    pub pipeline_p95_s: f64,
    /// Network time per timestep, mean over the whole bench.
    pub encode_mean_s: f64,
    /// The watcher's debounce window, seconds.
    pub debounce_s: f64,
    /// Peak resident memory of the process (VmHWM), bytes, if known.
    pub peak_rss_bytes: Option<u64>,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// Peak resident memory of this process (VmHWM), bytes, where Linux says.
pub(super) fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse::<u64>().ok().map(|kb| kb * 1024)
}

/// Stored steps as the service reports them: (run, step) → when, and the
/// pipeline's own latency.
type Stored = (String, u64, Instant, f64);

fn wait_stored(rx: &Receiver<Stored>, n: usize, what: &str) -> Result<Vec<Stored>> {
    let mut got = Vec::with_capacity(n);
    while got.len() < n {
        match rx.recv_timeout(Duration::from_secs(120)) {
            Ok(s) => got.push(s),
            Err(_) => bail!("{what}: {} of {n} timesteps stored after 120 s without progress", got.len()),
        }
    }
    Ok(got)
}

/// `cosma bench ingest`.
pub fn bench_ingest(args: &BenchIngestArgs) -> Result<()> {
    // The model before the campaign is written (the daemon would only say
    // it has none once every file is staged).
    cosma::model::train::load_model(&args.model, 1).with_context(|| format!("loading {}", args.model.display()))?;
    // A fresh directory each time: a store left from an earlier bench
    // would hold these steps already and ingest nothing.
    let dir = args.dir.clone().unwrap_or_else(|| std::env::temp_dir().join("cosma-bench-ingest"));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    let (stage, root, store) = (dir.join("stage"), dir.join("runs"), dir.join("store"));
    for d in [&stage, &root] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    // Runs: 0 warms up (remesh), 1..=runs throughput, runs+1 latency.
    let total_runs = args.runs + 2;
    let spec =
        CampaignSpec { runs: total_runs, steps: args.steps.max(2), seed: 11, branches: 2, vertices: args.vertices };
    let campaign = Campaign::new(&spec)?;
    eprintln!("bench ingest: writing {} x {} timesteps to {}", total_runs, spec.steps, stage.display());
    let mut bytes = 0u64;
    let mut vertices = 0;
    for r in 0..total_runs {
        let d = stage.join(format!("run-{r:03}")).join("rail");
        std::fs::create_dir_all(&d)?;
        for s in 0..spec.steps {
            let m = campaign.mesh(r, 0, s);
            vertices = m.positions.len();
            let p = d.join(format!("step-{s:03}.obj"));
            io::write_mesh(&p, &m, None)?;
            bytes += std::fs::metadata(&p)?.len();
        }
    }
    let file_bytes = bytes / (total_runs * spec.steps) as u64;

    let toml = format!(
        "[watch]\nroots = [{root:?}]\ndebounce_ms = {debounce}\n[model]\npath = {model:?}\nbatch = {batch}\nthreads = {threads}\n\
         [store]\npath = {store:?}\n[http]\naddress = \"127.0.0.1:0\"\n[pipeline]\nworkers = {workers}\n",
        root = root.display().to_string(),
        debounce = args.debounce_ms,
        model = args.model.display().to_string(),
        batch = args.batch,
        threads = args.threads,
        store = store.display().to_string(),
        workers = args.workers,
    );
    let cfg = Config::from_toml_str(&toml, "bench config")?;
    let (stored_tx, stored_rx) = unbounded::<Stored>();
    let (ready_tx, ready_rx) = unbounded::<(usize, f64)>();
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let counters = Arc::new(Counters::default());
    let service_counters = counters.clone();
    let service = std::thread::spawn(move || {
        serve(&cfg, stop_rx, service_counters, move |r| match r {
            Report::Ingested { run, step, latency, .. } => {
                let _ = stored_tx.send((run.clone(), *step, Instant::now(), *latency));
            }
            Report::ComponentReady { patches, seconds, .. } => {
                let _ = ready_tx.send((*patches, *seconds));
            }
            Report::Failed { path, error } => eprintln!("bench ingest: {} failed: {error}", path.display()),
            _ => {}
        })
    });
    let publish = |r: usize, s: usize| -> Result<Instant> {
        let name = format!("run-{r:03}");
        let (from, to_dir) =
            (stage.join(&name).join("rail").join(format!("step-{s:03}.obj")), root.join(&name).join("rail"));
        std::fs::create_dir_all(&to_dir)?;
        let t = Instant::now();
        std::fs::rename(&from, to_dir.join(format!("step-{s:03}.obj")))?;
        Ok(t)
    };
    let result = (|| -> Result<IngestBench> {
        // Warm-up: the first file makes the component (remeshed once).
        publish(0, 0)?;
        let (patches, remesh_s) =
            ready_rx.recv_timeout(Duration::from_secs(300)).context("the component was never ready")?;
        for s in 1..spec.steps {
            publish(0, s)?;
        }
        wait_stored(&stored_rx, spec.steps, "warm-up")?;

        // Throughput: everything at once.
        let t0 = Instant::now();
        for r in 1..=args.runs {
            for s in 0..spec.steps {
                publish(r, s)?;
            }
        }
        let n = args.runs * spec.steps;
        let got = wait_stored(&stored_rx, n, "throughput")?;
        let last = got.iter().map(|g| g.2).max().unwrap_or(t0);
        let throughput_s = last.duration_since(t0).as_secs_f64();

        // Latency: one file at a time, at a pace the daemon keeps up with.
        let r = args.runs + 1;
        let mut published: HashMap<u64, Instant> = HashMap::new();
        let mut got = Vec::new();
        for s in 0..spec.steps {
            published.insert(s as u64, publish(r, s)?);
            std::thread::sleep(Duration::from_millis(args.interval_ms));
            got.extend(stored_rx.try_iter());
        }
        let rest = spec.steps - got.len();
        got.extend(wait_stored(&stored_rx, rest, "latency")?);
        let name = format!("run-{r:03}");
        let mut lat: Vec<f64> = got
            .iter()
            .filter(|g| g.0 == name)
            .filter_map(|g| published.get(&g.1).map(|t| g.2.duration_since(*t).as_secs_f64()))
            .collect();
        let mut pipe: Vec<f64> = got.iter().map(|g| g.3).collect();
        lat.sort_by(f64::total_cmp);
        pipe.sort_by(f64::total_cmp);
        let enc = &counters.encode_seconds;
        Ok(IngestBench {
            vertices,
            file_bytes,
            patches,
            remesh_s,
            throughput_steps: n,
            throughput_s,
            steps_per_s: n as f64 / throughput_s,
            latency_steps: lat.len(),
            latency_p50_s: quantile(&lat, 0.5),
            latency_p95_s: quantile(&lat, 0.95),
            latency_max_s: lat.last().copied().unwrap_or(f64::NAN),
            pipeline_p95_s: quantile(&pipe, 0.95),
            encode_mean_s: enc.sum() / enc.count().max(1) as f64,
            debounce_s: args.debounce_ms as f64 / 1e3,
            peak_rss_bytes: peak_rss(),
        })
    })();
    let _ = stop_tx.send(());
    let summary = service.join().map_err(|_| anyhow::anyhow!("the daemon thread panicked"))??;
    let _ = std::fs::remove_dir_all(&dir);
    let b = result?;
    if summary.failed > 0 {
        bail!("{} timesteps failed during the bench", summary.failed);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&b)?);
        return Ok(());
    }
    println!(
        "bench ingest: rail of {} vertices, {:.2} MB per OBJ, {} patches (remeshed once in {:.2} s)",
        b.vertices,
        b.file_bytes as f64 / 1e6,
        b.patches,
        b.remesh_s
    );
    println!(
        "  throughput: {} timesteps in {:.2} s = {:.0} timesteps/s ({} parse workers, batch {}, {} network threads)",
        b.throughput_steps, b.throughput_s, b.steps_per_s, args.workers, args.batch, args.threads
    );
    println!(
        "  latency, rename -> stored, one file every {} ms: p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms (debounce {:.0} ms included)",
        args.interval_ms,
        b.latency_p50_s * 1e3,
        b.latency_p95_s * 1e3,
        b.latency_max_s * 1e3,
        b.debounce_s * 1e3
    );
    println!(
        "  pipeline part (taken from the watcher -> stored): p95 {:.1} ms; network {:.2} ms per timestep",
        b.pipeline_p95_s * 1e3,
        b.encode_mean_s * 1e3
    );
    if let Some(rss) = b.peak_rss_bytes {
        println!("  peak resident memory: {:.0} MB", rss as f64 / 1e6);
    }
    Ok(())
}
