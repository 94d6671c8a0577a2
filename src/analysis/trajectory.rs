//! The patch-vs-shape score for periodic motion (the paper's figure 2b):
//! how closely each patch's 2D trajectory follows the trajectory of the
//! whole shape.
//!
//! Both trajectories are centred and scaled to unit RMS radius (PCA
//! coordinates have arbitrary scale per patch), resampled densely at equal
//! arc length, and compared by the symmetric chamfer distance (mean
//! nearest-point distance, averaged over both directions). PCA axes also
//! have arbitrary signs, so the smallest distance over the four sign
//! flips of the patch's axes is taken. Low: the patch moves in step with
//! the whole body; high: it has a motion of its own.

use super::{AnalysisError, Embeddings};
use serde::Serialize;

/// How trajectories are compared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrajectoryOptions {
    /// Join the last point to the first (periodic motion such as a gallop).
    pub closed: bool,
    /// Points each trajectory is resampled to, at equal arc length, before
    /// the chamfer distance.
    pub samples: usize,
}

impl Default for TrajectoryOptions {
    fn default() -> Self {
        Self { closed: true, samples: 512 }
    }
}

/// Centres `points` and scales them to unit RMS radius (a single point, or
/// all equal, stays at the origin).
pub fn normalise(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let n = points.len().max(1) as f64;
    let c = points.iter().fold([0.0; 2], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n]);
    let r = (points.iter().map(|p| (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sum::<f64>() / n).sqrt();
    let s = if r > 0.0 { 1.0 / r } else { 0.0 };
    points.iter().map(|p| [(p[0] - c[0]) * s, (p[1] - c[1]) * s]).collect()
}

/// `samples` points at equal arc length along the polyline (closed: with
/// the segment from the last point back to the first).
pub fn resample(points: &[[f64; 2]], closed: bool, samples: usize) -> Vec<[f64; 2]> {
    if points.len() < 2 || samples == 0 {
        return points.to_vec();
    }
    let mut segs: Vec<([f64; 2], [f64; 2])> = points.windows(2).map(|w| (w[0], w[1])).collect();
    if closed {
        segs.push((points[points.len() - 1], points[0]));
    }
    let len = |(a, b): &([f64; 2], [f64; 2])| ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let total: f64 = segs.iter().map(len).sum();
    if total == 0.0 {
        return vec![points[0]; samples];
    }
    // A closed loop's last sample must not repeat the first.
    let step = total / if closed { samples as f64 } else { (samples - 1).max(1) as f64 };
    let mut out = Vec::with_capacity(samples);
    let (mut seg, mut start) = (0, 0.0);
    for i in 0..samples {
        let t = i as f64 * step;
        while seg + 1 < segs.len() && start + len(&segs[seg]) < t {
            start += len(&segs[seg]);
            seg += 1;
        }
        let (a, b) = segs[seg];
        let l = len(&segs[seg]);
        let u = if l > 0.0 { ((t - start) / l).clamp(0.0, 1.0) } else { 0.0 };
        out.push([a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])]);
    }
    out
}

/// Symmetric chamfer distance: the mean distance from each point to the
/// nearest point of the other set, averaged over both directions.
pub fn chamfer(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    let one_way = |a: &[[f64; 2]], b: &[[f64; 2]]| {
        a.iter()
            .map(|p| {
                b.iter().map(|q| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).fold(f64::INFINITY, f64::min).sqrt()
            })
            .sum::<f64>()
            / a.len().max(1) as f64
    };
    (one_way(a, b) + one_way(b, a)) / 2.0
}

/// The distance between two trajectories as described in the module doc.
pub fn trajectory_distance(patch: &[[f64; 2]], shape: &[[f64; 2]], opts: &TrajectoryOptions) -> f64 {
    let s = resample(&normalise(shape), opts.closed, opts.samples);
    let p = resample(&normalise(patch), opts.closed, opts.samples);
    [[1.0, 1.0], [-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]]
        .iter()
        .map(|f| {
            let flipped: Vec<[f64; 2]> = p.iter().map(|q| [q[0] * f[0], q[1] * f[1]]).collect();
            chamfer(&flipped, &s)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Patch-vs-shape distance of every patch, averaged over the runs: each
/// patch's own 2D PCA trajectory against the shape's.
pub fn patch_vs_shape(emb: &Embeddings, opts: &TrajectoryOptions) -> Result<Vec<f64>, AnalysisError> {
    if emb.num_samples() < 3 {
        return Err(AnalysisError::TooFew { what: "timesteps for trajectories", need: 3, got: emb.num_samples() });
    }
    let shape = emb.shape_pca()?;
    let runs = emb.runs().len() as f64;
    let mut out = Vec::with_capacity(emb.patches());
    for p in 0..emb.patches() {
        let patch = emb.patch_pca(p)?;
        let d: f64 =
            patch.points.iter().zip(&shape.points).map(|(a, b)| trajectory_distance(a, b, opts)).sum::<f64>() / runs;
        out.push(d);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    fn circle(n: usize, phase: f64, r: [f64; 2]) -> Vec<[f64; 2]> {
        (0..n)
            .map(|i| {
                let t = TAU * i as f64 / n as f64 + phase;
                [r[0] * t.cos(), r[1] * t.sin()]
            })
            .collect()
    }

    #[test]
    fn resampling_a_square_is_uniform() {
        let sq = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let r = resample(&sq, true, 8);
        assert_eq!(r.len(), 8);
        for (i, p) in r.iter().enumerate() {
            let expect =
                [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 0.5], [1.0, 1.0], [0.5, 1.0], [0.0, 1.0], [0.0, 0.5]][i];
            assert!((p[0] - expect[0]).abs() < 1e-12 && (p[1] - expect[1]).abs() < 1e-12, "{i}: {p:?}");
        }
        let open = resample(&sq, false, 4);
        assert_eq!(open[3], [0.0, 1.0]);
    }

    #[test]
    fn chamfer_by_hand() {
        assert_eq!(chamfer(&[[0.0, 0.0]], &[[3.0, 4.0]]), 5.0);
        // a -> b: 0 and 1; b -> a: 0. Mean (0.5 + 0) / 2.
        assert_eq!(chamfer(&[[0.0, 0.0], [0.0, 1.0]], &[[0.0, 0.0]]), 0.25);
    }

    #[test]
    fn same_loop_scaled_shifted_and_mirrored_is_zero() {
        let shape = circle(48, 0.0, [2.0, 1.0]);
        let patch: Vec<[f64; 2]> = shape.iter().map(|p| [-10.0 * p[0] + 3.0, 10.0 * p[1] - 1.0]).collect();
        let d = trajectory_distance(&patch, &shape, &TrajectoryOptions::default());
        assert!(d < 1e-3, "{d}");
        // A figure-of-eight is far from an ellipse.
        let eight: Vec<[f64; 2]> = (0..48)
            .map(|i| {
                let t = TAU * i as f64 / 48.0;
                [t.sin(), (2.0 * t).sin()]
            })
            .collect();
        let far = trajectory_distance(&eight, &shape, &TrajectoryOptions::default());
        assert!(far > 0.2, "{far}");
    }

    #[test]
    fn degenerate_trajectories_do_not_panic() {
        let still = vec![[1.0, 1.0]; 10];
        let d = trajectory_distance(&still, &circle(10, 0.0, [1.0, 1.0]), &TrajectoryOptions::default());
        assert!(d.is_finite() && d > 0.4, "{d}");
        assert_eq!(normalise(&[]), Vec::<[f64; 2]>::new());
    }
}
