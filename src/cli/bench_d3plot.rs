//! `cosma bench d3plot`: reading LS-DYNA d3plot families, cosma's reader
//! against lasso-python's `D3plot` on the same files in the same run.
//!
//! The bench writes its own families with cosma's writer
//! ([`cosma::mesh::io::d3plot::write`]): a gently curved plate of quads,
//! single precision, whose states carry the moving coordinates and one
//! deletion flag per shell and nothing else (no velocities, no shell
//! words), so that 490,000 nodes and 20 states make the issue's ~176 MB.
//! Parts are bands of rows, so that every part of a plate of N nodes has
//! about `--part-nodes` nodes, numbered contiguously as crash models number
//! a part's nodes.
//!
//! - **All coordinates**: cosma opens the family and reads every state's
//!   coordinates; lasso-python runs `D3plot(path, state_array_filter=
//!   [ArrayType.node_displacement])` (its array of current coordinates) in
//!   a Python subprocess that times only that call and the sum over the
//!   array, so interpreter start-up and imports are not counted. Both sum
//!   the coordinates (which touches every value) and the sums must agree.
//!   The two alternate, cosma then lasso, `--repeats` times.
//! - **One part of a large model**: one state of one part of a 2M-node
//!   model read with [`D3plot::read_coordinates`], counting the bytes read
//!   against the state's and its coordinate block's size.
//!
//! The families are read right after they are written, so every run reads
//! from the page cache: the figures are the readers' own cost, not the
//! disk's. The first run of each reader comes right after the writing (its
//! dirty pages may still be under writeback) and is often slower, which is
//! why it is shown apart; the median is the figure to compare.

use anyhow::{bail, Context, Result};
use cosma::mesh::io::d3plot::write::{FamilyWriter, PartOut, ShellModel, ShellOut, ShellVariables, WriteOptions};
use cosma::mesh::io::d3plot::D3plot;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The Python side: times lasso-python reading the family's coordinates and
/// prints one JSON line. Kept here so that the repository holds no Python.
const LASSO_SCRIPT: &str = r#"# Written by `cosma bench d3plot`: lasso-python reading a d3plot family's
# node coordinates; prints {"seconds", "sum", "states", "nodes"} as JSON.
import json
import sys
import time

try:
    import numpy as np
    from lasso.dyna import ArrayType, D3plot
except ImportError as e:
    print(json.dumps({"error": "cannot import lasso-python: %s" % e}))
    sys.exit(3)

t = time.perf_counter()
d3plot = D3plot(sys.argv[1], state_array_filter=[ArrayType.node_displacement])
coordinates = d3plot.arrays[ArrayType.node_displacement]
total = float(coordinates.sum(dtype=np.float64))
seconds = time.perf_counter() - t
print(json.dumps({"seconds": seconds, "sum": total,
                  "states": int(coordinates.shape[0]), "nodes": int(coordinates.shape[1])}))
"#;

/// How to get an interpreter with lasso-python, for the notes and errors.
const LASSO_HINT: &str = "python3 -m venv V && V/bin/pip install lasso-python, then --python V/bin/python \
                          (or COSMA_LASSO_PYTHON=V/bin/python)";

/// Arguments of `cosma bench d3plot`.
#[derive(Debug, clap::Args)]
pub struct BenchD3plotArgs {
    /// Nodes of the family read whole (a plate of about sqrt(N) x sqrt(N)).
    #[arg(long, default_value_t = 490_000)]
    pub nodes: usize,
    /// States of that family.
    #[arg(long, default_value_t = 20)]
    pub states: usize,
    /// Nodes of a part (parts are bands of plate rows).
    #[arg(long, default_value_t = 20_000)]
    pub part_nodes: usize,
    /// Nodes of the large model one part of which is read.
    #[arg(long, default_value_t = 2_000_000)]
    pub model_nodes: usize,
    /// Timed runs of each reader, alternating.
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Python interpreter with lasso-python (default: $COSMA_LASSO_PYTHON;
    /// without either, the lasso side is skipped).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Scratch directory, kept after the run with the families in it (its
    /// subdirectories `family` and `model` are replaced). Default: a fresh
    /// directory in the system temp dir, removed after. The default sizes
    /// take about 320 MB.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// What the bench measured.
#[derive(Debug, serde::Serialize)]
pub struct D3plotBench {
    /// Nodes of the family read whole.
    pub nodes: usize,
    /// Its shells.
    pub shells: usize,
    /// Its parts.
    pub parts: usize,
    /// Its states.
    pub states: usize,
    /// Its size on disk, all members, bytes.
    pub family_bytes: u64,
    /// Bytes of one state.
    pub state_bytes: u64,
    /// cosma, open and read every state's coordinates, seconds per run in
    /// run order.
    pub cosma_s: Vec<f64>,
    /// Fastest cosma run.
    pub cosma_min_s: f64,
    /// Median cosma run.
    pub cosma_median_s: f64,
    /// Sum of every coordinate of every state, as cosma read them.
    pub cosma_sum: f64,
    /// lasso-python, seconds per run in run order (empty when skipped).
    pub lasso_s: Vec<f64>,
    /// Fastest lasso-python run.
    pub lasso_min_s: Option<f64>,
    /// Median lasso-python run.
    pub lasso_median_s: Option<f64>,
    /// The same sum as lasso-python read the coordinates.
    pub lasso_sum: Option<f64>,
    /// Median lasso-python over median cosma.
    pub ratio: Option<f64>,
    /// Why the lasso side was skipped.
    pub lasso_skipped: Option<String>,
    /// The part read from the large model.
    pub part: PartBench,
}

/// One state of one part of a large model, read by node indices.
#[derive(Debug, serde::Serialize)]
pub struct PartBench {
    /// Nodes of the model.
    pub model_nodes: usize,
    /// The part's id.
    pub part_id: i64,
    /// Nodes of the part (those of its shells).
    pub part_nodes: usize,
    /// The state read (0-based).
    pub state: usize,
    /// Bytes of that state.
    pub state_bytes: u64,
    /// Bytes of its coordinate block (every node's coordinates).
    pub coordinate_bytes: u64,
    /// Bytes the part's read took ([`D3plot::bytes_read`] before and after).
    pub bytes_read: u64,
    /// Opening the model (geometry and state scan), seconds.
    pub open_s: f64,
    /// Bytes opening read.
    pub open_bytes: u64,
    /// Reading the part's coordinates, median over the repeats, seconds.
    pub read_s: f64,
    /// Reading every node's coordinates of the same state, median, seconds.
    pub whole_state_s: f64,
}

/// A plate of `nx` x `ny` nodes cut into bands of `band` shell rows, one
/// part each.
#[derive(Debug, Clone, Copy)]
struct Plate {
    nx: usize,
    ny: usize,
    band: usize,
}

/// Node spacing, mm.
const SPACING: f64 = 5.0;

impl Plate {
    /// About `nodes` nodes (at least that many), parts of about `part_nodes`.
    fn new(nodes: usize, part_nodes: usize) -> Self {
        let nx = ((nodes as f64).sqrt().round() as usize).max(2);
        let ny = nodes.div_ceil(nx).max(2);
        // A band of b shell rows has b + 1 node rows.
        let rows = ((part_nodes as f64 / nx as f64).round() as usize).clamp(2, ny);
        Self { nx, ny, band: rows - 1 }
    }

    fn nodes(&self) -> usize {
        self.nx * self.ny
    }

    fn parts(&self) -> usize {
        (self.ny - 1).div_ceil(self.band)
    }

    fn model(&self, title: &str) -> ShellModel {
        let (nx, ny) = (self.nx, self.ny);
        let mut coordinates = Vec::with_capacity(self.nodes());
        self.coordinates(0.0, &mut coordinates);
        let mut shells = Vec::with_capacity((nx - 1) * (ny - 1));
        for j in 0..ny - 1 {
            for i in 0..nx - 1 {
                let n = (j * nx + i) as u32;
                let nx = nx as u32;
                shells.push(ShellOut {
                    id: shells.len() as i64 + 1,
                    nodes: [n, n + 1, n + nx + 1, n + nx],
                    part: (j / self.band) as u32,
                });
            }
        }
        let parts = (0..self.parts()).map(|p| PartOut { id: p as i64 + 1, title: format!("band {}", p + 1) }).collect();
        ShellModel {
            title: title.to_string(),
            node_ids: (1..=self.nodes() as i64).collect(),
            coordinates,
            shells,
            parts,
        }
    }

    /// The coordinates at `t` in 0..=1: a plate curved to a shallow dome
    /// (sag 2 % of its width), moving along x and pushed in by a growing
    /// dent at its centre. All coordinates stay positive, so that the sums
    /// compared between the readers are far from zero.
    fn coordinates(&self, t: f64, out: &mut Vec<[f64; 3]>) {
        out.clear();
        let (w, h) = ((self.nx - 1) as f64 * SPACING, (self.ny - 1) as f64 * SPACING);
        let (cx, cy) = (w / 2.0, h / 2.0);
        let r2 = cx * cx + cy * cy;
        let dent_w2 = (0.1 * w.max(h)).powi(2);
        for j in 0..self.ny {
            for i in 0..self.nx {
                let (x, y) = (i as f64 * SPACING, j as f64 * SPACING);
                let d2 = (x - cx).powi(2) + (y - cy).powi(2);
                let dome = 0.02 * w.max(h) * (1.0 - d2 / r2);
                let dent = 0.01 * w.max(h) * t * (-d2 / dent_w2).exp();
                out.push([100.0 + x + 20.0 * t, 100.0 + y, 100.0 + dome - dent]);
            }
        }
    }
}

/// States carry coordinates and deletion flags only; a state larger than
/// LS-DYNA's default member size gets a member of its own, as in a solver's
/// family.
fn write_options() -> WriteOptions {
    WriteOptions { velocities: false, shell_variables: ShellVariables::NONE, ..WriteOptions::default() }
}

/// Writes `states` states of `plate` to `dir` (replaced); returns the first
/// member, the family's size in bytes and the number of shells.
fn write_plate(dir: &Path, plate: &Plate, states: usize, title: &str) -> Result<(PathBuf, u64, usize)> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    let model = plate.model(title);
    let shells = model.shells.len();
    let mut writer = FamilyWriter::create(dir, &model, &write_options())
        .with_context(|| format!("writing a d3plot family to {}", dir.display()))?;
    drop(model);
    let mut coordinates = Vec::with_capacity(plate.nodes());
    for s in 0..states {
        let t = if states > 1 { s as f64 / (states - 1) as f64 } else { 0.0 };
        plate.coordinates(t, &mut coordinates);
        writer
            .append_state(s as f64 * 1e-3, &coordinates, None)
            .with_context(|| format!("writing state {s} to {}", dir.display()))?;
    }
    let members = writer.finish().with_context(|| format!("closing the family in {}", dir.display()))?;
    let mut bytes = 0;
    for m in &members {
        bytes += std::fs::metadata(m).with_context(|| format!("reading the size of {}", m.display()))?.len();
    }
    Ok((members[0].clone(), bytes, shells))
}

fn median(xs: &[f64]) -> f64 {
    let mut s = xs.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

fn min(xs: &[f64]) -> f64 {
    xs.iter().copied().fold(f64::INFINITY, f64::min)
}

/// cosma: open the family and read every state's coordinates, summing them.
/// Returns (seconds, sum, states, bytes per state).
fn cosma_read(first: &Path) -> Result<(f64, f64, usize, u64)> {
    let t = Instant::now();
    let family = D3plot::open(first).with_context(|| format!("opening {}", first.display()))?;
    let mut coordinates = Vec::new();
    let mut sum = 0.0;
    for s in 0..family.states().len() {
        family
            .read_all_coordinates_into(s, &mut coordinates)
            .with_context(|| format!("reading state {s} of {}", first.display()))?;
        sum += coordinates.iter().map(|p| p[0] + p[1] + p[2]).sum::<f64>();
    }
    Ok((t.elapsed().as_secs_f64(), sum, family.states().len(), family.model().control.state_bytes()))
}

/// What the Python script printed.
#[derive(Debug, serde::Deserialize)]
struct LassoRun {
    seconds: Option<f64>,
    sum: Option<f64>,
    states: Option<usize>,
    nodes: Option<usize>,
    error: Option<String>,
}

/// lasso-python in a subprocess: (seconds, sum, states, nodes).
fn lasso_read(python: &Path, script: &Path, first: &Path) -> Result<(f64, f64, usize, usize)> {
    let out = Command::new(python)
        .arg(script)
        .arg(first)
        .output()
        .with_context(|| format!("running {} (a Python with lasso-python: {LASSO_HINT})", python.display()))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    // lasso may log to stdout too: the result is the last JSON line.
    let run = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .and_then(|l| serde_json::from_str::<LassoRun>(l).ok());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().collect();
    let tail = lines[lines.len().saturating_sub(8)..].join("\n");
    match run {
        Some(LassoRun { error: Some(e), .. }) => bail!("{}: {e} ({LASSO_HINT})", python.display()),
        Some(LassoRun { seconds: Some(s), sum: Some(sum), states: Some(st), nodes: Some(n), .. })
            if out.status.success() =>
        {
            Ok((s, sum, st, n))
        }
        _ => bail!("lasso-python reading {} failed ({}):\n{tail}", first.display(), out.status),
    }
}

/// Removes the default scratch directory however the bench ends.
struct Scratch {
    dir: PathBuf,
    remove: bool,
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if self.remove {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// `cosma bench d3plot`.
pub fn bench_d3plot(args: &BenchD3plotArgs) -> Result<()> {
    if args.nodes < 4 || args.model_nodes < 4 {
        bail!("--nodes and --model-nodes must be at least 4 (a plate of 2 x 2 nodes)");
    }
    if args.states == 0 || args.repeats == 0 {
        bail!("--states and --repeats must be at least 1");
    }
    if args.part_nodes < 2 || args.part_nodes > args.model_nodes {
        bail!("--part-nodes must be between 2 and --model-nodes ({})", args.model_nodes);
    }
    let python = args
        .python
        .clone()
        .or_else(|| std::env::var_os("COSMA_LASSO_PYTHON").filter(|v| !v.is_empty()).map(PathBuf::from));
    let scratch = match &args.dir {
        Some(d) => Scratch { dir: d.clone(), remove: false },
        None => Scratch {
            dir: std::env::temp_dir().join(format!("cosma-bench-d3plot-{}", std::process::id())),
            remove: true,
        },
    };
    let dir = &scratch.dir;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;

    let plate = Plate::new(args.nodes, args.part_nodes);
    eprintln!(
        "bench d3plot: writing {} nodes x {} states to {}",
        plate.nodes(),
        args.states,
        dir.join("family").display()
    );
    let (first, family_bytes, shells) = write_plate(&dir.join("family"), &plate, args.states, "cosma bench d3plot")?;
    let script = dir.join("lasso_read.py");
    if python.is_some() {
        std::fs::write(&script, LASSO_SCRIPT).with_context(|| format!("writing {}", script.display()))?;
    }

    // Alternating, so that drift of the machine (other load, frequency)
    // hits both readers alike.
    let (mut cosma_s, mut lasso_s) = (Vec::new(), Vec::new());
    let (mut cosma_sum, mut lasso_sum, mut state_bytes) = (0.0, None, 0);
    for r in 0..args.repeats {
        let (c, sum, states, bytes) = cosma_read(&first)?;
        state_bytes = bytes;
        if states != args.states {
            bail!("cosma found {states} states in {}, {} were written", first.display(), args.states);
        }
        cosma_s.push(c);
        cosma_sum = sum;
        if let Some(py) = &python {
            let (s, sum, states, nodes) = lasso_read(py, &script, &first)?;
            if states != args.states || nodes != plate.nodes() {
                bail!(
                    "lasso-python read {states} states of {nodes} nodes, {} x {} were written",
                    args.states,
                    plate.nodes()
                );
            }
            lasso_s.push(s);
            lasso_sum = Some(sum);
        }
        eprintln!(
            "bench d3plot: run {}/{}: cosma {:.1} ms{}",
            r + 1,
            args.repeats,
            c * 1e3,
            lasso_s.last().map(|l| format!(", lasso-python {:.1} ms", l * 1e3)).unwrap_or_default()
        );
    }
    if let Some(l) = lasso_sum {
        let rel = (l - cosma_sum).abs() / cosma_sum.abs().max(f64::MIN_POSITIVE);
        if rel > 1e-6 {
            bail!("the readers disagree: coordinate sum {cosma_sum} (cosma) vs {l} (lasso-python), relative {rel:.1e}");
        }
    }

    let part = part_bench(args, dir)?;
    let lasso_skipped = python.is_none().then(|| format!("no Python with lasso-python given: {LASSO_HINT}"));
    let (lasso_min_s, lasso_median_s) =
        if lasso_s.is_empty() { (None, None) } else { (Some(min(&lasso_s)), Some(median(&lasso_s))) };
    let cosma_median_s = median(&cosma_s);
    let b = D3plotBench {
        nodes: plate.nodes(),
        shells,
        parts: plate.parts(),
        states: args.states,
        family_bytes,
        state_bytes,
        cosma_min_s: min(&cosma_s),
        cosma_median_s,
        cosma_s,
        cosma_sum,
        ratio: lasso_median_s.map(|l| l / cosma_median_s),
        lasso_s,
        lasso_min_s,
        lasso_median_s,
        lasso_sum,
        lasso_skipped,
        part,
    };
    print_report(&b, args)
}

/// Writes the large model (two states: the part is read from the second,
/// which is not the one right behind the geometry) and reads one part.
fn part_bench(args: &BenchD3plotArgs, dir: &Path) -> Result<PartBench> {
    let plate = Plate::new(args.model_nodes, args.part_nodes);
    let model_dir = dir.join("model");
    eprintln!("bench d3plot: writing a model of {} nodes x 2 states to {}", plate.nodes(), model_dir.display());
    let (first, _, _) = write_plate(&model_dir, &plate, 2, "cosma bench d3plot model")?;
    let t = Instant::now();
    let family = D3plot::open(&first).with_context(|| format!("opening {}", first.display()))?;
    let open_s = t.elapsed().as_secs_f64();
    let open_bytes = family.bytes_read();
    let state = family.states().len().checked_sub(1).context("the model has no states")?;
    let model = family.model();
    // The middle band: its nodes start well inside the coordinate block.
    let part = model.parts.len() / 2;
    let mut nodes: Vec<u32> = model.shells.iter().filter(|s| s.part as usize == part).flat_map(|s| s.nodes).collect();
    nodes.sort_unstable();
    nodes.dedup();
    let before = family.bytes_read();
    let coordinates = family
        .read_coordinates(state, &nodes)
        .with_context(|| format!("reading part {} of {}", model.parts[part].id, first.display()))?;
    let bytes_read = family.bytes_read() - before;
    let mut read = Vec::with_capacity(args.repeats);
    for _ in 0..args.repeats {
        let t = Instant::now();
        family.read_coordinates(state, &nodes)?;
        read.push(t.elapsed().as_secs_f64());
    }
    let mut whole = Vec::with_capacity(args.repeats);
    let mut all = Vec::new();
    for _ in 0..args.repeats {
        let t = Instant::now();
        family.read_all_coordinates_into(state, &mut all)?;
        whole.push(t.elapsed().as_secs_f64());
    }
    // The ranged read must give what the whole-state read gives.
    if let Some((n, _)) = nodes.iter().zip(&coordinates).find(|(&n, c)| all[n as usize] != **c) {
        bail!("node index {n}: the part's read differs from the whole state's");
    }
    let control = &model.control;
    Ok(PartBench {
        model_nodes: plate.nodes(),
        part_id: model.parts[part].id,
        part_nodes: nodes.len(),
        state,
        state_bytes: control.state_bytes(),
        coordinate_bytes: 3 * control.nodes as u64 * control.word_size as u64,
        bytes_read,
        open_s,
        open_bytes,
        read_s: median(&read),
        whole_state_s: median(&whole),
    })
}

fn mb(bytes: u64) -> f64 {
    bytes as f64 / 1e6
}

fn print_report(b: &D3plotBench, args: &BenchD3plotArgs) -> Result<()> {
    if args.json {
        println!("{}", serde_json::to_string_pretty(b)?);
        return Ok(());
    }
    println!(
        "bench d3plot: {} nodes, {} shells in {} parts, {} states, single precision: {:.1} MB ({:.2} MB per state)",
        b.nodes,
        b.shells,
        b.parts,
        b.states,
        mb(b.family_bytes),
        mb(b.state_bytes)
    );
    let runs = |xs: &[f64]| xs.iter().map(|s| format!("{:.1}", s * 1e3)).collect::<Vec<_>>().join(" ");
    println!(
        "  cosma, open + all coordinates: min {:.1} ms, median {:.1} ms of {} (runs, ms: {})",
        b.cosma_min_s * 1e3,
        b.cosma_median_s * 1e3,
        b.cosma_s.len(),
        runs(&b.cosma_s)
    );
    match (b.lasso_min_s, b.lasso_median_s, b.ratio) {
        (Some(lmin), Some(lmed), Some(ratio)) => {
            println!(
                "  lasso-python D3plot(state_array_filter=[node_displacement]): min {:.1} ms, median {:.1} ms of {} (runs, ms: {})",
                lmin * 1e3,
                lmed * 1e3,
                b.lasso_s.len(),
                runs(&b.lasso_s)
            );
            println!("  ratio (median lasso-python / median cosma): {ratio:.1}x");
            let l = b.lasso_sum.unwrap_or(f64::NAN);
            println!(
                "  coordinate sums agree: {:.9e} (cosma) vs {l:.9e} (lasso-python), relative difference {:.1e}",
                b.cosma_sum,
                (l - b.cosma_sum).abs() / b.cosma_sum.abs()
            );
        }
        _ => println!("  lasso-python skipped: {}", b.lasso_skipped.as_deref().unwrap_or("no runs")),
    }
    println!(
        "  note: alternating runs right after writing, so from the page cache (warm; cold-cache disk reads are \
         not measured); the first run of each comes right after the writing and is often slower: cosma {:.1} ms{}",
        b.cosma_s[0] * 1e3,
        b.lasso_s.first().map(|l| format!(", lasso-python {:.1} ms", l * 1e3)).unwrap_or_default()
    );
    let p = &b.part;
    println!(
        "  part {} ({} nodes) of a {}-node model, state {}: {} bytes read = {:.2} % of the state ({:.1} MB), \
         {:.2} % of its coordinate block ({:.1} MB); median {:.3} ms (whole-state coordinates {:.3} ms)",
        p.part_id,
        p.part_nodes,
        p.model_nodes,
        p.state,
        p.bytes_read,
        100.0 * p.bytes_read as f64 / p.state_bytes as f64,
        mb(p.state_bytes),
        100.0 * p.bytes_read as f64 / p.coordinate_bytes as f64,
        mb(p.coordinate_bytes),
        p.read_s * 1e3,
        p.whole_state_s * 1e3
    );
    println!(
        "  opening that model first: {:.1} ms, {:.1} MB read (control words, geometry, state scan)",
        p.open_s * 1e3,
        mb(p.open_bytes)
    );
    Ok(())
}
