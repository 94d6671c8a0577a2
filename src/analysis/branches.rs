//! Deformation branches found without labels: the runs of a component are
//! clustered by how they end up.
//!
//! Each run is summarised by the mean shape embedding over its **late
//! window** (by default the last quarter of its steps). Branches are
//! defined by where a run ends up: before an instability sets in all runs
//! look alike, so whole trajectories would dilute the split with identical
//! early steps, and a window instead of the last step alone damps
//! step-to-step noise. The summaries are reduced by PCA to the dimensions
//! that carry 99 % of their variance.
//!
//! The number of branches comes from the data by **bisection**: starting
//! from one branch of all runs, the most separated of the branches' best
//! two-way splits that are real is made, until none is. A split is real
//! when both halves have at least `min_runs` runs, the halves' centres are
//! at least `min_separation` pooled within-half standard deviations apart
//! (along the line through the centres, or along the axis that was cut),
//! and it beats every one of `null_samples` simulated unimodal groups
//! (half Gaussian, half flat) of the same size and principal variances,
//! searched the same way (p < 0.01 with 99). A mixture of two equal
//! Gaussians only becomes bimodal beyond 2σ, and k-means happily cuts one
//! Gaussian blob (≈ 2.7σ between the halves) or a uniform smear (≈ 3.5σ)
//! in two; the floor of 6σ puts members of two branches at least 3σ from
//! the midpoint between them. Small groups split "well" by chance (of
//! 1,000 blobs of 9 runs in 4D, 1 % split beyond 10σ), which is what the
//! simulated groups measure. Testing one split at a time keeps this
//! honest: a direct k = 6 clustering of 12 runs makes pairs that look
//! separated by chance.
//!
//! Each group's best split is searched in two views. The **whole shape**
//! first: k-means (linfa-clustering) and every cut along each principal
//! axis of the group's reduced summaries (k-means follows the largest
//! variance, which can be run-to-run scatter across a smaller gap). Then,
//! if that does not pass, **each patch** on its own: cuts along the
//! leading axes of that patch's latents, against a null in which every
//! patch is an independent group. A dent that only some runs show moves a
//! few patches of a hundred, and in the whole shape the scatter of the
//! others drowns it where the dented patches alone split the runs clearly.
//! Distances, radii and centres are always those of the whole shape.
//! `examples/sweep-branches.sh` checks the whole procedure on generated
//! campaigns against their truth.
//!
//! The mean silhouette of the result is reported but not used to decide:
//! it also counts the continuous run-to-run variation inside a branch, so
//! branches far apart can still score low.

use super::{AnalysisError, Embeddings, Projection};
use linfa::metrics::SilhouetteScore;
use linfa::traits::{Fit, Predict};
use linfa::DatasetBase;
use linfa_clustering::KMeans;
use ndarray::{Array1, Array2, ArrayView2, Axis};
use rand::SeedableRng;
use serde::Serialize;

/// How branches are searched for.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BranchOptions {
    /// Late window: the last fraction of each run's steps (0..1].
    pub window: f64,
    /// Largest number of branches tried.
    pub max_branches: usize,
    /// Fewest runs in a branch.
    pub min_runs: usize,
    /// Smallest centre distance between two branches, in pooled
    /// within-branch standard deviations along the line through the centres.
    pub min_separation: f64,
    /// Gaussian groups simulated to calibrate each split (see [`Candidate`]).
    pub null_samples: usize,
    /// Most PCA dimensions the run summaries are reduced to before
    /// clustering (fewer if fewer explain 99 % of the variance).
    pub dims: usize,
}

impl Default for BranchOptions {
    fn default() -> Self {
        Self { window: 0.25, max_branches: 6, min_runs: 2, min_separation: 6.0, null_samples: 99, dims: 8 }
    }
}

/// One two-way split that was tried.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Candidate {
    /// Runs in the branch that was tested.
    pub runs: usize,
    /// Branches before this split.
    pub branches: usize,
    /// Separation of the two halves (in within-half standard deviations).
    pub separation: f64,
    /// The most any of `null_samples` single Gaussian groups of the same
    /// size and covariance reached (NaN when not simulated because the
    /// split failed already).
    pub null_separation: f64,
    /// Size of the smaller half.
    pub smallest: usize,
    /// The patch whose latents gave the split, or None for the whole
    /// shape (see [`find_branches`]).
    pub patch: Option<usize>,
    /// Whether the split was made.
    pub accepted: bool,
}

/// The branches of one component's runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Branches {
    /// Number of branches (1 when the runs do not split).
    pub count: usize,
    /// Branch of every run, in run order; branches are numbered by their
    /// first run, so run 0 is in branch 0.
    pub labels: Vec<usize>,
    /// Distance of each run's summary to its branch centre, in units of the
    /// branch's RMS radius (about 1 for a typical member; floored radius).
    pub distance: Vec<f64>,
    /// The same for the nearest other branch (infinite with one branch).
    pub nearest_other: Vec<f64>,
    /// RMS radius of each branch in the reduced space.
    pub radius: Vec<f64>,
    /// Every split tried, in order.
    pub candidates: Vec<Candidate>,
    /// Mean silhouette of the result (None with one branch).
    pub silhouette: Option<f64>,
    /// Dimensions the summaries were reduced to.
    pub dims: usize,
    /// Share of the summaries' variance those dimensions explain.
    pub explained: f64,
    /// The reduced run summaries (`runs x dims`), for plots and alerts.
    #[serde(skip)]
    pub features: Array2<f64>,
    /// Branch centres (`count x dims`).
    #[serde(skip)]
    pub centres: Array2<f64>,
    /// Shape embedding → the reduced space (None when it is the identity,
    /// with a single run): projects any timestep to see when a run departs.
    #[serde(skip)]
    pub projection: Option<Projection>,
}

/// Per-run late-window means of the shape embedding (`runs x width`).
pub fn run_summaries(emb: &Embeddings, window: f64) -> Array2<f64> {
    let mut x = Array2::zeros((emb.runs().len(), emb.width()));
    for r in 0..emb.runs().len() {
        let win = emb.late_window(r, window);
        let n = win.len() as f64;
        for s in win {
            x.row_mut(r).iter_mut().zip(emb.shape(r, s)).for_each(|(d, &v)| *d += v as f64 / n);
        }
    }
    x
}

/// Finds the branches of the runs in `emb` (see the module doc).
pub fn find_branches(emb: &Embeddings, opts: &BranchOptions) -> Result<Branches, AnalysisError> {
    let n = emb.runs().len();
    if n == 0 {
        return Err(AnalysisError::TooFew { what: "runs to cluster", need: 1, got: 0 });
    }
    let x = {
        let _stage = tracing::trace_span!("branches.summaries").entered();
        run_summaries(emb, opts.window)
    };
    if n < 2 {
        return cluster(x.view(), 1.0, opts);
    }
    let full = {
        let _stage = tracing::trace_span!("branches.pca").entered();
        Projection::fit(x.view(), opts.dims.clamp(1, (n - 1).min(x.ncols())))?
    };
    let ratio = full.explained_ratio();
    // Keep the dimensions that carry the structure; the rest is noise that
    // only blurs distances.
    let mut dims = ratio.len();
    let mut acc = 0.0;
    for (i, r) in ratio.iter().enumerate() {
        acc += r;
        if acc >= 0.99 {
            dims = i + 1;
            break;
        }
    }
    let y = full.project(x.view())?;
    let y = y.slice(ndarray::s![.., ..dims]).to_owned();
    let lat = emb.latent();
    let patches: Vec<Array2<f64>> =
        (0..emb.patches()).map(|p| x.slice(ndarray::s![.., p * lat..(p + 1) * lat]).to_owned()).collect();
    let mut b = cluster_views(y.view(), &patches, ratio[..dims].iter().sum(), opts)?;
    let mut p = full;
    p.components = p.components.slice(ndarray::s![..dims, ..]).to_owned();
    p.variance.truncate(dims);
    b.projection = Some(p);
    Ok(b)
}

/// Clusters points (`runs x dims`) into branches; the core of
/// [`find_branches`], usable on any features.
pub fn cluster(x: ArrayView2<f64>, explained: f64, opts: &BranchOptions) -> Result<Branches, AnalysisError> {
    cluster_views(x, &[], explained, opts)
}

/// [`cluster`] with, besides the points, local views of the same runs
/// (`runs x features` each, one per patch) whose splits are tried too;
/// distances and centres stay in the points' space.
fn cluster_views(
    x: ArrayView2<f64>,
    patches: &[Array2<f64>],
    explained: f64,
    opts: &BranchOptions,
) -> Result<Branches, AnalysisError> {
    let n = x.nrows();
    if n == 0 {
        return Err(AnalysisError::TooFew { what: "runs to cluster", need: 1, got: 0 });
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(AnalysisError::NonFinite { what: "run features".into(), index: i });
    }
    let mut candidates = Vec::new();
    let mut groups: Vec<Vec<usize>> = vec![(0..n).collect()];
    // Best split of each group, computed once per group.
    let mut splits: Vec<Option<Split>> = vec![best_split(x, patches, &groups[0], opts)];
    while groups.len() < opts.max_branches.max(1) {
        // The most separated of the splits that pass; the nulls differ
        // from group to group and view to view, so a less separated split
        // may pass where a more separated one failed.
        let Some((g, _)) = splits
            .iter()
            .enumerate()
            .filter_map(|(g, s)| s.as_ref().filter(|s| s.accepted(opts)).map(|s| (g, s.separation)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
        else {
            break;
        };
        let split = splits[g].take().expect("chosen split exists");
        candidates.push(Candidate {
            runs: groups[g].len(),
            branches: groups.len(),
            separation: split.separation,
            null_separation: split.null,
            smallest: split.a.len().min(split.b.len()),
            patch: split.patch,
            accepted: true,
        });
        groups[g] = split.a;
        groups.push(split.b);
        splits[g] = best_split(x, patches, &groups[g], opts);
        splits.push(best_split(x, patches, &groups[groups.len() - 1], opts));
    }
    // The final branches' best splits, none of which passed (or the
    // branch limit was reached): recorded so the report shows how far each
    // branch is from splitting again.
    for s in splits.into_iter().flatten() {
        candidates.push(Candidate {
            runs: s.a.len() + s.b.len(),
            branches: groups.len(),
            separation: s.separation,
            null_separation: s.null,
            smallest: s.a.len().min(s.b.len()),
            patch: s.patch,
            accepted: false,
        });
    }
    let mut raw = vec![0; n];
    for (g, members) in groups.iter().enumerate() {
        members.iter().for_each(|&i| raw[i] = g);
    }
    let labels = renumber(&raw);
    let silhouette = (groups.len() > 1)
        .then(|| DatasetBase::new(x.to_owned(), Array1::from(labels.clone())).silhouette_score().ok())
        .flatten();
    let count = labels.iter().max().map_or(1, |m| m + 1);
    let (centres, radius) = centres(x, &labels, count);
    let mut distance = vec![0.0; n];
    let mut nearest_other = vec![f64::INFINITY; n];
    for i in 0..n {
        for (b, r) in radius.iter().enumerate() {
            let d = x.row(i).iter().zip(centres.row(b)).map(|(p, q)| (p - q) * (p - q)).sum::<f64>().sqrt() / r;
            if b == labels[i] {
                distance[i] = d;
            } else {
                nearest_other[i] = nearest_other[i].min(d);
            }
        }
    }
    Ok(Branches {
        count,
        labels,
        distance,
        nearest_other,
        radius,
        candidates,
        silhouette,
        dims: x.ncols(),
        explained,
        features: x.to_owned(),
        projection: None,
        centres,
    })
}

/// A two-way split of one group of runs.
struct Split {
    a: Vec<usize>,
    b: Vec<usize>,
    separation: f64,
    /// Largest separation of the same split on Gaussian data of the
    /// group's size and covariance (the null of "one branch").
    null: f64,
    /// The patch view that gave it (None: the whole shape).
    patch: Option<usize>,
}

impl Split {
    fn accepted(&self, opts: &BranchOptions) -> bool {
        self.a.len().min(self.b.len()) >= opts.min_runs.max(1)
            && self.separation >= opts.min_separation
            && self.separation > self.null
    }
}

/// The most separated two-way split of `sub` (None if degenerate), with
/// halves of at least `min_runs` when any such split is found.
///
/// Candidates are the k-means split (separation along the line through
/// its centres) and every cut along each of the group's principal axes
/// (separation along that axis). k-means alone follows the largest
/// variance: where the run-to-run scatter (crush speed, folds) spreads the
/// runs wider along PC1 than the dent separates them along PC2, it cuts
/// the scatter and misses the gap. Along the
/// line through the centres of the right halves, the scatter's chance
/// difference between them tilts the line and blurs the gap, hence the
/// axis itself for axis cuts. The null ([`null_separation`])
/// searches the same candidates, so the wider search does not make chance
/// splits easier to accept.
fn split_separation(sub: &Array2<f64>, min_runs: usize) -> Option<(Vec<usize>, f64)> {
    let mut best = BestSplit::new(min_runs);
    if let Ok(model) =
        KMeans::params(2).n_runs(8).tolerance(1e-9).max_n_iterations(300).fit(&DatasetBase::from(sub.clone()))
    {
        let labels: Vec<usize> = Predict::<_, Array1<usize>>::predict(&model, sub).to_vec();
        if labels.iter().any(|&l| l != labels[0]) {
            let sep = min_separation(sub.view(), &labels, 2);
            best.offer(&labels, sep);
        }
    }
    axis_cuts(sub, sub.ncols(), &mut best);
    best.into_inner()
}

/// The best split offered so far: halves of at least `min_runs` beat any
/// smaller ones, then the larger separation wins.
struct BestSplit {
    min_runs: usize,
    best: Option<(Vec<usize>, f64, bool)>,
}

impl BestSplit {
    fn new(min_runs: usize) -> Self {
        Self { min_runs: min_runs.max(1), best: None }
    }

    fn offer(&mut self, labels: &[usize], sep: f64) {
        let sep = if sep.is_nan() { 0.0 } else { sep };
        let ones = labels.iter().filter(|&&l| l == 1).count();
        let valid = ones.min(labels.len() - ones) >= self.min_runs;
        let better = match &self.best {
            None => true,
            Some((_, s, v)) => (valid && !v) || (valid == *v && sep > *s),
        };
        if better {
            self.best = Some((labels.to_vec(), sep, valid));
        }
    }

    fn separation(&self) -> f64 {
        self.best.as_ref().map_or(0.0, |b| b.1)
    }

    fn into_inner(self) -> Option<(Vec<usize>, f64)> {
        self.best.map(|(labels, sep, _)| (labels, sep))
    }
}

/// Offers the best cut along each of the `axes` leading principal axes of
/// `sub` with halves of at least `min_runs` (separation along the axis).
/// The cuts of one axis are scored from running sums over the sorted
/// coordinates, one pass for all of them; the best is offered with its
/// separation computed directly.
fn axis_cuts(sub: &Array2<f64>, axes: usize, best: &mut BestSplit) {
    let n = sub.nrows();
    let min_runs = best.min_runs;
    if n < 2 * min_runs {
        return;
    }
    let Ok(p) = Projection::fit(sub.view(), axes.min(sub.ncols()).min(n - 1).max(1)) else { return };
    let Ok(y) = p.project(sub.view()) else { return };
    let mut order: Vec<usize> = (0..n).collect();
    let mut labels = vec![1; n];
    for axis in y.columns() {
        order.sort_by(|&a, &b| axis[a].total_cmp(&axis[b]));
        let (sum, sq) = axis.iter().fold((0.0, 0.0), |(s, q), &v| (s + v, q + v * v));
        let (mut s0, mut q0) = (0.0, 0.0);
        let mut top: Option<(usize, f64)> = None;
        for (m, &i) in order.iter().enumerate().take(n - min_runs) {
            let v = axis[i];
            s0 += v;
            q0 += v * v;
            // Runs with equal coordinates stay on one side.
            if m + 1 >= min_runs && axis[order[m + 1]] > v {
                let (n0, n1) = ((m + 1) as f64, (n - m - 1) as f64);
                let (m0, m1) = (s0 / n0, (sum - s0) / n1);
                let within = ((q0 - n0 * m0 * m0) + (sq - q0 - n1 * m1 * m1)).max(0.0);
                let sep = separation_of(m1 - m0, (within / n as f64).sqrt());
                if top.is_none_or(|(_, t)| sep > t) {
                    top = Some((m, sep));
                }
            }
        }
        if let Some((m, _)) = top {
            labels.fill(1);
            order[..=m].iter().for_each(|&i| labels[i] = 0);
            best.offer(&labels, separation_along(axis, &labels));
        }
    }
}

/// A gap between two means over a pooled standard deviation; a gap with no
/// spread is infinitely separated, no gap none.
fn separation_of(gap: f64, pooled: f64) -> f64 {
    let gap = gap.abs();
    if pooled == 0.0 {
        if gap == 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    } else {
        gap / pooled
    }
}

/// Standard deviations of `sub` along its principal axes (as many as its
/// size allows), the scales of the null's simulated groups.
fn principal_sd(sub: &Array2<f64>) -> Option<Vec<f64>> {
    let (n, d) = sub.dim();
    let p = Projection::fit(sub.view(), d.min(n - 1).max(1)).ok()?;
    Some(p.variance.iter().map(|v| v.max(0.0).sqrt()).collect())
}

/// One simulated unimodal group of `n` runs with principal standard
/// deviations `sd`: Gaussian, or flat (uniform with the same variance).
/// Half the null groups are flat: a box is the most easily split unimodal
/// shape, and run-to-run scatter need not be Gaussian (a flat spread of
/// 12 runs split at 6.7σ where 39 Gaussian groups stayed below 6.4σ).
fn simulate(n: usize, sd: &[f64], flat: bool, rng: &mut rand::rngs::StdRng) -> Array2<f64> {
    use rand::Rng;
    Array2::from_shape_fn((n, sd.len()), |(_, k)| {
        sd[k]
            * if flat {
                3f64.sqrt() * rng.random_range(-1.0..1.0)
            } else {
                rng.sample::<f64, _>(rand_distr::StandardNormal)
            }
    })
}

/// The largest separation over `sims` splits of unimodal samples (Gaussian
/// and flat) with the size and principal variances of `sub`. Small groups in several
/// dimensions split "well" by chance (12 points of one 3D blob reached
/// 5.5σ), so a split must beat what one branch of that size gives.
///
/// The groups are drawn in turn from one seeded generator, then searched
/// in parallel: the draws, and so the result, are those of a search in
/// turn, whatever the number of threads.
fn null_separation(sub: &Array2<f64>, sims: usize, min_runs: usize, seed: u64) -> f64 {
    use rayon::prelude::*;
    let n = sub.nrows();
    let Some(sd) = principal_sd(sub) else { return f64::INFINITY };
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ ((n as u64) << 32));
    let groups: Vec<Array2<f64>> = (0..sims).map(|i| simulate(n, &sd, i % 2 == 1, &mut rng)).collect();
    groups
        .par_iter()
        .map(|g| match split_separation(g, min_runs) {
            Some((_, s)) if s.is_finite() => s,
            _ => 0.0,
        })
        .reduce(|| 0.0, f64::max)
}

/// Leading principal axes of one patch's latents that the patch views
/// cut: an instability moves the patches it touches along their leading
/// axis, and every further axis is one more chance to cut noise.
const PATCH_AXES: usize = 2;

/// The null of the patch views: in each of `sims` simulations every patch
/// is an independent unimodal group (Gaussian or flat) with its own
/// principal variances, cut as [`best_split`] cuts it, and the best patch
/// counts. Real patches share the run-to-run scatter, so their best is
/// less extreme than that of independent ones: the null is conservative.
/// It stops at the first simulation that reaches `observed` (the split
/// fails then, and the value returned is that simulation's).
fn patch_null(subs: &[(usize, Array2<f64>)], sims: usize, min_runs: usize, seed: u64, observed: f64) -> f64 {
    let sds: Vec<(usize, Vec<f64>)> =
        subs.iter().filter_map(|(_, s)| principal_sd(s).map(|sd| (s.nrows(), sd))).collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x5eed ^ ((subs.len() as u64) << 32));
    let mut worst: f64 = 0.0;
    for i in 0..sims {
        let mut best = BestSplit::new(min_runs);
        for (n, sd) in &sds {
            axis_cuts(&simulate(*n, sd, i % 2 == 1, &mut rng), PATCH_AXES, &mut best);
            if best.separation() >= observed {
                return best.separation();
            }
        }
        worst = worst.max(best.separation());
    }
    worst
}

/// The best two-way split of `members`, or None if the group is too small
/// to give two halves of `min_runs` or has no spread.
///
/// The whole shape is tried first (k-means and axis cuts on the reduced
/// summaries), then, if that does not pass, each patch on its own
/// (`patches`, axis cuts on its leading axes). A local instability that
/// only one side of the runs shows (a dent against no dent) moves a few
/// patches out of a hundred: in the whole shape the run-to-run scatter of
/// the others drowns it, while the dented patches alone split the runs
/// clearly, a dozen of them the same way.
fn best_split(x: ArrayView2<f64>, patches: &[Array2<f64>], members: &[usize], opts: &BranchOptions) -> Option<Split> {
    if members.len() < 2 * opts.min_runs.max(1) {
        return None;
    }
    let halves = |labels: &[usize]| {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (k, &l) in labels.iter().enumerate() {
            if l == 0 {
                a.push(members[k])
            } else {
                b.push(members[k])
            }
        }
        (a, b)
    };
    let sub = x.select(Axis(0), members);
    let mut shape = None;
    if sub.var_axis(Axis(0), 0.0).sum() > 0.0 {
        let found = {
            let _stage = tracing::trace_span!("branches.shape_split").entered();
            split_separation(&sub, opts.min_runs)
        };
        if let Some((labels, separation)) = found {
            let (a, b) = halves(&labels);
            // The null is only worth simulating for a split that passes the rest.
            let null = if separation >= opts.min_separation {
                let _stage = tracing::trace_span!("branches.shape_null").entered();
                null_separation(&sub, opts.null_samples, opts.min_runs, 1)
            } else {
                f64::NAN
            };
            shape = Some(Split { a, b, separation, null, patch: None });
        }
    }
    if patches.is_empty() || shape.as_ref().is_some_and(|s| s.accepted(opts)) {
        return shape;
    }
    let patch_stage = tracing::trace_span!("branches.patch_split").entered();
    let subs: Vec<(usize, Array2<f64>)> = patches
        .iter()
        .map(|p| p.select(Axis(0), members))
        .enumerate()
        .filter(|(_, s)| s.var_axis(Axis(0), 0.0).sum() > 0.0)
        .collect();
    let mut best: Option<(Vec<usize>, f64, usize)> = None;
    for (p, sub) in &subs {
        let mut cut = BestSplit::new(opts.min_runs);
        axis_cuts(sub, PATCH_AXES, &mut cut);
        if let Some((labels, sep)) = cut.into_inner() {
            if best.as_ref().is_none_or(|b| sep > b.1) {
                best = Some((labels, sep, *p));
            }
        }
    }
    let Some((labels, separation, patch)) = best else { return shape };
    if separation < opts.min_separation {
        return shape;
    }
    drop(patch_stage);
    let null = {
        let _stage = tracing::trace_span!("branches.patch_null").entered();
        patch_null(&subs, opts.null_samples, opts.min_runs, 1, separation)
    };
    let (a, b) = halves(&labels);
    let local = Split { a, b, separation, null, patch: Some(patch) };
    if local.accepted(opts) || shape.is_none() {
        Some(local)
    } else {
        shape
    }
}

/// Renumbers labels by first appearance.
fn renumber(labels: &[usize]) -> Vec<usize> {
    let mut map = std::collections::HashMap::new();
    labels
        .iter()
        .map(|&l| {
            let next = map.len();
            *map.entry(l).or_insert(next)
        })
        .collect()
}

fn sizes(labels: &[usize], k: usize) -> Vec<usize> {
    let mut s = vec![0; k];
    labels.iter().for_each(|&l| s[l] += 1);
    s
}

/// Centres and RMS radii; a radius is floored at a millionth of the overall
/// spread so a branch of identical runs does not divide by zero.
fn centres(x: ArrayView2<f64>, labels: &[usize], k: usize) -> (Array2<f64>, Vec<f64>) {
    let d = x.ncols();
    let mut c = Array2::zeros((k, d));
    let sizes = sizes(labels, k);
    for (i, &l) in labels.iter().enumerate() {
        let mut row = c.row_mut(l);
        row += &x.row(i);
    }
    for (b, mut row) in c.axis_iter_mut(Axis(0)).enumerate() {
        row /= sizes[b].max(1) as f64;
    }
    let overall = x.var_axis(Axis(0), 0.0).sum().sqrt();
    let floor = (overall * 1e-6).max(f64::MIN_POSITIVE);
    let mut r2 = vec![0.0; k];
    for (i, &l) in labels.iter().enumerate() {
        r2[l] += x.row(i).iter().zip(c.row(l)).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
    }
    let radius = r2.iter().zip(&sizes).map(|(s, &n)| (s / n.max(1) as f64).sqrt().max(floor)).collect();
    (c, radius)
}

/// Separation of a two-way split along one axis: the distance of the
/// halves' means over their pooled standard deviation (as
/// [`min_separation`] along the line through the centres).
fn separation_along(axis: ndarray::ArrayView1<f64>, labels: &[usize]) -> f64 {
    let (mut sum, mut cnt) = ([0.0f64; 2], [0usize; 2]);
    for (&v, &l) in axis.iter().zip(labels) {
        sum[l] += v;
        cnt[l] += 1;
    }
    if cnt[0] == 0 || cnt[1] == 0 {
        return 0.0;
    }
    let mean = [sum[0] / cnt[0] as f64, sum[1] / cnt[1] as f64];
    let ss: f64 = axis.iter().zip(labels).map(|(&v, &l)| (v - mean[l]) * (v - mean[l])).sum();
    let pooled = (ss / (cnt[0] + cnt[1]) as f64).sqrt();
    separation_of(mean[1] - mean[0], pooled)
}

/// Smallest pairwise separation: centre distance over the pooled standard
/// deviation of the members' projections on the line through the centres.
fn min_separation(x: ArrayView2<f64>, labels: &[usize], k: usize) -> f64 {
    let (c, _) = centres(x, labels, k);
    let mut worst = f64::INFINITY;
    for a in 0..k {
        for b in a + 1..k {
            let axis = &c.row(b) - &c.row(a);
            let gap = axis.iter().map(|v| v * v).sum::<f64>().sqrt();
            if gap == 0.0 {
                return 0.0;
            }
            let u = axis / gap;
            let mut var = [0.0f64; 2];
            let mut cnt = [0usize; 2];
            for (i, &l) in labels.iter().enumerate() {
                let side = if l == a {
                    0
                } else if l == b {
                    1
                } else {
                    continue;
                };
                let centre = c.row(l);
                let t: f64 = x.row(i).iter().zip(centre).zip(u.iter()).map(|((p, q), w)| (p - q) * w).sum();
                var[side] += t * t;
                cnt[side] += 1;
            }
            let pooled = ((var[0] + var[1]) / (cnt[0] + cnt[1]).max(1) as f64).sqrt();
            let sep = if pooled == 0.0 { f64::INFINITY } else { gap / pooled };
            worst = worst.min(sep);
        }
    }
    worst
}

/// The adjusted Rand index of two labelings of the same items (1 for the
/// same partition up to renaming, about 0 for independent ones).
pub fn adjusted_rand_index(a: &[usize], b: &[usize]) -> f64 {
    assert_eq!(a.len(), b.len(), "labelings of different lengths");
    let n = a.len();
    let ka = a.iter().max().map_or(0, |m| m + 1);
    let kb = b.iter().max().map_or(0, |m| m + 1);
    let mut table = vec![vec![0u64; kb]; ka];
    for (&i, &j) in a.iter().zip(b) {
        table[i][j] += 1;
    }
    let c2 = |m: u64| (m * m.saturating_sub(1)) as f64 / 2.0;
    let index: f64 = table.iter().flatten().map(|&m| c2(m)).sum();
    let rows: f64 = table.iter().map(|r| c2(r.iter().sum())).sum();
    let cols: f64 = (0..kb).map(|j| c2(table.iter().map(|r| r[j]).sum())).sum();
    let total = c2(n as u64);
    let expected = rows * cols / total.max(1.0);
    let max = (rows + cols) / 2.0;
    if max == expected {
        // Both labelings put everything in one cluster (or each item alone).
        return 1.0;
    }
    (index - expected) / (max - expected)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::RunEmbedding;
    use rand::{Rng, SeedableRng};

    fn blobs(centres: &[[f64; 3]], per: usize, sigma: f64, seed: u64) -> (Array2<f64>, Vec<usize>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut x = Array2::zeros((centres.len() * per, 3));
        let mut truth = Vec::new();
        for (c, centre) in centres.iter().enumerate() {
            for i in 0..per {
                for d in 0..3 {
                    x[[c * per + i, d]] = centre[d] + sigma * rng.sample::<f64, _>(rand_distr::StandardNormal);
                }
                truth.push(c);
            }
        }
        (x, truth)
    }

    #[test]
    fn one_blob_is_one_branch() {
        for seed in 0..5 {
            let (x, _) = blobs(&[[0.0; 3]], 30, 1.0, seed);
            let b = cluster(x.view(), 1.0, &BranchOptions::default()).unwrap();
            assert_eq!(b.count, 1, "seed {seed}: {:?}", b.candidates);
            assert!(b.labels.iter().all(|&l| l == 0));
        }
    }

    #[test]
    fn a_uniform_smear_is_one_branch() {
        let x = Array2::from_shape_fn((40, 2), |(i, j)| if j == 0 { i as f64 } else { 0.0 });
        let b = cluster(x.view(), 1.0, &BranchOptions::default()).unwrap();
        assert_eq!(b.count, 1, "{:?}", b.candidates);
    }

    #[test]
    fn two_separated_blobs_are_two_branches() {
        // Each accepted split is a test at p < 0.01 (99 null groups), and
        // a blob of 12 Gaussian points splits by chance about once in a
        // hundred (1.6 % of 1,000 reached 7.06σ): over 20 seeds, the two
        // blobs are always found and never mixed, and a blob splits again
        // rarely.
        let mut extra = 0;
        for seed in 0..20 {
            let (x, truth) = blobs(&[[0.0; 3], [10.0, 0.0, 0.0]], 12, 1.0, seed);
            let b = cluster(x.view(), 1.0, &BranchOptions::default()).unwrap();
            assert!(b.count >= 2, "seed {seed}: {:?}", b.candidates);
            for k in 0..b.count {
                let from: Vec<usize> = (0..x.nrows()).filter(|&i| b.labels[i] == k).map(|i| truth[i]).collect();
                assert!(from.iter().all(|&t| t == from[0]), "seed {seed}: branch {k} mixes the blobs");
            }
            if b.count > 2 {
                extra += 1;
                continue;
            }
            assert_eq!(adjusted_rand_index(&b.labels, &truth), 1.0);
            // Members sit about one radius (√3 for σ = 1 in 3D) from their
            // centre, and 10/√3 ≈ 5.8 radii from the other; a member 3σ
            // towards it is still (10 − 3)/√3 ≈ 4 radii away, and the floor
            // of 3 leaves room for radii estimated from 12 points.
            let mean: f64 = b.distance.iter().sum::<f64>() / b.distance.len() as f64;
            assert!(mean < 1.2, "{mean}");
            assert!(b.nearest_other.iter().all(|&d| d > 3.0), "{:?}", b.nearest_other);
        }
        eprintln!("{extra} of 20 seeds split a blob again");
        assert!(extra <= 2, "{extra} of 20 seeds split a blob");
    }

    #[test]
    fn a_gap_across_the_smaller_axis_is_found() {
        // Regression (the demo campaign): the runs scatter widely along x
        // (run-to-run noise) and the branches sit apart along y. k-means
        // alone cut the wide scatter; the axis cuts find the gap.
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let x = Array2::from_shape_fn((10, 2), |(i, d)| {
            if d == 0 {
                rng.random_range(-4.0..4.0)
            } else {
                (if i < 5 { 0.0 } else { 2.0 }) + 0.1 * rng.sample::<f64, _>(rand_distr::StandardNormal)
            }
        });
        let b = cluster(x.view(), 1.0, &BranchOptions::default()).unwrap();
        assert_eq!(b.count, 2, "{:?}", b.candidates);
        assert_eq!(b.labels, [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]);
    }

    /// 16 runs of one step, 20 patches of latent 2: every patch follows a
    /// strong run-to-run factor plus noise; with `gap`, patch 7 of runs
    /// 8..16 is also moved by `gap` (a local dent).
    fn local_dent(gap: f64, seed: u64) -> Embeddings {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut emb = Embeddings::new(20, 2);
        for r in 0..16 {
            let g: f64 = rng.sample(rand_distr::StandardNormal);
            let mut latents = Vec::new();
            for p in 0..20 {
                for k in 0..2 {
                    let noise: f64 = rng.sample(rand_distr::StandardNormal);
                    let dent = if p == 7 && k == 0 && r >= 8 { gap } else { 0.0 };
                    latents.push((g * (1.0 + 0.1 * k as f64) + 0.05 * noise + dent) as f32);
                }
            }
            emb.push(RunEmbedding::new(format!("run-{r:03}"), vec![0], latents)).unwrap();
        }
        emb
    }

    #[test]
    fn a_dent_in_one_patch_is_a_branch_and_no_dent_is_none() {
        // The whole shape: a 1.0 shift in one of 40 dimensions, against a
        // common factor of variance about 40 (the patch view decides).
        let b = find_branches(&local_dent(1.0, 3), &BranchOptions::default()).unwrap();
        assert_eq!(b.count, 2, "{:?}", b.candidates);
        assert_eq!(b.labels, [0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1]);
        assert_eq!(b.candidates[0].patch, Some(7));
        let none = find_branches(&local_dent(0.0, 3), &BranchOptions::default()).unwrap();
        assert_eq!(none.count, 1, "{:?}", none.candidates);
    }

    #[test]
    fn three_blobs_are_three_branches() {
        let (x, truth) = blobs(&[[0.0; 3], [12.0, 0.0, 0.0], [0.0, 12.0, 0.0]], 8, 1.0, 7);
        let b = cluster(x.view(), 1.0, &BranchOptions::default()).unwrap();
        assert_eq!(b.count, 3, "{:?}", b.candidates);
        assert_eq!(adjusted_rand_index(&b.labels, &truth), 1.0);
    }

    #[test]
    fn a_single_outlier_is_not_a_branch() {
        let (mut x, _) = blobs(&[[0.0; 3]], 20, 1.0, 3);
        x.row_mut(5).fill(50.0);
        let b = cluster(x.view(), 1.0, &BranchOptions::default()).unwrap();
        assert_eq!(b.count, 1, "{:?}", b.candidates);
        // ...but it is far from its branch: that is what alerts look at.
        assert!(b.distance[5] > 3.0, "{:?}", b.distance);
    }

    #[test]
    fn adjusted_rand_index_by_hand() {
        assert_eq!(adjusted_rand_index(&[0, 0, 1, 1], &[1, 1, 0, 0]), 1.0);
        assert_eq!(adjusted_rand_index(&[0, 0, 0], &[0, 0, 0]), 1.0);
        // Contingency [[1,1],[1,1]]: index 0, expected (2·2)/6 = 2/3, max 2 -> -0.5.
        assert!((adjusted_rand_index(&[0, 0, 1, 1], &[0, 1, 0, 1]) + 0.5).abs() < 1e-12);
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let a: Vec<usize> = (0..2000).map(|_| rng.random_range(0..2)).collect();
        let b: Vec<usize> = (0..2000).map(|_| rng.random_range(0..2)).collect();
        assert!(adjusted_rand_index(&a, &b).abs() < 0.01);
    }
}
