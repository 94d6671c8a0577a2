//! What the engineer reads: embeddings of every timestep, their PCA,
//! deformation branches found without labels, and per-patch pattern scores,
//! plus the pictures of them.
//!
//! Everything here except [`plot`] and [`render`] (which write files) is
//! pure: numbers in, numbers out.

pub mod branches;
pub mod embed;
pub mod envelope;
pub mod lda;
pub mod novelty;
pub mod pca;
pub mod plot;
pub mod render;
pub mod scores;
pub mod spread;
pub mod trajectory;

pub use branches::{adjusted_rand_index, find_branches, BranchOptions, Branches};
pub use embed::{Embeddings, RunEmbedding};
pub use envelope::{Departure, Envelopes, Follow, StateJudgement};
pub use novelty::{novelty, novelty_against, Novelty};
pub use pca::Projection;
pub use scores::{patch_scores, Classifier, PatchScores, ScoreOptions};
pub use spread::{null_distance, NullOptions, Spread};
pub use trajectory::{patch_vs_shape, TrajectoryOptions};

/// Why an analysis cannot run on the data it was given.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum AnalysisError {
    /// Too few samples (runs, timesteps) for the method.
    #[error("{what}: needs at least {need}, got {got}")]
    TooFew { what: &'static str, need: usize, got: usize },
    /// Rows of different lengths, or a table that does not match its shape.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape { what: String, expected: usize, got: usize },
    /// A value that is NaN or infinite.
    #[error("{what}: non-finite value at {index}")]
    NonFinite { what: String, index: usize },
    /// PCA failed (linfa-reduction).
    #[error("PCA: {0}")]
    Pca(String),
    /// SVM training failed (linfa-svm).
    #[error("SVM: {0}")]
    Svm(String),
}
