//! A template key's value: claimed by the worker remeshing the component,
//! or the finished template. One tag byte tells them apart, so a waiting
//! worker never takes a claim for a template.

use super::lease::{check_holder, decode_holder, HolderError};

const CLAIMED: u8 = 1;
const READY: u8 = 2;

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
}
