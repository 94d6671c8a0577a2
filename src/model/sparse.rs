//! Constant sparse matrices over patch nodes (CSR).
//!
//! Every operator of the network that mixes nodes (the Chebyshev Laplacian,
//! pooling, unpooling) is the same small matrix for every patch, so a batch
//! is stored node-major, `(nodes, batch, channels)`, and each matrix row
//! combines whole node rows of `batch * channels` contiguous values
//! ([`super::kernels::spmm`]).

/// A sparse `rows x cols` matrix in compressed rows, `f32` values.
#[derive(Debug, Clone, PartialEq)]
pub struct Csr {
    cols: usize,
    row_start: Vec<u32>,
    col: Vec<u32>,
    val: Vec<f32>,
    /// `2 val` (the Chebyshev and Clenshaw steps take `2 A`).
    doubled: Vec<f32>,
}

impl Csr {
    /// From per-row `(column, value)` lists (columns below `cols`).
    pub fn from_rows(cols: usize, rows: Vec<Vec<(usize, f32)>>) -> Self {
        let mut row_start = Vec::with_capacity(rows.len() + 1);
        let (mut col, mut val) = (Vec::new(), Vec::new());
        row_start.push(0);
        for r in rows {
            for (c, v) in r {
                assert!(c < cols, "column {c} out of range {cols}");
                col.push(c as u32);
                val.push(v);
            }
            row_start.push(col.len() as u32);
        }
        let doubled = val.iter().map(|v| 2.0 * v).collect();
        Self { cols, row_start, col, val, doubled }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.row_start.len() - 1
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Stored entries.
    pub fn nnz(&self) -> usize {
        self.val.len()
    }

    /// Entries of row `i` as `(column, value)`.
    pub fn row(&self, i: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let (a, b) = (self.row_start[i] as usize, self.row_start[i + 1] as usize);
        self.col[a..b].iter().zip(&self.val[a..b]).map(|(&c, &v)| (c as usize, v))
    }

    /// Row `i`'s columns and values as slices (for kernels that walk a
    /// row many times).
    pub fn row_parts(&self, i: usize) -> (&[u32], &[f32]) {
        let (a, b) = (self.row_start[i] as usize, self.row_start[i + 1] as usize);
        (&self.col[a..b], &self.val[a..b])
    }

    /// Row `i`'s columns and the range of its entries in [`Csr::values`]
    /// and [`Csr::doubled`].
    pub fn row_range(&self, i: usize) -> (&[u32], std::ops::Range<usize>) {
        let (a, b) = (self.row_start[i] as usize, self.row_start[i + 1] as usize);
        (&self.col[a..b], a..b)
    }

    /// Every stored value, row after row.
    pub fn values(&self) -> &[f32] {
        &self.val
    }

    /// Every stored value times two (exactly), row after row.
    pub fn doubled(&self) -> &[f32] {
        &self.doubled
    }

    /// `A^T`, for the backward of a product with `A` (pooling maps are
    /// not symmetric).
    pub fn transpose(&self) -> Self {
        let mut rows = vec![Vec::new(); self.cols];
        for i in 0..self.rows() {
            for (c, v) in self.row(i) {
                rows[c].push((i, v));
            }
        }
        Self::from_rows(self.rows(), rows)
    }

    /// Dense copy (the reference layers multiply by it).
    pub fn to_dense(&self) -> Vec<Vec<f32>> {
        (0..self.rows())
            .map(|i| {
                let mut r = vec![0.0; self.cols];
                self.row(i).for_each(|(c, v)| r[c] += v);
                r
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_and_dense_copy() {
        let m = Csr::from_rows(2, vec![vec![(0, 1.0), (1, 2.0)], vec![(1, 3.0)]]);
        assert_eq!((m.rows(), m.cols(), m.nnz()), (2, 2, 3));
        assert_eq!(m.to_dense(), vec![vec![1.0, 2.0], vec![0.0, 3.0]]);
        assert_eq!(m.transpose().to_dense(), vec![vec![1.0, 0.0], vec![2.0, 3.0]]);
        assert_eq!((m.values(), m.doubled()), (&[1.0, 2.0, 3.0][..], &[2.0, 4.0, 6.0][..]));
        assert_eq!(m.row_range(1), (&[1][..], 2..3));
    }
}
