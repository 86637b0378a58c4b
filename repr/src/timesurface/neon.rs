//! The aarch64 NEON update: the cells and relative times of 4 events per step computed
//! lane-wise, then stored one at a time in event order (the latest event of a cell wins, as
//! in the scalar loop).

use std::arch::aarch64::{
    vaddq_u32, vandq_u32, vcltq_u32, vdupq_n_u32, vminvq_u32, vmlaq_u32, vshrq_n_u32, vst1q_u32,
    vsubq_u32, vtstq_u32,
};

use crate::Event;
use crate::arm_neon::fields4;

/// Steps of 4 events between an event prefetch into L1 and its load.
const EVENTS_AHEAD: usize = 32;
/// Steps of 4 events between an event prefetch into L2 and its load.
const EVENTS_AHEAD_L2: usize = 64;

/// Stores `t - base` (which the caller has checked to fit `i32` for every event) at the
/// cell (p, y, x) of `last` for every event inside `w` x `h`, in event order.
#[target_feature(enable = "neon")]
pub(super) fn update(last: &mut [i32], chunks: &[[Event; 4]], base: i64, w: u32, h: u32) {
    let plane = vdupq_n_u32(w * h);
    let base = vdupq_n_u32(base as u32);
    let (wv, hv) = (vdupq_n_u32(w), vdupq_n_u32(h));
    let low16 = vdupq_n_u32(0xFFFF);
    let byte = vdupq_n_u32(0xFF);
    let ptr = last.as_mut_ptr();
    let (mut idx, mut rel, mut ok) = ([0u32; 4], [0u32; 4], [0u32; 4]);
    for chunk in chunks {
        crate::prefetch_events::<false>(chunk.as_ptr(), 4 * EVENTS_AHEAD, 1);
        crate::prefetch_events::<true>(chunk.as_ptr(), 4 * EVENTS_AHEAD_L2, 1);
        let [t, _, xy, p] = fields4(chunk);
        let x = vandq_u32(xy, low16);
        let y = vshrq_n_u32::<16>(xy);
        let inside = vandq_u32(vcltq_u32(x, wv), vcltq_u32(y, hv));
        // y * w + x, + plane where the polarity byte is not 0.
        let i = vaddq_u32(vmlaq_u32(x, y, wv), vandq_u32(vtstq_u32(p, byte), plane));
        // SAFETY: `idx`, `rel` and `ok` are 4 writable u32 each.
        #[allow(unsafe_code)]
        unsafe {
            vst1q_u32(idx.as_mut_ptr(), i);
            // (t - base) as i32 is the difference of the low 32 bits, wrapping.
            vst1q_u32(rel.as_mut_ptr(), vsubq_u32(t, base));
            vst1q_u32(ok.as_mut_ptr(), inside);
        }
        let all_inside = vminvq_u32(inside) == u32::MAX;
        for k in 0..4 {
            if all_inside || ok[k] != 0 {
                // SAFETY: the event is inside the sensor: p * plane + y * w + x is below
                // 2 * w * h = `last.len()`; `last` is exclusively borrowed.
                #[allow(unsafe_code)]
                unsafe {
                    *ptr.add(idx[k] as usize) = rel[k] as i32;
                }
            }
        }
    }
}
