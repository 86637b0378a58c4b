//! iniVation AEDAT 4.0: events, frames, IMU samples and triggers; uncompressed, LZ4 and zstd.
//!
//! A file is the magic `#!AER-DAT4.0\r\n`, a size-prefixed `IOHE` flatbuffer (compression,
//! position of the file data table, an XML description of the streams), then packets
//! (`i32` stream id, `i32` size, a compressed size-prefixed flatbuffer each) and optionally the
//! file data table (an index of the packets) at the end.
//!
//! [`Aedat4Reader`] streams packet by packet with bounded memory (one packet in memory):
//! [`Aedat4Reader::next_packet`] gives every packet ([`Packet`]), the
//! [`EventReader`](crate::EventReader) impl only the events;
//! [`Aedat4Reader::read_events_parallel`] reads the remaining events with the decompression
//! spread over worker threads (same events, order and errors, bounded memory). Event records are
//! normalised in place in the decompressed packet and used as [`Event`]s (the file's record
//! layout is ours), not converted one by one. [`Aedat4Writer`] writes events, frames, IMU samples
//! and triggers with LZ4 (or zstd, or no compression), the XML description dv-processing and
//! faery expect, and the file data table.
//!
//! Files: `read.rs` (the reader), `parallel.rs` (its parallel events read), `decode.rs`
//! (decompression and the packets' flatbuffers), `write.rs` (the writer), `xml.rs` (the XML
//! description, both ways), `fb.rs` (the flatbuffer tables both use); the types they share are
//! here.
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

mod decode;
mod fb;
mod parallel;
mod read;
mod write;
mod xml;

use panoptes_proto::{Event, ImuSample, Trigger, pixel_format};

use crate::CodecError;
use fb::Bad;

pub use decode::decode_data_table;
pub use parallel::PARALLEL_PACKETS_PER_THREAD;
pub use read::Aedat4Reader;
pub use write::Aedat4Writer;

/// The 14-byte magic number at the start of every AEDAT 4.0 file.
pub const MAGIC: &[u8; 14] = b"#!AER-DAT4.0\r\n";

/// Largest compressed packet or header accepted (a bit-flipped size fails fast).
const MAX_PACKET_BYTES: u64 = 1 << 30;
/// Largest decompressed packet accepted (against decompression bombs).
const MAX_DECOMPRESSED_BYTES: u64 = 1 << 31;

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

/// One stream a writer declares ([`Aedat4Writer::with_streams`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputStream {
    /// What it carries.
    pub kind: StreamKind,
    /// Its output name (`originalOutputName`): `events`, `frames`, `imu`, `triggers` by
    /// default.
    pub name: String,
    /// The camera it comes from (`info/source`), e.g. a panoptes node name.
    pub source: String,
    /// The sensor size (`info/sizeX`, `info/sizeY`; written for events and frames).
    pub geometry: crate::Geometry,
}

impl OutputStream {
    /// A stream of `kind` named after it (`events`, `frames`, `imu`, `triggers`) from camera
    /// `source`.
    #[must_use]
    pub fn new(kind: StreamKind, source: &str, geometry: crate::Geometry) -> OutputStream {
        let name = match &kind {
            StreamKind::Events => "events",
            StreamKind::Frames => "frames",
            StreamKind::Imu => "imu",
            StreamKind::Triggers => "triggers",
            StreamKind::Other(_) => "other",
        };
        OutputStream {
            kind,
            name: name.to_owned(),
            source: source.to_owned(),
            geometry,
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

fn corrupt(offset: u64, reason: impl Into<String>) -> CodecError {
    CodecError::Corrupt {
        offset,
        reason: reason.into(),
    }
}

fn bad(offset: u64, what: &str) -> impl FnOnce(Bad) -> CodecError + '_ {
    move |b| corrupt(offset, format!("{what}: {}", b.0))
}
