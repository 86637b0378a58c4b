//! EVT 3.0: 16-bit little-endian words, type in bits 15..12, vectorised CD events.

use panoptes_proto::{Event, Trigger};

use super::stream::{OutOfSpace, StreamDecoder, WordFormat, limits};
use crate::pairs::{as_pairs, upper};
use crate::{CodecError, Geometry};

const ADDR_Y: u16 = 0x0;
const ADDR_X: u16 = 0x2;
const VECT_BASE_X: u16 = 0x3;
const VECT_12: u16 = 0x4;
const VECT_8: u16 = 0x5;
const TIME_LOW: u16 = 0x6;
const TIME_HIGH: u16 = 0x8;
const EXT_TRIGGER: u16 = 0xA;

/// Which vector-word writer [`Evt3State::decode_words_with`] uses for full-room vectors: the
/// portable one, or an x86 kernel's (only from functions compiled with its features).
const SCALAR_K: u8 = 0;
#[cfg(target_arch = "x86_64")]
const AVX512_K: u8 = 1;
#[cfg(target_arch = "x86_64")]
const AVX2_K: u8 = 2;

/// Largest base x kept (VECT words advance it; corrupt streams must not overflow it).
const BASE_X_CAP: u32 = 1 << 16;

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "aarch64")]
mod neon;
#[cfg(target_arch = "x86_64")]
mod x86;

use panoptes_simd::Level;

/// The level the EVT 3.0 count and decode kernels run at under the current `PANOPTES_SIMD`
/// cap ([`panoptes_simd::set_cap`]): `avx512` where the cap allows it and the CPU also has
/// AVX-512 BITALG and VBMI2, else `avx2` (x86-64-v3), `neon` on aarch64, else `scalar`.
/// Every level decodes bit-identically.
#[must_use]
pub fn evt3_level() -> Level {
    if panoptes_simd::allows(Level::Avx512)
        && panoptes_simd::x86_has("avx512bitalg")
        && panoptes_simd::x86_has("avx512vbmi2")
    {
        Level::Avx512
    } else if panoptes_simd::allows(Level::Avx2) {
        Level::Avx2
    } else if panoptes_simd::allows(Level::Neon) {
        Level::Neon
    } else {
        Level::Scalar
    }
}

/// Whether this CPU runs the EVT 3.0 kernels of `level` (AVX-512 also needs BITALG and VBMI2).
#[inline]
pub(crate) fn level_on_cpu(level: Level) -> bool {
    match level {
        Level::Avx512 => {
            level.on_cpu()
                && panoptes_simd::x86_has("avx512bitalg")
                && panoptes_simd::x86_has("avx512vbmi2")
        }
        _ => level.on_cpu(),
    }
}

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
    const MAX_PER_WORD: usize = 12;

    fn bound(words: &[u8]) -> Option<usize> {
        // Every ADDR_X word and every set bit of a vector word, in blocks whose sums fit u16
        // lanes (so the loop vectorises).
        let (words, _) = words.as_chunks::<2>();
        let mut total = 0;
        for block in words.chunks(4096) {
            let mut sum = 0u16;
            for w in block {
                let w = u16::from_le_bytes(*w);
                let ty = w >> 12;
                let m = match ty {
                    VECT_12 => 0xFFF,
                    VECT_8 => 0xFF,
                    _ => 0,
                };
                sum += (w & m).count_ones() as u16 + u16::from(ty == ADDR_X);
            }
            total += usize::from(sum);
        }
        Some(total)
    }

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
        self.run_at::<WRITE>(evt3_level(), words, out, n, triggers)
    }
}

impl Evt3State {
    /// Counts (without `WRITE`) or decodes `words` (after the start) with the kernels of
    /// `level` (a level this CPU lacks, or without EVT 3.0 kernels on this architecture, runs
    /// the scalar code).
    #[inline]
    pub(crate) fn run_at<const WRITE: bool>(
        &mut self,
        level: Level,
        words: &[[u8; 2]],
        out: &mut [Event],
        n: &mut usize,
        triggers: &mut Vec<Trigger>,
    ) -> Result<(), OutOfSpace> {
        match level {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 if level_on_cpu(Level::Avx512) => {
                // SAFETY: `level_on_cpu` has checked at run time that this CPU has x86-64-v4
                // (with v3's BMI1/2, LZCNT, POPCNT) plus AVX-512 BITALG and VBMI2, every feature
                // the AVX-512 functions are compiled with.
                #[allow(unsafe_code)]
                unsafe {
                    if WRITE {
                        return x86::decode_words(self, words, out, n, triggers);
                    }
                    *n += x86::count_words(self, words);
                    return Ok(());
                }
            }
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 if level_on_cpu(Level::Avx2) => {
                // SAFETY: `level_on_cpu` has checked at run time that this CPU has x86-64-v3
                // (AVX2, BMI1/2, LZCNT, POPCNT), every feature the AVX2 functions are compiled
                // with.
                #[allow(unsafe_code)]
                unsafe {
                    if WRITE {
                        return avx2::decode_words(self, words, out, n, triggers);
                    }
                    *n += avx2::count_words(self, words);
                    return Ok(());
                }
            }
            #[cfg(target_arch = "aarch64")]
            Level::Neon if level_on_cpu(Level::Neon) => {
                // SAFETY: `level_on_cpu` has checked that this CPU has Advanced SIMD (NEON),
                // the one feature the NEON functions are compiled with (part of ARMv8-A and
                // enabled in every aarch64 Rust target anyway).
                #[allow(unsafe_code)]
                unsafe {
                    if WRITE {
                        return neon::decode_words(self, words, out, n, triggers);
                    }
                    *n += neon::count_words(self, words);
                    return Ok(());
                }
            }
            _ => {}
        }
        if WRITE {
            self.decode_words_with::<SCALAR_K>(words, out, n, triggers)
        } else {
            *n += self.count_words(words);
            Ok(())
        }
    }
}

/// Set bits of every 12-bit value.
static POPCOUNT_12: [u8; 4096] = {
    let mut t = [0u8; 4096];
    let mut i = 0;
    while i < 4096 {
        t[i] = (i as u32).count_ones() as u8;
        i += 1;
    }
    t
};

/// The bits of a 12-bit vector whose pixel is inside the sensor: `room` columns are left
/// before the right edge (0 when the row itself is outside).
#[inline(always)]
fn inside_bits(room: u32) -> u32 {
    (1u32 << room.min(12)) - 1
}

impl Evt3State {
    /// Counts the CD events of `words` (after the start), keeping only what counting needs
    /// (row, its validity, the vector base): one branch-free step per word.
    #[inline(always)]
    fn count_words(&mut self, words: &[[u8; 2]]) -> usize {
        let (width, height) = (self.width, self.height);
        let mut y = self.y;
        let mut y_ok = self.y_ok;
        let mut base = self.base_x;
        let mut k = 0usize;
        for w in words {
            let w = u32::from(u16::from_le_bytes(*w));
            let ty = w >> 12;
            let a = w & 0x7FF;
            let span = match ty {
                4 => 12,
                5 => 8,
                _ => 0,
            };
            let room = if y_ok { width.saturating_sub(base) } else { 0 };
            let bits = w & ((1u32 << span) - 1) & inside_bits(room);
            k += usize::from(POPCOUNT_12[bits as usize]);
            k += usize::from(ty == u32::from(ADDR_X) && y_ok && a < width);
            base = if ty == u32::from(VECT_BASE_X) {
                a
            } else {
                (base + span).min(BASE_X_CAP)
            };
            if ty == u32::from(ADDR_Y) {
                y = a as u16;
                y_ok = a < height;
            }
        }
        self.y = y;
        self.y_ok = y_ok;
        self.base_x = base;
        k
    }

    /// Decodes `words` (after the start) into `out[*n..]`. On [`OutOfSpace`] the state is
    /// left half-updated: the caller restores its saved copy. With `K` = `AVX512_K` or `AVX2_K`,
    /// vector words with room for 12 events are written by that kernel's `vector_inside` (only
    /// called from a function compiled with its features after run-time detection), the rest
    /// by the scalar code.
    #[inline(always)]
    fn decode_words_with<const K: u8>(
        &mut self,
        words: &[[u8; 2]],
        out: &mut [Event],
        n: &mut usize,
        triggers: &mut Vec<Trigger>,
    ) -> Result<(), OutOfSpace> {
        let out = as_pairs(out);
        let width = self.width;
        // The hot state, in few registers: the time (loops, high, low), the upper half of the
        // vector events (y and polarity, x = 0), the row's x limit (0 outside the sensor), the
        // vector base, the output index.
        let mut t = self.time() as u64;
        let mut row = upper(0, self.y, self.pol);
        let mut lim = if self.y_ok { width } else { 0 };
        let mut base = self.base_x;
        let mut k = *n;
        let mut dropped = 0u64;
        for w in words {
            let w = u16::from_le_bytes(*w);
            match w >> 12 {
                VECT_12 => {
                    let mask = u32::from(w & 0xFFF);
                    #[cfg(target_arch = "x86_64")]
                    if K != SCALAR_K && base + 12 <= lim && k + 12 <= out.len() {
                        // SAFETY: `K` is `AVX512_K` only in `x86::decode_words`, `AVX2_K` only
                        // in `avx2::decode_words`, which run after run-time detection of their
                        // features; room for 12 events at `k` is checked above.
                        #[allow(unsafe_code)]
                        unsafe {
                            if K == AVX512_K {
                                x86::vector_inside::<12>(mask, t, row, &mut base, out, &mut k);
                            } else {
                                avx2::vector_inside::<12>(mask, t, row, &mut base, out, &mut k);
                            }
                        }
                        continue;
                    }
                    vector::<12>(mask, t, row, lim, &mut base, out, &mut k)
                        .map_err(|()| OutOfSpace)
                        .map(|d| dropped += d)?;
                }
                ADDR_Y => {
                    let y = w & 0x7FF;
                    row = (row & !0xFFFF_FFFF) | u64::from(y) << 16;
                    lim = if u32::from(y) < self.height { width } else { 0 };
                }
                VECT_BASE_X => {
                    base = u32::from(w & 0x7FF);
                    row = (row & 0xFFFF_FFFF) | u64::from((w >> 11) & 1) << 32;
                }
                VECT_8 => {
                    let mask = u32::from(w & 0xFF);
                    #[cfg(target_arch = "x86_64")]
                    if K != SCALAR_K && base + 8 <= lim && k + 12 <= out.len() {
                        // SAFETY: `K` is `AVX512_K` only in `x86::decode_words`, `AVX2_K` only
                        // in `avx2::decode_words`, which run after run-time detection of their
                        // features; room for 12 events at `k` is checked above.
                        #[allow(unsafe_code)]
                        unsafe {
                            if K == AVX512_K {
                                x86::vector_inside::<8>(mask, t, row, &mut base, out, &mut k);
                            } else {
                                avx2::vector_inside::<8>(mask, t, row, &mut base, out, &mut k);
                            }
                        }
                        continue;
                    }
                    vector::<8>(mask, t, row, lim, &mut base, out, &mut k)
                        .map_err(|()| OutOfSpace)
                        .map(|d| dropped += d)?;
                }
                ADDR_X => {
                    let x = w & 0x7FF;
                    if u32::from(x) < lim {
                        let p = u64::from((w >> 11) & 1) << 32;
                        *out.get_mut(k).ok_or(OutOfSpace)? =
                            [t, (row & 0xFFFF_0000) | p | u64::from(x)];
                        k += 1;
                    } else {
                        dropped += 1;
                    }
                }
                TIME_LOW => t = (t & !0xFFF) | u64::from(w & 0xFFF),
                TIME_HIGH => {
                    let high = u64::from(w & 0xFFF);
                    let old = (t >> 12) & 0xFFF;
                    let mut loops = t >> 24;
                    if old >= 2048 + high {
                        loops += 1;
                    }
                    // A new high restarts the low bits; the same high keeps them.
                    let low = if high == old { t & 0xFFF } else { 0 };
                    t = loops << 24 | high << 12 | low;
                }
                EXT_TRIGGER => triggers.push(Trigger {
                    t_us: t as i64,
                    channel: u32::from((w >> 8) & 0xF),
                    value: u32::from(w & 1),
                }),
                // OTHERS (0xE), CONTINUED_4/12 (0x7, 0xF), padding and unknown types.
                _ => {}
            }
        }
        self.loops = t >> 24;
        self.high = ((t >> 12) & 0xFFF) as u32;
        self.low = (t & 0xFFF) as u32;
        self.y = ((row >> 16) & 0xFFFF) as u16;
        self.pol = ((row >> 32) & 1) as u8;
        // (A zero-width sensor keeps nothing either way.)
        self.y_ok = lim != 0;
        self.base_x = base;
        self.dropped += dropped;
        *n = k;
        Ok(())
    }
}

/// Writes one VECT_12 (`SPAN` 12) or VECT_8 (`SPAN` 8) word of `mask` at `*base` (then
/// advanced) into `out[*k..]`: events `[t, row + x]`, columns at or past `lim` dropped. Returns
/// the events dropped; `Err` when `out` is full.
#[inline(always)]
fn vector<const SPAN: u32>(
    mask: u32,
    t: u64,
    row: u64,
    lim: u32,
    base: &mut u32,
    out: &mut [[u64; 2]],
    k: &mut usize,
) -> Result<u64, ()> {
    let b = *base;
    *base = (b + SPAN).min(BASE_X_CAP);
    // x < 2^16 here, so adding it to `row` only sets the x bytes.
    let first = Pair::new(t, row + u64::from(b));
    if b + SPAN <= lim {
        // Every pixel of the vector is inside the sensor (the common case).
        if let Some(dst) = out.get_mut(*k..*k + 12) {
            let dst: &mut [[u64; 2]; 12] = dst.try_into().map_err(|_| ())?;
            if mask == (1 << SPAN) - 1 {
                for (i, slot) in (0u32..).zip(&mut dst[..SPAN as usize]) {
                    first.plus(i).store(slot);
                }
                *k += SPAN as usize;
            } else {
                // Store every candidate and advance by its bit: the set bits end up packed
                // without a data-dependent branch.
                let mut j = 0;
                for i in 0..SPAN {
                    first.plus(i).store(&mut dst[j]);
                    j += ((mask >> i) & 1) as usize;
                }
                *k += j;
            }
            return Ok(0);
        }
        let cnt = mask.count_ones() as usize;
        let dst = out.get_mut(*k..*k + cnt).ok_or(())?;
        let mut m = mask;
        for slot in dst {
            first.plus(m.trailing_zeros()).store(slot);
            m &= m - 1;
        }
        *k += cnt;
        return Ok(0);
    }
    let mut m = mask;
    let mut dropped = 0;
    while m != 0 {
        let i = m.trailing_zeros();
        m &= m - 1;
        if b + i < lim {
            first.plus(i).store(out.get_mut(*k).ok_or(())?);
            *k += 1;
        } else {
            dropped += 1;
        }
    }
    Ok(dropped)
}

/// One event as its two 8-byte halves (t; x, y, p, padding) in one SSE2 register, so that it is
/// written with one 16-byte store: x86-64 always has SSE2.
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[derive(Clone, Copy)]
struct Pair(std::arch::x86_64::__m128i);

// SAFETY (every block below): the intrinsics need SSE2, which this impl is compiled only with
// (`target_feature = "sse2"`, part of every x86-64 target).
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[allow(unsafe_code)]
impl Pair {
    #[inline(always)]
    fn new(t: u64, upper: u64) -> Pair {
        // SAFETY: SSE2 (above); no memory access.
        Pair(unsafe { std::arch::x86_64::_mm_set_epi64x(upper as i64, t as i64) })
    }

    /// The event `i` columns to the right.
    #[inline(always)]
    fn plus(self, i: u32) -> Pair {
        use std::arch::x86_64::{_mm_add_epi64, _mm_set_epi64x};
        // SAFETY: SSE2 (above); no memory access.
        Pair(unsafe { _mm_add_epi64(self.0, _mm_set_epi64x(i64::from(i), 0)) })
    }

    #[inline(always)]
    fn store(self, slot: &mut [u64; 2]) {
        // SAFETY: SSE2 (above); `slot` is a live, exclusive, writable 16-byte location (a
        // `&mut [u64; 2]`) and `_mm_storeu_si128` has no alignment requirement.
        unsafe { std::arch::x86_64::_mm_storeu_si128(std::ptr::from_mut(slot).cast(), self.0) }
    }
}

/// One event as its two 8-byte halves (portable version).
#[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
#[derive(Clone, Copy)]
struct Pair([u64; 2]);

#[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
impl Pair {
    #[inline(always)]
    fn new(t: u64, upper: u64) -> Pair {
        Pair([t, upper])
    }

    #[inline(always)]
    fn plus(self, i: u32) -> Pair {
        Pair([self.0[0], self.0[1] + u64::from(i)])
    }

    #[inline(always)]
    fn store(self, slot: &mut [u64; 2]) {
        *slot = self.0;
    }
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

    /// Makes the words that follow decodable without the earlier ones: repeats the current
    /// TIME_HIGH and TIME_LOW and forgets the row, so the next event writes its ADDR_Y again (a
    /// decoder reading the whole stream sees the same time again, which changes nothing). For
    /// streams cut into packets that are read one by one (ROS 2 `EventPacket`s).
    pub fn restart(&mut self, out: &mut Vec<u8>) {
        if let Some(high) = self.high {
            push(out, TIME_HIGH, (high & 0xFFF) as u16);
            if let Some(low) = self.low {
                push(out, TIME_LOW, low as u16);
            }
        }
        self.y = None;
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
mod kernel_tests;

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
    fn restart_makes_packets_decodable_alone_without_changing_the_stream() {
        let a: Vec<Event> = (0..5u16)
            .map(|x| Event::new(70_000, 10 + x, 3, 1))
            .collect();
        let b = [Event::new(70_001, 4, 3, 1), Event::new(90_000, 5, 6, 0)];
        let mut enc = Evt3Encoder::new();
        let mut first = Vec::new();
        enc.restart(&mut first); // nothing to repeat yet
        assert!(first.is_empty());
        enc.encode(&a, &mut first).expect("encodes");
        let mut second = Vec::new();
        enc.restart(&mut second);
        enc.encode(&b, &mut second).expect("encodes");
        let (alone, _) = decode_all(&second);
        assert_eq!(alone, b);
        let (all, _) = decode_all(&[first, second].concat());
        assert_eq!(all, [a, b.to_vec()].concat());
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

    #[test]
    fn split_anywhere_matches_whole_and_bound_covers_count() {
        // A pseudo-random word stream (all types, rows and bases beyond a small sensor):
        // decoding it in pieces of every size gives the same events, and the stateless bound
        // is never below the exact count.
        let mut x = 0x1234_5678u32;
        let ws: Vec<u16> = std::iter::once(0x8001)
            .chain((0..4000).map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                let ty = [0u16, 2, 3, 4, 4, 4, 5, 6, 8, 0xA, 0xE][(x % 11) as usize];
                let payload = if ty == 0 || ty == 2 || ty == 3 {
                    ((x >> 8) & 0xFFF) as u16 & 0x87F
                } else {
                    ((x >> 8) & 0xFFF) as u16
                };
                (ty << 12) | payload
            }))
            .collect();
        let b = words(&ws);
        let g = Some(Geometry {
            width: 100,
            height: 90,
        });
        let mut whole = Vec::new();
        let mut d = Evt3Decoder::new(g);
        d.decode_to_vec(&b, &mut whole).expect("decode");
        assert!(!whole.is_empty());
        for piece in [1, 3, 64, 1000] {
            let mut d = Evt3Decoder::new(g);
            let mut v = Vec::new();
            for chunk in b.chunks(piece) {
                assert!(d.bound(chunk) >= d.count(chunk));
                let n = d.count(chunk);
                let mut exact = vec![Event::default(); n];
                assert_eq!(d.clone().decode(chunk, &mut exact).expect("decode"), n);
                d.decode_to_vec(chunk, &mut v).expect("decode");
                assert_eq!(&v[v.len() - n..], &exact[..]);
            }
            assert_eq!(v, whole, "pieces of {piece} bytes");
        }
    }
}
