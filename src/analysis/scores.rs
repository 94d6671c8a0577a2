//! Per-patch pattern scores (the paper's figure 2c): how well one patch's
//! latents alone predict a run's branch.
//!
//! For each patch a classifier is trained and tested by cross-validation
//! in which **a run is never split** (folds are built from runs,
//! stratified by branch). The published code split timesteps at random,
//! so neighbouring steps of one run sat on both sides and even patches
//! unrelated to the branch scored high. The score is the *balanced*
//! accuracy (mean per-branch recall) of the out-of-fold predictions, so
//! chance is 0.5 for any branch sizes and a perfect patch scores 1. Only
//! late-window steps are used, for the same reason as in
//! [`super::branches`]: before the branches part, no patch can tell them
//! apart. Two branches give one score per patch; more give one per branch
//! pair (one-vs-one) and one per branch against the rest.
//!
//! The classifier ([`Classifier`]) is by default a linear discriminant
//! ([`super::lda`]) on each run's late-window mean of the patch's latents:
//! one sample per run, fitted from sufficient statistics, so the whole
//! procedure, permutations included, costs about linearly in runs. The
//! published method's Gaussian SVM on every late-window step is kept as
//! an option: its fits grow with the square of the samples or faster, so
//! it suits campaigns of tens of runs only.
//!
//! A few runs always carry chance associations: with 6 + 6 runs, the
//! run-to-run noise (fold amplitude, phase, crush speed, bend) differs
//! between the branches by chance by more than one standard deviation in
//! some combination, and every patch that feels that noise then "predicts"
//! the branch in cross-validation, many of the patches the instability
//! never touches well above chance. So each accuracy above `test_above` is
//! tested against permutations of the branch labels over runs (the whole
//! procedure, folds included, is repeated), and the pattern score keeps
//! the accuracy only where it is significant (p ≤ alpha, default 0.01 with
//! 99 permutations: at 0.05 too many untouched patches still pass, because
//! patches feeling the same noise pass or fail together); elsewhere it is
//! 0.5, chance. Both numbers are reported. With
//! 3 + 3 runs only 10 distinct splits exist, so no patch can be
//! significant; 6 + 6 runs have 462.
//!
//! Significance alone is not separation: the more runs, the weaker an
//! association that passes (with 1,000 runs an accuracy of 0.55 does),
//! and a chance difference of a shape-wide scatter between the branches
//! lets every patch that feels it pass together (a 40-run campaign of
//! the sweep had 17 patches far from the dent at 0.725, p about 0.01,
//! from one such difference). So only accuracies of at least
//! `test_above`, 0.75 (three runs in four), are tested at all: a patch
//! below it does not separate the branches, whatever its p-value.

use super::branches::run_summaries;
use super::lda::{cv_balanced_accuracy, RunStats};
use super::{AnalysisError, Embeddings};
use linfa::traits::{Fit, Predict};
use linfa::DatasetBase;
use linfa_svm::Svm;
use ndarray::{Array1, Array2, ArrayView2, Axis};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::Serialize;

/// How patch scores are computed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScoreOptions {
    /// Late window: the last fraction of each run's steps.
    pub window: f64,
    /// Cross-validation folds (fewer if a branch has fewer runs).
    pub folds: usize,
    /// SVM regularisation C (per class, balanced by class size).
    pub c: f64,
    /// Seed of the fold assignment.
    pub seed: u64,
    /// Features: 0 = the patch's latents, else its PCA to this many
    /// dimensions.
    pub pca_dims: usize,
    /// Label permutations (of runs) in the significance test.
    pub permutations: usize,
    /// Significance level: a patch scores its accuracy only if the
    /// permutation p-value is at most this (with 99 permutations, 0.01
    /// means no random labeling of the runs reached it).
    pub alpha: f64,
    /// The least accuracy that counts as separating the branches: below
    /// it a patch is not tested and scores 0.5 (see the module doc).
    pub test_above: f64,
    /// What tells the branches apart from one patch's latents.
    pub classifier: Classifier,
}

/// The classifier of the per-patch scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Classifier {
    /// A linear discriminant with a shrunk covariance ([`super::lda`]) on
    /// each run's late-window mean: one sample per run, cost linear in
    /// runs.
    Lda,
    /// A Gaussian-kernel SVM (linfa-svm, regularisation `c`) on every
    /// late-window step, the published method: fits grow with the square
    /// of the steps or faster.
    Svm,
}

impl Default for ScoreOptions {
    fn default() -> Self {
        Self {
            window: 0.25,
            folds: 5,
            c: 1.0,
            seed: 1,
            pca_dims: 0,
            permutations: 99,
            alpha: 0.01,
            test_above: 0.75,
            classifier: Classifier::Lda,
        }
    }
}

/// Scores of every patch for one comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// Branches on the positive side.
    pub positive: Vec<usize>,
    /// Branches on the negative side.
    pub negative: Vec<usize>,
    /// The pattern score per patch: its balanced accuracy where a
    /// permutation test tells it from chance (p < alpha), else 0.5.
    pub scores: Vec<f64>,
    /// Cross-validated balanced accuracy per patch (0.5 chance, 1 perfect;
    /// below 0.5 happens for patches without information, an artefact of
    /// leaving runs out).
    pub accuracy: Vec<f64>,
    /// Permutation p-value per patch (None: accuracy below `test_above`,
    /// not tested). Permutations stop once significance is out of reach,
    /// so p-values above alpha come from fewer permutations.
    pub p_value: Vec<Option<f64>>,
}

/// All patch scores of one component.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PatchScores {
    /// One comparison per branch pair (a < b), one-vs-one.
    pub pairs: Vec<Comparison>,
    /// One comparison per branch against the rest (empty for two branches,
    /// where it equals the pair).
    pub one_vs_rest: Vec<Comparison>,
    /// Cross-validation folds used: the asked number clamped to 2..=the
    /// smallest branch's run count.
    pub folds: usize,
    /// Samples per patch that entered: runs with the discriminant,
    /// late-window timesteps with the SVM.
    pub samples: usize,
}

impl PatchScores {
    /// The headline score of each patch: with two branches the pair's
    /// score, with more the best pair score (the pair this patch separates
    /// best).
    pub fn headline(&self) -> Vec<f64> {
        let n = self.pairs.first().map_or(0, |c| c.scores.len());
        (0..n).map(|p| self.pairs.iter().map(|c| c.scores[p]).fold(f64::NAN, f64::max)).collect()
    }
}

/// Assigns every run a fold, `folds` folds, stratified by branch: within a
/// branch the runs are shuffled (seeded) and dealt round-robin, so each
/// fold sees every branch and no run is ever split.
pub fn grouped_folds(branch_of_run: &[usize], folds: usize, seed: u64) -> Vec<usize> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let k = branch_of_run.iter().max().map_or(0, |m| m + 1);
    let mut fold = vec![0; branch_of_run.len()];
    let mut next = 0;
    for b in 0..k {
        let mut runs: Vec<usize> = (0..branch_of_run.len()).filter(|&r| branch_of_run[r] == b).collect();
        runs.shuffle(&mut rng);
        for r in runs {
            fold[r] = next % folds.max(1);
            next += 1;
        }
    }
    fold
}

/// Mean per-class recall of boolean predictions.
pub fn balanced_accuracy(truth: &[bool], pred: &[bool]) -> f64 {
    let mut hit = [0usize; 2];
    let mut all = [0usize; 2];
    for (&t, &p) in truth.iter().zip(pred) {
        all[t as usize] += 1;
        hit[t as usize] += (t == p) as usize;
    }
    let recalls: Vec<f64> = (0..2).filter(|&c| all[c] > 0).map(|c| hit[c] as f64 / all[c] as f64).collect();
    recalls.iter().sum::<f64>() / recalls.len().max(1) as f64
}

/// Out-of-fold balanced accuracy of a Gaussian SVM on `x` (`samples x
/// features`) with labels `y`, each sample in fold `fold[i]`.
/// Standardisation is fitted on the training part of each split only.
pub fn cv_score(x: ArrayView2<f64>, y: &[bool], fold: &[usize], c: f64) -> Result<f64, AnalysisError> {
    let folds = fold.iter().max().map_or(0, |m| m + 1);
    let mut pred = vec![false; y.len()];
    for f in 0..folds {
        let train: Vec<usize> = (0..y.len()).filter(|&i| fold[i] != f).collect();
        let test: Vec<usize> = (0..y.len()).filter(|&i| fold[i] == f).collect();
        if test.is_empty() {
            continue;
        }
        let xt = x.select(Axis(0), &train);
        let yt: Vec<bool> = train.iter().map(|&i| y[i]).collect();
        let pos = yt.iter().filter(|&&v| v).count();
        if pos == 0 || pos == yt.len() {
            return Err(AnalysisError::TooFew { what: "runs of each class in a training fold", need: 1, got: 0 });
        }
        let mean = xt.mean_axis(Axis(0)).expect("non-empty");
        let std = xt.std_axis(Axis(0), 0.0).mapv(|s| if s > 1e-12 { s } else { 1.0 });
        let scale = |m: Array2<f64>| (m - &mean) / &std;
        let xt = scale(xt);
        let xs = scale(x.select(Axis(0), &test));
        let n = yt.len() as f64;
        // Balanced class weights: each class carries half the total C.
        let (cp, cn) = (c * n / (2.0 * pos as f64), c * n / (2.0 * (n - pos as f64)));
        let model = Svm::<f64, bool>::params()
            .pos_neg_weights(cp, cn)
            .gaussian_kernel(x.ncols() as f64)
            .fit(&DatasetBase::new(xt, Array1::from(yt)))
            .map_err(|e| AnalysisError::Svm(e.to_string()))?;
        let p: Array1<bool> = model.predict(&xs);
        for (k, &i) in test.iter().enumerate() {
            pred[i] = p[k];
        }
    }
    Ok(balanced_accuracy(y, &pred))
}

/// The features of patch `p` at the sample rows: its latents, or their
/// projection on the patch's own principal axes fitted over all runs and
/// timesteps (unsupervised, so no label leaks into the features).
fn patch_features(
    emb: &Embeddings,
    p: usize,
    rows: &[(usize, usize)],
    pca_dims: usize,
) -> Result<Array2<f64>, AnalysisError> {
    let mut x = Array2::zeros((rows.len(), emb.latent()));
    for (i, &(r, s)) in rows.iter().enumerate() {
        x.row_mut(i).iter_mut().zip(emb.patch(r, s, p)).for_each(|(d, &v)| *d = v as f64);
    }
    if pca_dims == 0 || pca_dims >= emb.latent() {
        return Ok(x);
    }
    let all = emb.patch_rows(p);
    let proj = super::Projection::fit(all.view(), pca_dims.min(all.nrows().saturating_sub(1)).max(1))?;
    proj.project(x.view())
}

/// The features of patch `p` per run: its late-window mean (the patch's
/// columns of the run summaries `summary`), or their projection on the
/// patch's principal axes over the runs.
fn run_features(summary: &Array2<f64>, lat: usize, p: usize, pca_dims: usize) -> Result<Array2<f64>, AnalysisError> {
    let x = summary.slice(ndarray::s![.., p * lat..(p + 1) * lat]).to_owned();
    if pca_dims == 0 || pca_dims >= lat || x.nrows() < 2 {
        return Ok(x);
    }
    let proj = super::Projection::fit(x.view(), pca_dims.min(x.nrows() - 1).max(1))?;
    proj.project(x.view())
}

/// One patch's samples as a classifier takes them.
enum PatchData {
    /// One sample per run (its late-window mean), for the discriminant.
    Runs(RunStats),
    /// The late-window steps (rows as in `patch_scores`), for the SVM.
    Steps(Array2<f64>),
}

/// Cross-validated score of `x` (rows belong to runs `run_of`) for the
/// binary run labels `label` (indexed by run), folds grouped by run and
/// stratified by label.
fn grouped_score(
    x: ArrayView2<f64>,
    run_of: &[usize],
    label: &[usize],
    folds: usize,
    c: f64,
    seed: u64,
) -> Result<f64, AnalysisError> {
    let fold_of_run = grouped_folds(label, folds, seed);
    let y: Vec<bool> = run_of.iter().map(|&r| label[r] == 1).collect();
    let f: Vec<usize> = run_of.iter().map(|&r| fold_of_run[r]).collect();
    cv_score(x, &y, &f, c)
}

/// Per-patch scores for the branch labels of the runs (`branch_of_run`,
/// e.g. from [`super::find_branches`]).
pub fn patch_scores(
    emb: &Embeddings,
    branch_of_run: &[usize],
    opts: &ScoreOptions,
) -> Result<PatchScores, AnalysisError> {
    let runs = emb.runs().len();
    if branch_of_run.len() != runs {
        return Err(AnalysisError::Shape { what: "branch labels".into(), expected: runs, got: branch_of_run.len() });
    }
    let k = branch_of_run.iter().max().map_or(0, |m| m + 1);
    if k < 2 {
        return Err(AnalysisError::TooFew { what: "branches to score patches", need: 2, got: k });
    }
    let mut sizes = vec![0; k];
    branch_of_run.iter().for_each(|&b| sizes[b] += 1);
    let smallest = *sizes.iter().min().expect("k >= 2");
    if smallest < 2 {
        return Err(AnalysisError::TooFew {
            what: "runs in every branch for cross-validation",
            need: 2,
            got: smallest,
        });
    }
    let folds = opts.folds.clamp(2, smallest);
    // Sample rows: (run, step) over late windows.
    let rows: Vec<(usize, usize)> =
        (0..runs).flat_map(|r| emb.late_window(r, opts.window).map(move |s| (r, s))).collect();
    let comparisons: Vec<(Vec<usize>, Vec<usize>)> = {
        let mut c: Vec<_> = (0..k).flat_map(|a| (a + 1..k).map(move |b| (vec![a], vec![b]))).collect();
        if k > 2 {
            c.extend((0..k).map(|a| (vec![a], (0..k).filter(|&b| b != a).collect())));
        }
        c
    };
    let pca_dims = opts.pca_dims;
    let summary = (opts.classifier == Classifier::Lda).then(|| run_summaries(emb, opts.window));
    type PatchResult = Result<Vec<(f64, Option<f64>)>, AnalysisError>;
    let per_patch: Vec<PatchResult> = (0..emb.patches())
        .into_par_iter()
        .map(|p| {
            let features = tracing::trace_span!("scores.features").entered();
            let data = match &summary {
                Some(summary) => {
                    PatchData::Runs(RunStats::new(run_features(summary, emb.latent(), p, pca_dims)?.view()))
                }
                None => PatchData::Steps(patch_features(emb, p, &rows, pca_dims)?),
            };
            drop(features);
            comparisons
                .iter()
                .enumerate()
                .map(|(ci, (pos, neg))| {
                    let involved: Vec<usize> = (0..runs)
                        .filter(|&r| pos.contains(&branch_of_run[r]) || neg.contains(&branch_of_run[r]))
                        .collect();
                    let label: Vec<usize> = (0..runs).map(|r| pos.contains(&branch_of_run[r]) as usize).collect();
                    // The SVM's samples: the involved runs' late-window steps.
                    let steps = match &data {
                        PatchData::Steps(x) => {
                            let keep: Vec<usize> = (0..rows.len())
                                .filter(|&i| {
                                    let b = branch_of_run[rows[i].0];
                                    pos.contains(&b) || neg.contains(&b)
                                })
                                .collect();
                            Some((x.select(Axis(0), &keep), keep.iter().map(|&i| rows[i].0).collect::<Vec<usize>>()))
                        }
                        PatchData::Runs(_) => None,
                    };
                    // The whole procedure for one labelling of the runs,
                    // folds included.
                    let cv = |label: &[usize]| match (&data, &steps) {
                        (PatchData::Runs(stats), _) => {
                            let fold = grouped_folds(label, folds, opts.seed);
                            let y: Vec<bool> = label.iter().map(|&l| l == 1).collect();
                            cv_balanced_accuracy(stats, &involved, &y, &fold)
                        }
                        (PatchData::Steps(_), Some((xs, run_of))) => {
                            grouped_score(xs.view(), run_of, label, folds, opts.c, opts.seed)
                        }
                        (PatchData::Steps(_), None) => unreachable!("steps are selected for the SVM"),
                    };
                    let score = {
                        let _stage = tracing::trace_span!("scores.cv").entered();
                        cv(&label)?
                    };
                    let p_value = if score >= opts.test_above && opts.permutations > 0 {
                        let _stage = tracing::trace_span!("scores.permutations").entered();
                        // Runs (not timesteps) are permuted, keeping the
                        // branch sizes: the null of "this patch says nothing
                        // about the branch", with the same chance
                        // associations a few runs always have.
                        let mut rng = rand::rngs::StdRng::seed_from_u64(opts.seed ^ ((p as u64) << 20) ^ ci as u64);
                        let mut hits = 0usize;
                        let mut done = 0usize;
                        // Stop once the patch cannot be significant any more:
                        // most patches without information stop after a few
                        // permutations, so the p-value of those is an
                        // estimate from the permutations done.
                        let give_up = (opts.alpha * (1 + opts.permutations) as f64).ceil() as usize;
                        let observed: Vec<usize> = involved.iter().map(|&r| label[r]).collect();
                        let mut lab = observed.clone();
                        let mut permuted = label.clone();
                        for _ in 0..opts.permutations {
                            if hits + 1 > give_up {
                                break;
                            }
                            done += 1;
                            // The observed split is the "+1" of the p-value;
                            // drawing it (or, with equal halves, its mirror,
                            // the same split) again would count it twice:
                            // with 6 + 6 runs one draw in 462 does.
                            for _ in 0..1000 {
                                lab.copy_from_slice(&observed);
                                lab.shuffle(&mut rng);
                                let mirror = lab.iter().zip(&observed).all(|(a, b)| a != b);
                                if lab != observed && !mirror {
                                    break;
                                }
                            }
                            involved.iter().zip(&lab).for_each(|(&r, &l)| permuted[r] = l);
                            hits += (cv(&permuted)? >= score) as usize;
                        }
                        Some((1 + hits) as f64 / (1 + done) as f64)
                    } else {
                        None
                    };
                    Ok((score, p_value))
                })
                .collect()
        })
        .collect();
    let mut table = Vec::with_capacity(per_patch.len());
    for r in per_patch {
        table.push(r?);
    }
    let mut pairs = Vec::new();
    let mut one_vs_rest = Vec::new();
    for (ci, (pos, neg)) in comparisons.into_iter().enumerate() {
        let accuracy: Vec<f64> = table.iter().map(|t| t[ci].0).collect();
        let p_value: Vec<Option<f64>> = table.iter().map(|t| t[ci].1).collect();
        let scores = accuracy
            .iter()
            .zip(&p_value)
            .map(|(&a, p)| if p.is_some_and(|p| p <= opts.alpha) { a } else { 0.5 })
            .collect();
        let c = Comparison { positive: pos, negative: neg, scores, accuracy, p_value };
        if c.positive.len() + c.negative.len() == 2 {
            pairs.push(c);
        } else {
            one_vs_rest.push(c);
        }
    }
    let samples = if summary.is_some() { runs } else { rows.len() };
    Ok(PatchScores { pairs, one_vs_rest, folds, samples })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::RunEmbedding;
    use rand::{Rng, SeedableRng};

    /// 12 runs x 4 steps, 2 patches of 2 latents: patch 0 carries the
    /// branch (±3 plus noise), patch 1 is noise only.
    fn campaign(seed: u64) -> (Embeddings, Vec<usize>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut e = Embeddings::new(2, 2);
        let branch: Vec<usize> = (0..12).map(|r| r % 2).collect();
        for (r, &b) in branch.iter().enumerate() {
            let sign = if b == 0 { 3.0 } else { -3.0 };
            let mut latents = Vec::new();
            for _ in 0..4 {
                latents.push(sign + rng.random_range(-1.0..1.0));
                latents.push(rng.random_range(-1.0..1.0));
                latents.push(rng.random_range(-1.0..1.0));
                latents.push(rng.random_range(-1.0..1.0));
            }
            e.push(RunEmbedding::new(format!("r{r}"), (0..4).collect(), latents)).unwrap();
        }
        (e, branch)
    }

    #[test]
    fn separable_patch_scores_one_and_noise_about_half() {
        // Samples: 12 runs for the discriminant, 12 x 4 steps for the SVM.
        for (classifier, samples) in [(Classifier::Lda, 12), (Classifier::Svm, 48)] {
            let mut noise = Vec::new();
            for seed in 0..6 {
                let (e, b) = campaign(seed);
                let opts = ScoreOptions { window: 1.0, classifier, ..Default::default() };
                let s = patch_scores(&e, &b, &opts).unwrap();
                assert_eq!(s.pairs.len(), 1);
                assert!(s.one_vs_rest.is_empty());
                assert_eq!(s.samples, samples);
                assert_eq!(s.pairs[0].scores[0], 1.0, "{classifier:?} seed {seed}");
                noise.push(s.pairs[0].scores[1]);
            }
            let mean = noise.iter().sum::<f64>() / noise.len() as f64;
            assert!((mean - 0.5).abs() < 0.15, "{classifier:?} noise patch scores {noise:?}");
            // At alpha 0.01 a patch without information is significant
            // once in a hundred: two of six would be a 0.15 % event.
            assert!(noise.iter().filter(|&&v| v >= 0.8).count() <= 1, "{classifier:?} {noise:?}");
        }
    }

    #[test]
    fn patches_without_information_are_significant_about_alpha_of_the_time() {
        // 12 runs, one patch carrying the branch and 60 of noise: at
        // alpha 0.01 about 0.6 noise patches pass; 4 or more would happen
        // with probability 0.3 % if the test held its level.
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let patches = 61;
        let mut e = Embeddings::new(patches, 2);
        let branch: Vec<usize> = (0..12).map(|r| r % 2).collect();
        for (r, &b) in branch.iter().enumerate() {
            let latents = (0..3)
                .flat_map(|_| {
                    (0..patches * 2).map(|i| if i == 0 { 3.0 - 6.0 * b as f32 } else { 0.0 }).collect::<Vec<_>>()
                })
                .map(|v| v + rng.random_range(-1.0..1.0))
                .collect();
            e.push(RunEmbedding::new(format!("r{r}"), (0..3).collect(), latents)).unwrap();
        }
        let s = patch_scores(&e, &branch, &ScoreOptions { window: 1.0, ..Default::default() }).unwrap();
        let scores = &s.pairs[0].scores;
        assert_eq!(scores[0], 1.0);
        let passed = scores[1..].iter().filter(|&&v| v != 0.5).count();
        assert!(passed <= 3, "{passed} of 60 noise patches significant: {scores:?}");
    }

    #[test]
    fn grouped_folds_never_split_a_run_and_are_stratified() {
        let branch = [0, 1, 0, 1, 0, 1, 0, 0, 1, 1, 0, 1];
        let fold = grouped_folds(&branch, 3, 5);
        // One fold per run by construction; every fold holds both branches.
        for f in 0..3 {
            for b in 0..2 {
                assert!((0..12).any(|r| fold[r] == f && branch[r] == b), "fold {f} lacks branch {b}");
            }
        }
        // And the sample-level folds used for CV follow the run's fold.
        let (e, b) = campaign(1);
        let rows: Vec<(usize, usize)> = (0..12).flat_map(|r| e.late_window(r, 1.0).map(move |s| (r, s))).collect();
        let f = grouped_folds(&b, 5, 1);
        for r in 0..12 {
            let folds: std::collections::BTreeSet<usize> =
                rows.iter().filter(|&&(rr, _)| rr == r).map(|&(rr, _)| f[rr]).collect();
            assert_eq!(folds.len(), 1);
        }
    }

    #[test]
    fn balanced_accuracy_by_hand() {
        // Always "true" on 3 true / 1 false: plain accuracy 0.75, balanced 0.5.
        assert_eq!(balanced_accuracy(&[true, true, true, false], &[true; 4]), 0.5);
        assert_eq!(balanced_accuracy(&[true, false], &[true, false]), 1.0);
    }

    #[test]
    fn three_branches_give_pairs_and_one_vs_rest() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        let mut e = Embeddings::new(1, 2);
        // Five runs per branch: 3 + 3 runs have only 10 distinct splits, so
        // no p-value could reach 0.01.
        let branch: Vec<usize> = (0..15).map(|r| r % 3).collect();
        for (r, &b) in branch.iter().enumerate() {
            let centre = [[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]][b];
            let latents = (0..3)
                .flat_map(|_| [centre[0] + rng.random_range(-0.5..0.5), centre[1] + rng.random_range(-0.5..0.5)])
                .collect();
            e.push(RunEmbedding::new(format!("r{r}"), (0..3).collect(), latents)).unwrap();
        }
        for classifier in [Classifier::Lda, Classifier::Svm] {
            let s = patch_scores(&e, &branch, &ScoreOptions { window: 1.0, classifier, ..Default::default() }).unwrap();
            assert_eq!((s.pairs.len(), s.one_vs_rest.len()), (3, 3));
            assert!(s.pairs.iter().all(|c| c.scores[0] == 1.0), "{classifier:?} {:?}", s.pairs);
            assert_eq!(s.headline(), vec![1.0]);
        }
        assert!(patch_scores(&e, &[0; 15], &ScoreOptions::default()).is_err());
    }
}
