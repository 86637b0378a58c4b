//! [`RawReader`] and [`RawWriter`]: RAW files through `std::io`.

use std::io::{Read, Write};

use panoptes_proto::{Event, Trigger};

use super::header::{MAX_HEADER_BYTES, Scan};
use super::{EvtFormat, RawDecoder, RawEncoder, RawHeader};
use crate::error::InvalidArgument;
use crate::{BATCH_EVENTS, CodecError, EventReader, EventWriter, Geometry};

/// Bytes read from the input at a time (as large as the [`crate::open`] buffer, so that its
/// reads go straight into ours).
const CHUNK_BYTES: usize = 1 << 20;
/// Encoded bytes buffered before a write to the sink.
const FLUSH_BYTES: usize = 1 << 20;

/// Reads CD events from a RAW file, chunk by chunk.
#[derive(Debug)]
pub struct RawReader<R: Read> {
    inner: R,
    header: RawHeader,
    header_len: usize,
    format: EvtFormat,
    geometry: Option<Geometry>,
    decoder: RawDecoder,
    /// Bytes read from the input; `chunk[pos..len]` are not decoded yet (it starts with the
    /// bytes read with the header).
    chunk: Vec<u8>,
    pos: usize,
    len: usize,
    /// Bytes decoded at a time: their events fit in `events` whatever the words hold.
    step: usize,
    /// The decoded batch is `events[..n_events]` (`events` keeps its [`BATCH_EVENTS`]).
    events: Vec<Event>,
    n_events: usize,
    next: usize,
    done: bool,
    /// Added to every timestamp: the `t_offset_us` header key of files whose times were
    /// written relative to an offset (see [`RawWriter`]).
    t_offset_us: i64,
}

/// Header key holding the offset a [`RawWriter`] subtracted from every timestamp.
pub const T_OFFSET_KEY: &str = "t_offset_us";

/// The header's [`T_OFFSET_KEY`] (0 when absent), as [`RawReader`] and the replay reader add it.
///
/// # Errors
/// [`CodecError::Corrupt`] when the value is not an integer.
pub(crate) fn t_offset_of(header: &RawHeader) -> Result<i64, CodecError> {
    match header.get(T_OFFSET_KEY) {
        None => Ok(0),
        Some(v) => v.trim().parse::<i64>().map_err(|_| CodecError::Corrupt {
            offset: 0,
            reason: format!("header key {T_OFFSET_KEY} is not an integer: {v:?}"),
        }),
    }
}

/// First timestamps at or above this are written relative to an offset: RAW time words start at
/// 0, and reaching Unix-epoch microseconds (AEDAT4) would take ~10^8 time-high words.
const OFFSET_THRESHOLD_US: i64 = 1 << 32;

fn read_some<R: Read>(r: &mut R, buf: &mut [u8]) -> Result<usize, CodecError> {
    loop {
        match r.read(buf) {
            Ok(n) => return Ok(n),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
}

/// The most bytes of `format` whose decoding writes at most `events` events, whatever the
/// words and the decoder's state (a carried partial word completes to at most one word more).
fn step_for(format: EvtFormat, events: usize) -> usize {
    use super::{Evt2State, Evt3State, Evt21State, WordFormat};
    let (word, most) = match format {
        EvtFormat::Evt3 => (Evt3State::WORD, Evt3State::MAX_PER_WORD),
        EvtFormat::Evt2 => (Evt2State::WORD, Evt2State::MAX_PER_WORD),
        EvtFormat::Evt21 | EvtFormat::Evt21Legacy => {
            (Evt21State::<false>::WORD, Evt21State::<false>::MAX_PER_WORD)
        }
    };
    (events / most).saturating_sub(1).max(1) * word
}

impl<R: Read> RawReader<R> {
    /// Reads the header and prepares the decoder it names.
    ///
    /// # Errors
    /// [`CodecError::Io`], a corrupt header, or an unsupported format.
    pub fn new(mut inner: R) -> Result<Self, CodecError> {
        let mut buf = Vec::new();
        let mut block = vec![0u8; 4096];
        let mut eof = false;
        let (header, header_len) = loop {
            match RawHeader::scan(&buf, eof)? {
                Scan::Done(h, n) => break (h, n),
                Scan::NeedMore => {
                    if buf.len() > MAX_HEADER_BYTES {
                        return Err(CodecError::Corrupt {
                            offset: buf.len() as u64,
                            reason: "RAW header too long".into(),
                        });
                    }
                    let n = read_some(&mut inner, &mut block)?;
                    eof = n == 0;
                    buf.extend_from_slice(&block[..n]);
                }
            }
        };
        let format = header.format()?;
        let geometry = header.geometry();
        let mut chunk = buf.split_off(header_len);
        let len = chunk.len();
        chunk.resize(len.max(CHUNK_BYTES), 0);
        let t_offset_us = t_offset_of(&header)?;
        Ok(RawReader {
            inner,
            decoder: RawDecoder::new(format, geometry),
            t_offset_us,
            header,
            header_len,
            format,
            geometry,
            chunk,
            pos: 0,
            len,
            step: step_for(format, BATCH_EVENTS),
            events: Vec::new(),
            n_events: 0,
            next: 0,
            done: false,
        })
    }

    /// The file's header.
    #[must_use]
    pub fn header(&self) -> &RawHeader {
        &self.header
    }

    /// Bytes of header before the event words.
    #[must_use]
    pub fn header_len(&self) -> usize {
        self.header_len
    }

    /// The word format.
    #[must_use]
    pub fn format(&self) -> EvtFormat {
        self.format
    }

    /// CD events dropped so far (outside the geometry).
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.decoder.dropped()
    }

    /// Moves the external triggers decoded so far to `out`.
    pub fn take_triggers(&mut self, out: &mut Vec<Trigger>) {
        self.decoder.take_triggers(out);
    }

    /// Decodes the next batch into `self.events[..self.n_events]` (with the time offset
    /// added); false at the end.
    fn refill(&mut self) -> Result<bool, CodecError> {
        if self.events.is_empty() {
            self.events = vec![Event::default(); BATCH_EVENTS];
        }
        self.n_events = 0;
        self.next = 0;
        loop {
            if self.pos == self.len {
                let n = read_some(&mut self.inner, &mut self.chunk)?;
                if n == 0 {
                    self.done = true;
                    self.decoder.finish().map_err(|e| match e {
                        CodecError::Corrupt { offset, reason } => CodecError::Corrupt {
                            offset: offset + self.header_len as u64,
                            reason,
                        },
                        other => other,
                    })?;
                    return Ok(false);
                }
                (self.pos, self.len) = (0, n);
            }
            let end = self.len.min(self.pos + self.step);
            let n = self
                .decoder
                .decode(&self.chunk[self.pos..end], &mut self.events)?;
            self.pos = end;
            if n > 0 {
                self.n_events = n;
                if self.t_offset_us != 0 {
                    for e in &mut self.events[..n] {
                        e.t += self.t_offset_us;
                    }
                }
                return Ok(true);
            }
        }
    }
}

impl<R: Read> EventReader for RawReader<R> {
    fn geometry(&self) -> Option<Geometry> {
        self.geometry
    }

    fn read(&mut self, out: &mut Vec<Event>, max: usize) -> Result<usize, CodecError> {
        if max == 0 {
            return Ok(0);
        }
        if self.next == self.n_events && (self.done || !self.refill()?) {
            return Ok(0);
        }
        let take = (self.n_events - self.next).min(max);
        out.extend_from_slice(&self.events[self.next..self.next + take]);
        self.next += take;
        Ok(take)
    }

    fn next_batch<'a>(
        &'a mut self,
        _scratch: &'a mut Vec<Event>,
    ) -> Result<&'a [Event], CodecError> {
        if self.next == self.n_events && (self.done || !self.refill()?) {
            return Ok(&[]);
        }
        let batch = &self.events[self.next..self.n_events];
        self.next = self.n_events;
        Ok(batch)
    }
}

/// Writes CD events as a RAW file (EVT 3.0, 2.0 or 2.1).
#[derive(Debug)]
///
/// The header is written with the first events: when the first timestamp is 2^32 us or more
/// (Unix-epoch times from AEDAT4), times are written relative to that time rounded down to a
/// whole second, and the offset is stored in the header key `t_offset_us`. [`RawReader`] adds it
/// back; other tools see a valid file whose time starts near 0.
pub struct RawWriter<W: Write> {
    inner: W,
    encoder: RawEncoder,
    geometry: Geometry,
    buf: Vec<u8>,
    finished: bool,
    /// The header, until the first write decides the time offset.
    pending_header: Option<RawHeader>,
    t_offset_us: i64,
    shifted: Vec<Event>,
}

impl<W: Write> RawWriter<W> {
    /// Writes a header for `format` and `geometry` and prepares the encoder.
    ///
    /// # Errors
    /// [`CodecError::Io`].
    pub fn new(inner: W, format: EvtFormat, geometry: Geometry) -> Result<Self, CodecError> {
        Self::with_header(inner, &RawHeader::new(format, geometry))
    }

    /// Writes `header` (which must name a format and geometry) and prepares the encoder.
    ///
    /// # Errors
    /// [`CodecError::Io`]; [`CodecError::Invalid`] when the header lacks a format or geometry.
    pub fn with_header(inner: W, header: &RawHeader) -> Result<Self, CodecError> {
        let format = header.format()?;
        let geometry = header
            .geometry()
            .ok_or(CodecError::Invalid(InvalidArgument::RawNoGeometry))?;
        Ok(RawWriter {
            inner,
            encoder: RawEncoder::new(format),
            geometry,
            buf: Vec::with_capacity(FLUSH_BYTES + 4096),
            finished: false,
            pending_header: Some(header.clone()),
            t_offset_us: 0,
            shifted: Vec::new(),
        })
    }

    fn write_header(&mut self, first_t: Option<i64>) -> Result<(), CodecError> {
        let Some(mut header) = self.pending_header.take() else {
            return Ok(());
        };
        if let Some(t) = first_t
            && t >= OFFSET_THRESHOLD_US
        {
            self.t_offset_us = t - t.rem_euclid(1_000_000);
            header.set(T_OFFSET_KEY, &self.t_offset_us.to_string());
        }
        header.write(&mut self.inner)
    }

    /// The sink.
    #[must_use]
    pub fn get_ref(&self) -> &W {
        &self.inner
    }

    /// The sink (call [`EventWriter::finish`] first).
    #[must_use]
    pub fn into_inner(self) -> W {
        self.inner
    }
}

impl<W: Write> EventWriter for RawWriter<W> {
    fn write(&mut self, events: &[Event]) -> Result<(), CodecError> {
        if self.finished {
            return Err(InvalidArgument::RawWriterFinished.into());
        }
        if let Some((i, e)) = events.iter().enumerate().find(|(_, e)| {
            u32::from(e.x) >= self.geometry.width || u32::from(e.y) >= self.geometry.height
        }) {
            return Err(InvalidArgument::OutsideGeometry {
                index: i,
                x: e.x,
                y: e.y,
                width: self.geometry.width,
                height: self.geometry.height,
            }
            .into());
        }
        if self.pending_header.is_some() {
            if events.is_empty() {
                return Ok(());
            }
            self.write_header(events.first().map(|e| e.t))?;
        }
        if self.t_offset_us == 0 {
            self.encoder.encode(events, &mut self.buf)?;
        } else {
            self.shifted.clear();
            self.shifted.extend(events.iter().map(|e| Event {
                t: e.t - self.t_offset_us,
                ..*e
            }));
            self.encoder.encode(&self.shifted, &mut self.buf)?;
        }
        if self.buf.len() >= FLUSH_BYTES {
            self.inner.write_all(&self.buf)?;
            self.buf.clear();
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), CodecError> {
        if self.finished {
            return Ok(());
        }
        self.write_header(None)?;
        self.inner.write_all(&self.buf)?;
        self.buf.clear();
        self.inner.flush()?;
        self.finished = true;
        Ok(())
    }
}
