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
//! - output side (`cout < cin`: dec1 with 32 channels in and 16 out, the
//!   out layer with 16 in and 3 out): `Y_k = x W_k` in one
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
//!
//! Files: `plan` (the network's structure and its packed weights),
//! `forward` and `backward` (a block's two passes); this one holds the
//! per-thread buffers and the two drivers, [`Engine`] and [`Inference`].

mod backward;
mod forward;
mod plan;

use super::kernels::{self, padded, Extra, Isa, Seg, Sub};
use super::patches::PatchData;
use super::profile::{timed, Kind};
use super::sparse::Csr;
use super::Cosma;
use backward::*;
use candle_core::{Device, Result, Tensor};
use forward::*;
use plan::*;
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

/// Scratch a convolution borrows from [`Work`].
struct Scratch<'a> {
    y: &'a mut Buf,
    d: &'a mut Buf,
    t: &'a mut Buf,
}

fn scratch<'a>(y: &'a mut Buf, d: &'a mut Buf, t: &'a mut Buf) -> Scratch<'a> {
    Scratch { y, d, t }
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

/// Patches per block of inference on `n` patches over `threads`. On one
/// thread, [`BLOCK`] (the last block what is left): a node row of three
/// channels is then 48 values, whole vectors, where a block of 15 leaves
/// every sparse product of the three-channel layers a part vector a row.
/// On more, as few blocks of at most [`BLOCK`] as there can be, their
/// number a multiple of the threads, all of one size (the last smaller by
/// what is left): with blocks of [`BLOCK`] a horse step's 115 patches are
/// seven full blocks and one of three, and on two threads one thread does
/// four full ones while the other waits; as eight blocks of 15 both do the
/// same work. A patch's arithmetic does not depend on its block, so
/// neither do the results.
fn block_size(n: usize, threads: usize) -> usize {
    if threads <= 1 {
        return n.clamp(1, BLOCK);
    }
    let blocks = n.div_ceil(BLOCK).max(1).div_ceil(threads) * threads;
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
        if !z.len().is_multiple_of(latent) {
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
        if k == 0 || cout == 0 || !weight.len().is_multiple_of(k * cout) {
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
        // Level 3, K = 3, channels [4, 8]: dec1 (8 in, 4 out) is on the output side.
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
        // A horse step: on one thread seven blocks of 16 and one of 3; on two,
        // eight blocks of 15 (the last of 10).
        assert_eq!((block_size(115, 1), block_size(115, 2)), (16, 15));
        // Three threads: nine blocks of 13.
        assert_eq!(block_size(115, 3), 13);
        // Fewer patches than threads: one a block; none at all: a size that divides.
        assert_eq!((block_size(5, 8), block_size(0, 2)), (1, 1));
        assert_eq!((block_size(16, 1), block_size(16, 2), block_size(17, 1), block_size(17, 2)), (16, 8, 16, 9));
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

#[cfg(test)]
mod decode_speed {
    use super::*;

    /// `cargo test --release --lib engine::decode_speed -- --ignored --nocapture`:
    /// a horse step's decode on one thread and the stages of one of its
    /// blocks ([`BLOCK`] patches) with the paper's network, fastest of many
    /// runs each. Its weights are the initial ones: the time does not
    /// depend on them, and loading the shipped model is `train`'s, a layer
    /// this one does not import.
    #[test]
    #[ignore]
    fn decode_stages() {
        let vm = candle_nn::VarMap::new();
        let params = &mut crate::model::Params::new(&vm, 5, &Device::Cpu);
        let model = Cosma::new(crate::model::ModelConfig::default(), params, 1).unwrap();
        let inf = Inference::new(&model).unwrap();
        let (plan, w, f, isa) = (&inf.plan, &inf.w, &inf.folded, inf.isa);
        let (b, latent) = (BLOCK, plan.latent);
        let best = |f: &mut dyn FnMut()| {
            (0..300)
                .map(|_| {
                    let t = std::time::Instant::now();
                    f();
                    t.elapsed().as_secs_f64() * 1e6
                })
                .fold(f64::INFINITY, f64::min)
        };
        let z: Vec<f32> = (0..115 * latent).map(|i| ((i * 37 % 101) as f32 / 50.0 - 1.0) * 2.0).collect();
        // One block of fewer patches: what a block costs beyond its patches.
        let small: Vec<String> = [1, 2, 3, 4, 8, 12, 16]
            .map(|n| format!("{n}: {:.1}", best(&mut || drop(inf.decode(&z[..n * latent]).unwrap()))))
            .into();
        eprintln!("decode of one block, us by patches: {}", small.join(", "));
        let all = best(&mut || {
            inf.decode(&z).unwrap();
        });
        let mut wk = Work::default();
        grow(&mut wk.z, b * latent).copy_from_slice(&z[..b * latent]);
        let whole = best(&mut || decode_folded(isa, plan, w, f, b, &mut wk));
        let (n0, n1, c2) = (plan.nodes[0], plan.nodes[1], plan.c2);
        let folded = best(&mut || {
            let h2 = grow(&mut wk.h[2], n1 * b * c2);
            let zs = Seg::rows(&wk.z[..b * latent], latent);
            kernels::dense_split(isa, zs, b, &f.fwd, n1 * c2, c2, h2, Some(&f.bias), true)
        });
        let (cv3, cv4) = (&plan.conv[3], &plan.conv[4]);
        let dec1 = best(&mut || {
            let Work { x, h, y, d, t, .. } = &mut wk;
            let x4 = grow(&mut x[4], cv4.input_len(b));
            unpool_conv_forward(isa, cv3, &w.conv[3], &plan.maps[3], b, &h[2], scratch(y, d, t), x4);
        });
        let coarse = plan.maps[3].cols() * b;
        let dec1_dense = best(&mut || {
            let Work { h, d, .. } = &mut wk;
            let yk = grow(d, coarse * cv3.cout);
            let wt = cv3.cin * padded(cv3.cout);
            let hs = Seg::rows(&h[2][..coarse * cv3.cin], cv3.cin);
            for kk in 0..cv3.k {
                kernels::dense(isa, hs, coarse, &w.conv[3].terms[kk * wt..(kk + 1) * wt], cv3.cout, yk, None, false);
            }
        });
        let out = best(&mut || {
            let Work { x, pred, y, d, t, .. } = &mut wk;
            let pred = grow(pred, n0 * b * 3);
            conv_forward(isa, cv4, &w.conv[4], b, &mut x[4], scratch(y, d, t), pred);
        });
        let rows = n0 * b;
        let out_dense = best(&mut || {
            let Work { x, y, .. } = &mut wk;
            let kc = cv4.k * cv4.cout;
            let yb = grow(y, rows * kc);
            let xs = Seg::rows(&x[4][..rows * cv4.cin], cv4.cin);
            kernels::dense_split(isa, xs, rows, &w.conv[4].fwd, kc, cv4.cout, yb, Some(&w.conv[4].bias), false);
        });
        let mut dst = vec![0f32; b * n0 * 3];
        let patch_major = best(&mut || to_patch_major(&wk.pred, n0, b, 3, &mut dst));
        eprintln!(
            "decode 115 patches {all:.1} us; one block of {b}: {whole:.1} us = folded {folded:.1} + dec1 {dec1:.1} \
             (dense {dec1_dense:.1}) + out {out:.1} (dense {out_dense:.1}); to_patch_major {patch_major:.1}"
        );
    }
}
