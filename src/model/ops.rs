//! candle custom ops for the network's hot paths, each with its own
//! backward: the whole Chebyshev convolution (with its ELU) fused into one
//! op, and the constant node maps (pooling, unpooling).
//!
//! Tensors inside the network are **node-major**, `(nodes, batch,
//! channels)`: every patch of a batch shares the same graph, so a sparse
//! product walks each node's neighbours once and combines rows of `batch *
//! channels` contiguous values, which vectorises; the dense product sees
//! `nodes * batch` rows either way.
//!
//! Why fused: a K = 6 Chebyshev chain written with candle's ops spends its
//! time in elementwise kernels and allocating large intermediates (see
//! `../shared/docs/CRATES.md`). Here the basis `T_0..T_{K-1}` is built
//! in one scratch buffer, multiplied by the stacked weights in one `gemm`,
//! and the backward recomputes the basis (sparse products are cheap)
//! instead of keeping it, and runs the Chebyshev recursion backwards
//! (Clenshaw) for the input gradient.

use super::profile::{timed, Kind};
use super::sparse::{matmul, parallelism, Csr, Mat};
use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Result, Shape, Tensor};
use std::cell::RefCell;
use std::sync::{Arc, Mutex};

/// Bytes of output a dense block of the ChebConv forward keeps in cache.
const DENSE_BLOCK_BYTES: usize = 128 * 1024;

fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{what}: expected a contiguous f32 tensor"),
    }
}

/// Runs `f` on the contiguous `f32` data of a CPU tensor.
fn with_data<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        candle_core::Storage::Cpu(s) => Ok(f(slice(s, layout, "tensor")?)),
        _ => candle_core::bail!("cosma's custom ops run on the CPU only"),
    }
}

thread_local! {
    /// Scratch reused across calls: allocating (and page-faulting) tens of
    /// megabytes per layer per batch cost more than the products.
    static SCRATCH: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// A scratch buffer of `len` from the pool, with stale contents: every
/// caller overwrites it whole (or zeroes it) before reading. Give it back
/// with [`put`].
fn take(len: usize) -> Vec<f32> {
    let mut v = SCRATCH.with(|s| s.borrow_mut().pop()).unwrap_or_default();
    if v.len() != len {
        v.clear();
        v.resize(len, 0.0);
    }
    v
}

fn put(v: Vec<f32>) {
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if s.len() < 16 {
            s.push(v);
        }
    });
}

/// The fused Chebyshev convolution: `(x, weight, bias) -> out` with
/// `x: (nodes, batch, cin)`, `weight: (k * cin, cout)` (block `k` multiplies
/// `T_k`), `bias: (cout)`, `out: (nodes, batch, cout)`, optionally through
/// an ELU (alpha 1).
#[derive(Clone)]
pub struct ChebOp {
    /// The scaled Laplacian `L^` of the patch graph (symmetric).
    pub lap: Arc<Csr>,
    /// Chebyshev order K (number of basis terms).
    pub k: usize,
    /// Apply ELU to the output.
    pub elu: bool,
    /// Threads for the products.
    pub threads: usize,
    /// The basis of the last forward pass, keyed by the input's address, so
    /// the backward that follows reuses it instead of recomputing it.
    pub cache: Arc<Mutex<BasisCache>>,
}

/// See [`ChebOp::cache`].
#[derive(Default)]
pub struct BasisCache {
    key: Option<(usize, usize)>,
    basis: Vec<f32>,
}

impl ChebOp {
    /// An op for `lap` of order `k`.
    pub fn new(lap: Arc<Csr>, k: usize, elu: bool, threads: usize) -> Self {
        Self { lap, k, elu, threads, cache: Arc::default() }
    }

    /// Keeps `basis` for input `x`; the previous cached buffer goes back to the pool.
    fn remember(&self, x: &[f32], basis: Vec<f32>) {
        let mut c = self.cache.lock().expect("basis cache lock");
        c.key = Some((x.as_ptr() as usize, x.len()));
        put(std::mem::replace(&mut c.basis, basis));
    }

    /// The cached basis of `x` if the last forward pass was on `x`.
    fn recall(&self, x: &[f32]) -> Option<Vec<f32>> {
        let mut c = self.cache.lock().expect("basis cache lock");
        if c.key == Some((x.as_ptr() as usize, x.len())) {
            c.key = None;
            Some(std::mem::take(&mut c.basis))
        } else {
            None
        }
    }

    /// The basis as `k` consecutive node-major blocks `T_k x`, each
    /// `nodes * width` (a `(nodes * batch) x cin` matrix, ready for gemm).
    fn basis(&self, x: &[f32], width: usize) -> Vec<f32> {
        let (n, k) = (self.lap.rows(), self.k);
        let len = n * width;
        let mut t = take(k * len);
        t[..len].copy_from_slice(x);
        for kk in 1..k {
            let (done, rest) = t.split_at_mut(kk * len);
            let prev1 = &done[(kk - 1) * len..];
            let sub: &[f32] = if kk == 1 { &[] } else { &done[(kk - 2) * len..(kk - 1) * len] };
            let scale = if kk == 1 { 1.0 } else { 2.0 };
            self.lap.apply_rows(prev1, width, &mut rest[..len], scale, sub, self.threads);
        }
        t
    }

    /// `dx = sum_k T_k(L^) g_k` for `g` in blocks like [`ChebOp::basis`],
    /// by Clenshaw's recurrence (L^ is symmetric, so each `T_k(L^)` is its
    /// own adjoint): `y_k = g_k + 2 L^ y_{k+1} - y_{k+2}`, `dx = g_0 + L^ y_1 - y_2`.
    fn basis_adjoint(&self, g: &[f32], width: usize) -> Vec<f32> {
        let (n, k) = (self.lap.rows(), self.k);
        let len = n * width;
        let (mut y1, mut y2, mut lap_y) = (take(len), take(len), take(len));
        y1.fill(0.0);
        y2.fill(0.0);
        for kk in (1..k).rev() {
            self.lap.apply_rows(&y1, width, &mut lap_y, 2.0, &y2, self.threads);
            for ((y, l), g) in y2.iter_mut().zip(&lap_y).zip(&g[kk * len..(kk + 1) * len]) {
                *y = g + l;
            }
            std::mem::swap(&mut y1, &mut y2);
        }
        self.lap.apply_rows(&y1, width, &mut lap_y, 1.0, &y2, self.threads);
        let dx: Vec<f32> = lap_y.iter().zip(&g[..len]).map(|(l, g)| l + g).collect();
        put(y1);
        put(y2);
        put(lap_y);
        dx
    }
}

impl CustomOp3 for ChebOp {
    fn name(&self) -> &'static str {
        "cheb-conv"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (nodes, batch, cin) = l1.shape().dims3()?;
        let (kc, cout) = l2.shape().dims2()?;
        if nodes != self.lap.rows() || kc != self.k * cin || l3.shape().dims1()? != cout {
            candle_core::bail!(
                "cheb-conv: x {:?}, weight {:?}, bias {:?} do not fit a {}-node graph with K = {}",
                l1.shape(),
                l2.shape(),
                l3.shape(),
                self.lap.rows(),
                self.k
            );
        }
        let (x, w, bias) = (slice(s1, l1, "x")?, slice(s2, l2, "weight")?, slice(s3, l3, "bias")?);
        let t = timed(Kind::Laplacian, || self.basis(x, batch * cin));
        let m = nodes * batch;
        let mut out = vec![0f32; m * cout];
        // One product per basis term: each T_k block is already an m x cin
        // matrix, so nothing is interleaved or copied. The products are thin
        // (cin = 3 or 16), so they go by blocks of rows small enough that a
        // block of `out` stays in cache from the bias through the K products
        // to the ELU: done over the whole of `out` each, those passes cost
        // more in memory traffic than the arithmetic (and the ELU alone was
        // a fifth of encoding, on one thread).
        timed(Kind::Dense, || {
            let rows = (DENSE_BLOCK_BYTES / (cout * 4)).clamp(64, m.max(64));
            let block = |(b, chunk): (usize, &mut [f32])| {
                let (r0, r) = (b * rows, chunk.len() / cout);
                chunk.chunks_exact_mut(cout).for_each(|row| row.copy_from_slice(bias));
                for kk in 0..self.k {
                    let start = kk * m * cin + r0 * cin;
                    let tk = Mat::new(&t[start..start + r * cin], r, cin);
                    let wk = Mat::new(&w[kk * cin * cout..(kk + 1) * cin * cout], cin, cout);
                    matmul(tk, wk, chunk, true, gemm::Parallelism::None);
                }
                if self.elu {
                    elu_in_place(chunk);
                }
            };
            if self.threads > 1 {
                use rayon::prelude::*;
                out.par_chunks_mut(rows * cout).enumerate().for_each(block);
            } else {
                out.chunks_mut(rows * cout).enumerate().for_each(block);
            }
        });
        self.remember(x, t);
        Ok((CpuStorage::F32(out), Shape::from((nodes, batch, cout))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (nodes, batch, cin) = x.dims3()?;
        let (kc, cout) = w.dims2()?;
        let par = parallelism(self.threads);
        let m = nodes * batch;
        // Through the ELU: d elu(z)/dz = 1 for z > 0, elu(z) + 1 otherwise,
        // and the output is positive exactly where z is.
        let g: Vec<f32> = if self.elu {
            with_data(grad, |g| {
                with_data(res, |r| g.iter().zip(r).map(|(&g, &r)| if r > 0.0 { g } else { g * (r + 1.0) }).collect())
            })??
        } else {
            with_data(grad, |g| g.to_vec())?
        };
        // The input is alive (the graph holds it) and immutable, so a basis
        // cached under its address was computed from exactly these values.
        let t =
            with_data(x, |x| self.recall(x).unwrap_or_else(|| timed(Kind::Laplacian, || self.basis(x, batch * cin))))?;
        let mut dw = vec![0f32; kc * cout];
        let mut gt = take(self.k * m * cin);
        with_data(w, |wd| {
            timed(Kind::Dense, || {
                for kk in 0..self.k {
                    let (tb, wb) = (kk * m * cin..(kk + 1) * m * cin, kk * cin * cout..(kk + 1) * cin * cout);
                    // dW_k = T_k^T g, g_k = g W_k^T.
                    matmul(
                        Mat::new(&t[tb.clone()], m, cin).t(),
                        Mat::new(&g, m, cout),
                        &mut dw[wb.clone()],
                        false,
                        par,
                    );
                    matmul(Mat::new(&g, m, cout), Mat::new(&wd[wb], cin, cout).t(), &mut gt[tb], false, par);
                }
            })
        })?;
        put(t);
        let mut db = vec![0f32; cout];
        for row in g.chunks_exact(cout) {
            db.iter_mut().zip(row).for_each(|(d, v)| *d += v);
        }
        let dx = timed(Kind::Laplacian, || self.basis_adjoint(&gt, batch * cin));
        put(gt);
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (nodes, batch, cin), dev)?),
            Some(Tensor::from_vec(dw, (kc, cout), dev)?),
            Some(Tensor::from_vec(db, cout, dev)?),
        ))
    }
}

/// [`elu`] over a buffer, compiled for AVX2 where the CPU has it.
pub fn elu_in_place(v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports the features the function is compiled for.
        unsafe { elu_avx2(v) };
        return;
    }
    v.iter_mut().for_each(|x| *x = elu(*x));
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn elu_avx2(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = elu(*x));
}

/// ELU with alpha 1: `x` for `x > 0`, `e^x - 1` otherwise.
///
/// libm's `expm1f` took a sixth of training time (one call per negative
/// activation), so `e^x - 1` is computed here: a Taylor polynomial near 0
/// (where `e^x - 1` loses digits), else `2^n e^r - 1` with
/// `r = x - n ln 2` in `[-ln2/2, ln2/2]` and a degree-6 polynomial.
/// Relative error below 4e-7 (a few f32 ulps) over `[-88, 0]`, tested
/// against `exp_m1`.
#[inline(always)]
pub fn elu(x: f32) -> f32 {
    // Branch-free (selects only), so the buffer loop vectorises.
    let z = x.clamp(-87.0, 0.0);
    // Near 0: x + x^2/2 + ... + x^9/9!, the first omitted term below 3e-10
    // of the result for |x| < 0.5.
    let t = 1.0 / 362_880.0;
    let t = t * z + 1.0 / 40_320.0;
    let t = t * z + 1.0 / 5040.0;
    let t = t * z + 1.0 / 720.0;
    let t = t * z + 1.0 / 120.0;
    let t = t * z + 1.0 / 24.0;
    let t = t * z + 1.0 / 6.0;
    let t = t * z + 0.5;
    let t = t * z + 1.0;
    let small = t * z;
    // Elsewhere: 2^n e^r - 1, r = z - n ln 2 in [-ln2/2, ln2/2]. Rounding by
    // adding 1.5 * 2^23 avoids a call to roundf on baseline x86-64.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const SHIFTER: f32 = 12_582_912.0;
    let shifted = z * std::f32::consts::LOG2_E + SHIFTER;
    let n = shifted - SHIFTER;
    let r = z - n * LN2_HI - n * LN2_LO;
    let p = 1.0 / 720.0;
    let p = p * r + 1.0 / 120.0;
    let p = p * r + 1.0 / 24.0;
    let p = p * r + 1.0 / 6.0;
    let p = p * r + 0.5;
    let p = p * r + 1.0;
    let er = p * r + 1.0;
    // n as an integer sits in the low mantissa bits of `shifted` (|n| < 2^22);
    // `n as i32` would give the same value but its saturating conversion
    // compiles to scalar code, which kept the whole loop from vectorising.
    let ni = shifted.to_bits() as i32 - SHIFTER.to_bits() as i32;
    let scale = f32::from_bits(((ni + 127).max(0) as u32) << 23);
    let large = er * scale - 1.0;
    let neg = if z > -0.5 { small } else { large };
    if x > 0.0 {
        x
    } else {
        neg
    }
}

/// A constant linear map over the node axis, `(nin, batch, c) -> (nout,
/// batch, c)`: pooling and unpooling. Backward applies the transpose.
#[derive(Clone)]
pub struct NodeMap {
    /// `nout x nin`.
    pub map: Arc<Csr>,
    /// Its transpose, for the backward pass.
    pub transpose: Arc<Csr>,
    /// Threads for the product.
    pub threads: usize,
}

impl NodeMap {
    /// The op for `map` (its transpose is built once here).
    pub fn new(map: Csr, threads: usize) -> Self {
        let transpose = Arc::new(map.transpose());
        Self { map: Arc::new(map), transpose, threads }
    }
}

impl CustomOp1 for NodeMap {
    fn name(&self) -> &'static str {
        "node-map"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (nodes, batch, c) = l.shape().dims3()?;
        if nodes != self.map.cols() {
            candle_core::bail!("node-map: input has {nodes} nodes, the map takes {}", self.map.cols());
        }
        let x = slice(s, l, "x")?;
        let mut out = vec![0f32; self.map.rows() * batch * c];
        timed(Kind::Pool, || self.map.apply_rows(x, batch * c, &mut out, 1.0, &[], self.threads));
        Ok((CpuStorage::F32(out), Shape::from((self.map.rows(), batch, c))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let back = NodeMap { map: self.transpose.clone(), transpose: self.map.clone(), threads: self.threads };
        Ok(Some(grad.contiguous()?.apply_op1(back)?))
    }
}

#[cfg(test)]
mod tests {
    use super::elu;

    #[test]
    fn fast_elu_matches_exp_m1() {
        let mut worst = 0f64;
        let mut x = -88.0f32;
        while x < 3.0 {
            let want = if x > 0.0 { x as f64 } else { (x as f64).exp_m1() };
            let got = elu(x) as f64;
            let rel = (got - want).abs() / want.abs().max(1e-30);
            worst = worst.max(rel);
            x += 0.00137;
        }
        assert!(worst < 4e-7, "worst relative error {worst:e}");
        assert_eq!(elu(0.0), 0.0);
        assert_eq!(elu(-1000.0), -1.0);
        assert_eq!(elu(2.5), 2.5);
    }
}
