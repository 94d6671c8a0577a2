//! `[http]`: where the HTTP API listens, the bearer token it asks for
//! (which [`TOKEN_ENV`] may supply instead, so it need not be in the file),
//! and what one connection may cost (timeouts, connections at once).

use super::check::Check;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::time::Duration;

/// Connections served at once by default (`http.max_connections`). A
/// request is answered in milliseconds, so this many open at once means
/// clients that hold connections (alert streams, or a flood): the rest get
/// a 503 rather than the daemon running out of file descriptors, which its
/// watcher needs too.
pub const MAX_CONNECTIONS: usize = 256;

/// Alert streams served at once by default (`http.max_streams`): a stream
/// holds its connection for as long as it lasts, so without a cap of its
/// own, clients that open streams and never close them could take every
/// connection and leave none for the requests operators and `cosma query`
/// make.
pub const MAX_STREAMS: usize = 64;

/// How long a client may take to send a request head by default
/// (`http.header_timeout_s`). A head is a few hundred bytes.
pub const HEADER_TIMEOUT: Duration = Duration::from_secs(10);

/// How long a kept-alive connection may wait for its next request by
/// default (`http.idle_timeout_s`).
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(5);

/// How long a client may take no byte of an answer by default
/// (`http.write_timeout_s`). It counts only while the socket's send buffer
/// is full: a client that reads takes bytes within milliseconds.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(30);

/// What a connection may cost the daemon (`[http]` of the configuration).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// A request head must be complete within this, counted from the
    /// connection opening or from the end of the previous answer.
    pub header_timeout: Duration,
    /// A connection with no byte of a new request for this long, after it
    /// opened or after its last answer, is closed. hyper's header timeout
    /// runs over the same wait, so more than `header_timeout` changes
    /// nothing.
    pub idle_timeout: Duration,
    /// A connection whose socket takes no byte of an answer for this long
    /// (the client does not read) is dropped, a stream included.
    pub write_timeout: Duration,
    /// Connections served at once; past them a connection gets a 503.
    pub max_connections: usize,
    /// Alert streams served at once (each also holds a connection); past
    /// them `/alerts/stream` answers 503.
    pub max_streams: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            header_timeout: HEADER_TIMEOUT,
            idle_timeout: IDLE_TIMEOUT,
            write_timeout: WRITE_TIMEOUT,
            max_connections: MAX_CONNECTIONS,
            max_streams: MAX_STREAMS,
        }
    }
}

/// The longest any of the `[http]` timeouts may be, in seconds: a
/// connection held longer by a stalled peer is a connection lost to
/// everybody else.
pub const MAX_TIMEOUT_S: u64 = 3600;

/// The most `http.max_connections` may be: each connection is a file
/// descriptor, and the watcher needs some too.
pub const MOST_CONNECTIONS: usize = 65_536;

/// The environment variable the HTTP bearer token may come from instead of
/// `http.token` (it wins over the file, so a secret need not be written there).
pub const TOKEN_ENV: &str = "COSMA_TOKEN";

/// `[http]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpTable {
    /// Listen address, `IP:PORT`; default `"127.0.0.1:8080"`.
    pub address: String,
    /// Bearer token; default none (no authentication).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub token: Option<String>,
    /// Seconds a client may take to send a request head; default 10.
    pub header_timeout_s: u64,
    /// Seconds a kept-alive connection may wait for its next request;
    /// default 5.
    pub idle_timeout_s: u64,
    /// Seconds a client may take no byte of an answer; default 30.
    pub write_timeout_s: u64,
    /// Connections served at once; default 256.
    pub max_connections: usize,
    /// Alert streams served at once, below `max_connections`; default 64,
    /// or a quarter of `max_connections` (at least 1) when that is fewer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_streams: Option<usize>,
}

impl Default for HttpTable {
    fn default() -> Self {
        let limits = Limits::default();
        Self {
            address: "127.0.0.1:8080".into(),
            token: None,
            header_timeout_s: limits.header_timeout.as_secs(),
            idle_timeout_s: limits.idle_timeout.as_secs(),
            write_timeout_s: limits.write_timeout.as_secs(),
            max_connections: limits.max_connections,
            max_streams: None,
        }
    }
}

/// `[http]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Http {
    /// Where the API listens.
    pub address: SocketAddr,
    /// Bearer token from the file; see [`Http::effective_token`].
    pub token: Option<String>,
    /// Timeouts and the connection cap of the API's server.
    pub limits: Limits,
}

impl Http {
    /// The token requests must bear: `COSMA_TOKEN` from the environment if
    /// set and not empty, else `http.token`; none means no authentication.
    pub fn effective_token(&self) -> Option<String> {
        std::env::var(TOKEN_ENV).ok().filter(|t| !t.is_empty()).or_else(|| self.token.clone())
    }

    pub(super) fn to_table(&self) -> HttpTable {
        HttpTable {
            address: self.address.to_string(),
            token: self.token.clone(),
            header_timeout_s: self.limits.header_timeout.as_secs(),
            idle_timeout_s: self.limits.idle_timeout.as_secs(),
            write_timeout_s: self.limits.write_timeout.as_secs(),
            max_connections: self.limits.max_connections,
            max_streams: Some(self.limits.max_streams),
        }
    }
}

impl HttpTable {
    /// Checks `[http]`; None when the address does not parse (the problem
    /// is recorded).
    pub(super) fn check(&self, c: &mut Check) -> Option<Http> {
        let address = match self.address.parse::<SocketAddr>() {
            Ok(addr) => {
                if !addr.ip().is_loopback() {
                    let auth = if self.token.is_none() {
                        format!("; without http.token (or {TOKEN_ENV}) anyone who can reach it can use it")
                    } else {
                        String::new()
                    };
                    c.warn(format!(
                        "http.address: {addr} is not a loopback address, so other machines can reach the API{auth}"
                    ));
                }
                Some(addr)
            }
            Err(_) => {
                c.error(
                    "http.address",
                    format!("{:?} is not an IP address and port (e.g. 127.0.0.1:8080)", self.address),
                );
                None
            }
        };
        if let Some(t) = &self.token {
            // The token is a secret: never echo it.
            if t.is_empty() {
                c.error("http.token", "must not be empty (leave the key out for no token)");
            } else if t.chars().any(|ch| ch.is_whitespace() || ch.is_control()) {
                c.error("http.token", "must not contain spaces or control characters");
            }
        }
        c.range("http.header_timeout_s", self.header_timeout_s, 1, MAX_TIMEOUT_S);
        c.range("http.write_timeout_s", self.write_timeout_s, 1, MAX_TIMEOUT_S);
        if self.idle_timeout_s == 0 {
            c.error("http.idle_timeout_s", "0 must be at least 1");
        } else if self.idle_timeout_s > self.header_timeout_s {
            // hyper's header timeout starts when a kept-alive connection
            // goes idle, so it would close the connection first.
            c.error(
                "http.idle_timeout_s",
                format!(
                    "{} is more than http.header_timeout_s ({}): the header timeout also runs while a kept-alive \
                     connection waits for its next request",
                    self.idle_timeout_s, self.header_timeout_s
                ),
            );
        }
        c.range("http.max_connections", self.max_connections as u64, 1, MOST_CONNECTIONS as u64);
        let max_streams = self.max_streams.unwrap_or_else(|| MAX_STREAMS.min((self.max_connections / 4).max(1)));
        if max_streams == 0 || (self.max_connections > 1 && max_streams >= self.max_connections) {
            c.error(
                "http.max_streams",
                format!(
                    "{max_streams} must be at least 1 and below http.max_connections ({}): streams may not hold \
                     every connection",
                    self.max_connections
                ),
            );
        }
        let limits = Limits {
            header_timeout: Duration::from_secs(self.header_timeout_s),
            idle_timeout: Duration::from_secs(self.idle_timeout_s),
            write_timeout: Duration::from_secs(self.write_timeout_s),
            max_connections: self.max_connections,
            max_streams,
        };
        Some(Http { address: address?, token: self.token.clone(), limits })
    }
}

#[cfg(test)]
mod tests {
    use super::Limits;
    use crate::config::testing::{one_problem, parse};

    #[test]
    fn address_parse_and_loopback_warning() {
        let c = parse("[http]\naddress = \"[::1]:9000\"\n").unwrap();
        assert_eq!(c.http.address, "[::1]:9000".parse().unwrap());
        assert!(c.warnings.iter().all(|w| !w.starts_with("http.address")), "{:?}", c.warnings);
        let c = parse("[http]\naddress = \"0.0.0.0:8080\"\n").unwrap();
        assert!(
            c.warnings.iter().any(|w| w.starts_with("http.address: 0.0.0.0:8080 is not a loopback address")
                && w.contains("without http.token")),
            "{:?}",
            c.warnings
        );
        assert_eq!(
            one_problem("[http]\naddress = \"localhost:8080\"\n"),
            "http.address: \"localhost:8080\" is not an IP address and port (e.g. 127.0.0.1:8080)"
        );
        assert!(one_problem("[http]\naddress = \"127.0.0.1\"\n").starts_with("http.address: \"127.0.0.1\" is not"));
    }

    #[test]
    fn connection_limits_are_read_and_checked_by_key() {
        let c = parse("[http]\nheader_timeout_s = 20\nidle_timeout_s = 20\nwrite_timeout_s = 2\nmax_connections = 8\n")
            .unwrap();
        let l = c.http.limits;
        assert_eq!((l.header_timeout.as_secs(), l.idle_timeout.as_secs(), l.write_timeout.as_secs()), (20, 20, 2));
        assert_eq!(l.max_connections, 8);
        assert_eq!(parse("").unwrap().http.limits, Limits::default());
        assert_eq!(one_problem("[http]\nwrite_timeout_s = 0\n"), "http.write_timeout_s: 0 is out of range (1 to 3600)");
        assert_eq!(
            one_problem("[http]\nheader_timeout_s = 3601\nidle_timeout_s = 1\n"),
            "http.header_timeout_s: 3601 is out of range (1 to 3600)"
        );
        assert_eq!(one_problem("[http]\nidle_timeout_s = 0\n"), "http.idle_timeout_s: 0 must be at least 1");
        assert_eq!(
            one_problem("[http]\nidle_timeout_s = 11\n"),
            "http.idle_timeout_s: 11 is more than http.header_timeout_s (10): the header timeout also runs while a \
             kept-alive connection waits for its next request"
        );
        assert_eq!(
            one_problem("[http]\nmax_connections = 0\n"),
            "http.max_connections: 0 is out of range (1 to 65536)"
        );
    }

    #[test]
    fn max_streams_is_read_and_must_leave_connections_for_requests() {
        let c = parse("[http]\nmax_connections = 8\nmax_streams = 3\n").unwrap();
        assert_eq!((c.http.limits.max_connections, c.http.limits.max_streams), (8, 3));
        assert_eq!(parse("").unwrap().http.limits.max_streams, super::MAX_STREAMS);
        assert_eq!(
            one_problem("[http]\nmax_connections = 8\nmax_streams = 8\n"),
            "http.max_streams: 8 must be at least 1 and below http.max_connections (8): streams may not hold \
             every connection"
        );
        // Left out, it is a quarter of fewer connections.
        assert_eq!(parse("[http]\nmax_connections = 20\n").unwrap().http.limits.max_streams, 5);
        assert!(one_problem("[http]\nmax_streams = 0\n").starts_with("http.max_streams: 0 must be at least 1"));
        // One connection in all: its stream may take it.
        assert_eq!(parse("[http]\nmax_connections = 1\nmax_streams = 1\n").unwrap().http.limits.max_streams, 1);
    }

    #[test]
    fn token_is_checked_but_never_echoed() {
        let c = parse("[http]\ntoken = \"s3cret\"\n").unwrap();
        assert_eq!(c.http.token.as_deref(), Some("s3cret"));
        assert_eq!(
            one_problem("[http]\ntoken = \"\"\n"),
            "http.token: must not be empty (leave the key out for no token)"
        );
        let p = one_problem("[http]\ntoken = \"two words\"\n");
        assert!(!p.contains("two words"), "{p}");
    }
}
