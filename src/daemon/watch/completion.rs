//! Every decision of the watcher, as a state machine with no I/O: it is
//! told what the shell saw ([`Observation`]: a file with its size and
//! mtime and why we looked, a path gone, a problem) and what time it is
//! (an [`Instant`] passed in, never read from the clock), and [`flush`]
//! hands back the [`WatchEvent`]s to send, in the order the module doc of
//! [`super`] promises. It reads no file and starts no thread; the one
//! thing it calls out to is the caller's [`SeenFilter`].
//!
//! What it decides:
//!
//! - when a step file is complete ([`Completion`]): on its close or
//!   rename, after [`QUIET_WINDOWS`] debounce windows unchanged when a scan
//!   found it, or after the settle time unchanged; never while empty;
//! - that each [`StepKey`] is sent once: a key already ingested (the seen
//!   filter) or already sent is not sent again, a later change of the file
//!   or a second file for the key is a problem line;
//! - when a run is finished ([`Finished`]), and that a step after that
//!   reopens it;
//! - which root a run name belongs to, and that the same name under
//!   another root is refused once;
//! - that each problem is told once per path and kind;
//! - when a path that could not be read (a directory listing or a file's
//!   metadata failing: too many open files, permission denied for a
//!   moment) is looked at again ([`Machine::due`]): after [`RETRY_FIRST`],
//!   then twice as long each time up to [`RETRY_MAX`], until it is read,
//!   so that a transient error never hides its files for good. At most
//!   [`RETRY_PATHS`] paths are kept; past that, the roots are scanned
//!   again on the same schedule. A directory read again after an error
//!   may have lost its file-system watch for good (notify could not set
//!   it either), so from then on it is looked at every [`RETRY_MAX`];
//! - that a step file which failed before, and has not changed since (the
//!   caller's [`FailedFilter`]), is not sent again, while a changed one is.
//!
//! [`flush`]: Machine::flush

use super::{Completion, FailedFilter, Finished, SeenFilter, StepEvent, StepKey, WatchEvent};
use crate::source::layout::Entry;
use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

/// What the file system says about a file: the two facts that tell a
/// write in progress from a finished one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Stat {
    /// Size in bytes (an empty file is never complete).
    pub size: u64,
    /// Modification time from the file system; a file whose size or mtime
    /// changed is still being written.
    pub mtime: SystemTime,
}

/// Why the shell looked at a path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Cause {
    /// A directory scan found it (start-up, new directory, rescan).
    Scan,
    /// Created under this name (Rename mode: being written in place).
    Created,
    /// Renamed or moved to this name.
    Arrived,
    /// Closed after writing: in Rename mode the file is complete.
    Closed,
    /// Data written to it: a writer has it open, a close will follow.
    Written,
    /// Its metadata changed (or the backend did not say what).
    Modified,
}

/// One thing the shell saw.
#[derive(Debug, Clone)]
pub(super) enum Observation {
    /// A file at `path` under `root`, placed in the layout as `entry`,
    /// with its size and mtime now.
    File {
        /// The watch root holding it (canonical path).
        root: PathBuf,
        /// The file's path, under `root`.
        path: PathBuf,
        /// What it is ([`crate::source::layout::classify`]).
        entry: Entry,
        /// Its size and mtime when it was looked at.
        stat: Stat,
        /// Which event (or scan) made the shell look: in Rename mode it says
        /// whether the file is complete now or must wait.
        cause: Cause,
    },
    /// A file from [`Machine::to_poll`] read again: `None` when it is gone
    /// or no longer a file.
    Polled {
        /// The file read again, one [`Machine::to_poll`] gave.
        path: PathBuf,
        /// Its size and mtime now.
        stat: Option<Stat>,
    },
    /// A path (file or directory) is gone: what was waiting at or under
    /// it is forgotten.
    Gone(PathBuf),
    /// A path the shell could not read (its metadata, or a directory's
    /// listing, failed with another error than "not found"): told once,
    /// and looked at again ([`Machine::due`]) until it is read.
    Unreadable {
        /// The file or directory concerned.
        path: PathBuf,
        /// What failed, one line for the log.
        message: String,
    },
    /// A path the shell read: its metadata, and for a directory its
    /// listing. Ends the retries of the path, if it had any.
    Read(PathBuf),
    /// A file in a step's place that is never read (a FIFO, a device):
    /// recorded as a failure ([`WatchEvent::Refused`]), once per path.
    NotRegular {
        /// The file concerned.
        path: PathBuf,
        /// What it is and that it is not read, one line.
        message: String,
    },
    /// Something the operator should see, found by the shell (a link
    /// leaving the root, a directory outside the layout, a watcher
    /// error): one line per path and kind.
    Problem {
        /// The file or directory concerned.
        path: PathBuf,
        /// The kind, for telling it once.
        kind: &'static str,
        /// What is wrong, one line for the log.
        message: String,
    },
}

/// How many debounce windows a file found by a scan must stay unchanged in
/// Rename mode. An event is delivered within about 1.25 windows of
/// happening (the debounce window plus the debouncer's tick), so by three
/// windows any event about a write in progress when the scan ran (a create
/// or a write, telling us to wait for the close) has arrived with a margin
/// for a busy machine.
pub(super) const QUIET_WINDOWS: u32 = 3;

/// The problem line of a step file that arrived under its final name
/// empty.
pub(super) const EMPTY: &str = "empty file: not a timestep until it has content";

/// The kind of the problem line of a run refused for its name.
const RUN_NAME_TAKEN: &str = "run name taken by another root";

/// The kind of the problem line of a path that could not be read.
pub(super) const UNREADABLE: &str = "unreadable";

/// How long after a failed read a path is looked at again, the first time.
pub(super) const RETRY_FIRST: Duration = Duration::from_secs(1);

/// The longest wait between two looks at a path that stays unreadable:
/// an error that lasts is retried twice a minute, not given up.
pub(super) const RETRY_MAX: Duration = Duration::from_secs(30);

/// The most unreadable paths retried one by one. A flood of errors (every
/// directory failing while file descriptors are exhausted) keeps no more;
/// the paths past it are covered by a scan of every root instead.
pub(super) const RETRY_PATHS: usize = 1024;

/// When an unreadable path is looked at next.
#[derive(Debug, Clone, Copy)]
struct Retry {
    next: Instant,
    /// The wait before `next`; doubled at each look.
    delay: Duration,
    /// When it was first found unreadable, and how often looked at since:
    /// for the recovery's log line.
    since: Instant,
    looks: u32,
}

impl Retry {
    fn new(now: Instant) -> Retry {
        Retry { next: now + RETRY_FIRST, delay: RETRY_FIRST, since: now, looks: 0 }
    }

    /// Due at `now`? Then the next look is scheduled, twice as far off.
    fn take(&mut self, now: Instant) -> bool {
        if now < self.next {
            return false;
        }
        self.delay = (self.delay * 2).min(RETRY_MAX);
        self.next = now + self.delay;
        self.looks += 1;
        true
    }
}

/// What [`Machine::due`] asks the shell to look at again.
#[derive(Debug, Default, PartialEq, Eq)]
pub(super) struct Due {
    /// Paths to read again (visited as by a scan).
    pub paths: Vec<PathBuf>,
    /// Scan every root: more paths failed than [`RETRY_PATHS`].
    pub roots: bool,
}

/// What completes a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wait {
    /// Rename mode, written in place: a close after writing, or a rename.
    Close,
    /// Rename mode, found by a scan: a close, a rename, or
    /// [`QUIET_WINDOWS`] debounce windows without change.
    Quiet,
    /// Settle mode: this long without change of size and mtime.
    Settle(Duration),
}

/// A step file that is not complete yet.
#[derive(Debug)]
struct Candidate {
    key: StepKey,
    stat: Stat,
    /// When we last saw size or mtime change (or first saw the file). Our
    /// own clock, not the mtime: observed quiet is never longer than real
    /// quiet, and file-server clock skew does not matter.
    since: Instant,
    wait: Wait,
}

#[derive(Debug)]
struct RunState {
    /// Last time a step of the run completed (reported or already seen) or
    /// one of its step files changed.
    activity: Instant,
    has_steps: bool,
    marker: bool,
    finished: bool,
}

/// The watcher's state and rules (see the module doc).
pub(super) struct Machine {
    completion: Completion,
    finished: Finished,
    debounce: Duration,
    seen: SeenFilter,
    /// Step files found but not complete yet.
    candidates: BTreeMap<PathBuf, Candidate>,
    /// Keys reported, or found already ingested, with the file that gave them.
    done: HashMap<StepKey, PathBuf>,
    /// Size and mtime of each reported file then, so that a real change
    /// afterwards is told apart from a late event about the same write.
    reported: HashMap<PathBuf, Stat>,
    runs: BTreeMap<(PathBuf, String), RunState>,
    /// Which root each run name belongs to (the first it was found under).
    owners: HashMap<String, PathBuf>,
    /// Problems already sent, by path and kind: one line each, not one per event.
    problems: HashSet<(PathBuf, &'static str)>,
    /// Steps completed since the last flush; sent in key order.
    completed: Vec<StepEvent>,
    /// d3plot runs whose family or log changed since the last flush.
    families: BTreeSet<(PathBuf, String)>,
    /// Events waiting for the flush (problems as they came; the flush adds
    /// steps, families and finished runs).
    out: Vec<WatchEvent>,
    /// "Failed before, and unchanged?", asked when a step file completes.
    failed: FailedFilter,
    /// Step files that completed unchanged since they failed: not sent,
    /// with the size and mtime they failed with. A change sends them.
    skipped: HashMap<PathBuf, Stat>,
    /// Paths that could not be read, looked at again on a backoff.
    retries: BTreeMap<PathBuf, Retry>,
    /// Set when an unreadable path found [`Machine::retries`] full: every
    /// root is scanned again then.
    overflow: Option<Instant>,
    /// The wait before the next such scan: doubled at each, up to
    /// [`RETRY_MAX`], while the errors go on; reset once none is left.
    overflow_delay: Duration,
    /// Paths read again after an error, and when each is looked at next:
    /// their watch may be gone, so they are listed every [`RETRY_MAX`].
    relisted: BTreeMap<PathBuf, Instant>,
}

impl Machine {
    /// A machine that has seen nothing yet. `debounce` is the notify
    /// window (Rename mode's quiet time is [`QUIET_WINDOWS`] of them).
    pub fn new(
        completion: Completion,
        finished: Finished,
        debounce: Duration,
        seen: SeenFilter,
        failed: FailedFilter,
    ) -> Machine {
        Machine {
            completion,
            finished,
            debounce,
            seen,
            candidates: BTreeMap::new(),
            done: HashMap::new(),
            reported: HashMap::new(),
            runs: BTreeMap::new(),
            owners: HashMap::new(),
            problems: HashSet::new(),
            completed: Vec::new(),
            families: BTreeSet::new(),
            out: Vec::new(),
            failed,
            skipped: HashMap::new(),
            retries: BTreeMap::new(),
            overflow: None,
            overflow_delay: RETRY_FIRST,
            relisted: BTreeMap::new(),
        }
    }

    /// How often the machine wants polling ([`Machine::to_poll`]) and
    /// flushing: a quarter of the shortest time that matters, so each is
    /// met within 25 %.
    pub fn poll_every(&self) -> Duration {
        let mut d = match self.completion {
            Completion::Settle(d) => d,
            Completion::Rename => self.debounce,
        };
        if let Finished::Timeout(t) = self.finished {
            d = d.min(t);
        }
        (d / 4).max(Duration::from_millis(1))
    }

    /// Takes one observation made at `now`.
    pub fn observe(&mut self, observation: Observation, now: Instant) {
        match observation {
            Observation::File { root, path, entry, stat, cause } => self.on_file(root, &path, entry, stat, cause, now),
            Observation::Polled { path, stat } => self.on_polled(&path, stat, now),
            Observation::Gone(path) => {
                self.candidates.retain(|p, _| !p.starts_with(&path));
                self.skipped.retain(|p, _| !p.starts_with(&path));
                self.retries.retain(|p, _| !p.starts_with(&path));
                self.relisted.retain(|p, _| !p.starts_with(&path));
            }
            Observation::Unreadable { path, message } => self.on_unreadable(path, message, now),
            Observation::Read(path) => self.on_read(&path, now),
            Observation::Problem { path, kind, message } => self.problem(&path, kind, message),
            Observation::NotRegular { path, message } => {
                if self.problems.insert((path.clone(), "not a regular file")) {
                    self.out.push(WatchEvent::Refused { path, message });
                }
            }
        }
    }

    /// What is due for another look at `now`: each path handed out is
    /// looked at again later (twice the wait) unless it is read meanwhile.
    pub fn due(&mut self, now: Instant) -> Due {
        let mut paths: Vec<PathBuf> =
            self.retries.iter_mut().filter_map(|(p, r)| r.take(now).then(|| p.clone())).collect();
        for (path, next) in self.relisted.iter_mut() {
            if *next <= now && !self.retries.contains_key(path) {
                *next = now + RETRY_MAX;
                paths.push(path.clone());
            }
        }
        let roots = self.overflow.is_some_and(|next| next <= now);
        if roots {
            // The scan finds whatever is still unreadable, which fills the
            // retries again (and, if they are full, sets this again).
            self.overflow = None;
            self.overflow_delay = (self.overflow_delay * 2).min(RETRY_MAX);
        }
        Due { paths, roots }
    }

    fn on_unreadable(&mut self, path: PathBuf, message: String, now: Instant) {
        if !self.retries.contains_key(&path) {
            if self.retries.len() < RETRY_PATHS {
                self.retries.insert(path.clone(), Retry::new(now));
            } else if self.overflow.is_none() {
                self.overflow = Some(now + self.overflow_delay);
            }
        }
        let message = format!("{message}; looked at again until it can be read");
        if self.problems.insert((path.clone(), UNREADABLE)) {
            tracing::warn!(path = %path.display(), "{message}");
            self.out.push(WatchEvent::Problem { path, message });
        }
    }

    fn on_read(&mut self, path: &Path, now: Instant) {
        if let Some(r) = self.retries.remove(path) {
            tracing::info!(
                path = %path.display(),
                "readable again after {:.1} s and {} more looks: its files are taken now",
                now.duration_since(r.since).as_secs_f64(),
                r.looks
            );
            // Should it fail again later, that is told again.
            self.problems.remove(&(path.to_path_buf(), UNREADABLE));
            if self.relisted.len() < RETRY_PATHS {
                self.relisted.insert(path.to_path_buf(), now + RETRY_MAX);
            }
            if self.retries.is_empty() && self.overflow.is_none() {
                self.overflow_delay = RETRY_FIRST;
            }
        }
    }

    /// The files that complete by staying unchanged: the shell reads each
    /// again and answers with [`Observation::Polled`].
    pub fn to_poll(&self) -> Vec<PathBuf> {
        self.candidates.iter().filter(|(_, c)| c.wait != Wait::Close).map(|(p, _)| p.clone()).collect()
    }

    /// The events to send now: problems as they came, then the steps
    /// completed since the last flush in key order, the d3plot runs that
    /// changed, and the runs that are finished at `now`.
    pub fn flush(&mut self, now: Instant) -> Vec<WatchEvent> {
        let mut steps = std::mem::take(&mut self.completed);
        steps.sort_by(|a, b| (&a.root, &a.run, &a.component, a.step).cmp(&(&b.root, &b.run, &b.component, b.step)));
        for step in steps {
            let run = self.run_state(&step.root, &step.run, now);
            run.activity = now;
            run.has_steps = true;
            if std::mem::take(&mut run.finished) {
                // The run is open again: it finishes again by the same rule.
                let message = format!(
                    "run {} was reported finished, and then got step {} of {}",
                    step.run, step.step, step.component
                );
                self.out.push(WatchEvent::Problem { path: step.path.clone(), message });
            }
            self.out.push(WatchEvent::Step(step));
        }
        for (root, run) in std::mem::take(&mut self.families) {
            let dir = root.join(&run);
            if let Some(state) = self.runs.get_mut(&(root.clone(), run.clone())) {
                if std::mem::take(&mut state.finished) {
                    // Reported finished, then its family grew: it finishes
                    // again by the same rule once the new states are in.
                    tracing::debug!(run = %run, "d3plot run changed after it was reported finished");
                }
            }
            self.out.push(WatchEvent::Family { root, run, dir });
        }
        for ((root, name), run) in self.runs.iter_mut() {
            if run.finished {
                continue;
            }
            let finished = match &self.finished {
                // The marker says the solver is done; steps it wrote just
                // before may still be settling (or waiting for their close):
                // finish after those, so the run's last step is not late.
                Finished::Marker(_) => {
                    run.marker
                        && !self
                            .candidates
                            .values()
                            .any(|c| c.stat.size > 0 && c.key.root == *root && c.key.run == *name)
                }
                Finished::Timeout(t) => run.has_steps && now.duration_since(run.activity) >= *t,
            };
            if finished {
                run.finished = true;
                self.out.push(WatchEvent::RunFinished { root: root.clone(), run: name.clone() });
            }
        }
        std::mem::take(&mut self.out)
    }

    fn problem(&mut self, path: &Path, kind: &'static str, message: String) {
        if self.problems.insert((path.to_path_buf(), kind)) {
            tracing::debug!(path = %path.display(), "{message}");
            self.out.push(WatchEvent::Problem { path: path.to_path_buf(), message });
        }
    }

    /// Whether run `run` of `root` may be reported: its name belongs to
    /// `root` (now, if nobody had it). Else the run is refused, once.
    fn claim(&mut self, root: &Path, run: &str) -> bool {
        let owner = self.owners.entry(run.to_string()).or_insert_with(|| root.to_path_buf());
        if owner == root {
            return true;
        }
        let owner = owner.clone();
        let dir = root.join(run);
        if self.problems.insert((dir.clone(), RUN_NAME_TAKEN)) {
            let message = format!(
                "run {run} is already watched under the root {}; the run of the same name under the root {} is \
                 not ingested (a run's name must be unique across the watch roots): rename one of them",
                owner.display(),
                root.display()
            );
            tracing::warn!(path = %dir.display(), "{message}");
            self.out.push(WatchEvent::Refused { path: dir, message });
        }
        false
    }

    fn run_state(&mut self, root: &Path, run: &str, now: Instant) -> &mut RunState {
        self.runs.entry((root.to_path_buf(), run.to_string())).or_insert(RunState {
            activity: now,
            has_steps: false,
            marker: false,
            finished: false,
        })
    }

    fn on_file(&mut self, root: PathBuf, path: &Path, entry: Entry, stat: Stat, cause: Cause, now: Instant) {
        match entry {
            // A run whose name belongs to another root: refused.
            Entry::Step { run, .. } | Entry::Marker { run } | Entry::Family { run } if !self.claim(&root, &run) => {}
            Entry::Step { run, component, step } => {
                self.on_step_file(path, StepKey { root, run, component, step }, stat, cause, now)
            }
            Entry::Marker { run } => self.run_state(&root, &run, now).marker = true,
            Entry::Family { run } => {
                let state = self.run_state(&root, &run, now);
                state.activity = now;
                state.has_steps = true;
                self.families.insert((root, run));
            }
            Entry::Outside { at, why } => self.problem(&root.join(at), why.message(), why.message().into()),
            Entry::Dir | Entry::Ignored => {}
        }
    }

    /// A file in a step's place: decide whether it is complete now, later,
    /// or was dealt with before.
    fn on_step_file(&mut self, path: &Path, key: StepKey, stat: Stat, cause: Cause, now: Instant) {
        if let Some(first) = self.done.get(&key) {
            if first != path {
                let message = format!(
                    "step {} of {}/{} again: already had {}",
                    key.step,
                    key.run,
                    key.component,
                    first.display()
                );
                self.problem(path, "duplicate step", message);
            } else if let Some(&was) = self.reported.get(path) {
                // Late events about the write we reported change nothing;
                // a real change is a solver or copy problem to show, unless
                // the file failed as it was reported: then it is tried again.
                if was != stat && (self.failed)(path, was.size, was.mtime) {
                    self.done.remove(&key);
                    self.reported.remove(path);
                    return self.on_step_file(path, key, stat, cause, now);
                }
                if was != stat {
                    let message = format!(
                        "changed after it was reported complete ({} → {} bytes); the change is not ingested",
                        was.size, stat.size
                    );
                    self.problem(path, "changed after complete", message);
                }
            }
            return;
        }
        if let Some(&failed) = self.skipped.get(path) {
            if failed == stat {
                return; // Failed as it is: still in the failures, not read again.
            }
            // Changed since it failed: tried again, as a new file.
            self.skipped.remove(path);
        }
        if !self.candidates.contains_key(path) {
            if (self.seen)(&key) {
                // Ingested before a restart: never polled, never sent, but
                // it keeps the run's timeout clock going.
                let run = self.run_state(&key.root, &key.run, now);
                run.activity = now;
                run.has_steps = true;
                self.done.insert(key, path.to_path_buf());
                return;
            }
            let wait = match (self.completion, cause) {
                (Completion::Settle(d), _) => Wait::Settle(d),
                (Completion::Rename, Cause::Scan) => Wait::Quiet,
                (Completion::Rename, _) => Wait::Close,
            };
            self.run_state(&key.root, &key.run, now).activity = now;
            self.candidates.insert(path.to_path_buf(), Candidate { key, stat, since: now, wait });
        }
        self.changed(path, stat, now);
        if self.completion != Completion::Rename {
            return; // Settle: only the poll decides.
        }
        match cause {
            // The writer published it: renamed into place, or done writing.
            Cause::Arrived | Cause::Closed => self.rename_complete(path),
            // Being written in place: only its close will tell, even if a
            // scan saw it first and it looks quiet (the writer may pause).
            Cause::Created | Cause::Written => {
                if let Some(c) = self.candidates.get_mut(path) {
                    c.wait = Wait::Close;
                }
            }
            // A scan does not make a file being written in place complete.
            Cause::Scan | Cause::Modified => {}
        }
    }

    /// Records a candidate's new size and mtime; true when they differ
    /// from what was seen last (its quiet period starts again).
    fn changed(&mut self, path: &Path, stat: Stat, now: Instant) -> bool {
        let Some(c) = self.candidates.get_mut(path) else { return false };
        if c.stat == stat {
            return false;
        }
        (c.stat, c.since) = (stat, now);
        let (root, run) = (c.key.root.clone(), c.key.run.clone());
        self.run_state(&root, &run, now).activity = now;
        true
    }

    /// A candidate read again by the poll.
    fn on_polled(&mut self, path: &Path, stat: Option<Stat>, now: Instant) {
        let Some(stat) = stat else {
            // Vanished (or replaced by a directory) since it was seen.
            self.candidates.remove(path);
            return;
        };
        if self.changed(path, stat, now) {
            return; // Still being written: the quiet period starts again.
        }
        let Some(c) = self.candidates.get(path) else { return };
        let quiet = match c.wait {
            Wait::Settle(d) => d,
            Wait::Quiet => self.debounce * QUIET_WINDOWS,
            Wait::Close => return,
        };
        if now.duration_since(c.since) < quiet {
            return;
        }
        match (c.wait, c.stat.size) {
            (Wait::Quiet, _) => self.rename_complete(path),
            // Settle: an empty file may be one the solver has created and
            // not written yet; keep waiting, quietly.
            (_, 0) => {}
            _ => self.complete(path),
        }
    }

    /// Rename mode: the completion rule fired for a candidate.
    fn rename_complete(&mut self, path: &Path) {
        let Some(c) = self.candidates.get_mut(path) else { return };
        if c.stat.size == 0 {
            // An empty final name is odd; wait for a write and close.
            c.wait = Wait::Close;
            self.problem(path, EMPTY, EMPTY.into());
        } else {
            self.complete(path);
        }
    }

    /// Moves a candidate to the completed steps, with the size and mtime
    /// it was last seen with.
    fn complete(&mut self, path: &Path) {
        let Some(c) = self.candidates.remove(path) else { return };
        if (self.failed)(path, c.stat.size, c.stat.mtime) {
            tracing::info!(
                path = %path.display(),
                "failed before and unchanged since (size and modification time): not read again until it changes"
            );
            // It counts for its run's timeout as a step does.
            if let Some(run) = self.runs.get_mut(&(c.key.root.clone(), c.key.run.clone())) {
                run.has_steps = true;
            }
            self.skipped.insert(path.to_path_buf(), c.stat);
            return;
        }
        self.done.insert(c.key.clone(), path.to_path_buf());
        self.reported.insert(path.to_path_buf(), c.stat);
        let StepKey { root, run, component, step } = c.key;
        self.completed.push(StepEvent {
            path: path.to_path_buf(),
            root,
            run,
            component,
            step,
            size: c.stat.size,
            mtime: c.stat.mtime,
        });
    }
}

#[cfg(test)]
mod tests {
    //! The decisions, from hand-made observations and instants: no file
    //! system, no clock, no sleeping.

    use super::*;
    use crate::source::layout::{classify, LINK_LEAVES_ROOT};
    use std::sync::Arc;

    const DEBOUNCE: Duration = Duration::from_millis(50);

    fn never() -> Finished {
        Finished::Timeout(Duration::from_secs(3600))
    }

    fn machine(completion: Completion, finished: Finished) -> Machine {
        Machine::new(completion, finished, DEBOUNCE, super::super::nothing_seen(), super::super::nothing_failed())
    }

    fn root() -> PathBuf {
        PathBuf::from("/w")
    }

    fn stat(size: u64, mtime_s: u64) -> Stat {
        Stat { size, mtime: SystemTime::UNIX_EPOCH + Duration::from_secs(mtime_s) }
    }

    /// A file under `root` at `rel`, classified as the shell would (no run
    /// is a d3plot run unless it is called `crash`).
    fn file_under(root: &Path, rel: &str, stat: Stat, cause: Cause, marker: Option<&str>) -> Observation {
        let entry = classify(Path::new(rel), false, marker, |run| run == "crash");
        Observation::File { root: root.to_path_buf(), path: root.join(rel), entry, stat, cause }
    }

    fn file(rel: &str, stat: Stat, cause: Cause) -> Observation {
        file_under(&root(), rel, stat, cause, None)
    }

    fn ms(t0: Instant, ms: u64) -> Instant {
        t0 + Duration::from_millis(ms)
    }

    fn steps(events: &[WatchEvent]) -> Vec<(String, String, u64, u64)> {
        events
            .iter()
            .filter_map(|e| match e {
                WatchEvent::Step(s) => Some((s.run.clone(), s.component.clone(), s.step, s.size)),
                _ => None,
            })
            .collect()
    }

    fn step(run: &str, component: &str, step: u64, size: u64) -> (String, String, u64, u64) {
        (run.into(), component.into(), step, size)
    }

    fn problems(events: &[WatchEvent]) -> Vec<(PathBuf, String)> {
        events
            .iter()
            .filter_map(|e| match e {
                WatchEvent::Problem { path, message } => Some((path.clone(), message.clone())),
                _ => None,
            })
            .collect()
    }

    fn finished(events: &[WatchEvent]) -> Vec<String> {
        events
            .iter()
            .filter_map(|e| match e {
                WatchEvent::RunFinished { run, .. } => Some(run.clone()),
                _ => None,
            })
            .collect()
    }

    /// Polls every file the machine asks for with the stats in `disk`.
    fn poll(m: &mut Machine, disk: &[(&str, Stat)], now: Instant) {
        for path in m.to_poll() {
            let stat = disk.iter().find(|(rel, _)| root().join(rel) == path).map(|(_, s)| *s);
            m.observe(Observation::Polled { path, stat }, now);
        }
    }

    #[test]
    fn rename_mode_a_file_written_in_place_is_complete_at_its_close_once() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        m.observe(file("r1/rail/step-1.obj", stat(0, 1), Cause::Created), t0);
        m.observe(file("r1/rail/step-1.obj", stat(500, 2), Cause::Written), ms(t0, 10));
        // Quiet for long: still open for writing, a pause is not a close.
        poll(&mut m, &[("r1/rail/step-1.obj", stat(500, 2))], ms(t0, 5000));
        assert!(m.to_poll().is_empty(), "waits for the close, not for quiet");
        assert!(m.flush(ms(t0, 5000)).is_empty());
        m.observe(file("r1/rail/step-1.obj", stat(1000, 3), Cause::Closed), ms(t0, 5010));
        let got = m.flush(ms(t0, 5010));
        assert_eq!(steps(&got), [step("r1", "rail", 1, 1000)]);
        assert_eq!(got.len(), 1, "{got:?}");
        // A late event about the same write changes nothing.
        m.observe(file("r1/rail/step-1.obj", stat(1000, 3), Cause::Modified), ms(t0, 5020));
        m.observe(file("r1/rail/step-1.obj", stat(1000, 3), Cause::Closed), ms(t0, 5020));
        assert!(m.flush(ms(t0, 5020)).is_empty());
    }

    #[test]
    fn rename_mode_a_temporary_name_is_nothing_and_the_rename_completes() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        m.observe(file("r1/rail/.step-003.obj.tmp", stat(1000, 1), Cause::Created), t0);
        m.observe(file("r1/rail/.step-003.obj.tmp", stat(2000, 2), Cause::Closed), ms(t0, 300));
        assert!(m.flush(ms(t0, 300)).is_empty(), "a closed temporary name is not a step");
        m.observe(Observation::Gone(root().join("r1/rail/.step-003.obj.tmp")), ms(t0, 400));
        m.observe(file("r1/rail/step-003.obj", stat(2000, 2), Cause::Arrived), ms(t0, 400));
        let got = m.flush(ms(t0, 400));
        assert_eq!(steps(&got), [step("r1", "rail", 3, 2000)]);
        let WatchEvent::Step(s) = &got[0] else { panic!("{got:?}") };
        assert_eq!(
            (s.path.clone(), s.root.clone(), s.mtime),
            (root().join("r1/rail/step-003.obj"), root(), stat(0, 2).mtime)
        );
        assert_eq!(s.key(), StepKey { root: root(), run: "r1".into(), component: "rail".into(), step: 3 });
        assert!(m.flush(ms(t0, 1000)).is_empty(), "reported once");
    }

    #[test]
    fn rename_mode_a_scanned_file_completes_after_three_quiet_windows_unless_a_writer_shows() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        m.observe(file("r1/rail/step-1.obj", stat(10, 1), Cause::Scan), t0);
        m.observe(file("r1/rail/step-2.obj", stat(10, 1), Cause::Scan), t0);
        let disk = [("r1/rail/step-1.obj", stat(10, 1)), ("r1/rail/step-2.obj", stat(10, 1))];
        let almost = t0 + DEBOUNCE * QUIET_WINDOWS - Duration::from_millis(1);
        poll(&mut m, &disk, almost);
        assert!(m.flush(almost).is_empty(), "not quiet long enough");
        // An event shows a writer on step 2: it now waits for its close.
        m.observe(file("r1/rail/step-2.obj", stat(10, 1), Cause::Written), almost);
        poll(&mut m, &disk, t0 + DEBOUNCE * QUIET_WINDOWS);
        assert_eq!(steps(&m.flush(t0 + DEBOUNCE * QUIET_WINDOWS)), [step("r1", "rail", 1, 10)]);
        poll(&mut m, &disk, ms(t0, 10_000));
        assert!(m.flush(ms(t0, 10_000)).is_empty(), "step 2 waits for its close");
        m.observe(file("r1/rail/step-2.obj", stat(10, 1), Cause::Closed), ms(t0, 10_001));
        assert_eq!(steps(&m.flush(ms(t0, 10_001))), [step("r1", "rail", 2, 10)]);
    }

    #[test]
    fn rename_mode_a_scanned_file_that_grows_waits_again() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        m.observe(file("r1/rail/step-1.obj", stat(10, 1), Cause::Scan), t0);
        poll(&mut m, &[("r1/rail/step-1.obj", stat(20, 2))], ms(t0, 100));
        poll(&mut m, &[("r1/rail/step-1.obj", stat(20, 2))], ms(t0, 200));
        assert!(m.flush(ms(t0, 200)).is_empty(), "quiet since 100 ms only");
        poll(&mut m, &[("r1/rail/step-1.obj", stat(20, 2))], ms(t0, 250));
        assert_eq!(steps(&m.flush(ms(t0, 250))), [step("r1", "rail", 1, 20)]);
    }

    #[test]
    fn an_empty_file_is_never_complete() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        m.observe(file("r1/rail/step-1.obj", stat(0, 1), Cause::Arrived), t0);
        let got = m.flush(t0);
        assert_eq!(problems(&got), [(root().join("r1/rail/step-1.obj"), EMPTY.to_string())]);
        assert!(steps(&got).is_empty());
        m.observe(file("r1/rail/step-1.obj", stat(0, 1), Cause::Closed), ms(t0, 10));
        assert!(m.flush(ms(t0, 10)).is_empty(), "one line, and still no step");
        m.observe(file("r1/rail/step-1.obj", stat(5, 2), Cause::Closed), ms(t0, 20));
        assert_eq!(steps(&m.flush(ms(t0, 20))), [step("r1", "rail", 1, 5)]);

        let settle = Duration::from_millis(400);
        let mut m = machine(Completion::Settle(settle), never());
        m.observe(file("r1/rail/step-1.obj", stat(0, 1), Cause::Created), t0);
        poll(&mut m, &[("r1/rail/step-1.obj", stat(0, 1))], ms(t0, 10_000));
        let got = m.flush(ms(t0, 10_000));
        assert!(got.is_empty(), "settle mode waits quietly: {got:?}");
    }

    #[test]
    fn settle_mode_reports_after_the_settle_time_unchanged_whatever_the_events() {
        let t0 = Instant::now();
        let settle = Duration::from_millis(400);
        let mut m = machine(Completion::Settle(settle), never());
        let path = "r1/rail/step-7.vtk";
        m.observe(file(path, stat(700, 1), Cause::Created), t0);
        m.observe(file(path, stat(700, 1), Cause::Closed), ms(t0, 1));
        assert!(m.flush(ms(t0, 1)).is_empty(), "a close is not enough in settle mode");
        // The second half at 150 ms starts the settle time again.
        poll(&mut m, &[(path, stat(1000, 2))], ms(t0, 150));
        poll(&mut m, &[(path, stat(1000, 2))], ms(t0, 549));
        assert!(m.flush(ms(t0, 549)).is_empty(), "not settled yet");
        poll(&mut m, &[(path, stat(1000, 2))], ms(t0, 550));
        assert_eq!(steps(&m.flush(ms(t0, 550))), [step("r1", "rail", 7, 1000)]);
        poll(&mut m, &[(path, stat(1000, 2))], ms(t0, 5000));
        assert!(m.flush(ms(t0, 5000)).is_empty(), "reported once");
    }

    #[test]
    fn a_file_gone_before_it_completes_is_forgotten() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        m.observe(file("r1/rail/step-1.obj", stat(10, 1), Cause::Scan), t0);
        m.observe(file("r1/rail/step-2.obj", stat(10, 1), Cause::Scan), t0);
        m.observe(Observation::Gone(root().join("r1/rail")), ms(t0, 10));
        assert!(m.to_poll().is_empty());
        m.observe(file("r1/beam/step-1.obj", stat(10, 1), Cause::Scan), t0);
        poll(&mut m, &[], ms(t0, 1000));
        assert!(m.to_poll().is_empty(), "vanished when polled");
        assert!(m.flush(ms(t0, 1000)).is_empty());
    }

    #[test]
    fn steps_complete_together_go_out_in_key_order() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        for rel in ["r1/rail/step-10.obj", "r1/rail/step-2.obj", "r1/rail/step-1.obj", "r0/beam/0.ply"] {
            m.observe(file(rel, stat(3, 1), Cause::Arrived), t0);
        }
        let got = m.flush(t0);
        let want =
            [step("r0", "beam", 0, 3), step("r1", "rail", 1, 3), step("r1", "rail", 2, 3), step("r1", "rail", 10, 3)];
        assert_eq!(steps(&got), want);
    }

    #[test]
    fn seen_steps_are_not_sent_and_a_change_after_a_report_is_a_problem() {
        let t0 = Instant::now();
        let seen: SeenFilter = Arc::new(|k: &StepKey| k.step <= 1);
        let mut m = Machine::new(Completion::Rename, never(), DEBOUNCE, seen, super::super::nothing_failed());
        for step in 0..3 {
            m.observe(file(&format!("r1/rail/step-{step}.obj"), stat(4, 1), Cause::Arrived), t0);
        }
        assert_eq!(steps(&m.flush(t0)), [step("r1", "rail", 2, 4)]);
        assert!(m.to_poll().is_empty(), "seen steps are never polled");
        m.observe(file("r1/rail/step-2.obj", stat(8, 2), Cause::Closed), ms(t0, 10));
        let got = m.flush(ms(t0, 10));
        assert!(steps(&got).is_empty(), "{got:?}");
        let p = problems(&got);
        assert_eq!(p.len(), 1, "{got:?}");
        assert!(p[0].1.contains("changed after it was reported") && p[0].1.contains("4 → 8 bytes"), "{p:?}");
        // A second file for a step already had.
        m.observe(file("r1/rail/step-02.obj", stat(4, 1), Cause::Arrived), ms(t0, 20));
        let p = problems(&m.flush(ms(t0, 20)));
        assert_eq!(p.len(), 1);
        assert!(p[0].1.contains("step 2 of r1/rail again: already had"), "{p:?}");
    }

    #[test]
    fn a_seen_step_keeps_its_run_s_timeout_clock() {
        let t0 = Instant::now();
        let seen: SeenFilter = Arc::new(|_: &StepKey| true);
        let mut m = Machine::new(
            Completion::Rename,
            Finished::Timeout(Duration::from_millis(300)),
            DEBOUNCE,
            seen,
            super::super::nothing_failed(),
        );
        m.observe(file("r1/rail/step-0.obj", stat(4, 1), Cause::Scan), t0);
        assert!(m.flush(ms(t0, 299)).is_empty());
        assert_eq!(finished(&m.flush(ms(t0, 300))), ["r1"]);
    }

    #[test]
    fn a_marker_finishes_its_run_after_the_steps_still_settling() {
        let t0 = Instant::now();
        let settle = Duration::from_millis(200);
        let mut m = machine(Completion::Settle(settle), Finished::Marker("DONE".into()));
        let obs = |rel: &str, size| file_under(&root(), rel, stat(size, 1), Cause::Closed, Some("DONE"));
        m.observe(obs("r1/rail/step-0.obj", 4), t0);
        m.observe(obs("r1/rail/step-1.obj", 3), t0);
        m.observe(obs("r1/DONE", 0), ms(t0, 1));
        m.observe(obs("r2/rail/step-0.obj", 9), ms(t0, 1));
        assert!(m.flush(ms(t0, 1)).is_empty(), "the marker waits for the run's steps");
        let disk = [
            ("r1/rail/step-0.obj", stat(4, 1)),
            ("r1/rail/step-1.obj", stat(3, 1)),
            ("r2/rail/step-0.obj", stat(9, 1)),
        ];
        poll(&mut m, &disk, ms(t0, 200));
        let got = m.flush(ms(t0, 200));
        let r1 = super::super::for_run(&got, "r1");
        assert_eq!(r1.len(), 3, "{got:?}");
        assert!(matches!(r1[2], WatchEvent::RunFinished { root: r, run } if *r == root() && run == "r1"), "{got:?}");
        assert_eq!(finished(&got), ["r1"], "r2 has no marker");
        assert!(finished(&m.flush(ms(t0, 10_000))).is_empty(), "once");
    }

    #[test]
    fn a_timeout_finishes_a_run_and_a_late_step_reopens_it() {
        let t0 = Instant::now();
        let timeout = Duration::from_millis(300);
        let mut m = machine(Completion::Rename, Finished::Timeout(timeout));
        m.observe(file("r1/rail/step-0.obj", stat(4, 1), Cause::Arrived), t0);
        assert_eq!(steps(&m.flush(t0)), [step("r1", "rail", 0, 4)]);
        assert!(m.flush(ms(t0, 299)).is_empty());
        let got = m.flush(ms(t0, 300));
        assert_eq!(got, [WatchEvent::RunFinished { root: root(), run: "r1".into() }]);
        assert!(m.flush(ms(t0, 5000)).is_empty(), "once");

        m.observe(file("r1/rail/step-1.obj", stat(3, 2), Cause::Arrived), ms(t0, 6000));
        let got = m.flush(ms(t0, 6000));
        assert_eq!(got.len(), 2, "{got:?}");
        assert!(
            matches!(&got[0], WatchEvent::Problem { message, .. } if message == "run r1 was reported finished, and then got step 1 of rail"),
            "{got:?}"
        );
        assert_eq!(steps(&got), [step("r1", "rail", 1, 3)]);
        assert_eq!(finished(&m.flush(ms(t0, 6300))), ["r1"], "finishes again by the same rule");
    }

    #[test]
    fn a_run_without_steps_never_times_out() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, Finished::Timeout(Duration::from_millis(300)));
        m.observe(file("r1/rail/step-0.obj", stat(0, 1), Cause::Created), t0);
        assert!(m.flush(ms(t0, 10_000)).is_empty());
    }

    #[test]
    fn a_d3plot_family_says_changed_once_per_flush_and_finishes_by_timeout() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, Finished::Timeout(Duration::from_millis(300)));
        m.observe(file("crash/d3plot", stat(100, 1), Cause::Scan), t0);
        m.observe(file("crash/d3plot01", stat(100, 1), Cause::Closed), t0);
        m.observe(file("crash/d3hsp", stat(100, 1), Cause::Written), t0);
        m.observe(file("crash/d3thdt", stat(100, 1), Cause::Written), t0);
        let family = WatchEvent::Family { root: root(), run: "crash".into(), dir: root().join("crash") };
        assert_eq!(m.flush(t0), std::slice::from_ref(&family));
        assert!(m.to_poll().is_empty(), "family files are the reader's business");
        let done = WatchEvent::RunFinished { root: root(), run: "crash".into() };
        assert_eq!(m.flush(ms(t0, 300)), std::slice::from_ref(&done));
        // It grows after it was finished: it finishes again.
        m.observe(file("crash/d3plot02", stat(100, 2), Cause::Closed), ms(t0, 1000));
        assert_eq!(m.flush(ms(t0, 1000)), [family]);
        assert_eq!(m.flush(ms(t0, 1300)), [done]);
    }

    #[test]
    fn files_outside_the_layout_are_one_problem_each() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        for rel in ["stray.obj", "r1/log.txt", "r1/rail/notes.txt", "r1/rail/sub/step-1.obj", "r1/rail/sub/step-2.obj"]
        {
            m.observe(file(rel, stat(1, 1), Cause::Scan), t0);
        }
        m.observe(file("r1/rail/rest.obj", stat(1, 1), Cause::Created), t0);
        m.observe(file("r1/rail/rest.obj", stat(2, 2), Cause::Closed), ms(t0, 10));
        let mut p = problems(&m.flush(ms(t0, 10)));
        p.sort();
        let want = [
            ("r1/log.txt", "a file directly in a run directory is not in the layout <run>/<component>/<step>.{obj,ply,vtk}, <run>/d3plot or <run>/<name><step>.vtk"),
            ("r1/rail/notes.txt", "not a mesh file (.obj, .ply, .vtk): not a timestep"),
            ("r1/rail/rest.obj", "no step number in the file name: not a timestep"),
            ("r1/rail/sub", "a directory inside a component is not in the layout <run>/<component>/<step>.{obj,ply,vtk}"),
            ("stray.obj", "a file directly in a watch root is not in the layout <run>/<component>/<step>.{obj,ply,vtk}"),
        ]
        .map(|(rel, m)| (root().join(rel), m.to_string()));
        assert_eq!(p, want);
        assert!(m.to_poll().is_empty());
        // The shell's own problems are told once too.
        for _ in 0..2 {
            let link = Observation::Problem {
                path: root().join("r9"),
                kind: LINK_LEAVES_ROOT,
                message: LINK_LEAVES_ROOT.into(),
            };
            m.observe(link, ms(t0, 20));
        }
        assert_eq!(problems(&m.flush(ms(t0, 20))), [(root().join("r9"), LINK_LEAVES_ROOT.to_string())]);
    }

    #[test]
    fn a_fifo_in_a_steps_place_is_refused_once_as_a_failure() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, Finished::Marker("DONE".into()));
        let fifo = root().join("r1/rail/step-005.obj");
        let seen = Observation::NotRegular { path: fifo.clone(), message: "a FIFO (named pipe), not read".into() };
        m.observe(seen, t0);
        m.observe(Observation::NotRegular { path: fifo.clone(), message: "again".into() }, ms(t0, 5));
        let got = m.flush(ms(t0, 10));
        let refused: Vec<_> = got
            .iter()
            .filter_map(|e| if let WatchEvent::Refused { path, message } = e { Some((path, message)) } else { None })
            .collect();
        assert_eq!(refused, [(&fifo, &"a FIFO (named pipe), not read".to_string())], "{got:?}");
        assert!(problems(&got).is_empty());
    }

    #[test]
    fn a_run_name_belongs_to_the_first_root_and_is_refused_once_under_another() {
        let t0 = Instant::now();
        let (a, b) = (PathBuf::from("/a"), PathBuf::from("/b"));
        let mut m = machine(Completion::Rename, Finished::Marker("DONE".into()));
        let obs = |root: &Path, rel: &str| file_under(root, rel, stat(3, 1), Cause::Arrived, Some("DONE"));
        m.observe(obs(&a, "r1/rail/step-1.obj"), t0);
        m.observe(obs(&b, "r1/rail/step-1.obj"), t0);
        m.observe(obs(&b, "r2/rail/step-1.obj"), t0);
        m.observe(obs(&b, "r1/rail/step-2.obj"), t0);
        m.observe(obs(&b, "r1/DONE"), t0);
        m.observe(obs(&b, "crash/d3plot"), t0);
        m.observe(obs(&a, "crash/d3plot"), t0);
        let got = m.flush(t0);
        let mut ids: Vec<_> = got
            .iter()
            .filter_map(|e| match e {
                WatchEvent::Step(s) => Some((s.root.clone(), s.run.clone())),
                _ => None,
            })
            .collect();
        ids.sort();
        assert_eq!(ids, [(a.clone(), "r1".to_string()), (b.clone(), "r2".to_string())], "{got:?}");
        let refused: Vec<_> = got
            .iter()
            .filter_map(|e| if let WatchEvent::Refused { path, message } = e { Some((path, message)) } else { None })
            .collect();
        assert_eq!(refused.len(), 2, "one per run directory: {got:?}");
        assert_eq!(refused[0].0, &b.join("r1"));
        assert!(refused[0].1.contains("/a") && refused[0].1.contains("/b"), "{}", refused[0].1);
        assert_eq!(refused[1].0, &a.join("crash"));
        assert!(finished(&got).is_empty(), "the refused run's marker does not finish anything: {got:?}");
        let families: Vec<_> = got.iter().filter(|e| matches!(e, WatchEvent::Family { .. })).collect();
        assert_eq!(families, [&WatchEvent::Family { root: b.clone(), run: "crash".into(), dir: b.join("crash") }]);
    }

    fn unreadable(rel: &str) -> Observation {
        Observation::Unreadable {
            path: root().join(rel),
            message: "cannot read the directory: Too many open files".into(),
        }
    }

    #[test]
    fn an_unreadable_directory_is_looked_at_again_with_backoff_until_it_is_read() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        m.observe(unreadable("r1"), t0);
        let p = problems(&m.flush(t0));
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].1, "cannot read the directory: Too many open files; looked at again until it can be read");
        // 1 s, then 2, 4, 8, 16 and 30 s apart, 30 s at most.
        let mut looks = Vec::new();
        for tick in (0..=120_000).step_by(250) {
            if m.due(ms(t0, tick)).paths == [root().join("r1")] {
                looks.push(tick);
                // Still failing: no second line.
                m.observe(unreadable("r1"), ms(t0, tick));
            }
        }
        assert_eq!(looks, [1000, 3000, 7000, 15_000, 31_000, 61_000, 91_000]);
        assert!(m.flush(ms(t0, 120_000)).is_empty(), "told once");
        m.observe(Observation::Read(root().join("r1")), ms(t0, 120_000));
        assert_eq!(m.due(ms(t0, 149_999)), Due::default(), "read: no more retries");
        // Its watch may be lost: listed every 30 s from now on.
        assert_eq!(m.due(ms(t0, 150_000)).paths, [root().join("r1")]);
        assert_eq!(m.due(ms(t0, 179_999)), Due::default());
        assert_eq!(m.due(ms(t0, 180_000)).paths, [root().join("r1")]);
        // Failing again later is told again, and retried from 1 s.
        m.observe(unreadable("r1"), ms(t0, 2_000_000));
        assert_eq!(problems(&m.flush(ms(t0, 2_000_000))).len(), 1);
        assert_eq!(m.due(ms(t0, 2_001_000)).paths, [root().join("r1")], "once, not once per list");
        // A path gone is not looked for.
        m.observe(Observation::Gone(root().join("r1")), ms(t0, 2_001_000));
        assert_eq!(m.due(ms(t0, 3_000_000)), Due::default());
    }

    #[test]
    fn more_unreadable_paths_than_are_kept_make_the_roots_scanned_again() {
        let t0 = Instant::now();
        let mut m = machine(Completion::Rename, never());
        for i in 0..RETRY_PATHS + 5 {
            m.observe(unreadable(&format!("r{i}")), t0);
        }
        let due = m.due(ms(t0, 1000));
        assert_eq!((due.paths.len(), due.roots), (RETRY_PATHS, true));
        assert!(!m.due(ms(t0, 1000)).roots, "once, until a path finds the list full again");
        // Still failing: the next scan of the roots waits twice as long.
        m.observe(unreadable("r-again"), ms(t0, 1000));
        assert!(!m.due(ms(t0, 2999)).roots && m.due(ms(t0, 3000)).roots);
    }

    #[test]
    fn a_step_file_that_failed_unchanged_is_not_sent_and_is_sent_once_changed() {
        let t0 = Instant::now();
        let bad = stat(10, 1);
        let failed: FailedFilter = Arc::new(move |p: &Path, size: u64, mtime: SystemTime| {
            p == root().join("r1/rail/step-1.obj") && Stat { size, mtime } == bad
        });
        let mut m = Machine::new(Completion::Rename, never(), DEBOUNCE, super::super::nothing_seen(), failed);
        m.observe(file("r1/rail/step-1.obj", bad, Cause::Scan), t0);
        m.observe(file("r1/rail/step-2.obj", bad, Cause::Scan), t0);
        let disk = [("r1/rail/step-1.obj", bad), ("r1/rail/step-2.obj", bad)];
        poll(&mut m, &disk, ms(t0, 1000));
        assert_eq!(steps(&m.flush(ms(t0, 1000))), [step("r1", "rail", 2, 10)], "step 1 failed as it is");
        // A rescan sees it again, unchanged: nothing.
        m.observe(file("r1/rail/step-1.obj", bad, Cause::Scan), ms(t0, 2000));
        poll(&mut m, &disk, ms(t0, 3000));
        assert!(m.flush(ms(t0, 3000)).is_empty());
        // Rewritten: tried again.
        m.observe(file("r1/rail/step-1.obj", stat(12, 2), Cause::Closed), ms(t0, 4000));
        assert_eq!(steps(&m.flush(ms(t0, 4000))), [step("r1", "rail", 1, 12)]);
    }

    #[test]
    fn a_step_that_failed_as_it_was_sent_is_sent_again_once_changed() {
        use std::sync::atomic::{AtomicBool, Ordering};
        let t0 = Instant::now();
        let failed_now = Arc::new(AtomicBool::new(false));
        let f = failed_now.clone();
        let failed: FailedFilter =
            Arc::new(move |_: &Path, size: u64, _: SystemTime| f.load(Ordering::Relaxed) && size == 10);
        let mut m = Machine::new(Completion::Rename, never(), DEBOUNCE, super::super::nothing_seen(), failed);
        m.observe(file("r1/rail/step-1.obj", stat(10, 1), Cause::Arrived), t0);
        m.observe(file("r1/rail/step-2.obj", stat(10, 1), Cause::Arrived), t0);
        assert_eq!(steps(&m.flush(t0)).len(), 2);
        // The pipeline failed both as they were sent.
        failed_now.store(true, Ordering::Relaxed);
        m.observe(file("r1/rail/step-1.obj", stat(10, 1), Cause::Closed), ms(t0, 10));
        assert!(m.flush(ms(t0, 10)).is_empty(), "a late event about the same write");
        m.observe(file("r1/rail/step-1.obj", stat(11, 2), Cause::Closed), ms(t0, 20));
        let got = m.flush(ms(t0, 20));
        assert_eq!(steps(&got), [step("r1", "rail", 1, 11)], "{got:?}");
        assert!(problems(&got).is_empty(), "{got:?}");
    }

    #[test]
    fn polling_keeps_up_with_the_shortest_time_that_matters() {
        let m = machine(Completion::Rename, never());
        assert_eq!(m.poll_every(), DEBOUNCE / 4);
        let m = machine(Completion::Settle(Duration::from_secs(2)), Finished::Timeout(Duration::from_millis(400)));
        assert_eq!(m.poll_every(), Duration::from_millis(100));
        let m = machine(Completion::Settle(Duration::from_millis(2)), never());
        assert_eq!(m.poll_every(), Duration::from_millis(1));
    }
}
