//! The daemon's decisions about a component, as pure functions over the
//! store's records:
//!
//! - [`finished_in_order`]: the runs an analysis takes, in the order they
//!   finished (a run the solver ended with an error takes no part);
//! - [`add_run`]: a run's stored steps into the embeddings the analysis reads;
//! - [`judge`]: whether the run falls in no branch of the runs that finished
//!   before it: an [`Alert`];
//! - [`settle`]: what that judgement does to the run's stored alert (raise
//!   one, or confirm or withdraw the early one);
//! - [`analyse`]: the component's branches and per-patch scores over every
//!   finished run: an [`AnalysisRecord`]; and [`envelopes`], the branches
//!   over time, against which running runs are judged;
//! - [`Running`]: a running run judged state by state, and its early alert;
//! - [`judged`]: how many finished runs have had their own update, so a
//!   restart after a kill redoes the rest.
//!
//! No store handle, no clock, no files: the service
//! ([`crate::daemon::service::update`]) loads the records, calls these in
//! that order and stores what they return.

use crate::analysis::{
    find_branches, novelty, novelty_against, patch_scores, AnalysisError, BranchOptions, Branches, Embeddings,
    Envelopes, Follow, NullOptions, PatchScores, RunEmbedding, ScoreOptions,
};
use crate::config;
use crate::store::{
    Alert, AlertStatus, AnalysisRecord, BranchesRecord, LiveRecord, RunRecord, ScoresRecord, StepRecord,
};

/// Patches named in an alert, early or at a run's end (those where the
/// run differs most).
const ALERT_PATCHES: usize = 5;

/// The runs an analysis takes: finished and not failed, in the order they
/// finished (so "the runs before this one" is a prefix; runs finished
/// together, or before the order was kept, by name).
pub fn finished_in_order(runs: Vec<RunRecord>) -> Vec<RunRecord> {
    let mut done: Vec<RunRecord> = runs.into_iter().filter(RunRecord::analysable).collect();
    done.sort_by_key(|r| (r.finished_seq.unwrap_or(0), r.name.clone()));
    done
}

/// Whether this many finished runs are enough for an analysis
/// (`analysis.min_runs`, and never fewer than two).
pub fn enough_runs(finished: usize, cfg: &config::Analysis) -> bool {
    finished >= cfg.min_runs.max(2)
}

/// Adds a run's stored steps (ascending) to `emb`, made on the first run
/// with steps (`patches` patches, the latent width from the steps). A run
/// without steps is left out: it never enters an analysis.
pub fn add_run(
    emb: &mut Option<Embeddings>,
    patches: usize,
    name: &str,
    steps: &[(u64, StepRecord)],
) -> Result<(), AnalysisError> {
    let Some((_, first)) = steps.first() else { return Ok(()) };
    let width = first.latents.len();
    let e = emb.get_or_insert_with(|| Embeddings::new(patches, width / patches.max(1)));
    let latents = steps.iter().flat_map(|(_, s)| s.latents.iter().copied()).collect();
    let ids = steps.iter().map(|(k, _)| *k as u32).collect();
    e.push(clocked(RunEmbedding::new(name, ids, latents), steps))
}

/// `run` with its steps' simulation times when every step has one (a
/// d3plot family's states); else its step numbers stand for the times.
fn clocked(run: RunEmbedding, steps: &[(u64, StepRecord)]) -> RunEmbedding {
    match steps.iter().map(|(_, s)| s.time).collect::<Option<Vec<f64>>>() {
        Some(times) => run.with_times(times),
        None => run,
    }
}

/// The threshold of the judgement at a run's end: one judgement per run,
/// at the level of the branch test's splits (p < 0.01, 99 simulations).
fn end_null() -> NullOptions {
    NullOptions { samples: 99, ..NullOptions::default() }
}

/// The branch search `[analysis]` asks for.
pub fn branch_options(cfg: &config::Analysis) -> BranchOptions {
    BranchOptions { window: cfg.window, min_separation: cfg.min_separation, ..BranchOptions::default() }
}

/// The per-patch scores `[analysis]` asks for (its late window and
/// classifier).
pub fn score_options(cfg: &config::Analysis) -> ScoreOptions {
    ScoreOptions { window: cfg.window, classifier: cfg.classifier, ..ScoreOptions::default() }
}

/// The branches of every run in `emb` and, with two branches or more,
/// their per-patch scores, or why those could not be computed (too few
/// steps). What [`analyse`] and `cosma analyze` both compute.
#[allow(clippy::type_complexity)]
pub fn branches_and_scores(
    emb: &Embeddings,
    branch: &BranchOptions,
    score: &ScoreOptions,
) -> Result<(Branches, Option<Result<PatchScores, AnalysisError>>), AnalysisError> {
    let branches = find_branches(emb, branch)?;
    let scores = (branches.count >= 2).then(|| patch_scores(emb, &branches.labels, score));
    Ok((branches, scores))
}

/// Whether `run` of `component` opens a new branch. `emb` holds the
/// analysable runs in finishing order ([`finished_in_order`]); the run is
/// judged against those that finished before it (two runs of a new branch
/// finishing together must not hide each other), once at least
/// `min_runs` (and three) runs including it are there. The alert names the
/// patches that differ most with their centroids (`centroids`, one per
/// patch), is stamped `now` and has id 0 (the store assigns one).
///
/// `before` may hold the branches of the runs before `run` (the analysis
/// after the previous run finished): they are what the judgement
/// searches for, so the search is skipped. Branches of other runs (their
/// count differs) are not used.
#[allow(clippy::too_many_arguments)]
pub fn judge(
    component: &str,
    run: &str,
    emb: &Embeddings,
    centroids: &[[f64; 3]],
    cfg: &config::Analysis,
    now: u64,
    before: Option<&Branches>,
) -> Result<Option<Alert>, AnalysisError> {
    let Some(i) = emb.runs().iter().position(|r| r.name == run) else { return Ok(None) };
    // The daemon judges the run that finished last: then every run is
    // "earlier", and copying the embeddings would cost their whole size.
    let earlier = if i + 1 == emb.runs().len() {
        std::borrow::Cow::Borrowed(emb)
    } else {
        std::borrow::Cow::Owned(emb.subset(&(0..=i).collect::<Vec<_>>()))
    };
    if earlier.runs().len() < cfg.min_runs.max(3) {
        return Ok(None);
    }
    let opts = branch_options(cfg);
    let verdict = match before.filter(|b| b.labels.len() == i) {
        Some(b) => novelty_against(&earlier, i, b, cfg.alert_distance, ALERT_PATCHES, &opts, &end_null())?,
        None => novelty(&earlier, i, cfg.alert_distance, ALERT_PATCHES, &opts, &end_null())?,
    };
    let Some(n) = verdict else {
        return Ok(None);
    };
    let steps = &emb.runs()[i].steps;
    let patches: Vec<(usize, [f64; 3], f64)> = n.patches.iter().map(|&(p, d)| (p, centroids[p], d)).collect();
    let message = format!(
        "run {run} of {component} falls in no existing branch: {:.1} branch radii from the nearest (a run of it reaches {:.1} by chance), departing from step {}; most different patches {}",
        n.distance,
        n.threshold,
        steps[n.window[0]],
        patches.iter().map(|(p, _, _)| p.to_string()).collect::<Vec<_>>().join(", ")
    );
    Ok(Some(Alert {
        id: 0,
        time: now,
        component: component.to_string(),
        run: run.to_string(),
        window: [steps[n.window[0]] as u64, steps[n.window[1]] as u64],
        distance: n.distance,
        patches,
        message,
        early: false,
        since: None,
        status: AlertStatus::Raised,
    }))
}

/// What the judgement at a run's end does to the run's alert.
#[derive(Debug, Clone, PartialEq)]
pub enum Settlement {
    /// A new alert, to be stored.
    Raise(Alert),
    /// The run's early alert, confirmed or withdrawn: stored again under
    /// its id, and sent out as an event.
    Settle(Alert),
    /// The alert stored already, as it is (the judgement was redone after
    /// a kill): nothing to store.
    Again(Alert),
}

/// Settles the judgement at a run's end (`verdict`, from [`judge`]) with
/// the alert stored for the run (`stored`): a departure is alerted once.
/// An early alert still open is confirmed when the run ends new and
/// withdrawn when it does not; one settled already, or an alert raised at
/// the end, stays as it is.
pub fn settle(stored: Option<Alert>, verdict: Option<Alert>, now: u64) -> Option<Settlement> {
    match (stored, verdict) {
        (None, None) => None,
        (None, Some(v)) => Some(Settlement::Raise(v)),
        (Some(a), v) if a.early && a.status == AlertStatus::Raised => {
            let (status, how) = match &v {
                Some(v) => {
                    (AlertStatus::Confirmed, format!("confirmed at the run's end ({:.1} branch radii)", v.distance))
                }
                None => (AlertStatus::Withdrawn, "withdrawn: the finished run lies in a branch".to_string()),
            };
            let message = format!("{}; {how}", a.message);
            Some(Settlement::Settle(Alert { status, time: now, message, ..a }))
        }
        (Some(a), _) => Some(Settlement::Again(a)),
    }
}

/// `t` with four significant digits and no trailing zeros: a solver's
/// times are f32 (0.005 is stored as 0.004999999888).
fn significant(t: f64) -> String {
    if t == 0.0 || !t.is_finite() {
        return t.to_string();
    }
    let digits = (3 - t.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{t:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// The branches of `emb`'s runs (`labels`, from [`analyse`]) over time:
/// the envelopes running runs are judged against. `previous` (the
/// envelopes after the previous update) lends the branches whose members
/// did not change.
pub fn envelopes(
    emb: &Embeddings,
    labels: &[usize],
    cfg: &config::Analysis,
    previous: Option<&Envelopes>,
) -> Result<Envelopes, AnalysisError> {
    Envelopes::build(emb, labels, cfg.alert_distance, &NullOptions::default(), previous)
}

/// A running run, judged state by state against the branches' envelopes:
/// its early alert once `analysis.early_states` states in a row lie
/// outside every branch, at most once.
#[derive(Debug, Clone, PartialEq)]
pub struct Running {
    follow: Follow,
}

impl Running {
    /// A run with no state judged yet, expected to write the steps of the
    /// finished runs (`envelopes`).
    pub fn new(cfg: &config::Analysis, envelopes: &Envelopes) -> Self {
        Self { follow: Follow::new(cfg.early_states, envelopes.expected_steps()) }
    }

    /// The highest step judged.
    pub fn last_step(&self) -> Option<u64> {
        self.follow.last().map(|l| l.0)
    }

    /// Judges the run's stored state `step` (`rec`) against `envelopes`, in
    /// whatever order the states come; returns the early alert (id 0,
    /// stamped `now`, naming the patches that differ most with their
    /// `centroids`) the first time the run departs.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        component: &str,
        run: &str,
        envelopes: &Envelopes,
        step: u64,
        rec: &StepRecord,
        centroids: &[[f64; 3]],
        now: u64,
    ) -> Option<Alert> {
        let time = rec.time.unwrap_or(step as f64);
        let d = self.follow.push(envelopes, step, time, &rec.latents)?;
        let j = &d.judgement;
        let patches: Vec<(usize, [f64; 3], f64)> =
            d.patches(ALERT_PATCHES).into_iter().filter_map(|(p, z)| Some((p, *centroids.get(p)?, z))).collect();
        let when = match rec.time {
            Some(_) => format!("step {} (time {})", d.first, significant(d.since)),
            None => format!("step {}", d.first),
        };
        let message = format!(
            "run {run} of {component} has left every known branch since {when}, while running: {:.1} branch radii from the nearest (a run of it reaches {:.1} by chance) at step {}; most different patches {}",
            j.distance,
            j.threshold,
            d.seen,
            patches.iter().map(|(p, _, _)| p.to_string()).collect::<Vec<_>>().join(", ")
        );
        Some(Alert {
            id: 0,
            time: now,
            component: component.to_string(),
            run: run.to_string(),
            window: [d.first, d.seen],
            distance: j.distance,
            patches,
            message,
            early: true,
            since: Some(d.since),
            status: AlertStatus::Raised,
        })
    }

    /// Where the run stands after its latest state (None before one was
    /// judged against an envelope).
    pub fn live(&self) -> Option<LiveRecord> {
        let (step, time, j) = self.follow.last()?;
        Some(LiveRecord {
            step,
            time,
            nearest: j.nearest,
            distance: j.distance,
            threshold: j.threshold,
            outside: j.outside,
            states: self.follow.states(),
        })
    }
}

/// The component's analysis after `latest_run` finished: the branches of
/// every run in `emb` and, with two branches or more, their per-patch
/// scores (none where the scores cannot be computed: too few steps); and
/// the branches themselves, against which the next run is judged.
pub fn analyse(
    latest_run: &str,
    emb: &Embeddings,
    cfg: &config::Analysis,
) -> Result<(AnalysisRecord, Branches), AnalysisError> {
    let (branches, scores) = branches_and_scores(emb, &branch_options(cfg), &score_options(cfg))?;
    let scores = scores.and_then(Result::ok);
    let record = AnalysisRecord {
        runs: emb.runs().iter().map(|r| r.name.clone()).collect(),
        latest_run: Some(latest_run.to_string()),
        branches: BranchesRecord::from(&branches),
        headline: scores.as_ref().map(|s| s.headline()),
        scores: scores.as_ref().map(ScoresRecord::from),
    };
    Ok((record, branches))
}

/// How many of the finished runs `done` (in finishing order) have had
/// their own update, given the component's stored analysis: those up to
/// the run the analysis followed (updates run in finishing order). Being
/// covered by an analysis is not enough: when the service lags behind the
/// pipeline, the analysis after one run already covers the runs finished
/// after it, whose own judgement (and alert) is still to come. For a record
/// written before `latest_run` was kept, the leading runs it covers.
pub fn judged(done: &[RunRecord], analysis: Option<&AnalysisRecord>) -> usize {
    let Some(a) = analysis else { return 0 };
    match &a.latest_run {
        Some(latest) => done.iter().position(|r| &r.name == latest).map_or(0, |i| i + 1),
        None => done.iter().take_while(|r| a.runs.contains(&r.name)).count(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn cfg() -> config::Analysis {
        config::Analysis { min_runs: 4, ..config::Config::default().analysis }
    }

    /// Runs of 8 steps, 3 patches of 2 latents, in two tight branches: the
    /// runs named `a…` end with patch 0 at +10, those named `b…` at -10;
    /// a run named `odd…` is in branch `a` but moves patch 2 away by 3
    /// from step 5 on (about 50 times the noise).
    fn campaign(names: &[&str]) -> Embeddings {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut e = Embeddings::new(3, 2);
        for name in names {
            let mut latents = Vec::new();
            for s in 0..8 {
                for p in 0..3 {
                    for _ in 0..2 {
                        let late = s as f32 / 7.0;
                        let branch = match (p, name.starts_with('b')) {
                            (0, false) => 10.0 * late,
                            (0, true) => -10.0 * late,
                            _ => 0.0,
                        };
                        let kick = if name.starts_with("odd") && p == 2 && s >= 5 { 3.0 } else { 0.0 };
                        latents.push(branch + kick + rng.random_range(-0.05..0.05));
                    }
                }
            }
            e.push(RunEmbedding::new(name.to_string(), (0..8).map(|s| 10 * s).collect(), latents)).unwrap();
        }
        e
    }

    const CENTROIDS: [[f64; 3]; 3] = [[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];

    fn run(name: &str, finished_seq: Option<u64>, failed: bool) -> RunRecord {
        RunRecord {
            finished: finished_seq.is_some(),
            finished_seq,
            failed: failed.then(|| "error termination".to_string()),
            ..RunRecord::new(name)
        }
    }

    #[test]
    fn runs_are_taken_in_finishing_order_without_failed_or_running_ones() {
        let runs = vec![
            run("r1", Some(9), false),
            run("r2", None, false),
            run("r3", Some(4), false),
            run("r4", Some(5), true),
        ];
        let names: Vec<String> = finished_in_order(runs).into_iter().map(|r| r.name).collect();
        assert_eq!(names, ["r3", "r1"]);
        assert!(!enough_runs(1, &cfg()) && !enough_runs(3, &cfg()) && enough_runs(4, &cfg()));
        assert!(!enough_runs(1, &config::Analysis { min_runs: 0, ..cfg() }));
    }

    #[test]
    fn steps_become_a_run_embedding_and_empty_runs_stay_out() {
        let step = |v: f32| StepRecord {
            latents: vec![v; 6],
            size: 0,
            mtime_ns: 0,
            source: "s".into(),
            time: None,
            deleted_area: None,
        };
        let mut emb = None;
        add_run(&mut emb, 3, "empty", &[]).unwrap();
        assert!(emb.is_none());
        add_run(&mut emb, 3, "r", &[(2, step(1.0)), (7, step(2.0))]).unwrap();
        let e = emb.unwrap();
        assert_eq!((e.patches(), e.latent(), e.runs().len()), (3, 2, 1));
        assert_eq!(e.runs()[0].steps, [2, 7]);
        assert_eq!(e.shape(0, 1), [2.0; 6]);
    }

    #[test]
    fn a_far_run_after_two_tight_branches_raises_an_alert() {
        let e = campaign(&["a0", "b0", "a1", "b1", "a2", "b2", "odd"]);
        let alert = judge("rail", "odd", &e, &CENTROIDS, &cfg(), 1234, None).unwrap().expect("a new branch");
        assert_eq!((alert.id, alert.time, alert.component.as_str(), alert.run.as_str()), (0, 1234, "rail", "odd"));
        // Away from step index 5 (step number 50) to the last, 70.
        assert_eq!(alert.window, [50, 70]);
        assert!(alert.distance > 10.0, "{alert:?}");
        assert_eq!(alert.patches[0].0, 2);
        assert_eq!(alert.patches[0].1, CENTROIDS[2]);
        assert!(alert.message.starts_with("run odd of rail falls in no existing branch: "), "{}", alert.message);
        assert!(alert.message.contains("departing from step 50; most different patches 2,"), "{}", alert.message);
    }

    #[test]
    fn a_run_inside_a_branch_raises_none() {
        let e = campaign(&["a0", "b0", "a1", "b1", "a2", "b2", "a3"]);
        assert_eq!(judge("rail", "a3", &e, &CENTROIDS, &cfg(), 0, None).unwrap(), None);
        // Nor does a run judged before enough runs finished, nor one that
        // is not in the embeddings.
        let e = campaign(&["a0", "b0", "odd"]);
        assert_eq!(judge("rail", "odd", &e, &CENTROIDS, &cfg(), 0, None).unwrap(), None);
        assert_eq!(judge("rail", "gone", &e, &CENTROIDS, &cfg(), 0, None).unwrap(), None);
    }

    #[test]
    fn the_branches_of_the_analysis_before_a_run_judge_it_as_the_search_does() {
        let e = campaign(&["a0", "b0", "a1", "b1", "a2", "b2", "odd"]);
        let (_, before) = analyse("b2", &e.subset(&[0, 1, 2, 3, 4, 5]), &cfg()).unwrap();
        let searched = judge("rail", "odd", &e, &CENTROIDS, &cfg(), 7, None).unwrap();
        assert!(searched.is_some());
        assert_eq!(judge("rail", "odd", &e, &CENTROIDS, &cfg(), 7, Some(&before)).unwrap(), searched);
        // Branches of fewer runs than came before are searched anew.
        let (_, fewer) = analyse("b1", &e.subset(&[0, 1, 2, 3]), &cfg()).unwrap();
        assert_eq!(judge("rail", "odd", &e, &CENTROIDS, &cfg(), 7, Some(&fewer)).unwrap(), searched);
    }

    #[test]
    fn a_run_is_judged_against_the_runs_before_it_only() {
        // The odd run finished third: three runs up to it are fewer than
        // `min_runs`, whatever finished later (the same run finishing last
        // raises an alert, above).
        let e = campaign(&["a0", "b0", "odd", "a1", "b1", "a2", "b2"]);
        assert_eq!(judge("rail", "odd", &e, &CENTROIDS, &cfg(), 0, None).unwrap(), None);
    }

    #[test]
    fn the_analysis_finds_both_branches_and_scores_their_patches() {
        let e = campaign(&["a0", "b0", "a1", "b1", "a2", "b2"]);
        let (a, _) = analyse("b2", &e, &cfg()).unwrap();
        assert_eq!(a.runs, ["a0", "b0", "a1", "b1", "a2", "b2"]);
        assert_eq!(a.latest_run.as_deref(), Some("b2"));
        assert_eq!(a.branches.count, 2);
        assert_eq!(a.branches.labels, [0, 1, 0, 1, 0, 1]);
        let headline = a.headline.expect("scores with two branches");
        assert_eq!(headline.len(), 3);
        // Patch 0 tells the branches apart, the others do not.
        assert!(headline[0] > 0.9 && headline[1] <= 0.5 + 1e-9, "{headline:?}");
        let (one, _) = analyse("a2", &campaign(&["a0", "a1", "a2"]), &cfg()).unwrap();
        assert_eq!((one.branches.count, one.scores, one.headline), (1, None, None));
    }

    fn alert(early: bool, status: AlertStatus) -> Alert {
        Alert {
            id: 7,
            time: 1,
            component: "rail".into(),
            run: "odd".into(),
            window: [5, 6],
            distance: 12.0,
            patches: vec![],
            message: "left".into(),
            early,
            since: early.then_some(5.0),
            status,
        }
    }

    #[test]
    fn times_are_written_with_four_significant_digits() {
        assert_eq!(significant(0.004999999888241291), "0.005");
        assert_eq!(significant(0.0123456), "0.01235");
        assert_eq!(significant(12.5), "12.5");
        assert_eq!(significant(12345.6), "12346");
        assert_eq!(significant(0.0), "0");
    }

    #[test]
    fn the_end_of_a_run_confirms_or_withdraws_its_early_alert_and_never_raises_a_second() {
        let end = Alert { id: 0, ..alert(false, AlertStatus::Raised) };
        let open = alert(true, AlertStatus::Raised);
        assert_eq!(settle(None, None, 9), None);
        assert_eq!(settle(None, Some(end.clone()), 9), Some(Settlement::Raise(end.clone())));
        let Some(Settlement::Settle(c)) = settle(Some(open.clone()), Some(end.clone()), 9) else { panic!() };
        assert_eq!((c.id, c.status, c.time, c.window, c.early), (7, AlertStatus::Confirmed, 9, [5, 6], true));
        assert_eq!(c.message, "left; confirmed at the run's end (12.0 branch radii)");
        let Some(Settlement::Settle(w)) = settle(Some(open), None, 9) else { panic!() };
        assert_eq!((w.id, w.status), (7, AlertStatus::Withdrawn));
        assert!(w.message.ends_with("; withdrawn: the finished run lies in a branch"), "{}", w.message);
        // Settled already, or raised at the end: as it is (a redo after a kill).
        for stored in [c, w, Alert { id: 3, ..end.clone() }] {
            assert_eq!(settle(Some(stored.clone()), Some(end.clone()), 10), Some(Settlement::Again(stored.clone())));
            assert_eq!(settle(Some(stored.clone()), None, 10), Some(Settlement::Again(stored)));
        }
    }

    fn state(e: &Embeddings, r: usize, s: usize) -> StepRecord {
        StepRecord {
            latents: e.shape(r, s).to_vec(),
            size: 0,
            mtime_ns: 0,
            source: "s".into(),
            time: Some(e.runs()[r].times[s] / 1000.0),
            deleted_area: None,
        }
    }

    #[test]
    fn a_running_run_that_leaves_every_branch_raises_one_early_alert_with_where_and_when() {
        let names = ["a0", "b0", "a1", "b1", "a2", "b2", "a3", "b3", "odd", "a4"];
        let e = campaign(&names);
        let known: Vec<usize> = (0..8).collect();
        let (_, branches) = analyse("b3", &e.subset(&known), &cfg()).unwrap();
        // The finished runs' times in ms, as the states of the running run.
        let mut timed = Embeddings::new(3, 2);
        for r in e.subset(&known).runs() {
            let ms = r.times.iter().map(|t| t / 1000.0).collect();
            timed.push(r.clone().with_times(ms)).unwrap();
        }
        let env = envelopes(&timed, &branches.labels, &cfg(), None).unwrap();
        let mut odd = Running::new(&cfg(), &env);
        let mut raised = Vec::new();
        for s in 0..8 {
            raised.extend(odd.push("rail", "odd", &env, 10 * s as u64, &state(&e, 8, s), &CENTROIDS, 99));
        }
        assert_eq!(raised.len(), 1, "{raised:?}");
        let a = &raised[0];
        // Away from step index 5 (step 50, 0.05 s); two states make it.
        assert_eq!((a.window, a.since, a.early, a.status), ([50, 60], Some(0.05), true, AlertStatus::Raised));
        assert_eq!((a.id, a.time, a.patches[0].0, a.patches[0].1), (0, 99, 2, CENTROIDS[2]));
        assert!(
            a.message
                .starts_with("run odd of rail has left every known branch since step 50 (time 0.05), while running: "),
            "{}",
            a.message
        );
        let live = odd.live().unwrap();
        assert_eq!((live.step, live.states, live.outside), (70, 8, true));
        assert!(live.distance > live.threshold);
        // A run of a branch: inside all along.
        let mut a4 = Running::new(&cfg(), &env);
        for s in 0..8 {
            assert_eq!(a4.push("rail", "a4", &env, 10 * s as u64, &state(&e, 9, s), &CENTROIDS, 99), None, "state {s}");
            assert!(!a4.live().unwrap().outside, "state {s}: {:?}", a4.live());
        }
        assert_eq!(a4.last_step(), Some(70));
    }

    #[test]
    fn judged_runs_are_those_up_to_the_latest_analysed() {
        let done: Vec<RunRecord> = (0..4).map(|i| run(&format!("r{i}"), Some(i), false)).collect();
        let (mut a, _) = analyse("a2", &campaign(&["a0", "a1", "a2"]), &cfg()).unwrap();
        assert_eq!(judged(&done, None), 0);
        a.latest_run = Some("r1".into());
        assert_eq!(judged(&done, Some(&a)), 2);
        a.latest_run = Some("elsewhere".into());
        assert_eq!(judged(&done, Some(&a)), 0);
        // Before `latest_run` was kept: the leading runs it covers.
        a.latest_run = None;
        a.runs = vec!["r0".into(), "r1".into(), "r3".into()];
        assert_eq!(judged(&done, Some(&a)), 2);
    }
}
