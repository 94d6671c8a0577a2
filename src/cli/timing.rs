//! Timings of the hot paths, printed by `cosma bench`. Figures are medians
//! over repeated runs in one process, so ratios between lines are meaningful
//! even on a shared, noisy machine.

use cosma::mesh::TriMesh;
use cosma::semireg::{ingest, PatchSet, Rotation, SemiRegError};
use std::fmt;
use std::time::Instant;

/// Results of [`patches`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct PatchBench {
    /// Mesh vertices.
    pub vertices: usize,
    /// Patches (base faces).
    pub patches: usize,
    /// Refinement level.
    pub level: u32,
    /// Stored nodes gathered per timestep over the three rotations.
    pub nodes: usize,
    /// Iterations timed.
    pub iterations: usize,
    /// Recovering the patch grids from connectivity, once per component.
    pub ingest_ms: f64,
    /// Building the three rotations' gather tables, once per component.
    pub tables_ms: f64,
    /// Gathering all padded patches of one timestep, 3 rotations (median).
    pub extract_us: f64,
    /// The same with zero-mean centring per patch (median).
    pub extract_centred_us: f64,
    /// Reassembling one rotation's patches into per-vertex values (median).
    pub reassemble_us: f64,
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

fn time_us(iterations: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm caches and page in the buffers
    median(
        (0..iterations)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e6
            })
            .collect(),
    )
}

/// Times patch extraction for `mesh` (semi-regular over `base`) from
/// positions already in memory.
pub fn patches(mesh: &TriMesh, base: &TriMesh, iterations: usize) -> Result<PatchBench, SemiRegError> {
    let iterations = iterations.max(1);
    let t = Instant::now();
    let sr = ingest(mesh, base, None)?;
    let ingest_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let sets: Vec<PatchSet> = Rotation::ALL.iter().map(|&r| PatchSet::new(&sr, r)).collect();
    let tables_ms = t.elapsed().as_secs_f64() * 1e3;
    let values: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect();
    let per_rotation = sets[0].num_patches() * sets[0].padded_len() * 3;
    let mut out = vec![0f32; 3 * per_rotation];
    let mut means = vec![0f32; 3 * sets[0].num_patches() * 3];
    let extract_us = time_us(iterations, || {
        for (set, o) in sets.iter().zip(out.chunks_exact_mut(per_rotation)) {
            set.gather(&values, 3, o).expect("buffer sizes match");
        }
    });
    let extract_centred_us = time_us(iterations, || {
        for ((set, o), m) in
            sets.iter().zip(out.chunks_exact_mut(per_rotation)).zip(means.chunks_exact_mut(sets[0].num_patches() * 3))
        {
            set.gather_centred(&values, 3, o, m).expect("buffer sizes match");
        }
    });
    sets[0].gather(&values, 3, &mut out[..per_rotation])?;
    let mut back = vec![0f32; values.len()];
    let reassemble_us = time_us(iterations, || {
        sets[0].reassemble_padded(&out[..per_rotation], 3, &mut back).expect("buffer sizes match");
    });
    Ok(PatchBench {
        vertices: mesh.num_vertices(),
        patches: sr.num_patches(),
        level: sr.level(),
        nodes: 3 * sets[0].num_patches() * sets[0].padded_len(),
        iterations,
        ingest_ms,
        tables_ms,
        extract_us,
        extract_centred_us,
        reassemble_us,
    })
}

impl fmt::Display for PatchBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "mesh: {} vertices, {} patches, level {}", self.vertices, self.patches, self.level)?;
        writeln!(f, "ingest (once per component): {:.2} ms", self.ingest_ms)?;
        writeln!(f, "gather tables, 3 rotations (once per component): {:.2} ms", self.tables_ms)?;
        writeln!(
            f,
            "extract all padded patches, 3 rotations, one timestep: {:.1} us ({} nodes, median of {})",
            self.extract_us, self.nodes, self.iterations
        )?;
        writeln!(f, "extract + zero-mean centring, 3 rotations: {:.1} us", self.extract_centred_us)?;
        write!(f, "reassemble one rotation to vertices: {:.1} us", self.reassemble_us)
    }
}

/// Results of [`train`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainBench {
    /// Training patches per epoch.
    pub train_patches: usize,
    /// Validation patches per epoch.
    pub val_patches: usize,
    /// Epochs timed.
    pub epochs: usize,
    /// Threads of the dense products.
    pub threads: usize,
    /// Mean seconds per epoch, training plus validation.
    pub seconds_per_epoch: f64,
    /// Of which training.
    pub train_seconds: f64,
    /// Of which validation.
    pub val_seconds: f64,
    /// Thread-seconds per epoch in the sparse Laplacian products (summed
    /// over the threads: the engine times each block on its own thread).
    pub laplacian_seconds: f64,
    /// Thread-seconds per epoch in the dense products (convolutions and the
    /// two linear layers).
    pub dense_seconds: f64,
    /// Thread-seconds per epoch in pooling and unpooling.
    pub pool_seconds: f64,
    /// Seconds per epoch in the optimiser (on the calling thread alone).
    pub optimiser_seconds: f64,
    /// Loss after the last epoch (training, validation).
    pub losses: (f64, f64),
}

/// Trains the paper's architecture for `epochs` on the GALLOP protocol
/// (data already loaded) and splits the time by kind of work.
pub fn train(gallop: &cosma::gallop::Gallop, epochs: usize, threads: usize) -> anyhow::Result<TrainBench> {
    use cosma::model::{profile, train::TrainConfig, train::Trainer, ModelConfig};
    let arch = ModelConfig::default();
    let nodes = cosma::semireg::PaddedLayout::new(arch.level).network_map().len();
    let (train, val) = gallop.protocol_data(&Rotation::ALL, nodes, &cosma::gallop::Split::default())?;
    let mut trainer = Trainer::new(arch, TrainConfig { epochs, threads, ..TrainConfig::default() })?;
    profile::reset();
    let mut last = None;
    for _ in 0..epochs.max(1) {
        last = Some(trainer.epoch(&train, &val, |_, _, _| {})?);
    }
    let h = trainer.history();
    let e = h.len() as f64;
    let [lap, dense, pool, opt] = profile::seconds().map(|s| s / e);
    let (tr, va) =
        (h.iter().map(|s| s.train_seconds).sum::<f64>() / e, h.iter().map(|s| s.val_seconds).sum::<f64>() / e);
    let last = last.expect("one epoch");
    Ok(TrainBench {
        train_patches: train.len(),
        val_patches: val.len(),
        epochs: h.len(),
        threads,
        seconds_per_epoch: tr + va,
        train_seconds: tr,
        val_seconds: va,
        laplacian_seconds: lap,
        dense_seconds: dense,
        pool_seconds: pool,
        optimiser_seconds: opt,
        losses: (last.train_loss, last.val_loss),
    })
}

impl fmt::Display for TrainBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:.2} s/epoch ({} training + {} validation patches, {} thread(s), mean of {} epoch(s))",
            self.seconds_per_epoch, self.train_patches, self.val_patches, self.threads, self.epochs
        )?;
        writeln!(f, "  training {:.2} s, validation {:.2} s", self.train_seconds, self.val_seconds)?;
        // The kinds are timed on the thread that does the work, so they add
        // up to the threads' time, wall time times threads, not wall time.
        let threads = self.threads.max(1) as f64;
        let budget = self.seconds_per_epoch * threads;
        writeln!(
            f,
            "  thread-seconds per epoch by kind of work, as a share of {} thread(s) x {:.2} s wall = {budget:.2} s:",
            self.threads, self.seconds_per_epoch
        )?;
        let other = budget - self.laplacian_seconds - self.dense_seconds - self.pool_seconds - self.optimiser_seconds;
        for (name, s) in [
            ("Laplacian products (sparse)", self.laplacian_seconds),
            ("dense layers (conv + linear)", self.dense_seconds),
            ("pooling/unpooling", self.pool_seconds),
            ("optimiser", self.optimiser_seconds),
            ("other (elementwise, loss, gather, idle threads)", other),
        ] {
            writeln!(f, "  {name:<48} {s:7.2} s  {:5.1} %", 100.0 * s / budget)?;
        }
        write!(f, "  losses after the last epoch: train {:.3e}, validation {:.3e}", self.losses.0, self.losses.1)
    }
}

/// Results of [`cheb`]: forward + backward of one Chebyshev layer on a batch.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ChebBench {
    /// Patches per batch.
    pub batch: usize,
    /// Graph nodes (276 at level 4).
    pub nodes: usize,
    /// Input and output channels.
    pub channels: (usize, usize),
    /// Chebyshev order.
    pub k: usize,
    /// The engine's convolution (sparse basis, cosma's kernels, by blocks
    /// of patches on one thread), ms.
    pub engine_ms: f64,
    /// The reference layer: candle ops with the Laplacian as a dense
    /// matrix and candle's autograd, ms.
    pub dense_ms: f64,
    /// candle ops with the Laplacian applied by index_select / index_add, ms.
    pub index_ms: f64,
    /// Largest difference between the engine's and the reference's outputs.
    pub max_difference: f32,
}

/// Times one ChebConv layer (forward and backward of `sum(out^2)`) three
/// ways on the level-4 patch graph: the engine's convolution, the
/// reference layer (dense candle ops), index-based candle ops. `threads`
/// is not used: the engine's layer runs on the calling thread, candle on
/// its own threads (`CANDLE_NUM_THREADS`, which `cosma` sets to 1).
pub fn cheb(batch: usize, cin: usize, cout: usize, k: usize, iterations: usize) -> candle_core::Result<ChebBench> {
    use candle_core::{Device, Module, Tensor, Var, D};
    use cosma::model::cheb_conv::ChebConv;
    use cosma::model::engine::ChebLayer;
    use cosma::model::graph::cheb_laplacian;
    let dev = Device::Cpu;
    let lap = std::sync::Arc::new(cheb_laplacian(23));
    let n = lap.rows();
    // Patch-major `(batch, nodes, cin)` for the engine, node-major for candle.
    let x: Vec<f32> = (0..batch * n * cin).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
    let w: Vec<f32> = (0..k * cin * cout).map(|i| ((i * 13 % 29) as f32 / 140.0) - 0.1).collect();
    let xv = Var::from_tensor(&Tensor::from_slice(&x, (batch, n, cin), &dev)?.transpose(0, 1)?.contiguous()?)?;
    let wv = Var::from_tensor(&Tensor::from_slice(&w, (k * cin, cout), &dev)?)?;
    let bv = Var::from_tensor(&Tensor::zeros(cout, candle_core::DType::F32, &dev)?)?;
    let engine = ChebLayer::new(&lap, k, &w, &vec![0.0; cout], false)?;
    let layer = ChebConv::from_parts(wv.as_tensor().clone(), bv.as_tensor().clone(), lap.clone(), k, false)?;
    let dense = || layer.forward(xv.as_tensor());
    // Index-based: gather the neighbour rows, scale, add into their rows.
    let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        for (c, v) in lap.row(i) {
            rows.push(i as u32);
            cols.push(c as u32);
            vals.push(v);
        }
    }
    let (rows, cols) = (Tensor::new(rows.as_slice(), &dev)?, Tensor::new(cols.as_slice(), &dev)?);
    let vals = Tensor::from_vec(vals.clone(), (vals.len(), 1), &dev)?;
    let apply = |t: &Tensor| -> candle_core::Result<Tensor> {
        let g = t.index_select(&cols, 0)?.broadcast_mul(&vals)?;
        t.zeros_like()?.index_add(&rows, &g, 0)
    };
    let index = || -> candle_core::Result<Tensor> {
        let x0 = xv.as_tensor().reshape((n, batch * cin))?;
        let mut ts = vec![x0.clone()];
        if k > 1 {
            ts.push(apply(&x0)?);
        }
        for kk in 2..k {
            let next = ((apply(&ts[kk - 1])? * 2.0)? - &ts[kk - 2])?;
            ts.push(next);
        }
        let ts: Vec<Tensor> = ts.iter().map(|t| t.reshape((n * batch, cin))).collect::<candle_core::Result<_>>()?;
        Tensor::cat(&ts, D::Minus1)?.matmul(wv.as_tensor())?.broadcast_add(bv.as_tensor())?.reshape((n, batch, cout))
    };
    let median_ms = |run: &mut dyn FnMut() -> candle_core::Result<()>| -> candle_core::Result<f64> {
        run()?;
        let mut ts = Vec::new();
        for _ in 0..iterations.max(1) {
            let t = Instant::now();
            run()?;
            ts.push(t.elapsed().as_secs_f64() * 1e3);
        }
        Ok(median(ts))
    };
    let candle = |f: &dyn Fn() -> candle_core::Result<Tensor>| {
        median_ms(&mut || {
            f()?.sqr()?.sum_all()?.backward()?;
            Ok(())
        })
    };
    let a = engine.forward_backward(&x, batch);
    let b = dense()?.transpose(0, 1)?.flatten_all()?.to_vec1::<f32>()?;
    let max_difference = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    Ok(ChebBench {
        batch,
        nodes: n,
        channels: (cin, cout),
        k,
        engine_ms: median_ms(&mut || {
            engine.forward_backward(&x, batch);
            Ok(())
        })?,
        dense_ms: candle(&dense)?,
        index_ms: candle(&index)?,
        max_difference,
    })
}

impl fmt::Display for ChebBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "ChebConv K = {}, {} -> {} channels, {} patches x {} nodes, forward + backward (median):",
            self.k, self.channels.0, self.channels.1, self.batch, self.nodes
        )?;
        writeln!(f, "  engine (sparse basis, cosma's kernels): {:8.2} ms", self.engine_ms)?;
        writeln!(
            f,
            "  reference: candle ops, dense Laplacian: {:8.2} ms  ({:.1}x)",
            self.dense_ms,
            self.dense_ms / self.engine_ms
        )?;
        writeln!(
            f,
            "  candle ops, index_select/index_add:     {:8.2} ms  ({:.1}x)",
            self.index_ms,
            self.index_ms / self.engine_ms
        )?;
        write!(f, "  engine vs reference output: max difference {:.2e}", self.max_difference)
    }
}

/// Results of [`remesh`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct RemeshBench {
    /// Input vertices and faces.
    pub input: [usize; 2],
    /// Base faces (patches) and semi-regular vertices.
    pub output: [usize; 2],
    /// Remeshing once (repair, simplify, fit, map), seconds.
    pub remesh_s: f64,
    /// Carrying one timestep over with the map (median), microseconds.
    pub transfer_us: f64,
    /// The same per 10,000 semi-regular vertices.
    pub transfer_us_per_10k: f64,
    /// Checking a timestep's connectivity against the map (median), microseconds.
    pub check_us: f64,
    /// Iterations timed.
    pub iterations: usize,
}

/// Times remeshing `input` once and transferring a timestep with the map.
pub fn remesh(
    input: &TriMesh,
    opts: &cosma::semireg::RemeshOptions,
    iterations: usize,
) -> Result<RemeshBench, cosma::semireg::RemeshError> {
    let iterations = iterations.max(1);
    let t = Instant::now();
    let r = cosma::semireg::remesh(input, opts)?;
    let remesh_s = t.elapsed().as_secs_f64();
    // A moved "timestep": same connectivity, other positions.
    let step: Vec<[f64; 3]> = input.positions.iter().map(|p| [p[0] * 1.01, p[1] + 0.02, p[2]]).collect();
    let mut out = Vec::with_capacity(r.map.len());
    let transfer_us = time_us(iterations, || r.map.apply_positions(&step, &mut out).expect("same vertex count"));
    let step_mesh = TriMesh { positions: step.clone(), faces: input.faces.clone() };
    let check_us = time_us(iterations, || r.map.check(&step_mesh).expect("same connectivity"));
    Ok(RemeshBench {
        input: [input.num_vertices(), input.num_faces()],
        output: [r.base.num_faces(), r.mesh.num_vertices()],
        remesh_s,
        transfer_us,
        transfer_us_per_10k: transfer_us * 1e4 / r.mesh.num_vertices() as f64,
        check_us,
        iterations,
    })
}

impl fmt::Display for RemeshBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "remesh {} vertices / {} faces -> {} patches, {} semi-regular vertices: {:.2} s",
            self.input[0], self.input[1], self.output[0], self.output[1], self.remesh_s
        )?;
        writeln!(
            f,
            "transfer one timestep: {:.1} us ({:.1} us per 10k semi-regular vertices, median of {})",
            self.transfer_us, self.transfer_us_per_10k, self.iterations
        )?;
        write!(f, "connectivity check of one timestep: {:.1} us", self.check_us)
    }
}
