//! Encoding and decoding whole meshes: a timestep's positions over a known
//! semi-regular structure to per-patch latents, and latents back to a mesh.
//! This is what the daemon calls for every new timestep, so the tables are
//! built once per component and the buffers are reused. Every method runs
//! the engine ([`super::engine::Inference`]).

use super::engine::{Inference, Patches};
use super::Cosma;
use crate::semireg::{PatchSet, Rotation, SemiRegError, SemiRegular};

/// Why a mesh cannot be encoded or decoded.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum CodecError {
    /// The structure does not fit the model, or buffers have wrong sizes.
    #[error(transparent)]
    Structure(#[from] SemiRegError),
    /// The network failed.
    #[error("network: {0}")]
    Network(#[from] candle_core::Error),
    /// The model was trained for another refinement level.
    #[error("the model reads level-{model} patches, the mesh is level {mesh}")]
    Level { model: u32, mesh: u32 },
}

/// Per-patch latents of one timestep and the patch means that were removed.
#[derive(Debug, Clone, PartialEq)]
pub struct Encoding {
    /// `patches x latent`, row-major.
    pub latents: Vec<f32>,
    /// `patches x 3`: each patch's mean position (patches enter the network
    /// translated to zero mean).
    pub means: Vec<f32>,
    /// Values per patch in `latents` (the model's latent size, 10 for the
    /// paper's architecture).
    pub latent: usize,
}

impl Encoding {
    /// The shape embedding: all patch latents concatenated.
    pub fn shape_embedding(&self) -> &[f32] {
        &self.latents
    }
}

/// Encodes and decodes timesteps of one component (one semi-regular
/// structure) with one model, in rotation 0. The model's weights are read
/// when the codec is made.
pub struct MeshCodec<'a> {
    model: &'a Cosma,
    net: Inference,
    set: PatchSet,
    /// For each grid slot of the stored layout (in unpadded order), the
    /// network node that carries it.
    grid_nodes: Vec<usize>,
    scratch: Vec<f32>,
}

impl<'a> MeshCodec<'a> {
    /// Prepares the tables for `structure`.
    pub fn new(model: &'a Cosma, structure: &SemiRegular) -> Result<Self, CodecError> {
        if model.config().level != structure.level() {
            return Err(CodecError::Level { model: model.config().level, mesh: structure.level() });
        }
        let set = PatchSet::new(structure, Rotation::ALL[0]);
        let map = set.layout().network_map();
        let mut node_of_slot = vec![usize::MAX; set.padded_len()];
        for q in set.layout().network_unpadded() {
            node_of_slot[map[q as usize] as usize] = q as usize;
        }
        let grid_nodes = set.layout().unpadded_slots().iter().map(|&s| node_of_slot[s as usize]).collect();
        Ok(Self { model, net: Inference::new(model)?, set, grid_nodes, scratch: Vec::new() })
    }

    /// Number of patches.
    pub fn num_patches(&self) -> usize {
        self.set.num_patches()
    }

    /// The centred patches of one timestep in stored order into `out`
    /// (`patches * padded_len * 3`); `means` receives the patch means.
    fn gather(&self, positions: &[f32], out: &mut [f32], means: &mut [f32]) -> Result<(), CodecError> {
        Ok(self.set.gather_centred(positions, 3, out, means)?)
    }

    /// Latents of every patch of one timestep (`positions`: vertices x 3).
    pub fn encode(&mut self, positions: &[f32]) -> Result<Encoding, CodecError> {
        let mut v = self.encode_batch(&[positions])?;
        Ok(v.pop().expect("one timestep in, one encoding out"))
    }

    /// Latents of several timesteps in one pass through the network (the
    /// daemon's and `cosma analyze`'s path: one large batch amortises the
    /// per-call overhead).
    pub fn encode_batch(&mut self, steps: &[&[f32]]) -> Result<Vec<Encoding>, CodecError> {
        let (p, l) = (self.set.num_patches(), self.set.padded_len());
        let mut means = vec![0f32; steps.len() * p * 3];
        if steps.is_empty() {
            return Ok(Vec::new());
        }
        // The whole batch in stored order, in a buffer kept between calls
        // (allocating and faulting in its megabytes each time showed in
        // profiles); the encoder reads it through the network map, so it is
        // not reordered into a second buffer first.
        let mut scratch = std::mem::take(&mut self.scratch);
        scratch.resize(steps.len() * p * l * 3, 0.0);
        let gathered = steps
            .iter()
            .zip(scratch.chunks_exact_mut(p * l * 3))
            .zip(means.chunks_exact_mut(p * 3))
            .try_for_each(|((positions, out), m)| self.gather(positions, out, m));
        let z = gathered.and_then(|()| {
            let input = Patches { data: &scratch, slots: l, order: Some(self.set.layout().network_map()) };
            Ok(self.net.encode(input, steps.len() * p)?)
        });
        self.scratch = scratch;
        let z = z?;
        let latent = self.model.config().latent;
        Ok(z.chunks_exact(p * latent)
            .zip(means.chunks_exact(p * 3))
            .map(|(z, m)| Encoding { latents: z.to_vec(), means: m.to_vec(), latent })
            .collect())
    }

    /// Reassembled positions (vertices x 3) from latents and patch means.
    pub fn decode(&mut self, enc: &Encoding) -> Result<Vec<f32>, CodecError> {
        let p = self.set.num_patches();
        if enc.latent != self.model.config().latent || enc.latents.len() != p * enc.latent {
            let want = (p, self.model.config().latent);
            let msg =
                format!("{} latents of {} values for {} patches of {}", enc.latents.len(), enc.latent, want.0, want.1);
            return Err(candle_core::Error::Msg(msg).into());
        }
        let out = self.net.decode(&enc.latents)?;
        self.reassemble(&out, &enc.means)
    }

    /// Encodes and decodes one timestep in one pass, layer by layer as in
    /// training (what the GALLOP evaluation measures; the same numbers as
    /// [`MeshCodec::decode`] of [`MeshCodec::encode`] to rounding).
    pub fn reconstruct(&mut self, positions: &[f32]) -> Result<Vec<f32>, CodecError> {
        let nodes = self.model.input_nodes();
        let mut data = super::train::PatchData::new(nodes);
        let mut scratch = std::mem::take(&mut self.scratch);
        data.push_timestep(&self.set, positions, &mut scratch)?;
        self.scratch = scratch;
        let out = self.net.reconstruct(&data)?;
        self.reassemble(&out, data.means())
    }

    fn reassemble(&self, out: &[f32], means: &[f32]) -> Result<Vec<f32>, CodecError> {
        let nodes = self.model.input_nodes();
        let g = self.grid_nodes.len();
        let mut grid = Vec::with_capacity(self.set.num_patches() * g * 3);
        for (p, patch) in out.chunks_exact(nodes * 3).enumerate() {
            let m = &means[3 * p..3 * p + 3];
            for &q in &self.grid_nodes {
                grid.extend((0..3).map(|c| patch[3 * q + c] + m[c]));
            }
        }
        let mut positions = vec![0f32; self.set.multiplicity().len() * 3];
        self.set.reassemble(&grid, 3, &mut positions)?;
        Ok(positions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::icosahedron;
    use crate::model::{ModelConfig, Params};
    use crate::semireg::subdivide;
    use candle_core::Device;
    use candle_nn::VarMap;

    #[test]
    fn encode_decode_and_reconstruct_agree() {
        let (sr, mesh) = subdivide(&icosahedron(), 2).unwrap();
        let vm = VarMap::new();
        let arch = ModelConfig { level: 2, k: 3, channels: [4, 8], latent: 5, in_channels: 3 };
        let model = Cosma::new(arch, &mut Params::new(&vm, 4, &Device::Cpu), 1).unwrap();
        let mut codec = MeshCodec::new(&model, &sr).unwrap();
        let pos: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect();
        let enc = codec.encode(&pos).unwrap();
        assert_eq!((enc.latents.len(), enc.means.len(), enc.latent), (20 * 5, 20 * 3, 5));
        let moved: Vec<f32> = pos.iter().map(|v| v * 1.5).collect();
        let both = codec.encode_batch(&[&pos, &moved]).unwrap();
        assert_eq!(both[0].means, enc.means);
        for (x, y) in both[0].latents.iter().zip(&enc.latents) {
            assert!((x - y).abs() < 1e-5);
        }
        let single = codec.encode(&moved).unwrap();
        assert_eq!(both[1].means, single.means);
        for (x, y) in both[1].latents.iter().zip(&single.latents) {
            assert!((x - y).abs() < 1e-5);
        }
        let a = codec.decode(&enc).unwrap();
        let b = codec.reconstruct(&pos).unwrap();
        assert_eq!(a.len(), pos.len());
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-6);
        }
        // An untrained network outputs ~0 per patch, so the reconstruction is
        // close to each vertex's patch means: finite and near the sphere.
        assert!(a.iter().all(|v| v.is_finite() && v.abs() < 2.0));
        // A model of another level is refused.
        let (sr3, _) = subdivide(&icosahedron(), 3).unwrap();
        assert!(matches!(MeshCodec::new(&model, &sr3), Err(CodecError::Level { model: 2, mesh: 3 })));
    }
}
