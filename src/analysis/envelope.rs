//! Where the runs of each branch are at each moment, so that a run still
//! running can be judged state by state: has it left every branch?
//!
//! A branch's **envelope** is, at each time of its grid (the times of its
//! member with the most steps), the members' centre and per-patch spread
//! of the shape embedding there ([`Spread`]), with the threshold a member
//! reaches by chance ([`null_distance`]). Runs may write their states at
//! other times, so every member is interpolated linearly between its two
//! states around each grid time (a member whose steps do not reach a time
//! is left out there), and a running run's state is measured against the
//! envelope interpolated to its own time.
//!
//! A **departure** ([`Follow`]) is `consecutive` states in a row outside
//! every branch: farther from each than that branch's threshold (and
//! `floor`). One state out is not enough: a single state can be noisy
//! (a contact that snaps a step early), a departure stays. Each threshold
//! is set so that a state of a run of the branch passes it with
//! probability 1 / (samples + 1) under the simulated model.

use super::spread::{farthest, null_distance, NullOptions, Spread};
use super::{AnalysisError, Embeddings};

/// One branch at one time of its grid.
#[derive(Debug, Clone, PartialEq)]
struct Slice {
    time: f64,
    /// Members that reach this time.
    members: usize,
    spread: Spread,
    threshold: f64,
}

/// One branch's envelope over time.
#[derive(Debug, Clone, PartialEq)]
pub struct BranchEnvelope {
    /// Its members' names and step counts: an update of the envelopes
    /// reuses a branch whose members did not change.
    runs: Vec<(String, usize)>,
    /// The members the thresholds were simulated from (the first
    /// [`NullOptions::max_members`]): while they stay, so do the
    /// thresholds.
    simulated: Vec<(String, usize)>,
    /// Step numbers of the member whose times are the grid.
    steps: Vec<u32>,
    slices: Vec<Slice>,
}

impl BranchEnvelope {
    /// Names of the runs it is made of.
    pub fn runs(&self) -> impl Iterator<Item = &str> {
        self.runs.iter().map(|(n, _)| n.as_str())
    }

    /// The grid's times.
    pub fn times(&self) -> impl Iterator<Item = f64> + '_ {
        self.slices.iter().map(|s| s.time)
    }

    /// The threshold at each time of the grid (infinite where fewer than
    /// two members reach it).
    pub fn thresholds(&self) -> impl Iterator<Item = f64> + '_ {
        self.slices.iter().map(|s| s.threshold)
    }

    /// Centre, spread and threshold at `time`, interpolated between the
    /// grid times around it (the threshold is the larger of the two);
    /// outside the grid, the nearest end. None for an empty grid.
    fn at(&self, time: f64) -> Option<(Spread, f64)> {
        let s = &self.slices;
        let last = s.last()?;
        let i = s.partition_point(|x| x.time <= time);
        Some(match i {
            0 => (s[0].spread.clone(), s[0].threshold),
            _ if i == s.len() => (last.spread.clone(), last.threshold),
            _ => {
                let (a, b) = (&s[i - 1], &s[i]);
                let w = (time - a.time) / (b.time - a.time);
                (Spread::lerp(&a.spread, &b.spread, w), a.threshold.max(b.threshold))
            }
        })
    }
}

/// Every branch's envelope of one component.
#[derive(Debug, Clone, PartialEq)]
pub struct Envelopes {
    patches: usize,
    lat: usize,
    /// Threshold floor in branch radii (`analysis.alert_distance`).
    floor: f64,
    branches: Vec<BranchEnvelope>,
}

/// How one state lies against the branches.
#[derive(Debug, Clone, PartialEq)]
pub struct StateJudgement {
    /// The branch it is nearest to, relative to that branch's threshold.
    pub nearest: usize,
    /// Its distance from that branch (about 1 for a member).
    pub distance: f64,
    /// That branch's threshold at its time (never below the floor).
    pub threshold: f64,
    /// Farther than the threshold from every branch.
    pub outside: bool,
    /// Per patch, its distance from the nearest branch in that patch's
    /// spread.
    pub patches: Vec<f64>,
}

impl Envelopes {
    /// The envelopes of the branches `labels` (one per run of `emb`,
    /// numbered from 0) with thresholds simulated as `null` says and never
    /// below `floor`. Branches whose members (names and step counts) are
    /// those of a branch in `previous` take that branch's envelope instead
    /// of being simulated again: after a run finishes, only the branch it
    /// joined changes.
    pub fn build(
        emb: &Embeddings,
        labels: &[usize],
        floor: f64,
        null: &NullOptions,
        previous: Option<&Envelopes>,
    ) -> Result<Envelopes, AnalysisError> {
        let runs = emb.runs();
        if labels.len() != runs.len() {
            return Err(AnalysisError::Shape { what: "branch labels".into(), expected: runs.len(), got: labels.len() });
        }
        let count = labels.iter().max().map_or(0, |m| m + 1);
        let (patches, lat) = (emb.patches(), emb.latent());
        let mut branches = Vec::with_capacity(count);
        for b in 0..count {
            let members: Vec<usize> = (0..runs.len()).filter(|&r| labels[r] == b).collect();
            let names: Vec<(String, usize)> =
                members.iter().map(|&r| (runs[r].name.clone(), runs[r].steps.len())).collect();
            let known = previous.filter(|p| (p.patches, p.lat, p.floor) == (patches, lat, floor));
            if let Some(same) = known.and_then(|p| p.branches.iter().find(|e| e.runs == names)) {
                branches.push(same.clone());
                continue;
            }
            let simulated: Vec<(String, usize)> = names.iter().take(null.max_members.max(2)).cloned().collect();
            let lender = known.and_then(|p| p.branches.iter().find(|e| e.simulated == simulated));
            let (steps, slices) = slices(emb, &members, floor, null, lender);
            branches.push(BranchEnvelope { runs: names, simulated, steps, slices });
        }
        Ok(Envelopes { patches, lat, floor, branches })
    }

    /// The branches' envelopes, numbered as the labels were.
    pub fn branches(&self) -> &[BranchEnvelope] {
        &self.branches
    }

    /// The steps a run is expected to write: those of the longest grid
    /// (the finished runs' output schedule), ascending.
    pub fn expected_steps(&self) -> Vec<u64> {
        let longest = self.branches.iter().max_by_key(|b| b.steps.len());
        longest.map_or_else(Vec::new, |b| b.steps.iter().map(|&s| s as u64).collect())
    }

    /// How the shape embedding `shape` at time `time` lies against the
    /// branches; None when no branch has an envelope, or `shape` is not
    /// one of this component's.
    pub fn judge(&self, time: f64, shape: &[f32]) -> Option<StateJudgement> {
        if shape.len() != self.patches * self.lat {
            return None;
        }
        let mut best: Option<(f64, StateJudgement)> = None;
        let mut outside = true;
        for (b, env) in self.branches.iter().enumerate() {
            let Some((spread, threshold)) = env.at(time) else { continue };
            let threshold = threshold.max(self.floor);
            let (distance, patches) = spread.distance(shape);
            outside &= distance > threshold;
            let ratio = distance / threshold;
            if best.as_ref().is_none_or(|(r, _)| ratio < *r) {
                best = Some((ratio, StateJudgement { nearest: b, distance, threshold, outside: false, patches }));
            }
        }
        best.map(|(_, j)| StateJudgement { outside, ..j })
    }
}

/// A branch's grid and slices: at each time of its longest member's
/// steps, the members interpolated to it, their spread and threshold; and
/// that member's step numbers. Slices are simulated in parallel, unless
/// `lender` (an envelope simulated from the same members, on the same
/// grid) has their thresholds already.
fn slices(
    emb: &Embeddings,
    members: &[usize],
    floor: f64,
    null: &NullOptions,
    lender: Option<&BranchEnvelope>,
) -> (Vec<u32>, Vec<Slice>) {
    use rayon::prelude::*;
    let runs = emb.runs();
    let Some(&longest) = members.iter().max_by_key(|&&r| (runs[r].steps.len(), std::cmp::Reverse(r))) else {
        return (Vec::new(), Vec::new());
    };
    let (patches, lat) = (emb.patches(), emb.latent());
    let times = &runs[longest].times;
    let lent =
        lender.filter(|l| l.slices.len() == times.len() && l.slices.iter().zip(times).all(|(s, &t)| s.time == t));
    let slices = times
        .par_iter()
        .enumerate()
        .map(|(i, &time)| {
            let at: Vec<Vec<f32>> = members.iter().filter_map(|&r| interpolate(emb, r, time)).collect();
            let views: Vec<&[f32]> = at.iter().map(Vec::as_slice).collect();
            let spread = Spread::of(&views, patches, lat).expect("the longest member reaches its own times");
            let threshold = match lent {
                Some(l) => l.slices[i].threshold,
                None => null_distance(&views, patches, lat, null).max(floor),
            };
            Slice { time, members: views.len(), spread, threshold }
        })
        .collect();
    (runs[longest].steps.clone(), slices)
}

/// Run `r`'s shape embedding at `time`, linear between its states around
/// it; None outside its times.
fn interpolate(emb: &Embeddings, r: usize, time: f64) -> Option<Vec<f32>> {
    let t = &emb.runs()[r].times;
    let i = t.partition_point(|&x| x < time);
    if i == t.len() {
        return None;
    }
    if t[i] == time {
        return Some(emb.shape(r, i).to_vec());
    }
    if i == 0 {
        return None;
    }
    let w = ((time - t[i - 1]) / (t[i] - t[i - 1])) as f32;
    Some(emb.shape(r, i - 1).iter().zip(emb.shape(r, i)).map(|(a, b)| (1.0 - w) * a + w * b).collect())
}

/// A running run's departure from every branch.
#[derive(Debug, Clone, PartialEq)]
pub struct Departure {
    /// The first state (step number) of the streak outside every branch.
    pub first: u64,
    /// Its time.
    pub since: f64,
    /// The state that completed the streak: when it became a departure.
    pub seen: u64,
    /// That state's judgement.
    pub judgement: StateJudgement,
}

impl Departure {
    /// The `top` patches where the run differs most from the nearest
    /// branch: (patch, distance in that patch's spread), largest first.
    pub fn patches(&self, top: usize) -> Vec<(usize, f64)> {
        farthest(&self.judgement.patches, top)
    }
}

/// Later states that let the judgement go past a missing expected step:
/// a run that does not write that step at all must not stop it for good,
/// one whose state comes late (a file the watcher reports after the
/// next ones) must not be judged without it.
const HOLE_PATIENCE: usize = 5;

/// Follows one running run state by state: each state judged once, in
/// whatever order the states are stored, and the run's departure — the
/// first `consecutive` states in a row, in step order, outside every
/// branch — once it is decided. A streak is only decided over the steps
/// the run is expected to write (the finished runs' schedule): when one
/// of those is missing, the states after it wait for it, or for
/// five later states, so that the departure found does not
/// depend on the order the states arrived in.
#[derive(Debug, Clone, PartialEq)]
pub struct Follow {
    consecutive: usize,
    expected: Vec<u64>,
    /// Per step: its time and judgement (None: no branch had an envelope).
    states: std::collections::BTreeMap<u64, (f64, Option<StateJudgement>)>,
    departure: Option<Departure>,
}

impl Follow {
    /// A run with no state judged yet, departing after `consecutive`
    /// states in a row outside (at least one), expected to write the
    /// steps `expected` (ascending; empty: no expectation).
    pub fn new(consecutive: usize, expected: Vec<u64>) -> Self {
        Self { consecutive: consecutive.max(1), expected, states: Default::default(), departure: None }
    }

    /// Judges the run's state `step` (at `time`, shape embedding `shape`)
    /// against `envelopes`. Returns the departure the first time one is
    /// decided, and None ever after: one departure per run.
    pub fn push(&mut self, envelopes: &Envelopes, step: u64, time: f64, shape: &[f32]) -> Option<&Departure> {
        self.states.insert(step, (time, envelopes.judge(time, shape)));
        if self.departure.is_some() {
            return None;
        }
        self.departure = self.decide();
        self.departure.as_ref()
    }

    /// The first streak of `consecutive` outside states in step order,
    /// over the states whose earlier expected steps are all judged (or
    /// given up on).
    fn decide(&self) -> Option<Departure> {
        let mut streak: Option<(u64, f64, usize)> = None;
        let mut prev: Option<u64> = None;
        for (i, (&step, (time, j))) in self.states.iter().enumerate() {
            let missing = self.expected.iter().any(|&e| e < step && prev.is_none_or(|p| e > p));
            if missing && self.states.len() - i < HOLE_PATIENCE {
                return None;
            }
            prev = Some(step);
            match j {
                Some(j) if j.outside => {
                    let (first, since, n) = streak.map_or((step, *time, 1), |(f, t, n)| (f, t, n + 1));
                    streak = Some((first, since, n));
                    if n >= self.consecutive {
                        return Some(Departure { first, since, seen: step, judgement: j.clone() });
                    }
                }
                _ => streak = None,
            }
        }
        None
    }

    /// States judged so far.
    pub fn states(&self) -> usize {
        self.states.len()
    }

    /// The latest state (highest step): its step, time and judgement (None
    /// before the first, or when no branch had an envelope then).
    pub fn last(&self) -> Option<(u64, f64, &StateJudgement)> {
        let (&step, (time, j)) = self.states.iter().next_back()?;
        Some((step, *time, j.as_ref()?))
    }

    /// The departure, once decided.
    pub fn departure(&self) -> Option<&Departure> {
        self.departure.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::RunEmbedding;
    use rand::{Rng, SeedableRng};

    /// Two patches of two latents. Branch 0 runs go up in patch 0, branch
    /// 1 runs go down, over times `0, 1, .., 9` (scaled by `pace`), with a
    /// small run-to-run wobble; patch 1 only wobbles.
    fn trajectory(rng: &mut impl Rng, down: bool, pace: f64, steps: usize) -> (Vec<f32>, Vec<f64>) {
        let times: Vec<f64> = (0..steps).map(|s| s as f64 * pace).collect();
        let sign = if down { -1.0 } else { 1.0 };
        let amp = 1.0 + rng.random_range(-0.05..0.05);
        let latents = times
            .iter()
            .flat_map(|&t| {
                let v = (sign * amp * t) as f32;
                [v, v * 0.5, 0.0, 0.0].map(|x| x + rng.random_range(-0.02..0.02))
            })
            .collect();
        (latents, times)
    }

    fn campaign(runs: usize) -> (Embeddings, Vec<usize>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut e = Embeddings::new(2, 2);
        let mut labels = Vec::new();
        for r in 0..runs {
            let (latents, times) = trajectory(&mut rng, r % 2 == 1, 1.0, 10);
            e.push(RunEmbedding::new(format!("r{r}"), (0..10).collect(), latents).with_times(times)).unwrap();
            labels.push(r % 2);
        }
        (e, labels)
    }

    fn opts() -> NullOptions {
        NullOptions { samples: 99, ..NullOptions::default() }
    }

    #[test]
    fn a_run_that_wobbles_inside_a_branch_never_departs() {
        let (e, labels) = campaign(12);
        let env = Envelopes::build(&e, &labels, 3.0, &opts(), None).unwrap();
        assert_eq!(env.branches().len(), 2);
        let mut rng = rand::rngs::StdRng::seed_from_u64(99);
        for down in [false, true] {
            let (latents, times) = trajectory(&mut rng, down, 1.0, 10);
            let mut f = Follow::new(2, (0..10).collect());
            for (s, &t) in times.iter().enumerate() {
                assert_eq!(f.push(&env, s as u64, t, &latents[s * 4..(s + 1) * 4]), None);
                let (_, _, j) = f.last().unwrap();
                // Early on the branches overlap (every run starts alike).
                if s >= 2 {
                    assert_eq!(j.nearest, usize::from(down), "state {s}: {j:?}");
                }
                assert!(!j.outside && j.distance <= j.threshold, "state {s}: {j:?}");
            }
            assert_eq!(f.states(), 10);
        }
    }

    #[test]
    fn a_run_that_leaves_departs_two_states_after_it_left_and_once() {
        let (e, labels) = campaign(12);
        let env = Envelopes::build(&e, &labels, 3.0, &opts(), None).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let (mut latents, times) = trajectory(&mut rng, false, 1.0, 10);
        // From state 6 on, patch 1 moves 2 away (100 times its wobble).
        for s in 6..10 {
            latents[s * 4 + 2] += 2.0;
            latents[s * 4 + 3] += 2.0;
        }
        let mut f = Follow::new(2, (0..10).collect());
        let mut seen = None;
        for (s, &t) in times.iter().enumerate() {
            if let Some(d) = f.push(&env, s as u64, t, &latents[s * 4..(s + 1) * 4]) {
                assert!(seen.is_none(), "a second departure at state {s}");
                seen = Some(d.clone());
            }
        }
        let d = seen.expect("the run left its branch");
        assert_eq!((d.first, d.since, d.seen), (6, 6.0, 7));
        assert_eq!(d.judgement.nearest, 0);
        assert!(d.judgement.outside && d.judgement.distance > d.judgement.threshold);
        assert_eq!(d.patches(1)[0].0, 1);
        assert_eq!(f.departure(), Some(&d));
    }

    /// A run of branch 0 that leaves it from state 6 on, as in
    /// [`a_run_that_leaves_departs_two_states_after_it_left_and_once`].
    fn leaving() -> Vec<(u64, f64, Vec<f32>)> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let (mut latents, times) = trajectory(&mut rng, false, 1.0, 10);
        for s in 6..10 {
            latents[s * 4 + 2] += 2.0;
            latents[s * 4 + 3] += 2.0;
        }
        (0..10).map(|s| (s as u64, times[s], latents[s * 4..(s + 1) * 4].to_vec())).collect()
    }

    #[test]
    fn states_stored_out_of_order_give_the_departure_of_states_in_order() {
        let (e, labels) = campaign(12);
        let env = Envelopes::build(&e, &labels, 3.0, &opts(), None).unwrap();
        let states = leaving();
        // State 6 arrives after 7, 8 and 9, state 0 last of all: nothing
        // is decided over the hole at 6, and the departure is the one in
        // order (from 6, made at 7).
        let mut f = Follow::new(2, (0..10).collect());
        let mut found = Vec::new();
        for i in [1, 2, 3, 4, 5, 7, 8, 9, 6, 0] {
            let (step, time, shape) = &states[i];
            found.extend(f.push(&env, *step, *time, shape).map(|d| (i, d.first, d.seen)));
        }
        assert_eq!(found, [(6, 6, 7)]);
        assert_eq!(f.states(), 10);
        assert_eq!(f.last().map(|l| l.0), Some(9));
    }

    #[test]
    fn a_missing_expected_step_holds_the_judgement_until_five_states_follow_it() {
        let (e, labels) = campaign(12);
        let env = Envelopes::build(&e, &labels, 3.0, &opts(), None).unwrap();
        let states = leaving();
        let follow = |skip: usize| {
            let mut f = Follow::new(2, (0..10).collect());
            let mut found = Vec::new();
            for (i, (step, time, shape)) in states.iter().enumerate().filter(|(i, _)| *i != skip) {
                found.extend(f.push(&env, *step, *time, shape).map(|d| (i, d.first, d.seen)));
            }
            found
        };
        // Step 1 never written (a file that failed): five states follow it
        // by step 6, and the departure is decided when state 7 comes.
        assert_eq!(follow(1), [(7, 6, 7)]);
        // Step 5 never written: only four states follow it, so nothing is
        // decided while the run runs (its end judges it).
        assert_eq!(follow(5), []);
    }

    #[test]
    fn one_state_out_is_not_a_departure() {
        let (e, labels) = campaign(12);
        let env = Envelopes::build(&e, &labels, 3.0, &opts(), None).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(6);
        let (mut latents, times) = trajectory(&mut rng, true, 1.0, 10);
        latents[5 * 4 + 2] += 2.0;
        let mut f = Follow::new(2, (0..10).collect());
        for (s, &t) in times.iter().enumerate() {
            assert_eq!(f.push(&env, s as u64, t, &latents[s * 4..(s + 1) * 4]), None, "state {s}");
            assert_eq!(f.last().unwrap().2.outside, s == 5, "state {s}");
        }
    }

    #[test]
    fn runs_are_compared_at_the_same_time_not_the_same_step() {
        // The branch wrote a state every 1 ms; this run every 0.5 ms, so
        // its state 6 is at 3 ms: measured against the branch at 3 ms it
        // is inside; against the branch's step 6 (6 ms) it would be far.
        let (e, labels) = campaign(12);
        let env = Envelopes::build(&e, &labels, 3.0, &opts(), None).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        let (latents, times) = trajectory(&mut rng, false, 0.5, 19);
        let mut f = Follow::new(2, (0..19).collect());
        for (s, &t) in times.iter().enumerate() {
            f.push(&env, s as u64, t, &latents[s * 4..(s + 1) * 4]);
            assert!(!f.last().unwrap().2.outside, "state {s} at {t}: {:?}", f.last());
        }
        // Between the grid's times the centre is the members' mix: at 2.5
        // ms, halfway from 2 to 3.
        let (spread, _) = env.branches()[0].at(2.5).unwrap();
        let mid = Spread::lerp(&env.branches()[0].at(2.0).unwrap().0, &env.branches()[0].at(3.0).unwrap().0, 0.5);
        assert_eq!(spread, mid);
    }

    #[test]
    fn members_are_interpolated_to_the_grid_and_left_out_past_their_end() {
        let mut e = Embeddings::new(1, 1);
        e.push(RunEmbedding::new("long", vec![0, 1, 2], vec![0.0, 1.0, 2.0]).with_times(vec![0.0, 1.0, 2.0])).unwrap();
        e.push(RunEmbedding::new("short", vec![0, 1], vec![0.0, 3.0]).with_times(vec![0.0, 1.5])).unwrap();
        assert_eq!(interpolate(&e, 1, 1.0), Some(vec![2.0]));
        assert_eq!(interpolate(&e, 1, 1.5), Some(vec![3.0]));
        assert_eq!(interpolate(&e, 1, 2.0), None);
        assert_eq!(interpolate(&e, 1, -1.0), None);
        let env = Envelopes::build(&e, &[0, 0], 0.0, &opts(), None).unwrap();
        let b = &env.branches()[0];
        assert_eq!(b.times().collect::<Vec<_>>(), [0.0, 1.0, 2.0]);
        assert_eq!(b.slices.iter().map(|s| s.members).collect::<Vec<_>>(), [2, 2, 1]);
        // One member at 2 ms: no spread to judge by.
        assert_eq!(b.thresholds().last(), Some(f64::INFINITY));
    }

    #[test]
    fn an_update_reuses_the_branches_whose_members_did_not_change() {
        let (e, labels) = campaign(12);
        let before =
            Envelopes::build(&e.subset(&(0..11).collect::<Vec<_>>()), &labels[..11], 3.0, &opts(), None).unwrap();
        // Run 11 joins branch 1; branch 0 is reused as it was.
        let after = Envelopes::build(&e, &labels, 3.0, &opts(), Some(&before)).unwrap();
        assert_eq!(after.branches()[0], before.branches()[0]);
        assert_ne!(after.branches()[1], before.branches()[1]);
        assert_eq!(after, Envelopes::build(&e, &labels, 3.0, &opts(), None).unwrap());
        assert!(Envelopes::build(&e, &labels[..3], 3.0, &opts(), None).is_err());
    }

    #[test]
    fn a_branch_past_the_simulated_members_keeps_its_thresholds_and_moves_its_spread() {
        // Branches of six runs, simulated from their first four: run 11
        // joining branch 1 changes its spread, not its thresholds.
        let (e, labels) = campaign(12);
        let small = NullOptions { max_members: 4, ..opts() };
        let first = e.subset(&(0..11).collect::<Vec<_>>());
        let before = Envelopes::build(&first, &labels[..11], 3.0, &small, None).unwrap();
        let after = Envelopes::build(&e, &labels, 3.0, &small, Some(&before)).unwrap();
        let (b, a) = (&before.branches()[1], &after.branches()[1]);
        assert_eq!(a.thresholds().collect::<Vec<_>>(), b.thresholds().collect::<Vec<_>>());
        assert_ne!(
            a.slices.iter().map(|s| &s.spread).collect::<Vec<_>>(),
            b.slices.iter().map(|s| &s.spread).collect::<Vec<_>>()
        );
        assert_eq!(after, Envelopes::build(&e, &labels, 3.0, &small, None).unwrap());
    }
}
