//! Principal component projections (linfa-reduction's PCA) with the two
//! things a long-running analysis needs on top: the share of the *total*
//! variance each component explains (linfa normalises over the kept
//! components only), and a deterministic sign per component, so a refit on
//! slightly more data does not mirror the picture.

use super::AnalysisError;
use linfa::traits::Fit;
use linfa::DatasetBase;
use linfa_reduction::Pca;
use ndarray::{Array1, Array2, ArrayView2, Axis};

/// A fitted linear projection `y = (x - mean) · componentsᵀ`.
#[derive(Debug, Clone, PartialEq)]
pub struct Projection {
    /// Mean of the fitted rows (`features`).
    pub mean: Array1<f64>,
    /// `dims x features`, orthonormal rows, strongest first.
    pub components: Array2<f64>,
    /// Variance of the data along each component.
    pub variance: Vec<f64>,
    /// Total variance of the data (sum over all features).
    pub total_variance: f64,
}

impl Projection {
    /// Fits `dims` components to `rows` (`samples x features`). With
    /// fewer distinct directions than `dims` (points on a line), the extra
    /// components carry (numerically) zero variance.
    pub fn fit(rows: ArrayView2<f64>, dims: usize) -> Result<Self, AnalysisError> {
        let (n, d) = rows.dim();
        if n < 2 {
            return Err(AnalysisError::TooFew { what: "PCA samples", need: 2, got: n });
        }
        if dims == 0 || dims > d {
            return Err(AnalysisError::TooFew { what: "PCA features (one per component)", need: dims.max(1), got: d });
        }
        if let Some(i) = rows.iter().position(|v| !v.is_finite()) {
            return Err(AnalysisError::NonFinite { what: "PCA input".into(), index: i });
        }
        let mean = rows.mean_axis(Axis(0)).expect("n >= 2 rows");
        let centred = &rows - &mean;
        let total_variance = centred.iter().map(|v| v * v).sum::<f64>() / (n - 1) as f64;
        let mut components = if total_variance <= f64::EPSILON * 1e3 {
            // All rows equal: any orthonormal basis is a PCA; linfa's
            // iterative SVD cannot converge on a zero matrix.
            let mut c = Array2::zeros((dims, d));
            for k in 0..dims {
                c[[k, k]] = 1.0;
            }
            c
        } else if d <= COVARIANCE_FEATURES {
            by_covariance(&centred, dims)?
        } else {
            let ds = DatasetBase::from(rows.to_owned());
            let pca = Pca::params(dims).fit(&ds).map_err(|e| AnalysisError::Pca(e.to_string()))?;
            complete(pca.components().to_owned(), dims)
        };
        for mut c in components.axis_iter_mut(Axis(0)) {
            let norm = c.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 0.0 {
                c /= norm;
            }
            let big = c.iter().copied().fold(0.0f64, |a, v| if v.abs() > a.abs() { v } else { a });
            if big < 0.0 {
                c.mapv_inplace(|v| -v);
            }
        }
        let projected = centred.dot(&components.t());
        let variance =
            projected.axis_iter(Axis(1)).map(|col| col.iter().map(|v| v * v).sum::<f64>() / (n - 1) as f64).collect();
        Ok(Self { mean, components, variance, total_variance })
    }

    /// Number of output dimensions.
    pub fn dims(&self) -> usize {
        self.components.nrows()
    }

    /// Share of the total variance along each component (0..1).
    pub fn explained_ratio(&self) -> Vec<f64> {
        self.variance.iter().map(|v| if self.total_variance > 0.0 { v / self.total_variance } else { 0.0 }).collect()
    }

    /// Projects `rows` (`samples x features`).
    pub fn project(&self, rows: ArrayView2<f64>) -> Result<Array2<f64>, AnalysisError> {
        if rows.ncols() != self.mean.len() {
            return Err(AnalysisError::Shape {
                what: "rows to project".into(),
                expected: self.mean.len(),
                got: rows.ncols(),
            });
        }
        Ok((&rows - &self.mean).dot(&self.components.t()))
    }
}

/// Up to this many features the components come from the eigenvectors of
/// the `features x features` covariance: the branch search fits thousands
/// of PCAs of one patch's ten latents (its null simulations), where
/// linfa's iterative SVD costs far more than the tiny eigenproblem.
const COVARIANCE_FEATURES: usize = 32;

/// The `dims` leading eigenvectors (rows) of the covariance of `centred`.
fn by_covariance(centred: &Array2<f64>, dims: usize) -> Result<Array2<f64>, AnalysisError> {
    use linfa_linalg::eigh::EighInto;
    let cov = centred.t().dot(centred) / (centred.nrows() - 1) as f64;
    let (values, vectors) = cov.eigh_into().map_err(|e| AnalysisError::Pca(e.to_string()))?;
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
    Ok(Array2::from_shape_fn((dims, vectors.nrows()), |(k, j)| vectors[[j, order[k]]]))
}

/// linfa's iterative SVD returns only the directions the data has (one for
/// points on a line); the missing rows are completed with unit vectors
/// orthogonalised against the others (zero variance), so callers always
/// get `dims` coordinates.
fn complete(found: Array2<f64>, dims: usize) -> Array2<f64> {
    let d = found.ncols();
    let mut rows: Vec<Vec<f64>> = found.rows().into_iter().take(dims).map(|r| r.to_vec()).collect();
    let mut axis = 0;
    while rows.len() < dims && axis < d {
        let mut v = vec![0.0; d];
        v[axis] = 1.0;
        axis += 1;
        for r in &rows {
            let n2: f64 = r.iter().map(|x| x * x).sum();
            let dot: f64 = r.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>() / n2.max(f64::MIN_POSITIVE);
            v.iter_mut().zip(r).for_each(|(x, a)| *x -= dot * a);
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 1e-6 {
            rows.push(v.into_iter().map(|x| x / norm).collect());
        }
    }
    Array2::from_shape_fn((rows.len(), d), |(i, j)| rows[i][j])
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn points_on_a_line_have_one_dominant_component() {
        // x = t·(3, 4, 0)/5 + (1, 1, 1): all variance along one direction.
        let rows = Array2::from_shape_fn((20, 3), |(i, j)| 1.0 + (i as f64 - 9.5) * [0.6, 0.8, 0.0][j]);
        let p = Projection::fit(rows.view(), 2).unwrap();
        let r = p.explained_ratio();
        assert!(r[0] > 0.999_999, "{r:?}");
        assert!(r[1] < 1e-9, "{r:?}");
        // The first component is the line direction with a positive sign.
        let c = p.components.row(0);
        assert!((c[0] - 0.6).abs() < 1e-6 && (c[1] - 0.8).abs() < 1e-6 && c[2].abs() < 1e-6, "{c:?}");
        // Projections are the line parameter, centred.
        let y = p.project(rows.view()).unwrap();
        assert!((y[[0, 0]] + 9.5).abs() < 1e-6 && (y[[19, 0]] - 9.5).abs() < 1e-6);
    }

    #[test]
    fn variance_ratios_of_an_axis_aligned_cloud() {
        // Four corners of a 4 x 2 rectangle: variances 16/3 and 4/3 of a total 20/3.
        let rows = array![[2.0, 1.0], [-2.0, 1.0], [2.0, -1.0], [-2.0, -1.0]];
        let p = Projection::fit(rows.view(), 2).unwrap();
        let r = p.explained_ratio();
        assert!((r[0] - 0.8).abs() < 1e-9 && (r[1] - 0.2).abs() < 1e-9, "{r:?}");
        assert!((p.total_variance - 20.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn the_covariance_route_finds_the_axes_linfa_finds() {
        // 40 samples in 6 features with variances 36, 16, 4, 1, 0.25,
        // 0.01 along a rotated basis: both routes give the same leading
        // axes (up to sign, which `fit` fixes) and variances.
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let sd = [6.0, 4.0, 2.0, 1.0, 0.5, 0.1];
        let raw = Array2::from_shape_fn((40, 6), |(_, k)| sd[k] * rng.random_range(-1.0..1.0) * 3f64.sqrt());
        let (c, s) = (0.8, 0.6);
        let mut rot = Array2::<f64>::eye(6);
        (rot[[0, 0]], rot[[0, 1]], rot[[1, 0]], rot[[1, 1]]) = (c, -s, s, c);
        let rows = raw.dot(&rot);
        let centred = &rows - &rows.mean_axis(Axis(0)).unwrap();
        let ours = by_covariance(&centred, 3).unwrap();
        let ds = DatasetBase::from(rows.clone());
        let theirs = Pca::params(3).fit(&ds).unwrap().components().to_owned();
        for k in 0..3 {
            let dot: f64 = ours.row(k).iter().zip(theirs.row(k)).map(|(a, b)| a * b).sum();
            assert!((dot.abs() - 1.0).abs() < 1e-6, "axis {k}: {dot}");
        }
        let p = Projection::fit(rows.view(), 3).unwrap();
        assert!(p.variance.windows(2).all(|w| w[0] >= w[1]), "{:?}", p.variance);
    }

    #[test]
    fn equal_rows_and_bad_input() {
        let rows = Array2::from_elem((5, 3), 2.0);
        let p = Projection::fit(rows.view(), 2).unwrap();
        assert_eq!(p.explained_ratio(), vec![0.0, 0.0]);
        assert!(Projection::fit(Array2::<f64>::zeros((1, 3)).view(), 2).is_err());
        assert!(Projection::fit(Array2::<f64>::zeros((4, 1)).view(), 2).is_err());
        let mut bad = Array2::<f64>::zeros((4, 2));
        bad[[2, 1]] = f64::NAN;
        assert!(matches!(Projection::fit(bad.view(), 1), Err(AnalysisError::NonFinite { index: 5, .. })));
        assert!(p.project(Array2::<f64>::zeros((2, 4)).view()).is_err());
    }
}
