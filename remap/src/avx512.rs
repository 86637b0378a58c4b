//! AVX-512 kernels for packed rows (GRAY8, RGB8, RGBA8): sixteen output pixels per iteration,
//! bit-identical to [`crate::kernels::row_packed`] (and so to the AVX2 kernels).
//!
//! Needs AVX-512 F, BW, VBMI (byte permutes) and VNNI (`vpdpwssd`: multiply-add plus the
//! rounding constant in one instruction), checked at run time (Ice Lake and later).
//!
//! Per group of 16 pixels:
//! * the 16 LUT entries (two 512-bit loads) are split into `xy` and `f` lanes (`vpermt2d`);
//!   border entries become a mask; source offsets `y0 * stride + x0 * C` per 32-bit lane;
//! * four 64-bit gathers (8 lanes each) load the 8 source bytes at the top-left neighbour and the
//!   8 bytes one row below, for all 16 pixels (the 2x2 neighbourhood of C <= 4 channels fits);
//! * per channel, one `vpermt2b` (zero-masked) spreads the left and right samples of the 16
//!   pixels into 16-bit pairs, one per 32-bit lane, so the weights `(W - fx, fx)` and
//!   `(W - fy, fy)` are one 32-bit lane per pixel and `vpdpwssd` does each bilinear pass;
//! * the channels are merged into 32-bit pixels, border lanes take the border colour, and
//!   `vpermb` packs the 3 bytes per pixel of RGB8 (one 48-byte masked store).

use std::arch::x86_64::*;

use crate::kernels::{prefetch, px_packed};
use crate::lut::{BORDER, Entry, ONE};

/// Pixels per iteration.
pub(crate) const LANES: usize = 16;
/// Entries of the prefetch row looked at per group (every 4th pixel: neighbours on a row are a
/// few bytes apart, so every 4th one still touches every cache line of a smooth map).
const PREFETCH_STEP: usize = 4;

/// Whether the running CPU has the AVX-512 subsets these kernels (and the NV12 ones of
/// `avx512_nv12`) use: x86-64-v4 plus VBMI and VNNI (the SIMD switch's cap is applied by
/// the caller).
pub(crate) fn available() -> bool {
    panoptes_simd::Level::Avx512.on_cpu()
        && panoptes_simd::x86_has("avx512vbmi")
        && panoptes_simd::x86_has("avx512vnni")
}

/// `vpermt2b` indices of channel `c` of `C`: 32-bit lane `p` gets the bytes `8p + c` (left
/// sample) and `8p + C + c` (right sample) of the two gathered registers (pixels 0-7, 8-15) in
/// its bytes 0 and 2 (bytes 1 and 3 are zeroed by the mask).
const fn channel_index(c: usize, channels: usize) -> [u8; 64] {
    let mut idx = [0u8; 64];
    let mut p = 0;
    while p < LANES {
        idx[4 * p] = (8 * p + c) as u8;
        idx[4 * p + 2] = (8 * p + channels + c) as u8;
        p += 1;
    }
    idx
}

/// `vpermb` indices packing 16 pixels of 4 bytes into 48 bytes of RGB.
pub(crate) const fn rgb_pack_index() -> [u8; 64] {
    let mut idx = [0u8; 64];
    let mut j = 0;
    while j < 3 * LANES {
        idx[j] = (4 * (j / 3) + j % 3) as u8;
        j += 1;
    }
    idx
}

/// One output row (or segment of one) of GRAY8 (`C = 1`), RGB8 (`C = 3`) or RGBA8 (`C = 4`).
/// Writes exactly `entries.len() * C` bytes at the start of `out`.
///
/// `ahead` are the entries whose source neighbourhoods to prefetch meanwhile: while pixels
/// `i .. i + 16` are computed, those of `ahead[i .. i + 16]` (every 4th) are prefetched. The
/// remapper passes the same columns of a row two rows below (whose new source lines are then
/// in cache when that row comes), or the same row further on; `&[]` prefetches nothing.
///
/// Safe wrapper: falls back to the scalar row when the CPU lacks AVX-512 or the source is too
/// small or too large for 32-bit gather offsets.
#[allow(unsafe_code)]
pub(crate) fn row_packed_avx512<const C: usize>(
    entries: &[Entry],
    ahead: &[Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    assert!(C == 1 || C == 3 || C == 4);
    assert!(out.len() >= entries.len() * C);
    if !available() || src.len() < stride + 8 || src.len() > i32::MAX as usize {
        crate::kernels::row_packed::<C>(entries, src, stride, out, border);
        return;
    }
    // SAFETY: the CPU has AVX-512 F/BW/VBMI/VNNI (checked above); `stride + 8 <= src.len() <=
    // i32::MAX` (checked above); `out` holds `entries.len() * C` bytes (asserted above). Every
    // gather offset is checked against the source length inside.
    unsafe { row_avx512::<C>(entries, ahead, src, stride, out, border) }
}

/// Loads 64 bytes from an array.
#[allow(unsafe_code)]
#[target_feature(enable = "avx512f")]
#[inline]
fn load64(a: &[u8; 64]) -> __m512i {
    // SAFETY: `a` is 64 readable bytes; unaligned load.
    unsafe { _mm512_loadu_si512(a.as_ptr() as *const _) }
}

/// # Safety
/// The CPU must support AVX-512 F/BW/VBMI/VNNI, `stride + 8 <= src.len() <= i32::MAX` and
/// `out.len() >= entries.len() * C`.
#[allow(unsafe_code)]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi,avx512vnni")]
unsafe fn row_avx512<const C: usize>(
    entries: &[Entry],
    ahead: &[Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    let n = entries.len();
    let len = src.len();
    // Gathers read 8 bytes at `off` and `off + stride`: every lane needs off <= limit.
    let limit = _mm512_set1_epi32((len - stride - 8) as i32);
    let stride_v = _mm512_set1_epi32(stride as i32);
    let one = _mm512_set1_epi32(ONE as i32);
    let lo16 = _mm512_set1_epi32(0xffff);
    let hi16 = _mm512_set1_epi32(!0xffff);
    let round7 = _mm512_set1_epi32(64);
    let round21 = _mm512_set1_epi32(1 << 20);
    let idx_xy = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
    let idx_f = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
    let ch_idx = [
        load64(&const { channel_index(0, C) }),
        load64(&const { channel_index(1, C) }),
        load64(&const { channel_index(2, C) }),
        load64(&const { channel_index(3, C) }),
    ];
    let pack3 = load64(&const { rgb_pack_index() });
    const EVEN_BYTES: __mmask64 = 0x5555_5555_5555_5555;
    let border_px = _mm512_set1_epi32(i32::from_le_bytes(*border));
    let sp = src.as_ptr();
    let ep = entries.as_ptr();
    let op = out.as_mut_ptr();
    let mut i = 0;
    while i + LANES <= n {
        if let Some(pf) = ahead.get(i..i + LANES) {
            for &e in pf.iter().step_by(PREFETCH_STEP) {
                if e.xy != BORDER {
                    let off = e.y0() * stride + e.x0() * C;
                    prefetch(src, off);
                    prefetch(src, off + stride);
                }
            }
        }
        // SAFETY: entries i .. i + 16 exist (loop condition); Entry is 8 bytes (repr(C)), so the
        // two unaligned 64-byte loads are in bounds.
        let (e0, e1) = unsafe {
            (
                _mm512_loadu_si512(ep.add(i) as *const _),
                _mm512_loadu_si512(ep.add(i + 8) as *const _),
            )
        };
        let xy = _mm512_permutex2var_epi32(e0, idx_xy, e1);
        let f = _mm512_permutex2var_epi32(e0, idx_f, e1);
        let bm: __mmask16 = _mm512_cmpeq_epi32_mask(xy, _mm512_set1_epi32(BORDER as i32));
        let out_ptr = op.wrapping_add(i * C);
        if bm == 0xffff {
            // SAFETY: pixels i .. i + 16 are inside `out` (out.len() >= n * C).
            unsafe { store::<C>(out_ptr, border_px, pack3) };
            i += LANES;
            continue;
        }
        let x0 = _mm512_and_si512(xy, lo16);
        let y0 = _mm512_srli_epi32::<16>(xy);
        let xc = match C {
            1 => x0,
            3 => _mm512_add_epi32(x0, _mm512_slli_epi32::<1>(x0)),
            _ => _mm512_slli_epi32::<2>(x0),
        };
        // Border lanes read at offset 0 (masked off in the gathers anyway).
        let off = _mm512_maskz_add_epi32(!bm, _mm512_mullo_epi32(y0, stride_v), xc);
        if _mm512_cmpgt_epu32_mask(off, limit) != 0 {
            // The bottom-right corner of an unpadded source: the 8-byte reads would pass the
            // end. Rare; the scalar kernel reads exactly the 2x2 neighbourhood.
            for k in i..i + LANES {
                px_packed::<C>(
                    entries[k],
                    src,
                    stride,
                    &mut out[k * C..(k + 1) * C],
                    border,
                );
            }
            i += LANES;
            continue;
        }
        let offb = _mm512_add_epi32(off, stride_v);
        let inside = !bm;
        let (m_lo, m_hi) = (inside as __mmask8, (inside >> 8) as __mmask8);
        let zero = _mm512_setzero_si512();
        // SAFETY: every unmasked lane has off <= len - stride - 8 (checked above), so the
        // 8-byte reads at off and off + stride are inside `src`; masked lanes read nothing.
        let (t0, t1, b0, b1) = unsafe {
            (
                _mm512_mask_i32gather_epi64::<1>(
                    zero,
                    m_lo,
                    _mm512_castsi512_si256(off),
                    sp as *const _,
                ),
                _mm512_mask_i32gather_epi64::<1>(
                    zero,
                    m_hi,
                    _mm512_extracti64x4_epi64::<1>(off),
                    sp as *const _,
                ),
                _mm512_mask_i32gather_epi64::<1>(
                    zero,
                    m_lo,
                    _mm512_castsi512_si256(offb),
                    sp as *const _,
                ),
                _mm512_mask_i32gather_epi64::<1>(
                    zero,
                    m_hi,
                    _mm512_extracti64x4_epi64::<1>(offb),
                    sp as *const _,
                ),
            )
        };
        let wx = _mm512_or_si512(
            _mm512_sub_epi32(one, _mm512_and_si512(f, lo16)),
            _mm512_slli_epi32::<16>(f),
        );
        let wy = _mm512_or_si512(
            _mm512_sub_epi32(one, _mm512_srli_epi32::<16>(f)),
            _mm512_and_si512(f, hi16),
        );
        let mut px = zero;
        for (c, idx) in ch_idx.iter().enumerate().take(C) {
            // vpdpwssd: rounding constant + the pair products (exact, no saturation).
            let lr_top = _mm512_maskz_permutex2var_epi8(EVEN_BYTES, t0, *idx, t1);
            let lr_bot = _mm512_maskz_permutex2var_epi8(EVEN_BYTES, b0, *idx, b1);
            let top = _mm512_srli_epi32::<7>(_mm512_dpwssd_epi32(round7, lr_top, wx));
            // ((bot + 64) >> 7) << 16 without the second shift: (bot + 64) << 9, high half.
            let bot = _mm512_slli_epi32::<9>(_mm512_dpwssd_epi32(round7, lr_bot, wx));
            // top | (bot & hi16)
            let pair = _mm512_ternarylogic_epi32::<0xEA>(bot, hi16, top);
            let v = _mm512_srli_epi32::<21>(_mm512_dpwssd_epi32(round21, pair, wy));
            px = match c {
                0 => v,
                1 => _mm512_or_si512(px, _mm512_slli_epi32::<8>(v)),
                2 => _mm512_or_si512(px, _mm512_slli_epi32::<16>(v)),
                _ => _mm512_or_si512(px, _mm512_slli_epi32::<24>(v)),
            };
        }
        let px = _mm512_mask_mov_epi32(px, bm, border_px);
        // SAFETY: pixels i .. i + 16 are inside `out` (out.len() >= n * C).
        unsafe { store::<C>(out_ptr, px, pack3) };
        i += LANES;
    }
    while i < n {
        px_packed::<C>(
            entries[i],
            src,
            stride,
            &mut out[i * C..(i + 1) * C],
            border,
        );
        i += 1;
    }
}

/// Stores 16 pixels held as one 32-bit lane each (`R | G << 8 | B << 16 | A << 24`, GRAY in the
/// low byte): `16 * C` bytes at `dst`.
///
/// # Safety
/// `dst` must be valid for `16 * C` bytes of writes; AVX-512 F/BW/VBMI/VNNI.
#[allow(unsafe_code)]
#[target_feature(enable = "avx512f,avx512bw,avx512vbmi")]
#[inline]
unsafe fn store<const C: usize>(dst: *mut u8, px: __m512i, pack3: __m512i) {
    // SAFETY: the caller guarantees 16 * C writable bytes at dst; stores are unaligned and
    // (for RGB8) masked to 48 bytes.
    unsafe {
        match C {
            1 => _mm_storeu_si128(dst as *mut __m128i, _mm512_cvtepi32_epi8(px)),
            3 => _mm512_mask_storeu_epi8(
                dst as *mut _,
                (1u64 << 48) - 1,
                _mm512_permutexvar_epi8(pack3, px),
            ),
            _ => _mm512_storeu_si512(dst as *mut _, px),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::kernels::row_packed;
    use crate::lut::encode;

    pub(crate) struct Rng(pub(crate) u64);
    impl Rng {
        pub(crate) fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        pub(crate) fn f(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Random entries: inside, on the edges (incl. the bottom-right corner), outside, NaN, and
    /// runs of border entries longer than a group.
    pub(crate) fn entries(rng: &mut Rng, n: usize, w: usize, h: usize) -> Vec<Entry> {
        let mut v = Vec::with_capacity(n);
        while v.len() < n {
            let r = rng.f();
            let (x, y) = if r < 0.03 {
                (f32::NAN, 0.0)
            } else if r < 0.06 {
                (w as f32 - 0.5, h as f32 - 0.5)
            } else if r < 0.08 {
                (w as f32 - 1.0, (rng.f() * h as f64) as f32)
            } else if r < 0.1 {
                ((rng.f() * w as f64) as f32, h as f32 - 1.0)
            } else if r < 0.11 {
                for _ in 0..40 {
                    v.push(encode(-3.0, 1.0, w, h));
                }
                continue;
            } else {
                (
                    (rng.f() * (w as f64 + 2.0) - 1.5) as f32,
                    (rng.f() * (h as f64 + 2.0) - 1.5) as f32,
                )
            };
            v.push(encode(x, y, w, h));
        }
        v.truncate(n);
        v
    }

    fn check<const C: usize>(seed: u64, w: usize, h: usize, pad: usize, n: usize) {
        let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
        let stride = w * C + pad;
        // Exactly the validated minimum length: the last row has no padding.
        let src: Vec<u8> = (0..(h - 1) * stride + w * C)
            .map(|_| (rng.next() >> 56) as u8)
            .collect();
        let es = entries(&mut rng, n, w, h);
        let border = [7, 99, 201, 33];
        let mut want = vec![0u8; n * C];
        row_packed::<C>(&es, &src, stride, &mut want, &border);
        // Segments of every length up to 40 and a long one, at shifting starts.
        let mut s = 0;
        let mut len = 0;
        while s < n {
            let e = (s + len).min(n);
            let mut got = vec![0xA5u8; (e - s) * C + 8];
            row_packed_avx512::<C>(&es[s..e], &es[s..e], &src, stride, &mut got, &border);
            assert_eq!(
                &got[..(e - s) * C],
                &want[s * C..e * C],
                "C={C} {w}x{h} pad {pad} segment {s}..{e}"
            );
            assert!(
                got[(e - s) * C..].iter().all(|&b| b == 0xA5),
                "wrote past the segment"
            );
            {
                let mut got2 = vec![0u8; (e - s) * C + 8];
                crate::avx2::row_packed_avx2::<C>(&es[s..e], &[], &src, stride, &mut got2, &border);
                assert_eq!(&got2[..(e - s) * C], &want[s * C..e * C], "AVX2 differs");
            }
            s = e;
            len = if len >= 40 { 300 } else { len + 1 };
        }
    }

    #[test]
    fn avx512_rows_equal_scalar_rows() {
        if !available() {
            eprintln!("no AVX-512 F/BW/VBMI/VNNI on this CPU: only the fallback is checked");
        }
        for (seed, w, h, pad) in [(1, 37, 23, 0), (2, 2, 2, 0), (3, 130, 71, 5), (4, 3, 64, 1)] {
            check::<1>(seed, w, h, pad, 3000);
            check::<3>(seed, w, h, pad, 3000);
            check::<4>(seed, w, h, pad, 3000);
        }
        // A big source: offsets beyond 16 bits, many groups without a fallback.
        check::<3>(5, 3840, 1920, 0, 200_000);
        check::<4>(6, 1000, 700, 4, 100_000);
    }
}
