//! CSV (`t,x,y,p`) and numpy `.npy` structured arrays of events.
//!
//! CSV: one event per line, `t,x,y,p` (t in microseconds, p 1 = ON; `true`/`false` also
//! read), with an optional header line. A header in the style `t,x@320,y@240,on` declares the
//! geometry. [`CsvWriter`] writes such a header.
//!
//! npy: a 1-D structured array with the fields `t` (`<i8`), `x` (`<u2`), `y` (`<u2`) and `p`
//! (`u1`), packed (13 bytes per event, fields in any order), npy format versions 1, 2 and 3.
//! [`NpyWriter`] writes version 1 with the fields in that order and patches the shape at
//! [`EventWriter::finish`].
//!
//! ```
//! use panoptes_codec::text::{CsvReader, CsvWriter, NpyReader, NpyWriter};
//! use panoptes_codec::{Event, EventReader, EventWriter, Geometry};
//!
//! let events = [Event::new(5, 1, 2, 1), Event::new(7, 3, 4, 0)];
//! let mut csv = Vec::new();
//! let mut w = CsvWriter::new(&mut csv, Some(Geometry { width: 320, height: 240 }))?;
//! w.write(&events)?;
//! w.finish()?;
//! drop(w);
//! assert!(csv.starts_with(b"t,x@320,y@240,on\n5,1,2,1\n"));
//! let mut r = CsvReader::new(csv.as_slice())?;
//! let mut out = Vec::new();
//! r.read(&mut out, 100)?;
//! assert_eq!(out, events);
//!
//! let mut npy = std::io::Cursor::new(Vec::new());
//! let mut w = NpyWriter::new(&mut npy)?;
//! w.write(&events)?;
//! w.finish()?;
//! drop(w);
//! let mut r = NpyReader::new(npy.get_ref().as_slice())?;
//! assert_eq!(r.len(), 2);
//! let mut out = Vec::new();
//! r.read(&mut out, 100)?;
//! assert_eq!(out, events);
//! # Ok::<(), panoptes_codec::CodecError>(())
//! ```

use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};

use panoptes_proto::Event;

use crate::error::{InvalidArgument, Unsupported};
use crate::{CodecError, EventReader, EventWriter, Geometry, npy};

fn corrupt(offset: u64, reason: impl Into<String>) -> CodecError {
    CodecError::Corrupt {
        offset,
        reason: reason.into(),
    }
}

/// Reads `t,x,y,p` lines.
#[derive(Debug)]
pub struct CsvReader<R: Read> {
    input: BufReader<R>,
    geometry: Option<Geometry>,
    /// A first line that was data, not a header.
    first: Option<Event>,
    line: Vec<u8>,
    offset: u64,
    done: bool,
}

fn parse_field<T: std::str::FromStr>(s: &[u8]) -> Option<T> {
    std::str::from_utf8(s).ok()?.trim().parse().ok()
}

fn parse_line(line: &[u8]) -> Option<Event> {
    let mut it = line.split(|&b| b == b',');
    let t = parse_field::<i64>(it.next()?)?;
    let x = parse_field::<u16>(it.next()?)?;
    let y = parse_field::<u16>(it.next()?)?;
    let p = it.next()?;
    let p = match std::str::from_utf8(p).ok()?.trim() {
        "1" | "true" | "True" => 1,
        "0" | "false" | "False" | "-1" => 0,
        _ => return None,
    };
    if it.next().is_some() {
        return None;
    }
    Some(Event::new(t, x, y, p))
}

/// `x@320` -> 320.
fn header_size(field: &str) -> Option<u32> {
    field.split_once('@')?.1.trim().parse().ok()
}

impl<R: Read> CsvReader<R> {
    /// Reads the first line (a header or the first event).
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] when the first line is neither, [`CodecError::Io`].
    pub fn new(input: R) -> Result<Self, CodecError> {
        let mut r = CsvReader {
            input: BufReader::with_capacity(1 << 16, input),
            geometry: None,
            first: None,
            line: Vec::new(),
            offset: 0,
            done: false,
        };
        if !r.next_line()? {
            r.done = true;
            return Ok(r);
        }
        let text = String::from_utf8_lossy(&r.line).into_owned();
        if let Some(e) = parse_line(&r.line) {
            r.first = Some(e);
        } else {
            let fields: Vec<&str> = text.split(',').map(str::trim).collect();
            let looks_like_header = fields.len() == 4
                && fields
                    .iter()
                    .all(|f| f.starts_with(|c: char| c.is_alphabetic()));
            if !looks_like_header {
                return Err(corrupt(0, format!("not a t,x,y,p CSV line: {text:?}")));
            }
            if let (Some(width), Some(height)) = (header_size(fields[1]), header_size(fields[2])) {
                r.geometry = Some(Geometry { width, height });
            }
        }
        Ok(r)
    }

    /// Reads the next non-empty line into `self.line` (without the line end).
    fn next_line(&mut self) -> Result<bool, CodecError> {
        loop {
            self.line.clear();
            let n = self.input.read_until(b'\n', &mut self.line)?;
            if n == 0 {
                return Ok(false);
            }
            self.offset += n as u64;
            while matches!(self.line.last(), Some(b'\n' | b'\r')) {
                self.line.pop();
            }
            if !self.line.is_empty() {
                return Ok(true);
            }
        }
    }
}

impl<R: Read> EventReader for CsvReader<R> {
    fn geometry(&self) -> Option<Geometry> {
        self.geometry
    }

    fn read(&mut self, out: &mut Vec<Event>, max: usize) -> Result<usize, CodecError> {
        let mut n = 0;
        if n < max
            && let Some(e) = self.first.take()
        {
            out.push(e);
            n += 1;
        }
        while n < max && !self.done {
            let start = self.offset;
            if !self.next_line()? {
                self.done = true;
                break;
            }
            let e = parse_line(&self.line).ok_or_else(|| {
                corrupt(
                    start,
                    format!(
                        "not a t,x,y,p CSV line: {:?}",
                        String::from_utf8_lossy(&self.line)
                    ),
                )
            })?;
            out.push(e);
            n += 1;
        }
        Ok(n)
    }
}

/// Writes `t,x,y,p` lines after a header (`t,x@W,y@H,on` with a geometry, `t,x,y,on`
/// without).
#[derive(Debug)]
pub struct CsvWriter<W: Write> {
    out: std::io::BufWriter<W>,
}

impl<W: Write> CsvWriter<W> {
    /// Writes the header.
    ///
    /// # Errors
    /// [`CodecError::Io`].
    pub fn new(out: W, geometry: Option<Geometry>) -> Result<Self, CodecError> {
        let mut out = std::io::BufWriter::with_capacity(1 << 16, out);
        match geometry {
            Some(g) => writeln!(out, "t,x@{},y@{},on", g.width, g.height)?,
            None => writeln!(out, "t,x,y,on")?,
        }
        Ok(CsvWriter { out })
    }
}

impl<W: Write> EventWriter for CsvWriter<W> {
    fn write(&mut self, events: &[Event]) -> Result<(), CodecError> {
        for e in events {
            writeln!(self.out, "{},{},{},{}", e.t, e.x, e.y, u8::from(e.p != 0))?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), CodecError> {
        self.out.flush()?;
        Ok(())
    }
}

/// Byte offsets of the four fields inside a 13-byte npy record.
#[derive(Debug, Clone, Copy)]
struct NpyLayout {
    t: usize,
    x: usize,
    y: usize,
    p: usize,
}

/// Reads a 1-D structured `.npy` array of events.
#[derive(Debug)]
pub struct NpyReader<R: Read> {
    input: R,
    layout: NpyLayout,
    left: u64,
    offset: u64,
    buf: Vec<u8>,
}

/// Parses `[('t', '<i8'), ('x', '<u2'), ...]` into (name, type) pairs.
fn parse_descr(s: &str) -> Option<Vec<(String, String)>> {
    let s = s.strip_prefix('[')?;
    let end = s.find(']')?;
    let body = &s[..end];
    let mut fields = Vec::new();
    let mut rest = body;
    while let Some(open) = rest.find('(') {
        let close = rest[open..].find(')')? + open;
        let inner = &rest[open + 1..close];
        let parts: Vec<String> = inner
            .split(',')
            .map(|p| p.trim().trim_matches(|c| c == '\'' || c == '"').to_owned())
            .filter(|p| !p.is_empty())
            .collect();
        if parts.len() != 2 {
            return None;
        }
        fields.push((parts[0].clone(), parts[1].clone()));
        rest = &rest[close + 1..];
    }
    Some(fields)
}

fn parse_npy_header(header: &npy::Header) -> Result<(NpyLayout, u64), CodecError> {
    let unsupported = CodecError::Unsupported;
    let descr = header.descr.as_str();
    let fields = parse_descr(descr).ok_or_else(|| {
        unsupported(Unsupported::NpyEventDtype {
            dtype: descr.split(']').next().unwrap_or(descr).to_owned(),
        })
    })?;
    let mut off = 0;
    let (mut t, mut x, mut y, mut p) = (None, None, None, None);
    for (name, ty) in &fields {
        let ty = ty.as_str();
        let (slot, size) = match (name.as_str(), ty) {
            ("t", "<i8") => (&mut t, 8),
            ("x", "<u2") => (&mut x, 2),
            ("y", "<u2") => (&mut y, 2),
            ("p", "|u1" | "u1" | "<u1" | "|b1" | "?") => (&mut p, 1),
            _ => {
                return Err(unsupported(Unsupported::NpyEventField {
                    name: name.clone(),
                    ty: ty.to_owned(),
                }));
            }
        };
        if slot.is_some() {
            return Err(unsupported(Unsupported::NpyDuplicateField {
                name: name.clone(),
            }));
        }
        *slot = Some(off);
        off += size;
    }
    let (Some(t), Some(x), Some(y), Some(p)) = (t, x, y, p) else {
        return Err(unsupported(Unsupported::NpyMissingFields {
            fields: fields.into_iter().map(|f| f.0).collect(),
        }));
    };
    if header.fortran_order {
        // Irrelevant for 1-D arrays, but a 1-D array never says True.
        return Err(unsupported(Unsupported::NpyFortranEvents));
    }
    let [n] = header.shape[..] else {
        return Err(unsupported(Unsupported::NpyEventShape {
            shape: header.shape.clone(),
        }));
    };
    Ok((NpyLayout { t, x, y, p }, n as u64))
}

impl<R: Read> NpyReader<R> {
    /// Reads and checks the npy header.
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] for a malformed header, [`CodecError::Unsupported`] for another
    /// dtype or shape, [`CodecError::Io`].
    pub fn new(mut input: R) -> Result<Self, CodecError> {
        let header = npy::Header::read(&mut input)?;
        let (layout, left) = parse_npy_header(&header)?;
        Ok(NpyReader {
            input,
            layout,
            left,
            offset: header.data_offset as u64,
            buf: Vec::new(),
        })
    }

    /// Events not yet read.
    #[must_use]
    pub fn len(&self) -> u64 {
        self.left
    }

    /// True when every event has been read.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.left == 0
    }
}

impl<R: Read> EventReader for NpyReader<R> {
    fn geometry(&self) -> Option<Geometry> {
        None
    }

    fn read(&mut self, out: &mut Vec<Event>, max: usize) -> Result<usize, CodecError> {
        let n = (self.left.min(max as u64) as usize).min(1 << 20);
        if n == 0 {
            return Ok(0);
        }
        self.buf.resize(n * 13, 0);
        self.input.read_exact(&mut self.buf).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                corrupt(
                    self.offset,
                    format!("npy data truncated ({} events missing)", self.left),
                )
            } else {
                CodecError::Io(e)
            }
        })?;
        let l = self.layout;
        out.reserve(n);
        out.extend(self.buf.chunks_exact(13).map(|c| {
            let mut t = [0u8; 8];
            t.copy_from_slice(&c[l.t..l.t + 8]);
            Event::new(
                i64::from_le_bytes(t),
                u16::from_le_bytes([c[l.x], c[l.x + 1]]),
                u16::from_le_bytes([c[l.y], c[l.y + 1]]),
                u8::from(c[l.p] != 0),
            )
        }));
        self.left -= n as u64;
        self.offset += n as u64 * 13;
        Ok(n)
    }
}

/// Total npy preamble + header length written by [`NpyWriter`] (a multiple of 64).
const NPY_HEADER_LEN: usize = 192;

/// Writes a version-1 `.npy` structured array; the shape is patched at `finish`.
#[derive(Debug)]
pub struct NpyWriter<W: Write + Seek> {
    out: W,
    base: u64,
    count: u64,
    buf: Vec<u8>,
    finished: bool,
}

fn npy_header(count: u64) -> Vec<u8> {
    npy::header_bytes(
        "[('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', '|u1')]",
        &[usize::try_from(count).unwrap_or(usize::MAX)],
        NPY_HEADER_LEN,
    )
}

impl<W: Write + Seek> NpyWriter<W> {
    /// Writes a placeholder header.
    ///
    /// # Errors
    /// [`CodecError::Io`].
    pub fn new(mut out: W) -> Result<Self, CodecError> {
        let base = out.stream_position()?;
        out.write_all(&npy_header(0))?;
        Ok(NpyWriter {
            out,
            base,
            count: 0,
            buf: Vec::new(),
            finished: false,
        })
    }
}

impl<W: Write + Seek> EventWriter for NpyWriter<W> {
    fn write(&mut self, events: &[Event]) -> Result<(), CodecError> {
        if self.finished {
            return Err(InvalidArgument::NpyWriterFinished.into());
        }
        self.buf.clear();
        for e in events {
            self.buf.extend_from_slice(&e.t.to_le_bytes());
            self.buf.extend_from_slice(&e.x.to_le_bytes());
            self.buf.extend_from_slice(&e.y.to_le_bytes());
            self.buf.push(u8::from(e.p != 0));
        }
        self.out.write_all(&self.buf)?;
        self.count += events.len() as u64;
        Ok(())
    }

    fn finish(&mut self) -> Result<(), CodecError> {
        if self.finished {
            return Err(InvalidArgument::NpyWriterFinished.into());
        }
        self.finished = true;
        self.out.seek(SeekFrom::Start(self.base))?;
        self.out.write_all(&npy_header(self.count))?;
        self.out.seek(SeekFrom::End(0))?;
        self.out.flush()?;
        Ok(())
    }
}
