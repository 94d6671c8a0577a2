//! A synthetic crash campaign: cosma's own demo and test data for the
//! branch analysis.
//!
//! A campaign is `runs` simulation runs of `steps` timesteps each, with two
//! components meshed like a solver would mesh them (irregular triangles,
//! graded rows, sharp corners, open ends):
//!
//! - `rail`: a thin-walled 0.06 x 0.08 x 0.6 m tube crushed axially from its
//!   `x = L` end (symmetric folding mode), with a known branching instability
//!   on its `y = -W/2` wall around `x = 0.3 L`: a dent that grows from an
//!   onset step and goes outward (branch 0), inward (branch 1) or, with three
//!   branches, becomes an axial shear bump (branch 2).
//! - `crossmember`: a 0.04 x 0.04 x 0.4 m tube that only sags mildly, with
//!   run-to-run noise and no branch.
//!
//! Every run of a component has the same connectivity and rest shape; runs
//! differ by their branch and by smooth seeded noise (no per-vertex noise:
//! solver output is smooth). Positions are computed on demand, so a campaign
//! costs memory only for its rest meshes. [`Campaign::truth`] records which
//! run took which branch and where the instability lives, for the tests of
//! the analysis to compare against.

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use cosma::mesh::geometry::{add, dist2, scale};
use cosma::mesh::io::d3plot::write::{
    write_normal_termination, FamilyWriter, PartOut, ShellModel, ShellOut, WriteError, WriteOptions,
};
use cosma::mesh::io::write_mesh;
use cosma::mesh::{IoError, TriMesh};

/// What campaign to generate; see [`Campaign::new`] for the valid ranges.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CampaignSpec {
    /// Number of simulation runs.
    pub runs: usize,
    /// Timesteps per run; step 0 is the undeformed rest shape.
    pub steps: usize,
    /// Seed of everything random: meshes, branch labels, run noise.
    pub seed: u64,
    /// Branches of the rail's instability: 1 (none), 2 (dent out / in) or 3
    /// (plus an axial shear bump).
    pub branches: usize,
    /// Vertices of the rail, roughly; the crossmember gets 40 % of that.
    pub vertices: usize,
}

impl Default for CampaignSpec {
    fn default() -> Self {
        Self { runs: 12, steps: 20, seed: 1, branches: 2, vertices: 5000 }
    }
}

/// Why a campaign could not be made, written or read back.
///
/// The I/O and JSON causes are part of the message, not a `source()`, so an
/// `anyhow` chain (`{:#}`) does not print them twice.
#[derive(Debug, thiserror::Error)]
pub enum CrashError {
    /// A field of [`CampaignSpec`] is out of range.
    #[error("campaign spec: {field} = {value} is invalid: {reason}")]
    Spec {
        /// The field's name.
        field: &'static str,
        /// The value given.
        value: String,
        /// The valid range.
        reason: &'static str,
    },
    /// Creating a directory or reading a file failed.
    #[error("{}: {error}", path.display())]
    Io {
        /// The directory or file concerned.
        path: PathBuf,
        /// What the operating system said.
        error: std::io::Error,
    },
    /// Writing a mesh file failed (the error names the file).
    #[error(transparent)]
    Mesh(#[from] IoError),
    /// Writing a d3plot family failed.
    #[error("{}: {error}", dir.display())]
    D3plot {
        /// The run directory.
        dir: PathBuf,
        /// What the writer said.
        error: WriteError,
    },
    /// `truth.json` could not be written or parsed.
    #[error("{}: {error}", path.display())]
    Json {
        /// The file concerned.
        path: PathBuf,
        /// What serde_json said.
        error: serde_json::Error,
    },
}

/// Where a component's instability lives, in its rest frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Region {
    /// Lower corner of the core box: inside it the final instability
    /// displacement is at least 40 % of its peak.
    pub min: [f64; 3],
    /// Upper corner of the core box.
    pub max: [f64; 3],
    /// Distance from the box beyond which the instability displaces nothing
    /// at all; it includes one longest mesh edge, so a face whose centroid is
    /// farther than this has all its corners outside the region too.
    pub influence: f64,
}

impl Region {
    /// Euclidean distance from `p` to the core box (0 inside).
    pub fn distance(&self, p: [f64; 3]) -> f64 {
        let d: [f64; 3] = std::array::from_fn(|a| (self.min[a] - p[a]).max(p[a] - self.max[a]).max(0.0));
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    }

    /// Centre of the core box.
    pub fn centre(&self) -> [f64; 3] {
        std::array::from_fn(|a| 0.5 * (self.min[a] + self.max[a]))
    }
}

/// One component of every run: its name, rest mesh and instability.
#[derive(Debug, Clone)]
pub struct Component {
    /// File-system name (`rail`, `crossmember`).
    pub name: String,
    /// The rest shape (step 0), the same for every run.
    pub rest: TriMesh,
    /// How many branches its deformation has (1: none).
    pub branches: usize,
    /// Where the branches differ; `None` when there is only one.
    pub region: Option<Region>,
}

/// One run: its name and the branch each component took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// Directory name, `run-000`, `run-001`, ...
    pub name: String,
    /// Branch per component name (0 for a component without branches).
    pub branch: BTreeMap<String, usize>,
    /// Step from which the instability grows, per component that has one
    /// (the displacement is exactly zero up to and including it).
    pub onset: BTreeMap<String, usize>,
}

/// The ground truth of a component, as written to `truth.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComponentTruth {
    /// Component name (`rail`, `crossmember`): the folder of its meshes in
    /// each run directory.
    pub name: String,
    /// Number of branches (1: none).
    pub branches: usize,
    /// What each branch looks like, indexed by branch.
    pub branch_labels: Vec<String>,
    /// Where the branches differ, in the rest frame.
    pub region: Option<Region>,
    /// Vertices of its mesh.
    pub vertices: usize,
    /// Faces of its mesh.
    pub faces: usize,
}

/// Everything a test of the analysis needs to know about a campaign; written
/// as `truth.json` beside the runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// What the campaign is, for a human.
    pub description: String,
    /// The seed it was generated with.
    pub seed: u64,
    /// Timesteps per run.
    pub steps: usize,
    /// Where the files are, relative to the campaign directory.
    pub layout: String,
    /// The runs, in order.
    pub runs: Vec<RunInfo>,
    /// The components, in order.
    pub components: Vec<ComponentTruth>,
}

/// File name of the ground truth inside a campaign directory.
pub const TRUTH_FILE: &str = "truth.json";

impl Truth {
    /// Reads a `truth.json` written by [`Campaign::write`].
    pub fn load(path: impl AsRef<Path>) -> Result<Self, CrashError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|error| CrashError::Io { path: path.into(), error })?;
        serde_json::from_str(&text).map_err(|error| CrashError::Json { path: path.into(), error })
    }
}

/// What [`Campaign::write`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteSummary {
    /// The campaign directory.
    pub dir: PathBuf,
    /// Mesh files written.
    pub files: usize,
    /// Bytes of all mesh files.
    pub bytes: u64,
    /// The ground-truth file.
    pub truth: PathBuf,
}

// Rail geometry (metres). The rail runs along +x; the width is along y.
const RAIL_W: f64 = 0.06;
const RAIL_H: f64 = 0.08;
pub(crate) const RAIL_L: f64 = 0.6;
/// Row spacing factor at `x = 0` and `x = L`: finer where the folds are.
const RAIL_GRADE: [f64; 2] = [1.25, 0.7];
/// Where the crush front stops, as a fraction of L (nominal crush speed).
pub(crate) const CRUSH_END: f64 = 0.55;
/// Length that stays of crushed material (`dx'/dx` behind the front).
const COMPRESSION: f64 = 0.3;
/// Width of the ramp from uncrushed to crushed; many rows wide, so every
/// triangle sees a nearly affine map and none inverts.
const RAMP: f64 = 0.08;
const FOLD_WAVELENGTH: f64 = 0.045;
const FOLD_AMPLITUDE: f64 = 0.01;
/// The instability: on side 3 (`y = -W/2`), centred at `x = 0.3 L`.
const DENT_SIDE: u8 = 3;
const DENT_X: f64 = 0.3 * RAIL_L;
const DENT_RADIUS: f64 = 0.06;
pub(crate) const DENT_AMPLITUDE: f64 = 0.012;
const DENT_ONSET: f64 = 0.35;
/// The core box holds the points where the final dent is at least this
/// fraction of its peak.
pub(crate) const CORE_FRACTION: f64 = 0.4;
/// Amplitude (each of y and z) of the per-run whole-rail bend.
const BEND_NOISE: f64 = 0.0015;

// Crossmember: along +y from the rail's +y wall, near its uncrushed end.
pub(crate) const CROSS_W: f64 = 0.04;
const CROSS_H: f64 = 0.04;
pub(crate) const CROSS_L: f64 = 0.4;
const CROSS_ORIGIN: [f64; 3] = [0.08, RAIL_W / 2.0, 0.0];
const CROSS_FRACTION: f64 = 0.4;
pub(crate) const CROSS_SAG: f64 = 0.006;

/// Positions are rounded to 0.1 µm, like a solver's single-precision output;
/// the OBJ files then hold exactly what [`Campaign::positions`] returns in
/// short lines.
fn quantize(p: [f64; 3]) -> [f64; 3] {
    p.map(|v| (v * 1e7).round() / 1e7 + 0.0)
}

fn smoothstep(a: f64) -> f64 {
    let a = a.clamp(0.0, 1.0);
    a * a * (3.0 - 2.0 * a)
}

/// `∫_0^a smoothstep`, continued linearly beyond 1.
fn smoothstep_integral(a: f64) -> f64 {
    if a <= 0.0 {
        0.0
    } else if a < 1.0 {
        a * a * a - 0.5 * a * a * a * a
    } else {
        a - 0.5
    }
}

/// The dent's shape along the axis: C1, and exactly zero from `r = 1` on.
fn bump(r: f64) -> f64 {
    let q = 1.0 - r * r;
    if q > 0.0 {
        q * q
    } else {
        0.0
    }
}

/// Independent seeds for independent streams (mesh, labels, run `i`).
fn derive_seed(seed: u64, stream: u64, index: u64) -> u64 {
    // splitmix64 finaliser: nearby inputs give unrelated outputs.
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A tube's placement: world = origin + x·axis + a·across + b·up, with
/// `axis × across = up` so that faces built counter-clockwise in the section
/// face outward in the world too.
#[derive(Debug, Clone, Copy)]
struct Frame {
    origin: [f64; 3],
    axis: [f64; 3],
    across: [f64; 3],
    up: [f64; 3],
}

impl Frame {
    fn point(&self, local: [f64; 3]) -> [f64; 3] {
        add(add(self.origin, scale(self.axis, local[0])), add(scale(self.across, local[1]), scale(self.up, local[2])))
    }

    fn vector(&self, local: [f64; 3]) -> [f64; 3] {
        add(scale(self.axis, local[0]), add(scale(self.across, local[1]), scale(self.up, local[2])))
    }
}

/// Where a tube vertex sits on the undeformed tube: axial `x`, the side it
/// belongs to (0 bottom, 1 `+a`, 2 top, 3 `-a`, counter-clockwise) and `u` in
/// `[0, 1)` along that side; corner `s` is `(side s, u = 0)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Material {
    x: f64,
    side: u8,
    pub(crate) u: f64,
}

#[derive(Debug, Clone, Copy)]
struct TubeShape {
    width: f64,
    height: f64,
    length: f64,
    grade: [f64; 2],
    vertices: usize,
}

impl TubeShape {
    fn side_length(&self, side: u8) -> f64 {
        if side.is_multiple_of(2) {
            self.width
        } else {
            self.height
        }
    }

    /// The point of the section at `(side, u)`.
    fn section(&self, side: u8, u: f64) -> [f64; 2] {
        let (w, h) = (self.width / 2.0, self.height / 2.0);
        match side {
            0 => [-w + u * self.width, -h],
            1 => [w, -h + u * self.height],
            2 => [w - u * self.width, h],
            _ => [-w, h - u * self.height],
        }
    }

    fn local(&self, m: Material) -> [f64; 3] {
        let [a, b] = self.section(m.side, m.u);
        [m.x, a, b]
    }

    fn spacing_factor(&self, x: f64) -> f64 {
        self.grade[0] + (self.grade[1] - self.grade[0]) * (x / self.length)
    }
}

/// Outward unit normal of a side in section coordinates.
fn side_normal(side: u8) -> [f64; 2] {
    match side {
        0 => [0.0, -1.0],
        1 => [1.0, 0.0],
        2 => [0.0, 1.0],
        _ => [-1.0, 0.0],
    }
}

/// One row of vertices: its nominal axial position and vertex count per side.
struct RowPlan {
    x: f64,
    per_side: [usize; 4],
}

fn plan_rows(shape: &TubeShape, h: f64, rng: &mut StdRng) -> Vec<RowPlan> {
    // Rows √3/2 of the in-row spacing apart make near-equilateral triangles.
    let mut xs = vec![0.0];
    while let Some(&x) = xs.last().filter(|&&x| x < shape.length) {
        let dx = h * 0.75f64.sqrt() * shape.spacing_factor(x.min(shape.length)) * (1.0 + rng.random_range(-0.15..0.15));
        xs.push(x + dx);
    }
    let stretch = shape.length / xs[xs.len() - 1];
    xs.iter()
        .map(|&x| {
            let x = x * stretch;
            let local = h * shape.spacing_factor(x);
            // A count that wanders by one between rows is what mixes the
            // valences, as in a solver's free mesh.
            let per_side = std::array::from_fn(|s| {
                let n = shape.side_length(s as u8) / local + rng.random_range(-0.75..0.75);
                (n.round() as usize).max(2)
            });
            RowPlan { x, per_side }
        })
        .collect()
}

/// Stitches two rows of one side (corner to corner, both ends shared with the
/// neighbouring sides), always closing the shorter diagonal next.
fn zipper(lo: &[u32], hi: &[u32], pos: &[[f64; 3]], faces: &mut Vec<[u32; 3]>) {
    let (n1, n2) = (lo.len() - 1, hi.len() - 1);
    let p_of = |v: u32| pos[v as usize];
    let (mut p, mut q) = (0, 0);
    while p < n1 || q < n2 {
        let advance_lo = if p == n1 {
            false
        } else if q == n2 {
            true
        } else {
            dist2(p_of(lo[p + 1]), p_of(hi[q])) <= dist2(p_of(lo[p]), p_of(hi[q + 1]))
        };
        if advance_lo {
            faces.push([lo[p], lo[p + 1], hi[q]]);
            p += 1;
        } else {
            faces.push([lo[p], hi[q + 1], hi[q]]);
            q += 1;
        }
    }
}

/// An irregularly meshed open rectangular tube and how it sits in the world.
#[derive(Debug, Clone)]
pub(crate) struct Tube {
    shape: TubeShape,
    frame: Frame,
    pub(crate) material: Vec<Material>,
    /// Unrounded world rest positions, the base every step displaces.
    rest: Vec<[f64; 3]>,
    mesh: TriMesh,
    /// Rows of vertices along the axis (each corner line has `rows - 1` edges).
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) rows: usize,
    max_edge: f64,
}

impl Tube {
    fn new(shape: TubeShape, frame: Frame, seed: u64) -> Self {
        let perimeter = 2.0 * (shape.width + shape.height);
        let area = perimeter * shape.length;
        let mean_grade = 0.5 * (shape.grade[0] + shape.grade[1]);
        // Vertex density of near-equilateral rows: 1 / (h · √3/2 · h).
        let mut h = (area / (0.75f64.sqrt() * shape.vertices as f64)).sqrt() / mean_grade;
        let mut plan = Vec::new();
        for _ in 0..8 {
            plan = plan_rows(&shape, h, &mut StdRng::seed_from_u64(seed));
            let count: usize = plan.iter().map(|r| r.per_side.iter().sum::<usize>()).sum();
            let ratio = count as f64 / shape.vertices as f64;
            if (ratio - 1.0).abs() < 0.02 {
                break;
            }
            h *= ratio.sqrt();
        }
        let mut rng = StdRng::seed_from_u64(derive_seed(seed, 1, 0));
        let rows = plan.len();
        let mut material = Vec::new();
        let mut ring_start = Vec::with_capacity(rows);
        for (i, row) in plan.iter().enumerate() {
            ring_start.push(material.len() as u32);
            // Interior rows wobble axially by a fraction of the smaller gap
            // to their neighbours (rows never cross); the end rows stay flat.
            let x_jitter =
                if i == 0 || i + 1 == rows { 0.0 } else { 0.15 * (row.x - plan[i - 1].x).min(plan[i + 1].x - row.x) };
            for side in 0..4u8 {
                let n = row.per_side[side as usize];
                for j in 0..n {
                    let u = if j == 0 { 0.0 } else { (j as f64 + rng.random_range(-0.25..0.25)) / n as f64 };
                    let x = row.x + x_jitter * rng.random_range(-1.0..1.0);
                    material.push(Material { x, side, u });
                }
            }
        }
        let local: Vec<[f64; 3]> = material.iter().map(|&m| shape.local(m)).collect();
        // The vertices of side `s` of row `i`, corner to corner.
        let side_of = |i: usize, s: usize| -> Vec<u32> {
            let start = ring_start[i] + plan[i].per_side[..s].iter().sum::<usize>() as u32;
            let mut v: Vec<u32> = (start..start + plan[i].per_side[s] as u32).collect();
            let next = if s == 3 { ring_start[i] } else { start + plan[i].per_side[s] as u32 };
            v.push(next);
            v
        };
        let mut faces = Vec::new();
        for i in 0..rows - 1 {
            for s in 0..4 {
                zipper(&side_of(i, s), &side_of(i + 1, s), &local, &mut faces);
            }
        }
        let rest: Vec<[f64; 3]> = local.iter().map(|&p| frame.point(p)).collect();
        let mesh = TriMesh { positions: rest.iter().map(|&p| quantize(p)).collect(), faces };
        let max_edge = mesh
            .faces
            .iter()
            .flat_map(|f| (0..3).map(move |k| (f[k], f[(k + 1) % 3])))
            .map(|(a, b)| dist2(rest[a as usize], rest[b as usize]))
            .fold(0.0, f64::max)
            .sqrt();
        Self { shape, frame, material, rest, mesh, rows, max_edge }
    }

    /// World positions from local displacements `(axial, across, up)`.
    fn displaced(&self, mut displacement: impl FnMut(usize, Material) -> [f64; 3]) -> Vec<[f64; 3]> {
        self.material
            .iter()
            .enumerate()
            .map(|(v, &m)| quantize(add(self.rest[v], self.frame.vector(displacement(v, m)))))
            .collect()
    }
}

/// The seeded noise of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RunParams {
    /// The rail's branch in this run (index into its branch labels).
    pub(crate) branch: usize,
    pub(crate) fold_amplitude: f64,
    pub(crate) fold_phase: f64,
    pub(crate) crush_speed: f64,
    pub(crate) dent_amplitude: f64,
    /// Time (in steps, fractional) at which the dent starts to grow. A
    /// continuous onset: whole-step onsets made the late-window summaries
    /// of one branch fall into sub-clusters by onset step.
    pub(crate) onset: f64,
    /// Whole-rail bend at the last step, `(y, z)` at `x = L`.
    pub(crate) bend: [f64; 2],
    pub(crate) cross_sag: f64,
    pub(crate) cross_wave: f64,
    pub(crate) cross_sway: f64,
    pub(crate) cross_shortening: f64,
}

impl RunParams {
    fn draw(seed: u64, run: usize, steps: usize, branch: usize) -> Self {
        let mut rng = StdRng::seed_from_u64(derive_seed(seed, 2, run as u64));
        let mut within = |f: f64| 1.0 + rng.random_range(-f..=f);
        let fold_amplitude = FOLD_AMPLITUDE * within(0.15);
        let crush_speed = within(0.05);
        let dent_amplitude = DENT_AMPLITUDE * within(0.2);
        let fold_phase = rng.random_range(-0.3..=0.3);
        let last = steps - 1;
        let nominal = (DENT_ONSET * steps as f64).round() as i64;
        let onset = (nominal as f64 + rng.random_range(-1.0..=1.0)).clamp(0.0, last as f64 - 1.0);
        let bend = [rng.random_range(-1.0..=1.0) * BEND_NOISE, rng.random_range(-1.0..=1.0) * BEND_NOISE];
        // The crossmember has no branch, so its scatter must have no gaps
        // either: it is Gaussian (cut at 2.5σ), on a stream of its own.
        // Uniform draws of a dozen runs leave chance gaps wide enough that
        // any honest clusterer splits the runs in two.
        let mut cross = StdRng::seed_from_u64(derive_seed(seed, 4, run as u64));
        let mut gauss = |sd: f64| loop {
            let z: f64 = cross.sample(rand_distr::StandardNormal);
            if z.abs() <= 2.5 {
                break sd * z;
            }
        };
        let cross_sag = CROSS_SAG * (1.0 + gauss(0.1));
        let cross_shortening = 0.01 * (1.0 + gauss(0.1));
        let cross_wave = gauss(0.0004);
        let cross_sway = gauss(0.0005);
        Self {
            branch,
            fold_amplitude,
            fold_phase,
            crush_speed,
            dent_amplitude,
            onset,
            bend,
            cross_sag,
            cross_wave,
            cross_sway,
            cross_shortening,
        }
    }
}

pub(crate) const RAIL: usize = 0;
pub(crate) const CROSSMEMBER: usize = 1;

const BRANCH_LABELS: [&str; 3] =
    ["outward dent of the y = -W/2 wall", "inward dent of the y = -W/2 wall", "axial shear bump on the y = -W/2 wall"];

/// A generated campaign: rest meshes, runs and their parameters; positions
/// of any run, component and step on demand.
#[derive(Debug, Clone)]
pub struct Campaign {
    pub(crate) spec: CampaignSpec,
    pub(crate) tubes: Vec<Tube>,
    components: Vec<Component>,
    runs: Vec<RunInfo>,
    pub(crate) params: Vec<RunParams>,
}

impl Campaign {
    /// Generates the meshes and draws the runs. The spec needs `runs >= 1`,
    /// `steps >= 2`, `branches` in `1..=3` and `vertices` in
    /// `500..=2_000_000`; the error names the field that is not.
    pub fn new(spec: &CampaignSpec) -> Result<Self, CrashError> {
        let bad = |field, value: usize, reason| CrashError::Spec { field, value: value.to_string(), reason };
        if spec.runs == 0 {
            return Err(bad("runs", spec.runs, "at least 1 run is needed"));
        }
        if spec.steps < 2 {
            return Err(bad("steps", spec.steps, "at least 2 steps are needed (rest and one deformed)"));
        }
        if !(1..=3).contains(&spec.branches) {
            return Err(bad("branches", spec.branches, "1 (no instability), 2 or 3 branches"));
        }
        if !(500..=2_000_000).contains(&spec.vertices) {
            return Err(bad("vertices", spec.vertices, "between 500 and 2000000"));
        }
        let (tubes, components) = parts(spec, spec.seed);
        // Round-robin labels, shuffled: balanced to within one run per branch.
        let mut labels: Vec<usize> = (0..spec.runs).map(|r| r % spec.branches).collect();
        labels.shuffle(&mut StdRng::seed_from_u64(derive_seed(spec.seed, 3, 0)));
        // One branch means no instability at all (not every run denting the
        // same way); the noise is drawn all the same, so a campaign with
        // and one without the instability differ only by the dent.
        let params: Vec<RunParams> = labels
            .iter()
            .enumerate()
            .map(|(r, &b)| {
                let p = RunParams::draw(spec.seed, r, spec.steps, b);
                if spec.branches == 1 {
                    RunParams { dent_amplitude: 0.0, ..p }
                } else {
                    p
                }
            })
            .collect();
        let runs = params
            .iter()
            .enumerate()
            .map(|(r, p)| {
                let branch = BTreeMap::from([("rail".to_string(), p.branch), ("crossmember".to_string(), 0)]);
                let onset = if spec.branches > 1 {
                    BTreeMap::from([("rail".to_string(), p.onset.floor() as usize)])
                } else {
                    BTreeMap::new()
                };
                RunInfo { name: format!("run-{r:03}"), branch, onset }
            })
            .collect();
        Ok(Self { spec: spec.clone(), tubes, components, runs, params })
    }

    /// The same campaign on another triangulation of the same parts: the
    /// meshes are drawn from `mesh_seed` instead of the campaign's seed
    /// (other rows, other vertices, other connectivity), the runs are the
    /// same (branches, noise: the same motion of every material point). What
    /// a solver writes when a part was meshed again. `mesh_seed` equal to
    /// the spec's seed gives this campaign back.
    #[allow(dead_code)] // the integration tests use it (they include this file)
    pub fn remeshed(&self, mesh_seed: u64) -> Campaign {
        let (tubes, components) = parts(&self.spec, mesh_seed);
        Campaign { tubes, components, ..self.clone() }
    }

    /// The spec it was made from.
    #[allow(dead_code)] // the integration tests use it (they include this file)
    pub fn spec(&self) -> &CampaignSpec {
        &self.spec
    }

    /// The components, `rail` first.
    pub fn components(&self) -> &[Component] {
        &self.components
    }

    /// The runs, in order.
    pub fn runs(&self) -> &[RunInfo] {
        &self.runs
    }

    /// Vertex positions of `component` in `run` at `step` (same order as the
    /// rest mesh). Deterministic; step 0 equals the rest positions.
    ///
    /// # Panics
    ///
    /// When an index is out of range (like slice indexing).
    pub fn positions(&self, run: usize, component: usize, step: usize) -> Vec<[f64; 3]> {
        assert!(step < self.spec.steps, "step {step} out of range (campaign has {} steps)", self.spec.steps);
        let params = &self.params[run];
        match component {
            RAIL => rail_positions(&self.tubes[RAIL], params, step, self.spec.steps),
            CROSSMEMBER => cross_positions(&self.tubes[CROSSMEMBER], params, step, self.spec.steps),
            _ => panic!("component {component} out of range (campaign has {})", self.components.len()),
        }
    }

    /// The mesh of `component` in `run` at `step`: rest connectivity,
    /// [`Campaign::positions`].
    ///
    /// # Panics
    ///
    /// When an index is out of range.
    pub fn mesh(&self, run: usize, component: usize, step: usize) -> TriMesh {
        TriMesh {
            positions: self.positions(run, component, step),
            faces: self.components[component].rest.faces.clone(),
        }
    }

    /// File stem of a step: `step-000`, `step-001`, ...
    pub fn step_name(step: usize) -> String {
        format!("step-{step:03}")
    }

    /// The ground truth of this campaign.
    pub fn truth(&self) -> Truth {
        let rail = &self.components[RAIL];
        let region = match &rail.region {
            Some(r) => {
                let c = r.centre();
                format!(
                    "instability on the y = {:.3} wall around x = {:.3} m (core box {:?}..{:?}, influence {:.4} m), \
                     growing from about step {}",
                    c[1],
                    c[0],
                    r.min,
                    r.max,
                    r.influence,
                    (DENT_ONSET * self.spec.steps as f64).round()
                )
            }
            None => "no instability (one branch)".into(),
        };
        let description = format!(
            "Synthetic crash campaign: {} runs x {} steps, seed {}. rail: {} x {} x {} m open tube along x, crushed \
             axially from x = {} towards x = {:.2} m with symmetric folding; {}. crossmember: {} x {} x {} m tube \
             along y that only sags, no branches. Step 0 is the rest shape; positions in metres.",
            self.spec.runs,
            self.spec.steps,
            self.spec.seed,
            RAIL_W,
            RAIL_H,
            RAIL_L,
            RAIL_L,
            CRUSH_END * RAIL_L,
            region,
            CROSS_W,
            CROSS_H,
            CROSS_L
        );
        let components = self
            .components
            .iter()
            .map(|c| ComponentTruth {
                name: c.name.clone(),
                branches: c.branches,
                branch_labels: if c.branches > 1 {
                    BRANCH_LABELS[..c.branches].iter().map(|s| s.to_string()).collect()
                } else {
                    vec!["no instability".into()]
                },
                region: c.region.clone(),
                vertices: c.rest.num_vertices(),
                faces: c.rest.num_faces(),
            })
            .collect();
        Truth {
            description,
            seed: self.spec.seed,
            steps: self.spec.steps,
            layout: "<run>/<component>/step-NNN.obj".into(),
            runs: self.runs.clone(),
            components,
        }
    }

    /// Writes every step of every run and component as
    /// `dir/<run>/<component>/<step_name>.obj`, and `dir/truth.json`.
    pub fn write(&self, dir: &Path) -> Result<WriteSummary, CrashError> {
        let mkdir = |path: PathBuf| std::fs::create_dir_all(&path).map_err(|error| CrashError::Io { path, error });
        for run in &self.runs {
            for c in &self.components {
                mkdir(dir.join(&run.name).join(&c.name))?;
            }
        }
        let jobs: Vec<(usize, usize)> =
            (0..self.runs.len()).flat_map(|r| (0..self.spec.steps).map(move |s| (r, s))).collect();
        let bytes = jobs
            .par_iter()
            .map(|&(r, step)| -> Result<u64, CrashError> {
                let mut bytes = 0;
                for (ci, c) in self.components.iter().enumerate() {
                    let path =
                        dir.join(&self.runs[r].name).join(&c.name).join(format!("{}.obj", Self::step_name(step)));
                    write_mesh(&path, &self.mesh(r, ci, step), None)?;
                    bytes += std::fs::metadata(&path).map_err(|error| CrashError::Io { path, error })?.len();
                }
                Ok(bytes)
            })
            .try_reduce(|| 0, |a, b| Ok(a + b))?;
        let truth = dir.join(TRUTH_FILE);
        let text = serde_json::to_string_pretty(&self.truth())
            .map_err(|error| CrashError::Json { path: truth.clone(), error })?;
        std::fs::write(&truth, text).map_err(|error| CrashError::Io { path: truth.clone(), error })?;
        Ok(WriteSummary { dir: dir.to_path_buf(), files: jobs.len() * self.components.len(), bytes, truth })
    }
}

/// Simulation time between two states of a d3plot run: 1 ms, a typical
/// crash output interval.
pub const STATE_INTERVAL: f64 = 1e-3;

/// The part id of each component in d3plot output (rail 1, crossmember 2).
pub fn part_id(component: usize) -> i64 {
    component as i64 + 1
}

impl Campaign {
    /// The model of one run as a solver writes it: the given components
    /// (indices into [`Campaign::components`]) as shell parts of one model,
    /// titled with their names (so cosma names the components the same as
    /// in the mesh-file layout), triangles as degenerate quads, nodes of
    /// each part after the previous part's.
    pub fn shell_model(&self, components: &[usize]) -> ShellModel {
        let mut model = ShellModel { title: "cosma crash campaign".into(), ..ShellModel::default() };
        for (p, &ci) in components.iter().enumerate() {
            let c = &self.components[ci];
            let offset = model.coordinates.len() as u32;
            model.coordinates.extend_from_slice(&c.rest.positions);
            for f in &c.rest.faces {
                let id = model.shells.len() as i64 + 1;
                let n = f.map(|v| v + offset);
                model.shells.push(ShellOut { id, nodes: [n[0], n[1], n[2], n[2]], part: p as u32 });
            }
            model.parts.push(PartOut { id: part_id(ci), title: c.name.clone() });
        }
        model.node_ids = (1..=model.coordinates.len() as i64).collect();
        model
    }

    /// Node coordinates of the model of [`Campaign::shell_model`] in `run`
    /// at `step`.
    pub fn model_positions(&self, run: usize, components: &[usize], step: usize) -> Vec<[f64; 3]> {
        components.iter().flat_map(|&ci| self.positions(run, ci, step)).collect()
    }

    /// Writes one run as a d3plot family in `dir` (states appended one by
    /// one, as the solver does), then LS-DYNA's normal termination line in
    /// `dir/d3hsp`. Returns the bytes written.
    pub fn write_d3plot_run(&self, dir: &Path, run: usize, options: &WriteOptions) -> Result<u64, CrashError> {
        let all: Vec<usize> = (0..self.components.len()).collect();
        let fail = |error| CrashError::D3plot { dir: dir.to_path_buf(), error };
        let mut writer = FamilyWriter::create(dir, &self.shell_model(&all), options).map_err(fail)?;
        for step in 0..self.spec.steps {
            let coordinates = self.model_positions(run, &all, step);
            writer.append_state(step as f64 * STATE_INTERVAL, &coordinates, None).map_err(fail)?;
        }
        let members = writer.finish().map_err(fail)?;
        write_normal_termination(dir).map_err(fail)?;
        let mut bytes = 0;
        for path in members {
            bytes += std::fs::metadata(&path).map_err(|error| CrashError::Io { path, error })?.len();
        }
        Ok(bytes)
    }

    /// Writes every run as a d3plot family `dir/<run>/d3plot, d3plot01, …`
    /// holding both components as parts (see [`Campaign::shell_model`]),
    /// and `dir/truth.json`.
    pub fn write_d3plot(&self, dir: &Path, options: &WriteOptions) -> Result<WriteSummary, CrashError> {
        let bytes = (0..self.runs.len())
            .into_par_iter()
            .map(|r| self.write_d3plot_run(&dir.join(&self.runs[r].name), r, options))
            .try_reduce(|| 0, |a, b| Ok(a + b))?;
        let mut files = 0;
        for run in &self.runs {
            let d = dir.join(&run.name);
            let entries = std::fs::read_dir(&d).map_err(|error| CrashError::Io { path: d.clone(), error })?;
            files += entries
                .filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().starts_with("d3plot"))
                .count();
        }
        let mut truth = self.truth();
        truth.layout = "<run>/d3plot (d3plot family; parts are the components, states the steps)".into();
        let path = dir.join(TRUTH_FILE);
        let text =
            serde_json::to_string_pretty(&truth).map_err(|error| CrashError::Json { path: path.clone(), error })?;
        std::fs::write(&path, text).map_err(|error| CrashError::Io { path: path.clone(), error })?;
        Ok(WriteSummary { dir: dir.to_path_buf(), files, bytes, truth: path })
    }
}

/// The rail and the crossmember meshed from `seed` (the campaign's seed,
/// or another for [`Campaign::remeshed`]), and their components.
fn parts(spec: &CampaignSpec, seed: u64) -> (Vec<Tube>, Vec<Component>) {
    let rail_shape =
        TubeShape { width: RAIL_W, height: RAIL_H, length: RAIL_L, grade: RAIL_GRADE, vertices: spec.vertices };
    let rail_frame = Frame { origin: [0.0; 3], axis: [1.0, 0.0, 0.0], across: [0.0, 1.0, 0.0], up: [0.0, 0.0, 1.0] };
    let cross_shape = TubeShape {
        width: CROSS_W,
        height: CROSS_H,
        length: CROSS_L,
        grade: [1.0, 1.0],
        vertices: (spec.vertices as f64 * CROSS_FRACTION).round() as usize,
    };
    let cross_frame =
        Frame { origin: CROSS_ORIGIN, axis: [0.0, 1.0, 0.0], across: [-1.0, 0.0, 0.0], up: [0.0, 0.0, 1.0] };
    let rail = Tube::new(rail_shape, rail_frame, derive_seed(seed, 0, RAIL as u64));
    let cross = Tube::new(cross_shape, cross_frame, derive_seed(seed, 0, CROSSMEMBER as u64));
    let region = (spec.branches > 1).then(|| dent_region(&rail));
    let components = vec![
        Component { name: "rail".into(), rest: rail.mesh.clone(), branches: spec.branches, region },
        Component { name: "crossmember".into(), rest: cross.mesh.clone(), branches: 1, region: None },
    ];
    (vec![rail, cross], components)
}

/// The rail's region: the core box where both factors of the dent shape are
/// at least √0.4 (so the product is at least 0.4 everywhere in it).
fn dent_region(rail: &Tube) -> Region {
    let shape = &rail.shape;
    let factor = CORE_FRACTION.sqrt();
    // bump(r) >= factor  <=>  r <= sqrt(1 - factor^(1/2)).
    let r_core = (1.0 - factor.sqrt()).sqrt() * DENT_RADIUS;
    // sin(π u) >= factor  <=>  u in [u0, 1 - u0].
    let u0 = factor.asin() / PI;
    let [_, a0, b0] = shape.local(Material { x: 0.0, side: DENT_SIDE, u: u0 });
    let [_, a1, b1] = shape.local(Material { x: 0.0, side: DENT_SIDE, u: 1.0 - u0 });
    let lo = rail.frame.point([DENT_X - r_core, a0.min(a1), b0.min(b1)]);
    let hi = rail.frame.point([DENT_X + r_core, a0.max(a1), b0.max(b1)]);
    // Rounded to the position grid so that truth.json reads back exactly;
    // the box only shrinks and the influence only grows.
    let min = std::array::from_fn(|k| (lo[k].min(hi[k]) * 1e7).ceil() / 1e7 + 0.0);
    let max = std::array::from_fn(|k| (lo[k].max(hi[k]) * 1e7).floor() / 1e7 + 0.0);
    // The support is the wall strip |x - x_c| < R; its farthest point from
    // the box is a corner of that strip.
    let along = DENT_RADIUS - r_core;
    let across = u0 * shape.side_length(DENT_SIDE);
    let influence = (along * along + across * across).sqrt() + rail.max_edge;
    Region { min, max, influence: (influence * 1e7).ceil() / 1e7 }
}

/// Amplitude of the instability at `step`: zero up to the onset, then a
/// smooth growth to the full amplitude at the last step.
pub(crate) fn dent_growth(params: &RunParams, step: usize, steps: usize) -> f64 {
    let last = steps - 1;
    let (t, onset) = (step as f64, params.onset);
    if t <= onset || last as f64 <= onset {
        return 0.0;
    }
    params.dent_amplitude * smoothstep((t - onset) / (last as f64 - onset))
}

/// The branch's displacement `(axial, across, up)` in the rail's frame, for
/// the vertex at `m` with the growth `amplitude`.
pub(crate) fn dent_displacement(branch: usize, amplitude: f64, m: Material) -> [f64; 3] {
    if amplitude == 0.0 || m.side != DENT_SIDE {
        return [0.0; 3];
    }
    let shape = bump((m.x - DENT_X).abs() / DENT_RADIUS) * (PI * m.u).sin();
    if shape == 0.0 {
        return [0.0; 3];
    }
    let d = amplitude * shape;
    let [na, nb] = side_normal(m.side);
    match branch {
        0 => [0.0, d * na, d * nb],
        1 => [0.0, -d * na, -d * nb],
        _ => [d, 0.0, 0.0],
    }
}

pub(crate) fn rail_positions(tube: &Tube, params: &RunParams, step: usize, steps: usize) -> Vec<[f64; 3]> {
    let t = step as f64 / (steps - 1) as f64;
    let length = tube.shape.length;
    let front = length - (1.0 - CRUSH_END) * length * params.crush_speed * t;
    let dent = dent_growth(params, step, steps);
    tube.displaced(|_, m| {
        let a = (m.x - front) / RAMP;
        // dx'/dx = 1 - (1 - c)·s >= c > 0: the axis never folds back on itself.
        let axial = -(1.0 - COMPRESSION) * RAMP * smoothstep_integral(a);
        // The symmetric mode: adjacent walls fold in opposite directions,
        // corners (u = 0) stay on the crease line.
        let sign = if m.side % 2 == 0 { 1.0 } else { -1.0 };
        let fold = sign
            * params.fold_amplitude
            * smoothstep(a)
            * (2.0 * PI * m.x / FOLD_WAVELENGTH + params.fold_phase).sin()
            * (PI * m.u).sin();
        let [na, nb] = side_normal(m.side);
        let bend = (m.x / length).powi(2) * t;
        let d = dent_displacement(params.branch, dent, m);
        [axial + d[0], fold * na + bend * params.bend[0] + d[1], fold * nb + bend * params.bend[1] + d[2]]
    })
}

fn cross_positions(tube: &Tube, params: &RunParams, step: usize, steps: usize) -> Vec<[f64; 3]> {
    let t = step as f64 / (steps - 1) as f64;
    let length = tube.shape.length;
    // Whole sections move together (bending and a slight shortening), so
    // no face of the crossmember can invert.
    tube.displaced(|_, m| {
        let eta = m.x / length;
        let sag = -params.cross_sag * t * t * (PI * eta).sin() + params.cross_wave * t * (2.0 * PI * eta).sin();
        [-params.cross_shortening * t * m.x, params.cross_sway * t * (PI * eta).sin(), sag]
    })
}
