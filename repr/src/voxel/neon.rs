//! The aarch64 NEON batch preparation: 4 events per step, the same `f64` operations as
//! [`Binning::prepare`] lane by lane (`scvtf`, `fcvtzu` and `ucvtf` are Rust's `as`
//! conversions, so the same bits).

use std::arch::aarch64::{
    vaddq_u32, vandq_u32, vbslq_f64, vbslq_u32, vcltq_u32, vcltq_u64, vcombine_u32, vcvt_f32_f64,
    vcvt_high_f32_f64, vcvtq_f64_s64, vcvtq_f64_u64, vcvtq_u64_f64, vdupq_n_f64, vdupq_n_s64,
    vdupq_n_u32, vdupq_n_u64, vget_low_s32, vmlaq_u32, vmovl_high_s32, vmovl_s32, vmovn_u64,
    vmulq_f64, vmulq_u32, vreinterpretq_s32_u32, vreinterpretq_s64_u32, vreinterpretq_u64_s64,
    vshrq_n_u32, vst1q_f32, vst1q_s64, vsubq_f64, vsubq_s64, vtstq_u32, vzip1q_u32, vzip2q_u32,
};

use super::{Batch, Binning};
use crate::Event;
use crate::arm_neon::fields4;

/// Steps of 4 events between an event prefetch and its load.
const EVENTS_AHEAD: usize = 64;

/// Fills the first `4 * steps.len()` (at most [`super::BATCH`]) events of `out`.
#[target_feature(enable = "neon")]
pub(super) fn prepare(b: &Binning, steps: &[[Event; 4]], out: &mut Batch) {
    let t_first = vdupq_n_s64(b.t_first);
    let scale = vdupq_n_f64(b.scale);
    let (one, minus_one) = (vdupq_n_f64(1.0), vdupq_n_f64(-1.0));
    let bins = vdupq_n_u64(b.bins as u64);
    let last = vdupq_n_u64(b.bins as u64 - 1);
    let w = vdupq_n_u32(b.sensor.width);
    let h = vdupq_n_u32(b.sensor.height);
    let low16 = vdupq_n_u32(0xFFFF);
    let byte = vdupq_n_u32(0xFF);
    let pixel = vdupq_n_u32(b.layout.pixel as u32);
    let bin_stride = vdupq_n_u32(b.layout.bin_stride as u32);
    let none = vdupq_n_u32(u32::MAX);
    for (s, step) in steps.iter().enumerate().take(super::BATCH / 4) {
        if b.prefetch_events {
            crate::prefetch_events::<false>(step.as_ptr(), 4 * EVENTS_AHEAD, 1);
        }
        let [t_lo, t_hi, xy, pol] = fields4(step);
        // All ones where ON (polarity byte not 0).
        let on = vreinterpretq_s32_u32(vtstq_u32(pol, byte));
        let t = [
            vreinterpretq_s64_u32(vzip1q_u32(t_lo, t_hi)),
            vreinterpretq_s64_u32(vzip2q_u32(t_lo, t_hi)),
        ];
        let on64 = [
            vreinterpretq_u64_s64(vmovl_s32(vget_low_s32(on))),
            vreinterpretq_u64_s64(vmovl_high_s32(on)),
        ];
        let mut bin = [vdupq_n_u64(0); 2];
        let mut valid = [vdupq_n_u64(0); 2];
        let mut next = [vdupq_n_u64(0); 2];
        let mut w0 = [vdupq_n_f64(0.0); 2];
        let mut w1 = [vdupq_n_f64(0.0); 2];
        for half in 0..2 {
            let ts = vmulq_f64(vcvtq_f64_s64(vsubq_s64(t[half], t_first)), scale);
            // `ts as usize` (truncated, saturated, negative to 0), then `bin as f64`.
            bin[half] = vcvtq_u64_f64(ts);
            let frac = vsubq_f64(ts, vcvtq_f64_u64(bin[half]));
            valid[half] = vcltq_u64(bin[half], bins);
            next[half] = vcltq_u64(bin[half], last);
            let p = vbslq_f64(on64[half], one, minus_one);
            w0[half] = vmulq_f64(p, vsubq_f64(one, frac));
            w1[half] = vmulq_f64(p, frac);
        }
        let k = 4 * s;
        // SAFETY: `k + 4 <= BATCH` (at most BATCH / 4 steps): 4 writable floats each.
        #[allow(unsafe_code)]
        unsafe {
            vst1q_f32(
                out.w0.as_mut_ptr().add(k),
                vcvt_high_f32_f64(vcvt_f32_f64(w0[0]), w0[1]),
            );
            vst1q_f32(
                out.w1.as_mut_ptr().add(k),
                vcvt_high_f32_f64(vcvt_f32_f64(w1[0]), w1[1]),
            );
        }
        let narrow =
            |v: [std::arch::aarch64::uint64x2_t; 2]| vcombine_u32(vmovn_u64(v[0]), vmovn_u64(v[1]));
        // (The low 32 bits of a bin: exact for the valid ones, below 1024.)
        let (bin, valid, has_next) = (narrow(bin), narrow(valid), narrow(next));
        let x = vandq_u32(xy, low16);
        let y = vshrq_n_u32::<16>(xy);
        let inside = vandq_u32(vcltq_u32(x, w), vcltq_u32(y, h));
        let i = vmlaq_u32(x, y, w);
        let cell = vaddq_u32(vmulq_u32(i, pixel), vmulq_u32(bin, bin_stride));
        let ok = vandq_u32(inside, valid);
        let c0 = vreinterpretq_s32_u32(vbslq_u32(ok, cell, none));
        let c1 = vreinterpretq_s32_u32(vbslq_u32(
            vandq_u32(ok, has_next),
            vaddq_u32(cell, bin_stride),
            none,
        ));
        for (dst, v) in [(&mut out.c0, c0), (&mut out.c1, c1)] {
            // SAFETY: `k + 4 <= BATCH`: 4 writable i64.
            #[allow(unsafe_code)]
            unsafe {
                let d = dst.as_mut_ptr().add(k);
                vst1q_s64(d, vmovl_s32(vget_low_s32(v)));
                vst1q_s64(d.add(2), vmovl_high_s32(v));
            }
        }
    }
}
