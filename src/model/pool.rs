//! Pooling and unpooling layers: constant node maps between the patch
//! graphs of two levels (see [`super::graph`]), in plain candle ops as the
//! layers of the reference network (see [`super`]).
//!
//! Shapes (node-major, see [`super::cheb_conv`]): `(nodes_in, batch,
//! channels) -> (nodes_out, batch, channels)`.

use super::sparse::Csr;
use candle_core::{Device, Module, Result, Tensor};

/// Applies a fixed node map (average pooling that undoes a subdivision, or
/// unpooling by subdivision) as a product with the dense map.
#[derive(Clone)]
pub struct NodeMapLayer {
    map: Csr,
    dense: Tensor,
}

impl NodeMapLayer {
    /// The layer for `map` (`nodes_out x nodes_in`), on `device`.
    pub fn new(map: Csr, device: &Device) -> Result<Self> {
        let dense = Tensor::from_vec(map.to_dense().concat(), (map.rows(), map.cols()), device)?;
        Ok(Self { map, dense })
    }

    /// The map (`nodes_out x nodes_in`), sparse, for the engine.
    pub(super) fn map(&self) -> &Csr {
        &self.map
    }
}

impl Module for NodeMapLayer {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (n, b, c) = x.dims3()?;
        self.dense.matmul(&x.reshape((n, b * c))?)?.reshape((self.map.rows(), b, c))
    }
}

#[cfg(test)]
mod tests {
    use super::super::graph;
    use super::*;
    use candle_core::Var;

    #[test]
    fn pooling_forward_and_backward_by_hand() {
        // Level-1 triangle (3 rows) pooled to its corners.
        let layer = NodeMapLayer::new(graph::avg_pool(3, &[0, 3, 5]), &Device::Cpu).unwrap();
        let x = Var::new(&[[[3f32]], [[0.0]], [[0.0]], [[0.0]], [[0.0]], [[6.0]]], &Device::Cpu).unwrap();
        let y = layer.forward(x.as_tensor()).unwrap();
        // Corner 0 averages 0,1,2 -> 1; corner 3 averages 1,3,4 -> 0; corner 5 averages 2,4,5 -> 2.
        assert_eq!(y.flatten_all().unwrap().to_vec1::<f32>().unwrap(), vec![1.0, 0.0, 2.0]);
        let g = y.sum_all().unwrap().backward().unwrap();
        // d(sum)/dx_i = sum over kept nodes averaging x_i of 1/3: node 1 is in two.
        let third = 1.0 / 3.0;
        let gx = g.get(x.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let want = [third, 2.0 * third, 2.0 * third, third, 2.0 * third, third];
        for (a, b) in gx.iter().zip(want) {
            assert!((a - b).abs() < 1e-6);
        }
    }
}
