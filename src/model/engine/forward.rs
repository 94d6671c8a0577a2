//! The forward pass of a block of patches: the convolutions (on either
//! side), the encoder and decoder halves, and the loss.

use super::*;

/// Fills blocks `1..k` of `basis` (block 0 holds `x`, each block `len`
/// values of node rows `width` wide) with `T_k(L^) x`.
pub(super) fn basis(isa: Isa, lap: &Csr, basis: &mut [f32], k: usize, len: usize, width: usize) {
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
pub(super) fn clenshaw(
    isa: Isa,
    lap: &Csr,
    u: &mut [f32],
    k: usize,
    width: usize,
    out: &mut [f32],
    t: &mut Buf,
    elu: bool,
) {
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

/// Forward of one convolution on `b` patches: `x` holds the input (block 0
/// of the basis on the input side, whose other blocks are filled here);
/// `out` receives the activations `(nodes, b, cout)`.
pub(super) fn conv_forward(
    isa: Isa,
    c: &ConvPlan,
    w: &ConvWeights,
    b: usize,
    x: &mut [f32],
    s: Scratch,
    out: &mut [f32],
) {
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

/// Unpooling followed by an output-side convolution (dec1: unpool to the
/// top level, then 32 channels in and 16 out), on the coarse side of the unpooling where it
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
pub(super) fn unpool_conv_forward(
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

/// `(patches, nodes * c)` patch-major to `(nodes, patches, c)` node-major.
pub(super) fn to_node_major(src: &[f32], nodes: usize, b: usize, c: usize, dst: &mut [f32]) {
    for p in 0..b {
        for i in 0..nodes {
            let s = &src[(p * nodes + i) * c..(p * nodes + i + 1) * c];
            let d = &mut dst[(i * b + p) * c..(i * b + p + 1) * c];
            d.iter_mut().zip(s).for_each(|(d, &s)| *d = s);
        }
    }
}

/// The encoder half on the patches `idx`: the latents are left in `wk.z`,
/// every activation the backward needs in `wk` (the input node-major in
/// block 0 of `wk.x[0]`).
pub(super) fn encode_block(cx: Ctx, idx: &[usize], wk: &mut Work) {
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
pub(super) fn decode_block(isa: Isa, plan: &Plan, w: &Weights, b: usize, wk: &mut Work) {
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
pub(super) fn decode_folded(isa: Isa, plan: &Plan, w: &Weights, f: &Folded, b: usize, wk: &mut Work) {
    let (n1, c2, latent) = (plan.nodes[1], plan.c2, plan.latent);
    let h2 = grow(&mut wk.h[2], n1 * b * c2);
    let z = Seg::rows(&wk.z[..b * latent], latent);
    // Columns are (node, channel): blocks of `c2` give the node-major layout.
    timed(Kind::Dense, || kernels::dense_split(isa, z, b, &f.fwd, n1 * c2, c2, h2, Some(&f.bias), plan.conv[2].elu));
    decode_tail(isa, plan, w, b, wk);
}

/// The decoder from the activations of its first convolution (`wk.h[2]`)
/// to the reconstruction (`wk.pred`).
pub(super) fn decode_tail(isa: Isa, plan: &Plan, w: &Weights, b: usize, wk: &mut Work) {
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
pub(super) fn forward_block(cx: Ctx, weights: &[f32], idx: &[usize], wk: &mut Work) {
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
pub(super) fn to_patch_major(src: &[f32], nodes: usize, b: usize, c: usize, dst: &mut [f32]) {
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
pub(super) fn to_patch_major_of<const C: usize>(src: &[f32], nodes: usize, b: usize, dst: &mut [f32]) {
    for (i, node) in src[..nodes * b * C].chunks_exact(b * C).enumerate() {
        for (p, v) in node.chunks_exact(C).enumerate() {
            dst[(p * nodes + i) * C..][..C].copy_from_slice(v);
        }
    }
}

/// The block's weighted squared error `sum w (pred - x)^2` (in f64), and
/// with `grad = Some(scale)` its gradient `scale * 2 w (pred - x)` into
/// `wk.ga` (`scale`: one over the batch's entry count, as the mean takes).
pub(super) fn loss_block(plan: &Plan, b: usize, wk: &mut Work, grad: Option<f32>) -> f64 {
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
