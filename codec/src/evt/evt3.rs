//! EVT 3.0: 16-bit little-endian words, type in bits 15..12, vectorised CD events.

use panoptes_proto::{Event, Trigger};

use super::stream::{OutOfSpace, StreamDecoder, WordFormat, limits};
use crate::{CodecError, Geometry};

const ADDR_Y: u16 = 0x0;
const ADDR_X: u16 = 0x2;
const VECT_BASE_X: u16 = 0x3;
const VECT_12: u16 = 0x4;
const VECT_8: u16 = 0x5;
const TIME_LOW: u16 = 0x6;
const TIME_HIGH: u16 = 0x8;
const EXT_TRIGGER: u16 = 0xA;

/// Largest base x kept (VECT words advance it; corrupt streams must not overflow it).
const BASE_X_CAP: u32 = 1 << 16;

/// EVT 3.0 decoder state: row, vector base and polarity, time (loop, high, low).
#[derive(Debug, Clone, Copy)]
pub struct Evt3State {
    width: u32,
    height: u32,
    started: bool,
    y: u16,
    y_ok: bool,
    base_x: u32,
    pol: u8,
    high: u32,
    low: u32,
    loops: u64,
    dropped: u64,
    /// Scratch for writing vectors (see [`write_vector`]); not decoder state.
    tmpl: Event,
}

/// Streaming EVT 3.0 decoder.
pub type Evt3Decoder = StreamDecoder<Evt3State>;

impl Evt3State {
    #[inline]
    fn time(&self) -> i64 {
        ((self.loops << 24) | (u64::from(self.high) << 12) | u64::from(self.low)) as i64
    }
}

impl WordFormat for Evt3State {
    const WORD: usize = 2;

    fn with_geometry(geometry: Option<Geometry>) -> Self {
        let (width, height) = limits(geometry);
        Evt3State {
            width,
            height,
            started: false,
            y: 0,
            y_ok: false,
            base_x: 0,
            pol: 0,
            high: 0,
            low: 0,
            loops: 0,
            dropped: 0,
            tmpl: Event::new(0, 0, 0, 0),
        }
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }

    #[inline]
    fn run<const WRITE: bool>(
        &mut self,
        words: &[u8],
        out: &mut [Event],
        n: &mut usize,
        triggers: &mut Vec<Trigger>,
    ) -> Result<(), OutOfSpace> {
        let (mut words, _) = words.as_chunks::<2>();
        if !self.started {
            // Nothing is decoded before the first TIME_HIGH (OpenEB's rule).
            let Some(i) = words.iter().position(|w| w[1] >> 4 == 0x8) else {
                return Ok(());
            };
            words = &words[i..];
            self.started = true;
        }
        let mut s = *self;
        let mut t = s.time();
        let mut k = *n;
        // `tmpl` is the template event (t, y, polarity) of the vectors; `stale` says it must
        // be rebuilt before the next vector is written.
        let tmpl = &mut self.tmpl;
        let mut stale = true;
        for w in words {
            let w = u16::from_le_bytes(*w);
            match w >> 12 {
                ADDR_Y => {
                    s.y = w & 0x7FF;
                    s.y_ok = u32::from(s.y) < s.height;
                    stale = true;
                }
                ADDR_X => {
                    let x = w & 0x7FF;
                    if s.y_ok && u32::from(x) < s.width {
                        if WRITE {
                            let slot = out.get_mut(k).ok_or(OutOfSpace)?;
                            *slot = Event::new(t, x, s.y, ((w >> 11) & 1) as u8);
                        }
                        k += 1;
                    } else {
                        s.dropped += 1;
                    }
                }
                VECT_BASE_X => {
                    s.base_x = u32::from(w & 0x7FF);
                    s.pol = ((w >> 11) & 1) as u8;
                    stale = true;
                }
                VECT_12 | VECT_8 => {
                    let (mask, span) = if w >> 12 == VECT_12 {
                        (u32::from(w & 0xFFF), 12)
                    } else {
                        (u32::from(w & 0xFF), 8)
                    };
                    let base = s.base_x;
                    if s.y_ok && base + span <= s.width {
                        // Every bit of the vector is inside the sensor (the common case).
                        let cnt = mask.count_ones() as usize;
                        if WRITE {
                            if stale {
                                *tmpl = Event::new(t, 0, s.y, s.pol);
                                stale = false;
                            }
                            write_vector(out, k, cnt, mask, span, base, tmpl)?;
                        }
                        k += cnt;
                    } else if mask != 0 {
                        let mut m = mask;
                        while m != 0 {
                            let x = base + m.trailing_zeros();
                            m &= m - 1;
                            if s.y_ok && x < s.width {
                                if WRITE {
                                    let slot = out.get_mut(k).ok_or(OutOfSpace)?;
                                    *slot = Event::new(t, x as u16, s.y, s.pol);
                                }
                                k += 1;
                            } else {
                                s.dropped += 1;
                            }
                        }
                    }
                    s.base_x = (base + span).min(BASE_X_CAP);
                }
                TIME_LOW => {
                    s.low = u32::from(w & 0xFFF);
                    t = s.time();
                    stale = true;
                }
                TIME_HIGH => {
                    let high = u32::from(w & 0xFFF);
                    if s.high >= 2048 + high {
                        s.loops += 1;
                    }
                    if high != s.high {
                        s.low = 0;
                    }
                    s.high = high;
                    t = s.time();
                    stale = true;
                }
                EXT_TRIGGER if WRITE => {
                    triggers.push(Trigger {
                        t_us: t,
                        channel: u32::from((w >> 8) & 0xF),
                        value: u32::from(w & 1),
                    });
                }
                // OTHERS (0xE), CONTINUED_4/12 (0x7, 0xF), padding and unknown types: no state.
                _ => {}
            }
        }
        s.tmpl = *tmpl;
        *self = s;
        *n = k;
        Ok(())
    }
}

/// Writes the `cnt` events of a vector `mask` (of `span` bits, all inside the sensor) at
/// `out[k..]`.
///
/// Each slot is a copy of `tmpl` (the current t, y and polarity, read through a reference so
/// the copy stays one wide move) with its x then set: far fewer stores than writing every
/// field of every event.
#[inline(always)]
fn write_vector(
    out: &mut [Event],
    k: usize,
    cnt: usize,
    mask: u32,
    span: u32,
    base: u32,
    tmpl: &Event,
) -> Result<(), OutOfSpace> {
    if mask == (1u32 << span) - 1 {
        let dst = out.get_mut(k..k + span as usize).ok_or(OutOfSpace)?;
        for (i, slot) in (0u32..).zip(dst) {
            *slot = *tmpl;
            slot.x = (base + i) as u16;
        }
    } else if let Some(dst) = out.get_mut(k..k + 12) {
        // Room for a whole vector: store every candidate and advance by its bit, so the set
        // bits end up packed without a data-dependent branch.
        let mut j = 0;
        for i in 0..12 {
            let slot = &mut dst[j];
            *slot = *tmpl;
            slot.x = (base + i) as u16;
            j += ((mask >> i) & 1) as usize;
        }
        debug_assert_eq!(j, cnt);
    } else {
        let dst = out.get_mut(k..k + cnt).ok_or(OutOfSpace)?;
        let mut m = mask;
        for slot in dst {
            let i = m.trailing_zeros();
            m &= m - 1;
            *slot = *tmpl;
            slot.x = (base + i) as u16;
        }
    }
    Ok(())
}

/// Most TIME_HIGH words the encoder emits to step across one time gap.
const MAX_TIME_STEPS: u64 = 1 << 16;

/// EVT 3.0 encoder: vectorised runs, TIME_HIGH stepping across the 2^24 us loop.
#[derive(Debug, Clone, Default)]
pub struct Evt3Encoder {
    high: Option<u64>,
    low: Option<u32>,
    y: Option<u16>,
    last_t: i64,
}

#[inline]
fn push(out: &mut Vec<u8>, ty: u16, payload: u16) {
    out.extend_from_slice(&((ty << 12) | (payload & 0xFFF)).to_le_bytes());
}

impl Evt3Encoder {
    /// A fresh encoder (the first event starts the stream's time).
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    fn set_time(&mut self, t: i64, out: &mut Vec<u8>) -> Result<(), CodecError> {
        let t = t as u64;
        let high = t >> 12;
        let low = (t & 0xFFF) as u32;
        if self.high != Some(high) {
            let mut cur = match self.high {
                Some(cur) => cur,
                None => {
                    let first = high.min(2048);
                    push(out, TIME_HIGH, (first & 0xFFF) as u16);
                    first
                }
            };
            if (high - cur) / 2048 > MAX_TIME_STEPS {
                return Err(CodecError::Unsupported(format!(
                    "EVT3 time gap of {} us is too large to encode",
                    (high - cur) << 12
                )));
            }
            // Steps of at most 2048 highs keep every loop visible to the decoder's rule.
            while cur < high {
                cur = (cur + 2048).min(high);
                push(out, TIME_HIGH, (cur & 0xFFF) as u16);
            }
            self.high = Some(high);
            self.low = None;
        }
        if self.low != Some(low) {
            push(out, TIME_LOW, low as u16);
            self.low = Some(low);
        }
        Ok(())
    }

    /// Encodes time-ordered events (continuing previous calls) and appends the words to `out`.
    ///
    /// # Errors
    /// [`CodecError::Invalid`] for a negative or decreasing timestamp or x/y >= 2048 (nothing
    /// is written then); [`CodecError::Unsupported`] for a time gap over ~6 days.
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) -> Result<(), CodecError> {
        super::validate(events, self.last_t)?;
        let mut i = 0;
        while i < events.len() {
            let e = events[i];
            let on = e.p != 0;
            let mut j = i + 1;
            while j < events.len()
                && events[j].t == e.t
                && events[j].y == e.y
                && (events[j].p != 0) == on
                && events[j].x > events[j - 1].x
            {
                j += 1;
            }
            self.set_time(e.t, out)?;
            if self.y != Some(e.y) {
                push(out, ADDR_Y, e.y);
                self.y = Some(e.y);
            }
            Self::encode_row(&events[i..j], u16::from(on), out);
            self.last_t = e.t;
            i = j;
        }
        Ok(())
    }

    /// One row at one time and polarity, x strictly increasing.
    fn encode_row(row: &[Event], pol: u16, out: &mut Vec<u8>) {
        let mut base: Option<u32> = None;
        let mut k = 0;
        while k < row.len() {
            let x = u32::from(row[k].x);
            let start = match base {
                Some(b) if x >= b && x < b + 12 => b,
                _ => x,
            };
            let mut mask = 0u16;
            let mut j = k;
            while j < row.len() && u32::from(row[j].x) < start + 12 {
                mask |= 1 << (u32::from(row[j].x) - start);
                j += 1;
            }
            if base != Some(start) {
                if j - k == 1 {
                    push(out, ADDR_X, (pol << 11) | row[k].x);
                    k = j;
                    continue;
                }
                push(out, VECT_BASE_X, (pol << 11) | start as u16);
            }
            if mask < 256 {
                push(out, VECT_8, mask);
                base = Some(start + 8);
            } else {
                push(out, VECT_12, mask);
                base = Some(start + 12);
            }
            k = j;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(ws: &[u16]) -> Vec<u8> {
        ws.iter().flat_map(|w| w.to_le_bytes()).collect()
    }

    fn decode_all(bytes: &[u8]) -> (Vec<Event>, Evt3Decoder) {
        let mut d = Evt3Decoder::new(None);
        let mut v = Vec::new();
        d.decode_to_vec(bytes, &mut v).expect("decode");
        (v, d)
    }

    #[test]
    fn nothing_before_first_time_high() {
        // ADDR_Y before TIME_HIGH is skipped too: the row is unknown, the event dropped.
        let b = words(&[0x0005, 0x2003, 0x8001, 0x6002, 0x2804, 0x0009, 0x2805]);
        let (v, d) = decode_all(&b);
        assert_eq!(v, vec![Event::new(4098, 5, 9, 1)]);
        assert_eq!(d.dropped(), 1);
    }

    #[test]
    fn vectors_word_by_word_and_others_skipped() {
        let b = words(&[
            0x8000, 0x6010, 0x0007, 0x3802, // base 2, ON
            0x4005, // bits 0, 2 -> x 2, 4
            0xE014, 0xF123, 0x7004, // OTHERS + CONTINUED: ignored
            0x5081, // base 14: bits 0, 7 -> x 14, 21
            0x9999, // padding
            0x4800, // base 22: bit 11 -> x 33
            0xA301, // trigger channel 3, value 1
        ]);
        let (v, mut d) = decode_all(&b);
        let xs: Vec<u16> = v.iter().map(|e| e.x).collect();
        assert_eq!(xs, vec![2, 4, 14, 21, 33]);
        assert!(v.iter().all(|e| e.y == 7 && e.p == 1 && e.t == 16));
        let mut tr = Vec::new();
        d.take_triggers(&mut tr);
        assert_eq!(
            tr,
            vec![Trigger {
                t_us: 16,
                channel: 3,
                value: 1
            }]
        );
    }

    #[test]
    fn time_loop_rule() {
        // high 4095 -> 0 loops; 3500 -> 1000 loops (3500 >= 2048 + 1000); 1000 -> 100 does not.
        let b = words(&[
            0x8FFF, 0x0000, 0x2000, 0x8000, 0x2000, 0x8DAC, 0x2000, 0x83E8, 0x2000, 0x8064, 0x2000,
            0x87D0, 0x2000,
        ]);
        let (v, _) = decode_all(&b);
        let ts: Vec<i64> = v.iter().map(|e| e.t).collect();
        let l = 1i64 << 24;
        assert_eq!(
            ts,
            vec![
                4095 << 12,
                l,
                l + (3500 << 12),
                2 * l + (1000 << 12),
                2 * l + (100 << 12),
                2 * l + (2000 << 12)
            ]
        );
    }

    #[test]
    fn out_of_geometry_dropped_and_out_too_small() {
        let b = words(&[0x8000, 0x0002, 0x300A, 0x4FFF, 0x0010, 0x2001]);
        let mut d = Evt3Decoder::new(Some(Geometry {
            width: 16,
            height: 8,
        }));
        assert_eq!(d.count(&b), 6);
        let mut small = vec![Event::default(); 3];
        assert!(d.decode(&b, &mut small).is_err());
        let mut out = vec![Event::default(); 6];
        assert_eq!(d.decode(&b, &mut out).expect("decode"), 6);
        assert_eq!(d.dropped(), 7);
        assert_eq!(out[5].x, 15);
    }
}
