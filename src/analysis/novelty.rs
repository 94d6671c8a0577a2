//! Does a run open a new deformation branch? The run is compared with the
//! branches of all *other* runs: its late-window summary is projected into
//! their branch space and measured in branch radii from the nearest branch
//! centre. Beyond `threshold` radii it falls in no existing branch, and the
//! report says from which step it departs and on which patches it differs
//! most — what the daemon's alert shows an engineer.

use super::branches::{find_branches, run_summaries, BranchOptions};
use super::{AnalysisError, Embeddings};
use serde::Serialize;

/// A run that falls in no existing branch.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Novelty {
    /// The run (index into the embeddings).
    pub run: usize,
    /// Distance of its late-window summary to the nearest branch centre,
    /// in that branch's radii.
    pub distance: f64,
    /// The nearest branch (numbered among the other runs' branches).
    pub nearest: usize,
    /// Step indices (first, last) of the window where it is away from that
    /// branch's trajectory by more than the threshold, to the end.
    pub window: [usize; 2],
    /// Patches where it differs most from the nearest branch: (patch,
    /// distance in that patch's spread over the branch), largest first.
    pub patches: Vec<(usize, f64)>,
}

/// Compares run `r` with the branches of the other runs. None if it lies
/// within `threshold` radii of one of them, or if there are fewer than two
/// other runs to form branches from.
pub fn novelty(
    emb: &Embeddings,
    r: usize,
    threshold: f64,
    top_patches: usize,
    opts: &BranchOptions,
) -> Result<Option<Novelty>, AnalysisError> {
    let n = emb.runs().len();
    if r >= n {
        return Err(AnalysisError::Shape { what: "run to compare".into(), expected: n, got: r });
    }
    let others: Vec<usize> = (0..n).filter(|&i| i != r).collect();
    if others.len() < 2 {
        return Ok(None);
    }
    let rest = emb.subset(&others);
    let branches = find_branches(&rest, opts)?;
    let Some(projection) = &branches.projection else { return Ok(None) };
    let me = emb.subset(&[r]);
    let summary = projection.project(run_summaries(&me, opts.window).view())?;
    let (mut nearest, mut distance) = (0, f64::INFINITY);
    for b in 0..branches.count {
        let d = summary.row(0).iter().zip(branches.centres.row(b)).map(|(p, q)| (p - q).powi(2)).sum::<f64>().sqrt()
            / branches.radius[b];
        if d < distance {
            (nearest, distance) = (b, d);
        }
    }
    if distance <= threshold {
        return Ok(None);
    }
    let members: Vec<usize> = (0..rest.runs().len()).filter(|&i| branches.labels[i] == nearest).collect();

    // Departure: per step index, the run's distance from the members' mean
    // at that index, in the members' spread there (steps aligned by index).
    let w = emb.width();
    let steps = emb.runs()[r].steps.len();
    let mut away = Vec::with_capacity(steps);
    for s in 0..steps {
        let at: Vec<&[f32]> =
            members.iter().filter(|&&m| s < rest.runs()[m].steps.len()).map(|&m| rest.shape(m, s)).collect();
        if at.is_empty() {
            away.push(f64::INFINITY);
            continue;
        }
        let k = at.len() as f64;
        let mean: Vec<f64> = (0..w).map(|j| at.iter().map(|x| x[j] as f64).sum::<f64>() / k).collect();
        let d2 = |x: &[f32]| x.iter().zip(&mean).map(|(a, b)| (*a as f64 - b).powi(2)).sum::<f64>();
        let spread = (at.iter().map(|x| d2(x)).sum::<f64>() / k).sqrt();
        let mine = d2(emb.shape(r, s)).sqrt();
        // A floor keeps identical early steps (spread 0) from dividing by 0.
        away.push(mine / spread.max(1e-9 * (1.0 + mine)));
    }
    let last = steps.saturating_sub(1);
    let mut first = last;
    while first > 0 && away[first - 1] > threshold {
        first -= 1;
    }

    // Patches: the run's late-window mean latent against the members'.
    let lat = emb.latent();
    let mut scored: Vec<(usize, f64)> = (0..emb.patches())
        .map(|p| {
            let mean_of = |e: &Embeddings, run: usize| -> Vec<f64> {
                let win = e.late_window(run, opts.window);
                let k = win.len() as f64;
                let mut m = vec![0.0; lat];
                for s in win {
                    m.iter_mut().zip(e.patch(run, s, p)).for_each(|(a, &v)| *a += v as f64 / k);
                }
                m
            };
            let ms: Vec<Vec<f64>> = members.iter().map(|&m| mean_of(&rest, m)).collect();
            let k = ms.len() as f64;
            let centre: Vec<f64> = (0..lat).map(|j| ms.iter().map(|v| v[j]).sum::<f64>() / k).collect();
            let d = |v: &[f64]| v.iter().zip(&centre).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
            let spread = (ms.iter().map(|v| d(v).powi(2)).sum::<f64>() / k).sqrt();
            let mine = d(&mean_of(&me, 0));
            (p, mine / spread.max(1e-9 * (1.0 + mine)))
        })
        .collect();
    scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    scored.truncate(top_patches);
    Ok(Some(Novelty { run: r, distance, nearest, window: [first, last], patches: scored }))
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
            e.push(RunEmbedding { name: format!("r{r}"), steps: (0..8).collect(), latents }).unwrap();
        }
        e
    }

    #[test]
    fn a_run_like_the_others_is_not_new() {
        let e = campaign(None);
        for r in [0, 9] {
            assert_eq!(novelty(&e, r, 3.0, 2, &BranchOptions::default()).unwrap(), None);
        }
    }

    #[test]
    fn a_run_that_departs_is_reported_with_where_and_when() {
        let e = campaign(Some(7));
        let n = novelty(&e, 7, 3.0, 2, &BranchOptions::default()).unwrap().expect("run 7 is new");
        assert!(n.distance > 10.0, "{n:?}");
        assert_eq!(n.window, [5, 7]);
        assert_eq!(n.patches[0].0, 1);
        assert!(n.patches[0].1 > 10.0 * n.patches[1].1, "{n:?}");
        // The others are still within their branch, even with run 7 among them.
        assert_eq!(novelty(&e, 2, 3.0, 2, &BranchOptions::default()).unwrap(), None);
    }
}
