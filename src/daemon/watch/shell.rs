//! The watcher thread: everything that touches the outside world, and no
//! decision. It turns notify's batches, its own timers and directory scans
//! into [`Observation`]s (stating each file, classifying it with
//! [`crate::source::layout::classify`], following no link out of the
//! root), feeds them to the [`Machine`], and sends what the machine hands
//! back to the caller's channel.
//!
//! The loop, and where it stops (see [`super`] for the whole story):
//!
//! ```text
//! select! {
//!     stop disconnected   -> return              (Watcher::stop / drop)
//!     rescan tick         -> scan every root
//!     notify batch        -> observe each event   (debouncer gone -> return)
//!     poll tick           -> re-stat the files that complete by staying quiet,
//!                            look again at what could not be read
//! }
//! flush the machine; send each event, blocking while the caller's channel
//! is full, unless stop fires (return) or the receiver is gone (return)
//! ```

use super::completion::{Cause, Machine, Observation, Stat};
use super::{FailedFilter, SeenFilter, WatchEvent, WatchOptions};
use crate::source::files::link_leaving_root;
use crate::source::layout::{classify, Entry, LINK_LEAVES_ROOT};
use crossbeam::channel::{self, Receiver, Sender, TryRecvError};
use notify::event::{AccessKind, AccessMode, ModifyKind, RenameMode};
use notify::EventKind;
use notify_debouncer_full::{DebounceEventResult, DebouncedEvent};
use std::fs::Metadata;
use std::io;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

/// The watcher thread's state: everything lives here, no locks.
pub(super) struct Shell {
    machine: Machine,
    /// The finish marker's name, when runs finish by one (the layout needs it).
    marker: Option<String>,
    scan_on_start: bool,
    rescan: Option<Duration>,
    /// Canonical, sorted: the start-up scan visits them in this order.
    roots: Vec<PathBuf>,
    tx: Sender<WatchEvent>,
    /// Never receives a message; disconnects when the Watcher stops.
    stop: Receiver<()>,
    /// Set when a stop was noticed in the middle of a scan.
    halted: bool,
}

impl Shell {
    /// The thread's state; `roots` are the canonical roots, sorted.
    pub fn new(
        opts: WatchOptions,
        roots: Vec<PathBuf>,
        seen: SeenFilter,
        failed: FailedFilter,
        tx: Sender<WatchEvent>,
        stop: Receiver<()>,
    ) -> Shell {
        let marker = match &opts.finished {
            super::Finished::Marker(name) => Some(name.clone()),
            super::Finished::Timeout(_) => None,
        };
        Shell {
            machine: Machine::new(opts.completion, opts.finished, opts.debounce, seen, failed),
            marker,
            scan_on_start: opts.scan_on_start,
            rescan: opts.rescan,
            roots,
            tx,
            stop,
            halted: false,
        }
    }

    /// Whether [`WatchOptions::scan_on_start`] asks for a scan before the
    /// thread starts.
    pub fn scan_on_start(&self) -> bool {
        self.scan_on_start
    }

    /// The thread's body: until stopped, or until the debouncer or the
    /// caller's receiver is gone.
    pub fn run(mut self, raw: Receiver<DebounceEventResult>) {
        // First the start-up scan's findings.
        if self.halted || !self.flush_and_send() {
            return;
        }
        let stop = self.stop.clone();
        let ticker = channel::tick(self.machine.poll_every());
        // Files that raised no event (written from another host to a
        // network file system) are found by the periodic scan; what was
        // reported or ingested already is recognised and skipped.
        let rescan = self.rescan.map_or_else(channel::never, channel::tick);
        loop {
            crossbeam::select! {
                recv(stop) -> _ => return,
                recv(rescan) -> _ => self.rescan(Instant::now()),
                recv(raw) -> batch => match batch {
                    Ok(Ok(events)) => {
                        let now = Instant::now();
                        for event in events {
                            self.on_event(event, now);
                        }
                    }
                    Ok(Err(errors)) => {
                        for error in errors {
                            self.on_error(error);
                        }
                    }
                    // The debouncer is gone: nothing more will come.
                    Err(_) => return,
                },
                recv(ticker) -> _ => self.poll(Instant::now()),
            }
            if self.halted || !self.flush_and_send() {
                return;
            }
        }
    }

    /// Looks at every root, as at start-up.
    pub fn rescan(&mut self, now: Instant) {
        for root in self.roots.clone() {
            self.visit(&root, Cause::Scan, now);
        }
    }

    fn stopping(&mut self) -> bool {
        if matches!(self.stop.try_recv(), Err(TryRecvError::Disconnected)) {
            self.halted = true;
        }
        self.halted
    }

    /// Sends what the machine has to say. Blocks while the caller's channel
    /// is full (backpressure), but gives up at once on stop. False: stop now.
    fn flush_and_send(&mut self) -> bool {
        for event in self.machine.flush(Instant::now()) {
            crossbeam::select! {
                send(self.tx, event) -> sent => if sent.is_err() {
                    // The receiver is gone: nobody wants events any more.
                    return false;
                },
                recv(self.stop) -> _ => return false,
            }
        }
        true
    }

    fn observe(&mut self, observation: Observation, now: Instant) {
        self.machine.observe(observation, now);
    }

    fn problem(&mut self, path: &Path, kind: &'static str, message: String) {
        self.observe(Observation::Problem { path: path.to_path_buf(), kind, message }, Instant::now());
    }

    fn forget(&mut self, path: &Path) {
        self.observe(Observation::Gone(path.to_path_buf()), Instant::now());
    }

    fn unreadable(&mut self, path: &Path, message: String) {
        self.observe(Observation::Unreadable { path: path.to_path_buf(), message }, Instant::now());
    }

    fn read(&mut self, path: &Path) {
        self.observe(Observation::Read(path.to_path_buf()), Instant::now());
    }

    /// The root holding `path` (the longest, roots may nest).
    fn root_of(&self, path: &Path) -> Option<&PathBuf> {
        self.roots.iter().filter(|r| path.starts_with(r)).max_by_key(|r| r.components().count())
    }

    fn on_event(&mut self, event: DebouncedEvent, now: Instant) {
        let event = event.event;
        if event.need_rescan() {
            // Events were lost (inotify queue overflow): look at everything.
            tracing::warn!("file events were lost; rescanning the watch roots");
            self.rescan(now);
        }
        let paths = &event.paths;
        match event.kind {
            EventKind::Access(AccessKind::Close(AccessMode::Write)) => {
                paths.iter().for_each(|p| self.visit(p, Cause::Closed, now))
            }
            EventKind::Access(_) => {}
            EventKind::Create(_) => paths.iter().for_each(|p| self.visit(p, Cause::Created, now)),
            // The debouncer pairs inotify's MOVED_FROM / MOVED_TO into one
            // event: [from, to].
            EventKind::Modify(ModifyKind::Name(RenameMode::Both)) => {
                if let [from, to, ..] = paths.as_slice() {
                    self.forget(from);
                    self.visit(to, Cause::Arrived, now);
                }
            }
            EventKind::Modify(ModifyKind::Name(RenameMode::To)) => {
                paths.iter().for_each(|p| self.visit(p, Cause::Arrived, now))
            }
            EventKind::Modify(ModifyKind::Name(RenameMode::From)) => paths.iter().for_each(|p| self.forget(p)),
            // A rename the backend could not pair: whichever side exists now.
            EventKind::Modify(ModifyKind::Name(_)) => {
                for p in paths {
                    if p.exists() {
                        self.visit(p, Cause::Arrived, now);
                    } else {
                        self.forget(p);
                    }
                }
            }
            EventKind::Modify(ModifyKind::Data(_)) => paths.iter().for_each(|p| self.visit(p, Cause::Written, now)),
            EventKind::Modify(_) | EventKind::Any | EventKind::Other => {
                paths.iter().for_each(|p| self.visit(p, Cause::Modified, now))
            }
            EventKind::Remove(_) => {
                for p in paths {
                    if self.roots.contains(p) {
                        self.problem(
                            p,
                            "root removed",
                            "the watch root was removed: nothing more is found there".into(),
                        );
                    }
                    self.forget(p);
                }
            }
        }
    }

    /// A notify error is one problem line, never fatal: a scan then finds
    /// whatever it hid (a watch not set on a new directory, lost events).
    fn on_error(&mut self, error: notify::Error) {
        let path = error.paths.first().cloned().unwrap_or_else(|| self.roots[0].clone());
        tracing::warn!(path = %path.display(), "file watcher: {error}");
        self.problem(&path, "watcher error", format!("file watcher: {error}"));
        if error.paths.is_empty() {
            self.rescan(Instant::now());
        } else {
            for p in error.paths {
                self.visit(&p, Cause::Scan, Instant::now());
            }
        }
    }

    /// Where `path` sits in the layout. Only the d3plot question reads
    /// the disk.
    fn classify(&self, path: &Path, is_dir: bool) -> Option<(PathBuf, Entry)> {
        let root = self.root_of(path)?;
        let rel = path.strip_prefix(root).ok()?;
        let family_run = |run: &str| root.join(run).join(crate::source::FAMILY_BASE).is_file();
        Some((root.clone(), classify(rel, is_dir, self.marker.as_deref(), family_run)))
    }

    /// Looks at one path: scans a directory that appeared, hands a file to
    /// the machine. Paths that vanished in the meantime are dropped quietly.
    fn visit(&mut self, path: &Path, cause: Cause, now: Instant) {
        // Not followed: a link on the way that leaves the root.
        if let Some(link) = self.root_of(path).and_then(|root| link_leaving_root(root, path)) {
            self.forget(path);
            return self.problem(&link, LINK_LEAVES_ROOT, LINK_LEAVES_ROOT.into());
        }
        let meta = match std::fs::metadata(path) {
            Ok(meta) => meta,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return self.forget(path),
            Err(e) => return self.unreadable(path, format!("cannot read its metadata: {e}")),
        };
        if meta.is_dir() {
            match self.classify(path, true) {
                // A directory that appeared (created, moved in, or a scan):
                // its files may predate our watch on it, so look inside.
                Some((_, Entry::Dir)) if matches!(cause, Cause::Scan | Cause::Created | Cause::Arrived) => {
                    return self.scan_dir(path, now)
                }
                Some((root, Entry::Outside { at, why })) => {
                    self.problem(&root.join(at), why.message(), why.message().into())
                }
                _ => {}
            }
            // Read only once listed: a directory retried after an error
            // keeps its retries until a scan lists it.
            return;
        }
        self.read(path);
        if let Some(kind) = crate::mesh::io::not_regular(&meta) {
            // A FIFO or a device in a step's place is never read: reading
            // it could wait for a writer, or go on for ever (/dev/zero).
            if let Some((_, Entry::Step { .. })) = self.classify(path, false) {
                let message = format!("a {kind}, not a regular file: not read");
                self.observe(Observation::NotRegular { path: path.to_path_buf(), message }, now);
            }
            return;
        }
        if let Some((root, entry)) = self.classify(path, false) {
            let observation = Observation::File { root, path: path.to_path_buf(), entry, stat: stat(&meta), cause };
            self.observe(observation, now);
        }
    }

    fn scan_dir(&mut self, dir: &Path, now: Instant) {
        if self.stopping() {
            return;
        }
        let entries = match std::fs::read_dir(dir) {
            Ok(entries) => entries,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return self.forget(dir),
            Err(e) => return self.unreadable(dir, format!("cannot read the directory: {e}")),
        };
        let mut paths = Vec::new();
        for entry in entries {
            match entry {
                Ok(entry) => paths.push(entry.path()),
                Err(e) => return self.unreadable(dir, format!("cannot read the directory: {e}")),
            }
        }
        self.read(dir);
        paths.sort();
        // Depth is bounded by the layout: `classify` stops at component
        // directories, so symlink loops cannot make this recurse forever.
        for path in paths {
            self.visit(&path, Cause::Scan, now);
        }
    }

    /// The timer: re-reads the files that complete by staying unchanged,
    /// and looks again at the paths that could not be read when due.
    fn poll(&mut self, now: Instant) {
        for path in self.machine.to_poll() {
            let stat = match std::fs::metadata(&path) {
                Ok(meta) if meta.is_file() => Some(stat(&meta)),
                _ => None,
            };
            self.observe(Observation::Polled { path, stat }, now);
        }
        let due = self.machine.due(now);
        if due.roots {
            self.rescan(now);
        }
        for path in due.paths {
            self.visit(&path, Cause::Scan, now);
        }
    }
}

fn stat(meta: &Metadata) -> Stat {
    Stat { size: meta.len(), mtime: meta.modified().unwrap_or(SystemTime::UNIX_EPOCH) }
}
