//! AVX2 kernels for packed rows (GRAY8, RGB8, RGBA8): eight output pixels per iteration,
//! bit-identical to [`crate::kernels::row_packed`] (and so to the AVX-512 kernels).
//!
//! Per group of 8 pixels:
//! * the 8 LUT entries (two 256-bit loads) are split into `xy` and `f` lanes (`vshufps`, lane
//!   order 0 1 4 5 | 2 3 6 7, kept until the store); border entries become a mask and read at
//!   offset 0; source offsets `y0 * stride + x0 * C` per 32-bit lane;
//! * GRAY8: per pixel the 2 bytes at the top-left neighbour and the 2 below (scalar loads
//!   into one 32-bit lane), `vpshufb` into 16-bit pairs, `vpmaddwd` with `(W - fx, fx)`, the Q7 rounding
//!   shift, the top and bottom results merged into pairs `(top, bot)` (`vpblendw`) and a
//!   second `vpmaddwd` with `(W - fy, fy)`;
//! * RGB8/RGBA8: per pixel the 8 source bytes at the top-left neighbour and the 8 bytes one
//!   row below, two 8-byte loads into one 128-bit lane (faster than 64-bit gathers here);
//!   `vpshufb` spreads them into 16-bit pairs per channel, the weights of the lane's pixel are
//!   broadcast (`vpermd`), and the same two `vpmaddwd` passes run on all four channels at once;
//! * the results are packed to bytes (`vpackusdw`, `vpackuswb`), put back in pixel order
//!   (`vpermd`), border pixels take the border colour, RGB8 is compacted to 3 bytes a pixel.
//!
//! Exactly `entries.len() * C` bytes are written.

use std::arch::x86_64::*;

use crate::kernels::{prefetch, px_packed};
use crate::lut::{BORDER, Entry, ONE};

/// Pixels per iteration.
pub(crate) const LANES: usize = 8;
/// Entries of the prefetch row looked at per group (as in the AVX-512 kernel).
const PREFETCH_STEP: usize = 4;

/// One output row (or segment of one) of GRAY8 (`C = 1`), RGB8 (`C = 3`) or RGBA8 (`C = 4`).
/// Writes exactly `entries.len() * C` bytes at the start of `out`.
///
/// `ahead` are the entries whose source neighbourhoods to prefetch meanwhile (see
/// `avx512::row_packed_avx512`): while pixels `i .. i + 8` are computed, those of
/// `ahead[i .. i + 8]` (every 4th) are prefetched; `&[]` prefetches nothing.
///
/// Safe wrapper: falls back to the scalar row when the CPU lacks AVX2 or the source is too
/// small or too large for 32-bit gather offsets.
#[allow(unsafe_code)]
pub(crate) fn row_packed_avx2<const C: usize>(
    entries: &[Entry],
    ahead: &[Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    assert!(C == 1 || C == 3 || C == 4);
    assert!(out.len() >= entries.len() * C);
    if !crate::simd::available() || src.len() < stride + 8 || src.len() > i32::MAX as usize {
        crate::kernels::row_packed::<C>(entries, src, stride, out, border);
        return;
    }
    // SAFETY: the CPU has AVX2 (checked above); `stride + 8 <= src.len() <= i32::MAX` (checked
    // above); `out` holds `entries.len() * C` bytes (asserted above). Every gather offset is
    // checked against the source length inside.
    unsafe { row_avx2::<C>(entries, ahead, src, stride, out, border) }
}

/// `vpshufb` indices of two pixels (one per 128-bit lane: 8 top bytes, 8 bottom bytes) into
/// 16-bit pairs `(left, right)` per channel, top (`bottom = false`) or bottom row.
const fn pair_index(channels: usize, bottom: bool) -> [u8; 32] {
    let mut idx = [0x80u8; 32];
    let base = if bottom { 8 } else { 0 };
    let mut lane = 0;
    while lane < 2 {
        let mut c = 0;
        while c < channels {
            idx[16 * lane + 4 * c] = (base + c) as u8;
            idx[16 * lane + 4 * c + 2] = (base + channels + c) as u8;
            c += 1;
        }
        lane += 1;
    }
    idx
}

/// `vpshufb` indices compacting 4 pixels of 4 bytes per 128-bit lane into 12 bytes of RGB.
const fn rgb_compact_index() -> [u8; 32] {
    let mut idx = [0x80u8; 32];
    let mut lane = 0;
    while lane < 2 {
        let mut j = 0;
        while j < 12 {
            idx[16 * lane + j] = (4 * (j / 3) + j % 3) as u8;
            j += 1;
        }
        lane += 1;
    }
    idx
}

/// Loads 32 bytes from an array.
#[allow(unsafe_code)]
#[target_feature(enable = "avx2")]
#[inline]
fn load32(a: &[u8; 32]) -> __m256i {
    // SAFETY: `a` is 32 readable bytes; unaligned load.
    unsafe { _mm256_loadu_si256(a.as_ptr() as *const __m256i) }
}

/// # Safety
/// The CPU must support AVX2, `stride + 8 <= src.len() <= i32::MAX` and
/// `out.len() >= entries.len() * C`.
#[allow(unsafe_code)]
#[target_feature(enable = "avx2")]
unsafe fn row_avx2<const C: usize>(
    entries: &[Entry],
    ahead: &[Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    let n = entries.len();
    let len = src.len();
    // Gathers read 4 (GRAY8) or 8 bytes at `off` and `off + stride`: every lane needs
    // off <= limit.
    let read = if C == 1 { 4 } else { 8 };
    let limit = _mm256_set1_epi32((len - stride - read) as i32);
    let stride_v = _mm256_set1_epi32(stride as i32);
    let one = _mm256_set1_epi32(ONE as i32);
    let lo16 = _mm256_set1_epi32(0xffff);
    let hi16 = _mm256_set1_epi32(!0xffff);
    let round7 = _mm256_set1_epi32(64);
    let round21 = _mm256_set1_epi32(1 << 20);
    let all_border = _mm256_set1_epi32(BORDER as i32);
    let shuf_top = load32(&const { pair_index(C, false) });
    let shuf_bot = load32(&const { pair_index(C, true) });
    let compact3 = load32(&const { rgb_compact_index() });
    // Lane order 0 1 4 5 | 2 3 6 7 (vshufps) back to pixel order.
    let to_pixels = _mm256_setr_epi32(0, 1, 4, 5, 2, 3, 6, 7);
    // Lanes p0 p2 p4 p6 | p1 p3 p5 p7 (after the packs) back to pixel order.
    let packed_to_pixels = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
    // The weights of pixels (0, 1), (2, 3), (4, 5), (6, 7) broadcast over one lane each.
    let bcast = [
        _mm256_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1),
        _mm256_setr_epi32(4, 4, 4, 4, 5, 5, 5, 5),
        _mm256_setr_epi32(2, 2, 2, 2, 3, 3, 3, 3),
        _mm256_setr_epi32(6, 6, 6, 6, 7, 7, 7, 7),
    ];
    let gray_top = _mm256_setr_epi8(
        0, -128, 1, -128, 4, -128, 5, -128, 8, -128, 9, -128, 12, -128, 13, -128, 0, -128, 1, -128,
        4, -128, 5, -128, 8, -128, 9, -128, 12, -128, 13, -128,
    );
    let gray_bot = _mm256_setr_epi8(
        2, -128, 3, -128, 6, -128, 7, -128, 10, -128, 11, -128, 14, -128, 15, -128, 2, -128, 3,
        -128, 6, -128, 7, -128, 10, -128, 11, -128, 14, -128, 15, -128,
    );
    let border_px = if C == 1 {
        _mm256_set1_epi32(i32::from(border[0]))
    } else {
        _mm256_set1_epi32(i32::from_le_bytes(*border))
    };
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
        // SAFETY: entries i .. i + 8 exist (loop condition); Entry is 8 bytes (repr(C)), so the
        // two unaligned 32-byte loads are in bounds.
        let (e0, e1) = unsafe {
            (
                _mm256_loadu_si256(ep.add(i) as *const __m256i),
                _mm256_loadu_si256(ep.add(i + 4) as *const __m256i),
            )
        };
        // Lanes 0 1 4 5 | 2 3 6 7.
        let xy = _mm256_castps_si256(_mm256_shuffle_ps::<0b10_00_10_00>(
            _mm256_castsi256_ps(e0),
            _mm256_castsi256_ps(e1),
        ));
        let f = _mm256_castps_si256(_mm256_shuffle_ps::<0b11_01_11_01>(
            _mm256_castsi256_ps(e0),
            _mm256_castsi256_ps(e1),
        ));
        let bm = _mm256_cmpeq_epi32(xy, all_border);
        if _mm256_movemask_epi8(bm) == -1 {
            let px = _mm256_permutevar8x32_epi32(border_px, to_pixels);
            // SAFETY: pixels i .. i + 8 are inside `out` (out.len() >= n * C).
            unsafe { store::<C>(op.add(i * C), px, compact3) };
            i += LANES;
            continue;
        }
        let x0 = _mm256_and_si256(xy, lo16);
        let y0 = _mm256_srli_epi32::<16>(xy);
        let xc = match C {
            1 => x0,
            3 => _mm256_add_epi32(x0, _mm256_slli_epi32::<1>(x0)),
            _ => _mm256_slli_epi32::<2>(x0),
        };
        // Border lanes read at offset 0 (inside the source: stride + 8 <= len).
        let off = _mm256_andnot_si256(bm, _mm256_add_epi32(_mm256_mullo_epi32(y0, stride_v), xc));
        if _mm256_movemask_epi8(_mm256_cmpgt_epi32(off, limit)) != 0 {
            // The bottom-right corner of an unpadded source: the wide reads would pass the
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
        let wx = _mm256_or_si256(
            _mm256_sub_epi32(one, _mm256_and_si256(f, lo16)),
            _mm256_slli_epi32::<16>(f),
        );
        let wy = _mm256_or_si256(
            _mm256_sub_epi32(one, _mm256_srli_epi32::<16>(f)),
            _mm256_and_si256(f, hi16),
        );
        // Bilinear of 16-bit pairs (top, bottom rows) with weight pairs wx, wy: the packed
        // kernels' formula, one result per 32-bit lane.
        let bil = |lr_top: __m256i, lr_bot: __m256i, wx: __m256i, wy: __m256i| {
            let top =
                _mm256_srli_epi32::<7>(_mm256_add_epi32(_mm256_madd_epi16(lr_top, wx), round7));
            // ((bot + 64) >> 7) << 16 as the high half of (bot + 64) << 9.
            let bot =
                _mm256_slli_epi32::<9>(_mm256_add_epi32(_mm256_madd_epi16(lr_bot, wx), round7));
            let pair = _mm256_blend_epi16::<0b1010_1010>(top, bot);
            _mm256_srli_epi32::<21>(_mm256_add_epi32(_mm256_madd_epi16(pair, wy), round21))
        };
        let px = if C == 1 {
            // Per lane the 2 bytes at off and the 2 at off + stride as `top | bottom << 16`,
            // by scalar loads (faster than gathers on the CPUs measured).
            let mut offs = [0u32; 8];
            let mut tb = [0u32; 8];
            // SAFETY: `offs` and `tb` are 32 bytes each; every lane has off <= len - stride - 4
            // (checked above), so the 2-byte reads at off and off + stride are inside `src`.
            let l = unsafe {
                _mm256_storeu_si256(offs.as_mut_ptr() as *mut __m256i, off);
                for (t, &o) in tb.iter_mut().zip(&offs) {
                    let p = sp.add(o as usize);
                    let top = (p as *const u16).read_unaligned();
                    let bot = (p.add(stride) as *const u16).read_unaligned();
                    *t = u32::from(top) | u32::from(bot) << 16;
                }
                _mm256_loadu_si256(tb.as_ptr() as *const __m256i)
            };
            let v = bil(
                _mm256_shuffle_epi8(l, gray_top),
                _mm256_shuffle_epi8(l, gray_bot),
                wx,
                wy,
            );
            let v = _mm256_blendv_epi8(v, border_px, bm);
            _mm256_permutevar8x32_epi32(v, to_pixels)
        } else {
            // The source offsets of the 8 pixels, to scalar registers: 8-byte loads into
            // the lanes measured faster than 64-bit gathers (which the AVX-512 kernel uses).
            let mut offs = [0u32; 8];
            // SAFETY: `offs` is 32 writable bytes; unaligned store.
            unsafe { _mm256_storeu_si256(offs.as_mut_ptr() as *mut __m256i, off) };
            let mut r = [_mm256_setzero_si256(); 4];
            for k in 0..4 {
                // Lanes of pixels 2k and 2k + 1 in the lane order 0 1 4 5 | 2 3 6 7.
                let (da, db) = [(0, 1), (4, 5), (2, 3), (6, 7)][k];
                let (oa, ob) = (offs[da] as usize, offs[db] as usize);
                // SAFETY: every lane has off <= len - stride - 8 (checked above), so the
                // 8-byte reads at off and off + stride are inside `src`.
                let g = unsafe {
                    let a = _mm_castpd_si128(_mm_loadh_pd(
                        _mm_castsi128_pd(_mm_loadl_epi64(sp.add(oa) as *const __m128i)),
                        sp.add(oa + stride) as *const f64,
                    ));
                    let b = _mm_castpd_si128(_mm_loadh_pd(
                        _mm_castsi128_pd(_mm_loadl_epi64(sp.add(ob) as *const __m128i)),
                        sp.add(ob + stride) as *const f64,
                    ));
                    _mm256_inserti128_si256::<1>(_mm256_castsi128_si256(a), b)
                };
                let wxk = _mm256_permutevar8x32_epi32(wx, bcast[k]);
                let wyk = _mm256_permutevar8x32_epi32(wy, bcast[k]);
                r[k] = bil(
                    _mm256_shuffle_epi8(g, shuf_top),
                    _mm256_shuffle_epi8(g, shuf_bot),
                    wxk,
                    wyk,
                );
            }
            // Lanes: (p0 p2 p4 p6 | p1 p3 p5 p7), 4 bytes per pixel.
            let p = _mm256_packus_epi16(
                _mm256_packus_epi32(r[0], r[1]),
                _mm256_packus_epi32(r[2], r[3]),
            );
            let p = _mm256_permutevar8x32_epi32(p, packed_to_pixels);
            let bm = _mm256_permutevar8x32_epi32(bm, to_pixels);
            _mm256_blendv_epi8(p, border_px, bm)
        };
        // SAFETY: pixels i .. i + 8 are inside `out` (out.len() >= n * C).
        unsafe { store::<C>(op.add(i * C), px, compact3) };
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

/// Stores 8 pixels in pixel order (one 32-bit lane each, `R | G << 8 | B << 16 | A << 24`;
/// GRAY8 as the whole lane, `<= 255`): `8 * C` bytes at `dst`.
///
/// # Safety
/// `dst` must be valid for `8 * C` bytes of writes; AVX2.
#[allow(unsafe_code)]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn store<const C: usize>(dst: *mut u8, px: __m256i, compact3: __m256i) {
    // SAFETY: the caller guarantees 8 * C writable bytes at dst; the stores are unaligned and
    // write exactly 8 * C bytes.
    unsafe {
        match C {
            1 => {
                let w = _mm256_packus_epi32(px, px);
                let b = _mm256_packus_epi16(w, w);
                let v =
                    _mm_unpacklo_epi32(_mm256_castsi256_si128(b), _mm256_extracti128_si256::<1>(b));
                _mm_storel_epi64(dst as *mut __m128i, v);
            }
            3 => {
                let c = _mm256_shuffle_epi8(px, compact3);
                _mm_storeu_si128(dst as *mut __m128i, _mm256_castsi256_si128(c));
                let hi = _mm256_extracti128_si256::<1>(c);
                // Bytes 12 .. 24: 8 then 4 (no write past the 24 bytes of these pixels).
                _mm_storel_epi64(dst.add(12) as *mut __m128i, hi);
                (dst.add(20) as *mut i32).write_unaligned(_mm_extract_epi32::<2>(hi));
            }
            _ => _mm256_storeu_si256(dst as *mut __m256i, px),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::avx512::tests::{Rng, entries};
    use crate::kernels::row_packed;

    /// The AVX2 rows against the scalar rows on random entries (NaN, out of range, edges,
    /// the bottom-right corner of an unpadded source, long border runs), in segments of every
    /// length 0..=40 and longer ones, into buffers of exactly the segment's bytes plus guard
    /// bytes that must stay untouched.
    fn check<const C: usize>(seed: u64, w: usize, h: usize, pad: usize, n: usize) {
        let mut rng = Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
        let stride = w * C + pad;
        let src: Vec<u8> = (0..(h - 1) * stride + w * C)
            .map(|_| (rng.next() >> 56) as u8)
            .collect();
        let es = entries(&mut rng, n, w, h);
        let border = [7, 99, 201, 33];
        let mut want = vec![0u8; n * C];
        row_packed::<C>(&es, &src, stride, &mut want, &border);
        let (mut s, mut len) = (0, 0);
        while s < n {
            let e = (s + len).min(n);
            for ahead in [&[][..], &es[e..]] {
                let mut got = vec![0xA5u8; (e - s) * C + 8];
                row_packed_avx2::<C>(&es[s..e], ahead, &src, stride, &mut got, &border);
                assert_eq!(
                    &got[..(e - s) * C],
                    &want[s * C..e * C],
                    "C={C} {w}x{h} pad {pad} segment {s}..{e}"
                );
                assert!(
                    got[(e - s) * C..].iter().all(|&b| b == 0xA5),
                    "wrote past the segment"
                );
            }
            s = e;
            len = if len >= 40 { 300 } else { len + 1 };
        }
    }

    #[test]
    fn avx2_rows_equal_scalar_rows() {
        if !crate::simd::available() {
            eprintln!("no AVX2 on this CPU: only the fallback is checked");
        }
        for (seed, w, h, pad) in [
            (11, 37, 23, 0),
            (12, 2, 2, 0),
            (13, 130, 71, 5),
            (14, 3, 64, 1),
        ] {
            check::<1>(seed, w, h, pad, 3000);
            check::<3>(seed, w, h, pad, 3000);
            check::<4>(seed, w, h, pad, 3000);
        }
        check::<1>(15, 3840, 1920, 0, 100_000);
        check::<3>(16, 3840, 1920, 0, 200_000);
        check::<4>(17, 1000, 700, 4, 100_000);
    }
}
