//! `cosma train-campaign`: trains the network on solver output in the
//! campaign layout (`DIR/<run>/<component>/<step>.obj`), each component
//! remeshed once from its first timestep exactly as the daemon does, so the
//! model learns the patches the daemon will feed it. This is how the
//! default crash model in `models/` is made.

use super::network::{fit, TrainArgs};
use anyhow::{bail, Context, Result};
use cosma::component::Component;
use cosma::mesh::io;
use cosma::model::train::{load_model, loss, PatchData, Trainer};
use cosma::model::ModelConfig;
use cosma::semireg::{PaddedLayout, PatchSet, RemeshOptions};
use cosma::source::files::scan;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `cosma train-campaign`.
#[derive(Debug, clap::Args)]
pub struct TrainCampaignArgs {
    /// Campaign directories (each `<run>/<component>/<step>.{obj,ply,vtk}`);
    /// every component of every directory is remeshed on its own.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// The last N runs (by name) of each directory are held out for
    /// validation; the rest is trained on.
    #[arg(long, default_value_t = 2)]
    pub val_runs: usize,
    /// Use every K-th timestep (1: all).
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Base faces (patches) asked of the remesher (the daemon's
    /// `remesh.base_faces`).
    #[arg(long, default_value_t = 100)]
    pub base_faces: usize,
    /// Crease angle of the remesher in degrees (the daemon's
    /// `remesh.crease_angle_deg`; 180 turns creases off).
    #[arg(long, default_value_t = 80.0)]
    pub crease_angle: f64,
    /// Start from this model's weights instead of random ones (transfer
    /// learning; the architecture must match).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Also measure this model's loss on the same validation patches, for
    /// comparison (e.g. the GALLOP model).
    #[arg(long)]
    pub compare: Vec<PathBuf>,
    /// Training options.
    #[command(flatten)]
    pub train: TrainArgs,
    /// Model file to write (safetensors; `.json` sidecar and
    /// `.report.json` beside it).
    #[arg(long, short, default_value = "models/crash-r4.safetensors")]
    pub out: PathBuf,
}

/// Patches gathered from the campaigns, with what they came from.
struct Gathered {
    train: PatchData,
    val: PatchData,
    sources: Vec<serde_json::Value>,
}

fn gather(args: &TrainCampaignArgs, level: u32, nodes: usize) -> Result<Gathered> {
    let (mut train, mut val) = (PatchData::new(nodes), PatchData::new(nodes));
    let mut sources = Vec::new();
    let rotations = args.train.rotations();
    let every = args.every.max(1);
    for dir in &args.dirs {
        let layout = scan(dir).with_context(|| format!("scanning {}", dir.display()))?;
        for name in layout.components() {
            let runs: Vec<_> = layout.runs_of(&name).filter(|(_, s)| !s.is_empty()).collect();
            let Some(&(_, first)) = runs.first() else { continue };
            let t = Instant::now();
            let reference = io::read_mesh(&first[0].path)?;
            let opts = RemeshOptions {
                level,
                base_faces: args.base_faces,
                crease_angle_deg: Some(args.crease_angle).filter(|a| *a < 180.0),
                ..RemeshOptions::default()
            };
            let (component, _) = Component::remesh(&reference, &opts)
                .with_context(|| format!("remeshing {}", first[0].path.display()))?;
            let remesh_s = t.elapsed().as_secs_f64();
            let sets: Vec<PatchSet> = rotations.iter().map(|&r| PatchSet::new(&component.semireg, r)).collect();
            let held = runs.len().saturating_sub(args.val_runs).max(1).min(runs.len());
            let (mut n_train, mut n_val) = (0usize, 0usize);
            let mut scratch = Vec::new();
            for (i, &(run, steps)) in runs.iter().enumerate() {
                // Parsing dominates; the files of a run are independent.
                let positions: Vec<Vec<f32>> = steps
                    .iter()
                    .step_by(every)
                    .collect::<Vec<_>>()
                    .par_iter()
                    .map(|s| -> Result<Vec<f32>> {
                        let m = io::read_mesh(&s.path)?;
                        let (mut sc, mut out) = (Vec::new(), Vec::new());
                        component
                            .network_positions(&m, &mut sc, &mut out)
                            .with_context(|| format!("{}", s.path.display()))?;
                        Ok(out)
                    })
                    .collect::<Result<_>>()
                    .with_context(|| format!("run {run} of {name} in {}", dir.display()))?;
                let data = if i < held { &mut train } else { &mut val };
                for p in &positions {
                    for set in &sets {
                        data.push_timestep(set, p, &mut scratch)?;
                    }
                }
                if i < held {
                    n_train += positions.len();
                } else {
                    n_val += positions.len();
                }
            }
            eprintln!(
                "{}/{name}: {} patches, remeshed in {remesh_s:.2} s; {n_train} training and {n_val} validation timesteps",
                dir.display(),
                component.semireg.num_patches()
            );
            sources.push(serde_json::json!({
                "campaign": dir,
                "component": name,
                "patches": component.semireg.num_patches(),
                "training_runs": runs[..held].iter().map(|(r, _)| r.to_string()).collect::<Vec<_>>(),
                "validation_runs": runs[held..].iter().map(|(r, _)| r.to_string()).collect::<Vec<_>>(),
                "training_timesteps": n_train,
                "validation_timesteps": n_val,
            }));
        }
    }
    Ok(Gathered { train, val, sources })
}

/// `cosma train-campaign`.
pub fn train_campaign(args: &TrainCampaignArgs) -> Result<()> {
    let arch = ModelConfig::default();
    let nodes = PaddedLayout::new(arch.level).network_map().len();
    let t = Instant::now();
    let g = gather(args, arch.level, nodes)?;
    if g.train.is_empty() {
        bail!("no training timesteps in {:?}", args.dirs);
    }
    eprintln!(
        "{} training and {} validation patches ({} rotations) in {:.1} s",
        g.train.len(),
        g.val.len(),
        args.train.rotations().len(),
        t.elapsed().as_secs_f64()
    );
    let mut compared = Vec::new();
    for path in &args.compare {
        let (m, _, _) = load_model(path, args.train.threads).with_context(|| format!("loading {}", path.display()))?;
        let l = loss(&m, &g.val)?;
        eprintln!("{}: validation loss {l:.4e} before training", path.display());
        compared.push(serde_json::json!({ "model": path, "validation_loss": l }));
    }
    let mut trainer = Trainer::new(arch, args.train.config())?;
    if let Some(init) = &args.init {
        trainer.load_weights(init).with_context(|| format!("loading the weights of {}", init.display()))?;
        let l = trainer.evaluate(&g.val)?;
        eprintln!("starting from {}: validation loss {l:.4e}", init.display());
    }
    let data = serde_json::json!({
        "dataset": "campaign layout, each component remeshed once from its first timestep (as the daemon does)",
        "sources": g.sources,
        "every": args.every.max(1),
        "base_faces": args.base_faces,
        "crease_angle_deg": args.crease_angle,
        "rotations": args.train.rotations().len(),
        "init": args.init,
        "train_patches": g.train.len(),
        "validation_patches": g.val.len(),
    });
    fit(&mut trainer, &g.train, &g.val, &args.out, &data)?;
    let final_val = trainer.evaluate(&g.val)?;
    let report = serde_json::json!({
        "model": args.out,
        "epochs": trainer.epochs_done(),
        "validation_loss": final_val,
        "compared": compared,
        "seconds": t.elapsed().as_secs_f64(),
    });
    let report_path = report_path(&args.out);
    std::fs::write(&report_path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", report_path.display()))?;
    println!(
        "trained {} epochs: validation loss {final_val:.4e}; model written to {} (+ .json sidecar, {})",
        trainer.epochs_done(),
        args.out.display(),
        report_path.display()
    );
    Ok(())
}

fn report_path(model: &Path) -> PathBuf {
    model.with_extension("report.json")
}
