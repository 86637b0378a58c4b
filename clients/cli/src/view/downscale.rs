//! Box-filter downscaling by an integer factor, into a buffer the caller keeps between frames.
//!
//! Each output pixel is the mean of an `n x n` block of input pixels, per channel (rounded to
//! nearest for integer samples); the right and bottom remainders that do not fill a block are
//! left out. Integer sums run over one output row at a time in a reused `u32` / `u64` row of
//! accumulators, so nothing is allocated once the buffers have their size.
//!
//! ```
//! use panoptes_cli::view::downscale::{Downscaler, Sample};
//! let mut d = Downscaler::default();
//! // 4x2 grey, factor 2: two output pixels, the means of their 2x2 blocks.
//! let src = [0u8, 2, 10, 20, 4, 6, 30, 40];
//! let (w, h) = d.run(&src, 4, 2, 4, 1, Sample::U8, 2);
//! assert_eq!((w, h), (2, 1));
//! assert_eq!(d.output(), &[3, 25]);
//! ```

/// The type of one channel sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sample {
    /// 8-bit unsigned.
    U8,
    /// 16-bit unsigned, little-endian.
    U16,
    /// 32-bit float, little-endian.
    F32,
}

impl Sample {
    /// Bytes per sample.
    #[must_use]
    pub const fn bytes(self) -> usize {
        match self {
            Sample::U8 => 1,
            Sample::U16 => 2,
            Sample::F32 => 4,
        }
    }
}

/// The reusable buffers of the filter.
#[derive(Debug, Default)]
pub struct Downscaler {
    out: Vec<u8>,
    acc_u64: Vec<u64>,
    acc_f64: Vec<f64>,
}

impl Downscaler {
    /// The last output, rows packed (`out_width * channels * sample bytes` per row).
    #[must_use]
    pub fn output(&self) -> &[u8] {
        &self.out
    }

    /// Downscales `src` (`height` rows of `stride` bytes, `width` pixels of `channels` samples)
    /// by `factor` (at least 1; 1 copies the packed rows). Returns the output size. A factor
    /// larger than the image gives a 0-sized output.
    #[allow(clippy::too_many_arguments, reason = "the geometry of one image")]
    pub fn run(
        &mut self,
        src: &[u8],
        width: usize,
        height: usize,
        stride: usize,
        channels: usize,
        sample: Sample,
        factor: usize,
    ) -> (usize, usize) {
        let n = factor.max(1);
        let (ow, oh) = (width / n, height / n);
        let row_samples = ow * channels;
        let bytes = sample.bytes();
        self.out.resize(row_samples * oh * bytes, 0);
        let needed_rows = (oh * n).min(height);
        if needed_rows > 0 && src.len() < (needed_rows - 1) * stride + width * channels * bytes {
            // A short payload: nothing sensible to show.
            self.out.clear();
            return (0, 0);
        }
        let area = (n * n) as u64;
        match sample {
            Sample::U8 | Sample::U16 => {
                self.acc_u64.resize(row_samples, 0);
                for oy in 0..oh {
                    self.acc_u64.fill(0);
                    for dy in 0..n {
                        let row = &src[(oy * n + dy) * stride..];
                        accumulate_int(&mut self.acc_u64, row, ow, n, channels, sample);
                    }
                    let out =
                        &mut self.out[oy * row_samples * bytes..(oy + 1) * row_samples * bytes];
                    match sample {
                        Sample::U8 => {
                            for (o, &a) in out.iter_mut().zip(&self.acc_u64) {
                                *o = ((a + area / 2) / area) as u8;
                            }
                        }
                        _ => {
                            for (o, &a) in out.chunks_exact_mut(2).zip(&self.acc_u64) {
                                o.copy_from_slice(&(((a + area / 2) / area) as u16).to_le_bytes());
                            }
                        }
                    }
                }
            }
            Sample::F32 => {
                self.acc_f64.resize(row_samples, 0.0);
                for oy in 0..oh {
                    self.acc_f64.fill(0.0);
                    for dy in 0..n {
                        let row = &src[(oy * n + dy) * stride..];
                        for ox in 0..ow {
                            for dx in 0..n {
                                let px = (ox * n + dx) * channels * 4;
                                for c in 0..channels {
                                    let b = &row[px + c * 4..px + c * 4 + 4];
                                    let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                                    self.acc_f64[ox * channels + c] += f64::from(v);
                                }
                            }
                        }
                    }
                    let out = &mut self.out[oy * row_samples * 4..(oy + 1) * row_samples * 4];
                    for (o, &a) in out.chunks_exact_mut(4).zip(&self.acc_f64) {
                        o.copy_from_slice(&((a / area as f64) as f32).to_le_bytes());
                    }
                }
            }
        }
        (ow, oh)
    }
}

/// Adds one input row's blocks into the row of accumulators.
fn accumulate_int(
    acc: &mut [u64],
    row: &[u8],
    ow: usize,
    n: usize,
    channels: usize,
    sample: Sample,
) {
    match sample {
        Sample::U8 => {
            let row = &row[..ow * n * channels];
            for (a_px, block) in acc
                .chunks_exact_mut(channels)
                .zip(row.chunks_exact(n * channels))
            {
                for px in block.chunks_exact(channels) {
                    for (a, &v) in a_px.iter_mut().zip(px) {
                        *a += u64::from(v);
                    }
                }
            }
        }
        _ => {
            let row = &row[..ow * n * channels * 2];
            for (a_px, block) in acc
                .chunks_exact_mut(channels)
                .zip(row.chunks_exact(n * channels * 2))
            {
                for px in block.chunks_exact(channels * 2) {
                    for (a, v) in a_px.iter_mut().zip(px.chunks_exact(2)) {
                        *a += u64::from(u16::from_le_bytes([v[0], v[1]]));
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plain definition: mean of each block, per channel.
    fn reference(src: &[u8], w: usize, h: usize, c: usize, n: usize) -> Vec<u8> {
        let (ow, oh) = (w / n, h / n);
        let mut out = Vec::new();
        for oy in 0..oh {
            for ox in 0..ow {
                for ch in 0..c {
                    let mut sum = 0u64;
                    for dy in 0..n {
                        for dx in 0..n {
                            sum += u64::from(src[((oy * n + dy) * w + ox * n + dx) * c + ch]);
                        }
                    }
                    let area = (n * n) as u64;
                    out.push(((sum + area / 2) / area) as u8);
                }
            }
        }
        out
    }

    #[test]
    fn matches_the_block_mean_for_channels_factors_and_remainders() {
        let mut d = Downscaler::default();
        for (w, h, c, n) in [
            (8, 6, 3, 2),
            (9, 7, 3, 2),
            (17, 11, 1, 4),
            (40, 20, 4, 3),
            (5, 5, 3, 1),
            (3, 3, 1, 4),
        ] {
            let src: Vec<u8> = (0..w * h * c).map(|i| (i * 37 % 256) as u8).collect();
            let (ow, oh) = d.run(&src, w, h, w * c, c, Sample::U8, n);
            assert_eq!((ow, oh), (w / n, h / n));
            assert_eq!(
                d.output(),
                &reference(&src, w, h, c, n)[..],
                "{w}x{h}x{c} /{n}"
            );
        }
    }

    #[test]
    fn honours_the_stride() {
        let mut d = Downscaler::default();
        // 2x2 grey in rows of 5 bytes (3 padding bytes that must not count).
        let src = [10u8, 20, 99, 99, 99, 30, 40, 99, 99, 99];
        assert_eq!(d.run(&src, 2, 2, 5, 1, Sample::U8, 2), (1, 1));
        assert_eq!(d.output(), &[25]);
    }

    #[test]
    fn sixteen_bit_and_float_samples() {
        let mut d = Downscaler::default();
        let src: Vec<u8> = [1000u16, 3000, 65535, 65535]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert_eq!(d.run(&src, 2, 2, 4, 1, Sample::U16, 2), (1, 1));
        assert_eq!(d.output(), &33_768u16.to_le_bytes());
        let src: Vec<u8> = [0.5f32, 1.5, -1.0, 3.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert_eq!(d.run(&src, 2, 2, 8, 1, Sample::F32, 2), (1, 1));
        assert_eq!(d.output(), &1.0f32.to_le_bytes());
    }

    #[test]
    fn a_short_payload_gives_nothing() {
        let mut d = Downscaler::default();
        assert_eq!(d.run(&[0; 10], 4, 4, 4, 1, Sample::U8, 2), (0, 0));
        assert!(d.output().is_empty());
    }
}
