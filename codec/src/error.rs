//! Errors of the codecs.

use std::path::PathBuf;

use crate::aedat::StreamKind;

/// A file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// Reading or writing the underlying file failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The bytes are not what the format says at `offset` (bytes from the start of the input).
    #[error("corrupt input at byte {offset}: {reason}")]
    Corrupt {
        /// Byte offset of the problem.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// The file uses a feature this crate does not read (named).
    #[error("unsupported: {0}")]
    Unsupported(Unsupported),
    /// An MCAP record is corrupt or unreadable; `offset` is the byte where the reader was
    /// (the summary, or the chunk being read).
    #[error("MCAP: corrupt input at byte {offset}: {source}")]
    Mcap {
        /// Byte offset of the record (or the summary position).
        offset: u64,
        /// What the `mcap` crate found.
        #[source]
        source: ::mcap::McapError,
    },
    /// The MCAP file's topics do not fit what was asked.
    #[error("MCAP: {0}")]
    Topic(#[from] crate::mcap::TopicError),
    /// A message of an MCAP topic is not the message its schema says (decoded by a crate
    /// above this one, whose error is the source).
    #[error("MCAP: {topic}: a message logged at {log_time_ns} ns does not decode: {source}")]
    Message {
        /// The topic.
        topic: String,
        /// The message's log time, nanoseconds.
        log_time_ns: u64,
        /// What the decoder found.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The caller's arguments are invalid (an output slice of the wrong length, ...).
    #[error("invalid argument: {0}")]
    Invalid(InvalidArgument),
}

impl From<Unsupported> for CodecError {
    fn from(u: Unsupported) -> Self {
        CodecError::Unsupported(u)
    }
}

impl From<InvalidArgument> for CodecError {
    fn from(i: InvalidArgument) -> Self {
        CodecError::Invalid(i)
    }
}

/// A feature of a file (or of the events to write) that this crate does not handle
/// ([`CodecError::Unsupported`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Unsupported {
    /// An EVT 2.0 time gap beyond what the encoder emits.
    #[error("time gap of {loops} loops of 2^34 us is too large to encode")]
    Evt2TimeGap {
        /// The gap in loops of 2^34 us.
        loops: u64,
    },
    /// An EVT 3.0 time gap beyond what the encoder emits.
    #[error("EVT3 time gap of {gap_us} us is too large to encode")]
    Evt3TimeGap {
        /// The gap in microseconds.
        gap_us: u64,
    },
    /// A RAW header with neither a `format` nor an `evt` key.
    #[error("RAW header has neither `format` nor `evt`")]
    RawNoFormat,
    /// A RAW header's `evt` value names no known format.
    #[error("RAW evt {evt}")]
    RawEvt {
        /// The header's `evt` value.
        evt: String,
    },
    /// A RAW header's `format` names no known format.
    #[error("RAW format {format}")]
    RawFormat {
        /// The header's format name.
        format: String,
    },
    /// An event file extension [`crate::open`] / [`crate::create`] do not know.
    #[error(
        "{}: unknown event file extension (use .raw, .aedat4, .dat, .csv or .npy)",
        path.display()
    )]
    FileExtension {
        /// The file.
        path: PathBuf,
    },
    /// An npy event file whose dtype is not a structured dtype.
    #[error(
        "npy dtype {dtype}: expected the structured dtype [('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', 'u1')]"
    )]
    NpyEventDtype {
        /// The dtype (up to its first `]`).
        dtype: String,
    },
    /// A field of an npy event file's dtype with another name or type.
    #[error("npy field ({name:?}, {ty:?}): expected t <i8, x <u2, y <u2, p u1")]
    NpyEventField {
        /// The field name.
        name: String,
        /// The field's type code.
        ty: String,
    },
    /// A field named twice in an npy event file's dtype.
    #[error("npy duplicate field {name:?}")]
    NpyDuplicateField {
        /// The field name.
        name: String,
    },
    /// An npy event file's dtype lacks one of `t`, `x`, `y`, `p`.
    #[error("npy dtype with fields {fields:?}: t, x, y and p are all needed")]
    NpyMissingFields {
        /// The fields the dtype has.
        fields: Vec<String>,
    },
    /// A Fortran-ordered npy event file.
    #[error("npy Fortran-ordered array")]
    NpyFortranEvents,
    /// An npy event file that is not 1-D.
    #[error("npy array of shape {shape:?}: expected 1-D")]
    NpyEventShape {
        /// The array's shape.
        shape: Vec<usize>,
    },
    /// An npy format version other than 1, 2 and 3.
    #[error("npy format version {major}")]
    NpyVersion {
        /// The major version byte.
        major: u8,
    },
    /// An npy array of a dtype the reader does not take.
    #[error("npy dtype `{dtype}`: {expected}")]
    NpyDtype {
        /// The array's dtype.
        dtype: String,
        /// What the reader takes (`expected float32`, ...).
        expected: &'static str,
    },
    /// A multi-dimensional npy array in Fortran order.
    #[error(
        "npy array in Fortran order (shape {shape:?}); save it in C order (numpy.ascontiguousarray)"
    )]
    NpyFortranOrder {
        /// The array's shape.
        shape: Vec<usize>,
    },
    /// A DAT file of another event type than CD.
    #[error("DAT event type {ty} (only CD events, type 12, are read)")]
    DatEventType {
        /// The header's event type.
        ty: u8,
    },
    /// A DAT file whose events are not 8 bytes.
    #[error("DAT event size {size}")]
    DatEventSize {
        /// The header's event size in bytes.
        size: u8,
    },
    /// An AEDAT4 compression code this crate does not decode.
    #[error("AEDAT4 compression code {code}")]
    Aedat4Compression {
        /// The IOHeader's compression code.
        code: i32,
    },
}

/// An argument the codecs refuse ([`CodecError::Invalid`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum InvalidArgument {
    /// A negative or decreasing timestamp given to an encoder.
    #[error("event {index}: timestamp {t} after {last_t} (must be >= 0 and non-decreasing)")]
    Timestamp {
        /// Index of the event in the slice.
        index: usize,
        /// Its timestamp.
        t: i64,
        /// The timestamp it must not precede.
        last_t: i64,
    },
    /// An address beyond the 11 bits of the EVT formats.
    #[error("event {index}: address ({x}, {y}) beyond 11 bits")]
    Address {
        /// Index of the event in the slice.
        index: usize,
        /// Its x.
        x: u16,
        /// Its y.
        y: u16,
    },
    /// An output slice shorter than the events a decode yields.
    #[error("output slice of {len} events is too short for {need} events")]
    OutputTooShort {
        /// Events the slice holds.
        len: usize,
        /// Events the bytes decode to.
        need: usize,
    },
    /// A RAW header without a geometry, given to [`crate::evt::RawWriter::with_header`].
    #[error("RAW header without geometry")]
    RawNoGeometry,
    /// A RAW writer used after `finish`.
    #[error("write after finish")]
    RawWriterFinished,
    /// An event outside the RAW writer's geometry.
    #[error("event {index} at ({x}, {y}) outside the {width}x{height} geometry")]
    OutsideGeometry {
        /// Index of the event in the slice.
        index: usize,
        /// Its x.
        x: u16,
        /// Its y.
        y: u16,
        /// Geometry width.
        width: u32,
        /// Geometry height.
        height: u32,
    },
    /// The npy event writer used after `finish`.
    #[error("the npy writer is finished")]
    NpyWriterFinished,
    /// An npy shape that does not match the number of values.
    #[error("npy: shape {shape:?} needs {need} values, have {have}")]
    NpyShape {
        /// The shape.
        shape: Vec<usize>,
        /// Values the shape needs.
        need: usize,
        /// Values given.
        have: usize,
    },
    /// A timestamp beyond the DAT format's 32 bits.
    #[error("timestamp {t} does not fit a DAT file (u32)")]
    DatTimestamp {
        /// The timestamp.
        t: i64,
    },
    /// A pixel beyond the DAT format's 14 bits.
    #[error("pixel ({x}, {y}) does not fit a DAT file (14 bits)")]
    DatPixel {
        /// Its x.
        x: u16,
        /// Its y.
        y: u16,
    },
    /// An AEDAT4 writer with no stream.
    #[error("an AEDAT4 file needs a stream")]
    Aedat4NoStream,
    /// A stream index beyond the AEDAT4 format's 32-bit stream ids.
    #[error("stream id beyond i32")]
    Aedat4StreamId,
    /// A write of one kind to a stream of another kind.
    #[error("stream {stream} is a {} stream, not {}", is.identifier(), wanted.identifier())]
    Aedat4StreamKind {
        /// The stream's index.
        stream: usize,
        /// Its kind.
        is: StreamKind,
        /// The kind written.
        wanted: StreamKind,
    },
    /// A write to a stream index the writer does not have.
    #[error("the writer has no stream {stream} ({streams} streams)")]
    Aedat4NoStreamIndex {
        /// The index written to.
        stream: usize,
        /// Streams of the writer.
        streams: usize,
    },
    /// A write to a stream the AEDAT4 writer was not created with.
    #[error("the writer has no {} stream", stream.identifier())]
    Aedat4MissingStream {
        /// The stream written to.
        stream: StreamKind,
    },
    /// An AEDAT4 writer used after `finish`.
    #[error("the AEDAT4 writer is finished")]
    Aedat4WriterFinished,
    /// An AEDAT4 packet of 2 GiB or more.
    #[error("packet larger than 2 GiB")]
    Aedat4PacketSize,
    /// An AEDAT4 frame side beyond 32767 pixels.
    #[error("frame larger than 32767 pixels")]
    Aedat4FrameSize,
    /// An AEDAT4 frame whose pixel bytes do not match its size and format.
    #[error("frame has {got} pixel bytes, {expected} expected")]
    Aedat4FramePixels {
        /// Bytes given.
        got: usize,
        /// Bytes the size and format need.
        expected: usize,
    },
    /// An AEDAT4 decoding worker thread ended without a result (it panicked).
    #[error("an AEDAT4 worker thread failed")]
    Aedat4Worker,
}
