//! The embeddings of one component: for every run and timestep, the latents
//! of every patch (`patches x latent`; their concatenation is the shape
//! embedding), and the views the analysis takes of them.

use super::{AnalysisError, Projection};
use ndarray::Array2;

/// One run of one component: its timesteps in order and their latents.
#[derive(Debug, Clone, PartialEq)]
pub struct RunEmbedding {
    /// Run name (its directory).
    pub name: String,
    /// Step numbers, ascending.
    pub steps: Vec<u32>,
    /// `steps x patches x latent`, row-major.
    pub latents: Vec<f32>,
    /// When each step was written, ascending: the solver's simulation
    /// time where every step has one, else the step numbers. What runs
    /// are aligned by when they are compared at the same moment
    /// ([`super::envelope`]).
    pub times: Vec<f64>,
}

impl RunEmbedding {
    /// A run whose steps' numbers stand for their times.
    pub fn new(name: impl Into<String>, steps: Vec<u32>, latents: Vec<f32>) -> Self {
        let times = steps.iter().map(|&s| s as f64).collect();
        Self { name: name.into(), steps, latents, times }
    }

    /// The same run with the solver's time of each step (`times`, one per
    /// step; [`Embeddings::push`] checks them).
    pub fn with_times(self, times: Vec<f64>) -> Self {
        Self { times, ..self }
    }
}

/// All runs of one component.
#[derive(Debug, Clone, PartialEq)]
pub struct Embeddings {
    patches: usize,
    latent: usize,
    runs: Vec<RunEmbedding>,
}

/// The 2D PCA of shape (or patch) embeddings, split back per run.
#[derive(Debug, Clone, PartialEq)]
pub struct Embedding2d {
    /// The PCA fitted over all runs and timesteps; its explained variance
    /// says how much of the spread the plane shows.
    pub projection: Projection,
    /// Per run, one point per timestep.
    pub points: Vec<Vec<[f64; 2]>>,
}

impl Embeddings {
    /// An empty table for `patches` patches of `latent` values each.
    pub fn new(patches: usize, latent: usize) -> Self {
        Self { patches, latent, runs: Vec::new() }
    }

    /// Adds a run, checking its table against the shape and its values.
    pub fn push(&mut self, run: RunEmbedding) -> Result<(), AnalysisError> {
        let expected = run.steps.len() * self.width();
        if run.latents.len() != expected {
            return Err(AnalysisError::Shape {
                what: format!("latents of run {}", run.name),
                expected,
                got: run.latents.len(),
            });
        }
        if let Some(i) = run.latents.iter().position(|v| !v.is_finite()) {
            return Err(AnalysisError::NonFinite { what: format!("latents of run {}", run.name), index: i });
        }
        if run.times.len() != run.steps.len() {
            return Err(AnalysisError::Shape {
                what: format!("times of run {}", run.name),
                expected: run.steps.len(),
                got: run.times.len(),
            });
        }
        if run.times.iter().any(|t| !t.is_finite()) || run.times.windows(2).any(|w| w[0] >= w[1]) {
            return Err(AnalysisError::Shape {
                what: format!("times of run {} (not finite and strictly ascending)", run.name),
                expected: run.times.len(),
                got: run.times.len(),
            });
        }
        if run.steps.windows(2).any(|w| w[0] >= w[1]) {
            return Err(AnalysisError::Shape {
                what: format!("steps of run {} (not strictly ascending)", run.name),
                expected: run.steps.len(),
                got: run.steps.len(),
            });
        }
        self.runs.push(run);
        Ok(())
    }

    /// The same table with only the runs `keep` (in that order).
    pub fn subset(&self, keep: &[usize]) -> Embeddings {
        Embeddings {
            patches: self.patches,
            latent: self.latent,
            runs: keep.iter().map(|&r| self.runs[r].clone()).collect(),
        }
    }

    /// Patches per timestep.
    pub fn patches(&self) -> usize {
        self.patches
    }

    /// Latent values per patch.
    pub fn latent(&self) -> usize {
        self.latent
    }

    /// Length of a shape embedding (`patches x latent`).
    pub fn width(&self) -> usize {
        self.patches * self.latent
    }

    /// The runs, in the order they were added.
    pub fn runs(&self) -> &[RunEmbedding] {
        &self.runs
    }

    /// The shape embedding of step index `s` of run `r`.
    pub fn shape(&self, r: usize, s: usize) -> &[f32] {
        let w = self.width();
        &self.runs[r].latents[s * w..(s + 1) * w]
    }

    /// The latent of patch `p` at step index `s` of run `r`.
    pub fn patch(&self, r: usize, s: usize, p: usize) -> &[f32] {
        &self.shape(r, s)[p * self.latent..(p + 1) * self.latent]
    }

    /// Total timesteps over all runs.
    pub fn num_samples(&self) -> usize {
        self.runs.iter().map(|r| r.steps.len()).sum()
    }

    /// Step indices of run `r` in its late window: the last `fraction` of
    /// its steps, at least one.
    pub fn late_window(&self, r: usize, fraction: f64) -> std::ops::Range<usize> {
        let n = self.runs[r].steps.len();
        let w = ((n as f64 * fraction.clamp(0.0, 1.0)).ceil() as usize).clamp(1, n.max(1));
        n.saturating_sub(w)..n
    }

    /// All shape embeddings as rows (run by run, step by step).
    pub fn shape_rows(&self) -> Array2<f64> {
        let w = self.width();
        let mut rows = Array2::zeros((self.num_samples(), w));
        let mut i = 0;
        for run in &self.runs {
            for step in run.latents.chunks_exact(w) {
                rows.row_mut(i).iter_mut().zip(step).for_each(|(d, &v)| *d = v as f64);
                i += 1;
            }
        }
        rows
    }

    /// All latents of patch `p` as rows (run by run, step by step).
    pub fn patch_rows(&self, p: usize) -> Array2<f64> {
        let mut rows = Array2::zeros((self.num_samples(), self.latent));
        let mut i = 0;
        for (r, run) in self.runs.iter().enumerate() {
            for s in 0..run.steps.len() {
                rows.row_mut(i).iter_mut().zip(self.patch(r, s, p)).for_each(|(d, &v)| *d = v as f64);
                i += 1;
            }
        }
        rows
    }

    fn split(&self, projection: Projection, rows: &Array2<f64>) -> Result<Embedding2d, AnalysisError> {
        let y = projection.project(rows.view())?;
        let mut points = Vec::with_capacity(self.runs.len());
        let mut i = 0;
        for run in &self.runs {
            points.push((0..run.steps.len()).map(|k| [y[[i + k, 0]], y[[i + k, 1]]]).collect());
            i += run.steps.len();
        }
        Ok(Embedding2d { projection, points })
    }

    /// PCA to 2D of the shape embeddings over all runs and timesteps.
    pub fn shape_pca(&self) -> Result<Embedding2d, AnalysisError> {
        let rows = self.shape_rows();
        self.split(Projection::fit(rows.view(), 2)?, &rows)
    }

    /// PCA to 2D of patch `p`'s latents over all runs and timesteps (each
    /// patch its own projection, as in the paper).
    pub fn patch_pca(&self, p: usize) -> Result<Embedding2d, AnalysisError> {
        let rows = self.patch_rows(p);
        self.split(Projection::fit(rows.view(), 2)?, &rows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> Embeddings {
        let mut e = Embeddings::new(2, 2);
        // run a: 3 steps, run b: 2 steps; value = 100 run + 10 step + slot.
        for (r, n) in [(0u32, 3u32), (1, 2)] {
            let latents = (0..n).flat_map(|s| (0..4).map(move |k| (100 * r + 10 * s + k) as f32)).collect();
            e.push(RunEmbedding::new(format!("r{r}"), (0..n).collect(), latents)).unwrap();
        }
        e
    }

    #[test]
    fn rows_and_windows() {
        let e = table();
        assert_eq!(e.num_samples(), 5);
        assert_eq!(e.patch(1, 1, 1), &[112.0, 113.0]);
        let rows = e.patch_rows(1);
        assert_eq!(rows.row(3).to_vec(), vec![102.0, 103.0]);
        assert_eq!(e.shape_rows().row(2).to_vec(), vec![20.0, 21.0, 22.0, 23.0]);
        assert_eq!(e.late_window(0, 0.25), 2..3);
        assert_eq!(e.late_window(0, 0.5), 1..3);
        assert_eq!(e.late_window(1, 0.0), 1..2);
        let pca = e.shape_pca().unwrap();
        assert_eq!(pca.points.iter().map(Vec::len).collect::<Vec<_>>(), vec![3, 2]);
    }

    #[test]
    fn bad_runs_are_refused() {
        let mut e = Embeddings::new(2, 2);
        let err = e.push(RunEmbedding::new("x", vec![0, 1], vec![0.0; 7])).unwrap_err();
        assert!(err.to_string().contains("run x") && err.to_string().contains("expected 8"), "{err}");
        let mut v = vec![0.0; 8];
        v[5] = f32::NAN;
        assert!(e.push(RunEmbedding::new("y", vec![0, 1], v)).is_err());
        assert!(e.push(RunEmbedding::new("z", vec![1, 1], vec![0.0; 8])).is_err());
        let timed = |t: Vec<f64>| RunEmbedding::new("t", vec![0, 1], vec![0.0; 8]).with_times(t);
        assert!(e.push(timed(vec![0.5])).unwrap_err().to_string().contains("times of run t"));
        assert!(e.push(timed(vec![0.5, 0.5])).is_err());
        assert!(e.push(timed(vec![f64::NAN, 1.0])).is_err());
        assert!(e.push(timed(vec![0.0, f64::INFINITY])).is_err());
        assert!(e.runs().is_empty());
        e.push(timed(vec![0.5, 0.75])).unwrap();
        assert_eq!(e.runs()[0].times, [0.5, 0.75]);
    }
}
