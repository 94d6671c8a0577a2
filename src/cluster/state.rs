//! The state message: one complete state of one component, as a watcher
//! publishes it to the work queue and a worker takes it, with its message
//! id and a bounded, validating decode.
//!
//! On the wire it is JSON, `{"v":1,"state":{...}}`: the version first, so
//! a message of a later schema is refused by its number instead of misread.
//! The id is a digest of every field, so the same state published again
//! (a watcher restarted mid-scan) has the same `Nats-Msg-Id` and the
//! server drops it within its duplicate window, while a file rewritten
//! with another size is a new message.

use serde::{Deserialize, Serialize};

/// The schema version this cosma writes and reads.
pub const STATE_SCHEMA: u32 = 1;

/// The most bytes of an encoded state message. The largest valid one (two
/// names of [`super::names::MAX_NAME_BYTES`] and a path of
/// [`MAX_PATH_BYTES`], escaped) fits with room to spare.
pub const MAX_STATE_BYTES: usize = 16 * 1024;

/// The most bytes of a state's path.
pub const MAX_PATH_BYTES: usize = 4096;

/// Where in its file a state lies.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Location {
    /// A byte range (a mesh file is one range from 0; a state of a d3plot
    /// family member, the bytes of that state).
    Bytes {
        /// First byte.
        offset: u64,
        /// Number of bytes, at least 1.
        len: u64,
    },
    /// The `index`-th state (0-based) of the d3plot family whose first file
    /// is the path.
    D3plotState {
        /// 0-based state index in the family.
        index: u32,
    },
}

/// One complete state of one component (or part) of one run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateMessage {
    /// Component (or shell part) name, 1 to 255 bytes.
    pub component: String,
    /// Run name, 1 to 255 bytes.
    pub run: String,
    /// Step (state number) in the run.
    pub step: u32,
    /// Absolute path of the file on the shared file system.
    pub path: String,
    /// Where in the file the state lies.
    pub location: Location,
    /// Size of the file in bytes when the watcher found the state complete
    /// (a worker that finds another size knows the file was rewritten).
    pub size: u64,
}

/// Why a state message's fields cannot be right.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InvalidState {
    /// A name is empty or longer than 255 bytes.
    #[error("{what} name is {len} bytes (1 to 255)")]
    NameLength {
        /// `component` or `run`.
        what: &'static str,
        /// Its length in bytes.
        len: usize,
    },
    /// A name or the path holds a control character (a line break in a
    /// log line, a NUL in a path).
    #[error("{what} holds a control character")]
    Control {
        /// `component`, `run` or `path`.
        what: &'static str,
    },
    /// The path is not absolute: workers on other machines read it.
    #[error("path is not absolute")]
    RelativePath,
    /// The path is empty or longer than [`MAX_PATH_BYTES`].
    #[error("path is {len} bytes (1 to {MAX_PATH_BYTES})")]
    PathLength {
        /// Its length in bytes.
        len: usize,
    },
    /// The byte range is empty or ends past the file's size.
    #[error("byte range {offset}+{len} is empty or ends past the file's {size} bytes")]
    Range {
        /// First byte.
        offset: u64,
        /// Number of bytes.
        len: u64,
        /// The file's size.
        size: u64,
    },
    /// The file is empty.
    #[error("file size is 0")]
    EmptyFile,
}

/// Why a payload taken from the work queue is not a state message; each
/// names the message's stream sequence, and none repeats its contents.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Larger than [`MAX_STATE_BYTES`]; not parsed at all.
    #[error("message at stream sequence {sequence} is {len} bytes, more than the {max} of a state message")]
    TooLarge {
        /// Stream sequence of the message.
        sequence: u64,
        /// Its payload's length.
        len: usize,
        /// [`MAX_STATE_BYTES`].
        max: usize,
    },
    /// Not JSON of the state message's shape.
    #[error("message at stream sequence {sequence} is not a state message: {why}")]
    Malformed {
        /// Stream sequence of the message.
        sequence: u64,
        /// What kind of error, and where in the payload.
        why: String,
    },
    /// A schema version this cosma does not read.
    #[error("message at stream sequence {sequence} has schema version {version}; this cosma reads {STATE_SCHEMA}")]
    Version {
        /// Stream sequence of the message.
        sequence: u64,
        /// The version it carries.
        version: u32,
    },
    /// The right shape, impossible values.
    #[error("message at stream sequence {sequence}: {problem}")]
    Invalid {
        /// Stream sequence of the message.
        sequence: u64,
        /// What is wrong.
        problem: InvalidState,
    },
}

#[derive(Serialize)]
struct Envelope<'a> {
    v: u32,
    state: &'a StateMessage,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct OwnedEnvelope {
    #[allow(dead_code)] // read first, through `Version`
    v: u32,
    state: StateMessage,
}

#[derive(Deserialize)]
struct Version {
    v: u32,
}

fn check_name(what: &'static str, name: &str) -> Result<(), InvalidState> {
    if name.is_empty() || name.len() > super::names::MAX_NAME_BYTES {
        return Err(InvalidState::NameLength { what, len: name.len() });
    }
    if name.chars().any(char::is_control) {
        return Err(InvalidState::Control { what });
    }
    Ok(())
}

impl StateMessage {
    /// Checks the fields (see [`InvalidState`]).
    pub fn check(&self) -> Result<(), InvalidState> {
        check_name("component", &self.component)?;
        check_name("run", &self.run)?;
        if self.path.is_empty() || self.path.len() > MAX_PATH_BYTES {
            return Err(InvalidState::PathLength { len: self.path.len() });
        }
        if self.path.chars().any(char::is_control) {
            return Err(InvalidState::Control { what: "path" });
        }
        if !self.path.starts_with('/') {
            return Err(InvalidState::RelativePath);
        }
        if self.size == 0 {
            return Err(InvalidState::EmptyFile);
        }
        if let Location::Bytes { offset, len } = self.location {
            if len == 0 || offset.checked_add(len).is_none_or(|end| end > self.size) {
                return Err(InvalidState::Range { offset, len, size: self.size });
            }
        }
        Ok(())
    }

    /// The payload: the checked message as versioned JSON.
    pub fn encode(&self) -> Result<Vec<u8>, InvalidState> {
        self.check()?;
        // Strings, numbers and a tagged enum always serialise.
        Ok(serde_json::to_vec(&Envelope { v: STATE_SCHEMA, state: self }).unwrap_or_default())
    }

    /// The message id (`Nats-Msg-Id`): `s1-` and the SHA-256 of every
    /// field, each length-prefixed so that no two messages share their
    /// bytes. Stable across releases: a restarted watcher of a newer cosma
    /// must produce the ids its predecessor did.
    pub fn message_id(&self) -> String {
        let mut b = Vec::with_capacity(64 + self.component.len() + self.run.len() + self.path.len());
        let field = |b: &mut Vec<u8>, s: &str| {
            b.extend_from_slice(&(s.len() as u64).to_le_bytes());
            b.extend_from_slice(s.as_bytes());
        };
        b.extend_from_slice(b"cosma-state\0");
        b.extend_from_slice(&STATE_SCHEMA.to_le_bytes());
        field(&mut b, &self.component);
        field(&mut b, &self.run);
        b.extend_from_slice(&self.step.to_le_bytes());
        field(&mut b, &self.path);
        match self.location {
            Location::Bytes { offset, len } => {
                b.push(0);
                b.extend_from_slice(&offset.to_le_bytes());
                b.extend_from_slice(&len.to_le_bytes());
            }
            Location::D3plotState { index } => {
                b.push(1);
                b.extend_from_slice(&index.to_le_bytes());
            }
        }
        b.extend_from_slice(&self.size.to_le_bytes());
        let digest = ring::digest::digest(&ring::digest::SHA256, &b);
        let mut id = String::with_capacity(3 + 64);
        id.push_str("s1-");
        for byte in digest.as_ref() {
            id.push_str(&format!("{byte:02x}"));
        }
        id
    }

    /// The state message in `payload`, the message at stream `sequence`:
    /// refused unparsed when larger than [`MAX_STATE_BYTES`], then by its
    /// shape, version and values.
    pub fn decode(payload: &[u8], sequence: u64) -> Result<Self, DecodeError> {
        if payload.len() > MAX_STATE_BYTES {
            return Err(DecodeError::TooLarge { sequence, len: payload.len(), max: MAX_STATE_BYTES });
        }
        let malformed = |e: serde_json::Error| DecodeError::Malformed { sequence, why: describe(&e) };
        let Version { v } = serde_json::from_slice(payload).map_err(malformed)?;
        if v != STATE_SCHEMA {
            return Err(DecodeError::Version { sequence, version: v });
        }
        let OwnedEnvelope { state, .. } = serde_json::from_slice(payload).map_err(malformed)?;
        state.check().map_err(|problem| DecodeError::Invalid { sequence, problem })?;
        Ok(state)
    }
}

/// A serde_json error without its message, which may quote the payload
/// (`invalid type: string "..."`): its kind and position only.
fn describe(e: &serde_json::Error) -> String {
    use serde_json::error::Category;
    let kind = match e.classify() {
        Category::Io => "read error",
        Category::Syntax => "not JSON",
        Category::Data => "JSON of another shape",
        Category::Eof => "JSON cut short",
    };
    format!("{kind} at line {} column {}", e.line(), e.column())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rail() -> StateMessage {
        StateMessage {
            component: "rail".into(),
            run: "run-1".into(),
            step: 3,
            path: "/shared/run-1/rail/step-003.obj".into(),
            location: Location::Bytes { offset: 0, len: 120 },
            size: 120,
        }
    }

    #[test]
    fn encode_then_decode_gives_the_message() {
        let m = rail();
        assert_eq!(StateMessage::decode(&m.encode().unwrap(), 7).unwrap(), m);
        let d = StateMessage { location: Location::D3plotState { index: 11 }, ..rail() };
        assert_eq!(StateMessage::decode(&d.encode().unwrap(), 8).unwrap(), d);
    }

    #[test]
    fn wire_form_is_versioned_json() {
        let text = String::from_utf8(rail().encode().unwrap()).unwrap();
        assert_eq!(
            text,
            r#"{"v":1,"state":{"component":"rail","run":"run-1","step":3,"path":"/shared/run-1/rail/step-003.obj","location":{"kind":"bytes","offset":0,"len":120},"size":120}}"#
        );
    }

    #[test]
    fn message_id_is_a_stable_digest_of_the_fields() {
        // The SHA-256 of the length-prefixed fields, worked out apart from
        // this code (Python's hashlib over the same bytes): a change of the
        // id's recipe fails here, since restarted watchers rely on it.
        assert_eq!(rail().message_id(), "s1-d83d7180424f39c1583bda2e0eccb42159bd2e9888356f5098b267b354620e9b");
        assert_eq!(rail().message_id(), rail().clone().message_id());
    }

    #[test]
    fn message_id_changes_with_every_field() {
        let base = rail().message_id();
        let variants = [
            StateMessage { component: "rai".into(), ..rail() },
            StateMessage { run: "run-2".into(), ..rail() },
            StateMessage { step: 4, ..rail() },
            StateMessage { path: "/shared/run-1/rail/step-004.obj".into(), ..rail() },
            StateMessage { location: Location::Bytes { offset: 1, len: 119 }, ..rail() },
            StateMessage { location: Location::D3plotState { index: 0 }, ..rail() },
            StateMessage { size: 121, ..rail() },
            // The same bytes split differently between two names.
            StateMessage { component: "railr".into(), run: "un-1".into(), ..rail() },
        ];
        for v in &variants {
            assert_ne!(v.message_id(), base, "{v:?}");
        }
    }

    #[test]
    fn oversized_payload_is_refused_unparsed() {
        let big = vec![b' '; MAX_STATE_BYTES + 1];
        assert_eq!(
            StateMessage::decode(&big, 42),
            Err(DecodeError::TooLarge { sequence: 42, len: MAX_STATE_BYTES + 1, max: MAX_STATE_BYTES })
        );
        let e = StateMessage::decode(&big, 42).unwrap_err().to_string();
        assert_eq!(e, "message at stream sequence 42 is 16385 bytes, more than the 16384 of a state message");
    }

    #[test]
    fn malformed_payload_names_its_sequence_not_its_contents() {
        let e = StateMessage::decode(b"secret-token{", 9).unwrap_err();
        assert_eq!(e.to_string(), "message at stream sequence 9 is not a state message: not JSON at line 1 column 1");
        let e = StateMessage::decode(br#"{"v":1,"state":{"component":"SECRET"}}"#, 10).unwrap_err().to_string();
        assert!(e.starts_with("message at stream sequence 10 is not a state message: JSON of another shape"), "{e}");
        assert!(!e.contains("SECRET"), "{e}");
        let e = StateMessage::decode(br#"{"v":1,"state":{"#, 11).unwrap_err().to_string();
        assert!(e.contains("JSON cut short"), "{e}");
    }

    #[test]
    fn unknown_field_is_malformed() {
        let mut v: serde_json::Value = serde_json::from_slice(&rail().encode().unwrap()).unwrap();
        v["state"]["extra"] = 1.into();
        let e = StateMessage::decode(&serde_json::to_vec(&v).unwrap(), 5).unwrap_err();
        assert!(matches!(e, DecodeError::Malformed { sequence: 5, .. }), "{e}");
    }

    #[test]
    fn other_schema_version_is_refused_by_number() {
        let text = String::from_utf8(rail().encode().unwrap()).unwrap().replace("\"v\":1", "\"v\":2");
        assert_eq!(StateMessage::decode(text.as_bytes(), 3), Err(DecodeError::Version { sequence: 3, version: 2 }));
    }

    #[test]
    fn impossible_values_are_refused_on_both_sides() {
        let cases = [
            (
                StateMessage { component: String::new(), ..rail() },
                InvalidState::NameLength { what: "component", len: 0 },
            ),
            (StateMessage { run: "r".repeat(256), ..rail() }, InvalidState::NameLength { what: "run", len: 256 }),
            (StateMessage { run: "a\nb".into(), ..rail() }, InvalidState::Control { what: "run" }),
            (StateMessage { path: "rel/step.obj".into(), ..rail() }, InvalidState::RelativePath),
            (StateMessage { path: "/a\0b".into(), ..rail() }, InvalidState::Control { what: "path" }),
            (
                StateMessage { path: format!("/{}", "p".repeat(MAX_PATH_BYTES)), ..rail() },
                InvalidState::PathLength { len: 4097 },
            ),
            (StateMessage { size: 0, ..rail() }, InvalidState::EmptyFile),
            (
                StateMessage { location: Location::Bytes { offset: 100, len: 21 }, ..rail() },
                InvalidState::Range { offset: 100, len: 21, size: 120 },
            ),
            (
                StateMessage { location: Location::Bytes { offset: 0, len: 0 }, ..rail() },
                InvalidState::Range { offset: 0, len: 0, size: 120 },
            ),
            (
                StateMessage { location: Location::Bytes { offset: u64::MAX, len: 2 }, size: u64::MAX, ..rail() },
                InvalidState::Range { offset: u64::MAX, len: 2, size: u64::MAX },
            ),
        ];
        for (m, want) in cases {
            assert_eq!(m.encode(), Err(want.clone()), "{m:?}");
            // A peer that skipped the check is refused on decode.
            let payload = serde_json::to_vec(&Envelope { v: STATE_SCHEMA, state: &m }).unwrap();
            assert_eq!(StateMessage::decode(&payload, 1), Err(DecodeError::Invalid { sequence: 1, problem: want }));
        }
    }

    #[test]
    fn largest_valid_message_fits_the_bound() {
        let m = StateMessage {
            component: "\"".repeat(255),
            run: "\\".repeat(255),
            path: format!("/{}", "\"".repeat(MAX_PATH_BYTES - 1)),
            ..rail()
        };
        let payload = m.encode().unwrap();
        assert!(payload.len() <= MAX_STATE_BYTES, "{}", payload.len());
    }
}
