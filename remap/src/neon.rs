//! aarch64 NEON kernels of the packed formats (GRAY8, RGB8, RGBA8), bit-identical to
//! [`crate::kernels::row_packed`]. NEON (Advanced SIMD) is baseline on aarch64: no detection.
//!
//! The arithmetic is the scalar kernel's, in 16- and 32-bit lanes:
//! * horizontal pass `(a (W - fx) + b fx + 64) >> 7`: `umull` + `umlal` of 16-bit lanes into
//!   32 bits, then `rshrn #7` (rounding shift and narrow: the same integer, computed without
//!   overflow);
//! * vertical pass `(top (W - fy) + bot fy + 2^20) >> 21`: `umull` + `umlal`, `urshr #21`.
//!
//! RGB8 and RGBA8 compute one pixel per iteration, its channels in the lanes (the left and
//! right neighbours come from one 8-byte load per source row). GRAY8 computes four pixels per
//! iteration, one per lane (a 2-byte load per pixel and source row, de-interleaved by `uzp`).
//! Border entries take the border colour. All loads are bounds-checked slices (an 8-byte load
//! that would pass the end of the source reads only the bytes the scalar kernel reads).

use std::arch::aarch64::*;

use crate::kernels::{PREFETCH_AHEAD, px_packed};
use crate::lut::{BORDER, Entry, ONE};

/// Hints the cache to fetch the 2x2 neighbourhood rows of `entries[i]` (if any, not border)
/// for a plane of `bpp` bytes per pixel (`prfm`; no effect on results).
#[inline(always)]
pub(crate) fn prefetch_entry(entries: &[Entry], i: usize, plane: &[u8], stride: usize, bpp: usize) {
    if let Some(&e) = entries.get(i)
        && e.xy != BORDER
    {
        let p = plane.as_ptr().wrapping_add(e.y0() * stride + e.x0() * bpp);
        panoptes_simd::prefetch_l1(p);
        panoptes_simd::prefetch_l1(p.wrapping_add(stride));
    }
}

/// The 8 bytes at `src[off..]` as a little-endian `u64`; near the end of `src` only the `need`
/// bytes the pixel uses are read (the others are zero).
#[inline(always)]
fn load8(src: &[u8], off: usize, need: usize) -> u64 {
    match src.get(off..off + 8) {
        Some(b) => u64::from_le_bytes(b.try_into().unwrap_or([0; 8])),
        None => {
            let mut b = [0u8; 8];
            b[..need].copy_from_slice(&src[off..off + need]);
            u64::from_le_bytes(b)
        }
    }
}

/// The low four bytes of `v` widened to 16-bit lanes.
#[target_feature(enable = "neon")]
#[inline]
fn widen4(v: u64) -> uint16x4_t {
    vget_low_u16(vmovl_u8(vcreate_u8(v)))
}

/// Q7 horizontal pass of four lanes: `(a (W - fx) + b fx + 64) >> 7`.
#[target_feature(enable = "neon")]
#[inline]
fn lerp_q7(a: uint16x4_t, b: uint16x4_t, wx: uint16x4_t, fx: uint16x4_t) -> uint16x4_t {
    vrshrn_n_u32::<7>(vmlal_u16(vmull_u16(a, wx), b, fx))
}

/// Vertical pass and final rounding of four lanes: `(top (W - fy) + bot fy + 2^20) >> 21`.
#[target_feature(enable = "neon")]
#[inline]
fn vert8(top: uint16x4_t, bot: uint16x4_t, wy: uint16x4_t, fy: uint16x4_t) -> uint32x4_t {
    vrshrq_n_u32::<21>(vmlal_u16(vmull_u16(top, wy), bot, fy))
}

/// The low byte of each 32-bit lane of `v` (values `<= 255`), as one `u32`.
#[target_feature(enable = "neon")]
#[inline]
fn bytes4(v: uint32x4_t) -> u32 {
    let n = vmovn_u32(v);
    vget_lane_u32::<0>(vreinterpret_u32_u8(vmovn_u16(vcombine_u16(n, n))))
}

/// One output row (or segment) of a packed format with `C` channels (1, 3 or 4);
/// `out.len() >= entries.len() * C`. Writes exactly `entries.len() * C` bytes.
pub(crate) fn row_packed_neon<const C: usize>(
    entries: &[Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    assert!(C == 1 || C == 3 || C == 4);
    assert!(out.len() >= entries.len() * C);
    // SAFETY: NEON (Advanced SIMD) is part of ARMv8-A and enabled in every aarch64 Rust
    // target; the kernels index their slices with bounds checks.
    #[allow(unsafe_code)]
    unsafe {
        if C == 1 {
            row_gray(entries, src, stride, out, border[0]);
        } else {
            row_pixels::<C>(entries, src, stride, out, border);
        }
    }
}

/// RGB8 / RGBA8: one pixel per iteration, channels in lanes.
#[target_feature(enable = "neon")]
#[inline]
fn row_pixels<const C: usize>(
    entries: &[Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    for (i, (&e, o)) in entries.iter().zip(out.chunks_exact_mut(C)).enumerate() {
        prefetch_entry(entries, i + PREFETCH_AHEAD, src, stride, C);
        if e.xy == BORDER {
            o.copy_from_slice(&border[..C]);
            continue;
        }
        let off = e.y0() * stride + e.x0() * C;
        let top = load8(src, off, 2 * C);
        let bot = load8(src, off + stride, 2 * C);
        let (fx, fy) = (e.fx(), e.fy());
        let wx = vdup_n_u16((ONE - fx) as u16);
        let fxv = vdup_n_u16(fx as u16);
        let wy = vdup_n_u16((ONE - fy) as u16);
        let fyv = vdup_n_u16(fy as u16);
        let t = lerp_q7(widen4(top), widen4(top >> (8 * C)), wx, fxv);
        let b = lerp_q7(widen4(bot), widen4(bot >> (8 * C)), wx, fxv);
        let px = bytes4(vert8(t, b, wy, fyv)).to_le_bytes();
        o.copy_from_slice(&px[..C]);
    }
}

/// GRAY8: four pixels per iteration, one per lane; the tail (fewer than four) scalar.
#[target_feature(enable = "neon")]
#[inline]
fn row_gray(entries: &[Entry], src: &[u8], stride: usize, out: &mut [u8], border: u8) {
    let n = entries.len();
    let pair = |off: usize| u64::from(u16::from_le_bytes([src[off], src[off + 1]]));
    let one = vdup_n_u16(ONE as u16);
    let mut i = 0;
    while i + 4 <= n {
        prefetch_entry(entries, i + PREFETCH_AHEAD, src, stride, 1);
        prefetch_entry(entries, i + PREFETCH_AHEAD + 2, src, stride, 1);
        // Per lane: the (left, right) byte pairs of both rows and the fractions; border lanes
        // read the first pixels (inside every source, at least 2x2) and are replaced.
        let (mut top, mut bot) = (0u64, 0u64);
        let mut f = [0u64; 2];
        let mut bmask = 0u32;
        for (k, e) in entries[i..i + 4].iter().enumerate() {
            let (off, fr) = if e.xy == BORDER {
                bmask |= 0xff << (8 * k);
                (0, 0)
            } else {
                (e.y0() * stride + e.x0(), e.f)
            };
            top |= pair(off) << (16 * k);
            bot |= pair(off + stride) << (16 * k);
            f[k / 2] |= u64::from(fr) << (32 * (k & 1));
        }
        // [fx0 fy0 fx1 fy1 fx2 fy2 fx3 fy3] -> fx lanes, fy lanes.
        let fv = vcombine_u16(vcreate_u16(f[0]), vcreate_u16(f[1]));
        let fx = vget_low_u16(vuzp1q_u16(fv, fv));
        let fy = vget_low_u16(vuzp2q_u16(fv, fv));
        let (wx, wy) = (vsub_u16(one, fx), vsub_u16(one, fy));
        // [a0 b0 a1 b1 ...] -> left lanes, right lanes.
        let (t, b) = (vcreate_u8(top), vcreate_u8(bot));
        let left = |v: uint8x8_t| vget_low_u16(vmovl_u8(vuzp1_u8(v, v)));
        let right = |v: uint8x8_t| vget_low_u16(vmovl_u8(vuzp2_u8(v, v)));
        let ht = lerp_q7(left(t), right(t), wx, fx);
        let hb = lerp_q7(left(b), right(b), wx, fx);
        let px = bytes4(vert8(ht, hb, wy, fy));
        let px = (px & !bmask) | ((u32::from(border) * 0x0101_0101) & bmask);
        out[i..i + 4].copy_from_slice(&px.to_le_bytes());
        i += 4;
    }
    let b4 = [border; 4];
    for (e, o) in entries[i..].iter().zip(out[i..n].chunks_exact_mut(1)) {
        px_packed::<1>(*e, src, stride, o, &b4);
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::kernels::row_packed;
    use crate::lut::encode;

    /// A xorshift generator.
    pub(crate) struct Rng(pub(crate) u64);

    impl Rng {
        pub(crate) fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        pub(crate) fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
    }

    /// Random entries for a `w x h` source: inside, NaN, out of range, the outer half-pixel,
    /// edges and corners (where the neighbourhood is `x0 = w - 2, fx = 1`), exact integers.
    pub(crate) fn entries(rng: &mut Rng, n: usize, w: usize, h: usize) -> Vec<Entry> {
        let (wf, hf) = (w as f32, h as f32);
        (0..n)
            .map(|_| {
                let u = |r: &mut Rng, m: f32| (r.below(1 << 20) as f32 / (1 << 20) as f32) * m;
                let (x, y) = match rng.below(12) {
                    0 => (f32::NAN, u(rng, hf)),
                    1 => (u(rng, wf), f32::NAN),
                    2 => (-0.5 - u(rng, 3.0), u(rng, hf)),
                    3 => (u(rng, wf), hf - 0.5 + 1e-3 + u(rng, 2.0)),
                    4 => (-0.5, -0.5),
                    5 => (wf - 0.5, hf - 0.5),
                    6 => (wf - 1.0, u(rng, hf - 1.0)),
                    7 => (u(rng, wf - 1.0), hf - 1.0),
                    8 => (rng.below(w as u64) as f32, rng.below(h as u64) as f32),
                    9 => (wf - 0.5 - u(rng, 0.7), hf - 0.5 - u(rng, 0.7)),
                    _ => (u(rng, wf + 1.0) - 0.5, u(rng, hf + 1.0) - 0.5),
                };
                encode(x, y, w, h)
            })
            .collect()
    }

    #[test]
    fn packed_rows_match_scalar() {
        let mut rng = Rng(0x1234_5678_9abc_def1);
        let border = [3, 250, 77, 128];
        for &(w, h) in &[(2usize, 2usize), (3, 2), (5, 7), (37, 23)] {
            for c in [1usize, 3, 4] {
                // Tight rows (the last pixel of the last row ends the buffer) and padded ones.
                for pad in [0usize, 5] {
                    let stride = w * c + pad;
                    let len = (h - 1) * stride + w * c;
                    let src: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
                    for n in 0..=40 {
                        let e = entries(&mut rng, n, w, h);
                        let mut want = vec![0xa5u8; n * c + 7];
                        let mut got = want.clone();
                        match c {
                            1 => {
                                row_packed::<1>(&e, &src, stride, &mut want, &border);
                                row_packed_neon::<1>(&e, &src, stride, &mut got, &border);
                            }
                            3 => {
                                row_packed::<3>(&e, &src, stride, &mut want, &border);
                                row_packed_neon::<3>(&e, &src, stride, &mut got, &border);
                            }
                            _ => {
                                row_packed::<4>(&e, &src, stride, &mut want, &border);
                                row_packed_neon::<4>(&e, &src, stride, &mut got, &border);
                            }
                        }
                        assert_eq!(got, want, "{w}x{h} C={c} pad {pad} n {n}: {e:?}");
                    }
                }
            }
        }
    }
}
