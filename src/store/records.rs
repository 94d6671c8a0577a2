//! The records the store keeps, as serde structs: what the pipeline, the
//! service and the API write and read back. [`AnalysisRecord`] is the
//! store's own schema of a component's analysis (not the analysis types
//! themselves), so a change inside [`crate::analysis`] cannot silently
//! change what is on disk or what the API serves.

use crate::analysis::branches::{Branches, Candidate};
use crate::analysis::scores::{Comparison, PatchScores};
use crate::component::{Component, ComponentError, Frame};
use crate::mesh::TriMesh;
use crate::semireg::variant::Agreement;
use crate::semireg::{ingest, SemiRegError, TransferError, TransferMap};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A component as stored: everything needed to encode its timesteps
/// without remeshing again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentRecord {
    /// Component name (its directory name in the layout).
    pub name: String,
    /// The file its reference timestep came from.
    pub reference: PathBuf,
    /// Refinement level: the template has `4^level` faces per base face
    /// (taken from the model when it was remeshed).
    pub level: u32,
    /// Base mesh positions and faces (original frame).
    pub base_positions: Vec<[f64; 3]>,
    /// Base mesh faces, indices into `base_positions`.
    pub base_faces: Vec<[u32; 3]>,
    /// Semi-regular template (the reference remeshed), positions.
    pub rest_positions: Vec<[f64; 3]>,
    /// Semi-regular template faces.
    pub rest_faces: Vec<[u32; 3]>,
    /// The transfer map (`TransferMap::to_bytes`), None for semi-regular input.
    pub map: Option<Vec<u8>>,
    /// Into the network's frame.
    pub frame: Frame,
    /// Seconds since the epoch when it was stored.
    pub created: u64,
}

impl ComponentRecord {
    /// The base mesh.
    pub fn base(&self) -> TriMesh {
        TriMesh { positions: self.base_positions.clone(), faces: self.base_faces.clone() }
    }

    /// The semi-regular template.
    pub fn rest(&self) -> TriMesh {
        TriMesh { positions: self.rest_positions.clone(), faces: self.rest_faces.clone() }
    }
}

/// What is known about a run of one component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// The run directory's name under its watch root.
    pub name: String,
    /// Whether the run is finished (marker or timeout).
    pub finished: bool,
    /// Branch after the last analysis, if any.
    pub branch: Option<usize>,
    /// Distance to that branch's centre in branch radii.
    pub distance: Option<f64>,
    /// Order in which runs finished (ascending; None while running).
    /// Whether a run opens a new branch is judged against the runs that
    /// finished before it.
    #[serde(default)]
    pub finished_seq: Option<u64>,
    /// The solver ended the run with an error (its message): the run is
    /// kept and served, but left out of branches, scores and alerts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failed: Option<String>,
}

impl RunRecord {
    /// A run just seen: not finished, not analysed.
    pub fn new(name: &str) -> Self {
        Self { name: name.to_string(), finished: false, branch: None, distance: None, finished_seq: None, failed: None }
    }

    /// Finished and not failed: a run the analysis takes.
    pub fn analysable(&self) -> bool {
        self.finished && self.failed.is_none()
    }
}

/// One ingested timestep: its latents and where they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    /// `patches x latent`.
    pub latents: Vec<f32>,
    /// File size when it was read.
    pub size: u64,
    /// Modification time (ns since the epoch) when it was read.
    pub mtime_ns: i64,
    /// The file it was read from (for a d3plot state, its family's first
    /// file).
    pub source: PathBuf,
    /// Simulation time of the state (d3plot families; None for mesh files).
    pub time: Option<f64>,
    /// Share of the component's rest area deleted (eroded) in this state
    /// (d3plot families with deletion flags).
    pub deleted_area: Option<f64>,
}

/// An alert: a run that falls in no existing branch, raised when it
/// finished, or while it ran (`early`) and then settled when it finished.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alert {
    /// Assigned by the store when it is pushed: larger than every earlier
    /// alert's, also across restarts.
    pub id: u64,
    /// When the analysis raised it (or last changed its status), seconds
    /// since the epoch.
    pub time: u64,
    /// The component's name ([`ComponentRecord::name`]).
    pub component: String,
    /// The run directory's name under its watch root.
    pub run: String,
    /// First and last step of the window where it departs (an early
    /// alert: the first state outside every branch and the state that
    /// made it a departure).
    pub window: [u64; 2],
    /// Distance to the nearest branch in branch radii.
    pub distance: f64,
    /// Patches where it differs most: (patch id, centroid, how much).
    pub patches: Vec<(usize, [f64; 3], f64)>,
    /// One line for a human.
    pub message: String,
    /// Raised while the run was still running, from its states so far.
    #[serde(default)]
    pub early: bool,
    /// The simulation time (or, without one, the step number) of the
    /// first state outside every branch; early alerts only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub since: Option<f64>,
    /// Where the alert stands: an early alert waits for the run's end.
    #[serde(default)]
    pub status: AlertStatus,
}

impl Alert {
    /// What kind of alert it is, in words: `end` (raised when its run
    /// finished), `early` (raised while it ran, not settled yet), `early,
    /// confirmed` or `early, withdrawn`.
    pub fn kind(&self) -> &'static str {
        match (self.early, self.status) {
            (false, _) => "end",
            (true, AlertStatus::Raised) => "early",
            (true, AlertStatus::Confirmed) => "early, confirmed",
            (true, AlertStatus::Withdrawn) => "early, withdrawn",
        }
    }
}

/// Where an alert stands.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AlertStatus {
    /// Raised: at a run's end, or early and not yet settled.
    #[default]
    Raised,
    /// An early alert that the judgement at the run's end agreed with.
    Confirmed,
    /// An early alert that the judgement at the run's end did not share:
    /// the finished run lies in a branch after all.
    Withdrawn,
}

/// Where a running run stands against the branches, after its latest
/// judged state: what `/components/{c}/runs` and `cosma query` show of a
/// run still running.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LiveRecord {
    /// The latest judged step.
    pub step: u64,
    /// Its simulation time (or its step number, without one).
    pub time: f64,
    /// The branch it is nearest to now (relative to the branch's threshold).
    pub nearest: usize,
    /// Its distance from that branch, in branch radii.
    pub distance: f64,
    /// That branch's threshold at its time.
    pub threshold: f64,
    /// Farther than the threshold from every branch.
    pub outside: bool,
    /// States judged so far.
    pub states: usize,
}

/// A timestep file that could not be ingested, with why. Keyed by path:
/// a file that fails again (after a restart) updates its record.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Failure {
    /// The file's size and modification time at its last failure, when the
    /// fault was in the file (not in reading it): while they stay the same
    /// it is not read again. None in records of older stores, and for a
    /// failure of the file system, which is tried again.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stamp: Option<FileStamp>,
    /// The file that failed (a d3plot state's family's first file, or a run
    /// directory the watcher refused).
    pub path: PathBuf,
    /// The last error, for a human.
    pub error: String,
    /// Seconds since the epoch of the first failure.
    pub first: u64,
    /// Seconds since the epoch of the last failure.
    pub last: u64,
    /// How many times it failed.
    pub count: u64,
}

/// What tells one version of a file from another without reading it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileStamp {
    /// Size in bytes.
    pub size: u64,
    /// Modification time, nanoseconds since the epoch.
    pub mtime_ns: u64,
}

impl FileStamp {
    /// The stamp of a file of `size` bytes modified at `mtime`; None for a
    /// time before the epoch (or past 2554), which no stamp can tell apart.
    pub fn new(size: u64, mtime: std::time::SystemTime) -> Option<FileStamp> {
        let ns = mtime.duration_since(std::time::UNIX_EPOCH).ok()?.as_nanos();
        Some(FileStamp { size, mtime_ns: u64::try_from(ns).ok()? })
    }
}

/// A variant of a component: a mesh of it with other connectivity than its
/// reference, mapped onto the template by closest points
/// ([`crate::semireg::variant`]). Keyed by component and the connectivity's
/// fingerprint, and shared by every run with that connectivity. It holds
/// the measurement, not the verdict: the agreement is judged against the
/// configured tolerance whenever the record is used, so a changed tolerance
/// applies at the next start without building the map again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantRecord {
    /// The component's name ([`ComponentRecord::name`]).
    pub component: String,
    /// The connectivity (`Fingerprint`'s display form).
    pub fingerprint: String,
    /// The run whose rest shape it was built from.
    pub run: String,
    /// That rest shape's file (the run's earliest step).
    pub source: PathBuf,
    /// The map (`TransferMap::to_bytes`): the variant's mesh → template.
    pub map: Vec<u8>,
    /// How well the rest shape agrees with the template.
    pub agreement: Agreement,
    /// Seconds since the epoch when it was stored.
    pub created: u64,
}

/// Why a stored component cannot be rebuilt.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum RecordError {
    /// Its template does not fit its base mesh.
    #[error("stored component {name}: {source}")]
    Component { name: String, source: ComponentError },
    /// Its transfer map does not decode.
    #[error("stored transfer map of {name}: {source}")]
    Map { name: String, source: TransferError },
}

impl ComponentRecord {
    /// The record of component `c`, stored as `name`: its base mesh,
    /// template, transfer map and frame, made at refinement `level` from
    /// the timestep in `reference`, stamped `created` (seconds since the
    /// epoch).
    pub fn of(name: &str, reference: PathBuf, level: u32, c: &Component, created: u64) -> Self {
        ComponentRecord {
            name: name.to_string(),
            reference,
            level,
            base_positions: c.base.positions.clone(),
            base_faces: c.base.faces.clone(),
            rest_positions: c.rest.positions.clone(),
            rest_faces: c.rest.faces.clone(),
            map: c.map.as_ref().map(TransferMap::to_bytes),
            frame: c.frame,
            created,
        }
    }

    /// Rebuilds the component: its patch structure from the stored template
    /// and base mesh (no remeshing), its transfer map and frame.
    pub fn to_component(&self) -> Result<Component, RecordError> {
        let (rest, base) = (self.rest(), self.base());
        let component = |e: SemiRegError| RecordError::Component { name: self.name.clone(), source: e.into() };
        let semireg = ingest(&rest, &base, Some(self.level)).map_err(component)?;
        let map = self
            .map
            .as_deref()
            .map(TransferMap::from_bytes)
            .transpose()
            .map_err(|source| RecordError::Map { name: self.name.clone(), source })?;
        Ok(Component { semireg, rest, base, map, frame: self.frame })
    }
}

/// A component's latest analysis as stored: the runs it covers (in the
/// order they finished), the run whose finishing it followed, the branches
/// of those runs, their per-patch scores and the headline score per patch.
/// Serialises to the JSON the daemon has always stored and `/scores` serves:
/// a non-finite number is `null`, and reads back as NaN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnalysisRecord {
    /// The runs analysed, in the order they finished.
    pub runs: Vec<String>,
    /// The run whose finishing this analysis followed. None in records
    /// written before it was kept: then [`Self::runs`] tells what was judged.
    #[serde(default)]
    pub latest_run: Option<String>,
    /// The branches of [`Self::runs`].
    pub branches: BranchesRecord,
    /// Per-patch scores, with two branches or more.
    pub scores: Option<ScoresRecord>,
    /// The headline score of each patch ([`PatchScores::headline`]), with
    /// the scores.
    #[serde(default, deserialize_with = "nan::option_vec")]
    pub headline: Option<Vec<f64>>,
}

/// [`Branches`] as stored (without the reduced summaries, centres and
/// projection, which are not kept).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)] // the fields are those of `Branches`
pub struct BranchesRecord {
    pub count: usize,
    pub labels: Vec<usize>,
    #[serde(deserialize_with = "nan::vec")]
    pub distance: Vec<f64>,
    #[serde(deserialize_with = "nan::vec")]
    pub nearest_other: Vec<f64>,
    #[serde(deserialize_with = "nan::vec")]
    pub radius: Vec<f64>,
    pub candidates: Vec<CandidateRecord>,
    pub silhouette: Option<f64>,
    pub dims: usize,
    #[serde(deserialize_with = "nan::f64")]
    pub explained: f64,
}

/// [`Candidate`] as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)] // the fields are those of `Candidate`
pub struct CandidateRecord {
    pub runs: usize,
    pub branches: usize,
    #[serde(deserialize_with = "nan::f64")]
    pub separation: f64,
    #[serde(deserialize_with = "nan::f64")]
    pub null_separation: f64,
    pub smallest: usize,
    pub patch: Option<usize>,
    pub accepted: bool,
}

/// [`PatchScores`] as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)] // the fields are those of `PatchScores`
pub struct ScoresRecord {
    pub pairs: Vec<ComparisonRecord>,
    pub one_vs_rest: Vec<ComparisonRecord>,
    pub folds: usize,
    pub samples: usize,
}

/// [`Comparison`] as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)] // the fields are those of `Comparison`
pub struct ComparisonRecord {
    pub positive: Vec<usize>,
    pub negative: Vec<usize>,
    #[serde(deserialize_with = "nan::vec")]
    pub scores: Vec<f64>,
    #[serde(deserialize_with = "nan::vec")]
    pub accuracy: Vec<f64>,
    pub p_value: Vec<Option<f64>>,
}

impl From<&Branches> for BranchesRecord {
    fn from(b: &Branches) -> Self {
        BranchesRecord {
            count: b.count,
            labels: b.labels.clone(),
            distance: b.distance.clone(),
            nearest_other: b.nearest_other.clone(),
            radius: b.radius.clone(),
            candidates: b.candidates.iter().map(CandidateRecord::from).collect(),
            silhouette: b.silhouette,
            dims: b.dims,
            explained: b.explained,
        }
    }
}

impl From<&Candidate> for CandidateRecord {
    fn from(c: &Candidate) -> Self {
        CandidateRecord {
            runs: c.runs,
            branches: c.branches,
            separation: c.separation,
            null_separation: c.null_separation,
            smallest: c.smallest,
            patch: c.patch,
            accepted: c.accepted,
        }
    }
}

impl From<&PatchScores> for ScoresRecord {
    fn from(s: &PatchScores) -> Self {
        let all = |c: &[Comparison]| c.iter().map(ComparisonRecord::from).collect();
        ScoresRecord { pairs: all(&s.pairs), one_vs_rest: all(&s.one_vs_rest), folds: s.folds, samples: s.samples }
    }
}

impl From<&Comparison> for ComparisonRecord {
    fn from(c: &Comparison) -> Self {
        ComparisonRecord {
            positive: c.positive.clone(),
            negative: c.negative.clone(),
            scores: c.scores.clone(),
            accuracy: c.accuracy.clone(),
            p_value: c.p_value.clone(),
        }
    }
}

/// Reading back numbers that serde_json wrote as `null` (NaN, infinities).
mod nan {
    use serde::{Deserialize, Deserializer};

    pub fn f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    pub fn vec<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
    }

    pub fn option_vec<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<f64>>, D::Error> {
        let v = Option::<Vec<Option<f64>>>::deserialize(d)?;
        Ok(v.map(|v| v.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn branches() -> Branches {
        Branches {
            count: 1,
            labels: vec![0, 0, 0],
            distance: vec![0.5, 1.0, 1.5],
            // Infinite with one branch: stored as null.
            nearest_other: vec![f64::INFINITY; 3],
            radius: vec![2.0],
            candidates: vec![Candidate {
                runs: 3,
                branches: 1,
                separation: 2.5,
                null_separation: f64::NAN,
                smallest: 1,
                patch: Some(4),
                accepted: false,
            }],
            silhouette: None,
            dims: 2,
            explained: 0.75,
            features: Array2::zeros((3, 2)),
            centres: Array2::zeros((1, 2)),
            projection: None,
        }
    }

    fn scores() -> PatchScores {
        let c = |s: f64| Comparison {
            positive: vec![0],
            negative: vec![1],
            scores: vec![s, 0.5],
            accuracy: vec![f64::NAN, 0.25],
            p_value: vec![Some(0.01), None],
        };
        PatchScores { pairs: vec![c(0.9)], one_vs_rest: vec![c(0.8)], folds: 3, samples: 12 }
    }

    /// The JSON the service wrote before the record was typed.
    fn untyped(b: &Branches, s: &PatchScores) -> serde_json::Value {
        serde_json::json!({
            "runs": ["a", "b", "c"],
            "latest_run": "c",
            "branches": b,
            "scores": s,
            "headline": s.headline(),
        })
    }

    #[test]
    fn the_analysis_record_is_the_json_stored_before_it_was_typed() {
        let (b, s) = (branches(), scores());
        let typed = AnalysisRecord {
            runs: vec!["a".into(), "b".into(), "c".into()],
            latest_run: Some("c".into()),
            branches: BranchesRecord::from(&b),
            scores: Some(ScoresRecord::from(&s)),
            headline: Some(s.headline()),
        };
        let old = untyped(&b, &s);
        assert_eq!(serde_json::to_value(&typed).unwrap(), old);
        // Stored records read back, nulls as NaN, and write the same JSON.
        let back: AnalysisRecord = serde_json::from_value(old.clone()).unwrap();
        assert!(back.branches.nearest_other.iter().all(|d| d.is_nan()));
        assert!(back.branches.candidates[0].null_separation.is_nan());
        assert_eq!(back.headline.as_deref().map(|h| h[0]), Some(0.9));
        assert_eq!(serde_json::to_value(&back).unwrap(), old);
        // Records written before `latest_run` was kept.
        let mut older = old;
        older.as_object_mut().unwrap().remove("latest_run");
        let back: AnalysisRecord = serde_json::from_value(older).unwrap();
        assert_eq!(back.latest_run, None);
    }
}
