//! `[model]`: the trained network that encodes every timestep, and how much
//! CPU the encoder may take.

use super::check::Check;
use crate::model::train::ModelSource;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `[model]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelTable {
    /// Model file (safetensors); default `"models/crash-r4.safetensors"`.
    pub path: String,
    /// Encoder threads; default 2.
    pub threads: usize,
    /// Timesteps per encode batch; default 16.
    pub batch: usize,
}

impl Default for ModelTable {
    fn default() -> Self {
        Self { path: "models/crash-r4.safetensors".into(), threads: 2, batch: 16 }
    }
}

/// `[model]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Model {
    /// Model file (relative to the current directory); see [`Model::source`].
    pub path: PathBuf,
    /// Encoder threads, 1 to [`super::MAX_THREADS`].
    pub threads: usize,
    /// Timesteps per encode batch, at least 1.
    pub batch: usize,
}

impl ModelTable {
    /// Checks `[model]`. A model file that does not exist is a warning,
    /// not a problem: the configuration may be checked (or read by `cosma
    /// query`) on another machine than the daemon's; `cosma serve` refuses
    /// to start without it. The default path of a built-in model with no
    /// such file is the built-in model, no warning.
    pub(super) fn check(&self, c: &mut Check) -> Model {
        let path = c.path("model.path", &self.path);
        c.threads("model.threads", self.threads);
        c.at_least("model.batch", self.batch as u64, 1);
        let model = Model { path, threads: self.threads, batch: self.batch };
        if !self.path.trim().is_empty() {
            if let ModelSource::File(p) = model.source() {
                if !p.exists() {
                    c.warn(format!(
                        "model.path: {} does not exist (relative to the current directory); `cosma serve` \
                         refuses to start without it (leave the key out for the model built into cosma)",
                        p.display()
                    ));
                }
            }
        }
        model
    }
}

impl Model {
    /// The model the daemon loads: the file at `path` where there is one
    /// (relative paths against the current directory); else, for the
    /// default path of a shipped model, the copy built into the binary;
    /// else the file that is missing.
    pub fn source(&self) -> ModelSource {
        ModelSource::of(&self.path)
    }

    pub(super) fn to_table(&self) -> ModelTable {
        ModelTable { path: self.path.display().to_string(), threads: self.threads, batch: self.batch }
    }
}

#[cfg(test)]
mod tests {
    use crate::config::testing::parse;

    #[test]
    fn missing_model_file_is_a_warning_that_serve_refuses_it() {
        let c = parse("[model]\npath = \"no/such/model.safetensors\"\n").unwrap();
        assert!(
            c.warnings.iter().any(|w| w.starts_with("model.path: no/such/model.safetensors does not exist")
                && w.contains("`cosma serve` refuses to start without it")),
            "{:?}",
            c.warnings
        );
        let dir = tempfile::tempdir().unwrap();
        let model = dir.path().join("m.safetensors");
        std::fs::write(&model, b"").unwrap();
        let c = parse(&format!("[model]\npath = {:?}\n", model.display().to_string())).unwrap();
        assert!(c.warnings.iter().all(|w| !w.starts_with("model.path")), "{:?}", c.warnings);
    }
}
