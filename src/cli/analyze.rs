//! `cosma analyze` and `cosma interpolate`: a whole campaign on disk,
//! remeshed once per component, every timestep encoded, then PCA,
//! branches, per-patch scores, pictures and mesh files.

use crate::cli::example::crash::{Truth, TRUTH_FILE};
use anyhow::{bail, Context, Result};
use cosma::analysis::plot::{write_embedding, EmbeddingPlot, Trajectory};
use cosma::analysis::render::{write_mesh_picture, MeshPicture, View};
use cosma::analysis::{
    adjusted_rand_index, patch_vs_shape, Branches, Embeddings, PatchScores, RunEmbedding, TrajectoryOptions,
};
use cosma::component::{Component, ComponentEncoder, Frame, Preparation};
use cosma::mesh::{io, Scalars, TriMesh};
use cosma::model::codec::MeshCodec;
use cosma::model::train::load_model;
use cosma::semireg::RemeshOptions;
use cosma::source::d3plot::FamilyRun;
use cosma::source::files::{scan, StepFile};
use cosma::source::model_files::{read_state, split, ModelSplit};
use cosma::source::parts::PartSelection;
use cosma::source::Termination;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How the input's coordinates are brought into the network's frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FrameArg {
    /// `unit-box` for remeshed input, `as-is` for semi-regular input.
    Auto,
    /// Centre the reference's bounding box, longest side to [-1, 1].
    UnitBox,
    /// Use the coordinates as they are (data already normalised).
    AsIs,
}

/// The axis drawn upwards in mesh pictures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Up {
    /// x up.
    X,
    /// y up (GALLOP).
    Y,
    /// z up.
    Z,
}

impl Up {
    /// Cyclic permutation that brings this axis to z (keeps handedness, so
    /// faces keep their orientation).
    fn to_z(self, p: [f64; 3]) -> [f64; 3] {
        match self {
            Up::X => [p[1], p[2], p[0]],
            Up::Y => [p[2], p[0], p[1]],
            Up::Z => p,
        }
    }
}

/// Arguments of `cosma analyze`.
#[derive(Debug, clap::Args)]
pub struct AnalyzeArgs {
    /// Campaign directory: `<run>/<component>/<step>.{obj,ply,vtk}`.
    pub dir: PathBuf,
    /// Model file (safetensors with its .json sidecar). The default is
    /// built into the binary: it is read from the current directory only
    /// where a models/gallop-r4.safetensors is there.
    #[arg(long, default_value = "models/gallop-r4.safetensors")]
    pub model: PathBuf,
    /// Only these components (repeatable; default all).
    #[arg(long = "component")]
    pub components: Vec<String>,
    /// Output directory (one sub-directory per component): `analysis` in
    /// the current directory unless given (ignored by git in the checkout).
    #[arg(long, default_value = "analysis")]
    pub out: PathBuf,
    /// The files already are semi-regular over this base mesh: a mesh file,
    /// or a directory holding `<component>.obj`. Without it each component
    /// is remeshed once from its first timestep.
    #[arg(long)]
    pub base: Option<PathBuf>,
    /// Base faces (patches) asked of the remesher.
    #[arg(long, default_value_t = 100)]
    pub base_faces: usize,
    /// Frame of the coordinates.
    #[arg(long, value_enum, default_value_t = FrameArg::Auto)]
    pub frame: FrameArg,
    /// Late window for branches and scores: the last fraction of each run.
    #[arg(long, default_value_t = 0.25)]
    pub window: f64,
    /// The motion is periodic (trajectories are closed loops in the
    /// patch-vs-shape score).
    #[arg(long)]
    pub periodic: bool,
    /// Ground truth to check against (default: `DIR/truth.json` if present).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Which axis points up in the pictures.
    #[arg(long, value_enum, default_value_t = Up::Z)]
    pub up: Up,
    /// Timesteps per network batch.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Print the JSON report instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Where one timestep of a component is read from.
#[derive(Clone, Copy)]
enum StepSrc<'a> {
    /// A mesh file of the per-component layout.
    File(&'a StepFile),
    /// A state of a d3plot run.
    State { family: &'a FamilyRun, component: usize, state: usize },
    /// A whole-model state file, split by its run's split.
    Model { split: &'a ModelSplit, component: usize, file: &'a StepFile },
}

impl StepSrc<'_> {
    fn step(&self) -> u64 {
        match self {
            StepSrc::File(f) => f.step,
            StepSrc::State { state, .. } => *state as u64,
            StepSrc::Model { file, .. } => file.step,
        }
    }

    /// Where it is, for messages.
    fn label(&self) -> String {
        match self {
            StepSrc::File(f) => f.path.display().to_string(),
            StepSrc::State { family, state, .. } => format!("{} state {state}", family.path().display()),
            StepSrc::Model { file, .. } => file.path.display().to_string(),
        }
    }

    fn read(&self) -> Result<TriMesh> {
        Ok(match self {
            StepSrc::File(f) => io::read_mesh(&f.path)?,
            StepSrc::State { family, component, state } => family.read(*state, *component)?.mesh,
            // The whole file is parsed for each component: simple, and
            // correct, though a model of many parts reads it many times.
            StepSrc::Model { split, component, file } => {
                let mut states = read_state(&file.path, split)?;
                anyhow::ensure!(*component < states.len(), "{} has no component {component}", file.path.display());
                states.swap_remove(*component).mesh
            }
        })
    }
}

/// One branch's members in the report.
#[derive(Debug, Serialize)]
struct RunRow {
    run: String,
    branch: usize,
    distance: f64,
    nearest_other: f64,
    steps: usize,
}

/// A patch with its score and where it is.
#[derive(Debug, Serialize)]
struct PatchRow {
    patch: usize,
    score: f64,
    centroid: [f64; 3],
}

/// The check against `truth.json`.
#[derive(Debug, Serialize)]
struct TruthCheck {
    branches_expected: usize,
    branches_found: usize,
    adjusted_rand_index: f64,
    /// Patches with a rest vertex in the known region, and their lowest
    /// score.
    region_patches: Vec<usize>,
    region_min_score: Option<f64>,
    /// Patches whose every vertex is farther than the region's influence
    /// (untouched by the instability), and the share of them scoring at
    /// most 0.7.
    far_patches: usize,
    far_low_share: Option<f64>,
}

#[derive(Debug, Default, Serialize)]
struct Timing {
    remesh_s: f64,
    read_s: f64,
    encode_s: f64,
    analysis_s: f64,
    write_s: f64,
    total_s: f64,
}

/// What `cosma analyze` found for one component.
#[derive(Debug, Serialize)]
struct ComponentReport {
    component: String,
    source: String,
    patches: usize,
    semireg_vertices: usize,
    runs: usize,
    timesteps: usize,
    skipped: Vec<String>,
    remesh: Option<serde_json::Value>,
    shape_pca_explained: Vec<f64>,
    window: f64,
    branches: usize,
    branch_search: Branches,
    run_branches: Vec<RunRow>,
    scores: Option<PatchScores>,
    top_patches: Vec<PatchRow>,
    patch_vs_shape: Option<Vec<f64>>,
    /// Rest-shape centroid of every patch (original frame).
    patch_centroids: Vec<[f64; 3]>,
    truth: Option<TruthCheck>,
    files: Vec<PathBuf>,
    timing: Timing,
}

/// `cosma analyze`.
pub fn analyze(args: &AnalyzeArgs) -> Result<()> {
    let t0 = Instant::now();
    let layout = scan(&args.dir)?;
    let mut names = layout.components();
    let mut skipped_parts: Vec<String> = Vec::new();
    if !(0.0..=1.0).contains(&args.window) || args.window == 0.0 {
        bail!("--window must be in (0, 1], got {}", args.window);
    }
    let (net, _, _) = load_model(&args.model, 2).with_context(|| format!("loading {}", args.model.display()))?;
    // d3plot runs: each shell part is a component. A run the solver ended
    // with an error is left out (its shapes stop where the solver did).
    let selection = PartSelection { min_triangles: args.base_faces, ..PartSelection::default() };
    let mut families: Vec<(String, FamilyRun)> = Vec::new();
    for (run, dir) in &layout.families {
        let family = FamilyRun::open(dir, &selection).with_context(|| format!("run {run}"))?;
        if let Some(Termination::Error(message)) = family.ended() {
            eprintln!("note: run {run} is left out: the solver ended it with an error ({message})");
            continue;
        }
        for s in &family.components().skipped {
            if !args.json {
                eprintln!("note: run {run}: part {} (ids {:?}) skipped: {}", s.name, s.part_ids, s.reason);
            }
            skipped_parts.push(format!("run {run}: part {} (ids {:?}): {}", s.name, s.part_ids, s.reason));
        }
        for c in &family.components().components {
            if !names.contains(&c.name) {
                names.push(c.name.clone());
            }
        }
        families.push((run.clone(), family));
    }
    let mut splits: Vec<(String, ModelSplit, &[StepFile])> = Vec::new();
    for (run, files) in &layout.model_runs {
        let s = split(&files[0].path, &selection).with_context(|| format!("run {run}"))?;
        for c in &s.components.components {
            if !names.contains(&c.name) {
                names.push(c.name.clone());
            }
        }
        splits.push((run.clone(), s, files.as_slice()));
    }
    names.sort();
    if !args.components.is_empty() {
        for c in &args.components {
            if !names.contains(c) {
                bail!("{}: no component {c:?} (found: {})", args.dir.display(), names.join(", "));
            }
        }
        names.retain(|n| args.components.contains(n));
    }
    let truth_path = args.truth.clone().or_else(|| Some(args.dir.join(TRUTH_FILE)).filter(|p| p.exists()));
    let truth = truth_path.as_ref().map(Truth::load).transpose()?;
    if !args.json && !layout.skipped.is_empty() {
        eprintln!(
            "note: {} files in the layout are not timesteps (e.g. {})",
            layout.skipped.len(),
            layout.skipped[0].display()
        );
    }
    let mut reports = Vec::new();
    for name in &names {
        let mut steps: Vec<(&str, Vec<StepSrc>)> =
            layout.runs_of(name).map(|(r, s)| (r, s.iter().map(StepSrc::File).collect())).collect();
        for (run, family) in &families {
            if let Some(c) = family.components().components.iter().position(|c| &c.name == name) {
                let states = (0..family.num_states())
                    .map(|state| StepSrc::State { family, component: c, state })
                    .collect::<Vec<_>>();
                if !states.is_empty() {
                    steps.push((run.as_str(), states));
                }
            }
        }
        for (run, split, files) in &splits {
            if let Some(component) = split.components.components.iter().position(|c| &c.name == name) {
                steps
                    .push((run.as_str(), files.iter().map(|file| StepSrc::Model { split, component, file }).collect()));
            }
        }
        steps.sort_by(|a, b| a.0.cmp(b.0));
        let mut report = analyze_component(args, name, &steps, &net, net.config().level, truth.as_ref())
            .with_context(|| format!("component {name}"))?;
        report.skipped.extend(skipped_parts.iter().cloned());
        if !args.json {
            print_report(&report);
        }
        reports.push(report);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        println!(
            "analysed {} component(s) in {:.1} s; results in {}",
            reports.len(),
            t0.elapsed().as_secs_f64(),
            args.out.display()
        );
    }
    Ok(())
}

fn base_for(args: &AnalyzeArgs, component: &str) -> Option<PathBuf> {
    let b = args.base.as_ref()?;
    Some(if b.is_dir() { b.join(format!("{component}.obj")) } else { b.clone() })
}

fn analyze_component(
    args: &AnalyzeArgs,
    name: &str,
    runs: &[(&str, Vec<StepSrc>)],
    net: &cosma::model::Cosma,
    level: u32,
    truth: Option<&Truth>,
) -> Result<ComponentReport> {
    let t0 = Instant::now();
    let mut timing = Timing::default();
    let (first_run, first_steps) = &runs[0];
    let reference_path = first_steps[0].label();
    let reference = first_steps[0].read().with_context(|| reference_path.clone())?;
    let mut remesh_json = None;
    let (component, source) = match base_for(args, name) {
        Some(base_path) => {
            let base = io::read_mesh(&base_path)?;
            let frame = match args.frame {
                FrameArg::UnitBox => Frame::unit_box(&reference),
                FrameArg::Auto | FrameArg::AsIs => Frame::IDENTITY,
            };
            let how = Preparation::SemiRegular { base: &base, level: Some(level), frame };
            let (c, _) = Component::prepare(&reference, how)
                .with_context(|| format!("{reference_path} is not semi-regular over {}", base_path.display()))?;
            (c, format!("semi-regular over {}", base_path.display()))
        }
        None => {
            let opts = RemeshOptions { level, base_faces: args.base_faces, ..RemeshOptions::default() };
            let t = Instant::now();
            let (mut c, r) = Component::prepare(&reference, Preparation::Remesh(&opts))
                .with_context(|| format!("remeshing {reference_path}"))?;
            let r = r.expect("a remeshed component has its remeshing's report");
            timing.remesh_s = t.elapsed().as_secs_f64();
            if args.frame == FrameArg::AsIs {
                c.frame = Frame::IDENTITY;
            }
            remesh_json = Some(serde_json::json!({
                "reference": reference_path,
                "base_faces": r.base.faces.len(),
                "p2s_semireg_to_input": r.quality.forward.mean,
                "p2s_input_to_semireg": r.quality.reverse.mean,
                "hausdorff": r.quality.hausdorff,
                "flipped_faces": r.quality.flipped_faces,
                "flipped_at_corners": r.quality.flipped_at_corners,
                "sliver_faces": r.quality.sliver_faces,
                "fold_sites": r.quality.fold_sites,
                "warnings": r.warnings,
                "seconds": timing.remesh_s,
            }));
            (c, format!("remeshed from {reference_path} (run {first_run})"))
        }
    };
    let mut encoder = ComponentEncoder::new(net, component)?;
    let mut emb = Embeddings::new(encoder.num_patches(), net.config().latent);
    let mut skipped = Vec::new();
    let batch = args.batch.max(1);
    for (run, steps) in runs {
        // Parsing is the expensive part of reading; files of one run are
        // independent, so they are read in parallel and encoded in batches.
        let t = Instant::now();
        let read: Vec<(u64, Result<Vec<f32>>)> = steps
            .par_iter()
            .map(|s| {
                let r = s.read().and_then(|m| {
                    let (mut scratch, mut out) = (Vec::new(), Vec::new());
                    encoder.component().network_positions(&m, &mut scratch, &mut out)?;
                    Ok(out)
                });
                (s.step(), r.with_context(|| s.label()))
            })
            .collect();
        timing.read_s += t.elapsed().as_secs_f64();
        let mut good: Vec<(u64, Vec<f32>)> = Vec::with_capacity(read.len());
        for (step, r) in read {
            match r {
                Ok(p) => good.push((step, p)),
                Err(e) => skipped.push(format!("{e:#}")),
            }
        }
        if good.len() < steps.len() && good.len() * 2 < steps.len() {
            skipped.push(format!("run {run}: only {} of {} steps usable, run left out", good.len(), steps.len()));
            continue;
        }
        let t = Instant::now();
        let mut latents = Vec::with_capacity(good.len() * emb.width());
        let mut step_ids = Vec::with_capacity(good.len());
        for (step, positions) in good {
            if encoder.push_positions(step as u32, positions) >= batch {
                let b = encoder.encode_pending();
                step_ids.extend(b.tags);
                b.encoded?.iter().for_each(|e| latents.extend_from_slice(&e.latents));
            }
        }
        let b = encoder.encode_pending();
        step_ids.extend(b.tags);
        b.encoded?.iter().for_each(|e| latents.extend_from_slice(&e.latents));
        timing.encode_s += t.elapsed().as_secs_f64();
        emb.push(RunEmbedding::new(run.to_string(), step_ids, latents))?;
    }
    if emb.runs().is_empty() {
        bail!("no run of {name} could be read: {}", skipped.join("; "));
    }
    let component = encoder.component();

    let t = Instant::now();
    let shape = emb.shape_pca()?;
    // The daemon's analysis (cosma::decisions::analyse), at the default
    // branch separation.
    let cfg = cosma::config::Analysis { window: args.window, ..cosma::config::Config::default().analysis };
    let (branches, scores) = cosma::decisions::branches_and_scores(
        &emb,
        &cosma::decisions::branch_options(&cfg),
        &cosma::decisions::score_options(&cfg),
    )?;
    let scores = match scores {
        Some(Ok(s)) => Some(s),
        Some(Err(e)) => {
            skipped.push(format!("patch scores not computed: {e}"));
            None
        }
        None => None,
    };
    let pvs = if emb.num_samples() >= 3 && (args.periodic || emb.runs().len() == 1) {
        Some(patch_vs_shape(&emb, &TrajectoryOptions { closed: args.periodic, ..TrajectoryOptions::default() })?)
    } else {
        None
    };
    timing.analysis_s = t.elapsed().as_secs_f64();

    let centroids = component.patch_centroids();
    let headline = scores.as_ref().map(PatchScores::headline);
    let mut top_patches: Vec<PatchRow> = headline
        .iter()
        .flat_map(|h| h.iter().enumerate().map(|(p, &s)| PatchRow { patch: p, score: s, centroid: centroids[p] }))
        .collect();
    top_patches.sort_by(|a, b| b.score.total_cmp(&a.score).then(a.patch.cmp(&b.patch)));
    top_patches.truncate(10);

    let truth_check = truth.and_then(|t| check_truth(t, name, &emb, &branches, headline.as_deref(), component));

    // Files.
    let t = Instant::now();
    let dir = args.out.join(name);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files = Vec::new();
    let trajectories: Vec<Trajectory> = emb
        .runs()
        .iter()
        .zip(&shape.points)
        .zip(&branches.labels)
        .map(|((r, pts), &b)| Trajectory {
            run: r.name.clone(),
            branch: Some(b),
            steps: r.steps.iter().map(|&s| s as usize).collect(),
            points: pts.clone(),
        })
        .collect();
    let ratio = shape.projection.explained_ratio();
    let title = format!("{name}: shape embeddings, {} runs, {} branch(es)", emb.runs().len(), branches.count);
    let (xl, yl) = (format!("PC 1 ({:.0} %)", 100.0 * ratio[0]), format!("PC 2 ({:.0} %)", 100.0 * ratio[1]));
    files.extend(embedding_files(&dir, "embedding", &title, [&xl, &yl], &trajectories)?);
    if let (Some(p), true) = (&branches.projection, branches.projection.as_ref().is_some_and(|p| p.dims() >= 2)) {
        // Every timestep in the space the branches were found in: runs
        // start together and part where the instability sets in.
        let y = p.project(emb.shape_rows().view())?;
        let mut i = 0;
        let split: Vec<Trajectory> = trajectories
            .iter()
            .map(|t| {
                let pts = (0..t.points.len()).map(|k| [y[[i + k, 0]], y[[i + k, 1]]]).collect();
                i += t.points.len();
                Trajectory { points: pts, ..t.clone() }
            })
            .collect();
        let r = p.explained_ratio();
        let title = format!("{name}: timesteps in the branch space (PCA of late-window run means)");
        let (xl, yl) = (format!("B 1 ({:.0} %)", 100.0 * r[0]), format!("B 2 ({:.0} %)", 100.0 * r[1]));
        files.extend(embedding_files(&dir, "branches", &title, [&xl, &yl], &split)?);
    }
    let rest = TriMesh { positions: component.rest.positions.clone(), faces: component.semireg.faces() };
    let face_patch = component.face_patches();
    let outline = patch_outline(&rest.faces, &face_patch);
    // Only the positions are turned; the faces stay `rest.faces`.
    let shown = TriMesh { positions: rest.positions.iter().map(|&p| args.up.to_z(p)).collect(), faces: Vec::new() };
    let views = views_for(&shown);
    let mut mesh_files = |stem: &str, label: &str, per_patch: &[f64], title: String| -> Result<()> {
        let values: Vec<f64> = face_patch.iter().map(|&p| per_patch[p]).collect();
        let scalars = Scalars::per_face(label, values.clone());
        for ext in ["vtk", "ply"] {
            let path = dir.join(format!("{stem}.{ext}"));
            io::write_mesh(&path, &rest, Some(&scalars))?;
            files.push(path);
        }
        let path = dir.join(format!("{stem}.png"));
        write_mesh_picture(
            &MeshPicture {
                title: &title,
                value_label: label,
                positions: &shown.positions,
                faces: &rest.faces,
                face_values: &values,
                range: None,
                views: &views,
                outline: Some(&outline),
            },
            &path,
        )?;
        files.push(path);
        Ok(())
    };
    if let Some(h) = &headline {
        mesh_files("scores", "pattern_score", h, format!("{name}: per-patch pattern score (branch from one patch)"))?;
    }
    if let Some(d) = &pvs {
        mesh_files("patch_vs_shape", "patch_vs_shape", d, format!("{name}: patch-vs-shape distance"))?;
    }
    timing.write_s = t.elapsed().as_secs_f64();
    timing.total_s = t0.elapsed().as_secs_f64();

    let run_branches = emb
        .runs()
        .iter()
        .enumerate()
        .map(|(i, r)| RunRow {
            run: r.name.clone(),
            branch: branches.labels[i],
            distance: branches.distance[i],
            nearest_other: branches.nearest_other[i],
            steps: r.steps.len(),
        })
        .collect();
    let report = ComponentReport {
        component: name.to_string(),
        source,
        patches: emb.patches(),
        semireg_vertices: component.num_vertices(),
        runs: emb.runs().len(),
        timesteps: emb.num_samples(),
        skipped,
        remesh: remesh_json,
        shape_pca_explained: ratio,
        window: args.window,
        branches: branches.count,
        branch_search: branches,
        run_branches,
        scores,
        top_patches,
        patch_vs_shape: pvs,
        patch_centroids: centroids,
        truth: truth_check,
        files,
        timing,
    };
    let path = dir.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(report)
}

/// Writes `DIR/STEM.png` and `DIR/STEM.svg` of an embedding picture.
fn embedding_files(
    dir: &Path,
    stem: &str,
    title: &str,
    labels: [&str; 2],
    runs: &[Trajectory],
) -> Result<[PathBuf; 2]> {
    let (png, svg) = (dir.join(format!("{stem}.png")), dir.join(format!("{stem}.svg")));
    let plot = EmbeddingPlot { title, x_label: labels[0], y_label: labels[1], trajectories: runs, highlight: None };
    write_embedding(&plot, Some(&png), Some(&svg))?;
    Ok([png, svg])
}

/// Two views from opposite sides, looking along the shortest extent of
/// the part's bounding box so long parts fill the picture.
fn views_for(mesh: &TriMesh) -> Vec<View> {
    let (lo, hi) = mesh.bounding_box().unwrap_or(([0.0; 3], [0.0; 3]));
    let ext: [f64; 3] = std::array::from_fn(|k| hi[k] - lo[k]);
    // Looking along y (azimuth 90) for parts long in x, along x otherwise;
    // tilted so both the side and the top are seen.
    let az = if ext[0] >= ext[1] { 60.0 } else { 30.0 };
    vec![View { azimuth_deg: -az, elevation_deg: 20.0 }, View { azimuth_deg: 180.0 - az, elevation_deg: 20.0 }]
}

/// Edges between faces of different patches (and boundary edges): the
/// base mesh drawn on the semi-regular one.
fn patch_outline(faces: &[[u32; 3]], face_patch: &[usize]) -> Vec<[u32; 2]> {
    let mut seen: HashMap<(u32, u32), (usize, bool)> = HashMap::new();
    for (f, t) in faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let key = (a.min(b), a.max(b));
            seen.entry(key).and_modify(|e| e.1 = e.0 != face_patch[f]).or_insert((face_patch[f], true));
        }
    }
    let mut out: Vec<[u32; 2]> = seen.into_iter().filter(|(_, (_, cut))| *cut).map(|((a, b), _)| [a, b]).collect();
    out.sort();
    out
}

fn check_truth(
    truth: &Truth,
    name: &str,
    emb: &Embeddings,
    branches: &Branches,
    headline: Option<&[f64]>,
    component: &Component,
) -> Option<TruthCheck> {
    let comp = truth.components.iter().find(|c| c.name == name)?;
    let by_name: BTreeMap<&str, usize> =
        truth.runs.iter().filter_map(|r| r.branch.get(name).map(|&b| (r.name.as_str(), b))).collect();
    let expected: Vec<usize> =
        emb.runs().iter().map(|r| by_name.get(r.name.as_str()).copied()).collect::<Option<_>>()?;
    let ari = adjusted_rand_index(&branches.labels, &expected);
    let (mut region_patches, mut far, mut far_low) = (Vec::new(), 0, 0);
    let mut region_min: Option<f64> = None;
    if let Some(region) = &comp.region {
        for p in 0..component.semireg.num_patches() {
            // A patch is in the region if any of its rest vertices is (on a
            // flat wall, up to rounding), and far from it if all its
            // vertices are beyond the dent's reach.
            let d: Vec<f64> = component
                .semireg
                .grid(p)
                .iter()
                .map(|&v| region.distance(component.rest.positions[v as usize]))
                .collect();
            let (near, nearest) = (d.iter().copied().fold(f64::INFINITY, f64::min), 1e-6 * region.influence);
            let s = headline.map_or(f64::NAN, |h| h[p]);
            if near <= nearest {
                region_patches.push(p);
                region_min = Some(region_min.map_or(s, |m: f64| m.min(s)));
            } else if near > region.influence {
                far += 1;
                far_low += (s <= 0.7) as usize;
            }
        }
    }
    Some(TruthCheck {
        branches_expected: comp.branches,
        branches_found: branches.count,
        adjusted_rand_index: ari,
        region_min_score: region_min.filter(|_| headline.is_some()),
        region_patches,
        far_patches: far,
        far_low_share: (far > 0 && headline.is_some()).then(|| far_low as f64 / far as f64),
    })
}

fn print_report(r: &ComponentReport) {
    println!("== {}: {} runs, {} timesteps, {} patches ({})", r.component, r.runs, r.timesteps, r.patches, r.source);
    if let Some(m) = &r.remesh {
        println!(
            "   remeshed once: {} base faces, P2S sr->input {:.2e}, input->sr {:.2e}, {} folded faces, {:.2} s",
            m["base_faces"],
            m["p2s_semireg_to_input"].as_f64().unwrap_or(f64::NAN),
            m["p2s_input_to_semireg"].as_f64().unwrap_or(f64::NAN),
            m["flipped_faces"],
            r.timing.remesh_s
        );
    }
    for s in &r.skipped {
        println!("   skipped: {s}");
    }
    println!(
        "   shape PCA: PC1 {:.1} %, PC2 {:.1} % of the variance",
        100.0 * r.shape_pca_explained[0],
        100.0 * r.shape_pca_explained[1]
    );
    let b = &r.branch_search;
    let tried: Vec<String> = b
        .candidates
        .iter()
        .map(|c| {
            format!(
                "{} runs -> {}+{}: {:.1} sigma{}{}",
                c.runs,
                c.runs - c.smallest,
                c.smallest,
                c.separation,
                c.patch.map_or(String::new(), |p| format!(" (patch {p})")),
                if c.accepted { " split" } else { "" }
            )
        })
        .collect();
    println!(
        "   branches (late window {:.0} %): {}{} [splits tried: {}]",
        100.0 * r.window,
        r.branches,
        b.silhouette.map_or(String::new(), |s| format!(", silhouette {s:.2}")),
        tried.join("; ")
    );
    for k in 0..r.branches {
        let members: Vec<&str> = r.run_branches.iter().filter(|x| x.branch == k).map(|x| x.run.as_str()).collect();
        println!("     branch {k}: {} runs: {}", members.len(), members.join(" "));
    }
    if let Some(far) = r.run_branches.iter().max_by(|a, b| a.distance.total_cmp(&b.distance)) {
        println!("     farthest from its branch centre: {} ({:.2} radii)", far.run, far.distance);
    }
    if let Some(s) = &r.scores {
        // Samples: the runs' late-window means for the discriminant, every
        // late-window step for the SVM.
        println!("   patch scores ({} folds grouped by run, {} samples each): top patches", s.folds, s.samples);
        for p in r.top_patches.iter().take(5) {
            println!(
                "     patch {:4}  score {:.3}  centroid ({:.4}, {:.4}, {:.4})",
                p.patch, p.score, p.centroid[0], p.centroid[1], p.centroid[2]
            );
        }
    }
    if let Some(d) = &r.patch_vs_shape {
        let mut idx: Vec<usize> = (0..d.len()).collect();
        idx.sort_by(|&a, &b| d[a].total_cmp(&d[b]));
        let fmt = |v: &[usize]| v.iter().map(|&p| format!("{p} ({:.3})", d[p])).collect::<Vec<_>>().join(", ");
        println!(
            "   patch-vs-shape: closest {}; farthest {}",
            fmt(&idx[..5.min(idx.len())]),
            fmt(&idx[idx.len().saturating_sub(5)..])
        );
    }
    if let Some(t) = &r.truth {
        println!(
            "   truth: {} branch(es) expected, {} found, ARI {:.3}; {} region patches, lowest score {}; far patches {} ({} at most 0.7)",
            t.branches_expected,
            t.branches_found,
            t.adjusted_rand_index,
            t.region_patches.len(),
            t.region_min_score.map_or("-".into(), |v| format!("{v:.3}")),
            t.far_patches,
            t.far_low_share.map_or("-".into(), |v| format!("{:.0} %", 100.0 * v)),
        );
    }
    println!(
        "   time: remesh {:.2} s, read {:.2} s, encode {:.2} s, analysis {:.2} s, files {:.2} s, total {:.2} s",
        r.timing.remesh_s, r.timing.read_s, r.timing.encode_s, r.timing.analysis_s, r.timing.write_s, r.timing.total_s
    );
}

/// `cosma interpolate`: decodes the average (or any blend) of two
/// timesteps' latents into a mesh, the paper's generation experiment.
pub fn interpolate(a: &Path, b: &Path, base: &Path, model: &Path, t: f64, out: &Path) -> Result<()> {
    if !(0.0..=1.0).contains(&t) {
        bail!("--t must be in [0, 1], got {t}");
    }
    let (net, _, _) = load_model(model, 2).with_context(|| format!("loading {}", model.display()))?;
    let (ma, mb, base_mesh) = (io::read_mesh(a)?, io::read_mesh(b)?, io::read_mesh(base)?);
    let c = Component::semi_regular(&ma, &base_mesh, Some(net.config().level), Frame::IDENTITY)
        .with_context(|| format!("{} is not semi-regular over {}", a.display(), base.display()))?;
    let mut codec = MeshCodec::new(&net, &c.semireg)?;
    let (mut scratch, mut pa, mut pb) = (Vec::new(), Vec::new(), Vec::new());
    c.network_positions(&ma, &mut scratch, &mut pa)?;
    c.network_positions(&mb, &mut scratch, &mut pb)
        .with_context(|| format!("{} against {}", b.display(), a.display()))?;
    let enc = codec.encode_batch(&[&pa, &pb])?;
    let mix =
        |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(p, q)| ((1.0 - t) * *p as f64 + t * *q as f64) as f32).collect();
    let blend = cosma::model::codec::Encoding {
        latents: mix(&enc[0].latents, &enc[1].latents),
        means: mix(&enc[0].means, &enc[1].means),
        latent: enc[0].latent,
    };
    let pos = codec.decode(&blend)?;
    let mesh = TriMesh {
        positions: pos.chunks_exact(3).map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]).collect(),
        faces: ma.faces.clone(),
    };
    io::write_mesh(out, &mesh, None)?;
    // How far the blend is from the plain average of the two inputs tells
    // whether the latent space interpolates shapes or just positions.
    let lin: Vec<f64> = pa.iter().zip(&pb).map(|(p, q)| (1.0 - t) * *p as f64 + t * *q as f64).collect();
    let mse = pos.iter().zip(&lin).map(|(p, q)| (*p as f64 - q).powi(2)).sum::<f64>() / pos.len() as f64;
    println!(
        "{}: decoded blend t = {t} of {} and {} ({} patches); mean squared difference (per coordinate) to the linear vertex blend {:.3e}",
        out.display(),
        a.display(),
        b.display(),
        codec.num_patches(),
        mse
    );
    Ok(())
}
