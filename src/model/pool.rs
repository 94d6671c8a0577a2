//! Pooling and unpooling layers: constant node maps between the patch
//! graphs of two levels (see [`super::graph`]).
//!
//! Shapes (node-major, see [`super::ops`]): `(nodes_in, batch, channels)
//! -> (nodes_out, batch, channels)`.

use super::ops::NodeMap;
use super::sparse::Csr;
use candle_core::{Module, Result, Tensor};

/// Applies a fixed sparse node map (average pooling that undoes a
/// subdivision, or unpooling by subdivision).
#[derive(Clone)]
pub struct NodeMapLayer {
    op: NodeMap,
}

impl NodeMapLayer {
    /// The layer for `map` (`nodes_out x nodes_in`).
    pub fn new(map: Csr, threads: usize) -> Self {
        Self { op: NodeMap::new(map, threads) }
    }

    /// The map (`nodes_out x nodes_in`), for the inference encoder.
    pub(super) fn map(&self) -> &Csr {
        &self.op.map
    }
}

impl Module for NodeMapLayer {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op1(self.op.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::super::graph;
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn pooling_forward_and_backward_by_hand() {
        // Level-1 triangle (3 rows) pooled to its corners.
        let layer = NodeMapLayer::new(graph::avg_pool(3, &[0, 3, 5]), 1);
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
