//! The validator's notebook: every section's check writes its problems
//! (named by key) and warnings here, so that all of them are reported
//! together, in file order.

use super::Problem;
use std::path::PathBuf;

/// The most threads one key (`model.threads`, `pipeline.workers`) may ask
/// for. Threads are started up front, so a mistyped count (`5000`) would
/// hold the daemon up for seconds before it serves anything.
pub const MAX_THREADS: usize = 256;

/// Problems and warnings found so far.
#[derive(Default)]
pub(super) struct Check {
    pub(super) problems: Vec<Problem>,
    pub(super) warnings: Vec<String>,
}

impl Check {
    pub(super) fn error(&mut self, key: impl Into<String>, message: impl Into<String>) {
        self.problems.push(Problem { key: key.into(), message: message.into() });
    }

    pub(super) fn warn(&mut self, message: impl Into<String>) {
        self.warnings.push(message.into());
    }

    /// `lo <= value <= hi`.
    pub(super) fn range(&mut self, key: &str, value: u64, lo: u64, hi: u64) {
        if !(lo..=hi).contains(&value) {
            self.error(key, format!("{value} is out of range ({lo} to {hi})"));
        }
    }

    pub(super) fn at_least(&mut self, key: &str, value: u64, min: u64) {
        if value < min {
            self.error(key, format!("{value} must be at least {min}"));
        }
    }

    /// A thread count: at least 1, at most [`MAX_THREADS`].
    pub(super) fn threads(&mut self, key: &str, value: usize) {
        self.at_least(key, value as u64, 1);
        if value > MAX_THREADS {
            self.error(key, format!("{value} is more than {MAX_THREADS}, the most threads cosma starts for one key"));
        }
    }

    /// `lo < value <= hi`; NaN fails too.
    pub(super) fn open_closed(&mut self, key: &str, value: f64, lo: f64, hi: f64) {
        if !(value > lo && value <= hi) {
            self.error(key, format!("{value} must be in ({lo}, {hi}]"));
        }
    }

    /// Finite and > 0.
    pub(super) fn positive(&mut self, key: &str, value: f64) {
        if !(value > 0.0 && value.is_finite()) {
            self.error(key, format!("{value} must be a positive number"));
        }
    }

    /// A path that must not be empty (it need not exist).
    pub(super) fn path(&mut self, key: &str, value: &str) -> PathBuf {
        if value.trim().is_empty() {
            self.error(key, "must not be empty");
        }
        PathBuf::from(value)
    }
}

/// `d` in whole milliseconds, as the file's `_ms` keys hold it.
pub(super) fn millis(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}
