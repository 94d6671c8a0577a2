//! The GALLOP data set (three galloping animals, 48 semi-regular timesteps
//! each) and the published spectral CoSMA protocol on it: which patches
//! train, which test, and the published numbers to compare with.
//!
//! This module reads files; the network and the metrics it uses are pure.

use crate::mesh::{io, IoError, TriMesh};
use crate::model::train::PatchData;
use crate::semireg::{ingest, PatchSet, Rotation, SemiRegError, SemiRegular};
use std::path::{Path, PathBuf};

/// The animals, in the published order.
pub const ANIMALS: [&str; 3] = ["horse", "camel", "elephant"];
/// Timesteps per animal.
pub const STEPS: usize = 48;
/// The first test timestep of the training animals (70 % train: 0..34).
pub const SPLIT: usize = 34;
/// The animal the network never sees in training.
pub const UNSEEN: &str = "elephant";

/// Published test errors (vertex-to-vertex MSE, P2S vs. the irregular
/// original), last epoch, seed 1.
pub fn published(animal: &str) -> Option<(f64, f64)> {
    match animal {
        "horse" => Some((0.000088, 0.000022)),
        "camel" => Some((0.000103, 0.000030)),
        "elephant" => Some((0.000169, 0.000055)),
        _ => None,
    }
}

/// Published seconds per epoch (one V100).
pub const PUBLISHED_SECONDS_PER_EPOCH: f64 = 13.9;

/// The environment variable naming the GALLOP data directory.
pub const DIR_ENV: &str = "COSMA_GALLOP_DIR";

/// The GALLOP data directory the commands default to: `$COSMA_GALLOP_DIR`
/// where set and not empty (as the tests read it), else
/// `../shared/data/gallop` (beside the checkout).
pub fn default_dir() -> PathBuf {
    std::env::var_os(DIR_ENV)
        .filter(|d| !d.is_empty())
        .map_or_else(|| PathBuf::from("../shared/data/gallop"), PathBuf::from)
}

/// Why the GALLOP data cannot be used.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum GallopError {
    /// A mesh file is missing or malformed.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A timestep is not semi-regular over its base mesh.
    #[error("{path}: {source}")]
    Structure { path: PathBuf, source: SemiRegError },
    /// A component directory holds no timestep.
    #[error("{dir}: no .obj timesteps")]
    NoSteps { dir: PathBuf },
    /// A timestep's connectivity differs from the animal's first timestep.
    #[error("{path}: faces differ from timestep 0 of the same animal")]
    Connectivity { path: PathBuf },
}

/// One animal: base mesh, semi-regular structure, all timesteps.
pub struct Animal {
    /// "horse", "camel" or "elephant".
    pub name: String,
    /// The base mesh.
    pub base: TriMesh,
    /// The semi-regular structure (the same for all timesteps).
    pub structure: SemiRegular,
    /// The faces of the semi-regular mesh (for P2S).
    pub faces: Vec<[u32; 3]>,
    /// Positions per timestep, `vertices x 3`, as f32.
    pub steps: Vec<Vec<f32>>,
}

impl Animal {
    /// Loads `dir/base/<name>.obj` and every timestep
    /// `dir/runs/version_0/<name>/*.obj`, ordered by the number in the name.
    pub fn load(dir: &Path, name: &str) -> Result<Self, GallopError> {
        let base = io::read_obj(dir.join(format!("base/{name}.obj")))?;
        let run = dir.join(format!("runs/version_0/{name}"));
        let listing = std::fs::read_dir(&run).map_err(|source| IoError::Io { path: run.clone(), source })?;
        let mut files: Vec<(u64, PathBuf)> = listing
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj")))
            .map(|p| {
                let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                let digits: String = stem.chars().filter(|c| c.is_ascii_digit()).collect();
                (digits.parse().unwrap_or(u64::MAX), p)
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(GallopError::NoSteps { dir: run });
        }
        let mut steps = Vec::with_capacity(files.len());
        let mut structure = None;
        let mut faces = Vec::new();
        for (t, (_, path)) in files.into_iter().enumerate() {
            let mesh = io::read_obj(&path)?;
            if t == 0 {
                structure = Some(
                    ingest(&mesh, &base, Some(4))
                        .map_err(|source| GallopError::Structure { path: path.clone(), source })?,
                );
                faces = mesh.faces.clone();
            } else if mesh.faces != faces {
                return Err(GallopError::Connectivity { path });
            }
            steps.push(mesh.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect());
        }
        Ok(Self { name: name.to_string(), base, structure: structure.expect("at least one step"), faces, steps })
    }

    /// Whether timestep `t` is a test timestep under `split`.
    pub fn is_test(&self, t: usize, split: &Split) -> bool {
        split.unseen.contains(&self.name) || t >= split.first_test_step
    }

    /// The test timesteps under `split`.
    pub fn test_steps(&self, split: &Split) -> Vec<usize> {
        (0..self.steps.len()).filter(|&t| self.is_test(t, split)).collect()
    }
}

/// Which timesteps train and which test: components in `unseen` only
/// test; the others train on steps before `first_test_step` and test on the
/// rest. The default is the published protocol.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Split {
    /// Components the network never trains on.
    pub unseen: Vec<String>,
    /// First test timestep of the other components.
    pub first_test_step: usize,
}

impl Default for Split {
    fn default() -> Self {
        Self { unseen: vec![UNSEEN.to_string()], first_test_step: SPLIT }
    }
}

/// All three animals.
pub struct Gallop {
    /// Horse, camel, elephant.
    pub animals: Vec<Animal>,
}

impl Gallop {
    /// Loads every animal from the GALLOP directory.
    pub fn load(dir: &Path) -> Result<Self, GallopError> {
        Self::load_components(dir, &ANIMALS)
    }

    /// Loads the named components from a directory in the GALLOP layout.
    pub fn load_components(dir: &Path, names: &[&str]) -> Result<Self, GallopError> {
        Ok(Self { animals: names.iter().map(|a| Animal::load(dir, a)).collect::<Result<_, _>>()? })
    }

    /// Training and test patches under `split` (every rotation in
    /// `rotations`). The published protocol (the default split): train =
    /// horse and camel steps 0..34, test = their steps 34..48 and the whole
    /// elephant; with all three rotations 21,930 and 26,310 patches.
    pub fn protocol_data(
        &self,
        rotations: &[Rotation],
        nodes: usize,
        split: &Split,
    ) -> Result<(PatchData, PatchData), SemiRegError> {
        let (mut train, mut test) = (PatchData::new(nodes), PatchData::new(nodes));
        let mut scratch = Vec::new();
        for a in &self.animals {
            for &r in rotations {
                let set = PatchSet::new(&a.structure, r);
                for (t, pos) in a.steps.iter().enumerate() {
                    let data = if a.is_test(t, split) { &mut test } else { &mut train };
                    data.push_timestep(&set, pos, &mut scratch)?;
                }
            }
        }
        Ok((train, test))
    }
}

/// Test errors of one animal under the published protocol.
#[derive(Debug, Clone, serde::Serialize)]
pub struct AnimalReport {
    /// `horse`, `camel` or `elephant` (the names of GALLOP's files).
    pub animal: String,
    /// Test timesteps evaluated.
    pub test_steps: usize,
    /// Mean over test vertices and timesteps of the squared vertex error.
    pub mse_mean: f64,
    /// Standard deviation of the same per-vertex squared errors.
    pub mse_std: f64,
    /// Mean squared distance of the reconstructed vertices to the
    /// ground-truth semi-regular surface of the same timestep.
    pub p2s_mean: f64,
    /// Published vertex-to-vertex MSE.
    pub published_mse: f64,
    /// Published P2S (against the irregular original, which the data does
    /// not include per timestep: not the same reference surface).
    pub published_p2s: f64,
}

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum EvalError {
    /// Encoding or decoding failed.
    #[error(transparent)]
    Codec(#[from] crate::model::codec::CodecError),
    /// A distance query failed.
    #[error(transparent)]
    Distance(#[from] crate::mesh::DistanceError),
}

/// Reconstructs every test timestep (under `split`) of every animal with
/// `model` (rotation 0, as the published evaluation) and measures the errors.
pub fn evaluate(gallop: &Gallop, model: &crate::model::Cosma, split: &Split) -> Result<Vec<AnimalReport>, EvalError> {
    let mut reports = Vec::new();
    for a in &gallop.animals {
        let mut codec = crate::model::codec::MeshCodec::new(model, &a.structure)?;
        let mut errors = Vec::new();
        let mut p2s_sum = 0.0;
        let mut p2s_count = 0usize;
        let steps = a.test_steps(split);
        // One mesh per animal; only its positions change per timestep.
        let mut truth_mesh = TriMesh { positions: Vec::new(), faces: a.faces.clone() };
        let mut points: Vec<[f64; 3]> = Vec::new();
        for &t in &steps {
            let truth = &a.steps[t];
            let pred = codec.reconstruct(truth)?;
            for (p, q) in pred.chunks_exact(3).zip(truth.chunks_exact(3)) {
                errors.push((0..3).map(|c| ((p[c] - q[c]) as f64).powi(2)).sum::<f64>());
            }
            truth_mesh.positions.clear();
            truth_mesh.positions.extend(truth.chunks_exact(3).map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]));
            let surface = crate::mesh::Surface::new(&truth_mesh)?;
            points.clear();
            points.extend(pred.chunks_exact(3).map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]));
            let d = surface.p2s(&points)?;
            p2s_sum += d.mean * d.count as f64;
            p2s_count += d.count;
        }
        let n = errors.len().max(1) as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let var = errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n;
        let (published_mse, published_p2s) = published(&a.name).unwrap_or((f64::NAN, f64::NAN));
        reports.push(AnimalReport {
            animal: a.name.clone(),
            test_steps: steps.len(),
            mse_mean: mean,
            mse_std: var.sqrt(),
            p2s_mean: p2s_sum / p2s_count.max(1) as f64,
            published_mse,
            published_p2s,
        });
    }
    Ok(reports)
}
