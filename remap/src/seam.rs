//! Two sources stitched into one output in a single pass (dual fisheye): each output pixel comes
//! from source 0, source 1, a feathered blend of both, or the border; per-source per-channel
//! gains are applied in the same pass, and the blended pixels' statistics (for estimating the
//! next gains) come out of it too.

use std::ops::Range;
use std::sync::{Mutex, PoisonError};

#[cfg(target_arch = "x86_64")]
use crate::kernels::Src;
use crate::lut::{BORDER, Entry, encode};
use crate::remapper::{Simd, row_dispatch, run_bands, validate_src};
use crate::seam_px::{GAIN_BITS, SeamStats, blend, scale};
use crate::{
    ArgumentError, DimensionError, RemapError, Remapper, SrcImage, WEIGHT_ONE, check_plane,
};

/// What a run of output pixels is made of.
const KIND_BORDER: u8 = 0;
const KIND_SRC0: u8 = 1;
const KIND_SRC1: u8 = 2;
const KIND_BLEND: u8 = 3;

/// Weights within this distance (in units of 1/`WEIGHT_ONE`) of 0 or 1 take one source alone.
const SNAP: u16 = WEIGHT_ONE / 1024;

/// Pixels of the second source sampled at once into a stack buffer.
const CHUNK: usize = 128;

/// One run of output pixels of one row.
#[derive(Debug, Clone, Copy)]
struct Run {
    start: u32,
    len: u32,
    kind: u8,
    /// Index of the run's first pixel in `second` / `weight0` (blend runs).
    offset: u32,
}

/// The table of a two-source stitch, built once from two float maps.
///
/// Memory: 8 bytes per output pixel (the entry of the source the pixel starts from), 10 bytes
/// per blended pixel (the second source's entry and source 0's weight), 16 bytes per run.
#[derive(Debug, Clone)]
pub struct SeamTable {
    out_width: usize,
    out_height: usize,
    src_width: usize,
    src_height: usize,
    primary: Vec<Entry>,
    second: Vec<Entry>,
    weight0: Vec<u16>,
    runs: Vec<Run>,
    /// Per row, the index of its first run (`out_height + 1` entries).
    row_runs: Vec<u32>,
}

impl SeamTable {
    /// Builds the table from the float maps of both sources (`out_width * out_height` entries
    /// each, NaN or outside the source where that source does not see; see [`crate::Lut`]) for
    /// sources of `src_width x src_height` (both the same size). Where both see, `weight0(i)`
    /// is source 0's weight at output pixel `i` (clamped to `0..=1`; within 1/1024 of 0 or 1
    /// one source is taken alone).
    pub fn from_maps(
        maps: [&[[f32; 2]]; 2],
        mut weight0: impl FnMut(usize) -> f32,
        out_width: usize,
        out_height: usize,
        src_width: usize,
        src_height: usize,
    ) -> Result<SeamTable, RemapError> {
        let expected = out_width
            .checked_mul(out_height)
            .ok_or(RemapError::Dimensions(DimensionError::OutputOverflow))?;
        for m in maps {
            if m.len() != expected {
                return Err(RemapError::MapSize {
                    got: m.len(),
                    expected,
                    width: out_width,
                    height: out_height,
                });
            }
        }
        if !(2..=65535).contains(&src_width) || !(2..=65535).contains(&src_height) {
            return Err(RemapError::Dimensions(DimensionError::SourceSize {
                width: src_width,
                height: src_height,
            }));
        }
        if expected >= u32::MAX as usize {
            return Err(RemapError::Dimensions(DimensionError::OutputTooLarge));
        }
        let mut primary = Vec::with_capacity(expected);
        let (mut second, mut w0s) = (Vec::new(), Vec::new());
        let mut runs = Vec::new();
        let mut row_runs = Vec::with_capacity(out_height + 1);
        for v in 0..out_height {
            row_runs.push(runs.len() as u32);
            let mut run: Option<Run> = None;
            for u in 0..out_width {
                let i = v * out_width + u;
                let [x0, y0] = maps[0][i];
                let [x1, y1] = maps[1][i];
                let e0 = encode(x0, y0, src_width, src_height);
                let e1 = encode(x1, y1, src_width, src_height);
                let kind = match (e0.xy != BORDER, e1.xy != BORDER) {
                    (false, false) => KIND_BORDER,
                    (true, false) => KIND_SRC0,
                    (false, true) => KIND_SRC1,
                    (true, true) => {
                        let w = weight0(i);
                        let w = if w.is_nan() { 0.5 } else { w.clamp(0.0, 1.0) };
                        let q = (f64::from(w) * f64::from(WEIGHT_ONE)).round() as u16;
                        if q >= WEIGHT_ONE - SNAP {
                            KIND_SRC0
                        } else if q <= SNAP {
                            KIND_SRC1
                        } else {
                            second.push(e1);
                            w0s.push(q);
                            KIND_BLEND
                        }
                    }
                };
                primary.push(match kind {
                    KIND_SRC0 | KIND_BLEND => e0,
                    KIND_SRC1 => e1,
                    _ => Entry { xy: BORDER, f: 0 },
                });
                match &mut run {
                    Some(r) if r.kind == kind => r.len += 1,
                    _ => {
                        if let Some(r) = run.take() {
                            runs.push(r);
                        }
                        run = Some(Run {
                            start: u as u32,
                            len: 1,
                            kind,
                            offset: if kind == KIND_BLEND {
                                (second.len() - 1) as u32
                            } else {
                                0
                            },
                        });
                    }
                }
            }
            if let Some(r) = run {
                runs.push(r);
            }
        }
        row_runs.push(runs.len() as u32);
        Ok(SeamTable {
            out_width,
            out_height,
            src_width,
            src_height,
            primary,
            second,
            weight0: w0s,
            runs,
            row_runs,
        })
    }

    /// Output width.
    pub fn out_width(&self) -> usize {
        self.out_width
    }

    /// Output height.
    pub fn out_height(&self) -> usize {
        self.out_height
    }

    /// Output pixels blended from both sources.
    pub fn blended_pixels(&self) -> usize {
        self.second.len()
    }

    /// Which source output pixel `(x, y)` comes from: `Some(0)`, `Some(1)`, `Some(2)` for a
    /// blend of both, `None` for the border (or out of range).
    pub fn source_of(&self, x: usize, y: usize) -> Option<u8> {
        if x >= self.out_width || y >= self.out_height {
            return None;
        }
        let runs = &self.runs[self.row_runs[y] as usize..self.row_runs[y + 1] as usize];
        let r = runs
            .iter()
            .find(|r| (r.start as usize..(r.start + r.len) as usize).contains(&x))?;
        match r.kind {
            KIND_SRC0 => Some(0),
            KIND_SRC1 => Some(1),
            KIND_BLEND => Some(2),
            _ => None,
        }
    }

    /// Bytes of table memory.
    pub fn memory_bytes(&self) -> usize {
        (self.primary.len() + self.second.len()) * std::mem::size_of::<Entry>()
            + self.weight0.len() * 2
            + self.runs.len() * std::mem::size_of::<Run>()
            + self.row_runs.len() * 4
    }
}

fn quantise_gains(g: &[[f32; 4]; 2], ch: usize) -> Result<[[u32; 4]; 2], RemapError> {
    let mut q = [[1u32 << GAIN_BITS; 4]; 2];
    for (qs, gs) in q.iter_mut().zip(g) {
        for (q, &f) in qs.iter_mut().zip(gs).take(ch) {
            if !(0.0..16.0).contains(&f) {
                return Err(RemapError::Argument(ArgumentError::Gain(f)));
            }
            *q = (f64::from(f) * f64::from(1u32 << GAIN_BITS)).round() as u32;
        }
    }
    Ok(q)
}

impl Remapper {
    /// Stitches `srcs[0]` and `srcs[1]` (the same format and size, which the table was built
    /// for; they may be the same image) through `table` into `out` (`out_stride` bytes per
    /// row), every output byte of the table's rectangle written. Pixels of one source are
    /// scaled by that source's `gains[source][channel]` (`0.0..16.0`, quantised to 1/4096);
    /// blended pixels are `(w0 g0 a + (1 - w0) g1 b)` in fixed point (`w0` with 15 bits, `a`,
    /// `b` the sources' bilinear samples rounded to 8 bits). Returns the statistics of the
    /// blended pixels before gains. All in the worker bands, one pass; never allocates.
    pub fn remap_seam(
        &mut self,
        table: &SeamTable,
        srcs: [&SrcImage<'_>; 2],
        gains: &[[f32; 4]; 2],
        out: &mut [u8],
        out_stride: usize,
    ) -> Result<SeamStats, RemapError> {
        if srcs[0].format() != srcs[1].format() {
            return Err(RemapError::Argument(ArgumentError::SourceFormats));
        }
        let mut ks = [None, None];
        for (k, s) in ks.iter_mut().zip(srcs) {
            if s.width() != table.src_width || s.height() != table.src_height {
                return Err(RemapError::SourceSize {
                    got_w: s.width(),
                    got_h: s.height(),
                    lut_w: table.src_width,
                    lut_h: table.src_height,
                });
            }
            *k = Some(validate_src(table.src_width, table.src_height, s)?);
        }
        let [Some(k0), Some(k1)] = ks else {
            return Err(RemapError::Argument(ArgumentError::MissingSource));
        };
        let (ow, oh) = (table.out_width, table.out_height);
        let ch = srcs[0].format().output_bytes_per_pixel();
        check_plane("output", out, ow * ch, oh, out_stride)?;
        let gq = quantise_gains(gains, ch)?;
        if ow == 0 || oh == 0 {
            return Ok(SeamStats::default());
        }
        let one = 1u32 << GAIN_BITS;
        let unit = [
            gq[0][..ch].iter().all(|&g| g == one),
            gq[1][..ch].iter().all(|&g| g == one),
        ];
        let border = self.opts.border;
        let coeffs = self.coeffs;
        let simd = self.simd;
        // Both sources NV12 and AVX-512 kernels in use: the fused kernels (gains and blend in
        // the sampling registers, no second pass over the row).
        #[cfg(target_arch = "x86_64")]
        let fused = match (k0, k1) {
            (
                Src::Nv12 {
                    y,
                    ys,
                    uv,
                    uvs,
                    cw,
                    ch,
                },
                Src::Nv12 {
                    y: y1,
                    ys: ys1,
                    uv: uv1,
                    uvs: uvs1,
                    cw: cw1,
                    ch: ch1,
                },
            ) if matches!(simd, Simd::Avx512 | Simd::Avx2) => {
                let a = crate::simd::Nv12 {
                    y,
                    ys,
                    uv,
                    uvs,
                    cw,
                    ch,
                };
                let b = crate::simd::Nv12 {
                    y: y1,
                    ys: ys1,
                    uv: uv1,
                    uvs: uvs1,
                    cw: cw1,
                    ch: ch1,
                };
                use crate::{avx2_nv12 as v2, avx512_nv12 as v4};
                // AVX-512 (`wide`) where the remapper uses it and the sources fit, else AVX2.
                let wide = simd == Simd::Avx512 && v4::available() && v4::fits(&a) && v4::fits(&b);
                let narrow = v2::available() && v2::fits(&a) && v2::fits(&b);
                (wide || narrow).then_some((wide, [a, b]))
            }
            _ => None,
        };
        // Both sources NV12 and NEON kernels in use: the fused NEON kernels.
        #[cfg(target_arch = "aarch64")]
        let fused_neon = match (crate::neon_nv12::nv12(&k0), crate::neon_nv12::nv12(&k1)) {
            (Some(a), Some(b)) if simd == Simd::Neon => Some([a, b]),
            _ => None,
        };
        let total = Mutex::new(SeamStats::default());
        let band = |rows: Range<usize>, band: &mut [u8]| {
            let mut stats = SeamStats::default();
            let mut scratch = [0u8; CHUNK * 4];
            for (i, r) in rows.enumerate() {
                let row = &mut band[i * out_stride..i * out_stride + ow * ch];
                let runs = &table.runs[table.row_runs[r] as usize..table.row_runs[r + 1] as usize];
                let entries = &table.primary[r * ow..(r + 1) * ow];
                for run in runs {
                    let (s, n) = (run.start as usize, run.len as usize);
                    let o = &mut row[s * ch..];
                    #[cfg(target_arch = "x86_64")]
                    if let Some((wide, nv)) = &fused {
                        let o = &mut o[..n * 3];
                        match run.kind {
                            KIND_SRC0 | KIND_SRC1 => {
                                let l = usize::from(run.kind == KIND_SRC1);
                                let g = (!unit[l]).then_some(&gq[l]);
                                let e = &entries[s..s + n];
                                if *wide {
                                    crate::avx512_nv12::row_single(
                                        e, &nv[l], &coeffs, g, o, &border,
                                    );
                                } else {
                                    crate::avx2_nv12::row_single(e, &nv[l], &coeffs, g, o, &border);
                                }
                                continue;
                            }
                            KIND_BLEND => {
                                let off = run.offset as usize;
                                let blend_row = if *wide {
                                    crate::avx512_nv12::row_blend
                                } else {
                                    crate::avx2_nv12::row_blend
                                };
                                blend_row(
                                    &entries[s..s + n],
                                    &table.second[off..off + n],
                                    &table.weight0[off..off + n],
                                    off,
                                    [&nv[0], &nv[1]],
                                    &coeffs,
                                    &gq,
                                    o,
                                    &border,
                                    &mut stats,
                                );
                                continue;
                            }
                            _ => {}
                        }
                    }
                    #[cfg(target_arch = "aarch64")]
                    if let Some(nv) = &fused_neon {
                        let o = &mut o[..n * 3];
                        match run.kind {
                            KIND_SRC0 | KIND_SRC1 => {
                                let l = usize::from(run.kind == KIND_SRC1);
                                let g = (!unit[l]).then_some(&gq[l]);
                                let e = &entries[s..s + n];
                                crate::neon_nv12::row_single(e, &nv[l], &coeffs, g, o, &border);
                                continue;
                            }
                            KIND_BLEND => {
                                let off = run.offset as usize;
                                crate::neon_nv12::row_blend(
                                    &entries[s..s + n],
                                    &table.second[off..off + n],
                                    &table.weight0[off..off + n],
                                    off,
                                    [&nv[0], &nv[1]],
                                    &coeffs,
                                    &gq,
                                    o,
                                    &border,
                                    &mut stats,
                                );
                                continue;
                            }
                            _ => {}
                        }
                    }
                    match run.kind {
                        KIND_SRC0 | KIND_SRC1 => {
                            let l = usize::from(run.kind == KIND_SRC1);
                            let k = if l == 0 { &k0 } else { &k1 };
                            row_dispatch(k, simd, &coeffs, &entries[s..s + n], o, &border);
                            if !unit[l] {
                                scale(&mut o[..n * ch], &gq[l], ch);
                            }
                        }
                        KIND_BLEND => {
                            row_dispatch(&k0, simd, &coeffs, &entries[s..s + n], o, &border);
                            let off = run.offset as usize;
                            for c0 in (0..n).step_by(CHUNK) {
                                let m = CHUNK.min(n - c0);
                                let b = &mut scratch[..m * ch];
                                let e = &table.second[off + c0..off + c0 + m];
                                row_dispatch(&k1, simd, &coeffs, e, b, &border);
                                let ws = &table.weight0[off + c0..off + c0 + m];
                                let a = &mut o[c0 * ch..(c0 + m) * ch];
                                blend(a, b, ws, &gq, ch, off + c0, &mut stats);
                            }
                        }
                        _ => {
                            for px in o[..n * ch].chunks_exact_mut(ch) {
                                px.copy_from_slice(&border[..ch]);
                            }
                        }
                    }
                }
            }
            total
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .add(&stats);
        };
        run_bands(
            self.pool.as_ref(),
            self.opts.threads,
            oh,
            out_stride,
            out,
            &band,
        );
        Ok(total.into_inner().unwrap_or_else(PoisonError::into_inner))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly")]
mod tests {
    use super::*;
    use crate::seam_px::STATS_EVERY;
    use crate::{Lut, PixelFormat, RemapOptions};

    fn image(w: usize, h: usize, seed: usize) -> Vec<u8> {
        (0..w * h * 3)
            .map(|i| ((i * 7 + seed * 31) % 241 + 8) as u8)
            .collect()
    }

    /// Source 0 sees the left 60 % of the output, source 1 the right 60 %: a 20 % blend band.
    fn maps(ow: usize, oh: usize, sw: usize, sh: usize) -> [Vec<[f32; 2]>; 2] {
        let m = |lo: f64, hi: f64| -> Vec<[f32; 2]> {
            (0..ow * oh)
                .map(|i| {
                    let (u, v) = ((i % ow) as f64 / ow as f64, (i / ow) as f64);
                    if u < lo || u >= hi || v < 1.0 {
                        [f32::NAN; 2]
                    } else {
                        [
                            (u * (sw - 1) as f64 * 0.9 + 0.3) as f32,
                            (v / oh as f64 * (sh - 1) as f64 * 0.8 + 0.7) as f32,
                        ]
                    }
                })
                .collect()
        };
        [m(0.0, 0.6), m(0.4, 1.0)]
    }

    #[test]
    fn blend_gives_the_formulas_bits_and_samples_every_4th_pixel() {
        let mut seed = 0x9E37_79B9_u32;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        };
        for ch in [1usize, 3, 4] {
            for n in [0usize, 1, 15, 16, 17, 47, 48, 100, 128] {
                let a0: Vec<u8> = (0..n * ch).map(|_| next() as u8).collect();
                let b: Vec<u8> = (0..n * ch).map(|_| next() as u8).collect();
                let ws: Vec<u16> = (0..n)
                    .map(|_| (next() % (u32::from(WEIGHT_ONE) + 1)) as u16)
                    .collect();
                let g = [
                    core::array::from_fn(|_| 2048 + next() % 6000),
                    core::array::from_fn(|_| 2048 + next() % 6000),
                ];
                let mut a = a0.clone();
                let mut stats = SeamStats::default();
                blend(&mut a, &b, &ws, &g, ch, 3, &mut stats);
                let one = u32::from(WEIGHT_ONE);
                let r = 1u32 << (GAIN_BITS - 1);
                let mut want_stats = SeamStats::default();
                for j in 0..n {
                    let w = u32::from(ws[j]);
                    let (pa, pb) = (&a0[j * ch..(j + 1) * ch], &b[j * ch..(j + 1) * ch]);
                    if (3 + j).is_multiple_of(STATS_EVERY)
                        && pa.iter().chain(pb).all(|&v| (8..=247).contains(&v))
                    {
                        for c in 0..ch {
                            want_stats.sums[0][c] += u64::from(pa[c]);
                            want_stats.sums[1][c] += u64::from(pb[c]);
                        }
                        want_stats.count += 1;
                    }
                    for c in 0..ch {
                        let ka = (w * g[0][c] + r) >> GAIN_BITS;
                        let kb = ((one - w) * g[1][c] + r) >> GAIN_BITS;
                        let v = (u32::from(pa[c]) * ka + u32::from(pb[c]) * kb + (1 << 14)) >> 15;
                        assert_eq!(a[j * ch + c], v.min(255) as u8, "ch {ch} n {n} px {j}");
                    }
                }
                assert_eq!(stats.count, want_stats.count);
                assert_eq!(stats.sums, want_stats.sums);
            }
        }
    }

    /// Maps for NV12 tests: a smooth warp with rows reaching the bottom and right edges of the
    /// source (the kernels' fallback at the end of the luma plane), a blend band of
    /// irregular width (runs of every length, including tails of 1 to 15 pixels).
    fn nv12_maps(ow: usize, oh: usize, sw: usize, sh: usize) -> [Vec<[f32; 2]>; 2] {
        let m = |lens: usize| -> Vec<[f32; 2]> {
            (0..ow * oh)
                .map(|i| {
                    let (u, v) = (i % ow, i / ow);
                    let lo = 0.35 + 0.1 * ((v * 7 % 13) as f64 / 13.0);
                    let t = u as f64 / ow as f64;
                    let seen = if lens == 0 { t < lo + 0.2 } else { t >= lo };
                    if !seen || (u + v) % 97 == 5 {
                        return [f32::NAN; 2];
                    }
                    let x = t * (sw as f64 - 0.4) + 0.3 * (v as f64 * 0.37).sin() - 0.5;
                    let y = v as f64 / (oh - 1) as f64 * (sh as f64 - 0.3) - 0.5
                        + 0.2 * (u as f64 * 0.11 + lens as f64).cos();
                    [x as f32, y as f32]
                })
                .collect()
        };
        [m(0), m(1)]
    }

    #[test]
    fn nv12_kernels_agree_bit_for_bit() {
        let (ow, oh, sw, sh) = (333, 48, 96, 64);
        let [m0, m1] = nv12_maps(ow, oh, sw, sh);
        let w0 = |i: usize| ((i % ow) as f32 / ow as f32 * -3.0 + 1.8).clamp(0.0, 1.0);
        let t = SeamTable::from_maps([&m0, &m1], w0, ow, oh, sw, sh).unwrap();
        assert!(t.blended_pixels() > 1000);
        let mut seed = 0x2545_f491_u32;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        };
        // Tight planes (no padding past the last row): the last luma row is the fallback.
        let frame = |next: &mut dyn FnMut() -> u32| -> Vec<u8> {
            (0..sw * sh * 3 / 2).map(|_| (next() % 256) as u8).collect()
        };
        let (f0, f1) = (frame(&mut next), frame(&mut next));
        let s0 = SrcImage::nv12_contiguous(&f0, sw, sh, sw).unwrap();
        let s1 = SrcImage::nv12_contiguous(&f1, sw, sh, sw).unwrap();
        let gains_set = [
            [[1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0]],
            [[1.1, 0.9, 1.3, 1.0], [0.8, 1.25, 15.99, 1.0]],
            [[1.0, 1.0, 1.0, 1.0], [0.5, 2.0, 1.0, 1.0]],
        ];
        for gains in gains_set {
            for threads in [1, 3] {
                let mut results = Vec::new();
                for kernels in 0..3 {
                    let mut r = Remapper::new(RemapOptions {
                        threads,
                        simd: kernels != 0,
                        border: [9, 200, 31, 255],
                        ..RemapOptions::default()
                    })
                    .unwrap();
                    if kernels == 1 {
                        r.set_max_level(panoptes_simd::Level::Avx2);
                    }
                    let mut out = vec![7u8; ow * oh * 3 + 5];
                    let stats = r
                        .remap_seam(&t, [&s0, &s1], &gains, &mut out, ow * 3)
                        .unwrap();
                    assert_eq!(&out[ow * oh * 3..], &[7; 5], "wrote past the output");
                    assert!(stats.count > 0);
                    results.push((r.simd_kernels(), out, stats));
                }
                #[cfg(target_arch = "x86_64")]
                if crate::avx512_nv12::available() {
                    assert_eq!(results[2].0, "avx512");
                }
                let (k, out, stats) = &results[0];
                for (k2, out2, stats2) in &results[1..] {
                    for (i, (a, b)) in out.iter().zip(out2).enumerate() {
                        assert_eq!(a, b, "{k} vs {k2}: byte {i} (px {}, {gains:?})", i / 3);
                    }
                    assert_eq!(stats, stats2, "{k} vs {k2} statistics");
                }
            }
        }
    }

    #[test]
    fn matches_separate_remaps_and_blends() {
        let (ow, oh, sw, sh) = (300, 40, 120, 80);
        let [m0, m1] = maps(ow, oh, sw, sh);
        let w0 = |i: usize| (((0.6 - (i % ow) as f64 / ow as f64) / 0.2) as f32).clamp(0.0, 1.0);
        let t = SeamTable::from_maps([&m0, &m1], w0, ow, oh, sw, sh).unwrap();
        assert!(t.blended_pixels() > 0);
        let (i0, i1) = (image(sw, sh, 1), image(sw, sh, 2));
        let s0 = SrcImage::packed(PixelFormat::Rgb8, &i0, sw, sh, sw * 3).unwrap();
        let s1 = SrcImage::packed(PixelFormat::Rgb8, &i1, sw, sh, sw * 3).unwrap();
        let gains = [[1.1, 0.9, 1.0, 1.0], [0.8, 1.25, 1.0, 1.0]];
        // Reference: two plain remaps, then the blend in f64.
        let mut plain = Remapper::new(RemapOptions::default()).unwrap();
        let (mut a, mut b) = (vec![0u8; ow * oh * 3], vec![0u8; ow * oh * 3]);
        plain
            .remap(
                &Lut::from_map(&m0, ow, oh, sw, sh).unwrap(),
                &s0,
                &mut a,
                ow * 3,
            )
            .unwrap();
        plain
            .remap(
                &Lut::from_map(&m1, ow, oh, sw, sh).unwrap(),
                &s1,
                &mut b,
                ow * 3,
            )
            .unwrap();
        for threads in [1, 3] {
            for simd in [false, true] {
                let mut r = Remapper::new(RemapOptions {
                    threads,
                    simd,
                    ..RemapOptions::default()
                })
                .unwrap();
                let mut out = vec![7u8; ow * oh * 3 + 5];
                let stats = r
                    .remap_seam(&t, [&s0, &s1], &gains, &mut out, ow * 3)
                    .unwrap();
                assert_eq!(&out[ow * oh * 3..], &[7; 5], "wrote past the output");
                let mut expect = SeamStats::default();
                let mut blended = 0;
                for i in 0..ow * oh {
                    let src = t.source_of(i % ow, i / ow);
                    for c in 0..3 {
                        let (va, vb) = (f64::from(a[i * 3 + c]), f64::from(b[i * 3 + c]));
                        let e = match src {
                            None => 0.0,
                            Some(0) => va * f64::from(gains[0][c]),
                            Some(1) => vb * f64::from(gains[1][c]),
                            _ => {
                                let w = f64::from(w0(i));
                                w * va * f64::from(gains[0][c])
                                    + (1.0 - w) * vb * f64::from(gains[1][c])
                            }
                        }
                        .min(255.0);
                        let got = f64::from(out[i * 3 + c]);
                        assert!(
                            (got - e).abs() <= 1.0,
                            "pixel {i} channel {c}: {got} vs {e}"
                        );
                    }
                    if src == Some(2) {
                        if blended % STATS_EVERY == 0 {
                            let (pa, pb) = (&a[i * 3..i * 3 + 3], &b[i * 3..i * 3 + 3]);
                            if pa.iter().chain(pb).all(|&v| (8..=247).contains(&v)) {
                                for c in 0..3 {
                                    expect.sums[0][c] += u64::from(pa[c]);
                                    expect.sums[1][c] += u64::from(pb[c]);
                                }
                                expect.count += 1;
                            }
                        }
                        blended += 1;
                    }
                }
                assert_eq!(blended, t.blended_pixels());
                assert_eq!(stats, expect);
            }
        }
        // Sources of another size or format are refused.
        let small = SrcImage::packed(PixelFormat::Rgb8, &i0, sw - 1, sh, sw * 3).unwrap();
        let mut r = Remapper::new(RemapOptions::default()).unwrap();
        let mut out = vec![0u8; ow * oh * 3];
        assert!(
            r.remap_seam(&t, [&s0, &small], &gains, &mut out, ow * 3)
                .is_err()
        );
        let gray = SrcImage::packed(PixelFormat::Gray8, &i0, sw, sh, sw).unwrap();
        assert!(
            r.remap_seam(&t, [&s0, &gray], &gains, &mut out, ow * 3)
                .is_err()
        );
        assert!(
            r.remap_seam(&t, [&s0, &s1], &[[16.0; 4]; 2], &mut out, ow * 3)
                .is_err()
        );
    }
}
