//! The transport of cosma past one machine: ingest workers and the analyst
//! on NATS JetStream (issue 23): the transport and the ingest worker role
//! ([`Worker`]); neither is wired into `cosma serve` yet.
//!
//! # Design
//!
//! Watchers publish one [`StateMessage`] per complete component state to the
//! stream `<prefix>-states` (subject `<prefix>.states`), a work queue with
//! file storage: a message stays until a worker acknowledges it. Its
//! `Nats-Msg-Id` is a digest of its fields ([`StateMessage::message_id`]), so
//! a watcher restarted mid-scan publishes nothing twice within the stream's
//! duplicate window. Workers share one durable pull consumer,
//! `<prefix>-workers`, with explicit acks: a state not acked within
//! `ack_wait` (its worker died or hangs) goes to another worker, up to
//! `max_deliver` times; a message that is no state message is terminated and
//! reported by its stream sequence. Three key-value buckets hold the shared
//! state: `<prefix>-templates` (a component's template, claimed with
//! create-if-absent by the first worker to need it, the others waiting for
//! the value), `<prefix>-latents` (latents under `component/run/step`,
//! written with create-if-absent, so the second write after a redelivery is
//! detected and harmless) and `<prefix>-lease` (one key per lease, holding
//! its holder; the bucket's `max_age` is the lease's lifetime, renewals are
//! updates at the last revision).
//!
//! Why JetStream and not a protocol of our own: the guarantees the roles
//! need (durable replicated storage, redelivery on a dead worker, message
//! de-duplication, compare-and-set on keys) are exactly what it offers, in
//! one small server, with clustering and a maintained Rust client; writing
//! them anew would be the larger and riskier part of the work.
//!
//! Servers: nats-server 2.10 or later, with JetStream enabled (`-js`).
//! Checked with 2.15.1 (`deploy/nats/install.sh`); 2.9 (Debian's) serves
//! the work queue but async-nats 0.53 cannot create its buckets.
//!
//! # Layout
//!
//! - `names.rs`: stream, consumer and bucket names; reversible KV keys.
//! - `state.rs`: the state message, its id and its bounded decode.
//! - `lease.rs`: the lease's decisions (acquire, renew, lapse), pure.
//! - `template.rs`: a template key's value, claimed or ready.
//! - `bus.rs`: [`Bus`], the connection: publish, [`WorkQueue`], buckets.
//! - `error.rs`: [`BusError`].
//! - `worker.rs`: [`Worker`], the ingest worker role: states in, latents
//!   out, templates claimed or waited for.
//!
//! Settings come from the `[cluster]` section ([`crate::config::Cluster`]).

mod bus;
mod error;
pub mod lease;
pub mod names;
pub mod state;
pub mod template;
pub mod worker;

pub use bus::{Acquired, Bus, Claim, Delivery, Lease, Published, Renewal, Stored, WorkQueue};
pub use error::BusError;
pub use state::{DecodeError, InvalidState, Location, StateMessage};
pub use worker::{Outcome, Worker, WorkerError, WorkerOptions};
