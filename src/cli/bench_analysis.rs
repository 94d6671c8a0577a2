//! `cosma bench analysis`: how the analysis of one component scales with
//! the runs of a campaign, stage by stage (branches with their null
//! simulations, per-patch scores with their cross-validation and
//! permutations, the judgement of the last run, and the daemon's update
//! after a run finished, with and without what it remembers), with the
//! time of the steps inside each stage and its peak memory, on latents
//! generated in memory so that no campaign of thousands of files is
//! needed.
//!
//! The generated campaign is the analysis's own case: every patch drifts
//! along one direction as the run goes on (each run at its own pace), and
//! in a region of [`REGION`] patches two branches part late in the run,
//! one to each side. The branches found are checked against the truth
//! (adjusted Rand index) and the region's scores against the others', so a
//! faster method that stops finding them shows at once.

use anyhow::{bail, Context, Result};
use cosma::analysis::{adjusted_rand_index, find_branches, patch_scores, Classifier, Embeddings, RunEmbedding};
use cosma::daemon::service::{update_with, Memory};
use cosma::decisions::{branch_options, score_options};
use cosma::store::{ComponentRecord, RunRecord, StepRecord, Store};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::Instant;

/// Patches of the generated component whose shape tells the branches apart.
pub const REGION: usize = 10;

/// `cosma bench analysis [--runs 10,100,1000] [--steps 20] [--patches 100]`.
#[derive(Debug, clap::Args)]
pub struct BenchAnalysisArgs {
    /// Campaign sizes to analyse, in runs, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "10,100,1000")]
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
    /// Classifier of the per-patch scores: lda (the default) or svm (the
    /// published method; tens of runs at most).
    #[arg(long, default_value = "lda", value_parser = parse_classifier)]
    pub classifier: Classifier,
    /// Skip the daemon's update (filling a store with every run's latents).
    #[arg(long)]
    pub no_update: bool,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_classifier(s: &str) -> Result<Classifier, String> {
    match s {
        "lda" => Ok(Classifier::Lda),
        "svm" => Ok(Classifier::Svm),
        _ => Err(format!("{s:?} is not a classifier: lda or svm")),
    }
}

/// One stage of the analysis: its wall time, the peak memory while it ran,
/// and the seconds of the steps inside it (summed over threads where they
/// run in parallel).
#[derive(Debug, Serialize)]
pub struct Stage {
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Peak resident memory of the process during the stage (VmHWM after
    /// resetting it), bytes; None where /proc does not tell.
    pub peak_rss: Option<u64>,
    /// Seconds per step inside the stage (the analysis's trace spans).
    pub steps: BTreeMap<&'static str, f64>,
}

/// The daemon's update after a run finished, on a store holding the
/// campaign.
#[derive(Debug, Serialize)]
pub struct UpdateTiming {
    /// The last-but-one run's update with nothing remembered: every latent
    /// read from the store, the judgement's own branch search.
    pub cold: Stage,
    /// The last run's update right after: the memory of the previous one
    /// (one run's latents read, the remembered branches judge it).
    pub warm: Stage,
}

/// The figures of one campaign size.
#[derive(Debug, Serialize)]
pub struct AnalysisTiming {
    /// Runs analysed.
    pub runs: usize,
    /// The branch search, its null simulations included.
    pub branches: Stage,
    /// The per-patch scores (none with fewer than two branches).
    pub scores: Option<Stage>,
    /// Judging the last run against the others (with their branch search).
    pub judge: Stage,
    /// The branches' envelopes over time, built from scratch (an update
    /// rebuilds only the branch the finished run joined).
    pub envelopes: Stage,
    /// Judging one state of a running run against them: seconds per
    /// state, over the last run's states.
    pub state_seconds: f64,
    /// The daemon's update (None with `--no-update`).
    pub update: Option<UpdateTiming>,
    /// Branches found.
    pub found: usize,
    /// Adjusted Rand index of the branches found against the generated ones.
    pub ari: f64,
    /// Smallest headline score of the region's patches.
    pub region_min: Option<f64>,
    /// Largest headline score of the other patches.
    pub others_max: Option<f64>,
    /// Other patches whose score is significant (not 0.5, chance).
    pub others_significant: Option<usize>,
    /// Those patches: (patch, accuracy, permutation p-value) of the first
    /// branch pair.
    pub others_passed: Vec<(usize, f64, Option<f64>)>,
}

/// Seconds per trace span name, summed as spans close, over all threads.
static SPANS: Mutex<BTreeMap<&'static str, f64>> = Mutex::new(BTreeMap::new());

/// A tracing layer that adds each closed span's lifetime to [`SPANS`]:
/// the analysis marks its steps with trace spans, which cost nothing when
/// no subscriber wants them (the daemon's filter stops at info).
struct SpanClock;

impl<S> tracing_subscriber::Layer<S> for SpanClock
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    fn on_new_span(
        &self,
        _: &tracing::span::Attributes<'_>,
        id: &tracing::span::Id,
        ctx: tracing_subscriber::layer::Context<'_, S>,
    ) {
        if let Some(span) = ctx.span(id) {
            span.extensions_mut().insert(Instant::now());
        }
    }

    fn on_close(&self, id: tracing::span::Id, ctx: tracing_subscriber::layer::Context<'_, S>) {
        let Some(span) = ctx.span(&id) else { return };
        let Some(start) = span.extensions().get::<Instant>().copied() else { return };
        if let Ok(mut m) = SPANS.lock() {
            *m.entry(span.name()).or_default() += start.elapsed().as_secs_f64();
        }
    }
}

/// Runs `f` as one stage: the span totals and the peak memory start from
/// zero (the peak from the memory in use now, where the kernel lets a
/// process reset it).
fn stage<T>(f: impl FnOnce() -> Result<T>) -> Result<(T, Stage)> {
    // Writing 5 resets VmHWM to the current resident size (Linux 4.0 on).
    let reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
    SPANS.lock().map(|mut m| m.clear()).ok();
    let t = Instant::now();
    let out = f()?;
    let seconds = t.elapsed().as_secs_f64();
    let steps = SPANS.lock().map(|mut m| std::mem::take(&mut *m)).unwrap_or_default();
    let peak_rss = if reset { super::bench_ingest::peak_rss() } else { None };
    Ok((out, Stage { seconds, peak_rss, steps }))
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
    use tracing_subscriber::layer::SubscriberExt;
    // The bench's own subscriber, for the analysis's trace spans (the
    // command is its own process; a second call finds it set).
    let _ = tracing::subscriber::set_global_default(tracing_subscriber::registry().with(SpanClock));
    let cfg = cosma::config::Analysis { classifier: args.classifier, ..cosma::config::Config::default().analysis };
    let mut rows = Vec::new();
    for &n in &args.runs {
        let (emb, truth) = campaign(n, args.steps, args.patches, args.seed);
        // The daemon's options (crate::decisions), stage by stage.
        let (found, branches) = stage(|| Ok(find_branches(&emb, &branch_options(&cfg))?))?;
        let (headline, scores, others_passed) = if found.count >= 2 {
            let (s, st) = stage(|| Ok(patch_scores(&emb, &found.labels, &score_options(&cfg))?))?;
            let pair = &s.pairs[0];
            let passed = (REGION..args.patches)
                .filter(|&p| pair.scores[p] != 0.5)
                .map(|p| (p, pair.accuracy[p], pair.p_value[p]))
                .collect();
            (Some(s.headline()), Some(st), passed)
        } else {
            (None, None, Vec::new())
        };
        let centroids = vec![[0.0; 3]; args.patches];
        let last = emb.runs().last().map(|r| r.name.clone()).unwrap_or_default();
        let (_, judge) = stage(|| Ok(cosma::decisions::judge("bench", &last, &emb, &centroids, &cfg, 0, None)?))?;
        let (env, envelopes) = stage(|| Ok(cosma::decisions::envelopes(&emb, &found.labels, &cfg, None)?))?;
        let state_seconds = judge_states(&emb, &env, &cfg, &centroids);
        let update = if args.no_update { None } else { Some(daemon_update(&emb, args.patches, &cfg)?) };
        let row = AnalysisTiming {
            runs: n,
            branches,
            scores,
            judge,
            envelopes,
            state_seconds,
            update,
            found: found.count,
            ari: adjusted_rand_index(&found.labels, &truth),
            region_min: headline.as_ref().map(|h| h[..REGION].iter().copied().fold(f64::INFINITY, f64::min)),
            others_max: headline.as_ref().map(|h| h[REGION..].iter().copied().fold(f64::NEG_INFINITY, f64::max)),
            others_significant: headline.as_ref().map(|h| h[REGION..].iter().filter(|&&v| v != 0.5).count()),
            others_passed,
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

/// The daemon's update ([`update_with`]) on a store in a temporary
/// directory holding every run of `emb` (a component of `patches` faces
/// at level 1): the last-but-one run finishing with nothing remembered,
/// then the last one.
fn daemon_update(emb: &Embeddings, patches: usize, cfg: &cosma::config::Analysis) -> Result<UpdateTiming> {
    let dir = std::env::temp_dir().join(format!("cosma-bench-analysis-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let result = (|| {
        let store = Store::open(&dir).with_context(|| format!("opening a store in {}", dir.display()))?;
        store.put_component(&strip_component(patches)?)?;
        let runs = emb.runs();
        for (r, run) in runs.iter().enumerate() {
            for (k, &step) in run.steps.iter().enumerate() {
                let latents = emb.shape(r, k).to_vec();
                let rec = StepRecord {
                    latents,
                    size: 0,
                    mtime_ns: 0,
                    source: "generated".into(),
                    time: None,
                    deleted_area: None,
                };
                store.put_step("bench", &run.name, step as u64, &rec)?;
            }
            let finished = r + 2 < runs.len();
            let rec = RunRecord { finished, finished_seq: finished.then_some(r as u64), ..RunRecord::new(&run.name) };
            store.put_run("bench", &rec)?;
        }
        store.flush()?;
        let mut memory = Memory::new(usize::MAX);
        let mut finish = |r: usize| -> Result<Stage> {
            let name = &runs[r].name;
            let rec = RunRecord { finished: true, finished_seq: Some(r as u64), ..RunRecord::new(name) };
            store.put_run("bench", &rec)?;
            Ok(stage(|| Ok(update_with(&store, &mut memory, "bench", name, cfg)?))?.1)
        };
        let cold = finish(runs.len() - 2)?;
        let warm = finish(runs.len() - 1)?;
        Ok(UpdateTiming { cold, warm })
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// A flat strip of `patches` triangles, subdivided once, as a stored
/// component: the update reads its patch count and centroids only.
fn strip_component(patches: usize) -> Result<ComponentRecord> {
    let quads = patches.div_ceil(2);
    let positions: Vec<[f64; 3]> = (0..=quads).flat_map(|i| [[i as f64, 0.0, 0.0], [i as f64, 1.0, 0.0]]).collect();
    let mut faces = Vec::with_capacity(2 * quads);
    for i in 0..quads as u32 {
        let (a, b, c, d) = (2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3);
        faces.push([a, c, b]);
        faces.push([b, c, d]);
    }
    faces.truncate(patches);
    let base = cosma::mesh::TriMesh { positions, faces };
    let (_, rest) = cosma::semireg::subdivide(&base, 1)?;
    let frame = cosma::component::Frame::unit_box(&rest);
    let c = cosma::component::Component::semi_regular(&rest, &base, Some(1), frame)?;
    Ok(ComponentRecord::of("bench", "generated".into(), 1, &c, 0))
}

fn print_row(r: &AnalysisTiming, args: &BenchAnalysisArgs) {
    let opt = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.2}"));
    let total = r.branches.seconds + r.scores.as_ref().map_or(0.0, |s| s.seconds) + r.judge.seconds;
    println!(
        "{} runs x {} steps x {} patches, {:?}: analysis {total:.2} s; {} branches, ARI {:.2}; region scores >= {}, \
         others <= {} ({} of {} significant)",
        r.runs,
        args.steps,
        args.patches,
        args.classifier,
        r.found,
        r.ari,
        opt(r.region_min),
        opt(r.others_max),
        r.others_significant.map_or("-".to_string(), |n| n.to_string()),
        args.patches - REGION,
    );
    let line = |name: &str, s: &Stage| {
        let steps: Vec<String> = s.steps.iter().map(|(k, v)| format!("{k} {v:.2}")).collect();
        let peak = s.peak_rss.map_or("peak unknown".to_string(), |b| format!("peak {} MB", b / 1_000_000));
        println!("  {name:<14} {:>7.2} s  {peak:<13}  {}", s.seconds, steps.join(", "));
    };
    line("branches", &r.branches);
    if let Some(s) = &r.scores {
        line("scores", s);
    }
    line("judge", &r.judge);
    line("envelopes", &r.envelopes);
    println!("  {:<14} {:>7.3} ms per state of a running run", "judge a state", r.state_seconds * 1e3);
    if let Some(u) = &r.update {
        line("update (cold)", &u.cold);
        line("update (warm)", &u.warm);
    }
}

/// Seconds per state of judging the last run of `emb` state by state
/// against `env`, as the daemon does while a run runs (the best of five
/// passes over its states).
fn judge_states(
    emb: &Embeddings,
    env: &cosma::analysis::Envelopes,
    cfg: &cosma::config::Analysis,
    centroids: &[[f64; 3]],
) -> f64 {
    let r = emb.runs().len() - 1;
    let run = &emb.runs()[r];
    let records: Vec<StepRecord> = (0..run.steps.len())
        .map(|k| StepRecord {
            latents: emb.shape(r, k).to_vec(),
            size: 0,
            mtime_ns: 0,
            source: "generated".into(),
            time: None,
            deleted_area: None,
        })
        .collect();
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let mut running = cosma::decisions::Running::new(cfg, env);
        let t = Instant::now();
        for (k, rec) in records.iter().enumerate() {
            std::hint::black_box(running.push("bench", &run.name, env, run.steps[k] as u64, rec, centroids, 0));
        }
        best = best.min(t.elapsed().as_secs_f64() / records.len().max(1) as f64);
    }
    best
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
        let run = RunEmbedding::new(format!("run-{r:04}"), (0..steps as u32).collect(), latents);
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
