//! A template key's value: claimed by the worker remeshing the component,
//! the finished template, or the manifest of a template written in chunks.
//! One tag byte tells them apart, so a waiting worker never takes a claim
//! for a template.
//!
//! Chunks: a NATS server refuses a message over its `max_payload` (1 MiB
//! unless configured otherwise), and the template of a large part is
//! more. A template over [`CHUNK_BYTES`] is written in chunks under keys of
//! their own ([`chunk_key`], named by the claim's revision, so that chunks
//! of a claimant who lost its claim never mix with the winner's), and the
//! template key holds their [`Manifest`]: length, count, revision and
//! SHA-256, checked when the chunks are read back.

use super::lease::{check_holder, decode_holder, HolderError};

const CLAIMED: u8 = 1;
const READY: u8 = 2;
const CHUNKED: u8 = 3;

/// The most bytes of a template kept in its key itself, and the size of
/// each chunk of a larger one: well under the 1 MiB default `max_payload`.
pub const CHUNK_BYTES: usize = 256 * 1024;

/// The most bytes of a chunked template a manifest may announce, so that a
/// stranger's manifest cannot have a reader gather without end.
pub const MAX_TEMPLATE_BYTES: u64 = 1 << 30;

/// Bytes of an encoded manifest: tag, length, count, revision, digest.
const MANIFEST_BYTES: usize = 1 + 8 + 4 + 8 + 32;

/// Where the chunks of a template are and what they must add up to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Manifest {
    /// The template's length in bytes.
    pub len: u64,
    /// Number of chunks, `len / CHUNK_BYTES` rounded up.
    pub chunks: u32,
    /// The claim revision the chunks were written under.
    pub revision: u64,
    /// SHA-256 of the whole template.
    pub digest: [u8; 32],
}

impl Manifest {
    /// The manifest of `template`, written in chunks under `revision`.
    pub fn of(template: &[u8], revision: u64) -> Self {
        let digest = ring::digest::digest(&ring::digest::SHA256, template);
        Manifest {
            len: template.len() as u64,
            chunks: template.len().div_ceil(CHUNK_BYTES) as u32,
            revision,
            digest: digest.as_ref().try_into().unwrap_or([0; 32]),
        }
    }

    /// Whether `template`, gathered from the chunks, is the one announced.
    pub fn matches(&self, template: &[u8]) -> bool {
        template.len() as u64 == self.len
            && ring::digest::digest(&ring::digest::SHA256, template).as_ref() == self.digest.as_slice()
    }

    /// The value of the template key.
    pub fn encode(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(MANIFEST_BYTES);
        v.push(CHUNKED);
        v.extend_from_slice(&self.len.to_le_bytes());
        v.extend_from_slice(&self.chunks.to_le_bytes());
        v.extend_from_slice(&self.revision.to_le_bytes());
        v.extend_from_slice(&self.digest);
        v
    }

    fn decode(body: &[u8]) -> Option<Self> {
        if body.len() != MANIFEST_BYTES - 1 {
            return None;
        }
        let len = u64::from_le_bytes(body[0..8].try_into().ok()?);
        let chunks = u32::from_le_bytes(body[8..12].try_into().ok()?);
        let revision = u64::from_le_bytes(body[12..20].try_into().ok()?);
        let digest = body[20..52].try_into().ok()?;
        let consistent = len > CHUNK_BYTES as u64
            && len <= MAX_TEMPLATE_BYTES
            && u64::from(chunks) == len.div_ceil(CHUNK_BYTES as u64);
        consistent.then_some(Manifest { len, chunks, revision, digest })
    }

    /// The length of chunk `index`.
    pub fn chunk_len(&self, index: u32) -> usize {
        let start = u64::from(index) * CHUNK_BYTES as u64;
        self.len.saturating_sub(start).min(CHUNK_BYTES as u64) as usize
    }
}

/// The key of chunk `index` of the template under `key`, written at the
/// claim's `revision`.
pub fn chunk_key(key: &str, revision: u64, index: u32) -> String {
    format!("{key}/{revision}/{index}")
}

/// What a template key holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Slot<'a> {
    /// A worker claimed the component and is remeshing it.
    Claimed {
        /// The claimant's id.
        by: &'a str,
    },
    /// The template, as its writer encoded it.
    Ready(&'a [u8]),
    /// The template, in chunks.
    Chunked(Manifest),
}

/// The value of a claim by `holder`.
pub fn encode_claim(holder: &str) -> Result<Vec<u8>, HolderError> {
    check_holder(holder)?;
    let mut v = Vec::with_capacity(1 + holder.len());
    v.push(CLAIMED);
    v.extend_from_slice(holder.as_bytes());
    Ok(v)
}

/// The value of a finished template.
pub fn encode_template(template: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(1 + template.len());
    v.push(READY);
    v.extend_from_slice(template);
    v
}

/// What `value` holds, or `None` when it is not a slot value (an unknown
/// tag, a claim without a valid holder).
pub fn decode_slot(value: &[u8]) -> Option<Slot<'_>> {
    match value.split_first()? {
        (&CLAIMED, holder) => decode_holder(holder).map(|by| Slot::Claimed { by }),
        (&READY, template) => Some(Slot::Ready(template)),
        (&CHUNKED, body) => Manifest::decode(body).map(Slot::Chunked),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn claim_and_template_decode_to_what_was_encoded() {
        let claim = encode_claim("w-1:77").unwrap();
        assert_eq!(claim, b"\x01w-1:77");
        assert_eq!(decode_slot(&claim), Some(Slot::Claimed { by: "w-1:77" }));
        let t = encode_template(b"\x01mesh");
        assert_eq!(t, b"\x02\x01mesh");
        assert_eq!(decode_slot(&t), Some(Slot::Ready(b"\x01mesh")));
        assert_eq!(decode_slot(&encode_template(b"")), Some(Slot::Ready(b"")));
    }

    #[test]
    fn other_values_are_not_slots() {
        assert_eq!(decode_slot(b""), None);
        assert_eq!(decode_slot(b"\x03abc"), None);
        assert_eq!(decode_slot(b"\x01"), None);
        assert_eq!(decode_slot(b"\x01bad holder"), None);
        assert!(encode_claim("").is_err());
    }

    #[test]
    fn manifest_decodes_to_what_was_encoded_and_checks_the_template() {
        let template: Vec<u8> = (0..CHUNK_BYTES * 2 + 5).map(|i| (i % 251) as u8).collect();
        let m = Manifest::of(&template, 9);
        assert_eq!((m.len, m.chunks, m.revision), (template.len() as u64, 3, 9));
        assert_eq!((m.chunk_len(0), m.chunk_len(2), m.chunk_len(3)), (CHUNK_BYTES, 5, 0));
        assert_eq!(decode_slot(&m.encode()), Some(Slot::Chunked(m.clone())));
        assert!(m.matches(&template));
        let mut other = template.clone();
        other[7] ^= 1;
        assert!(!m.matches(&other));
        assert!(!m.matches(&template[1..]));
        assert_eq!(chunk_key("rail", 9, 2), "rail/9/2");
    }

    #[test]
    fn inconsistent_manifests_are_not_slots() {
        let good = Manifest::of(&vec![1; CHUNK_BYTES + 1], 1);
        let cases = [
            Manifest { chunks: 3, ..good.clone() },
            Manifest { len: CHUNK_BYTES as u64, chunks: 1, ..good.clone() },
            Manifest {
                len: MAX_TEMPLATE_BYTES + 1,
                chunks: (MAX_TEMPLATE_BYTES / CHUNK_BYTES as u64 + 1) as u32,
                ..good.clone()
            },
        ];
        for m in cases {
            assert_eq!(decode_slot(&m.encode()), None, "{m:?}");
        }
        let mut short = good.encode();
        short.pop();
        assert_eq!(decode_slot(&short), None);
    }
}
