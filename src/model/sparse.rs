//! Constant sparse matrices over patch nodes (CSR), the dense kernels that
//! apply them to batches of patches, and a small safe wrapper over `gemm`.
//!
//! Every operator of the network that mixes nodes (the Chebyshev Laplacian,
//! pooling, unpooling) is the same small matrix for every patch, so a batch
//! is stored node-major, `(nodes, batch, channels)`, and each matrix row
//! combines whole node rows of `batch * channels` contiguous values.

/// A sparse `rows x cols` matrix in compressed rows, `f32` values.
#[derive(Debug, Clone, PartialEq)]
pub struct Csr {
    cols: usize,
    row_start: Vec<u32>,
    col: Vec<u32>,
    val: Vec<f32>,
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
        Self { cols, row_start, col, val }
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

    /// The transpose.
    pub fn transpose(&self) -> Self {
        let mut rows = vec![Vec::new(); self.cols];
        for i in 0..self.rows() {
            for (c, v) in self.row(i) {
                rows[c].push((i, v));
            }
        }
        Self::from_rows(self.rows(), rows)
    }

    /// Dense copy, for tests.
    pub fn to_dense(&self) -> Vec<Vec<f32>> {
        (0..self.rows())
            .map(|i| {
                let mut r = vec![0.0; self.cols];
                self.row(i).for_each(|(c, v)| r[c] += v);
                r
            })
            .collect()
    }

    /// Node-major product for long rows: `out_i = scale * sum_j A_ij x_j
    /// - sub_i` where every node's row holds `width` contiguous values (in the
    /// network: all patches of a batch times their channels). `sub` may be
    /// empty. Rows are split over `threads` with rayon.
    pub fn apply_rows(&self, x: &[f32], width: usize, out: &mut [f32], scale: f32, sub: &[f32], threads: usize) {
        debug_assert_eq!(x.len(), self.cols * width);
        debug_assert_eq!(out.len(), self.rows() * width);
        let kernel = row_kernel();
        let row = |i: usize, o: &mut [f32]| {
            let (a, b) = (self.row_start[i] as usize, self.row_start[i + 1] as usize);
            let sub = if sub.is_empty() { &[][..] } else { &sub[i * width..(i + 1) * width] };
            kernel(&self.col[a..b], &self.val[a..b], x, width, o, scale, sub);
        };
        if threads > 1 && width * self.nnz() > 1 << 16 {
            use rayon::prelude::*;
            out.par_chunks_mut(width).enumerate().for_each(|(i, o)| row(i, o));
        } else {
            out.chunks_mut(width).enumerate().for_each(|(i, o)| row(i, o));
        }
    }
}

/// One output row of [`Csr::apply_rows`]: `o = scale * sum_c v_c x_c - sub`.
type RowKernel = fn(&[u32], &[f32], &[f32], usize, &mut [f32], f32, &[f32]);

#[inline(always)]
fn row_generic(cols: &[u32], vals: &[f32], x: &[f32], width: usize, o: &mut [f32], scale: f32, sub: &[f32]) {
    o.fill(0.0);
    for (&c, &v) in cols.iter().zip(vals) {
        let v = scale * v;
        let c = c as usize;
        for (d, s) in o.iter_mut().zip(&x[c * width..(c + 1) * width]) {
            *d += v * s;
        }
    }
    if !sub.is_empty() {
        for (d, s) in o.iter_mut().zip(sub) {
            *d -= s;
        }
    }
}

fn row_portable(cols: &[u32], vals: &[f32], x: &[f32], width: usize, o: &mut [f32], scale: f32, sub: &[f32]) {
    row_generic(cols, vals, x, width, o, scale, sub)
}

/// The same loop compiled for AVX2 and FMA: the crate is built for the
/// baseline x86-64 (SSE2), which would leave half the vector width unused
/// on the machines this runs on. Chosen at run time by [`row_kernel`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn row_avx2(cols: &[u32], vals: &[f32], x: &[f32], width: usize, o: &mut [f32], scale: f32, sub: &[f32]) {
    row_generic(cols, vals, x, width, o, scale, sub)
}

#[cfg(target_arch = "x86_64")]
fn row_avx2_safe(cols: &[u32], vals: &[f32], x: &[f32], width: usize, o: &mut [f32], scale: f32, sub: &[f32]) {
    // SAFETY: only handed out by `row_kernel` after checking the CPU has AVX2 and FMA.
    unsafe { row_avx2(cols, vals, x, width, o, scale, sub) }
}

fn row_kernel() -> RowKernel {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        return row_avx2_safe;
    }
    row_portable
}

/// How many threads the dense kernels use (1 makes training reproducible).
pub fn parallelism(threads: usize) -> gemm::Parallelism {
    if threads <= 1 {
        gemm::Parallelism::None
    } else {
        gemm::Parallelism::Rayon(threads)
    }
}

/// A dense row-major matrix view for [`matmul`]: `rows x cols`, optionally
/// read transposed.
#[derive(Clone, Copy)]
pub struct Mat<'a> {
    /// The values, row-major as stored.
    pub data: &'a [f32],
    /// Stored rows.
    pub rows: usize,
    /// Stored columns.
    pub cols: usize,
    /// Use the transpose.
    pub t: bool,
}

impl<'a> Mat<'a> {
    /// A row-major `rows x cols` matrix.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(data.len(), rows * cols, "matrix data");
        Self { data, rows, cols, t: false }
    }

    /// The transpose (no copy).
    pub fn t(self) -> Self {
        Self { t: !self.t, ..self }
    }

    fn shape(&self) -> (usize, usize) {
        if self.t {
            (self.cols, self.rows)
        } else {
            (self.rows, self.cols)
        }
    }

    /// (column stride, row stride) of the logical matrix.
    fn strides(&self) -> (isize, isize) {
        if self.t {
            (self.cols as isize, 1)
        } else {
            (1, self.cols as isize)
        }
    }
}

/// `out = a * b` (or `out += a * b` with `accumulate`), `out` row-major.
pub fn matmul(a: Mat, b: Mat, out: &mut [f32], accumulate: bool, par: gemm::Parallelism) {
    let ((m, k), (k2, n)) = (a.shape(), b.shape());
    assert_eq!(k, k2, "inner dimensions");
    assert_eq!(out.len(), m * n, "output size");
    let ((acs, ars), (bcs, brs)) = (a.strides(), b.strides());
    // SAFETY: the asserts above bound every index gemm touches: a is m x k,
    // b is k x n and out m x n with the strides computed from their shapes.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            out.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            acs,
            ars,
            b.data.as_ptr(),
            bcs,
            brs,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csr_applies_per_patch() {
        // [[1, 2], [0, 3]] on two patches of 2 nodes x 1 channel, node-major:
        // node 0 holds (1, 2), node 1 holds (10, 20).
        let m = Csr::from_rows(2, vec![vec![(0, 1.0), (1, 2.0)], vec![(1, 3.0)]]);
        let mut out = vec![0f32; 4];
        m.apply_rows(&[1.0, 2.0, 10.0, 20.0], 2, &mut out, 1.0, &[], 1);
        assert_eq!(out, vec![21.0, 42.0, 30.0, 60.0]);
        // Scaled, minus `sub`.
        m.apply_rows(&[1.0, 2.0, 10.0, 20.0], 2, &mut out, 2.0, &[1.0, 1.0, 1.0, 1.0], 1);
        assert_eq!(out, vec![41.0, 83.0, 59.0, 119.0]);
        assert_eq!(m.transpose().to_dense(), vec![vec![1.0, 0.0], vec![2.0, 3.0]]);
    }

    #[test]
    fn matmul_with_transposes() {
        // a = [[1, 2, 3], [4, 5, 6]] (2x3), b = [[1, 0], [0, 1], [1, 1]] (3x2).
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = [1.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let mut out = [0f32; 4];
        matmul(Mat::new(&a, 2, 3), Mat::new(&b, 3, 2), &mut out, false, parallelism(1));
        assert_eq!(out, [4.0, 5.0, 10.0, 11.0]);
        // a^T a is 3x3.
        let mut ata = [0f32; 9];
        matmul(Mat::new(&a, 2, 3).t(), Mat::new(&a, 2, 3), &mut ata, false, parallelism(1));
        assert_eq!(ata, [17.0, 22.0, 27.0, 22.0, 29.0, 36.0, 27.0, 36.0, 45.0]);
        // Accumulate: out += a b^T-ish check with b^T (2x3) * a^T (3x2).
        let mut acc = [1f32; 4];
        matmul(Mat::new(&b, 3, 2).t(), Mat::new(&a, 2, 3).t(), &mut acc, true, parallelism(1));
        assert_eq!(acc, [5.0, 11.0, 6.0, 12.0]);
    }
}
