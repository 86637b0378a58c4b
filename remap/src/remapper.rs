//! The remap engine: options, persistent pool, band splitting, kernel dispatch.

use std::ops::Range;
use std::sync::{Mutex, PoisonError};

use crate::blend::BlendAccumulator;
use crate::kernels::{self, Src};
use crate::lut::{BORDER, Lut};
use crate::pool::Pool;
use crate::yuv::{Coeffs, YuvMatrix};
use crate::{
    ArgumentError, BufferProblem, DimensionError, PixelFormat, RemapError, SrcImage, check_plane,
};

/// Output tile height (rows) and width (pixels) of the remap traversal.
const TILE_ROWS: usize = 16;
const TILE_COLS: usize = 256;
/// Rows below the current one whose source neighbourhoods the AVX-512 packed path prefetches.
#[cfg(target_arch = "x86_64")]
const PREFETCH_ROWS: usize = 2;

/// Largest supported `threads` setting.
pub const MAX_THREADS: usize = 64;

/// Settings of a [`Remapper`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RemapOptions {
    /// Threads per remap call, including the calling thread (1 = single-threaded, no pool).
    /// The output rows are split into this many contiguous bands.
    pub threads: usize,
    /// Constant border colour, `[R, G, B, A]` (GRAY8 uses `border[0]`, RGB8 and the YUV
    /// formats the first three bytes).
    pub border: [u8; 4],
    /// Matrix of YUYV / NV12 sources.
    pub yuv: YuvMatrix,
    /// Use the SIMD kernels the CPU has and the SIMD switch (`PANOPTES_SIMD`, see
    /// `panoptes_simd`) allows, chosen when the remapper is created. `false` forces the
    /// portable scalar kernels (which produce identical bytes).
    pub simd: bool,
}

impl Default for RemapOptions {
    /// One thread, black border (alpha 255), BT.601, SIMD on.
    fn default() -> Self {
        RemapOptions {
            threads: 1,
            border: [0, 0, 0, 255],
            yuv: YuvMatrix::Bt601,
            simd: true,
        }
    }
}

/// Applies [`Lut`]s to images. Create once (it starts `threads - 1` persistent worker threads),
/// then call [`Remapper::remap`] per frame: no allocation, no thread spawn per call.
#[derive(Debug)]
pub struct Remapper {
    pub(crate) opts: RemapOptions,
    pub(crate) pool: Option<Pool>,
    pub(crate) coeffs: Coeffs,
    pub(crate) simd: Simd,
}

/// The kernel family a remap call uses (all produce identical bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(
    dead_code,
    reason = "each target architecture constructs only its own levels"
)]
pub(crate) enum Simd {
    /// Portable scalar kernels.
    Scalar,
    /// aarch64 NEON kernels (scalar until the NEON modules hook in).
    Neon,
    /// AVX2 kernels (packed GRAY8/RGB8/RGBA8, NV12, the fused NV12 seam); YUYV scalar.
    Avx2,
    /// AVX-512 (F, BW, VBMI, VNNI) for packed rows (GRAY8, RGB8, RGBA8) and the fused NV12
    /// seam, AVX2 for plain NV12 rows.
    Avx512,
}

impl Simd {
    /// The best kernels the SIMD switch (`panoptes_simd`) allows on this CPU, at most `max`;
    /// scalar when `simd` is false.
    pub(crate) fn select(simd: bool, max: panoptes_simd::Level) -> Simd {
        use panoptes_simd::{Level, allows};
        if !simd {
            return Simd::Scalar;
        }
        #[cfg(target_arch = "x86_64")]
        {
            if max >= Level::Avx512 && allows(Level::Avx512) && crate::avx512::available() {
                return Simd::Avx512;
            }
            if max >= Level::Avx2 && allows(Level::Avx2) {
                return Simd::Avx2;
            }
        }
        #[cfg(target_arch = "aarch64")]
        if max >= Level::Neon && allows(Level::Neon) {
            return Simd::Neon;
        }
        let _ = (max, allows);
        Simd::Scalar
    }

    /// The best kernels the SIMD switch allows, or scalar when `simd` is false.
    fn detect(simd: bool) -> Simd {
        Simd::select(simd, panoptes_simd::Level::Avx512)
    }

    /// The `panoptes_simd` level of these kernels.
    pub(crate) fn level(self) -> panoptes_simd::Level {
        use panoptes_simd::Level;
        match self {
            Simd::Scalar => Level::Scalar,
            Simd::Neon => Level::Neon,
            Simd::Avx2 => Level::Avx2,
            Simd::Avx512 => Level::Avx512,
        }
    }
}

/// The kernels of this crate, as [`crate::simd_kernels`] names them.
pub(crate) const KERNELS: [&str; 5] = [
    "remap.gray8",
    "remap.rgb8",
    "remap.rgba8",
    "remap.nv12",
    "remap.seam_nv12",
];

/// The level kernel `name` (one of [`KERNELS`]) runs at with the kernels `simd`.
pub(crate) fn kernel_level(simd: Simd, name: &str) -> panoptes_simd::Level {
    use panoptes_simd::Level;
    match (simd, name) {
        (Simd::Scalar, _) => Level::Scalar,
        (Simd::Neon, _) => Level::Neon,
        (Simd::Avx2, _) | (Simd::Avx512, "remap.nv12") => Level::Avx2,
        (Simd::Avx512, _) => Level::Avx512,
    }
}

impl Remapper {
    /// A remapper with the given options; `threads` must be in `1..=MAX_THREADS`.
    pub fn new(opts: RemapOptions) -> Result<Self, RemapError> {
        if !(1..=MAX_THREADS).contains(&opts.threads) {
            return Err(RemapError::Argument(ArgumentError::Threads {
                threads: opts.threads,
                max: MAX_THREADS,
            }));
        }
        let pool = if opts.threads > 1 {
            Some(Pool::new(opts.threads).map_err(|e| RemapError::Spawn(e.kind()))?)
        } else {
            None
        };
        Ok(Remapper {
            opts,
            pool,
            coeffs: opts.yuv.coeffs(),
            simd: Simd::detect(opts.simd),
        })
    }

    /// The options this remapper was created with.
    pub fn options(&self) -> &RemapOptions {
        &self.opts
    }

    /// Whether the SIMD kernels are in use (requested and supported by the CPU).
    pub fn simd_active(&self) -> bool {
        self.simd != Simd::Scalar
    }

    /// The kernels in use: `"avx512"` (AVX-512 packed rows and fused NV12 seam, AVX2 plain
    /// NV12), `"avx2"`, `"neon"` or `"scalar"`.
    pub fn simd_kernels(&self) -> &'static str {
        self.simd.level().name()
    }

    /// Caps this remapper's kernels at `max` (below the cap of the SIMD switch, which always
    /// applies): for comparing kernels in one process, every level produces identical bytes.
    /// `Level::Avx512` restores the best kernels the switch allows. No effect with
    /// `simd: false`.
    pub fn set_max_level(&mut self, max: panoptes_simd::Level) {
        self.simd = Simd::select(self.opts.simd, max);
    }

    /// Changes the border colour.
    pub fn set_border(&mut self, border: [u8; 4]) {
        self.opts.border = border;
    }

    /// Changes the YUV matrix.
    pub fn set_yuv_matrix(&mut self, yuv: YuvMatrix) {
        self.opts.yuv = yuv;
        self.coeffs = yuv.coeffs();
    }

    /// Remaps `src` through `lut` into `out` (`out_stride` bytes per row,
    /// `out.len() >= (out_height - 1) * out_stride + out_width * bpp`).
    ///
    /// Output format: GRAY8/RGB8/RGBA8 sources keep their format, YUYV/NV12 become RGB8
    /// ([`PixelFormat::output_bytes_per_pixel`]). Bytes between rows (stride padding) are not
    /// touched. Never allocates.
    pub fn remap(
        &mut self,
        lut: &Lut,
        src: &SrcImage<'_>,
        out: &mut [u8],
        out_stride: usize,
    ) -> Result<(), RemapError> {
        let k = validate_src(lut.src_width, lut.src_height, src)?;
        let (ow, oh) = (lut.out_width, lut.out_height);
        let obpp = src.format.output_bytes_per_pixel();
        check_plane("output", out, ow * obpp, oh, out_stride)?;
        if ow == 0 || oh == 0 {
            return Ok(());
        }
        let border = self.opts.border;
        let coeffs = self.coeffs;
        let simd = self.simd;
        let band = |rows: Range<usize>, band: &mut [u8]| {
            #[cfg(target_arch = "x86_64")]
            if let (Simd::Avx512 | Simd::Avx2, Src::Packed { data, stride, .. }) = (simd, k) {
                // AVX-512 and AVX2 packed rows: whole rows in order; while row r is computed,
                // the source neighbourhoods of row r + PREFETCH_ROWS are prefetched (its new
                // source lines: a rotated or curved map walks diagonally through the source,
                // which the hardware prefetcher cannot follow). Faster than tiles with these
                // kernels.
                for r in rows.clone() {
                    let i = r - rows.start;
                    let entries = &lut.entries[r * ow..(r + 1) * ow];
                    let ahead = r + PREFETCH_ROWS;
                    let ahead = if ahead < rows.end {
                        &lut.entries[ahead * ow..(ahead + 1) * ow]
                    } else {
                        &[]
                    };
                    let o = &mut band[i * out_stride..i * out_stride + ow * obpp];
                    x86_packed_row(simd, obpp, entries, ahead, data, stride, o, &border);
                }
                return;
            }
            // Tiles of TILE_ROWS x TILE_COLS keep the source footprint small (rotated maps
            // walk diagonally through the source). Output rows stay contiguous per segment.
            for t0 in rows.clone().step_by(TILE_ROWS) {
                for c0 in (0..ow).step_by(TILE_COLS) {
                    let c1 = (c0 + TILE_COLS).min(ow);
                    for r in t0..(t0 + TILE_ROWS).min(rows.end) {
                        let i = r - rows.start;
                        let entries = &lut.entries[r * ow + c0..r * ow + c1];
                        // The segment's output runs to the end of the row, so kernels may write a few
                        // bytes past the segment (rewritten by the next segment).
                        let o = &mut band[i * out_stride + c0 * obpp..i * out_stride + ow * obpp];
                        row_dispatch(&k, simd, &coeffs, entries, o, &border);
                    }
                }
            }
        };
        run_bands(
            self.pool.as_ref(),
            self.opts.threads,
            oh,
            out_stride,
            out,
            &band,
        );
        Ok(())
    }

    /// Adds one source to a blend: for every output pixel with a non-zero weight and a
    /// non-border LUT entry, `acc += weight * gain[c] * sample[c]` per channel, with
    /// `weights` in units of 1/[`crate::WEIGHT_ONE`] (one `u16` per output pixel, the second
    /// LUT layer; see [`crate::normalize_weights`]) and `gain` one `f32` per output channel
    /// (`0.0..16.0`, quantised to 1/4096). YUV sources are converted to RGB before weighting.
    ///
    /// Fixed point: the sample keeps 7 fractional bits, `k = (weight * round(gain * 4096) +
    /// 2^11) >> 12`, `acc += (sample_q7 * k + 64) >> 7` (saturating). Never allocates.
    pub fn remap_weighted_accumulate(
        &mut self,
        acc: &mut BlendAccumulator,
        lut: &Lut,
        weights: &[u16],
        src: &SrcImage<'_>,
        gain: &[f32],
    ) -> Result<(), RemapError> {
        let k = validate_src(lut.src_width, lut.src_height, src)?;
        let (ow, oh) = (lut.out_width, lut.out_height);
        let ch = src.format.output_channels();
        if acc.width != ow || acc.height != oh || acc.channels != ch {
            return Err(RemapError::Argument(ArgumentError::AccumulatorShape {
                width: acc.width,
                height: acc.height,
                channels: acc.channels,
                out_width: ow,
                out_height: oh,
                out_channels: ch,
            }));
        }
        if weights.len() != ow * oh {
            return Err(RemapError::Buffer {
                what: "weights",
                problem: BufferProblem::Weights {
                    len: weights.len(),
                    need: ow * oh,
                },
            });
        }
        if gain.len() != ch {
            return Err(RemapError::Argument(ArgumentError::GainCount {
                gains: gain.len(),
                channels: ch,
            }));
        }
        let mut g = [0u32; 4];
        for (q, &f) in g.iter_mut().zip(gain) {
            if !(0.0..16.0).contains(&f) {
                return Err(RemapError::Argument(ArgumentError::Gain(f)));
            }
            *q = (f64::from(f) * 4096.0).round() as u32;
        }
        if ow == 0 || oh == 0 {
            return Ok(());
        }
        let coeffs = self.coeffs;
        let row = ow * ch;
        let band = |rows: Range<usize>, band: &mut [u32]| {
            let mut s = [0u32; 4];
            for (i, r) in rows.enumerate() {
                let sums = &mut band[i * row..(i + 1) * row];
                let entries = &lut.entries[r * ow..(r + 1) * ow];
                let ws = &weights[r * ow..(r + 1) * ow];
                for ((&e, &w), px) in entries.iter().zip(ws).zip(sums.chunks_exact_mut(ch)) {
                    if w == 0 || e.xy == BORDER {
                        continue;
                    }
                    kernels::sample_q7(e, &k, &coeffs, &mut s);
                    for c in 0..ch {
                        let kw = (u32::from(w) * g[c] + (1 << 11)) >> 12;
                        let add = ((u64::from(s[c]) * u64::from(kw) + 64) >> 7) as u32;
                        px[c] = px[c].saturating_add(add);
                    }
                }
            }
        };
        run_bands(
            self.pool.as_ref(),
            self.opts.threads,
            oh,
            row,
            &mut acc.sums,
            &band,
        );
        Ok(())
    }
}

/// The AVX-512 or AVX2 packed row of `channels` (1, 3 or 4) bytes per pixel, prefetching
/// `ahead`.
#[cfg(target_arch = "x86_64")]
#[inline]
#[allow(clippy::too_many_arguments)]
fn x86_packed_row(
    simd: Simd,
    channels: usize,
    entries: &[crate::lut::Entry],
    ahead: &[crate::lut::Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    use crate::avx2::row_packed_avx2;
    use crate::avx512::row_packed_avx512;
    match (simd, channels) {
        (Simd::Avx512, 1) => row_packed_avx512::<1>(entries, ahead, src, stride, out, border),
        (Simd::Avx512, 3) => row_packed_avx512::<3>(entries, ahead, src, stride, out, border),
        (Simd::Avx512, _) => row_packed_avx512::<4>(entries, ahead, src, stride, out, border),
        (_, 1) => row_packed_avx2::<1>(entries, ahead, src, stride, out, border),
        (_, 3) => row_packed_avx2::<3>(entries, ahead, src, stride, out, border),
        _ => row_packed_avx2::<4>(entries, ahead, src, stride, out, border),
    }
}

#[inline]
fn packed_row<const C: usize>(
    simd: Simd,
    entries: &[crate::lut::Entry],
    src: &[u8],
    stride: usize,
    out: &mut [u8],
    border: &[u8; 4],
) {
    #[cfg(target_arch = "x86_64")]
    match simd {
        Simd::Avx512 => {
            // Segments (seam runs) prefetch their own row further on.
            let ahead = entries.get(kernels::PREFETCH_AHEAD..).unwrap_or(&[]);
            crate::avx512::row_packed_avx512::<C>(entries, ahead, src, stride, out, border);
            return;
        }
        Simd::Avx2 => {
            let ahead = entries.get(kernels::PREFETCH_AHEAD..).unwrap_or(&[]);
            crate::avx2::row_packed_avx2::<C>(entries, ahead, src, stride, out, border);
            return;
        }
        _ => {}
    }
    #[cfg(target_arch = "aarch64")]
    if simd == Simd::Neon {
        crate::neon::row_packed_neon::<C>(entries, src, stride, out, border);
        return;
    }
    let _ = simd;
    kernels::row_packed::<C>(entries, src, stride, out, border);
}

/// One output row (or a segment of one: `o` may extend past it, to the end of the row) of
/// `entries` from source `k`.
#[inline]
pub(crate) fn row_dispatch(
    k: &Src<'_>,
    simd: Simd,
    coeffs: &Coeffs,
    entries: &[crate::lut::Entry],
    o: &mut [u8],
    border: &[u8; 4],
) {
    match *k {
        Src::Packed {
            data,
            stride,
            channels,
        } => match channels {
            1 => packed_row::<1>(simd, entries, data, stride, o, border),
            3 => packed_row::<3>(simd, entries, data, stride, o, border),
            _ => packed_row::<4>(simd, entries, data, stride, o, border),
        },
        #[cfg(target_arch = "x86_64")]
        Src::Nv12 {
            y,
            ys,
            uv,
            uvs,
            cw,
            ch,
        } if simd != Simd::Scalar => {
            let s = crate::simd::Nv12 {
                y,
                ys,
                uv,
                uvs,
                cw,
                ch,
            };
            crate::simd::row_nv12_avx2(entries, &s, coeffs, o, border);
        }
        #[cfg(target_arch = "aarch64")]
        Src::Nv12 {
            y,
            ys,
            uv,
            uvs,
            cw,
            ch,
        } if simd == Simd::Neon => {
            let s = crate::neon_nv12::Nv12 {
                y,
                ys,
                uv,
                uvs,
                cw,
                ch,
            };
            let n = entries.len() * 3;
            crate::neon_nv12::row_nv12(entries, &s, coeffs, &mut o[..n], border);
        }
        _ => kernels::row_yuv(entries, k, coeffs, o, border),
    }
}

pub(crate) fn validate_src<'a>(
    src_width: usize,
    src_height: usize,
    src: &SrcImage<'a>,
) -> Result<Src<'a>, RemapError> {
    if src.width != src_width || src.height != src_height {
        return Err(RemapError::SourceSize {
            got_w: src.width,
            got_h: src.height,
            lut_w: src_width,
            lut_h: src_height,
        });
    }
    let [p0, p1] = src.planes;
    let [s0, s1] = src.strides;
    Ok(match src.format {
        PixelFormat::Gray8 => Src::Packed {
            data: p0,
            stride: s0,
            channels: 1,
        },
        PixelFormat::Rgb8 => Src::Packed {
            data: p0,
            stride: s0,
            channels: 3,
        },
        PixelFormat::Rgba8 => Src::Packed {
            data: p0,
            stride: s0,
            channels: 4,
        },
        PixelFormat::Yuyv => {
            if src.width < 4 {
                return Err(RemapError::Dimensions(DimensionError::YuyvTooNarrow));
            }
            Src::Yuyv {
                data: p0,
                stride: s0,
                cw: (src.width / 2) as u32,
            }
        }
        PixelFormat::Nv12 => {
            if src.width < 4 || src.height < 4 {
                return Err(RemapError::Dimensions(DimensionError::Nv12TooSmall));
            }
            Src::Nv12 {
                y: p0,
                ys: s0,
                uv: p1,
                uvs: s1,
                cw: (src.width / 2) as u32,
                ch: (src.height / 2) as u32,
            }
        }
    })
}

type BandFn<'f, T> = dyn Fn(Range<usize>, &mut [T]) + Sync + 'f;

/// Splits `out` (`rows` rows of `stride` elements, the last possibly shorter) into contiguous
/// bands and runs `f(rows, band)` on each, in parallel when a pool is given. No allocation.
pub(crate) fn run_bands<T: Send>(
    pool: Option<&Pool>,
    threads: usize,
    rows: usize,
    stride: usize,
    out: &mut [T],
    f: &BandFn<'_, T>,
) {
    let n = threads.min(rows).clamp(1, MAX_THREADS);
    let Some(pool) = pool.filter(|_| n > 1) else {
        f(0..rows, out);
        return;
    };
    let mut slots: [Mutex<(usize, usize, &mut [T])>; MAX_THREADS] =
        std::array::from_fn(|_| Mutex::new((0, 0, Default::default())));
    let mut rest = out;
    for (b, slot) in slots.iter_mut().enumerate().take(n) {
        let (r0, r1) = (rows * b / n, rows * (b + 1) / n);
        let take = if b + 1 == n {
            rest.len()
        } else {
            (r1 - r0) * stride
        };
        let (head, tail) = std::mem::take(&mut rest).split_at_mut(take);
        *slot.get_mut().unwrap_or_else(PoisonError::into_inner) = (r0, r1, head);
        rest = tail;
    }
    pool.run(n, &|b| {
        let mut guard = slots[b].lock().unwrap_or_else(PoisonError::into_inner);
        let (r0, r1, ref mut band) = *guard;
        f(r0..r1, band);
    });
}
