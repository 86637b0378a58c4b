//! AVX-512 kernels of the EVT 3.0 decoder, chosen at run time ([`available`]) and bit-identical
//! to the scalar code (the tests below compare the two on random streams of every word type,
//! encoded runs past the 2^24 us wrap and the fixture recordings):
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
use std::sync::atomic::{AtomicBool, Ordering};

use panoptes_proto::{Event, Trigger};

use super::{BASE_X_CAP, Evt3State, OutOfSpace};
use crate::pairs::as_pairs;

static DISABLED: AtomicBool = AtomicBool::new(false);

/// Turns the AVX-512 kernels off (or back on, where the CPU has them) for the whole process.
pub(crate) fn set_enabled(on: bool) {
    DISABLED.store(!on, Ordering::Relaxed);
}

/// Whether the AVX-512 kernels run: not disabled, and this CPU has every feature they are
/// compiled with (std caches the detection: a few loads).
#[inline]
pub(crate) fn available() -> bool {
    !DISABLED.load(Ordering::Relaxed)
        && std::is_x86_feature_detected!("avx512f")
        && std::is_x86_feature_detected!("avx512bw")
        && std::is_x86_feature_detected!("avx512bitalg")
        && std::is_x86_feature_detected!("avx512vbmi2")
        && std::is_x86_feature_detected!("bmi2")
        && std::is_x86_feature_detected!("popcnt")
}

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
    state.decode_words_with::<true>(words, out, n, triggers)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Geometry;
    use crate::evt::{Evt3Decoder, Evt3Encoder, WordFormat};

    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u32 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 32) as u32
        }
        fn below(&mut self, n: u32) -> u32 {
            self.next() % n
        }
    }

    /// A random stream of every word type, rows and bases around the sensor's edges, full and
    /// partial vectors, TIME_HIGH words in any order (so the loop rule wraps), triggers.
    fn random_words(
        rng: &mut Rng,
        len: usize,
        (w, h): (u32, u32),
        special_per_1000: u32,
        clean: bool,
    ) -> Vec<u16> {
        // Clean streams keep rows inside and bases far from the edge (the blocks' fast rules).
        let (yr, xr) = if clean {
            (h, w - 300)
        } else {
            (h + h / 8 + 2, w + 20)
        };
        let mut ws = vec![0x8000 | rng.below(4096) as u16];
        while ws.len() < len {
            let r = rng.below(1000);
            let word = if r < special_per_1000 / 2 {
                0x8000 | rng.below(4096) as u16
            } else if r < special_per_1000 {
                0xA000 | rng.below(4096) as u16
            } else {
                match rng.below(16) {
                    0 | 1 => rng.below(yr) as u16,
                    2 => 0x2000 | (rng.below(2) << 11) as u16 | rng.below(xr).min(2047) as u16,
                    3 | 4 => {
                        let x = if rng.below(4) == 0 {
                            xr.saturating_sub(rng.below(30))
                        } else {
                            rng.below(xr)
                        };
                        0x3000 | (rng.below(2) << 11) as u16 | x.min(2047) as u16
                    }
                    5..=8 => {
                        0x4000
                            | if rng.below(2) == 0 {
                                0xFFF
                            } else {
                                rng.below(4096) as u16
                            }
                    }
                    9 | 10 => {
                        0x5000
                            | if rng.below(2) == 0 {
                                0xFF
                            } else {
                                rng.below(256) as u16
                            }
                    }
                    11 => 0x6000 | rng.below(4096) as u16,
                    12 => 0xE000 | rng.below(4096) as u16,
                    13 => 0x7000 | rng.below(4096) as u16,
                    14 => 0xF000 | rng.below(4096) as u16,
                    _ => ((1 + 8 * rng.below(2)) << 12) as u16 | rng.below(4096) as u16,
                }
            };
            ws.push(word);
        }
        ws
    }

    fn as_words(ws: &[u16]) -> Vec<[u8; 2]> {
        ws.iter().map(|w| w.to_le_bytes()).collect()
    }

    /// Decodes and counts `words` from `state` with the scalar code and the AVX-512 kernels
    /// into outputs of `room` events: same result, events, triggers and state.
    fn compare(state: Evt3State, words: &[[u8; 2]], room: usize) -> Option<usize> {
        let (mut s1, mut s2) = (state, state);
        let mut out1 = vec![Event::default(); room];
        let mut out2 = vec![Event::default(); room];
        let (mut n1, mut n2) = (0, 0);
        let (mut tr1, mut tr2) = (Vec::new(), Vec::new());
        let r1 = s1.decode_words_with::<false>(words, &mut out1, &mut n1, &mut tr1);
        // SAFETY: the callers check `available()` first.
        #[allow(unsafe_code)]
        let r2 = unsafe { decode_words(&mut s2, words, &mut out2, &mut n2, &mut tr2) };
        assert_eq!(r1.is_ok(), r2.is_ok());
        let (mut c1, mut c2) = (state, state);
        let k1 = c1.count_words(words);
        // SAFETY: as above.
        #[allow(unsafe_code)]
        let k2 = unsafe { count_words(&mut c2, words) };
        assert_eq!(k1, k2, "count");
        assert_eq!(format!("{c1:?}"), format!("{c2:?}"), "state after counting");
        if r1.is_err() {
            assert!(k1 > room);
            return None;
        }
        assert_eq!(n1, n2, "events");
        assert_eq!(n1, k1, "count = decoded");
        assert!(out1[..n1] == out2[..n2], "events differ");
        assert_eq!(tr1, tr2, "triggers");
        assert_eq!(format!("{s1:?}"), format!("{s2:?}"), "state after decoding");
        Some(n1)
    }

    fn started(g: Option<Geometry>) -> Evt3State {
        let mut s = Evt3State::with_geometry(g);
        s.started = true;
        s
    }

    #[test]
    fn kernels_match_scalar_on_random_streams() {
        if !available() {
            eprintln!("no AVX-512 on this CPU: the scalar code is the only one");
            return;
        }
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let geometries = [
            Some(Geometry {
                width: 100,
                height: 90,
            }),
            Some(Geometry {
                width: 1280,
                height: 720,
            }),
            Some(Geometry {
                width: 13,
                height: 5,
            }),
            None,
        ];
        let mut decoded = 0;
        for round in 0..400 {
            let g = geometries[round % geometries.len()];
            let (w, h) = g.map_or((2048, 2048), |g| (g.width, g.height));
            let special = [0, 2, 10, 60][round / 4 % 4];
            let len = 50 + rng.below(3000) as usize;
            // Every other round on the larger sensors: rows inside, bases away from the edge.
            let clean = w >= 1280 && round % 8 < 4;
            let ws = as_words(&random_words(&mut rng, len, (w, h), special, clean));
            let exact = started(g).count_words(&ws);
            // Exactly enough room (the tails go word by word), generous room, too little.
            for room in [exact, exact + 40, exact.saturating_sub(1 + exact / 3)] {
                if let Some(n) = compare(started(g), &ws, room) {
                    decoded += n;
                }
            }
            // From a state in the middle of a row and time (split anywhere).
            let cut = rng.below(ws.len() as u32) as usize;
            let mut tmp = vec![Event::default(); started(g).count_words(&ws[..cut])];
            let mut s = started(g);
            let (mut n, mut tr) = (0, Vec::new());
            s.decode_words_with::<false>(&ws[..cut], &mut tmp, &mut n, &mut tr)
                .expect("room");
            let rest = s.count_words(&ws[cut..]);
            compare(s, &ws[cut..], rest + 5);
        }
        assert!(decoded > 100_000, "{decoded}");
    }

    #[test]
    fn kernels_match_scalar_on_encoded_runs_and_wraps() {
        if !available() {
            return;
        }
        // Rows of long vectorised runs ending at the sensor's right edge, times past 2^24 us.
        let mut rng = Rng(7);
        let (w, h) = (640u16, 480u16);
        let mut events = Vec::new();
        let mut t = (1i64 << 24) - 50_000;
        while events.len() < 300_000 {
            t += i64::from(rng.below(300));
            for _ in 0..1 + rng.below(6) {
                let y = rng.below(u32::from(h)) as u16;
                let p = rng.below(2) as u8;
                let start = if rng.below(3) == 0 {
                    w - 1 - rng.below(40) as u16
                } else {
                    rng.below(u32::from(w)) as u16
                };
                let mut x = start;
                while x < w && rng.below(30) != 0 {
                    events.push(Event::new(t, x, y, p));
                    x += 1 + u16::from(rng.below(6) == 0);
                }
            }
            // Events of one time sorted by row then x, as the encoder wants runs.
            let first = events.iter().rposition(|e| e.t != t).map_or(0, |i| i + 1);
            events[first..].sort_by_key(|e| (e.y, e.p, e.x));
            events.dedup_by_key(|e| (e.t, e.x, e.y, e.p));
        }
        let mut bytes = Vec::new();
        Evt3Encoder::new()
            .encode(&events, &mut bytes)
            .expect("encode");
        let ws: Vec<[u8; 2]> = bytes.as_chunks::<2>().0.to_vec();
        let g = Some(Geometry {
            width: u32::from(w),
            height: u32::from(h),
        });
        let n = started(g).count_words(&ws);
        assert_eq!(compare(started(g), &ws, n), Some(events.len()));
        // A narrower sensor clips the runs at its edge.
        let g = Some(Geometry {
            width: 600,
            height: 400,
        });
        let n = started(g).count_words(&ws);
        compare(started(g), &ws, n);
        // And through the streaming decoder in odd pieces (the dispatching entry point).
        let mut d = Evt3Decoder::new(Some(Geometry {
            width: u32::from(w),
            height: u32::from(h),
        }));
        let mut back = Vec::new();
        for piece in bytes.chunks(777) {
            d.decode_to_vec(piece, &mut back).expect("decode");
        }
        assert_eq!(back, events);
    }

    #[test]
    fn kernels_match_scalar_on_fixture_recordings() {
        if !available() {
            return;
        }
        // `$PANOPTES_FIXTURES`, default `../shared/fixtures` from the project root.
        let root = std::env::var_os("PANOPTES_FIXTURES").map_or_else(
            || std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures"),
            std::path::PathBuf::from,
        );
        let dir = root.join("events");
        if !dir.is_dir() {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "fixtures not found at {} (set PANOPTES_FIXTURES)",
                root.display()
            );
            println!("skipped: fixtures not found at {}", root.display());
            return;
        }
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).expect("fixtures/events") {
            let path = entry.expect("entry").path();
            if path.extension().is_none_or(|e| e != "raw") {
                continue;
            }
            let bytes = std::fs::read(&path).expect("read");
            let Ok((header, n)) = crate::evt::RawHeader::parse(&bytes) else {
                continue;
            };
            if header.format().ok() != Some(crate::evt::EvtFormat::Evt3) {
                continue;
            }
            let body = &bytes[n..];
            let ws = &body.as_chunks::<2>().0;
            let Some(i) = ws.iter().position(|w| w[1] >> 4 == 0x8) else {
                continue;
            };
            let ws = &ws[i..];
            let g = header.geometry();
            let count = started(g).count_words(ws);
            assert_eq!(
                compare(started(g), ws, count),
                Some(count),
                "{}",
                path.display()
            );
            seen += 1;
        }
        assert!(seen > 0, "no EVT 3.0 recording in {}", dir.display());
    }
}
