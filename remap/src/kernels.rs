//! Portable scalar kernels. The SIMD kernels compute exactly the same integers.
//!
//! Bilinear arithmetic (all `u32`, `W = 2^14`, fractions `fx, fy` in `0..=W`):
//!
//! ```text
//! top = (a * (W - fx) + b * fx + 64) >> 7        // Q7, <= 255 * 128
//! bot = (c * (W - fx) + d * fx + 64) >> 7
//! u8  = (top * (W - fy) + bot * fy + 2^20) >> 21  // packed kernels
//! q7  = (top * (W - fy) + bot * fy + 2^13) >> 14  // YUV kernels and blending keep 7 bits
//! ```

use crate::lut::{BORDER, Entry, FRAC_BITS, ONE};
use crate::yuv::Coeffs;

#[inline(always)]
fn lerp_q7(a: u8, b: u8, fx: u32) -> u32 {
    (u32::from(a) * (ONE - fx) + u32::from(b) * fx + 64) >> 7
}

#[inline(always)]
fn vert(top: u32, bot: u32, fy: u32) -> u32 {
    top * (ONE - fy) + bot * fy
}

#[inline(always)]
pub(crate) fn bil8(a: u8, b: u8, c: u8, d: u8, fx: u32, fy: u32) -> u8 {
    ((vert(lerp_q7(a, b, fx), lerp_q7(c, d, fx), fy) + (1 << 20)) >> 21) as u8
}

#[inline(always)]
pub(crate) fn bil7(a: u8, b: u8, c: u8, d: u8, fx: u32, fy: u32) -> u32 {
    (vert(lerp_q7(a, b, fx), lerp_q7(c, d, fx), fy) + (1 << 13)) >> 14
}

/// Pixels ahead whose source neighbourhood is prefetched (the source reads of a remap follow
/// curves the hardware prefetcher cannot predict, so without this the kernels wait on misses).
pub(crate) const PREFETCH_AHEAD: usize = 32;

/// Hints the CPU to fetch the cache line at `base + off` into L1; never faults, no effect on
/// results.
#[inline(always)]
pub(crate) fn prefetch(base: &[u8], off: usize) {
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    // SAFETY: PREFETCHT0 is only a hint: it never faults and reads nothing architecturally, so
    // any address (even one outside `base`; `wrapping_add` keeps the pointer arithmetic
    // defined) is fine.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(base.as_ptr().wrapping_add(off) as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (base, off);
}

/// Prefetches the 2x2 neighbourhood rows of `entries[i]` (if any) for a plane with `bpp` bytes
/// per pixel.
#[inline(always)]
pub(crate) fn prefetch_entry(entries: &[Entry], i: usize, plane: &[u8], stride: usize, bpp: usize) {
    if let Some(&e) = entries.get(i)
        && e.xy != BORDER
    {
        let off = e.y0() * stride + e.x0() * bpp;
        prefetch(plane, off);
        prefetch(plane, off + stride);
    }
}

/// A validated source: plane slices and the geometry the kernels need.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Src<'a> {
    /// GRAY8 / RGB8 / RGBA8 with `C` channels.
    Packed {
        data: &'a [u8],
        stride: usize,
        channels: usize,
    },
    Yuyv {
        data: &'a [u8],
        stride: usize,
        /// Chroma samples per row (`width / 2`).
        cw: u32,
    },
    Nv12 {
        y: &'a [u8],
        ys: usize,
        uv: &'a [u8],
        uvs: usize,
        cw: u32,
        ch: u32,
    },
}

/// Packed bilinear of one pixel with `C` channels.
#[inline(always)]
pub(crate) fn px_packed<const C: usize>(
    e: Entry,
    src: &[u8],
    stride: usize,
    o: &mut [u8],
    border: &[u8; 4],
) {
    if e.xy == BORDER {
        o[..C].copy_from_slice(&border[..C]);
        return;
    }
    let off = e.y0() * stride + e.x0() * C;
    let (fx, fy) = (e.fx(), e.fy());
    let top = &src[off..off + 2 * C];
    let bot = &src[off + stride..off + stride + 2 * C];
    for c in 0..C {
        o[c] = bil8(top[c], top[C + c], bot[c], bot[C + c], fx, fy);
    }
}

/// One output row of a packed format (`out.len() >= entries.len() * C`).
pub(crate) fn row_packed<const C: usize>(
    entries: &[Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    for (i, (&e, o)) in entries.iter().zip(out.chunks_exact_mut(C)).enumerate() {
        prefetch_entry(entries, i + PREFETCH_AHEAD, src, stride, C);
        px_packed::<C>(e, src, stride, o, border);
    }
}

/// Chroma neighbour index and fraction on one axis, from a fixed-point chroma coordinate that
/// may lie outside `[0, n - 1]` (clamped: replicate), for `n >= 2` samples.
#[inline(always)]
fn chroma_axis(c: i32, n: u32) -> (usize, u32) {
    let c = c.clamp(0, ((n - 1) * ONE) as i32) as u32;
    let i = c >> FRAC_BITS;
    if i == n - 1 {
        (i as usize - 1, ONE)
    } else {
        (i as usize, c & (ONE - 1))
    }
}

/// Interpolated `[y, u, v]` in Q7 for one (non-border) entry of a YUYV source.
///
/// Chroma position: `cx = x / 2` (co-sited with even luma samples), same row as luma.
#[inline(always)]
pub(crate) fn yuv_q7_yuyv(e: Entry, data: &[u8], stride: usize, cw: u32) -> [u32; 3] {
    let (x0, y0, fx, fy) = (e.x0(), e.y0(), e.fx(), e.fy());
    let row = y0 * stride;
    let lo = row + 2 * x0;
    let top = &data[lo..lo + 3];
    let bot = &data[lo + stride..lo + stride + 3];
    let y = bil7(top[0], top[2], bot[0], bot[2], fx, fy);
    let xf = (x0 as u32) * ONE + fx;
    let (cx0, cfx) = chroma_axis((xf >> 1) as i32, cw);
    let co = row + 4 * cx0;
    let top = &data[co..co + 8];
    let bot = &data[co + stride..co + stride + 8];
    let u = bil7(top[1], top[5], bot[1], bot[5], cfx, fy);
    let v = bil7(top[3], top[7], bot[3], bot[7], cfx, fy);
    [y, u, v]
}

/// Interpolated `[y, u, v]` in Q7 for one (non-border) entry of an NV12 source.
///
/// Chroma position (siting "left"): `cx = x / 2`, `cy = (y - 0.5) / 2`, clamped to the chroma
/// plane, bilinear there.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn yuv_q7_nv12(
    e: Entry,
    yp: &[u8],
    ys: usize,
    uv: &[u8],
    uvs: usize,
    cw: u32,
    ch: u32,
) -> [u32; 3] {
    let (x0, y0, fx, fy) = (e.x0(), e.y0(), e.fx(), e.fy());
    let lo = y0 * ys + x0;
    let top = &yp[lo..lo + 2];
    let bot = &yp[lo + ys..lo + ys + 2];
    let y = bil7(top[0], top[1], bot[0], bot[1], fx, fy);
    let xf = (x0 as u32) * ONE + fx;
    let yf = (y0 as u32) * ONE + fy;
    let (cx0, cfx) = chroma_axis((xf >> 1) as i32, cw);
    let (cy0, cfy) = chroma_axis((yf as i32 - (ONE / 2) as i32) >> 1, ch);
    let co = cy0 * uvs + 2 * cx0;
    let top = &uv[co..co + 4];
    let bot = &uv[co + uvs..co + uvs + 4];
    let u = bil7(top[0], top[2], bot[0], bot[2], cfx, cfy);
    let v = bil7(top[1], top[3], bot[1], bot[3], cfx, cfy);
    [y, u, v]
}

/// One NV12 pixel to RGB8 (border entries get the border colour).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn px_nv12(
    e: Entry,
    yp: &[u8],
    ys: usize,
    uv: &[u8],
    uvs: usize,
    cw: u32,
    ch: u32,
    coeffs: &Coeffs,
    o: &mut [u8],
    border: &[u8; 4],
) {
    if e.xy == BORDER {
        o[..3].copy_from_slice(&border[..3]);
    } else {
        let [y, u, v] = yuv_q7_nv12(e, yp, ys, uv, uvs, cw, ch);
        o[..3].copy_from_slice(&coeffs.rgb8(y, u, v));
    }
}

/// Prefetches the luma and chroma rows of NV12 entry `i` (if any).
#[inline(always)]
pub(crate) fn prefetch_nv12(
    entries: &[Entry],
    i: usize,
    yp: &[u8],
    ys: usize,
    uv: &[u8],
    uvs: usize,
) {
    if let Some(&p) = entries.get(i)
        && p.xy != BORDER
    {
        let off = p.y0() * ys + p.x0();
        prefetch(yp, off);
        prefetch(yp, off + ys);
        let coff = (p.y0() / 2) * uvs + (p.x0() & !1);
        prefetch(uv, coff);
        prefetch(uv, coff + uvs);
    }
}

/// One output row of a YUYV or NV12 source converted to RGB8.
pub(crate) fn row_yuv(
    entries: &[Entry],
    src: &Src<'_>,
    coeffs: &Coeffs,
    out: &mut [u8],
    border: &[u8; 4],
) {
    match *src {
        Src::Yuyv { data, stride, cw } => {
            for (i, (&e, o)) in entries.iter().zip(out.chunks_exact_mut(3)).enumerate() {
                prefetch_entry(entries, i + PREFETCH_AHEAD, data, stride, 2);
                if e.xy == BORDER {
                    o.copy_from_slice(&border[..3]);
                } else {
                    let [y, u, v] = yuv_q7_yuyv(e, data, stride, cw);
                    o.copy_from_slice(&coeffs.rgb8(y, u, v));
                }
            }
        }
        Src::Nv12 {
            y,
            ys,
            uv,
            uvs,
            cw,
            ch,
        } => {
            for (i, (&e, o)) in entries.iter().zip(out.chunks_exact_mut(3)).enumerate() {
                prefetch_nv12(entries, i + PREFETCH_AHEAD, y, ys, uv, uvs);
                px_nv12(e, y, ys, uv, uvs, cw, ch, coeffs, o, border);
            }
        }
        Src::Packed { .. } => unreachable!("row_yuv called with a packed source"),
    }
}

/// Interpolated sample of one non-border entry with 7 fractional bits per output channel (RGB
/// for YUV sources). Returns the channel count.
#[inline(always)]
pub(crate) fn sample_q7(e: Entry, src: &Src<'_>, coeffs: &Coeffs, out: &mut [u32; 4]) -> usize {
    match *src {
        Src::Packed {
            data,
            stride,
            channels,
        } => {
            let off = e.y0() * stride + e.x0() * channels;
            let (fx, fy) = (e.fx(), e.fy());
            let top = &data[off..off + 2 * channels];
            let bot = &data[off + stride..off + stride + 2 * channels];
            for c in 0..channels {
                out[c] = bil7(top[c], top[channels + c], bot[c], bot[channels + c], fx, fy);
            }
            channels
        }
        Src::Yuyv { data, stride, cw } => {
            let [y, u, v] = yuv_q7_yuyv(e, data, stride, cw);
            let rgb = coeffs.rgb_q7(y, u, v);
            out[..3].copy_from_slice(&rgb);
            3
        }
        Src::Nv12 {
            y,
            ys,
            uv,
            uvs,
            cw,
            ch,
        } => {
            let [y, u, v] = yuv_q7_nv12(e, y, ys, uv, uvs, cw, ch);
            let rgb = coeffs.rgb_q7(y, u, v);
            out[..3].copy_from_slice(&rgb);
            3
        }
    }
}
