//! Helpers of the AVX2 (x86-64-v3) kernels: 8 events decoded lane-wise, and
//! [`crate::fastexp::exp`] on 8 lanes.

use std::arch::x86_64::{
    __m128i, __m256, __m256i, _CMP_LT_OQ, _mm_loadu_si128, _mm256_add_epi32, _mm256_add_ps,
    _mm256_andnot_ps, _mm256_castps_si256, _mm256_castsi128_si256, _mm256_castsi256_ps,
    _mm256_cmp_ps, _mm256_inserti128_si256, _mm256_max_ps, _mm256_min_ps, _mm256_mul_ps,
    _mm256_permute2x128_si256, _mm256_set1_epi32, _mm256_set1_ps, _mm256_slli_epi32,
    _mm256_sub_epi32, _mm256_sub_ps, _mm256_unpackhi_epi32, _mm256_unpackhi_epi64,
    _mm256_unpacklo_epi32, _mm256_unpacklo_epi64,
};

use crate::Event;
use crate::fastexp as fx;

/// The 8 events of `chunk` as four registers of two events each: event `k` in the low half
/// of register `k % 4` for `k < 4`, event `k` in the high half of register `k - 4`.
#[target_feature(enable = "avx2")]
#[inline]
fn load8(chunk: &[Event; 8]) -> [__m256i; 4] {
    let src = chunk.as_ptr().cast::<__m128i>();
    // SAFETY: `chunk` is 8 events of 16 bytes: `src.add(k)` for k < 8 is 16 readable bytes;
    // `loadu` needs no alignment.
    #[allow(unsafe_code)]
    let pair = |a: usize| unsafe {
        _mm256_inserti128_si256::<1>(
            _mm256_castsi128_si256(_mm_loadu_si128(src.add(a))),
            _mm_loadu_si128(src.add(a + 4)),
        )
    };
    [pair(0), pair(1), pair(2), pair(3)]
}

/// The fields of the 8 events of `chunk`, event `k` in lane `k`: the low 32 bits of `t`,
/// `x | y << 16`, and the dword whose low byte is `p` (an event's dwords are t low, t high,
/// x | y << 16, p | padding); then `t` itself, events 0-3 and 4-7 in 64-bit lanes.
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) fn fields8(chunk: &[Event; 8]) -> ([__m256i; 3], [__m256i; 2]) {
    let [r0, r1, r2, r3] = load8(chunk);
    // Per 128-bit half (events 0-3 in the low halves, 4-7 in the high ones), a 4x4
    // transpose of dwords.
    let a = _mm256_unpacklo_epi32(r0, r1); // t0 lo, t1 lo, t0 hi, t1 hi
    let b = _mm256_unpackhi_epi32(r0, r1); // xy0, xy1, p0, p1
    let c = _mm256_unpacklo_epi32(r2, r3);
    let d = _mm256_unpackhi_epi32(r2, r3);
    let t_lo = _mm256_unpacklo_epi64(a, c);
    let xy = _mm256_unpacklo_epi64(b, d);
    let p = _mm256_unpackhi_epi64(b, d);
    // The qword t of events 0, 1 | 4, 5 and 2, 3 | 6, 7, into events 0-3 and 4-7.
    let t01 = _mm256_unpacklo_epi64(r0, r1);
    let t23 = _mm256_unpacklo_epi64(r2, r3);
    let t = [
        _mm256_permute2x128_si256::<0x20>(t01, t23),
        _mm256_permute2x128_si256::<0x31>(t01, t23),
    ];
    ([t_lo, xy, p], t)
}

/// The fields of 8 events without the 64-bit times (see [`fields8`]).
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) fn fields8_32(chunk: &[Event; 8]) -> [__m256i; 3] {
    let [r0, r1, r2, r3] = load8(chunk);
    let a = _mm256_unpacklo_epi32(r0, r1);
    let b = _mm256_unpackhi_epi32(r0, r1);
    let c = _mm256_unpacklo_epi32(r2, r3);
    let d = _mm256_unpackhi_epi32(r2, r3);
    [
        _mm256_unpacklo_epi64(a, c),
        _mm256_unpacklo_epi64(b, d),
        _mm256_unpackhi_epi64(b, d),
    ]
}

/// [`crate::fastexp::exp`] of 8 lanes, operation for operation (the clamp keeps a NaN, as
/// `f32::clamp` does: `max(MIN_X, x)` returns its second operand when either is NaN).
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) fn exp8(x: __m256) -> __m256 {
    let ps = _mm256_set1_ps;
    let xc = _mm256_min_ps(ps(fx::MAX_X), _mm256_max_ps(ps(fx::MIN_X), x));
    let round = ps(fx::ROUND);
    let big = _mm256_add_ps(_mm256_mul_ps(xc, ps(fx::LOG2_E)), round);
    let n = _mm256_sub_ps(big, round);
    let n_int = _mm256_sub_epi32(
        _mm256_castps_si256(big),
        _mm256_set1_epi32(fx::ROUND.to_bits() as i32),
    );
    let r = _mm256_sub_ps(
        _mm256_sub_ps(xc, _mm256_mul_ps(n, ps(fx::LN2_HI))),
        _mm256_mul_ps(n, ps(fx::LN2_LO)),
    );
    let c = fx::C;
    let r2 = _mm256_mul_ps(r, r);
    let r4 = _mm256_mul_ps(r2, r2);
    let lin = |a: f32, b: f32| _mm256_add_ps(ps(a), _mm256_mul_ps(ps(b), r));
    let (p01, p23, p45, p67) = (
        lin(c[0], c[1]),
        lin(c[2], c[3]),
        lin(c[4], c[5]),
        lin(c[6], c[7]),
    );
    let p = _mm256_add_ps(
        _mm256_add_ps(p01, _mm256_mul_ps(p23, r2)),
        _mm256_mul_ps(_mm256_add_ps(p45, _mm256_mul_ps(p67, r2)), r4),
    );
    let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
        n_int,
        _mm256_set1_epi32(127),
    )));
    let below = _mm256_cmp_ps::<_CMP_LT_OQ>(x, ps(fx::MIN_X));
    _mm256_andnot_ps(below, _mm256_mul_ps(p, scale))
}
