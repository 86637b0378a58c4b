//! EVT 2.0 (32-bit words, one event each) and EVT 2.1 (64-bit words with a 32-pixel mask).
//! Both carry t[5:0] in each event and t[33:6] in TIME_HIGH words; the decoders count loops
//! past 2^34 us with OpenEB's EVT 2.0 rule.

use panoptes_proto::{Event, Trigger};

use super::stream::{OutOfSpace, StreamDecoder, WordFormat, limits};
use crate::error::Unsupported;
use crate::{CodecError, Geometry};

const CD_OFF: u32 = 0x0;
const CD_ON: u32 = 0x1;
const TIME_HIGH: u32 = 0x8;
const EXT_TRIGGER: u32 = 0xA;

const TH_MASK: u64 = (1 << 28) - 1;
/// Largest TIME_HIGH value in microseconds.
const MAX_TH_US: u64 = TH_MASK << 6;
/// Microseconds per time loop.
const TIME_LOOP_US: u64 = 1 << 34;
/// A TIME_HIGH this close to a full loop backwards is a loop (OpenEB's `LoopThreshold`).
const LOOP_THRESHOLD_US: u64 = 10_000;
/// Most loops the encoders step across in one time gap.
const MAX_LOOP_STEPS: u64 = 1 << 16;

/// Shared time base of EVT 2.0 and 2.1 decoders.
#[derive(Debug, Clone, Copy, Default)]
struct TimeBase {
    started: bool,
    base_us: u64,
    loop_us: u64,
}

impl TimeBase {
    #[inline]
    fn time_high(&mut self, th: u64) {
        let mut new = (th << 6) + self.loop_us;
        if new < self.base_us && self.base_us - new >= MAX_TH_US - LOOP_THRESHOLD_US {
            self.loop_us += TIME_LOOP_US;
            new += TIME_LOOP_US;
        }
        self.base_us = new;
    }
}

/// EVT 2.0 decoder state.
#[derive(Debug, Clone, Copy)]
pub struct Evt2State {
    width: u32,
    height: u32,
    time: TimeBase,
    dropped: u64,
}

/// Streaming EVT 2.0 decoder.
pub type Evt2Decoder = StreamDecoder<Evt2State>;

impl WordFormat for Evt2State {
    const WORD: usize = 4;
    const MAX_PER_WORD: usize = 1;

    fn with_geometry(geometry: Option<Geometry>) -> Self {
        let (width, height) = limits(geometry);
        Evt2State {
            width,
            height,
            time: TimeBase::default(),
            dropped: 0,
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
        let (mut words, _) = words.as_chunks::<4>();
        if !self.time.started {
            let Some(i) = words.iter().position(|w| w[3] >> 4 == 0x8) else {
                return Ok(());
            };
            words = &words[i..];
            self.time.started = true;
        }
        let mut s = *self;
        let mut k = *n;
        for w in words {
            let w = u32::from_le_bytes(*w);
            match w >> 28 {
                CD_OFF | CD_ON => {
                    let x = (w >> 11) & 0x7FF;
                    let y = w & 0x7FF;
                    if x < s.width && y < s.height {
                        if WRITE {
                            let t = (s.time.base_us + u64::from((w >> 22) & 0x3F)) as i64;
                            let slot = out.get_mut(k).ok_or(OutOfSpace)?;
                            *slot = Event::new(t, x as u16, y as u16, (w >> 28) as u8);
                        }
                        k += 1;
                    } else {
                        s.dropped += 1;
                    }
                }
                TIME_HIGH => s.time.time_high(u64::from(w) & TH_MASK),
                EXT_TRIGGER if WRITE => {
                    triggers.push(Trigger {
                        t_us: (s.time.base_us + u64::from((w >> 22) & 0x3F)) as i64,
                        channel: (w >> 8) & 0x1F,
                        value: w & 1,
                    });
                }
                _ => {}
            }
        }
        *self = s;
        *n = k;
        Ok(())
    }
}

/// EVT 2.1 decoder state (`LEGACY`: 32-bit halves swapped).
#[derive(Debug, Clone, Copy)]
pub struct Evt21State<const LEGACY: bool> {
    width: u32,
    height: u32,
    time: TimeBase,
    dropped: u64,
}

/// Streaming EVT 2.1 decoder.
pub type Evt21Decoder = StreamDecoder<Evt21State<false>>;
/// Streaming EVT 2.1 decoder for `endianness=legacy` files.
pub type Evt21LegacyDecoder = StreamDecoder<Evt21State<true>>;

#[inline]
fn word21<const LEGACY: bool>(bytes: [u8; 8]) -> u64 {
    let w = u64::from_le_bytes(bytes);
    if LEGACY { w.rotate_left(32) } else { w }
}

impl<const LEGACY: bool> WordFormat for Evt21State<LEGACY> {
    const WORD: usize = 8;
    const MAX_PER_WORD: usize = 32;

    fn with_geometry(geometry: Option<Geometry>) -> Self {
        let (width, height) = limits(geometry);
        Evt21State {
            width,
            height,
            time: TimeBase::default(),
            dropped: 0,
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
        let (mut words, _) = words.as_chunks::<8>();
        if !self.time.started {
            let Some(i) = words
                .iter()
                .position(|w| word21::<LEGACY>(*w) >> 60 == u64::from(TIME_HIGH))
            else {
                return Ok(());
            };
            words = &words[i..];
            self.time.started = true;
        }
        let mut s = *self;
        let mut k = *n;
        for w in words {
            let w = word21::<LEGACY>(*w);
            let ty = (w >> 60) as u32;
            match ty {
                CD_OFF | CD_ON => {
                    let mask = w as u32;
                    if mask == 0 {
                        continue;
                    }
                    let x0 = ((w >> 43) & 0x7FF) as u32;
                    let y = ((w >> 32) & 0x7FF) as u32;
                    let t = (s.time.base_us + ((w >> 54) & 0x3F)) as i64;
                    let p = ty as u8;
                    let top = x0 + 31 - mask.leading_zeros();
                    let cnt = mask.count_ones() as usize;
                    if y < s.height && top < s.width {
                        if WRITE {
                            let dst = out.get_mut(k..k + cnt).ok_or(OutOfSpace)?;
                            let mut m = mask;
                            for slot in dst {
                                let i = m.trailing_zeros();
                                m &= m - 1;
                                *slot = Event::new(t, (x0 + i) as u16, y as u16, p);
                            }
                        }
                        k += cnt;
                    } else {
                        let mut m = mask;
                        while m != 0 {
                            let x = x0 + m.trailing_zeros();
                            m &= m - 1;
                            if y < s.height && x < s.width {
                                if WRITE {
                                    let slot = out.get_mut(k).ok_or(OutOfSpace)?;
                                    *slot = Event::new(t, x as u16, y as u16, p);
                                }
                                k += 1;
                            } else {
                                s.dropped += 1;
                            }
                        }
                    }
                }
                TIME_HIGH => s.time.time_high((w >> 32) & TH_MASK),
                EXT_TRIGGER if WRITE => {
                    triggers.push(Trigger {
                        t_us: (s.time.base_us + ((w >> 54) & 0x3F)) as i64,
                        channel: ((w >> 40) & 0x1F) as u32,
                        value: ((w >> 32) & 1) as u32,
                    });
                }
                _ => {}
            }
        }
        *self = s;
        *n = k;
        Ok(())
    }
}

/// The TIME_HIGH words that move an encoder from `cur` to `target` (both t >> 6), stepping
/// through each loop as max -> 0 so the decoders see it.
fn time_high_steps(
    cur: Option<u64>,
    target: u64,
    mut emit: impl FnMut(u64),
) -> Result<(), CodecError> {
    let (mut cur_loop, mut cur_th) = match cur {
        Some(c) => (c >> 28, c & TH_MASK),
        None => {
            if target >> 28 > 0 {
                emit(0);
            }
            (0, 0)
        }
    };
    let target_loop = target >> 28;
    if target_loop - cur_loop > MAX_LOOP_STEPS {
        return Err(Unsupported::Evt2TimeGap {
            loops: target_loop - cur_loop,
        }
        .into());
    }
    while cur_loop < target_loop {
        if cur_th != TH_MASK {
            emit(TH_MASK);
        }
        emit(0);
        cur_loop += 1;
        cur_th = 0;
    }
    emit(target & TH_MASK);
    Ok(())
}

/// EVT 2.0 encoder: one word per event, TIME_HIGH when t >> 6 changes.
#[derive(Debug, Clone, Default)]
pub struct Evt2Encoder {
    th: Option<u64>,
    last_t: i64,
}

impl Evt2Encoder {
    /// A fresh encoder.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Encodes time-ordered events (continuing previous calls) and appends the words to `out`.
    ///
    /// # Errors
    /// [`CodecError::Invalid`] for a negative or decreasing timestamp or x/y >= 2048 (nothing
    /// is written then); [`CodecError::Unsupported`] for absurd time gaps.
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) -> Result<(), CodecError> {
        super::validate(events, self.last_t)?;
        out.reserve(events.len() * 4);
        for e in events {
            let t = e.t as u64;
            let th = t >> 6;
            if self.th != Some(th) {
                time_high_steps(self.th, th, |v| {
                    out.extend_from_slice(&((TIME_HIGH << 28) | v as u32).to_le_bytes());
                })?;
                self.th = Some(th);
            }
            let w = (u32::from(e.p != 0) << 28)
                | (((t & 0x3F) as u32) << 22)
                | (u32::from(e.x) << 11)
                | u32::from(e.y);
            out.extend_from_slice(&w.to_le_bytes());
            self.last_t = e.t;
        }
        Ok(())
    }
}

/// EVT 2.1 encoder: runs of same-time, same-polarity events on a row share a 32-bit mask.
#[derive(Debug, Clone, Default)]
pub struct Evt21Encoder {
    th: Option<u64>,
    last_t: i64,
    legacy: bool,
}

impl Evt21Encoder {
    /// A fresh encoder; `legacy` swaps the 32-bit halves of each word.
    #[must_use]
    pub fn new(legacy: bool) -> Self {
        Evt21Encoder {
            legacy,
            ..Self::default()
        }
    }

    fn push(&self, out: &mut Vec<u8>, w: u64) {
        let w = if self.legacy { w.rotate_left(32) } else { w };
        out.extend_from_slice(&w.to_le_bytes());
    }

    /// Encodes time-ordered events (continuing previous calls) and appends the words to `out`.
    ///
    /// # Errors
    /// As [`Evt2Encoder::encode`].
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) -> Result<(), CodecError> {
        super::validate(events, self.last_t)?;
        let mut i = 0;
        while i < events.len() {
            let e = events[i];
            let t = e.t as u64;
            let th = t >> 6;
            if self.th != Some(th) {
                let mut words = Vec::new();
                time_high_steps(self.th, th, |v| {
                    words.push((u64::from(TIME_HIGH) << 60) | (v << 32))
                })?;
                for w in words {
                    self.push(out, w);
                }
                self.th = Some(th);
            }
            let on = e.p != 0;
            let x0 = u32::from(e.x);
            let mut mask = 1u32;
            let mut j = i + 1;
            while j < events.len()
                && events[j].t == e.t
                && events[j].y == e.y
                && (events[j].p != 0) == on
                && events[j].x > events[j - 1].x
                && u32::from(events[j].x) < x0 + 32
            {
                mask |= 1 << (u32::from(events[j].x) - x0);
                j += 1;
            }
            let w = (u64::from(on) << 60)
                | ((t & 0x3F) << 54)
                | (u64::from(x0) << 43)
                | (u64::from(e.y) << 32)
                | u64::from(mask);
            self.push(out, w);
            self.last_t = events[j - 1].t;
            i = j;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evt2_words_and_loop() {
        let ws: Vec<u32> = vec![
            0x1000_0001,                            // CD before TIME_HIGH: skipped
            (8 << 28) | 0x0FFF_FFFF,                // t = MAX_TH
            (1 << 28) | (5 << 22) | (3 << 11) | 2,  // ON x3 y2
            (8 << 28),                              // loop
            (5 << 11) | 4,                          // OFF
            (0xA << 28) | (7 << 22) | (2 << 8) | 1, // trigger
        ];
        let bytes: Vec<u8> = ws.iter().flat_map(|w| w.to_le_bytes()).collect();
        let mut d = Evt2Decoder::new(None);
        let mut v = Vec::new();
        d.decode_to_vec(&bytes, &mut v).expect("decode");
        assert_eq!(
            v,
            vec![
                Event::new((MAX_TH_US + 5) as i64, 3, 2, 1),
                Event::new(TIME_LOOP_US as i64, 5, 4, 0)
            ]
        );
        let mut tr = Vec::new();
        d.take_triggers(&mut tr);
        assert_eq!(tr[0].t_us, TIME_LOOP_US as i64 + 7);
        assert_eq!((tr[0].channel, tr[0].value), (2, 1));
    }

    #[test]
    fn evt21_legacy_halves() {
        let w: u64 = (1 << 60) | (3 << 54) | (100 << 43) | (7 << 32) | 0b1011;
        let th: u64 = (8 << 60) | (2 << 32);
        let mut std_bytes = Vec::new();
        let mut leg_bytes = Vec::new();
        for x in [th, w] {
            std_bytes.extend_from_slice(&x.to_le_bytes());
            leg_bytes.extend_from_slice(&x.rotate_left(32).to_le_bytes());
        }
        let mut a = Vec::new();
        Evt21Decoder::new(None)
            .decode_to_vec(&std_bytes, &mut a)
            .expect("decode");
        let mut b = Vec::new();
        Evt21LegacyDecoder::new(None)
            .decode_to_vec(&leg_bytes, &mut b)
            .expect("decode");
        assert_eq!(a, b);
        let xs: Vec<u16> = a.iter().map(|e| e.x).collect();
        assert_eq!(xs, vec![100, 101, 103]);
        assert!(a.iter().all(|e| e.t == 131 && e.y == 7 && e.p == 1));
    }
}
