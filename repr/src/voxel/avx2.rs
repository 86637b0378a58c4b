//! The AVX2 (x86-64-v3) batch preparation: 8 events per step, the same `f64` operations as
//! [`Binning::prepare`] lane by lane (so the same bits). AVX2 has no `i64` to `f64`
//! conversion: times within 2^51 us of the window's start (71 years) are converted exactly
//! with the magic-number trick, a step with a time beyond goes one event at a time.

use std::arch::x86_64::{
    __m128i, __m256i, _MM_FROUND_NO_EXC, _MM_FROUND_TO_ZERO, _mm_storeu_ps, _mm256_add_epi32,
    _mm256_add_epi64, _mm256_and_si256, _mm256_blendv_epi8, _mm256_blendv_pd,
    _mm256_castsi128_si256, _mm256_castsi256_pd, _mm256_castsi256_si128, _mm256_cmpeq_epi32,
    _mm256_cmpgt_epi32, _mm256_cvtepi32_epi64, _mm256_cvtpd_ps, _mm256_cvttpd_epi32,
    _mm256_extracti128_si256, _mm256_inserti128_si256, _mm256_max_pd, _mm256_min_epu32,
    _mm256_mul_pd, _mm256_mullo_epi32, _mm256_or_si256, _mm256_round_pd, _mm256_set1_epi32,
    _mm256_set1_epi64x, _mm256_set1_pd, _mm256_setzero_pd, _mm256_setzero_si256, _mm256_srli_epi32,
    _mm256_srli_epi64, _mm256_storeu_si256, _mm256_sub_epi64, _mm256_sub_pd, _mm256_testz_si256,
};

use super::{Batch, Binning};
use crate::Event;
use crate::x86_avx2::fields8;

/// Steps of 8 events between an event prefetch and its load.
const EVENTS_AHEAD: usize = 32;

/// 1.5 * 2^52: its ulp is 1, and adding an integer in [-2^51, 2^51) to its bits adds it to
/// its value.
const MAGIC: f64 = 6_755_399_441_055_744.0;

/// Fills the first `8 * steps.len()` (at most [`super::BATCH`]) events of `out`.
#[target_feature(enable = "avx2")]
pub(super) fn prepare(b: &Binning, steps: &[[Event; 8]], out: &mut Batch) {
    let t_first = _mm256_set1_epi64x(b.t_first);
    let half_range = _mm256_set1_epi64x(1 << 51);
    let magic_bits = _mm256_set1_epi64x(MAGIC.to_bits() as i64);
    let magic = _mm256_set1_pd(MAGIC);
    let scale = _mm256_set1_pd(b.scale);
    let (one, minus_one) = (_mm256_set1_pd(1.0), _mm256_set1_pd(-1.0));
    let zero = _mm256_setzero_pd();
    let zero_i = _mm256_setzero_si256();
    let last = _mm256_set1_epi32(b.bins as i32 - 1);
    let w = _mm256_set1_epi32(b.sensor.width as i32);
    let h = _mm256_set1_epi32(b.sensor.height as i32);
    let low16 = _mm256_set1_epi32(0xFFFF);
    let byte = _mm256_set1_epi32(0xFF);
    let pixel = _mm256_set1_epi32(b.layout.pixel as i32);
    let bin_stride = _mm256_set1_epi32(b.layout.bin_stride as i32);
    let none = _mm256_set1_epi32(-1);
    for (s, step) in steps.iter().enumerate().take(super::BATCH / 8) {
        if b.prefetch_events {
            crate::prefetch_events::<false>(step.as_ptr(), 8 * EVENTS_AHEAD, 2);
        }
        let ([_, xy, pol], t) = fields8(step);
        let d = [
            _mm256_sub_epi64(t[0], t_first),
            _mm256_sub_epi64(t[1], t_first),
        ];
        // Every d in [-2^51, 2^51): (d + 2^51) >> 52 is 0.
        let outside_range = _mm256_or_si256(
            _mm256_srli_epi64::<52>(_mm256_add_epi64(d[0], half_range)),
            _mm256_srli_epi64::<52>(_mm256_add_epi64(d[1], half_range)),
        );
        if _mm256_testz_si256(outside_range, outside_range) == 0 {
            b.prepare(step, out, 8 * s);
            continue;
        }
        // 0 where OFF, all ones where ON.
        let on = _mm256_cmpeq_epi32(
            _mm256_cmpeq_epi32(_mm256_and_si256(pol, byte), zero_i),
            zero_i,
        );
        let mut bins = [_mm256_castsi256_si128(none); 2];
        for half in 0..2 {
            // `d as f64`, exactly.
            let df = _mm256_sub_pd(
                _mm256_castsi256_pd(_mm256_add_epi64(d[half], magic_bits)),
                magic,
            );
            let ts = _mm256_mul_pd(df, scale);
            // `ts as usize` as f64 for the bins that exist: truncated, negative to +0 (max
            // returns its second operand for two zeros, so -0 becomes +0 too).
            let bin_f = _mm256_max_pd(
                _mm256_round_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(ts),
                zero,
            );
            let frac = _mm256_sub_pd(ts, bin_f);
            let on_half: __m128i = if half == 0 {
                _mm256_castsi256_si128(on)
            } else {
                _mm256_extracti128_si256::<1>(on)
            };
            let p = _mm256_blendv_pd(
                minus_one,
                one,
                _mm256_castsi256_pd(_mm256_cvtepi32_epi64(on_half)),
            );
            let w0 = _mm256_cvtpd_ps(_mm256_mul_pd(p, _mm256_sub_pd(one, frac)));
            let w1 = _mm256_cvtpd_ps(_mm256_mul_pd(p, frac));
            let k = 8 * s + 4 * half;
            // SAFETY: `k + 4 <= BATCH` (at most BATCH / 8 steps): 4 writable floats.
            #[allow(unsafe_code)]
            unsafe {
                _mm_storeu_ps(out.w0.as_mut_ptr().add(k), w0);
                _mm_storeu_ps(out.w1.as_mut_ptr().add(k), w1);
            }
            // Exact below 2^31; the "integer indefinite" 0x8000_0000 beyond (never a bin).
            bins[half] = _mm256_cvttpd_epi32(bin_f);
        }
        let bin = _mm256_inserti128_si256::<1>(_mm256_castsi128_si256(bins[0]), bins[1]);
        // bin < bins as unsigned: min(bin, bins - 1) == bin.
        let valid = _mm256_cmpeq_epi32(_mm256_min_epu32(bin, last), bin);
        let has_next = _mm256_and_si256(valid, _mm256_cmpgt_epi32(last, bin));
        let x = _mm256_and_si256(xy, low16);
        let y = _mm256_srli_epi32::<16>(xy);
        let inside = _mm256_and_si256(_mm256_cmpgt_epi32(w, x), _mm256_cmpgt_epi32(h, y));
        let i = _mm256_add_epi32(_mm256_mullo_epi32(y, w), x);
        let cell = _mm256_add_epi32(
            _mm256_mullo_epi32(i, pixel),
            _mm256_mullo_epi32(bin, bin_stride),
        );
        let ok = _mm256_and_si256(inside, valid);
        let c0 = _mm256_blendv_epi8(none, cell, ok);
        let c1 = _mm256_blendv_epi8(
            none,
            _mm256_add_epi32(cell, bin_stride),
            _mm256_and_si256(ok, has_next),
        );
        for (dst, v) in [(&mut out.c0, c0), (&mut out.c1, c1)] {
            let lo = _mm256_cvtepi32_epi64(_mm256_castsi256_si128(v));
            let hi = _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(v));
            // SAFETY: `8 * s + 8 <= BATCH`: 8 writable i64.
            #[allow(unsafe_code)]
            unsafe {
                let d = dst.as_mut_ptr().add(8 * s).cast::<__m256i>();
                _mm256_storeu_si256(d, lo);
                _mm256_storeu_si256(d.add(1), hi);
            }
        }
    }
}
