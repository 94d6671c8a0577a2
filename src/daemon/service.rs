//! `cosma serve` as a value: [`Daemon::start`] starts the watcher, the
//! pipeline, the desk, the analyst, the webhooks and the HTTP API;
//! [`Daemon::shutdown`] stops them in order and returns what they did.
//!
//! # Threads
//!
//! Threads, not tasks: everything but the API is file system and CPU work.
//!
//! - the watcher ([`super::watch`]) reports every complete timestep once;
//! - the pipeline ([`super::pipeline`]) parses, remeshes once per
//!   component, encodes and stores, and reports what it did;
//! - the desk (`Desk`) logs and counts every report, records failures,
//!   and hands finished runs to the analyst;
//! - the analyst (`Analyst`) judges each stored state of a running run
//!   against the branches at the same time ([`follow_with`]: an early
//!   alert once the run leaves them), updates a finished run's component
//!   ([`update`]: the decisions of [`crate::decisions`] on the stored
//!   records, which confirm or withdraw an early alert) and sends out its
//!   alerts: logged, counted, broadcast to `/alerts/stream` and sent to
//!   the webhooks ([`super::webhook`], threads of their own);
//! - the API ([`crate::api`]) on a one-worker tokio runtime (`start_api`).
//!
//! # Backpressure
//!
//! Watcher → pipeline and pipeline → desk are bounded (`pipeline.queue_depth`):
//! a slow stage blocks the one before it, down to the file system. The
//! analyst's queue is not bounded, and need not be: an analysis can take
//! seconds (a component of 1,000 runs), and on the desk it would hold up
//! the report queue and with it ingest; its items are a few names and
//! numbers, one per stored state and per finished run, so what piles up
//! during an analysis is the states ingested meanwhile (a judgement each,
//! well under a millisecond, once the analysis is done). The analyst keeps what it read of each component
//! between updates ([`Memory`], `analysis.memory_mb`), so a finished run
//! costs its own latents and one analysis, not a reload of the campaign.
//! Webhooks never block the analyst (their queues drop the oldest alert
//! when full).
//!
//! # Shutdown order
//!
//! 1. the watcher stops, and drops its sender;
//! 2. the pipeline drains what is in flight, stores it and flushes;
//! 3. the desk handles the last reports, and drops the analyst's sender;
//! 4. the analyst works off its queue (a kill leaves the rest to
//!    `unanalysed` at the next start);
//! 5. the webhooks get five seconds for the last alerts;
//! 6. the API stops last, so queries work until the data is final;
//! 7. the store closes when its last handle is dropped.
//!
//! # Errors
//!
//! What keeps the daemon from starting ([`ServeError`]: the store, the
//! model, the watched roots, the HTTP address) is returned by
//! [`Daemon::start`], with everything started before it stopped again.
//! Once running nothing stops it: a bad file is a [`Report::Failed`]
//! (logged, counted, kept for `/failures`), a failed analysis a warning.

use super::pipeline::{Pipeline, PipelineError, PipelineOptions, Report};
use super::watch::{Completion, Finished, StepKey, WatchError, WatchEvent, WatchOptions, Watcher};
use super::webhook::Notifier;
use crate::analysis::AnalysisError;
use crate::api::metrics::{Counters, WebhookSource};
use crate::api::ApiState;
use crate::config::{self, Config};
use crate::decisions::{self, Running, Settlement};
use crate::store::{Alert, AlertStatus, FileStamp, RecordError, Store, StoreError};
use crossbeam::channel::{bounded, unbounded, Receiver, Sender};
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Why the daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// `model.path` names no file, and is not the default path of a model
    /// built into the binary: the daemon does not serve another model than
    /// the one configured.
    #[error(
        "model.path: {} does not exist{}; install the model there, or leave model.path out for the model built \
         into cosma ({})",
        path.display(),
        cwd.as_ref().map(|d| format!(" (relative to the current directory, {})", d.display())).unwrap_or_default(),
        crate::model::train::BUILTIN_MODELS.iter().map(|(name, _, _)| *name).collect::<Vec<_>>().join(", ")
    )]
    ModelMissing {
        /// `model.path` as configured.
        path: std::path::PathBuf,
        /// The current directory, where the path is relative.
        cwd: Option<std::path::PathBuf>,
    },
    /// The store could not be opened.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The model could not be loaded.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// Watching could not start.
    #[error(transparent)]
    Watch(#[from] WatchError),
    /// The HTTP address could not be bound.
    #[error("http.address {address}: {source}")]
    Http {
        /// `http.address` as configured (the one that could not be bound).
        address: SocketAddr,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// A thread could not be started.
    #[error("starting the {what} thread: {source}")]
    Thread {
        /// The thread's name (`cosma-analyst`, `cosma-desk` or `cosma-api`).
        what: &'static str,
        /// What the operating system said.
        source: std::io::Error,
    },
}

/// Why a finished run's [`update`] failed.
#[derive(Debug, thiserror::Error)]
pub enum UpdateError {
    /// Reading or writing the store.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The stored component does not rebuild.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The analysis could not run on the stored latents.
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
}

/// What a daemon did, returned at shutdown.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Summary {
    /// Timesteps encoded and stored ([`Report::Ingested`]), read from the
    /// [`Counters`] the daemon was given (so not only this daemon's if they
    /// were used before).
    pub ingested: u64,
    /// Timesteps (or refused run directories) not ingested ([`Report::Failed`]).
    pub failed: u64,
    /// Timesteps already in the store, not stored again ([`Report::Duplicate`]).
    pub duplicates: u64,
    /// Runs whose every reported step went through the pipeline
    /// ([`Report::RunComplete`]).
    pub runs_finished: u64,
    /// Finished runs whose analysis raised an alert (they fall in no existing
    /// branch).
    pub alerts: u64,
}

/// Every report goes here (tests, the CLI's progress), from the desk and
/// the analyst in turn.
type Tell = Arc<Mutex<Box<dyn FnMut(&Report) + Send>>>;

fn tell(on_report: &Tell, r: &Report) {
    (on_report.lock().unwrap_or_else(|e| e.into_inner()))(r)
}

/// A running daemon (see the module doc). Stop it with
/// [`Daemon::shutdown`]: dropping it instead stops the watcher and lets the
/// other threads wind down on their own, waited for by nobody.
pub struct Daemon {
    address: SocketAddr,
    watcher: Watcher,
    pipeline: Pipeline,
    desk: JoinHandle<()>,
    analyst: JoinHandle<Notifier>,
    api: JoinHandle<std::io::Result<()>>,
    api_stop: tokio::sync::oneshot::Sender<()>,
    counters: Arc<Counters>,
}

impl Daemon {
    /// Starts the daemon on `cfg`, counting into `counters` and passing
    /// every report to `on_report` (the first is [`Report::Listening`]).
    /// Returns once the model is loaded and the API listens.
    pub fn start(
        cfg: &Config,
        counters: Arc<Counters>,
        on_report: impl FnMut(&Report) + Send + 'static,
    ) -> Result<Daemon, ServeError> {
        // Before anything is created: a refusal leaves nothing behind.
        check_model(&cfg.model.path)?;
        let store = Arc::new(Store::open(&cfg.store.path)?);
        size_compute_pool(cfg.model.threads);
        let depth = cfg.pipeline.queue_depth.max(1);
        let (events_tx, events_rx) = bounded::<WatchEvent>(depth);
        let (reports_tx, reports_rx) = bounded::<Report>(depth);
        // Runs a kill left finished but not analysed; looked for before the
        // pipeline can finish more, redone by the analyst before anything else.
        let interrupted = unanalysed(&store, &cfg.analysis).unwrap_or_else(|e| {
            tracing::warn!("looking for interrupted analyses: {e}");
            Vec::new()
        });
        // The operator's new templates: API -> the pipeline's encoder.
        let (remesher, remesh_rx) = crate::api::operator::Remesher::new();
        let pipeline =
            Pipeline::start(store.clone(), pipeline_options(cfg, &counters), events_rx, reports_tx, remesh_rx)?;
        // On an error from here on, dropping `events_tx` (or the watcher,
        // which holds it) lets the pipeline drain and end.
        create_roots(&cfg.watch.roots);
        // Exactly once across restarts: the watcher never reports a step the
        // store already holds.
        let seen_store = store.clone();
        let seen = Arc::new(move |k: &StepKey| seen_store.has_step(&k.component, &k.run, k.step).unwrap_or(false));
        // A file that failed is not read again (at a restart, a rescan)
        // until it changes.
        let failed_store = store.clone();
        let failed = Arc::new(move |path: &std::path::Path, size: u64, mtime: std::time::SystemTime| {
            FileStamp::new(size, mtime).is_some_and(|stamp| failed_store.failed_as(path, stamp).unwrap_or(false))
        });
        let watcher = Watcher::start(watch_options(cfg), seen, failed, events_tx)?;
        let stop_early = |watcher: Watcher, pipeline: Pipeline| {
            watcher.stop();
            pipeline.join();
        };

        let (http, address) = match bind(cfg.http.address) {
            Ok(bound) => bound,
            Err(e) => {
                stop_early(watcher, pipeline);
                return Err(e);
            }
        };
        let (alerts_tx, _) = tokio::sync::broadcast::channel::<Alert>(64);
        let state = ApiState {
            store: store.clone(),
            counters: counters.clone(),
            token: cfg.http.effective_token(),
            alerts: alerts_tx.clone(),
            stop: None,
            remesh: Some(remesher),
        };
        let (api, api_stop) = match start_api(http, state, cfg.http.limits) {
            Ok(api) => api,
            Err(e) => {
                stop_early(watcher, pipeline);
                return Err(e);
            }
        };
        tracing::info!("HTTP API on http://{address}");
        let on_report: Tell = Arc::new(Mutex::new(Box::new(on_report)));
        tell(&on_report, &Report::Listening { address });

        // Alerts go out from threads of their own: a slow or dead receiver
        // never holds up the analyst.
        let notifier = Notifier::start(cfg.webhooks.clone());
        let hooks = notifier.stats_handle();
        let _ = counters.webhooks.set(WebhookSource(Box::new(move || hooks.stats())));
        let (finished_tx, finished_rx) = unbounded::<Report>();
        let analyst = Analyst {
            store: store.clone(),
            memory: Memory::new(cfg.analysis.memory_mb.saturating_mul(1_000_000)),
            counters: counters.clone(),
            cfg: cfg.analysis.clone(),
            alerts: alerts_tx,
            notifier,
            on_report: on_report.clone(),
        };
        let spawned = spawn("cosma-analyst", move || analyst.run(interrupted, finished_rx)).and_then(|analyst| {
            let desk = Desk { store, counters: counters.clone(), finished: finished_tx, on_report };
            Ok((analyst, spawn("cosma-desk", move || desk.run(reports_rx))?))
        });
        let (analyst, desk) = match spawned {
            Ok(threads) => threads,
            Err(e) => {
                stop_early(watcher, pipeline);
                let _ = api_stop.send(());
                let _ = api.join();
                return Err(e);
            }
        };
        Ok(Daemon { address, watcher, pipeline, desk, analyst, api, api_stop, counters })
    }

    /// The address the API listens on (the configured one, with the port
    /// chosen if it was 0).
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Stops everything in the order of the module doc, finishing the
    /// timesteps in flight and the analyses queued; returns what the daemon
    /// did.
    pub fn shutdown(self) -> Summary {
        tracing::info!("stopping: finishing the timesteps in flight");
        self.watcher.stop();
        self.pipeline.join();
        let _ = self.desk.join();
        // The last alerts get a few seconds to go out; then shutdown goes on
        // (what is left is logged as abandoned, and stays in the store).
        if let Ok(notifier) = self.analyst.join() {
            let hooks = notifier.stop(Duration::from_secs(5));
            if hooks != Default::default() {
                tracing::info!(
                    delivered = hooks.delivered,
                    failed = hooks.failed,
                    dropped = hooks.dropped,
                    abandoned = hooks.abandoned,
                    "webhooks"
                );
            }
        }
        // Last, so queries work until the data is final.
        let _ = self.api_stop.send(());
        match self.api.join() {
            Ok(Err(e)) => tracing::warn!("HTTP API: {e}"),
            Err(_) => tracing::warn!("the HTTP API thread panicked"),
            Ok(Ok(())) => {}
        }
        let c = &self.counters;
        Summary {
            ingested: c.ingested.load(Ordering::Relaxed),
            failed: c.failed.load(Ordering::Relaxed),
            duplicates: c.duplicates.load(Ordering::Relaxed),
            runs_finished: c.runs_finished.load(Ordering::Relaxed),
            alerts: c.alerts.load(Ordering::Relaxed),
        }
    }
}

/// Runs a daemon until `stop` fires (or its sender is dropped), then shuts
/// it down: [`Daemon::start`], wait, [`Daemon::shutdown`].
pub fn serve(
    cfg: &Config,
    stop: Receiver<()>,
    counters: Arc<Counters>,
    on_report: impl FnMut(&Report) + Send + 'static,
) -> Result<Summary, ServeError> {
    let daemon = Daemon::start(cfg, counters, on_report)?;
    let _ = stop.recv();
    Ok(daemon.shutdown())
}

fn spawn<T: Send + 'static>(
    name: &'static str,
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<JoinHandle<T>, ServeError> {
    std::thread::Builder::new().name(name.into()).spawn(f).map_err(|source| ServeError::Thread { what: name, source })
}

/// The model `model.path` names is a file, or the default path of a
/// built-in model with no such file here (the built-in one is then used,
/// and the log says so); anything else is refused.
fn check_model(path: &std::path::Path) -> Result<(), ServeError> {
    use crate::model::train::ModelSource;
    match ModelSource::of(path) {
        ModelSource::Builtin(name) => {
            tracing::info!("model.path: {name} is not a file here: the model built into cosma is used");
            Ok(())
        }
        ModelSource::File(p) if !p.exists() => Err(ServeError::ModelMissing {
            path: p,
            cwd: path.is_relative().then(|| std::env::current_dir().ok()).flatten(),
        }),
        ModelSource::File(p) => {
            tracing::info!("model: {}", p.display());
            Ok(())
        }
    }
}

/// The network's products run on rayon's global pool, which otherwise
/// takes every core: beside a solver, `model.threads` is what cosma may
/// use. Only the first call in a process sizes it (tests serve many
/// times); later ones change nothing and say so at debug level.
fn size_compute_pool(threads: usize) {
    if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build_global() {
        tracing::debug!("compute pool already sized: {e}");
    }
}

fn pipeline_options(cfg: &Config, counters: &Counters) -> PipelineOptions {
    PipelineOptions {
        model: cfg.model.path.clone(),
        threads: cfg.model.threads,
        remesh: super::retemplate::remesh_options(cfg),
        variant_tolerance: cfg.remesh.variant_tolerance,
        batch: cfg.model.batch,
        workers: cfg.pipeline.workers,
        queue_depth: cfg.pipeline.queue_depth.max(1),
        depths: counters.queues.clone(),
        parts: cfg.parts.clone(),
        max_file_bytes: cfg.watch.max_file_bytes,
        roots: cfg.watch.roots.clone(),
        analysis: cfg.analysis.clone(),
    }
}

fn watch_options(cfg: &Config) -> WatchOptions {
    WatchOptions {
        roots: cfg.watch.roots.clone(),
        completion: match cfg.watch.complete {
            config::Completion::Rename => Completion::Rename,
            config::Completion::Settle { settle } => Completion::Settle(settle),
        },
        finished: match &cfg.runs.finished {
            config::Finished::Marker(m) => Finished::Marker(m.clone()),
            config::Finished::Timeout(t) => Finished::Timeout(*t),
        },
        debounce: cfg.watch.debounce,
        rescan: cfg.watch.rescan,
        scan_on_start: cfg.watch.scan_on_start,
    }
}

/// A root the solver has not made yet is created, so the daemon can be
/// started before the first run (notify can only watch what exists).
fn create_roots(roots: &[std::path::PathBuf]) {
    for root in roots {
        if !root.exists() {
            match std::fs::create_dir_all(root) {
                Ok(()) => tracing::info!(root = %root.display(), "created the watched root (it did not exist)"),
                Err(e) => tracing::warn!(root = %root.display(), "cannot create the watched root: {e}"),
            }
        }
    }
}

/// Connections the kernel may hold for the API before it accepts them
/// (the kernel caps it at `net.core.somaxconn`). std binds with 128: a
/// flood of clients while the daemon's cores are busy fills that, the
/// kernel then drops handshakes and resets the clients that had already
/// sent their request. Refusing with a 503 is the daemon's call, not the
/// kernel's, so the queue is made deep enough to reach it.
const LISTEN_BACKLOG: i32 = 4096;

/// The API's listener, non-blocking for tokio, and its address.
fn bind(address: SocketAddr) -> Result<(std::net::TcpListener, SocketAddr), ServeError> {
    use socket2::{Domain, Protocol, Socket, Type};
    let http = |source| ServeError::Http { address, source };
    let socket = Socket::new(Domain::for_address(address), Type::STREAM, Some(Protocol::TCP)).map_err(http)?;
    // As std does: a restarted daemon binds its port again at once.
    socket.set_reuse_address(true).map_err(http)?;
    socket.bind(&address.into()).map_err(http)?;
    socket.listen(LISTEN_BACKLOG).map_err(http)?;
    socket.set_nonblocking(true).map_err(http)?;
    let listener = std::net::TcpListener::from(socket);
    let bound = listener.local_addr().map_err(http)?;
    Ok((listener, bound))
}

/// Serves the API on `listener` under `limits` from a thread with a
/// one-worker runtime of its own (the rest of the daemon is threads) until
/// the returned sender fires.
fn start_api(
    listener: std::net::TcpListener,
    state: ApiState,
    limits: crate::api::Limits,
) -> Result<(JoinHandle<std::io::Result<()>>, tokio::sync::oneshot::Sender<()>), ServeError> {
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let api = spawn("cosma-api", move || -> std::io::Result<()> {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
        rt.block_on(async move {
            let listener = tokio::net::TcpListener::from_std(listener)?;
            crate::api::serve_with(listener, state, limits, async move {
                let _ = stopped.await;
            })
            .await
        })
    })?;
    Ok((api, stop))
}

/// The desk: every report logged and counted as it comes, failures kept
/// for `/failures`, finished runs handed to the analyst.
struct Desk {
    store: Arc<Store>,
    counters: Arc<Counters>,
    finished: Sender<Report>,
    on_report: Tell,
}

impl Desk {
    fn run(self, reports: Receiver<Report>) {
        while let Ok(r) = reports.recv() {
            self.counters.queues.reports.store(reports.len(), Ordering::Relaxed);
            desk_report(&r, &self.counters);
            if let Report::Failed { path, error } = &r {
                // Kept so `/failures` can show it after the log scrolled.
                let stamp = failure_stamp(path, error);
                if let Err(e) = self.store.record_failure(path, error, crate::store::now_secs(), stamp) {
                    tracing::warn!(path = %path.display(), "recording the failure: {e}");
                }
            }
            if matches!(r, Report::RunComplete { .. } | Report::Retemplated(_) | Report::Ingested { .. }) {
                // The analyst reports it once analysed (a new template:
                // once it has forgotten the component's old latents; a
                // stored state: once the running run was judged).
                let _ = self.finished.send(r);
            } else {
                tell(&self.on_report, &r);
            }
        }
        // Dropping `finished` here lets the analyst finish.
    }
}

/// The stamp a failure of `path` is recorded with, so that the file is not
/// read again until it changes: its size and mtime now, if it is a regular
/// file and the error is about its content. An error of the operating
/// system (too many open files, permission denied: `(os error N)` is how
/// every one of them ends) is no fault of the file, and gets none, so that
/// it is tried again.
fn failure_stamp(path: &std::path::Path, error: &str) -> Option<FileStamp> {
    if error.contains("(os error ") {
        return None;
    }
    let meta = std::fs::metadata(path).ok().filter(|m| m.is_file())?;
    FileStamp::new(meta.len(), meta.modified().ok()?)
}

/// The analyst: each finished run's [`update_with`], in finishing order,
/// and its alert sent out.
struct Analyst {
    store: Arc<Store>,
    memory: Memory,
    counters: Arc<Counters>,
    cfg: config::Analysis,
    alerts: tokio::sync::broadcast::Sender<Alert>,
    notifier: Notifier,
    on_report: Tell,
}

impl Analyst {
    /// Redoes the `interrupted` analyses, then takes finished runs until
    /// the desk is gone; returns the notifier for shutdown to stop.
    fn run(mut self, interrupted: Vec<(String, String)>, finished: Receiver<Report>) -> Notifier {
        for (component, run) in &interrupted {
            tracing::info!(%component, %run, "redoing the analysis of a finished run: it was interrupted before it was stored");
            self.analyse(component, run);
        }
        // Running runs are judged again from their stored states: a kill
        // may have come between a state stored and its judgement.
        match running(&self.store) {
            Ok(runs) => {
                for (component, run, step) in runs {
                    self.follow(&component, &run, step);
                }
            }
            Err(e) => tracing::warn!("listing the running runs to follow: {e}"),
        }
        // In finishing order, one at a time: each run is judged against
        // the runs finished before it, as an uninterrupted daemon does.
        // At shutdown the queue is worked off (a kill leaves the rest to
        // `unanalysed` at the next start).
        while let Ok(r) = finished.recv() {
            self.counters.queues.analysis.store(finished.len(), Ordering::Relaxed);
            match &r {
                Report::Ingested { component, run, step, .. } => self.follow(component, run, *step),
                Report::RunComplete { run, components } => {
                    for (component, _) in components {
                        self.analyse(component, run);
                    }
                }
                // Every stored step of the component was encoded again.
                Report::Retemplated(done) => self.memory.forget(&done.component),
                _ => {}
            }
            // After the analysis, so whoever sees a run complete also
            // sees its alert and its updated branches.
            tell(&self.on_report, &r);
        }
        self.notifier
    }

    /// A finished run's analysis; its alert, if any, logged, counted, sent
    /// out and reported.
    fn analyse(&mut self, component: &str, run: &str) {
        let t = std::time::Instant::now();
        let result = update_with(&self.store, &mut self.memory, component, run, &self.cfg);
        let seconds = t.elapsed().as_secs_f64();
        self.counters.analysis_seconds.observe(seconds);
        match result {
            Ok(alert) => {
                tracing::info!(%component, %run, "analysed after {run} finished, in {seconds:.2} s");
                if let Some(alert) = alert {
                    self.send(alert);
                }
            }
            Err(e) => tracing::warn!(component = %component, run = %run, "analysis failed: {e}"),
        }
    }

    /// A stored state of a running run judged; its early alert, if it
    /// departs now, sent out.
    fn follow(&mut self, component: &str, run: &str, step: u64) {
        match follow_with(&self.store, &mut self.memory, component, run, step, &self.cfg) {
            Ok(Some(alert)) => self.send(alert),
            Ok(None) => {}
            Err(e) => {
                tracing::warn!(component = %component, run = %run, step, "judging a running run's state failed: {e}")
            }
        }
    }

    /// An alert (new, or an early one settled) logged, counted, broadcast
    /// to `/alerts/stream`, sent to the webhooks and reported.
    fn send(&mut self, alert: Alert) {
        if alert.status == AlertStatus::Raised {
            self.counters.alerts.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(component = %alert.component, run = %alert.run, early = alert.early, "{}", alert.message);
        } else {
            tracing::info!(component = %alert.component, run = %alert.run, status = ?alert.status, "{}", alert.message);
        }
        // No subscriber on /alerts/stream is fine.
        let _ = self.alerts.send(alert.clone());
        self.notifier.send(&alert);
        tell(&self.on_report, &Report::Alert(alert));
    }
}

fn desk_report(r: &Report, c: &Counters) {
    match r {
        Report::ComponentReady { component, patches, remeshed, seconds } => {
            let how = if *remeshed { "remeshed" } else { "loaded from the store" };
            tracing::info!(%component, patches, "component {how} in {seconds:.2} s");
        }
        Report::Ingested { component, run, step, latency, encode } => {
            c.ingested.fetch_add(1, Ordering::Relaxed);
            c.ingest_latency.observe(*latency);
            c.encode_seconds.observe(*encode);
            tracing::debug!(%component, %run, step, "stored in {:.1} ms", latency * 1e3);
        }
        Report::Duplicate { path } => {
            c.duplicates.fetch_add(1, Ordering::Relaxed);
            tracing::debug!(path = %path.display(), "already stored");
        }
        Report::Failed { path, error } => {
            c.failed.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(path = %path.display(), "not ingested: {error}");
        }
        Report::RunComplete { run, components } => {
            c.runs_finished.fetch_add(1, Ordering::Relaxed);
            tracing::info!(%run, "run finished ({} components)", components.len());
        }
        Report::Problem { path, message } => tracing::warn!(path = %path.display(), "{message}"),
        Report::Variant { component, run, fingerprint, source, distance, tolerance, accepted, built, .. } => {
            let how = if *built { "measured" } else { "loaded from the store" };
            let (source, d, t) = (source.display(), distance, tolerance);
            if *accepted {
                tracing::info!(%component, %run, %fingerprint, %source, "other connectivity, mapped onto the template by closest points ({how}): rest shape {d:.3e} from the template, tolerance {t:.3e}");
            } else {
                tracing::warn!(%component, %run, %fingerprint, %source, "run {run} of component {component} is a new variant ({how}): its rest shape is {d:.3e} from the template (tolerance {t:.3e}); its steps are not ingested");
            }
        }
        Report::Retemplated(r) => tracing::info!(
            component = %r.component,
            "new template from step {} of run {} ({} patches, remeshed in {:.1} s): {} stored steps encoded again, {} dropped, {} refused steps tried again, {:.1} s in all",
            r.step, r.run, r.patches, r.remesh_seconds, r.reencoded, r.dropped, r.retried, r.seconds
        ),
        Report::Listening { .. } | Report::Alert(_) => {}
    }
}

/// Finished runs (component, run) whose own [`update`] never completed, in
/// the order they finished: the daemon was killed after the pipeline marked
/// them finished and before their analysis was stored. A restart sees a
/// run's marker again, but the pipeline does not report a run complete
/// twice, so without this the analysis would stay stale and the run's alert
/// would never be judged ([`decisions::judged`] says which were).
fn unanalysed(store: &Store, cfg: &config::Analysis) -> Result<Vec<(String, String)>, StoreError> {
    let mut out = Vec::new();
    for component in store.component_names()? {
        let done = decisions::finished_in_order(store.runs(&component)?);
        // Too few for an analysis: `update` stores none yet.
        if !decisions::enough_runs(done.len(), cfg) {
            continue;
        }
        let judged = decisions::judged(&done, store.analysis(&component)?.as_ref());
        for r in done.into_iter().skip(judged) {
            // A run without steps never enters an analysis.
            if store.count_steps(&component, &r.name)? > 0 {
                out.push((component.clone(), r.name));
            }
        }
    }
    Ok(out)
}

/// Runs still running (component, run, latest stored step) of components
/// with an analysis: the analyst judges them again when it starts.
fn running(store: &Store) -> Result<Vec<(String, String, u64)>, StoreError> {
    let mut out = Vec::new();
    for component in store.component_names()? {
        if store.analysis(&component)?.is_none() {
            continue;
        }
        for r in store.runs(&component)? {
            if r.finished || r.failed.is_some() {
                continue;
            }
            if let Some(step) = store.last_step(&component, &r.name)? {
                out.push((component.clone(), r.name, step));
            }
        }
    }
    Ok(out)
}

/// Updates a component's branches and scores after `run` finished, and
/// raises an alert if `run` falls in no branch of the runs finished before
/// it: [`update_with`] with nothing remembered, every latent read again.
pub fn update(store: &Store, component: &str, run: &str, cfg: &config::Analysis) -> Result<Option<Alert>, UpdateError> {
    update_with(store, &mut Memory::new(0), component, run, cfg)
}

/// [`update`] with what the analyst remembers of the component from its
/// previous update (`memory`): the latents of the runs read then are not
/// read again, and the branches found then judge `run` without a second
/// search when they are those of the runs before it. The answers are those
/// of [`update`]: the same decisions on the same records (the test
/// `an_update_from_memory_stores_what_an_update_from_the_store_does`).
///
/// Loads the records, asks [`crate::decisions`], stores the answers (the
/// alert, then the runs' branches, then the analysis) and flushes. Redone
/// after a kill, it finds the run's alert stored already and returns that
/// one (same id) instead of storing a second.
pub fn update_with(
    store: &Store,
    memory: &mut Memory,
    component: &str,
    run: &str,
    cfg: &config::Analysis,
) -> Result<Option<Alert>, UpdateError> {
    let Some(rec) = store.component(component)? else { return Ok(None) };
    let comp = rec.to_component()?;
    // A run the solver ended with an error is kept but judged by nobody:
    // its shapes stop wherever the solver stopped.
    if store.run(component, run)?.is_some_and(|r| r.failed.is_some()) {
        return Ok(None);
    }
    let done = decisions::finished_in_order(store.runs(component)?);
    if !decisions::enough_runs(done.len(), cfg) {
        return Ok(None);
    }
    let patches = comp.semireg.num_patches();
    // Taken out while in use: an error on the way leaves the component
    // forgotten, and the next update reads it from the store.
    let mut m = match memory.take(component) {
        Some(m) if m.still_holds(store, component, patches, &done)? => m,
        _ => Remembered::new(patches),
    };
    m.read(store, component, &done)?;
    let Some(emb) = &m.emb else { return Ok(None) };
    let now = crate::store::now_secs();
    m.centroids = comp.patch_centroids();
    let verdict = decisions::judge(component, run, emb, &m.centroids, cfg, now, m.branches.as_ref())?;
    let alert = match decisions::settle(store.alert_of(component, run)?, verdict, now) {
        None => None,
        Some(Settlement::Raise(a)) => Some(store.push_alert(&a)?),
        Some(Settlement::Settle(a)) => {
            store.update_alert(&a)?;
            Some(a)
        }
        Some(Settlement::Again(a)) => Some(a),
    };
    m.running.remove(run);
    let (analysis, branches) = decisions::analyse(run, emb, cfg)?;
    // The envelopes' thresholds are simulated (a fraction of a second a
    // branch); only the branch the run joined is simulated again.
    m.envelopes = Some(decisions::envelopes(emb, &branches.labels, cfg, m.envelopes.as_ref())?);
    let b = &analysis.branches;
    for ((name, &branch), &distance) in analysis.runs.iter().zip(&b.labels).zip(&b.distance) {
        if let Some(mut rr) = store.run(component, name)? {
            if (rr.branch, rr.distance) != (Some(branch), Some(distance)) {
                (rr.branch, rr.distance) = (Some(branch), Some(distance));
                store.put_run(component, &rr)?;
            }
        }
    }
    store.put_analysis(component, &analysis)?;
    store.flush()?;
    m.branches = Some(branches);
    memory.keep(component, m);
    Ok(alert)
}

/// Judges the state `step` of running `run` of `component`, just stored,
/// against the component's branches at the same time: records where the
/// run stands now ([`Store::put_live`]) and raises the run's early alert
/// the first time `analysis.early_states` states in a row lie outside
/// every branch ([`Running`]). Nothing before the component's first
/// analysis, for a run judged at its end already or failed, or with early
/// alerts off.
///
/// What the analyst remembers of the component (the envelopes of its last
/// update, each running run's states so far) makes a state cost one
/// judgement; without it (a restart, or the component dropped from
/// memory) the finished runs are read again and the envelopes rebuilt
/// from the stored analysis, and a run not followed yet is judged from
/// all its stored states. Judging again finds the departure a kill
/// interrupted; the alert stored for the run keeps it from being raised
/// twice. States may come in any order ([`crate::analysis::Follow`]).
pub fn follow_with(
    store: &Store,
    memory: &mut Memory,
    component: &str,
    run: &str,
    step: u64,
    cfg: &config::Analysis,
) -> Result<Option<Alert>, UpdateError> {
    if cfg.early_states == 0 {
        return Ok(None);
    }
    match store.run(component, run)? {
        Some(r) if r.failed.is_none() => {}
        _ => return Ok(None),
    }
    let mut m = match memory.take(component) {
        Some(m) if m.envelopes.is_some() => m,
        _ => match recall(store, component, cfg)? {
            Some(m) => m,
            None => return Ok(None),
        },
    };
    // Judged at its end already. A run marked finished but not judged yet
    // is still followed: the analyst may lag behind the pipeline (an
    // analysis of seconds), and the states it has not judged came before
    // the run's end.
    if m.runs.iter().any(|(name, _)| name == run) {
        memory.keep(component, m);
        return Ok(None);
    }
    let env = m.envelopes.as_ref().expect("recalled with envelopes");
    let now = crate::store::now_secs();
    let mut raised = None;
    match m.running.get_mut(run) {
        Some(r) => {
            if let Some(rec) = store.step(component, run, step)? {
                raised = r.push(component, run, env, step, &rec, &m.centroids, now);
            }
        }
        None => {
            let mut r = Running::new(cfg, env);
            for (k, rec) in store.steps(component, run)? {
                raised = raised.or(r.push(component, run, env, k, &rec, &m.centroids, now));
            }
            m.running.insert(run.to_string(), r);
        }
    }
    let r = &m.running[run];
    if let Some(live) = r.live() {
        tracing::debug!(%component, %run, step, states = live.states, distance = live.distance, threshold = live.threshold, outside = live.outside, "judged a running run's state");
        store.put_live(component, run, &live)?;
    }
    let alert = match raised {
        Some(a) if store.alert_of(component, run)?.is_none() => Some(store.push_alert(&a)?),
        _ => None,
    };
    // On disk before it is sent out; where the run stands need not be (a
    // restart judges its states again).
    if alert.is_some() {
        store.flush()?;
    }
    memory.keep(component, m);
    Ok(alert)
}

/// What an update would remember of `component`, read from the store: its
/// finished runs' latents, and the envelopes of the branches the stored
/// analysis gives them. None before an analysis of exactly those runs.
fn recall(store: &Store, component: &str, cfg: &config::Analysis) -> Result<Option<Remembered>, UpdateError> {
    // The cheap refusals first: until the component's first analysis, and
    // while a finished run waits for its update, every state comes here.
    let Some(analysis) = store.analysis(component)? else { return Ok(None) };
    let done = decisions::finished_in_order(store.runs(component)?);
    // The runs an analysis takes: finished, with steps (keys only).
    let mut analysable = Vec::with_capacity(done.len());
    for r in &done {
        if store.count_steps(component, &r.name)? > 0 {
            analysable.push(&r.name);
        }
    }
    if analysable.into_iter().ne(analysis.runs.iter()) {
        return Ok(None);
    }
    let Some(rec) = store.component(component)? else { return Ok(None) };
    let comp = rec.to_component()?;
    let mut m = Remembered::new(comp.semireg.num_patches());
    m.read(store, component, &done)?;
    let Some(emb) = &m.emb else { return Ok(None) };
    m.envelopes = Some(decisions::envelopes(emb, &analysis.branches.labels, cfg, None)?);
    m.centroids = comp.patch_centroids();
    Ok(Some(m))
}

/// What the analyst keeps of components between their updates, bounded
/// by `analysis.memory_mb` of latents over all of them: the component
/// updated longest ago is dropped first, and one larger than the whole
/// bound is not kept. Dropped or not, the next update's answers are the
/// same; a dropped component costs reading its latents again.
pub struct Memory {
    /// Latent values (f32) all components may hold together.
    budget: usize,
    /// Counts updates, to find the component updated longest ago.
    clock: u64,
    components: std::collections::HashMap<String, Remembered>,
}

/// One component's memory: its finished runs read so far, in finishing
/// order, with the steps each had; their embeddings; and the branches of
/// the last analysis, over exactly those runs.
struct Remembered {
    patches: usize,
    runs: Vec<(String, usize)>,
    emb: Option<crate::analysis::Embeddings>,
    branches: Option<crate::analysis::Branches>,
    /// The branches over time, against which running runs are judged.
    envelopes: Option<crate::analysis::Envelopes>,
    /// The running runs followed so far.
    running: std::collections::HashMap<String, Running>,
    /// Each patch's centroid on the template, for alerts.
    centroids: Vec<[f64; 3]>,
    used: u64,
}

impl Remembered {
    fn new(patches: usize) -> Self {
        Self {
            patches,
            runs: Vec::new(),
            emb: None,
            branches: None,
            envelopes: None,
            running: Default::default(),
            centroids: Vec::new(),
            used: 0,
        }
    }

    /// Reads the steps of the runs of `done` (finished, in finishing
    /// order) after those remembered already.
    fn read(&mut self, store: &Store, component: &str, done: &[crate::store::RunRecord]) -> Result<(), UpdateError> {
        for r in &done[self.runs.len().min(done.len())..] {
            let steps = store.steps(component, &r.name)?;
            decisions::add_run(&mut self.emb, self.patches, &r.name, &steps)?;
            self.runs.push((r.name.clone(), steps.len()));
        }
        Ok(())
    }

    /// Latent values held.
    fn size(&self) -> usize {
        self.emb.as_ref().map_or(0, |e| e.num_samples() * e.width())
    }

    /// Whether what is remembered is still what the store holds: the same
    /// template size, the remembered runs the first of `done` in the same
    /// order, each with as many steps as when it was read. A new template
    /// re-encodes the steps without changing their number, which is why
    /// the analyst forgets a component when one is applied.
    fn still_holds(
        &self,
        store: &Store,
        component: &str,
        patches: usize,
        done: &[crate::store::RunRecord],
    ) -> Result<bool, StoreError> {
        if self.patches != patches || self.runs.len() > done.len() {
            return Ok(false);
        }
        for ((name, steps), r) in self.runs.iter().zip(done) {
            if name != &r.name || store.count_steps(component, name)? != *steps {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

impl Memory {
    /// A memory of at most `bytes` of latents (0: none kept).
    pub fn new(bytes: usize) -> Self {
        let budget = bytes / std::mem::size_of::<f32>();
        Self { budget, clock: 0, components: Default::default() }
    }

    /// Drops what is remembered of `component` (its latents changed).
    pub fn forget(&mut self, component: &str) {
        self.components.remove(component);
    }

    fn take(&mut self, component: &str) -> Option<Remembered> {
        self.components.remove(component)
    }

    /// Keeps `m` for `component`, dropping the components updated longest
    /// ago until all fit in the budget.
    fn keep(&mut self, component: &str, mut m: Remembered) {
        if m.size() > self.budget {
            return;
        }
        self.clock += 1;
        m.used = self.clock;
        self.components.insert(component.to_string(), m);
        while self.components.values().map(Remembered::size).sum::<usize>() > self.budget {
            let Some(oldest) = self.components.iter().min_by_key(|(_, m)| m.used).map(|(c, _)| c.clone()) else {
                break;
            };
            self.components.remove(&oldest);
        }
    }

    /// Components remembered now.
    pub fn components(&self) -> usize {
        self.components.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_api_listener_queues_a_burst_of_connections_it_has_not_accepted_yet() {
        let (listener, address) = bind("127.0.0.1:0".parse().unwrap()).unwrap();
        // Nothing accepts: every handshake must wait in the kernel's queue.
        // Past a full queue the kernel drops the SYN and the connect waits
        // a second for its retransmission, past this timeout.
        let burst: Vec<_> = (0..600)
            .map(|i| {
                std::net::TcpStream::connect_timeout(&address, Duration::from_millis(500))
                    .unwrap_or_else(|e| panic!("connection {i} of a burst of 600 not queued: {e}"))
            })
            .collect();
        assert_eq!(burst.len(), 600);
        drop(listener);
    }
}
