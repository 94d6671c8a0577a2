//! The ingest worker role: takes states from the work queue, encodes them
//! and writes their latents to the latents bucket, a value that a `cosma
//! worker` command (or a test) runs.
//!
//! One state at a time, [`Worker::step`]: take a [`Delivery`], read its
//! mesh file (OBJ, PLY or VTK, under `max_file_bytes`), make sure the
//! component's template is known here, encode the step with the shipped
//! model and write the same [`StepRecord`] the single-node pipeline stores
//! (in the store's own bytes, [`crate::store::step_bytes`]) with
//! [`Bus::put_latents`]; only then is the delivery acked. A redelivered
//! state (its worker died after writing, before acking) finds the same
//! bytes there, which counts as done.
//!
//! Templates: the first worker to need a component's template claims it,
//! remeshes the state it holds and writes the [`ComponentRecord`] (the
//! store's bytes, [`crate::store::component_bytes`]); the others wait for
//! it. Every worker, the claimant included, encodes through the component
//! rebuilt from the record as stored ([`ComponentRecord::to_component`]),
//! so that all of them give the latents a single node would give from that
//! template. A claim whose holder does not write the template within
//! `template_wait` is taken over (one waiter wins); a claimant that cannot
//! remesh its state (the state is terminated) takes its own claim over with
//! the component's next state. Components are cached
//! per worker for its lifetime: a campaign has few.
//!
//! Faults: a state that cannot be processed (file missing, unreadable,
//! malformed, rewritten since it was published, not fitting its template,
//! latents already stored with other bytes) is logged with its path and
//! the error and terminated, so it is not delivered again; a fault of the
//! bus (a timeout, a lost claim, a template not there yet) naks it, and it
//! is tried again. States in d3plot families ([`Location::D3plotState`])
//! and byte ranges that are not a whole file are not supported yet: they
//! are terminated as such.
//!
//! CPU work (reading, remeshing, encoding) runs on one thread of the
//! worker's own, which owns the model; the async side sends it one job at a
//! time and keeps the state's `ack_wait` from running out meanwhile with
//! progress acknowledgements.

use super::bus::{Bus, Claim, Delivery, Stored, WorkQueue};
use super::error::BusError;
use super::lease::{check_holder, HolderError};
use super::state::Location;
use crate::component::{Component, ComponentEncoder, ComponentError, Preparation};
use crate::mesh::io::{read_mesh_limited, IoError};
use crate::mesh::TriMesh;
use crate::model::codec::CodecError;
use crate::model::Cosma;
use crate::semireg::RemeshOptions;
use crate::store::{
    component_bytes, component_from_bytes, step_bytes, ComponentRecord, RecordError, StepRecord, StoreError,
};
use bytes::Bytes;
use std::collections::{HashMap, HashSet};
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};

/// How long a nak'ed state waits before it is delivered again: a template
/// another worker is still building, a server that is restarting.
const RETRY_DELAY: Duration = Duration::from_secs(1);

/// How long [`Worker::run`] pauses after a failure to take a state, so a
/// lost server is not asked in a tight loop.
const TAKE_BACKOFF: Duration = Duration::from_secs(1);

/// How a worker works.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// This worker's id, the holder of the template claims it makes (1 to
    /// 128 of `a-z A-Z 0-9 . _ - :`); unique in the cluster.
    pub id: String,
    /// How templates are remeshed (its `level` is replaced by the model's).
    pub remesh: RemeshOptions,
    /// The largest mesh file read, in bytes.
    pub max_file_bytes: u64,
    /// How long to wait for a template another worker claimed before
    /// taking its claim over (`cluster.template_wait_ms`).
    pub template_wait: Duration,
    /// How long one take waits for a state before [`Worker::step`] says
    /// [`Outcome::Idle`].
    pub poll: Duration,
    /// How often a state being worked on is reported as in progress, which
    /// restarts its `ack_wait`: less than `cluster.ack_wait_ms`.
    pub progress_every: Duration,
}

/// How long one take waits for a state, by default.
const POLL: Duration = Duration::from_secs(5);

impl WorkerOptions {
    /// The options of worker `id` from the validated configuration: the
    /// template wait from `[cluster]`, progress reported every third of its
    /// `ack_wait`, templates remeshed as `[remesh]` says and files read up
    /// to `max_file_bytes` (`watch.max_file_mb`), as on one node.
    pub fn new(id: &str, cluster: &crate::config::Cluster, remesh: RemeshOptions, max_file_bytes: u64) -> Self {
        WorkerOptions {
            id: id.to_string(),
            remesh,
            max_file_bytes,
            template_wait: cluster.template_wait,
            poll: POLL,
            progress_every: (cluster.ack_wait / 3).max(Duration::from_millis(10)),
        }
    }
}

/// Why a state was not stored, or the worker cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The bus failed (see [`BusError`]).
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The worker id cannot be a claim's holder.
    #[error("worker id: {0}")]
    Id(#[from] HolderError),
    /// The state's file cannot be read or parsed (the error names it).
    #[error("{source}")]
    Read {
        /// The state's file.
        path: PathBuf,
        /// What reading it said.
        source: IoError,
    },
    /// The file's size is not the one the state was published with: it was
    /// rewritten since (the new version is published on its own).
    #[error("{}: {found} bytes, the state was published for {expected}: rewritten since", path.display())]
    Rewritten {
        /// The state's file.
        path: PathBuf,
        /// Size in the state message.
        expected: u64,
        /// Size found now.
        found: u64,
    },
    /// A location the worker does not read yet.
    #[error("{}: {what} not supported by the cluster worker yet", path.display())]
    Unsupported {
        /// The state's file.
        path: PathBuf,
        /// What kind of location.
        what: &'static str,
    },
    /// The state's mesh cannot be remeshed into the component's template.
    #[error("remeshing component {component} from {}: {source}", path.display())]
    Remesh {
        /// The component.
        component: String,
        /// The state's file.
        path: PathBuf,
        /// Why (boxed: a remeshing error is large, and errors pass by value).
        source: Box<ComponentError>,
    },
    /// The template in the bucket cannot be read back as a component.
    #[error("template of component {component}: {source}")]
    TemplateRecord {
        /// The component.
        component: String,
        /// Why the record does not decode.
        source: StoreError,
    },
    /// The template decodes, but is no component.
    #[error(transparent)]
    TemplateComponent(#[from] RecordError),
    /// The template was made for another refinement level than the model's.
    #[error("template of component {component} has level {found}, the model encodes level {expected}")]
    TemplateLevel {
        /// The component.
        component: String,
        /// The template's level.
        found: u32,
        /// The model's.
        expected: u32,
    },
    /// The model's codec cannot be built for the template.
    #[error("codec of component {component}: {source}")]
    Codec {
        /// The component.
        component: String,
        /// Why (boxed, as for [`WorkerError::Remesh`]).
        source: Box<CodecError>,
    },
    /// The step does not fit its component's template.
    #[error("{}: step {step} of run {run} does not fit component {component}: {source}", path.display())]
    Misfit {
        /// The component.
        component: String,
        /// The run.
        run: String,
        /// The step.
        step: u32,
        /// The state's file.
        path: PathBuf,
        /// Why (boxed, as for [`WorkerError::Remesh`]).
        source: Box<ComponentError>,
    },
    /// The network failed on the step.
    #[error("{}: encoding step {step} of run {run} of component {component}: {source}", path.display())]
    Encode {
        /// The component.
        component: String,
        /// The run.
        run: String,
        /// The step.
        step: u32,
        /// The state's file.
        path: PathBuf,
        /// Why (boxed, as for [`WorkerError::Remesh`]).
        source: Box<CodecError>,
    },
    /// Other latents are stored for the state already (another model, or
    /// a file changed without changing its size).
    #[error("component {component}, run {run}, step {step}: other latents are stored already")]
    LatentsDiffer {
        /// The component.
        component: String,
        /// The run.
        run: String,
        /// The step.
        step: u32,
    },
    /// Reading, remeshing or encoding panicked on this state.
    #[error("{}: {what} panicked", path.display())]
    Panicked {
        /// The state's file.
        path: PathBuf,
        /// `reading`, `remeshing` or `encoding`.
        what: &'static str,
    },
    /// The worker's CPU thread is gone: the worker cannot go on.
    #[error("the worker's CPU thread is gone")]
    CpuGone,
}

impl WorkerError {
    /// Whether the state may succeed when tried again (a fault of the bus
    /// or of timing, not of the state).
    pub fn is_transient(&self) -> bool {
        match self {
            WorkerError::Bus(e) => {
                !matches!(e, BusError::LatentsDiffer { .. } | BusError::Key(_) | BusError::Value { .. })
            }
            WorkerError::CpuGone => true,
            _ => false,
        }
    }
}

/// What [`Worker::step`] did.
#[derive(Debug)]
pub enum Outcome {
    /// No state came within the poll time.
    Idle,
    /// The state's latents are in the bucket and it was acked.
    Stored {
        /// The message's stream sequence.
        sequence: u64,
        /// Where they are: component, run, step.
        component: String,
        /// The run.
        run: String,
        /// The step.
        step: u32,
        /// They were there already (a redelivery), with the same bytes.
        again: bool,
    },
    /// The state cannot be processed: it was terminated.
    Terminated {
        /// The message's stream sequence.
        sequence: u64,
        /// Why.
        error: WorkerError,
    },
    /// The state was nak'ed, to be tried again.
    Retried {
        /// The message's stream sequence.
        sequence: u64,
        /// Why.
        error: WorkerError,
    },
    /// A message that is no state message was terminated by the queue.
    Refused(BusError),
}

/// The ingest worker: a work-queue consumer with the model and the
/// templates it has used.
pub struct Worker {
    bus: Arc<Bus>,
    queue: WorkQueue,
    cpu: mpsc::Sender<Job>,
    level: u32,
    /// Components installed on the CPU thread.
    ready: HashSet<String>,
    /// Claims this worker won and could not remesh from their state, by
    /// component, at the claim's revision: the next state of the component
    /// takes the claim over at once instead of waiting `template_wait` for
    /// this worker itself.
    failed_claims: HashMap<String, u64>,
    remeshed: usize,
    options: WorkerOptions,
}

impl Worker {
    /// A worker on `bus`'s work queue, encoding with `model`; its CPU
    /// thread starts here and ends when the worker is dropped.
    pub async fn new(bus: Arc<Bus>, model: Cosma, options: WorkerOptions) -> Result<Self, WorkerError> {
        check_holder(&options.id)?;
        let queue = bus.work_queue().await?;
        let level = model.config().level;
        let (cpu, jobs) = mpsc::channel(1);
        std::thread::Builder::new()
            .name(format!("cosma-worker-{}", options.id))
            .spawn(move || cpu_thread(model, jobs))
            .map_err(|_| WorkerError::CpuGone)?;
        Ok(Worker {
            bus,
            queue,
            cpu,
            level,
            ready: HashSet::new(),
            failed_claims: HashMap::new(),
            remeshed: 0,
            options,
        })
    }

    /// How many templates this worker remeshed and wrote (claims it won).
    pub fn remeshed(&self) -> usize {
        self.remeshed
    }

    /// The next state, waiting up to the poll time; `None` when none came.
    /// A message that is no state message is terminated by the queue and
    /// returned as [`BusError::Terminated`].
    pub async fn take(&self) -> Result<Option<Delivery>, BusError> {
        self.queue.next(self.options.poll).await
    }

    /// Takes one state and handles it ([`Worker::handle`]). An error is a
    /// failure to take one, or to acknowledge one.
    pub async fn step(&mut self) -> Result<Outcome, WorkerError> {
        match self.take().await {
            Ok(None) => Ok(Outcome::Idle),
            Ok(Some(d)) => self.handle(d).await,
            Err(e) if e.is_message_fault() => Ok(Outcome::Refused(e)),
            Err(e) => Err(e.into()),
        }
    }

    /// Processes `delivery` and acks it (stored), terminates it (it cannot
    /// be processed) or naks it (to be tried again). An error is a failure
    /// of that acknowledgement: the state is delivered again after
    /// `ack_wait`.
    pub async fn handle(&mut self, delivery: Delivery) -> Result<Outcome, WorkerError> {
        let sequence = delivery.sequence();
        match self.process(&delivery).await {
            Ok(stored) => {
                delivery.ack().await?;
                Ok(delivery_state(sequence, stored))
            }
            Err(error) if error.is_transient() => {
                delivery.nak(Some(RETRY_DELAY)).await?;
                Ok(Outcome::Retried { sequence, error })
            }
            Err(error) => {
                delivery.term().await?;
                Ok(Outcome::Terminated { sequence, error })
            }
        }
    }

    /// Handles states until `shutdown` resolves, logging each outcome. A
    /// shutdown while a state is being taken drops it unacked (it is
    /// delivered again after `ack_wait`); a state being processed is
    /// finished first.
    pub async fn run(mut self, shutdown: impl Future<Output = ()>) {
        tokio::pin!(shutdown);
        loop {
            let taken = tokio::select! {
                biased;
                () = &mut shutdown => return,
                t = self.take() => t,
            };
            let outcome = match taken {
                Ok(None) => continue,
                Ok(Some(d)) => self.handle(d).await,
                Err(e) if e.is_message_fault() => Ok(Outcome::Refused(e)),
                Err(e) => Err(e.into()),
            };
            match outcome {
                Ok(o) => log(&self.options.id, &o),
                Err(WorkerError::CpuGone) => {
                    tracing::error!(worker = %self.options.id, "the worker's CPU thread is gone; stopping");
                    return;
                }
                Err(e) => {
                    tracing::warn!(worker = %self.options.id, error = %e, "cluster worker");
                    tokio::select! {
                        () = &mut shutdown => return,
                        () = tokio::time::sleep(TAKE_BACKOFF) => {}
                    }
                }
            }
        }
    }

    /// Everything but the acknowledgement: the latents are in the bucket
    /// when it returns `Ok` (`true`: they were there already).
    async fn process(&mut self, delivery: &Delivery) -> Result<(String, String, u32, bool), WorkerError> {
        let state = delivery.state().clone();
        let path = PathBuf::from(&state.path);
        match state.location {
            Location::Bytes { offset: 0, len } if len == state.size => {}
            Location::Bytes { .. } => {
                return Err(WorkerError::Unsupported { path, what: "a byte range within a file" })
            }
            Location::D3plotState { .. } => return Err(WorkerError::Unsupported { path, what: "a d3plot state" }),
        }
        let every = self.options.progress_every;
        let (reply, read) = oneshot::channel();
        let job = Job::Read { path: path.clone(), size: state.size, limit: self.options.max_file_bytes, reply };
        let (mesh, mtime_ns) = with_progress(delivery, every, self.ask(job, read)).await?;
        let mesh = Arc::new(mesh);
        self.ensure_component(delivery, &state.component, &path, &mesh).await?;

        let (reply, encoded) = oneshot::channel();
        let job = Job::Encode {
            component: state.component.clone(),
            run: state.run.clone(),
            step: state.step,
            path: path.clone(),
            mesh,
            reply,
        };
        let latents = with_progress(delivery, every, self.ask(job, encoded)).await?;
        let record = StepRecord {
            latents,
            size: state.size,
            mtime_ns,
            source: path,
            // Mesh files carry neither a simulation time nor deletion
            // flags, as in the single-node pipeline.
            time: None,
            deleted_area: None,
        };
        let bytes = step_bytes(&record);
        let again = match self.bus.put_latents(&state.component, &state.run, state.step, &bytes).await {
            Ok(Stored::New { .. }) => false,
            Ok(Stored::AlreadyThere { .. }) => true,
            Err(BusError::LatentsDiffer { .. }) => {
                return Err(WorkerError::LatentsDiffer { component: state.component, run: state.run, step: state.step })
            }
            Err(e) => return Err(e.into()),
        };
        Ok((state.component, state.run, state.step, again))
    }

    /// Makes sure `component` is installed on the CPU thread: from the
    /// bucket's template, or from a remeshing of `mesh` by this worker
    /// when it wins the claim.
    async fn ensure_component(
        &mut self,
        delivery: &Delivery,
        component: &str,
        path: &std::path::Path,
        mesh: &Arc<TriMesh>,
    ) -> Result<(), WorkerError> {
        if self.ready.contains(component) {
            return Ok(());
        }
        let every = self.options.progress_every;
        let record = match self.bus.template(component).await? {
            Some(t) => t,
            None => match self.claim(component).await? {
                Claim::Won { revision } => self.build_template(delivery, component, path, mesh, revision).await?,
                Claim::Taken => {
                    let waited =
                        with_progress(delivery, every, self.bus.wait_template(component, self.options.template_wait))
                            .await;
                    match waited {
                        Ok(t) => t,
                        Err(BusError::TemplateWait { revision: Some(revision), claimed_by, after, .. }) => {
                            tracing::warn!(
                                worker = %self.options.id, component, claimed_by, ?after,
                                "no template from its claimant in time; taking the claim over"
                            );
                            match self.bus.take_over_template(component, &self.options.id, revision).await? {
                                Claim::Won { revision } => {
                                    self.build_template(delivery, component, path, mesh, revision).await?
                                }
                                // Another waiter took it over: this state
                                // is tried again once it wrote it.
                                Claim::Taken => {
                                    return Err(BusError::TemplateWait {
                                        bucket: self.bus.names().templates.clone(),
                                        key: super::names::template_key(component).map_err(BusError::from)?,
                                        after,
                                        claimed_by,
                                        revision: None,
                                    }
                                    .into())
                                }
                            }
                        }
                        Err(e) => return Err(e.into()),
                    }
                }
            },
        };
        let (reply, installed) = oneshot::channel();
        let job = Job::Install { component: component.to_string(), record, level: self.level, reply };
        with_progress(delivery, every, self.ask(job, installed)).await?;
        self.ready.insert(component.to_string());
        Ok(())
    }

    /// Claims the template of `component`, or takes over this worker's own
    /// claim whose remeshing failed.
    async fn claim(&mut self, component: &str) -> Result<Claim, BusError> {
        match self.failed_claims.remove(component) {
            Some(revision) => self.bus.take_over_template(component, &self.options.id, revision).await,
            None => self.bus.claim_template(component, &self.options.id).await,
        }
    }

    /// Remeshes `mesh` into the template of `component` and writes it over
    /// this worker's claim at `revision`; the record's bytes.
    async fn build_template(
        &mut self,
        delivery: &Delivery,
        component: &str,
        path: &std::path::Path,
        mesh: &Arc<TriMesh>,
        revision: u64,
    ) -> Result<Bytes, WorkerError> {
        let remesh = RemeshOptions { level: self.level, ..self.options.remesh.clone() };
        let (reply, built) = oneshot::channel();
        let job = Job::Remesh {
            component: component.to_string(),
            path: path.to_path_buf(),
            mesh: Arc::clone(mesh),
            remesh,
            reply,
        };
        let record = match with_progress(delivery, self.options.progress_every, self.ask(job, built)).await {
            Ok(record) => record,
            Err(e) => {
                self.failed_claims.insert(component.to_string(), revision);
                return Err(e);
            }
        };
        self.bus.put_template(component, revision, &record).await?;
        self.remeshed += 1;
        tracing::info!(worker = %self.options.id, component, path = %path.display(), "template remeshed and stored");
        Ok(Bytes::from(record))
    }

    /// Sends `job` to the CPU thread and waits for its answer on `answer`.
    async fn ask<T>(&self, job: Job, answer: oneshot::Receiver<Result<T, WorkerError>>) -> Result<T, WorkerError> {
        self.cpu.send(job).await.map_err(|_| WorkerError::CpuGone)?;
        answer.await.map_err(|_| WorkerError::CpuGone)?
    }
}

fn delivery_state(sequence: u64, (component, run, step, again): (String, String, u32, bool)) -> Outcome {
    Outcome::Stored { sequence, component, run, step, again }
}

/// One log line per outcome: the path and the error, never the file's
/// contents.
fn log(worker: &str, outcome: &Outcome) {
    match outcome {
        Outcome::Idle => {}
        Outcome::Stored { sequence, component, run, step, again } => {
            tracing::debug!(worker, sequence, component, run, step, again, "state stored");
        }
        Outcome::Terminated { sequence, error } => {
            tracing::warn!(worker, sequence, error = %error, "state terminated");
        }
        Outcome::Retried { sequence, error } => {
            tracing::warn!(worker, sequence, error = %error, "state to be tried again");
        }
        Outcome::Refused(e) => tracing::warn!(worker, error = %e, "message refused"),
    }
}

/// Awaits `fut`, telling the server every `every` that `delivery` is still
/// being worked on, so its `ack_wait` does not run out meanwhile.
async fn with_progress<T>(delivery: &Delivery, every: Duration, fut: impl Future<Output = T>) -> T {
    tokio::pin!(fut);
    let start = tokio::time::Instant::now() + every;
    let mut tick = tokio::time::interval_at(start, every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            v = &mut fut => return v,
            _ = tick.tick() => {
                if let Err(e) = delivery.progress().await {
                    tracing::warn!(sequence = delivery.sequence(), error = %e, "progress of a state not confirmed");
                }
            }
        }
    }
}

/// Work for the CPU thread, each with the channel its answer goes back on.
enum Job {
    /// Read the state's mesh file; its mesh and modification time (ns
    /// since the epoch).
    Read { path: PathBuf, size: u64, limit: u64, reply: oneshot::Sender<Result<(TriMesh, i64), WorkerError>> },
    /// Remesh a component's template; its record's bytes.
    Remesh {
        component: String,
        path: PathBuf,
        mesh: Arc<TriMesh>,
        remesh: RemeshOptions,
        reply: oneshot::Sender<Result<Vec<u8>, WorkerError>>,
    },
    /// Build a component's encoder from its template record.
    Install { component: String, record: Bytes, level: u32, reply: oneshot::Sender<Result<(), WorkerError>> },
    /// Encode one step; its latents.
    Encode {
        component: String,
        run: String,
        step: u32,
        path: PathBuf,
        mesh: Arc<TriMesh>,
        reply: oneshot::Sender<Result<Vec<f32>, WorkerError>>,
    },
}

/// The CPU thread: owns the model and the component encoders, runs jobs
/// until the worker drops its sender. A job that panics fails alone.
fn cpu_thread(model: Cosma, mut jobs: mpsc::Receiver<Job>) {
    let mut encoders: HashMap<String, ComponentEncoder<'_, ()>> = HashMap::new();
    while let Some(job) = jobs.blocking_recv() {
        match job {
            Job::Read { path, size, limit, reply } => {
                let r = guarded(&path, "reading", || read_state(&path, size, limit));
                let _ = reply.send(r);
            }
            Job::Remesh { component, path, mesh, remesh, reply } => {
                let r = guarded(&path, "remeshing", || {
                    let (c, _) = Component::prepare(&mesh, Preparation::Remesh(&remesh)).map_err(|source| {
                        WorkerError::Remesh {
                            component: component.clone(),
                            path: path.clone(),
                            source: Box::new(source),
                        }
                    })?;
                    let rec = ComponentRecord::of(&component, path.clone(), remesh.level, &c, crate::store::now_secs());
                    Ok(component_bytes(&rec))
                });
                let _ = reply.send(r);
            }
            Job::Install { component, record, level, reply } => {
                let path = PathBuf::from(format!("template of {component}"));
                let r = guarded(&path, "installing", || {
                    let encoder = install(&model, &component, &record, level)?;
                    encoders.insert(component.clone(), encoder);
                    Ok(())
                });
                let _ = reply.send(r);
            }
            Job::Encode { component, run, step, path, mesh, reply } => {
                let r = guarded(&path, "encoding", || {
                    // Installed before any of its steps is sent (`ready`).
                    let Some(enc) = encoders.get_mut(&component) else { return Err(WorkerError::CpuGone) };
                    enc.push((), &mesh).map_err(|source| WorkerError::Misfit {
                        component: component.clone(),
                        run: run.clone(),
                        step,
                        path: path.clone(),
                        source: Box::new(source),
                    })?;
                    let batch = enc.encode_pending();
                    let mut encoded = batch.encoded.map_err(|source| WorkerError::Encode {
                        component: component.clone(),
                        run: run.clone(),
                        step,
                        path: path.clone(),
                        source: Box::new(source),
                    })?;
                    Ok(encoded.swap_remove(0).latents)
                });
                let _ = reply.send(r);
            }
        }
    }
}

/// Runs `f`, turning a panic into [`WorkerError::Panicked`] naming `path`.
fn guarded<T>(
    path: &std::path::Path,
    what: &'static str,
    f: impl FnOnce() -> Result<T, WorkerError>,
) -> Result<T, WorkerError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f))
        .unwrap_or_else(|_| Err(WorkerError::Panicked { path: path.to_path_buf(), what }))
}

/// The mesh of a state's file, checked to have the size it was published
/// with, and the file's modification time.
fn read_state(path: &std::path::Path, size: u64, limit: u64) -> Result<(TriMesh, i64), WorkerError> {
    let read = |source: IoError| WorkerError::Read { path: path.to_path_buf(), source };
    let meta = std::fs::metadata(path).map_err(|source| read(IoError::Io { path: path.to_path_buf(), source }))?;
    if meta.len() != size {
        return Err(WorkerError::Rewritten { path: path.to_path_buf(), expected: size, found: meta.len() });
    }
    let mtime_ns = meta
        .modified()
        .ok()
        .and_then(|m| m.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos() as i64);
    let mesh = read_mesh_limited(path, limit).map_err(read)?;
    Ok((mesh, mtime_ns))
}

/// The encoder of `component` from its template record's bytes.
fn install<'m>(
    model: &'m Cosma,
    component: &str,
    record: &[u8],
    level: u32,
) -> Result<ComponentEncoder<'m, ()>, WorkerError> {
    let rec = component_from_bytes(component, record)
        .map_err(|source| WorkerError::TemplateRecord { component: component.to_string(), source })?;
    if rec.level != level {
        return Err(WorkerError::TemplateLevel { component: component.to_string(), found: rec.level, expected: level });
    }
    let c = rec.to_component()?;
    ComponentEncoder::new(model, c)
        .map_err(|source| WorkerError::Codec { component: component.to_string(), source: Box::new(source) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn options_from_the_configuration() {
        let text = "[cluster]\nack_wait_ms = 900\ntemplate_wait_ms = 4000\n";
        let cluster = crate::config::Config::from_toml_str(text, "test").unwrap().cluster.unwrap();
        let o = WorkerOptions::new("w-1", &cluster, RemeshOptions::default(), 1024);
        assert_eq!((o.id.as_str(), o.max_file_bytes), ("w-1", 1024));
        assert_eq!(
            (o.template_wait, o.progress_every, o.poll),
            (Duration::from_secs(4), Duration::from_millis(300), POLL)
        );
    }

    #[test]
    fn faults_of_the_bus_are_transient_and_faults_of_the_state_are_not() {
        let timed_out = BusError::TimedOut { what: "reading key rail".into(), after: Duration::from_secs(1) };
        let lost = BusError::ClaimLost { bucket: "cosma-templates".into(), key: "rail".into() };
        assert!(WorkerError::Bus(timed_out).is_transient());
        assert!(WorkerError::Bus(lost).is_transient());
        let differ = BusError::LatentsDiffer { bucket: "cosma-latents".into(), key: "rail/run-1/3".into() };
        assert!(!WorkerError::Bus(differ).is_transient());
        let value = BusError::Value { bucket: "cosma-templates".into(), key: "rail".into(), what: "a template" };
        assert!(!WorkerError::Bus(value).is_transient());
        let rewritten = WorkerError::Rewritten { path: "/r/a.obj".into(), expected: 3, found: 4 };
        assert!(!rewritten.is_transient());
        assert!(!WorkerError::Unsupported { path: "/r/d3plot".into(), what: "a d3plot state" }.is_transient());
    }

    #[test]
    fn a_file_of_another_size_than_published_is_rewritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("step-000.obj");
        std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        match read_state(&path, 5, 1 << 20) {
            Err(WorkerError::Rewritten { expected: 5, found: 32, .. }) => {}
            other => panic!("{other:?}"),
        }
        let (mesh, mtime_ns) = read_state(&path, 32, 1 << 20).unwrap();
        assert_eq!((mesh.positions.len(), mesh.faces.len()), (3, 1));
        assert!(mtime_ns > 0);
    }

    #[test]
    fn a_missing_file_is_a_read_error_naming_it() {
        let e = read_state(std::path::Path::new("/nonexistent/step-000.obj"), 5, 1 << 20).unwrap_err();
        assert!(matches!(e, WorkerError::Read { .. }), "{e}");
        assert!(e.to_string().starts_with("/nonexistent/step-000.obj: "), "{e}");
    }

    #[test]
    fn a_file_over_the_limit_is_not_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("step-000.obj");
        std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        let e = read_state(&path, 32, 16).unwrap_err();
        assert!(matches!(e, WorkerError::Read { .. }), "{e}");
    }

    #[test]
    fn a_panic_fails_its_job_alone() {
        let r: Result<(), WorkerError> = guarded(std::path::Path::new("/r/a.obj"), "remeshing", || panic!("boom"));
        assert_eq!(r.unwrap_err().to_string(), "/r/a.obj: remeshing panicked");
        assert_eq!(guarded(std::path::Path::new("/r/a.obj"), "reading", || Ok(7)).unwrap(), 7);
    }
}
