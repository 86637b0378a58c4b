//! Helpers of the aarch64 NEON kernels (Advanced SIMD is baseline on aarch64): 4 events
//! decoded lane-wise, and [`crate::fastexp::exp`] on 4 lanes.

use std::arch::aarch64::{
    float32x4_t, uint32x4_t, vaddq_f32, vaddq_s32, vbslq_f32, vcltq_f32, vdupq_n_f32, vdupq_n_s32,
    vld4q_u32, vmaxq_f32, vminq_f32, vmulq_f32, vreinterpretq_f32_s32, vreinterpretq_s32_f32,
    vshlq_n_s32, vsubq_f32, vsubq_s32,
};

use crate::Event;
use crate::fastexp as fx;

/// The dwords of the 4 events of `chunk`, event `k` in lane `k`: the low and the high 32
/// bits of `t`, `x | y << 16`, and the dword whose low byte is `p`.
#[inline]
#[target_feature(enable = "neon")]
pub(crate) fn fields4(chunk: &[Event; 4]) -> [uint32x4_t; 4] {
    // SAFETY: `chunk` is 4 events of 16 bytes (`repr(C)`: t, x, y, p, padding), 64 readable
    // bytes; `vld4q_u32` reads 16 dwords, de-interleaving them by 4, with no alignment needed.
    #[allow(unsafe_code)]
    let v = unsafe { vld4q_u32(chunk.as_ptr().cast::<u32>()) };
    [v.0, v.1, v.2, v.3]
}

/// [`crate::fastexp::exp`] of 4 lanes, operation for operation (NEON's `fmax` and `fmin`
/// return NaN for a NaN operand, so the clamp keeps a NaN as `f32::clamp` does).
#[inline]
#[target_feature(enable = "neon")]
pub(crate) fn exp4(x: float32x4_t) -> float32x4_t {
    let ps = vdupq_n_f32;
    let xc = vminq_f32(vmaxq_f32(x, ps(fx::MIN_X)), ps(fx::MAX_X));
    let round = ps(fx::ROUND);
    let big = vaddq_f32(vmulq_f32(xc, ps(fx::LOG2_E)), round);
    let n = vsubq_f32(big, round);
    let n_int = vsubq_s32(
        vreinterpretq_s32_f32(big),
        vdupq_n_s32(fx::ROUND.to_bits() as i32),
    );
    let r = vsubq_f32(
        vsubq_f32(xc, vmulq_f32(n, ps(fx::LN2_HI))),
        vmulq_f32(n, ps(fx::LN2_LO)),
    );
    let c = fx::C;
    let r2 = vmulq_f32(r, r);
    let r4 = vmulq_f32(r2, r2);
    let lin = |a: f32, b: f32| vaddq_f32(ps(a), vmulq_f32(ps(b), r));
    let (p01, p23, p45, p67) = (
        lin(c[0], c[1]),
        lin(c[2], c[3]),
        lin(c[4], c[5]),
        lin(c[6], c[7]),
    );
    let p = vaddq_f32(
        vaddq_f32(p01, vmulq_f32(p23, r2)),
        vmulq_f32(vaddq_f32(p45, vmulq_f32(p67, r2)), r4),
    );
    let scale = vreinterpretq_f32_s32(vshlq_n_s32::<23>(vaddq_s32(n_int, vdupq_n_s32(127))));
    let below = vcltq_f32(x, ps(fx::MIN_X));
    vbslq_f32(below, ps(0.0), vmulq_f32(p, scale))
}
