//! AVX2 kernels of the EVT 3.0 decoder (x86-64-v3: AVX2, BMI1/2, LZCNT, POPCNT), for CPUs
//! without AVX-512; bit-identical to the scalar code (tests in `super::tests`). AVX2 has no
//! compress, no masked operations and no 16-bit cross-lane permutation, so:
//! - decoding ([`decode_words`]): runs of up to 16 words without TIME_HIGH or EXT_TRIGGER go
//!   through [`decode_block`]: the state before every word (last TIME_LOW, ADDR_Y, VECT_BASE_X
//!   with its polarity, and the vector spans since) is computed in one register by log-step
//!   segmented scans (lane shifts by 1, 2, 4, 8 across the two 128-bit halves, then blends),
//!   then every word with events writes them with six 32-byte stores of 2 events whose x
//!   offsets come from a table of the set bits of each nibble (no data-dependent branch per
//!   word); runs where a row is outside the sensor, a vector reaches its right edge or the
//!   output is nearly full go word by word through the scalar loop, whose full-room vector
//!   words use [`vector_inside`];
//! - counting ([`count_words`]): blocks of 32 words are classified in two registers (byte masks
//!   from `movemask`); when every row of the block is inside the sensor and no vector can
//!   reach the right edge (bound: the block's largest VECT_BASE_X plus its vector spans), the
//!   count is the set bits of its vector words (nibble-table popcount) plus its in-sensor
//!   ADDR_X words, else the block is counted word by word.

use std::arch::x86_64::{
    __m128i, __m256i, _mm_add_epi64, _mm_cvtsi128_si64, _mm_extract_epi64, _mm_minpos_epu16,
    _mm_xor_si128, _mm256_add_epi16, _mm256_add_epi64, _mm256_alignr_epi8, _mm256_and_si256,
    _mm256_andnot_si256, _mm256_blendv_epi8, _mm256_castsi256_si128, _mm256_cmpeq_epi16,
    _mm256_cmpgt_epi16, _mm256_extracti128_si256, _mm256_loadu_si256, _mm256_max_epu16,
    _mm256_movemask_epi8, _mm256_or_si256, _mm256_packs_epi16, _mm256_permute2x128_si256,
    _mm256_permute4x64_epi64, _mm256_sad_epu8, _mm256_set_epi64x, _mm256_set1_epi16,
    _mm256_setr_epi8, _mm256_setr_epi16, _mm256_setzero_si256, _mm256_shuffle_epi8,
    _mm256_srli_epi16, _mm256_storeu_si256, _mm256_sub_epi16, _mm256_testz_si256, _pext_u32,
};

use panoptes_proto::{Event, Trigger};

use super::{AVX2_K, BASE_X_CAP, Evt3State, OutOfSpace};
use crate::pairs::as_pairs;

/// The word types of the block rules.
const TIME_HIGH: i16 = 0x8;
const EXT_TRIGGER: i16 = 0xA;

/// Shortest run of words worth the block kernel.
const MIN_RUN: usize = 4;

/// [`Evt3State::decode_words_with`] with the AVX2 kernels: runs of up to 16 words without
/// TIME_HIGH or EXT_TRIGGER words go through [`decode_block`] when its rule applies, every other
/// word through the scalar loop (whose full-room vector words use [`vector_inside`]).
#[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
pub(super) fn decode_words(
    state: &mut Evt3State,
    words: &[[u8; 2]],
    out: &mut [Event],
    n: &mut usize,
    triggers: &mut Vec<Trigger>,
) -> Result<(), OutOfSpace> {
    let mut pos = 0;
    while let Some(block) = words.get(pos..).and_then(|w| w.first_chunk::<16>()) {
        // SAFETY: `block` is 32 readable bytes; `loadu` has no alignment requirement.
        #[allow(unsafe_code)]
        let v = unsafe { _mm256_loadu_si256(block.as_ptr().cast::<__m256i>()) };
        let ty = _mm256_srli_epi16::<12>(v);
        let special = _mm256_or_si256(
            _mm256_cmpeq_epi16(ty, _mm256_set1_epi16(TIME_HIGH)),
            _mm256_cmpeq_epi16(ty, _mm256_set1_epi16(EXT_TRIGGER)),
        );
        let run = (lane_mask(special) | 1 << 16).trailing_zeros() as usize;
        if run >= MIN_RUN && decode_block(state, v, run, as_pairs(out), n) {
            pos += run;
            continue;
        }
        // The run and the special word after it, word by word.
        let end = pos + (run + 1).min(16);
        decode_words_hybrid(state, &words[pos..end], out, n, triggers)?;
        pos = end;
    }
    decode_words_hybrid(state, &words[pos..], out, n, triggers)
}

/// [`Evt3State::decode_words_with`] with [`vector_inside`] for full-room vector words.
#[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
fn decode_words_hybrid(
    state: &mut Evt3State,
    words: &[[u8; 2]],
    out: &mut [Event],
    n: &mut usize,
    triggers: &mut Vec<Trigger>,
) -> Result<(), OutOfSpace> {
    state.decode_words_with::<AVX2_K>(words, out, n, triggers)
}

/// Bit `i` set for every 16-bit lane `i` of `m` (all ones or all zeros per lane).
#[target_feature(enable = "avx2,bmi2")]
#[inline]
fn lane_mask(m: __m256i) -> u32 {
    _pext_u32(_mm256_movemask_epi8(m) as u32, 0x5555_5555)
}

/// `v`'s lanes moved up by `S` lanes (1, 2, 4 or 8) across the whole register, lanes below `S`
/// taken from `fill` (a register of equal lanes).
#[target_feature(enable = "avx2")]
#[inline]
fn shift_up<const S: i32>(v: __m256i, fill: __m256i) -> __m256i {
    // [fill's low half, v's low half]: what enters each half from below.
    let below = _mm256_permute2x128_si256::<0x02>(v, fill);
    match S {
        1 => _mm256_alignr_epi8::<14>(v, below),
        2 => _mm256_alignr_epi8::<12>(v, below),
        4 => _mm256_alignr_epi8::<8>(v, below),
        _ => below,
    }
}

/// Per lane, the value of the last lane of `marks` at or before it, `before` (equal lanes)
/// where there is none: a segmented scan in four steps.
#[target_feature(enable = "avx2")]
#[inline]
fn carry(marks: __m256i, values: __m256i, before: __m256i) -> __m256i {
    let zero = _mm256_setzero_si256();
    let mut cur = _mm256_blendv_epi8(before, values, marks);
    let mut m = marks;
    cur = _mm256_blendv_epi8(shift_up::<1>(cur, before), cur, m);
    m = _mm256_or_si256(m, shift_up::<1>(m, zero));
    cur = _mm256_blendv_epi8(shift_up::<2>(cur, before), cur, m);
    m = _mm256_or_si256(m, shift_up::<2>(m, zero));
    cur = _mm256_blendv_epi8(shift_up::<4>(cur, before), cur, m);
    m = _mm256_or_si256(m, shift_up::<4>(m, zero));
    _mm256_blendv_epi8(shift_up::<8>(cur, before), cur, m)
}

/// Per lane, the sum of `v`'s lanes at or before it.
#[target_feature(enable = "avx2")]
#[inline]
fn prefix_sum(v: __m256i) -> __m256i {
    let zero = _mm256_setzero_si256();
    let mut s = _mm256_add_epi16(v, shift_up::<1>(v, zero));
    s = _mm256_add_epi16(s, shift_up::<2>(s, zero));
    s = _mm256_add_epi16(s, shift_up::<4>(s, zero));
    _mm256_add_epi16(s, shift_up::<8>(s, zero))
}

/// The set bits of all lanes of `v` (each lane at most 16 bits set, so the byte counts fit).
#[target_feature(enable = "avx2")]
#[inline]
fn popcount_sum(v: __m256i) -> u64 {
    let lut = _mm256_setr_epi8(
        0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3, 3, 4, 0, 1, 1, 2, 1, 2, 2, 3, 1, 2, 2, 3, 2, 3,
        3, 4,
    );
    let nib = _mm256_set1_epi16(0x0F0F);
    let lo = _mm256_shuffle_epi8(lut, _mm256_and_si256(v, nib));
    let hi = _mm256_shuffle_epi8(lut, _mm256_and_si256(_mm256_srli_epi16::<4>(v), nib));
    let sums = _mm256_sad_epu8(_mm256_add_epi16(lo, hi), _mm256_setzero_si256());
    hsum64(sums)
}

/// The sum of the four 64-bit lanes of `v`.
#[target_feature(enable = "avx2")]
#[inline]
fn hsum64(v: __m256i) -> u64 {
    let x = _mm_add_epi64(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
    (_mm_cvtsi128_si64(x) + _mm_extract_epi64::<1>(x)) as u64
}

/// For each 4-bit mask, the x offsets (in the upper 8 bytes of each event; the time half 0)
/// of 4 events packing its set bits first, in order (the other events: anything).
static NIBBLE: [[u64; 8]; 16] = {
    let mut t = [[0u64; 8]; 16];
    let mut m = 0;
    while m < 16 {
        let mut j = 0;
        let mut i = 0;
        while i < 4 {
            if m >> i & 1 != 0 {
                t[m][2 * j + 1] = i as u64;
                j += 1;
            }
            i += 1;
        }
        m += 1;
    }
    t
};

/// Writes the events of the low `4 * NIBBLES` bits of `mask` (`[t, u + i]` for set bit `i`),
/// packed, at `p`: `NIBBLES` times two 32-byte stores of 2 events. Returns the events written.
///
/// # Safety
/// `p` must be valid for writing `4 * NIBBLES` events (only the first `popcount` are kept).
#[target_feature(enable = "avx2,popcnt")]
#[inline]
#[allow(unsafe_code)]
unsafe fn write_vector<const NIBBLES: u32>(p: *mut [u64; 2], t: u64, u: u64, mask: u32) -> usize {
    let pairs = _mm256_set_epi64x(u as i64, t as i64, u as i64, t as i64);
    let mut j = 0usize;
    let mut q = 0;
    while q < NIBBLES {
        let nib = (mask >> (4 * q)) & 0xF;
        let row = &NIBBLE[nib as usize];
        let base = _mm256_add_epi64(
            pairs,
            _mm256_set_epi64x(i64::from(4 * q), 0, i64::from(4 * q), 0),
        );
        // SAFETY: `row` is 64 readable bytes; `loadu` has no alignment requirement. The stores
        // write events `j .. j + 4` with `j` the set bits below nibble `q`, so they end at or
        // before event `4 * (q + 1) <= 4 * NIBBLES`, which the caller guarantees writable.
        unsafe {
            let o0 = _mm256_loadu_si256(row.as_ptr().cast::<__m256i>());
            let o1 = _mm256_loadu_si256(row.as_ptr().add(4).cast::<__m256i>());
            _mm256_storeu_si256(p.add(j).cast::<__m256i>(), _mm256_add_epi64(base, o0));
            _mm256_storeu_si256(p.add(j + 2).cast::<__m256i>(), _mm256_add_epi64(base, o1));
        }
        j += nib.count_ones() as usize;
        q += 1;
    }
    j
}

/// Decodes the first `run` words of `v` (none of them TIME_HIGH or EXT_TRIGGER) at once when
/// every row they select is inside the sensor (the current one too), no vector word reaches
/// the right edge, and `out` has room for their events plus 12: the state, per word, is
/// computed in registers (last TIME_LOW, ADDR_Y and VECT_BASE_X before it, vector spans since),
/// then every word with events is written by [`write_vector`]. Returns `false` with nothing
/// changed when the rule does not apply.
#[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
#[inline]
fn decode_block(
    s: &mut Evt3State,
    v: __m256i,
    run: usize,
    out: &mut [[u64; 2]],
    k: &mut usize,
) -> bool {
    if !s.y_ok {
        return false;
    }
    let lane = _mm256_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let active = _mm256_cmpgt_epi16(_mm256_set1_epi16(run as i16), lane);
    let ty = _mm256_srli_epi16::<12>(v);
    let a = _mm256_and_si256(v, _mm256_set1_epi16(0x7FF));
    let is = |t: i16| _mm256_and_si256(_mm256_cmpeq_epi16(ty, _mm256_set1_epi16(t)), active);
    let (is_y, is_x, is_b, is_12, is_8, is_tl) = (is(0), is(2), is(3), is(4), is(5), is(6));
    // Width and height are at most 2048 (`limits`): signed 16-bit compares hold.
    let width = _mm256_set1_epi16(s.width as i16);
    let y_out = _mm256_cmpgt_epi16(a, _mm256_set1_epi16(s.height as i16 - 1));
    if _mm256_testz_si256(is_y, y_out) == 0 {
        return false;
    }
    let span = _mm256_or_si256(
        _mm256_and_si256(is_12, _mm256_set1_epi16(12)),
        _mm256_and_si256(is_8, _mm256_set1_epi16(8)),
    );
    // Spans at or before each word, and before it.
    let inc = prefix_sum(span);
    let before = _mm256_sub_epi16(inc, span);
    // The base of each word: the last VECT_BASE_X value plus the spans since, carried as
    // value - spans before it in 15 bits, with the polarity in bit 15. A base past 2048 leaves
    // every vector outside the sensor, so the incoming base is capped to keep lanes small.
    let low15 = _mm256_set1_epi16(0x7FFF);
    let pol_bit = _mm256_and_si256(_mm256_srli_epi16::<11>(v), _mm256_set1_epi16(1));
    let packed = _mm256_or_si256(
        _mm256_and_si256(_mm256_sub_epi16(a, before), low15),
        _mm256_slli_15(pol_bit),
    );
    let base0 = s.base_x.min(4095) as u16 | u16::from(s.pol) << 15;
    let c = carry(is_b, packed, _mm256_set1_epi16(base0 as i16));
    let base = _mm256_and_si256(_mm256_add_epi16(c, before), low15);
    let is_v = _mm256_or_si256(is_12, is_8);
    let v_out = _mm256_cmpgt_epi16(_mm256_add_epi16(base, span), width);
    if _mm256_testz_si256(is_v, v_out) == 0 {
        return false;
    }
    let x_in = _mm256_and_si256(is_x, _mm256_cmpgt_epi16(width, a));
    // Events per word: the vector bits, 1 for an ADDR_X inside the sensor.
    let keep = _mm256_or_si256(
        _mm256_and_si256(is_12, _mm256_set1_epi16(0xFFF)),
        _mm256_and_si256(is_8, _mm256_set1_epi16(0xFF)),
    );
    let bits = _mm256_or_si256(
        _mm256_and_si256(v, keep),
        _mm256_and_si256(x_in, _mm256_set1_epi16(1)),
    );
    let total = popcount_sum(bits) as usize;
    if *k + total + 12 > out.len() {
        return false;
    }
    let pol = _mm256_srli_epi16::<15>(c);
    let y = carry(is_y, a, _mm256_set1_epi16(s.y as i16));
    let low = carry(
        is_tl,
        _mm256_and_si256(v, _mm256_set1_epi16(0xFFF)),
        _mm256_set1_epi16(s.low as i16),
    );
    // ADDR_X words carry their own x and polarity.
    let xs = _mm256_blendv_epi8(base, a, is_x);
    let ps = _mm256_blendv_epi8(pol, pol_bit, is_x);
    let emit = lane_mask(_mm256_cmpgt_epi16(bits, _mm256_setzero_si256()));
    let mut lanes = [[0u16; 16]; 6];
    // SAFETY: each row of `lanes` is 32 writable bytes; `storeu` has no alignment requirement.
    #[allow(unsafe_code)]
    unsafe {
        _mm256_storeu_si256(lanes[0].as_mut_ptr().cast::<__m256i>(), xs);
        _mm256_storeu_si256(lanes[1].as_mut_ptr().cast::<__m256i>(), y);
        _mm256_storeu_si256(lanes[2].as_mut_ptr().cast::<__m256i>(), ps);
        _mm256_storeu_si256(lanes[3].as_mut_ptr().cast::<__m256i>(), low);
        _mm256_storeu_si256(lanes[4].as_mut_ptr().cast::<__m256i>(), bits);
        _mm256_storeu_si256(lanes[5].as_mut_ptr().cast::<__m256i>(), c);
    }
    let t_high = (s.loops << 24) | (u64::from(s.high) << 12);
    let dst = &mut out[*k..*k + total + 12];
    let p = dst.as_mut_ptr();
    let mut j = 0usize;
    let mut e = emit;
    while e != 0 {
        let i = e.trailing_zeros() as usize;
        e &= e - 1;
        let t = t_high | u64::from(lanes[3][i]);
        let u =
            u64::from(lanes[0][i]) | u64::from(lanes[1][i]) << 16 | u64::from(lanes[2][i]) << 32;
        // SAFETY: `dst` is `total + 12` events of `out`, exclusively borrowed; `j` is the events
        // written so far, at most `total` minus this word's, so the 12 events `write_vector`
        // may write from `j` end at or before `total + 12`.
        #[allow(unsafe_code)]
        unsafe {
            j += write_vector::<3>(p.add(j), t, u, u32::from(lanes[4][i]));
        }
    }
    debug_assert_eq!(j, total);
    *k += total;
    // The state after the run: the carried values of its last word.
    let last = run - 1;
    s.low = u32::from(lanes[3][last]);
    s.y = lanes[1][last];
    if _mm256_testz_si256(is_b, is_b) == 0 {
        let c = lanes[5][last];
        s.pol = (c >> 15) as u8;
        let inc_last = lane_at(inc, last);
        s.base_x = u32::from((c & 0x7FFF).wrapping_add(inc_last) & 0x7FFF);
    } else {
        s.base_x = (s.base_x + u32::from(lane_at(inc, last))).min(BASE_X_CAP);
    }
    let dropped = _mm256_movemask_epi8(_mm256_andnot_si256(x_in, is_x)) as u32;
    s.dropped += u64::from(dropped.count_ones() / 2);
    true
}

/// Lane `i` of `v`.
#[target_feature(enable = "avx2")]
#[inline]
fn lane_at(v: __m256i, i: usize) -> u16 {
    let mut l = [0u16; 16];
    // SAFETY: `l` is 32 writable bytes; `storeu` has no alignment requirement.
    #[allow(unsafe_code)]
    unsafe {
        _mm256_storeu_si256(l.as_mut_ptr().cast::<__m256i>(), v);
    }
    l[i]
}

/// `v << 15` per 16-bit lane.
#[target_feature(enable = "avx2")]
#[inline]
#[allow(non_snake_case)]
fn _mm256_slli_15(v: __m256i) -> __m256i {
    std::arch::x86_64::_mm256_slli_epi16::<15>(v)
}

/// Writes one VECT_12 (`SPAN` 12) or VECT_8 (`SPAN` 8) word of `mask` at `*base` (then
/// advanced) into `out[*k..]`, all of whose pixels the caller has checked to be inside the
/// sensor. Panics unless `out` has room for 12 events at `*k` (the caller checks).
#[target_feature(enable = "avx2,popcnt")]
#[inline]
pub(super) fn vector_inside<const SPAN: u32>(
    mask: u32,
    t: u64,
    row: u64,
    base: &mut u32,
    out: &mut [[u64; 2]],
    k: &mut usize,
) {
    let b = *base;
    *base = (b + SPAN).min(BASE_X_CAP);
    let dst = &mut out[*k..*k + 12];
    let p = dst.as_mut_ptr();
    // SAFETY: `dst` is 12 events of `out`, exclusively borrowed: room for the 8 or 12 events
    // `write_vector` writes.
    #[allow(unsafe_code)]
    unsafe {
        *k += if SPAN == 12 {
            write_vector::<3>(p, t, row + u64::from(b), mask)
        } else {
            write_vector::<2>(p, t, row + u64::from(b), mask)
        };
    }
}

/// Bit `i` set for every byte `i` of `lo` (bytes 0..16) and `hi` (bytes 16..32) of 16-bit lane
/// masks: the masks of 32 words.
#[target_feature(enable = "avx2")]
#[inline]
fn word_mask(lo: __m256i, hi: __m256i) -> u32 {
    // packs interleaves the 128-bit halves: [lo 0..8, hi 0..8, lo 8..16, hi 8..16].
    let p = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packs_epi16(lo, hi));
    _mm256_movemask_epi8(p) as u32
}

/// The largest lane of `v` (unsigned).
#[target_feature(enable = "avx2")]
#[inline]
fn hmax_u16(v: __m256i) -> u32 {
    let x: __m128i = std::arch::x86_64::_mm_max_epu16(
        _mm256_castsi256_si128(v),
        _mm256_extracti128_si256::<1>(v),
    );
    // The minimum of the complements is the complement of the maximum.
    let ones = std::arch::x86_64::_mm_set1_epi16(-1);
    let m = _mm_minpos_epu16(_mm_xor_si128(x, ones));
    0xFFFF - (_mm_cvtsi128_si64(m) as u32 & 0xFFFF)
}

/// [`Evt3State::count_words`] by blocks of 32 words where the fast rule applies.
#[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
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
#[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
#[inline]
fn count_block(s: &mut Evt3State, block: &[[u8; 2]; 32]) -> Option<usize> {
    if !s.y_ok {
        return None;
    }
    // SAFETY: `block` is 64 readable bytes; `loadu` has no alignment requirement.
    #[allow(unsafe_code)]
    let (v0, v1) = unsafe {
        let p = block.as_ptr().cast::<__m256i>();
        (_mm256_loadu_si256(p), _mm256_loadu_si256(p.add(1)))
    };
    let width = _mm256_set1_epi16(s.width as i16);
    let height_m1 = _mm256_set1_epi16(s.height as i16 - 1);
    let half = |v: __m256i| {
        let ty = _mm256_srli_epi16::<12>(v);
        let a = _mm256_and_si256(v, _mm256_set1_epi16(0x7FF));
        let is = |t: i16| _mm256_cmpeq_epi16(ty, _mm256_set1_epi16(t));
        let (is_y, is_x, is_b, is_12, is_8) = (is(0), is(2), is(3), is(4), is(5));
        let y_out = _mm256_and_si256(is_y, _mm256_cmpgt_epi16(a, height_m1));
        let keep = _mm256_or_si256(
            _mm256_and_si256(is_12, _mm256_set1_epi16(0xFFF)),
            _mm256_and_si256(is_8, _mm256_set1_epi16(0xFF)),
        );
        let x_in = _mm256_and_si256(is_x, _mm256_cmpgt_epi16(width, a));
        // The vector bits, and 1 for an in-sensor ADDR_X.
        let bits = _mm256_or_si256(
            _mm256_and_si256(v, keep),
            _mm256_and_si256(x_in, _mm256_set1_epi16(1)),
        );
        (
            is_y,
            is_b,
            is_12,
            is_8,
            y_out,
            _mm256_and_si256(is_b, a),
            bits,
        )
    };
    let (y0, b0, t0, e0, out0, bases0, bits0) = half(v0);
    let (y1, b1, t1, e1, out1, bases1, bits1) = half(v1);
    let out = _mm256_or_si256(out0, out1);
    if _mm256_testz_si256(out, out) == 0 {
        return None;
    }
    let m_y = word_mask(y0, y1);
    let m_b = word_mask(b0, b1);
    let m_12 = word_mask(t0, t1);
    let m_8 = word_mask(e0, e1);
    let m_v = m_12 | m_8;
    let spans = 12 * m_12.count_ones() + 8 * m_8.count_ones();
    if m_v != 0 {
        // Every vector's base is at most the largest base it can start from (the block's
        // largest VECT_BASE_X, and the incoming base unless a VECT_BASE_X comes first) plus
        // the spans of the vectors before it.
        let max_b = hmax_u16(_mm256_max_epu16(bases0, bases1));
        let start = if m_b.trailing_zeros() < m_v.trailing_zeros() {
            max_b
        } else {
            max_b.max(s.base_x)
        };
        if start + spans > s.width {
            return None;
        }
    }
    let events = popcount_sum(bits0) + popcount_sum(bits1);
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
