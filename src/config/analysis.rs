//! `[analysis]`: when deformation branches are computed from the finished
//! runs, and when a run is far enough from all of them to raise an alert.

use super::check::Check;
pub use crate::analysis::Classifier;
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
    /// States in a row outside every branch that make an early alert;
    /// default 2, 0 turns early alerts off.
    pub early_states: usize,
    /// Classifier of the per-patch scores, "lda" or "svm"; default "lda".
    pub classifier: Classifier,
    /// Megabytes of latents the analyst keeps between updates; default 1024.
    pub memory_mb: usize,
}

impl Default for AnalysisTable {
    fn default() -> Self {
        Self {
            window: 0.25,
            min_runs: 4,
            min_separation: 6.0,
            alert_distance: 3.0,
            early_states: 2,
            classifier: Classifier::Lda,
            memory_mb: 1024,
        }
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
    /// The least distance, in branch radii, that raises an alert (the
    /// threshold each branch's own scatter sets is often higher); > 0.
    pub alert_distance: f64,
    /// A running run with this many states in a row outside every branch
    /// raises an early alert; 0: none (alerts only when runs finish).
    pub early_states: usize,
    /// What tells the branches apart in the per-patch scores: a linear
    /// discriminant on each run's late-window mean (cost linear in runs),
    /// or the published Gaussian SVM on every late-window step (tens of
    /// runs at most).
    pub classifier: Classifier,
    /// The latents (megabytes, as f32) the analyst keeps in memory between
    /// a component's updates, over all components; 0 keeps none, and every
    /// update reads the component's latents from the store again.
    pub memory_mb: usize,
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
            early_states: self.early_states,
            classifier: self.classifier,
            memory_mb: self.memory_mb,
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
            early_states: self.early_states,
            classifier: self.classifier,
            memory_mb: self.memory_mb,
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

    #[test]
    fn the_classifier_is_one_of_two_and_a_wrong_one_is_named() {
        use crate::config::Classifier;
        assert_eq!(parse("[analysis]\nclassifier = \"svm\"\n").unwrap().analysis.classifier, Classifier::Svm);
        assert_eq!(parse("").unwrap().analysis.classifier, Classifier::Lda);
        let e = parse("[analysis]\nclassifier = \"tree\"\n").unwrap_err().to_string();
        assert!(e.contains("classifier") && e.contains("lda") && e.contains("svm"), "{e}");
        assert_eq!(parse("[analysis]\nmemory_mb = 0\n").unwrap().analysis.memory_mb, 0);
    }
}
