//! Replacing a component's template, keeping its runs: the operator's way
//! out when the first step the daemon saw of a component (a badly wrong
//! first state, another shape) became its template and every later valid
//! run is refused as a new variant.
//!
//! [`retemplate`] remeshes the component from a chosen run and step, reads
//! every stored step of every run of the component again from its source
//! file and encodes it under the new template (latents made under the old
//! template mean nothing under the new one), drops the steps whose source
//! cannot be read or whose mesh does not fit the new template (counted and
//! reported, never kept with stale latents), and recomputes the
//! component's analysis with [`crate::decisions`]. Run records (finished
//! flags, finishing order) are kept. The new component, its variant maps
//! and every rewritten step are stored in one transaction
//! ([`Store::replace_template`]): a crash leaves the old template or the
//! new one.
//!
//! `cosma retemplate` calls it on a store that no daemon holds; a running
//! daemon calls it from its encoder thread, where the component's codec
//! lives (`POST /components/{c}/remesh`, [`crate::api`]).

use crate::api::types::{DroppedStep, Retemplated};
use crate::component::{Component, ComponentEncoder, ComponentError, Preparation};
use crate::config::{self, Config};
use crate::decisions;
use crate::mesh::io::{self, IoError};
use crate::mesh::{MeshFormat, TriMesh};
use crate::model::codec::CodecError;
use crate::model::Cosma;
use crate::semireg::{variant, Fingerprint, RemeshOptions, TransferMap, VariantError};
use crate::source::d3plot::{FamilyError, FamilyRun};
use crate::source::model_files::{self, ModelFileError, ModelSplit};
use crate::source::parts::PartSelection;
use crate::source::{files, FAMILY_BASE};
use crate::store::{ComponentRecord, RecordError, StepRecord, Store, StoreError, VariantRecord};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What [`retemplate`] needs besides the store and the model.
#[derive(Debug, Clone)]
pub struct RetemplateOptions {
    /// How the component is remeshed (the level is taken from the model).
    pub remesh: RemeshOptions,
    /// A mesh of other connectivity than the new reference is mapped onto
    /// the new template when their rest shapes agree within this fraction
    /// of the template's bounding-box diagonal (`remesh.variant_tolerance`).
    pub variant_tolerance: f64,
    /// Which shell parts of a d3plot or whole-model run become components.
    pub parts: PartSelection,
    /// The watched roots: where a step that is not stored is looked for.
    pub roots: Vec<PathBuf>,
    /// The analysis recomputed afterwards.
    pub analysis: config::Analysis,
    /// The largest file read, in bytes (`watch.max_file_mb`), as for ingest.
    pub max_file_bytes: u64,
}

impl RetemplateOptions {
    /// The options of a daemon configured by `cfg`.
    pub fn from_config(cfg: &Config) -> Self {
        RetemplateOptions {
            remesh: remesh_options(cfg),
            variant_tolerance: cfg.remesh.variant_tolerance,
            parts: cfg.parts.clone(),
            roots: cfg.watch.roots.clone(),
            analysis: cfg.analysis.clone(),
            max_file_bytes: cfg.watch.max_file_bytes,
        }
    }
}

/// How the daemon remeshes a component, from `[remesh]` (the level is
/// replaced by the model's).
pub fn remesh_options(cfg: &Config) -> RemeshOptions {
    RemeshOptions {
        level: cfg.remesh.level,
        base_faces: cfg.remesh.base_faces,
        crease_angle_deg: Some(cfg.remesh.crease_angle_deg).filter(|a| *a < 180.0),
        ..RemeshOptions::default()
    }
}

/// How many dropped steps [`Retemplated::dropped_first`] lists.
const DROPPED_LISTED: usize = 10;

/// Steps encoded at once.
const BATCH: usize = 16;

/// Why a component's template could not be replaced. Nothing is changed
/// in the store when it is returned.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum RetemplateError {
    #[error("unknown component {component:?}")]
    UnknownComponent { component: String },
    #[error("component {component:?} has no step {step} of run {run:?}: {why}")]
    NoSuchStep { component: String, run: String, step: u64, why: String },
    #[error("step {step} of run {run:?} of component {component:?} cannot be read: {source}")]
    Unreadable { component: String, run: String, step: u64, source: Box<SourceError> },
    #[error("remeshing component {component:?} from step {step} of run {run:?}: {source}")]
    Remesh { component: String, run: String, step: u64, source: ComponentError },
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("component {component:?}: {source}")]
    Codec { component: String, source: CodecError },
}

impl RetemplateError {
    /// Whether the request named something that is not there or cannot be
    /// used (the operator's to fix), not a failure of the store or model.
    pub fn is_bad_request(&self) -> bool {
        matches!(self, Self::NoSuchStep { .. } | Self::Unreadable { .. } | Self::Remesh { .. })
    }
}

/// Why one step's mesh could not be read from its source.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum SourceError {
    #[error(transparent)]
    Mesh(#[from] IoError),
    #[error(transparent)]
    Family(#[from] FamilyError),
    #[error(transparent)]
    ModelFile(#[from] ModelFileError),
    #[error("{}: no component {component:?} in it", path.display())]
    NoComponent { path: PathBuf, component: String },
    #[error("{}: no state {step} (the family has {states})", path.display())]
    NoState { path: PathBuf, step: u64, states: usize },
    #[error("{}: no earlier state file of its run to split the model by", dir.display())]
    NoFirstState { dir: PathBuf },
}

/// Where a step of a component is read from.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Source {
    /// One mesh file per component and step.
    File(PathBuf),
    /// A d3plot family in this run directory; the step is a state's index.
    Family(PathBuf),
    /// A whole-model state file, split into the run's components.
    Model(PathBuf),
}

impl Source {
    /// What a stored step's `source` names: a family's first member, a
    /// whole-model state file (beside the run's other states), or a mesh
    /// file of the component (in its own directory).
    fn of_record(path: &Path, component: &str) -> Source {
        let name = path.file_name().map(|n| n.to_string_lossy()).unwrap_or_default();
        let in_component_dir = path.parent().and_then(Path::file_name).is_some_and(|d| d == component);
        if crate::source::family_member(&name).is_some() {
            Source::Family(path.parent().unwrap_or(Path::new("")).to_path_buf())
        } else if !in_component_dir && model_files::is_model_file(path) {
            Source::Model(path.to_path_buf())
        } else {
            Source::File(path.to_path_buf())
        }
    }

    /// Where step `step` of `component` of `run` is on disk under one of
    /// `roots`, by the layouts of [`crate::source`].
    fn find(roots: &[PathBuf], component: &str, run: &str, step: u64) -> Option<Source> {
        let steps_in = |dir: &Path, keep: fn(&Path) -> bool| -> Option<PathBuf> {
            files::step_files(dir, keep).ok()?.into_iter().filter(|&(s, _)| s == step).map(|(_, p)| p).min()
        };
        for root in roots {
            let dir = root.join(run);
            if dir.join(FAMILY_BASE).is_file() {
                return Some(Source::Family(dir));
            }
            if let Some(p) = steps_in(&dir.join(component), |p| MeshFormat::from_path(p).is_some()) {
                return Some(Source::File(p));
            }
            if let Some(p) = steps_in(&dir, model_files::is_model_file) {
                return Some(Source::Model(p));
            }
        }
        None
    }

    /// The path a record names for this source at `step` (a family state
    /// as `<run>/d3plot#state-N`, as the pipeline names a rest state).
    fn reference(&self, step: u64) -> PathBuf {
        match self {
            Source::Family(dir) => dir.join(format!("{FAMILY_BASE}#state-{step}")),
            Source::File(p) | Source::Model(p) => p.clone(),
        }
    }
}

/// One step's mesh read again from its source, with what a d3plot or
/// whole-model state says beside it.
#[derive(Debug, Clone)]
pub struct StepMesh {
    /// The component's mesh at that step.
    pub mesh: TriMesh,
    /// Simulation time of the state (None for mesh files).
    pub time: Option<f64>,
    /// Share of the component's area deleted (None for mesh files).
    pub deleted_area: Option<f64>,
}

impl From<crate::source::ComponentState> for StepMesh {
    fn from(s: crate::source::ComponentState) -> Self {
        StepMesh { mesh: s.mesh, time: Some(s.time).filter(|t| t.is_finite()), deleted_area: Some(s.deleted_area) }
    }
}

/// Reads steps of components again from the path their step record (or
/// step event) names, keeping each d3plot family and whole-model split
/// open for the steps after.
pub struct StepReader<'a> {
    parts: &'a PartSelection,
    max_file_bytes: u64,
    families: HashMap<PathBuf, FamilyRun>,
    splits: HashMap<PathBuf, ModelSplit>,
}

impl<'a> StepReader<'a> {
    /// A reader splitting d3plot and whole-model runs by `parts`, reading
    /// no file (or d3plot member) of more than `max_file_bytes`.
    pub fn new(parts: &'a PartSelection, max_file_bytes: u64) -> Self {
        StepReader { parts, max_file_bytes, families: HashMap::new(), splits: HashMap::new() }
    }

    /// Step `step` of `component` from `path`: a mesh file, a d3plot
    /// family's first member (the step is the state's index) or a
    /// whole-model state file.
    pub fn read(&mut self, path: &Path, component: &str, step: u64) -> Result<StepMesh, SourceError> {
        self.read_source(&Source::of_record(path, component), component, step)
    }

    fn read_source(&mut self, source: &Source, component: &str, step: u64) -> Result<StepMesh, SourceError> {
        match source {
            Source::File(path) => {
                Ok(StepMesh { mesh: io::read_mesh_limited(path, self.max_file_bytes)?, time: None, deleted_area: None })
            }
            Source::Family(dir) => {
                if !self.families.contains_key(dir) {
                    self.families.insert(dir.clone(), FamilyRun::open_limited(dir, self.parts, self.max_file_bytes)?);
                }
                let family = &self.families[dir];
                let no_component =
                    || SourceError::NoComponent { path: family.path().to_path_buf(), component: component.into() };
                let index =
                    family.components().components.iter().position(|c| c.name == component).ok_or_else(no_component)?;
                let states = family.num_states();
                if step as usize >= states {
                    return Err(SourceError::NoState { path: family.path().to_path_buf(), step, states });
                }
                Ok(family.read(step as usize, index)?.into())
            }
            Source::Model(path) => {
                let dir = path.parent().unwrap_or(Path::new("")).to_path_buf();
                if !self.splits.contains_key(&dir) {
                    let first = first_model_file(&dir).ok_or_else(|| SourceError::NoFirstState { dir: dir.clone() })?;
                    self.splits
                        .insert(dir.clone(), model_files::split_limited(&first, self.parts, self.max_file_bytes)?);
                }
                let split = &self.splits[&dir];
                let index = split
                    .components
                    .components
                    .iter()
                    .position(|c| c.name == component)
                    .ok_or_else(|| SourceError::NoComponent { path: path.clone(), component: component.into() })?;
                let mut states = model_files::read_state(path, split)?;
                if index >= states.len() {
                    return Err(SourceError::NoComponent { path: path.clone(), component: component.into() });
                }
                Ok(states.swap_remove(index).into())
            }
        }
    }
}

/// The lowest-numbered whole-model state file of a run directory: the
/// pipeline splits every state of the run by it.
fn first_model_file(dir: &Path) -> Option<PathBuf> {
    files::step_files(dir, model_files::is_model_file).ok()?.into_iter().min().map(|(_, p)| p)
}

/// How a mesh of the component reaches the new template: directly (the
/// reference's connectivity), through a variant map, or not at all.
enum Fit {
    Map(TransferMap),
    Refused(String),
}

/// Replaces `component`'s template by its mesh at `step` of `run` and
/// keeps the runs (see the module doc): [`locate`], [`prepare`] and
/// [`apply`] in turn. `model` gives the level and encodes; the store is
/// flushed before it returns.
pub fn retemplate(
    store: &Store,
    model: &Cosma,
    opts: &RetemplateOptions,
    component: &str,
    run: &str,
    step: u64,
) -> Result<Retemplated, RetemplateError> {
    let source = locate(store, opts, component, run, step)?;
    let prepared = prepare(opts, model.config().level, component, run, step, source)?;
    apply(store, model, opts, prepared)
}

/// Where the new reference of a replacement is read from: the stored
/// step's source, else a file of it under the watched roots. Quick (the
/// store and a directory listing): a daemon calls it before it hands the
/// slow part, [`prepare`], to a thread.
pub fn locate(
    store: &Store,
    opts: &RetemplateOptions,
    component: &str,
    run: &str,
    step: u64,
) -> Result<Located, RetemplateError> {
    let name = component.to_string();
    if store.component(component)?.is_none() {
        return Err(RetemplateError::UnknownComponent { component: name });
    }
    let stored = store.steps(component, run)?.into_iter().find(|(s, _)| *s == step);
    match &stored {
        Some((_, rec)) => Ok(Located(Source::of_record(&rec.source, component))),
        None => {
            Source::find(&opts.roots, component, run, step).map(Located).ok_or_else(|| RetemplateError::NoSuchStep {
                component: name,
                run: run.into(),
                step,
                why: "it is not stored, and no file of it is under the watched roots".into(),
            })
        }
    }
}

/// Where a replacement's reference is ([`locate`]).
#[derive(Debug, Clone)]
pub struct Located(Source);

/// A new template, remeshed and not yet applied ([`prepare`]).
pub struct Prepared {
    component: String,
    run: String,
    step: u64,
    source: Source,
    reference: Fingerprint,
    new: Component,
    remesh_seconds: f64,
    /// When [`prepare`] began: [`Retemplated::seconds`] counts from here.
    started: Instant,
}

impl Prepared {
    /// The component whose template it replaces.
    pub fn component(&self) -> &str {
        &self.component
    }
}

/// Reads the new reference and remeshes it at `level`: the slow part of a
/// replacement (seconds), which needs neither the store nor the model, so
/// a daemon runs it beside ingest.
pub fn prepare(
    opts: &RetemplateOptions,
    level: u32,
    component: &str,
    run: &str,
    step: u64,
    located: Located,
) -> Result<Prepared, RetemplateError> {
    let started = Instant::now();
    let name = component.to_string();
    let source = located.0;
    let mut reader = StepReader::new(&opts.parts, opts.max_file_bytes);
    let reference = reader.read_source(&source, component, step).map(|s| s.mesh).map_err(|source| {
        RetemplateError::Unreadable { component: name.clone(), run: run.into(), step, source: Box::new(source) }
    })?;
    let t_remesh = Instant::now();
    let remesh = RemeshOptions { level, ..opts.remesh.clone() };
    let (new, _) = Component::prepare(&reference, Preparation::Remesh(&remesh))
        .map_err(|source| RetemplateError::Remesh { component: name.clone(), run: run.into(), step, source })?;
    Ok(Prepared {
        component: name,
        run: run.into(),
        step,
        source,
        reference: Fingerprint::of(&reference),
        new,
        remesh_seconds: t_remesh.elapsed().as_secs_f64(),
        started,
    })
}

/// Makes `prepared` the component's template: every stored step of every
/// run read again and encoded under it (or dropped), all stored in one
/// transaction, the analysis recomputed. Every step stored before this
/// call is included, those stored while [`prepare`] ran too.
pub fn apply(
    store: &Store,
    model: &Cosma,
    opts: &RetemplateOptions,
    prepared: Prepared,
) -> Result<Retemplated, RetemplateError> {
    let Prepared { component: name, run, step, source, reference: fingerprint, new, remesh_seconds, started } =
        prepared;
    let component = name.as_str();
    let mut reader = StepReader::new(&opts.parts, opts.max_file_bytes);
    let codec_error = |source| RetemplateError::Codec { component: name.clone(), source };
    let rec = ComponentRecord::of(&name, source.reference(step), model.config().level, &new, crate::store::now_secs());
    // The component pipeline the daemon runs (crate::component), each step
    // tagged with its run, number and old record.
    let mut enc = ComponentEncoder::<(String, u64, StepRecord)>::new(model, new).map_err(codec_error)?;

    // Measured per run and connectivity: one run's wrong shape (often the
    // old template's own run) must not refuse another run on the same mesh.
    let mut fits: HashMap<(String, Fingerprint), Fit> = HashMap::new();
    let mut stored_variants = std::collections::HashSet::new();
    let mut variants = Vec::new();
    let mut rewritten: Vec<(String, u64, StepRecord)> = Vec::new();
    let mut dropped: Vec<DroppedStep> = Vec::new();
    for r in store.runs(component)? {
        for (s, old) in store.steps(component, &r.name)? {
            let gone = |error: String| DroppedStep { run: r.name.clone(), step: s, error };
            let mesh = match reader.read(&old.source, component, s) {
                Ok(read) => read.mesh,
                Err(e) => {
                    dropped.push(gone(format!("its source cannot be read: {e}")));
                    continue;
                }
            };
            let fp = Fingerprint::of(&mesh);
            let tag = (r.name.clone(), s, old.clone());
            let placed = if fp == fingerprint {
                enc.push(tag, &mesh).map_err(|e| e.to_string())
            } else {
                let fit = fits.entry((r.name.clone(), fp)).or_insert_with(|| {
                    // The run's earliest stored step of this connectivity
                    // is its rest shape, as in the pipeline; the first
                    // accepted one is stored for the pipeline's later steps.
                    match measure(enc.component(), &mesh, &r.name, &old.source, fp, opts.variant_tolerance, component) {
                        Ok((map, vrec)) => {
                            if stored_variants.insert(fp) {
                                variants.push(vrec);
                            }
                            Fit::Map(map)
                        }
                        Err(why) => Fit::Refused(why),
                    }
                });
                match fit {
                    Fit::Map(map) => enc.push_variant(tag, map, &mesh).map_err(|e| e.to_string()),
                    Fit::Refused(why) => Err(why.clone()),
                }
            };
            match placed {
                Ok(waiting) if waiting >= BATCH => encode(&mut enc, &mut rewritten).map_err(codec_error)?,
                Ok(_) => {}
                Err(e) => dropped.push(gone(format!("does not fit the new template: {e}"))),
            }
        }
    }
    encode(&mut enc, &mut rewritten).map_err(codec_error)?;
    let deleted: Vec<(String, u64)> = dropped.iter().map(|d| (d.run.clone(), d.step)).collect();
    store.replace_template(&rec, &variants, &rewritten, &deleted)?;
    // Files refused under the old template (new variants, misfits) are
    // read again at the next start, also once this process is gone: their
    // failures were the template's, not theirs.
    store.retry_failures(|f| of_component(&f.path, component) || f.error.contains(component))?;
    store.flush()?;

    let (branches, analysis_error) = match reanalyse(store, component, enc.component(), &opts.analysis) {
        Ok(b) => (b, None),
        Err(e) => (None, Some(e)),
    };
    let dropped_count = dropped.len();
    dropped.truncate(DROPPED_LISTED);
    Ok(Retemplated {
        component: name,
        run,
        step,
        reference: rec.reference,
        patches: enc.num_patches(),
        remesh_seconds,
        reencoded: rewritten.len(),
        dropped: dropped_count,
        dropped_first: dropped,
        variants: variants.len(),
        branches,
        analysis_error,
        retried: 0,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Measures a mesh of other connectivity against the new template: its
/// map and the record to store when the shapes agree within `tolerance`,
/// else why not (the words of the pipeline's new-variant failures).
fn measure(
    template: &Component,
    rest: &TriMesh,
    run: &str,
    source: &Path,
    fp: Fingerprint,
    tolerance: f64,
    component: &str,
) -> Result<(TransferMap, VariantRecord), String> {
    let v = variant::project(&template.rest, rest).map_err(|e: VariantError| e.to_string())?;
    v.agreement.judge(tolerance).map_err(|e| format!("run {run} of component {component} is a new variant: {e}"))?;
    let rec = VariantRecord {
        component: component.to_string(),
        fingerprint: fp.to_string(),
        run: run.to_string(),
        source: source.to_path_buf(),
        map: v.map.to_bytes(),
        agreement: v.agreement,
        created: crate::store::now_secs(),
    };
    Ok((v.map, rec))
}

/// Whether `path` is a step file of `component` in the per-component
/// layout (`<run>/<component>/<step file>`).
fn of_component(path: &Path, component: &str) -> bool {
    path.parent().and_then(Path::file_name).is_some_and(|d| d == component)
}

/// Encodes the batch and moves it, with its new latents, to `out`.
fn encode(
    enc: &mut ComponentEncoder<'_, (String, u64, StepRecord)>,
    out: &mut Vec<(String, u64, StepRecord)>,
) -> Result<(), CodecError> {
    let batch = enc.encode_pending();
    for ((run, step, old), e) in batch.tags.into_iter().zip(batch.encoded?) {
        out.push((run, step, StepRecord { latents: e.latents, ..old }));
    }
    Ok(())
}

/// The component's analysis over its finished runs, as after the last of
/// them finished ([`decisions::analyse`]); no alert is judged (the runs
/// were judged when they finished). Every run's branch is cleared first:
/// those of the old template's analysis are stale. Returns the number of
/// branches (None: too few finished runs), or why it failed.
fn reanalyse(store: &Store, component: &str, c: &Component, cfg: &config::Analysis) -> Result<Option<usize>, String> {
    let runs = store.runs(component).map_err(|e| e.to_string())?;
    for mut r in runs.iter().cloned() {
        if r.branch.is_some() || r.distance.is_some() {
            (r.branch, r.distance) = (None, None);
            store.put_run(component, &r).map_err(|e| e.to_string())?;
        }
    }
    let done = decisions::finished_in_order(runs);
    let mut emb = None;
    let mut with_steps = 0;
    for r in &done {
        let steps = store.steps(component, &r.name).map_err(|e| e.to_string())?;
        with_steps += usize::from(!steps.is_empty());
        decisions::add_run(&mut emb, c.semireg.num_patches(), &r.name, &steps).map_err(|e| e.to_string())?;
    }
    store.flush().map_err(|e| e.to_string())?;
    let (Some(emb), Some(latest)) = (emb, done.last()) else { return Ok(None) };
    if !decisions::enough_runs(with_steps, cfg) {
        return Ok(None);
    }
    let (analysis, _) = decisions::analyse(&latest.name, &emb, cfg).map_err(|e| e.to_string())?;
    let b = &analysis.branches;
    for ((name, &branch), &distance) in analysis.runs.iter().zip(&b.labels).zip(&b.distance) {
        if let Some(mut rr) = store.run(component, name).map_err(|e| e.to_string())? {
            (rr.branch, rr.distance) = (Some(branch), Some(distance));
            store.put_run(component, &rr).map_err(|e| e.to_string())?;
        }
    }
    store.put_analysis(component, &analysis).map_err(|e| e.to_string())?;
    store.flush().map_err(|e| e.to_string())?;
    Ok(Some(analysis.branches.count))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stored_step_names_its_source_by_layout() {
        let family = Source::of_record(Path::new("/r/run-1/d3plot"), "rail");
        assert_eq!(family, Source::Family(PathBuf::from("/r/run-1")));
        assert_eq!(family.reference(3), PathBuf::from("/r/run-1/d3plot#state-3"));
        let model = Path::new("/r/run-1/anim-007.vtk");
        assert_eq!(Source::of_record(model, "rail"), Source::Model(model.to_path_buf()));
        // A VTK mesh file in the component's own directory is that mesh.
        let file = Path::new("/r/run-1/rail/step-007.vtk");
        assert_eq!(Source::of_record(file, "rail"), Source::File(file.to_path_buf()));
        let obj = Path::new("/r/run-1/rail/step-007.obj");
        assert_eq!(Source::of_record(obj, "rail"), Source::File(obj.to_path_buf()));
    }

    #[test]
    fn a_step_that_is_not_stored_is_found_under_the_roots() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        std::fs::create_dir_all(b.join("run-2/rail")).unwrap();
        for name in ["step-000.obj", "step-001.obj", ".step-002.obj"] {
            std::fs::write(b.join("run-2/rail").join(name), b"v 0 0 0\n").unwrap();
        }
        std::fs::create_dir_all(a.join("run-3")).unwrap();
        std::fs::write(a.join("run-3/d3plot"), b"").unwrap();
        let roots = [a.clone(), b.clone()];
        assert_eq!(Source::find(&roots, "rail", "run-2", 1), Some(Source::File(b.join("run-2/rail/step-001.obj"))));
        // A temporary name is no step.
        assert_eq!(Source::find(&roots, "rail", "run-2", 2), None);
        assert_eq!(Source::find(&roots, "rail", "run-3", 5), Some(Source::Family(a.join("run-3"))));
        assert_eq!(Source::find(&roots, "rail", "run-9", 0), None);
    }
}
