//! The one encode/decode pair of the bus (bincode 2 through serde).
//!
//! Wire format: a bincode varint schema version, then the message. Decoding refuses oversized input, a
//! different schema version, malformed bodies and trailing bytes, each with its own error; it never panics.
//! The `bincode` 1.x line is unmaintained (RUSTSEC-2025-0141) and 3.0.0 is a tombstone, so this is the only
//! place that names bincode 2: swapping the codec means changing this file.

use crate::messages::*;
use serde::{de::DeserializeOwned, Serialize};

/// Bumped whenever any message type changes shape; peers of another version are refused, not misread.
pub const SCHEMA_VERSION: u16 = 6;

/// Largest message accepted by [`decode`]; bigger payloads are refused before any parsing.
pub const MAX_MESSAGE_BYTES: usize = 1 << 20;

/// A message type that may travel on the bus.
pub trait WireMessage: Serialize + DeserializeOwned {
    /// Short type name, used in the zenoh encoding string.
    const NAME: &'static str;

    /// The zenoh encoding attached to every sample of this type: `application/x-bincode;d2a.<Name>.v<N>`.
    fn encoding() -> String {
        format!("application/x-bincode;d2a.{}.v{}", Self::NAME, SCHEMA_VERSION)
    }
}

macro_rules! wire {
    ($($t:ident),* $(,)?) => {
        $(impl WireMessage for $t { const NAME: &'static str = stringify!($t); })*

        /// Decodes a sample of any known type, by its encoding string, into JSON (for taps and logs).
        pub fn decode_to_json(encoding: &str, bytes: &[u8]) -> Result<serde_json::Value, DecodeError> {
            let name = type_name_of(encoding).ok_or_else(|| DecodeError::UnknownEncoding(encoding.to_owned()))?;
            match name {
                $(stringify!($t) => to_json(&decode::<$t>(bytes)?),)*
                other => Err(DecodeError::UnknownEncoding(other.to_owned())),
            }
        }
    };
}

wire!(Turn, Action, Departure, StepEvents, AgentState, StatusReply, TurnReply, HistoryReply, JoinRequest, JoinReply);

fn to_json<T: Serialize>(value: &T) -> Result<serde_json::Value, DecodeError> {
    serde_json::to_value(value).map_err(|e| DecodeError::Malformed(e.to_string()))
}

/// The message type named in an encoding string such as `application/x-bincode;d2a.Turn.v1`.
fn type_name_of(encoding: &str) -> Option<&str> {
    let rest = encoding.split_once(";d2a.")?.1;
    Some(rest.rsplit_once(".v").map_or(rest, |(name, _)| name))
}

/// Why bytes off the bus could not be turned into a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The payload is larger than [`MAX_MESSAGE_BYTES`].
    #[error("message of {size} bytes exceeds the {limit}-byte limit")]
    TooLarge {
        /// The payload size.
        size: usize,
        /// The limit in force.
        limit: usize,
    },
    /// The sender speaks another schema version.
    #[error("schema version {found} is not the supported version {expected}")]
    WrongVersion {
        /// Version in the message.
        found: u16,
        /// Version this build speaks.
        expected: u16,
    },
    /// The bytes are not a valid message of the expected type.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// The message decoded but bytes were left over: a framing or type mix-up.
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
    /// The encoding string names no known message type.
    #[error("unknown encoding {0:?}")]
    UnknownEncoding(String),
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Encodes a message with the current schema version.
pub fn encode<T: WireMessage>(message: &T) -> Vec<u8> {
    let mut out = bincode::serde::encode_to_vec(SCHEMA_VERSION, config()).expect("encoding a u16 cannot fail");
    // Our message types hold only strings, numbers, options and vectors: serialisation cannot fail.
    out.extend(bincode::serde::encode_to_vec(message, config()).expect("message types are always encodable"));
    out
}

/// Decodes a message, checking size, schema version and that every byte was consumed.
pub fn decode<T: WireMessage>(bytes: &[u8]) -> Result<T, DecodeError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::TooLarge { size: bytes.len(), limit: MAX_MESSAGE_BYTES });
    }
    let (found, used): (u16, usize) =
        bincode::serde::decode_from_slice(bytes, config()).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if found != SCHEMA_VERSION {
        return Err(DecodeError::WrongVersion { found, expected: SCHEMA_VERSION });
    }
    let body = &bytes[used..];
    let (message, read): (T, usize) =
        bincode::serde::decode_from_slice(body, config()).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if read != body.len() {
        return Err(DecodeError::TrailingBytes(body.len() - read));
    }
    Ok(message)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoding_names_the_type_and_version() {
        assert_eq!(Turn::encoding(), "application/x-bincode;d2a.Turn.v6");
        assert_eq!(type_name_of(&Turn::encoding()), Some("Turn"));
        assert_eq!(type_name_of("text/plain"), None);
    }
}
