//! The network's fixed structure, read from the model once ([`Plan`]:
//! shapes, graphs, the side each convolution applies its polynomial on),
//! and its weights packed for the kernels ([`Weights`], and [`Folded`], the
//! decoder's first three layers as one affine map for inference).

use super::*;

/// Where a convolution applies its Chebyshev polynomial (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Side {
    Input,
    Output,
}

/// One convolution's shape and graph.
#[derive(Clone)]
pub(super) struct ConvPlan {
    /// The variable prefix in the `VarMap` (`enc1`, ..., `out`).
    pub(super) name: &'static str,
    pub(super) lap: Csr,
    pub(super) k: usize,
    pub(super) cin: usize,
    pub(super) cout: usize,
    pub(super) elu: bool,
    pub(super) side: Side,
}

impl ConvPlan {
    /// The plan of a layer; `first`: no input gradient is needed.
    pub(super) fn new(
        name: &'static str,
        lap: &Csr,
        k: usize,
        cin: usize,
        cout: usize,
        elu: bool,
        first: bool,
    ) -> Self {
        // The input side costs `cin` channels of sparse work forward and
        // again backward (unless no input gradient is needed); the output
        // side `cout` channels both ways.
        let back = if first { 0 } else { 1 };
        let side = if k > 1 && 2 * cout < cin * (1 + back) { Side::Output } else { Side::Input };
        Self { name, lap: lap.clone(), k, cin, cout, elu, side }
    }

    pub(super) fn nodes(&self) -> usize {
        self.lap.rows()
    }

    /// Values of the layer's input buffer for `b` patches: room for the
    /// whole basis on the input side.
    pub(super) fn input_len(&self, b: usize) -> usize {
        let x = self.nodes() * b * self.cin;
        match self.side {
            Side::Input => self.k * x,
            Side::Output => x,
        }
    }

    /// Rows `F` and columns `N` of the weight gradient as accumulated
    /// (`F x padded(N)`): `(K * cin, cout)` on the input side, its
    /// transpose per term `(K * cout, cin)` on the output side.
    pub(super) fn grad_shape(&self) -> (usize, usize) {
        match self.side {
            Side::Input => (self.k * self.cin, self.cout),
            Side::Output => (self.k * self.cout, self.cin),
        }
    }
}

/// The network's fixed structure, from the model once.
pub(super) struct Plan {
    pub(super) nodes: [usize; 3],
    pub(super) cin0: usize,
    pub(super) c2: usize,
    pub(super) latent: usize,
    /// enc1, enc2, dec2, dec1, out.
    pub(super) conv: [ConvPlan; 5],
    /// pool1, pool2, unpool2, unpool1, and their transposes (backward).
    pub(super) maps: [Csr; 4],
    pub(super) maps_t: [Csr; 4],
    pub(super) grads: GradLayout,
}

/// Offsets of every gradient in a block's flat buffer.
pub(super) struct GradLayout {
    /// Per convolution: (weight, bias) offsets.
    pub(super) conv: [(usize, usize); 5],
    pub(super) enc: (usize, usize),
    pub(super) dec: (usize, usize),
    pub(super) len: usize,
}

impl Plan {
    pub(super) fn new(model: &Cosma) -> Result<Self> {
        let cfg = *model.config();
        let [c1, c2] = cfg.channels;
        let conv = |name: &'static str, layer: &crate::model::cheb_conv::ChebConv, first: bool| -> Result<ConvPlan> {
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
    pub(super) fn conv_grads<'a>(&self, grads: &'a mut [f32], i: usize) -> (&'a mut [f32], &'a mut [f32]) {
        let (f, n) = self.conv[i].grad_shape();
        pair(grads, self.grads.conv[i].0, f * padded(n), self.conv[i].cout)
    }
}

/// A convolution's weights packed for the kernels (rows of `padded`
/// columns, zeros in the padding).
#[derive(Clone)]
pub(super) struct ConvWeights {
    /// Input side: `W`, `(K * cin) x cout`. Output side: `[W_0 .. W_{K-1}]`
    /// side by side, `cin x (K * cout)`.
    pub(super) fwd: Vec<f32>,
    /// Input side: `W_k^T` for each `k`, `cout x cin` each. Output side:
    /// the `W_k^T` stacked, `(K * cout) x cin`.
    pub(super) bwd: Vec<f32>,
    /// Output side: each `W_k` alone, `cin x padded(cout)`, one after
    /// another (for products one term at a time); empty on the input side.
    pub(super) terms: Vec<f32>,
    /// `padded(cout)` values; on the output side `padded(K * cout)`, zero
    /// beyond the first `cout` (the bias is added to `Y_0`).
    pub(super) bias: Vec<f32>,
}

impl ConvWeights {
    /// Packs weight `(k * cin, cout)` and bias `(cout)`, row-major, for `c`.
    pub(super) fn new(c: &ConvPlan, w: &[f32], b: &[f32]) -> Self {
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
pub(super) struct Weights {
    pub(super) conv: [ConvWeights; 5],
    /// `W_enc^T`, `feats x latent`, and `W_enc`, `latent x feats`.
    pub(super) enc_fwd: Vec<f32>,
    pub(super) enc_bwd: Vec<f32>,
    pub(super) enc_bias: Vec<f32>,
    /// `W_dec^T`, `latent x feats`, and `W_dec`, `feats x latent`.
    pub(super) dec_fwd: Vec<f32>,
    pub(super) dec_bwd: Vec<f32>,
    pub(super) dec_bias: Vec<f32>,
}

/// `rows x padded(cols)` from `at(r, c)`.
pub(super) fn pack(rows: usize, cols: usize, at: impl Fn(usize, usize) -> f32) -> Vec<f32> {
    let np = padded(cols);
    let mut v = vec![0f32; rows * np];
    for r in 0..rows {
        for c in 0..cols {
            v[r * np + c] = at(r, c);
        }
    }
    v
}

pub(super) fn values(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

impl Weights {
    pub(super) fn new(plan: &Plan, model: &Cosma) -> Result<Self> {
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

/// The decoder's linear layer, its unpooling and its first convolution
/// folded into one affine map of the latent, for inference: up to that
/// convolution's ELU they are linear, so its pre-activation is `A z + c`,
/// with `A`'s columns the images of the latent's unit vectors (without
/// biases) and `c` the image of zero (the biases alone). One product with
/// an inner dimension of `latent` then replaces three layers, the costliest
/// of the decoder.
pub(super) struct Folded {
    /// `A^T`, `latent x padded(n1 * c2)`, columns by (node, channel).
    pub(super) fwd: Vec<f32>,
    /// `c`, `padded(n1 * c2)` values.
    pub(super) bias: Vec<f32>,
}

impl Folded {
    pub(super) fn new(isa: Isa, plan: &Plan, w: &Weights) -> Self {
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
