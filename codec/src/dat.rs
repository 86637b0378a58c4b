//! Prophesee DAT files of CD events.
//!
//! An ASCII header of lines `% keyword value` (`% Width 1280`, `% Height 720`,
//! `% Version 2`, ...), then two bytes: the event type (0 Event2d, 12 EventCD) and the event
//! size (8), then 8-byte little-endian records: `u32` timestamp (microseconds) and `u32`
//! packed `x` (bits 0..14), `y` (bits 14..28), `p` (bits 28..32).
//!
//! ```
//! use panoptes_codec::dat::{DatReader, DatWriter};
//! use panoptes_codec::{Event, EventReader, EventWriter, Geometry};
//!
//! let g = Geometry { width: 1280, height: 720 };
//! let mut file = Vec::new();
//! let mut w = DatWriter::new(&mut file, Some(g))?;
//! w.write(&[Event::new(3, 1279, 719, 1)])?;
//! w.finish()?;
//! drop(w);
//! let mut r = DatReader::new(file.as_slice())?;
//! assert_eq!(r.geometry(), Some(g));
//! let mut out = Vec::new();
//! r.read(&mut out, 10)?;
//! assert_eq!(out, [Event::new(3, 1279, 719, 1)]);
//! # Ok::<(), panoptes_codec::CodecError>(())
//! ```

use std::io::{BufRead, BufReader, Read, Write};

use panoptes_proto::Event;

use crate::error::{InvalidArgument, Unsupported};
use crate::{CodecError, EventReader, EventWriter, Geometry};

/// Event type byte of CD events.
pub const EVENT_TYPE_CD: u8 = 12;

fn corrupt(offset: u64, reason: impl Into<String>) -> CodecError {
    CodecError::Corrupt {
        offset,
        reason: reason.into(),
    }
}

/// Reads a DAT file of CD events.
#[derive(Debug)]
pub struct DatReader<R: Read> {
    input: BufReader<R>,
    geometry: Option<Geometry>,
    header: Vec<String>,
    offset: u64,
    buf: Vec<u8>,
}

impl<R: Read> DatReader<R> {
    /// Reads the header and the event type and size bytes.
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] when truncated, [`CodecError::Unsupported`] for an event type
    /// or size other than CD / 8 bytes, [`CodecError::Io`].
    pub fn new(input: R) -> Result<Self, CodecError> {
        let mut input = BufReader::with_capacity(1 << 16, input);
        let mut header = Vec::new();
        let mut offset = 0u64;
        let (mut width, mut height) = (None, None);
        loop {
            let first = input.fill_buf()?.first().copied();
            if first != Some(b'%') {
                break;
            }
            let mut line = Vec::new();
            let n = (&mut input).take(1 << 16).read_until(b'\n', &mut line)?;
            offset += n as u64;
            let text = String::from_utf8_lossy(&line);
            let text = text.trim_end_matches(['\n', '\r']).to_owned();
            let body = text.trim_start_matches('%').trim();
            let mut words = body.split_whitespace();
            match (words.next(), words.next()) {
                (Some("Width"), Some(v)) => width = v.parse::<u32>().ok(),
                (Some("Height"), Some(v)) => height = v.parse::<u32>().ok(),
                _ => {}
            }
            let end = body == "end";
            header.push(text);
            if end {
                break;
            }
        }
        let mut ts = [0u8; 2];
        input
            .read_exact(&mut ts)
            .map_err(|_| corrupt(offset, "truncated DAT header (no event type and size)"))?;
        if ts[0] != EVENT_TYPE_CD && ts[0] != 0 {
            return Err(Unsupported::DatEventType { ty: ts[0] }.into());
        }
        if ts[1] != 8 {
            return Err(Unsupported::DatEventSize { size: ts[1] }.into());
        }
        let geometry = match (width, height) {
            (Some(width), Some(height)) => Some(Geometry { width, height }),
            _ => None,
        };
        Ok(DatReader {
            input,
            geometry,
            header,
            offset: offset + 2,
            buf: Vec::new(),
        })
    }

    /// The header lines (with their `%`).
    #[must_use]
    pub fn header(&self) -> &[String] {
        &self.header
    }
}

impl<R: Read> EventReader for DatReader<R> {
    fn geometry(&self) -> Option<Geometry> {
        self.geometry
    }

    fn read(&mut self, out: &mut Vec<Event>, max: usize) -> Result<usize, CodecError> {
        let want = max.min(1 << 20) * 8;
        self.buf.clear();
        let got = (&mut self.input)
            .take(want as u64)
            .read_to_end(&mut self.buf)?;
        if got % 8 != 0 {
            return Err(corrupt(
                self.offset + (got - got % 8) as u64,
                "DAT data ends inside a record",
            ));
        }
        out.reserve(got / 8);
        out.extend(self.buf.chunks_exact(8).map(|c| {
            let t = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            let w = u32::from_le_bytes([c[4], c[5], c[6], c[7]]);
            // The masks keep x and y within 14 bits, so the casts cannot truncate.
            Event::new(
                i64::from(t),
                (w & 0x3FFF) as u16,
                ((w >> 14) & 0x3FFF) as u16,
                u8::from(w >> 28 != 0),
            )
        }));
        self.offset += got as u64;
        Ok(got / 8)
    }
}

/// Writes a DAT file of CD events (timestamps must fit in `u32`, x and y in 14 bits).
#[derive(Debug)]
pub struct DatWriter<W: Write> {
    out: std::io::BufWriter<W>,
    buf: Vec<u8>,
}

impl<W: Write> DatWriter<W> {
    /// Writes the header and the event type and size bytes.
    ///
    /// # Errors
    /// [`CodecError::Io`].
    pub fn new(out: W, geometry: Option<Geometry>) -> Result<Self, CodecError> {
        let mut out = std::io::BufWriter::with_capacity(1 << 16, out);
        writeln!(out, "% Data file containing CD events")?;
        writeln!(out, "% Version 2")?;
        if let Some(g) = geometry {
            writeln!(out, "% Width {}", g.width)?;
            writeln!(out, "% Height {}", g.height)?;
        }
        out.write_all(&[EVENT_TYPE_CD, 8])?;
        Ok(DatWriter {
            out,
            buf: Vec::new(),
        })
    }
}

impl<W: Write> EventWriter for DatWriter<W> {
    fn write(&mut self, events: &[Event]) -> Result<(), CodecError> {
        self.buf.clear();
        for e in events {
            let t = u32::try_from(e.t)
                .map_err(|_| CodecError::Invalid(InvalidArgument::DatTimestamp { t: e.t }))?;
            if e.x > 0x3FFF || e.y > 0x3FFF {
                return Err(InvalidArgument::DatPixel { x: e.x, y: e.y }.into());
            }
            let w = u32::from(e.x) | (u32::from(e.y) << 14) | (u32::from(e.p != 0) << 28);
            self.buf.extend_from_slice(&t.to_le_bytes());
            self.buf.extend_from_slice(&w.to_le_bytes());
        }
        self.out.write_all(&self.buf)?;
        Ok(())
    }

    fn finish(&mut self) -> Result<(), CodecError> {
        self.out.flush()?;
        Ok(())
    }
}
