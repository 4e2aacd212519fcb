//! Bincode framing shared by both control-plane directions.
//!
//! A control message on the wire is `bincode(protocol_version: u32)` followed by
//! `bincode(message)`, with bincode's standard config and a decode limit of
//! [`MAX_CONTROL_BYTES`]. The version comes first and is read alone, so a peer with another
//! version gets [`WireError::VersionMismatch`] naming both versions, not a garbled
//! decode error.

use serde::{de::DeserializeOwned, Serialize};

use crate::{WireError, PROTOCOL_VERSION};

/// Largest control message accepted (and the decode limit against hostile length prefixes).
pub const MAX_CONTROL_BYTES: usize = 4 << 20;

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_CONTROL_BYTES>()
}

pub(crate) fn encode<T: Serialize>(message: &T) -> Result<Vec<u8>, WireError> {
    bincode::serde::encode_to_vec((PROTOCOL_VERSION, message), config())
        .map_err(|e| WireError::Encode(e.to_string()))
}

pub(crate) fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, WireError> {
    if bytes.len() > MAX_CONTROL_BYTES {
        return Err(WireError::Decode(format!(
            "{} bytes exceed the limit of {MAX_CONTROL_BYTES}",
            bytes.len()
        )));
    }
    let (theirs, used): (u32, usize) = bincode::serde::decode_from_slice(bytes, config())
        .map_err(|e| WireError::Decode(format!("protocol version: {e}")))?;
    crate::check_version(theirs)?;
    let body = &bytes[used..];
    let (message, read): (T, usize) = bincode::serde::decode_from_slice(body, config())
        .map_err(|e| WireError::Decode(e.to_string()))?;
    if read != body.len() {
        return Err(WireError::Decode(format!(
            "{} trailing bytes",
            body.len() - read
        )));
    }
    Ok(message)
}
