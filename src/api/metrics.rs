//! What `/metrics` reports: the daemon's [`Counters`], latency histograms
//! and the depths of the queues between the daemon's stages, in the
//! Prometheus text format. The daemon's stages update them; the API only
//! reads them (so they live here, below the daemon that starts the API).
//!
//! Everything is atomics, so the pipeline's threads record without locks
//! and the API reads without stopping them. A queue's depth is *sampled* by
//! the stage that takes from it, each time it takes: crossbeam channels
//! have no weak handle, and keeping a sender or receiver clone just to ask
//! for its length would keep the channel alive past shutdown.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

/// Counters of what the daemon did, read by `/metrics`.
#[derive(Debug, Default)]
pub struct Counters {
    /// Timesteps encoded and stored (a d3plot state counts once per component).
    pub ingested: AtomicU64,
    /// Timesteps that failed (bad file, wrong connectivity, ...).
    pub failed: AtomicU64,
    /// Timesteps reported twice (not stored again).
    pub duplicates: AtomicU64,
    /// Runs whose every reported step went through the pipeline.
    pub runs_finished: AtomicU64,
    /// Finished runs whose analysis raised an alert (no existing branch).
    pub alerts: AtomicU64,
    /// Seconds from the pipeline taking a complete file from the watcher to
    /// its latents being stored and flushed.
    pub ingest_latency: Histogram,
    /// Network time per timestep (its batch's encode time over its size).
    pub encode_seconds: Histogram,
    /// Seconds the analysis of a finished run took (branches, scores,
    /// novelty).
    pub analysis_seconds: Histogram,
    /// Items waiting between the stages, as the stages last saw them.
    pub queues: Arc<QueueDepths>,
    /// The webhooks' delivery counters, once the daemon started them.
    pub webhooks: OnceLock<WebhookSource>,
    /// API connections open now.
    pub api_connections: AtomicU64,
    /// API connections refused with 503 because the cap was reached.
    pub api_refused: AtomicU64,
    /// Alert streams refused with 503 because `http.max_streams` were open.
    pub api_streams_refused: AtomicU64,
    /// API connections cut because the client stalled: no whole request
    /// head within the header timeout, or no byte of an answer taken within
    /// the write timeout.
    pub api_timed_out: AtomicU64,
}

/// What the webhooks have done so far, summed over all hooks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WebhookStats {
    /// Deliveries answered with a 2xx status.
    pub delivered: u64,
    /// Deliveries given up: a permanent refusal, or every attempt failed.
    pub failed: u64,
    /// Attempts after a failed one (a delivery that succeeds on its third
    /// attempt counts 2).
    pub retried: u64,
    /// Alerts dropped from a full queue.
    pub dropped: u64,
    /// Deliveries still queued or in flight when the notifier's stop
    /// deadline passed.
    pub abandoned: u64,
    /// Deliveries queued or in flight now (a gauge).
    pub pending: u64,
}

/// Reads the webhooks' counters now (the notifier's, which sits above
/// this module: it hands in a reader rather than its type).
pub struct WebhookSource(pub Box<dyn Fn() -> WebhookStats + Send + Sync>);

impl std::fmt::Debug for WebhookSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("WebhookSource").field(&(self.0)()).finish()
    }
}

impl Counters {
    /// The webhooks' counters now (zero before the daemon started them).
    pub fn webhook_stats(&self) -> WebhookStats {
        self.webhooks.get().map(|w| (w.0)()).unwrap_or_default()
    }
}

/// Upper bounds (seconds) of the latency buckets: 1 ms to 10 s, roughly
/// 1-2-5 per decade, so both a 3 ms encode and a 600 ms debounce wait land
/// in a bucket of their own.
pub const LATENCY_BUCKETS: [f64; 14] =
    [0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, f64::INFINITY];

/// A fixed-bucket histogram of durations in seconds.
#[derive(Debug)]
pub struct Histogram {
    /// Observations at most `LATENCY_BUCKETS[i]` and above the bucket below
    /// (not cumulative; [`Histogram::render`] sums them).
    counts: [AtomicU64; LATENCY_BUCKETS.len()],
    /// Sum of all observations in nanoseconds (u64 ns: 584 years).
    sum_ns: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self { counts: std::array::from_fn(|_| AtomicU64::new(0)), sum_ns: AtomicU64::new(0) }
    }
}

impl Histogram {
    /// Records one duration. Negative or NaN durations count as 0.
    pub fn observe(&self, seconds: f64) {
        let s = if seconds.is_nan() || seconds < 0.0 { 0.0 } else { seconds };
        let i = LATENCY_BUCKETS.iter().position(|&b| s <= b).unwrap_or(LATENCY_BUCKETS.len() - 1);
        self.counts[i].fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add((s * 1e9).min(u64::MAX as f64) as u64, Ordering::Relaxed);
    }

    /// How many durations were observed (all buckets together).
    pub fn count(&self) -> u64 {
        self.counts.iter().map(|c| c.load(Ordering::Relaxed)).sum()
    }

    /// Sum of the observations in seconds.
    pub fn sum(&self) -> f64 {
        self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9
    }

    /// Cumulative counts per bucket bound, as Prometheus wants them.
    pub fn cumulative(&self) -> Vec<(f64, u64)> {
        let mut total = 0;
        LATENCY_BUCKETS
            .iter()
            .zip(&self.counts)
            .map(|(&b, c)| {
                total += c.load(Ordering::Relaxed);
                (b, total)
            })
            .collect()
    }

    /// The upper bound of the bucket holding quantile `q` (0..=1) of the
    /// observations; None while empty. A bucket bound, not an interpolation:
    /// "p95 ≤ 50 ms" is then read off without guessing.
    pub fn quantile_bound(&self, q: f64) -> Option<f64> {
        let n = self.count();
        if n == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * n as f64).ceil() as u64).max(1);
        self.cumulative().into_iter().find(|&(_, c)| c >= rank).map(|(b, _)| b)
    }

    /// Appends the histogram in the Prometheus text format.
    pub fn render(&self, name: &str, help: &str, out: &mut String) {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} histogram");
        // Read once, so the buckets, the sum and the count agree with each
        // other even while the pipeline records.
        let cumulative = self.cumulative();
        for &(b, c) in &cumulative {
            let le = if b.is_infinite() { "+Inf".to_string() } else { format!("{b}") };
            let _ = writeln!(out, "{name}_bucket{{le=\"{le}\"}} {c}");
        }
        let _ = writeln!(out, "{name}_sum {}", self.sum());
        let _ = writeln!(out, "{name}_count {}", cumulative.last().map_or(0, |&(_, c)| c));
    }
}

/// Items waiting in each queue between the stages, as last sampled.
#[derive(Debug, Default)]
pub struct QueueDepths {
    /// Watcher → dispatcher (complete files and run markers).
    pub events: AtomicUsize,
    /// Dispatcher → parse workers.
    pub parse: AtomicUsize,
    /// Parse workers → encoder (parsed meshes).
    pub encode: AtomicUsize,
    /// Timesteps the encoder holds for its next batch, over all components.
    pub batch: AtomicUsize,
    /// Pipeline → the service's desk (reports).
    pub reports: AtomicUsize,
    /// Desk → analyst: finished runs waiting for their analysis.
    pub analysis: AtomicUsize,
}

impl QueueDepths {
    /// Appends one gauge per queue in the Prometheus text format.
    pub fn render(&self, out: &mut String) {
        let name = "cosma_queue_depth";
        let _ = writeln!(
            out,
            "# HELP {name} Items waiting between the daemon's stages (sampled as each stage takes one).\n# TYPE {name} gauge"
        );
        for (queue, v) in [
            ("events", &self.events),
            ("parse", &self.parse),
            ("encode", &self.encode),
            ("batch", &self.batch),
            ("reports", &self.reports),
            ("analysis", &self.analysis),
        ] {
            let _ = writeln!(out, "{name}{{queue=\"{queue}\"}} {}", v.load(Ordering::Relaxed));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observations_land_in_their_buckets_and_render_cumulatively() {
        let h = Histogram::default();
        for s in [0.0005, 0.001, 0.003, 0.04, 0.04, 7.0, 60.0, -1.0, f64::NAN] {
            h.observe(s);
        }
        // 0.0005, 0.001, -1 and NaN (as 0) ≤ 1 ms; 3 ms ≤ 5 ms; two 40 ms
        // ≤ 50 ms; 7 s ≤ 10 s; 60 s only in +Inf.
        let c = h.cumulative();
        assert_eq!(c[0], (0.001, 4));
        assert_eq!(c[1], (0.002, 4));
        assert_eq!(c[2], (0.005, 5));
        assert_eq!(c[5], (0.05, 7));
        assert_eq!(c[12], (10.0, 8));
        assert_eq!(c[13].1, 9);
        assert_eq!(h.count(), 9);
        assert!((h.sum() - (0.0005 + 0.001 + 0.003 + 0.08 + 7.0 + 60.0)).abs() < 1e-6);
        let mut out = String::new();
        h.render("x_seconds", "Test.", &mut out);
        assert!(out.contains("# TYPE x_seconds histogram\n"), "{out}");
        assert!(out.contains("x_seconds_bucket{le=\"0.05\"} 7\n"), "{out}");
        assert!(out.contains("x_seconds_bucket{le=\"+Inf\"} 9\n"), "{out}");
        assert!(out.contains("x_seconds_count 9\n"), "{out}");
    }

    #[test]
    fn quantile_bounds_are_bucket_bounds() {
        let h = Histogram::default();
        assert_eq!(h.quantile_bound(0.95), None);
        // 19 fast, 1 slow: p95 is the 19th of 20 → the 5 ms bucket; p100
        // the slow one's.
        for _ in 0..19 {
            h.observe(0.004);
        }
        h.observe(0.3);
        assert_eq!(h.quantile_bound(0.95), Some(0.005));
        assert_eq!(h.quantile_bound(0.96), Some(0.5));
        assert_eq!(h.quantile_bound(0.0), Some(0.005));
    }

    #[test]
    fn queue_depths_render_one_labelled_gauge_each() {
        let q = QueueDepths::default();
        q.parse.store(3, Ordering::Relaxed);
        let mut out = String::new();
        q.render(&mut out);
        assert!(out.contains("cosma_queue_depth{queue=\"parse\"} 3\n"), "{out}");
        assert!(out.contains("cosma_queue_depth{queue=\"analysis\"} 0\n"), "{out}");
        // events, parse, encode, batch, reports, analysis.
        assert_eq!(out.matches("cosma_queue_depth{").count(), 6);
    }
}
