//! The API's JSON answers as serde structs, shared by the server (which
//! builds them) and `cosma query` (which reads them), so both sides agree
//! on every field by construction. `/alerts` and `/failures` answer the
//! store's own [`Alert`] and [`Failure`] records.
//!
//! A field a client does not know is ignored, and an `Option` field an
//! older daemon does not send reads as `None`.

use crate::component::Frame;
use crate::store::ScoresRecord;
pub use crate::store::{Alert, Failure};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Every error answer: `{"error": "..."}` with the status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorAnswer {
    /// What went wrong, for a human.
    pub error: String,
}

/// `GET /health`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Health {
    /// Always `"ok"` (an unhealthy daemon does not answer).
    pub status: String,
    /// Timesteps stored, over all components and runs.
    pub steps: usize,
}

/// One component of `GET /components`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ComponentSummary {
    /// The component's name (its directory, or its d3plot part); the `{c}`
    /// of the per-component routes.
    pub name: String,
    /// Refinement level of its semi-regular mesh.
    pub level: u32,
    /// Patches (base faces).
    pub patches: usize,
    /// Runs of this component the store has a record of, finished or not.
    pub runs: usize,
    /// Of those, runs marked finished (marker or timeout).
    pub finished_runs: usize,
    /// Branches of its latest analysis (None before the first).
    pub branches: Option<usize>,
}

/// `GET /components/{c}`: the summary plus the reference and mesh sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentDetail {
    /// What `/components` lists.
    #[serde(flatten)]
    pub summary: ComponentSummary,
    /// The file its reference timestep came from.
    pub reference: PathBuf,
    /// Vertices of the semi-regular template.
    pub vertices: usize,
    /// Faces of the semi-regular template.
    pub faces: usize,
    /// Vertices of the base mesh (the coarse mesh the template refines).
    pub base_vertices: usize,
    /// Faces of the base mesh (patches).
    pub base_faces: usize,
    /// Into the network's frame.
    pub frame: Frame,
    /// Seconds since the epoch when it was stored.
    pub created: u64,
}

/// One run of `GET /components/{c}/runs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// The run directory's name under its watch root.
    pub name: String,
    /// Whether the run is finished.
    pub finished: bool,
    /// Its branch in the latest analysis.
    pub branch: Option<usize>,
    /// Distance to that branch's centre, in branch radii.
    pub distance: Option<f64>,
    /// How many of its steps are stored for this component.
    pub steps: usize,
    /// Its lowest stored step number (None with no step stored).
    pub first_step: Option<u64>,
    /// Its highest stored step number (None with no step stored).
    pub last_step: Option<u64>,
    /// The solver's error, for a d3plot run it ended with one.
    pub failed: Option<String>,
    /// Per stored step its simulation time (d3plot runs; else None).
    pub times: Option<Vec<Option<f64>>>,
    /// Per stored step the share of the component's area deleted (d3plot
    /// runs with deletion flags; else None).
    pub deleted_area: Option<Vec<Option<f64>>>,
}

/// One patch of `GET /components/{c}/scores`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatchScore {
    /// Patch index (base face).
    pub patch: usize,
    /// Mean of its grid vertices on the template.
    pub centroid: [f64; 3],
    /// Its headline pattern score (None where the analysis has none).
    pub score: Option<f64>,
}

/// `GET /components/{c}/scores`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// The component's name, as in the route.
    pub component: String,
    /// Every patch, in order.
    pub patches: Vec<PatchScore>,
    /// The raw per-branch-pair scores of the analysis.
    pub scores: Option<ScoresRecord>,
}

/// One run of `GET /components/{c}/embedding`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunPoints {
    /// The run directory's name under its watch root.
    pub run: String,
    /// Its branch in the latest analysis.
    pub branch: Option<usize>,
    /// Its stored step numbers, one per point of `points`.
    pub steps: Vec<u32>,
    /// One 2D point per step.
    pub points: Vec<[f64; 2]>,
}

/// `GET /components/{c}/embedding`: the 2D shape PCA of every step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Embedding {
    /// The component's name, as in the route.
    pub component: String,
    /// Share of the variance of each of the two axes.
    pub explained: Vec<f64>,
    /// Every run with steps, by name.
    pub runs: Vec<RunPoints>,
}
