//! `downscale = N` of an export: an N x N box filter over a frame before it is sent.
//!
//! Packed 8-bit formats (`gray8`, `rgb8`, `bgr8`, `rgba8`) and `nv12` (both planes, the output
//! width and height rounded down to even) are filtered; other formats (compressed, 16-bit,
//! float, several planes) are sent as they are, and the export counts them.

use panoptes_proto::{FrameHeader, pixel_format};

/// The header of the downscaled frame and its payload bytes, or `None` when the format is not
/// filtered (or the frame is smaller than one box).
#[must_use]
pub fn plan(h: &FrameHeader, n: u32) -> Option<(FrameHeader, usize)> {
    if h.plane_count() != 1 || n < 2 {
        return None;
    }
    let (ow, oh, stride, len) = match h.pixel_format {
        pixel_format::GRAY8 | pixel_format::RGB8 | pixel_format::BGR8 | pixel_format::RGBA8 => {
            let bpp = pixel_format::bytes_per_pixel(h.pixel_format)?;
            let (ow, oh) = (h.width / n, h.height / n);
            (ow, oh, ow * bpp, (ow * bpp) as usize * oh as usize)
        }
        pixel_format::NV12 => {
            let (ow, oh) = ((h.width / n) & !1, (h.height / n) & !1);
            (ow, oh, ow, ow as usize * oh as usize * 3 / 2)
        }
        _ => return None,
    };
    let need = pixel_format::image_len(h.pixel_format, h.height, h.stride)?;
    if ow == 0 || oh == 0 || (h.payload_len as u128) < u128::from(need) {
        return None;
    }
    let out = FrameHeader {
        width: ow,
        height: oh,
        stride,
        payload_len: len as u64,
        ..*h
    };
    Some((out, len))
}

/// Box-filters the frame `h` / `src` by `n` into `out` (of the length [`plan`] gave), using
/// `acc` as the row accumulator (resized once, reused).
pub fn run(
    h: &FrameHeader,
    src: &[u8],
    n: u32,
    out_h: &FrameHeader,
    out: &mut [u8],
    acc: &mut Vec<u32>,
) {
    let n = n as usize;
    match h.pixel_format {
        pixel_format::NV12 => {
            let (hh, stride) = (h.height as usize, h.stride as usize);
            let (ow, oh) = (out_h.width as usize, out_h.height as usize);
            let (y_src, uv_src) = src.split_at(stride * hh);
            let (y_out, uv_out) = out.split_at_mut(ow * oh);
            plane(y_src, stride, 1, n, ow, oh, y_out, ow, acc);
            // Chroma: (w/2) x (h/2) samples of 2 bytes, filtered by the same n.
            plane(uv_src, stride, 2, n, ow / 2, oh / 2, uv_out, ow, acc);
        }
        _ => {
            let bpp = pixel_format::bytes_per_pixel(h.pixel_format).unwrap_or(1) as usize;
            plane(
                src,
                h.stride as usize,
                bpp,
                n,
                out_h.width as usize,
                out_h.height as usize,
                out,
                out_h.stride as usize,
                acc,
            );
        }
    }
}

/// One plane of `ch`-byte pixels: each output pixel the rounded mean of an `n` x `n` box.
#[allow(clippy::too_many_arguments, reason = "a kernel's geometry")]
fn plane(
    src: &[u8],
    src_stride: usize,
    ch: usize,
    n: usize,
    ow: usize,
    oh: usize,
    out: &mut [u8],
    out_stride: usize,
    acc: &mut Vec<u32>,
) {
    let row_len = ow * ch;
    acc.clear();
    acc.resize(row_len, 0);
    let area = (n * n) as u32;
    for oy in 0..oh {
        acc.fill(0);
        for dy in 0..n {
            let row = &src[(oy * n + dy) * src_stride..][..ow * n * ch];
            for (ox, box_px) in row.chunks_exact(n * ch).enumerate() {
                let a = &mut acc[ox * ch..][..ch];
                for px in box_px.chunks_exact(ch) {
                    for (s, &v) in a.iter_mut().zip(px) {
                        *s += u32::from(v);
                    }
                }
            }
        }
        let dst = &mut out[oy * out_stride..][..row_len];
        for (d, &s) in dst.iter_mut().zip(acc.iter()) {
            *d = ((s + area / 2) / area) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_box_mean() {
        // 4x2 RGB8, n = 2: two output pixels, each the mean of its 2x2 box.
        let h = FrameHeader {
            width: 4,
            height: 2,
            stride: 12,
            payload_len: 24,
            pixel_format: pixel_format::RGB8,
            ..FrameHeader::default()
        };
        let src: Vec<u8> = (0..24).map(|i| (i * 10) as u8).collect();
        let (oh, len) = plan(&h, 2).expect("filtered");
        assert_eq!((oh.width, oh.height, oh.stride, len), (2, 1, 6, 6));
        let mut out = vec![0u8; len];
        run(&h, &src, 2, &oh, &mut out, &mut Vec::new());
        // Red of the first box: pixels (0,0),(1,0),(0,1),(1,1) = 0, 30, 120, 150 -> 75.
        assert_eq!(out[0], 75);
        // Blue of the second box: 80, 110, 200, 230 -> 155.
        assert_eq!(out[5], 155);
    }

    #[test]
    fn nv12_and_unfiltered_formats() {
        let h = FrameHeader {
            width: 8,
            height: 4,
            stride: 8,
            payload_len: 48,
            pixel_format: pixel_format::NV12,
            ..FrameHeader::default()
        };
        let src = vec![100u8; 48];
        let (oh, len) = plan(&h, 2).expect("filtered");
        assert_eq!((oh.width, oh.height, len), (4, 2, 12));
        let mut out = vec![0u8; len];
        run(&h, &src, 2, &oh, &mut out, &mut Vec::new());
        assert!(out.iter().all(|&v| v == 100));
        let jpeg = FrameHeader {
            pixel_format: pixel_format::MJPEG,
            ..h
        };
        assert!(plan(&jpeg, 2).is_none());
    }
}
