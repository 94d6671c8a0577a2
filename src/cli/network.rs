//! The network commands: `train`, `eval gallop`, `encode`, `p2s`.

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use cosma::gallop::{self, Gallop};
use cosma::mesh::io;
use cosma::model::codec::MeshCodec;
use cosma::model::train::{load_model, LrSchedule, TrainConfig, Trainer};
use cosma::model::{Cosma, ModelConfig};
use cosma::semireg::{ingest, PaddedLayout, Rotation};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::Path;

/// Learning-rate schedules on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Schedule {
    /// The published protocol: constant.
    Constant,
    /// 5 % linear warm-up, then cosine decay to 1 % of the peak.
    Cosine,
}

/// Which data and which split, shared by `train` and `eval gallop`.
#[derive(Debug, Clone, Args)]
pub struct DataArgs {
    /// Data directory in the GALLOP layout (`base/<c>.obj`, `runs/version_0/<c>/*.obj`).
    #[arg(long, default_value_os_t = cosma::gallop::default_dir())]
    pub data: std::path::PathBuf,
    /// Components to load.
    #[arg(long, value_delimiter = ',', default_value = "horse,camel,elephant")]
    pub components: Vec<String>,
    /// Components used only for testing (never trained on).
    #[arg(long, value_delimiter = ',', default_value = "elephant")]
    pub unseen: Vec<String>,
    /// First test timestep of the other components (the published 70 %: 34).
    #[arg(long, default_value_t = gallop::SPLIT)]
    pub split: usize,
}

impl DataArgs {
    fn split(&self) -> gallop::Split {
        gallop::Split { unseen: self.unseen.clone(), first_test_step: self.split }
    }

    fn load(&self) -> Result<Gallop> {
        let t = std::time::Instant::now();
        let names: Vec<&str> = self.components.iter().map(String::as_str).collect();
        let g = Gallop::load_components(&self.data, &names)
            .with_context(|| format!("loading {names:?} from {}", self.data.display()))?;
        eprintln!(
            "loaded {} components from {} in {:.1} s",
            g.animals.len(),
            self.data.display(),
            t.elapsed().as_secs_f64()
        );
        Ok(g)
    }
}

/// Training options shared by `train` and `eval gallop`.
#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    /// Epochs (in total when resuming).
    #[arg(long, default_value_t = 150)]
    pub epochs: usize,
    /// Peak learning rate (published: 1e-4).
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Patches per batch.
    #[arg(long, default_value_t = 100)]
    pub batch: usize,
    /// Seed of the weights and the shuffling.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Learning-rate schedule.
    #[arg(long, value_enum, default_value_t = Schedule::Constant)]
    pub schedule: Schedule,
    /// Threads (training gives the same results bit for bit for any count).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Train on rotation 0 only (no 120/240-degree augmentation).
    #[arg(long)]
    pub no_rotations: bool,
}

impl TrainArgs {
    pub(crate) fn config(&self) -> TrainConfig {
        TrainConfig {
            epochs: self.epochs,
            lr: self.lr,
            batch: self.batch,
            seed: self.seed,
            shuffle: true,
            schedule: match self.schedule {
                Schedule::Constant => LrSchedule::Constant,
                Schedule::Cosine => LrSchedule::Cosine { warmup: 0.05, final_factor: 0.01 },
            },
            threads: self.threads,
        }
    }

    pub(crate) fn rotations(&self) -> Vec<Rotation> {
        if self.no_rotations {
            vec![Rotation::ALL[0]]
        } else {
            Rotation::ALL.to_vec()
        }
    }
}

/// Trains (or resumes) under `split`, saving after every epoch.
fn train_protocol(
    gallop: &Gallop,
    split: &gallop::Split,
    args: &TrainArgs,
    out: &Path,
    resume: Option<&Path>,
) -> Result<Trainer> {
    let arch = ModelConfig::default();
    let nodes = PaddedLayout::new(arch.level).network_map().len();
    let (train, val) = gallop.protocol_data(&args.rotations(), nodes, split)?;
    if train.is_empty() {
        bail!(
            "the split leaves no training timesteps (unseen {:?}, first test step {})",
            split.unseen,
            split.first_test_step
        );
    }
    eprintln!("{} training and {} validation patches", train.len(), val.len());
    if val.is_empty() {
        eprintln!("no validation timesteps under this split: validation losses are reported as NaN");
    }
    let mut trainer = match resume {
        Some(path) => {
            let (_, _, card) = load_model(path, args.threads)?;
            Trainer::resume(path, &card, Some(args.epochs))
                .with_context(|| format!("resuming from {}", path.display()))?
        }
        None => Trainer::new(arch, args.config())?,
    };
    let components: Vec<&str> = gallop.animals.iter().map(|a| a.name.as_str()).collect();
    let data = serde_json::json!({
        "dataset": "GALLOP layout (the GALLOP set: Sumner & Popovic 2004, semi-regular level 4 by Hahner et al.)",
        "components": components,
        "split": split,
        "rotations": args.rotations().len(),
        "train_patches": train.len(),
        "validation_patches": val.len(),
    });
    fit(&mut trainer, &train, &val, out, &data)?;
    Ok(trainer)
}

/// Trains `trainer` to its configured epochs, with a progress bar and a
/// line per epoch, saving the model (and its optimiser) after every epoch.
pub(crate) fn fit(
    trainer: &mut Trainer,
    train: &cosma::model::train::PatchData,
    val: &cosma::model::train::PatchData,
    out: &Path,
    data: &serde_json::Value,
) -> Result<()> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let total = trainer.config().epochs;
    let batches = train.len().div_ceil(trainer.config().batch.max(1));
    while trainer.epochs_done() < total {
        let epoch = trainer.epochs_done() + 1;
        let bar = ProgressBar::new(batches as u64);
        bar.set_style(
            ProgressStyle::with_template("epoch {prefix} [{bar:30}] {pos}/{len} {msg} eta {eta}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        bar.set_prefix(format!("{epoch}/{total}"));
        let stats = trainer.epoch(train, val, |b, _, loss| {
            bar.set_position(b as u64);
            bar.set_message(format!("loss {loss:.3e}"));
        })?;
        bar.finish_and_clear();
        eprintln!(
            "epoch {epoch}/{total}: train {:.4e}, validation {:.4e}, lr {:.2e}, {:.1} s + {:.1} s",
            stats.train_loss, stats.val_loss, stats.lr, stats.train_seconds, stats.val_seconds
        );
        trainer.save(out, data.clone()).with_context(|| format!("saving {}", out.display()))?;
    }
    Ok(())
}

/// `cosma train`.
pub fn train(data: &DataArgs, args: &TrainArgs, out: &Path, resume: Option<&Path>) -> Result<()> {
    let gallop = data.load()?;
    let t = train_protocol(&gallop, &data.split(), args, out, resume)?;
    println!("trained {} epochs; model written to {} (+ .json sidecar)", t.epochs_done(), out.display());
    Ok(())
}

/// `cosma eval gallop`.
pub fn eval_gallop(
    data: &DataArgs,
    model: Option<&Path>,
    args: &TrainArgs,
    save: &Path,
    report: Option<&Path>,
) -> Result<()> {
    let gallop = data.load()?;
    let split = data.split();
    let (net, card, trained_here): (Cosma, _, bool) = match model {
        Some(path) => {
            let (m, _, card) = load_model(path, args.threads).with_context(|| format!("loading {}", path.display()))?;
            (m, card, false)
        }
        None => {
            let t = train_protocol(&gallop, &split, args, save, None)?;
            let (m, _, card) = load_model(save, args.threads)?;
            drop(t);
            (m, card, true)
        }
    };
    let t = std::time::Instant::now();
    let reports = gallop::evaluate(&gallop, &net, &split)?;
    let eval_seconds = t.elapsed().as_secs_f64();
    let epochs = card.history.len();
    let seconds_per_epoch = if epochs > 0 {
        card.history.iter().map(|h| h.train_seconds + h.val_seconds).sum::<f64>() / epochs as f64
    } else {
        f64::NAN
    };
    println!("GALLOP test errors ({} epochs{}):", epochs, if trained_here { ", trained now" } else { "" });
    println!(
        "{:<10} {:>24} {:>14} {:>15} {:>15}",
        "animal", "MSE (mean ± std)", "P2S vs GT", "published MSE", "published P2S*"
    );
    for r in &reports {
        println!(
            "{:<10} {:>11.6} ± {:>10.6} {:>14.6} {:>15.6} {:>15.6}",
            r.animal, r.mse_mean, r.mse_std, r.p2s_mean, r.published_mse, r.published_p2s
        );
    }
    println!(
        "* published P2S is against the irregular original meshes, ours against the ground-truth semi-regular surface"
    );
    println!(
        "seconds per epoch: {seconds_per_epoch:.1} (published: {} on a V100); evaluation {eval_seconds:.1} s",
        gallop::PUBLISHED_SECONDS_PER_EPOCH
    );
    let json = serde_json::json!({
        "animals": reports,
        "epochs": epochs,
        "seconds_per_epoch": seconds_per_epoch,
        "published_seconds_per_epoch": gallop::PUBLISHED_SECONDS_PER_EPOCH,
        "evaluation_seconds": eval_seconds,
        "model": model.map(|p| p.display().to_string()).unwrap_or_else(|| save.display().to_string()),
        "training": card.training,
        "split": split,
        "cosma_version": env!("CARGO_PKG_VERSION"),
    });
    if let Some(path) = report {
        std::fs::write(path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("report written to {}", path.display());
    }
    Ok(())
}

/// `cosma encode`.
pub fn encode(mesh_path: &Path, base_path: &Path, model: &Path, json: bool) -> Result<()> {
    let mesh = io::read_mesh(mesh_path)?;
    let base = io::read_mesh(base_path)?;
    let structure = ingest(&mesh, &base, None)
        .with_context(|| format!("{} is not semi-regular over {}", mesh_path.display(), base_path.display()))?;
    let (net, _, _) = load_model(model, 1).with_context(|| format!("loading {}", model.display()))?;
    let mut codec = MeshCodec::new(&net, &structure)?;
    let positions: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect();
    let t = std::time::Instant::now();
    let enc = codec.encode(&positions)?;
    let seconds = t.elapsed().as_secs_f64();
    let latents: Vec<&[f32]> = enc.latents.chunks(enc.latent).collect();
    if json {
        let means: Vec<&[f32]> = enc.means.chunks(3).collect();
        println!(
            "{}",
            serde_json::json!({"patches": latents.len(), "latent": enc.latent, "latents": latents, "means": means})
        );
    } else {
        println!(
            "{}: {} patches x {} latent values ({:.2} ms)",
            mesh_path.display(),
            latents.len(),
            enc.latent,
            seconds * 1e3
        );
        for (p, z) in latents.iter().enumerate().take(5) {
            println!("  patch {p}: {z:.4?}");
        }
        if latents.len() > 5 {
            println!("  ... (--json prints all)");
        }
    }
    Ok(())
}

/// `cosma p2s`.
pub fn p2s(a: &Path, b: &Path, json: bool) -> Result<()> {
    let (ma, mb) = (io::read_mesh(a)?, io::read_mesh(b)?);
    let d = cosma::mesh::p2s(&ma, &mb).with_context(|| format!("distances from {} to {}", a.display(), b.display()))?;
    if json {
        println!("{}", serde_json::json!({"mean": d.mean, "max": d.max}));
    } else {
        println!(
            "squared distance from the {} vertices of {} to the surface of {}: mean {:.6e}, max {:.6e}",
            d.count,
            a.display(),
            b.display(),
            d.mean,
            d.max
        );
    }
    Ok(())
}

/// Rejects option combinations that make no sense.
pub fn check_resume(resume: Option<&Path>, out: &Path) -> Result<()> {
    if let Some(r) = resume {
        if !r.exists() {
            bail!("--resume {}: no such model file", r.display());
        }
        if r != out {
            eprintln!("resuming from {} and writing to {}", r.display(), out.display());
        }
    }
    Ok(())
}

/// `cosma bench encode`: one horse timestep through the encoder and back
/// through the decoder.
pub fn bench_encode(model: &Path, data: &Path, iterations: usize, threads: usize) -> Result<()> {
    let mesh_path = data.join("runs/version_0/horse/gallop-00.obj");
    let mesh = io::read_mesh(&mesh_path)?;
    let base = io::read_mesh(data.join("base/horse.obj"))?;
    let structure = ingest(&mesh, &base, Some(4))?;
    let (net, _, _) = load_model(model, threads).with_context(|| format!("loading {}", model.display()))?;
    let mut codec = MeshCodec::new(&net, &structure)?;
    let positions: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect();
    codec.encode(&positions)?;
    let mut times: Vec<f64> = (0..iterations.max(1))
        .map(|_| {
            let t = std::time::Instant::now();
            codec.encode(&positions).map(|_| t.elapsed().as_secs_f64() * 1e3)
        })
        .collect::<Result<_, _>>()?;
    times.sort_by(f64::total_cmp);
    let mut dec: Vec<f64> = Vec::new();
    let enc = codec.encode(&positions)?;
    cosma::model::profile::reset();
    for _ in 0..iterations.max(1) {
        let t = std::time::Instant::now();
        codec.decode(&enc)?;
        dec.push(t.elapsed().as_secs_f64() * 1e3);
    }
    // Where a decode's time goes (summed over threads, so with several
    // threads the parts add up to more than the wall time; the unpooling
    // fused into the Clenshaw steps counts as Laplacian).
    let [lap, dense, pool, _] = cosma::model::profile::seconds().map(|s| s * 1e3 / iterations.max(1) as f64);
    dec.sort_by(f64::total_cmp);
    println!(
        "encode one horse timestep ({} patches, {} thread(s)): {:.2} ms median, {:.2} ms min; \
         decode {:.2} ms median, {:.2} ms min (per decode: Laplacian {lap:.2} ms, dense {dense:.2} ms, \
         unpooling {pool:.2} ms)",
        codec.num_patches(),
        threads,
        times[times.len() / 2],
        times[0],
        dec[dec.len() / 2],
        dec[0]
    );
    Ok(())
}

/// The demo's network step: encode a generated mesh with the shipped model
/// and reconstruct it (skipped with a note when the model is not there).
pub fn demo_encode(structure: &cosma::semireg::SemiRegular, mesh: &cosma::mesh::TriMesh, model: &Path) -> Result<()> {
    let (net, _, card) = load_model(model, 1).with_context(|| format!("loading {}", model.display()))?;
    if net.config().level != structure.level() {
        println!(
            "  ({} reads level-{} patches; this mesh is level {})",
            model.display(),
            net.config().level,
            structure.level()
        );
        return Ok(());
    }
    let mut codec = MeshCodec::new(&net, structure)?;
    let positions: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect();
    let t = std::time::Instant::now();
    let enc = codec.encode(&positions)?;
    let encode_ms = t.elapsed().as_secs_f64() * 1e3;
    let back = codec.decode(&enc)?;
    let mse = back
        .chunks_exact(3)
        .zip(positions.chunks_exact(3))
        .map(|(a, b)| (0..3).map(|c| ((a[c] - b[c]) as f64).powi(2)).sum::<f64>())
        .sum::<f64>()
        / mesh.num_vertices() as f64;
    println!(
        "  encoded with {} ({} epochs on GALLOP): {} patches x {} latents in {encode_ms:.1} ms; decoded vertex MSE {mse:.2e}",
        model.display(),
        card.epochs_done,
        codec.num_patches(),
        enc.latent
    );
    Ok(())
}
