//! Watching solver output: finds every complete timestep file under the
//! roots (`<root>/<run>/<component>/<step>.{obj,ply,vtk}`, see
//! [`crate::source::layout`], and whole-model state files
//! `<root>/<run>/<name><step>.vtk`) exactly once, says when a d3plot
//! family (`<root>/<run>/d3plot…`) or its solver log changed
//! ([`WatchEvent::Family`]: which of its states are complete is the
//! reader's rule, applied by the pipeline), and says when a run is
//! finished.
//!
//! A [`Watcher`] owns a notify debouncer (recursive watches on the roots)
//! and one thread that turns file-system events into [`WatchEvent`]s on a
//! bounded channel given by the caller.
//!
//! # Layout of this module
//!
//! - `completion.rs`, the decisions: when a file is complete, when a run
//!   is finished, which step was sent already, which root owns a run name,
//!   which problem was told. A state machine with no I/O, no thread and no
//!   clock: observations (a file with its size and mtime, a path gone, a
//!   problem) and instants in, [`WatchEvent`]s out. Its tests are the
//!   rules below, without a file system.
//! - `shell.rs`, the watcher thread: all the I/O and no decision. notify's
//!   events, the poll and rescan timers and directory scans become
//!   observations (each file stated, placed by
//!   [`crate::source::layout::classify`], no link out of the root
//!   followed); what the machine hands back is sent.
//! - this file: the public types, [`Watcher::start`] and [`Watcher::stop`].
//!   `tests.rs` drives the whole watcher on a real file system.
//!
//! # When is a file complete?
//!
//! An event says that *something* happened to a file, not that its writer
//! is done. Debouncing alone is unsafe: a solver that pauses longer than the
//! debounce window in the middle of a file produces a quiet window
//! mid-file, and a debounce-only watcher would hand a half-written mesh to
//! the pipeline. So completeness is a rule of its own ([`Completion`]):
//!
//! - [`Completion::Rename`]: writers publish a file by renaming it into its
//!   final name (`.step-3.obj.tmp` → `step-3.obj`), or write it in place
//!   and close it (`cp`, many solvers). A final name that arrives by rename,
//!   or gets a close-after-write, is complete. Temporary names are never
//!   steps. Files found by a directory scan (at start-up, or in a directory
//!   that appeared later) may have had their events before we watched:
//!   they count as complete once they have been seen unchanged for three
//!   debounce windows (or are closed or renamed first). That is long enough
//!   for any event about a write in progress to arrive first, and such an
//!   event (created here, data written) makes the file wait for its close:
//!   a file caught mid-write by a scan is not reported on the spot.
//! - [`Completion::Settle`]: for writers that do neither, a file is complete
//!   when its size and mtime have not changed for the settle time, polled
//!   from the watcher thread.
//!
//! In both modes an empty file is never complete.
//!
//! # Exactly once
//!
//! A step is identified by its [`StepKey`]. The caller's [`SeenFilter`]
//! (the daemon's store) answers "already ingested?", so a restart does not
//! ingest again; within one process the watcher keeps its own set, and a
//! file that changes after it was reported gives a [`WatchEvent::Problem`],
//! never a second [`WatchEvent::Step`].
//!
//! # Order
//!
//! Steps are sent when they become complete. Steps that become complete
//! together (one scan, one batch of events, one poll) are sent in key order
//! (root, run, component, step); a solver writes its steps in order, so in
//! practice each (run, component) arrives in step order. A run's
//! [`WatchEvent::RunFinished`] comes after the steps of that run that were
//! complete by then.
//!
//! # Run names are unique across roots
//!
//! The store files a step by (component, run, step): the root is not part
//! of a run's identity there. So a run name belongs to the first root it
//! is found under (at the start-up scan the roots are visited in sorted
//! order of their canonical paths; later, whichever root shows it first),
//! for the life of the process. A run directory of the same name under
//! another root is never ingested: the watcher sends no step, family or
//! finish of it, and one [`WatchEvent::Refused`] naming both roots, which
//! the daemon records as a failure (`/failures`) instead of dropping the
//! run's data as duplicates.
//!
//! # Symbolic links
//!
//! A link (to a file or a directory) whose target, every link resolved,
//! lies inside its root is followed like what it points to. A link that
//! leaves its root is not followed: its target is never read, nothing
//! under it is reported, and one [`WatchEvent::Problem`] says
//! "symlink leaves the watch root: not followed" for the link (at the
//! scans and for file events alike). `cosma analyze` follows the same rule
//! ([`crate::source::files`]).
//!
//! # Shutdown
//!
//! [`Watcher::stop`] (or dropping the [`Watcher`]) drops the only sender of
//! a channel that never carries a message: its disconnection is the stop
//! signal. The thread looks for it in three places, so it is never stuck:
//! its main `select!` (waiting for events or a timer), the `select!` of
//! every send to the caller (blocked on a full channel), and between the
//! directories of a scan. It then returns, dropping the caller's sender
//! and the receiver of notify's batches; `stop` joins it, and only then
//! stops the debouncer, whose thread may have been blocked handing us a
//! batch and now fails at once. When `stop` returns nothing of the watcher
//! runs, and the caller's channel disconnects once its own senders are
//! gone. The thread also ends when the caller's receiver is dropped
//! (nobody wants events) or notify's side hangs up.
//!
//! # Backpressure
//!
//! Nothing queues per event without bound. The caller's channel is
//! bounded: when the pipeline is slow the thread blocks on `send` and reads
//! no more events. notify's debouncer then fills the `RAW_CAPACITY`
//! batches between us and blocks handing over the next one, while its
//! cache keeps one entry per changed path, however many events the path
//! gets. Should events be lost anyway (the kernel's inotify queue
//! overflowing), notify says so and the thread rescans the roots; every
//! finding is checked against what was sent, so a rescan sends nothing
//! twice.
//!
//! # Failed files
//!
//! A step file the daemon failed to ingest before (its [`FailedFilter`]:
//! the store's failure records, with the size and mtime the file had
//! then) is not sent again while it is unchanged, at the start-up scan
//! and at rescans: it stays listed in `/failures`. Once its size or mtime
//! changes it is sent as a new file. A file whose read failed in the file
//! system (the failure records no size then) is tried again.
//!
//! # Errors
//!
//! Only starting can fail ([`WatchError`]: no roots, a root missing or not
//! a directory, a zero duration, a bad marker name, notify or the thread
//! not starting); nothing is running then. Once running, nothing is fatal,
//! and each error is one [`WatchEvent::Problem`] per path and kind, never
//! repeated: an unreadable file or directory (looked at again after 1 s,
//! then twice as long each time up to 30 s, until it is read: a transient
//! error, too many open files or a permission denied for a moment, never
//! hides its files for good; the recovery is logged), a link leaving the root, a
//! file outside the layout, a removed root, an error from notify (then the
//! path it names, or every root, is scanned again, since the error may
//! have hidden files). A run name taken by another root is a
//! [`WatchEvent::Refused`], which the daemon records as a failure. A
//! panic of the thread is logged by `stop`.

mod completion;
mod shell;
#[cfg(test)]
mod tests;

/// The events of `events` that concern `run`, with the events of no run
/// (problems, refusals) kept: what the ordering tests of the machine and of
/// the shell look at.
#[cfg(test)]
fn for_run<'a>(events: &'a [WatchEvent], run: &str) -> Vec<&'a WatchEvent> {
    events
        .iter()
        .filter(|e| match e {
            WatchEvent::Step(s) => s.run == run,
            WatchEvent::RunFinished { run: r, .. } => r == run,
            _ => true,
        })
        .collect()
}

use crossbeam::channel::{self, Sender};
use notify::{EventKindMask, RecommendedWatcher, RecursiveMode};
use notify_debouncer_full::{new_debouncer_opt, DebounceEventResult, Debouncer, RecommendedCache};
use shell::Shell;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

/// How a file counts as complete (see the module doc for why).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Completion {
    /// Complete when it appears under its final name by a rename, when it
    /// is closed after writing, or when a scan found it and it stayed
    /// unchanged for three debounce windows (and no event showed a writer).
    Rename,
    /// Complete when its size and mtime have not changed for this long.
    Settle(Duration),
}

/// How a run counts as finished.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Finished {
    /// The solver writes a file of this name in the run directory
    /// (`<root>/<run>/<name>`) when it is done.
    Marker(String),
    /// No new step of the run for this long.
    Timeout(Duration),
}

/// What to watch and how.
#[derive(Debug, Clone)]
pub struct WatchOptions {
    /// Directories holding runs (`<root>/<run>/<component>/<step>.obj`).
    pub roots: Vec<PathBuf>,
    /// When a timestep file is complete.
    pub completion: Completion,
    /// How a run is judged finished: its marker file appears, or no new step
    /// comes for a while.
    pub finished: Finished,
    /// The notify debounce window; in [`Completion::Rename`] mode a file
    /// found by a scan must stay unchanged for three of them.
    pub debounce: Duration,
    /// Scan the roots in [`Watcher::start`], so files written while the
    /// daemon was down are found.
    pub scan_on_start: bool,
    /// Scan them again this often: writes from other hosts to a network
    /// file system raise no events here.
    pub rescan: Option<Duration>,
}

/// One timestep of one component of one run, as the store knows it.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct StepKey {
    /// The watch root (canonical path).
    pub root: PathBuf,
    /// The run directory's name.
    pub run: String,
    /// The component directory's name.
    pub component: String,
    /// The number in the file name (for a d3plot state, its index from 0).
    pub step: u64,
}

/// A complete timestep file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepEvent {
    /// The timestep file, under `root` (for a d3plot state, which the
    /// pipeline makes, its family's first file).
    pub path: PathBuf,
    /// The watch root it is under (canonical path).
    pub root: PathBuf,
    /// The run directory's name.
    pub run: String,
    /// The component directory's name.
    pub component: String,
    /// The number in the file name (for a d3plot state, its index from 0).
    pub step: u64,
    /// Its size in bytes when it was found complete.
    pub size: u64,
    /// Its modification time when it was found complete.
    pub mtime: SystemTime,
}

impl StepEvent {
    /// The key the store files this step under.
    pub fn key(&self) -> StepKey {
        StepKey { root: self.root.clone(), run: self.run.clone(), component: self.component.clone(), step: self.step }
    }
}

/// What the watcher reports, in order per (run, component).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WatchEvent {
    /// A complete timestep file.
    Step(StepEvent),
    /// A run is finished (marker file appeared, or no new step for the
    /// timeout). Once per process and finishing: a step of the run after
    /// this comes with a Problem line, and the run finishes again by the
    /// same rule. Not remembered across restarts (the seen filter covers
    /// steps only), so the store should take it as idempotent.
    RunFinished {
        /// The watch root (canonical path).
        root: PathBuf,
        /// The run directory's name.
        run: String,
    },
    /// The d3plot family of a run (or its solver log) changed: new states
    /// may be complete. Sent once per batch of file events, for the
    /// pipeline to read the family's new states (the watcher does not
    /// parse d3plot files; completeness of a state is the reader's rule).
    Family {
        /// The watch root (canonical path).
        root: PathBuf,
        /// The run directory's name.
        run: String,
        /// The run directory's path, `root` joined with `run`.
        dir: PathBuf,
    },
    /// Something odd the operator should see (a file with no step number,
    /// an unreadable directory, a step file that changed after it was
    /// reported complete, ...): one line, never fatal.
    Problem {
        /// The file or directory concerned.
        path: PathBuf,
        /// What is wrong, one line.
        message: String,
    },
    /// Files that are in the layout but will not be ingested, and must be
    /// recorded as a failure, not only logged: a run directory whose name
    /// already belongs to a run under another root (see the module doc),
    /// a FIFO or device in a step's place. Once per path and process.
    Refused {
        /// The run directory that is not ingested.
        path: PathBuf,
        /// Why, naming both roots, one line.
        message: String,
    },
}

/// "Already ingested?": the watcher never sends a [`WatchEvent::Step`] for a
/// key this answers true for. Called from the watcher thread, at most once
/// per file it finds (and again if the file is removed and comes back).
pub type SeenFilter = Arc<dyn Fn(&StepKey) -> bool + Send + Sync>;

/// A [`SeenFilter`] for a fresh store: nothing ingested yet.
pub fn nothing_seen() -> SeenFilter {
    Arc::new(|_| false)
}

/// "Failed before with this size and modification time?" (the daemon's
/// recorded failures): a step file it answers true for, called with the
/// size and mtime it completed with, is not sent, and is sent once it
/// changes. Called from the watcher thread when a step file completes, and
/// when a file that was sent changes (with the size and mtime it was sent
/// with: a file that failed as it was sent is tried again once changed).
pub type FailedFilter = Arc<dyn Fn(&Path, u64, SystemTime) -> bool + Send + Sync>;

/// A [`FailedFilter`] for a fresh store: nothing failed yet.
pub fn nothing_failed() -> FailedFilter {
    Arc::new(|_, _, _| false)
}

/// Why watching cannot start.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    /// [`WatchOptions::roots`] is empty.
    #[error("no watch roots given")]
    NoRoots,
    /// A root cannot be resolved (most often: it does not exist).
    #[error("watch root {}: {source}", root.display())]
    Root {
        /// The root as given in [`WatchOptions::roots`], not canonical.
        root: PathBuf,
        /// What the file system said.
        source: io::Error,
    },
    /// A root is a file, not a directory.
    #[error("watch root {} is not a directory", root.display())]
    NotADirectory {
        /// The root as given in [`WatchOptions::roots`], not canonical.
        root: PathBuf,
    },
    /// A duration in the options is zero.
    #[error("watch option {what} must be longer than zero")]
    ZeroDuration {
        /// The option's name: `debounce`, `settle` or `run timeout`.
        what: &'static str,
    },
    /// The marker name is empty or not a plain file name.
    #[error("run marker {name:?} must be a plain file name")]
    Marker {
        /// The name as given in [`Finished::Marker`].
        name: String,
    },
    /// notify could not start.
    #[error("cannot start the file watcher: {source}")]
    Notify {
        /// notify's error.
        source: notify::Error,
    },
    /// notify could not watch a root.
    #[error("cannot watch {}: {source}", root.display())]
    Watch {
        /// The root (canonical path).
        root: PathBuf,
        /// notify's error.
        source: notify::Error,
    },
    /// The watcher thread could not be started.
    #[error("cannot start the watcher thread: {source}")]
    Thread {
        /// What the OS said.
        source: io::Error,
    },
}

/// Batches of debounced events between notify's thread and ours. Small:
/// each message is a whole batch, and a full queue only makes the
/// debouncer hold its (per-path coalesced) events a little longer.
const RAW_CAPACITY: usize = 64;

/// Watches the roots until [`Watcher::stop`] (or drop).
pub struct Watcher {
    debouncer: Option<Debouncer<RecommendedWatcher, RecommendedCache>>,
    /// Dropping it disconnects the thread's stop receiver: that is the signal.
    stop: Option<Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Watcher {
    /// Starts watching; events go into `tx`. `tx` should be a *bounded*
    /// channel: when it is full the watcher thread blocks on `send` until
    /// the pipeline takes an event. That is the backpressure — a slow
    /// pipeline slows discovery down, nothing queues up without bound
    /// (notify's own events coalesce per path meanwhile). [`Watcher::stop`]
    /// still returns promptly while the thread is blocked.
    ///
    /// The watches are set up before the start-up scan (when
    /// `scan_on_start`), so a file that is completed during the scan is
    /// found by one or the other (and reported once). The scan runs here,
    /// so every file present when `start` returns is known; what it found
    /// is sent from the watcher thread, so `start` never blocks on a full
    /// channel.
    pub fn start(
        opts: WatchOptions,
        seen: SeenFilter,
        failed: FailedFilter,
        tx: Sender<WatchEvent>,
    ) -> Result<Watcher, WatchError> {
        if opts.roots.is_empty() {
            return Err(WatchError::NoRoots);
        }
        let zero = |what| Err(WatchError::ZeroDuration { what });
        if opts.debounce.is_zero() {
            return zero("debounce");
        }
        if matches!(opts.completion, Completion::Settle(d) if d.is_zero()) {
            return zero("settle");
        }
        match &opts.finished {
            Finished::Timeout(t) if t.is_zero() => return zero("run timeout"),
            Finished::Marker(name) if name.is_empty() || Path::new(name).file_name() != Some(name.as_ref()) => {
                return Err(WatchError::Marker { name: name.clone() })
            }
            _ => {}
        }
        // Canonical roots: notify reports paths under the path it watches,
        // and a root spelled two ways must give the same StepKeys (the
        // store's exactly-once across restarts depends on it).
        let mut roots = Vec::with_capacity(opts.roots.len());
        for root in &opts.roots {
            let canonical = root.canonicalize().map_err(|source| WatchError::Root { root: root.clone(), source })?;
            if !canonical.is_dir() {
                return Err(WatchError::NotADirectory { root: root.clone() });
            }
            roots.push(canonical);
        }
        roots.sort();
        roots.dedup();

        let (raw_tx, raw_rx) = channel::bounded::<DebounceEventResult>(RAW_CAPACITY);
        // `new_debouncer` drops access events; close-after-write is one of
        // our completion signals, so ask for CORE | ACCESS_CLOSE (close
        // after write only: close-after-read would flood us with the
        // pipeline's own reads).
        let config = notify_debouncer_full::Config::default().with_timeout(opts.debounce).with_notify_config(
            notify::Config::default().with_event_kinds(EventKindMask::CORE | EventKindMask::ACCESS_CLOSE),
        );
        let handler = move |batch: DebounceEventResult| {
            // Fails only once our thread is gone (stopping): nothing to do.
            let _ = raw_tx.send(batch);
        };
        let mut debouncer =
            new_debouncer_opt::<_, RecommendedWatcher, RecommendedCache>(config, handler, RecommendedCache::new())
                .map_err(|source| WatchError::Notify { source })?;
        for root in &roots {
            debouncer
                .watch(root, RecursiveMode::Recursive)
                .map_err(|source| WatchError::Watch { root: root.clone(), source })?;
        }

        let (stop_tx, stop_rx) = channel::bounded::<()>(0);
        let mut shell = Shell::new(opts, roots, seen, failed, tx, stop_rx);
        if shell.scan_on_start() {
            shell.rescan(Instant::now());
        }
        let thread = std::thread::Builder::new()
            .name("cosma-watch".into())
            .spawn(move || shell.run(raw_rx))
            .map_err(|source| WatchError::Thread { source })?;
        Ok(Watcher { debouncer: Some(debouncer), stop: Some(stop_tx), thread: Some(thread) })
    }

    /// Stops the notify watcher and the thread, and returns when they are
    /// gone. The caller's channel then disconnects (once the caller's own
    /// clones of the sender, if any, are dropped).
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        // Our thread first: it may be blocked sending to the caller, and
        // notify's thread may be blocked sending to it. Once it is gone
        // (taking its receiver with it), notify's sends fail at once and
        // its thread can be joined.
        drop(self.stop.take());
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::warn!("the watcher thread panicked");
            }
        }
        if let Some(debouncer) = self.debouncer.take() {
            debouncer.stop();
        }
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        self.shutdown();
    }
}
