//! Training losses over padded patches in network order.
//!
//! Shapes: predictions and targets `(batch, nodes, channels)`, weights
//! `(batch, nodes)`.

use candle_core::{Result, Tensor};

/// The surface-aware MSE of spectral CoSMA: each unpadded node's squared
/// error weighted by `1 / |P_i|` (the number of patches its vertex is in),
/// padding weighted 0, averaged over all `batch * nodes * channels` entries
/// as the published code does, so every mesh vertex counts once overall.
pub fn surface_aware_mse(pred: &Tensor, target: &Tensor, weights: &Tensor) -> Result<Tensor> {
    (pred - target)?.sqr()?.broadcast_mul(&weights.unsqueeze(2)?)?.mean_all()
}

/// The plain patch-wise MSE: every unpadded node weighted 1 (`mask` is 1 on
/// the patch grid, 0 on padding), averaged over the unpadded entries, so a
/// vertex on a base edge counts twice and a base vertex once per patch.
pub fn patch_mse(pred: &Tensor, target: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let channels = pred.dim(2)? as f64;
    let sum = (pred - target)?.sqr()?.broadcast_mul(&mask.unsqueeze(2)?)?.sum_all()?;
    sum / (mask.sum_all()?.to_scalar::<f32>()? as f64 * channels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn weights_on_a_two_patch_mesh() {
        // Two patches of 3 nodes, 1 channel; node 2 of each patch is the same
        // shared vertex (|P| = 2), node 0 is padding.
        let dev = Device::Cpu;
        let pred = Tensor::new(&[[[0f32], [1.0], [2.0]], [[0.0], [1.0], [2.0]]], &dev).unwrap();
        let target = Tensor::new(&[[[5f32], [0.0], [0.0]], [[5.0], [0.0], [4.0]]], &dev).unwrap();
        let w = Tensor::new(&[[0f32, 1.0, 0.5], [0.0, 1.0, 0.5]], &dev).unwrap();
        // Squared errors: patch 0: (25, 1, 4), patch 1: (25, 1, 4).
        // Weighted: 0 + 1 + 2 + 0 + 1 + 2 = 6, over 6 entries -> 1.
        let l = surface_aware_mse(&pred, &target, &w).unwrap().to_scalar::<f32>().unwrap();
        assert!((l - 1.0).abs() < 1e-6);
        let mask = Tensor::new(&[[0f32, 1.0, 1.0], [0.0, 1.0, 1.0]], &dev).unwrap();
        // Plain: (1 + 4 + 1 + 4) / 4 = 2.5.
        let l = patch_mse(&pred, &target, &mask).unwrap().to_scalar::<f32>().unwrap();
        assert!((l - 2.5).abs() < 1e-6);
    }
}
