//! CDR (XCDR1, little-endian) as ROS 2 serialises messages: a 4-byte encapsulation header
//! `00 01 00 00` (CDR_LE, no options), then the fields in order, each primitive aligned to its
//! own size (at most 8) counted from the end of that header; strings as a `u32` length that
//! includes the terminating NUL, the bytes, the NUL; sequences as a `u32` element count and the
//! elements; fixed arrays without a count.
//!
//! ```
//! use panoptes_ros2::cdr::{CdrReader, CdrWriter};
//!
//! let mut buf = Vec::new();
//! let mut w = CdrWriter::new(&mut buf);
//! w.u8(7);
//! w.u32(1); // aligned to 4 after the header: 3 bytes of padding
//! w.string("ab");
//! assert_eq!(buf, [0, 1, 0, 0, 7, 0, 0, 0, 1, 0, 0, 0, 3, 0, 0, 0, b'a', b'b', 0]);
//!
//! let mut r = CdrReader::new(&buf)?;
//! assert_eq!((r.u8()?, r.u32()?, r.string()?), (7, 1, "ab"));
//! # Ok::<(), panoptes_ros2::DecodeError>(())
//! ```

use crate::DecodeError;

/// The encapsulation header of little-endian plain CDR (`CDR_LE`).
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Bytes of the encapsulation header; alignment is counted from here.
const ORIGIN: usize = ENCAPSULATION_LE.len();

/// Writes one message into a caller's buffer (cleared first, so a reused buffer allocates only
/// while it grows).
#[derive(Debug)]
pub struct CdrWriter<'a> {
    buf: &'a mut Vec<u8>,
}

impl<'a> CdrWriter<'a> {
    /// Clears `buf` and writes the encapsulation header.
    pub fn new(buf: &'a mut Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&ENCAPSULATION_LE);
        CdrWriter { buf }
    }

    /// Bytes written so far, header included.
    #[must_use]
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    /// Always false: the header is written at construction.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    /// Pads with zeros to a multiple of `n` bytes from the end of the header.
    pub fn align(&mut self, n: usize) {
        let rem = (self.buf.len() - ORIGIN) % n;
        if rem != 0 {
            self.buf.resize(self.buf.len() + n - rem, 0);
        }
    }

    /// A `uint8`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A `bool` (one byte, 0 or 1).
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    /// A `uint16`.
    pub fn u16(&mut self, v: u16) {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `uint64`.
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence or array length (`u32`).
    ///
    /// # Panics
    /// When `n` exceeds `u32::MAX` (no ROS message can hold that).
    pub fn len_u32(&mut self, n: usize) {
        let n = u32::try_from(n).unwrap_or_else(|_| panic!("CDR sequence of {n} elements"));
        self.u32(n);
    }

    /// A `string`: length with the NUL, bytes, NUL.
    pub fn string(&mut self, s: &str) {
        self.len_u32(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A `uint8[]`: count and bytes.
    pub fn bytes(&mut self, b: &[u8]) {
        self.len_u32(b.len());
        self.buf.extend_from_slice(b);
    }

    /// A `uint8[]` of `n` bytes whose content the caller writes into the returned slice (for
    /// conversions that produce the bytes in place, without a second buffer).
    pub fn bytes_in_place(&mut self, n: usize) -> &mut [u8] {
        self.len_u32(n);
        let start = self.buf.len();
        self.buf.resize(start + n, 0);
        &mut self.buf[start..]
    }

    /// A `uint8[]` whose bytes `f` appends to the buffer; the count is patched in afterwards
    /// (for encoders that write a variable number of bytes in place). On an error of `f` the
    /// message is incomplete: clear it.
    ///
    /// # Errors
    /// `f`'s.
    ///
    /// # Panics
    /// When `f` appends more than `u32::MAX` bytes or truncates the buffer before its start.
    pub fn bytes_appended<E>(
        &mut self,
        f: impl FnOnce(&mut Vec<u8>) -> Result<(), E>,
    ) -> Result<(), E> {
        self.align(4);
        let at = self.buf.len();
        self.buf.extend_from_slice(&[0; 4]);
        let result = f(self.buf);
        let n = self.buf.len() - at - 4;
        let n = u32::try_from(n).unwrap_or_else(|_| panic!("CDR sequence of {n} bytes"));
        self.buf[at..at + 4].copy_from_slice(&n.to_le_bytes());
        result
    }

    /// A `float64[]`: count and values.
    pub fn f64_seq(&mut self, v: &[f64]) {
        self.len_u32(v.len());
        self.f64_array(v);
    }

    /// A fixed `float64[N]` (no count).
    pub fn f64_array(&mut self, v: &[f64]) {
        if !v.is_empty() {
            self.align(8);
        }
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }
}

/// Reads one message, borrowing strings and byte sequences from the input.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header (little-endian plain CDR only).
    ///
    /// # Errors
    /// [`DecodeError::Truncated`] for fewer than 4 bytes, [`DecodeError::Encapsulation`] for
    /// any other representation (big-endian, XCDR2, ...).
    pub fn new(data: &'a [u8]) -> Result<Self, DecodeError> {
        let Some(head) = data.get(..ORIGIN) else {
            return Err(DecodeError::Truncated {
                offset: 0,
                needed: ORIGIN,
            });
        };
        if head[..2] != ENCAPSULATION_LE[..2] {
            return Err(DecodeError::Encapsulation {
                found: [head[0], head[1]],
            });
        }
        Ok(CdrReader { data, pos: ORIGIN })
    }

    /// Offset of the next byte, from the start of the input.
    #[must_use]
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes not read yet.
    #[must_use]
    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or(DecodeError::Truncated {
                offset: self.pos,
                needed: n,
            })?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let mut a = [0; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    /// Skips the padding up to a multiple of `n` bytes from the end of the header.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`] when the input ends inside the padding.
    pub fn align(&mut self, n: usize) -> Result<(), DecodeError> {
        let rem = (self.pos - ORIGIN) % n;
        if rem != 0 {
            self.take(n - rem)?;
        }
        Ok(())
    }

    /// A `uint8`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.take(1)?[0])
    }

    /// A `bool`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`]; [`DecodeError::Bool`] for a byte other than 0 or 1.
    pub fn bool(&mut self) -> Result<bool, DecodeError> {
        let offset = self.pos;
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(DecodeError::Bool { offset, value }),
        }
    }

    /// A `uint16`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn u16(&mut self) -> Result<u16, DecodeError> {
        self.align(2)?;
        Ok(u16::from_le_bytes(self.array()?))
    }

    /// A `uint32`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn u32(&mut self) -> Result<u32, DecodeError> {
        self.align(4)?;
        Ok(u32::from_le_bytes(self.array()?))
    }

    /// An `int32`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn i32(&mut self) -> Result<i32, DecodeError> {
        self.align(4)?;
        Ok(i32::from_le_bytes(self.array()?))
    }

    /// A `uint64`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn u64(&mut self) -> Result<u64, DecodeError> {
        self.align(8)?;
        Ok(u64::from_le_bytes(self.array()?))
    }

    /// A `float32`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn f32(&mut self) -> Result<f32, DecodeError> {
        self.align(4)?;
        Ok(f32::from_le_bytes(self.array()?))
    }

    /// A `float64`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn f64(&mut self) -> Result<f64, DecodeError> {
        self.align(8)?;
        Ok(f64::from_le_bytes(self.array()?))
    }

    /// A `string`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`]; [`DecodeError::String`] for a zero length, a missing NUL
    /// or bytes that are not UTF-8.
    pub fn string(&mut self) -> Result<&'a str, DecodeError> {
        let n = self.u32()? as usize;
        let offset = self.pos;
        let b = self.take(n)?;
        match b.split_last() {
            Some((0, text)) => {
                core::str::from_utf8(text).map_err(|_| DecodeError::String { offset })
            }
            _ => Err(DecodeError::String { offset }),
        }
    }

    /// A `uint8[]`, borrowed.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn bytes(&mut self) -> Result<&'a [u8], DecodeError> {
        let n = self.u32()? as usize;
        self.take(n)
    }

    /// A `float64[]`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`] (also for a count larger than the input could hold).
    pub fn f64_seq(&mut self) -> Result<Vec<f64>, DecodeError> {
        let n = self.u32()? as usize;
        if n.saturating_mul(8) > self.remaining() {
            return Err(DecodeError::Truncated {
                offset: self.pos,
                needed: n.saturating_mul(8),
            });
        }
        (0..n).map(|_| self.f64()).collect()
    }

    /// A fixed `float64[N]`.
    ///
    /// # Errors
    /// [`DecodeError::Truncated`].
    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], DecodeError> {
        let mut a = [0.0; N];
        for x in &mut a {
            *x = self.f64()?;
        }
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut buf = Vec::new();
        let mut w = CdrWriter::new(&mut buf);
        w.u8(1);
        w.u64(2); // offset 1 from the origin -> 7 bytes of padding
        w.u8(3);
        w.u16(4); // 1 byte of padding
        w.f64_array(&[]);
        w.bool(true);
        w.f64_seq(&[0.5]); // count at 4-aligned, value at 8-aligned
        let mut want = vec![0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0];
        want.extend_from_slice(&2u64.to_le_bytes());
        want.extend_from_slice(&[3, 0, 4, 0, 1, 0, 0, 0]);
        want.extend_from_slice(&1u32.to_le_bytes());
        want.extend_from_slice(&[0; 4]);
        want.extend_from_slice(&0.5f64.to_le_bytes());
        assert_eq!(buf, want);

        let mut r = CdrReader::new(&buf).expect("header");
        assert_eq!(r.u8(), Ok(1));
        assert_eq!(r.u64(), Ok(2));
        assert_eq!(r.u8(), Ok(3));
        assert_eq!(r.u16(), Ok(4));
        assert_eq!(r.bool(), Ok(true));
        assert_eq!(r.f64_seq(), Ok(vec![0.5]));
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        assert_eq!(
            CdrReader::new(&[0, 1]).map(|_| ()),
            Err(DecodeError::Truncated {
                offset: 0,
                needed: 4
            })
        );
        assert_eq!(
            CdrReader::new(&[0, 0, 0, 0]).map(|_| ()),
            Err(DecodeError::Encapsulation { found: [0, 0] })
        );
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b']).expect("header");
        assert_eq!(r.string(), Err(DecodeError::String { offset: 8 }));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0xFF, 0xFF, 0xFF, 0xFF]).expect("header");
        assert!(matches!(r.bytes(), Err(DecodeError::Truncated { .. })));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0xFF, 0xFF, 0xFF, 0xFF]).expect("header");
        assert!(matches!(r.f64_seq(), Err(DecodeError::Truncated { .. })));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2]).expect("header");
        assert_eq!(
            r.bool(),
            Err(DecodeError::Bool {
                offset: 4,
                value: 2
            })
        );
    }
}
