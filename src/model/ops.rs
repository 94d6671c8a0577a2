//! candle custom ops for the network's hot paths, each with its own
//! backward: the whole Chebyshev convolution fused into one op, and the
//! constant node maps (pooling, unpooling).
//!
//! Why fused: a K = 6 Chebyshev chain written with candle's ops spends its
//! time in elementwise kernels and allocating large intermediates (see
//! `../shared/docs/CRATES.md`). Here the basis `T_0..T_{K-1}` is built in
//! one buffer, multiplied by the stacked weights in one `gemm`, and the
//! backward recomputes the basis (cheap sparse products) instead of keeping
//! it, and runs the Chebyshev recursion backwards (Clenshaw) for the input
//! gradient.

use super::sparse::{matmul, parallelism, Csr, Mat};
use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Result, Shape, Tensor};
use std::sync::Arc;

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

/// The fused Chebyshev convolution: `(x, weight, bias) -> out` with
/// `x: (batch, nodes, cin)`, `weight: (k * cin, cout)` (block `k` multiplies
/// `T_k`), `bias: (cout)`, `out: (batch, nodes, cout)`.
#[derive(Clone)]
pub struct ChebOp {
    /// The scaled Laplacian `L^` of the patch graph (symmetric).
    pub lap: Arc<Csr>,
    /// Chebyshev order K (number of basis terms).
    pub k: usize,
    /// Threads for the dense products.
    pub threads: usize,
}

impl ChebOp {
    /// The basis `[T_0 | T_1 | ... | T_{K-1}]` per node: `batch * nodes * k * cin`.
    pub fn basis(&self, x: &[f32], batch: usize, cin: usize) -> Vec<f32> {
        let (n, k) = (self.lap.rows(), self.k);
        let w = k * cin;
        let mut t = vec![0f32; batch * n * w];
        let mut scratch = vec![0f32; n * cin];
        for b in 0..batch {
            let tb = &mut t[b * n * w..(b + 1) * n * w];
            for i in 0..n {
                tb[i * w..i * w + cin].copy_from_slice(&x[(b * n + i) * cin..(b * n + i + 1) * cin]);
            }
            for kk in 1..k {
                let scale = if kk == 1 { 1.0 } else { 2.0 };
                self.lap.apply_strided(1, cin, &tb[(kk - 1) * cin..], w, 0, &mut scratch, cin, 0, scale);
                for i in 0..n {
                    let row = &mut tb[i * w..(i + 1) * w];
                    let s = &scratch[i * cin..(i + 1) * cin];
                    if kk == 1 {
                        row[cin..2 * cin].copy_from_slice(s);
                    } else {
                        let (lo, hi) = row.split_at_mut(kk * cin);
                        let prev2 = &lo[(kk - 2) * cin..(kk - 1) * cin];
                        for ((d, &a), &p) in hi[..cin].iter_mut().zip(s).zip(prev2) {
                            *d = a - p;
                        }
                    }
                }
            }
        }
        t
    }

    /// `dx = sum_k T_k(L^) g_k` for per-node gradients `g = [g_0 | ... |
    /// g_{K-1}]`, by Clenshaw's recurrence (L^ is symmetric, so each `T_k(L^)`
    /// is its own adjoint).
    pub fn basis_adjoint(&self, g: &[f32], batch: usize, cin: usize) -> Vec<f32> {
        let (n, k) = (self.lap.rows(), self.k);
        let w = k * cin;
        let mut dx = vec![0f32; batch * n * cin];
        let (mut y1, mut y2, mut lap_y) = (vec![0f32; n * cin], vec![0f32; n * cin], vec![0f32; n * cin]);
        for b in 0..batch {
            let gb = &g[b * n * w..(b + 1) * n * w];
            y1.fill(0.0);
            y2.fill(0.0);
            for kk in (1..k).rev() {
                self.lap.apply_strided(1, cin, &y1, cin, 0, &mut lap_y, cin, 0, 2.0);
                // y_k = g_k + 2 L^ y_{k+1} - y_{k+2}, written over y_{k+2}.
                for i in 0..n {
                    let gk = &gb[i * w + kk * cin..i * w + (kk + 1) * cin];
                    for c in 0..cin {
                        let j = i * cin + c;
                        y2[j] = gk[c] + lap_y[j] - y2[j];
                    }
                }
                std::mem::swap(&mut y1, &mut y2);
            }
            // dx = g_0 + L^ y_1 - y_2
            self.lap.apply_strided(1, cin, &y1, cin, 0, &mut lap_y, cin, 0, 1.0);
            let db = &mut dx[b * n * cin..(b + 1) * n * cin];
            for i in 0..n {
                let g0 = &gb[i * w..i * w + cin];
                for c in 0..cin {
                    let j = i * cin + c;
                    db[j] = g0[c] + lap_y[j] - y2[j];
                }
            }
        }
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
        let (batch, nodes, cin) = l1.shape().dims3()?;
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
        let t = self.basis(x, batch, cin);
        let mut out: Vec<f32> = bias.iter().copied().cycle().take(batch * nodes * cout).collect();
        matmul(Mat::new(&t, batch * nodes, kc), Mat::new(w, kc, cout), &mut out, true, parallelism(self.threads));
        Ok((CpuStorage::F32(out), Shape::from((batch, nodes, cout))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (batch, nodes, cin) = x.dims3()?;
        let (kc, cout) = w.dims2()?;
        let par = parallelism(self.threads);
        let t = with_data(x, |x| self.basis(x, batch, cin))?;
        let (dx, dw, db) = with_data(grad, |g| {
            with_data(w, |wd| {
                let m = batch * nodes;
                let mut dw = vec![0f32; kc * cout];
                matmul(Mat::new(&t, m, kc).t(), Mat::new(g, m, cout), &mut dw, false, par);
                let mut db = vec![0f32; cout];
                for row in g.chunks_exact(cout) {
                    db.iter_mut().zip(row).for_each(|(d, v)| *d += v);
                }
                let mut gt = vec![0f32; m * kc];
                matmul(Mat::new(g, m, cout), Mat::new(wd, kc, cout).t(), &mut gt, false, par);
                (self.basis_adjoint(&gt, batch, cin), dw, db)
            })
        })??;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (batch, nodes, cin), dev)?),
            Some(Tensor::from_vec(dw, (kc, cout), dev)?),
            Some(Tensor::from_vec(db, cout, dev)?),
        ))
    }
}

/// A constant linear map over the node axis, `(batch, nin, c) -> (batch,
/// nout, c)`: pooling and unpooling. Backward applies the transpose.
#[derive(Clone)]
pub struct NodeMap {
    /// `nout x nin`.
    pub map: Arc<Csr>,
    /// Its transpose, for the backward pass.
    pub transpose: Arc<Csr>,
}

impl NodeMap {
    /// The op for `map` (its transpose is built once here).
    pub fn new(map: Csr) -> Self {
        let transpose = Arc::new(map.transpose());
        Self { map: Arc::new(map), transpose }
    }
}

impl CustomOp1 for NodeMap {
    fn name(&self) -> &'static str {
        "node-map"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (batch, nodes, c) = l.shape().dims3()?;
        if nodes != self.map.cols() {
            candle_core::bail!("node-map: input has {nodes} nodes, the map takes {}", self.map.cols());
        }
        let out = self.map.apply(batch, c, slice(s, l, "x")?);
        Ok((CpuStorage::F32(out), Shape::from((batch, self.map.rows(), c))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let back = NodeMap { map: self.transpose.clone(), transpose: self.map.clone() };
        Ok(Some(grad.contiguous()?.apply_op1(back)?))
    }
}
