//! `cosma bench analysis`: how the analysis of one component scales with
//! the runs of a campaign, stage by stage (branches with their null
//! simulations, per-patch scores with their SVMs, cross-validation and
//! permutations, the judgement of the last run), on latents generated in
//! memory so that no campaign of thousands of files is needed.
//!
//! The generated campaign is the analysis's own case: every patch drifts
//! along one direction as the run goes on (each run at its own pace), and
//! in a region of [`REGION`] patches two branches part late in the run,
//! one to each side. The branches found are checked against the truth
//! (adjusted Rand index) and the region's scores against the others', so a
//! faster method that stops finding them shows at once.

use anyhow::{bail, Result};
use cosma::analysis::{adjusted_rand_index, find_branches, patch_scores, Embeddings, RunEmbedding};
use cosma::decisions::{branch_options, score_options};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::Serialize;
use std::time::Instant;

/// Patches of the generated component whose shape tells the branches apart.
pub const REGION: usize = 10;

/// `cosma bench analysis [--runs 10,20,40] [--steps 20] [--patches 100]`.
#[derive(Debug, clap::Args)]
pub struct BenchAnalysisArgs {
    /// Campaign sizes to analyse, in runs, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "10,20,40")]
    pub runs: Vec<usize>,
    /// Timesteps per run.
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Patches of the component (the first ten tell the branches apart).
    #[arg(long, default_value_t = 100)]
    pub patches: usize,
    /// Seed of the generated latents.
    #[arg(long, default_value_t = 30)]
    pub seed: u64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// The figures of one campaign size.
#[derive(Debug, Serialize)]
pub struct AnalysisTiming {
    /// Runs analysed.
    pub runs: usize,
    /// Seconds of the branch search, its null simulations included.
    pub branches_s: f64,
    /// Seconds of the per-patch scores (none with fewer than two branches).
    pub scores_s: Option<f64>,
    /// Seconds of judging the last run against the others.
    pub judge_s: f64,
    /// Branches found.
    pub branches: usize,
    /// Adjusted Rand index of the branches found against the generated ones.
    pub ari: f64,
    /// Smallest headline score of the region's patches.
    pub region_min: Option<f64>,
    /// Largest headline score of the other patches.
    pub others_max: Option<f64>,
    /// Peak resident memory of the process so far (VmHWM), bytes.
    pub peak_rss: Option<u64>,
}

/// Runs `cosma bench analysis`.
pub fn bench_analysis(args: &BenchAnalysisArgs) -> Result<()> {
    if args.runs.iter().any(|&n| n < 4) {
        bail!("--runs: every campaign needs at least 4 runs (branches are judged from 4 on)");
    }
    if args.steps < 4 {
        bail!("--steps {} is too few: the late window needs at least 4 steps", args.steps);
    }
    if args.patches <= REGION {
        bail!("--patches {} leaves no patch outside the {REGION} that tell the branches apart", args.patches);
    }
    let cfg = cosma::config::Config::default().analysis;
    let mut rows = Vec::new();
    for &n in &args.runs {
        let (emb, truth) = campaign(n, args.steps, args.patches, args.seed);
        let t = Instant::now();
        // The daemon's options (crate::decisions), stage by stage.
        let branches = find_branches(&emb, &branch_options(&cfg))?;
        let branches_s = t.elapsed().as_secs_f64();
        let (scores_s, headline) = if branches.count >= 2 {
            let t = Instant::now();
            let s = patch_scores(&emb, &branches.labels, &score_options(cfg.window))?;
            (Some(t.elapsed().as_secs_f64()), Some(s.headline()))
        } else {
            (None, None)
        };
        let centroids = vec![[0.0; 3]; args.patches];
        let last = emb.runs().last().map(|r| r.name.clone()).unwrap_or_default();
        let t = Instant::now();
        cosma::decisions::judge("bench", &last, &emb, &centroids, &cfg, 0)?;
        let judge_s = t.elapsed().as_secs_f64();
        let row = AnalysisTiming {
            runs: n,
            branches_s,
            scores_s,
            judge_s,
            branches: branches.count,
            ari: adjusted_rand_index(&branches.labels, &truth),
            region_min: headline.as_ref().map(|h| h[..REGION].iter().copied().fold(f64::INFINITY, f64::min)),
            others_max: headline.as_ref().map(|h| h[REGION..].iter().copied().fold(f64::NEG_INFINITY, f64::max)),
            peak_rss: super::bench_ingest::peak_rss(),
        };
        if !args.json {
            print_row(&row, args);
        }
        rows.push(row);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    }
    Ok(())
}

fn print_row(r: &AnalysisTiming, args: &BenchAnalysisArgs) {
    let opt = |x: Option<f64>, unit: &str| x.map_or("-".to_string(), |v| format!("{v:.2}{unit}"));
    let total = r.branches_s + r.scores_s.unwrap_or(0.0) + r.judge_s;
    println!(
        "{} runs x {} steps x {} patches: {total:.2} s (branches {:.2} s, scores {}, judge {:.2} s); \
         {} branches, ARI {:.2}; region scores >= {}, others <= {}; peak {}",
        r.runs,
        args.steps,
        args.patches,
        r.branches_s,
        opt(r.scores_s, " s"),
        r.judge_s,
        r.branches,
        r.ari,
        opt(r.region_min, ""),
        opt(r.others_max, ""),
        r.peak_rss.map_or("unknown".to_string(), |b| format!("{} MB", b / 1_000_000)),
    );
}

/// `runs` runs of `steps` steps of a `patches`-patch component, latent
/// size 10 (see the module docs), with each run's branch.
fn campaign(runs: usize, steps: usize, patches: usize, seed: u64) -> (Embeddings, Vec<usize>) {
    const LATENT: usize = 10;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut normal = |s: f64| s * rng.sample::<f64, _>(StandardNormal);
    let base: Vec<f64> = (0..patches * LATENT).map(|_| normal(1.0)).collect();
    let drift: Vec<f64> = (0..patches * LATENT).map(|_| normal(0.5)).collect();
    let part: Vec<f64> = (0..REGION * LATENT).map(|_| normal(0.8)).collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x9e37_79b9);
    let mut emb = Embeddings::new(patches, LATENT);
    let mut truth = Vec::with_capacity(runs);
    for r in 0..runs {
        let branch = usize::from(rng.random_bool(0.5));
        let pace = rng.random_range(0.8..1.2);
        let mut latents = Vec::with_capacity(steps * patches * LATENT);
        for s in 0..steps {
            let t = s as f64 / (steps - 1) as f64;
            for p in 0..patches {
                for k in 0..LATENT {
                    let i = p * LATENT + k;
                    let mut v = base[i] + pace * t * drift[i];
                    if p < REGION {
                        let side = if branch == 0 { 1.0 } else { -1.0 };
                        v += side * t * t * part[i];
                    }
                    v += 0.05 * rng.sample::<f64, _>(StandardNormal);
                    latents.push(v as f32);
                }
            }
        }
        truth.push(branch);
        let run = RunEmbedding { name: format!("run-{r:04}"), steps: (0..steps as u32).collect(), latents };
        emb.push(run).expect("generated runs have the component's shape");
    }
    (emb, truth)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_generated_campaign_has_its_branches_where_they_were_put() {
        let (emb, truth) = campaign(12, 8, 20, 3);
        assert_eq!((emb.runs().len(), emb.patches(), emb.latent()), (12, 20, 10));
        assert!(truth.contains(&0) && truth.contains(&1));
        // Step 0 is the same shape for every run, up to the noise.
        let d = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt();
        assert!(d(emb.patch(0, 0, 0), emb.patch(1, 0, 0)) < 0.5);
        // At the last step, runs of other branches differ in the region
        // by far more than runs of one branch do outside it.
        let (a, b) = (truth.iter().position(|&x| x == 0).unwrap(), truth.iter().position(|&x| x == 1).unwrap());
        assert!(d(emb.patch(a, 7, 0), emb.patch(b, 7, 0)) > 1.0);
    }
}
