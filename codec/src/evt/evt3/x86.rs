//! AVX-512 kernels of the EVT 3.0 decoder, chosen at run time (`super::evt3_level`) and
//! bit-identical to the scalar code (the tests in `super::kernel_tests` compare the two on
//! random streams of every word type, encoded runs past the 2^24 us wrap and the fixture
//! recordings):
//! - decoding ([`decode_words`]): runs of up to 32 words without TIME_HIGH or EXT_TRIGGER go
//!   through [`decode_block`]: the state before every word (last TIME_LOW, ADDR_Y, VECT_BASE_X
//!   and the vector spans since) is computed in registers for the whole run, then every word
//!   with events writes them with three 64-byte stores of 4 events, packed by a permutation
//!   table (no data-dependent branch per word); runs where a row is outside the sensor, a vector
//!   reaches its right edge or the output is nearly full go word by word through the scalar
//!   loop, whose full-room vector words use [`vector_inside`];
//! - counting ([`count_words`]): blocks of 32 words are classified in one register; when every
//!   row of the block is inside the sensor and no vector of it can reach the right edge (a
//!   bound from the block's largest VECT_BASE_X and its vector words), the count is the set
//!   bits of its vector words plus its in-sensor ADDR_X words, else the block is counted word
//!   by word.

use panoptes_proto::{Event, Trigger};
use std::arch::x86_64::{
    __m512i, _mm512_add_epi16, _mm512_add_epi64, _mm512_and_si512, _mm512_castsi512_si256,
    _mm512_cmpeq_epi16_mask, _mm512_cmplt_epu16_mask, _mm512_cvtepu16_epi32,
    _mm512_extracti64x4_epi64, _mm512_loadu_si512, _mm512_mask_cmpge_epu16_mask,
    _mm512_mask_cmpgt_epu16_mask, _mm512_mask_mov_epi16, _mm512_maskz_compress_epi16,
    _mm512_maskz_compress_epi64, _mm512_maskz_mov_epi16, _mm512_max_epu32, _mm512_mullo_epi16,
    _mm512_permutexvar_epi16, _mm512_permutexvar_epi64, _mm512_popcnt_epi16,
    _mm512_reduce_add_epi64, _mm512_reduce_max_epu32, _mm512_sad_epu8, _mm512_set_epi64,
    _mm512_set1_epi16, _mm512_setzero_si512, _mm512_srli_epi16, _mm512_storeu_si512,
    _mm512_sub_epi16, _mm512_test_epi16_mask, _pdep_u32,
};

use super::{AVX512_K, BASE_X_CAP, Evt3State, OutOfSpace};
use crate::pairs::as_pairs;

/// [`Evt3State::decode_words_with`] with the AVX-512 kernels: runs of up to 32 words without
/// TIME_HIGH or EXT_TRIGGER words go through [`decode_block`] when its rule applies, every other
/// word through the scalar loop (whose full-room vector words use [`vector_inside`]).
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg,avx512vbmi2,bmi1,bmi2,popcnt,lzcnt")]
pub(super) fn decode_words(
    state: &mut Evt3State,
    words: &[[u8; 2]],
    out: &mut [Event],
    n: &mut usize,
    triggers: &mut Vec<Trigger>,
) -> Result<(), OutOfSpace> {
    let mut pos = 0;
    while let Some(block) = words.get(pos..).and_then(|w| w.first_chunk::<32>()) {
        // SAFETY: `block` is 64 readable bytes; `loadu` has no alignment requirement.
        #[allow(unsafe_code)]
        let v = unsafe { _mm512_loadu_si512(block.as_ptr().cast::<__m512i>()) };
        let ty = _mm512_srli_epi16::<12>(v);
        let special = _mm512_cmpeq_epi16_mask(ty, _mm512_set1_epi16(TIME_HIGH))
            | _mm512_cmpeq_epi16_mask(ty, _mm512_set1_epi16(EXT_TRIGGER));
        let run = special.trailing_zeros() as usize;
        if run >= MIN_RUN && decode_block(state, v, block, run, as_pairs(out), n) {
            pos += run;
            continue;
        }
        // The run and the special word after it, word by word.
        let end = pos + (run + 1).min(32);
        decode_words_hybrid(state, &words[pos..end], out, n, triggers)?;
        pos = end;
    }
    decode_words_hybrid(state, &words[pos..], out, n, triggers)
}

/// Shortest run of words worth the block kernel.
const MIN_RUN: usize = 4;

/// The word types of the block rule (also in `super`, as `u16`).
const TIME_HIGH: i16 = 0x8;
const EXT_TRIGGER: i16 = 0xA;

/// [`Evt3State::decode_words_with`] with [`vector_inside`] for full-room vector words.
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg,avx512vbmi2,bmi1,bmi2,popcnt,lzcnt")]
fn decode_words_hybrid(
    state: &mut Evt3State,
    words: &[[u8; 2]],
    out: &mut [Event],
    n: &mut usize,
    triggers: &mut Vec<Trigger>,
) -> Result<(), OutOfSpace> {
    state.decode_words_with::<AVX512_K>(words, out, n, triggers)
}

/// For each 4-bit mask, the permutation of a register of 4 events (8 lanes) that packs the
/// events of its set bits first, in order (the other lanes: anything).
static PACK: [[i64; 8]; 16] = {
    let mut t = [[0i64; 8]; 16];
    let mut m = 0;
    while m < 16 {
        let mut j = 0;
        let mut i = 0;
        while i < 4 {
            if m >> i & 1 != 0 {
                t[m][2 * j] = 2 * i as i64;
                t[m][2 * j + 1] = 2 * i as i64 + 1;
                j += 1;
            }
            i += 1;
        }
        m += 1;
    }
    t
};

/// [`PACK`] of the low 4 bits of `m`.
#[target_feature(enable = "avx512f")]
#[inline]
fn pack(m: u32) -> __m512i {
    let row = &PACK[(m & 0xF) as usize];
    // SAFETY: `row` is 64 readable bytes; `loadu` has no alignment requirement.
    #[allow(unsafe_code)]
    unsafe {
        _mm512_loadu_si512(row.as_ptr().cast::<__m512i>())
    }
}

/// Lane `i` of the inclusive (`INC`) or exclusive (`EXC`) prefix masks of a 32-bit mask, split
/// in its low and high 16 bits: `popcnt(lo & m_lo) + popcnt(hi & m_hi)` is the number of set
/// bits of `m` at or before (before) bit `i`.
const fn prefix_masks(inclusive: bool) -> [[u16; 32]; 2] {
    let mut t = [[0u16; 32]; 2];
    let mut i = 0;
    while i < 32 {
        let upto = if inclusive { i + 1 } else { i } as u32;
        let lo = if upto >= 16 {
            0xFFFF
        } else {
            (1u32 << upto) - 1
        };
        let hi = if upto <= 16 {
            0
        } else {
            (1u32 << (upto - 16)) - 1
        };
        t[0][i] = lo as u16;
        t[1][i] = hi as u16;
        i += 1;
    }
    t
}
static PREFIX_INC: [[u16; 32]; 2] = prefix_masks(true);
static PREFIX_EXC: [[u16; 32]; 2] = prefix_masks(false);

/// Per lane, the set bits of `m` at or before (`table` = [`PREFIX_INC`]) or before
/// ([`PREFIX_EXC`]) the lane.
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg")]
#[inline]
fn ranks(m: u32, table: &[[u16; 32]; 2]) -> __m512i {
    // SAFETY: each row of `table` is 64 readable bytes; `loadu` has no alignment requirement.
    #[allow(unsafe_code)]
    let (lo, hi) = unsafe {
        (
            _mm512_loadu_si512(table[0].as_ptr().cast::<__m512i>()),
            _mm512_loadu_si512(table[1].as_ptr().cast::<__m512i>()),
        )
    };
    let m_lo = _mm512_set1_epi16(m as u16 as i16);
    let m_hi = _mm512_set1_epi16((m >> 16) as u16 as i16);
    _mm512_add_epi16(
        _mm512_popcnt_epi16(_mm512_and_si512(lo, m_lo)),
        _mm512_popcnt_epi16(_mm512_and_si512(hi, m_hi)),
    )
}

/// Per lane, the value of the last lane of `marks` at or before it (`inc` = its inclusive
/// ranks), `before` where there is none.
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi2")]
#[inline]
fn carry(marks: u32, values: __m512i, inc: __m512i, before: u16) -> __m512i {
    let packed = _mm512_maskz_compress_epi16(marks, values);
    let got = _mm512_permutexvar_epi16(_mm512_sub_epi16(inc, _mm512_set1_epi16(1)), packed);
    _mm512_mask_mov_epi16(
        _mm512_set1_epi16(before as i16),
        _mm512_test_epi16_mask(inc, inc),
        got,
    )
}

/// Decodes the first `run` words of `block` (`v`, none of them TIME_HIGH or EXT_TRIGGER) at
/// once when every row they select is inside the sensor (the current one too), no vector
/// word reaches the right edge, and `out` has room for their events plus 12: the state, per
/// word, is computed in registers (last TIME_LOW, ADDR_Y and VECT_BASE_X before it, vector
/// spans since), then every word with events is written by three compressed 4-event stores.
/// Returns `false` with nothing changed when the rule does not apply.
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg,avx512vbmi2,bmi1,bmi2,popcnt,lzcnt")]
#[inline]
fn decode_block(
    s: &mut Evt3State,
    v: __m512i,
    block: &[[u8; 2]; 32],
    run: usize,
    out: &mut [[u64; 2]],
    k: &mut usize,
) -> bool {
    let active = if run >= 32 {
        u32::MAX
    } else {
        (1u32 << run) - 1
    };
    if !s.y_ok {
        return false;
    }
    let ty = _mm512_srli_epi16::<12>(v);
    let a = _mm512_and_si512(v, _mm512_set1_epi16(0x7FF));
    let is = |t: i16| _mm512_cmpeq_epi16_mask(ty, _mm512_set1_epi16(t)) & active;
    let (m_y, m_x, m_b, m_12, m_8, m_tl) = (is(0), is(2), is(3), is(4), is(5), is(6));
    // Width and height are at most 2048 (`limits`).
    let width = _mm512_set1_epi16(s.width as i16);
    if _mm512_mask_cmpge_epu16_mask(m_y, a, _mm512_set1_epi16(s.height as i16)) != 0 {
        return false;
    }
    let m_v = m_12 | m_8;
    // Vector spans before each word; the base of each word: the last VECT_BASE_X value plus
    // the spans since (carried as value - spans before it). A base past 2048 leaves every
    // vector outside the sensor, so the incoming base is capped to keep lanes in 16 bits.
    let twelve = _mm512_set1_epi16(12);
    let eight = _mm512_set1_epi16(8);
    let spans_before = _mm512_add_epi16(
        _mm512_mullo_epi16(ranks(m_12, &PREFIX_EXC), twelve),
        _mm512_mullo_epi16(ranks(m_8, &PREFIX_EXC), eight),
    );
    let inc_b = ranks(m_b, &PREFIX_INC);
    let base0 = s.base_x.min(4095) as u16;
    let base = _mm512_add_epi16(
        carry(m_b, _mm512_sub_epi16(a, spans_before), inc_b, base0),
        spans_before,
    );
    let span = _mm512_mask_mov_epi16(_mm512_maskz_mov_epi16(m_8, eight), m_12, twelve);
    if _mm512_mask_cmpgt_epu16_mask(m_v, _mm512_add_epi16(base, span), width) != 0 {
        return false;
    }
    let m_xin = m_x & _mm512_cmplt_epu16_mask(a, width);
    // Events per word: the vector bits, 1 for an ADDR_X inside the sensor.
    let keep = _mm512_mask_mov_epi16(_mm512_set1_epi16(0xFF), m_12, _mm512_set1_epi16(0xFFF));
    let bits = _mm512_mask_mov_epi16(
        _mm512_maskz_mov_epi16(m_v, _mm512_and_si512(v, keep)),
        m_xin,
        _mm512_set1_epi16(1),
    );
    let ones = _mm512_popcnt_epi16(bits);
    let total = _mm512_reduce_add_epi64(_mm512_sad_epu8(ones, _mm512_setzero_si512())) as usize;
    if *k + total + 12 > out.len() {
        return false;
    }
    let pol_bit = _mm512_and_si512(_mm512_srli_epi16::<11>(v), _mm512_set1_epi16(1));
    let pol = carry(m_b, pol_bit, inc_b, u16::from(s.pol));
    let y = carry(m_y, a, ranks(m_y, &PREFIX_INC), s.y);
    let low = carry(
        m_tl,
        _mm512_and_si512(v, _mm512_set1_epi16(0xFFF)),
        ranks(m_tl, &PREFIX_INC),
        s.low as u16,
    );
    // ADDR_X words carry their own x and polarity.
    let xs = _mm512_mask_mov_epi16(base, m_x, a);
    let ps = _mm512_mask_mov_epi16(pol, m_x, pol_bit);
    let mut lanes = [[0u16; 32]; 5];
    // SAFETY: each row of `lanes` is 64 writable bytes; `storeu` has no alignment requirement.
    #[allow(unsafe_code)]
    unsafe {
        _mm512_storeu_si512(lanes[0].as_mut_ptr().cast::<__m512i>(), xs);
        _mm512_storeu_si512(lanes[1].as_mut_ptr().cast::<__m512i>(), y);
        _mm512_storeu_si512(lanes[2].as_mut_ptr().cast::<__m512i>(), ps);
        _mm512_storeu_si512(lanes[3].as_mut_ptr().cast::<__m512i>(), low);
        _mm512_storeu_si512(lanes[4].as_mut_ptr().cast::<__m512i>(), bits);
    }
    let t_high = ((s.loops << 24) | (u64::from(s.high) << 12)) as i64;
    let off0 = _mm512_set_epi64(3, 0, 2, 0, 1, 0, 0, 0);
    let off1 = _mm512_set_epi64(7, 0, 6, 0, 5, 0, 4, 0);
    let off2 = _mm512_set_epi64(11, 0, 10, 0, 9, 0, 8, 0);
    let dst = &mut out[*k..*k + total + 12];
    let p = dst.as_mut_ptr();
    let mut j = 0usize;
    let mut emit = _mm512_test_epi16_mask(bits, bits);
    while emit != 0 {
        let i = emit.trailing_zeros() as usize;
        emit &= emit - 1;
        let t = t_high | i64::from(lanes[3][i]);
        let u = (u64::from(lanes[0][i])
            | u64::from(lanes[1][i]) << 16
            | u64::from(lanes[2][i]) << 32) as i64;
        let m = u32::from(lanes[4][i]);
        let pairs = _mm512_set_epi64(u, t, u, t, u, t, u, t);
        let n0 = (m & 0xF).count_ones() as usize;
        let n1 = ((m >> 4) & 0xF).count_ones() as usize;
        let c0 = _mm512_permutexvar_epi64(pack(m), _mm512_add_epi64(pairs, off0));
        let c1 = _mm512_permutexvar_epi64(pack(m >> 4), _mm512_add_epi64(pairs, off1));
        let c2 = _mm512_permutexvar_epi64(pack(m >> 8), _mm512_add_epi64(pairs, off2));
        // SAFETY: `dst` is `total + 12` events of `out`, exclusively borrowed; `j` is the
        // events written so far (at most `total` minus this word's), and the three stores of 4
        // events start at `j`, `j + n0` and `j + n0 + n1` with n0 + n1 <= 8, so they end at
        // or before `j + 12 <= total + 12`; `storeu` has no alignment requirement.
        #[allow(unsafe_code)]
        unsafe {
            _mm512_storeu_si512(p.add(j).cast::<__m512i>(), c0);
            _mm512_storeu_si512(p.add(j + n0).cast::<__m512i>(), c1);
            _mm512_storeu_si512(p.add(j + n0 + n1).cast::<__m512i>(), c2);
        }
        j += m.count_ones() as usize;
    }
    debug_assert_eq!(j, total);
    *k += total;
    // The state after the run.
    let word = |i: u32| u16::from_le_bytes(block[i as usize]);
    if m_tl != 0 {
        s.low = u32::from(word(31 - m_tl.leading_zeros()) & 0xFFF);
    }
    if m_y != 0 {
        s.y = word(31 - m_y.leading_zeros()) & 0x7FF;
    }
    let spans = 12 * m_12.count_ones() + 8 * m_8.count_ones();
    if m_b != 0 {
        let last = 31 - m_b.leading_zeros();
        let w = word(last);
        let after = |m: u32| (u64::from(m) >> (last + 1)).count_ones();
        s.pol = ((w >> 11) & 1) as u8;
        s.base_x = u32::from(w & 0x7FF) + 12 * after(m_12) + 8 * after(m_8);
    } else {
        s.base_x = (s.base_x + spans).min(BASE_X_CAP);
    }
    s.dropped += u64::from((m_x & !m_xin).count_ones());
    true
}

/// Writes one VECT_12 (`SPAN` 12) or VECT_8 (`SPAN` 8) word of `mask` at `*base` (then
/// advanced) into `out[*k..]`, all of whose pixels the caller has checked to be inside the
/// sensor. Panics unless `out` has room for 12 events at `*k` (the caller checks).
#[target_feature(enable = "avx512f,avx512bw,bmi2,popcnt")]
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
    // Four events (t; row + b + i) per register, x in the low bits of the upper half.
    let u = (row + u64::from(b)) as i64;
    let t = t as i64;
    let pairs = _mm512_set_epi64(u, t, u, t, u, t, u, t);
    let v0 = _mm512_add_epi64(pairs, _mm512_set_epi64(3, 0, 2, 0, 1, 0, 0, 0));
    let v1 = _mm512_add_epi64(pairs, _mm512_set_epi64(7, 0, 6, 0, 5, 0, 4, 0));
    let v2 = _mm512_add_epi64(pairs, _mm512_set_epi64(11, 0, 10, 0, 9, 0, 8, 0));
    let full = (1u32 << SPAN) - 1;
    if mask == full {
        // SAFETY: `dst` is 12 events (192 bytes) of `out`, exclusively borrowed; the stores
        // cover events 0..4, 4..8 and 8..12 of it; `storeu` has no alignment requirement.
        #[allow(unsafe_code)]
        unsafe {
            _mm512_storeu_si512(p.cast::<__m512i>(), v0);
            _mm512_storeu_si512(p.add(4).cast::<__m512i>(), v1);
            if SPAN == 12 {
                _mm512_storeu_si512(p.add(8).cast::<__m512i>(), v2);
            }
        }
        *k += SPAN as usize;
        return;
    }
    // Each mask bit twice (both halves of its event), then 8 lanes per register.
    let lanes = _pdep_u32(mask, 0x55_5555) * 3;
    let n0 = (mask & 0xF).count_ones() as usize;
    let n1 = ((mask >> 4) & 0xF).count_ones() as usize;
    let c0 = _mm512_maskz_compress_epi64(lanes as u8, v0);
    let c1 = _mm512_maskz_compress_epi64((lanes >> 8) as u8, v1);
    // SAFETY: as above; the stores start at events 0, n0 <= 4 and n0 + n1 <= 8 of `dst` and
    // write 4 events each, so they end at or before event 12.
    #[allow(unsafe_code)]
    unsafe {
        _mm512_storeu_si512(p.cast::<__m512i>(), c0);
        _mm512_storeu_si512(p.add(n0).cast::<__m512i>(), c1);
        if SPAN == 12 {
            let c2 = _mm512_maskz_compress_epi64((lanes >> 16) as u8, v2);
            _mm512_storeu_si512(p.add(n0 + n1).cast::<__m512i>(), c2);
        }
    }
    *k += mask.count_ones() as usize;
}

/// [`Evt3State::count_words`] by blocks of 32 words where the fast rule applies.
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg,avx512vbmi2,bmi1,bmi2,popcnt,lzcnt")]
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
#[target_feature(enable = "avx512f,avx512bw,avx512bitalg,avx512vbmi2,bmi1,bmi2,popcnt,lzcnt")]
#[inline]
fn count_block(s: &mut Evt3State, block: &[[u8; 2]; 32]) -> Option<usize> {
    if !s.y_ok {
        return None;
    }
    // SAFETY: `block` is 64 readable bytes; `loadu` has no alignment requirement.
    #[allow(unsafe_code)]
    let v = unsafe { _mm512_loadu_si512(block.as_ptr().cast::<__m512i>()) };
    let ty = _mm512_srli_epi16::<12>(v);
    let a = _mm512_and_si512(v, _mm512_set1_epi16(0x7FF));
    let is = |t: i16| _mm512_cmpeq_epi16_mask(ty, _mm512_set1_epi16(t));
    let (m_y, m_x, m_b, m_12, m_8) = (is(0), is(2), is(3), is(4), is(5));
    // Width and height are at most 2048 (`limits`).
    let width = s.width as i16;
    let height = s.height as i16;
    if _mm512_mask_cmpge_epu16_mask(m_y, a, _mm512_set1_epi16(height)) != 0 {
        return None;
    }
    let m_v = m_12 | m_8;
    let spans = 12 * m_12.count_ones() + 8 * m_8.count_ones();
    if m_v != 0 {
        // Every vector's base is at most the largest base it can start from (the block's
        // largest VECT_BASE_X, and the incoming base unless a VECT_BASE_X comes first) plus
        // the spans of the vectors before it.
        let bases = _mm512_maskz_mov_epi16(m_b, a);
        let wide = _mm512_max_epu32(
            _mm512_cvtepu16_epi32(_mm512_castsi512_si256(bases)),
            _mm512_cvtepu16_epi32(_mm512_extracti64x4_epi64::<1>(bases)),
        );
        let max_b = _mm512_reduce_max_epu32(wide);
        let start = if m_b.trailing_zeros() < m_v.trailing_zeros() {
            max_b
        } else {
            max_b.max(s.base_x)
        };
        if start + spans > s.width {
            return None;
        }
    }
    let keep = _mm512_mask_mov_epi16(_mm512_set1_epi16(0xFF), m_12, _mm512_set1_epi16(0xFFF));
    let bits = _mm512_maskz_mov_epi16(m_v, _mm512_and_si512(v, keep));
    let ones = _mm512_popcnt_epi16(bits);
    let vec_events = _mm512_reduce_add_epi64(_mm512_sad_epu8(ones, _mm512_setzero_si512()));
    let x_events = (m_x & _mm512_cmplt_epu16_mask(a, _mm512_set1_epi16(width))).count_ones();
    if m_y != 0 {
        let j = 31 - m_y.leading_zeros() as usize;
        s.y = u16::from_le_bytes(block[j]) & 0x7FF;
    }
    if m_b != 0 {
        let j = 31 - m_b.leading_zeros();
        let after = |m: u32| (u64::from(m) >> (j + 1)).count_ones();
        s.base_x = u32::from(u16::from_le_bytes(block[j as usize]) & 0x7FF)
            + 12 * after(m_12)
            + 8 * after(m_8);
    } else {
        s.base_x = (s.base_x + spans).min(BASE_X_CAP);
    }
    Some(vec_events as usize + x_events as usize)
}
