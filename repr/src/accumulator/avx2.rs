//! The AVX2 (x86-64-v3) kernel of the exponential decay: 8 events per step, their cells
//! gathered (`vpgatherdq`), decayed with [`crate::fastexp::exp`]'s exact operations,
//! contributed and clamped 8 lanes at a time, then stored back one cell at a time (AVX2 has
//! no scatter; the 8 cells of a step are distinct, so the store order does not matter). A
//! step where two events inside the sensor share a pixel goes through the scalar [`one`].
//! Bit-identical to the scalar code.

use std::arch::x86_64::{
    __m128d, __m256i, _mm_castsi128_pd, _mm_storeh_pd, _mm_storel_epi64, _mm256_add_epi32,
    _mm256_add_ps, _mm256_and_si256, _mm256_blendv_epi8, _mm256_blendv_ps, _mm256_castps_si256,
    _mm256_castsi256_ps, _mm256_castsi256_si128, _mm256_cmpeq_epi32, _mm256_cmpgt_epi32,
    _mm256_cvtepi32_ps, _mm256_div_ps, _mm256_extracti128_si256, _mm256_i32gather_epi64,
    _mm256_max_epi32, _mm256_max_ps, _mm256_min_ps, _mm256_movemask_ps, _mm256_mul_ps,
    _mm256_mullo_epi32, _mm256_or_si256, _mm256_permutevar8x32_epi32, _mm256_set1_epi32,
    _mm256_set1_ps, _mm256_setr_epi32, _mm256_setzero_si256, _mm256_shuffle_ps, _mm256_srli_epi32,
    _mm256_storeu_si256, _mm256_sub_epi32, _mm256_sub_ps, _mm256_unpackhi_epi32,
    _mm256_unpacklo_epi32, _mm256_xor_si256,
};

use super::{AccumulatorParams, Cell, one};
use crate::x86_avx2::{exp8, fields8_32};
use crate::{Event, Sensor};

/// Steps of 8 events between a cell prefetch and the gather it serves.
const PREFETCH: usize = 8;
/// Steps of 8 events between an event prefetch and its load.
const EVENTS_AHEAD: usize = 32;

/// Whether two of the 8 lanes of `idx` are equal: each lane against the lanes 1 to 4 on
/// (cyclically), which covers every pair.
#[target_feature(enable = "avx2")]
#[inline]
fn has_duplicate(idx: __m256i, rot: &[__m256i; 4]) -> bool {
    let eq = |r: __m256i| _mm256_cmpeq_epi32(idx, _mm256_permutevar8x32_epi32(idx, r));
    let m = _mm256_or_si256(
        _mm256_or_si256(eq(rot[0]), eq(rot[1])),
        _mm256_or_si256(eq(rot[2]), eq(rot[3])),
    );
    _mm256_movemask_ps(_mm256_castsi256_ps(m)) != 0
}

/// Stores the qwords 0 and 1 of `q`'s low half at `ptr + a` and `ptr + b`.
///
/// # Safety
/// `ptr + a` and `ptr + b` are writable cells.
#[target_feature(enable = "avx2")]
#[inline]
#[allow(unsafe_code)]
unsafe fn store2(ptr: *mut i64, a: i32, b: i32, q: std::arch::x86_64::__m128i) {
    let d: __m128d = _mm_castsi128_pd(q);
    // SAFETY: the caller's contract; the stores need no alignment.
    unsafe {
        _mm_storel_epi64(ptr.add(a as usize).cast(), q);
        _mm_storeh_pd(ptr.add(b as usize).cast::<f64>(), d);
    }
}

/// Accumulates the events of whole 8-event steps (exponential decay; every time relative to
/// `base` fits `i32`, as the caller has rebased); returns how many events it consumed.
///
/// `PREFETCH_CELLS`: prefetch the cells of later steps (for a state beyond L2).
#[target_feature(enable = "avx2,bmi1,bmi2,popcnt")]
pub(super) fn accumulate<const PREFETCH_CELLS: bool>(
    cells: &mut [Cell],
    sensor: Sensor,
    p: &AccumulatorParams,
    base_us: i64,
    events: &[Event],
) -> usize {
    let (chunks, _) = events.as_chunks::<8>();
    let (w, h) = (sensor.width, sensor.height);
    let rot = [
        _mm256_setr_epi32(1, 2, 3, 4, 5, 6, 7, 0),
        _mm256_setr_epi32(2, 3, 4, 5, 6, 7, 0, 1),
        _mm256_setr_epi32(3, 4, 5, 6, 7, 0, 1, 2),
        _mm256_setr_epi32(4, 5, 6, 7, 0, 1, 2, 3),
    ];
    // Gather order: lanes 0, 1, 4, 5 then 2, 3, 6, 7, so that `shuffle_ps` of the two
    // gathers puts the potentials (and the times) of lanes 0-7 in order.
    let gather_order = _mm256_setr_epi32(0, 1, 4, 5, 2, 3, 6, 7);
    // Lanes outside the sensor get distinct negative indices (never a false conflict).
    let outside = _mm256_setr_epi32(-1, -2, -3, -4, -5, -6, -7, -8);
    let base = _mm256_set1_epi32(base_us as i32);
    // x < w and y < h as signed compares of values below 2^16.
    let (wv, hv) = (_mm256_set1_epi32(w as i32), _mm256_set1_epi32(h as i32));
    let low16 = _mm256_set1_epi32(0xFFFF);
    let byte = _mm256_set1_epi32(0xFF);
    let sign = _mm256_set1_epi32(i32::MIN);
    let zero = _mm256_setzero_si256();
    let tau = _mm256_set1_ps(p.decay_param as f32);
    let neutral = _mm256_set1_ps(p.neutral);
    let (min, max) = (_mm256_set1_ps(p.min), _mm256_set1_ps(p.max));
    let plus = _mm256_set1_ps(p.contribution);
    let minus = _mm256_set1_ps(-p.contribution);
    // All lanes count as ON when polarity is ignored.
    let off_allowed = _mm256_set1_epi32(if p.ignore_polarity { 0 } else { -1 });
    let ptr = cells.as_mut_ptr().cast::<i64>();
    let mut ahead = [0i32; 8];
    let mut lanes = [0i32; 8];
    // One step's times (relative to the base), polarities, in-sensor mask (all ones in a
    // lane inside) and cells (distinct negative indices outside the sensor).
    let decode = |chunk: &[Event; 8]| {
        let [t, xy, pol] = fields8_32(chunk);
        let t = _mm256_sub_epi32(t, base);
        let x = _mm256_and_si256(xy, low16);
        let y = _mm256_srli_epi32::<16>(xy);
        let inside = _mm256_and_si256(_mm256_cmpgt_epi32(wv, x), _mm256_cmpgt_epi32(hv, y));
        let idx = _mm256_add_epi32(_mm256_mullo_epi32(y, wv), x);
        (t, pol, inside, _mm256_blendv_epi8(outside, idx, inside))
    };
    let Some(first) = chunks.first() else {
        return 0;
    };
    let mut current = decode(first);
    for (n, chunk) in chunks.iter().enumerate() {
        let (t, pol, inside, idx) = current;
        let inside_bits = _mm256_movemask_ps(_mm256_castsi256_ps(inside)) as u32;
        let updated = if has_duplicate(idx, &rot) {
            for e in chunk {
                one(cells, sensor, p, base_us, e);
            }
            None
        } else {
            // Lanes outside the sensor read cell 0 (and are never written back).
            let gidx = _mm256_permutevar8x32_epi32(_mm256_and_si256(idx, inside), gather_order);
            // SAFETY: every index is a cell inside the sensor (y * w + x < w * h =
            // `cells.len()`) or 0; a `Cell` is 8 bytes (`repr(C)`: v, then t).
            #[allow(unsafe_code)]
            let (g0, g1) = unsafe {
                (
                    _mm256_i32gather_epi64::<8>(ptr.cast_const(), _mm256_castsi256_si128(gidx)),
                    _mm256_i32gather_epi64::<8>(
                        ptr.cast_const(),
                        _mm256_extracti128_si256::<1>(gidx),
                    ),
                )
            };
            let (g0, g1) = (_mm256_castsi256_ps(g0), _mm256_castsi256_ps(g1));
            let v = _mm256_shuffle_ps::<0b10_00_10_00>(g0, g1);
            let t_cell = _mm256_castps_si256(_mm256_shuffle_ps::<0b11_01_11_01>(g0, g1));
            let dt = _mm256_max_epi32(_mm256_sub_epi32(t, t_cell), zero);
            let arg = _mm256_div_ps(
                _mm256_castsi256_ps(_mm256_xor_si256(
                    _mm256_castps_si256(_mm256_cvtepi32_ps(dt)),
                    sign,
                )),
                tau,
            );
            let f = exp8(arg);
            let v = _mm256_add_ps(_mm256_mul_ps(_mm256_sub_ps(v, neutral), f), neutral);
            // All ones where the event is OFF (and polarity counts), else zero.
            let off = _mm256_and_si256(
                _mm256_cmpeq_epi32(_mm256_and_si256(pol, byte), zero),
                off_allowed,
            );
            let v = _mm256_add_ps(v, _mm256_blendv_ps(plus, minus, _mm256_castsi256_ps(off)));
            // The scalar clamp: above max gives max, below min gives min, NaN stays.
            let v = _mm256_max_ps(min, _mm256_min_ps(max, v));
            let v = _mm256_castps_si256(v);
            Some((_mm256_unpacklo_epi32(v, t), _mm256_unpackhi_epi32(v, t)))
        };
        if PREFETCH_CELLS && let Some(next) = chunks.get(n + PREFETCH) {
            let [_, xy, _] = fields8_32(next);
            let x = _mm256_and_si256(xy, low16);
            let y = _mm256_srli_epi32::<16>(xy);
            let inside = _mm256_and_si256(_mm256_cmpgt_epi32(wv, x), _mm256_cmpgt_epi32(hv, y));
            let idx = _mm256_and_si256(_mm256_add_epi32(_mm256_mullo_epi32(y, wv), x), inside);
            // SAFETY: `ahead` is 32 writable bytes; `storeu` needs no alignment.
            #[allow(unsafe_code)]
            unsafe {
                _mm256_storeu_si256(ahead.as_mut_ptr().cast::<__m256i>(), idx);
            }
            for &i in &ahead {
                panoptes_simd::prefetch_l1(cells.as_ptr().wrapping_add(i as usize));
            }
        }
        crate::prefetch_events::<false>(chunk.as_ptr(), 8 * EVENTS_AHEAD, 2);
        let next = chunks.get(n + 1).map(&decode);
        if let Some((q_lo, q_hi)) = updated {
            // q_lo: the cells of lanes 0, 1 | 4, 5; q_hi: 2, 3 | 6, 7.
            // SAFETY: `lanes` is 32 writable bytes; `storeu` needs no alignment.
            #[allow(unsafe_code)]
            unsafe {
                _mm256_storeu_si256(lanes.as_mut_ptr().cast::<__m256i>(), idx);
            }
            let l = lanes;
            let (a, b) = (
                _mm256_castsi256_si128(q_lo),
                _mm256_extracti128_si256::<1>(q_lo),
            );
            let (c, d) = (
                _mm256_castsi256_si128(q_hi),
                _mm256_extracti128_si256::<1>(q_hi),
            );
            if inside_bits == 0xFF {
                // SAFETY: every lane is inside the sensor: its index is a cell of `cells`
                // (exclusively borrowed); no two lanes share one.
                #[allow(unsafe_code)]
                unsafe {
                    store2(ptr, l[0], l[1], a);
                    store2(ptr, l[4], l[5], b);
                    store2(ptr, l[2], l[3], c);
                    store2(ptr, l[6], l[7], d);
                }
            } else {
                let mut q = [0i64; 8];
                for (k, v) in [a, b, c, d].into_iter().enumerate() {
                    // SAFETY: `q[2k..2k + 2]` is 16 writable bytes; `storeu` needs no
                    // alignment.
                    #[allow(unsafe_code)]
                    unsafe {
                        std::arch::x86_64::_mm_storeu_si128(q.as_mut_ptr().add(2 * k).cast(), v);
                    }
                }
                // q holds lanes 0, 1, 4, 5, 2, 3, 6, 7.
                for (slot, lane) in [0usize, 1, 4, 5, 2, 3, 6, 7].into_iter().enumerate() {
                    if inside_bits & (1 << lane) != 0 {
                        // SAFETY: the lane is inside the sensor: its index is a cell of
                        // `cells`.
                        #[allow(unsafe_code)]
                        unsafe {
                            *ptr.add(l[lane] as usize) = q[slot];
                        }
                    }
                }
            }
        }
        match next {
            Some(v) => current = v,
            None => break,
        }
    }
    chunks.len() * 8
}
