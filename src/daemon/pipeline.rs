//! The ingest pipeline: watcher events → parse (worker threads) →
//! component (remeshed once, stored, reused by every run) → transfer and
//! encode in batches → store.
//!
//! Stages are threads joined by **bounded** crossbeam channels. A full
//! channel blocks the stage that sends into it, so a slow encoder slows the
//! parsers, which stop taking events from the watcher, whose own send then
//! blocks: backpressure reaches the file system instead of memory growing.
//! CPU work (parsing, remeshing, encoding) never runs on the async reactor
//! that serves HTTP.
//!
//! Variants: a step whose mesh has other connectivity than the component's
//! reference (the part was meshed again) is mapped onto the component's
//! template by closest-point projection of a rest shape
//! ([`crate::semireg::variant`]), once per connectivity: the map is stored
//! (keyed by component and connectivity fingerprint) and serves every step
//! of every run with that connectivity, also after a restart. The rest
//! shape is the run's earliest step on disk, not the step that happened to
//! arrive first: parsers reorder files, and a deformed step measured as the
//! rest shape would be wrongly refused or wrongly anchored; a solver writes
//! its steps in order, so once a later step is complete the first is too.
//! Only a complete mesh of the run is taken for a variant: a step whose
//! connectivity differs from its run's first step (a truncated or damaged
//! file of a known mesh) is a plain failure. A rest shape farther from the
//! template than `variant_tolerance` of its diagonal is a new variant: it
//! is reported, and its steps fail with the distance and the tolerance.
//!
//! d3plot runs ([`crate::source::d3plot`]): the watcher only says that a
//! run's family changed; the dispatcher keeps each family open, finds its
//! newly complete states and hands one job per (state, component) to the
//! parsers, which gather that component's nodes from the state. A state
//! is step `i` (its index in the family) of every component, so the
//! store's exactly-once holds per component: after a restart the states
//! already stored are skipped, also when a kill left a state stored for
//! some components and not others. The run finishes at the family's end
//! mark or the solver's termination line (or the watcher's rule); an
//! error termination marks its runs failed, kept out of the analysis.
//!
//! Shutdown: when the watcher is stopped its sender is dropped; the
//! dispatcher sees the channel disconnect and drops the parse queue, the
//! parsers finish the files they hold and exit, and the encoder drains what
//! is left, encodes and stores the partial batches, flushes the store and
//! exits. Nothing in flight is lost: a file is either stored (and flushed)
//! or it was never reported as ingested, and the next start finds it again
//! (the watcher skips steps the store already holds, so none is doubled).

use super::retemplate::{self, RetemplateError, RetemplateOptions, StepReader};
use super::watch::{StepEvent, WatchEvent};
use crate::api::metrics::QueueDepths;
use crate::api::operator::{OperatorError, RemeshRequest};
use crate::api::types::Retemplated;
use crate::component::{Component, ComponentEncoder, ComponentError, Preparation};
use crate::mesh::io::{self, IoError};
use crate::mesh::TriMesh;
use crate::model::codec::CodecError;
use crate::model::train::load_model;
use crate::semireg::{variant, Fingerprint, VariantError};
use crate::semireg::{RemeshOptions, TransferError, TransferMap};
use crate::source::d3plot::{FamilyError, FamilyRun};
use crate::source::model_files::{self, ModelFileError, ModelSplit};
use crate::source::parts::PartSelection;
use crate::store::{ComponentRecord, RecordError, RunRecord, StepRecord, Store, StoreError, VariantRecord};
use crossbeam::channel::{bounded, Receiver, RecvTimeoutError, Sender};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, RwLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How the pipeline runs.
#[derive(Debug, Clone)]
pub struct PipelineOptions {
    /// Model file (safetensors + sidecar).
    pub model: PathBuf,
    /// Threads of the network's dense products.
    pub threads: usize,
    /// How a new component is remeshed (level is taken from the model).
    pub remesh: RemeshOptions,
    /// A mesh with other connectivity than a component's reference is
    /// mapped onto its template when their rest shapes agree within this
    /// fraction of the template's bounding-box diagonal
    /// (`remesh.variant_tolerance`).
    pub variant_tolerance: f64,
    /// Timesteps per encode batch.
    pub batch: usize,
    /// Threads that read and parse timestep files side by side (at least
    /// one even if 0); their results reach the encoder in any order.
    pub workers: usize,
    /// Capacity of each channel between stages.
    pub queue_depth: usize,
    /// Where the stages record their queues' depths (for `/metrics`).
    pub depths: Arc<QueueDepths>,
    /// Which shell parts of a d3plot run become components.
    pub parts: PartSelection,
    /// The largest input file read, in bytes (`watch.max_file_mb`).
    pub max_file_bytes: u64,
    /// The watched roots (where an operator's new template is looked for
    /// when its step is not stored).
    pub roots: Vec<PathBuf>,
    /// The analysis recomputed after an operator's new template.
    pub analysis: crate::config::Analysis,
}

/// What the pipeline did, for logs, metrics and tests.
#[derive(Debug, Clone, PartialEq)]
pub enum Report {
    /// A component was prepared: remeshed now, or loaded from the store.
    ComponentReady {
        /// The component's name (its directory, or its d3plot part).
        component: String,
        /// Patches of its semi-regular structure.
        patches: usize,
        /// True if it was remeshed now (first sight), false if loaded.
        remeshed: bool,
        /// Wall-clock seconds of the remeshing, or of loading it from the store.
        seconds: f64,
    },
    /// A mesh of a component with other connectivity than its reference
    /// was measured against the template (or its measurement loaded from
    /// the store): accepted, its steps are mapped onto the template;
    /// refused, it is a new variant and its steps fail.
    Variant {
        /// The component whose template the mesh was measured against.
        component: String,
        /// The run whose step brought it up.
        run: String,
        /// Its connectivity (`Fingerprint`'s display form).
        fingerprint: String,
        /// The rest shape measured (a run's earliest step).
        source: PathBuf,
        /// Farthest distance between the rest shape and the template.
        distance: f64,
        /// The largest distance accepted (tolerance times the template's
        /// bounding-box diagonal).
        tolerance: f64,
        /// Whether its steps are mapped (false: a new variant).
        accepted: bool,
        /// True if measured now, false if loaded from the store.
        built: bool,
        /// Wall-clock seconds of the measurement, or of loading it.
        seconds: f64,
    },
    /// A timestep was encoded and stored.
    Ingested {
        /// The component's name (its directory, or its d3plot part).
        component: String,
        /// The run directory's name under its watch root.
        run: String,
        /// The number in the file name, or the d3plot state's index (from 0).
        step: u64,
        /// Seconds from the pipeline taking the file from the watcher to
        /// its latents being stored and flushed.
        latency: f64,
        /// Seconds of network time per timestep of its batch.
        encode: f64,
    },
    /// A timestep was already in the store (reported twice); nothing done.
    Duplicate {
        /// The file reported again (for a d3plot state, its family's first file).
        path: PathBuf,
    },
    /// A timestep could not be ingested; the daemon goes on.
    Failed {
        /// The file that could not be ingested (for a d3plot state, its family's
        /// first file), or a run directory the watcher refused.
        path: PathBuf,
        /// Why, for a human.
        error: String,
    },
    /// Every reported step of a finished run is through the pipeline.
    RunComplete {
        /// The run directory's name under its watch root.
        run: String,
        /// Components it had, with the steps stored for each.
        components: Vec<(String, usize)>,
    },
    /// The service's HTTP API is listening (reported by the service, not
    /// the pipeline, before anything else).
    Listening {
        /// The bound address (the configured one, with the port chosen if
        /// it was 0).
        address: std::net::SocketAddr,
    },
    /// A finished run falls in no existing branch (reported by the service
    /// after the run's analysis).
    Alert(crate::store::Alert),
    /// The operator replaced a component's template (`POST
    /// /components/{c}/remesh`): what was done.
    Retemplated(Retemplated),
    /// Something the watcher noticed.
    Problem {
        /// The file or directory concerned; empty for the pipeline's own trouble
        /// (a store flush, a remeshing that could not start).
        path: PathBuf,
        /// What is wrong, one line for the log.
        message: String,
    },
}

/// Why the pipeline could not start.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The model could not be loaded.
    #[error("model {}: {msg}", path.display())]
    Model {
        /// [`PipelineOptions::model`] (empty if the encoder thread died).
        path: PathBuf,
        /// The loader's error, for a human.
        msg: String,
    },
}

/// Why one timestep (or the component or variant it needs) could not be
/// ingested; its text is the [`Report::Failed`] error.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum StepError {
    #[error(transparent)]
    Mesh(#[from] IoError),
    #[error(transparent)]
    Family(#[from] FamilyError),
    #[error(transparent)]
    ModelFile(#[from] ModelFileError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error(transparent)]
    Transfer(#[from] TransferError),
    /// A parser panicked while holding a d3plot family.
    #[error("the family reader was poisoned")]
    Poisoned,
    #[error("{}: {source}", dir.display())]
    ReadDir { dir: PathBuf, source: std::io::Error },
    #[error("{} has no component {component}", path.display())]
    NoComponent { path: PathBuf, component: usize },
    #[error("remeshing the reference: {0}")]
    Remesh(ComponentError),
    #[error("does not fit the component's reference mesh: {0}")]
    Misfit(ComponentError),
    #[error("vertex {0} has a non-finite coordinate")]
    NonFinite(usize),
    /// A run whose rest shape is too far from the template.
    #[error("run {run} of component {component} is a new variant: {why}")]
    NewVariant { run: String, component: String, why: String },
    #[error("has other connectivity than the component's reference mesh and cannot be mapped onto its template: {0}")]
    Unmappable(VariantError),
    #[error("stored variant map {component}/{fingerprint} is damaged")]
    DamagedVariant { component: String, fingerprint: String },
    #[error("has other connectivity than the component's reference mesh, and its run's first step {} (the rest shape a variant is measured on) cannot be read: {source}", path.display())]
    RestUnreadable { path: PathBuf, source: IoError },
    /// Neither the reference's connectivity nor its own run's first step's.
    #[error("does not fit the component's reference mesh ({got}; the reference has {reference}) nor its run's first step {} ({first}): a damaged file, not a variant", path.display())]
    Damaged { got: String, reference: String, path: PathBuf, first: String },
}

fn poisoned<T>(_: T) -> StepError {
    StepError::Poisoned
}

/// Where a parsed timestep came from, for what the encoder reads beside
/// it: the reference a new component is remeshed from, the rest shape of
/// a variant.
#[derive(Clone)]
enum Origin {
    /// A mesh file in the per-component layout.
    File,
    /// A state of a d3plot run: component `component` of the family.
    Family { run: Arc<RwLock<FamilyRun>>, component: usize },
    /// A whole-model state file: component `component` of the run's split.
    Model { split: Arc<ModelSplit>, component: usize },
}

/// A timestep's extra facts beside its mesh.
#[derive(Clone, Copy, Default)]
struct StateFacts {
    time: Option<f64>,
    deleted_area: Option<f64>,
}

/// Work for the parsers.
enum Job {
    File(StepEvent, Instant),
    /// A whole-model state file, split by the run's split.
    Model(StepEvent, Arc<ModelSplit>, Instant),
    State {
        ev: StepEvent,
        run: Arc<RwLock<FamilyRun>>,
        component: usize,
        t: Instant,
    },
}

enum Parsed {
    Mesh(StepEvent, TriMesh, Instant, Origin, StateFacts),
    Failed(StepEvent, StepError),
    Finished {
        run: String,
        expected: usize,
    },
    /// The solver ended the run with an error: its runs are marked failed
    /// (before its Finished).
    RunFailed {
        run: String,
        message: String,
    },
    Problem(PathBuf, String),
    /// A file that is not one timestep failed (a d3plot family that cannot
    /// be opened or read): recorded, no step counted.
    SourceFailed(PathBuf, String),
    /// A whole-model state file stands for this many component steps
    /// (sent before them; the dispatcher counted it as one).
    Expand {
        run: String,
        steps: usize,
    },
}

/// A d3plot run in the dispatcher: the open family and how far it was
/// handed out.
struct FamilyState {
    run: Option<Arc<RwLock<FamilyRun>>>,
    /// States handed to the parsers (or found stored) so far.
    dispatched: usize,
    /// Finished was sent (end mark, termination line or the watcher's rule).
    finished: bool,
    /// Size of the first member when opening it failed, so the same
    /// failure is not reported again until the file changes.
    failed_at: Option<u64>,
    /// When the family was first seen ending with the end mark (and no
    /// termination line): the run finishes if no member follows within
    /// [`END_MARK_GRACE`].
    end_mark_since: Option<Instant>,
}

/// How long an end mark must stand, with no new member and no termination
/// line, before the run counts as finished. LS-DYNA closes a member with
/// the end mark and opens the next one in the same step, when the next
/// state is written, so a real continuation shows within this.
const END_MARK_GRACE: Duration = Duration::from_secs(2);

/// How often the dispatcher looks at families waiting out their grace.
const DISPATCH_TICK: Duration = Duration::from_millis(250);

/// The running pipeline's threads.
pub struct Pipeline {
    threads: Vec<JoinHandle<()>>,
}

impl Pipeline {
    /// Loads the model and starts the stages. Returns once the model is
    /// loaded (a bad model file is an error here, not a dead thread).
    /// `requests` are the operator's new templates, done by the encoder
    /// (where the components live) between steps.
    pub fn start(
        store: Arc<Store>,
        opts: PipelineOptions,
        events: Receiver<WatchEvent>,
        reports: Sender<Report>,
        requests: Receiver<RemeshRequest>,
    ) -> Result<Pipeline, PipelineError> {
        let depth = opts.queue_depth.max(1);
        // Each file carries the moment the pipeline took it, for latency.
        let (parse_tx, parse_rx) = bounded::<Job>(depth);
        let (parsed_tx, parsed_rx) = bounded::<Parsed>(depth);
        let mut threads = Vec::new();

        // Dispatcher: counts each run's steps, so the encoder knows when a
        // finished run is complete (parsers reorder files).
        let tx = parsed_tx.clone();
        let depths = opts.depths.clone();
        let (dispatch_store, parts, max_file_bytes) = (store.clone(), opts.parts.clone(), opts.max_file_bytes);
        threads.push(std::thread::spawn(move || {
            let mut d = Dispatcher {
                steps_of: HashMap::new(),
                families: HashMap::new(),
                splits: HashMap::new(),
                store: dispatch_store,
                parts,
                max_file_bytes,
                parse_tx,
                tx,
                depths,
            };
            loop {
                let ok = match events.recv_timeout(DISPATCH_TICK) {
                    Ok(ev) => {
                        d.depths.events.store(events.len(), Ordering::Relaxed);
                        d.dispatch(ev)
                    }
                    // No file event comes after an end mark: its grace
                    // runs out here.
                    Err(RecvTimeoutError::Timeout) => d.end_marks(),
                    Err(RecvTimeoutError::Disconnected) => break,
                };
                if !ok {
                    break; // the encoder is gone: nothing left to feed
                }
            }
        }));
        for _ in 0..opts.workers.max(1) {
            let (rx, tx) = (parse_rx.clone(), parsed_tx.clone());
            let worker_store = store.clone();
            let limit = opts.max_file_bytes;
            threads.push(std::thread::spawn(move || {
                for job in rx {
                    let msg = match job {
                        Job::File(ev, t) => match io::read_mesh_limited(&ev.path, limit) {
                            Ok(mesh) => Parsed::Mesh(ev, mesh, t, Origin::File, StateFacts::default()),
                            Err(e) => Parsed::Failed(ev, e.into()),
                        },
                        Job::Model(ev, split, t) => {
                            if !model_steps(&ev, &split, t, &worker_store, &tx) {
                                break;
                            }
                            continue;
                        }
                        Job::State { ev, run, component, t } => {
                            let read =
                                run.read().map_err(poisoned).and_then(|r| Ok(r.read(ev.step as usize, component)?));
                            match read {
                                Ok(state) => {
                                    let facts =
                                        StateFacts { time: Some(state.time), deleted_area: Some(state.deleted_area) };
                                    Parsed::Mesh(ev, state.mesh, t, Origin::Family { run, component }, facts)
                                }
                                Err(e) => Parsed::Failed(ev, e),
                            }
                        }
                    };
                    if tx.send(msg).is_err() {
                        break;
                    }
                }
            }));
        }
        drop((parse_rx, parsed_tx));

        let (ready_tx, ready_rx) = bounded::<Result<(), PipelineError>>(1);
        threads.push(std::thread::spawn(move || {
            let model = match load_model(&opts.model, opts.threads.max(1)) {
                Ok((m, _, _)) => {
                    let _ = ready_tx.send(Ok(()));
                    m
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(PipelineError::Model { path: opts.model.clone(), msg: e.to_string() }));
                    return;
                }
            };
            Encoder::new(&model, &store, &opts, &reports).run(parsed_rx, requests);
        }));
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Pipeline { threads }),
            Ok(Err(e)) => Err(e),
            Err(_) => {
                Err(PipelineError::Model { path: PathBuf::new(), msg: "the encoder thread died while loading".into() })
            }
        }
    }

    /// Waits until every stage has drained and exited (after the event
    /// sender was dropped).
    pub fn join(self) {
        for t in self.threads {
            let _ = t.join();
        }
    }
}

/// The first stage: counts each run's steps (so the encoder knows when a
/// finished run is complete: parsers reorder files), hands mesh files to
/// the parsers as they are, and reads d3plot families: a family is opened
/// once its geometry is on disk, and each newly complete state becomes
/// one parse job per component not stored yet.
struct Dispatcher {
    steps_of: HashMap<String, usize>,
    families: HashMap<(PathBuf, String), FamilyState>,
    /// Whole-model runs: the split made from each run's first state file.
    splits: HashMap<(PathBuf, String), Arc<ModelSplit>>,
    store: Arc<Store>,
    parts: PartSelection,
    /// [`PipelineOptions::max_file_bytes`].
    max_file_bytes: u64,
    parse_tx: Sender<Job>,
    tx: Sender<Parsed>,
    depths: Arc<QueueDepths>,
}

impl Dispatcher {
    /// False once the stages after it are gone.
    fn dispatch(&mut self, ev: WatchEvent) -> bool {
        match ev {
            WatchEvent::Step(s) if s.component == model_files::WHOLE_MODEL => {
                *self.steps_of.entry(s.run.clone()).or_default() += 1;
                match self.model_split(&s) {
                    Ok(split) => self.job(Job::Model(s, split, Instant::now())),
                    Err(e) => self.tx.send(Parsed::Failed(s, e)).is_ok(),
                }
            }
            WatchEvent::Step(s) => {
                *self.steps_of.entry(s.run.clone()).or_default() += 1;
                self.job(Job::File(s, Instant::now()))
            }
            WatchEvent::Family { root, run, dir } => self.family(root, run, &dir, false),
            WatchEvent::RunFinished { root, run } => {
                if self.families.contains_key(&(root.clone(), run.clone())) {
                    let dir = root.join(&run);
                    return self.family(root, run, &dir, true);
                }
                let expected = self.steps_of.get(&run).copied().unwrap_or(0);
                self.tx.send(Parsed::Finished { run, expected }).is_ok()
            }
            WatchEvent::Problem { path, message } => self.tx.send(Parsed::Problem(path, message)).is_ok(),
            // Recorded as a failure (the store's `/failures`), not only logged.
            WatchEvent::Refused { path, message } => self.tx.send(Parsed::SourceFailed(path, message)).is_ok(),
        }
    }

    /// The split of a whole-model run, made from its first state file (the
    /// lowest step number there now) the first time one of its files comes.
    fn model_split(&mut self, s: &StepEvent) -> Result<Arc<ModelSplit>, StepError> {
        let key = (s.root.clone(), s.run.clone());
        if let Some(split) = self.splits.get(&key) {
            return Ok(split.clone());
        }
        let dir = s.root.join(&s.run);
        let first = crate::source::files::step_files(&dir, model_files::is_model_file)
            .map_err(|source| StepError::ReadDir { dir: dir.clone(), source })?
            .into_iter()
            .min()
            .map_or_else(|| s.path.clone(), |(_, p)| p);
        let split = Arc::new(model_files::split_limited(&first, &self.parts, self.max_file_bytes)?);
        for skipped in &split.components.skipped {
            let message = format!(
                "part {} (ids {:?}) of run {} is not analysed: {}",
                skipped.name, skipped.part_ids, s.run, skipped.reason
            );
            let _ = self.tx.send(Parsed::Problem(first.clone(), message));
        }
        self.splits.insert(key, split.clone());
        Ok(split)
    }

    /// Looks again at the families waiting out an end mark's grace.
    fn end_marks(&mut self) -> bool {
        let waiting: Vec<(PathBuf, String)> = self
            .families
            .iter()
            .filter(|(_, f)| !f.finished && f.end_mark_since.is_some())
            .map(|(k, _)| k.clone())
            .collect();
        for (root, run) in waiting {
            let dir = root.join(&run);
            if !self.family(root, run, &dir, false) {
                return false;
            }
        }
        true
    }

    fn job(&self, job: Job) -> bool {
        // Blocks while the parsers are busy: that is the backpressure.
        let ok = self.parse_tx.send(job).is_ok();
        self.depths.parse.store(self.parse_tx.len(), Ordering::Relaxed);
        ok
    }

    /// A d3plot run changed (or the watcher's rule says it is finished):
    /// hands out its new complete states and finishes it when the solver
    /// is done. A family that cannot be read is reported once per size of
    /// its first member, and tried again when that changes.
    fn family(&mut self, root: PathBuf, run: String, dir: &std::path::Path, finished: bool) -> bool {
        let key = (root.clone(), run.clone());
        let state = self.families.entry(key.clone()).or_insert(FamilyState {
            run: None,
            dispatched: 0,
            finished: false,
            failed_at: None,
            end_mark_since: None,
        });
        if state.run.is_none() {
            let first = dir.join(crate::source::FAMILY_BASE);
            let size = std::fs::metadata(&first).map(|m| m.len()).ok();
            if size.is_some() && size == state.failed_at && !finished {
                return true;
            }
            match FamilyRun::open_limited(dir, &self.parts, self.max_file_bytes) {
                // Only the first member, no state yet: its part titles may
                // still be on their way (see FamilyRun::settled).
                Ok(f) if !f.settled() && !finished => return true,
                Ok(f) => {
                    for s in &f.components().skipped {
                        let message = format!(
                            "part {} (ids {:?}) of run {run} is not analysed: {}",
                            s.name, s.part_ids, s.reason
                        );
                        if self.tx.send(Parsed::Problem(first.clone(), message)).is_err() {
                            return false;
                        }
                    }
                    state.run = Some(Arc::new(RwLock::new(f)));
                }
                // Geometry not all written yet: the next change tries again.
                Err(e) if (e.is_incomplete() || size == Some(0)) && !finished => return true,
                Err(e) => {
                    state.failed_at = size;
                    return self.tx.send(Parsed::SourceFailed(first, e.to_string())).is_ok();
                }
            }
        }
        let Some(family) = state.run.clone() else { return true };
        let (count, names, ended, mtime) = {
            let Ok(mut f) = family.write() else { return true };
            // The log before the states: a solver that writes its last
            // state and its termination line between the two looks is
            // then seen with that state, not finished one state short.
            let termination = f.termination();
            let count = match f.refresh() {
                Ok(n) => n,
                Err(e) => {
                    let path = f.path().to_path_buf();
                    return self.tx.send(Parsed::SourceFailed(path, e.to_string())).is_ok();
                }
            };
            let names: Vec<String> = f.components().components.iter().map(|c| c.name.clone()).collect();
            let mtime = std::fs::metadata(f.path()).and_then(|m| m.modified()).unwrap_or(std::time::UNIX_EPOCH);
            (count, names, (termination, f.end_mark()), mtime)
        };
        let from = state.dispatched;
        state.dispatched = count;
        let already_finished = state.finished;
        let first = dir.join(crate::source::FAMILY_BASE);
        for step in from..count {
            for (component, name) in names.iter().enumerate() {
                // Stored before a restart: exactly once.
                if self.store.has_step(name, &run, step as u64).unwrap_or(false) {
                    continue;
                }
                *self.steps_of.entry(run.clone()).or_default() += 1;
                let ev = StepEvent {
                    path: first.clone(),
                    root: root.clone(),
                    run: run.clone(),
                    component: name.clone(),
                    step: step as u64,
                    size: 0,
                    mtime,
                };
                let job = Job::State { ev, run: family.clone(), component, t: Instant::now() };
                if !self.job(job) {
                    return false;
                }
            }
        }
        let Some(s) = self.families.get_mut(&key) else { return true };
        let ended = match ended {
            (Some(t), _) => Some(t),
            (None, true) => {
                let since = *s.end_mark_since.get_or_insert_with(Instant::now);
                (since.elapsed() >= END_MARK_GRACE).then_some(crate::source::Termination::Normal)
            }
            (None, false) => {
                s.end_mark_since = None;
                None
            }
        };
        if already_finished || (ended.is_none() && !finished) {
            return true;
        }
        s.finished = true;
        if let Some(crate::source::Termination::Error(message)) = ended {
            if self.tx.send(Parsed::RunFailed { run: run.clone(), message }).is_err() {
                return false;
            }
        }
        let expected = self.steps_of.get(&run).copied().unwrap_or(0);
        self.tx.send(Parsed::Finished { run, expected }).is_ok()
    }
}

/// A step waiting in its component's batch: what its record and report
/// need once it is encoded.
struct PendingStep {
    ev: StepEvent,
    t: Instant,
    facts: StateFacts,
}

/// A component's state in the encoder: its structure, codec and the batch
/// being filled (the component pipeline `cosma analyze` runs too), and
/// what the daemon adds around it.
struct Live<'m> {
    enc: ComponentEncoder<'m, PendingStep>,
    /// The reference's connectivity.
    fingerprint: Fingerprint,
    /// The variants met so far (other connectivity), by connectivity.
    variants: HashMap<Fingerprint, VariantMap>,
}

/// A variant in the encoder: mapped onto the template, or refused (why).
enum VariantMap {
    Mapped(TransferMap),
    Refused(String),
}

/// A step that arrived while its component was being remeshed. A d3plot
/// state keeps only where it is (it is gathered again from the family when
/// the component is ready: a few bytes however many wait); a mesh file's
/// mesh is kept, and at most `queue_depth` of those wait before the
/// encoder waits for the remeshing (the backpressure mesh files always
/// had).
struct Parked {
    ev: StepEvent,
    mesh: Option<TriMesh>,
    t: Instant,
    origin: Origin,
    facts: StateFacts,
}

/// A new template's remeshing, done on a thread of its own, with the
/// operator's request it answers.
struct Templated {
    request: RemeshRequest,
    result: Result<retemplate::Prepared, RetemplateError>,
    /// When the request reached the encoder: the operator's
    /// [`Retemplated::seconds`] counts from here, the refused steps read
    /// again afterwards included.
    started: Instant,
}

/// A component's remeshing, done on a thread of its own.
struct Remeshed {
    name: String,
    result: Result<(Component, PathBuf), StepError>,
    started: Instant,
}

struct Encoder<'a> {
    model: &'a crate::model::Cosma,
    store: &'a Store,
    opts: &'a PipelineOptions,
    reports: &'a Sender<Report>,
    live: HashMap<String, Live<'a>>,
    /// Steps through the pipeline (stored, duplicate or failed) per run.
    done: HashMap<String, usize>,
    /// Finished runs waiting for their last steps: run → expected count.
    waiting: HashMap<String, usize>,
    /// Component steps per run beyond one per whole-model file (which the
    /// dispatcher counted as one step each).
    expanded: HashMap<String, isize>,
    /// (component, run) pairs known to have a run record, so the store is
    /// asked once per run, not once per step.
    known_runs: std::collections::HashSet<(String, String)>,
    /// Runs the solver ended with an error, with its message, until they
    /// are marked finished.
    failed_runs: HashMap<String, String>,
    /// Components being remeshed (or queued for it), with their steps that
    /// arrived meanwhile, in arrival order.
    parked: HashMap<String, Vec<Parked>>,
    /// How many of the parked steps hold their mesh.
    parked_meshes: usize,
    /// Remeshings waiting for a free thread: name and the step that asked.
    remesh_queue: std::collections::VecDeque<(String, TriMesh, PathBuf, Origin)>,
    /// Remeshing threads running now (at most `REMESH_THREADS`).
    remeshing: usize,
    remeshed_tx: Sender<Remeshed>,
    remeshed_rx: Receiver<Remeshed>,
    /// Components whose new template is being remeshed.
    templating: std::collections::HashSet<String>,
    templated_tx: Sender<Templated>,
    templated_rx: Receiver<Templated>,
    /// Steps of live components that failed against their template (a new
    /// variant, a misfit), by component: a new template
    /// ([`Encoder::retemplate`]) gives them another chance.
    refused: HashMap<String, Vec<StepEvent>>,
    /// How many steps `refused` holds (at most [`MAX_REFUSED`]).
    refused_len: usize,
    /// Runs finished so far, with the solver's error if it ended with one:
    /// a run whose steps come again after a new template is finished
    /// again once they are through.
    finished: HashMap<String, Option<String>>,
}

/// Refused steps remembered for a new template: a few hundred bytes each.
/// Past this the oldest are forgotten; the watcher reports them again at
/// the next start (they are not stored).
const MAX_REFUSED: usize = 100_000;

/// Remeshings at once: each is one thread of closest-point queries, so
/// two keep the cores of this kind of machine busy while the encoder goes
/// on with the components that are ready.
const REMESH_THREADS: usize = 2;

impl<'a> Encoder<'a> {
    fn new(
        model: &'a crate::model::Cosma,
        store: &'a Store,
        opts: &'a PipelineOptions,
        reports: &'a Sender<Report>,
    ) -> Self {
        // Bounded by REMESH_THREADS: at most that many results in flight.
        let (remeshed_tx, remeshed_rx) = bounded(REMESH_THREADS);
        // One replacement at a time per component (the API's busy marker).
        let (templated_tx, templated_rx) = crossbeam::channel::unbounded();
        Encoder {
            model,
            store,
            opts,
            reports,
            live: HashMap::new(),
            done: HashMap::new(),
            waiting: HashMap::new(),
            expanded: HashMap::new(),
            known_runs: Default::default(),
            failed_runs: HashMap::new(),
            parked: HashMap::new(),
            parked_meshes: 0,
            remesh_queue: Default::default(),
            remeshing: 0,
            remeshed_tx,
            remeshed_rx,
            templating: std::collections::HashSet::new(),
            templated_tx,
            templated_rx,
            refused: HashMap::new(),
            refused_len: 0,
            finished: HashMap::new(),
        }
    }

    fn report(&self, r: Report) {
        // Every failure goes out (to the log and the store's `/failures`)
        // through here: a parser's message may quote the file it read, so
        // it is cut short and its control characters escaped.
        let r = match r {
            Report::Failed { path, error } => {
                Report::Failed { path, error: crate::source::bounded(&error, crate::source::FAILURE_CHARS) }
            }
            r => r,
        };
        // Nobody listening (tests that do not care) is fine.
        let _ = self.reports.send(r);
    }

    fn run(mut self, rx: Receiver<Parsed>, mut requests: Receiver<RemeshRequest>) {
        loop {
            let got = crossbeam::select! {
                recv(rx) -> msg => msg.map_err(|_| RecvTimeoutError::Disconnected),
                recv(self.remeshed_rx) -> done => {
                    if let Ok(done) = done {
                        self.remeshed(done);
                    }
                    continue;
                }
                recv(self.templated_rx) -> done => {
                    if let Ok(done) = done {
                        self.templated(done);
                    }
                    continue;
                }
                recv(requests) -> request => {
                    match request {
                        Ok(request) => self.retemplate(request),
                        // The API is gone: no more requests, and a
                        // disconnected channel must not wake the loop.
                        Err(_) => requests = crossbeam::channel::never(),
                    }
                    continue;
                }
                default(Duration::from_millis(50)) => Err(RecvTimeoutError::Timeout),
            };
            let depths = &self.opts.depths;
            depths.encode.store(rx.len(), Ordering::Relaxed);
            depths.batch.store(self.live.values().map(|l| l.enc.pending()).sum(), Ordering::Relaxed);
            match got {
                Ok(Parsed::Mesh(ev, mesh, t, origin, facts)) => {
                    self.accept(ev, mesh, t, origin, facts);
                    // Nothing else parsed and waiting: encode what is held
                    // now instead of waiting for a full batch. Under load
                    // the queue is rarely empty and batches fill; when
                    // files trickle in, each is stored at once (a solver
                    // writing a step every 50 ms otherwise waited for 15
                    // more: 0.8 s).
                    if rx.is_empty() {
                        self.flush_all();
                    }
                }
                // Unreadable: no other template helps, nothing to remember.
                Ok(Parsed::Failed(ev, error)) => self.fail_unread(ev, error),
                Ok(Parsed::Finished { run, expected }) => {
                    self.waiting.insert(run, expected);
                    self.flush_all();
                    self.check_finished();
                }
                Ok(Parsed::Problem(path, message)) => self.report(Report::Problem { path, message }),
                Ok(Parsed::SourceFailed(path, error)) => self.report(Report::Failed { path, error }),
                Ok(Parsed::Expand { run, steps }) => *self.expanded.entry(run).or_default() += steps as isize - 1,
                Ok(Parsed::RunFailed { run, message }) => {
                    self.flush_all();
                    self.failed_runs.insert(run, message);
                }
                // Idle: do not keep a half batch waiting for more files.
                Err(RecvTimeoutError::Timeout) => {
                    self.flush_all();
                    self.check_finished();
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        // Shutdown: the remeshings under way finish and their parked steps
        // are stored, as every step in flight is.
        while self.remeshing > 0 {
            match self.remeshed_rx.recv() {
                Ok(done) => self.remeshed(done),
                Err(_) => break,
            }
        }
        // So do the new templates being remeshed.
        while !self.templating.is_empty() {
            match self.templated_rx.recv() {
                Ok(done) => self.templated(done),
                Err(_) => break,
            }
        }
        self.flush_all();
        self.check_finished();
        if let Err(e) = self.store.flush() {
            self.report(Report::Problem { path: PathBuf::new(), message: format!("final flush: {e}") });
        }
    }

    /// A step that failed with its component live failed against the
    /// template: remembered for a new one ([`Encoder::retemplate`]).
    fn fail(&mut self, ev: StepEvent, error: impl ToString) {
        if self.live.contains_key(&ev.component) {
            self.remember_refused(&ev);
        }
        self.fail_unread(ev, error);
    }

    fn fail_unread(&mut self, ev: StepEvent, error: impl ToString) {
        *self.done.entry(ev.run.clone()).or_default() += 1;
        self.report(Report::Failed { path: ev.path, error: error.to_string() });
    }

    /// Whether component `name` is ready: live, or loaded from the store
    /// now. Else a remeshing of it is started (or queued) from this step,
    /// and false: the caller parks the step.
    fn prepare(
        &mut self,
        name: &str,
        mesh: &TriMesh,
        path: &std::path::Path,
        origin: &Origin,
    ) -> Result<bool, StepError> {
        if self.live.contains_key(name) {
            return Ok(true);
        }
        if self.parked.contains_key(name) {
            return Ok(false);
        }
        let t = Instant::now();
        match self.store.component(name)? {
            Some(rec) => {
                self.make_live(name, rec.to_component()?, false, t)?;
                Ok(true)
            }
            None => {
                self.parked.insert(name.to_string(), Vec::new());
                self.remesh_queue.push_back((name.to_string(), mesh.clone(), path.to_path_buf(), origin.clone()));
                self.start_remeshing();
                Ok(false)
            }
        }
    }

    /// Starts queued remeshings while threads are free.
    fn start_remeshing(&mut self) {
        while self.remeshing < REMESH_THREADS {
            let Some((name, mesh, path, origin)) = self.remesh_queue.pop_front() else { return };
            let opts = RemeshOptions { level: self.model.config().level, ..self.opts.remesh.clone() };
            let tx = self.remeshed_tx.clone();
            self.remeshing += 1;
            let started = Instant::now();
            let spawned = std::thread::Builder::new().name(format!("cosma-remesh-{name}")).spawn(move || {
                let result = reference(&mesh, &path, &origin).and_then(|(reference, reference_path)| {
                    let (c, _) =
                        Component::prepare(&reference, Preparation::Remesh(&opts)).map_err(StepError::Remesh)?;
                    Ok((c, reference_path))
                });
                let _ = tx.send(Remeshed { name, result, started });
            });
            if let Err(e) = spawned {
                self.remeshing -= 1;
                self.report(Report::Problem {
                    path: PathBuf::new(),
                    message: format!("cannot start a remeshing: {e}"),
                });
                return;
            }
        }
    }

    /// A remeshing is done: store the component, make it live and take its
    /// parked steps (or fail them with the remeshing's error).
    fn remeshed(&mut self, done: Remeshed) {
        self.remeshing -= 1;
        self.start_remeshing();
        let parked = self.parked.remove(&done.name).unwrap_or_default();
        self.parked_meshes -= parked.iter().filter(|p| p.mesh.is_some()).count();
        // Every parked step fails with the same message.
        let ready = done
            .result
            .and_then(|(c, reference_path)| {
                self.store_component(&done.name, &c, &reference_path)?;
                self.make_live(&done.name, c, true, done.started)
            })
            .map_err(|e| e.to_string());
        for p in parked {
            match &ready {
                Err(e) => self.fail(p.ev, e.clone()),
                Ok(()) => {
                    let mesh = match (p.mesh, &p.origin) {
                        (Some(mesh), _) => Ok(mesh),
                        (None, Origin::Family { run, component }) => {
                            run.read().map_err(poisoned).and_then(|r| Ok(r.read(p.ev.step as usize, *component)?.mesh))
                        }
                        (None, Origin::File) => {
                            io::read_mesh_limited(&p.ev.path, self.opts.max_file_bytes).map_err(StepError::from)
                        }
                        (None, Origin::Model { split, component }) => {
                            model_files::read_state(&p.ev.path, split).map_err(StepError::from).and_then(|mut s| {
                                (*component < s.len()).then(|| s.swap_remove(*component).mesh).ok_or_else(|| {
                                    StepError::NoComponent { path: p.ev.path.clone(), component: *component }
                                })
                            })
                        }
                    };
                    match mesh {
                        Ok(mesh) => self.accept(p.ev, mesh, p.t, p.origin, p.facts),
                        Err(e) => self.fail(p.ev, e),
                    }
                }
            }
        }
    }

    /// Makes a component live: its codec built, reported ready.
    fn make_live(&mut self, name: &str, component: Component, remeshed: bool, t: Instant) -> Result<(), StepError> {
        let fingerprint =
            component.map.as_ref().map_or_else(|| Fingerprint::of(&component.rest), TransferMap::input_fingerprint);
        let enc = ComponentEncoder::new(self.model, component)?;
        let patches = enc.num_patches();
        let live = Live { enc, fingerprint, variants: HashMap::new() };
        self.live.insert(name.to_string(), live);
        self.report(Report::ComponentReady {
            component: name.to_string(),
            patches,
            remeshed,
            seconds: t.elapsed().as_secs_f64(),
        });
        Ok(())
    }

    /// Stores a component remeshed now, flushed before any of its steps.
    fn store_component(&self, name: &str, c: &Component, reference_path: &std::path::Path) -> Result<(), StepError> {
        let level = self.model.config().level;
        let rec = ComponentRecord::of(name, reference_path.to_path_buf(), level, c, crate::store::now_secs());
        self.store.put_component(&rec)?;
        Ok(self.store.flush()?)
    }

    fn accept(&mut self, ev: StepEvent, mesh: TriMesh, t: Instant, origin: Origin, facts: StateFacts) {
        match self.prepare(&ev.component, &mesh, &ev.path, &origin) {
            Err(e) => return self.fail(ev, e),
            Ok(true) => {}
            Ok(false) => return self.park(Parked { ev, mesh: Some(mesh), t, origin, facts }),
        }
        // Other connectivity than the reference's: a variant (module docs).
        let fingerprint = Fingerprint::of(&mesh);
        if fingerprint != self.live[&ev.component].fingerprint {
            if let Err(e) = self.variant(&ev, &mesh, fingerprint, &origin) {
                return self.fail(ev, e);
            }
        }
        let live = self.live.get_mut(&ev.component).expect("prepared");
        let step = PendingStep { ev: ev.clone(), t, facts };
        let queued = match live.variants.get(&fingerprint) {
            None => live.enc.push(step, &mesh).map_err(StepError::Misfit),
            Some(VariantMap::Mapped(map)) => live.enc.push_variant(step, map, &mesh).map_err(variant_error),
            Some(VariantMap::Refused(why)) => {
                Err(StepError::NewVariant { run: ev.run.clone(), component: ev.component.clone(), why: why.clone() })
            }
        };
        match queued {
            Ok(waiting) if waiting >= self.opts.batch.max(1) => self.flush(&ev.component),
            Ok(_) => {}
            Err(e) => self.fail(ev, e),
        }
    }

    /// Keeps a step until its component is remeshed (see [`Parked`]).
    fn park(&mut self, mut p: Parked) {
        if matches!(p.origin, Origin::Family { .. }) {
            p.mesh = None;
        }
        self.parked_meshes += usize::from(p.mesh.is_some());
        let name = p.ev.component.clone();
        self.parked.entry(name).or_default().push(p);
        // Too many meshes held: wait for a remeshing to free some.
        while self.parked_meshes > self.opts.queue_depth.max(1) && self.remeshing > 0 {
            match self.remeshed_rx.recv() {
                Ok(done) => self.remeshed(done),
                Err(_) => break,
            }
        }
    }

    fn flush_all(&mut self) {
        let names: Vec<String> =
            self.live.iter().filter(|(_, l)| l.enc.pending() > 0).map(|(n, _)| n.clone()).collect();
        for n in names {
            self.flush(&n);
        }
    }

    /// Encodes and stores one component's pending batch, then flushes the
    /// store: only a flushed step counts as ingested across a crash.
    fn flush(&mut self, name: &str) {
        let Some(live) = self.live.get_mut(name) else { return };
        if live.enc.pending() == 0 {
            return;
        }
        let t_encode = Instant::now();
        let batch = live.enc.encode_pending();
        let encode = t_encode.elapsed().as_secs_f64() / batch.tags.len() as f64;
        let mut reports = Vec::with_capacity(batch.tags.len());
        let flush_start = Instant::now();
        match batch.encoded {
            Ok(encs) => {
                for (PendingStep { ev, t, facts }, enc) in batch.tags.into_iter().zip(encs) {
                    let rec = StepRecord {
                        latents: enc.latents,
                        size: ev.size,
                        mtime_ns: ev.mtime.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64),
                        source: ev.path.clone(),
                        time: facts.time,
                        deleted_area: facts.deleted_area,
                    };
                    let r = match self.store.put_step(&ev.component, &ev.run, ev.step, &rec) {
                        Ok(true) => Report::Ingested {
                            component: ev.component.clone(),
                            run: ev.run.clone(),
                            step: ev.step,
                            // Completed once the store is flushed, below.
                            latency: flush_start.saturating_duration_since(t).as_secs_f64(),
                            encode,
                        },
                        Ok(false) => Report::Duplicate { path: ev.path.clone() },
                        Err(e) => Report::Failed { path: ev.path.clone(), error: e.to_string() },
                    };
                    let first_of_run = self.known_runs.insert((ev.component.clone(), ev.run.clone()));
                    if first_of_run && self.store.run(&ev.component, &ev.run).ok().flatten().is_none() {
                        let _ = self.store.put_run(&ev.component, &RunRecord::new(&ev.run));
                    }
                    *self.done.entry(ev.run.clone()).or_default() += 1;
                    reports.push(r);
                }
            }
            Err(e) => {
                for PendingStep { ev, .. } in batch.tags {
                    *self.done.entry(ev.run.clone()).or_default() += 1;
                    reports.push(Report::Failed { path: ev.path, error: format!("encoding: {e}") });
                }
            }
        }
        let flushed = self.store.flush();
        // The latency ends when the step is durable, after the flush.
        for r in &mut reports {
            if let Report::Ingested { latency, .. } = r {
                *latency += flush_start.elapsed().as_secs_f64();
            }
        }
        if let Err(e) = flushed {
            reports.push(Report::Problem { path: PathBuf::new(), message: format!("store flush: {e}") });
        }
        for r in reports {
            self.report(r);
        }
    }

    /// Finished runs whose reported steps are all through: mark them
    /// finished in the store and report them.
    fn check_finished(&mut self) {
        let mut ready: Vec<String> = self
            .waiting
            .iter()
            .filter(|(run, &expected)| {
                let more = self.expanded.get(*run).copied().unwrap_or(0);
                self.done.get(*run).copied().unwrap_or(0) as isize >= expected as isize + more
            })
            .map(|(run, _)| run.clone())
            .collect();
        // Runs complete together: finish them in name order, not the
        // HashMap's, so the same files give the same finish order (and the
        // same alerts) every time.
        ready.sort();
        for run in ready {
            self.waiting.remove(&run);
            let failed = self.failed_runs.remove(&run);
            self.finished.insert(run.clone(), failed.clone());
            let mut components = Vec::new();
            let names: Vec<String> = self.store.component_names().unwrap_or_default();
            for c in names {
                let steps = self.store.count_steps(&c, &run).unwrap_or(0);
                if steps == 0 {
                    continue;
                }
                let mut rec = self.store.run(&c, &run).ok().flatten().unwrap_or_else(|| RunRecord::new(&run));
                if rec.finished {
                    // Finished before (a restart sees its marker again):
                    // analysed then, not again.
                    continue;
                }
                rec.finished = true;
                rec.finished_seq = self.store.next_id().ok();
                rec.failed = failed.clone();
                let _ = self.store.put_run(&c, &rec);
                components.push((c, steps));
            }
            let _ = self.store.flush();
            if !components.is_empty() {
                self.report(Report::RunComplete { run, components });
            }
        }
    }
}

impl Encoder<'_> {
    /// Makes the component's variant with connectivity `fingerprint` live:
    /// from the store if it was measured before (no rebuild), else built
    /// from its run's rest shape, stored and flushed. Accepted or refused
    /// by the configured tolerance either way. An error is a plain failure
    /// of this step (no variant: an unreadable rest shape, a damaged file).
    fn variant(
        &mut self,
        ev: &StepEvent,
        mesh: &TriMesh,
        fingerprint: Fingerprint,
        origin: &Origin,
    ) -> Result<(), StepError> {
        let live = &self.live[&ev.component];
        if live.variants.contains_key(&fingerprint) {
            return Ok(());
        }
        let t = Instant::now();
        let key = fingerprint.to_string();
        let stored = self.store.variant(&ev.component, &key)?;
        let (rec, built) = match stored {
            Some(rec) => (rec, false),
            None => {
                let (rest, source) = match origin_rest(origin)? {
                    Some(rest) => rest,
                    None => self.rest_shape(ev, mesh, fingerprint, live)?,
                };
                let v = variant::project(&live.enc.component().rest, &rest).map_err(StepError::Unmappable)?;
                let rec = VariantRecord {
                    component: ev.component.clone(),
                    fingerprint: key.clone(),
                    run: ev.run.clone(),
                    source,
                    map: v.map.to_bytes(),
                    agreement: v.agreement,
                    created: crate::store::now_secs(),
                };
                self.store.put_variant(&rec)?;
                self.store.flush()?;
                (rec, true)
            }
        };
        let tolerance = self.opts.variant_tolerance;
        let state = match rec.agreement.judge(tolerance) {
            Ok(()) => {
                let map = TransferMap::from_bytes(&rec.map)
                    .ok()
                    .filter(|m| m.input_fingerprint() == fingerprint && m.len() == live.enc.component().num_vertices())
                    .ok_or_else(|| StepError::DamagedVariant {
                        component: ev.component.clone(),
                        fingerprint: key.clone(),
                    })?;
                VariantMap::Mapped(map)
            }
            Err(why) => VariantMap::Refused(why.to_string()),
        };
        let (distance, _) = rec.agreement.farthest();
        self.report(Report::Variant {
            component: ev.component.clone(),
            run: ev.run.clone(),
            fingerprint: key,
            source: rec.source,
            distance,
            tolerance: tolerance * rec.agreement.diagonal,
            accepted: matches!(state, VariantMap::Mapped(_)),
            built,
            seconds: t.elapsed().as_secs_f64(),
        });
        self.live.get_mut(&ev.component).expect("prepared").variants.insert(fingerprint, state);
        Ok(())
    }

    /// The rest shape of `ev`'s run for a variant: the run's earliest step
    /// on disk (this step's mesh if it is that step, or if none earlier is
    /// there), which must have this step's connectivity: a step that
    /// differs from its own run's first step is damaged, not a variant.
    fn rest_shape(
        &self,
        ev: &StepEvent,
        mesh: &TriMesh,
        fingerprint: Fingerprint,
        live: &Live<'_>,
    ) -> Result<(TriMesh, PathBuf), StepError> {
        let counts = |f: Fingerprint| format!("{} vertices, {} faces", f.vertices, f.faces);
        let Some((path, _)) = ev.path.parent().and_then(earliest_step).filter(|&(_, step)| step < ev.step) else {
            return Ok((mesh.clone(), ev.path.clone()));
        };
        let rest = match io::read_mesh_limited(&path, self.opts.max_file_bytes) {
            Ok(rest) => rest,
            Err(source) => return Err(StepError::RestUnreadable { path, source }),
        };
        let first = Fingerprint::of(&rest);
        if first != fingerprint {
            return Err(StepError::Damaged {
                got: counts(fingerprint),
                reference: counts(live.fingerprint),
                path,
                first: counts(first),
            });
        }
        Ok((rest, path))
    }
}

impl Encoder<'_> {
    /// The operator's new template for a component: its pending steps are
    /// stored first, then the new reference is read and remeshed on a
    /// thread of its own ([`retemplate::prepare`]) while ingest goes on,
    /// every component's included (steps of this one are stored under the
    /// old template meanwhile and encoded again with the rest). When it is
    /// done, [`Encoder::templated`] applies it here, where the component's
    /// codec lives. The component stays marked running (the API refuses a
    /// second request) until `request` is dropped, once answered.
    fn retemplate(&mut self, request: RemeshRequest) {
        let component = request.component.clone();
        let refuse = |request: RemeshRequest, e: OperatorError| {
            // Nobody waiting any more (the API answered 202) is fine.
            let _ = request.reply.send(Err(e));
        };
        if self.parked.contains_key(&component) {
            let why =
                format!("component {component:?} is being remeshed from its first step; try again when it is ready");
            return refuse(request, OperatorError::Busy(why));
        }
        if self.templating.contains(&component) {
            let why = format!("component {component:?} is being given a new template already");
            return refuse(request, OperatorError::Busy(why));
        }
        self.flush(&component);
        let opts = self.retemplate_options();
        let located = match retemplate::locate(self.store, &opts, &component, &request.run, request.step) {
            Ok(l) => l,
            Err(e) => return refuse(request, self.template_failed(e)),
        };
        let (level, tx, started) = (self.model.config().level, self.templated_tx.clone(), Instant::now());
        let thread = std::thread::Builder::new().name(format!("cosma-retemplate-{component}")).spawn(move || {
            let result = retemplate::prepare(&opts, level, &request.component, &request.run, request.step, located);
            // The encoder is gone only after the last of these ends.
            let _ = tx.send(Templated { request, result, started });
        });
        match thread {
            Ok(_) => {
                self.templating.insert(component);
            }
            Err(e) => {
                let message = format!("new template: cannot start a thread for it: {e}");
                self.report(Report::Problem { path: PathBuf::new(), message: message.clone() });
                tracing::error!("{message}");
            }
        }
    }

    fn retemplate_options(&self) -> RetemplateOptions {
        RetemplateOptions {
            remesh: self.opts.remesh.clone(),
            variant_tolerance: self.opts.variant_tolerance,
            parts: self.opts.parts.clone(),
            roots: self.opts.roots.clone(),
            analysis: self.opts.analysis.clone(),
            max_file_bytes: self.opts.max_file_bytes,
        }
    }

    /// A new template remeshed ([`Encoder::retemplate`]): its component's
    /// pending steps are stored, then it is applied (every stored step
    /// encoded again under it); the component leaves `live` (its next step
    /// loads the new one from the store) and the steps it refused get
    /// another chance.
    fn templated(&mut self, done: Templated) {
        let Templated { request, result, started } = done;
        self.templating.remove(&request.component);
        let answer = result.and_then(|prepared| {
            self.flush(prepared.component());
            retemplate::apply(self.store, self.model, &self.retemplate_options(), prepared)
        });
        let answer = match answer {
            Ok(mut done) => {
                self.live.remove(&request.component);
                done.retried = self.retry(&request.component);
                done.seconds = started.elapsed().as_secs_f64();
                self.report(Report::Retemplated(done.clone()));
                Ok(done)
            }
            Err(e) => Err(self.template_failed(e)),
        };
        let _ = request.reply.send(answer);
    }

    /// Reports a replacement that failed, as the operator's error.
    fn template_failed(&self, e: RetemplateError) -> OperatorError {
        let message = e.to_string();
        self.report(Report::Problem { path: PathBuf::new(), message: format!("new template: {message}") });
        match e {
            RetemplateError::UnknownComponent { .. } => OperatorError::UnknownComponent(message),
            e if e.is_bad_request() => OperatorError::BadRequest(message),
            _ => OperatorError::Failed(message),
        }
    }

    fn remember_refused(&mut self, ev: &StepEvent) {
        if self.refused_len >= MAX_REFUSED {
            let Some(oldest) = self.refused.values_mut().find(|v| !v.is_empty()) else { return };
            oldest.remove(0);
            self.refused_len -= 1;
        }
        self.refused.entry(ev.component.clone()).or_default().push(ev.clone());
        self.refused_len += 1;
    }

    /// Reads the steps `component` refused again and takes them as new
    /// (each counts once more for its run, so the one count is taken back
    /// first); a run that was finished is finished again once they are
    /// through. Returns how many were tried.
    fn retry(&mut self, component: &str) -> usize {
        let steps = self.refused.remove(component).unwrap_or_default();
        self.refused_len -= steps.len();
        let parts = self.opts.parts.clone();
        let mut reader = StepReader::new(&parts, self.opts.max_file_bytes);
        let mut runs = std::collections::BTreeSet::new();
        for ev in &steps {
            if let Some(n) = self.done.get_mut(&ev.run) {
                *n = n.saturating_sub(1);
            }
            runs.insert(ev.run.clone());
        }
        let tried = steps.len();
        for ev in steps {
            if self.store.has_step(&ev.component, &ev.run, ev.step).unwrap_or(false) {
                *self.done.entry(ev.run.clone()).or_default() += 1;
                continue;
            }
            match reader.read(&ev.path, &ev.component, ev.step) {
                // The rest shape of a variant is then looked for beside a
                // mesh file, or taken from this step.
                Ok(read) => {
                    let facts = StateFacts { time: read.time, deleted_area: read.deleted_area };
                    self.accept(ev, read.mesh, Instant::now(), Origin::File, facts);
                }
                Err(e) => self.fail_unread(ev, e),
            }
        }
        self.flush(component);
        for run in runs {
            if self.waiting.contains_key(&run) {
                continue;
            }
            if let Some(failed) = self.finished.get(&run).cloned() {
                if let Some(message) = failed {
                    self.failed_runs.insert(run.clone(), message);
                }
                self.waiting.insert(run, 0);
            }
        }
        self.check_finished();
        tried
    }
}

/// A parser's work on a whole-model state file: every component not stored
/// yet, as its own step (after an Expand saying how many). False once the
/// encoder is gone.
fn model_steps(ev: &StepEvent, split: &Arc<ModelSplit>, t: Instant, store: &Store, tx: &Sender<Parsed>) -> bool {
    let states = match model_files::read_state(&ev.path, split) {
        Ok(states) => states,
        Err(e) => return tx.send(Parsed::Failed(ev.clone(), e.into())).is_ok(),
    };
    let todo: Vec<(usize, crate::source::ComponentState)> = states
        .into_iter()
        .enumerate()
        .filter(|(i, _)| {
            let name = &split.components.components[*i].name;
            !store.has_step(name, &ev.run, ev.step).unwrap_or(false)
        })
        .collect();
    if tx.send(Parsed::Expand { run: ev.run.clone(), steps: todo.len() }).is_err() {
        return false;
    }
    for (component, state) in todo {
        let ev = StepEvent { component: split.components.components[component].name.clone(), ..ev.clone() };
        let facts =
            StateFacts { time: Some(state.time).filter(|t| t.is_finite()), deleted_area: Some(state.deleted_area) };
        let origin = Origin::Model { split: split.clone(), component };
        if tx.send(Parsed::Mesh(ev, state.mesh, t, origin, facts)).is_err() {
            return false;
        }
    }
    true
}

/// The reference a new component is remeshed from, and where it is: a
/// d3plot component's rest state; for mesh files, the run's earliest step
/// on disk, not the step that reached the encoder first (parsers reorder
/// files, and after a restart the first file through can be a deformed
/// step: a template of a crushed rail measures every run against the wrong
/// shape).
fn reference(mesh: &TriMesh, path: &std::path::Path, origin: &Origin) -> Result<(TriMesh, PathBuf), StepError> {
    if !matches!(origin, Origin::File) {
        return Ok(origin_rest(origin)?.unwrap_or_else(|| (mesh.clone(), path.to_path_buf())));
    }
    let earliest = path
        .parent()
        .and_then(earliest_step)
        .filter(|(p, _)| p != path)
        .and_then(|(p, _)| io::read_mesh(&p).ok().map(|m| (m, p)))
        .filter(|(m, _)| Fingerprint::of(m) == Fingerprint::of(mesh));
    Ok(earliest.unwrap_or_else(|| (mesh.clone(), path.to_path_buf())))
}

/// The rest shape of a d3plot component and the state it is taken from
/// (see [`crate::source::d3plot`]); None for mesh files, or before a state
/// without deleted shells is complete.
fn origin_rest(origin: &Origin) -> Result<Option<(TriMesh, PathBuf)>, StepError> {
    match origin {
        Origin::File => Ok(None),
        Origin::Family { run, component } => {
            let f = run.read().map_err(poisoned)?;
            let Some(state) = f.rest_state(*component)? else { return Ok(None) };
            let rest = f.read(state, *component)?;
            let source = f.path().with_file_name(format!("{}#state-{state}", crate::source::FAMILY_BASE));
            Ok(Some((rest.mesh, source)))
        }
        // A whole-model run's rest is its first state file.
        Origin::Model { split, component } => {
            let mut states = model_files::read_state(&split.first, split)?;
            if *component >= states.len() {
                return Ok(None);
            }
            Ok(Some((states.swap_remove(*component).mesh, split.first.clone())))
        }
    }
}

/// The lowest-numbered complete timestep file in a run's component
/// directory (temporary names are not steps), and its number.
fn earliest_step(dir: &std::path::Path) -> Option<(PathBuf, u64)> {
    let steps = crate::source::files::step_files(dir, |p| crate::mesh::MeshFormat::from_path(p).is_some()).ok()?;
    steps.into_iter().min().map(|(s, p)| (p, s))
}

/// A variant step's mapping error, in the words the daemon has always
/// used for it (a refused step of the reference's own connectivity is a
/// [`StepError::Misfit`] instead).
fn variant_error(e: ComponentError) -> StepError {
    match e {
        ComponentError::NonFinite { vertex } => StepError::NonFinite(vertex),
        ComponentError::Transfer(e) => StepError::Transfer(e),
        e => StepError::Misfit(e),
    }
}
