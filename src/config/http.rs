//! `[http]`: where the HTTP API listens and the bearer token it asks for
//! (which [`TOKEN_ENV`] may supply instead, so it need not be in the file).

use super::check::Check;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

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
}

impl Default for HttpTable {
    fn default() -> Self {
        Self { address: "127.0.0.1:8080".into(), token: None }
    }
}

/// `[http]`, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Http {
    /// Where the API listens.
    pub address: SocketAddr,
    /// Bearer token from the file; see [`Http::effective_token`].
    pub token: Option<String>,
}

impl Http {
    /// The token requests must bear: `COSMA_TOKEN` from the environment if
    /// set and not empty, else `http.token`; none means no authentication.
    pub fn effective_token(&self) -> Option<String> {
        std::env::var(TOKEN_ENV).ok().filter(|t| !t.is_empty()).or_else(|| self.token.clone())
    }

    pub(super) fn to_table(&self) -> HttpTable {
        HttpTable { address: self.address.to_string(), token: self.token.clone() }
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
        Some(Http { address: address?, token: self.token.clone() })
    }
}

#[cfg(test)]
mod tests {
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
