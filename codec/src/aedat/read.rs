//! [`Aedat4Reader`]: the magic number, the IOHeader, then the packets one at a time (with the
//! [`EventReader`] view of their events).

use std::io::Read;
use std::ops::Range;

use panoptes_proto::Event;

use super::decode::{
    convert_events, decode_events, decode_frame, decode_imu, decode_triggers, decompress,
    event_records, events_view, normalise_in_place,
};
use super::fb::Table;
use super::xml::parse_description;
use super::{Compression, MAGIC, MAX_PACKET_BYTES, Packet, StreamInfo, StreamKind, bad, corrupt};
use crate::error::Unsupported;
use crate::{CodecError, EventReader, Geometry};

/// Reads exactly `buf.len()` bytes; `Ok(false)` on a clean end of file before the first byte.
fn read_full<R: Read>(r: &mut R, buf: &mut [u8], offset: u64) -> Result<bool, CodecError> {
    let mut filled = 0;
    while filled < buf.len() {
        match r.read(&mut buf[filled..]) {
            Ok(0) if filled == 0 => return Ok(false),
            Ok(0) => return Err(corrupt(offset, "truncated packet header")),
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(true)
}

/// Reads `len` bytes into `buf` (cleared) without trusting `len` for the allocation.
fn read_exact_into<R: Read>(
    r: &mut R,
    buf: &mut Vec<u8>,
    len: u64,
    offset: u64,
    what: &str,
) -> Result<(), CodecError> {
    buf.clear();
    if len > MAX_PACKET_BYTES {
        return Err(corrupt(
            offset,
            format!("{what} of {len} bytes is implausible"),
        ));
    }
    let got = r.take(len).read_to_end(buf)?;
    if got as u64 != len {
        return Err(corrupt(
            offset,
            format!("truncated {what}: {got} of {len} bytes"),
        ));
    }
    Ok(())
}

/// Reads an AEDAT 4.0 file packet by packet.
#[derive(Debug)]
pub struct Aedat4Reader<R: Read> {
    input: R,
    /// Bytes consumed from the input.
    offset: u64,
    pub(super) compression: Compression,
    data_table_position: Option<u64>,
    description: String,
    streams: Vec<StreamInfo>,
    geometry: Option<Geometry>,
    raw: Vec<u8>,
    /// The decompressed packet is `buf[..buf_len]` (`buf` only grows).
    pub(super) buf: Vec<u8>,
    pub(super) buf_len: usize,
    pub(super) pending: Vec<Event>,
    pub(super) pending_pos: usize,
    /// Byte range in `buf` of event records not yet returned by `read`.
    pub(super) unread: Range<usize>,
    pub(super) done: bool,
}

impl<R: Read> Aedat4Reader<R> {
    /// Reads the magic number and the IOHeader.
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] when the input is not AEDAT 4.0, [`CodecError::Unsupported`]
    /// for an unknown compression, [`CodecError::Io`] when reading fails.
    pub fn new(mut input: R) -> Result<Self, CodecError> {
        let mut magic = [0u8; 14];
        if !read_full(&mut input, &mut magic, 0)? || &magic != MAGIC {
            return Err(corrupt(0, "not an AEDAT 4.0 file (wrong magic number)"));
        }
        let mut len = [0u8; 4];
        if !read_full(&mut input, &mut len, 14)? {
            return Err(corrupt(14, "truncated header"));
        }
        let len = u64::from(u32::from_le_bytes(len));
        let mut header = Vec::new();
        read_exact_into(&mut input, &mut header, len, 18, "IOHeader")?;
        let root = Table::root(&header, b"IOHE").map_err(bad(18, "IOHeader"))?;
        let code = root.i32(0, 0).map_err(bad(18, "IOHeader"))?;
        let compression = Compression::from_code(code).ok_or(CodecError::Unsupported(
            Unsupported::Aedat4Compression { code },
        ))?;
        let dtp = root.i64(1, -1).map_err(bad(18, "IOHeader"))?;
        let description = root
            .string(2)
            .map_err(bad(18, "IOHeader"))?
            .unwrap_or_default();
        let streams = parse_description(description).map_err(|e| {
            // The description is a slice of `header`, which starts at byte 18.
            let start = description
                .as_ptr()
                .addr()
                .saturating_sub(header.as_ptr().addr());
            corrupt(
                18 + (start + e.at) as u64,
                format!("IOHeader XML description: {}", e.error),
            )
        })?;
        let description = description.to_owned();
        if streams.is_empty() {
            return Err(corrupt(18, "the IOHeader describes no stream"));
        }
        let sized = |k: &StreamKind| {
            streams
                .iter()
                .find(|s| &s.kind == k && s.width > 0 && s.height > 0)
                .map(|s| Geometry {
                    width: s.width,
                    height: s.height,
                })
        };
        let geometry = sized(&StreamKind::Events).or_else(|| sized(&StreamKind::Frames));
        Ok(Aedat4Reader {
            input,
            offset: 18 + len,
            compression,
            data_table_position: u64::try_from(dtp).ok(),
            description,
            streams,
            geometry,
            raw: Vec::new(),
            buf: Vec::new(),
            buf_len: 0,
            pending: Vec::new(),
            pending_pos: 0,
            unread: 0..0,
            done: false,
        })
    }

    /// The streams the description declares.
    #[must_use]
    pub fn streams(&self) -> &[StreamInfo] {
        &self.streams
    }

    /// The packets' compression.
    #[must_use]
    pub fn compression(&self) -> Compression {
        self.compression
    }

    /// The byte position of the file data table, when the file has one.
    #[must_use]
    pub fn data_table_position(&self) -> Option<u64> {
        self.data_table_position
    }

    /// The XML description (IOHeader `infoNode`).
    #[must_use]
    pub fn description(&self) -> &str {
        &self.description
    }

    pub(super) fn kind_of(&self, stream: i32) -> Option<&StreamKind> {
        self.streams
            .iter()
            .find(|s| s.id == stream)
            .map(|s| &s.kind)
    }

    /// Reads the next packet and decompresses it into `self.buf`. Returns its stream id and
    /// the offset of its header, `None` at the end.
    fn next_raw(&mut self) -> Result<Option<(i32, u64)>, CodecError> {
        let mut raw = std::mem::take(&mut self.raw);
        let read = self.read_packet(&mut raw);
        self.raw = raw;
        let Some((stream, at)) = read? else {
            return Ok(None);
        };
        self.done = true;
        self.buf_len = decompress(self.compression, &self.raw, &mut self.buf, at)?;
        self.done = false;
        Ok(Some((stream, at)))
    }

    /// Reads the next packet's compressed bytes into `raw` and checks its header. Returns its
    /// stream id and the offset of its header, `None` at the end.
    pub(super) fn read_packet(
        &mut self,
        raw: &mut Vec<u8>,
    ) -> Result<Option<(i32, u64)>, CodecError> {
        if self.done {
            return Ok(None);
        }
        if self.data_table_position == Some(self.offset) {
            self.done = true;
            return Ok(None);
        }
        let at = self.offset;
        let mut header = [0u8; 8];
        if !read_full(&mut self.input, &mut header, at)? {
            self.done = true;
            return Ok(None);
        }
        let stream = i32::from_le_bytes([header[0], header[1], header[2], header[3]]);
        let size = i32::from_le_bytes([header[4], header[5], header[6], header[7]]);
        let size =
            u64::try_from(size).map_err(|_| corrupt(at, format!("negative packet size {size}")))?;
        // Any failure from here on ends the stream: the reader cannot resynchronise.
        self.done = true;
        read_exact_into(&mut self.input, raw, size, at, "packet")?;
        self.offset = at + 8 + size;
        if let Some(dtp) = self.data_table_position
            && self.offset > dtp
        {
            return Err(corrupt(at, "packet overlaps the file data table"));
        }
        if self.kind_of(stream).is_none() {
            return Err(corrupt(at, format!("packet of undeclared stream {stream}")));
        }
        self.done = false;
        Ok(Some((stream, at)))
    }

    /// The next packet of any stream, `None` at the end of the packets.
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] for a truncated or malformed packet (the reader then stops),
    /// [`CodecError::Io`] when reading fails.
    pub fn next_packet(&mut self) -> Result<Option<Packet>, CodecError> {
        if !self.unread.is_empty() {
            // Keep the events `read` has not returned yet: the next packet reuses `self.buf`.
            let unread = std::mem::take(&mut self.unread);
            convert_events(&self.buf[..self.buf_len][unread], &mut self.pending);
        }
        let Some((stream, at)) = self.next_raw()? else {
            return Ok(None);
        };
        let kind = self.kind_of(stream).cloned();
        let result = match kind {
            Some(StreamKind::Events) => {
                let mut events = Vec::new();
                decode_events(&self.buf[..self.buf_len], at, &mut events)
                    .map(|()| Packet::Events { stream, events })
            }
            Some(StreamKind::Frames) => decode_frame(&self.buf[..self.buf_len], at)
                .map(|frame| Packet::Frame { stream, frame }),
            Some(StreamKind::Imu) => decode_imu(&self.buf[..self.buf_len], at)
                .map(|samples| Packet::Imu { stream, samples }),
            Some(StreamKind::Triggers) => decode_triggers(&self.buf[..self.buf_len], at)
                .map(|triggers| Packet::Triggers { stream, triggers }),
            Some(StreamKind::Other(_)) | None => Ok(Packet::Other { stream }),
        };
        if result.is_err() {
            self.done = true;
        }
        result.map(Some)
    }

    /// Reads packets until the next events packet and points `self.unread` at its event
    /// records. Returns false at the end.
    pub(super) fn next_events(&mut self) -> Result<bool, CodecError> {
        loop {
            let Some((stream, at)) = self.next_raw()? else {
                return Ok(false);
            };
            if self.kind_of(stream) == Some(&StreamKind::Events) {
                match event_records(&self.buf[..self.buf_len], at) {
                    Ok(range) => self.unread = range,
                    Err(e) => {
                        self.done = true;
                        return Err(e);
                    }
                }
                return Ok(true);
            }
        }
    }
}

impl<R: Read> EventReader for Aedat4Reader<R> {
    fn geometry(&self) -> Option<Geometry> {
        self.geometry
    }

    fn read(&mut self, out: &mut Vec<Event>, max: usize) -> Result<usize, CodecError> {
        let mut appended = 0;
        while appended < max {
            if self.pending_pos < self.pending.len() {
                let n = (self.pending.len() - self.pending_pos).min(max - appended);
                out.extend_from_slice(&self.pending[self.pending_pos..self.pending_pos + n]);
                self.pending_pos += n;
                appended += n;
                continue;
            }
            if !self.unread.is_empty() {
                // Convert straight from the decompressed packet, only what fits.
                let n = (self.unread.len() / 16).min(max - appended);
                let end = self.unread.start + n * 16;
                let records = &mut self.buf[..self.buf_len][self.unread.start..end];
                if normalise_in_place(records)
                    && let Some(events) = events_view(records)
                {
                    out.extend_from_slice(events);
                } else {
                    out.reserve(n);
                    convert_events(records, out);
                }
                self.unread.start = end;
                appended += n;
                continue;
            }
            self.pending.clear();
            self.pending_pos = 0;
            if !self.next_events()? {
                break;
            }
        }
        Ok(appended)
    }

    fn next_batch<'a>(
        &'a mut self,
        scratch: &'a mut Vec<Event>,
    ) -> Result<&'a [Event], CodecError> {
        if self.pending_pos < self.pending.len() {
            let batch = &self.pending[self.pending_pos..];
            self.pending_pos = self.pending.len();
            return Ok(batch);
        }
        // At most BATCH_EVENTS of the packet at a time, normalised just before the caller
        // reads them (still in cache).
        let mut n = (self.unread.len() / 16).min(crate::BATCH_EVENTS);
        while n == 0 {
            self.unread = 0..0;
            self.pending.clear();
            self.pending_pos = 0;
            if !self.next_events()? {
                return Ok(&[]);
            }
            n = (self.unread.len() / 16).min(crate::BATCH_EVENTS);
        }
        let start = self.unread.start;
        let end = start + n * 16;
        self.unread.start = end;
        let records = &mut self.buf[..self.buf_len][start..end];
        if normalise_in_place(records) {
            let records: &'a [u8] = records;
            if let Some(events) = events_view(records) {
                return Ok(events);
            }
            scratch.clear();
            convert_events(records, scratch);
            return Ok(scratch);
        }
        scratch.clear();
        convert_events(records, scratch);
        Ok(scratch)
    }
}
