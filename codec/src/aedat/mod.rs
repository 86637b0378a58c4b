//! iniVation AEDAT 4.0: events, frames, IMU samples and triggers; uncompressed, LZ4 and zstd.
//!
//! A file is the magic `#!AER-DAT4.0\r\n`, a size-prefixed `IOHE` flatbuffer (compression,
//! position of the file data table, an XML description of the streams), then packets
//! (`i32` stream id, `i32` size, a compressed size-prefixed flatbuffer each) and optionally the
//! file data table (an index of the packets) at the end.
//!
//! [`Aedat4Reader`] streams packet by packet with bounded memory (one packet in memory):
//! [`Aedat4Reader::next_packet`] gives every packet ([`Packet`]), the [`EventReader`] impl only
//! the events; [`Aedat4Reader::read_events_parallel`] reads the remaining events with the
//! decompression spread over worker threads (same events, order and errors, bounded memory).
//! Event records are normalised in place in the decompressed packet and used as [`Event`]s
//! (the file's record layout is ours), not converted one by one. [`Aedat4Writer`] writes
//! events, frames, IMU samples and triggers with LZ4 (or zstd, or no compression), the XML
//! description dv-processing and faery expect, and the file data table.
//!
//! ```
//! use panoptes_codec::aedat::{Aedat4Reader, Aedat4Writer, StreamKind};
//! use panoptes_codec::{Event, EventReader, EventWriter, Geometry};
//!
//! let geometry = Geometry { width: 640, height: 480 };
//! let mut file = std::io::Cursor::new(Vec::new());
//! let mut writer = Aedat4Writer::new(&mut file, geometry, &[StreamKind::Events])?;
//! writer.write(&[Event::new(10, 1, 2, 1), Event::new(12, 3, 4, 0)])?;
//! writer.finish()?;
//!
//! let mut reader = Aedat4Reader::new(std::io::Cursor::new(file.into_inner()))?;
//! assert_eq!(reader.geometry(), Some(geometry));
//! let mut events = Vec::new();
//! while reader.read(&mut events, 1 << 16)? > 0 {}
//! assert_eq!(events, [Event::new(10, 1, 2, 1), Event::new(12, 3, 4, 0)]);
//! # Ok::<(), panoptes_codec::CodecError>(())
//! ```

mod fb;

use std::io::{Read, Seek, SeekFrom, Write};
use std::ops::Range;

use panoptes_proto::{Event, ImuSample, Trigger, pixel_format};

use crate::{CodecError, EventReader, EventWriter, Geometry};
use fb::{Bad, Builder, Table};

/// The 14-byte magic number at the start of every AEDAT 4.0 file.
pub const MAGIC: &[u8; 14] = b"#!AER-DAT4.0\r\n";

/// Largest compressed packet or header accepted (a bit-flipped size fails fast).
const MAX_PACKET_BYTES: u64 = 1 << 30;
/// Largest decompressed packet accepted (against decompression bombs).
const MAX_DECOMPRESSED_BYTES: u64 = 1 << 31;
/// Events per packet the writer buffers before writing a packet.
const WRITER_PACKET_EVENTS: usize = 16_384;

/// Packet compression, as the IOHeader declares it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// Plain size-prefixed flatbuffers.
    None,
    /// LZ4 frames.
    Lz4,
    /// LZ4 frames (high compression; read like [`Compression::Lz4`]).
    Lz4High,
    /// zstd frames.
    Zstd,
    /// zstd frames (high compression; read like [`Compression::Zstd`]).
    ZstdHigh,
}

impl Compression {
    fn from_code(code: i32) -> Option<Compression> {
        Some(match code {
            0 => Compression::None,
            1 => Compression::Lz4,
            2 => Compression::Lz4High,
            3 => Compression::Zstd,
            4 => Compression::ZstdHigh,
            _ => return None,
        })
    }

    fn code(self) -> i32 {
        match self {
            Compression::None => 0,
            Compression::Lz4 => 1,
            Compression::Lz4High => 2,
            Compression::Zstd => 3,
            Compression::ZstdHigh => 4,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Compression::None => "NONE",
            Compression::Lz4 => "LZ4",
            Compression::Lz4High => "LZ4_HIGH",
            Compression::Zstd => "ZSTD",
            Compression::ZstdHigh => "ZSTD_HIGH",
        }
    }
}

/// What a stream carries (its `typeIdentifier`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StreamKind {
    /// `EVTS`: polarity events.
    Events,
    /// `FRME`: frames.
    Frames,
    /// `IMUS`: IMU samples.
    Imu,
    /// `TRIG`: triggers.
    Triggers,
    /// Any other type identifier (its packets are skipped).
    Other(String),
}

impl StreamKind {
    fn from_identifier(id: &str) -> StreamKind {
        match id {
            "EVTS" => StreamKind::Events,
            "FRME" => StreamKind::Frames,
            "IMUS" => StreamKind::Imu,
            "TRIG" => StreamKind::Triggers,
            other => StreamKind::Other(other.to_owned()),
        }
    }

    /// The four-letter type identifier.
    #[must_use]
    pub fn identifier(&self) -> &str {
        match self {
            StreamKind::Events => "EVTS",
            StreamKind::Frames => "FRME",
            StreamKind::Imu => "IMUS",
            StreamKind::Triggers => "TRIG",
            StreamKind::Other(s) => s,
        }
    }
}

/// One stream of the file's description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamInfo {
    /// The id packets carry.
    pub id: i32,
    /// What the stream carries.
    pub kind: StreamKind,
    /// `info/sizeX`, 0 when absent.
    pub width: u32,
    /// `info/sizeY`, 0 when absent.
    pub height: u32,
}

/// Pixel layout of an AEDAT frame (OpenCV type codes in the file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameFormat {
    /// 8-bit grey (code 0).
    Gray8,
    /// 16-bit little-endian grey (code 2; DAVIS APS).
    Gray16,
    /// 8-bit BGR (code 16).
    Bgr8,
    /// 16-bit BGR (code 18).
    Bgr16,
    /// 8-bit BGRA (code 24).
    Bgra8,
    /// 16-bit BGRA (code 26).
    Bgra16,
}

impl FrameFormat {
    fn from_code(code: i8) -> Option<FrameFormat> {
        Some(match code {
            0 => FrameFormat::Gray8,
            2 => FrameFormat::Gray16,
            16 => FrameFormat::Bgr8,
            18 => FrameFormat::Bgr16,
            24 => FrameFormat::Bgra8,
            26 => FrameFormat::Bgra16,
            _ => return None,
        })
    }

    fn code(self) -> i8 {
        match self {
            FrameFormat::Gray8 => 0,
            FrameFormat::Gray16 => 2,
            FrameFormat::Bgr8 => 16,
            FrameFormat::Bgr16 => 18,
            FrameFormat::Bgra8 => 24,
            FrameFormat::Bgra16 => 26,
        }
    }

    /// Bytes per pixel.
    #[must_use]
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            FrameFormat::Gray8 => 1,
            FrameFormat::Gray16 => 2,
            FrameFormat::Bgr8 => 3,
            FrameFormat::Bgra8 => 4,
            FrameFormat::Bgr16 => 6,
            FrameFormat::Bgra16 => 8,
        }
    }

    /// The matching [`panoptes_proto::pixel_format`] code (`UNKNOWN` for BGRA and 16-bit
    /// colour, which the wire format has no code for).
    #[must_use]
    pub fn pixel_format(self) -> u32 {
        match self {
            FrameFormat::Gray8 => pixel_format::GRAY8,
            FrameFormat::Gray16 => pixel_format::GRAY16,
            FrameFormat::Bgr8 => pixel_format::BGR8,
            FrameFormat::Bgra8 | FrameFormat::Bgr16 | FrameFormat::Bgra16 => pixel_format::UNKNOWN,
        }
    }
}

/// One AEDAT frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Central timestamp (exposure midpoint), microseconds.
    pub t: i64,
    /// Start of frame readout, microseconds.
    pub t_begin: i64,
    /// End of frame readout, microseconds.
    pub t_end: i64,
    /// Start of exposure, microseconds.
    pub exposure_begin: i64,
    /// End of exposure, microseconds.
    pub exposure_end: i64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Position of the frame's top-left pixel on the sensor.
    pub offset_x: i16,
    /// Position of the frame's top-left pixel on the sensor.
    pub offset_y: i16,
    /// Pixel layout.
    pub format: FrameFormat,
    /// `width * height * format.bytes_per_pixel()` bytes, rows top to bottom, no padding.
    pub pixels: Vec<u8>,
}

/// One decoded packet.
#[derive(Debug, Clone, PartialEq)]
pub enum Packet {
    /// Polarity events (`on` becomes `p = 1`).
    Events {
        /// Stream id.
        stream: i32,
        /// The events.
        events: Vec<Event>,
    },
    /// One frame.
    Frame {
        /// Stream id.
        stream: i32,
        /// The frame.
        frame: Frame,
    },
    /// IMU samples (accelerometer in g, gyroscope in degrees per second, temperature in
    /// degrees Celsius; the magnetometer is dropped).
    Imu {
        /// Stream id.
        stream: i32,
        /// The samples.
        samples: Vec<ImuSample>,
    },
    /// Triggers: `channel` is the AEDAT `TriggerSource` code (0 timestamp reset, 1/2/3 external
    /// signal rising/falling/pulse, 4/5 generator rising/falling, 6/7 frame begin/end,
    /// 8/9 exposure begin/end) and `value` the level after the edge (0 for falling edges and
    /// ends, 1 otherwise).
    Triggers {
        /// Stream id.
        stream: i32,
        /// The triggers.
        triggers: Vec<Trigger>,
    },
    /// A packet of a stream of another type (skipped, its bytes not decoded).
    Other {
        /// Stream id.
        stream: i32,
    },
}

fn corrupt(offset: u64, reason: impl Into<String>) -> CodecError {
    CodecError::Corrupt {
        offset,
        reason: reason.into(),
    }
}

fn bad(offset: u64, what: &str) -> impl FnOnce(Bad) -> CodecError + '_ {
    move |b| corrupt(offset, format!("{what}: {}", b.0))
}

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

/// Decompresses `src` into `dst[..n]` and returns `n`. `dst` is a reused buffer: it only
/// grows (bytes past `n` are left from earlier packets), so that no block is zero-filled again.
fn decompress(
    compression: Compression,
    src: &[u8],
    dst: &mut Vec<u8>,
    offset: u64,
) -> Result<usize, CodecError> {
    let result = match compression {
        Compression::None => {
            dst.clear();
            dst.extend_from_slice(src);
            return Ok(dst.len());
        }
        // Straight into `dst`, linked blocks (dv-processing's) after the previous output, which
        // is their dictionary; checksums verified when the frames carry them.
        Compression::Lz4 | Compression::Lz4High => {
            return crate::lz4::decode_frames(src, dst, MAX_DECOMPRESSED_BYTES)
                .map_err(|e| corrupt(offset, format!("LZ4 decompression failed: {e}")));
        }
        Compression::Zstd | Compression::ZstdHigh => {
            dst.clear();
            match zstd::stream::read::Decoder::new(src) {
                Ok(d) => d.take(MAX_DECOMPRESSED_BYTES).read_to_end(dst),
                Err(e) => Err(e),
            }
        }
    };
    result.map_err(|e| {
        corrupt(
            offset,
            format!("{} decompression failed: {e}", compression.name()),
        )
    })?;
    Ok(dst.len())
}

/// An LZ4 frame encoder with 64 KiB blocks, as dv-processing writes them. lz4_flex would pick
/// the block size from the first write (up to 4 MiB for a whole packet), and readers reserve a
/// whole declared block per block, so small declared blocks read about twice as fast.
fn lz4_encoder() -> lz4_flex::frame::FrameEncoder<Vec<u8>> {
    lz4_flex::frame::FrameEncoder::with_frame_info(
        lz4_flex::frame::FrameInfo::new().block_size(lz4_flex::frame::BlockSize::Max64KB),
        Vec::new(),
    )
}

/// Strips the size prefix of a size-prefixed flatbuffer, checking it.
fn unprefix(buf: &[u8], offset: u64) -> Result<&[u8], CodecError> {
    let size = fb::read_u32(buf, 0).map_err(bad(offset, "packet"))? as usize;
    buf.get(4..)
        .filter(|rest| rest.len() >= size && size >= 8)
        .map(|rest| &rest[..size])
        .ok_or_else(|| corrupt(offset, "flatbuffer size prefix exceeds the packet"))
}

/// Reads an AEDAT 4.0 file packet by packet.
#[derive(Debug)]
pub struct Aedat4Reader<R: Read> {
    input: R,
    /// Bytes consumed from the input.
    offset: u64,
    compression: Compression,
    data_table_position: Option<u64>,
    description: String,
    streams: Vec<StreamInfo>,
    geometry: Option<Geometry>,
    raw: Vec<u8>,
    /// The decompressed packet is `buf[..buf_len]` (`buf` only grows).
    buf: Vec<u8>,
    buf_len: usize,
    pending: Vec<Event>,
    pending_pos: usize,
    /// Byte range in `buf` of event records not yet returned by `read`.
    unread: Range<usize>,
    done: bool,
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
        let compression = Compression::from_code(code)
            .ok_or_else(|| CodecError::Unsupported(format!("AEDAT4 compression code {code}")))?;
        let dtp = root.i64(1, -1).map_err(bad(18, "IOHeader"))?;
        let description = root
            .string(2)
            .map_err(bad(18, "IOHeader"))?
            .unwrap_or_default()
            .to_owned();
        let streams = parse_description(&description);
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

    fn kind_of(&self, stream: i32) -> Option<&StreamKind> {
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
    fn read_packet(&mut self, raw: &mut Vec<u8>) -> Result<Option<(i32, u64)>, CodecError> {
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

    /// Reads every remaining event, packet by packet in file order, decompressing and
    /// converting the packets on `threads` worker threads (the calling thread reads the input
    /// and calls `f`), and returns the number of events given to `f`. `f` gets the events of
    /// one packet per call (events an earlier [`EventReader::read`] left unread first), exactly
    /// the events and in the order that [`EventReader::read`] gives; memory stays bounded (at
    /// most [`PARALLEL_PACKETS_PER_THREAD`] packets in flight per thread, buffers reused).
    /// `threads <= 1` decodes on the calling thread. Packets of other streams are decompressed
    /// (as `read` does) and skipped.
    ///
    /// # Errors
    /// The first error in file order, the one [`EventReader::read`] would give after the same
    /// events (the reader then stops).
    pub fn read_events_parallel<F: FnMut(&[Event])>(
        &mut self,
        threads: usize,
        mut f: F,
    ) -> Result<u64, CodecError> {
        let mut total = 0u64;
        // Events an earlier `read` left: the rest of the current packet.
        let mut left = Vec::new();
        if self.pending_pos < self.pending.len() || !self.unread.is_empty() {
            let n = self.pending.len() - self.pending_pos + self.unread.len() / 16;
            self.read(&mut left, n)?;
            total += left.len() as u64;
            f(&left);
        }
        if threads <= 1 {
            while self.next_events()? {
                // The events straight from the decompressed packet when they are aligned.
                let unread = std::mem::take(&mut self.unread);
                let records = &mut self.buf[..self.buf_len][unread];
                let events = if normalise_in_place(records)
                    && let Some(events) = events_view(records)
                {
                    events
                } else {
                    left.clear();
                    convert_events(records, &mut left);
                    &left
                };
                total += events.len() as u64;
                if !events.is_empty() {
                    f(events);
                }
            }
            return Ok(total);
        }
        let compression = self.compression;
        let depth = PARALLEL_PACKETS_PER_THREAD;
        std::thread::scope(|scope| {
            let mut jobs = Vec::with_capacity(threads);
            let mut results = Vec::with_capacity(threads);
            for _ in 0..threads {
                let (job_tx, job_rx) = std::sync::mpsc::sync_channel::<Job>(depth);
                let (res_tx, res_rx) = std::sync::mpsc::sync_channel::<Done>(depth);
                scope.spawn(move || {
                    for mut job in job_rx {
                        let result = decode_job(compression, &mut job);
                        if res_tx.send((job, result)).is_err() {
                            break;
                        }
                    }
                });
                jobs.push(job_tx);
                results.push(res_rx);
            }
            // Spent jobs go back to the worker that decoded them, so that each worker reuses
            // the same few buffers (warm in its core's cache).
            let mut free: Vec<Vec<Job>> = (0..threads).map(|_| Vec::new()).collect();
            let (mut submitted, mut collected) = (0usize, 0usize);
            let mut read_error = None;
            let mut end = false;
            loop {
                while !end && submitted - collected < threads * depth {
                    let mut job = free[submitted % threads].pop().unwrap_or_default();
                    match self.read_packet(&mut job.raw) {
                        Ok(Some((stream, at))) => {
                            job.at = at;
                            job.events_packet = self.kind_of(stream) == Some(&StreamKind::Events);
                            // A worker only stops when its receiver is dropped, which is below.
                            let _ = jobs[submitted % threads].send(job);
                            submitted += 1;
                        }
                        Ok(None) => end = true,
                        Err(e) => {
                            read_error = Some(e);
                            end = true;
                        }
                    }
                }
                if collected == submitted {
                    break;
                }
                let worker = collected % threads;
                let Ok((job, result)) = results[worker].recv() else {
                    // Only when a worker panicked (the scope then re-raises the panic).
                    self.done = true;
                    return Err(CodecError::Invalid("an AEDAT4 worker thread failed".into()));
                };
                collected += 1;
                if let Err(e) = result {
                    self.done = true;
                    return Err(e);
                }
                let events = job.events();
                total += events.len() as u64;
                if !events.is_empty() {
                    f(events);
                }
                free[worker].push(job);
            }
            drop(jobs);
            match read_error {
                Some(e) => {
                    self.done = true;
                    Err(e)
                }
                None => Ok(total),
            }
        })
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
    fn next_events(&mut self) -> Result<bool, CodecError> {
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

/// Packets in flight per worker thread of [`Aedat4Reader::read_events_parallel`].
pub const PARALLEL_PACKETS_PER_THREAD: usize = 4;

/// One packet for a worker of [`Aedat4Reader::read_events_parallel`], with the buffers it
/// reuses.
#[derive(Default)]
struct Job {
    raw: Vec<u8>,
    at: u64,
    events_packet: bool,
    /// The decompressed packet; its event records, normalised in place, are `buf[records]`
    /// when they are aligned as [`Event`]s, else converted into `events`.
    buf: Vec<u8>,
    records: Range<usize>,
    events: Vec<Event>,
}

impl Job {
    fn events(&self) -> &[Event] {
        if self.records.is_empty() {
            &self.events
        } else {
            events_view(&self.buf[self.records.clone()]).unwrap_or(&[])
        }
    }
}

type Done = (Job, Result<(), CodecError>);

/// Decompresses a job's packet into `job.buf` and points `job.records` at its event records
/// normalised in place (or converts them into `job.events` when they are not aligned as
/// [`Event`]s), with the errors of the sequential reader.
fn decode_job(compression: Compression, job: &mut Job) -> Result<(), CodecError> {
    job.events.clear();
    job.records = 0..0;
    let n = decompress(compression, &job.raw, &mut job.buf, job.at)?;
    if !job.events_packet {
        return Ok(());
    }
    let range = event_records(&job.buf[..n], job.at)?;
    let records = &mut job.buf[range.clone()];
    if normalise_in_place(records) {
        job.records = range;
    } else {
        convert_events(records, &mut job.events);
    }
    Ok(())
}

/// Turns whole 16-byte event records (dv-processing's `Event`: `i64` t, `i16` x, `i16` y,
/// `bool` polarity, 3 padding bytes) into [`Event`]s in place: polarity 0 or 1, padding zero.
/// Returns false (and changes nothing) when `bytes` is not aligned as [`Event`]s.
fn normalise_in_place(bytes: &mut [u8]) -> bool {
    if cfg!(target_endian = "big") || !bytes.as_ptr().addr().is_multiple_of(align_of::<Event>()) {
        return false;
    }
    let (records, _) = bytes.as_chunks_mut::<16>();
    for r in records {
        // Bytes 12..16: polarity and padding.
        let tail = u32::from_le_bytes([r[12], r[13], r[14], r[15]]);
        r[12..16].copy_from_slice(&u32::from(tail & 0xFF != 0).to_le_bytes());
    }
    true
}

/// The whole 16-byte records of `bytes` as [`Event`]s, when `bytes` is aligned as [`Event`]s
/// (little-endian targets only: the file's integers are little-endian).
fn events_view(bytes: &[u8]) -> Option<&[Event]> {
    if cfg!(target_endian = "big") {
        return None;
    }
    let whole = &bytes[..bytes.len() / 16 * 16];
    #[allow(unsafe_code)]
    // SAFETY: `Event` is `#[repr(C)]` of 16 bytes (i64, u16, u16, u8, [u8; 3]) without
    // padding, so every byte pattern is a valid `Event`; `align_to` only yields the aligned
    // middle part, which covers the whole slice when the prefix is empty.
    let (prefix, events, suffix) = unsafe { whole.align_to::<Event>() };
    (prefix.is_empty() && suffix.is_empty()).then_some(events)
}

fn decode_events(buf: &[u8], at: u64, out: &mut Vec<Event>) -> Result<(), CodecError> {
    let range = event_records(buf, at)?;
    convert_events(&buf[range], out);
    Ok(())
}

/// The byte range in `buf` of an event packet's 16-byte event records.
fn event_records(buf: &[u8], at: u64) -> Result<Range<usize>, CodecError> {
    let b = unprefix(buf, at)?;
    let root = Table::root(b, b"EVTS").map_err(bad(at, "event packet"))?;
    let Some((bytes, _)) = root.vector(0, 16).map_err(bad(at, "event packet"))? else {
        return Ok(0..0);
    };
    // `bytes` is a sub-slice of `buf`.
    let start = bytes.as_ptr().addr() - buf.as_ptr().addr();
    Ok(start..start + bytes.len())
}

/// Appends the events of whole 16-byte records (dv-processing's `Event` struct) to `out`.
/// (Writing them as two 8-byte words into a zero-filled tail was measured slower.)
fn convert_events(bytes: &[u8], out: &mut Vec<Event>) {
    let (records, _) = bytes.as_chunks::<16>();
    out.extend(records.iter().map(|r| {
        let [t0, t1, t2, t3, t4, t5, t6, t7, x0, x1, y0, y1, p, ..] = *r;
        Event::new(
            i64::from_le_bytes([t0, t1, t2, t3, t4, t5, t6, t7]),
            u16::from_le_bytes([x0, x1]),
            u16::from_le_bytes([y0, y1]),
            u8::from(p != 0),
        )
    }));
}

fn decode_frame(buf: &[u8], at: u64) -> Result<Frame, CodecError> {
    let b = unprefix(buf, at)?;
    let e = bad(at, "frame");
    let t = Table::root(b, b"FRME").map_err(e)?;
    let e = |b: Bad| corrupt(at, format!("frame: {}", b.0));
    let code = t.i8(5, 0).map_err(e)?;
    let format = FrameFormat::from_code(code)
        .ok_or_else(|| corrupt(at, format!("frame: unknown pixel format {code}")))?;
    let width = t.i16(6, 0).map_err(e)?;
    let height = t.i16(7, 0).map_err(e)?;
    let (Ok(width), Ok(height)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(corrupt(
            at,
            format!("frame: negative size {width}x{height}"),
        ));
    };
    let pixels = t.vector(10, 1).map_err(e)?.map_or(&[][..], |(p, _)| p);
    let want = width as usize * height as usize * format.bytes_per_pixel();
    if pixels.len() != want {
        return Err(corrupt(
            at,
            format!(
                "frame: {} pixel bytes for {width}x{height} {format:?} ({want} expected)",
                pixels.len()
            ),
        ));
    }
    Ok(Frame {
        t: t.i64(0, 0).map_err(e)?,
        t_begin: t.i64(1, 0).map_err(e)?,
        t_end: t.i64(2, 0).map_err(e)?,
        exposure_begin: t.i64(3, 0).map_err(e)?,
        exposure_end: t.i64(4, 0).map_err(e)?,
        width,
        height,
        offset_x: t.i16(8, 0).map_err(e)?,
        offset_y: t.i16(9, 0).map_err(e)?,
        format,
        pixels: pixels.to_vec(),
    })
}

fn decode_imu(buf: &[u8], at: u64) -> Result<Vec<ImuSample>, CodecError> {
    let b = unprefix(buf, at)?;
    let e = |b: Bad| corrupt(at, format!("IMU packet: {}", b.0));
    let root = Table::root(b, b"IMUS").map_err(e)?;
    let tables = root.tables(0).map_err(e)?;
    let mut out = Vec::with_capacity(tables.len());
    for t in tables {
        let t = t.map_err(e)?;
        out.push(ImuSample {
            t_us: t.i64(0, 0).map_err(e)?,
            temperature_c: t.f32(1, 0.0).map_err(e)?,
            accel_g: [
                t.f32(2, 0.0).map_err(e)?,
                t.f32(3, 0.0).map_err(e)?,
                t.f32(4, 0.0).map_err(e)?,
            ],
            gyro_dps: [
                t.f32(5, 0.0).map_err(e)?,
                t.f32(6, 0.0).map_err(e)?,
                t.f32(7, 0.0).map_err(e)?,
            ],
            reserved: 0,
        });
    }
    Ok(out)
}

/// The level after a trigger of AEDAT `TriggerSource` `source`.
fn trigger_value(source: i8) -> u32 {
    match source {
        2 | 5 | 7 | 9 => 0,
        _ => 1,
    }
}

fn decode_triggers(buf: &[u8], at: u64) -> Result<Vec<Trigger>, CodecError> {
    let b = unprefix(buf, at)?;
    let e = |b: Bad| corrupt(at, format!("trigger packet: {}", b.0));
    let root = Table::root(b, b"TRIG").map_err(e)?;
    let tables = root.tables(0).map_err(e)?;
    let mut out = Vec::with_capacity(tables.len());
    for t in tables {
        let t = t.map_err(e)?;
        let source = t.i8(1, 0).map_err(e)?;
        out.push(Trigger {
            t_us: t.i64(0, 0).map_err(e)?,
            channel: u32::from(source.unsigned_abs()),
            value: trigger_value(source),
        });
    }
    Ok(out)
}

/// One entry of the file data table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataTableEntry {
    /// Byte offset of the packet's payload (after its 8-byte header).
    pub byte_offset: i64,
    /// Stream id.
    pub stream: i32,
    /// Compressed payload size.
    pub size: i32,
    /// Elements in the packet.
    pub num_elements: i64,
    /// First timestamp.
    pub t_start: i64,
    /// Last timestamp.
    pub t_end: i64,
}

/// Decodes a file data table (its compressed bytes, from its position to the end of the file).
///
/// # Errors
/// [`CodecError::Corrupt`] when the bytes are not a file data table.
pub fn decode_data_table(
    compressed: &[u8],
    compression: Compression,
    at: u64,
) -> Result<Vec<DataTableEntry>, CodecError> {
    let mut buf = Vec::new();
    let n = decompress(compression, compressed, &mut buf, at)?;
    let b = unprefix(&buf[..n], at)?;
    let e = |b: Bad| corrupt(at, format!("file data table: {}", b.0));
    let root = Table::root(b, b"FTAB").map_err(e)?;
    let mut out = Vec::new();
    for t in root.tables(0).map_err(e)? {
        let t = t.map_err(e)?;
        let info = t.inline(1, 8).map_err(e)?.unwrap_or(&[0; 8]);
        out.push(DataTableEntry {
            byte_offset: t.i64(0, 0).map_err(e)?,
            stream: i32::from_le_bytes([info[0], info[1], info[2], info[3]]),
            size: i32::from_le_bytes([info[4], info[5], info[6], info[7]]),
            num_elements: t.i64(2, 0).map_err(e)?,
            t_start: t.i64(3, 0).map_err(e)?,
            t_end: t.i64(4, 0).map_err(e)?,
        });
    }
    Ok(out)
}

/// Extracts the streams from the XML description: `outInfo/<id>/typeIdentifier` and
/// `outInfo/<id>/info/sizeX|sizeY`. Tolerant: unknown nodes and attributes are ignored.
fn parse_description(xml: &str) -> Vec<StreamInfo> {
    let mut streams: Vec<StreamInfo> = Vec::new();
    let mut stack: Vec<String> = Vec::new();
    let mut rest = xml;
    while let Some(lt) = rest.find('<') {
        rest = &rest[lt + 1..];
        let Some(gt) = rest.find('>') else { break };
        let tag = &rest[..gt];
        rest = &rest[gt + 1..];
        if let Some(name) = tag.strip_prefix("/") {
            if name.trim() == "node" {
                stack.pop();
            }
        } else if tag.starts_with("node") {
            let name = xml_attr(tag, "name").unwrap_or_default();
            if !tag.ends_with('/') {
                stack.push(name);
            }
        } else if tag.starts_with("attr") {
            let key = xml_attr(tag, "key").unwrap_or_default();
            let end = rest.find('<').unwrap_or(rest.len());
            let value = xml_unescape(rest[..end].trim());
            let depth = stack.iter().position(|n| n == "outInfo");
            let Some(d) = depth else { continue };
            let path = &stack[d + 1..];
            let Some(id) = path.first().and_then(|s| s.parse::<i32>().ok()) else {
                continue;
            };
            let idx = match streams.iter().position(|s| s.id == id) {
                Some(i) => i,
                None => {
                    streams.push(StreamInfo {
                        id,
                        kind: StreamKind::Other(String::new()),
                        width: 0,
                        height: 0,
                    });
                    streams.len() - 1
                }
            };
            let s = &mut streams[idx];
            match (path.len(), path.get(1).map(String::as_str), key.as_str()) {
                (1, _, "typeIdentifier") => s.kind = StreamKind::from_identifier(&value),
                (2, Some("info"), "sizeX") => s.width = value.parse().unwrap_or(0),
                (2, Some("info"), "sizeY") => s.height = value.parse().unwrap_or(0),
                _ => {}
            }
        }
    }
    streams.retain(|s| s.kind != StreamKind::Other(String::new()));
    streams
}

fn xml_attr(tag: &str, name: &str) -> Option<String> {
    let pat = format!("{name}=\"");
    let start = tag.find(&pat)? + pat.len();
    let len = tag[start..].find('"')?;
    Some(xml_unescape(&tag[start..start + len]))
}

fn xml_unescape(s: &str) -> String {
    if !s.contains('&') {
        return s.to_owned();
    }
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Writes an AEDAT 4.0 file: the IOHeader, packets, then the file data table (whose position
/// is patched into the header by [`EventWriter::finish`]).
#[derive(Debug)]
pub struct Aedat4Writer<W: Write + Seek> {
    out: W,
    /// Position of the file's byte 0 in `out`.
    base: u64,
    /// Bytes written so far (file offset of the next packet).
    offset: u64,
    /// File offset of the IOHeader's `dataTablePosition` field.
    dtp_field: u64,
    compression: Compression,
    streams: Vec<StreamKind>,
    table: Vec<DataTableEntry>,
    pending: Vec<Event>,
    finished: bool,
}

impl<W: Write + Seek> Aedat4Writer<W> {
    /// A writer of LZ4-compressed packets; stream `i` of the file is `streams[i]`.
    ///
    /// # Errors
    /// [`CodecError::Invalid`] when `streams` is empty, [`CodecError::Io`] when writing fails.
    pub fn new(out: W, geometry: Geometry, streams: &[StreamKind]) -> Result<Self, CodecError> {
        Self::with_compression(out, geometry, streams, Compression::Lz4)
    }

    /// A writer with the given compression (`Lz4High` is written as plain LZ4 frames, which
    /// every LZ4 decoder reads).
    ///
    /// # Errors
    /// As [`Aedat4Writer::new`].
    pub fn with_compression(
        mut out: W,
        geometry: Geometry,
        streams: &[StreamKind],
        compression: Compression,
    ) -> Result<Self, CodecError> {
        if streams.is_empty() {
            return Err(CodecError::Invalid("an AEDAT4 file needs a stream".into()));
        }
        let compression = match compression {
            Compression::Lz4High => Compression::Lz4,
            c => c,
        };
        let base = out.stream_position()?;
        let xml = description_xml(geometry, streams, compression);
        // IOHeader table: soffset @0, compression i32 @4, description uoffset @8,
        // dataTablePosition i64 @16.
        let mut b = Builder::new(b"IOHE", xml.len() + 64);
        let vt = b.vtable(24, &[4, 16, 8]);
        let table = b.table(vt, 24);
        b.put(table + 4, &compression.code().to_le_bytes());
        b.put(table + 16, &(-1i64).to_le_bytes());
        let s = b.string(&xml);
        b.link(table + 8, s);
        let header = b.finish(table);
        out.write_all(MAGIC)?;
        out.write_all(&header)?;
        Ok(Aedat4Writer {
            out,
            base,
            offset: (MAGIC.len() + header.len()) as u64,
            dtp_field: (MAGIC.len() + table + 16) as u64,
            compression,
            streams: streams.to_vec(),
            table: Vec::new(),
            pending: Vec::new(),
            finished: false,
        })
    }

    fn stream_of(&self, kind: &StreamKind) -> Result<i32, CodecError> {
        self.streams
            .iter()
            .position(|k| k == kind)
            .and_then(|i| i32::try_from(i).ok())
            .ok_or_else(|| {
                CodecError::Invalid(format!("the writer has no {} stream", kind.identifier()))
            })
    }

    fn check_open(&self) -> Result<(), CodecError> {
        if self.finished {
            return Err(CodecError::Invalid("the AEDAT4 writer is finished".into()));
        }
        Ok(())
    }

    fn write_packet(
        &mut self,
        stream: i32,
        flatbuffer: &[u8],
        num_elements: usize,
        t_start: i64,
        t_end: i64,
    ) -> Result<(), CodecError> {
        let payload = match self.compression {
            Compression::None => flatbuffer.to_vec(),
            Compression::Lz4 | Compression::Lz4High => {
                let mut enc = lz4_encoder();
                enc.write_all(flatbuffer)?;
                enc.finish()
                    .map_err(|e| CodecError::Io(std::io::Error::other(e)))?
            }
            Compression::Zstd => zstd::bulk::compress(flatbuffer, 3)?,
            Compression::ZstdHigh => zstd::bulk::compress(flatbuffer, 15)?,
        };
        let size = i32::try_from(payload.len())
            .map_err(|_| CodecError::Invalid("packet larger than 2 GiB".into()))?;
        self.out.write_all(&stream.to_le_bytes())?;
        self.out.write_all(&size.to_le_bytes())?;
        self.out.write_all(&payload)?;
        self.table.push(DataTableEntry {
            byte_offset: i64::try_from(self.offset + 8).unwrap_or(i64::MAX),
            stream,
            size,
            num_elements: i64::try_from(num_elements).unwrap_or(i64::MAX),
            t_start,
            t_end,
        });
        self.offset += 8 + payload.len() as u64;
        Ok(())
    }

    fn flush_events(&mut self) -> Result<(), CodecError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let stream = self.stream_of(&StreamKind::Events)?;
        let events = std::mem::take(&mut self.pending);
        let fbuf = encode_events(&events);
        let (t0, t1, n) = (events[0].t, events[events.len() - 1].t, events.len());
        self.pending = events;
        self.pending.clear();
        self.write_packet(stream, &fbuf, n, t0, t1)
    }

    /// Buffers events (time-ordered) and writes full packets.
    ///
    /// # Errors
    /// [`CodecError::Invalid`] without an events stream or after `finish`,
    /// [`CodecError::Io`] when writing fails.
    pub fn write_events(&mut self, events: &[Event]) -> Result<(), CodecError> {
        self.check_open()?;
        self.stream_of(&StreamKind::Events)?;
        let mut rest = events;
        while !rest.is_empty() {
            let n = (WRITER_PACKET_EVENTS - self.pending.len()).min(rest.len());
            self.pending.extend_from_slice(&rest[..n]);
            rest = &rest[n..];
            if self.pending.len() >= WRITER_PACKET_EVENTS {
                self.flush_events()?;
            }
        }
        Ok(())
    }

    /// Writes one frame packet (buffered events are written first).
    ///
    /// # Errors
    /// [`CodecError::Invalid`] without a frames stream, after `finish`, or when the pixels do
    /// not match the size and format; [`CodecError::Io`] when writing fails.
    pub fn write_frame(&mut self, frame: &Frame) -> Result<(), CodecError> {
        self.check_open()?;
        let stream = self.stream_of(&StreamKind::Frames)?;
        let (Ok(w), Ok(h)) = (i16::try_from(frame.width), i16::try_from(frame.height)) else {
            return Err(CodecError::Invalid("frame larger than 32767 pixels".into()));
        };
        let want = frame.width as usize * frame.height as usize * frame.format.bytes_per_pixel();
        if frame.pixels.len() != want {
            return Err(CodecError::Invalid(format!(
                "frame has {} pixel bytes, {want} expected",
                frame.pixels.len()
            )));
        }
        self.flush_events()?;
        // Frame table: soffset @0, pixels uoffset @4, t @8, begin @16, end @24, exposure begin
        // @32, exposure end @40, width @48, height @50, offset x @52, offset y @54, format @56.
        let mut b = Builder::new(b"FRME", frame.pixels.len() + 128);
        let vt = b.vtable(57, &[8, 16, 24, 32, 40, 56, 48, 50, 52, 54, 4]);
        let t = b.table(vt, 57);
        for (off, v) in [
            (8, frame.t),
            (16, frame.t_begin),
            (24, frame.t_end),
            (32, frame.exposure_begin),
            (40, frame.exposure_end),
        ] {
            b.put(t + off, &v.to_le_bytes());
        }
        b.put(t + 48, &w.to_le_bytes());
        b.put(t + 50, &h.to_le_bytes());
        b.put(t + 52, &frame.offset_x.to_le_bytes());
        b.put(t + 54, &frame.offset_y.to_le_bytes());
        b.put(t + 56, &frame.format.code().to_le_bytes());
        let v = b.vector_len(frame.pixels.len(), 8);
        b.buf.extend_from_slice(&frame.pixels);
        b.link(t + 4, v);
        let fbuf = b.finish(t);
        self.write_packet(stream, &fbuf, 1, frame.t, frame.t)
    }

    /// Writes one packet of IMU samples (buffered events are written first).
    ///
    /// # Errors
    /// As [`Aedat4Writer::write_frame`].
    pub fn write_imu(&mut self, samples: &[ImuSample]) -> Result<(), CodecError> {
        self.check_open()?;
        let stream = self.stream_of(&StreamKind::Imu)?;
        let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
            return Ok(());
        };
        self.flush_events()?;
        // Imu table: soffset @0, temperature @4, t @8, accel @16..28, gyro @28..40,
        // magnetometer @40..52.
        let mut b = Builder::new(b"IMUS", samples.len() * 88 + 64);
        let imu_vt = b.vtable(52, &[8, 4, 16, 20, 24, 28, 32, 36, 40, 44, 48]);
        let root_vt = b.vtable(8, &[4]);
        let root = b.table(root_vt, 8);
        let v = b.vector_len(samples.len(), 4);
        b.link(root + 4, v);
        let slots = b.buf.len();
        b.buf.resize(slots + 4 * samples.len(), 0);
        for (i, s) in samples.iter().enumerate() {
            let t = b.table(imu_vt, 52);
            b.put(t + 4, &s.temperature_c.to_le_bytes());
            b.put(t + 8, &s.t_us.to_le_bytes());
            for (k, v) in s.accel_g.iter().chain(&s.gyro_dps).enumerate() {
                b.put(t + 16 + 4 * k, &v.to_le_bytes());
            }
            b.link(slots + 4 * i, t);
        }
        let fbuf = b.finish(root);
        self.write_packet(stream, &fbuf, samples.len(), first.t_us, last.t_us)
    }

    /// Writes one packet of triggers (buffered events are written first). `channel` is the
    /// AEDAT `TriggerSource` code as [`Packet::Triggers`] reads it; a channel above 9 is
    /// written as an external-signal rising (value 1) or falling (value 0) edge.
    ///
    /// # Errors
    /// As [`Aedat4Writer::write_frame`].
    pub fn write_triggers(&mut self, triggers: &[Trigger]) -> Result<(), CodecError> {
        self.check_open()?;
        let stream = self.stream_of(&StreamKind::Triggers)?;
        let (Some(first), Some(last)) = (triggers.first(), triggers.last()) else {
            return Ok(());
        };
        self.flush_events()?;
        // Trigger table: soffset @0, source i8 @4, t @8.
        let mut b = Builder::new(b"TRIG", triggers.len() * 28 + 64);
        let trig_vt = b.vtable(16, &[8, 4]);
        let root_vt = b.vtable(8, &[4]);
        let root = b.table(root_vt, 8);
        let v = b.vector_len(triggers.len(), 4);
        b.link(root + 4, v);
        let slots = b.buf.len();
        b.buf.resize(slots + 4 * triggers.len(), 0);
        for (i, tr) in triggers.iter().enumerate() {
            let source: i8 = match i8::try_from(tr.channel) {
                Ok(c) if c <= 9 => c,
                _ if tr.value == 0 => 2,
                _ => 1,
            };
            let t = b.table(trig_vt, 16);
            b.put(t + 4, &source.to_le_bytes());
            b.put(t + 8, &tr.t_us.to_le_bytes());
            b.link(slots + 4 * i, t);
        }
        let fbuf = b.finish(root);
        self.write_packet(stream, &fbuf, triggers.len(), first.t_us, last.t_us)
    }

    /// Gives back the output (after [`EventWriter::finish`]).
    pub fn into_inner(self) -> W {
        self.out
    }
}

impl<W: Write + Seek> EventWriter for Aedat4Writer<W> {
    fn write(&mut self, events: &[Event]) -> Result<(), CodecError> {
        self.write_events(events)
    }

    fn finish(&mut self) -> Result<(), CodecError> {
        self.check_open()?;
        self.flush_events()?;
        self.finished = true;
        let table = encode_data_table(&self.table);
        let compressed = match self.compression {
            Compression::None => table,
            Compression::Lz4 | Compression::Lz4High => {
                let mut enc = lz4_encoder();
                enc.write_all(&table)?;
                enc.finish()
                    .map_err(|e| CodecError::Io(std::io::Error::other(e)))?
            }
            Compression::Zstd | Compression::ZstdHigh => zstd::bulk::compress(&table, 3)?,
        };
        self.out.write_all(&compressed)?;
        let dtp = i64::try_from(self.offset).unwrap_or(i64::MAX);
        self.out.seek(SeekFrom::Start(self.base + self.dtp_field))?;
        self.out.write_all(&dtp.to_le_bytes())?;
        self.out.seek(SeekFrom::End(0))?;
        self.out.flush()?;
        Ok(())
    }
}

fn encode_events(events: &[Event]) -> Vec<u8> {
    // EventPacket table: soffset @0, elements uoffset @4; then the 16-byte structs.
    let mut b = Builder::new(b"EVTS", events.len() * 16 + 32);
    let vt = b.vtable(8, &[4]);
    let root = b.table(vt, 8);
    let v = b.vector_len(events.len(), 8);
    b.link(root + 4, v);
    for e in events {
        let mut rec = [0u8; 16];
        rec[..8].copy_from_slice(&e.t.to_le_bytes());
        rec[8..10].copy_from_slice(&e.x.to_le_bytes());
        rec[10..12].copy_from_slice(&e.y.to_le_bytes());
        rec[12] = u8::from(e.p != 0);
        b.buf.extend_from_slice(&rec);
    }
    b.finish(root)
}

fn encode_data_table(entries: &[DataTableEntry]) -> Vec<u8> {
    // FileDataDefinition: soffset @0, PacketInfo {stream, size} @4, ByteOffset @16,
    // NumElements @24, TimestampStart @32, TimestampEnd @40.
    let mut b = Builder::new(b"FTAB", entries.len() * 60 + 64);
    let def_vt = b.vtable(48, &[16, 4, 24, 32, 40]);
    let root_vt = b.vtable(8, &[4]);
    let root = b.table(root_vt, 8);
    let v = b.vector_len(entries.len(), 4);
    b.link(root + 4, v);
    let slots = b.buf.len();
    b.buf.resize(slots + 4 * entries.len(), 0);
    for (i, e) in entries.iter().enumerate() {
        let t = b.table(def_vt, 48);
        b.put(t + 4, &e.stream.to_le_bytes());
        b.put(t + 8, &e.size.to_le_bytes());
        b.put(t + 16, &e.byte_offset.to_le_bytes());
        b.put(t + 24, &e.num_elements.to_le_bytes());
        b.put(t + 32, &e.t_start.to_le_bytes());
        b.put(t + 40, &e.t_end.to_le_bytes());
        b.link(slots + 4 * i, t);
    }
    b.finish(root)
}

fn description_xml(geometry: Geometry, streams: &[StreamKind], compression: Compression) -> String {
    let mut x =
        String::from("<dv version=\"2.0\">\n    <node name=\"outInfo\" path=\"/outInfo/\">\n");
    for (id, kind) in streams.iter().enumerate() {
        let (output, description) = match kind {
            StreamKind::Events => ("events", "Array of events (polarity ON/OFF)."),
            StreamKind::Frames => ("frames", "Standard frame (8-bit image)."),
            StreamKind::Imu => ("imu", "Inertial Measurement Unit data samples."),
            StreamKind::Triggers => ("triggers", "External triggers and special signals."),
            StreamKind::Other(_) => ("other", "Custom data type output."),
        };
        let p = format!("/outInfo/{id}/");
        x += &format!("        <node name=\"{id}\" path=\"{p}\">\n");
        let attr = |k: &str, v: &str| {
            format!(
                "            <attr key=\"{k}\" type=\"string\">{}</attr>\n",
                xml_escape(v)
            )
        };
        x += &attr("compression", compression.name());
        x += &attr("originalModuleName", "panoptes");
        x += &attr("originalOutputName", output);
        x += &attr("typeDescription", description);
        x += &attr("typeIdentifier", kind.identifier());
        x += &format!("            <node name=\"info\" path=\"{p}info/\">\n");
        if matches!(kind, StreamKind::Events | StreamKind::Frames) {
            x += &format!(
                "                <attr key=\"sizeX\" type=\"int\">{}</attr>\n",
                geometry.width
            );
            x += &format!(
                "                <attr key=\"sizeY\" type=\"int\">{}</attr>\n",
                geometry.height
            );
        }
        x += "                <attr key=\"source\" type=\"string\">panoptes</attr>\n";
        x += "            </node>\n        </node>\n";
    }
    x += "    </node>\n</dv>\n";
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Records of the file layout with polarity bytes other than 0/1 and non-zero padding.
    fn records() -> Vec<u8> {
        let mut bytes = Vec::new();
        for (i, p) in [0u8, 1, 2, 255].into_iter().enumerate() {
            bytes.extend_from_slice(&(1_000 + i as i64).to_le_bytes());
            bytes.extend_from_slice(&(10 + i as u16).to_le_bytes());
            bytes.extend_from_slice(&(20 + i as u16).to_le_bytes());
            bytes.extend_from_slice(&[p, 0xAA, 0xBB, 0xCC]);
        }
        bytes
    }

    #[test]
    fn in_place_events_equal_the_converted_ones() {
        let bytes = records();
        let mut converted = Vec::new();
        convert_events(&bytes, &mut converted);
        assert_eq!(converted[3], Event::new(1_003, 13, 23, 1));
        // An 8-aligned copy and one at an odd address.
        let mut storage = vec![0u8; bytes.len() + 8];
        let skip = storage.as_ptr().addr().next_multiple_of(8) - storage.as_ptr().addr();
        let aligned = &mut storage[skip..skip + bytes.len()];
        aligned.copy_from_slice(&bytes);
        assert!(normalise_in_place(aligned));
        assert_eq!(events_view(aligned), Some(&converted[..]));
        let mut odd = vec![0u8; bytes.len() + 1];
        let odd = if odd.as_ptr().addr().is_multiple_of(2) {
            &mut odd[1..]
        } else {
            &mut odd[..bytes.len()]
        };
        odd.copy_from_slice(&bytes);
        assert!(!normalise_in_place(odd));
        assert!(events_view(odd).is_none());
        assert_eq!(odd, &bytes[..], "unaligned records are left unchanged");
    }
}
