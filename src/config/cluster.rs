//! `[cluster]`: the NATS JetStream servers cosma's nodes share, the names of
//! their streams and buckets, and the timeouts and redelivery rules of the
//! work queue and the analyst's lease. Absent (the default), cosma runs on
//! one machine with its sled store and no server.

use super::check::{millis, Check};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// The most characters of `cluster.prefix`: it starts every stream,
/// consumer and bucket name, which JetStream keeps short.
pub const MAX_PREFIX_LEN: usize = 32;

/// `[cluster]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClusterTable {
    /// Server URLs; default `["nats://127.0.0.1:4222"]`.
    pub servers: Vec<String>,
    /// Start of every stream, consumer and bucket name; default `"cosma"`.
    pub prefix: String,
    /// Copies JetStream keeps of each stream and bucket; default 1.
    pub replicas: usize,
    /// Timeout of a connection attempt, milliseconds; default 5000.
    pub connect_timeout_ms: u64,
    /// Timeout of one request or publish acknowledgement, milliseconds;
    /// default 5000.
    pub request_timeout_ms: u64,
    /// How long a taken state may stay unacknowledged before it is
    /// delivered again, milliseconds; default 60000.
    pub ack_wait_ms: u64,
    /// Deliveries of one state before the server gives up on it; default 5.
    pub max_deliver: u32,
    /// How long a published state's id is remembered to drop a second
    /// publication, seconds; default 600.
    pub duplicate_window_s: u64,
    /// How long the analyst's lease lasts without a renewal, milliseconds;
    /// default 15000.
    pub lease_ttl_ms: u64,
    /// How long a worker waits for a template another worker claimed before
    /// taking the claim over, milliseconds; default 600000.
    pub template_wait_ms: u64,
}

impl Default for ClusterTable {
    fn default() -> Self {
        Self {
            servers: vec!["nats://127.0.0.1:4222".into()],
            prefix: "cosma".into(),
            replicas: 1,
            connect_timeout_ms: 5000,
            request_timeout_ms: 5000,
            ack_wait_ms: 60_000,
            max_deliver: 5,
            duplicate_window_s: 600,
            lease_ttl_ms: 15_000,
            template_wait_ms: 600_000,
        }
    }
}

/// `[cluster]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cluster {
    /// Server URLs as written (`nats://` or `tls://`, host and port), at
    /// least one.
    pub servers: Vec<String>,
    /// Start of every stream, consumer and bucket name: 1 to
    /// [`MAX_PREFIX_LEN`] of `a-z A-Z 0-9 _ -`.
    pub prefix: String,
    /// Copies of each stream and bucket, 1 to 5.
    pub replicas: usize,
    /// Timeout of a connection attempt.
    pub connect_timeout: Duration,
    /// Timeout of one request or publish acknowledgement.
    pub request_timeout: Duration,
    /// Redelivery delay of an unacknowledged state.
    pub ack_wait: Duration,
    /// Deliveries of one state, at least 1.
    pub max_deliver: u32,
    /// De-duplication window of published states.
    pub duplicate_window: Duration,
    /// Lifetime of the lease without a renewal, at least three request
    /// timeouts.
    pub lease_ttl: Duration,
    /// How long a worker waits for another's template before taking the
    /// claim over.
    pub template_wait: Duration,
}

/// Longest timeout or wait of the `_ms` keys: an hour.
const MAX_MS: u64 = 3_600_000;
/// Longest de-duplication window: a day (JetStream keeps every id of the
/// window in memory).
const MAX_WINDOW_S: u64 = 86_400;
/// The most copies JetStream makes of a stream.
const MAX_REPLICAS: u64 = 5;

impl ClusterTable {
    pub(super) fn check(&self, c: &mut Check) -> Cluster {
        if self.servers.is_empty() {
            c.error("cluster.servers", "must name at least one server (e.g. \"nats://127.0.0.1:4222\")");
        }
        for (i, url) in self.servers.iter().enumerate() {
            check_server(c, &format!("cluster.servers[{i}]"), url);
        }
        if self.prefix.is_empty() || self.prefix.len() > MAX_PREFIX_LEN {
            c.error("cluster.prefix", format!("{:?} must be 1 to {MAX_PREFIX_LEN} characters", self.prefix));
        } else if !self.prefix.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-') {
            // Stream and bucket names allow only these; `.` would split
            // the subjects built from the prefix.
            c.error("cluster.prefix", format!("{:?} may hold only a-z, A-Z, 0-9, _ and -", self.prefix));
        }
        c.range("cluster.replicas", self.replicas as u64, 1, MAX_REPLICAS);
        c.range("cluster.connect_timeout_ms", self.connect_timeout_ms, 1, MAX_MS);
        c.range("cluster.request_timeout_ms", self.request_timeout_ms, 1, MAX_MS);
        c.range("cluster.ack_wait_ms", self.ack_wait_ms, 100, MAX_MS);
        c.range("cluster.max_deliver", u64::from(self.max_deliver), 1, 1000);
        c.range("cluster.duplicate_window_s", self.duplicate_window_s, 1, MAX_WINDOW_S);
        c.range("cluster.lease_ttl_ms", self.lease_ttl_ms, 1000, MAX_MS);
        c.range("cluster.template_wait_ms", self.template_wait_ms, 1000, MAX_MS);
        // The holder renews every third of the lifetime, and a renewal may
        // take a whole request timeout: with less, a slow answer would cost
        // the lease although the holder is alive.
        if (1000..=MAX_MS).contains(&self.lease_ttl_ms) && self.lease_ttl_ms < 3 * self.request_timeout_ms {
            c.error(
                "cluster.lease_ttl_ms",
                format!(
                    "{} is less than three cluster.request_timeout_ms ({}): a renewal may take a whole request \
                     timeout",
                    self.lease_ttl_ms, self.request_timeout_ms
                ),
            );
        }
        Cluster {
            servers: self.servers.clone(),
            prefix: self.prefix.clone(),
            replicas: self.replicas,
            connect_timeout: Duration::from_millis(self.connect_timeout_ms),
            request_timeout: Duration::from_millis(self.request_timeout_ms),
            ack_wait: Duration::from_millis(self.ack_wait_ms),
            max_deliver: self.max_deliver,
            duplicate_window: Duration::from_secs(self.duplicate_window_s),
            lease_ttl: Duration::from_millis(self.lease_ttl_ms),
            template_wait: Duration::from_millis(self.template_wait_ms),
        }
    }
}

/// A server URL: `nats://` or `tls://`, a host and a port. Credentials in
/// the URL are refused: the file is not a place for secrets, and the
/// message would echo them.
fn check_server(c: &mut Check, key: &str, url: &str) {
    let Some((scheme, rest)) = url.split_once("://") else {
        c.error(key, format!("{url:?} must start with nats:// or tls://"));
        return;
    };
    if scheme != "nats" && scheme != "tls" {
        c.error(key, format!("{url:?} must start with nats:// or tls://"));
        return;
    }
    if rest.contains('@') {
        c.error(key, "must not hold a user or password (cosma does not take credentials in the URL)");
        return;
    }
    let (host, port) = match rest.rsplit_once(':') {
        Some((h, p)) if !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()) => (h, p.parse::<u16>().ok()),
        _ => (rest, None),
    };
    let host_ok = !host.is_empty()
        && host.bytes().all(|b| b.is_ascii_alphanumeric() || b"-.[]:".contains(&b))
        && !host.starts_with('-');
    match (host_ok, port) {
        (false, _) => c.error(key, format!("{url:?} has no valid host")),
        (true, None) | (true, Some(0)) => c.error(key, format!("{url:?} needs a port from 1 to 65535 (e.g. :4222)")),
        (true, Some(_)) => {
            if scheme == "nats" && !is_loopback(host) {
                c.warn(format!(
                    "{key}: {url} is neither loopback nor tls://: states and latents cross the network unencrypted"
                ));
            }
        }
    }
}

fn is_loopback(host: &str) -> bool {
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost" || bare.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

impl Cluster {
    pub(super) fn to_table(&self) -> ClusterTable {
        ClusterTable {
            servers: self.servers.clone(),
            prefix: self.prefix.clone(),
            replicas: self.replicas,
            connect_timeout_ms: millis(self.connect_timeout),
            request_timeout_ms: millis(self.request_timeout),
            ack_wait_ms: millis(self.ack_wait),
            max_deliver: self.max_deliver,
            duplicate_window_s: self.duplicate_window.as_secs(),
            lease_ttl_ms: millis(self.lease_ttl),
            template_wait_ms: millis(self.template_wait),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::testing::{one_problem, parse, problems};

    #[test]
    fn absent_section_is_a_single_machine() {
        assert_eq!(parse("").unwrap().cluster, None);
    }

    #[test]
    fn empty_section_takes_the_documented_defaults() {
        let c = parse("[cluster]\n").unwrap().cluster.unwrap();
        assert_eq!(c.servers, ["nats://127.0.0.1:4222"]);
        assert_eq!((c.prefix.as_str(), c.replicas, c.max_deliver), ("cosma", 1, 5));
        assert_eq!((c.connect_timeout, c.request_timeout), (Duration::from_secs(5), Duration::from_secs(5)));
        assert_eq!((c.ack_wait, c.lease_ttl), (Duration::from_secs(60), Duration::from_secs(15)));
        assert_eq!(c.duplicate_window, Duration::from_secs(600));
    }

    #[test]
    fn commented_out_section_of_the_default_file_is_the_default() {
        // config/default.toml documents the section commented out (absent
        // is the default): uncommented, it must give the built-in values.
        let text = include_str!("../../config/default.toml");
        let start = text.find("\n# [cluster]\n").expect("config/default.toml documents [cluster]") + 1;
        let section: String = text[start..]
            .lines()
            .take_while(|l| !l.is_empty())
            .filter(|l| !l.starts_with("# #"))
            .map(|l| format!("{}\n", l.trim_start_matches("# ")))
            .collect();
        assert_eq!(section.lines().count(), 11, "{section}");
        let c = parse(&section).unwrap();
        assert_eq!(c.cluster.unwrap(), ClusterTable::default().check(&mut Check::default()));
    }

    #[test]
    fn keys_are_read() {
        let c = parse(
            "[cluster]\nservers = [\"nats://10.0.0.1:4222\", \"tls://nats.example:4443\"]\nprefix = \"crash_2027\"\n\
             replicas = 3\nconnect_timeout_ms = 200\nrequest_timeout_ms = 300\nack_wait_ms = 900\n\
             max_deliver = 2\nduplicate_window_s = 30\nlease_ttl_ms = 1200\ntemplate_wait_ms = 4000\n",
        )
        .unwrap();
        let cl = c.cluster.clone().unwrap();
        assert_eq!(cl.servers, ["nats://10.0.0.1:4222", "tls://nats.example:4443"]);
        assert_eq!((cl.prefix.as_str(), cl.replicas, cl.max_deliver), ("crash_2027", 3, 2));
        assert_eq!((cl.connect_timeout.as_millis(), cl.request_timeout.as_millis()), (200, 300));
        assert_eq!((cl.ack_wait.as_millis(), cl.lease_ttl.as_millis()), (900, 1200));
        assert_eq!((cl.duplicate_window.as_secs(), cl.template_wait.as_millis()), (30, 4000));
        // The effective configuration validates back to itself.
        assert_eq!(parse(&c.to_toml()).unwrap().cluster, c.cluster);
    }

    #[test]
    fn plain_text_to_another_host_is_a_warning() {
        let c = parse("[cluster]\nservers = [\"nats://10.0.0.1:4222\", \"nats://[::1]:4222\"]\n").unwrap();
        let w: Vec<_> = c.warnings.iter().filter(|w| w.starts_with("cluster.")).collect();
        assert_eq!(
            w,
            ["cluster.servers[0]: nats://10.0.0.1:4222 is neither loopback nor tls://: states and latents cross \
              the network unencrypted"]
        );
    }

    #[test]
    fn bad_server_urls_are_named_by_index() {
        let p = problems(
            "[cluster]\nservers = [\"http://a:1\", \"nats://\", \"nats://host\", \"nats://host:0\", \
             \"nats://u:secret@host:4222\", \"127.0.0.1:4222\"]\n",
        );
        assert_eq!(
            p,
            [
                "cluster.servers[0]: \"http://a:1\" must start with nats:// or tls://",
                "cluster.servers[1]: \"nats://\" has no valid host",
                "cluster.servers[2]: \"nats://host\" needs a port from 1 to 65535 (e.g. :4222)",
                "cluster.servers[3]: \"nats://host:0\" needs a port from 1 to 65535 (e.g. :4222)",
                "cluster.servers[4]: must not hold a user or password (cosma does not take credentials in the URL)",
                "cluster.servers[5]: \"127.0.0.1:4222\" must start with nats:// or tls://",
            ]
        );
        assert!(!p.iter().any(|m| m.contains("secret")), "{p:?}");
    }

    #[test]
    fn no_server_is_an_error() {
        assert_eq!(
            one_problem("[cluster]\nservers = []\n"),
            "cluster.servers: must name at least one server (e.g. \"nats://127.0.0.1:4222\")"
        );
    }

    #[test]
    fn prefix_must_fit_stream_names() {
        assert_eq!(
            one_problem("[cluster]\nprefix = \"a.b\"\n"),
            "cluster.prefix: \"a.b\" may hold only a-z, A-Z, 0-9, _ and -"
        );
        assert_eq!(one_problem("[cluster]\nprefix = \"\"\n"), "cluster.prefix: \"\" must be 1 to 32 characters");
        let long = "p".repeat(MAX_PREFIX_LEN + 1);
        assert!(one_problem(&format!("[cluster]\nprefix = \"{long}\"\n")).ends_with("must be 1 to 32 characters"));
    }

    #[test]
    fn numbers_out_of_range_are_named() {
        let p = problems(
            "[cluster]\nreplicas = 0\nconnect_timeout_ms = 0\nrequest_timeout_ms = 0\nack_wait_ms = 99\n\
             max_deliver = 0\nduplicate_window_s = 0\nlease_ttl_ms = 999\ntemplate_wait_ms = 999\n",
        );
        assert_eq!(
            p,
            [
                "cluster.replicas: 0 is out of range (1 to 5)",
                "cluster.connect_timeout_ms: 0 is out of range (1 to 3600000)",
                "cluster.request_timeout_ms: 0 is out of range (1 to 3600000)",
                "cluster.ack_wait_ms: 99 is out of range (100 to 3600000)",
                "cluster.max_deliver: 0 is out of range (1 to 1000)",
                "cluster.duplicate_window_s: 0 is out of range (1 to 86400)",
                "cluster.lease_ttl_ms: 999 is out of range (1000 to 3600000)",
                "cluster.template_wait_ms: 999 is out of range (1000 to 3600000)",
            ]
        );
    }

    #[test]
    fn lease_must_outlast_three_request_timeouts() {
        assert_eq!(
            one_problem("[cluster]\nrequest_timeout_ms = 2000\nlease_ttl_ms = 5999\n"),
            "cluster.lease_ttl_ms: 5999 is less than three cluster.request_timeout_ms (2000): a renewal may take \
             a whole request timeout"
        );
        assert!(parse("[cluster]\nrequest_timeout_ms = 2000\nlease_ttl_ms = 6000\n").is_ok());
    }

    #[test]
    fn unknown_key_is_named() {
        let e = crate::config::testing::parse_error("[cluster]\nserver = \"nats://a:1\"\n");
        assert!(e.contains("unknown field `server`"), "{e}");
    }
}
