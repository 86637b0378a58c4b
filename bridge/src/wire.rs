//! The bytes on the network: a sample is its `#[repr(C)]` header followed by its payload
//! elements, byte for byte as they lie in shared memory on a little-endian host.
//!
//! Written field by field in little-endian order (no `unsafe` casts): the wire types have no
//! padding (their layout tests in `panoptes-proto` prove it), so this is exactly their
//! in-memory representation on x86-64 and aarch64, and a big-endian host still reads it right.
//!
//! ```
//! use panoptes_bridge::wire::{self, Wire};
//! use panoptes_proto::{Event, EventPacketHeader};
//! let header = EventPacketHeader { seq: 7, count: 1, ..EventPacketHeader::default() };
//! let mut bytes = Vec::new();
//! wire::encode(&header, &[Event::new(5, 1, 2, 1)], &mut bytes);
//! assert_eq!(bytes.len(), size_of::<EventPacketHeader>() + 16);
//! let (h, n) = wire::decode_header::<EventPacketHeader, Event>(&bytes).expect("valid");
//! assert_eq!((h.seq, n), (7, 1));
//! ```

use panoptes_proto::{
    Event, EventPacketHeader, FrameHeader, ImuSample, RawPacketHeader, Stream, Trigger,
};

/// A type with a fixed little-endian wire form of exactly `size_of::<Self>()` bytes.
pub trait Wire: Copy + Default {
    /// Bytes on the wire.
    const SIZE: usize;
    /// Writes `SIZE` bytes at the start of `out` (which is at least that long).
    fn put(&self, out: &mut [u8]);
    /// Reads a value from the first `SIZE` bytes of `b` (at least that long).
    fn get(b: &[u8]) -> Self;
    /// Writes a slice of values (`out` is `SIZE * values.len()` bytes).
    fn put_slice(values: &[Self], out: &mut [u8]) {
        for (v, chunk) in values.iter().zip(out.chunks_exact_mut(Self::SIZE)) {
            v.put(chunk);
        }
    }
    /// Reads `out.len()` values from `b` (`SIZE * out.len()` bytes).
    fn get_slice(b: &[u8], out: &mut [Self]) {
        for (v, chunk) in out.iter_mut().zip(b.chunks_exact(Self::SIZE)) {
            *v = Self::get(chunk);
        }
    }
}

macro_rules! scalar {
    ($($t:ty),*) => {$(
        impl Wire for $t {
            const SIZE: usize = size_of::<$t>();
            fn put(&self, out: &mut [u8]) {
                out[..Self::SIZE].copy_from_slice(&self.to_le_bytes());
            }
            fn get(b: &[u8]) -> Self {
                let mut a = [0u8; size_of::<$t>()];
                a.copy_from_slice(&b[..Self::SIZE]);
                <$t>::from_le_bytes(a)
            }
        }
    )*};
}
scalar!(u16, u32, u64, i64, f32);

impl Wire for u8 {
    const SIZE: usize = 1;
    fn put(&self, out: &mut [u8]) {
        out[0] = *self;
    }
    fn get(b: &[u8]) -> Self {
        b[0]
    }
    fn put_slice(values: &[Self], out: &mut [u8]) {
        out.copy_from_slice(values);
    }
    fn get_slice(b: &[u8], out: &mut [Self]) {
        out.copy_from_slice(b);
    }
}

impl<T: Wire, const N: usize> Wire for [T; N]
where
    [T; N]: Default,
{
    const SIZE: usize = T::SIZE * N;
    fn put(&self, out: &mut [u8]) {
        T::put_slice(self, &mut out[..Self::SIZE]);
    }
    fn get(b: &[u8]) -> Self {
        let mut a = <[T; N]>::default();
        T::get_slice(&b[..Self::SIZE], &mut a);
        a
    }
}

macro_rules! record {
    ($t:ident { $($f:ident),* $(,)? }) => {
        impl Wire for $t {
            // The fields' sizes add up to this (no padding): `put`/`get` check it in debug
            // builds, the layout tests in every build.
            const SIZE: usize = size_of::<$t>();
            fn put(&self, out: &mut [u8]) {
                let mut at = 0;
                $(
                    self.$f.put(&mut out[at..]);
                    at += size_of_val(&self.$f);
                )*
                debug_assert_eq!(at, Self::SIZE);
            }
            fn get(b: &[u8]) -> Self {
                let mut v = $t::default();
                let mut at = 0;
                $(
                    v.$f = Wire::get(&b[at..]);
                    at += size_of_val(&v.$f);
                )*
                debug_assert_eq!(at, Self::SIZE);
                v
            }
        }
    };
}

record!(FrameHeader {
    seq,
    t_us,
    host_ns,
    payload_len,
    dropped_before,
    width,
    height,
    stride,
    pixel_format,
    exposure_us,
    flags,
    planes,
    reserved,
    t_end_us,
    t_host_ns,
    arrival_ns,
});
record!(EventPacketHeader {
    seq,
    count,
    t_first_us,
    t_last_us,
    host_ns,
    dropped_before,
    width,
    height,
    flags,
    reserved,
    t_host_ns,
    arrival_ns,
});
record!(RawPacketHeader {
    seq,
    host_ns,
    t_first_us,
    t_last_us,
    len,
    format,
    width,
    height,
    flags,
    t_host_ns,
    arrival_ns,
});
record!(Event { t, x, y, p, pad });
record!(ImuSample {
    t_us,
    accel_g,
    gyro_dps,
    temperature_c,
    reserved
});
record!(Trigger {
    t_us,
    channel,
    value
});

/// Bytes of a sample of `n` elements with header `H`.
#[must_use]
pub const fn message_len<H: Wire, E: Wire>(n: usize) -> usize {
    H::SIZE + n * E::SIZE
}

/// Writes `header` then `payload` into `out` (resized to fit; its capacity is reused).
pub fn encode<H: Wire, E: Wire>(header: &H, payload: &[E], out: &mut Vec<u8>) {
    out.resize(message_len::<H, E>(payload.len()), 0);
    header.put(&mut out[..H::SIZE]);
    E::put_slice(payload, &mut out[H::SIZE..]);
}

/// Why a received message is not a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Shorter than the header.
    #[error("{len} bytes: shorter than the {header}-byte header")]
    Short {
        /// Bytes received.
        len: usize,
        /// Header bytes.
        header: usize,
    },
    /// The payload is not a whole number of elements.
    #[error("{payload} payload bytes are not a whole number of {element}-byte elements")]
    Ragged {
        /// Payload bytes.
        payload: usize,
        /// Element bytes.
        element: usize,
    },
}

/// The header of a message and how many payload elements follow it.
///
/// # Errors
/// [`WireError`] when the bytes cannot be such a message.
pub fn decode_header<H: Wire, E: Wire>(bytes: &[u8]) -> Result<(H, usize), WireError> {
    if bytes.len() < H::SIZE {
        return Err(WireError::Short {
            len: bytes.len(),
            header: H::SIZE,
        });
    }
    let payload = bytes.len() - H::SIZE;
    if !payload.is_multiple_of(E::SIZE) {
        return Err(WireError::Ragged {
            payload,
            element: E::SIZE,
        });
    }
    Ok((H::get(bytes), payload / E::SIZE))
}

/// The header bytes of a stream's samples.
#[must_use]
pub const fn header_size(stream: Stream) -> usize {
    match stream {
        Stream::Frames => FrameHeader::SIZE,
        Stream::Raw => RawPacketHeader::SIZE,
        Stream::Events | Stream::Imu | Stream::Triggers => EventPacketHeader::SIZE,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_is_written() {
        // `put` walks the fields; their sizes must add up to the struct's (no padding).
        let mut b = vec![0u8; 256];
        Event::default().put(&mut b);
        ImuSample::default().put(&mut b);
        Trigger::default().put(&mut b);
        let _ = Event::get(&b);
        let _ = ImuSample::get(&b);
        let _ = Trigger::get(&b);
    }

    #[test]
    fn offsets_follow_the_layout_table() {
        // Every field of every header lands at the offset `panoptes-proto` exports.
        for layout in panoptes_proto::layout::all() {
            let mut probe = Vec::new();
            match layout.rust_name {
                "FrameHeader" => {
                    let h = FrameHeader {
                        seq: 1,
                        t_us: 2,
                        host_ns: 3,
                        payload_len: 4,
                        dropped_before: 5,
                        width: 6,
                        height: 7,
                        stride: 8,
                        pixel_format: 9,
                        exposure_us: 10,
                        flags: 11,
                        planes: 12,
                        reserved: 13,
                        t_end_us: 14,
                        t_host_ns: 15,
                        arrival_ns: 16,
                    };
                    encode::<FrameHeader, u8>(&h, &[], &mut probe);
                }
                "EventPacketHeader" => {
                    let h = EventPacketHeader {
                        seq: 1,
                        count: 2,
                        t_first_us: 3,
                        t_last_us: 4,
                        host_ns: 5,
                        dropped_before: 6,
                        width: 7,
                        height: 8,
                        flags: 9,
                        reserved: 10,
                        t_host_ns: 11,
                        arrival_ns: 12,
                    };
                    encode::<EventPacketHeader, u8>(&h, &[], &mut probe);
                }
                "RawPacketHeader" => {
                    let h = RawPacketHeader {
                        seq: 1,
                        host_ns: 2,
                        t_first_us: 3,
                        t_last_us: 4,
                        len: 5,
                        format: 6,
                        width: 7,
                        height: 8,
                        flags: 9,
                        t_host_ns: 10,
                        arrival_ns: 11,
                    };
                    encode::<RawPacketHeader, u8>(&h, &[], &mut probe);
                }
                _ => continue,
            }
            for (i, f) in layout.fields.iter().enumerate() {
                // Field i holds the value i + 1 in its first (little-endian) byte.
                assert_eq!(
                    probe[f.offset as usize],
                    (i + 1) as u8,
                    "{}.{}",
                    layout.rust_name,
                    f.name
                );
            }
        }
    }

    #[test]
    fn round_trips() {
        let events = [Event::new(-3, 640, 479, 1), Event::new(i64::MAX, 0, 1, 0)];
        let h = EventPacketHeader {
            seq: 9,
            count: 2,
            dropped_before: 4,
            ..Default::default()
        };
        let mut b = Vec::new();
        encode(&h, &events, &mut b);
        let (back, n) = decode_header::<EventPacketHeader, Event>(&b).expect("ok");
        assert_eq!((back, n), (h, 2));
        let mut out = [Event::default(); 2];
        Event::get_slice(&b[EventPacketHeader::SIZE..], &mut out);
        assert_eq!(out, events);
        assert_eq!(
            &b[EventPacketHeader::SIZE..EventPacketHeader::SIZE + 8],
            &(-3i64).to_le_bytes()
        );
        assert!(decode_header::<EventPacketHeader, Event>(&b[..10]).is_err());
        assert!(decode_header::<EventPacketHeader, Event>(&b[..b.len() - 1]).is_err());
    }
}
