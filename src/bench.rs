//! Timings of the hot paths, printed by `cosma bench`. Figures are medians
//! over repeated runs in one process, so ratios between lines are meaningful
//! even on a shared, noisy machine.

use crate::mesh::TriMesh;
use crate::semireg::{ingest, PatchSet, Rotation, SemiRegError};
use std::fmt;
use std::time::Instant;

/// Results of [`patches`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct PatchBench {
    /// Mesh vertices.
    pub vertices: usize,
    /// Patches (base faces).
    pub patches: usize,
    /// Refinement level.
    pub level: u32,
    /// Stored nodes gathered per timestep over the three rotations.
    pub nodes: usize,
    /// Iterations timed.
    pub iterations: usize,
    /// Recovering the patch grids from connectivity, once per component.
    pub ingest_ms: f64,
    /// Building the three rotations' gather tables, once per component.
    pub tables_ms: f64,
    /// Gathering all padded patches of one timestep, 3 rotations (median).
    pub extract_us: f64,
    /// The same with zero-mean centring per patch (median).
    pub extract_centred_us: f64,
    /// Reassembling one rotation's patches into per-vertex values (median).
    pub reassemble_us: f64,
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

fn time_us(iterations: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm caches and page in the buffers
    median(
        (0..iterations)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e6
            })
            .collect(),
    )
}

/// Times patch extraction for `mesh` (semi-regular over `base`) from
/// positions already in memory.
pub fn patches(mesh: &TriMesh, base: &TriMesh, iterations: usize) -> Result<PatchBench, SemiRegError> {
    let iterations = iterations.max(1);
    let t = Instant::now();
    let sr = ingest(mesh, base, None)?;
    let ingest_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let sets: Vec<PatchSet> = Rotation::ALL.iter().map(|&r| PatchSet::new(&sr, r)).collect();
    let tables_ms = t.elapsed().as_secs_f64() * 1e3;
    let values: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect();
    let per_rotation = sets[0].num_patches() * sets[0].padded_len() * 3;
    let mut out = vec![0f32; 3 * per_rotation];
    let mut means = vec![0f32; 3 * sets[0].num_patches() * 3];
    let extract_us = time_us(iterations, || {
        for (set, o) in sets.iter().zip(out.chunks_exact_mut(per_rotation)) {
            set.gather(&values, 3, o).expect("buffer sizes match");
        }
    });
    let extract_centred_us = time_us(iterations, || {
        for ((set, o), m) in
            sets.iter().zip(out.chunks_exact_mut(per_rotation)).zip(means.chunks_exact_mut(sets[0].num_patches() * 3))
        {
            set.gather_centred(&values, 3, o, m).expect("buffer sizes match");
        }
    });
    sets[0].gather(&values, 3, &mut out[..per_rotation])?;
    let mut back = vec![0f32; values.len()];
    let reassemble_us = time_us(iterations, || {
        sets[0].reassemble_padded(&out[..per_rotation], 3, &mut back).expect("buffer sizes match");
    });
    Ok(PatchBench {
        vertices: mesh.num_vertices(),
        patches: sr.num_patches(),
        level: sr.level(),
        nodes: 3 * sets[0].num_patches() * sets[0].padded_len(),
        iterations,
        ingest_ms,
        tables_ms,
        extract_us,
        extract_centred_us,
        reassemble_us,
    })
}

impl fmt::Display for PatchBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "mesh: {} vertices, {} patches, level {}", self.vertices, self.patches, self.level)?;
        writeln!(f, "ingest (once per component): {:.2} ms", self.ingest_ms)?;
        writeln!(f, "gather tables, 3 rotations (once per component): {:.2} ms", self.tables_ms)?;
        writeln!(
            f,
            "extract all padded patches, 3 rotations, one timestep: {:.1} us ({} nodes, median of {})",
            self.extract_us, self.nodes, self.iterations
        )?;
        writeln!(f, "extract + zero-mean centring, 3 rotations: {:.1} us", self.extract_centred_us)?;
        write!(f, "reassemble one rotation to vertices: {:.1} us", self.reassemble_us)
    }
}
