//! The connection to the JetStream servers: the states work queue (publish,
//! take, ack/nak/term) and the three buckets (template claims, idempotent
//! latents, the lease). Every request is bounded by
//! `cluster.request_timeout_ms` here, on top of the client's own timeouts,
//! so no call waits on a silent server for ever.

use super::error::{chain, BusError};
use super::lease::{acquire_action, check, check_holder, decode_holder, AcquireAction, LeaseCheck, MAX_HOLDER_BYTES};
use super::names::{latents_key, lease_key, template_key, Names};
use super::state::{StateMessage, MAX_STATE_BYTES};
use super::template::{chunk_key, decode_slot, encode_claim, encode_template, Manifest, Slot, CHUNK_BYTES};
use crate::config::Cluster;
use async_nats::jetstream::{self, consumer::pull, kv, stream, AckKind};
use bytes::Bytes;
use futures_util::StreamExt;
use std::future::{Future, IntoFuture};
use std::time::{Duration, Instant};

/// Room for the headers (`Nats-Msg-Id`, `Nats-Expected-Stream`) beside a
/// state message's payload in the stream's message-size limit.
const HEADER_ROOM: usize = 1024;

/// How often a worker waiting for another's template looks again, at
/// most.
const TEMPLATE_POLL: Duration = Duration::from_millis(250);

/// What a holder id that cosma did not write is reported as.
const UNREADABLE_HOLDER: &str = "<not a cosma holder id>";

/// A connection to the cluster's servers, with its stream and buckets
/// created or bound.
pub struct Bus {
    client: async_nats::Client,
    js: jetstream::Context,
    names: Names,
    settings: Cluster,
    templates: kv::Store,
    latents: kv::Store,
    leases: kv::Store,
    lease_ttl: Duration,
}

/// A state's publication, as the stream acknowledged it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Published {
    /// The stream sequence of the message (of the first publication, for a
    /// duplicate).
    pub sequence: u64,
    /// The server had the same message id within its duplicate window and
    /// did not store the message again.
    pub duplicate: bool,
}

/// The outcome of claiming a component's template.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Claim {
    /// This worker claimed it: it builds the template and writes it with
    /// [`Bus::put_template`] at this revision.
    Won {
        /// Revision of the claim.
        revision: u64,
    },
    /// Another worker claimed it (or wrote it): wait for it with
    /// [`Bus::wait_template`].
    Taken,
}

/// The outcome of writing a state's latents.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stored {
    /// Written now.
    New {
        /// The key's revision.
        revision: u64,
    },
    /// The same bytes were there already (a redelivered state, encoded a
    /// second time); nothing was written.
    AlreadyThere {
        /// The existing key's revision.
        revision: u64,
    },
}

/// A lease this node holds. It stays valid only while [`Bus::renew_lease`]
/// is called before [`Lease::check`] says [`LeaseCheck::Lapsed`].
#[derive(Debug, Clone)]
pub struct Lease {
    key: String,
    holder: String,
    revision: u64,
    written: Instant,
    ttl: Duration,
}

impl Lease {
    /// The holder id (this node's).
    pub fn holder(&self) -> &str {
        &self.holder
    }

    /// The key's revision of the last successful write.
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// Where the lease stands at `now` on this node's clock.
    pub fn check(&self, now: Instant) -> LeaseCheck {
        check(self.written, now, self.ttl)
    }
}

/// The outcome of asking for a lease.
#[derive(Debug, Clone)]
pub enum Acquired {
    /// This node holds it now.
    Held(Lease),
    /// Another node does.
    HeldBy {
        /// Its holder id.
        holder: String,
    },
}

/// The outcome of renewing a lease.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Renewal {
    /// Still held, for another lifetime from now.
    Renewed,
    /// Not asked: too long since the last renewal, the server may have
    /// handed it on. The holder has lost it.
    Lapsed,
    /// The server refused the write: the lease expired or another node
    /// took it. The holder has lost it.
    Refused,
}

/// Awaits `fut` for at most `after`; `what` names the operation in the
/// error.
async fn within<T>(
    after: Duration,
    what: impl FnOnce() -> String,
    fut: impl Future<Output = T>,
) -> Result<T, BusError> {
    tokio::time::timeout(after, fut).await.map_err(|_| BusError::TimedOut { what: what(), after })
}

impl Bus {
    /// Connects to the configured servers and creates, or binds to, the
    /// states stream and the three buckets (with the settings of
    /// `settings`; an existing stream or bucket keeps its own).
    pub async fn connect(settings: &Cluster) -> Result<Self, BusError> {
        let servers = settings.servers.join(", ");
        let mut addrs = Vec::with_capacity(settings.servers.len());
        for url in &settings.servers {
            let addr = url
                .parse::<async_nats::ServerAddr>()
                .map_err(|e| BusError::Address { url: url.clone(), cause: chain(&e) })?;
            addrs.push(addr);
        }
        let options = async_nats::ConnectOptions::new()
            .name("cosma")
            .connection_timeout(settings.connect_timeout)
            .request_timeout(Some(settings.request_timeout));
        // One attempt per server, each bounded by the connection timeout.
        let limit = settings.connect_timeout * (addrs.len() as u32 + 1);
        let client = within(limit, || format!("connecting to {servers}"), options.connect(addrs))
            .await?
            .map_err(|e| BusError::Connect { servers: servers.clone(), cause: chain(&e) })?;
        let js = jetstream::ContextBuilder::new().timeout(settings.request_timeout).build(client.clone());
        let names = Names::new(&settings.prefix);
        let t = settings.request_timeout;
        bind_stream(&js, &names, settings).await?;
        let templates = bucket(&js, t, &names.templates, Duration::ZERO, -1, settings.replicas).await?;
        let latents = bucket(&js, t, &names.latents, Duration::ZERO, -1, settings.replicas).await?;
        // A lease value is a holder id: the server refuses anything longer.
        let holder_max = MAX_HOLDER_BYTES as i32;
        let leases = bucket(&js, t, &names.lease, settings.lease_ttl, holder_max, settings.replicas).await?;
        // The server expires lease keys by the bucket's age limit, whoever
        // created it: that is the lifetime holders must reckon with.
        let lease_ttl = match leases.status().await {
            Ok(s) if !s.info.config.max_age.is_zero() => s.info.config.max_age,
            _ => settings.lease_ttl,
        };
        if lease_ttl != settings.lease_ttl {
            tracing::warn!(
                bucket = %names.lease,
                configured = ?settings.lease_ttl,
                bucket_max_age = ?lease_ttl,
                "the lease bucket exists with another lifetime than cluster.lease_ttl_ms; using the bucket's"
            );
        }
        Ok(Bus { client, js, names, settings: settings.clone(), templates, latents, leases, lease_ttl })
    }

    /// The stream, consumer and bucket names in use.
    pub fn names(&self) -> &Names {
        &self.names
    }

    /// The lease lifetime the lease bucket enforces.
    pub fn lease_ttl(&self) -> Duration {
        self.lease_ttl
    }

    /// Whether the client is connected now (it reconnects by itself after a
    /// server restart).
    pub fn is_connected(&self) -> bool {
        self.client.connection_state() == async_nats::connection::State::Connected
    }

    fn timeout(&self) -> Duration {
        self.settings.request_timeout
    }

    /// Publishes `state` to the work queue with its message id, and waits
    /// for the stream's acknowledgement. Publishing the same state again
    /// within the duplicate window stores nothing (`duplicate`).
    pub async fn publish_state(&self, state: &StateMessage) -> Result<Published, BusError> {
        let payload = state.encode()?;
        let id = state.message_id();
        let subject = &self.names.subject;
        let failed = |cause: String| BusError::Publish { subject: subject.clone(), id: id.clone(), cause };
        let what = || format!("publishing state {id} on {subject}");
        let message = jetstream::message::PublishMessage::build()
            .payload(Bytes::from(payload))
            .message_id(&id)
            .expected_stream(&self.names.stream);
        let pending = within(self.timeout(), what, self.js.send_publish(subject.clone(), message))
            .await?
            .map_err(|e| failed(chain(&e)))?;
        let ack = within(self.timeout(), what, pending.into_future()).await?.map_err(|e| failed(chain(&e)))?;
        Ok(Published { sequence: ack.sequence, duplicate: ack.duplicate })
    }

    /// Binds this node to the work queue's durable consumer (created if
    /// absent, with explicit acks, `cluster.ack_wait_ms` and
    /// `cluster.max_deliver`; an existing one keeps its settings). Every
    /// worker shares it: each state goes to one of them.
    pub async fn work_queue(&self) -> Result<WorkQueue, BusError> {
        let (stream_name, consumer_name) = (&self.names.stream, &self.names.consumer);
        let failed =
            |cause: String| BusError::Consumer { stream: stream_name.clone(), consumer: consumer_name.clone(), cause };
        let what = || format!("binding consumer {consumer_name} of stream {stream_name}");
        let stream =
            within(self.timeout(), what, self.js.get_stream(stream_name)).await?.map_err(|e| failed(chain(&e)))?;
        let config = pull::Config {
            durable_name: Some(consumer_name.clone()),
            ack_policy: jetstream::consumer::AckPolicy::Explicit,
            ack_wait: self.settings.ack_wait,
            max_deliver: i64::from(self.settings.max_deliver),
            filter_subject: self.names.subject.clone(),
            ..Default::default()
        };
        let consumer = within(self.timeout(), what, stream.get_or_create_consumer(consumer_name, config))
            .await?
            .map_err(|e| failed(chain(&e)))?;
        let max_deliver = u64::try_from(consumer.cached_info().config.max_deliver).unwrap_or(0);
        Ok(WorkQueue {
            consumer,
            stream: stream_name.clone(),
            name: consumer_name.clone(),
            timeout: self.timeout(),
            max_deliver,
        })
    }

    /// Claims the template of `component` for `holder` (create-if-absent):
    /// the first worker to need it wins and builds it, every later one is
    /// told it is taken.
    pub async fn claim_template(&self, component: &str, holder: &str) -> Result<Claim, BusError> {
        let key = template_key(component)?;
        let value = encode_claim(holder)?;
        let bucket = &self.names.templates;
        let what = || format!("claiming key {key} in bucket {bucket}");
        match within(self.timeout(), what, self.templates.create(&key, value.into())).await? {
            Ok(revision) => Ok(Claim::Won { revision }),
            Err(e) if e.kind() == kv::CreateErrorKind::AlreadyExists => Ok(Claim::Taken),
            Err(e) => Err(kv_error("create", bucket, &key, &e)),
        }
    }

    /// Writes the template of `component` over this worker's claim (at the
    /// claim's `revision`); refused with [`BusError::ClaimLost`] when the
    /// key changed since. A template over [`CHUNK_BYTES`] goes in chunks
    /// first, the key taking their manifest (see [`super::template`]).
    pub async fn put_template(&self, component: &str, revision: u64, template: &[u8]) -> Result<u64, BusError> {
        let key = template_key(component)?;
        let bucket = &self.names.templates;
        let what = || format!("writing key {key} in bucket {bucket}");
        let value = if template.len() <= CHUNK_BYTES {
            encode_template(template)
        } else {
            for (i, chunk) in template.chunks(CHUNK_BYTES).enumerate() {
                let chunk_key = chunk_key(&key, revision, i as u32);
                let what = || format!("writing key {chunk_key} in bucket {bucket}");
                let value = Bytes::copy_from_slice(chunk);
                within(self.timeout(), what, self.templates.put(&chunk_key, value))
                    .await?
                    .map_err(|e| kv_error("put", bucket, &chunk_key, &e))?;
            }
            Manifest::of(template, revision).encode()
        };
        match within(self.timeout(), what, self.templates.update(&key, value.into(), revision)).await? {
            Ok(revision) => Ok(revision),
            Err(e) if e.kind() == kv::UpdateErrorKind::WrongLastRevision => {
                Err(BusError::ClaimLost { bucket: bucket.clone(), key })
            }
            Err(e) => Err(kv_error("update", bucket, &key, &e)),
        }
    }

    /// The template of `component` once written (`None` while absent or
    /// only claimed).
    pub async fn template(&self, component: &str) -> Result<Option<Bytes>, BusError> {
        Ok(match self.template_slot(component).await? {
            Some(TemplateState::Ready(t)) => Some(t),
            _ => None,
        })
    }

    async fn template_slot(&self, component: &str) -> Result<Option<TemplateState>, BusError> {
        let key = template_key(component)?;
        let bucket = &self.names.templates;
        let what = || format!("reading key {key} in bucket {bucket}");
        let entry = within(self.timeout(), what, self.templates.entry(&key))
            .await?
            .map_err(|e| kv_error("get", bucket, &key, &e))?;
        let Some(entry) = entry.filter(|e| e.operation == kv::Operation::Put) else {
            return Ok(None);
        };
        let value = entry.value;
        match decode_slot(&value) {
            Some(Slot::Ready(t)) => Ok(Some(TemplateState::Ready(value.slice_ref(t)))),
            Some(Slot::Chunked(m)) => self.gather_template(&key, &m).await.map(|t| Some(TemplateState::Ready(t))),
            Some(Slot::Claimed { by }) => {
                Ok(Some(TemplateState::Claimed { by: by.to_string(), revision: entry.revision }))
            }
            None => Err(BusError::Value { bucket: bucket.clone(), key, what: "a template or a claim" }),
        }
    }

    /// The template the chunks of `m` under `key` hold, checked against
    /// its length and digest.
    async fn gather_template(&self, key: &str, m: &Manifest) -> Result<Bytes, BusError> {
        let bucket = &self.names.templates;
        let mut template = Vec::with_capacity(CHUNK_BYTES);
        for i in 0..m.chunks {
            let chunk_key = chunk_key(key, m.revision, i);
            let chunk = self.get_value(&self.templates, bucket, &chunk_key).await?;
            match chunk {
                Some(c) if c.len() == m.chunk_len(i) => template.extend_from_slice(&c),
                _ => {
                    let what = "a template chunk of the length its manifest says";
                    return Err(BusError::Value { bucket: bucket.clone(), key: chunk_key, what });
                }
            }
        }
        if !m.matches(&template) {
            let what = "a manifest matching its chunks";
            return Err(BusError::Value { bucket: bucket.clone(), key: key.to_string(), what });
        }
        Ok(Bytes::from(template))
    }

    /// Waits up to `limit` for the template of `component` that another
    /// worker claimed, looking again at growing intervals. Past `limit` the
    /// error names the claimant and the claim's revision, with which
    /// [`Bus::take_over_template`] can take a claim over whose holder died.
    pub async fn wait_template(&self, component: &str, limit: Duration) -> Result<Bytes, BusError> {
        let start = Instant::now();
        let mut pause = Duration::from_millis(20);
        loop {
            let (claimed_by, revision) = match self.template_slot(component).await? {
                Some(TemplateState::Ready(t)) => return Ok(t),
                Some(TemplateState::Claimed { by, revision }) => (by, Some(revision)),
                None => ("nobody".to_string(), None),
            };
            let left = limit.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(BusError::TemplateWait {
                    bucket: self.names.templates.clone(),
                    key: template_key(component)?,
                    after: limit,
                    claimed_by,
                    revision,
                });
            }
            tokio::time::sleep(pause.min(left)).await;
            pause = (pause * 2).min(TEMPLATE_POLL);
        }
    }

    /// Takes over the claim of `component` at `revision` for `holder`: for a
    /// claim whose holder is presumed dead (the caller waited long enough
    /// for it with [`Bus::wait_template`]). Of the workers that try, one
    /// wins ([`Claim::Won`]), the others are told [`Claim::Taken`]; the
    /// first claimant's [`Bus::put_template`] is then refused with
    /// [`BusError::ClaimLost`], so no two templates are written.
    pub async fn take_over_template(&self, component: &str, holder: &str, revision: u64) -> Result<Claim, BusError> {
        let key = template_key(component)?;
        let value = encode_claim(holder)?;
        let bucket = &self.names.templates;
        let what = || format!("taking over key {key} in bucket {bucket}");
        match within(self.timeout(), what, self.templates.update(&key, value.into(), revision)).await? {
            Ok(revision) => Ok(Claim::Won { revision }),
            Err(e) if e.kind() == kv::UpdateErrorKind::WrongLastRevision => Ok(Claim::Taken),
            Err(e) => Err(kv_error("update", bucket, &key, &e)),
        }
    }

    /// Writes the latents of one state under `component/run/step`, once:
    /// a second write of the same bytes (after a redelivery) is reported as
    /// [`Stored::AlreadyThere`] and changes nothing; other bytes are
    /// [`BusError::LatentsDiffer`].
    pub async fn put_latents(&self, component: &str, run: &str, step: u32, latents: &[u8]) -> Result<Stored, BusError> {
        let key = latents_key(component, run, step)?;
        let bucket = &self.names.latents;
        let what = || format!("writing key {key} in bucket {bucket}");
        let value = Bytes::copy_from_slice(latents);
        match within(self.timeout(), what, self.latents.create(&key, value)).await? {
            Ok(revision) => return Ok(Stored::New { revision }),
            Err(e) if e.kind() == kv::CreateErrorKind::AlreadyExists => {}
            Err(e) => return Err(kv_error("create", bucket, &key, &e)),
        }
        let what = || format!("reading key {key} in bucket {bucket}");
        let entry = within(self.timeout(), what, self.latents.entry(&key))
            .await?
            .map_err(|e| kv_error("get", bucket, &key, &e))?;
        match entry {
            Some(e) if e.operation == kv::Operation::Put && e.value == latents => {
                Ok(Stored::AlreadyThere { revision: e.revision })
            }
            _ => Err(BusError::LatentsDiffer { bucket: bucket.clone(), key }),
        }
    }

    /// The latents stored for `component/run/step`, if any.
    pub async fn latents(&self, component: &str, run: &str, step: u32) -> Result<Option<Bytes>, BusError> {
        let key = latents_key(component, run, step)?;
        self.get_value(&self.latents, &self.names.latents, &key).await
    }

    /// Asks for the lease `name` for `holder` (create-if-absent; see
    /// [`super::lease`]). A node that is told [`Acquired::HeldBy`] asks
    /// again later: the lease is free once its holder stops renewing for
    /// [`Bus::lease_ttl`].
    pub async fn acquire_lease(&self, name: &str, holder: &str) -> Result<Acquired, BusError> {
        check_holder(holder)?;
        let key = lease_key(name)?;
        let current = self.lease_entry(&key).await?;
        let started = Instant::now();
        let bucket = &self.names.lease;
        let what = || format!("writing key {key} in bucket {bucket}");
        let value = Bytes::copy_from_slice(holder.as_bytes());
        let written = match acquire_action(current.as_ref().map(|(h, r)| (h.as_str(), *r)), holder) {
            AcquireAction::HeldBy { holder } => return Ok(Acquired::HeldBy { holder }),
            AcquireAction::Create => match within(self.timeout(), what, self.leases.create(&key, value)).await? {
                Ok(revision) => Some(revision),
                Err(e) if e.kind() == kv::CreateErrorKind::AlreadyExists => None,
                Err(e) => return Err(kv_error("create", bucket, &key, &e)),
            },
            AcquireAction::Resume { revision } => {
                match within(self.timeout(), what, self.leases.update(&key, value, revision)).await? {
                    Ok(revision) => Some(revision),
                    Err(e) if e.kind() == kv::UpdateErrorKind::WrongLastRevision => None,
                    Err(e) => return Err(kv_error("update", bucket, &key, &e)),
                }
            }
        };
        match written {
            Some(revision) => Ok(Acquired::Held(Lease {
                key,
                holder: holder.to_string(),
                revision,
                written: started,
                ttl: self.lease_ttl,
            })),
            // Another node wrote it between our read and our write.
            None => {
                let holder = self.lease_entry(&key).await?.map_or_else(|| "nobody".to_string(), |(h, _)| h);
                Ok(Acquired::HeldBy { holder })
            }
        }
    }

    /// Renews `lease` (an update at its last revision). A lease that
    /// [`Renewal::Lapsed`] or was [`Renewal::Refused`] is lost: the node
    /// stops acting as holder and may ask again with
    /// [`Bus::acquire_lease`].
    pub async fn renew_lease(&self, lease: &mut Lease) -> Result<Renewal, BusError> {
        if lease.check(Instant::now()) == LeaseCheck::Lapsed {
            return Ok(Renewal::Lapsed);
        }
        let started = Instant::now();
        let (key, bucket) = (&lease.key, &self.names.lease);
        let what = || format!("renewing key {key} in bucket {bucket}");
        let value = Bytes::copy_from_slice(lease.holder.as_bytes());
        match within(self.timeout(), what, self.leases.update(key, value, lease.revision)).await? {
            Ok(revision) => {
                lease.revision = revision;
                lease.written = started;
                Ok(Renewal::Renewed)
            }
            Err(e) if e.kind() == kv::UpdateErrorKind::WrongLastRevision => Ok(Renewal::Refused),
            Err(e) => Err(kv_error("update", bucket, key, &e)),
        }
    }

    /// Gives `lease` up at once (a delete at its revision), so that another
    /// node need not wait for it to lapse. A lease already lost is left
    /// alone.
    pub async fn release_lease(&self, lease: Lease) -> Result<(), BusError> {
        let (key, bucket) = (&lease.key, &self.names.lease);
        let what = || format!("releasing key {key} in bucket {bucket}");
        match within(self.timeout(), what, self.leases.delete_expect_revision(key, Some(lease.revision))).await? {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == kv::DeleteErrorKind::WrongLastRevision => Ok(()),
            Err(e) => Err(kv_error("delete", bucket, key, &e)),
        }
    }

    /// The lease key's holder and revision, `None` when absent or deleted.
    async fn lease_entry(&self, key: &str) -> Result<Option<(String, u64)>, BusError> {
        let bucket = &self.names.lease;
        let what = || format!("reading key {key} in bucket {bucket}");
        let entry = within(self.timeout(), what, self.leases.entry(key))
            .await?
            .map_err(|e| kv_error("get", bucket, key, &e))?;
        Ok(entry
            .filter(|e| e.operation == kv::Operation::Put)
            .map(|e| (decode_holder(&e.value).unwrap_or(UNREADABLE_HOLDER).to_string(), e.revision)))
    }

    async fn get_value(&self, store: &kv::Store, bucket: &str, key: &str) -> Result<Option<Bytes>, BusError> {
        let what = || format!("reading key {key} in bucket {bucket}");
        within(self.timeout(), what, store.get(key)).await?.map_err(|e| kv_error("get", bucket, key, &e))
    }
}

enum TemplateState {
    Ready(Bytes),
    Claimed { by: String, revision: u64 },
}

fn kv_error(op: &'static str, bucket: &str, key: &str, e: &dyn std::error::Error) -> BusError {
    BusError::Kv { op, bucket: bucket.to_string(), key: key.to_string(), cause: chain(e) }
}

/// Creates the states stream, or binds to it and checks that it is a work
/// queue taking our subject.
async fn bind_stream(js: &jetstream::Context, names: &Names, settings: &Cluster) -> Result<(), BusError> {
    let config = stream::Config {
        name: names.stream.clone(),
        subjects: vec![names.subject.clone()],
        retention: stream::RetentionPolicy::WorkQueue,
        storage: stream::StorageType::File,
        duplicate_window: settings.duplicate_window,
        num_replicas: settings.replicas,
        max_message_size: (MAX_STATE_BYTES + HEADER_ROOM) as i32,
        ..Default::default()
    };
    let what = || format!("creating or binding stream {}", names.stream);
    let stream = within(settings.request_timeout, what, js.get_or_create_stream(config))
        .await?
        .map_err(|e| BusError::Stream { stream: names.stream.clone(), cause: chain(&e) })?;
    let found = &stream.cached_info().config;
    let wrong = |why: String| Err(BusError::WrongStream { stream: names.stream.clone(), why });
    if found.retention != stream::RetentionPolicy::WorkQueue {
        return wrong(format!("has {:?} retention, not a work queue", found.retention));
    }
    if !found.subjects.iter().any(|s| s == &names.subject) {
        return wrong(format!("does not take subject {}", names.subject));
    }
    Ok(())
}

/// Binds to the bucket `name`, or creates it (one value per key, file
/// storage, values expiring after `max_age` unless zero, of at most
/// `max_value_size` bytes unless -1, the server's message limit).
async fn bucket(
    js: &jetstream::Context,
    timeout: Duration,
    name: &str,
    max_age: Duration,
    max_value_size: i32,
    replicas: usize,
) -> Result<kv::Store, BusError> {
    let what = || format!("binding bucket {name}");
    if let Ok(store) = within(timeout, what, js.get_key_value(name)).await? {
        return Ok(store);
    }
    let config = kv::Config {
        bucket: name.to_string(),
        history: 1,
        max_age,
        max_value_size,
        storage: stream::StorageType::File,
        num_replicas: replicas,
        ..Default::default()
    };
    let what = || format!("creating bucket {name}");
    match within(timeout, what, js.create_key_value(config)).await? {
        Ok(store) => Ok(store),
        // Another node may have created it meanwhile.
        Err(e) => within(timeout, what, js.get_key_value(name))
            .await?
            .map_err(|_| BusError::Bucket { bucket: name.to_string(), cause: chain(&e) }),
    }
}

/// The work-queue consumer this node takes states from.
pub struct WorkQueue {
    consumer: jetstream::consumer::Consumer<pull::Config>,
    stream: String,
    name: String,
    timeout: Duration,
    max_deliver: u64,
}

impl WorkQueue {
    /// The next state, waiting up to `wait` for one (`None`: none came).
    ///
    /// States are asked for one at a time: a worker holds only the state it
    /// works on, and the `ack_wait` of a state starts when it is handed out,
    /// so a prefetched state would age while its worker is busy with
    /// another.
    ///
    /// A message that is no state message (oversized, malformed, of another
    /// schema) is terminated, so it is not delivered again, and reported as
    /// [`BusError::Terminated`] naming its sequence; the caller logs it and
    /// takes the next.
    pub async fn next(&self, wait: Duration) -> Result<Option<Delivery>, BusError> {
        let failed = |cause: String| BusError::Take { stream: self.stream.clone(), consumer: self.name.clone(), cause };
        let what = || format!("taking a state from consumer {} of stream {}", self.name, self.stream);
        let request = self.consumer.batch().max_messages(1).expires(wait).messages();
        let mut batch = within(self.timeout, what, request).await?.map_err(|e| failed(chain(&e)))?;
        let message = match within(wait + self.timeout, what, batch.next()).await? {
            None => return Ok(None),
            Some(Err(e)) => return Err(failed(chain(&*e))),
            Some(Ok(m)) => m,
        };
        let (sequence, delivered) = match message.info() {
            Ok(info) => (info.stream_sequence, u64::try_from(info.delivered).unwrap_or(0)),
            Err(e) => return Err(failed(format!("message without a JetStream reply subject: {}", chain(&*e)))),
        };
        match StateMessage::decode(&message.payload, sequence) {
            Ok(state) => Ok(Some(Delivery {
                state,
                sequence,
                delivered,
                last: self.max_deliver > 0 && delivered >= self.max_deliver,
                message,
                stream: self.stream.clone(),
                timeout: self.timeout,
            })),
            Err(error) => {
                confirm(&message, &self.stream, sequence, self.timeout, "term", AckKind::Term).await?;
                Err(BusError::Terminated { stream: self.stream.clone(), error })
            }
        }
    }
}

/// A state handed to this worker. Until it is acked, nak'ed or terminated
/// (or `ack_wait` passes) no other worker gets it; dropping it without any
/// of them lets it be delivered again after `ack_wait`.
pub struct Delivery {
    state: StateMessage,
    sequence: u64,
    delivered: u64,
    last: bool,
    message: jetstream::Message,
    stream: String,
    timeout: Duration,
}

impl Delivery {
    /// The state to process.
    pub fn state(&self) -> &StateMessage {
        &self.state
    }

    /// The message's stream sequence.
    pub fn sequence(&self) -> u64 {
        self.sequence
    }

    /// How many times the message was delivered, this time included.
    pub fn delivered(&self) -> u64 {
        self.delivered
    }

    /// Whether this is the last delivery the consumer allows
    /// (`max_deliver`): a nak would leave the state undone for good.
    pub fn is_last_attempt(&self) -> bool {
        self.last
    }

    /// Done: the state is removed from the work queue. Waits for the
    /// server's confirmation.
    pub async fn ack(self) -> Result<(), BusError> {
        self.acknowledge("ack", AckKind::Ack).await
    }

    /// Not done, try again (after `delay`, or at once).
    pub async fn nak(self, delay: Option<Duration>) -> Result<(), BusError> {
        self.acknowledge("nak", AckKind::Nak(delay)).await
    }

    /// Never to be done (the state cannot be processed): not delivered
    /// again.
    pub async fn term(self) -> Result<(), BusError> {
        self.acknowledge("term", AckKind::Term).await
    }

    /// Still working: restarts the `ack_wait` of the state.
    pub async fn progress(&self) -> Result<(), BusError> {
        self.acknowledge("progress", AckKind::Progress).await
    }

    async fn acknowledge(&self, what: &'static str, kind: AckKind) -> Result<(), BusError> {
        confirm(&self.message, &self.stream, self.sequence, self.timeout, what, kind).await
    }
}

/// Sends an acknowledgement of `kind` for `message` and waits for the
/// server's confirmation: a plain ack lost on the way would have the state
/// done twice.
async fn confirm(
    message: &jetstream::Message,
    stream: &str,
    sequence: u64,
    timeout: Duration,
    what: &'static str,
    kind: AckKind,
) -> Result<(), BusError> {
    let op = || format!("{what} of the message at stream sequence {sequence} of {stream}");
    within(timeout, op, message.double_ack_with(kind)).await?.map_err(|e| BusError::Ack {
        what,
        stream: stream.to_string(),
        sequence,
        cause: chain(&*e),
    })
}
