//! The daemon: watching solver output, the pipeline that remeshes and
//! encodes each timestep, the store, and the HTTP API.
//!
//! - [`watch`]: finds every complete timestep file exactly once.
//! - [`pipeline`]: parse, remesh once, transfer, encode in batches, store.
//! - [`metrics`]: latency histograms and queue depths for `/metrics`.
//! - [`service`]: watcher + pipeline + analysis as runs finish, one shutdown.
//! - [`webhook`]: alerts POSTed to the configured webhooks, never blocking.

pub mod metrics;
pub mod pipeline;
pub mod service;
pub mod watch;
pub mod webhook;
