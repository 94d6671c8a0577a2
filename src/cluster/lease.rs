//! The lease's decisions, apart from the server: what a node does with the
//! lease key it found, when a holder renews, and when it must consider the
//! lease gone although no one told it.
//!
//! The lease is a key of the lease bucket holding its holder's id; the
//! bucket's `max_age` is the lease's lifetime, so the server deletes a key
//! that was not rewritten for that long. Renewing is an update at the last
//! revision, which resets its age and which the server refuses once anyone
//! else wrote the key (or it expired). A holder measures the lifetime from
//! the moment it sent its last successful write: the server received that
//! write later, so the server's expiry is never earlier than the holder's
//! reckoning (clocks of the two machines are not compared, only durations
//! on each).

use std::time::{Duration, Instant};

/// The most bytes of a holder id.
pub const MAX_HOLDER_BYTES: usize = 128;

/// What a node does about a lease key, given what the bucket holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AcquireAction {
    /// No one holds it: create the key.
    Create,
    /// The key names this holder (a write of ours whose answer was lost):
    /// take it back with an update at that revision.
    Resume {
        /// The key's revision.
        revision: u64,
    },
    /// Another holder has it.
    HeldBy {
        /// Its id, as stored.
        holder: String,
    },
}

/// The decision for holder `me` when the lease key holds `current`
/// (holder id and revision; `None` when absent or deleted).
pub fn acquire_action(current: Option<(&str, u64)>, me: &str) -> AcquireAction {
    match current {
        None => AcquireAction::Create,
        Some((holder, revision)) if holder == me => AcquireAction::Resume { revision },
        Some((holder, _)) => AcquireAction::HeldBy { holder: holder.to_string() },
    }
}

/// Where a held lease stands on the holder's own clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LeaseCheck {
    /// Held; the next renewal is due in this long.
    Held {
        /// Time until a third of the lifetime has passed.
        renew_in: Duration,
    },
    /// Held, and a renewal is due.
    RenewNow,
    /// Nine tenths of the lifetime passed without a successful renewal: the
    /// server may hand it to another node soon, so the holder stops acting
    /// as holder now. (The tenth is the margin for two clocks running at
    /// slightly different rates.)
    Lapsed,
}

/// Where a lease last written at `written` (before its write was sent)
/// with lifetime `ttl` stands at `now`. Renewals are due every third of the
/// lifetime, so two may fail before it lapses.
pub fn check(written: Instant, now: Instant, ttl: Duration) -> LeaseCheck {
    let elapsed = now.saturating_duration_since(written);
    if elapsed >= ttl.mul_f64(0.9) {
        LeaseCheck::Lapsed
    } else if elapsed >= ttl / 3 {
        LeaseCheck::RenewNow
    } else {
        LeaseCheck::Held { renew_in: ttl / 3 - elapsed }
    }
}

/// Why a holder id cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HolderError {
    /// Empty, longer than [`MAX_HOLDER_BYTES`], or holding other
    /// characters than `a-z A-Z 0-9 . _ - :`.
    #[error("holder id must be 1 to {MAX_HOLDER_BYTES} of a-z A-Z 0-9 . _ - : ({len} bytes given)")]
    Invalid {
        /// Its length in bytes.
        len: usize,
    },
}

/// Checks a holder id (a node name with a process id, say `node-3:4711`).
pub fn check_holder(holder: &str) -> Result<(), HolderError> {
    let ok = !holder.is_empty()
        && holder.len() <= MAX_HOLDER_BYTES
        && holder.bytes().all(|b| b.is_ascii_alphanumeric() || b".-_:".contains(&b));
    if ok {
        Ok(())
    } else {
        Err(HolderError::Invalid { len: holder.len() })
    }
}

/// The holder id a lease key's value names, or `None` when the value is not
/// one (written by something else than cosma).
pub fn decode_holder(value: &[u8]) -> Option<&str> {
    let s = std::str::from_utf8(value).ok()?;
    check_holder(s).ok().map(|()| s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absent_key_is_created() {
        assert_eq!(acquire_action(None, "a:1"), AcquireAction::Create);
    }

    #[test]
    fn own_key_is_resumed_at_its_revision() {
        assert_eq!(acquire_action(Some(("a:1", 7)), "a:1"), AcquireAction::Resume { revision: 7 });
    }

    #[test]
    fn another_holder_keeps_it() {
        assert_eq!(acquire_action(Some(("b:2", 7)), "a:1"), AcquireAction::HeldBy { holder: "b:2".into() });
    }

    #[test]
    fn renewals_fall_due_every_third_and_lapse_at_nine_tenths() {
        let t0 = Instant::now();
        let ttl = Duration::from_millis(3000);
        let at = |ms| check(t0, t0 + Duration::from_millis(ms), ttl);
        assert_eq!(at(0), LeaseCheck::Held { renew_in: Duration::from_millis(1000) });
        assert_eq!(at(400), LeaseCheck::Held { renew_in: Duration::from_millis(600) });
        assert_eq!(at(999), LeaseCheck::Held { renew_in: Duration::from_millis(1) });
        assert_eq!(at(1000), LeaseCheck::RenewNow);
        assert_eq!(at(2699), LeaseCheck::RenewNow);
        assert_eq!(at(2700), LeaseCheck::Lapsed);
        assert_eq!(at(60_000), LeaseCheck::Lapsed);
    }

    #[test]
    fn a_clock_that_went_backwards_counts_as_no_time() {
        let t0 = Instant::now() + Duration::from_secs(5);
        assert_eq!(
            check(t0, t0 - Duration::from_secs(1), Duration::from_secs(3)),
            LeaseCheck::Held { renew_in: Duration::from_secs(1) }
        );
    }

    #[test]
    fn holder_ids_are_checked() {
        assert_eq!(check_holder("node-3.example:4711"), Ok(()));
        for bad in ["", "a b", "a/b", "ü"] {
            assert!(check_holder(bad).is_err(), "{bad:?}");
        }
        assert_eq!(check_holder(&"h".repeat(129)), Err(HolderError::Invalid { len: 129 }));
        assert_eq!(decode_holder(b"node-1:9"), Some("node-1:9"));
        assert_eq!(decode_holder(b"\xff\xfe"), None);
        assert_eq!(decode_holder(b"two words"), None);
    }
}
