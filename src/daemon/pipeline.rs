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
//! Shutdown: when the watcher is stopped its sender is dropped; the
//! dispatcher sees the channel disconnect and drops the parse queue, the
//! parsers finish the files they hold and exit, and the encoder drains what
//! is left, encodes and stores the partial batches, flushes the store and
//! exits. Nothing in flight is lost: a file is either stored (and flushed)
//! or it was never reported as ingested, and the next start finds it again
//! (the watcher skips steps the store already holds, so none is doubled).

use super::metrics::QueueDepths;
use super::watch::{StepEvent, WatchEvent};
use crate::component::Component;
use crate::mesh::{io, TriMesh};
use crate::model::codec::MeshCodec;
use crate::model::train::load_model;
use crate::semireg::{ingest, RemeshOptions, TransferMap};
use crate::semireg::{variant, Fingerprint};
use crate::store::VariantRecord;
use crate::store::{ComponentRecord, RunRecord, StepRecord, Store};
use crossbeam::channel::{bounded, Receiver, RecvTimeoutError, Sender};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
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
    /// Parse worker threads.
    pub workers: usize,
    /// Capacity of each channel between stages.
    pub queue_depth: usize,
    /// Where the stages record their queues' depths (for `/metrics`).
    pub depths: Arc<QueueDepths>,
}

/// What the pipeline did, for logs, metrics and tests.
#[derive(Debug, Clone, PartialEq)]
pub enum Report {
    /// A component was prepared: remeshed now, or loaded from the store.
    ComponentReady {
        /// Component name.
        component: String,
        /// Patches of its semi-regular structure.
        patches: usize,
        /// True if it was remeshed now (first sight), false if loaded.
        remeshed: bool,
        /// Time it took.
        seconds: f64,
    },
    /// A mesh of a component with other connectivity than its reference
    /// was measured against the template (or its measurement loaded from
    /// the store): accepted, its steps are mapped onto the template;
    /// refused, it is a new variant and its steps fail.
    Variant {
        /// Component.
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
        /// Time it took.
        seconds: f64,
    },
    /// A timestep was encoded and stored.
    Ingested {
        /// Component.
        component: String,
        /// Run.
        run: String,
        /// Step number.
        step: u64,
        /// Seconds from the pipeline taking the file from the watcher to
        /// its latents being stored and flushed.
        latency: f64,
        /// Seconds of network time per timestep of its batch.
        encode: f64,
    },
    /// A timestep was already in the store (reported twice); nothing done.
    Duplicate {
        /// The file.
        path: PathBuf,
    },
    /// A timestep could not be ingested; the daemon goes on.
    Failed {
        /// The file.
        path: PathBuf,
        /// Why, for a human.
        error: String,
    },
    /// Every reported step of a finished run is through the pipeline.
    RunComplete {
        /// Run.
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
    /// Something the watcher noticed.
    Problem {
        /// The path concerned.
        path: PathBuf,
        /// What is odd.
        message: String,
    },
}

/// Why the pipeline could not start.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The model could not be loaded.
    #[error("model {}: {msg}", path.display())]
    Model {
        /// The model file.
        path: PathBuf,
        /// What went wrong.
        msg: String,
    },
}

enum Parsed {
    Mesh(StepEvent, TriMesh, Instant),
    Failed(StepEvent, String),
    Finished { run: String, expected: usize },
    Problem(PathBuf, String),
}

/// The running pipeline's threads.
pub struct Pipeline {
    threads: Vec<JoinHandle<()>>,
}

impl Pipeline {
    /// Loads the model and starts the stages. Returns once the model is
    /// loaded (a bad model file is an error here, not a dead thread).
    pub fn start(
        store: Arc<Store>,
        opts: PipelineOptions,
        events: Receiver<WatchEvent>,
        reports: Sender<Report>,
    ) -> Result<Pipeline, PipelineError> {
        let depth = opts.queue_depth.max(1);
        // Each file carries the moment the pipeline took it, for latency.
        let (parse_tx, parse_rx) = bounded::<(StepEvent, Instant)>(depth);
        let (parsed_tx, parsed_rx) = bounded::<Parsed>(depth);
        let mut threads = Vec::new();

        // Dispatcher: counts each run's steps, so the encoder knows when a
        // finished run is complete (parsers reorder files).
        let tx = parsed_tx.clone();
        let depths = opts.depths.clone();
        threads.push(std::thread::spawn(move || {
            let mut steps_of: HashMap<String, usize> = HashMap::new();
            while let Ok(ev) = events.recv() {
                depths.events.store(events.len(), Ordering::Relaxed);
                let ok = match ev {
                    WatchEvent::Step(s) => {
                        *steps_of.entry(s.run.clone()).or_default() += 1;
                        let ok = parse_tx.send((s, Instant::now())).is_ok();
                        depths.parse.store(parse_tx.len(), Ordering::Relaxed);
                        ok
                    }
                    WatchEvent::RunFinished { run, .. } => {
                        let expected = steps_of.get(&run).copied().unwrap_or(0);
                        tx.send(Parsed::Finished { run, expected }).is_ok()
                    }
                    WatchEvent::Problem { path, message } => tx.send(Parsed::Problem(path, message)).is_ok(),
                };
                if !ok {
                    break; // the encoder is gone: nothing left to feed
                }
            }
        }));
        for _ in 0..opts.workers.max(1) {
            let (rx, tx) = (parse_rx.clone(), parsed_tx.clone());
            threads.push(std::thread::spawn(move || {
                for (ev, t) in rx {
                    let msg = match io::read_mesh(&ev.path) {
                        Ok(mesh) => Parsed::Mesh(ev, mesh, t),
                        Err(e) => Parsed::Failed(ev, e.to_string()),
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
            Encoder::new(&model, &store, &opts, &reports).run(parsed_rx);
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

/// A component's state in the encoder: its structure, its codec and the
/// batch being filled.
struct Live<'m> {
    component: Component,
    codec: MeshCodec<'m>,
    pending: Vec<(StepEvent, Vec<f32>, Instant)>,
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
    /// (component, run) pairs known to have a run record, so the store is
    /// asked once per run, not once per step.
    known_runs: std::collections::HashSet<(String, String)>,
    scratch: Vec<[f64; 3]>,
}

impl<'a> Encoder<'a> {
    fn new(
        model: &'a crate::model::Cosma,
        store: &'a Store,
        opts: &'a PipelineOptions,
        reports: &'a Sender<Report>,
    ) -> Self {
        Encoder {
            model,
            store,
            opts,
            reports,
            live: HashMap::new(),
            done: HashMap::new(),
            waiting: HashMap::new(),
            known_runs: Default::default(),
            scratch: Vec::new(),
        }
    }

    fn report(&self, r: Report) {
        // Nobody listening (tests that do not care) is fine.
        let _ = self.reports.send(r);
    }

    fn run(mut self, rx: Receiver<Parsed>) {
        loop {
            let got = rx.recv_timeout(Duration::from_millis(50));
            let depths = &self.opts.depths;
            depths.encode.store(rx.len(), Ordering::Relaxed);
            depths.batch.store(self.live.values().map(|l| l.pending.len()).sum(), Ordering::Relaxed);
            match got {
                Ok(Parsed::Mesh(ev, mesh, t)) => {
                    self.accept(ev, mesh, t);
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
                Ok(Parsed::Failed(ev, error)) => self.fail(ev, error),
                Ok(Parsed::Finished { run, expected }) => {
                    self.waiting.insert(run, expected);
                    self.flush_all();
                    self.check_finished();
                }
                Ok(Parsed::Problem(path, message)) => self.report(Report::Problem { path, message }),
                // Idle: do not keep a half batch waiting for more files.
                Err(RecvTimeoutError::Timeout) => {
                    self.flush_all();
                    self.check_finished();
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        self.flush_all();
        self.check_finished();
        if let Err(e) = self.store.flush() {
            self.report(Report::Problem { path: PathBuf::new(), message: format!("final flush: {e}") });
        }
    }

    fn fail(&mut self, ev: StepEvent, error: String) {
        *self.done.entry(ev.run.clone()).or_default() += 1;
        self.report(Report::Failed { path: ev.path, error });
    }

    /// The component of `name`: live, else from the store, else remeshed
    /// from this mesh (the first timestep seen of it is the reference).
    fn prepare(&mut self, name: &str, mesh: &TriMesh, path: &std::path::Path) -> Result<(), String> {
        if self.live.contains_key(name) {
            return Ok(());
        }
        let t = Instant::now();
        let level = self.model.config().level;
        let (component, remeshed) = match self.store.component(name).map_err(|e| e.to_string())? {
            Some(rec) => (from_record(&rec)?, false),
            None => {
                // The reference is the run's earliest step on disk, not the
                // step that reached the encoder first: parsers reorder files,
                // and after a restart the first file through can be a
                // deformed step (a template of a crushed rail measures every
                // run against the wrong shape).
                let earliest = path
                    .parent()
                    .and_then(earliest_step)
                    .filter(|(p, _)| p != path)
                    .and_then(|(p, _)| io::read_mesh(&p).ok().map(|m| (m, p)))
                    .filter(|(m, _)| Fingerprint::of(m) == Fingerprint::of(mesh));
                let (reference, reference_path) = match &earliest {
                    Some((m, p)) => (m, p.as_path()),
                    None => (mesh, path),
                };
                let opts = RemeshOptions { level, ..self.opts.remesh.clone() };
                let (c, _) =
                    Component::remesh(reference, &opts).map_err(|e| format!("remeshing the reference: {e}"))?;
                let rec = ComponentRecord {
                    name: name.to_string(),
                    reference: reference_path.to_path_buf(),
                    level,
                    base_positions: c.base.positions.clone(),
                    base_faces: c.base.faces.clone(),
                    rest_positions: c.rest.positions.clone(),
                    rest_faces: c.rest.faces.clone(),
                    map: c.map.as_ref().map(TransferMap::to_bytes),
                    frame: c.frame,
                    created: crate::store::now_secs(),
                };
                self.store.put_component(&rec).map_err(|e| e.to_string())?;
                self.store.flush().map_err(|e| e.to_string())?;
                (c, true)
            }
        };
        let codec = MeshCodec::new(self.model, &component.semireg).map_err(|e| e.to_string())?;
        let patches = codec.num_patches();
        let fingerprint =
            component.map.as_ref().map_or_else(|| Fingerprint::of(&component.rest), TransferMap::input_fingerprint);
        let live = Live { component, codec, pending: Vec::new(), fingerprint, variants: HashMap::new() };
        self.live.insert(name.to_string(), live);
        self.report(Report::ComponentReady {
            component: name.to_string(),
            patches,
            remeshed,
            seconds: t.elapsed().as_secs_f64(),
        });
        Ok(())
    }

    fn accept(&mut self, ev: StepEvent, mesh: TriMesh, t: Instant) {
        if let Err(e) = self.prepare(&ev.component, &mesh, &ev.path) {
            return self.fail(ev, e);
        }
        // Other connectivity than the reference's: a variant (module docs).
        let fingerprint = Fingerprint::of(&mesh);
        if fingerprint != self.live[&ev.component].fingerprint {
            if let Err(e) = self.variant(&ev, &mesh, fingerprint) {
                return self.fail(ev, e);
            }
        }
        let live = self.live.get_mut(&ev.component).expect("prepared");
        let mut positions = Vec::new();
        let mapped = match live.variants.get(&fingerprint) {
            None => live
                .component
                .network_positions(&mesh, &mut self.scratch, &mut positions)
                .map_err(|e| format!("does not fit the component's reference mesh: {e}")),
            Some(VariantMap::Mapped(map)) => {
                variant_positions(&live.component, map, &mesh, &mut self.scratch, &mut positions)
            }
            Some(VariantMap::Refused(why)) => {
                Err(format!("run {} of component {} is a new variant: {why}", ev.run, ev.component))
            }
        };
        match mapped {
            Ok(()) => live.pending.push((ev.clone(), positions, t)),
            Err(e) => return self.fail(ev, e),
        }
        if live.pending.len() >= self.opts.batch.max(1) {
            let name = ev.component.clone();
            self.flush(&name);
        }
    }

    fn flush_all(&mut self) {
        let names: Vec<String> =
            self.live.iter().filter(|(_, l)| !l.pending.is_empty()).map(|(n, _)| n.clone()).collect();
        for n in names {
            self.flush(&n);
        }
    }

    /// Encodes and stores one component's pending batch, then flushes the
    /// store: only a flushed step counts as ingested across a crash.
    fn flush(&mut self, name: &str) {
        let Some(live) = self.live.get_mut(name) else { return };
        let batch = std::mem::take(&mut live.pending);
        if batch.is_empty() {
            return;
        }
        let views: Vec<&[f32]> = batch.iter().map(|(_, p, _)| p.as_slice()).collect();
        let t_encode = Instant::now();
        let encoded = live.codec.encode_batch(&views);
        let encode = t_encode.elapsed().as_secs_f64() / batch.len() as f64;
        let mut reports = Vec::with_capacity(batch.len());
        let flush_start = Instant::now();
        match encoded {
            Ok(encs) => {
                for ((ev, _, t), enc) in batch.into_iter().zip(encs) {
                    let rec = StepRecord {
                        latents: enc.latents,
                        size: ev.size,
                        mtime_ns: ev.mtime.duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64),
                        source: ev.path.clone(),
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
                        let run = RunRecord {
                            name: ev.run.clone(),
                            finished: false,
                            branch: None,
                            distance: None,
                            finished_seq: None,
                        };
                        let _ = self.store.put_run(&ev.component, &run);
                    }
                    *self.done.entry(ev.run.clone()).or_default() += 1;
                    reports.push(r);
                }
            }
            Err(e) => {
                for (ev, _, _) in batch {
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
            .filter(|(run, &expected)| self.done.get(*run).copied().unwrap_or(0) >= expected)
            .map(|(run, _)| run.clone())
            .collect();
        // Runs complete together: finish them in name order, not the
        // HashMap's, so the same files give the same finish order (and the
        // same alerts) every time.
        ready.sort();
        for run in ready {
            self.waiting.remove(&run);
            let mut components = Vec::new();
            let names: Vec<String> = self.store.component_names().unwrap_or_default();
            for c in names {
                let steps = self.store.count_steps(&c, &run).unwrap_or(0);
                if steps == 0 {
                    continue;
                }
                let mut rec = self.store.run(&c, &run).ok().flatten().unwrap_or(RunRecord {
                    name: run.clone(),
                    finished: false,
                    branch: None,
                    distance: None,
                    finished_seq: None,
                });
                if rec.finished {
                    // Finished before (a restart sees its marker again):
                    // analysed then, not again.
                    continue;
                }
                rec.finished = true;
                rec.finished_seq = self.store.next_id().ok();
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

/// Rebuilds a component from its stored record.
pub fn from_record(rec: &ComponentRecord) -> Result<Component, String> {
    let (rest, base) = (rec.rest(), rec.base());
    let semireg = ingest(&rest, &base, Some(rec.level)).map_err(|e| format!("stored component {}: {e}", rec.name))?;
    let map = rec
        .map
        .as_deref()
        .map(TransferMap::from_bytes)
        .transpose()
        .map_err(|e| format!("stored transfer map of {}: {e}", rec.name))?;
    Ok(Component { semireg, rest, base, map, frame: rec.frame })
}

impl Encoder<'_> {
    /// Makes the component's variant with connectivity `fingerprint` live:
    /// from the store if it was measured before (no rebuild), else built
    /// from its run's rest shape, stored and flushed. Accepted or refused
    /// by the configured tolerance either way. An error is a plain failure
    /// of this step (no variant: an unreadable rest shape, a damaged file).
    fn variant(&mut self, ev: &StepEvent, mesh: &TriMesh, fingerprint: Fingerprint) -> Result<(), String> {
        let live = &self.live[&ev.component];
        if live.variants.contains_key(&fingerprint) {
            return Ok(());
        }
        let t = Instant::now();
        let key = fingerprint.to_string();
        let stored = self.store.variant(&ev.component, &key).map_err(|e| e.to_string())?;
        let (rec, built) = match stored {
            Some(rec) => (rec, false),
            None => {
                let (rest, source) = self.rest_shape(ev, mesh, fingerprint, live)?;
                let v = variant::project(&live.component.rest, &rest).map_err(|e| {
                    format!("has other connectivity than the component's reference mesh and cannot be mapped onto its template: {e}")
                })?;
                let rec = VariantRecord {
                    component: ev.component.clone(),
                    fingerprint: key.clone(),
                    run: ev.run.clone(),
                    source,
                    map: v.map.to_bytes(),
                    agreement: v.agreement,
                    created: crate::store::now_secs(),
                };
                self.store.put_variant(&rec).map_err(|e| e.to_string())?;
                self.store.flush().map_err(|e| e.to_string())?;
                (rec, true)
            }
        };
        let tolerance = self.opts.variant_tolerance;
        let state = match rec.agreement.judge(tolerance) {
            Ok(()) => {
                let map = TransferMap::from_bytes(&rec.map)
                    .ok()
                    .filter(|m| m.input_fingerprint() == fingerprint && m.len() == live.component.num_vertices())
                    .ok_or_else(|| format!("stored variant map {}/{key} is damaged", ev.component))?;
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
    ) -> Result<(TriMesh, PathBuf), String> {
        let counts = |f: Fingerprint| format!("{} vertices, {} faces", f.vertices, f.faces);
        let Some((path, _)) = ev.path.parent().and_then(earliest_step).filter(|&(_, step)| step < ev.step) else {
            return Ok((mesh.clone(), ev.path.clone()));
        };
        let rest = io::read_mesh(&path).map_err(|e| {
            format!(
                "has other connectivity than the component's reference mesh, and its run's first step {} (the rest shape a variant is measured on) cannot be read: {e}",
                path.display()
            )
        })?;
        let first = Fingerprint::of(&rest);
        if first != fingerprint {
            return Err(format!(
                "does not fit the component's reference mesh ({}; the reference has {}) nor its run's first step {} ({}): a damaged file, not a variant",
                counts(fingerprint),
                counts(live.fingerprint),
                path.display(),
                counts(first)
            ));
        }
        Ok((rest, path))
    }
}

/// The lowest-numbered complete timestep file in a run's component
/// directory (temporary names are not steps), and its number.
fn earliest_step(dir: &std::path::Path) -> Option<(PathBuf, u64)> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && !crate::campaign::is_temporary(p) && crate::mesh::MeshFormat::from_path(p).is_some())
        .filter_map(|p| crate::campaign::step_number(&p).map(|s| (p, s)))
        .min_by(|a, b| (a.1, &a.0).cmp(&(b.1, &b.0)))
}

/// A variant's timestep as the network reads it: its map onto the
/// template, then the component's frame (what
/// [`Component::network_positions`] does with the reference's map).
fn variant_positions(
    c: &Component,
    map: &TransferMap,
    mesh: &TriMesh,
    scratch: &mut Vec<[f64; 3]>,
    out: &mut Vec<f32>,
) -> Result<(), String> {
    if let Some(v) = mesh.positions.iter().position(|p| p.iter().any(|x| !x.is_finite())) {
        return Err(format!("vertex {v} has a non-finite coordinate"));
    }
    map.apply_positions(&mesh.positions, scratch).map_err(|e| e.to_string())?;
    out.clear();
    out.extend(scratch.iter().flat_map(|&p| c.frame.apply(p)).map(|v| v as f32));
    Ok(())
}
