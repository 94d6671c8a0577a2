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
    /// Whether the other endpoints ask for a bearer token (so the
    /// dashboard asks for one before its first request, not after a 401).
    #[serde(default)]
    pub token: bool,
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
    /// A running run: where its latest judged state lies against the
    /// branches at the same time (None once finished, or before the
    /// component's first analysis).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub live: Option<crate::store::LiveRecord>,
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

/// `POST /components/{c}/remesh`'s body: the run and step whose mesh
/// becomes the component's new template.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RemeshRequestBody {
    /// The run directory's name under its watch root.
    pub run: String,
    /// The step number (a mesh file's number, a d3plot state's index).
    pub step: u64,
}

/// What replacing a component's template did (`POST
/// /components/{c}/remesh` and `cosma retemplate`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Retemplated {
    /// The component whose template was replaced.
    pub component: String,
    /// The run the new template was made from.
    pub run: String,
    /// The step of that run.
    pub step: u64,
    /// The file the new template's reference came from.
    pub reference: PathBuf,
    /// Patches of the new template.
    pub patches: usize,
    /// Wall-clock seconds of the remeshing.
    pub remesh_seconds: f64,
    /// Stored steps read again from their source and encoded anew.
    pub reencoded: usize,
    /// Stored steps removed: their source cannot be read any more, or their
    /// mesh does not fit the new template (a new variant of it).
    pub dropped: usize,
    /// The first of those, with why.
    pub dropped_first: Vec<DroppedStep>,
    /// Meshes of other connectivity than the new reference mapped onto the
    /// new template (one per connectivity).
    pub variants: usize,
    /// Branches of the recomputed analysis (None: too few finished runs,
    /// or it could not be computed, see `analysis_error`).
    pub branches: Option<usize>,
    /// Why the analysis could not be recomputed, if it could not.
    pub analysis_error: Option<String>,
    /// Steps that had failed against the old template and were given
    /// another chance (the daemon only; 0 from the command line, where the
    /// next `cosma serve` reads them again).
    pub retried: usize,
    /// Wall-clock seconds of the whole operation.
    pub seconds: f64,
}

/// A stored step that [`Retemplated`] removed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DroppedStep {
    /// The run it belonged to.
    pub run: String,
    /// Its number in that run.
    pub step: u64,
    /// Why, for a human.
    pub error: String,
}

/// `202 Accepted` of `POST /components/{c}/remesh`: the work goes on after
/// the API stopped waiting for it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StillRunning {
    /// The component being given a new template.
    pub component: String,
    /// What to do next, for a human.
    pub message: String,
}

/// `GET /components/{c}/mesh`: the semi-regular mesh of the component
/// (its template, or one run's step) for drawing, with the patch of every
/// face, as flat arrays a browser puts straight into vertex buffers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartMesh {
    /// The component's name, as in the route.
    pub component: String,
    /// The run whose step this is (None: the template at rest).
    pub run: Option<String>,
    /// The step of that run (None: the template at rest).
    pub step: Option<u64>,
    /// Refinement level of the semi-regular mesh (each patch has 4^level faces).
    pub level: u32,
    /// Patches (base faces).
    pub patches: usize,
    /// Vertex positions in the solver's frame, `x y z` after each other.
    pub positions: Vec<f32>,
    /// Faces as vertex indices, three after each other, in the order of
    /// `face_patches`.
    pub faces: Vec<u32>,
    /// The patch of every face.
    pub face_patches: Vec<u32>,
}

/// `GET /components/{c}/patches/{p}/embedding`: the 2D PCA of one patch's
/// own latents over every step of every run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatchEmbedding {
    /// The patch (base face).
    pub patch: usize,
    /// The PCA, laid out as the shape embedding's.
    #[serde(flatten)]
    pub embedding: Embedding,
}
