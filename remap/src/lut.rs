//! The fixed-point lookup table.

use crate::{DimensionError, RemapError};

/// Fractional bits of the bilinear weights stored in a [`Lut`] (weights are `0..=1 << FRAC_BITS`).
pub const FRAC_BITS: u32 = 14;
pub(crate) const ONE: u32 = 1 << FRAC_BITS;
/// Sentinel `xy` of an entry whose output pixel takes the border colour.
pub(crate) const BORDER: u32 = u32::MAX;

/// One output pixel: top-left neighbour `x0 | y0 << 16` (or [`BORDER`]) and fractions
/// `fx | fy << 16`, each in `0..=ONE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub(crate) struct Entry {
    pub(crate) xy: u32,
    pub(crate) f: u32,
}

impl Entry {
    #[inline(always)]
    pub(crate) fn x0(self) -> usize {
        (self.xy & 0xffff) as usize
    }
    #[inline(always)]
    pub(crate) fn y0(self) -> usize {
        (self.xy >> 16) as usize
    }
    #[inline(always)]
    pub(crate) fn fx(self) -> u32 {
        self.f & 0xffff
    }
    #[inline(always)]
    pub(crate) fn fy(self) -> u32 {
        self.f >> 16
    }
}

/// A remap lookup table built once from a float map; format- and stride-independent.
///
/// # Encoding (8 bytes per output pixel, output rows in order)
///
/// * `xy: u32` = `x0 | y0 << 16`, the top-left neighbour of the 2x2 bilinear neighbourhood
///   (so sources up to 65535x65535), or `u32::MAX` for "border colour". Storing `x0`/`y0` rather
///   than a byte offset keeps one table valid for every stride and pixel format, and gives the
///   NV12/YUYV kernels the position they need for the half-resolution chroma.
/// * `f: u32` = `fx | fy << 16`, the fractions of `x - x0` and `y - y0` in units of
///   `1 / 2^FRAC_BITS` (14 bits), in `0..=2^14`.
///
/// # Border rule
///
/// A map position `(x, y)` (pixel centres at integers) is
/// * **inside** when `-0.5 <= x <= width - 0.5` and `-0.5 <= y <= height - 0.5` (the image
///   rectangle including the outer half of the edge pixels). Positions are rounded to 1/2^14 px,
///   then clamped to `[0, width - 1] x [0, height - 1]`; this is exactly OpenCV's
///   `BORDER_REPLICATE` there (the missing neighbour is the edge pixel). The 2x2 neighbourhood is
///   always stored inside the image (at the right/bottom edge as `x0 = width - 2, fx = 1`), so
///   kernels never read outside the source.
/// * **outside** otherwise, or when either coordinate is NaN or infinite: the output pixel gets
///   the constant border colour (see [`crate::RemapOptions::border`]).
///
/// Source images must be at least 2x2 pixels (4x2 for YUYV, 4x4 for NV12, so the chroma plane
/// is 2x2).
#[derive(Debug, Clone)]
pub struct Lut {
    pub(crate) out_width: usize,
    pub(crate) out_height: usize,
    pub(crate) src_width: usize,
    pub(crate) src_height: usize,
    pub(crate) entries: Vec<Entry>,
    border_pixels: usize,
}

impl Lut {
    /// Builds a table from a float map of `out_width * out_height` source positions (row-major,
    /// `[x, y]`), for a `src_width x src_height` source.
    pub fn from_map(
        map: &[[f32; 2]],
        out_width: usize,
        out_height: usize,
        src_width: usize,
        src_height: usize,
    ) -> Result<Lut, RemapError> {
        let expected = out_width
            .checked_mul(out_height)
            .ok_or(RemapError::Dimensions(DimensionError::OutputOverflow))?;
        if map.len() != expected {
            return Err(RemapError::MapSize {
                got: map.len(),
                expected,
                width: out_width,
                height: out_height,
            });
        }
        if !(2..=65535).contains(&src_width) || !(2..=65535).contains(&src_height) {
            return Err(RemapError::Dimensions(DimensionError::SourceSize {
                width: src_width,
                height: src_height,
            }));
        }
        let mut border_pixels = 0;
        let entries = map
            .iter()
            .map(|&[x, y]| {
                let e = encode(x, y, src_width, src_height);
                border_pixels += usize::from(e.xy == BORDER);
                e
            })
            .collect();
        Ok(Lut {
            out_width,
            out_height,
            src_width,
            src_height,
            entries,
            border_pixels,
        })
    }

    /// Output width in pixels.
    pub fn out_width(&self) -> usize {
        self.out_width
    }

    /// Output height in pixels.
    pub fn out_height(&self) -> usize {
        self.out_height
    }

    /// Source width the table was built for.
    pub fn src_width(&self) -> usize {
        self.src_width
    }

    /// Source height the table was built for.
    pub fn src_height(&self) -> usize {
        self.src_height
    }

    /// Number of output pixels that take the border colour.
    pub fn border_pixels(&self) -> usize {
        self.border_pixels
    }

    /// Bytes of table memory (8 per output pixel).
    pub fn memory_bytes(&self) -> usize {
        self.entries.len() * std::mem::size_of::<Entry>()
    }

    /// The stored sample position of output pixel `(x, y)` as `(x, y)` in source pixels
    /// (after rounding to 1/2^14 px and edge clamping), or `None` for border pixels and
    /// out-of-range arguments.
    pub fn source_position(&self, x: usize, y: usize) -> Option<(f64, f64)> {
        if x >= self.out_width || y >= self.out_height {
            return None;
        }
        let e = self.entries[y * self.out_width + x];
        if e.xy == BORDER {
            return None;
        }
        let s = f64::from(ONE);
        Some((
            e.x0() as f64 + f64::from(e.fx()) / s,
            e.y0() as f64 + f64::from(e.fy()) / s,
        ))
    }
}

/// The entry of map position `(x, y)` for a `src_width x src_height` source (at least 2x2),
/// following the border rule of [`Lut`].
pub(crate) fn encode(x: f32, y: f32, src_width: usize, src_height: usize) -> Entry {
    let max_x = (src_width as i64 - 1) * ONE as i64;
    let max_y = (src_height as i64 - 1) * ONE as i64;
    let lim_x = src_width as f64 - 0.5;
    let lim_y = src_height as f64 - 0.5;
    let (x, y) = (f64::from(x), f64::from(y));
    // NaN fails every comparison, so it lands in the border branch.
    let inside = x >= -0.5 && x <= lim_x && y >= -0.5 && y <= lim_y;
    if !inside {
        return Entry { xy: BORDER, f: 0 };
    }
    let (x0, fx) = split(((x * ONE as f64).round() as i64).clamp(0, max_x));
    let (y0, fy) = split(((y * ONE as f64).round() as i64).clamp(0, max_y));
    let (x0, fx) = if x0 as usize == src_width - 1 {
        (x0 - 1, ONE)
    } else {
        (x0, fx)
    };
    let (y0, fy) = if y0 as usize == src_height - 1 {
        (y0 - 1, ONE)
    } else {
        (y0, fy)
    };
    Entry {
        xy: x0 | (y0 << 16),
        f: fx | (fy << 16),
    }
}

#[inline]
fn split(v: i64) -> (u32, u32) {
    ((v >> FRAC_BITS) as u32, (v & (ONE as i64 - 1)) as u32)
}
