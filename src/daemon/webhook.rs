//! Webhooks: every alert is POSTed as JSON to each configured
//! `[[webhooks]]` URL, without ever holding up ingest.
//!
//! The body is `{"event":"alert","alert":{...}}` (the [`Alert`] as the
//! store and `/alerts` have it), `Content-Type: application/json`.
//!
//! Threads, not tasks, like the rest of the service: one delivery thread
//! per hook, each with its own bounded queue, so a hook that hangs or is
//! down delays only its own deliveries. [`Notifier::send`] serialises the
//! alert once and puts it on every queue without blocking; when a queue is
//! full the oldest waiting alert of that hook is dropped (see
//! [`Notifier::send`] for why), logged and counted.
//!
//! Each delivery is tried `1 + retries` times, each attempt limited by the
//! hook's timeout. A 2xx answer is success. Other 4xx answers than 408 and
//! 429 (and 1xx/3xx: redirects are not followed, a webhook URL should be the
//! final one) are permanent: the receiver refused this body, and sending it
//! again will not change its mind. 408, 429, 5xx, timeouts and connection
//! errors are retried after an exponential backoff (0.5 s, 1 s, 2 s, ...,
//! capped at 30 s by default; a `Retry-After` in seconds on 429/503 is
//! honoured up to the cap).
//!
//! [`Notifier::stop`] stops accepting, lets the threads finish what is
//! queued until a deadline and then gives up on the rest, logging how many
//! alerts were abandoned; it returns at the deadline at the latest, even
//! when an attempt is still waiting on a hanging receiver (that thread is
//! left to end on its own within one attempt's timeout). Backoff waits are
//! cut short by the deadline.
//!
//! Counters ([`WebhookStats`]) are summed over all hooks, for `/metrics`.
//! URLs are logged without their path and query: webhook URLs often carry
//! a secret there (Slack, Teams).

pub use crate::api::metrics::WebhookStats;
use crate::config::Webhook;
use crate::store::Alert;
use crossbeam::channel::{bounded, Receiver, RecvTimeoutError, Sender, TryRecvError, TrySendError};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How the notifier queues and retries (the per-hook URL, timeout and
/// retries come from [`Webhook`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotifierOptions {
    /// Alerts waiting per hook before the oldest is dropped, at least 1.
    pub queue: usize,
    /// Wait before the first retry; doubled for each further one.
    pub backoff: Duration,
    /// Longest wait between two attempts (also caps `Retry-After`).
    pub backoff_cap: Duration,
}

impl Default for NotifierOptions {
    /// 256 alerts per hook (alerts come at most once per finished run, so a
    /// full queue means a receiver down for a long time), backoff from
    /// 0.5 s doubling up to 30 s: with the default 5 retries a delivery is
    /// given up about 15.5 s (plus the attempts' own time) after it first
    /// failed, and with more retries attempts go on every 30 s.
    fn default() -> Self {
        Self { queue: 256, backoff: Duration::from_millis(500), backoff_cap: Duration::from_secs(30) }
    }
}

/// Reads a [`Notifier`]'s counters from elsewhere.
#[derive(Debug, Clone)]
pub struct StatsHandle(Arc<Counters>);

impl StatsHandle {
    /// Deliveries and failures so far, for `/metrics`.
    pub fn stats(&self) -> WebhookStats {
        self.0.snapshot()
    }
}

/// The counters behind [`WebhookStats`], shared with the threads.
#[derive(Debug, Default)]
struct Counters {
    delivered: AtomicU64,
    failed: AtomicU64,
    retried: AtomicU64,
    dropped: AtomicU64,
    abandoned: AtomicU64,
    pending: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> WebhookStats {
        let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
        WebhookStats {
            delivered: load(&self.delivered),
            failed: load(&self.failed),
            retried: load(&self.retried),
            dropped: load(&self.dropped),
            abandoned: load(&self.abandoned),
            pending: load(&self.pending),
        }
    }

    /// One queued or in-flight delivery is settled (delivered, failed,
    /// dropped).
    fn settle(&self) {
        self.pending.fetch_sub(1, Ordering::Relaxed);
    }
}

/// One alert for one hook: its id (for the logs) and the shared body.
#[derive(Debug, Clone)]
struct Job {
    id: u64,
    body: Arc<[u8]>,
}

/// The sending side of one hook's queue. The receiver clone is there to
/// drop the oldest job when the queue is full.
struct Queue {
    url: String,
    tx: Sender<Job>,
    rx: Receiver<Job>,
}

/// Posts alerts to the configured webhooks from threads of its own.
pub struct Notifier {
    queues: Vec<Queue>,
    counters: Arc<Counters>,
    threads: Vec<JoinHandle<()>>,
    /// Never sent on: dropped at the deadline, which every thread sees at
    /// once (a disconnected channel is ready for every receiver).
    abort: Sender<()>,
    /// Never sent on either: every thread holds a sender and drops it when
    /// it ends, so `recv` returns once all of them have ended.
    done: Receiver<()>,
}

impl Notifier {
    /// Starts one delivery thread per hook, with the default options. No
    /// hooks: no threads, and [`Notifier::send`] does nothing.
    pub fn start(hooks: Vec<Webhook>) -> Notifier {
        Self::start_with(hooks, NotifierOptions::default())
    }

    /// [`Notifier::start`] with other queue and backoff settings (tests use
    /// short backoffs).
    pub fn start_with(hooks: Vec<Webhook>, options: NotifierOptions) -> Notifier {
        let counters = Arc::new(Counters::default());
        let (abort, abort_rx) = bounded::<()>(0);
        let (done_tx, done) = bounded::<()>(0);
        let mut queues = Vec::with_capacity(hooks.len());
        let mut threads = Vec::with_capacity(hooks.len());
        for (i, hook) in hooks.into_iter().enumerate() {
            let (tx, rx) = bounded::<Job>(options.queue.max(1));
            let url = redact(&hook.url);
            let worker = Worker {
                agent: agent(&hook),
                hook,
                url: url.clone(),
                options,
                jobs: rx.clone(),
                abort: abort_rx.clone(),
                counters: counters.clone(),
                _done: done_tx.clone(),
            };
            let spawned = std::thread::Builder::new().name(format!("cosma-webhook-{i}")).spawn(move || worker.run());
            match spawned {
                Ok(t) => {
                    threads.push(t);
                    queues.push(Queue { url, tx, rx });
                }
                // Without a thread the hook is left out: say so once.
                Err(e) => tracing::warn!(webhook = %url, "webhook disabled: cannot start its thread: {e}"),
            }
        }
        Notifier { queues, counters, threads, abort, done }
    }

    /// Queues `alert` for every hook and returns at once; never blocks.
    ///
    /// A full queue drops its OLDEST alert to make room. The newest alert
    /// is the one an engineer can still act on (its run just finished);
    /// one that waited behind a receiver that was down is the least
    /// useful, and every alert stays in the store (`GET /alerts`) anyway.
    /// Each drop is one warning and one `dropped` count.
    pub fn send(&self, alert: &Alert) {
        if self.queues.is_empty() {
            return;
        }
        let body = match serde_json::to_vec(&serde_json::json!({ "event": "alert", "alert": alert })) {
            Ok(b) => Arc::<[u8]>::from(b),
            // An `Alert` always serialises (no maps with non-string keys;
            // NaN is written as null); this is for the impossible case.
            Err(e) => {
                tracing::warn!(alert = alert.id, "alert not sent to webhooks: cannot serialise it: {e}");
                self.counters.dropped.fetch_add(self.queues.len() as u64, Ordering::Relaxed);
                return;
            }
        };
        for q in &self.queues {
            self.enqueue(q, Job { id: alert.id, body: body.clone() });
        }
    }

    fn enqueue(&self, q: &Queue, mut job: Job) {
        let c = &self.counters;
        c.pending.fetch_add(1, Ordering::Relaxed);
        // Each round either queues the job or takes one out; three rounds
        // are enough unless other threads send at the same moment, and
        // then the new job is the one dropped (still never blocking).
        for _ in 0..3 {
            match q.tx.try_send(job) {
                Ok(()) => return,
                Err(TrySendError::Full(j)) => {
                    job = j;
                    if let Ok(old) = q.rx.try_recv() {
                        c.dropped.fetch_add(1, Ordering::Relaxed);
                        c.settle();
                        tracing::warn!(
                            webhook = %q.url,
                            "webhook queue full ({} alerts): dropped the oldest, alert {}",
                            q.tx.capacity().unwrap_or(0),
                            old.id
                        );
                    }
                }
                // The thread is gone (it only ends once its queue is closed,
                // or if it panicked).
                Err(TrySendError::Disconnected(j)) => {
                    job = j;
                    break;
                }
            }
        }
        c.dropped.fetch_add(1, Ordering::Relaxed);
        c.settle();
        tracing::warn!(webhook = %q.url, "alert {} not queued for this webhook", job.id);
    }

    /// Deliveries, failures and drops so far, read where the notifier is
    /// (other threads read them through a [`StatsHandle`]).
    pub fn stats(&self) -> WebhookStats {
        self.counters.snapshot()
    }

    /// A handle that reads the counters, also after the notifier stopped
    /// (for `/metrics`, which lives on another thread).
    pub fn stats_handle(&self) -> StatsHandle {
        StatsHandle(self.counters.clone())
    }

    /// Stops accepting alerts, gives the threads until `deadline` to
    /// deliver what is queued, then abandons the rest (logged and counted
    /// as `abandoned`). Returns by the deadline (plus a few milliseconds),
    /// with the final counters.
    pub fn stop(self, deadline: Duration) -> WebhookStats {
        let Notifier { queues, counters, threads, abort, done } = self;
        let end = Instant::now() + deadline;
        // Closing the queues: each thread delivers what is left in its own
        // and then ends.
        drop(queues);
        match done.recv_deadline(end) {
            // Every thread ended (nothing is ever sent on `done`).
            Ok(()) | Err(crossbeam::channel::RecvTimeoutError::Disconnected) => {
                for t in threads {
                    if t.join().is_err() {
                        tracing::warn!("a webhook thread panicked");
                    }
                }
            }
            Err(crossbeam::channel::RecvTimeoutError::Timeout) => {
                // Counted before the threads hear of it, so the number is
                // what the deadline cut off. An attempt in flight right now
                // may still land (its thread ends after it, within one
                // timeout); it is counted as abandoned all the same.
                let left = counters.pending.swap(0, Ordering::Relaxed);
                counters.abandoned.fetch_add(left, Ordering::Relaxed);
                drop(abort);
                tracing::warn!(
                    "webhooks: {left} {} abandoned at shutdown (not delivered within {:.1} s)",
                    if left == 1 { "delivery" } else { "deliveries" },
                    deadline.as_secs_f64()
                );
                // The threads are not joined: one may be waiting on a
                // receiver that hangs. They end on their own.
            }
        }
        counters.snapshot()
    }
}

/// How one attempt went.
#[derive(Debug)]
enum Outcome {
    /// 2xx.
    Delivered,
    /// Worth another attempt, after at least this long (`Retry-After`).
    Retry { why: String, after: Option<Duration> },
    /// Not worth another attempt.
    Permanent(String),
}

/// One hook's delivery thread.
struct Worker {
    hook: Webhook,
    /// The hook's URL as logged.
    url: String,
    agent: ureq::Agent,
    options: NotifierOptions,
    jobs: Receiver<Job>,
    abort: Receiver<()>,
    counters: Arc<Counters>,
    /// Dropped when the thread ends (see [`Notifier::done`]).
    _done: Sender<()>,
}

impl Worker {
    fn run(self) {
        // Ends when the queue is closed and empty, or at the deadline.
        while let Ok(job) = self.jobs.recv() {
            if self.aborted() || !self.deliver(&job) {
                return;
            }
        }
    }

    /// Whether [`Notifier::stop`]'s deadline has passed.
    fn aborted(&self) -> bool {
        matches!(self.abort.try_recv(), Err(TryRecvError::Disconnected))
    }

    /// Tries one job until it is delivered or given up; false if the
    /// deadline passed meanwhile (the job is then counted as abandoned by
    /// `stop`).
    fn deliver(&self, job: &Job) -> bool {
        let c = &self.counters;
        let attempts = self.hook.retries.saturating_add(1);
        let mut wait = self.options.backoff;
        let mut last = String::new();
        for attempt in 1..=attempts {
            if attempt > 1 {
                c.retried.fetch_add(1, Ordering::Relaxed);
            }
            match self.attempt(job) {
                Outcome::Delivered => {
                    c.delivered.fetch_add(1, Ordering::Relaxed);
                    c.settle();
                    tracing::debug!(webhook = %self.url, alert = job.id, attempt, "alert delivered");
                    return true;
                }
                Outcome::Permanent(why) => {
                    c.failed.fetch_add(1, Ordering::Relaxed);
                    c.settle();
                    tracing::warn!(webhook = %self.url, alert = job.id, "webhook refused the alert, not retried: {why}");
                    return true;
                }
                Outcome::Retry { why, after } => {
                    if attempt == attempts {
                        last = why;
                        break;
                    }
                    let pause = after.map_or(wait, |a| a.max(wait)).min(self.options.backoff_cap);
                    tracing::info!(
                        webhook = %self.url,
                        alert = job.id,
                        "webhook attempt {attempt} of {attempts} failed ({why}); next in {:.1} s",
                        pause.as_secs_f64()
                    );
                    // The backoff, cut short by the deadline (a disconnected
                    // `abort` is ready at once).
                    if !matches!(self.abort.recv_timeout(pause), Err(RecvTimeoutError::Timeout)) {
                        return false;
                    }
                    wait = (wait * 2).min(self.options.backoff_cap);
                }
            }
            if self.aborted() {
                return false;
            }
        }
        c.failed.fetch_add(1, Ordering::Relaxed);
        c.settle();
        tracing::warn!(webhook = %self.url, alert = job.id, "webhook gave up after {attempts} attempts: {last}");
        true
    }

    fn attempt(&self, job: &Job) -> Outcome {
        let sent = self.agent.post(&self.hook.url).header("Content-Type", "application/json").send(&job.body[..]);
        match sent {
            Ok(mut response) => {
                let status = response.status().as_u16();
                if (200..300).contains(&status) {
                    return Outcome::Delivered;
                }
                let after = response
                    .headers()
                    .get("retry-after")
                    .and_then(|v| v.to_str().ok())
                    .and_then(|v| v.trim().parse::<u64>().ok())
                    .map(Duration::from_secs);
                // A little of the answer says why, in the log.
                let text = response.body_mut().with_config().limit(4096).read_to_string().unwrap_or_default();
                let text: String = text.trim().chars().take(200).collect();
                let why = if text.is_empty() { format!("HTTP {status}") } else { format!("HTTP {status}: {text}") };
                match classify(status) {
                    Class::Retry => Outcome::Retry { why, after: after.filter(|_| matches!(status, 429 | 503)) },
                    Class::Permanent => Outcome::Permanent(why),
                    Class::Success => Outcome::Delivered,
                }
            }
            Err(e) => {
                use ureq::Error as E;
                let why = e.to_string();
                match e {
                    // The request itself is wrong: the same again fails again.
                    E::BadUri(_) | E::Http(_) | E::InvalidProxyUrl | E::RedirectFailed | E::TooManyRedirects => {
                        Outcome::Permanent(why)
                    }
                    // Timeouts, refused or reset connections, DNS, TLS
                    // handshakes cut off, protocol garbage from a server
                    // being restarted: all may pass.
                    _ => Outcome::Retry { why, after: None },
                }
            }
        }
    }
}

/// What a response status means for a delivery.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Class {
    Success,
    Retry,
    Permanent,
}

fn classify(status: u16) -> Class {
    match status {
        200..=299 => Class::Success,
        408 | 429 | 500..=599 => Class::Retry,
        _ => Class::Permanent,
    }
}

/// One agent per hook: its timeout for each whole attempt (connect, send,
/// answer), statuses as values (to tell 4xx from 5xx), no redirects.
fn agent(hook: &Webhook) -> ureq::Agent {
    ureq::Agent::config_builder()
        .timeout_global(Some(hook.timeout))
        .http_status_as_error(false)
        .max_redirects(0)
        .user_agent(concat!("cosma/", env!("CARGO_PKG_VERSION")))
        .tls_config(tls_config())
        .build()
        .new_agent()
}

/// The TLS settings of cosma's HTTP clients (webhooks, `cosma query`):
/// rustls with the ring crypto provider and the webpki root certificates.
/// ureq is built without a provider of its own (see `Cargo.toml`), so every
/// agent must be given this one; without it an `https://` request panics.
///
/// rustls 0.23.48 deprecated ring's provider because it has no
/// post-quantum key exchange; aws-lc-rs (ureq's default) has one but costs
/// a C build of about 100 s on this 2-core machine against ring's 18 s.
/// Alerts are not secrets worth recording today and decrypting in decades,
/// so ring it is; switching is the `ureq` line in `Cargo.toml` (feature
/// `rustls`) and dropping the provider line here.
#[allow(deprecated)]
pub fn tls_config() -> ureq::tls::TlsConfig {
    ureq::tls::TlsConfig::builder()
        .provider(ureq::tls::TlsProvider::Rustls)
        .root_certs(ureq::tls::RootCerts::WebPki)
        .unversioned_rustls_crypto_provider(Arc::new(rustls::crypto::ring::default_provider()))
        .build()
}

/// `scheme://host[:port]` of a URL, with `/…` when a path or query
/// followed and without any `user:password@`: what the logs show.
fn redact(url: &str) -> String {
    let (scheme, rest) = url.split_once("://").unwrap_or(("", url));
    let end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
    let authority = &rest[..end];
    let host = authority.rsplit_once('@').map_or(authority, |(_, h)| h);
    let more = if end < rest.len() && &rest[end..] != "/" { "/…" } else { "" };
    format!("{scheme}://{host}{more}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_are_classified() {
        assert_eq!(classify(200), Class::Success);
        assert_eq!(classify(204), Class::Success);
        for s in [408, 429, 500, 502, 503, 599] {
            assert_eq!(classify(s), Class::Retry, "{s}");
        }
        for s in [100, 301, 307, 400, 401, 403, 404, 410, 422] {
            assert_eq!(classify(s), Class::Permanent, "{s}");
        }
    }

    #[test]
    fn logged_urls_hide_paths_and_credentials() {
        assert_eq!(redact("https://hooks.slack.com/services/T0/B0/secret"), "https://hooks.slack.com/…");
        assert_eq!(redact("http://user:pw@127.0.0.1:9000/hook?key=1"), "http://127.0.0.1:9000/…");
        assert_eq!(redact("http://example.org"), "http://example.org");
        assert_eq!(redact("http://example.org/"), "http://example.org");
        assert_eq!(redact("http://example.org?k=v"), "http://example.org/…");
    }

    #[test]
    fn no_hooks_means_no_threads_and_send_does_nothing() {
        let n = Notifier::start(Vec::new());
        let alert = Alert {
            id: 1,
            time: 0,
            component: "rail".into(),
            run: "r".into(),
            window: [0, 1],
            distance: 1.0,
            patches: Vec::new(),
            message: String::new(),
            early: false,
            since: None,
            status: crate::store::AlertStatus::Raised,
        };
        n.send(&alert);
        assert_eq!(n.stats(), WebhookStats::default());
        assert_eq!(n.stop(Duration::from_millis(10)), WebhookStats::default());
    }
}
