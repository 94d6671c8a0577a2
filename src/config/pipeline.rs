//! `[pipeline]`: the bounded queues between the daemon's stages (their
//! depth is the backpressure) and the threads that parse timestep files.

use super::check::Check;
use serde::{Deserialize, Serialize};

/// `[pipeline]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineTable {
    /// Capacity of the bounded channels between stages; default 64.
    pub queue_depth: usize,
    /// Threads that parse timestep files; default 2.
    pub workers: usize,
}

impl Default for PipelineTable {
    fn default() -> Self {
        Self { queue_depth: 64, workers: 2 }
    }
}

/// `[pipeline]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pipeline {
    /// Capacity of the bounded channels between stages, at least 1.
    pub queue_depth: usize,
    /// Threads that parse timestep files, 1 to [`super::MAX_THREADS`].
    pub workers: usize,
}

impl PipelineTable {
    pub(super) fn check(&self, c: &mut Check) -> Pipeline {
        c.at_least("pipeline.queue_depth", self.queue_depth as u64, 1);
        c.threads("pipeline.workers", self.workers);
        Pipeline { queue_depth: self.queue_depth, workers: self.workers }
    }
}

impl Pipeline {
    pub(super) fn to_table(&self) -> PipelineTable {
        PipelineTable { queue_depth: self.queue_depth, workers: self.workers }
    }
}
