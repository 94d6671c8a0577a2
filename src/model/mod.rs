//! The spectral CoSMA network: a small autoencoder that reads one padded
//! patch at a time, so one trained model serves every mesh.
//!
//! Shapes (level `L = 4`, the paper's table): input `(batch, 276, 3)`, the
//! padded patch in network order ([`crate::semireg::PaddedLayout::network_map`]),
//! translated to zero mean.
//!
//! ```text
//! encoder: ChebConv 3->16 on 276 nodes, ELU, avg-pool -> 78 nodes
//!          ChebConv 16->32 on 78, ELU, avg-pool -> 15 nodes
//!          flatten 15*32 -> Linear -> 10           (the patch latent)
//! decoder: Linear 10 -> 15*32, unpool -> 78 (padding ring copied from inside)
//!          ChebConv 32->32 on 78, ELU, unpool -> 276
//!          ChebConv 32->16 on 276, ELU, ChebConv 16->3 (no activation)
//! ```
//!
//! With K = 6 that is 23,053 trainable parameters, as published.
//!
//! # One network, and candle's role
//!
//! The network runs in one place, [`engine`]: a hand-written forward and
//! backward by blocks of patches that training, validation, encoding,
//! decoding and reconstruction all use. **candle owns the parameters and
//! is the test oracle**: [`Cosma`] holds them in a `VarMap` (names, shapes,
//! the safetensors file format, Adam's state), and its [`Cosma::encode`] and
//! [`Cosma::decode`] are the same network in plain candle ops with candle's
//! autograd (the Laplacians and node maps as dense matrices, see
//! [`cheb_conv`] and [`pool`]), sharing no kernel with the engine, which
//! the engine's tests check losses, gradients and outputs against.
//!
//! # Layout
//!
//! - [`graph`]: the patch graphs, Laplacians, pooling and unpooling maps.
//! - [`sparse`]: the CSR matrices those are stored as.
//! - [`cheb_conv`], [`pool`]: the reference layers (candle ops).
//! - [`engine`]: the network, forward and backward, by blocks of patches
//!   in per-thread buffers; [`kernels`]: its SIMD kernels, the only SIMD
//!   code (one `Simd` trait, one `Isa` token, one ELU).
//! - [`patches`]: padded patches ready for the network.
//! - [`codec`]: whole timesteps to per-patch latents and back.
//! - [`loss`]: surface-aware and plain patch losses (candle, for the oracle).
//! - [`train`]: Adam, schedules, epochs, checkpoints, model files.
//! - [`profile`]: where training time goes, by kind of work.

pub mod cheb_conv;
pub mod codec;
pub mod engine;
pub mod graph;
pub mod kernels;
pub mod loss;
pub mod patches;
pub mod pool;
pub mod profile;
pub mod sparse;
pub mod train;

use candle_core::{DType, Device, Module, Result, Tensor, Var};
use candle_nn::{Linear, VarMap};
use cheb_conv::ChebConv;
use pool::NodeMapLayer;
use rand::{rngs::StdRng, Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The architecture: everything needed to rebuild the network.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Refinement level of the patches (4 in the paper).
    pub level: u32,
    /// Chebyshev order K (number of basis terms; 6 in the paper).
    pub k: usize,
    /// Channels after the first and second convolution (16, 32).
    pub channels: [usize; 2],
    /// Latent size per patch (10).
    pub latent: usize,
    /// Input channels (3: positions).
    pub in_channels: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self { level: 4, k: 6, channels: [16, 32], latent: 10, in_channels: 3 }
    }
}

/// Creates the trainable variables with a seeded generator (candle's CPU
/// generator cannot be seeded, and training must be reproducible).
pub struct Params<'a> {
    varmap: &'a VarMap,
    rng: StdRng,
    device: Device,
}

impl<'a> Params<'a> {
    /// Variables go into `varmap`, drawn from a generator seeded with `seed`.
    pub fn new(varmap: &'a VarMap, seed: u64, device: &Device) -> Self {
        Self { varmap, rng: StdRng::seed_from_u64(seed), device: device.clone() }
    }

    fn insert(&mut self, name: &str, t: Tensor) -> Result<Tensor> {
        let var = Var::from_tensor(&t)?;
        let tensor = var.as_tensor().clone();
        self.varmap.data().lock().expect("varmap lock").insert(name.to_string(), var);
        Ok(tensor)
    }

    /// A variable uniform in `[-bound, bound]`.
    pub fn uniform(&mut self, name: &str, shape: (usize, usize), bound: f64) -> Result<Tensor> {
        let b = bound as f32;
        let data: Vec<f32> = (0..shape.0 * shape.1).map(|_| self.rng.random_range(-b..=b)).collect();
        let t = Tensor::from_vec(data, shape, &self.device)?;
        self.insert(name, t)
    }

    /// A variable of `len` zeros under `name` (biases start at zero).
    pub fn zeros(&mut self, name: &str, len: usize) -> Result<Tensor> {
        let t = Tensor::zeros(len, DType::F32, &self.device)?;
        self.insert(name, t)
    }
}

fn linear(p: &mut Params, name: &str, cin: usize, cout: usize) -> Result<Linear> {
    // Xavier-uniform weights, zero bias, as the published network.
    let bound = (6.0 / (cin + cout) as f64).sqrt();
    let w = p.uniform(&format!("{name}.weight"), (cout, cin), bound)?;
    let b = p.zeros(&format!("{name}.bias"), cout)?;
    Ok(Linear::new(w, Some(b)))
}

/// The spectral CoSMA autoencoder.
pub struct Cosma {
    config: ModelConfig,
    nodes: [usize; 3],
    enc1: ChebConv,
    pool1: NodeMapLayer,
    enc2: ChebConv,
    pool2: NodeMapLayer,
    enc_lin: Linear,
    dec_lin: Linear,
    unpool2: NodeMapLayer,
    dec2: ChebConv,
    unpool1: NodeMapLayer,
    dec1: ChebConv,
    out: ChebConv,
    /// Threads of inference and validation in the engine.
    threads: usize,
}

/// Gain of the Xavier initialisation of the convolutions (published: 0.2).
pub const CONV_INIT_GAIN: f64 = 0.2;

impl Cosma {
    /// Builds the network for `config`, its variables in `params`.
    /// `threads`: the engine's threads for inference and validation.
    pub fn new(config: ModelConfig, params: &mut Params, threads: usize) -> Result<Self> {
        // Level 2 is the least with a bottom level (n/4 + 1 rows); the top is
        // the highest level a semi-regular structure may have.
        let levels = 2..=*crate::semireg::LEVELS.end();
        if !levels.contains(&config.level) || config.k == 0 || config.latent == 0 || config.channels.contains(&0) {
            candle_core::bail!("unsupported architecture {config:?}: level {levels:?}, K, channels and latent above 0");
        }
        let rows = graph::level_rows(config.level);
        let nodes = rows.map(graph::triangle_nodes);
        let lap = rows.map(|r| Arc::new(graph::cheb_laplacian(r)));
        let [c1, c2] = config.channels;
        let k = config.k;
        let dev = params.device.clone();
        let mut conv = |name: &str, level: usize, cin: usize, cout: usize, elu: bool| -> Result<ChebConv> {
            let bound = CONV_INIT_GAIN * (6.0 / (cin + cout) as f64).sqrt();
            let w = params.uniform(&format!("{name}.weight"), (k * cin, cout), bound)?;
            let b = params.zeros(&format!("{name}.bias"), cout)?;
            ChebConv::from_parts(w, b, lap[level].clone(), k, elu)
        };
        let enc1 = conv("enc1", 0, config.in_channels, c1, true)?;
        let enc2 = conv("enc2", 1, c1, c2, true)?;
        let dec2 = conv("dec2", 1, c2, c2, true)?;
        let dec1 = conv("dec1", 0, c2, c1, true)?;
        let out = conv("out", 0, c1, config.in_channels, false)?;
        let enc_lin = linear(params, "enc_lin", nodes[2] * c2, config.latent)?;
        let dec_lin = linear(params, "dec_lin", config.latent, nodes[2] * c2)?;
        let map = |m: sparse::Csr| NodeMapLayer::new(m, &dev);
        Ok(Self {
            config,
            nodes,
            enc1,
            pool1: map(graph::avg_pool(rows[0], &graph::top_pooling_mask(config.level)))?,
            enc2,
            pool2: map(graph::avg_pool(rows[1], &graph::middle_pooling_mask(config.level)))?,
            enc_lin,
            dec_lin,
            unpool2: map(graph::middle_unpool(config.level))?,
            dec2,
            unpool1: map(graph::top_unpool(config.level))?,
            dec1,
            out,
            threads,
        })
    }

    /// The architecture the weights were made for (level, K, channels,
    /// latent size).
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Input nodes per patch (276 at level 4).
    pub fn input_nodes(&self) -> usize {
        self.nodes[0]
    }

    /// Trainable parameters (23,053 for the paper's architecture).
    pub fn num_parameters(&self) -> usize {
        let lin = |l: &Linear| l.weight().elem_count() + l.bias().map_or(0, |b| b.elem_count());
        [&self.enc1, &self.enc2, &self.dec2, &self.dec1, &self.out].iter().map(|c| c.num_parameters()).sum::<usize>()
            + lin(&self.enc_lin)
            + lin(&self.dec_lin)
    }

    /// Patch latents by the reference layers (the test oracle; the engine
    /// is what runs): `(batch, nodes, in_channels) -> (batch, latent)`.
    pub fn encode(&self, x: &Tensor) -> Result<Tensor> {
        let b = x.dim(0)?;
        // Node-major inside (see cheb_conv): one transpose in, one out.
        let x = x.transpose(0, 1)?.contiguous()?;
        let h = self.pool1.forward(&self.enc1.forward(&x)?)?;
        let h = self.pool2.forward(&self.enc2.forward(&h)?)?;
        let h = h.transpose(0, 1)?.reshape((b, self.nodes[2] * self.config.channels[1]))?;
        self.enc_lin.forward(&h)
    }

    /// Reconstructed patches by the reference layers (the test oracle):
    /// `(batch, latent) -> (batch, nodes, in_channels)`.
    pub fn decode(&self, z: &Tensor) -> Result<Tensor> {
        let b = z.dim(0)?;
        let h = self.dec_lin.forward(z)?.reshape((b, self.nodes[2], self.config.channels[1]))?;
        let h = h.transpose(0, 1)?.contiguous()?;
        let h = self.dec2.forward(&self.unpool2.forward(&h)?)?;
        let h = self.dec1.forward(&self.unpool1.forward(&h)?)?;
        self.out.forward(&h)?.transpose(0, 1)?.contiguous()
    }
}

impl Cosma {
    /// Encode then decode: `(batch, nodes, 3) -> (batch, nodes, 3)`.
    pub fn forward_patches(&self, x: &Tensor) -> Result<Tensor> {
        self.decode(&self.encode(x)?)
    }
}

impl Module for Cosma {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_patches(x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_architecture_has_23053_parameters() {
        let vm = VarMap::new();
        let model = Cosma::new(ModelConfig::default(), &mut Params::new(&vm, 1, &Device::Cpu), 1).unwrap();
        assert_eq!(model.num_parameters(), 23_053);
        let total: usize = vm.all_vars().iter().map(|v| v.elem_count()).sum();
        assert_eq!(total, 23_053);
        assert_eq!(model.input_nodes(), 276);
    }

    #[test]
    fn shapes_through_the_network() {
        let vm = VarMap::new();
        let cfg = ModelConfig { level: 3, k: 3, channels: [4, 8], latent: 5, in_channels: 3 };
        let model = Cosma::new(cfg, &mut Params::new(&vm, 2, &Device::Cpu), 1).unwrap();
        // Level 3: 15 rows (120 nodes), 8 rows (36), 3 rows (6).
        assert_eq!(model.input_nodes(), 120);
        let x = Tensor::ones((2, 120, 3), DType::F32, &Device::Cpu).unwrap();
        let z = model.encode(&x).unwrap();
        assert_eq!(z.dims(), &[2, 5]);
        assert_eq!(model.decode(&z).unwrap().dims(), &[2, 120, 3]);
    }

    #[test]
    fn the_same_seed_gives_the_same_weights() {
        let draw = |seed| {
            let vm = VarMap::new();
            Cosma::new(ModelConfig::default(), &mut Params::new(&vm, seed, &Device::Cpu), 1).unwrap();
            let vars = vm.data().lock().unwrap();
            vars["enc1.weight"].as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()
        };
        assert_eq!(draw(7), draw(7));
        assert_ne!(draw(7), draw(8));
    }
}
