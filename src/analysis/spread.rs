//! How far a shape is from a group of runs, and how far is too far: the
//! measure behind both judgements of a run (when it finishes,
//! [`super::novelty()`]; while it runs, [`super::envelope`]).
//!
//! **The distance.** Per patch, the shape's distance from the group's mean
//! of that patch in the group's RMS spread of it; the RMS of those over the
//! tenth of the patches where they are largest is the distance (about 1
//! for a run like the others). Standardising by patch matters, and so does
//! taking the farthest patches: a new branch is a few patches far outside
//! their usual spread, which a distance over the whole embedding, or an
//! RMS over every patch, dilutes among the many patches that vary from run
//! to run anyway. Spreads are floored at a tenth of the median patch
//! spread, so patches that never move (spread ~0) cannot turn rounding
//! into an alarm.
//!
//! **The threshold.** A small group is a poor judge of its own spread:
//! three runs whose scatter lies along one direction (a thickness the
//! design of experiments varies) say little about how far a fourth run
//! like them lies, and a fixed number of radii cries wolf. So the distance
//! a run of the group reaches by chance is simulated, the way the branch
//! test calibrates its splits ([`super::branches`]): groups of the same
//! size drawn from a Gaussian with the group's mean and sample covariance
//! (its leading principal axes), one more run drawn from the same
//! Gaussian, and that run's distance from the simulated group measured as
//! above. The largest of [`NullOptions::samples`] simulations is the
//! threshold: a run of the group exceeds it with probability
//! 1 / (samples + 1) under that model.

use ndarray::Array2;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// A group's per-patch centre and RMS spread: what a shape is measured
/// against.
#[derive(Debug, Clone, PartialEq)]
pub struct Spread {
    lat: usize,
    centre: Vec<f64>,
    spread: Vec<f64>,
}

impl Spread {
    /// The centre and spread of `members` (shape embeddings of `patches x
    /// lat` values); none for an empty group.
    pub fn of(members: &[&[f32]], patches: usize, lat: usize) -> Option<Self> {
        let k = members.len();
        if k == 0 {
            return None;
        }
        let mut centre = vec![0.0; patches * lat];
        for m in members {
            centre.iter_mut().zip(m.iter()).for_each(|(c, &v)| *c += v as f64);
        }
        centre.iter_mut().for_each(|c| *c /= k as f64);
        let mut spread = vec![0.0; patches];
        for m in members {
            for (p, s) in spread.iter_mut().enumerate() {
                let r = p * lat..(p + 1) * lat;
                *s += m[r.clone()].iter().zip(&centre[r]).map(|(&v, c)| (v as f64 - c).powi(2)).sum::<f64>();
            }
        }
        spread.iter_mut().for_each(|s| *s = (*s / k as f64).sqrt());
        Some(Self { lat, centre, spread })
    }

    /// `a` and `b` mixed: `(1 - w) a + w b` of centres and spreads (the
    /// group between two times it was measured at).
    pub fn lerp(a: &Spread, b: &Spread, w: f64) -> Spread {
        let mix = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| (1.0 - w) * p + w * q).collect();
        Spread { lat: a.lat, centre: mix(&a.centre, &b.centre), spread: mix(&a.spread, &b.spread) }
    }

    /// Per-patch RMS spreads.
    pub fn spreads(&self) -> &[f64] {
        &self.spread
    }

    /// The distance of shape `x` from the group, and each patch's
    /// standardised distance (see the module doc).
    pub fn distance(&self, x: &[f32]) -> (f64, Vec<f64>) {
        let lat = self.lat;
        let dist: Vec<f64> = (0..self.spread.len())
            .map(|p| {
                let r = p * lat..(p + 1) * lat;
                x[r.clone()].iter().zip(&self.centre[r]).map(|(&v, c)| (v as f64 - c).powi(2)).sum::<f64>().sqrt()
            })
            .collect();
        standardise(&dist, &self.spread)
    }
}

/// Per-patch distances `dist` in units of the per-patch `spread` (floored
/// at a tenth of the median spread), and their RMS over the tenth of the
/// patches (at least one) where they are largest.
pub fn standardise(dist: &[f64], spread: &[f64]) -> (f64, Vec<f64>) {
    let mut sorted = spread.to_vec();
    sorted.sort_by(f64::total_cmp);
    let floor = (0.1 * sorted.get(sorted.len() / 2).copied().unwrap_or(0.0)).max(1e-12);
    let z: Vec<f64> = dist.iter().zip(spread).map(|(d, s)| d / s.max(floor)).collect();
    let mut top: Vec<f64> = z.iter().map(|v| v * v).collect();
    top.sort_by(|a, b| b.total_cmp(a));
    let n = ((z.len() as f64 * TOP_SHARE).ceil() as usize).clamp(1, z.len().max(1));
    let rms = (top.iter().take(n).sum::<f64>() / n as f64).sqrt();
    (rms, z)
}

/// The `top` patches of the per-patch distances `z` ([`Spread::distance`])
/// farthest out: (patch, distance), largest first (ties by patch).
pub fn farthest(z: &[f64], top: usize) -> Vec<(usize, f64)> {
    let mut scored: Vec<(usize, f64)> = z.iter().copied().enumerate().collect();
    scored.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    scored.truncate(top);
    scored
}

/// The share of the patches, those farthest out, whose RMS is the
/// distance: a new branch is a dent in a few patches, which the RMS over
/// all of them dilutes among the many that look like the branch.
const TOP_SHARE: f64 = 0.1;

/// How the threshold of a group is simulated.
#[derive(Debug, Clone, PartialEq)]
pub struct NullOptions {
    /// Simulated groups; the threshold is the largest distance among them,
    /// a false-alarm rate of 1 / (samples + 1) per judgement.
    pub samples: usize,
    /// Most members a simulated group has: a larger group is simulated
    /// from its first this many (the runs that finished first, so that the
    /// threshold of a growing branch stays put and need not be simulated
    /// again), which judges its spread worse than the whole group would,
    /// so the threshold errs high.
    pub max_members: usize,
    /// Most principal axes of the group's covariance simulated (those
    /// carrying the most variance). Fewer axes make the scatter more
    /// lopsided and the threshold higher.
    pub max_rank: usize,
    /// Seed of the simulations (the same group gets the same threshold).
    pub seed: u64,
}

impl Default for NullOptions {
    fn default() -> Self {
        Self { samples: 999, max_members: 32, max_rank: 12, seed: 0x005e_ed0f_a1a7 }
    }
}

/// The largest [`Spread::distance`] one more run of the group reaches in
/// `opts.samples` simulations (see the module doc): the threshold beyond
/// which a shape is not one of `members`. Infinite for fewer than two
/// members (no spread to judge by); zero when the members are all equal.
///
/// The simulation works in the coordinates of the principal axes: with `A`
/// the scaled axes (`width x rank`) and `A_p` the rows of patch `p`, a
/// simulated run `A g` has patch distances `(g - ḡ)ᵀ A_pᵀA_p (g - ḡ)` and
/// spreads `tr(A_pᵀA_p S)`, with `S` the simulated members' covariance in
/// those coordinates: `patches x rank²` operations a simulation instead of
/// `members x width x rank`.
pub fn null_distance(members: &[&[f32]], patches: usize, lat: usize, opts: &NullOptions) -> f64 {
    use rayon::prelude::*;
    let all = members.len();
    if all < 2 {
        return f64::INFINITY;
    }
    let k = all.min(opts.max_members.max(2));
    let picked = &members[..k];
    let width = patches * lat;
    let mut c = Array2::<f64>::zeros((k, width));
    for (mut row, m) in c.rows_mut().into_iter().zip(picked) {
        row.iter_mut().zip(m.iter()).for_each(|(d, &v)| *d = v as f64);
    }
    let mean = c.mean_axis(ndarray::Axis(0)).expect("two members or more");
    c -= &mean;
    let Some(axes) = scaled_axes(&c, opts.max_rank) else { return 0.0 };
    let rank = axes.ncols();
    // A_pᵀA_p of every patch, rank x rank each.
    let mut gram = vec![0.0; patches * rank * rank];
    for p in 0..patches {
        let g = &mut gram[p * rank * rank..(p + 1) * rank * rank];
        for row in p * lat..(p + 1) * lat {
            let a = axes.row(row);
            for i in 0..rank {
                for j in 0..rank {
                    g[i * rank + j] += a[i] * a[j];
                }
            }
        }
    }
    (0..opts.samples)
        .into_par_iter()
        .map(|s| {
            let mut rng = rand::rngs::StdRng::seed_from_u64(opts.seed ^ (s as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
            let g: Vec<f64> = (0..(k + 1) * rank).map(|_| StandardNormal.sample(&mut rng)).collect();
            let mut centre = vec![0.0; rank];
            for m in g[..k * rank].chunks_exact(rank) {
                centre.iter_mut().zip(m).for_each(|(c, v)| *c += v / k as f64);
            }
            let mut cov = vec![0.0; rank * rank];
            for m in g[..k * rank].chunks_exact(rank) {
                for i in 0..rank {
                    for j in 0..rank {
                        cov[i * rank + j] += (m[i] - centre[i]) * (m[j] - centre[j]) / k as f64;
                    }
                }
            }
            let delta: Vec<f64> = g[k * rank..].iter().zip(&centre).map(|(v, c)| v - c).collect();
            let (mut dist, mut spread) = (vec![0.0; patches], vec![0.0; patches]);
            for p in 0..patches {
                let m = &gram[p * rank * rank..(p + 1) * rank * rank];
                // Both forms are symmetric: the diagonal once, the rest twice.
                let (mut d2, mut s2) = (0.0, 0.0);
                for i in 0..rank {
                    let row = &m[i * rank..(i + 1) * rank];
                    let (mut dr, mut sr) = (0.0, 0.0);
                    for j in i + 1..rank {
                        dr += row[j] * delta[j];
                        sr += row[j] * cov[i * rank + j];
                    }
                    d2 += delta[i] * (row[i] * delta[i] + 2.0 * dr);
                    s2 += row[i] * cov[i * rank + i] + 2.0 * sr;
                }
                (dist[p], spread[p]) = (d2.max(0.0).sqrt(), s2.max(0.0).sqrt());
            }
            standardise(&dist, &spread).0
        })
        .reduce(|| 0.0, f64::max)
}

/// The leading principal axes of the centred rows `c` (`k x width`),
/// scaled by their standard deviations (`width x rank`, at most `max_rank`
/// and `k - 1`): from the eigenvectors of the small `k x k` Gram matrix.
/// None when the rows are all zero.
fn scaled_axes(c: &Array2<f64>, max_rank: usize) -> Option<Array2<f64>> {
    use linfa_linalg::eigh::EighInto;
    let k = c.nrows();
    let (values, vectors) = c.dot(&c.t()).eigh_into().ok()?;
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
    let top = values[order[0]];
    if top.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let kept: Vec<usize> =
        order.into_iter().take(max_rank.min(k - 1).max(1)).filter(|&i| values[i] > 1e-12 * top).collect();
    // Column j: Cᵀ u_j / sqrt(k - 1), the axis times its standard deviation.
    let mut axes = Array2::zeros((c.ncols(), kept.len()));
    for (j, &i) in kept.iter().enumerate() {
        let u = vectors.column(i);
        let col = c.t().dot(&u) / ((k - 1) as f64).sqrt();
        axes.column_mut(j).assign(&col);
    }
    Some(axes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn view(g: &[Vec<f32>]) -> Vec<&[f32]> {
        g.iter().map(Vec::as_slice).collect()
    }

    #[test]
    fn a_patch_distance_is_in_units_of_the_groups_spread_of_that_patch() {
        // Two patches of one latent: patch 0 spreads ±1 around 0, patch 1
        // ±2 around 10. A shape 3 out in patch 0 and on the centre of
        // patch 1 is 3 spreads out there, 0 in the other; a tenth of two
        // patches is the one farthest out: 3.
        let members: [&[f32]; 2] = [&[-1.0, 8.0], &[1.0, 12.0]];
        let s = Spread::of(&members, 2, 1).unwrap();
        assert_eq!(s.spreads(), [1.0, 2.0]);
        let (d, z) = s.distance(&[3.0, 10.0]);
        assert_eq!((d, z), (3.0, vec![3.0, 0.0]));
        assert!(Spread::of(&[], 2, 1).is_none());
    }

    #[test]
    fn the_distance_is_the_rms_over_the_tenth_of_the_patches_farthest_out() {
        // Twenty patches: z = 4 and 2 in two of them, 1 in the rest. The
        // two farthest: sqrt((16 + 4) / 2).
        let mut dist = vec![1.0; 20];
        (dist[7], dist[3]) = (4.0, 2.0);
        let (d, _) = standardise(&dist, &[1.0; 20]);
        assert!((d - 10f64.sqrt()).abs() < 1e-12, "{d}");
        // Eleven patches: a tenth is 1.1, so the two farthest again.
        let (d, _) = standardise(&dist[..11], &[1.0; 11]);
        assert!((d - 10f64.sqrt()).abs() < 1e-12, "{d}");
    }

    #[test]
    fn a_patch_that_never_moves_is_measured_against_a_tenth_of_the_median_spread() {
        // Spreads 0, 1, 1: the floor is 0.1, so 0.5 off in the still
        // patch is 5 spreads, not infinity.
        let (_, z) = standardise(&[0.5, 1.0, 1.0], &[0.0, 1.0, 1.0]);
        assert_eq!(z, [5.0, 1.0, 1.0]);
    }

    #[test]
    fn halfway_between_two_groups_is_their_mean() {
        let a = Spread::of(&[&[0.0, 0.0], &[2.0, 0.0]], 1, 2).unwrap();
        let b = Spread::of(&[&[10.0, 0.0], &[14.0, 0.0]], 1, 2).unwrap();
        let m = Spread::lerp(&a, &b, 0.5);
        assert_eq!(m.spreads(), [1.5]);
        assert_eq!(m.distance(&[6.5, 0.0]).0, 0.0);
    }

    fn gaussian_group(rng: &mut impl Rng, k: usize, patches: usize, lat: usize, scales: &[f64]) -> Vec<Vec<f32>> {
        (0..k)
            .map(|_| {
                (0..patches * lat)
                    .map(|j| {
                        let z: f64 = StandardNormal.sample(rng);
                        (z * scales[j % scales.len()]) as f32
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn a_small_group_scattered_along_one_direction_needs_a_far_larger_threshold_than_a_large_one() {
        // Every patch moves with one shared parameter (plus a little noise):
        // three runs say little about a fourth, thirty say a lot.
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let along = |rng: &mut rand::rngs::StdRng, k: usize| -> Vec<Vec<f32>> {
            (0..k)
                .map(|_| {
                    let t: f64 = StandardNormal.sample(rng);
                    (0..40).map(|_| (t + 0.01 * rng.random_range(-1.0..1.0)) as f32).collect()
                })
                .collect()
        };
        let opts = NullOptions { samples: 199, ..NullOptions::default() };
        let small = along(&mut rng, 3);
        let large = along(&mut rng, 30);
        let t3 = null_distance(&view(&small), 20, 2, &opts);
        let t30 = null_distance(&view(&large), 20, 2, &opts);
        eprintln!("thresholds: 3 runs {t3:.2}, 30 runs {t30:.2}");
        assert!(t3 > 3.0 * t30, "3 runs: {t3}, 30 runs: {t30}");
        assert!(t30 > 1.0, "{t30}");
        assert_eq!(null_distance(&view(&small[..1]), 20, 2, &opts), f64::INFINITY);
        let same = [[1.0f32; 40]; 3];
        assert_eq!(null_distance(&[&same[0], &same[1], &same[2]], 20, 2, &opts), 0.0);
    }

    #[test]
    fn runs_of_the_group_exceed_the_threshold_about_once_in_samples_plus_one() {
        // Draw groups of 8 and one more run from the same Gaussian many
        // times: with 99 simulations the extra run should pass the
        // threshold in about 1 % of the trials. The threshold comes from
        // the group's own sample covariance, so this checks the whole
        // procedure, not the simulation against itself.
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        let opts = NullOptions { samples: 99, ..NullOptions::default() };
        let scales = [3.0, 1.0, 0.5, 0.2];
        let trials = 300;
        let mut exceed = 0;
        for t in 0..trials {
            let group = gaussian_group(&mut rng, 9, 10, 4, &scales);
            let members: Vec<&[f32]> = group[..8].iter().map(Vec::as_slice).collect();
            let threshold = null_distance(&members, 10, 4, &NullOptions { seed: t, ..opts.clone() });
            let (d, _) = Spread::of(&members, 10, 4).unwrap().distance(&group[8]);
            exceed += usize::from(d > threshold);
        }
        eprintln!("{exceed} of {trials} runs of the group passed the threshold");
        // 1 % of 300 is 3; at most 12 leaves room for the model's
        // estimated covariance (P(Binomial(300, 0.01) > 12) < 1e-4).
        assert!(exceed <= 12, "{exceed} of {trials} runs of the group passed the threshold");
    }

    #[test]
    fn the_threshold_does_not_depend_on_the_units() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let group = gaussian_group(&mut rng, 6, 5, 3, &[2.0, 1.0, 0.3]);
        let scaled: Vec<Vec<f32>> = group.iter().map(|g| g.iter().map(|v| v * 1000.0).collect()).collect();
        let opts = NullOptions { samples: 99, ..NullOptions::default() };
        let (a, b) = (null_distance(&view(&group), 5, 3, &opts), null_distance(&view(&scaled), 5, 3, &opts));
        assert!((a - b).abs() < 1e-6 * a, "{a} vs {b}");
    }
}
