//! The backward pass of a block of patches: the convolutions' gradients
//! (on either side) and the network's, in reverse layer order.

use super::*;

/// Backward of one convolution: `g` is the gradient at its pre-activation
/// `(nodes, b, cout)`, `x` its input as the forward left it; adds the
/// weight and bias gradients and writes the input gradient to `dx` if asked.
#[allow(clippy::too_many_arguments)]
pub(super) fn conv_backward(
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

/// Backward of [`unpool_conv_forward`]: `g` holds the gradient at the
/// pre-activation on the fine level and receives the gradient of `h`
/// (the coarse input); with `P_k = U^T T_k(L^) g`, `dW_k = h^T P_k` and
/// `dh = sum_k P_k W_k^T`, all on the coarse nodes. `ut` is `U^T`.
#[allow(clippy::too_many_arguments)]
pub(super) fn unpool_conv_backward(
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

/// A layer's weight and bias gradients: `wl` values at `at`, then `bl`
/// ([`GradLayout`] puts a layer's two side by side).
pub(super) fn pair(grads: &mut [f32], at: usize, wl: usize, bl: usize) -> (&mut [f32], &mut [f32]) {
    let (w, rest) = grads[at..].split_at_mut(wl);
    (w, &mut rest[..bl])
}

/// The backward pass of the block [`forward_block`] and [`loss_block`]
/// (with a gradient) just ran; adds every parameter gradient to `grads`.
pub(super) fn backward_block(isa: Isa, plan: &Plan, w: &Weights, b: usize, wk: &mut Work, grads: &mut [f32]) {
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
