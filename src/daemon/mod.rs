//! The daemon: watching solver output, the pipeline that remeshes and
//! encodes each timestep into the store, the analysis as runs finish, the
//! webhooks, and the HTTP API it starts ([`crate::api`], a layer below).
//!
//! - [`watch`]: finds every complete timestep file exactly once.
//! - [`pipeline`]: parse, remesh once, transfer, encode in batches, store.
//! - [`service`]: the [`Daemon`] value: watcher + pipeline + analysis as
//!   runs finish + API, started together, one shutdown path.
//! - [`webhook`]: alerts POSTed to the configured webhooks, never blocking.
//! - [`retemplate`]: the operator's new template for a component, keeping
//!   its runs (`cosma retemplate`, `POST /components/{c}/remesh`).
//!
//! What the daemon decides (branches, scores, alerts) is not here but in
//! [`crate::decisions`], pure functions over the store's records.

pub mod pipeline;
pub mod retemplate;
pub mod service;
pub mod watch;
pub mod webhook;

pub use service::{Daemon, ServeError, Summary};
