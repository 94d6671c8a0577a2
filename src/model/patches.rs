//! Patches ready for the network: the training and validation sets the
//! trainer and [`super::engine`] read, built from in-memory timesteps.

use crate::semireg::{PatchSet, SemiRegError};
use candle_core::{Device, Result, Tensor};

/// Padded patches ready for the network: zero-mean inputs in network order
/// `(n, nodes, 3)` and surface-aware loss weights `(n, nodes)`.
#[derive(Debug, Clone, Default)]
pub struct PatchData {
    nodes: usize,
    inputs: Vec<f32>,
    weights: Vec<f32>,
    means: Vec<f32>,
}

impl PatchData {
    /// An empty set for patches of `nodes` network nodes (276 at level 4).
    pub fn new(nodes: usize) -> Self {
        Self { nodes, ..Self::default() }
    }

    /// Number of patches.
    pub fn len(&self) -> usize {
        self.weights.len().checked_div(self.nodes).unwrap_or(0)
    }

    /// Whether there are no patches.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Network nodes per patch.
    pub fn nodes(&self) -> usize {
        self.nodes
    }

    /// The zero-mean inputs, `(n, nodes, 3)` flat.
    pub fn inputs(&self) -> &[f32] {
        &self.inputs
    }

    /// The surface-aware loss weights, `(n, nodes)` flat.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// A set from raw inputs `(n, nodes, 3)` and weights `(n, nodes)`, for tests.
    #[cfg(test)]
    pub(crate) fn from_parts(nodes: usize, inputs: Vec<f32>, weights: Vec<f32>) -> Self {
        let means = vec![0.0; weights.len() / nodes.max(1) * 3];
        Self { nodes, inputs, weights, means }
    }

    /// The per-patch means removed from the inputs, `(n, 3)` flat.
    pub fn means(&self) -> &[f32] {
        &self.means
    }

    /// Appends every patch of one timestep (`positions`: vertices x 3) in
    /// the rotation of `set`. `scratch` is reused between calls.
    pub fn push_timestep(
        &mut self,
        set: &PatchSet,
        positions: &[f32],
        scratch: &mut Vec<f32>,
    ) -> std::result::Result<(), SemiRegError> {
        let map = set.layout().network_map();
        if map.len() != self.nodes {
            return Err(SemiRegError::Length {
                what: "network nodes of the patch layout",
                got: map.len(),
                expected: self.nodes,
            });
        }
        let (p, l) = (set.num_patches(), set.padded_len());
        scratch.resize(p * l * 3, 0.0);
        let start = self.means.len();
        self.means.resize(start + p * 3, 0.0);
        set.gather_centred(positions, 3, scratch, &mut self.means[start..])?;
        set.to_network_order(scratch, 3, &mut self.inputs);
        set.to_network_order(&set.loss_weights(), 1, &mut self.weights);
        Ok(())
    }

    /// The patches `idx` as tensors `(b, nodes, 3)` and `(b, nodes)`.
    pub fn batch(&self, idx: &[usize], device: &Device) -> Result<(Tensor, Tensor)> {
        let n = self.nodes;
        let mut x = Vec::with_capacity(idx.len() * n * 3);
        let mut w = Vec::with_capacity(idx.len() * n);
        for &i in idx {
            x.extend_from_slice(&self.inputs[i * n * 3..(i + 1) * n * 3]);
            w.extend_from_slice(&self.weights[i * n..(i + 1) * n]);
        }
        Ok((Tensor::from_vec(x, (idx.len(), n, 3), device)?, Tensor::from_vec(w, (idx.len(), n), device)?))
    }
}
