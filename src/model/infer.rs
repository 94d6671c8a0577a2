//! The encoder for inference only: the same network as [`super::Cosma::encode`]
//! without autograd and without candle tensors between the layers.
//!
//! Patches are independent, so a batch goes by blocks of 16 patches (`BLOCK`),
//! each block through the whole encoder (ChebConv, ELU, pool, ChebConv, ELU,
//! pool, linear) on one thread, in per-thread buffers that stay in L2.
//! The layer-by-layer path streams every intermediate of the whole batch
//! through memory (the basis of the second convolution alone is 47 MB for
//! 1,584 patches), allocates and zero-fills the outputs on every call and
//! page-faults them in; here each value is written once, into cache, and
//! each stage writes straight into the buffer the next one reads (the input
//! transpose into the first basis, each pooling into the next basis).
//!
//! Same arithmetic as the training path up to rounding: products are fused
//! multiply-adds where the CPU has them, and the ELU is [`elu_fast`].

use super::sparse::Csr;
use super::Cosma;
use candle_core::{Result, Tensor};
use std::cell::RefCell;

/// Patches per block: the biggest buffers of a block (the second layer's
/// basis, the first layer's output) then take about 0.6 MB, inside a
/// core's L2, and a batch still splits into enough blocks for the threads.
const BLOCK: usize = 16;

/// Fused multiply-add when `FMA` (compiled with the feature), else a
/// multiply and an add (`mul_add` without the instruction calls libm).
#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// ELU with alpha 1 for inference, `x` for `x > 0`, `e^x - 1` otherwise.
///
/// One polynomial instead of [`super::ops::elu`]'s two: `e^x - 1 = 2^n
/// (e^r - 1) + (2^n - 1)` with `r = x - n ln 2` in `[-ln2/2, ln2/2]` and
/// `e^r - 1 = r + r^2 q(r)`, which keeps full relative accuracy near 0
/// (where `n = 0` and no 1 is added and taken away). Relative error below
/// 4e-7 over `[-88, 0]`, tested against `exp_m1`. The training path keeps
/// its own ELU so that training results do not change.
#[inline(always)]
pub fn elu_fast<const FMA: bool>(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding 1.5 * 2^23 rounds to an integer, which then also sits in the
    // low mantissa bits (read as an integer without a float conversion).
    const SHIFTER: f32 = 12_582_912.0;
    let z = x.clamp(-87.0, 0.0);
    let shifted = madd::<FMA>(z, std::f32::consts::LOG2_E, SHIFTER);
    let n = shifted - SHIFTER;
    let r = madd::<FMA>(-n, LN2_HI, z);
    let r = madd::<FMA>(-n, LN2_LO, r);
    // q(r) = 1/2 + r/6 + ... + r^5/7!; the first omitted term of e^r - 1,
    // r^8/8!, is below 2e-8 of the result for |r| < ln2/2.
    let q = 1.0 / 5040.0;
    let q = madd::<FMA>(q, r, 1.0 / 720.0);
    let q = madd::<FMA>(q, r, 1.0 / 120.0);
    let q = madd::<FMA>(q, r, 1.0 / 24.0);
    let q = madd::<FMA>(q, r, 1.0 / 6.0);
    let q = madd::<FMA>(q, r, 0.5);
    let em1 = madd::<FMA>(r * r, q, r);
    let ni = shifted.to_bits() as i32 - SHIFTER.to_bits() as i32;
    let scale = f32::from_bits(((ni + 127).max(0) as u32) << 23);
    let neg = madd::<FMA>(scale, em1, scale - 1.0);
    if x > 0.0 {
        x
    } else {
        neg
    }
}

/// One Chebyshev convolution of the encoder, its weights as plain values.
struct Conv<'a> {
    lap: &'a Csr,
    k: usize,
    cin: usize,
    cout: usize,
    /// `(k * cin, cout)`, row-major.
    w: Vec<f32>,
    bias: Vec<f32>,
    elu: bool,
}

/// Everything a block needs, borrowed from the model for one call.
struct Plan<'a> {
    conv: [Conv<'a>; 2],
    pool: [&'a Csr; 2],
    /// Nodes per level.
    nodes: [usize; 3],
    /// `(latent, nodes[2] * channels)`, row-major (candle's `Linear`).
    lin_w: Vec<f32>,
    lin_b: Vec<f32>,
    latent: usize,
}

/// Buffers of one thread, grown to the largest block seen and never
/// cleared: every stage overwrites what it reads later.
#[derive(Default)]
struct Scratch {
    basis: Vec<f32>,
    out: Vec<f32>,
    pooled: Vec<f32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

fn grow(v: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if v.len() < len {
        v.resize(len, 0.0);
    }
    &mut v[..len]
}

fn values(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

impl Cosma {
    /// Patch latents for inference: `x` holds `batch` patches,
    /// `(batch, nodes, in_channels)` row-major like [`Cosma::encode`]'s
    /// input, and the result `batch * latent` values. Equal to
    /// [`Cosma::encode`] up to rounding, several times faster, with no
    /// gradient (see [`super::infer`]).
    pub fn encode_patches(&self, x: &[f32], batch: usize) -> Result<Vec<f32>> {
        self.encode_input(Input { data: x, batch, slots: self.nodes[0], order: None }, Kernels::Detect)
    }

    /// [`Cosma::encode_patches`] for patches in another node order, as
    /// stored: each patch is `slots * in_channels` values and the network's
    /// node `i` reads slot `order[i]` (as
    /// [`crate::semireg::PaddedLayout::network_map`] gives it). Saves
    /// reordering the whole batch into a second buffer first.
    pub fn encode_stored(&self, stored: &[f32], batch: usize, slots: usize, order: &[u32]) -> Result<Vec<f32>> {
        if order.len() != self.nodes[0] || order.iter().any(|&s| s as usize >= slots) {
            candle_core::bail!("encode_stored: the order must map {} nodes to slots below {slots}", self.nodes[0]);
        }
        self.encode_input(Input { data: stored, batch, slots, order: Some(order) }, Kernels::Detect)
    }

    fn encode_input(&self, x: Input, kernels: Kernels) -> Result<Vec<f32>> {
        let plan = self.plan()?;
        let per_patch = x.slots * plan.conv[0].cin;
        if x.data.len() != x.batch * per_patch {
            candle_core::bail!("encode_patches: {} values for {} patches of {per_patch}", x.data.len(), x.batch);
        }
        let mut z = vec![0f32; x.batch * plan.latent];
        let run = |(xb, zb): (&[f32], &mut [f32])| {
            let block = Input { data: xb, batch: xb.len() / per_patch, ..x };
            SCRATCH.with(|s| encode_block(&plan, &block, zb, &mut s.borrow_mut(), kernels))
        };
        if self.threads > 1 && x.batch > BLOCK {
            use rayon::prelude::*;
            x.data.par_chunks(BLOCK * per_patch).zip(z.par_chunks_mut(BLOCK * plan.latent)).for_each(run);
        } else {
            x.data.chunks(BLOCK * per_patch).zip(z.chunks_mut(BLOCK * plan.latent)).for_each(run);
        }
        Ok(z)
    }

    fn plan(&self) -> Result<Plan<'_>> {
        fn conv(c: &super::cheb_conv::ChebConv) -> Result<Conv<'_>> {
            let (w, b, op) = c.parts();
            let (kc, cout) = w.dims2()?;
            Ok(Conv { lap: &op.lap, k: op.k, cin: kc / op.k, cout, w: values(w)?, bias: values(b)?, elu: op.elu })
        }
        let lin_b = match self.enc_lin.bias() {
            Some(b) => values(b)?,
            None => vec![0.0; self.config.latent],
        };
        Ok(Plan {
            conv: [conv(&self.enc1)?, conv(&self.enc2)?],
            pool: [self.pool1.map(), self.pool2.map()],
            nodes: self.nodes,
            lin_w: values(self.enc_lin.weight())?,
            lin_b,
            latent: self.config.latent,
        })
    }
}

/// Patches as the encoder reads them.
#[derive(Clone, Copy)]
struct Input<'a> {
    /// `batch * slots * cin` values.
    data: &'a [f32],
    batch: usize,
    /// Node slots per patch.
    slots: usize,
    /// The slot of each network node; `None`: node `i` is slot `i`.
    order: Option<&'a [u32]>,
}

/// Which kernels run a block: those for the CPU, or (in tests) the portable ones.
#[derive(Clone, Copy, PartialEq)]
enum Kernels {
    Detect,
    #[cfg_attr(not(test), allow(dead_code))]
    Portable,
}

/// The patches of `x` to their latents (`z`: `(batch, latent)`).
fn encode_block(plan: &Plan, x: &Input, z: &mut [f32], s: &mut Scratch, kernels: Kernels) {
    #[cfg(target_arch = "x86_64")]
    if kernels == Kernels::Detect && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has the features `encode_block_avx2` is compiled for.
        unsafe { encode_block_avx2(plan, x, z, s) };
        return;
    }
    let _ = kernels;
    encode_block_impl::<false>(plan, x, z, s)
}

/// [`encode_block_impl`] compiled for AVX2 and FMA: the crate targets
/// baseline x86-64, whose SSE2 has half the vector width and no FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn encode_block_avx2(plan: &Plan, x: &Input, z: &mut [f32], s: &mut Scratch) {
    encode_block_impl::<true>(plan, x, z, s)
}

#[inline(always)]
fn encode_block_impl<const FMA: bool>(plan: &Plan, x: &Input, z: &mut [f32], s: &mut Scratch) {
    let b = x.batch;
    let [c0, c1] = &plan.conv;
    let [n0, n1, n2] = plan.nodes;
    let basis_len = (c0.k * n0 * c0.cin).max(c1.k * n1 * c1.cin) * b;
    let out_len = (n0 * c0.cout).max(n1 * c1.cout) * b;
    let basis = grow(&mut s.basis, basis_len);
    let out = grow(&mut s.out, out_len);
    let pooled = grow(&mut s.pooled, n2 * c1.cout * b);
    // Patch-major input (in slot order) to node-major T_0, `(n0, b, cin)`.
    // Element by element: `copy_from_slice` of a few values is a call to memcpy.
    let cin = c0.cin;
    for (p, patch) in x.data.chunks_exact(x.slots * cin).enumerate() {
        for i in 0..n0 {
            let slot = x.order.map_or(i, |o| o[i] as usize);
            let o = &mut basis[(i * b + p) * cin..(i * b + p + 1) * cin];
            o.iter_mut().zip(&patch[slot * cin..(slot + 1) * cin]).for_each(|(o, v)| *o = *v);
        }
    }
    conv::<FMA>(c0, basis, b, out);
    // The first pooling writes the second layer's T_0.
    sparse_rows::<FMA>(plan.pool[0], &out[..n0 * b * c0.cout], b * c0.cout, &mut basis[..n1 * b * c1.cin], 1.0, None);
    conv::<FMA>(c1, basis, b, out);
    sparse_rows::<FMA>(plan.pool[1], &out[..n1 * b * c1.cout], b * c1.cout, pooled, 1.0, None);
    linear::<FMA>(plan, pooled, b, z);
}

/// `out_i = scale * sum_j A_ij x_j - sub_i` over node rows of `width`
/// values. Each row goes by chunks of 32 values, then 8, then single
/// values, each chunk kept in registers through all of the row's entries
/// (the training kernel reads and writes the whole output row once per
/// entry; a plain loop over a short remainder did the same and was a
/// fifth of a block's time).
#[inline(always)]
fn sparse_rows<const FMA: bool>(a: &Csr, x: &[f32], width: usize, out: &mut [f32], scale: f32, sub: Option<&[f32]>) {
    for (i, o) in out.chunks_exact_mut(width).enumerate() {
        let (cols, vals) = a.row_parts(i);
        let sub = sub.map(|s| &s[i * width..(i + 1) * width]);
        let mut j = 0;
        while j + 32 <= width {
            row_chunk::<FMA, 32>(cols, vals, x, width, j, scale, sub, o);
            j += 32;
        }
        while j + 8 <= width {
            row_chunk::<FMA, 8>(cols, vals, x, width, j, scale, sub, o);
            j += 8;
        }
        while j < width {
            row_chunk::<FMA, 1>(cols, vals, x, width, j, scale, sub, o);
            j += 1;
        }
    }
}

/// Values `j..j + W` of one output row of [`sparse_rows`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn row_chunk<const FMA: bool, const W: usize>(
    cols: &[u32],
    vals: &[f32],
    x: &[f32],
    width: usize,
    j: usize,
    scale: f32,
    sub: Option<&[f32]>,
    o: &mut [f32],
) {
    let mut acc = [0f32; W];
    if let Some(s) = sub {
        for (a, s) in acc.iter_mut().zip(&s[j..j + W]) {
            *a = -s;
        }
    }
    for (&c, &v) in cols.iter().zip(vals) {
        let v = scale * v;
        let xs: &[f32; W] = x[c as usize * width + j..][..W].try_into().expect("chunk");
        for (a, &xv) in acc.iter_mut().zip(xs) {
            *a = madd::<FMA>(v, xv, *a);
        }
    }
    o[j..j + W].copy_from_slice(&acc);
}

/// One convolution on a block of `b` patches: `basis` holds `T_0` (the
/// layer's input, `(nodes, b, cin)`) and receives `T_1..T_{K-1}` after it;
/// `out` receives `act(sum_k T_k W_k + bias)`, `(nodes, b, cout)`.
#[inline(always)]
fn conv<const FMA: bool>(c: &Conv, basis: &mut [f32], b: usize, out: &mut [f32]) {
    let n = c.lap.rows();
    let (width, m) = (b * c.cin, n * b);
    let len = n * width;
    for kk in 1..c.k {
        let (done, rest) = basis.split_at_mut(kk * len);
        let prev = &done[(kk - 1) * len..];
        let (scale, sub) = if kk == 1 { (1.0, None) } else { (2.0, Some(&done[(kk - 2) * len..(kk - 1) * len])) };
        sparse_rows::<FMA>(c.lap, prev, width, &mut rest[..len], scale, sub);
    }
    let (t, out) = (&basis[..c.k * len], &mut out[..m * c.cout]);
    #[cfg(target_arch = "x86_64")]
    if FMA {
        // SAFETY: `FMA` is only set by `encode_block_avx2`, which runs after
        // checking that the CPU has AVX2 and FMA.
        unsafe {
            match c.cout {
                8 => return avx2::dense::<1, 8>(c, t, m, out),
                16 => return avx2::dense::<2, 4>(c, t, m, out),
                24 => return avx2::dense::<3, 2>(c, t, m, out),
                32 => return avx2::dense::<4, 2>(c, t, m, out),
                _ => {}
            }
        }
    }
    match c.cout {
        8 => dense::<FMA, 8, 4>(c, t, m, out),
        16 => dense::<FMA, 16, 4>(c, t, m, out),
        32 => dense::<FMA, 32, 2>(c, t, m, out),
        _ => dense_any::<FMA>(c, t, m, out),
    }
}

/// The dense products in AVX2 intrinsics: written as plain loops over
/// arrays of accumulators, LLVM split them into scalar FMAs and spilled
/// (it vectorises loops, not a row's 16 or 32 outputs held across a loop).
#[cfg(target_arch = "x86_64")]
pub(super) mod avx2 {
    use super::Conv;
    use std::arch::x86_64::*;

    /// `out = act(bias + sum_k T_k W_k)` for `8 * NV` output channels, `R`
    /// rows at a time (`R * NV` accumulators, enough to keep both FMA
    /// pipes busy; each weight vector loaded serves `R` rows).
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dense<const NV: usize, const R: usize>(c: &Conv, t: &[f32], m: usize, out: &mut [f32]) {
        let cout = 8 * NV;
        assert!(c.cout == cout && c.bias.len() == cout && c.w.len() == c.k * c.cin * cout);
        assert!(t.len() >= c.k * m * c.cin && out.len() == m * cout);
        let mut bias = [_mm256_setzero_ps(); NV];
        for (v, b) in bias.iter_mut().enumerate() {
            *b = _mm256_loadu_ps(c.bias.as_ptr().add(8 * v));
        }
        let mut r0 = 0;
        while r0 + R <= m {
            rows::<NV, R>(c, t, m, r0, &bias, out);
            r0 += R;
        }
        while r0 < m {
            rows::<NV, 1>(c, t, m, r0, &bias, out);
            r0 += 1;
        }
    }

    /// Rows `r0..r0 + R` of [`dense`]; the caller has checked the sizes.
    #[inline(always)]
    unsafe fn rows<const NV: usize, const R: usize>(
        c: &Conv,
        t: &[f32],
        m: usize,
        r0: usize,
        bias: &[__m256; NV],
        out: &mut [f32],
    ) {
        let (cin, cout) = (c.cin, 8 * NV);
        let mut acc = [*bias; R];
        for kk in 0..c.k {
            let tk = t.as_ptr().add(kk * m * cin + r0 * cin);
            let wk = c.w.as_ptr().add(kk * cin * cout);
            for ci in 0..cin {
                let mut w = [_mm256_setzero_ps(); NV];
                for (v, w) in w.iter_mut().enumerate() {
                    *w = _mm256_loadu_ps(wk.add(ci * cout + 8 * v));
                }
                for (r, acc) in acc.iter_mut().enumerate() {
                    let tv = _mm256_broadcast_ss(&*tk.add(r * cin + ci));
                    for (a, w) in acc.iter_mut().zip(&w) {
                        *a = _mm256_fmadd_ps(tv, *w, *a);
                    }
                }
            }
        }
        let o = out.as_mut_ptr().add(r0 * cout);
        for (r, acc) in acc.iter().enumerate() {
            for (v, &a) in acc.iter().enumerate() {
                let a = if c.elu { elu(a) } else { a };
                _mm256_storeu_ps(o.add(r * cout + 8 * v), a);
            }
        }
    }

    /// [`super::elu_fast`] on eight lanes, the same operations in the same
    /// order (so bit for bit the same values; a NaN stays a NaN).
    #[inline(always)]
    pub(in crate::model) unsafe fn elu(x: __m256) -> __m256 {
        let set = _mm256_set1_ps;
        let shifter = set(12_582_912.0);
        let z = _mm256_max_ps(set(-87.0), _mm256_min_ps(set(0.0), x));
        let shifted = _mm256_fmadd_ps(z, set(std::f32::consts::LOG2_E), shifter);
        let n = _mm256_sub_ps(shifted, shifter);
        let r = _mm256_fnmadd_ps(n, set(0.693_359_4), z);
        let r = _mm256_fnmadd_ps(n, set(-2.121_944_4e-4), r);
        let q = _mm256_fmadd_ps(set(1.0 / 5040.0), r, set(1.0 / 720.0));
        let q = _mm256_fmadd_ps(q, r, set(1.0 / 120.0));
        let q = _mm256_fmadd_ps(q, r, set(1.0 / 24.0));
        let q = _mm256_fmadd_ps(q, r, set(1.0 / 6.0));
        let q = _mm256_fmadd_ps(q, r, set(0.5));
        let em1 = _mm256_fmadd_ps(_mm256_mul_ps(r, r), q, r);
        let ni = _mm256_sub_epi32(_mm256_castps_si256(shifted), _mm256_castps_si256(shifter));
        let e = _mm256_max_epi32(_mm256_add_epi32(ni, _mm256_set1_epi32(127)), _mm256_setzero_si256());
        let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(e));
        let neg = _mm256_fmadd_ps(scale, em1, _mm256_sub_ps(scale, set(1.0)));
        _mm256_blendv_ps(neg, x, _mm256_cmp_ps::<_CMP_GT_OQ>(x, set(0.0)))
    }
}

/// `out = act(bias + sum_k T_k W_k)` for `C` output channels, `R` rows at a
/// time so each weight row loaded serves `R` rows and `R * C / 8`
/// accumulators are in flight; the ELU runs on the accumulators before the
/// one store. Far thinner products (`cin` = 3 or 16) than gemm is made for:
/// through gemm each of the K terms read and wrote the whole output again.
#[inline(always)]
fn dense<const FMA: bool, const C: usize, const R: usize>(c: &Conv, t: &[f32], m: usize, out: &mut [f32]) {
    let mut r0 = 0;
    while r0 + R <= m {
        dense_rows::<FMA, C, R>(c, t, m, r0, &mut out[r0 * C..(r0 + R) * C]);
        r0 += R;
    }
    while r0 < m {
        dense_rows::<FMA, C, 1>(c, t, m, r0, &mut out[r0 * C..(r0 + 1) * C]);
        r0 += 1;
    }
}

/// Rows `r0..r0 + R` of [`dense`].
#[inline(always)]
fn dense_rows<const FMA: bool, const C: usize, const R: usize>(
    c: &Conv,
    t: &[f32],
    m: usize,
    r0: usize,
    out: &mut [f32],
) {
    let (cin, len) = (c.cin, m * c.cin);
    let bias: &[f32; C] = c.bias[..C].try_into().expect("bias");
    let mut acc = [*bias; R];
    for kk in 0..c.k {
        let tk = &t[kk * len + r0 * cin..kk * len + (r0 + R) * cin];
        let wk = &c.w[kk * cin * C..(kk + 1) * cin * C];
        for (ci, wrow) in wk.chunks_exact(C).enumerate() {
            let wrow: &[f32; C] = wrow.try_into().expect("weight row");
            for (r, a) in acc.iter_mut().enumerate() {
                let tv = tk[r * cin + ci];
                for (a, &w) in a.iter_mut().zip(wrow) {
                    *a = madd::<FMA>(tv, w, *a);
                }
            }
        }
    }
    for (a, o) in acc.iter_mut().zip(out.chunks_exact_mut(C)) {
        if c.elu {
            a.iter_mut().for_each(|v| *v = elu_fast::<FMA>(*v));
        }
        o.copy_from_slice(a);
    }
}

/// [`dense`] for any number of output channels (architectures other than
/// the published one), one row at a time.
#[inline(always)]
fn dense_any<const FMA: bool>(c: &Conv, t: &[f32], m: usize, out: &mut [f32]) {
    let (cin, cout, len) = (c.cin, c.cout, m * c.cin);
    for (r, o) in out.chunks_exact_mut(cout).enumerate() {
        o.copy_from_slice(&c.bias);
        for kk in 0..c.k {
            for ci in 0..cin {
                let tv = t[kk * len + r * cin + ci];
                let wrow = &c.w[(kk * cin + ci) * cout..(kk * cin + ci + 1) * cout];
                for (a, &w) in o.iter_mut().zip(wrow) {
                    *a = madd::<FMA>(tv, w, *a);
                }
            }
        }
        if c.elu {
            o.iter_mut().for_each(|v| *v = elu_fast::<FMA>(*v));
        }
    }
}

/// The latent layer on the pooled block (`(nodes[2], b, channels)`):
/// `z_p = W h_p + bias` with `h_p` flattened node by node, as
/// [`Cosma::encode`] flattens it.
#[inline(always)]
fn linear<const FMA: bool>(plan: &Plan, h: &[f32], b: usize, z: &mut [f32]) {
    let ch = plan.conv[1].cout;
    let feats = plan.nodes[2] * ch;
    for (p, zp) in z.chunks_exact_mut(plan.latent).enumerate() {
        for ((zl, wl), &bl) in zp.iter_mut().zip(plan.lin_w.chunks_exact(feats)).zip(&plan.lin_b) {
            let mut acc = [0f32; 8];
            let mut tail = 0f32;
            for (i, wi) in wl.chunks_exact(ch).enumerate() {
                let hi = &h[(i * b + p) * ch..(i * b + p + 1) * ch];
                let (w8, h8) = (wi.chunks_exact(8), hi.chunks_exact(8));
                for (&w, &hv) in w8.remainder().iter().zip(h8.remainder()) {
                    tail = madd::<FMA>(w, hv, tail);
                }
                for (w, hv) in w8.zip(h8) {
                    for ((a, &w), &hv) in acc.iter_mut().zip(w).zip(hv) {
                        *a = madd::<FMA>(w, hv, *a);
                    }
                }
            }
            *zl = bl + acc.iter().sum::<f32>() + tail;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{ModelConfig, Params};
    use candle_core::Device;
    use candle_nn::VarMap;

    fn check_elu<const FMA: bool>() {
        let mut worst = 0f64;
        let mut x = -88.0f32;
        while x < 3.0 {
            let want = if x > 0.0 { x as f64 } else { (x as f64).exp_m1() };
            let got = elu_fast::<FMA>(x) as f64;
            worst = worst.max((got - want).abs() / want.abs().max(1e-30));
            x += 0.00137;
        }
        for x in [-1e-3f32, -1e-6, -1e-20, -0.3465, -0.3467] {
            let (want, got) = ((x as f64).exp_m1(), elu_fast::<FMA>(x) as f64);
            worst = worst.max((got - want).abs() / want.abs());
        }
        assert!(worst < 4e-7, "worst relative error {worst:e}");
        assert_eq!(elu_fast::<FMA>(0.0), 0.0);
        assert_eq!(elu_fast::<FMA>(-1000.0), -1.0);
        assert_eq!(elu_fast::<FMA>(2.5), 2.5);
    }

    #[test]
    fn fast_elu_matches_exp_m1() {
        check_elu::<false>();
        check_elu::<true>();
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn vector_elu_is_the_scalar_one() {
        use std::arch::x86_64::*;
        if !(std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")) {
            return;
        }
        let xs: Vec<f32> = (0..40_000).map(|i| -90.0 + i as f32 * 0.00231).chain([0.0, -0.0, 1e-30, -1e-30]).collect();
        for c in xs.chunks(8) {
            let mut lane = [0f32; 8];
            lane[..c.len()].copy_from_slice(c);
            let mut got = [0f32; 8];
            // SAFETY: the features were checked above.
            unsafe { _mm256_storeu_ps(got.as_mut_ptr(), avx2::elu(_mm256_loadu_ps(lane.as_ptr()))) };
            for (g, &x) in got.iter().zip(&lane) {
                assert_eq!(g.to_bits(), elu_fast::<true>(x).to_bits(), "elu({x})");
            }
        }
        // SAFETY: as above.
        let nan = unsafe {
            let mut o = [0f32; 8];
            _mm256_storeu_ps(o.as_mut_ptr(), avx2::elu(_mm256_set1_ps(f32::NAN)));
            o[0]
        };
        assert!(nan.is_nan());
    }

    /// The inference encoder against the candle layers (the reference:
    /// the training path, itself tested against dense forms).
    fn matches_candle(cfg: ModelConfig, batch: usize, threads: usize) {
        let vm = VarMap::new();
        let model = Cosma::new(cfg, &mut Params::new(&vm, 3, &Device::Cpu), threads).unwrap();
        // Trained-like biases: nonzero, so the bias path is checked too.
        for (name, v) in vm.data().lock().unwrap().iter() {
            if name.ends_with("bias") {
                let n = v.elem_count();
                let b: Vec<f32> = (0..n).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.02).collect();
                v.set(&Tensor::from_vec(b, n, &Device::Cpu).unwrap()).unwrap();
            }
        }
        let n = model.input_nodes() * cfg.in_channels;
        let x: Vec<f32> = (0..batch * n).map(|i| ((i * 37 % 101) as f32 / 50.0 - 1.0) * 0.8).collect();
        let want = model
            .encode(&Tensor::from_slice(&x, (batch, model.input_nodes(), cfg.in_channels), &Device::Cpu).unwrap())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let close = |got: &[f32]| {
            assert_eq!(got.len(), want.len());
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "latent {i}: {a} vs {b}");
            }
        };
        close(&model.encode_patches(&x, batch).unwrap());
        let input = Input { data: &x, batch, slots: model.input_nodes(), order: None };
        close(&model.encode_input(input, Kernels::Portable).unwrap());
        // The same patches stored reversed with a spare slot in front.
        let (nodes, c) = (model.input_nodes(), cfg.in_channels);
        let mut stored = vec![f32::NAN; batch * (nodes + 1) * c];
        for (p, patch) in x.chunks_exact(nodes * c).enumerate() {
            for (i, v) in patch.chunks_exact(c).enumerate() {
                let slot = p * (nodes + 1) + nodes - i;
                stored[slot * c..(slot + 1) * c].copy_from_slice(v);
            }
        }
        let order: Vec<u32> = (0..nodes as u32).map(|i| nodes as u32 - i).collect();
        close(&model.encode_stored(&stored, batch, nodes + 1, &order).unwrap());
        assert!(model.encode_stored(&stored, batch, nodes, &order).is_err());
        assert!(want.iter().any(|v| v.abs() > 1e-3), "a trivial reference");
    }

    #[test]
    fn matches_the_candle_encoder_for_the_papers_architecture() {
        // 37 patches: two full blocks and a partial one, on one and two threads.
        matches_candle(ModelConfig::default(), 37, 1);
        matches_candle(ModelConfig::default(), 37, 2);
        matches_candle(ModelConfig::default(), 3, 2);
    }

    #[test]
    fn matches_the_candle_encoder_for_other_channels() {
        // Channels 4 and 8, K = 3 at level 3: the generic dense kernel and
        // the 8-channel one; and 5 and 12 channels, K = 1.
        matches_candle(ModelConfig { level: 3, k: 3, channels: [4, 8], latent: 5, in_channels: 3 }, 20, 2);
        matches_candle(ModelConfig { level: 2, k: 1, channels: [5, 12], latent: 3, in_channels: 2 }, 5, 1);
        let vm = VarMap::new();
        let model = Cosma::new(ModelConfig::default(), &mut Params::new(&vm, 3, &Device::Cpu), 1).unwrap();
        assert!(model.encode_patches(&[0.0; 10], 1).is_err());
        assert!(model.encode_patches(&[], 0).unwrap().is_empty());
    }
}
