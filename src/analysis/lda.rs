//! A linear discriminant between two classes of runs, fitted from the
//! classes' sufficient statistics (counts, sums and the sum of outer
//! products of their samples), so that cross-validating it, and doing so
//! again for every permutation of the labels, costs one pass over the
//! runs' sums each time rather than a fit on every sample.
//!
//! The within-class covariance is shrunk towards a multiple of the
//! identity by the oracle approximating shrinkage (OAS, Chen, Wiesel,
//! Eldar and Hero 2010): a few runs in ten dimensions give a singular
//! covariance, and the shrinkage follows from the data instead of a tuned
//! constant. The features are not standardised first: the latents of a
//! patch share one scale (one network makes them), and standardising
//! would give directions in which the runs hardly vary (noise of a
//! hundredth) the weight of the deformation, which lets a few runs in ten
//! dimensions fit any labelling. Shrinking towards the identity keeps the
//! classifier unchanged when the features are rotated. Classes are
//! weighed equally (the threshold is midway between the class means along
//! the discriminant), which is what a balanced accuracy scores.

use super::AnalysisError;
use linfa_linalg::cholesky::SolveC;
use ndarray::{Array2, ArrayView2};

/// The samples of every run (one or several rows each, e.g. its
/// late-window steps) with each run's count, sum and sum of outer
/// products, computed once and summed by class and fold as often as
/// labels or folds change.
#[derive(Debug, Clone)]
pub struct RunStats {
    dims: usize,
    /// The samples, run by run; run `r`'s are rows `first[r]..first[r + 1]`.
    rows: Vec<f64>,
    first: Vec<usize>,
    sum: Vec<f64>,
    outer: Vec<f64>,
}

impl RunStats {
    /// Statistics of `x` (`runs x dims`), one sample per run.
    pub fn new(x: ArrayView2<f64>) -> Self {
        let runs: Vec<usize> = (0..x.nrows()).collect();
        Self::grouped(x, &runs, x.nrows())
    }

    /// Statistics of the samples `x` (`samples x dims`), sample `i`
    /// belonging to run `run_of[i]` of `runs`.
    pub fn grouped(x: ArrayView2<f64>, run_of: &[usize], runs: usize) -> Self {
        let d = x.ncols();
        let mut order: Vec<usize> = (0..x.nrows()).collect();
        order.sort_by_key(|&i| run_of[i]);
        let mut rows = Vec::with_capacity(x.len());
        let mut first = vec![0; runs + 1];
        let t = packed(d);
        let (mut sum, mut outer) = (vec![0.0; runs * d], vec![0.0; runs * t]);
        for &i in &order {
            let (r, row) = (run_of[i], x.row(i));
            rows.extend(row.iter());
            first[r + 1] += 1;
            sum[r * d..(r + 1) * d].iter_mut().zip(row).for_each(|(s, v)| *s += v);
            // The upper triangle, row by row: the products are symmetric.
            let mut o = outer[r * t..(r + 1) * t].iter_mut();
            for i in 0..d {
                for j in i..d {
                    *o.next().expect("packed size") += row[i] * row[j];
                }
            }
        }
        for r in 0..runs {
            first[r + 1] += first[r];
        }
        Self { dims: d, rows, first, sum, outer }
    }

    /// Features per sample.
    pub fn dims(&self) -> usize {
        self.dims
    }

    /// Runs held.
    pub fn runs(&self) -> usize {
        self.first.len() - 1
    }

    fn samples(&self, r: usize) -> impl Iterator<Item = &[f64]> {
        self.rows[self.first[r] * self.dims..self.first[r + 1] * self.dims].chunks_exact(self.dims.max(1))
    }

    fn count(&self, r: usize) -> usize {
        self.first[r + 1] - self.first[r]
    }

    fn sum(&self, r: usize) -> &[f64] {
        &self.sum[r * self.dims..(r + 1) * self.dims]
    }

    fn outer(&self, r: usize) -> &[f64] {
        let t = packed(self.dims);
        &self.outer[r * t..(r + 1) * t]
    }
}

/// Entries of the upper triangle of a `d x d` matrix, diagonal included.
fn packed(d: usize) -> usize {
    d * (d + 1) / 2
}

/// Sums of one group of runs per class: counts, feature sums and the sum
/// of outer products over both classes.
#[derive(Debug, Clone)]
struct Sums {
    count: [usize; 2],
    sum: [Vec<f64>; 2],
    scatter: Vec<f64>,
}

impl Sums {
    fn new(d: usize) -> Self {
        Self { count: [0; 2], sum: [vec![0.0; d], vec![0.0; d]], scatter: vec![0.0; packed(d)] }
    }

    fn add(&mut self, stats: &RunStats, r: usize, class: bool) {
        let c = class as usize;
        self.count[c] += stats.count(r);
        self.sum[c].iter_mut().zip(stats.sum(r)).for_each(|(s, v)| *s += v);
        self.scatter.iter_mut().zip(stats.outer(r)).for_each(|(s, v)| *s += v);
    }

    fn plus(&mut self, other: &Sums) {
        let add = |a: &mut [f64], b: &[f64]| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        for c in 0..2 {
            self.count[c] += other.count[c];
            add(&mut self.sum[c], &other.sum[c]);
        }
        add(&mut self.scatter, &other.scatter);
    }

    /// `self - other`: the sums of a training set from the total and the
    /// held-out fold.
    fn minus(&self, other: &Sums) -> Sums {
        let sub = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x - y).collect::<Vec<f64>>();
        Sums {
            count: [self.count[0] - other.count[0], self.count[1] - other.count[1]],
            sum: [sub(&self.sum[0], &other.sum[0]), sub(&self.sum[1], &other.sum[1])],
            scatter: sub(&self.scatter, &other.scatter),
        }
    }
}

/// A fitted discriminant: class 1 where `w · x > threshold`.
#[derive(Debug, Clone, PartialEq)]
pub struct Discriminant {
    /// The discriminant direction.
    pub w: Vec<f64>,
    /// Midway between the class means along `w`.
    pub threshold: f64,
    /// The OAS shrinkage used (0: the sample covariance, 1: a multiple of
    /// the identity).
    pub shrinkage: f64,
}

impl Discriminant {
    /// Fits the discriminant of `x` (`runs x dims`) with labels `y`.
    pub fn fit(x: ArrayView2<f64>, y: &[bool]) -> Result<Self, AnalysisError> {
        let stats = RunStats::new(x);
        let mut sums = Sums::new(stats.dims);
        y.iter().enumerate().for_each(|(r, &c)| sums.add(&stats, r, c));
        Self::from_sums(&sums, stats.dims)
    }

    fn from_sums(s: &Sums, d: usize) -> Result<Self, AnalysisError> {
        let (n0, n1) = (s.count[0], s.count[1]);
        if n0 == 0 || n1 == 0 {
            return Err(AnalysisError::TooFew { what: "runs of each class in a training fold", need: 1, got: 0 });
        }
        let mean: [Vec<f64>; 2] = [0, 1].map(|c| s.sum[c].iter().map(|v| v / s.count[c] as f64).collect::<Vec<f64>>());
        // Within-class scatter: the sum of outer products less each
        // class's n m mᵀ.
        let dof = (n0 + n1).saturating_sub(2).max(1) as f64;
        let mut cov = Array2::zeros((d, d));
        let mut packed_scatter = s.scatter.iter();
        for i in 0..d {
            for j in i..d {
                let between = n0 as f64 * mean[0][i] * mean[0][j] + n1 as f64 * mean[1][i] * mean[1][j];
                let v = (packed_scatter.next().expect("packed size") - between) / dof;
                cov[[i, j]] = v;
                cov[[j, i]] = v;
            }
        }
        let rho = oas_shrinkage(cov.view(), dof);
        let mu = (0..d).map(|i| cov[[i, i]]).sum::<f64>() / d as f64;
        let mut r = cov;
        for i in 0..d {
            for j in 0..d {
                r[[i, j]] = (1.0 - rho) * r[[i, j]] + if i == j { rho * mu } else { 0.0 };
            }
        }
        if mu <= 0.0 {
            // No spread at all in the training runs: the identity.
            r.diag_mut().fill(1.0);
        }
        let diff = Array2::from_shape_fn((d, 1), |(i, _)| mean[1][i] - mean[0][i]);
        let v = match r.solvec(&diff) {
            Ok(v) => v,
            // Only a covariance of rank < d with no shrinkage (rho = 0)
            // gets here; a ridge of a millionth makes it definite.
            Err(_) => {
                for i in 0..d {
                    r[[i, i]] += 1e-6 * mu.max(f64::MIN_POSITIVE);
                }
                r.solvec(&diff).map_err(|e| AnalysisError::Svm(format!("discriminant: {e}")))?
            }
        };
        let w: Vec<f64> = (0..d).map(|i| v[[i, 0]]).collect();
        let mid = |i: usize| 0.5 * (mean[0][i] + mean[1][i]);
        let threshold = (0..d).map(|i| w[i] * mid(i)).sum();
        Ok(Self { w, threshold, shrinkage: rho })
    }

    /// Whether `x` falls on class 1's side.
    pub fn predict(&self, x: &[f64]) -> bool {
        self.w.iter().zip(x).map(|(w, v)| w * v).sum::<f64>() > self.threshold
    }
}

/// The OAS shrinkage of a `d x d` covariance `r` estimated with `dof`
/// degrees of freedom: the weight of `tr(r) / d` times the identity in the
/// shrunk estimate, in 0..=1 (1 where `r` is such a multiple already).
pub fn oas_shrinkage(r: ArrayView2<f64>, dof: f64) -> f64 {
    let d = r.nrows() as f64;
    let tr: f64 = r.diag().sum();
    let tr2: f64 = r.iter().map(|v| v * v).sum();
    let num = (1.0 - 2.0 / d) * tr2 + tr * tr;
    let den = (dof + 1.0 - 2.0 / d) * (tr2 - tr * tr / d);
    if den <= 0.0 || !den.is_finite() {
        return 1.0;
    }
    (num / den).clamp(0.0, 1.0)
}

/// Out-of-fold balanced accuracy of the discriminant over the samples of
/// the runs `runs` (indices into `stats`), with `label[r]` and `fold[r]`
/// indexed by run: each fold's samples are predicted by the discriminant
/// of the other folds, so a run is never on both sides.
pub fn cv_balanced_accuracy(
    stats: &RunStats,
    runs: &[usize],
    label: &[bool],
    fold: &[usize],
) -> Result<f64, AnalysisError> {
    let folds = runs.iter().map(|&r| fold[r]).max().map_or(0, |m| m + 1);
    let d = stats.dims;
    let mut per_fold = vec![Sums::new(d); folds];
    for &r in runs {
        per_fold[fold[r]].add(stats, r, label[r]);
    }
    let mut total = Sums::new(d);
    per_fold.iter().for_each(|f| total.plus(f));
    let (mut hit, mut all) = ([0usize; 2], [0usize; 2]);
    for (f, held) in per_fold.iter().enumerate() {
        if held.count == [0, 0] {
            continue;
        }
        let model = Discriminant::from_sums(&total.minus(held), d)?;
        for &r in runs.iter().filter(|&&r| fold[r] == f) {
            let c = label[r] as usize;
            for x in stats.samples(r) {
                all[c] += 1;
                hit[c] += (model.predict(x) == label[r]) as usize;
            }
        }
    }
    let recalls: Vec<f64> = (0..2).filter(|&c| all[c] > 0).map(|c| hit[c] as f64 / all[c] as f64).collect();
    Ok(recalls.iter().sum::<f64>() / recalls.len().max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn one_feature_splits_midway_between_the_class_means() {
        // Class 0 at 0 and 2 (mean 1), class 1 at 4 and 6 (mean 5): the
        // threshold along w is w * 3.
        let x = array![[0.0], [2.0], [4.0], [6.0]];
        let m = Discriminant::fit(x.view(), &[false, false, true, true]).unwrap();
        assert!(m.w[0] > 0.0);
        assert!((m.threshold / m.w[0] - 3.0).abs() < 1e-12, "{m:?}");
        assert!(!m.predict(&[2.9]) && m.predict(&[3.1]));
    }

    #[test]
    fn the_identity_needs_no_shrinkage_estimate_and_gets_all_of_it() {
        assert_eq!(oas_shrinkage(Array2::<f64>::eye(3).view(), 10.0), 1.0);
        // Two perfectly correlated features: tr = 2, tr(R^2) = 4, d = 2:
        // num = 0 * 4 + 4 = 4, den = (dof + 0) * (4 - 2) = 2 dof.
        let r = array![[1.0, 1.0], [1.0, 1.0]];
        assert!((oas_shrinkage(r.view(), 4.0) - 0.5).abs() < 1e-12);
        assert!((oas_shrinkage(r.view(), 40.0) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn the_discriminant_follows_the_informative_feature_not_the_wide_one() {
        // Feature 0 spreads the runs by ±10 in both classes; feature 1
        // tells them apart by 1 with a spread of 0.1.
        let x = array![[10.0, 0.1], [-10.0, -0.1], [10.0, 0.9], [-10.0, 1.1], [9.0, 0.0], [9.0, 1.0]];
        let y = [false, false, true, true, false, true];
        let m = Discriminant::fit(x.view(), &y).unwrap();
        assert!(m.w[1].abs() > 10.0 * m.w[0].abs(), "{m:?}");
        for (row, &c) in x.rows().into_iter().zip(&y) {
            assert_eq!(m.predict(row.as_slice().unwrap()), c);
        }
    }

    #[test]
    fn rotating_the_features_does_not_change_the_predictions() {
        let x = array![[1.0, 0.2], [2.0, 0.1], [1.5, 0.4], [4.0, 0.3], [5.0, 0.6], [4.5, 0.2]];
        let y = [false, false, false, true, true, true];
        let (c, s) = (0.6f64, 0.8f64);
        let rot = array![[c, -s], [s, c]];
        let turned = x.dot(&rot);
        let (a, b) = (Discriminant::fit(x.view(), &y).unwrap(), Discriminant::fit(turned.view(), &y).unwrap());
        assert!((a.shrinkage - b.shrinkage).abs() < 1e-9);
        for (p, q) in x.rows().into_iter().zip(turned.rows()) {
            let (p, q) = (p.to_vec(), q.to_vec());
            let margin = |m: &Discriminant, v: &[f64]| m.w.iter().zip(v).map(|(w, v)| w * v).sum::<f64>() - m.threshold;
            assert!((margin(&a, &p) - margin(&b, &q)).abs() < 1e-9);
        }
    }

    #[test]
    fn a_direction_without_spread_does_not_let_the_runs_fit_any_labels() {
        // Two clusters along feature 0; feature 1 holds noise of a
        // thousandth that happens to follow an arbitrary labelling. The
        // shrunk covariance gives that direction the variance of the
        // others, so the discriminant of the arbitrary labels does not
        // separate them by it.
        let x = array![[-1.0, 0.001], [-1.1, -0.001], [-0.9, 0.001], [1.0, -0.001], [1.1, 0.001], [0.9, -0.001]];
        let y = [true, false, true, false, true, false];
        let m = Discriminant::fit(x.view(), &y).unwrap();
        // All within-class variance lies along feature 0: tr(S^2) = tr(S)^2,
        // so OAS gives 2 / dof, with 6 - 2 degrees of freedom 0.5.
        assert!((m.shrinkage - 0.5).abs() < 1e-12, "{m:?}");
        let right = x.rows().into_iter().zip(&y).filter(|(r, &c)| m.predict(r.as_slice().unwrap()) == c).count();
        assert!(right < 6, "{m:?}");
    }

    #[test]
    fn samples_grouped_by_run_sum_as_one_and_are_each_predicted() {
        // Runs 0 and 1 of class 0 with two samples each, runs 2 and 3 of
        // class 1; run 3's second sample sits on class 0's side.
        let x = array![[0.0], [10.0], [0.2], [10.2], [0.1], [9.9], [0.3], [0.25]];
        let run_of = [0, 2, 1, 3, 0, 2, 1, 3];
        let stats = RunStats::grouped(x.view(), &run_of, 4);
        assert_eq!((stats.runs(), stats.count(0)), (4, 2));
        assert!((stats.sum(2)[0] - 19.9).abs() < 1e-12);
        assert!((stats.outer(3)[0] - (10.2f64 * 10.2 + 0.25 * 0.25)).abs() < 1e-12);
        assert_eq!(packed(1), 1);
        assert_eq!(packed(10), 55);
        // Folds: runs 0 and 2 against runs 1 and 3. Run 3's samples: one
        // right, one wrong; the rest right: recalls 1 and 3/4.
        let label = [false, false, true, true];
        let acc = cv_balanced_accuracy(&stats, &[0, 1, 2, 3], &label, &[0, 1, 0, 1]).unwrap();
        assert!((acc - 0.875).abs() < 1e-12, "{acc}");
    }

    #[test]
    fn cross_validation_scores_separable_runs_one_and_uses_only_the_runs_given() {
        let x = array![[0.0], [0.1], [0.2], [0.3], [5.0], [5.1], [5.2], [5.3], [100.0]];
        let label = [false, false, false, false, true, true, true, true, false];
        let fold = [0, 1, 0, 1, 0, 1, 0, 1, 0];
        let stats = RunStats::new(x.view());
        assert_eq!((stats.runs(), stats.dims()), (9, 1));
        let runs: Vec<usize> = (0..8).collect();
        assert_eq!(cv_balanced_accuracy(&stats, &runs, &label, &fold).unwrap(), 1.0);
        // A training fold without one class cannot be fitted.
        let one_sided = [0, 0, 0, 0, 1, 1, 1, 1, 0];
        assert!(cv_balanced_accuracy(&stats, &runs, &label, &one_sided).is_err());
    }
}
