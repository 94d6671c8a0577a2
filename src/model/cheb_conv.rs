//! Chebyshev graph convolution on a fixed patch graph (PyTorch Geometric's
//! `ChebConv` with symmetric normalisation and `lambda_max = 2`), in plain
//! candle ops: the layer of the reference network the engine is tested
//! against (see [`super`]).
//!
//! Shapes (node-major, every patch of a batch on the same graph): input
//! `(nodes, batch, cin)`, output `(nodes, batch, cout)`.
//! `out = act(sum_{k<K} T_k(L^) x W_k + b)`, `act` the identity or ELU, with
//! `T_0 = I`, `T_1 = L^`, `T_k = 2 L^ T_{k-1} - T_{k-2}`,
//! `L^ = -D^{-1/2} A D^{-1/2}`. The Laplacian is a dense `(nodes, nodes)`
//! tensor here, so the basis is plain matrix products with candle's own
//! backward: nothing is shared with the engine's sparse kernels.

use super::sparse::Csr;
use candle_core::{Module, Result, Tensor, D};
use candle_nn::{Init, VarBuilder};
use std::sync::Arc;

/// One Chebyshev convolution layer.
#[derive(Clone)]
pub struct ChebConv {
    weight: Tensor,
    bias: Tensor,
    /// The scaled Laplacian, sparse (what the engine reads).
    lap: Arc<Csr>,
    /// The same, dense, on the weights' device.
    dense_lap: Tensor,
    k: usize,
    elu: bool,
}

impl ChebConv {
    /// A layer of order `k` from `cin` to `cout` channels on the graph with
    /// scaled Laplacian `lap`, with ELU if `elu`. Weights start
    /// Xavier-uniform per `T_k` block with gain `gain` (the published network
    /// uses 0.2), biases at zero.
    #[allow(clippy::too_many_arguments)]
    pub fn new(lap: Arc<Csr>, k: usize, cin: usize, cout: usize, elu: bool, gain: f64, vb: VarBuilder) -> Result<Self> {
        let bound = gain * (6.0 / (cin + cout) as f64).sqrt();
        let weight = vb.get_with_hints((k * cin, cout), "weight", Init::Uniform { lo: -bound, up: bound })?;
        let bias = vb.get_with_hints(cout, "bias", Init::Const(0.0))?;
        Self::from_parts(weight, bias, lap, k, elu)
    }

    /// A layer from existing weight `(k * cin, cout)` and bias `(cout)` tensors.
    pub fn from_parts(weight: Tensor, bias: Tensor, lap: Arc<Csr>, k: usize, elu: bool) -> Result<Self> {
        let n = lap.rows();
        let dense_lap = Tensor::from_vec(lap.to_dense().concat(), (n, n), weight.device())?;
        Ok(Self { weight, bias, lap, dense_lap, k, elu })
    }

    /// The weight `(k * cin, cout)`, the bias, the sparse Laplacian, the
    /// order and whether an ELU follows: what the engine packs.
    pub(super) fn parts(&self) -> (&Tensor, &Tensor, &Csr, usize, bool) {
        (&self.weight, &self.bias, &self.lap, self.k, self.elu)
    }

    /// Trainable parameters: `K * cin * cout + cout`.
    pub fn num_parameters(&self) -> usize {
        self.weight.elem_count() + self.bias.elem_count()
    }
}

impl Module for ChebConv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (n, b, cin) = x.dims3()?;
        let cout = self.weight.dim(1)?;
        // Node-major `(nodes, batch * cin)`: the Laplacian multiplies from the left.
        let x0 = x.reshape((n, b * cin))?;
        let mut ts = vec![x0.clone()];
        if self.k > 1 {
            ts.push(self.dense_lap.matmul(&x0)?);
        }
        for kk in 2..self.k {
            let next = ((self.dense_lap.matmul(&ts[kk - 1])? * 2.0)? - &ts[kk - 2])?;
            ts.push(next);
        }
        // Row `(node, patch)` of the concatenation is `[T_0 x | T_1 x | ...]`,
        // matching the stacked weight.
        let ts = ts.iter().map(|t| t.reshape((n * b, cin))).collect::<Result<Vec<_>>>()?;
        let out = Tensor::cat(&ts, D::Minus1)?.matmul(&self.weight)?.broadcast_add(&self.bias)?;
        let out = if self.elu { out.elu(1.0)? } else { out };
        out.reshape((n, b, cout))
    }
}

#[cfg(test)]
mod tests {
    use super::super::graph::cheb_laplacian;
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    fn close(a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "element {i}: {x} vs {y}");
        }
    }

    /// Dense reference: T_k built with dense matrix products.
    fn dense_cheb(lap: &[Vec<f32>], k: usize, x: &[f32], cin: usize, w: &[f32], cout: usize, b: &[f32]) -> Vec<f32> {
        let n = lap.len();
        let mul = |m: &[f32]| -> Vec<f32> {
            let mut o = vec![0f32; n * cin];
            for i in 0..n {
                for j in 0..n {
                    for c in 0..cin {
                        o[i * cin + c] += lap[i][j] * m[j * cin + c];
                    }
                }
            }
            o
        };
        let mut ts = vec![x.to_vec()];
        if k > 1 {
            ts.push(mul(x));
        }
        for kk in 2..k {
            let l = mul(&ts[kk - 1]);
            ts.push(l.iter().zip(&ts[kk - 2]).map(|(a, p)| 2.0 * a - p).collect());
        }
        let mut out = vec![0f32; n * cout];
        for i in 0..n {
            for o in 0..cout {
                let mut s = b[o];
                for (kk, t) in ts.iter().enumerate() {
                    for c in 0..cin {
                        s += t[i * cin + c] * w[(kk * cin + c) * cout + o];
                    }
                }
                out[i * cout + o] = s;
            }
        }
        out
    }

    #[test]
    fn three_node_graph_by_hand() {
        // Triangle graph: L^ = -A/2. x = (1, 0, 0), one channel, K = 3,
        // weights w_k = 1, bias 0: T0 x = (1,0,0), T1 x = (0,-.5,-.5),
        // T2 x = 2 L^ T1 x - x = 2 * (0.5, 0.25, 0.25) - (1,0,0) = (0, .5, .5).
        // Sum: (1, 0, 0).
        let dev = Device::Cpu;
        let lap = Arc::new(cheb_laplacian(2));
        let x = Tensor::new(&[[[1f32]], [[0.0]], [[0.0]]], &dev).unwrap();
        let w = Tensor::new(&[[1f32], [1.0], [1.0]], &dev).unwrap();
        let b = Tensor::new(&[0f32], &dev).unwrap();
        let layer = ChebConv::from_parts(w, b.clone(), lap.clone(), 3, false).unwrap();
        let out = layer.forward(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        close(&out, &[1.0, 0.0, 0.0], 1e-6);
        // Only T2: w = (0, 0, 1) gives (0, .5, .5).
        let w = Tensor::new(&[[0f32], [0.0], [1.0]], &dev).unwrap();
        let layer = ChebConv::from_parts(w, b, lap, 3, false).unwrap();
        let out = layer.forward(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        close(&out, &[0.0, 0.5, 0.5], 1e-6);
    }

    #[test]
    fn matches_a_dense_reference_on_the_patch_graph() {
        let dev = Device::Cpu;
        let lap = cheb_laplacian(23);
        let dense = lap.to_dense();
        let (k, cin, cout, batch) = (6, 3, 4, 2);
        let lap = Arc::new(lap);
        let n = 276;
        // Patch-major values, transposed to node-major for the op.
        let x: Vec<f32> = (0..batch * n * cin).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
        let node_major = |v: &[f32], c: usize| -> Vec<f32> {
            (0..n).flat_map(|i| (0..batch).flat_map(move |p| (0..c).map(move |ch| v[(p * n + i) * c + ch]))).collect()
        };
        let w: Vec<f32> = (0..k * cin * cout).map(|i| ((i * 13 % 29) as f32 / 14.0) - 1.0).collect();
        let b = vec![0.1, -0.2, 0.3, 0.0];
        let xt = Tensor::from_vec(node_major(&x, cin), (n, batch, cin), &dev).unwrap();
        let wt = Tensor::from_vec(w.clone(), (k * cin, cout), &dev).unwrap();
        let bt = Tensor::from_vec(b.clone(), cout, &dev).unwrap();
        let out = ChebConv::from_parts(wt, bt, lap, k, false)
            .unwrap()
            .forward(&xt)
            .unwrap()
            .transpose(0, 1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for p in 0..batch {
            let want = dense_cheb(&dense, k, &x[p * n * cin..(p + 1) * n * cin], cin, &w, cout, &b);
            close(&out[p * n * cout..(p + 1) * n * cout], &want, 1e-5);
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::Cpu;
        let (k, cin, cout, batch) = (6, 2, 3, 2);
        let lap = Arc::new(cheb_laplacian(5));
        let n = lap.rows();
        let xs: Vec<f32> = (0..batch * n * cin).map(|i| ((i * 7 % 19) as f32 / 9.5) - 1.0).collect();
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let layer = ChebConv::new(lap, k, cin, cout, true, 1.0, vb.pp("c")).unwrap();
        // A non-trivial scalar: sum of out * fixed pattern.
        let pattern = Tensor::from_vec(
            (0..batch * n * cout).map(|i| (i % 5) as f32 - 2.0).collect::<Vec<f32>>(),
            (n, batch, cout),
            &dev,
        )
        .unwrap();
        let loss = |x: &Tensor| -> f64 {
            (layer.forward(x).unwrap() * &pattern).unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() as f64
        };
        let x = Var::from_tensor(&Tensor::from_vec(xs.clone(), (n, batch, cin), &dev).unwrap()).unwrap();
        let l = (layer.forward(x.as_tensor()).unwrap() * &pattern).unwrap().sum_all().unwrap();
        let grads = l.backward().unwrap();
        let gx = grads.get(x.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let eps = 1e-2f32;
        for i in [0usize, 3, 7, 11, 29, 41, 59] {
            let (mut up, mut down) = (xs.clone(), xs.clone());
            up[i] += eps;
            down[i] -= eps;
            let fu = loss(&Tensor::from_vec(up, (n, batch, cin), &dev).unwrap());
            let fd = loss(&Tensor::from_vec(down, (n, batch, cin), &dev).unwrap());
            let num = ((fu - fd) / (2.0 * eps as f64)) as f32;
            assert!((num - gx[i]).abs() < 2e-2 * (1.0 + num.abs()), "dx[{i}]: {} vs numeric {num}", gx[i]);
        }
        // Weight and bias gradients against finite differences too.
        let vars = vm.all_vars();
        for v in &vars {
            let g = grads.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let orig = v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for i in [0usize, 1, g.len() - 1] {
                let shape = v.as_tensor().shape().clone();
                let set = |delta: f32| {
                    let mut w = orig.clone();
                    w[i] += delta;
                    v.set(&Tensor::from_vec(w, shape.clone(), &dev).unwrap()).unwrap();
                    let f = loss(x.as_tensor());
                    v.set(&Tensor::from_vec(orig.clone(), shape.clone(), &dev).unwrap()).unwrap();
                    f
                };
                let num = ((set(eps) - set(-eps)) / (2.0 * eps as f64)) as f32;
                assert!((num - g[i]).abs() < 2e-2 * (1.0 + num.abs()), "param grad {i}: {} vs {num}", g[i]);
            }
        }
    }
}
