//! Prophesee RAW files: the `% key value` header ([`RawHeader`]) and the EVT 3.0, 2.0 and 2.1
//! word formats.
//!
//! The decoders ([`Evt3Decoder`], [`Evt2Decoder`], [`Evt21Decoder`], [`Evt21LegacyDecoder`],
//! or [`RawDecoder`] for any of them) are streaming: feed them byte slices split anywhere (a
//! partial word is carried to the next call). [`StreamDecoder::count`] says how many CD events
//! the next [`StreamDecoder::decode`] of the same bytes writes, without changing the state, so
//! a caller can size (or loan) the output exactly. External triggers are collected apart
//! ([`StreamDecoder::take_triggers`]); events outside the sensor are dropped and counted
//! ([`StreamDecoder::dropped`]). Decoding starts at the first TIME_HIGH word, as in OpenEB.
//!
//! [`RawReader`] and [`RawWriter`] wrap them as [`EventReader`] and [`EventWriter`]. The writers
//! vectorise EVT 3.0 (VECT_BASE_X + VECT_12/VECT_8) and EVT 2.1 (32-pixel masks) and step
//! TIME_HIGH words across the 2^24 us (EVT 3.0) and 2^34 us (EVT 2.x) loops, so the readers
//! decode exactly what was written.
//!
//! ```
//! use panoptes_codec::evt::{EvtFormat, RawReader, RawWriter};
//! use panoptes_codec::{Event, EventReader, EventWriter, Geometry};
//!
//! let events: Vec<Event> = (0..10u16)
//!     .map(|x| Event::new(1_000, 100 + x, 5, 1)) // one vectorised run
//!     .chain([Event::new(20_000_000, 7, 8, 0)]) // past the 2^24 us EVT 3.0 loop
//!     .collect();
//! let geometry = Geometry { width: 1280, height: 720 };
//! let mut file = Vec::new();
//! let mut writer = RawWriter::new(&mut file, EvtFormat::Evt3, geometry)?;
//! writer.write(&events)?;
//! writer.finish()?;
//! drop(writer);
//!
//! let mut reader = RawReader::new(file.as_slice())?;
//! assert_eq!(reader.geometry(), Some(geometry));
//! let mut back = Vec::new();
//! while reader.read(&mut back, 4096)? > 0 {}
//! assert_eq!(back, events);
//! # Ok::<(), panoptes_codec::CodecError>(())
//! ```

mod evt2;
mod evt3;
mod header;
mod io;
mod stream;

pub use evt2::{
    Evt2Decoder, Evt2Encoder, Evt2State, Evt21Decoder, Evt21Encoder, Evt21LegacyDecoder, Evt21State,
};
pub use evt3::{Evt3Decoder, Evt3Encoder, Evt3State, evt3_level};
pub use header::{EvtFormat, RawHeader};
pub(crate) use io::t_offset_of;
pub use io::{RawReader, RawWriter, T_OFFSET_KEY};
pub use stream::{OutOfSpace, StreamDecoder, WordFormat};

use panoptes_proto::{Event, Trigger};

use crate::error::InvalidArgument;
use crate::{CodecError, Geometry};
#[cfg(doc)]
use crate::{EventReader, EventWriter};

/// Checks events before encoding: time non-negative and non-decreasing, addresses in 11 bits.
fn validate(events: &[Event], mut last_t: i64) -> Result<(), CodecError> {
    for (i, e) in events.iter().enumerate() {
        if e.t < last_t || e.t < 0 {
            return Err(InvalidArgument::Timestamp {
                index: i,
                t: e.t,
                last_t,
            }
            .into());
        }
        if e.x >= 2048 || e.y >= 2048 {
            return Err(InvalidArgument::Address {
                index: i,
                x: e.x,
                y: e.y,
            }
            .into());
        }
        last_t = e.t;
    }
    Ok(())
}

/// A decoder for any of the RAW word formats.
#[derive(Debug, Clone)]
pub enum RawDecoder {
    /// EVT 2.0.
    Evt2(Evt2Decoder),
    /// EVT 2.1.
    Evt21(Evt21Decoder),
    /// EVT 2.1, legacy half-word order.
    Evt21Legacy(Evt21LegacyDecoder),
    /// EVT 3.0.
    Evt3(Evt3Decoder),
}

macro_rules! each {
    ($self:expr, $d:ident => $e:expr) => {
        match $self {
            RawDecoder::Evt2($d) => $e,
            RawDecoder::Evt21($d) => $e,
            RawDecoder::Evt21Legacy($d) => $e,
            RawDecoder::Evt3($d) => $e,
        }
    };
}

impl RawDecoder {
    /// A decoder of `format` for a sensor of `geometry`.
    #[must_use]
    pub fn new(format: EvtFormat, geometry: Option<Geometry>) -> RawDecoder {
        match format {
            EvtFormat::Evt2 => RawDecoder::Evt2(Evt2Decoder::new(geometry)),
            EvtFormat::Evt21 => RawDecoder::Evt21(Evt21Decoder::new(geometry)),
            EvtFormat::Evt21Legacy => RawDecoder::Evt21Legacy(Evt21LegacyDecoder::new(geometry)),
            EvtFormat::Evt3 => RawDecoder::Evt3(Evt3Decoder::new(geometry)),
        }
    }

    /// See [`StreamDecoder::count`].
    #[must_use]
    pub fn count(&self, bytes: &[u8]) -> usize {
        each!(self, d => d.count(bytes))
    }

    /// See [`StreamDecoder::bound`].
    #[must_use]
    pub fn bound(&self, bytes: &[u8]) -> usize {
        each!(self, d => d.bound(bytes))
    }

    /// See [`StreamDecoder::decode`].
    ///
    /// # Errors
    /// [`CodecError::Invalid`] when `out` is too short (the state is then unchanged).
    pub fn decode(&mut self, bytes: &[u8], out: &mut [Event]) -> Result<usize, CodecError> {
        each!(self, d => d.decode(bytes, out))
    }

    /// See [`StreamDecoder::decode_to_vec`].
    ///
    /// # Errors
    /// As [`Self::decode`].
    pub fn decode_to_vec(
        &mut self,
        bytes: &[u8],
        out: &mut Vec<Event>,
    ) -> Result<usize, CodecError> {
        each!(self, d => d.decode_to_vec(bytes, out))
    }

    /// See [`StreamDecoder::take_triggers`].
    pub fn take_triggers(&mut self, out: &mut Vec<Trigger>) {
        each!(self, d => d.take_triggers(out));
    }

    /// See [`StreamDecoder::dropped`].
    #[must_use]
    pub fn dropped(&self) -> u64 {
        each!(self, d => d.dropped())
    }

    /// See [`StreamDecoder::finish`].
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] when the input ended inside a word.
    pub fn finish(&self) -> Result<(), CodecError> {
        each!(self, d => d.finish())
    }
}

/// An encoder for any of the RAW word formats.
#[derive(Debug, Clone)]
pub enum RawEncoder {
    /// EVT 2.0.
    Evt2(Evt2Encoder),
    /// EVT 2.1 (either half-word order).
    Evt21(Evt21Encoder),
    /// EVT 3.0.
    Evt3(Evt3Encoder),
}

impl RawEncoder {
    /// A fresh encoder of `format`.
    #[must_use]
    pub fn new(format: EvtFormat) -> RawEncoder {
        match format {
            EvtFormat::Evt2 => RawEncoder::Evt2(Evt2Encoder::new()),
            EvtFormat::Evt21 => RawEncoder::Evt21(Evt21Encoder::new(false)),
            EvtFormat::Evt21Legacy => RawEncoder::Evt21(Evt21Encoder::new(true)),
            EvtFormat::Evt3 => RawEncoder::Evt3(Evt3Encoder::new()),
        }
    }

    /// Encodes time-ordered events, appending words to `out`.
    ///
    /// # Errors
    /// [`CodecError::Invalid`] for unordered or negative timestamps or addresses >= 2048.
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) -> Result<(), CodecError> {
        match self {
            RawEncoder::Evt2(e) => e.encode(events, out),
            RawEncoder::Evt21(e) => e.encode(events, out),
            RawEncoder::Evt3(e) => e.encode(events, out),
        }
    }
}
