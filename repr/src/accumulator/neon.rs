//! The aarch64 NEON kernel of the exponential decay: 4 events per step, their cells loaded
//! one at a time (NEON has no gather), decayed with [`crate::fastexp::exp`]'s exact
//! operations, contributed and clamped 4 lanes at a time, then stored back one at a time. A
//! step where two events inside the sensor share a pixel goes through the scalar [`one`].
//! Bit-identical to the scalar code.

use std::arch::aarch64::{
    int32x4_t, uint32x4_t, vaddq_f32, vandq_u32, vbslq_f32, vbslq_u32, vceqq_u32, vcgtq_f32,
    vcltq_f32, vcltq_u32, vcombine_u64, vcreate_u64, vcvtq_f32_s32, vdivq_f32, vdupq_n_f32,
    vdupq_n_s32, vdupq_n_u32, vextq_u32, vgetq_lane_u64, vld1q_s32, vmaxq_s32, vmaxvq_u32,
    vminvq_u32, vmlaq_u32, vmulq_f32, vnegq_f32, vorrq_u32, vreinterpretq_f32_u32,
    vreinterpretq_s32_u32, vreinterpretq_u32_f32, vreinterpretq_u32_s32, vreinterpretq_u32_u64,
    vreinterpretq_u64_u32, vshrq_n_u32, vst1q_u32, vsubq_f32, vsubq_s32, vsubq_u32, vuzp1q_u32,
    vuzp2q_u32, vzip1q_u32, vzip2q_u32,
};

use super::{AccumulatorParams, Cell, one};
use crate::arm_neon::{exp4, fields4};
use crate::{Event, Sensor};

/// Steps of 4 events between a cell prefetch and the load it serves.
const PREFETCH: usize = 16;
/// Steps of 4 events between an event prefetch and its load.
const EVENTS_AHEAD: usize = 64;

/// Accumulates the events of whole 4-event steps (exponential decay; every time relative to
/// `base` fits `i32`, as the caller has rebased; cell indices fit `i32`); returns how many
/// events it consumed.
///
/// `PREFETCH_CELLS`: prefetch the cells of later steps (for a state beyond L2).
#[target_feature(enable = "neon")]
pub(super) fn accumulate<const PREFETCH_CELLS: bool>(
    cells: &mut [Cell],
    sensor: Sensor,
    p: &AccumulatorParams,
    base_us: i64,
    events: &[Event],
) -> usize {
    let (chunks, _) = events.as_chunks::<4>();
    let (w, h) = (sensor.width, sensor.height);
    // Lanes outside the sensor get distinct negative indices (never a false conflict).
    let outside_i: [i32; 4] = [-1, -2, -3, -4];
    // SAFETY: `outside_i` is 4 readable i32.
    #[allow(unsafe_code)]
    let outside: int32x4_t = unsafe { vld1q_s32(outside_i.as_ptr()) };
    let outside = vreinterpretq_u32_s32(outside);
    let base = vdupq_n_u32(base_us as u32);
    let (wv, hv) = (vdupq_n_u32(w), vdupq_n_u32(h));
    let low16 = vdupq_n_u32(0xFFFF);
    let byte = vdupq_n_u32(0xFF);
    let zero = vdupq_n_u32(0);
    let tau = vdupq_n_f32(p.decay_param as f32);
    let neutral = vdupq_n_f32(p.neutral);
    let (min, max) = (vdupq_n_f32(p.min), vdupq_n_f32(p.max));
    let plus = vdupq_n_f32(p.contribution);
    let minus = vdupq_n_f32(-p.contribution);
    // All lanes count as ON when polarity is ignored.
    let off_allowed = vdupq_n_u32(if p.ignore_polarity { 0 } else { u32::MAX });
    let ptr = cells.as_mut_ptr().cast::<u64>();
    let mut lanes = [0u32; 4];
    let mut ahead = [0u32; 4];
    // The in-sensor mask and cell indices (distinct negative ones outside) of 4 events.
    let cells_of = |xy: uint32x4_t| {
        let x = vandq_u32(xy, low16);
        let y = vshrq_n_u32::<16>(xy);
        let inside = vandq_u32(vcltq_u32(x, wv), vcltq_u32(y, hv));
        (inside, vmlaq_u32(x, y, wv))
    };
    for (n, chunk) in chunks.iter().enumerate() {
        let [t, _, xy, pol] = fields4(chunk);
        let t = vreinterpretq_s32_u32(vsubq_u32(t, base));
        let (inside, idx) = cells_of(xy);
        let idx = vbslq_u32(inside, idx, outside);
        let dup = vorrq_u32(
            vceqq_u32(idx, vextq_u32::<1>(idx, idx)),
            vceqq_u32(idx, vextq_u32::<2>(idx, idx)),
        );
        if PREFETCH_CELLS && let Some(next) = chunks.get(n + PREFETCH) {
            let [_, _, xy, _] = fields4(next);
            let (inside, idx) = cells_of(xy);
            // SAFETY: `ahead` is 4 writable u32.
            #[allow(unsafe_code)]
            unsafe {
                vst1q_u32(ahead.as_mut_ptr(), vandq_u32(idx, inside));
            }
            for &i in &ahead {
                panoptes_simd::prefetch_l1(cells.as_ptr().wrapping_add(i as usize));
            }
        }
        crate::prefetch_events::<false>(chunk.as_ptr(), 4 * EVENTS_AHEAD, 1);
        if vmaxvq_u32(dup) != 0 {
            for e in chunk {
                one(cells, sensor, p, base_us, e);
            }
            continue;
        }
        let all_inside = vminvq_u32(inside) == u32::MAX;
        // Lanes outside the sensor read cell 0 (and are never written back).
        // SAFETY: `lanes` is 4 writable u32.
        #[allow(unsafe_code)]
        unsafe {
            vst1q_u32(lanes.as_mut_ptr(), vandq_u32(idx, inside));
        }
        // SAFETY: every index is a cell inside the sensor (y * w + x < w * h =
        // `cells.len()`) or 0; a `Cell` is 8 bytes (`repr(C)`: v, then t).
        #[allow(unsafe_code)]
        let q = lanes.map(|i| unsafe { *ptr.add(i as usize) });
        let c01 = vreinterpretq_u32_u64(vcombine_u64(vcreate_u64(q[0]), vcreate_u64(q[1])));
        let c23 = vreinterpretq_u32_u64(vcombine_u64(vcreate_u64(q[2]), vcreate_u64(q[3])));
        let v = vreinterpretq_f32_u32(vuzp1q_u32(c01, c23));
        let t_cell = vreinterpretq_s32_u32(vuzp2q_u32(c01, c23));
        let dt = vmaxq_s32(vsubq_s32(t, t_cell), vdupq_n_s32(0));
        let f = exp4(vdivq_f32(vnegq_f32(vcvtq_f32_s32(dt)), tau));
        let v = vaddq_f32(vmulq_f32(vsubq_f32(v, neutral), f), neutral);
        let off = vandq_u32(vceqq_u32(vandq_u32(pol, byte), zero), off_allowed);
        let v = vaddq_f32(v, vbslq_f32(off, minus, plus));
        // The scalar clamp, by comparisons: above max gives max, below min gives min.
        let v = vbslq_f32(vcgtq_f32(v, max), max, v);
        let v = vbslq_f32(vcltq_f32(v, min), min, v);
        let v = vreinterpretq_u32_f32(v);
        let t = vreinterpretq_u32_s32(t);
        let (q01, q23) = (
            vreinterpretq_u64_u32(vzip1q_u32(v, t)),
            vreinterpretq_u64_u32(vzip2q_u32(v, t)),
        );
        let out = [
            vgetq_lane_u64::<0>(q01),
            vgetq_lane_u64::<1>(q01),
            vgetq_lane_u64::<0>(q23),
            vgetq_lane_u64::<1>(q23),
        ];
        // SAFETY: `lanes` holds cells of `cells` (exclusively borrowed); only lanes inside
        // the sensor are written, and no two of them share a cell.
        #[allow(unsafe_code)]
        unsafe {
            if all_inside {
                for k in 0..4 {
                    *ptr.add(lanes[k] as usize) = out[k];
                }
            } else {
                // SAFETY: `inside_bits` is 4 writable u32.
                let mut inside_bits = [0u32; 4];
                vst1q_u32(inside_bits.as_mut_ptr(), inside);
                for k in 0..4 {
                    if inside_bits[k] != 0 {
                        *ptr.add(lanes[k] as usize) = out[k];
                    }
                }
            }
        }
    }
    chunks.len() * 4
}
