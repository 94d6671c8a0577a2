//! The network: the whole autoencoder, forward and backward, by blocks of
//! [`BLOCK`] patches, without candle between the layers. Training
//! ([`Engine`]) and inference ([`Inference`]: encoding, decoding,
//! reconstruction) run the same block functions: `encode_block` is the
//! encoder half, `decode_block` the decoder half.
//!
//! Why blocks: patches are independent, so a block of patches goes through
//! the whole network (and back) on one thread, in per-thread buffers that
//! stay in L2 and are reused from call to call, with the kernels of
//! [`super::kernels`]; layer by layer over a whole batch, every
//! intermediate (the basis of one layer alone is megabytes) would stream
//! through memory. [`super::Cosma`] owns the parameters; this module reads
//! the weights from it (for every training step; once for inference) and
//! hands back gradients under the same names and shapes, for the optimiser
//! in [`super::train`].
//!
//! Layout: node-major blocks `(nodes, patches, channels)`, so each sparse
//! product combines whole node rows of `patches * channels` values; a
//! Chebyshev basis is `K` such blocks one after another.
//!
//! Each convolution applies its polynomial on the cheaper side:
//!
//! - input side (`cout >= cin`, and always the first layer, which needs
//!   no input gradient): `T_k = T_k(L^) x` on `cin` channels, then one
//!   product of the `(rows, K * cin)` basis with the stacked weights;
//!   backward `dW = T^T g`, `dT_k = g W_k^T`, `dx = sum_k T_k(L^) dT_k`
//!   (Clenshaw; `L^` is symmetric).
//! - output side (`cout < cin`: 32 -> 16 and 16 -> 3): `Y_k = x W_k` in one
//!   product, then `out = sum_k T_k(L^) Y_k` by Clenshaw on `cout`
//!   channels; backward `G_k = T_k(L^) g`, `dW_k = x^T G_k`, `dx = sum_k
//!   G_k W_k^T` (one product with inner dimension `K * cout`). Same
//!   arithmetic, half the sparse work (or less) of the other side.
//!
//! And the decoder's unpooling to the top level followed by its output-side
//! convolution (dec1) does the products before unpooling, on the 78 coarse
//! nodes rather than the 276 fine ones: unpooling is linear over nodes,
//! the products mix channels, so they commute (`unpool_conv_forward`).
//! For inference, the decoder's linear layer, unpooling and first
//! convolution are one product (`Folded`).
//!
//! Determinism: each block writes its own loss and gradient buffer, and
//! the blocks are summed in block order after the parallel part, so a
//! step's result is the same bit for bit for any number of threads.

use super::kernels::{self, padded, Extra, Isa, Seg, Sub};
use super::patches::PatchData;
use super::profile::{timed, Kind};
use super::sparse::Csr;
use super::Cosma;
use candle_core::{Device, Result, Tensor};
use std::cell::RefCell;
use std::collections::HashMap;
use std::ops::Range;

/// Patches per block. A block's largest buffers (the output-side
/// products of the top level) then stay near the size of a core's L2, and
/// node rows are `BLOCK * channels` values wide, whole vectors even for
/// three channels.
pub const BLOCK: usize = 16;

/// A training step's blocks come in multiples of this (see
/// [`Engine::train_step`]).
const STEP_BLOCKS: usize = 4;

/// Where a convolution applies its Chebyshev polynomial (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Input,
    Output,
}

/// One convolution's shape and graph.
#[derive(Clone)]
struct ConvPlan {
    /// The variable prefix in the `VarMap` (`enc1`, ..., `out`).
    name: &'static str,
    lap: Csr,
    k: usize,
    cin: usize,
    cout: usize,
    elu: bool,
    side: Side,
}

impl ConvPlan {
    /// The plan of a layer; `first`: no input gradient is needed.
    fn new(name: &'static str, lap: &Csr, k: usize, cin: usize, cout: usize, elu: bool, first: bool) -> Self {
        // The input side costs `cin` channels of sparse work forward and
        // again backward (unless no input gradient is needed); the output
        // side `cout` channels both ways.
        let back = if first { 0 } else { 1 };
        let side = if k > 1 && 2 * cout < cin * (1 + back) { Side::Output } else { Side::Input };
        Self { name, lap: lap.clone(), k, cin, cout, elu, side }
    }

    fn nodes(&self) -> usize {
        self.lap.rows()
    }

    /// Values of the layer's input buffer for `b` patches: room for the
    /// whole basis on the input side.
    fn input_len(&self, b: usize) -> usize {
        let x = self.nodes() * b * self.cin;
        match self.side {
            Side::Input => self.k * x,
            Side::Output => x,
        }
    }

    /// Rows `F` and columns `N` of the weight gradient as accumulated
    /// (`F x padded(N)`): `(K * cin, cout)` on the input side, its
    /// transpose per term `(K * cout, cin)` on the output side.
    fn grad_shape(&self) -> (usize, usize) {
        match self.side {
            Side::Input => (self.k * self.cin, self.cout),
            Side::Output => (self.k * self.cout, self.cin),
        }
    }
}

/// The network's fixed structure, from the model once.
struct Plan {
    nodes: [usize; 3],
    cin0: usize,
    c2: usize,
    latent: usize,
    /// enc1, enc2, dec2, dec1, out.
    conv: [ConvPlan; 5],
    /// pool1, pool2, unpool2, unpool1, and their transposes (backward).
    maps: [Csr; 4],
    maps_t: [Csr; 4],
    grads: GradLayout,
}

/// Offsets of every gradient in a block's flat buffer.
struct GradLayout {
    /// Per convolution: (weight, bias) offsets.
    conv: [(usize, usize); 5],
    enc: (usize, usize),
    dec: (usize, usize),
    len: usize,
}

impl Plan {
    fn new(model: &Cosma) -> Result<Self> {
        let cfg = *model.config();
        let [c1, c2] = cfg.channels;
        let conv = |name: &'static str, layer: &super::cheb_conv::ChebConv, first: bool| -> Result<ConvPlan> {
            let (w, _, lap, k, elu) = layer.parts();
            let (kc, cout) = w.dims2()?;
            Ok(ConvPlan::new(name, lap, k, kc / k, cout, elu, first))
        };
        let conv = [
            conv("enc1", &model.enc1, true)?,
            conv("enc2", &model.enc2, false)?,
            conv("dec2", &model.dec2, false)?,
            conv("dec1", &model.dec1, false)?,
            conv("out", &model.out, false)?,
        ];
        let maps = [model.pool1.map(), model.pool2.map(), model.unpool2.map(), model.unpool1.map()].map(Csr::clone);
        let maps_t = [0, 1, 2, 3].map(|i| maps[i].transpose());
        let (nodes, latent) = (model.nodes, cfg.latent);
        let feats = nodes[2] * c2;
        let mut len = 0;
        let mut take = |n: usize| {
            let at = len;
            len += n;
            at
        };
        let conv_grads = [0, 1, 2, 3, 4].map(|i| {
            let (f, n) = conv[i].grad_shape();
            (take(f * padded(n)), take(conv[i].cout))
        });
        let enc = (take(feats * padded(latent)), take(latent));
        let dec = (take(feats * padded(latent)), take(feats));
        let grads = GradLayout { conv: conv_grads, enc, dec, len };
        debug_assert_eq!(conv[0].cout, c1);
        Ok(Self { nodes, cin0: cfg.in_channels, c2, latent, conv, maps, maps_t, grads })
    }
}

impl Plan {
    /// Convolution `i`'s weight and bias gradients in a block's buffer.
    fn conv_grads<'a>(&self, grads: &'a mut [f32], i: usize) -> (&'a mut [f32], &'a mut [f32]) {
        let (f, n) = self.conv[i].grad_shape();
        pair(grads, self.grads.conv[i].0, f * padded(n), self.conv[i].cout)
    }
}

/// A convolution's weights packed for the kernels (rows of `padded`
/// columns, zeros in the padding).
#[derive(Clone)]
struct ConvWeights {
    /// Input side: `W`, `(K * cin) x cout`. Output side: `[W_0 .. W_{K-1}]`
    /// side by side, `cin x (K * cout)`.
    fwd: Vec<f32>,
    /// Input side: `W_k^T` for each `k`, `cout x cin` each. Output side:
    /// the `W_k^T` stacked, `(K * cout) x cin`.
    bwd: Vec<f32>,
    /// Output side: each `W_k` alone, `cin x padded(cout)`, one after
    /// another (for products one term at a time); empty on the input side.
    terms: Vec<f32>,
    /// `padded(cout)` values; on the output side `padded(K * cout)`, zero
    /// beyond the first `cout` (the bias is added to `Y_0`).
    bias: Vec<f32>,
}

impl ConvWeights {
    /// Packs weight `(k * cin, cout)` and bias `(cout)`, row-major, for `c`.
    fn new(c: &ConvPlan, w: &[f32], b: &[f32]) -> Self {
        let (k, cin, cout) = (c.k, c.cin, c.cout);
        // w[(k * cin + i) * cout + o] multiplies input channel i of T_k.
        let at = |kk: usize, i: usize, o: usize| w[(kk * cin + i) * cout + o];
        let (fwd, bwd, terms) = match c.side {
            Side::Input => {
                let fwd = pack(k * cin, cout, |r, o| w[r * cout + o]);
                let bwd = (0..k).flat_map(|kk| pack(cout, cin, |o, i| at(kk, i, o))).collect();
                (fwd, bwd, Vec::new())
            }
            Side::Output => {
                let fwd = pack(cin, k * cout, |i, col| at(col / cout, i, col % cout));
                let bwd = pack(k * cout, cin, |row, i| at(row / cout, i, row % cout));
                let terms = (0..k).flat_map(|kk| pack(cin, cout, |i, o| at(kk, i, o))).collect();
                (fwd, bwd, terms)
            }
        };
        let bias = match c.side {
            Side::Input => pack(1, cout, |_, o| b[o]),
            Side::Output => pack(1, k * cout, |_, o| if o < cout { b[o] } else { 0.0 }),
        };
        Self { fwd, bwd, terms, bias }
    }
}

/// All weights for one step.
struct Weights {
    conv: [ConvWeights; 5],
    /// `W_enc^T`, `feats x latent`, and `W_enc`, `latent x feats`.
    enc_fwd: Vec<f32>,
    enc_bwd: Vec<f32>,
    enc_bias: Vec<f32>,
    /// `W_dec^T`, `latent x feats`, and `W_dec`, `feats x latent`.
    dec_fwd: Vec<f32>,
    dec_bwd: Vec<f32>,
    dec_bias: Vec<f32>,
}

/// `rows x padded(cols)` from `at(r, c)`.
fn pack(rows: usize, cols: usize, at: impl Fn(usize, usize) -> f32) -> Vec<f32> {
    let np = padded(cols);
    let mut v = vec![0f32; rows * np];
    for r in 0..rows {
        for c in 0..cols {
            v[r * np + c] = at(r, c);
        }
    }
    v
}

fn values(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

impl Weights {
    fn new(plan: &Plan, model: &Cosma) -> Result<Self> {
        let layers = [&model.enc1, &model.enc2, &model.dec2, &model.dec1, &model.out];
        let mut conv = Vec::with_capacity(5);
        for (c, layer) in plan.conv.iter().zip(layers) {
            let (w, b, ..) = layer.parts();
            conv.push(ConvWeights::new(c, &values(w)?, &values(b)?));
        }
        let conv: [ConvWeights; 5] = conv.try_into().map_err(|_| candle_core::Error::Msg("five layers".into()))?;
        let (latent, feats) = (plan.latent, plan.nodes[2] * plan.c2);
        let bias = |l: &candle_nn::Linear, n: usize| -> Result<Vec<f32>> {
            let b = match l.bias() {
                Some(b) => values(b)?,
                None => vec![0.0; n],
            };
            Ok(pack(1, n, |_, i| b[i]))
        };
        // candle's Linear: weight (out, in), y = x W^T + b.
        let enc = values(model.enc_lin.weight())?;
        let dec = values(model.dec_lin.weight())?;
        Ok(Self {
            conv,
            enc_fwd: pack(feats, latent, |f, l| enc[l * feats + f]),
            enc_bwd: pack(latent, feats, |l, f| enc[l * feats + f]),
            enc_bias: bias(&model.enc_lin, latent)?,
            dec_fwd: pack(latent, feats, |l, f| dec[f * latent + l]),
            dec_bwd: pack(feats, latent, |f, l| dec[f * latent + l]),
            dec_bias: bias(&model.dec_lin, feats)?,
        })
    }
}

/// One thread's buffers, grown to the largest block seen and never
/// cleared: every stage overwrites what a later one reads.
#[derive(Default)]
struct Work {
    /// Each convolution's input (with room for its basis on the input side).
    x: [Buf; 5],
    /// Outputs of enc1, enc2, dec2 (dec1 writes `x[4]`, out writes `pred`).
    h: [Buf; 3],
    pred: Buf,
    /// Loss weights, node-major `(nodes, patches)`.
    wnode: Buf,
    /// Pooled bottom level, the latents, the decoder's linear output
    /// (patch-major) and the same node-major.
    p2: Buf,
    z: Buf,
    lin: Buf,
    d0: Buf,
    /// Output-side products `Y` (forward).
    y: Buf,
    /// Terms of the backward (`dT_k` or `G_k`) and a recursion buffer.
    d: Buf,
    t: Buf,
    /// Gradients flowing back, ping-pong.
    ga: Buf,
    gb: Buf,
    dz: Buf,
}

thread_local! {
    static WORK: RefCell<Work> = RefCell::new(Work::default());
}

/// A buffer of `f32` that starts on a cache line. Node rows of `b * c`
/// values then start on lines too wherever `b * c` is a multiple of 16,
/// and no vector load of them straddles two lines (a large buffer from
/// the allocator starts 16 bytes past a line, and every other vector of
/// a row then does, which costs the sparse products about a fifth).
#[derive(Default)]
struct Buf(Vec<Line>);

/// Sixteen values on one 64-byte line.
#[derive(Clone, Copy, Default)]
#[repr(C, align(64))]
struct Line([f32; 16]);

impl std::ops::Deref for Buf {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        // SAFETY: a `Line` is 16 `f32` and no padding (64 bytes, aligned to 64).
        unsafe { std::slice::from_raw_parts(self.0.as_ptr().cast(), self.0.len() * 16) }
    }
}

impl std::ops::DerefMut for Buf {
    fn deref_mut(&mut self) -> &mut [f32] {
        // SAFETY: as in `deref`.
        unsafe { std::slice::from_raw_parts_mut(self.0.as_mut_ptr().cast(), self.0.len() * 16) }
    }
}

fn grow(v: &mut Buf, len: usize) -> &mut [f32] {
    let lines = len.div_ceil(16);
    if v.0.len() < lines {
        v.0.resize(lines, Line::default());
    }
    &mut v[..len]
}

/// Fills blocks `1..k` of `basis` (block 0 holds `x`, each block `len`
/// values of node rows `width` wide) with `T_k(L^) x`.
fn basis(isa: Isa, lap: &Csr, basis: &mut [f32], k: usize, len: usize, width: usize) {
    for kk in 1..k {
        let (done, rest) = basis.split_at_mut(kk * len);
        let prev = &done[(kk - 1) * len..];
        let (scale, sub) = if kk == 1 { (1.0, Sub::None) } else { (2.0, Sub::Other(&done[(kk - 2) * len..])) };
        kernels::spmm(isa, lap, prev, width, &mut rest[..len], scale, Extra { sub, ..Extra::NONE });
    }
}

/// `out = act(sum_k T_k(L^) u_k)` by Clenshaw's recurrence, `b_k = u_k +
/// 2 L^ b_{k+1} - b_{k+2}`, `out = u_0 + L^ b_1 - b_2`, for `u` the `k`
/// terms as blocks of `len` values (node rows `width` wide) one after
/// another. The last term's block is overwritten (it serves as one of the
/// two recursion buffers, `t` as the other). `elu` needs `k > 1`.
#[allow(clippy::too_many_arguments)]
fn clenshaw(isa: Isa, lap: &Csr, u: &mut [f32], k: usize, width: usize, out: &mut [f32], t: &mut Buf, elu: bool) {
    let len = lap.rows() * width;
    let out = &mut out[..len];
    let last = Extra { elu, ..Extra::NONE };
    if k == 1 {
        // Only the input side's backward gets here (the output side needs K > 1).
        assert!(!elu, "clenshaw: an ELU needs a sparse product to ride on");
        out.copy_from_slice(&u[..len]);
        return;
    }
    let (terms, older) = u[..k * len].split_at_mut((k - 1) * len);
    if k == 2 {
        kernels::spmm(isa, lap, older, width, out, 1.0, Extra { add: &terms[..len], ..last });
        return;
    }
    let newer = grow(t, len);
    let term = |kk: usize| &terms[kk * len..(kk + 1) * len];
    kernels::spmm(isa, lap, older, width, newer, 2.0, Extra { add: term(k - 2), ..Extra::NONE });
    let (mut newer, mut older) = (newer, older);
    for kk in (1..k - 2).rev() {
        // b_kk over b_{kk+2}: each row reads only its own old value.
        kernels::spmm(isa, lap, newer, width, older, 2.0, Extra { sub: Sub::InPlace, add: term(kk), ..Extra::NONE });
        std::mem::swap(&mut newer, &mut older);
    }
    kernels::spmm(isa, lap, newer, width, out, 1.0, Extra { sub: Sub::Other(older), add: term(0), elu, ..Extra::NONE });
}

/// Scratch a convolution borrows from [`Work`].
struct Scratch<'a> {
    y: &'a mut Buf,
    d: &'a mut Buf,
    t: &'a mut Buf,
}

fn scratch<'a>(y: &'a mut Buf, d: &'a mut Buf, t: &'a mut Buf) -> Scratch<'a> {
    Scratch { y, d, t }
}

/// Forward of one convolution on `b` patches: `x` holds the input (block 0
/// of the basis on the input side, whose other blocks are filled here);
/// `out` receives the activations `(nodes, b, cout)`.
fn conv_forward(isa: Isa, c: &ConvPlan, w: &ConvWeights, b: usize, x: &mut [f32], s: Scratch, out: &mut [f32]) {
    let rows = c.nodes() * b;
    let out = &mut out[..rows * c.cout];
    match c.side {
        Side::Input => {
            let len = rows * c.cin;
            timed(Kind::Laplacian, || basis(isa, &c.lap, x, c.k, len, b * c.cin));
            let t = Seg::blocks(&x[..c.k * len], c.k, rows, c.cin);
            timed(Kind::Dense, || kernels::dense(isa, t, rows, &w.fwd, c.cout, out, Some(&w.bias), c.elu));
        }
        Side::Output => {
            // Y_k = x W_k as K blocks (the bias rides on Y_0), then Clenshaw.
            let kc = c.k * c.cout;
            let y = grow(s.y, rows * kc);
            let xs = Seg::rows(&x[..rows * c.cin], c.cin);
            let bias = Some(&w.bias[..]);
            timed(Kind::Dense, || kernels::dense_split(isa, xs, rows, &w.fwd, kc, c.cout, y, bias, false));
            timed(Kind::Laplacian, || clenshaw(isa, &c.lap, y, c.k, b * c.cout, out, s.t, c.elu));
        }
    }
}

/// Backward of one convolution: `g` is the gradient at its pre-activation
/// `(nodes, b, cout)`, `x` its input as the forward left it; adds the
/// weight and bias gradients and writes the input gradient to `dx` if asked.
#[allow(clippy::too_many_arguments)]
fn conv_backward(
    isa: Isa,
    c: &ConvPlan,
    w: &ConvWeights,
    b: usize,
    x: &[f32],
    g: &[f32],
    s: Scratch,
    dx: Option<&mut [f32]>,
    dw: &mut [f32],
    db: &mut [f32],
) {
    let rows = c.nodes() * b;
    let g = &g[..rows * c.cout];
    kernels::col_sums(isa, g, c.cout, db);
    match c.side {
        Side::Input => {
            let len = rows * c.cin;
            let t = Seg::blocks(&x[..c.k * len], c.k, rows, c.cin);
            timed(Kind::Dense, || kernels::at_b(isa, t, rows, g, c.cout, dw));
            let Some(dx) = dx else { return };
            let d = grow(s.d, c.k * len);
            let wt = c.cout * padded(c.cin);
            timed(Kind::Dense, || {
                for (kk, dk) in d.chunks_exact_mut(len).enumerate() {
                    let wk = &w.bwd[kk * wt..(kk + 1) * wt];
                    kernels::dense(isa, Seg::rows(g, c.cout), rows, wk, c.cin, dk, None, false);
                }
            });
            timed(Kind::Laplacian, || clenshaw(isa, &c.lap, d, c.k, b * c.cin, dx, s.t, false));
        }
        Side::Output => {
            let len = rows * c.cout;
            let d = grow(s.d, c.k * len);
            d[..len].copy_from_slice(g);
            timed(Kind::Laplacian, || basis(isa, &c.lap, d, c.k, len, b * c.cout));
            let terms = Seg::blocks(d, c.k, rows, c.cout);
            let xs = &x[..rows * c.cin];
            timed(Kind::Dense, || kernels::at_b(isa, terms, rows, xs, c.cin, dw));
            if let Some(dx) = dx {
                let dx = &mut dx[..rows * c.cin];
                timed(Kind::Dense, || kernels::dense(isa, terms, rows, &w.bwd, c.cin, dx, None, false));
            }
        }
    }
}

/// Unpooling followed by an output-side convolution (dec1: unpool to the
/// top level, then 32 -> 16), on the coarse side of the unpooling where it
/// can be: unpooling is linear over nodes and the products mix channels,
/// so `Y_k = U h W_k = U (h W_k)`, and the product runs on the 78 coarse
/// nodes instead of the 276 fine ones (the bias rides on `Y_0`: each row of
/// `U` sums to one). `h`: `(coarse nodes, b, cin)`; `out`: the activations
/// on the fine level.
///
/// Clenshaw's recurrence as in [`clenshaw`], each term made just before
/// the step that adds it: `Y_k` on the coarse nodes (one term's product),
/// unpooled inside the step (a second sparse product of the step), so no
/// fine term is stored, and `out` serves as one of the two recursion
/// buffers. The block's buffers then stay within L2 (all `K` terms on the
/// fine level, or even on the coarse one, would not).
#[allow(clippy::too_many_arguments)]
fn unpool_conv_forward(
    isa: Isa,
    c: &ConvPlan,
    w: &ConvWeights,
    u: &Csr,
    b: usize,
    h: &[f32],
    s: Scratch,
    out: &mut [f32],
) {
    let (coarse, fine) = (u.cols() * b, c.nodes() * b);
    let (len, width, k, lap) = (fine * c.cout, b * c.cout, c.k, &c.lap);
    let hs = Seg::rows(&h[..coarse * c.cin], c.cin);
    let wt = c.cin * padded(c.cout);
    // The bias is Y_0's (the first `padded(cout)` values of `w.bias`, zero
    // beyond `cout`).
    let bias = &w.bias[..padded(c.cout)];
    let y = |kk: usize, yk: &mut [f32]| {
        let wk = &w.terms[kk * wt..(kk + 1) * wt];
        let bias = (kk == 0).then_some(bias);
        timed(Kind::Dense, || kernels::dense(isa, hs, coarse, wk, c.cout, yk, bias, false));
    };
    let yk = grow(s.d, coarse * c.cout);
    let out = &mut out[..len];
    let spare = grow(s.y, len);
    let last = Extra { elu: c.elu, ..Extra::NONE };
    // b_j sits in `p` when K - 1 - j is even, in `q` otherwise, and the
    // last step overwrites b_2 in place: `out` is b_2's buffer (for K = 2,
    // the buffer the only step writes).
    let (p, q): (&mut [f32], &mut [f32]) = if k % 2 == 1 { (out, spare) } else { (spare, out) };
    // The output side has K > 1 (see `ConvPlan::new`).
    y(k - 1, yk);
    timed(Kind::Pool, || kernels::spmm(isa, u, yk, width, p, 1.0, Extra::NONE));
    y(k - 2, yk);
    if k == 2 {
        let step = Extra { product: Some((u, &*yk)), ..last };
        timed(Kind::Laplacian, || kernels::spmm(isa, lap, p, width, q, 1.0, step));
        return;
    }
    let step = Extra { product: Some((u, &*yk)), ..Extra::NONE };
    timed(Kind::Laplacian, || kernels::spmm(isa, lap, p, width, q, 2.0, step));
    let (mut newer, mut older) = (q, p);
    for kk in (0..k - 2).rev() {
        y(kk, yk);
        // b_kk over b_{kk+2}: each row reads only its own old value.
        let (scale, end) = if kk == 0 { (1.0, last) } else { (2.0, Extra::NONE) };
        let step = Extra { sub: Sub::InPlace, product: Some((u, &*yk)), ..end };
        timed(Kind::Laplacian, || kernels::spmm(isa, lap, newer, width, older, scale, step));
        std::mem::swap(&mut newer, &mut older);
    }
}

/// Backward of [`unpool_conv_forward`]: `g` holds the gradient at the
/// pre-activation on the fine level and receives the gradient of `h`
/// (the coarse input); with `P_k = U^T T_k(L^) g`, `dW_k = h^T P_k` and
/// `dh = sum_k P_k W_k^T`, all on the coarse nodes. `ut` is `U^T`.
#[allow(clippy::too_many_arguments)]
fn unpool_conv_backward(
    isa: Isa,
    c: &ConvPlan,
    w: &ConvWeights,
    ut: &Csr,
    b: usize,
    h: &[f32],
    g: &mut [f32],
    s: Scratch,
    dw: &mut [f32],
    db: &mut [f32],
) {
    let (coarse, fine) = (ut.rows() * b, c.nodes() * b);
    let len = fine * c.cout;
    kernels::col_sums(isa, &g[..len], c.cout, db);
    let d = grow(s.d, c.k * len);
    d[..len].copy_from_slice(&g[..len]);
    timed(Kind::Laplacian, || basis(isa, &c.lap, d, c.k, len, b * c.cout));
    let p = grow(s.y, c.k * coarse * c.cout);
    timed(Kind::Pool, || {
        for (dk, pk) in d.chunks_exact(len).zip(p.chunks_exact_mut(coarse * c.cout)) {
            kernels::spmm(isa, ut, dk, b * c.cout, pk, 1.0, Extra::NONE);
        }
    });
    let terms = Seg::blocks(p, c.k, coarse, c.cout);
    let hs = &h[..coarse * c.cin];
    let dh = &mut g[..coarse * c.cin];
    timed(Kind::Dense, || {
        kernels::at_b(isa, terms, coarse, hs, c.cin, dw);
        kernels::dense(isa, terms, coarse, &w.bwd, c.cin, dh, None, false);
    });
}

/// `(patches, nodes * c)` patch-major to `(nodes, patches, c)` node-major.
fn to_node_major(src: &[f32], nodes: usize, b: usize, c: usize, dst: &mut [f32]) {
    for p in 0..b {
        for i in 0..nodes {
            let s = &src[(p * nodes + i) * c..(p * nodes + i + 1) * c];
            let d = &mut dst[(i * b + p) * c..(i * b + p + 1) * c];
            d.iter_mut().zip(s).for_each(|(d, &s)| *d = s);
        }
    }
}

/// Patches as the engine reads them: `slots * in_channels` values per
/// patch, patch after patch, network node `i` at slot `order[i]` (so a
/// timestep in its stored layout is read in place, without reordering it
/// into a second buffer first).
#[derive(Clone, Copy)]
pub struct Patches<'a> {
    /// `patches x slots x channels` values, patch-major.
    pub data: &'a [f32],
    /// Node slots per patch.
    pub slots: usize,
    /// The slot of each network node; `None`: node `i` is slot `i`.
    pub order: Option<&'a [u32]>,
}

impl<'a> Patches<'a> {
    /// Patches in network order, as [`PatchData::inputs`] holds them.
    pub fn network_order(data: &'a PatchData) -> Self {
        Self { data: data.inputs(), slots: data.nodes(), order: None }
    }
}

/// Everything a block reads, shared by the threads.
#[derive(Clone, Copy)]
struct Ctx<'a> {
    isa: Isa,
    plan: &'a Plan,
    w: &'a Weights,
    input: Patches<'a>,
}

/// The encoder half on the patches `idx`: the latents are left in `wk.z`,
/// every activation the backward needs in `wk` (the input node-major in
/// block 0 of `wk.x[0]`).
fn encode_block(cx: Ctx, idx: &[usize], wk: &mut Work) {
    let (isa, plan, w) = (cx.isa, cx.plan, cx.w);
    let b = idx.len();
    let [n0, n1, n2] = plan.nodes;
    let (cin0, c2, latent) = (plan.cin0, plan.c2, plan.latent);
    let c1 = plan.conv[0].cout;
    let Work { x, h, p2, z, y, d, t, .. } = wk;
    let [x0, x1, ..] = x;
    let [h0, h1, _] = h;
    let (x0, x1) = (grow(x0, plan.conv[0].input_len(b)), grow(x1, plan.conv[1].input_len(b)));
    // Patch-major input (in slot order) to node-major, element by element
    // (`copy_from_slice` of three values is a call to memcpy).
    let Patches { data, slots, order } = cx.input;
    for (p, &id) in idx.iter().enumerate() {
        let patch = &data[id * slots * cin0..(id + 1) * slots * cin0];
        for i in 0..n0 {
            let s = order.map_or(i, |o| o[i] as usize);
            let dst = &mut x0[(i * b + p) * cin0..(i * b + p + 1) * cin0];
            dst.iter_mut().zip(&patch[s * cin0..(s + 1) * cin0]).for_each(|(d, &v)| *d = v);
        }
    }
    let [m_pool1, m_pool2, ..] = &plan.maps;
    let (h0, h1) = (grow(h0, n0 * b * c1), grow(h1, n1 * b * c2));
    conv_forward(isa, &plan.conv[0], &w.conv[0], b, x0, scratch(y, d, t), h0);
    timed(Kind::Pool, || kernels::spmm(isa, m_pool1, h0, b * c1, x1, 1.0, Extra::NONE));
    conv_forward(isa, &plan.conv[1], &w.conv[1], b, x1, scratch(y, d, t), h1);
    let p2 = grow(p2, n2 * b * c2);
    timed(Kind::Pool, || kernels::spmm(isa, m_pool2, h1, b * c2, p2, 1.0, Extra::NONE));
    let z = grow(z, b * latent);
    timed(Kind::Dense, || {
        let pooled = Seg { data: p2, segs: n2, width: c2, seg_stride: b * c2 };
        kernels::dense(isa, pooled, b, &w.enc_fwd, latent, z, Some(&w.enc_bias), false);
    });
}

/// The decoder half of training on the `b` latents in `wk.z`, layer by
/// layer: the reconstruction is left in `wk.pred`, every activation the
/// backward needs in `wk`.
fn decode_block(isa: Isa, plan: &Plan, w: &Weights, b: usize, wk: &mut Work) {
    let [_, n1, n2] = plan.nodes;
    let (c2, latent) = (plan.c2, plan.latent);
    let feats = n2 * c2;
    let Work { x, h, z, lin, d0, y, d, t, .. } = wk;
    let x2 = grow(&mut x[2], plan.conv[2].input_len(b));
    let (lin, d0) = (grow(lin, b * feats), grow(d0, feats * b));
    timed(Kind::Dense, || {
        kernels::dense(isa, Seg::rows(&z[..b * latent], latent), b, &w.dec_fwd, feats, lin, Some(&w.dec_bias), false)
    });
    to_node_major(lin, n2, b, c2, d0);
    timed(Kind::Pool, || kernels::spmm(isa, &plan.maps[2], d0, b * c2, x2, 1.0, Extra::NONE));
    let h2 = grow(&mut h[2], n1 * b * c2);
    conv_forward(isa, &plan.conv[2], &w.conv[2], b, x2, scratch(y, d, t), h2);
    decode_tail(isa, plan, w, b, wk);
}

/// The decoder for inference on the `b` latents in `wk.z`: the decoder's
/// linear layer, unpooling and the first convolution are affine in the
/// latent up to its ELU, so they are one product with [`Folded`]; the rest
/// as in training. The reconstruction is left in `wk.pred`.
fn decode_folded(isa: Isa, plan: &Plan, w: &Weights, f: &Folded, b: usize, wk: &mut Work) {
    let (n1, c2, latent) = (plan.nodes[1], plan.c2, plan.latent);
    let h2 = grow(&mut wk.h[2], n1 * b * c2);
    let z = Seg::rows(&wk.z[..b * latent], latent);
    // Columns are (node, channel): blocks of `c2` give the node-major layout.
    timed(Kind::Dense, || kernels::dense_split(isa, z, b, &f.fwd, n1 * c2, c2, h2, Some(&f.bias), plan.conv[2].elu));
    decode_tail(isa, plan, w, b, wk);
}

/// The decoder from the activations of its first convolution (`wk.h[2]`)
/// to the reconstruction (`wk.pred`).
fn decode_tail(isa: Isa, plan: &Plan, w: &Weights, b: usize, wk: &mut Work) {
    let (n0, c2, cin0) = (plan.nodes[0], plan.c2, plan.cin0);
    let Work { x, h, pred, y, d, t, .. } = wk;
    let [_, _, _, x3, x4] = x;
    let (cv3, cv4) = (&plan.conv[3], &plan.conv[4]);
    let (x3, x4) = (grow(x3, cv3.input_len(b)), grow(x4, cv4.input_len(b)));
    let h2 = &h[2];
    if cv3.side == Side::Output {
        unpool_conv_forward(isa, cv3, &w.conv[3], &plan.maps[3], b, h2, scratch(y, d, t), x4);
    } else {
        timed(Kind::Pool, || kernels::spmm(isa, &plan.maps[3], h2, b * c2, x3, 1.0, Extra::NONE));
        conv_forward(isa, cv3, &w.conv[3], b, x3, scratch(y, d, t), x4);
    }
    let pred = grow(pred, n0 * b * cin0);
    conv_forward(isa, cv4, &w.conv[4], b, x4, scratch(y, d, t), pred);
}

/// The forward pass of training on the patches `idx`, with their loss
/// weights node-major in `wk.wnode`; the reconstruction is left in
/// `wk.pred`, every activation the backward needs in `wk`.
fn forward_block(cx: Ctx, weights: &[f32], idx: &[usize], wk: &mut Work) {
    let (n0, b) = (cx.plan.nodes[0], idx.len());
    let ws = grow(&mut wk.wnode, n0 * b);
    for (p, &id) in idx.iter().enumerate() {
        for (i, &v) in weights[id * n0..(id + 1) * n0].iter().enumerate() {
            ws[i * b + p] = v;
        }
    }
    encode_block(cx, idx, wk);
    decode_block(cx.isa, cx.plan, cx.w, b, wk);
}

/// `b` patches node-major `(nodes, b, c)` to patch-major rows of `dst`.
fn to_patch_major(src: &[f32], nodes: usize, b: usize, c: usize, dst: &mut [f32]) {
    if c == 3 {
        return to_patch_major_of::<3>(src, nodes, b, dst);
    }
    for (i, node) in src[..nodes * b * c].chunks_exact(b * c).enumerate() {
        for (p, v) in node.chunks_exact(c).enumerate() {
            dst[(p * nodes + i) * c..(p * nodes + i + 1) * c].copy_from_slice(v);
        }
    }
}

/// [`to_patch_major`] for `C` channels known when compiled (positions):
/// each node's values are then a few moves, not a call to memcpy.
fn to_patch_major_of<const C: usize>(src: &[f32], nodes: usize, b: usize, dst: &mut [f32]) {
    for (i, node) in src[..nodes * b * C].chunks_exact(b * C).enumerate() {
        for (p, v) in node.chunks_exact(C).enumerate() {
            dst[(p * nodes + i) * C..][..C].copy_from_slice(v);
        }
    }
}

/// The block's weighted squared error `sum w (pred - x)^2` (in f64), and
/// with `grad = Some(scale)` its gradient `scale * 2 w (pred - x)` into
/// `wk.ga` (`scale`: one over the batch's entry count, as the mean takes).
fn loss_block(plan: &Plan, b: usize, wk: &mut Work, grad: Option<f32>) -> f64 {
    let (n0, c) = (plan.nodes[0], plan.cin0);
    let len = n0 * b * c;
    let (pred, target, w) = (&wk.pred[..len], &wk.x[0][..len], &wk.wnode[..n0 * b]);
    let mut sum = 0f64;
    match grad {
        Some(scale) => {
            let ga = grow(&mut wk.ga, len);
            for (((g, p), t), &w) in ga.chunks_exact_mut(c).zip(pred.chunks_exact(c)).zip(target.chunks_exact(c)).zip(w)
            {
                for ((g, p), t) in g.iter_mut().zip(p).zip(t) {
                    let d = p - t;
                    sum += (d * d * w) as f64;
                    *g = 2.0 * scale * w * d;
                }
            }
        }
        None => {
            for ((p, t), &w) in pred.chunks_exact(c).zip(target.chunks_exact(c)).zip(w) {
                sum += p.iter().zip(t).map(|(p, t)| ((p - t) * (p - t) * w) as f64).sum::<f64>();
            }
        }
    }
    sum
}

/// A layer's weight and bias gradients: `wl` values at `at`, then `bl`
/// ([`GradLayout`] puts a layer's two side by side).
fn pair(grads: &mut [f32], at: usize, wl: usize, bl: usize) -> (&mut [f32], &mut [f32]) {
    let (w, rest) = grads[at..].split_at_mut(wl);
    (w, &mut rest[..bl])
}

/// The backward pass of the block [`forward_block`] and [`loss_block`]
/// (with a gradient) just ran; adds every parameter gradient to `grads`.
fn backward_block(isa: Isa, plan: &Plan, w: &Weights, b: usize, wk: &mut Work, grads: &mut [f32]) {
    let [n0, n1, n2] = plan.nodes;
    let (c2, latent) = (plan.c2, plan.latent);
    let c1 = plan.conv[0].cout;
    let feats = n2 * c2;
    let gmax = plan.conv.iter().map(|c| c.nodes() * c.cin.max(c.cout)).max().unwrap_or(0).max(feats) * b;
    let Work { x, h, p2, z, y, d, t, ga, gb, dz, .. } = wk;
    let (ga, gb) = (grow(ga, gmax), grow(gb, gmax));
    let dz = grow(dz, b * latent);
    macro_rules! scratch {
        () => {
            Scratch { y: &mut *y, d: &mut *d, t: &mut *t }
        };
    }
    let [x0, x1, x2, x3, x4] = x;
    let [h0, h1, h2] = h;
    let [m_pool1, m_pool2, m_unpool2, m_unpool1] = &plan.maps_t;
    let [cv0, cv1, cv2, cv3, cv4] = &plan.conv;
    let [w0, w1, w2, w3, w4] = &w.conv;
    let lay = &plan.grads;
    // out (no activation): g = dL/dpred, already in ga.
    let (dw, db) = plan.conv_grads(grads, 4);
    conv_backward(isa, cv4, w4, b, x4, ga, scratch!(), Some(gb), dw, db);
    kernels::elu_grad(isa, &mut gb[..n0 * b * c1], x4);
    let (dw, db) = plan.conv_grads(grads, 3);
    if cv3.side == Side::Output {
        unpool_conv_backward(isa, cv3, w3, m_unpool1, b, h2, gb, scratch!(), dw, db);
    } else {
        conv_backward(isa, cv3, w3, b, x3, gb, scratch!(), Some(ga), dw, db);
        timed(Kind::Pool, || kernels::spmm(isa, m_unpool1, ga, b * c2, gb, 1.0, Extra::NONE));
    }
    kernels::elu_grad(isa, &mut gb[..n1 * b * c2], h2);
    let (dw, db) = plan.conv_grads(grads, 2);
    conv_backward(isa, cv2, w2, b, x2, gb, scratch!(), Some(ga), dw, db);
    timed(Kind::Pool, || kernels::spmm(isa, m_unpool2, ga, b * c2, gb, 1.0, Extra::NONE));
    // gb: the gradient of the decoder's linear output, node-major.
    {
        let dy = Seg { data: &gb[..n2 * b * c2], segs: n2, width: c2, seg_stride: b * c2 };
        let (dw, db) = pair(grads, lay.dec.0, feats * padded(latent), feats);
        for (i, row) in gb[..n2 * b * c2].chunks_exact(b * c2).enumerate() {
            for pr in row.chunks_exact(c2) {
                db[i * c2..(i + 1) * c2].iter_mut().zip(pr).for_each(|(d, &v)| *d += v);
            }
        }
        timed(Kind::Dense, || {
            kernels::at_b(isa, dy, b, z, latent, dw);
            kernels::dense(isa, dy, b, &w.dec_bwd, latent, dz, None, false);
        });
        let (dw, db) = pair(grads, lay.enc.0, feats * padded(latent), latent);
        kernels::col_sums(isa, dz, latent, db);
        let pooled = Seg { data: &p2[..n2 * b * c2], segs: n2, width: c2, seg_stride: b * c2 };
        timed(Kind::Dense, || {
            kernels::at_b(isa, pooled, b, dz, latent, dw);
            kernels::dense(isa, Seg::rows(dz, latent), b, &w.enc_bwd, feats, &mut ga[..b * feats], None, false);
        });
        to_node_major(&ga[..b * feats], n2, b, c2, gb);
    }
    timed(Kind::Pool, || kernels::spmm(isa, m_pool2, gb, b * c2, ga, 1.0, Extra::NONE));
    kernels::elu_grad(isa, &mut ga[..n1 * b * c2], h1);
    let (dw, db) = plan.conv_grads(grads, 1);
    conv_backward(isa, cv1, w1, b, x1, ga, scratch!(), Some(gb), dw, db);
    timed(Kind::Pool, || kernels::spmm(isa, m_pool1, gb, b * c1, ga, 1.0, Extra::NONE));
    kernels::elu_grad(isa, &mut ga[..n0 * b * c1], h0);
    let (dw, db) = plan.conv_grads(grads, 0);
    conv_backward(isa, cv0, w0, b, x0, ga, scratch!(), None, dw, db);
}

/// A block's results in a training step.
#[derive(Default)]
struct BlockOut {
    loss: f64,
    grads: Vec<f32>,
}

/// The result of [`Engine::train_step`].
pub struct Step {
    /// The batch's surface-aware loss (the mean, as [`super::loss::surface_aware_mse`]).
    pub loss: f64,
    /// The gradient of the loss for every variable, by its `VarMap` name.
    pub grads: HashMap<String, Tensor>,
}

/// Forward and backward passes of a [`Cosma`] network by blocks of patches.
pub struct Engine {
    plan: Plan,
    isa: Isa,
    /// Threads of its own (`None`: the calling thread only), so the
    /// configured count is the count used.
    pool: Option<rayon::ThreadPool>,
    blocks: Vec<BlockOut>,
}

impl Engine {
    /// An engine for `model`'s architecture on `threads` threads, with the
    /// kernels for this CPU.
    pub fn new(model: &Cosma, threads: usize) -> Result<Self> {
        Self::with_isa(model, threads, Isa::detect())
    }

    fn with_isa(model: &Cosma, threads: usize, isa: Isa) -> Result<Self> {
        let pool = if threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("cosma-train-{i}"))
                .build()
                .map_err(|e| candle_core::Error::Msg(format!("training threads: {e}")))?;
            Some(pool)
        } else {
            None
        };
        Ok(Self { plan: Plan::new(model)?, isa, pool, blocks: Vec::new() })
    }

    fn check(&self, data: &PatchData, idx: &[usize]) -> Result<()> {
        let (n0, c) = (self.plan.nodes[0], self.plan.cin0);
        if data.nodes() != n0 || data.inputs().len() != data.len() * n0 * c {
            candle_core::bail!(
                "patch data of {} nodes x {} values do not fit the network's {n0} nodes x {c} channels",
                data.nodes(),
                data.inputs().len().checked_div(data.len() * data.nodes()).unwrap_or(0)
            );
        }
        if let Some(&i) = idx.iter().find(|&&i| i >= data.len()) {
            candle_core::bail!("patch {i} of {}", data.len());
        }
        Ok(())
    }

    /// Runs `f(block index, block)` over `items`, on the engine's threads.
    fn run<T: Send>(&self, items: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
        match &self.pool {
            Some(pool) => pool.install(|| {
                use rayon::prelude::*;
                items.par_iter_mut().enumerate().for_each(|(i, t)| f(i, t))
            }),
            None => items.iter_mut().enumerate().for_each(|(i, t)| f(i, t)),
        }
    }

    /// The loss of `model` on the patches `idx` of `data` and its gradient
    /// for every variable (one optimiser step's worth).
    pub fn train_step(&mut self, model: &Cosma, data: &PatchData, idx: &[usize]) -> Result<Step> {
        self.check(data, idx)?;
        if idx.is_empty() {
            candle_core::bail!("a training step needs patches");
        }
        let w = Weights::new(&self.plan, model)?;
        // A batch of 100 in blocks of 16 is six blocks and a seventh of 4,
        // which two threads share 3.25 : 3. An even count of equal blocks
        // (8 of 12 or 13) shares evenly, and the split does not depend on the
        // thread count, so neither do the results.
        let nb = idx.len().div_ceil(BLOCK).next_multiple_of(STEP_BLOCKS).min(idx.len());
        let mut blocks = std::mem::take(&mut self.blocks);
        blocks.resize_with(nb, BlockOut::default);
        let len = self.plan.grads.len;
        let scale = 1.0 / (idx.len() * self.plan.nodes[0] * self.plan.cin0) as f32;
        let cx = Ctx { isa: self.isa, plan: &self.plan, w: &w, input: Patches::network_order(data) };
        self.run(&mut blocks, |bi, out| {
            let ids = &idx[bi * idx.len() / nb..(bi + 1) * idx.len() / nb];
            out.grads.clear();
            out.grads.resize(len, 0.0);
            WORK.with(|wk| {
                let wk = &mut wk.borrow_mut();
                forward_block(cx, data.weights(), ids, wk);
                out.loss = loss_block(cx.plan, ids.len(), wk, Some(scale));
                backward_block(cx.isa, cx.plan, cx.w, ids.len(), wk, &mut out.grads);
            });
        });
        // In block order, whatever thread ran which block.
        let mut total = vec![0f32; len];
        let mut loss = 0.0;
        for b in &blocks {
            total.iter_mut().zip(&b.grads).for_each(|(t, g)| *t += g);
            loss += b.loss;
        }
        self.blocks = blocks;
        Ok(Step { loss: loss * scale as f64, grads: self.tensors(&total)? })
    }

    /// Surface-aware loss of `model` over all of `data`, averaged per
    /// entry as [`super::loss::surface_aware_mse`] on the whole set
    /// (forward passes only).
    pub fn loss(&self, model: &Cosma, data: &PatchData) -> Result<f64> {
        self.check(data, &[])?;
        if data.is_empty() {
            return Ok(f64::NAN);
        }
        let w = Weights::new(&self.plan, model)?;
        let cx = Ctx { isa: self.isa, plan: &self.plan, w: &w, input: Patches::network_order(data) };
        let n = data.len();
        let mut sums = vec![0f64; n.div_ceil(BLOCK)];
        self.run(&mut sums, |bi, sum| {
            let ids: Vec<usize> = (bi * BLOCK..((bi + 1) * BLOCK).min(n)).collect();
            WORK.with(|wk| {
                let wk = &mut wk.borrow_mut();
                forward_block(cx, data.weights(), &ids, wk);
                *sum = loss_block(cx.plan, ids.len(), wk, None);
            });
        });
        Ok(sums.iter().sum::<f64>() / (n * self.plan.nodes[0] * self.plan.cin0) as f64)
    }

    /// The summed gradient buffer as candle tensors of the variables' shapes.
    fn tensors(&self, g: &[f32]) -> Result<HashMap<String, Tensor>> {
        let (plan, dev) = (&self.plan, &Device::Cpu);
        let lay = &plan.grads;
        let mut out = HashMap::new();
        for (c, &(wo, bo)) in plan.conv.iter().zip(&lay.conv) {
            let (k, cin, cout) = (c.k, c.cin, c.cout);
            let (_, n) = c.grad_shape();
            let np = padded(n);
            let mut w = vec![0f32; k * cin * cout];
            for kk in 0..k {
                for i in 0..cin {
                    for o in 0..cout {
                        w[(kk * cin + i) * cout + o] = match c.side {
                            Side::Input => g[wo + (kk * cin + i) * np + o],
                            Side::Output => g[wo + (kk * cout + o) * np + i],
                        };
                    }
                }
            }
            out.insert(format!("{}.weight", c.name), Tensor::from_vec(w, (k * cin, cout), dev)?);
            out.insert(format!("{}.bias", c.name), Tensor::from_slice(&g[bo..bo + cout], cout, dev)?);
        }
        let (feats, latent) = (plan.nodes[2] * plan.c2, plan.latent);
        let lp = padded(latent);
        let enc: Vec<f32> = (0..latent * feats).map(|i| g[lay.enc.0 + (i % feats) * lp + i / feats]).collect();
        out.insert("enc_lin.weight".into(), Tensor::from_vec(enc, (latent, feats), dev)?);
        out.insert("enc_lin.bias".into(), Tensor::from_slice(&g[lay.enc.1..lay.enc.1 + latent], latent, dev)?);
        let dec: Vec<f32> = (0..feats * latent).map(|i| g[lay.dec.0 + (i / latent) * lp + i % latent]).collect();
        out.insert("dec_lin.weight".into(), Tensor::from_vec(dec, (feats, latent), dev)?);
        out.insert("dec_lin.bias".into(), Tensor::from_slice(&g[lay.dec.1..lay.dec.1 + feats], feats, dev)?);
        Ok(out)
    }
}

/// The decoder's linear layer, its unpooling and its first convolution
/// folded into one affine map of the latent, for inference: up to that
/// convolution's ELU they are linear, so its pre-activation is `A z + c`,
/// with `A`'s columns the images of the latent's unit vectors (without
/// biases) and `c` the image of zero (the biases alone). One product with
/// an inner dimension of `latent` then replaces three layers, the costliest
/// of the decoder.
struct Folded {
    /// `A^T`, `latent x padded(n1 * c2)`, columns by (node, channel).
    fwd: Vec<f32>,
    /// `c`, `padded(n1 * c2)` values.
    bias: Vec<f32>,
}

impl Folded {
    fn new(isa: Isa, plan: &Plan, w: &Weights) -> Self {
        let [_, n1, n2] = plan.nodes;
        let (c2, latent) = (plan.c2, plan.latent);
        let feats = n2 * c2;
        let cv = &plan.conv[2];
        // The three layers on `b` pseudo-patches whose linear outputs are `lin(p, f)`.
        let run = |b: usize, lin: &dyn Fn(usize, usize) -> f32, conv: &ConvWeights| -> Vec<f32> {
            let mut d0 = vec![0f32; n2 * b * c2];
            for p in 0..b {
                for f in 0..feats {
                    d0[((f / c2) * b + p) * c2 + f % c2] = lin(p, f);
                }
            }
            let mut x2 = vec![0f32; cv.input_len(b)];
            kernels::spmm(isa, &plan.maps[2], &d0, b * c2, &mut x2, 1.0, Extra::NONE);
            let plain = ConvPlan { elu: false, ..cv.clone() };
            let mut out = vec![0f32; n1 * b * c2];
            let (mut y, mut d, mut t) = (Buf::default(), Buf::default(), Buf::default());
            conv_forward(isa, &plain, conv, b, &mut x2, scratch(&mut y, &mut d, &mut t), &mut out);
            out
        };
        let fp = padded(feats);
        let unbiased = ConvWeights { bias: vec![0.0; w.conv[2].bias.len()], ..w.conv[2].clone() };
        let a = run(latent, &|p, f| w.dec_fwd[p * fp + f], &unbiased);
        let c = run(1, &|_, f| w.dec_bias[f], &w.conv[2]);
        let cp = padded(n1 * c2);
        let mut fwd = vec![0f32; latent * cp];
        for node in 0..n1 {
            for l in 0..latent {
                for ch in 0..c2 {
                    fwd[l * cp + node * c2 + ch] = a[(node * latent + l) * c2 + ch];
                }
            }
        }
        // One pseudo-patch: node-major is (node, channel) order already.
        let mut bias = vec![0f32; cp];
        bias[..n1 * c2].copy_from_slice(&c);
        Self { fwd, bias }
    }
}

/// Patches per block of inference on `n` patches over `threads`: as few
/// blocks of at most [`BLOCK`] as there can be, their number a multiple of
/// the threads, all of one size (the last smaller by what is left). With
/// blocks of [`BLOCK`] a horse step's 115 patches are seven full blocks and
/// one of three, and on two threads one thread does four full ones while
/// the other waits; as eight blocks of 15 both do the same work. A patch's
/// arithmetic does not depend on its block, so neither do the results.
fn block_size(n: usize, threads: usize) -> usize {
    let threads = threads.max(1);
    let blocks = n.div_ceil(BLOCK).max(1);
    let blocks = if threads > 1 { blocks.div_ceil(threads) * threads } else { blocks };
    n.div_ceil(blocks).clamp(1, BLOCK)
}

/// The network with fixed weights, for whole timesteps: encoding,
/// decoding and reconstruction by blocks of [`BLOCK`] patches in
/// per-thread buffers (what [`super::codec`] runs). The weights are read
/// once, when it is made.
pub struct Inference {
    plan: Plan,
    w: Weights,
    folded: Folded,
    isa: Isa,
    /// Above 1, blocks go to rayon's global pool.
    threads: usize,
}

impl Inference {
    /// For `model`'s weights as they are now, on the model's threads, with
    /// the kernels for this CPU.
    pub fn new(model: &Cosma) -> Result<Self> {
        Self::with_isa(model, Isa::detect())
    }

    fn with_isa(model: &Cosma, isa: Isa) -> Result<Self> {
        let plan = Plan::new(model)?;
        let w = Weights::new(&plan, model)?;
        let folded = Folded::new(isa, &plan, &w);
        Ok(Self { plan, w, folded, isa, threads: model.threads })
    }

    /// Runs `f(patches, their rows of out, buffers)` for each block of the
    /// `n` patches (at most [`BLOCK`] each, see [`block_size`]), `out`
    /// holding `per` values a patch.
    fn blocks(&self, n: usize, out: &mut [f32], per: usize, f: impl Fn(Range<usize>, &mut [f32], &mut Work) + Sync) {
        let size = block_size(n, self.threads);
        let run = |(bi, dst): (usize, &mut [f32])| {
            let ids = bi * size..((bi + 1) * size).min(n);
            WORK.with(|wk| f(ids, dst, &mut wk.borrow_mut()))
        };
        if self.threads > 1 && n > size {
            use rayon::prelude::*;
            out.par_chunks_mut(size * per).enumerate().for_each(run);
        } else {
            out.chunks_mut(size * per).enumerate().for_each(run);
        }
    }

    /// Latents of the `n` patches of `input`, `(n, latent)` flat.
    pub fn encode(&self, input: Patches, n: usize) -> Result<Vec<f32>> {
        let (n0, cin, latent) = (self.plan.nodes[0], self.plan.cin0, self.plan.latent);
        let per = input.slots * cin;
        if input.data.len() != n * per {
            candle_core::bail!("encode: {} values for {n} patches of {per}", input.data.len());
        }
        let fits = match input.order {
            Some(o) => o.len() == n0 && o.iter().all(|&s| (s as usize) < input.slots),
            None => input.slots == n0,
        };
        if !fits {
            candle_core::bail!("encode: the order must map {n0} nodes to slots below {}", input.slots);
        }
        let mut z = vec![0f32; n * latent];
        let cx = Ctx { isa: self.isa, plan: &self.plan, w: &self.w, input };
        self.blocks(n, &mut z, latent, |ids, dst, wk| {
            let ids: Vec<usize> = ids.collect();
            encode_block(cx, &ids, wk);
            dst.copy_from_slice(&wk.z[..dst.len()]);
        });
        Ok(z)
    }

    /// Reconstructed patches from latents `(n, latent)` flat: `(n, nodes,
    /// in_channels)` flat, in network order.
    pub fn decode(&self, z: &[f32]) -> Result<Vec<f32>> {
        let (n0, c, latent) = (self.plan.nodes[0], self.plan.cin0, self.plan.latent);
        if z.len() % latent != 0 {
            candle_core::bail!("decode: {} values are not whole latents of {latent}", z.len());
        }
        let n = z.len() / latent;
        let mut out = vec![0f32; n * n0 * c];
        self.blocks(n, &mut out, n0 * c, |ids, dst, wk| {
            let b = ids.len();
            grow(&mut wk.z, b * latent).copy_from_slice(&z[ids.start * latent..ids.end * latent]);
            decode_folded(self.isa, &self.plan, &self.w, &self.folded, b, wk);
            to_patch_major(&wk.pred, n0, b, c, dst);
        });
        Ok(out)
    }

    /// Every patch of `data` encoded and decoded in one pass, layer by
    /// layer as in training: `(n, nodes, channels)` flat, like the input
    /// (the loss weights are not used).
    pub fn reconstruct(&self, data: &PatchData) -> Result<Vec<f32>> {
        let (n, n0, c) = (data.len(), self.plan.nodes[0], self.plan.cin0);
        if data.nodes() != n0 || data.inputs().len() != n * n0 * c {
            candle_core::bail!("reconstruct: patches of {} nodes, the network reads {n0}", data.nodes());
        }
        let mut out = vec![0f32; n * n0 * c];
        let cx = Ctx { isa: self.isa, plan: &self.plan, w: &self.w, input: Patches::network_order(data) };
        self.blocks(n, &mut out, n0 * c, |ids, dst, wk| {
            let ids: Vec<usize> = ids.collect();
            encode_block(cx, &ids, wk);
            decode_block(cx.isa, cx.plan, cx.w, ids.len(), wk);
            to_patch_major(&wk.pred, n0, ids.len(), c, dst);
        });
        Ok(out)
    }
}

/// One Chebyshev convolution alone through the engine's kernels, forward
/// and backward by blocks of [`BLOCK`] patches as inside the network:
/// what `cosma bench cheb` times against the reference layer.
pub struct ChebLayer {
    plan: ConvPlan,
    w: ConvWeights,
    isa: Isa,
}

impl ChebLayer {
    /// Order `k` on the graph of `lap`, weight `(k * cin, cout)` and bias
    /// `(cout)` row-major, ELU if `elu`; not a first layer (the input
    /// gradient is computed).
    pub fn new(lap: &Csr, k: usize, weight: &[f32], bias: &[f32], elu: bool) -> Result<Self> {
        let cout = bias.len();
        if k == 0 || cout == 0 || weight.len() % (k * cout) != 0 {
            candle_core::bail!("cheb layer: weight of {} values for K = {k} and {cout} outputs", weight.len());
        }
        let plan = ConvPlan::new("cheb", lap, k, weight.len() / (k * cout), cout, elu, false);
        let w = ConvWeights::new(&plan, weight, bias);
        Ok(Self { plan, w, isa: Isa::detect() })
    }

    /// `x` patch-major `(batch, nodes, cin)` through the layer, then the
    /// gradient of `sum(out^2)` back to the input and the parameters; the
    /// output comes back patch-major `(batch, nodes, cout)`.
    pub fn forward_backward(&self, x: &[f32], batch: usize) -> Vec<f32> {
        let (c, isa) = (&self.plan, self.isa);
        let (n, cin, cout) = (c.nodes(), c.cin, c.cout);
        assert_eq!(x.len(), batch * n * cin, "cheb layer: input");
        let mut out = vec![0f32; batch * n * cout];
        let (f, np) = c.grad_shape();
        let (mut dw, mut db) = (vec![0f32; f * padded(np)], vec![0f32; cout]);
        let mut wk = Work::default();
        let Work { x: xs, h, y, d, t, ga, gb, .. } = &mut wk;
        for p0 in (0..batch).step_by(BLOCK) {
            let b = BLOCK.min(batch - p0);
            let xb = grow(&mut xs[0], c.input_len(b));
            to_node_major(&x[p0 * n * cin..(p0 + b) * n * cin], n, b, cin, xb);
            let o = grow(&mut h[0], n * b * cout);
            conv_forward(isa, c, &self.w, b, xb, scratch(y, d, t), o);
            let g = grow(ga, n * b * cout);
            g.iter_mut().zip(&*o).for_each(|(g, &o)| *g = 2.0 * o);
            if c.elu {
                kernels::elu_grad(isa, g, o);
            }
            let dx = grow(gb, n * b * cin);
            conv_backward(isa, c, &self.w, b, xb, g, scratch(y, d, t), Some(dx), &mut dw, &mut db);
            to_patch_major(o, n, b, cout, &mut out[p0 * n * cout..(p0 + b) * n * cout]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::loss::surface_aware_mse;
    use crate::model::{ModelConfig, Params};
    use candle_core::Module;
    use candle_nn::VarMap;

    /// A model with nonzero biases (so their paths are checked) and random
    /// patches with loss weights, some zero as on padding.
    fn setup(cfg: ModelConfig, patches: usize) -> (Cosma, VarMap, PatchData) {
        let vm = VarMap::new();
        let model = Cosma::new(cfg, &mut Params::new(&vm, 5, &Device::Cpu), 1).unwrap();
        for (name, v) in vm.data().lock().unwrap().iter() {
            let n = v.elem_count();
            let t = v.as_tensor();
            if name.ends_with("bias") {
                let b: Vec<f32> = (0..n).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.03).collect();
                v.set(&Tensor::from_vec(b, t.shape(), &Device::Cpu).unwrap()).unwrap();
            } else {
                // Larger than the initialisation, so the ELUs see both signs.
                v.set(&(t * 3.0).unwrap()).unwrap();
            }
        }
        let nodes = model.input_nodes();
        let c = cfg.in_channels;
        let inputs: Vec<f32> = (0..patches * nodes * c).map(|i| ((i * 37 % 101) as f32 / 50.0 - 1.0) * 0.5).collect();
        let weights: Vec<f32> = (0..patches * nodes).map(|i| [0.0, 1.0, 0.5, 0.2, 1.0][i * 13 % 5]).collect();
        (model, vm, PatchData::from_parts(nodes, inputs, weights))
    }

    fn reference(model: &Cosma, vm: &VarMap, data: &PatchData, idx: &[usize]) -> (f64, HashMap<String, Tensor>) {
        let (x, w) = data.batch(idx, &Device::Cpu).unwrap();
        let loss = surface_aware_mse(&model.forward(&x).unwrap(), &x, &w).unwrap();
        let grads = loss.backward().unwrap();
        let named = vm
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(name, v)| (name.clone(), grads.get(v.as_tensor()).unwrap().clone()))
            .collect();
        (loss.to_scalar::<f32>().unwrap() as f64, named)
    }

    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    /// Every gradient within `tol` of the reference, relative to the
    /// largest entry of its tensor.
    fn assert_grads_close(got: &HashMap<String, Tensor>, want: &HashMap<String, Tensor>, tol: f32) {
        assert_eq!(got.len(), want.len());
        for (name, w) in want {
            let g = &got[name];
            assert_eq!(g.dims(), w.dims(), "{name}: shape");
            let (g, w) = (flat(g), flat(w));
            let scale = w.iter().fold(0f32, |m, x| m.max(x.abs()));
            assert!(scale > 0.0, "{name}: a zero reference gradient");
            for (i, (a, b)) in g.iter().zip(&w).enumerate() {
                assert!((a - b).abs() <= tol * scale, "{name}[{i}]: {a} vs {b} (largest {scale})");
            }
        }
    }

    fn matches_candle(cfg: ModelConfig, patches: usize, idx: &[usize]) {
        let (model, vm, data) = setup(cfg, patches);
        let (want_loss, want) = reference(&model, &vm, &data, idx);
        let mut runs = Vec::new();
        for (threads, isa) in [(1, Isa::detect()), (2, Isa::detect()), (2, Isa::portable())] {
            let mut e = Engine::with_isa(&model, threads, isa).unwrap();
            let step = e.train_step(&model, &data, idx).unwrap();
            assert!((step.loss - want_loss).abs() <= 1e-5 * want_loss, "loss {} vs {want_loss}", step.loss);
            assert_grads_close(&step.grads, &want, 1e-4);
            // Forward only, over the whole set, against candle's mean.
            let all: Vec<usize> = (0..data.len()).collect();
            let (x, w) = data.batch(&all, &Device::Cpu).unwrap();
            let whole = surface_aware_mse(&model.forward(&x).unwrap(), &x, &w).unwrap().to_scalar::<f32>().unwrap();
            let l = e.loss(&model, &data).unwrap();
            assert!((l - whole as f64).abs() <= 1e-5 * whole as f64, "forward-only loss {l} vs {whole}");
            runs.push((step.loss, step.grads));
        }
        // One thread and two: the same bit for bit.
        assert_eq!(runs[0].0, runs[1].0);
        for (name, g) in &runs[0].1 {
            assert_eq!(flat(g), flat(&runs[1].1[name]), "{name}: 1 vs 2 threads");
        }
    }

    #[test]
    fn matches_candle_for_the_papers_architecture() {
        // 37 of 40 patches out of order: two full blocks and a partial one.
        let idx: Vec<usize> = (0..37).map(|i| (i * 11 + 3) % 40).collect();
        matches_candle(ModelConfig::default(), 40, &idx);
    }

    #[test]
    fn matches_candle_for_other_architectures() {
        let idx: Vec<usize> = (0..21).map(|i| (i * 5 + 1) % 23).collect();
        // Level 3, K = 3: enc 3 -> 4 -> 8; dec 8 -> 8, 8 -> 4 (output side), 4 -> 3.
        matches_candle(ModelConfig { level: 3, k: 3, channels: [4, 8], latent: 5, in_channels: 3 }, 23, &idx);
        // K = 2 and wider first layers, so the out layer is on the output side and dec1 on the input side.
        matches_candle(ModelConfig { level: 2, k: 2, channels: [12, 5], latent: 3, in_channels: 3 }, 23, &idx[..9]);
        // K = 1: no sparse products at all.
        matches_candle(ModelConfig { level: 2, k: 1, channels: [5, 12], latent: 7, in_channels: 3 }, 23, &idx[..5]);
        // K = 4 at level 3, channels that are not multiples of 8.
        matches_candle(ModelConfig { level: 3, k: 4, channels: [9, 20], latent: 11, in_channels: 3 }, 23, &idx);
    }

    /// Encoding and decoding for inference against the candle reference,
    /// [`Cosma::encode`] and [`Cosma::decode`].
    fn inference_matches_candle(cfg: ModelConfig, batch: usize, threads: usize) {
        let vm = VarMap::new();
        let model = Cosma::new(cfg, &mut Params::new(&vm, 3, &Device::Cpu), threads).unwrap();
        // Trained-like biases: nonzero, so the bias paths are checked too.
        for (name, v) in vm.data().lock().unwrap().iter() {
            if name.ends_with("bias") {
                let n = v.elem_count();
                let b: Vec<f32> = (0..n).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.02).collect();
                v.set(&Tensor::from_vec(b, n, &Device::Cpu).unwrap()).unwrap();
            } else {
                v.set(&(v.as_tensor() * 3.0).unwrap()).unwrap();
            }
        }
        let (nodes, c) = (model.input_nodes(), cfg.in_channels);
        let x: Vec<f32> = (0..batch * nodes * c).map(|i| ((i * 37 % 101) as f32 / 50.0 - 1.0) * 0.8).collect();
        let z = model.encode(&Tensor::from_slice(&x, (batch, nodes, c), &Device::Cpu).unwrap()).unwrap();
        let want = flat(&z);
        let want_out = flat(&model.decode(&z).unwrap());
        let close = |got: &[f32], want: &[f32], what: &str| {
            assert_eq!(got.len(), want.len(), "{what}");
            for (i, (a, b)) in got.iter().zip(want).enumerate() {
                assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{what} {i}: {a} vs {b}");
            }
        };
        let input = Patches { data: &x, slots: nodes, order: None };
        for isa in [Isa::detect(), Isa::portable()] {
            let net = Inference::with_isa(&model, isa).unwrap();
            close(&net.encode(input, batch).unwrap(), &want, "latent");
            close(&net.decode(&want).unwrap(), &want_out, "decoded");
        }
        let net = Inference::new(&model).unwrap();
        let data = PatchData::from_parts(nodes, x.clone(), vec![1.0; batch * nodes]);
        close(&net.reconstruct(&data).unwrap(), &want_out, "reconstructed");
        // The same patches stored reversed with a spare slot in front.
        let mut stored = vec![f32::NAN; batch * (nodes + 1) * c];
        for (p, patch) in x.chunks_exact(nodes * c).enumerate() {
            for (i, v) in patch.chunks_exact(c).enumerate() {
                let slot = p * (nodes + 1) + nodes - i;
                stored[slot * c..(slot + 1) * c].copy_from_slice(v);
            }
        }
        let order: Vec<u32> = (0..nodes as u32).map(|i| nodes as u32 - i).collect();
        let input = Patches { data: &stored, slots: nodes + 1, order: Some(&order) };
        close(&net.encode(input, batch).unwrap(), &want, "latent from the stored layout");
        let short = Patches { data: &stored[..batch * nodes * c], slots: nodes, order: Some(&order) };
        assert!(net.encode(short, batch).is_err());
        assert!(want.iter().any(|v| v.abs() > 1e-3), "a trivial reference");
        assert!(want_out.iter().any(|v| v.abs() > 1e-3), "a trivial reference");
    }

    #[test]
    fn inference_matches_candle_for_the_papers_architecture() {
        // 37 patches: two full blocks and a partial one, on one and two threads.
        inference_matches_candle(ModelConfig::default(), 37, 1);
        inference_matches_candle(ModelConfig::default(), 37, 2);
        inference_matches_candle(ModelConfig::default(), 3, 2);
    }

    #[test]
    fn inference_matches_candle_for_other_architectures() {
        inference_matches_candle(ModelConfig { level: 3, k: 3, channels: [4, 8], latent: 5, in_channels: 3 }, 20, 2);
        inference_matches_candle(ModelConfig { level: 2, k: 1, channels: [5, 12], latent: 3, in_channels: 2 }, 5, 1);
        inference_matches_candle(ModelConfig { level: 2, k: 2, channels: [12, 5], latent: 3, in_channels: 3 }, 9, 1);
        inference_matches_candle(ModelConfig { level: 3, k: 4, channels: [9, 20], latent: 11, in_channels: 3 }, 23, 2);
        let vm = VarMap::new();
        let model = Cosma::new(ModelConfig::default(), &mut Params::new(&vm, 3, &Device::Cpu), 1).unwrap();
        let net = Inference::new(&model).unwrap();
        let none = Patches { data: &[0.0; 10], slots: model.input_nodes(), order: None };
        assert!(net.encode(none, 1).is_err());
        assert!(net.encode(Patches { data: &[], ..none }, 0).unwrap().is_empty());
        assert!(net.decode(&[0.0; 7]).is_err());
    }

    #[test]
    fn inference_blocks_are_balanced_over_the_threads() {
        // A horse step: eight blocks of 15 (the last of 10), on any threads up to two.
        assert_eq!((block_size(115, 1), block_size(115, 2)), (15, 15));
        // Three threads: nine blocks of 13.
        assert_eq!(block_size(115, 3), 13);
        // Fewer patches than threads: one a block; none at all: a size that divides.
        assert_eq!((block_size(5, 8), block_size(0, 2)), (1, 1));
        assert_eq!((block_size(16, 1), block_size(16, 2), block_size(17, 1)), (16, 8, 9));
    }

    #[test]
    fn inference_results_do_not_depend_on_the_blocks() {
        let (model, _, data) = setup(ModelConfig::default(), 37);
        let input = Patches::network_order(&data);
        let mut net = Inference::new(&model).unwrap();
        let (z, out) = (net.encode(input, 37).unwrap(), net.decode(&net.encode(input, 37).unwrap()).unwrap());
        for threads in [2, 3, 5] {
            net.threads = threads;
            assert_eq!(net.encode(input, 37).unwrap(), z, "{threads} threads");
            assert_eq!(net.decode(&z).unwrap(), out, "{threads} threads");
        }
    }

    #[test]
    fn buffers_start_on_cache_lines_and_keep_their_values() {
        let mut b = Buf::default();
        let mut mark = 0.0;
        for len in [1usize, 15, 17, 100_000] {
            let s = grow(&mut b, len);
            assert_eq!((s.len(), s.as_ptr() as usize % 64), (len, 0), "{len} values");
            assert_eq!(s[0], mark, "{len}: the first value survives growing");
            mark = len as f32;
            s[0] = mark;
        }
        assert!(b.len() >= 100_000);
    }

    #[test]
    fn rejects_data_of_another_level() {
        let (model, _, _) = setup(ModelConfig::default(), 1);
        let (_, _, other) = setup(ModelConfig { level: 3, ..ModelConfig::default() }, 2);
        let mut e = Engine::new(&model, 1).unwrap();
        assert!(e.train_step(&model, &other, &[0]).is_err());
        assert!(e.loss(&model, &other).is_err());
    }
}

#[cfg(test)]
mod speed {
    use super::*;
    use crate::model::{ModelConfig, Params};
    use candle_nn::VarMap;

    /// `cargo test --release --lib engine::speed -- --ignored --nocapture`:
    /// the fastest of many training steps and forward passes on 128 random
    /// patches (8 blocks), on `COSMA_THREADS` threads (1), so builds can be
    /// compared on a noisy machine.
    #[test]
    #[ignore]
    fn step_times() {
        let cfg = ModelConfig::default();
        let vm = VarMap::new();
        let model = Cosma::new(cfg, &mut Params::new(&vm, 5, &Device::Cpu), 1).unwrap();
        let nodes = model.input_nodes();
        let n = 8 * BLOCK;
        let inputs: Vec<f32> = (0..n * nodes * 3).map(|i| ((i * 37 % 101) as f32 / 50.0 - 1.0) * 0.5).collect();
        let weights = vec![1.0; n * nodes];
        let data = PatchData::from_parts(nodes, inputs, weights);
        let idx: Vec<usize> = (0..n).collect();
        let threads = std::env::var("COSMA_THREADS").ok().and_then(|t| t.parse().ok()).unwrap_or(1);
        let mut e = Engine::new(&model, threads).unwrap();
        let best = |f: &mut dyn FnMut()| {
            (0..40)
                .map(|_| {
                    let t = std::time::Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min)
        };
        let train = best(&mut || {
            e.train_step(&model, &data, &idx).unwrap();
        });
        let fwd = best(&mut || {
            e.loss(&model, &data).unwrap();
        });
        eprintln!("per patch: training step {:.1} us, forward {:.1} us", train * 1e6 / n as f64, fwd * 1e6 / n as f64);
    }
}
