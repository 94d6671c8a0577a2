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

/// Why the GALLOP data cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum GallopError {
    /// A mesh file is missing or malformed.
    #[error(transparent)]
    Io(#[from] IoError),
    /// A timestep is not semi-regular over its base mesh.
    #[error("{path}: {source}")]
    Structure { path: PathBuf, source: SemiRegError },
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
    /// Loads `dir/base/<name>.obj` and `dir/runs/version_0/<name>/gallop-XX.obj`.
    pub fn load(dir: &Path, name: &str) -> Result<Self, GallopError> {
        let base = io::read_obj(dir.join(format!("base/{name}.obj")))?;
        let mut steps = Vec::with_capacity(STEPS);
        let mut structure = None;
        let mut faces = Vec::new();
        for t in 0..STEPS {
            let path = dir.join(format!("runs/version_0/{name}/gallop-{t:02}.obj"));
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
        Ok(Self { name: name.to_string(), base, structure: structure.expect("48 steps"), faces, steps })
    }

    /// Whether timestep `t` is a test timestep under the published protocol.
    pub fn is_test(&self, t: usize) -> bool {
        self.name == UNSEEN || t >= SPLIT
    }

    /// The test timesteps.
    pub fn test_steps(&self) -> Vec<usize> {
        (0..self.steps.len()).filter(|&t| self.is_test(t)).collect()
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
        Ok(Self { animals: ANIMALS.iter().map(|a| Animal::load(dir, a)).collect::<Result<_, _>>()? })
    }

    /// Training and test patches of the published protocol (every rotation
    /// in `rotations`): train = horse and camel steps 0..34, test = their
    /// steps 34..48 and the whole elephant. With all three rotations: 21,930
    /// and 26,310 patches.
    pub fn protocol_data(&self, rotations: &[Rotation], nodes: usize) -> Result<(PatchData, PatchData), SemiRegError> {
        let (mut train, mut test) = (PatchData::new(nodes), PatchData::new(nodes));
        let mut scratch = Vec::new();
        for a in &self.animals {
            for &r in rotations {
                let set = PatchSet::new(&a.structure, r);
                for (t, pos) in a.steps.iter().enumerate() {
                    let data = if a.is_test(t) { &mut test } else { &mut train };
                    data.push_timestep(&set, pos, &mut scratch)?;
                }
            }
        }
        Ok((train, test))
    }
}
