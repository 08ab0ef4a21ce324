//! A message as bytes, for carrying it beyond this host's shared memory (the bridge, over Zenoh).
//!
//! The bytes are the payload's own `#[repr(C)]` layout, nothing added: the header's magic, layout
//! version and kind travel inside, so a receiver refuses another build's message (or another
//! byte order: the magic then reads backwards) by the same [`Message::validate`] as a message
//! from shared memory. Decoding checks the length first ([`MessageError::Size`]) and writes into
//! the receiver's own memory (a loaned sample), so nothing is allocated and nothing is used
//! before it validated.

use crate::messages::{
    ActionMsg, ExpertMsg, Message, MessageError, MessageHeader, StateMsg, TelemetryMsg, ThetaMsg, LAYOUT_VERSION,
    MESSAGE_MAGIC,
};

/// A payload whose bytes may be read and written as plain memory.
///
/// # Safety
/// The type is `#[repr(C)]`, made only of integers and floats (and arrays of them), without
/// padding: every byte is initialized and every bit pattern is a valid value. The layout tests
/// of [`crate::messages`] and `payloads_have_no_padding` below hold the five payloads to it.
pub unsafe trait Plain: Message {}

// SAFETY: repr(C) structs of u16/u32/u64/f64 fields and arrays; no padding (tested below).
unsafe impl Plain for StateMsg {}
// SAFETY: as above.
unsafe impl Plain for ActionMsg {}
// SAFETY: as above.
unsafe impl Plain for ExpertMsg {}
// SAFETY: as above.
unsafe impl Plain for ThetaMsg {}
// SAFETY: as above.
unsafe impl Plain for TelemetryMsg {}

/// The message's bytes (its whole layout, unused capacity included: zeros as published).
pub fn as_bytes<T: Plain>(msg: &T) -> &[u8] {
    // SAFETY: `Plain` guarantees every byte of T is initialized; the slice borrows `msg`.
    unsafe { core::slice::from_raw_parts((msg as *const T).cast::<u8>(), core::mem::size_of::<T>()) }
}

/// Overwrites `msg` with `bytes` if they are exactly a `T`. Checks the length only: validate the
/// result with [`Message::validate`] before any use. Allocation-free.
///
/// # Errors
/// [`MessageError::Size`]; `msg` is then unchanged.
pub fn decode_into<T: Plain>(bytes: &[u8], msg: &mut T) -> Result<(), MessageError> {
    let expected = core::mem::size_of::<T>();
    if bytes.len() != expected {
        return Err(MessageError::Size { what: T::WHAT, found: bytes.len(), expected });
    }
    // SAFETY: `Plain`: any bytes are a valid T; the lengths are equal and the regions distinct
    // (`msg` is borrowed mutably, `bytes` shared).
    unsafe { core::ptr::copy_nonoverlapping(bytes.as_ptr(), (msg as *mut T).cast::<u8>(), expected) };
    Ok(())
}

/// The header of bytes that are a `T` of this build (its size, magic, layout version and kind),
/// its contents unchecked: for a relay that must know which message it holds (a θ's version)
/// whether or not the message passes validation. None for bytes that are no `T` at all.
pub fn header_of<T: Plain>(bytes: &[u8]) -> Option<MessageHeader> {
    if bytes.len() != core::mem::size_of::<T>() || bytes.len() < core::mem::size_of::<MessageHeader>() {
        return None;
    }
    // SAFETY: every payload starts with its MessageHeader (tested below), a repr(C) struct of
    // integers without padding, so any bytes are a valid one; the read is unaligned-safe and
    // within `bytes`.
    let header = unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<MessageHeader>()) };
    (header.magic == MESSAGE_MAGIC && header.layout_version == LAYOUT_VERSION && header.kind == T::KIND)
        .then_some(header)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{kind, StateDims};
    use core::mem::size_of;

    #[test]
    fn payloads_have_no_padding() {
        use learner::limits::{MAX_DECISION, MAX_FEATURES, MAX_INPUTS, MAX_STATES};
        let header = 4 + 2 + 2 + 8 + 8 + 8;
        assert_eq!(size_of::<MessageHeader>(), header);
        assert_eq!(size_of::<StateMsg>(), header + 8 + 8 + 4 + 4 + 4 * 8 * MAX_STATES);
        assert_eq!(size_of::<ActionMsg>(), header + 4 * 8 + 4 + 4 + 8 * MAX_INPUTS);
        assert_eq!(size_of::<ExpertMsg>(), header + 2 * 8 + 4 + 4 + 8 * MAX_INPUTS);
        assert_eq!(
            size_of::<ThetaMsg>(),
            header + 8 + 4 + 4 + 8 * MAX_FEATURES * MAX_DECISION + 8 * MAX_DECISION * MAX_DECISION
        );
        assert_eq!(size_of::<TelemetryMsg>(), header + 10 * 8 + 2 * 4 * 8);
    }

    #[test]
    fn a_message_survives_its_bytes_and_is_validated_as_from_shared_memory() {
        let mut sent = StateMsg::zeroed();
        sent.fill(0.5, &[1.0, -2.0], &[0.0, 0.0], &[0.1], &[1.0]).unwrap();
        sent.header.sequence = 7;
        sent.header.publish_ns = 11;
        let mut got = StateMsg::zeroed();
        decode_into(as_bytes(&sent), &mut got).unwrap();
        assert_eq!(as_bytes(&got), as_bytes(&sent));
        assert_eq!((got.k(), got.x()), (7, &[1.0, -2.0][..]));
        got.validate(&StateDims { n: 2, ny: 1 }).unwrap();
        // A NaN that crossed is refused by the same validation.
        sent.x[1] = f64::NAN;
        decode_into(as_bytes(&sent), &mut got).unwrap();
        assert!(matches!(got.validate(&StateDims { n: 2, ny: 1 }), Err(MessageError::NonFinite { .. })));
    }

    fn header_read_back<T: Plain>(mut msg: T, set: impl Fn(&mut T, MessageHeader)) {
        let header = MessageHeader { sequence: 5, session: 6, publish_ns: 7, ..MessageHeader::new(T::KIND) };
        set(&mut msg, header);
        assert_eq!(header_of::<T>(as_bytes(&msg)), Some(header), "{}", T::WHAT);
    }

    #[test]
    fn the_header_of_each_payloads_bytes_is_read_back_and_bytes_of_another_kind_have_none() {
        header_read_back(StateMsg::zeroed(), |m, h| m.header = h);
        header_read_back(ActionMsg::zeroed(), |m, h| m.header = h);
        header_read_back(ExpertMsg::zeroed(), |m, h| m.header = h);
        header_read_back(ThetaMsg::zeroed(), |m, h| m.header = h);
        header_read_back(TelemetryMsg::zeroed(), |m, h| m.header = h);
        let theta = ThetaMsg { header: MessageHeader::new(kind::THETA), ..ThetaMsg::zeroed() };
        let bytes = as_bytes(&theta);
        assert_eq!(header_of::<ThetaMsg>(&bytes[1..]), None, "another size");
        let mut other_kind = bytes.to_vec();
        other_kind[6..8].copy_from_slice(&kind::STATE.to_le_bytes());
        assert_eq!(header_of::<ThetaMsg>(&other_kind), None, "another kind");
        let mut swapped = bytes.to_vec();
        swapped[..4].reverse();
        assert_eq!(header_of::<ThetaMsg>(&swapped), None, "another byte order");
    }

    #[test]
    fn bytes_of_another_size_layout_or_byte_order_are_refused() {
        let sent = StateMsg {
            header: MessageHeader { publish_ns: 1, ..MessageHeader::new(kind::STATE) },
            ..StateMsg::zeroed()
        };
        let bytes = as_bytes(&sent);
        let mut got = StateMsg::zeroed();
        got.header.sequence = 99;
        let short = decode_into(&bytes[..bytes.len() - 1], &mut got).unwrap_err();
        assert_eq!(short, MessageError::Size { what: "state", found: bytes.len() - 1, expected: bytes.len() });
        assert_eq!(got.k(), 99, "a refused decode leaves the message as it was");
        let action = ActionMsg::zeroed();
        assert!(matches!(decode_into(as_bytes(&action), &mut got), Err(MessageError::Size { .. })));
        // The same bytes from a big-endian host: the magic reads backwards.
        let mut swapped = bytes.to_vec();
        swapped[..4].reverse();
        decode_into(&swapped, &mut got).unwrap();
        assert!(matches!(got.validate(&StateDims { n: 0, ny: 0 }), Err(MessageError::BadMagic { .. })));
        let mut other = bytes.to_vec();
        other[4..6].copy_from_slice(&(LAYOUT_VERSION + 1).to_le_bytes());
        decode_into(&other, &mut got).unwrap();
        assert!(matches!(got.validate(&StateDims { n: 0, ny: 0 }), Err(MessageError::LayoutVersion { .. })));
    }
}
