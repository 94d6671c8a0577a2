//! The daemon: watching solver output, the pipeline that remeshes and
//! encodes each timestep, the store, and the HTTP API.
//!
//! - [`watch`]: finds every complete timestep file exactly once.

pub mod watch;
