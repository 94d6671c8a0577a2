//! Does a run open a new deformation branch? The run is compared with the
//! branches of all *other* runs: its late-window summary is measured
//! against each branch's summaries ([`Spread`]: patch by patch in that
//! branch's spread, RMS over the patches farthest out; about 1 for a run
//! like the others).
//! Farther from every branch than that branch's threshold — the distance a
//! run of the branch reaches by chance, simulated from the branch's own
//! scatter ([`null_distance`]), and never less than a floor — it falls in
//! no existing branch, and the report says from which step it departs and
//! on which patches it differs most: what the daemon's alert shows an
//! engineer.

use super::branches::{find_branches, run_summaries, BranchOptions, Branches};
use super::spread::{farthest, null_distance, NullOptions, Spread};
use super::{AnalysisError, Embeddings};
use serde::Serialize;

/// A run that falls in no existing branch.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Novelty {
    /// The run (index into the embeddings).
    pub run: usize,
    /// Distance of its late-window summary to the nearest branch
    /// ([`Spread::distance`]: about 1 for a run like the others).
    pub distance: f64,
    /// The nearest branch (numbered among the other runs' branches),
    /// relative to its threshold.
    pub nearest: usize,
    /// That branch's threshold: the larger of the floor and what a run of
    /// the branch reaches by chance.
    pub threshold: f64,
    /// Step indices (first, last) of the window where it is away from that
    /// branch's trajectory by more than the threshold, to the end.
    pub window: [usize; 2],
    /// Patches where it differs most from the nearest branch: (patch,
    /// distance in that patch's spread over the branch), largest first.
    pub patches: Vec<(usize, f64)>,
}

/// Compares run `r` with the branches of the other runs. None if it lies
/// within the threshold of one of them (simulated as `null` says, at least
/// `threshold`), or if there are fewer than two other runs to form
/// branches from.
pub fn novelty(
    emb: &Embeddings,
    r: usize,
    threshold: f64,
    top_patches: usize,
    opts: &BranchOptions,
    null: &NullOptions,
) -> Result<Option<Novelty>, AnalysisError> {
    let others = others(emb, r)?;
    if others.len() < 2 {
        return Ok(None);
    }
    let branches = find_branches(&emb.subset(&others), opts)?;
    novelty_against(emb, r, &branches, threshold, top_patches, opts, null)
}

/// [`novelty`] with the branches of the other runs known already
/// (`branches`, as [`find_branches`] finds them on every run but `r`, in
/// order): what a daemon that analysed those runs before `r` finished has
/// at hand, so judging `r` costs no second branch search.
pub fn novelty_against(
    emb: &Embeddings,
    r: usize,
    branches: &Branches,
    threshold: f64,
    top_patches: usize,
    opts: &BranchOptions,
    null: &NullOptions,
) -> Result<Option<Novelty>, AnalysisError> {
    let others = others(emb, r)?;
    if branches.labels.len() != others.len() {
        return Err(AnalysisError::Shape {
            what: "branch labels of the other runs".into(),
            expected: others.len(),
            got: branches.labels.len(),
        });
    }
    if others.len() < 2 {
        return Ok(None);
    }
    let _stage = tracing::trace_span!("judge.departure").entered();
    // Summaries of every run, `r`'s among them, read in place: a subset of
    // the other runs would copy their latents (all of them, at 1,000 runs).
    let summaries = run_summaries(emb, opts.window);
    let (patches, lat) = (emb.patches(), emb.latent());
    let to_f32 = |row: ndarray::ArrayView1<f64>| row.iter().map(|&v| v as f32).collect::<Vec<f32>>();
    let mine: Vec<f32> = to_f32(summaries.row(r));
    let (mut nearest, mut distance, mut limit, mut per_patch) = (0, f64::INFINITY, f64::INFINITY, Vec::new());
    let (mut ratio, mut outside) = (f64::INFINITY, true);
    let mut members_of = Vec::new();
    for b in 0..branches.count {
        // Members as runs of `emb`.
        let members: Vec<usize> = (0..others.len()).filter(|&i| branches.labels[i] == b).map(|i| others[i]).collect();
        let rows: Vec<Vec<f32>> = members.iter().map(|&m| to_f32(summaries.row(m))).collect();
        let views: Vec<&[f32]> = rows.iter().map(Vec::as_slice).collect();
        members_of.push(members);
        let Some(spread) = Spread::of(&views, patches, lat) else { continue };
        let (d, z) = spread.distance(&mine);
        let t = null_distance(&views, patches, lat, null).max(threshold);
        tracing::debug!(run = %emb.runs()[r].name, branch = b, members = views.len(), distance = d, threshold = t, "a finished run against a branch");
        outside &= d > t;
        if d / t < ratio {
            (nearest, distance, limit, per_patch, ratio) = (b, d, t, z, d / t);
        }
    }
    if !outside || !distance.is_finite() {
        return Ok(None);
    }
    let members = members_of.swap_remove(nearest);

    // Departure: per step index, the same measure against the members'
    // steps of that index (steps aligned by index).
    let steps = emb.runs()[r].steps.len();
    let away: Vec<f64> = (0..steps)
        .map(|s| {
            let at: Vec<&[f32]> =
                members.iter().filter(|&&m| s < emb.runs()[m].steps.len()).map(|&m| emb.shape(m, s)).collect();
            if at.len() < 2 {
                return f64::INFINITY;
            }
            Spread::of(&at, patches, lat).map_or(f64::INFINITY, |g| g.distance(emb.shape(r, s)).0)
        })
        .collect();
    let last = steps.saturating_sub(1);
    let mut first = last;
    while first > 0 && away[first - 1] > threshold {
        first -= 1;
    }
    let patches = farthest(&per_patch, top_patches);
    Ok(Some(Novelty { run: r, distance, nearest, threshold: limit, window: [first, last], patches }))
}

/// The runs of `emb` other than `r`, in order; an error if there is no
/// run `r`.
fn others(emb: &Embeddings, r: usize) -> Result<Vec<usize>, AnalysisError> {
    let n = emb.runs().len();
    if r >= n {
        return Err(AnalysisError::Shape { what: "run to compare".into(), expected: n, got: r });
    }
    Ok((0..n).filter(|&i| i != r).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::RunEmbedding;
    use rand::{Rng, SeedableRng};

    /// 10 runs x 8 steps, 3 patches of 2 latents, all alike up to noise;
    /// run `odd` (if any) moves patch 1 away from step 5 on.
    fn campaign(odd: Option<usize>) -> Embeddings {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut e = Embeddings::new(3, 2);
        for r in 0..10 {
            let mut latents = Vec::new();
            for s in 0..8 {
                for p in 0..3 {
                    for _ in 0..2 {
                        let base = s as f32 * 0.5 + rng.random_range(-0.05..0.05);
                        let kick = if Some(r) == odd && p == 1 && s >= 5 { 3.0 } else { 0.0 };
                        latents.push(base + kick);
                    }
                }
            }
            e.push(RunEmbedding::new(format!("r{r}"), (0..8).collect(), latents)).unwrap();
        }
        e
    }

    #[test]
    fn a_run_like_the_others_is_not_new() {
        let e = campaign(None);
        for r in [0, 9] {
            assert_eq!(novelty(&e, r, 3.0, 2, &BranchOptions::default(), &NullOptions::default()).unwrap(), None);
        }
    }

    #[test]
    fn a_run_that_departs_is_reported_with_where_and_when() {
        let e = campaign(Some(7));
        let n =
            novelty(&e, 7, 3.0, 2, &BranchOptions::default(), &NullOptions::default()).unwrap().expect("run 7 is new");
        assert!(n.distance > 10.0, "{n:?}");
        assert_eq!(n.window, [5, 7]);
        assert_eq!(n.patches[0].0, 1);
        assert!(n.patches[0].1 > 10.0 * n.patches[1].1, "{n:?}");
        // The others are still within their branch, even with run 7 among them.
        assert_eq!(novelty(&e, 2, 3.0, 2, &BranchOptions::default(), &NullOptions::default()).unwrap(), None);
    }

    /// `n` runs of 20 patches of 2 latents at `t` times one direction
    /// (every patch moves together: a thickness the design varies), plus
    /// a little noise; one step each.
    fn along(ts: &[f64]) -> Embeddings {
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let mut e = Embeddings::new(20, 2);
        for (r, &t) in ts.iter().enumerate() {
            let latents =
                (0..40).map(|j| (t * (1.0 + j as f64 / 40.0) + rng.random_range(-0.01..0.01)) as f32).collect();
            e.push(RunEmbedding::new(format!("r{r}"), vec![0], latents)).unwrap();
        }
        e
    }

    #[test]
    fn three_runs_scattered_along_one_direction_do_not_call_a_fourth_like_them_new() {
        // Three runs at 0, 1, 2 along the direction: a fourth at 5 is 5
        // of their radii out, but three runs cannot tell a branch's reach.
        let e = along(&[0.0, 1.0, 2.0, 5.0]);
        let opts = BranchOptions { window: 1.0, ..BranchOptions::default() };
        let (null, known) = (NullOptions::default(), find_branches(&e.subset(&[0, 1, 2]), &opts).unwrap());
        assert_eq!(known.count, 1);
        assert_eq!(novelty_against(&e, 3, &known, 3.0, 2, &opts, &null).unwrap(), None);
        // Thirty runs spread over 0..2 do: a run at 8 is out of their branch.
        let mut ts: Vec<f64> = (0..30).map(|i| i as f64 / 14.5).collect();
        ts.push(8.0);
        let e = along(&ts);
        let known = find_branches(&e.subset(&(0..30).collect::<Vec<_>>()), &opts).unwrap();
        let n = novelty_against(&e, 30, &known, 3.0, 2, &opts, &null).unwrap().expect("far out of thirty runs");
        assert!(n.distance > n.threshold && n.threshold >= 3.0, "{n:?}");
    }

    #[test]
    fn judging_against_known_branches_is_judging_against_the_search() {
        let (e, opts, null) = (campaign(Some(7)), BranchOptions::default(), NullOptions::default());
        let others: Vec<usize> = (0..10).filter(|&i| i != 7).collect();
        let known = find_branches(&e.subset(&others), &opts).unwrap();
        assert_eq!(
            novelty_against(&e, 7, &known, 3.0, 2, &opts, &null).unwrap(),
            novelty(&e, 7, 3.0, 2, &opts, &null).unwrap()
        );
        // Branches of other runs than the rest are refused, not misread.
        let all = find_branches(&e, &opts).unwrap();
        assert!(novelty_against(&e, 7, &all, 3.0, 2, &opts, &null).is_err());
    }
}
