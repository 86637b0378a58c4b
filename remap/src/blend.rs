//! Weighted accumulation of several remapped sources into one output (stitching, BEV).

use crate::{ArgumentError, RemapError};

/// Fixed-point weight of 1.0 in the per-pixel weight layers (`u16`, 15 fractional bits).
pub const WEIGHT_ONE: u16 = 1 << 15;

/// Per-channel sums of `weight * gain * sample` for one output image (allocated once, reused).
///
/// Each sum is a `u32` in units of 1/2^15 of an 8-bit level. Usage per frame:
/// [`BlendAccumulator::clear`], then [`crate::Remapper::remap_weighted_accumulate`] once per
/// source, then [`BlendAccumulator::finish`] into the output buffer.
#[derive(Debug, Clone)]
pub struct BlendAccumulator {
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) channels: usize,
    pub(crate) sums: Vec<u32>,
}

impl BlendAccumulator {
    /// An accumulator for a `width x height` output with `channels` (1, 3 or 4) channels.
    pub fn new(width: usize, height: usize, channels: usize) -> Result<Self, RemapError> {
        if !matches!(channels, 1 | 3 | 4) {
            return Err(RemapError::Argument(ArgumentError::Channels(channels)));
        }
        Ok(BlendAccumulator {
            width,
            height,
            channels,
            sums: vec![0; width * height * channels],
        })
    }

    /// Output width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Output height.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Channels per pixel.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Sets every sum to zero (start of a frame).
    pub fn clear(&mut self) {
        self.sums.fill(0);
    }

    /// Writes `min(255, (sum + 2^14) >> 15)` per channel into `out` (`stride` bytes per row).
    pub fn finish(&self, out: &mut [u8], stride: usize) -> Result<(), RemapError> {
        let row = self.width * self.channels;
        crate::check_plane("blend output", out, row, self.height, stride)?;
        if row == 0 {
            return Ok(());
        }
        for (sums, o) in self.sums.chunks_exact(row).zip(out.chunks_mut(stride)) {
            for (&s, o) in sums.iter().zip(o[..row].iter_mut()) {
                *o = ((s + (1 << 14)) >> 15).min(255) as u8;
            }
        }
        Ok(())
    }
}

/// Normalises per-camera float weights (`raw[i][pixel]`, any non-negative scale, e.g. the BEV
/// overlap weights `dB^2 / (dA^2 + dB^2)` or dual-fisheye seam ramps) into fixed-point layers
/// `out[i][pixel]` that sum exactly to [`WEIGHT_ONE`] at every pixel where some raw weight is
/// positive (largest-remainder rounding), and are all 0 elsewhere. Negative and NaN weights count
/// as 0.
pub fn normalize_weights(raw: &[&[f32]], out: &mut [&mut [u16]]) -> Result<(), RemapError> {
    if raw.len() != out.len() {
        return Err(RemapError::Argument(ArgumentError::WeightLayers {
            raw: raw.len(),
            out: out.len(),
        }));
    }
    let Some(n) = raw.first().map(|r| r.len()) else {
        return Ok(());
    };
    if raw.iter().any(|r| r.len() != n) || out.iter().any(|o| o.len() != n) {
        return Err(RemapError::Argument(ArgumentError::WeightLengths));
    }
    let clean = |w: f32| if w > 0.0 { f64::from(w) } else { 0.0 };
    for p in 0..n {
        let total: f64 = raw.iter().map(|r| clean(r[p])).sum();
        if total <= 0.0 || !total.is_finite() {
            for o in out.iter_mut() {
                o[p] = 0;
            }
            continue;
        }
        let mut given = 0u32;
        for (r, o) in raw.iter().zip(out.iter_mut()) {
            let q = (clean(r[p]) / total * f64::from(WEIGHT_ONE)).floor();
            o[p] = q as u16;
            given += q as u32;
        }
        // Floors lose less than one unit per layer; give the rest to the largest remainders.
        let mut missing = u32::from(WEIGHT_ONE).saturating_sub(given);
        while missing > 0 {
            let mut pick = 0;
            let mut rem = f64::MIN;
            for (i, r) in raw.iter().enumerate() {
                let exact = clean(r[p]) / total * f64::from(WEIGHT_ONE);
                let left = exact - f64::from(out[i][p]);
                if left > rem {
                    rem = left;
                    pick = i;
                }
            }
            out[pick][p] += 1;
            missing -= 1;
        }
    }
    Ok(())
}
