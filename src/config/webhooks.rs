//! `[[webhooks]]`: the URLs the daemon posts its events (alerts) to, and how
//! hard it tries to deliver each.

use super::check::{millis, Check};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// One `[[webhooks]]` table as written; `url` is required.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WebhookTable {
    /// Where events are posted (no default).
    pub url: String,
    /// Per-attempt timeout, milliseconds; default 5000.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
    /// Further attempts after a failed one; default 5.
    #[serde(default = "default_retries")]
    pub retries: u32,
}

fn default_timeout_ms() -> u64 {
    5000
}

fn default_retries() -> u32 {
    5
}

/// One `[[webhooks]]` entry, validated.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Webhook {
    /// `http://` or `https://` URL.
    pub url: String,
    /// Per-attempt timeout, > 0.
    pub timeout: Duration,
    /// Further attempts after a failed one.
    pub retries: u32,
}

impl Webhook {
    pub(super) fn to_table(&self) -> WebhookTable {
        WebhookTable { url: self.url.clone(), timeout_ms: millis(self.timeout), retries: self.retries }
    }
}

/// Checks every `[[webhooks]]` entry, each problem named by its index.
pub(super) fn check(tables: &[WebhookTable], c: &mut Check) -> Vec<Webhook> {
    let mut webhooks = Vec::with_capacity(tables.len());
    for (i, wh) in tables.iter().enumerate() {
        let key = format!("webhooks[{i}].url");
        let lower = wh.url.to_ascii_lowercase();
        match ["http://", "https://"].iter().find(|s| lower.starts_with(*s)) {
            None => c.error(key, format!("{:?} must start with http:// or https://", wh.url)),
            Some(scheme) if wh.url.len() == scheme.len() => c.error(key, format!("{:?} has no host", wh.url)),
            Some(_) if wh.url.chars().any(|ch| ch.is_whitespace() || ch.is_control()) => {
                c.error(key, format!("{:?} must not contain spaces", wh.url))
            }
            Some(_) => {}
        }
        c.at_least(&format!("webhooks[{i}].timeout_ms"), wh.timeout_ms, 1);
        webhooks.push(Webhook {
            url: wh.url.clone(),
            timeout: Duration::from_millis(wh.timeout_ms),
            retries: wh.retries,
        });
    }
    webhooks
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::testing::{parse, problems};

    #[test]
    fn webhooks() {
        let c = parse("[[webhooks]]\nurl = \"https://a.example/hook\"\n[[webhooks]]\nurl = \"http://b:9000\"\nretries = 0\ntimeout_ms = 250\n")
            .unwrap();
        assert_eq!(
            c.webhooks,
            [
                Webhook { url: "https://a.example/hook".into(), timeout: Duration::from_millis(5000), retries: 5 },
                Webhook { url: "http://b:9000".into(), timeout: Duration::from_millis(250), retries: 0 },
            ]
        );
        let p = problems(
            "[[webhooks]]\nurl = \"https://ok\"\n[[webhooks]]\nurl = \"ftp://x\"\n[[webhooks]]\nurl = \"http://\"\n\
             timeout_ms = 0\n",
        );
        assert_eq!(
            p,
            [
                "webhooks[1].url: \"ftp://x\" must start with http:// or https://",
                "webhooks[2].url: \"http://\" has no host",
                "webhooks[2].timeout_ms: 0 must be at least 1",
            ]
        );
    }
}
