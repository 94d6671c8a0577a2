//! Names on the server: the stream, consumer and buckets made from the
//! configured prefix, and the keys of the buckets.
//!
//! A KV key may hold only `-/_=.a-zA-Z0-9`, and `.` separates subject
//! tokens, but components and runs are named by solver output (a run
//! directory `run 7.2`, a part title with `ü`). [`encode_name`] maps any
//! name to a token reversibly: `a-z A-Z 0-9 _ -` stand for themselves and
//! every other byte of the UTF-8 text is `=` and two upper-case hex digits
//! (`run 7.2` is `run=207=2E2`). Keys join tokens with `/`, which an
//! encoded name never holds, so a key splits back unambiguously.

/// The most bytes of a component, run or lease name: a key holds up to
/// three times as many once encoded.
pub const MAX_NAME_BYTES: usize = 255;

/// The stream, its subject, the work-queue consumer and the buckets of one
/// prefix (`cluster.prefix`, validated to `a-z A-Z 0-9 _ -`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Names {
    /// The work-queue stream of states, `<prefix>-states`.
    pub stream: String,
    /// The subject states are published on, `<prefix>.states`.
    pub subject: String,
    /// The durable consumer every worker pulls from, `<prefix>-workers`.
    pub consumer: String,
    /// Bucket of templates by component, `<prefix>-templates`.
    pub templates: String,
    /// Bucket of latents by component, run and step, `<prefix>-latents`.
    pub latents: String,
    /// Bucket of leases by name, `<prefix>-lease`.
    pub lease: String,
}

impl Names {
    /// The names of `prefix`.
    pub fn new(prefix: &str) -> Self {
        Self {
            stream: format!("{prefix}-states"),
            subject: format!("{prefix}.states"),
            consumer: format!("{prefix}-workers"),
            templates: format!("{prefix}-templates"),
            latents: format!("{prefix}-latents"),
            lease: format!("{prefix}-lease"),
        }
    }
}

/// Why a name or a key cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// The name is empty.
    #[error("{what} name is empty")]
    Empty {
        /// What was named (`component`, `run`, `lease`).
        what: &'static str,
    },
    /// The name is longer than [`MAX_NAME_BYTES`].
    #[error("{what} name is {len} bytes, more than {MAX_NAME_BYTES}")]
    TooLong {
        /// What was named.
        what: &'static str,
        /// Its length in bytes.
        len: usize,
    },
    /// A key (or a token of it) is not what [`encode_name`] or
    /// [`latents_key`] write. The key itself is not repeated: it came from
    /// the server, written by any peer.
    #[error("key is not a cosma {what} key ({why})")]
    NotOurs {
        /// What kind of key was expected.
        what: &'static str,
        /// What is wrong with it.
        why: &'static str,
    },
}

fn keeps(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_' || b == b'-'
}

const HEX: &[u8; 16] = b"0123456789ABCDEF";

/// `name` as one key token (see the module doc); `what` names it in the
/// error.
pub fn encode_name(what: &'static str, name: &str) -> Result<String, KeyError> {
    if name.is_empty() {
        return Err(KeyError::Empty { what });
    }
    if name.len() > MAX_NAME_BYTES {
        return Err(KeyError::TooLong { what, len: name.len() });
    }
    let mut out = String::with_capacity(name.len());
    for &b in name.as_bytes() {
        if keeps(b) {
            out.push(b as char);
        } else {
            out.push('=');
            out.push(HEX[usize::from(b >> 4)] as char);
            out.push(HEX[usize::from(b & 0xF)] as char);
        }
    }
    Ok(out)
}

fn hex_digit(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

/// The name [`encode_name`] made `token` from. Only what it writes is
/// accepted (upper-case hex, no escaped byte that stands for itself), so
/// every name has exactly one token.
pub fn decode_name(what: &'static str, token: &str) -> Result<String, KeyError> {
    let bad = |why| KeyError::NotOurs { what, why };
    if token.is_empty() {
        return Err(bad("empty token"));
    }
    let b = token.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if keeps(b[i]) {
            out.push(b[i]);
            i += 1;
        } else if b[i] == b'=' {
            let (Some(hi), Some(lo)) =
                (b.get(i + 1).copied().and_then(hex_digit), b.get(i + 2).copied().and_then(hex_digit))
            else {
                return Err(bad("`=` not followed by two upper-case hex digits"));
            };
            let byte = hi << 4 | lo;
            if keeps(byte) {
                return Err(bad("escapes a character that stands for itself"));
            }
            out.push(byte);
            i += 3;
        } else {
            return Err(bad("character outside a-z A-Z 0-9 _ - ="));
        }
    }
    if out.len() > MAX_NAME_BYTES {
        return Err(bad("name longer than 255 bytes"));
    }
    String::from_utf8(out).map_err(|_| bad("escapes that are not UTF-8"))
}

/// The templates bucket's key of `component`.
pub fn template_key(component: &str) -> Result<String, KeyError> {
    encode_name("component", component)
}

/// The latents bucket's key of one state: `component/run/step`, names
/// encoded, the step in decimal.
pub fn latents_key(component: &str, run: &str, step: u32) -> Result<String, KeyError> {
    Ok(format!("{}/{}/{step}", encode_name("component", component)?, encode_name("run", run)?))
}

/// Component, run and step of a latents key, as [`latents_key`] wrote it.
pub fn parse_latents_key(key: &str) -> Result<(String, String, u32), KeyError> {
    let bad = |why| KeyError::NotOurs { what: "latents", why };
    let mut parts = key.split('/');
    let (Some(c), Some(r), Some(s), None) = (parts.next(), parts.next(), parts.next(), parts.next()) else {
        return Err(bad("not three tokens joined by /"));
    };
    // Decimal as `{step}` prints it: no sign, no leading zero.
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) || (s.len() > 1 && s.starts_with('0')) {
        return Err(bad("step is not a decimal number"));
    }
    let step = s.parse().map_err(|_| bad("step is more than 4294967295"))?;
    Ok((decode_name("component", c)?, decode_name("run", r)?, step))
}

/// The lease bucket's key of the lease `name`.
pub fn lease_key(name: &str) -> Result<String, KeyError> {
    encode_name("lease", name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn names_follow_the_prefix() {
        let n = Names::new("crash");
        assert_eq!(
            (n.stream.as_str(), n.subject.as_str(), n.consumer.as_str()),
            ("crash-states", "crash.states", "crash-workers")
        );
        assert_eq!(
            (n.templates.as_str(), n.latents.as_str(), n.lease.as_str()),
            ("crash-templates", "crash-latents", "crash-lease")
        );
    }

    #[test]
    fn plain_names_stand_for_themselves() {
        assert_eq!(encode_name("run", "run_07-b").unwrap(), "run_07-b");
    }

    #[test]
    fn other_bytes_are_escaped_as_hex() {
        assert_eq!(encode_name("run", "run 7.2").unwrap(), "run=207=2E2");
        assert_eq!(encode_name("run", "a/b=c").unwrap(), "a=2Fb=3Dc");
        // ü is C3 BC in UTF-8.
        assert_eq!(encode_name("component", "tür").unwrap(), "t=C3=BCr");
        assert_eq!(decode_name("component", "t=C3=BCr").unwrap(), "tür");
        assert_eq!(decode_name("run", "run=207=2E2").unwrap(), "run 7.2");
    }

    #[test]
    fn empty_and_long_names_are_refused() {
        assert_eq!(encode_name("run", ""), Err(KeyError::Empty { what: "run" }));
        let long = "x".repeat(MAX_NAME_BYTES + 1);
        assert_eq!(encode_name("run", &long), Err(KeyError::TooLong { what: "run", len: 256 }));
        assert!(encode_name("run", &"x".repeat(MAX_NAME_BYTES)).is_ok());
    }

    #[test]
    fn tokens_not_written_by_encode_are_refused() {
        let why = |t: &str| match decode_name("run", t) {
            Err(KeyError::NotOurs { why, .. }) => why,
            other => panic!("{t}: {other:?}"),
        };
        assert_eq!(why(""), "empty token");
        assert_eq!(why("a=2"), "`=` not followed by two upper-case hex digits");
        assert_eq!(why("a=2e"), "`=` not followed by two upper-case hex digits");
        assert_eq!(why("=41"), "escapes a character that stands for itself");
        assert_eq!(why("a.b"), "character outside a-z A-Z 0-9 _ - =");
        assert_eq!(why("=C3"), "escapes that are not UTF-8");
    }

    #[test]
    fn latents_keys_split_back() {
        let k = latents_key("front rail", "run.1", 40).unwrap();
        assert_eq!(k, "front=20rail/run=2E1/40");
        assert_eq!(parse_latents_key(&k).unwrap(), ("front rail".to_string(), "run.1".to_string(), 40));
        assert_eq!(latents_key("c", "", 1), Err(KeyError::Empty { what: "run" }));
    }

    #[test]
    fn latents_keys_not_ours_are_refused() {
        for key in ["c/r", "c/r/1/2", "c/r/", "c/r/01", "c/r/-1", "c/r/4294967296", "c//1"] {
            assert!(matches!(parse_latents_key(key), Err(KeyError::NotOurs { .. })), "{key}");
        }
        assert_eq!(parse_latents_key("c/r/0").unwrap().2, 0);
        assert_eq!(parse_latents_key("c/r/4294967295").unwrap().2, u32::MAX);
    }

    #[test]
    fn keys_hold_only_what_kv_allows() {
        let k = latents_key("Ä.b/c=d e\u{1}", "../x", 3).unwrap();
        assert!(k.bytes().all(|b| b.is_ascii_alphanumeric() || b"-/_=".contains(&b)), "{k}");
        assert!(!k.contains('.'), "{k}");
    }

    proptest! {
        #[test]
        fn decode_inverts_encode(name in "\\PC{1,60}") {
            prop_assume!(name.len() <= MAX_NAME_BYTES);
            let token = encode_name("run", &name).unwrap();
            prop_assert_eq!(decode_name("run", &token).unwrap(), name);
        }

        #[test]
        fn encode_inverts_decode(token in "[A-Za-z0-9_=-]{1,40}") {
            if let Ok(name) = decode_name("run", &token) {
                prop_assert_eq!(encode_name("run", &name).unwrap(), token);
            }
        }
    }
}
