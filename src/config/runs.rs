//! `[runs]`: when a run counts as finished (a marker file, or a quiet
//! time), after which its branch is judged and alerts are raised.

use super::check::Check;
use super::watch::{Completion, Watch};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// `[runs]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunsTable {
    /// The rule; default `"marker"`.
    pub finished: FinishedRule,
    /// Marker file name in `<root>/<run>/` with `finished = "marker"`;
    /// default `"DONE"`.
    pub marker: String,
    /// Seconds without a new step with `finished = "timeout"`; default 600.
    pub timeout_s: u64,
}

impl Default for RunsTable {
    fn default() -> Self {
        Self { finished: FinishedRule::Marker, marker: "DONE".into(), timeout_s: 600 }
    }
}

/// `runs.finished` as written: the choice behind [`Finished`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FinishedRule {
    /// A marker file appears in the run's directory.
    Marker,
    /// No new step for `timeout_s`.
    Timeout,
}

/// When a run counts as finished.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Finished {
    /// This file name appears in the run's directory (`<root>/<run>/NAME`).
    Marker(String),
    /// No new step has arrived for this long.
    Timeout(Duration),
}

/// `[runs]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Runs {
    /// When a run is finished.
    pub finished: Finished,
}

fn secs(d: Duration) -> String {
    format!("{} s", d.as_secs_f64())
}

impl RunsTable {
    /// Checks `[runs]`; a timeout must outlast `watch`'s completion rule.
    pub(super) fn check(&self, c: &mut Check, watch: &Watch) -> Runs {
        let defaults = Self::default();
        let finished = match self.finished {
            FinishedRule::Marker => {
                let m = &self.marker;
                if m.trim().is_empty() {
                    c.error("runs.marker", "must not be empty");
                } else if m.contains(['/', '\\']) || m == "." || m == ".." {
                    c.error("runs.marker", format!("{m:?} must be a plain file name (it lies in <root>/<run>/)"));
                }
                if self.timeout_s != defaults.timeout_s {
                    c.warn(format!(
                        "runs.timeout_s = {} has no effect unless runs.finished = \"timeout\"",
                        self.timeout_s
                    ));
                }
                Finished::Marker(m.clone())
            }
            FinishedRule::Timeout => {
                c.at_least("runs.timeout_s", self.timeout_s, 1);
                let timeout = Duration::from_secs(self.timeout_s);
                // The last step of a run must count as complete before the
                // run can count as finished, or its last step is lost.
                let settle = match watch.complete {
                    Completion::Settle { settle } => settle,
                    Completion::Rename => Duration::ZERO,
                };
                let lead = watch.debounce + settle;
                if self.timeout_s > 0 && timeout <= lead {
                    c.error(
                        "runs.timeout_s",
                        format!(
                            "{} is not longer than watch.debounce_ms + watch.settle_ms ({}): a run would count \
                             as finished before its last step counts as written",
                            secs(timeout),
                            secs(lead)
                        ),
                    );
                }
                if self.marker != defaults.marker {
                    c.warn(format!("runs.marker = {:?} has no effect unless runs.finished = \"marker\"", self.marker));
                }
                Finished::Timeout(timeout)
            }
        };
        Runs { finished }
    }
}

impl Runs {
    /// In the file's shape; the unused rule's key keeps its default.
    pub(super) fn to_table(&self) -> RunsTable {
        let d = RunsTable::default();
        match &self.finished {
            Finished::Marker(m) => {
                RunsTable { finished: FinishedRule::Marker, marker: m.clone(), timeout_s: d.timeout_s }
            }
            Finished::Timeout(t) => {
                RunsTable { finished: FinishedRule::Timeout, marker: d.marker, timeout_s: t.as_secs() }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::testing::{one_problem, parse};

    #[test]
    fn marker_or_timeout() {
        let c = parse("[runs]\nmarker = \"FINISHED\"\n").unwrap();
        assert_eq!(c.runs.finished, Finished::Marker("FINISHED".into()));
        let c = parse("[runs]\nfinished = \"timeout\"\n").unwrap();
        assert_eq!(c.runs.finished, Finished::Timeout(Duration::from_secs(600)));
        let c = parse("[runs]\nfinished = \"timeout\"\ntimeout_s = 30\nmarker = \"X\"\n").unwrap();
        assert_eq!(c.runs.finished, Finished::Timeout(Duration::from_secs(30)));
        assert!(c.warnings.iter().any(|w| w.contains("runs.marker = \"X\" has no effect")), "{:?}", c.warnings);
        assert_eq!(
            one_problem("[runs]\nmarker = \"a/DONE\"\n"),
            "runs.marker: \"a/DONE\" must be a plain file name (it lies in <root>/<run>/)"
        );
        assert_eq!(one_problem("[runs]\nmarker = \"\"\n"), "runs.marker: must not be empty");
        assert_eq!(
            one_problem("[runs]\nfinished = \"timeout\"\ntimeout_s = 0\n"),
            "runs.timeout_s: 0 must be at least 1"
        );
    }

    #[test]
    fn timeout_must_outlast_settling() {
        let p = one_problem(
            "[watch]\ncomplete = \"settle\"\ndebounce_ms = 500\n[runs]\nfinished = \"timeout\"\ntimeout_s = 2\n",
        );
        assert!(
            p.starts_with("runs.timeout_s: 2 s is not longer than watch.debounce_ms + watch.settle_ms (2.5 s)"),
            "{p}"
        );
        assert!(parse("[watch]\ncomplete = \"settle\"\n[runs]\nfinished = \"timeout\"\ntimeout_s = 3\n").is_ok());
    }
}
