//! Why a cluster operation failed, naming what it was about: the server,
//! stream, consumer, bucket and key, or the message's stream sequence.

use super::names::KeyError;
use super::state::{DecodeError, InvalidState};
use std::time::Duration;

/// Why a [`super::Bus`] operation failed.
// `cause`, not `source`: the message already includes it, and a source
// would be printed a second time by error chains (`{:#}`).
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// No server of the list could be reached, or one refused the
    /// connection.
    #[error("cannot connect to {servers}: {cause}")]
    Connect {
        /// The configured servers, comma-separated.
        servers: String,
        /// What the client said.
        cause: String,
    },
    /// A server URL of the configuration cannot be parsed.
    #[error("server address {url:?}: {cause}")]
    Address {
        /// The URL as configured.
        url: String,
        /// What the client said.
        cause: String,
    },
    /// JetStream is not enabled on the server, or the stream cannot be
    /// created or bound.
    #[error("stream {stream}: {cause}")]
    Stream {
        /// The stream's name.
        stream: String,
        /// What the server said.
        cause: String,
    },
    /// The stream exists with settings a work queue cannot run on.
    #[error("stream {stream} exists but {why}; delete it or use another cluster.prefix")]
    WrongStream {
        /// The stream's name.
        stream: String,
        /// What is wrong with it.
        why: String,
    },
    /// The work-queue consumer cannot be created or bound.
    #[error("consumer {consumer} on stream {stream}: {cause}")]
    Consumer {
        /// The stream's name.
        stream: String,
        /// The consumer's name.
        consumer: String,
        /// What the server said.
        cause: String,
    },
    /// A key-value bucket cannot be created or bound.
    #[error("bucket {bucket}: {cause}")]
    Bucket {
        /// The bucket's name.
        bucket: String,
        /// What the server said.
        cause: String,
    },
    /// A state cannot be published, or its publication was not
    /// acknowledged.
    #[error("publishing state {id} on {subject}: {cause}")]
    Publish {
        /// The subject.
        subject: String,
        /// The state's message id.
        id: String,
        /// What the client or server said.
        cause: String,
    },
    /// Taking the next state from the work queue failed.
    #[error("taking a state from consumer {consumer} of stream {stream}: {cause}")]
    Take {
        /// The stream's name.
        stream: String,
        /// The consumer's name.
        consumer: String,
        /// What the client or server said.
        cause: String,
    },
    /// An acknowledgement (ack, nak or term) was not confirmed.
    #[error("{what} of the message at stream sequence {sequence} of {stream}: {cause}")]
    Ack {
        /// `ack`, `nak`, `term` or `progress`.
        what: &'static str,
        /// The stream's name.
        stream: String,
        /// The message's stream sequence.
        sequence: u64,
        /// What the client or server said.
        cause: String,
    },
    /// A message of the work queue is no state message: it was terminated
    /// (it is not delivered again) and the worker goes on with the next.
    #[error("stream {stream}: {error}; terminated")]
    Terminated {
        /// The stream's name.
        stream: String,
        /// What is wrong with it, naming its sequence.
        error: DecodeError,
    },
    /// A bucket read or write failed.
    #[error("{op} of key {key} in bucket {bucket}: {cause}")]
    Kv {
        /// `get`, `create`, `update`, `delete`.
        op: &'static str,
        /// The bucket's name.
        bucket: String,
        /// The key.
        key: String,
        /// What the client or server said.
        cause: String,
    },
    /// A key's value is not what cosma writes there.
    #[error("key {key} in bucket {bucket} does not hold {what}")]
    Value {
        /// The bucket's name.
        bucket: String,
        /// The key.
        key: String,
        /// What was expected.
        what: &'static str,
    },
    /// The latents of a state are stored already, with other bytes (the
    /// encoder is deterministic: another model, or a bug).
    #[error("key {key} in bucket {bucket} holds other latents than the ones written again")]
    LatentsDiffer {
        /// The bucket's name.
        bucket: String,
        /// The key.
        key: String,
    },
    /// The claim of a template was taken over while its template was built.
    #[error("key {key} in bucket {bucket}: the claim was lost (another revision is there)")]
    ClaimLost {
        /// The bucket's name.
        bucket: String,
        /// The key.
        key: String,
    },
    /// A template claimed by another worker did not appear in time.
    #[error("key {key} in bucket {bucket}: no template after {after:?} (claimed by {claimed_by})")]
    TemplateWait {
        /// The bucket's name.
        bucket: String,
        /// The key.
        key: String,
        /// How long was waited.
        after: Duration,
        /// The claimant's id, or `nobody` when the claim vanished.
        claimed_by: String,
        /// The claim's revision (for [`super::Bus::take_over_template`]),
        /// `None` when it vanished.
        revision: Option<u64>,
    },
    /// An operation did not finish within its timeout.
    #[error("{what}: no answer from the server within {after:?}")]
    TimedOut {
        /// The operation, naming its subject, stream or key.
        what: String,
        /// The timeout.
        after: Duration,
    },
    /// A name cannot become a key.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// A state to publish has impossible fields.
    #[error("state not published: {0}")]
    State(#[from] InvalidState),
    /// A holder id cannot be used.
    #[error(transparent)]
    Holder(#[from] super::lease::HolderError),
}

impl BusError {
    /// Whether the error is about one message (terminated, the worker goes
    /// on) rather than the connection or the server.
    pub fn is_message_fault(&self) -> bool {
        matches!(self, BusError::Terminated { .. })
    }
}

/// An error and its sources in one line (`a: b: c`), as the client's errors
/// keep the server's words in their sources.
pub(super) fn chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut next = e.source();
    while let Some(cause) = next {
        let c = cause.to_string();
        if !s.contains(&c) {
            s.push_str(": ");
            s.push_str(&c);
        }
        next = cause.source();
    }
    s
}
