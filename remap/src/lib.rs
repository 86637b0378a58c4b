//! Fixed-point lookup-table remapping: bilinear GRAY8/RGB8/RGBA8 and YUYV/NV12 to RGB8, banded
//! threads, SIMD.
//!
//! This crate knows nothing about cameras. Its input is a *float map*: for every output pixel the
//! source position `(x, y)` in source pixel coordinates (pixel `i` has its centre at `i`, as in
//! OpenCV), or NaN where nothing maps. Camera models build such maps elsewhere.
//!
//! # Pipeline
//!
//! 1. [`Lut::from_map`] converts the float map once into a compact fixed-point table (8 bytes per
//!    output pixel, see [`Lut`] for the exact encoding and the border rules).
//! 2. A [`Remapper`] (created once, it owns a small persistent worker pool) applies a [`Lut`] to a
//!    [`SrcImage`] and writes straight into a caller-provided `&mut [u8]` with a given stride, so
//!    the daemon can write into a loaned shared-memory sample. [`Remapper::remap`] never allocates.
//! 3. For stitching (dual fisheye, bird's-eye view), [`Remapper::remap_weighted_accumulate`] adds
//!    `weight * gain * sample` of one source into a [`BlendAccumulator`]; after all sources,
//!    [`BlendAccumulator::finish`] writes the blended 8-bit image. [`normalize_weights`] turns
//!    per-camera float weights into fixed-point weights that sum exactly to [`WEIGHT_ONE`].
//!
//! # Performance notes
//!
//! Output rows are split into `threads` contiguous bands (one per pool thread, the caller runs
//! band 0). Inside a band the output is walked in tiles of 16 rows x 256 pixels, so a rotated or
//! curved map touches a small source footprint, and the source neighbourhood 32 pixels ahead is
//! prefetched from the LUT (the hardware prefetcher cannot follow a remap's curves). YUYV rows
//! and the accumulating blend are scalar.
//!
//! The SIMD level follows the one switch of the workspace (`panoptes_simd`, `PANOPTES_SIMD`),
//! read when a [`Remapper`] is created; [`simd_kernels`] lists the level of each kernel.
//!
//! At the AVX2 level (x86-64-v3), GRAY8/RGB8/RGBA8 rows take eight pixels per iteration: the
//! 2x2 neighbourhoods come in by scalar 8-byte loads (one pixel per 128-bit lane; measured
//! faster than 64-bit gathers), `vpshufb` spreads them into 16-bit pairs and two `vpmaddwd`
//! passes do the bilinear; NV12 -> RGB8 rows and the fused two-source NV12 seam (gains,
//! feathered blend and the overlap statistics in the sampling registers) take eight pixels in
//! 32-bit lanes.
//!
//! On CPUs with AVX-512 F/BW/VBMI/VNNI, GRAY8/RGB8/RGBA8 rows use the AVX-512 kernel
//! instead (sixteen pixels per iteration: 64-bit gathers of both neighbourhood rows, byte
//! permutes into 16-bit pairs, `vpdpwssd` passes, a 48-byte store per 16 RGB pixels), and so
//! does the fused NV12 seam; plain NV12 rows use the AVX2 kernel. The AVX-512 and AVX2 packed
//! paths walk whole output rows in order and, while computing row `r`, prefetch the source
//! neighbourhoods of row `r + 2` (every 4th pixel): the lines a rotated or curved map needs
//! next are then in cache, which measured faster than the tiles with these kernels.
//!
//! # Accuracy
//!
//! Fractions are stored with 14 bits ([`FRAC_BITS`]); the horizontal pass keeps 7 fractional bits
//! of the intermediate value. The result of every packed kernel is within 0.53 LSB of the exact
//! bilinear value (so within 1 LSB, and equal to the correctly rounded value except in a tiny
//! fraction of ties). 8-bit fractions (as `u8`) would not do: their quantisation alone can reach
//! 255/512 LSB per axis, about 1.5 LSB in total after rounding. OpenCV's `CV_16SC2` maps use
//! 5-bit fractions (errors up to about 4 LSB on sharp edges).
//!
//! The SIMD kernels (AVX-512, AVX2 or NEON, chosen at run time) compute exactly the same
//! integers as the portable scalar kernels; the tests check bit equality at every level.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx2_nv12;
#[cfg(target_arch = "x86_64")]
mod avx512;
#[cfg(target_arch = "x86_64")]
mod avx512_nv12;
mod blend;
mod kernels;
mod lut;
#[cfg(target_arch = "aarch64")]
mod neon;
#[cfg(target_arch = "aarch64")]
mod neon_nv12;
mod pool;
mod remapper;
mod seam;
mod seam_px;
#[cfg(target_arch = "x86_64")]
mod simd;
mod yuv;

pub use blend::{BlendAccumulator, WEIGHT_ONE, normalize_weights};
pub use lut::{FRAC_BITS, Lut};
pub use remapper::{MAX_THREADS, RemapOptions, Remapper};
pub use seam::SeamTable;
pub use seam_px::{STATS_EVERY, SeamStats};
pub use yuv::{YuvMatrix, YuvToRgb8};

/// The level each hot kernel of this crate runs at on a [`Remapper`] built now with default
/// options (under the current `PANOPTES_SIMD` cap): `remap.gray8`, `remap.rgb8`,
/// `remap.rgba8`, `remap.nv12` and `remap.seam_nv12` (the fused two-source NV12 stitch).
#[must_use]
pub fn simd_kernels() -> panoptes_simd::KernelLevels {
    let simd = remapper::Simd::select(true, panoptes_simd::Level::Avx512);
    remapper::KERNELS
        .iter()
        .map(|&k| (k, remapper::kernel_level(simd, k)))
        .collect()
}

/// Errors of LUT construction and remapping.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RemapError {
    /// The float map does not hold `out_width * out_height` entries.
    #[error("map has {got} entries, expected {expected} ({width}x{height})")]
    MapSize {
        /// Entries in the map.
        got: usize,
        /// `out_width * out_height`.
        expected: usize,
        /// Output width.
        width: usize,
        /// Output height.
        height: usize,
    },
    /// A dimension is out of the supported range.
    #[error("unsupported dimensions: {0}")]
    Dimensions(DimensionError),
    /// The source image does not match the LUT's source size.
    #[error("source is {got_w}x{got_h}, the LUT was built for {lut_w}x{lut_h}")]
    SourceSize {
        /// Source image width.
        got_w: usize,
        /// Source image height.
        got_h: usize,
        /// LUT source width.
        lut_w: usize,
        /// LUT source height.
        lut_h: usize,
    },
    /// A buffer (source plane, output, weights, accumulator) is too small or a stride too short.
    #[error("{what}: {problem}")]
    Buffer {
        /// Which buffer.
        what: &'static str,
        /// What is wrong.
        problem: BufferProblem,
    },
    /// Invalid argument (gain count, thread count, format combination).
    #[error("invalid argument: {0}")]
    Argument(ArgumentError),
    /// A worker thread could not be spawned.
    #[error("cannot spawn remap worker thread: {0}")]
    Spawn(std::io::ErrorKind),
}

/// What is wrong with a buffer ([`RemapError::Buffer`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum BufferProblem {
    /// The stride is shorter than one row.
    #[error("stride {stride} is shorter than a row ({row_bytes} bytes)")]
    StrideShort {
        /// The stride given, bytes.
        stride: usize,
        /// Bytes of one row.
        row_bytes: usize,
    },
    /// Fewer bytes than the rows need.
    #[error("{len} bytes, need at least {need}")]
    TooShort {
        /// Bytes given.
        len: usize,
        /// Bytes needed.
        need: usize,
    },
    /// A weight per output pixel is needed.
    #[error("{len} weights, need {need}")]
    Weights {
        /// Weights given.
        len: usize,
        /// Output pixels.
        need: usize,
    },
}

/// An invalid argument ([`RemapError::Argument`]).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ArgumentError {
    /// A gain outside `0.0..16.0`.
    #[error("gain {0} outside 0.0..16.0")]
    Gain(f32),
    /// The two sources of a seam differ in pixel format.
    #[error("the two sources differ in pixel format")]
    SourceFormats,
    /// A seam without its second source.
    #[error("missing source")]
    MissingSource,
    /// NV12 given to the one-plane constructor.
    #[error("NV12 has two planes: use SrcImage::nv12")]
    Nv12Planes,
    /// A thread count outside `1..=MAX_THREADS`.
    #[error("threads = {threads}: must be in 1..={max}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// [`crate::MAX_THREADS`].
        max: usize,
    },
    /// An accumulator of another shape than the LUT's output.
    #[error(
        "accumulator is {width}x{height}x{channels}, the LUT output is {out_width}x{out_height} \
         with {out_channels} channels"
    )]
    AccumulatorShape {
        /// Accumulator width.
        width: usize,
        /// Accumulator height.
        height: usize,
        /// Accumulator channels.
        channels: usize,
        /// LUT output width.
        out_width: usize,
        /// LUT output height.
        out_height: usize,
        /// Output channels of the source format.
        out_channels: usize,
    },
    /// Not one gain per channel.
    #[error("{gains} gains for {channels} channels")]
    GainCount {
        /// Gains given.
        gains: usize,
        /// Channels of the output.
        channels: usize,
    },
    /// A channel count other than 1, 3 or 4.
    #[error("{0} channels: must be 1, 3 or 4")]
    Channels(usize),
    /// Raw and output weight layers differ in number.
    #[error("{raw} raw weight layers but {out} output layers")]
    WeightLayers {
        /// Raw layers.
        raw: usize,
        /// Output layers.
        out: usize,
    },
    /// Weight layers of different lengths.
    #[error("weight layers differ in length")]
    WeightLengths,
}

/// Which dimension is out of the supported range ([`RemapError::Dimensions`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DimensionError {
    /// `out_width * out_height` overflows `usize`.
    #[error("output size overflows")]
    OutputOverflow,
    /// The output has `u32::MAX` pixels or more.
    #[error("output too large")]
    OutputTooLarge,
    /// A source side is outside 2..=65535.
    #[error("source {width}x{height}: each side must be in 2..=65535")]
    SourceSize {
        /// Source width.
        width: usize,
        /// Source height.
        height: usize,
    },
    /// A YUYV image of odd width.
    #[error("YUYV width {width} is odd")]
    YuyvOddWidth {
        /// Image width.
        width: usize,
    },
    /// An NV12 image of odd width or height.
    #[error("NV12 size {width}x{height} is not even")]
    Nv12OddSize {
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
    },
    /// A YUYV source narrower than 4 pixels.
    #[error("YUYV sources must be at least 4 pixels wide")]
    YuyvTooNarrow,
    /// An NV12 source smaller than 4x4.
    #[error("NV12 sources must be at least 4x4")]
    Nv12TooSmall,
}

/// Pixel formats of source images.
///
/// Output formats: GRAY8, RGB8 and RGBA8 are remapped into the same format; YUYV and NV12 are
/// remapped *and* converted to RGB8 in the same pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// One byte per pixel.
    Gray8,
    /// Three bytes per pixel, R G B.
    Rgb8,
    /// Four bytes per pixel, R G B A (all four channels are interpolated).
    Rgba8,
    /// Packed 4:2:2, bytes Y0 U Y1 V per pixel pair; chroma co-sited with the even luma sample.
    Yuyv,
    /// 4:2:0: a luma plane, then an interleaved U V plane at half width and half height; chroma
    /// siting "left" (MPEG-2 / H.264 default: horizontally co-sited with the even luma column,
    /// vertically between the two luma rows).
    Nv12,
}

impl PixelFormat {
    /// Bytes per pixel of the output this format is remapped into (1, 3, 4, or 3 for YUV inputs).
    pub fn output_bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Gray8 => 1,
            PixelFormat::Rgb8 | PixelFormat::Yuyv | PixelFormat::Nv12 => 3,
            PixelFormat::Rgba8 => 4,
        }
    }

    /// Channels of the output (the same number as [`PixelFormat::output_bytes_per_pixel`]).
    pub fn output_channels(self) -> usize {
        self.output_bytes_per_pixel()
    }
}

/// A borrowed source image: format, size, one or two planes with their strides (bytes per row).
#[derive(Debug, Clone, Copy)]
pub struct SrcImage<'a> {
    format: PixelFormat,
    width: usize,
    height: usize,
    planes: [&'a [u8]; 2],
    strides: [usize; 2],
}

impl<'a> SrcImage<'a> {
    /// A single-plane image (GRAY8, RGB8, RGBA8 or YUYV) with `stride` bytes per row.
    ///
    /// Errors: NV12 (use [`SrcImage::nv12`]), a stride shorter than a row, a buffer shorter than
    /// `(height - 1) * stride + row bytes`, or an odd YUYV width.
    pub fn packed(
        format: PixelFormat,
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, RemapError> {
        let bpp = match format {
            PixelFormat::Gray8 => 1,
            PixelFormat::Rgb8 => 3,
            PixelFormat::Rgba8 => 4,
            PixelFormat::Yuyv => 2,
            PixelFormat::Nv12 => {
                return Err(RemapError::Argument(ArgumentError::Nv12Planes));
            }
        };
        if format == PixelFormat::Yuyv && !width.is_multiple_of(2) {
            return Err(RemapError::Dimensions(DimensionError::YuyvOddWidth {
                width,
            }));
        }
        check_plane("source", data, width * bpp, height, stride)?;
        Ok(SrcImage {
            format,
            width,
            height,
            planes: [data, &[]],
            strides: [stride, 0],
        })
    }

    /// An NV12 image: luma plane `y` (`y_stride` bytes per row, `height` rows) and interleaved
    /// chroma plane `uv` (`uv_stride` bytes per row, `height / 2` rows). Width and height must be
    /// even.
    pub fn nv12(
        y: &'a [u8],
        y_stride: usize,
        uv: &'a [u8],
        uv_stride: usize,
        width: usize,
        height: usize,
    ) -> Result<Self, RemapError> {
        if !width.is_multiple_of(2) || !height.is_multiple_of(2) {
            return Err(RemapError::Dimensions(DimensionError::Nv12OddSize {
                width,
                height,
            }));
        }
        check_plane("NV12 luma plane", y, width, height, y_stride)?;
        check_plane("NV12 chroma plane", uv, width, height / 2, uv_stride)?;
        Ok(SrcImage {
            format: PixelFormat::Nv12,
            width,
            height,
            planes: [y, uv],
            strides: [y_stride, uv_stride],
        })
    }

    /// An NV12 image in one contiguous buffer: `height` luma rows, then `height / 2` chroma rows,
    /// both with `stride` bytes per row.
    pub fn nv12_contiguous(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, RemapError> {
        let split = (stride * height).min(data.len());
        let (y, uv) = data.split_at(split);
        Self::nv12(y, stride, uv, stride, width, height)
    }

    /// Pixel format.
    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
}

pub(crate) fn check_plane(
    what: &'static str,
    data: &[u8],
    row_bytes: usize,
    rows: usize,
    stride: usize,
) -> Result<(), RemapError> {
    if rows == 0 || row_bytes == 0 {
        return Ok(());
    }
    if stride < row_bytes {
        return Err(RemapError::Buffer {
            what,
            problem: BufferProblem::StrideShort { stride, row_bytes },
        });
    }
    let need = (rows - 1) * stride + row_bytes;
    if data.len() < need {
        return Err(RemapError::Buffer {
            what,
            problem: BufferProblem::TooShort {
                len: data.len(),
                need,
            },
        });
    }
    Ok(())
}
