//! What every fuzz target checks, so the targets stay one line each.
//!
//! A panic anywhere here is a finding: the code under test reads bytes from the bus, a file or a user, and
//! must answer bad input with a typed error.

use bus_schema::{decode, decode_to_json, encode, WireMessage};

/// Decodes `data` as `T` the way a participant does, and when it decodes, checks what a decoded message
/// must satisfy: re-encoding it gives bytes that decode again to the same bytes (a journaled or forwarded
/// message is not changed by the trip), and the tap's JSON decoder agrees that it decodes.
pub fn message<T: WireMessage>(data: &[u8]) -> Option<T> {
    let decoded = decode::<T>(data);
    let json = decode_to_json(&T::encoding(), data);
    assert_eq!(decoded.is_ok(), json.is_ok(), "decode and decode_to_json disagree");
    let message = decoded.ok()?;
    let bytes = encode(&message);
    let again = decode::<T>(&bytes).expect("an encoded message decodes");
    assert_eq!(encode(&again), bytes, "re-encoding is stable");
    Some(message)
}

/// The frame layout of `journal` (its module documentation is the contract): magic `D2J2`, the format
/// version (u16 LE), the payload length (u32 LE), the CRC-32 of version and payload (u32 LE), the payload.
/// With it a target builds intact frames around fuzzed payloads, which random bytes would almost never be.
pub fn journal_frame(format: u16, payload: &[u8]) -> Vec<u8> {
    let mut crc = crc32fast::Hasher::new();
    crc.update(&format.to_le_bytes());
    crc.update(payload);
    let mut out = b"D2J2".to_vec();
    out.extend_from_slice(&format.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&crc.finalize().to_le_bytes());
    out.extend_from_slice(payload);
    out
}
