//! The AVX2 (x86-64-v3) update: the cells and relative times of 8 events per step computed
//! lane-wise, then stored one at a time in event order (AVX2 has no scatter; the latest
//! event of a cell wins, as in the scalar loop).

use std::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_and_si256, _mm256_andnot_si256, _mm256_castsi256_ps,
    _mm256_cmpeq_epi32, _mm256_cmpgt_epi32, _mm256_movemask_ps, _mm256_mullo_epi32,
    _mm256_set1_epi32, _mm256_setzero_si256, _mm256_srli_epi32, _mm256_storeu_si256,
    _mm256_sub_epi32,
};

use crate::Event;
use crate::x86_avx2::fields8_32;

/// Steps of 8 events between an event prefetch into L1 and its load.
const EVENTS_AHEAD: usize = 16;
/// Steps of 8 events between an event prefetch into L2 and its load.
const EVENTS_AHEAD_L2: usize = 32;

/// Stores `t - base` (which the caller has checked to fit `i32` for every event) at the
/// cell (p, y, x) of `last` for every event inside `w` x `h`, in event order.
#[target_feature(enable = "avx2,bmi1,bmi2,popcnt")]
pub(super) fn update(last: &mut [i32], chunks: &[[Event; 8]], base: i64, w: u32, h: u32) {
    let plane = (w as usize * h as usize) as i32;
    let base = _mm256_set1_epi32(base as i32);
    let (wv, hv) = (_mm256_set1_epi32(w as i32), _mm256_set1_epi32(h as i32));
    let low16 = _mm256_set1_epi32(0xFFFF);
    let byte = _mm256_set1_epi32(0xFF);
    let planev = _mm256_set1_epi32(plane);
    let zero = _mm256_setzero_si256();
    let ptr = last.as_mut_ptr();
    let mut idx = [0i32; 8];
    let mut rel = [0i32; 8];
    for chunk in chunks {
        crate::prefetch_events::<false>(chunk.as_ptr(), 8 * EVENTS_AHEAD, 2);
        crate::prefetch_events::<true>(chunk.as_ptr(), 8 * EVENTS_AHEAD_L2, 2);
        let [t, xy, p] = fields8_32(chunk);
        let x = _mm256_and_si256(xy, low16);
        let y = _mm256_srli_epi32::<16>(xy);
        let inside = _mm256_and_si256(_mm256_cmpgt_epi32(wv, x), _mm256_cmpgt_epi32(hv, y));
        let i = _mm256_add_epi32(_mm256_mullo_epi32(y, wv), x);
        // + plane where the polarity byte is not 0.
        let on_plane =
            _mm256_andnot_si256(_mm256_cmpeq_epi32(_mm256_and_si256(p, byte), zero), planev);
        // SAFETY: `idx` and `rel` are 32 writable bytes each; `storeu` needs no alignment.
        #[allow(unsafe_code)]
        unsafe {
            _mm256_storeu_si256(
                idx.as_mut_ptr().cast::<__m256i>(),
                _mm256_add_epi32(i, on_plane),
            );
            // (t - base) as i32 is the difference of the low 32 bits, wrapping.
            _mm256_storeu_si256(
                rel.as_mut_ptr().cast::<__m256i>(),
                _mm256_sub_epi32(t, base),
            );
        }
        let mask = _mm256_movemask_ps(_mm256_castsi256_ps(inside)) as u32;
        if mask == 0xFF {
            for k in 0..8 {
                // SAFETY: the event is inside the sensor: p * plane + y * w + x is below
                // 2 * w * h = `last.len()` (and fits i32, checked by the caller); `last` is
                // exclusively borrowed.
                #[allow(unsafe_code)]
                unsafe {
                    *ptr.add(idx[k] as usize) = rel[k];
                }
            }
        } else {
            for k in 0..8 {
                if mask & (1 << k) != 0 {
                    // SAFETY: as above, for a lane inside the sensor.
                    #[allow(unsafe_code)]
                    unsafe {
                        *ptr.add(idx[k] as usize) = rel[k];
                    }
                }
            }
        }
    }
}
