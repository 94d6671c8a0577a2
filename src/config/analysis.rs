//! `[analysis]`: when deformation branches are computed from the finished
//! runs, and when a run is far enough from all of them to raise an alert.

use super::check::Check;
use serde::{Deserialize, Serialize};

/// `[analysis]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalysisTable {
    /// Late-window fraction of each run's steps; default 0.25.
    pub window: f64,
    /// Finished runs before branches are computed; default 4.
    pub min_runs: usize,
    /// Smallest branch separation, in within-branch standard deviations;
    /// default 6.
    pub min_separation: f64,
    /// Alert distance, in branch radii; default 3.
    pub alert_distance: f64,
}

impl Default for AnalysisTable {
    fn default() -> Self {
        Self { window: 0.25, min_runs: 4, min_separation: 6.0, alert_distance: 3.0 }
    }
}

/// `[analysis]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    /// Late-window fraction, in (0, 1].
    pub window: f64,
    /// Finished runs before branches are computed, at least 2.
    pub min_runs: usize,
    /// Smallest branch separation (within-branch standard deviations), > 0.
    pub min_separation: f64,
    /// A finished run farther than this many branch radii from every branch
    /// raises an alert; > 0.
    pub alert_distance: f64,
}

impl AnalysisTable {
    pub(super) fn check(&self, c: &mut Check) -> Analysis {
        c.open_closed("analysis.window", self.window, 0.0, 1.0);
        if self.min_runs < 2 {
            c.error("analysis.min_runs", format!("{} must be at least 2 (branches need two runs)", self.min_runs));
        }
        c.positive("analysis.min_separation", self.min_separation);
        c.positive("analysis.alert_distance", self.alert_distance);
        Analysis {
            window: self.window,
            min_runs: self.min_runs,
            min_separation: self.min_separation,
            alert_distance: self.alert_distance,
        }
    }
}

impl Analysis {
    pub(super) fn to_table(&self) -> AnalysisTable {
        AnalysisTable {
            window: self.window,
            min_runs: self.min_runs,
            min_separation: self.min_separation,
            alert_distance: self.alert_distance,
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::config::testing::{one_problem, parse};

    #[test]
    fn analysis_ranges() {
        assert_eq!(one_problem("[analysis]\nwindow = 0\n"), "analysis.window: 0 must be in (0, 1]");
        assert_eq!(one_problem("[analysis]\nwindow = 1.5\n"), "analysis.window: 1.5 must be in (0, 1]");
        assert!(parse("[analysis]\nwindow = 1\n").is_ok());
        assert_eq!(
            one_problem("[analysis]\nmin_runs = 1\n"),
            "analysis.min_runs: 1 must be at least 2 (branches need two runs)"
        );
        assert_eq!(
            one_problem("[analysis]\nmin_separation = 0\n"),
            "analysis.min_separation: 0 must be a positive number"
        );
        assert_eq!(
            one_problem("[analysis]\nalert_distance = inf\n"),
            "analysis.alert_distance: inf must be a positive number"
        );
    }
}
