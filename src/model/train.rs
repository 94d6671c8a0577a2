//! Training: patch datasets in network order, Adam, learning-rate
//! schedules, epochs with validation, checkpoints that can be resumed.
//!
//! Pure: data comes in as [`PatchData`] built from in-memory meshes; files
//! are written only by [`Trainer::save`].

use super::engine::Engine;
pub use super::patches::PatchData;
use super::{Cosma, ModelConfig, Params};
use candle_core::{Device, Result, Tensor, Var};
use candle_nn::VarMap;
use rand::{rngs::StdRng, seq::SliceRandom, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// How the learning rate moves over training.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LrSchedule {
    /// The same rate throughout (the published protocol: 1e-4).
    Constant,
    /// Linear warm-up over `warmup` of all steps (a fraction), then cosine
    /// decay to `final_factor` times the peak.
    Cosine {
        /// Fraction of all steps spent warming up.
        warmup: f64,
        /// Final rate as a fraction of the peak.
        final_factor: f64,
    },
}

impl LrSchedule {
    /// Rate at `step` of `total` steps for peak rate `lr`.
    pub fn rate(&self, lr: f64, step: usize, total: usize) -> f64 {
        match *self {
            LrSchedule::Constant => lr,
            LrSchedule::Cosine { warmup, final_factor } => {
                let t = step as f64 / total.max(1) as f64;
                if t < warmup {
                    lr * (t / warmup).max(1e-3)
                } else {
                    let u = ((t - warmup) / (1.0 - warmup).max(1e-9)).min(1.0);
                    lr * (final_factor + (1.0 - final_factor) * 0.5 * (1.0 + (std::f64::consts::PI * u).cos()))
                }
            }
        }
    }
}

/// Training hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Epochs to train (in total, counting epochs already done when resuming).
    pub epochs: usize,
    /// Peak learning rate: the rate throughout with [`LrSchedule::Constant`],
    /// the top of the warm-up with [`LrSchedule::Cosine`].
    pub lr: f64,
    /// Training patches per optimiser step (0 counts as 1; an epoch's last
    /// batch may be smaller).
    pub batch: usize,
    /// Seed of the initial weights and of the shuffling.
    pub seed: u64,
    /// Shuffle the training patches every epoch.
    pub shuffle: bool,
    /// Learning-rate schedule.
    pub schedule: LrSchedule,
    /// Threads of the training engine (the results are the same bit for
    /// bit for any count, see [`super::engine`]).
    pub threads: usize,
}

impl Default for TrainConfig {
    /// The published protocol: Adam, 1e-4, batch 100, 150 epochs, seed 1.
    fn default() -> Self {
        Self { epochs: 150, lr: 1e-4, batch: 100, seed: 1, shuffle: true, schedule: LrSchedule::Constant, threads: 1 }
    }
}

/// Losses and time of one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    /// 1-based epoch number.
    pub epoch: usize,
    /// Mean surface-aware loss over the training batches.
    pub train_loss: f64,
    /// Surface-aware loss on the validation patches.
    pub val_loss: f64,
    /// Learning rate at the end of the epoch.
    pub lr: f64,
    /// Wall-clock seconds of the epoch's optimiser steps.
    pub train_seconds: f64,
    /// Wall-clock seconds of the validation loss after them.
    pub val_seconds: f64,
}

/// Adam (no weight decay) with its moments kept so training can resume
/// exactly; candle's optimiser does not expose its state.
struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: usize,
}

const BETAS: (f64, f64) = (0.9, 0.999);
const EPS: f64 = 1e-8;

impl Adam {
    fn new(varmap: &VarMap) -> Result<Self> {
        let mut vars: Vec<(String, Var)> =
            varmap.data().lock().expect("varmap lock").iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars.iter().map(|(_, v)| v.zeros_like()).collect::<Result<Vec<_>>>()?;
        let v = vars.iter().map(|(_, v)| v.zeros_like()).collect::<Result<Vec<_>>>()?;
        Ok(Self { vars, m, v, step: 0 })
    }

    /// One step with the gradients by variable name (a variable without one
    /// is left as it is).
    fn update(&mut self, grads: &HashMap<String, Tensor>, lr: f64) -> Result<()> {
        self.step += 1;
        let (b1, b2) = BETAS;
        let c1 = 1.0 - b1.powi(self.step as i32);
        let c2 = 1.0 - b2.powi(self.step as i32);
        for (i, (name, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(name) else { continue };
            self.m[i] = ((&self.m[i] * b1)? + (g * (1.0 - b1))?)?;
            self.v[i] = ((&self.v[i] * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let denom = ((&self.v[i] / c2)?.sqrt()? + EPS)?;
            let delta = ((&self.m[i] / c1)? / denom)?;
            var.set(&(var.as_tensor() - (delta * lr)?)?)?;
        }
        Ok(())
    }

    fn state(&self) -> HashMap<String, Tensor> {
        let mut s = HashMap::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            s.insert(format!("m.{name}"), self.m[i].clone());
            s.insert(format!("v.{name}"), self.v[i].clone());
        }
        s
    }

    fn restore(&mut self, state: &HashMap<String, Tensor>, step: usize) -> Result<()> {
        for (i, (name, _)) in self.vars.iter().enumerate() {
            match (state.get(&format!("m.{name}")), state.get(&format!("v.{name}"))) {
                (Some(m), Some(v)) => {
                    self.m[i] = m.clone();
                    self.v[i] = v.clone();
                }
                _ => candle_core::bail!("optimiser state lacks the moments of {name}"),
            }
        }
        self.step = step;
        Ok(())
    }
}

/// The sidecar of a model file: what it is and how it was made.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelCard {
    /// Always "cosma-model".
    pub format: String,
    /// The cosma version that wrote it.
    pub cosma_version: String,
    /// The architecture, enough to build the network the weights belong to.
    pub architecture: ModelConfig,
    /// Number of trainable weights (scalars) of that network.
    pub parameters: usize,
    /// The training hyper-parameters.
    pub training: TrainConfig,
    /// Free-form description of the training data and split.
    pub data: serde_json::Value,
    /// Epochs completed, counting those before a resume (`history`'s length).
    pub epochs_done: usize,
    /// Optimiser steps (batches) completed, counting those before a resume;
    /// a resumed schedule and Adam go on from it.
    pub steps_done: usize,
    /// Per-epoch losses and times.
    pub history: Vec<EpochStats>,
}

/// A network being trained, with its optimiser and history.
pub struct Trainer {
    /// The network being trained; its weights are the variables of
    /// [`Trainer::varmap`].
    pub model: Cosma,
    /// Its forward and backward passes (the candle layers are the reference).
    engine: Engine,
    varmap: VarMap,
    adam: Adam,
    config: TrainConfig,
    history: Vec<EpochStats>,
    device: Device,
}

impl Trainer {
    /// A fresh network for `arch`, initialised from `config.seed`.
    pub fn new(arch: ModelConfig, config: TrainConfig) -> Result<Self> {
        let device = Device::Cpu;
        let varmap = VarMap::new();
        let model = Cosma::new(arch, &mut Params::new(&varmap, config.seed, &device), config.threads)?;
        let adam = Adam::new(&varmap)?;
        let engine = Engine::new(&model, config.threads)?;
        Ok(Self { model, engine, varmap, adam, config, history: Vec::new(), device })
    }

    /// Resumes from a checkpoint written by [`Trainer::save`]; `epochs`
    /// (when given) raises the total to train to.
    pub fn resume(path: &Path, card: &ModelCard, epochs: Option<usize>) -> Result<Self> {
        let mut config = card.training;
        if let Some(e) = epochs {
            config.epochs = e;
        }
        let mut t = Self::new(card.architecture, config)?;
        t.varmap.load(path)?;
        let state = candle_core::safetensors::load(optimiser_path(path), &t.device)?;
        t.adam.restore(&state, card.steps_done)?;
        t.history = card.history.clone();
        Ok(t)
    }

    /// Epochs completed, counting those before a resume.
    pub fn epochs_done(&self) -> usize {
        self.history.len()
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// Per-epoch statistics so far.
    pub fn history(&self) -> &[EpochStats] {
        &self.history
    }

    /// The trainable variables by name, as [`Trainer::save`] writes them.
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// One epoch over `train` then validation on `val`; `progress` is told
    /// `(batch, batches, loss)` after every batch.
    pub fn epoch(
        &mut self,
        train: &PatchData,
        val: &PatchData,
        mut progress: impl FnMut(usize, usize, f64),
    ) -> Result<EpochStats> {
        let epoch = self.history.len() + 1;
        let mut order: Vec<usize> = (0..train.len()).collect();
        if self.config.shuffle {
            // A fresh generator per epoch: resuming reproduces the same order.
            order.shuffle(&mut StdRng::seed_from_u64(
                self.config.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ epoch as u64,
            ));
        }
        let batch = self.config.batch.max(1);
        let batches = order.len().div_ceil(batch);
        let total_steps = batches * self.config.epochs;
        let start = std::time::Instant::now();
        let mut sum = 0.0;
        let mut lr = self.config.lr;
        for (b, idx) in order.chunks(batch).enumerate() {
            let step = self.engine.train_step(&self.model, train, idx)?;
            lr = self.config.schedule.rate(self.config.lr, self.adam.step, total_steps);
            super::profile::timed(super::profile::Kind::Optimiser, || self.adam.update(&step.grads, lr))?;
            sum += step.loss;
            progress(b + 1, batches, step.loss);
        }
        let train_seconds = start.elapsed().as_secs_f64();
        let start = std::time::Instant::now();
        let val_loss = self.evaluate(val)?;
        let stats = EpochStats {
            epoch,
            train_loss: sum / batches.max(1) as f64,
            val_loss,
            lr,
            train_seconds,
            val_seconds: start.elapsed().as_secs_f64(),
        };
        self.history.push(stats);
        Ok(stats)
    }

    /// Surface-aware loss over `data`, averaged per patch.
    pub fn evaluate(&self, data: &PatchData) -> Result<f64> {
        self.engine.loss(&self.model, data)
    }

    /// Starts from the weights of another model of the same architecture
    /// (transfer learning); the optimiser and the history stay fresh.
    pub fn load_weights(&mut self, path: &Path) -> Result<()> {
        self.varmap.load(path)
    }

    /// The sidecar describing the current state.
    pub fn card(&self, data: serde_json::Value) -> ModelCard {
        ModelCard {
            format: "cosma-model".into(),
            cosma_version: env!("CARGO_PKG_VERSION").into(),
            architecture: *self.model.config(),
            parameters: self.model.num_parameters(),
            training: self.config,
            data,
            epochs_done: self.history.len(),
            steps_done: self.adam.step,
            history: self.history.clone(),
        }
    }

    /// Writes `path` (weights, safetensors), its sidecar `path` with `.json`
    /// and the optimiser state beside it (`.optim.safetensors`) for resuming.
    pub fn save(&self, path: &Path, data: serde_json::Value) -> std::io::Result<()> {
        let io = |e: candle_core::Error| std::io::Error::other(e.to_string());
        self.varmap.save(path).map_err(io)?;
        candle_core::safetensors::save(&self.adam.state(), optimiser_path(path)).map_err(io)?;
        let card = serde_json::to_string_pretty(&self.card(data)).map_err(std::io::Error::other)?;
        std::fs::write(path.with_extension("json"), card)
    }
}

/// Surface-aware loss of `model` over `data`, averaged per patch (NaN for
/// no patches), by forward passes of the engine on the model's threads
/// (it goes by its own blocks of [`super::engine::BLOCK`] patches).
pub fn loss(model: &Cosma, data: &PatchData) -> Result<f64> {
    Engine::new(model, model.threads)?.loss(model, data)
}

/// The models shipped with cosma, built into the binary: the path under
/// which each is asked for (the default `--model` of the commands and
/// `model.path` of the daemon's default configuration), its weights and
/// its sidecar.
pub const BUILTIN_MODELS: [(&str, &[u8], &str); 2] = [
    (
        "models/gallop-r4.safetensors",
        include_bytes!("../../models/gallop-r4.safetensors"),
        include_str!("../../models/gallop-r4.json"),
    ),
    (
        "models/crash-r4.safetensors",
        include_bytes!("../../models/crash-r4.safetensors"),
        include_str!("../../models/crash-r4.json"),
    ),
];

/// Where a model comes from: a file (with its `.json` sidecar beside it)
/// or one of the [`BUILTIN_MODELS`], by the path it is asked for under.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelSource {
    /// A model file and its sidecar.
    File(std::path::PathBuf),
    /// A built-in model, by its default path (`models/gallop-r4.safetensors`).
    Builtin(&'static str),
}

impl ModelSource {
    /// What `path` means: a file where one exists (relative paths against
    /// the current directory, so a retrained `models/…` in the checkout
    /// wins); else, for a shipped model's default path
    /// (`models/gallop-r4.safetensors`, `models/crash-r4.safetensors`, also
    /// as `./models/…`), the model built into the binary; else the file
    /// (whose loading then says it does not exist).
    pub fn of(path: &Path) -> Self {
        if !path.exists() {
            let normal: std::path::PathBuf = path.components().filter(|c| *c != std::path::Component::CurDir).collect();
            if let Some((name, _, _)) = BUILTIN_MODELS.iter().find(|(name, _, _)| normal == Path::new(name)) {
                return Self::Builtin(name);
            }
        }
        Self::File(path.to_path_buf())
    }
}

impl std::fmt::Display for ModelSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::File(p) => write!(f, "{}", p.display()),
            Self::Builtin(name) => write!(f, "{name} (built in)"),
        }
    }
}

/// Loads a model file written by [`Trainer::save`] and its sidecar; a
/// shipped model's default path with no such file gives the built-in model
/// (see [`ModelSource::of`]).
pub fn load_model(path: &Path, threads: usize) -> std::result::Result<(Cosma, VarMap, ModelCard), LoadError> {
    load_model_from(&ModelSource::of(path), threads)
}

/// Loads a model from where [`ModelSource`] says.
pub fn load_model_from(
    source: &ModelSource,
    threads: usize,
) -> std::result::Result<(Cosma, VarMap, ModelCard), LoadError> {
    match source {
        ModelSource::File(path) => {
            if !path.exists() {
                return Err(LoadError::Missing { path: path.clone() });
            }
            let sidecar = path.with_extension("json");
            let text = std::fs::read_to_string(&sidecar)
                .map_err(|source| LoadError::Sidecar { path: sidecar.clone(), source })?;
            let card = parse_card(&sidecar, &text)?;
            let (model, mut varmap) = build(path, &card, threads)?;
            varmap.load(path).map_err(|source| LoadError::Weights { path: path.clone(), source })?;
            Ok((model, varmap, card))
        }
        ModelSource::Builtin(name) => {
            let (_, weights, card_text) = BUILTIN_MODELS
                .iter()
                .find(|(n, _, _)| n == name)
                .ok_or_else(|| LoadError::Missing { path: name.into() })?;
            let path = Path::new(name);
            let card = parse_card(&path.with_extension("json"), card_text)?;
            let (model, varmap) = build(path, &card, threads)?;
            let weights_err = |source| LoadError::Weights { path: path.to_path_buf(), source };
            let tensors = candle_core::safetensors::load_buffer(weights, &Device::Cpu).map_err(weights_err)?;
            for (key, var) in varmap.data().lock().unwrap_or_else(|e| e.into_inner()).iter() {
                let t = tensors.get(key).ok_or_else(|| {
                    weights_err(candle_core::Error::Msg(format!("no tensor {key} in the built-in model")))
                })?;
                var.set(t).map_err(weights_err)?;
            }
            Ok((model, varmap, card))
        }
    }
}

fn parse_card(sidecar: &Path, text: &str) -> std::result::Result<ModelCard, LoadError> {
    let card: ModelCard =
        serde_json::from_str(text).map_err(|source| LoadError::Card { path: sidecar.to_path_buf(), source })?;
    if card.format != "cosma-model" {
        return Err(LoadError::Format { path: sidecar.to_path_buf(), format: card.format });
    }
    Ok(card)
}

fn build(path: &Path, card: &ModelCard, threads: usize) -> std::result::Result<(Cosma, VarMap), LoadError> {
    let varmap = VarMap::new();
    let model = Cosma::new(card.architecture, &mut Params::new(&varmap, 0, &Device::Cpu), threads)
        .map_err(|source| LoadError::Weights { path: path.to_path_buf(), source })?;
    Ok((model, varmap))
}

/// Why a model file cannot be loaded.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // variant fields are named in the messages
pub enum LoadError {
    /// The model file does not exist.
    #[error(
        "model file {path} does not exist (give one with --model FILE, or model.path in a daemon configuration; \
         the built-in models are models/gallop-r4.safetensors and models/crash-r4.safetensors)"
    )]
    Missing { path: std::path::PathBuf },
    /// The sidecar cannot be read.
    #[error("{path}: {source} (the model's sidecar, written beside the model file by training)")]
    Sidecar { path: std::path::PathBuf, source: std::io::Error },
    /// The sidecar is not a model card.
    #[error("{path}: not a cosma model card: {source}")]
    Card { path: std::path::PathBuf, source: serde_json::Error },
    /// The sidecar names another format.
    #[error("{path}: format is {format:?}, expected \"cosma-model\"")]
    Format { path: std::path::PathBuf, format: String },
    /// The weights are missing or do not fit the architecture.
    #[error("{path}: {source}")]
    Weights { path: std::path::PathBuf, source: candle_core::Error },
}

/// Where the optimiser state of model file `path` lives.
pub fn optimiser_path(path: &Path) -> std::path::PathBuf {
    path.with_extension("optim.safetensors")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::shapes::icosahedron;
    use crate::semireg::{subdivide, PatchSet, Rotation};

    fn tiny_data() -> (PatchData, ModelConfig) {
        let (sr, mesh) = subdivide(&icosahedron(), 2).unwrap();
        let arch = ModelConfig { level: 2, k: 3, channels: [4, 8], latent: 4, in_channels: 3 };
        let nodes = crate::semireg::PaddedLayout::new(2).network_map().len();
        let mut data = PatchData::new(nodes);
        let mut scratch = Vec::new();
        for s in 0..3 {
            let scale = 1.0 + 0.1 * s as f32;
            let pos: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32 * scale)).collect();
            for r in Rotation::ALL {
                data.push_timestep(&PatchSet::new(&sr, r), &pos, &mut scratch).unwrap();
            }
        }
        (data, arch)
    }

    #[test]
    fn builtin_models_load_like_their_files() {
        for (name, _, _) in BUILTIN_MODELS {
            let file = Path::new(env!("CARGO_MANIFEST_DIR")).join(name);
            let (_, from_file, card_file) = load_model_from(&ModelSource::File(file), 1).unwrap();
            let (_, built_in, card_built_in) = load_model_from(&ModelSource::Builtin(name), 1).unwrap();
            assert_eq!(card_file.parameters, card_built_in.parameters);
            let (a, b) = (from_file.data().lock().unwrap(), built_in.data().lock().unwrap());
            assert_eq!(a.len(), b.len());
            for (key, v) in a.iter() {
                let (x, y) = (v.flatten_all().unwrap(), b[key].flatten_all().unwrap());
                assert_eq!(x.to_vec1::<f32>().unwrap(), y.to_vec1::<f32>().unwrap(), "{name}: {key}");
            }
        }
        // A shipped model's default path means the built-in one only where no such file is.
        assert_eq!(ModelSource::of(Path::new("no/such.safetensors")), ModelSource::File("no/such.safetensors".into()));
    }

    #[test]
    fn patch_data_is_centred_and_weighted() {
        let (data, _) = tiny_data();
        assert_eq!(data.len(), 3 * 3 * 20);
        // Level 2 network triangle: 4 + 7 = 11 rows, 66 nodes.
        assert_eq!(data.nodes(), 66);
        let (_, w) = data.batch(&[0, 1], &Device::Cpu).unwrap();
        // 15 grid nodes per patch with weights 1/|P|: corners 1/5, edges 1/2, inside 1.
        let w = w.to_vec2::<f32>().unwrap();
        let total: f32 = w[0].iter().sum();
        let want = 3.0 / 5.0 + 9.0 / 2.0 + 3.0;
        assert!((total - want).abs() < 1e-5, "{total} vs {want}");
    }

    #[test]
    fn a_few_steps_lower_the_loss_and_resume_is_exact() {
        let (data, arch) = tiny_data();
        let cfg = TrainConfig { epochs: 12, lr: 1e-2, batch: 20, seed: 3, ..TrainConfig::default() };
        let mut t = Trainer::new(arch, cfg).unwrap();
        let before = t.evaluate(&data).unwrap();
        for _ in 0..8 {
            t.epoch(&data, &data, |_, _, _| {}).unwrap();
        }
        let after = t.evaluate(&data).unwrap();
        assert!(after < 0.75 * before, "loss {before} -> {after}");
        // Save, train on; resume from the save and train the same: identical.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.safetensors");
        t.save(&path, serde_json::json!({"test": true})).unwrap();
        t.epoch(&data, &data, |_, _, _| {}).unwrap();
        let card: ModelCard =
            serde_json::from_str(&std::fs::read_to_string(path.with_extension("json")).unwrap()).unwrap();
        assert_eq!(card.epochs_done, 8);
        let mut r = Trainer::resume(&path, &card, None).unwrap();
        r.epoch(&data, &data, |_, _, _| {}).unwrap();
        assert_eq!(r.history().last().unwrap().train_loss, t.history().last().unwrap().train_loss);
    }

    #[test]
    fn one_and_two_threads_train_the_same() {
        // The engine sums its blocks in a fixed order, so the thread count
        // changes nothing, not even rounding.
        let (data, arch) = tiny_data();
        let run = |threads| {
            let cfg = TrainConfig { epochs: 3, lr: 1e-2, batch: 50, seed: 4, threads, ..TrainConfig::default() };
            let mut t = Trainer::new(arch, cfg).unwrap();
            (0..3)
                .map(|_| t.epoch(&data, &data, |_, _, _| {}).unwrap())
                .map(|s| (s.train_loss, s.val_loss))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(2));
    }

    #[test]
    fn cosine_schedule_warms_up_and_decays() {
        let s = LrSchedule::Cosine { warmup: 0.1, final_factor: 0.01 };
        assert!((s.rate(1.0, 50, 1000) - 0.5).abs() < 1e-9);
        assert!((s.rate(1.0, 100, 1000) - 1.0).abs() < 1e-9);
        assert!((s.rate(1.0, 1000, 1000) - 0.01).abs() < 1e-9);
        assert_eq!(LrSchedule::Constant.rate(0.3, 7, 10), 0.3);
    }
}
