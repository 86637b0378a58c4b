//! NEON kernels of the EVT 3.0 decoder (aarch64, where Advanced SIMD is baseline), bit-identical
//! to the scalar code (tests in `super::kernel_tests`, run under qemu-aarch64). The same rules
//! as the AVX2 kernels, on 8-lane registers:
//! - decoding ([`decode_words`]): runs of up to 8 words without TIME_HIGH or EXT_TRIGGER go
//!   through [`decode_block`]: the state before every word (last TIME_LOW, ADDR_Y, VECT_BASE_X
//!   with its polarity, vector spans since) by three-step segmented scans (`ext` lane shifts
//!   and bit selects), then every word with events writes them with 16-byte stores whose x
//!   offsets come from a table of the set bits of each nibble; runs where a row is outside the
//!   sensor, a vector reaches its right edge or the output is nearly full go word by word
//!   through the scalar loop;
//! - counting ([`count_words`]): blocks of 32 words in four registers; when every row of the
//!   block is inside the sensor and no vector can reach the right edge (bound: the block's
//!   largest VECT_BASE_X plus its vector spans), the count is the set bits of its vector words
//!   (`cnt`) plus its in-sensor ADDR_X words, else the block is counted word by word.

use std::arch::aarch64::{
    uint16x8_t, vaddlvq_u8, vaddq_u16, vaddq_u64, vaddvq_u16, vandq_u16, vbicq_u16, vbslq_u16,
    vceqq_u16, vcgeq_u16, vcgtq_u16, vcltq_u16, vcntq_u8, vdupq_n_u16, vdupq_n_u64, vextq_u16,
    vld1q_u16, vld1q_u64, vmaxq_u16, vmaxvq_u16, vorrq_u16, vreinterpretq_u8_u16, vsetq_lane_u64,
    vshlq_n_u16, vshrq_n_u16, vst1q_u16, vst1q_u64, vsubq_u16, vtstq_u16,
};

use panoptes_proto::{Event, Trigger};

use super::{BASE_X_CAP, Evt3State, OutOfSpace, SCALAR_K};
use crate::pairs::as_pairs;

/// The word types of the block rules.
const TIME_HIGH: u16 = 0x8;
const EXT_TRIGGER: u16 = 0xA;

/// Shortest run of words worth the block kernel.
const MIN_RUN: usize = 4;

/// Lane `i` holds `1 << i`.
const LANE_BITS: [u16; 8] = [1, 2, 4, 8, 16, 32, 64, 128];
/// Lane `i` holds `i`.
const LANE_INDEX: [u16; 8] = [0, 1, 2, 3, 4, 5, 6, 7];

#[target_feature(enable = "neon")]
#[inline]
fn load(a: &[u16; 8]) -> uint16x8_t {
    // SAFETY: `a` is 16 readable bytes; `ld1` has no alignment requirement.
    #[allow(unsafe_code)]
    unsafe {
        vld1q_u16(a.as_ptr())
    }
}

#[target_feature(enable = "neon")]
#[inline]
fn load_words(w: &[[u8; 2]; 8]) -> uint16x8_t {
    // SAFETY: `w` is 16 readable bytes, 8 little-endian 16-bit words (aarch64 Linux is
    // little-endian); `ld1` has no alignment requirement.
    #[allow(unsafe_code)]
    unsafe {
        vld1q_u16(w.as_ptr().cast::<u16>())
    }
}

#[target_feature(enable = "neon")]
#[inline]
fn store(v: uint16x8_t) -> [u16; 8] {
    let mut a = [0u16; 8];
    // SAFETY: `a` is 16 writable bytes; `st1` has no alignment requirement.
    #[allow(unsafe_code)]
    unsafe {
        vst1q_u16(a.as_mut_ptr(), v);
    }
    a
}

/// Bit `i` set for every lane `i` of `m` (all ones or all zeros per lane).
#[target_feature(enable = "neon")]
#[inline]
fn lane_mask(m: uint16x8_t) -> u32 {
    u32::from(vaddvq_u16(vandq_u16(m, load(&LANE_BITS))))
}

/// Whether any lane of `m` is not zero.
#[target_feature(enable = "neon")]
#[inline]
fn any(m: uint16x8_t) -> bool {
    vmaxvq_u16(m) != 0
}

/// `v`'s lanes moved up by `S` lanes (1, 2 or 4), lanes below `S` taken from `fill`.
#[target_feature(enable = "neon")]
#[inline]
fn shift_up<const S: i32>(v: uint16x8_t, fill: uint16x8_t) -> uint16x8_t {
    match S {
        1 => vextq_u16::<7>(fill, v),
        2 => vextq_u16::<6>(fill, v),
        _ => vextq_u16::<4>(fill, v),
    }
}

/// Per lane, the value of the last lane of `marks` at or before it, `before` (equal lanes)
/// where there is none: a segmented scan in three steps.
#[target_feature(enable = "neon")]
#[inline]
fn carry(marks: uint16x8_t, values: uint16x8_t, before: uint16x8_t) -> uint16x8_t {
    let zero = vdupq_n_u16(0);
    let mut cur = vbslq_u16(marks, values, before);
    let mut m = marks;
    cur = vbslq_u16(m, cur, shift_up::<1>(cur, before));
    m = vorrq_u16(m, shift_up::<1>(m, zero));
    cur = vbslq_u16(m, cur, shift_up::<2>(cur, before));
    m = vorrq_u16(m, shift_up::<2>(m, zero));
    vbslq_u16(m, cur, shift_up::<4>(cur, before))
}

/// Per lane, the sum of `v`'s lanes at or before it.
#[target_feature(enable = "neon")]
#[inline]
fn prefix_sum(v: uint16x8_t) -> uint16x8_t {
    let zero = vdupq_n_u16(0);
    let mut s = vaddq_u16(v, shift_up::<1>(v, zero));
    s = vaddq_u16(s, shift_up::<2>(s, zero));
    vaddq_u16(s, shift_up::<4>(s, zero))
}

/// The set bits of all lanes of `v`.
#[target_feature(enable = "neon")]
#[inline]
fn popcount_sum(v: uint16x8_t) -> u32 {
    u32::from(vaddlvq_u8(vcntq_u8(vreinterpretq_u8_u16(v))))
}

/// For each 4-bit mask, the x offsets of 4 events packing its set bits first, in order (the
/// other events: anything), as `[t offset 0, x offset]` pairs.
static NIBBLE: [[[u64; 2]; 4]; 16] = {
    let mut t = [[[0u64; 2]; 4]; 16];
    let mut m = 0;
    while m < 16 {
        let mut j = 0;
        let mut i = 0;
        while i < 4 {
            if m >> i & 1 != 0 {
                t[m][j][1] = i as u64;
                j += 1;
            }
            i += 1;
        }
        m += 1;
    }
    t
};

/// Writes the events of the low `4 * NIBBLES` bits of `mask` (`[t, u + i]` for set bit `i`),
/// packed, into `dst`: 4 stores of 16 bytes per nibble. Returns the events written.
#[target_feature(enable = "neon")]
#[inline]
fn write_vector<const NIBBLES: usize>(dst: &mut [[u64; 2]], t: u64, u: u64, mask: u32) -> usize {
    // Every store below writes `dst[j .. j + 4]` with `j` at most the set bits below the
    // nibble, so it ends at or before `4 * NIBBLES`: checked once here.
    let dst = &mut dst[..4 * NIBBLES];
    let p = dst.as_mut_ptr();
    let pair = vsetq_lane_u64::<0>(t, vdupq_n_u64(u));
    let mut j = 0usize;
    for q in 0..NIBBLES {
        let nib = (mask >> (4 * q)) & 0xF;
        let row = &NIBBLE[nib as usize];
        let base = vaddq_u64(pair, vsetq_lane_u64::<0>(0, vdupq_n_u64(4 * q as u64)));
        // SAFETY: `j + 3 < 4 * (q + 1) <= dst.len()` (see above), so each store writes 16
        // bytes inside `dst`, exclusively borrowed; `row[i]` is 16 readable bytes; `ld1`/`st1`
        // have no alignment requirement.
        #[allow(unsafe_code)]
        unsafe {
            for (i, o) in row.iter().enumerate() {
                let e = vaddq_u64(base, vld1q_u64(o.as_ptr()));
                vst1q_u64(p.add(j + i).cast::<u64>(), e);
            }
        }
        j += nib.count_ones() as usize;
    }
    j
}

/// [`Evt3State::decode_words_with`] with the NEON block kernel: runs of up to 8 words without
/// TIME_HIGH or EXT_TRIGGER words go through [`decode_block`] when its rule applies, every other
/// word through the scalar loop.
#[target_feature(enable = "neon")]
pub(super) fn decode_words(
    state: &mut Evt3State,
    words: &[[u8; 2]],
    out: &mut [Event],
    n: &mut usize,
    triggers: &mut Vec<Trigger>,
) -> Result<(), OutOfSpace> {
    let mut pos = 0;
    while let Some(block) = words.get(pos..).and_then(|w| w.first_chunk::<8>()) {
        let v = load_words(block);
        let ty = vshrq_n_u16::<12>(v);
        let special = vorrq_u16(
            vceqq_u16(ty, vdupq_n_u16(TIME_HIGH)),
            vceqq_u16(ty, vdupq_n_u16(EXT_TRIGGER)),
        );
        let run = (lane_mask(special) | 1 << 8).trailing_zeros() as usize;
        if run >= MIN_RUN && decode_block(state, v, run, as_pairs(out), n) {
            pos += run;
            continue;
        }
        // The run and the special word after it, word by word.
        let end = pos + (run + 1).min(8);
        state.decode_words_with::<SCALAR_K>(&words[pos..end], out, n, triggers)?;
        pos = end;
    }
    state.decode_words_with::<SCALAR_K>(&words[pos..], out, n, triggers)
}

/// Decodes the first `run` words of `v` (none of them TIME_HIGH or EXT_TRIGGER) at once when
/// every row they select is inside the sensor (the current one too), no vector word reaches
/// the right edge, and `out` has room for their events plus 12. Returns `false` with nothing
/// changed when the rule does not apply.
#[target_feature(enable = "neon")]
#[inline]
fn decode_block(
    s: &mut Evt3State,
    v: uint16x8_t,
    run: usize,
    out: &mut [[u64; 2]],
    k: &mut usize,
) -> bool {
    if !s.y_ok {
        return false;
    }
    let dup = vdupq_n_u16;
    let active = vcltq_u16(load(&LANE_INDEX), dup(run as u16));
    let ty = vshrq_n_u16::<12>(v);
    let a = vandq_u16(v, dup(0x7FF));
    let is = |t: u16| vandq_u16(vceqq_u16(ty, dup(t)), active);
    let (is_y, is_x, is_b, is_12, is_8, is_tl) = (is(0), is(2), is(3), is(4), is(5), is(6));
    let width = dup(s.width as u16);
    if any(vandq_u16(is_y, vcgeq_u16(a, dup(s.height as u16)))) {
        return false;
    }
    let span = vorrq_u16(vandq_u16(is_12, dup(12)), vandq_u16(is_8, dup(8)));
    let inc = prefix_sum(span);
    let before = vsubq_u16(inc, span);
    // The base carried as value - spans before it in 15 bits, the polarity in bit 15; the
    // incoming base capped (a base past 2048 leaves every vector outside the sensor).
    let low15 = dup(0x7FFF);
    let pol_bit = vandq_u16(vshrq_n_u16::<11>(v), dup(1));
    let packed = vorrq_u16(
        vandq_u16(vsubq_u16(a, before), low15),
        vshlq_n_u16::<15>(pol_bit),
    );
    let base0 = s.base_x.min(4095) as u16 | u16::from(s.pol) << 15;
    let c = carry(is_b, packed, dup(base0));
    let base = vandq_u16(vaddq_u16(c, before), low15);
    let is_v = vorrq_u16(is_12, is_8);
    if any(vandq_u16(is_v, vcgtq_u16(vaddq_u16(base, span), width))) {
        return false;
    }
    let x_in = vandq_u16(is_x, vcltq_u16(a, width));
    let keep = vorrq_u16(vandq_u16(is_12, dup(0xFFF)), vandq_u16(is_8, dup(0xFF)));
    let bits = vorrq_u16(vandq_u16(v, keep), vandq_u16(x_in, dup(1)));
    let total = popcount_sum(bits) as usize;
    if *k + total + 12 > out.len() {
        return false;
    }
    let pol = vshrq_n_u16::<15>(c);
    let y = store(carry(is_y, a, dup(s.y)));
    let low = store(carry(is_tl, vandq_u16(v, dup(0xFFF)), dup(s.low as u16)));
    // ADDR_X words carry their own x and polarity.
    let xs = store(vbslq_u16(is_x, a, base));
    let ps = store(vbslq_u16(is_x, pol_bit, pol));
    let emit = lane_mask(vtstq_u16(bits, bits));
    let bits = store(bits);
    let t_high = (s.loops << 24) | (u64::from(s.high) << 12);
    let dst = &mut out[*k..*k + total + 12];
    let mut j = 0usize;
    let mut e = emit;
    while e != 0 {
        let i = e.trailing_zeros() as usize;
        e &= e - 1;
        let t = t_high | u64::from(low[i]);
        let u = u64::from(xs[i]) | u64::from(y[i]) << 16 | u64::from(ps[i]) << 32;
        // `j` is at most `total` minus this word's events: 12 slots remain from `j`.
        j += write_vector::<3>(&mut dst[j..], t, u, u32::from(bits[i]));
    }
    debug_assert_eq!(j, total);
    *k += total;
    // The state after the run: the carried values of its last word.
    let last = run - 1;
    s.low = u32::from(low[last]);
    s.y = y[last];
    let inc_last = store(inc)[last];
    if any(is_b) {
        let c = store(c)[last];
        s.pol = (c >> 15) as u8;
        s.base_x = u32::from((c & 0x7FFF).wrapping_add(inc_last) & 0x7FFF);
    } else {
        s.base_x = (s.base_x + u32::from(inc_last)).min(BASE_X_CAP);
    }
    s.dropped += u64::from(lane_mask(vbicq_u16(is_x, x_in)).count_ones());
    true
}

/// [`Evt3State::count_words`] by blocks of 32 words where the fast rule applies.
#[target_feature(enable = "neon")]
pub(super) fn count_words(state: &mut Evt3State, words: &[[u8; 2]]) -> usize {
    let (blocks, rest) = words.as_chunks::<32>();
    let mut k = 0;
    for block in blocks {
        k += match count_block(state, block) {
            Some(n) => n,
            None => state.count_words(block.as_slice()),
        };
    }
    k + state.count_words(rest)
}

/// The count of one block of 32 words when every row it selects is inside the sensor, the
/// row is already inside, and no vector word can reach the right edge; `None` (state
/// untouched) otherwise.
#[target_feature(enable = "neon")]
#[inline]
fn count_block(s: &mut Evt3State, block: &[[u8; 2]; 32]) -> Option<usize> {
    if !s.y_ok {
        return None;
    }
    let dup = vdupq_n_u16;
    let width = dup(s.width as u16);
    let height = dup(s.height as u16);
    let (quarters, _) = block.as_chunks::<8>();
    let (mut m_y, mut m_b, mut m_12, mut m_8) = (0u32, 0u32, 0u32, 0u32);
    let mut y_out = dup(0);
    let mut max_b = dup(0);
    let mut events = 0u32;
    for (q, words) in quarters.iter().enumerate() {
        let v = load_words(words);
        let ty = vshrq_n_u16::<12>(v);
        let a = vandq_u16(v, dup(0x7FF));
        let is = |t: u16| vceqq_u16(ty, dup(t));
        let (is_y, is_x, is_b, is_12, is_8) = (is(0), is(2), is(3), is(4), is(5));
        y_out = vorrq_u16(y_out, vandq_u16(is_y, vcgeq_u16(a, height)));
        max_b = vmaxq_u16(max_b, vandq_u16(is_b, a));
        let keep = vorrq_u16(vandq_u16(is_12, dup(0xFFF)), vandq_u16(is_8, dup(0xFF)));
        let x_in = vandq_u16(is_x, vcltq_u16(a, width));
        // The vector bits, and 1 for an in-sensor ADDR_X.
        events += popcount_sum(vorrq_u16(vandq_u16(v, keep), vandq_u16(x_in, dup(1))));
        let at = 8 * q as u32;
        m_y |= lane_mask(is_y) << at;
        m_b |= lane_mask(is_b) << at;
        m_12 |= lane_mask(is_12) << at;
        m_8 |= lane_mask(is_8) << at;
    }
    if any(y_out) {
        return None;
    }
    let m_v = m_12 | m_8;
    let spans = 12 * m_12.count_ones() + 8 * m_8.count_ones();
    if m_v != 0 {
        // Every vector's base is at most the largest base it can start from (the block's
        // largest VECT_BASE_X, and the incoming base unless a VECT_BASE_X comes first) plus
        // the spans of the vectors before it.
        let max_b = u32::from(vmaxvq_u16(max_b));
        let start = if m_b.trailing_zeros() < m_v.trailing_zeros() {
            max_b
        } else {
            max_b.max(s.base_x)
        };
        if start + spans > s.width {
            return None;
        }
    }
    let word = |i: u32| u16::from_le_bytes(block[i as usize]);
    if m_y != 0 {
        s.y = word(31 - m_y.leading_zeros()) & 0x7FF;
    }
    if m_b != 0 {
        let j = 31 - m_b.leading_zeros();
        let after = |m: u32| (u64::from(m) >> (j + 1)).count_ones();
        s.base_x = u32::from(word(j) & 0x7FF) + 12 * after(m_12) + 8 * after(m_8);
    } else {
        s.base_x = (s.base_x + spans).min(BASE_X_CAP);
    }
    Some(events as usize)
}
