//! The streaming frame shared by the word decoders: partial words carried between calls,
//! count-then-decode, triggers kept apart from CD events.

use panoptes_proto::{Event, Trigger};

use crate::error::InvalidArgument;
use crate::{CodecError, Geometry};

/// The output slice was too short; the caller's state is restored.
#[derive(Debug, Clone, Copy)]
pub struct OutOfSpace;

/// The per-format part of a decoder: its state and how it consumes whole words.
pub trait WordFormat: Copy + std::fmt::Debug {
    /// Bytes per word.
    const WORD: usize;

    /// A fresh state for a sensor of `geometry` (events outside it are dropped).
    fn with_geometry(geometry: Option<Geometry>) -> Self;

    /// Consumes whole words (`words.len()` is a multiple of [`Self::WORD`]). With `WRITE`,
    /// stores events at `out[*n..]` and triggers in `triggers`; without, only counts in `*n`.
    ///
    /// # Errors
    /// [`OutOfSpace`] when `out` is full (only with `WRITE`).
    fn run<const WRITE: bool>(
        &mut self,
        words: &[u8],
        out: &mut [Event],
        n: &mut usize,
        triggers: &mut Vec<Trigger>,
    ) -> Result<(), OutOfSpace>;

    /// Events dropped so far (outside the geometry).
    fn dropped(&self) -> u64;

    /// Most CD events one word can hold.
    const MAX_PER_WORD: usize;

    /// An upper bound of the CD events in whole `words` whatever the state, cheaper than an
    /// exact count (default: none cheaper, so `None`).
    fn bound(_words: &[u8]) -> Option<usize> {
        None
    }
}

/// A streaming decoder of one word format: feed it byte slices split anywhere.
#[derive(Debug, Clone)]
pub struct StreamDecoder<F: WordFormat> {
    core: F,
    carry: [u8; 8],
    carry_len: usize,
    offset: u64,
    triggers: Vec<Trigger>,
}

impl<F: WordFormat> Default for StreamDecoder<F> {
    fn default() -> Self {
        Self::new(None)
    }
}

impl<F: WordFormat> StreamDecoder<F> {
    /// A decoder for a sensor of `geometry` (`None`: the format's full 11-bit address range).
    #[must_use]
    pub fn new(geometry: Option<Geometry>) -> Self {
        StreamDecoder {
            core: F::with_geometry(geometry),
            carry: [0; 8],
            carry_len: 0,
            offset: 0,
            triggers: Vec::new(),
        }
    }

    /// How many CD events `decode(bytes, ..)` would write next. Does not change the state.
    #[must_use]
    pub fn count(&self, bytes: &[u8]) -> usize {
        let mut core = self.core;
        let mut carry = self.carry;
        let mut carry_len = self.carry_len;
        let mut n = 0;
        let mut none = Vec::new();
        // Counting cannot run out of space.
        let _ = Self::feed::<false>(
            &mut core,
            &mut carry,
            &mut carry_len,
            bytes,
            &mut [],
            &mut n,
            &mut none,
        );
        n
    }

    /// At least [`Self::count`]`(bytes)`: the format's stateless bound when it has one (for
    /// EVT 3.0, the set bits of every vector word), else the exact count.
    #[must_use]
    pub fn bound(&self, bytes: &[u8]) -> usize {
        // The word completing the carried bytes, then the whole words after it.
        let skip = if self.carry_len > 0 {
            (F::WORD - self.carry_len).min(bytes.len())
        } else {
            0
        };
        let rest = &bytes[skip..];
        match F::bound(&rest[..rest.len() - rest.len() % F::WORD]) {
            Some(n) => n + if skip > 0 { F::MAX_PER_WORD } else { 0 },
            None => self.count(bytes),
        }
    }

    /// Decodes `bytes` (continuing the previous calls) into `out`; returns the events written.
    /// External triggers go to an internal list (see [`Self::take_triggers`]).
    ///
    /// # Errors
    /// [`CodecError::Invalid`] when `out` is shorter than [`Self::count`]; the decoder is then
    /// unchanged.
    pub fn decode(&mut self, bytes: &[u8], out: &mut [Event]) -> Result<usize, CodecError> {
        let saved_core = self.core;
        let saved_carry = (self.carry, self.carry_len);
        let saved_triggers = self.triggers.len();
        let mut n = 0;
        let res = Self::feed::<true>(
            &mut self.core,
            &mut self.carry,
            &mut self.carry_len,
            bytes,
            out,
            &mut n,
            &mut self.triggers,
        );
        match res {
            Ok(()) => {
                self.offset += bytes.len() as u64;
                Ok(n)
            }
            Err(OutOfSpace) => {
                self.core = saved_core;
                (self.carry, self.carry_len) = saved_carry;
                self.triggers.truncate(saved_triggers);
                Err(InvalidArgument::OutputTooShort {
                    len: out.len(),
                    need: self.count(bytes),
                }
                .into())
            }
        }
    }

    /// Decodes `bytes` and appends the events to `out` (grow by a bound of the count, decode,
    /// truncate).
    ///
    /// # Errors
    /// As [`Self::decode`] (cannot happen here).
    pub fn decode_to_vec(
        &mut self,
        bytes: &[u8],
        out: &mut Vec<Event>,
    ) -> Result<usize, CodecError> {
        let start = out.len();
        out.resize(start + self.bound(bytes), Event::default());
        let n = self.decode(bytes, &mut out[start..])?;
        out.truncate(start + n);
        Ok(n)
    }

    fn feed<const WRITE: bool>(
        core: &mut F,
        carry: &mut [u8; 8],
        carry_len: &mut usize,
        bytes: &[u8],
        out: &mut [Event],
        n: &mut usize,
        triggers: &mut Vec<Trigger>,
    ) -> Result<(), OutOfSpace> {
        let mut rest = bytes;
        if *carry_len > 0 {
            let take = (F::WORD - *carry_len).min(rest.len());
            carry[*carry_len..*carry_len + take].copy_from_slice(&rest[..take]);
            *carry_len += take;
            rest = &rest[take..];
            if *carry_len < F::WORD {
                return Ok(());
            }
            *carry_len = 0;
            let word = *carry;
            core.run::<WRITE>(&word[..F::WORD], out, n, triggers)?;
        }
        let whole = rest.len() - rest.len() % F::WORD;
        let (body, tail) = rest.split_at(whole);
        core.run::<WRITE>(body, out, n, triggers)?;
        carry[..tail.len()].copy_from_slice(tail);
        *carry_len = tail.len();
        Ok(())
    }

    /// Moves the external triggers decoded so far to `out`.
    pub fn take_triggers(&mut self, out: &mut Vec<Trigger>) {
        out.append(&mut self.triggers);
    }

    /// CD events dropped so far because their address is outside the geometry.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.core.dropped()
    }

    /// Bytes of an incomplete word waiting for the next call.
    #[must_use]
    pub fn pending_bytes(&self) -> usize {
        self.carry_len
    }

    /// Bytes consumed so far.
    #[must_use]
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// Checks the end of the stream.
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] when the input ended inside a word (its offset is relative to
    /// the first byte given to this decoder).
    pub fn finish(&self) -> Result<(), CodecError> {
        if self.carry_len == 0 {
            return Ok(());
        }
        Err(CodecError::Corrupt {
            offset: self.offset - self.carry_len as u64,
            reason: format!(
                "truncated final word: {} of {} bytes",
                self.carry_len,
                F::WORD
            ),
        })
    }
}

/// Width and height limits of a geometry, capped at the 11-bit address range.
pub(crate) fn limits(geometry: Option<Geometry>) -> (u32, u32) {
    geometry.map_or((2048, 2048), |g| (g.width.min(2048), g.height.min(2048)))
}
