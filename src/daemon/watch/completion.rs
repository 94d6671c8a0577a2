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
//! - that each problem is told once per path and kind.
//!
//! [`flush`]: Machine::flush

use super::{Completion, Finished, SeenFilter, StepEvent, StepKey, WatchEvent};
use crate::source::layout::Entry;
use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

/// What the file system says about a file: the two facts that tell a
/// write in progress from a finished one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Stat {
    /// Size in bytes.
    pub size: u64,
    /// Modification time.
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
    /// Closed after writing.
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
        /// The file.
        path: PathBuf,
        /// What it is ([`crate::source::layout::classify`]).
        entry: Entry,
        /// Its size and mtime when it was looked at.
        stat: Stat,
        /// Why it was looked at.
        cause: Cause,
    },
    /// A file from [`Machine::to_poll`] read again: `None` when it is gone
    /// or no longer a file.
    Polled {
        /// The file.
        path: PathBuf,
        /// Its size and mtime now.
        stat: Option<Stat>,
    },
    /// A path (file or directory) is gone: what was waiting at or under
    /// it is forgotten.
    Gone(PathBuf),
    /// Something the operator should see, found by the shell (an
    /// unreadable directory, a link leaving the root, a directory outside
    /// the layout, a watcher error): one line per path and kind.
    Problem {
        /// The path concerned.
        path: PathBuf,
        /// The kind, for telling it once.
        kind: &'static str,
        /// The line.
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
}

impl Machine {
    /// A machine that has seen nothing yet. `debounce` is the notify
    /// window (Rename mode's quiet time is [`QUIET_WINDOWS`] of them).
    pub fn new(completion: Completion, finished: Finished, debounce: Duration, seen: SeenFilter) -> Machine {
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
            Observation::Gone(path) => self.candidates.retain(|p, _| !p.starts_with(&path)),
            Observation::Problem { path, kind, message } => self.problem(&path, kind, message),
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
                // a real change is a solver or copy problem to show.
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
