//! A message as bytes and back: its `repr(C)` layout itself, for flight records and bridges.
//! Every field is plain data (`bytemuck::Pod`: no padding, any bit pattern valid), so the bytes
//! are exact, NaN payloads included, and any byte string of the right length decodes. The
//! layout is the build's: a reader checks [`LAYOUT_VERSION`] and the message's size.

use crate::header::Message;
use bytemuck::Pod;

/// Bumped with any change of a message's fields (order, type, meaning).
pub const LAYOUT_VERSION: u32 = 1;

/// A byte string that is not a message of the expected type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{got} bytes: not a {topic} message ({expected} bytes)")]
pub struct WireError {
    pub topic: &'static str,
    pub got: usize,
    pub expected: usize,
}

/// The message's bytes, as it lies in shared memory.
pub fn bytes_of<M: Message + Pod>(m: &M) -> &[u8] {
    bytemuck::bytes_of(m)
}

/// The message these bytes are (any alignment).
pub fn from_bytes<M: Message + Pod>(bytes: &[u8]) -> Result<M, WireError> {
    bytemuck::try_pod_read_unaligned(bytes).map_err(|_| WireError {
        topic: M::TOPIC.suffix(),
        got: bytes.len(),
        expected: std::mem::size_of::<M>(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Header, ImuSample};

    #[test]
    fn a_message_round_trips_bit_for_bit_and_a_wrong_length_is_refused() {
        let m = ImuSample {
            header: Header::new(7, 3, 11, 12),
            gyro: [f64::NAN, -0.0, 1e-300],
            accel: [1.0, 2.0, 3.0],
            mag: [0.5, 0.0, 0.866],
        };
        let b = bytes_of(&m).to_vec();
        assert_eq!(b.len(), std::mem::size_of::<ImuSample>());
        let back: ImuSample = from_bytes(&b).expect("decodes");
        assert_eq!(bytes_of(&back), &b[..]);
        let e = from_bytes::<ImuSample>(&b[1..]).unwrap_err();
        assert_eq!((e.got, e.expected), (b.len() - 1, b.len()));
        // Unaligned input decodes too.
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&b);
        let back: ImuSample = from_bytes(&shifted[1..]).expect("unaligned");
        assert_eq!(bytes_of(&back), &b[..]);
    }
}
