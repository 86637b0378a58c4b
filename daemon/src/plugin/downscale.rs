//! `downscale`: box-filters frames by an integer factor (previews for dashboards, notebooks and
//! snapshots without touching the full-resolution stream).

use panoptes_config::DownscaleConfig;
use panoptes_proto::{Stream, pixel_format};

use super::{Input, Plugin, PluginError};
use crate::publish::StreamSpec;
use crate::source::Outputs;

/// The downscaler.
#[derive(Debug)]
pub struct Downscale {
    factor: u32,
    out_w: u32,
    out_h: u32,
    bpp: u32,
    pixel_format: u32,
    /// One output row of per-channel sums, reused for every row (allocated once).
    sums: Vec<u32>,
}

impl Downscale {
    /// Configures the plugin for frames of `input`'s size and format.
    pub fn new(c: &DownscaleConfig, input: &StreamSpec) -> Result<Self, PluginError> {
        let bpp = match input.pixel_format {
            pixel_format::GRAY8 | pixel_format::RGB8 | pixel_format::BGR8 | pixel_format::RGBA8 => {
                pixel_format::bytes_per_pixel(input.pixel_format).unwrap_or(1)
            }
            other => {
                return Err(PluginError::Input(format!(
                    "downscale takes gray8, rgb8, bgr8 or rgba8 frames, not {}",
                    pixel_format::name(other)
                )));
            }
        };
        let (out_w, out_h) = (input.width / c.factor, input.height / c.factor);
        if out_w == 0 || out_h == 0 {
            return Err(PluginError::Input(format!(
                "a {}x{} frame is smaller than the factor {}",
                input.width, input.height, c.factor
            )));
        }
        Ok(Downscale {
            factor: c.factor,
            out_w,
            out_h,
            bpp,
            pixel_format: input.pixel_format,
            sums: vec![0; (out_w * bpp) as usize],
        })
    }
}

impl Plugin for Downscale {
    fn outputs(&self) -> Vec<StreamSpec> {
        vec![StreamSpec {
            stream: Stream::Frames,
            max_len: u64::from(self.out_w * self.out_h * self.bpp),
            width: self.out_w,
            height: self.out_h,
            pixel_format: self.pixel_format,
        }]
    }

    fn process(&mut self, input: Input<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        let Input::Frame { header, data } = input else {
            return Ok(());
        };
        let (f, bpp) = (self.factor as usize, self.bpp as usize);
        let (ow, oh) = (self.out_w as usize, self.out_h as usize);
        if header.pixel_format != self.pixel_format
            || header.width / self.factor != self.out_w
            || header.height / self.factor != self.out_h
            || (header.stride as usize) < header.width as usize * bpp
            || data.len() < header.stride as usize * header.height as usize
        {
            return Err(PluginError::Input(
                "input frame geometry changed since configure".into(),
            ));
        }
        let stride = header.stride as usize;
        let area = (f * f) as u32;
        let mut loan = out.frames().loan(ow * oh * bpp)?;
        {
            let hdr = loan.header_mut();
            hdr.t_us = header.t_us;
            hdr.width = self.out_w;
            hdr.height = self.out_h;
            hdr.stride = self.out_w * self.bpp;
            hdr.pixel_format = self.pixel_format;
            hdr.exposure_us = header.exposure_us;
            hdr.dropped_before = header.dropped_before;
        }
        let dst = loan.payload_mut();
        for (oy, dst_row) in dst.chunks_exact_mut(ow * bpp).enumerate() {
            self.sums.fill(0);
            for sy in oy * f..oy * f + f {
                let src_row = &data[sy * stride..sy * stride + ow * f * bpp];
                for (ox, block) in src_row.chunks_exact(f * bpp).enumerate() {
                    let acc = &mut self.sums[ox * bpp..ox * bpp + bpp];
                    for px in block.chunks_exact(bpp) {
                        for (a, &v) in acc.iter_mut().zip(px) {
                            *a += u32::from(v);
                        }
                    }
                }
            }
            for (d, &s) in dst_row.iter_mut().zip(&self.sums) {
                *d = ((s + area / 2) / area) as u8;
            }
        }
        loan.send()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panoptes_config::DownscaleConfig;

    #[test]
    fn rejects_unsupported_formats_and_tiny_frames() {
        let spec = |pf, w, h| StreamSpec {
            stream: Stream::Frames,
            max_len: 0,
            width: w,
            height: h,
            pixel_format: pf,
        };
        let c = DownscaleConfig { factor: 4 };
        assert!(Downscale::new(&c, &spec(pixel_format::NV12, 64, 64)).is_err());
        assert!(Downscale::new(&c, &spec(pixel_format::RGB8, 3, 64)).is_err());
        let d = Downscale::new(&c, &spec(pixel_format::RGB8, 64, 32)).expect("valid");
        assert_eq!((d.out_w, d.out_h, d.sums.len()), (16, 8, 48));
    }
}
