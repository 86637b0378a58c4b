//! Decoders (MJPEG with zune-jpeg, H.264 with openh264 built from its bundled source) that
//! write into a caller-provided buffer (a loaned sample), the encoders the device emulator
//! uses to make MJPEG and H.264 streams at test time, and the colour conversions between
//! them (BT.601 limited range, as openh264's converter).

use openh264::decoder::{DecodedYUV, Decoder};
use openh264::encoder::{Encoder, EncoderConfig};
use openh264::formats::{YUVSlices, YUVSource};
use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::DecoderOptions;

/// What decoded frames are written as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OutputFormat {
    /// 8-bit RGB, 3 bytes per pixel.
    Rgb8,
    /// NV12: full-resolution Y plane, then interleaved UV at half resolution.
    Nv12,
}

impl OutputFormat {
    /// Bytes of one `width` x `height` image (even sizes for NV12).
    #[must_use]
    pub const fn image_len(self, width: u32, height: u32) -> usize {
        let (w, h) = (width as usize, height as usize);
        match self {
            OutputFormat::Rgb8 => w * h * 3,
            OutputFormat::Nv12 => w * h + w * h.div_ceil(2),
        }
    }

    /// Bytes per row of the first plane.
    #[must_use]
    pub const fn stride(self, width: u32) -> u32 {
        match self {
            OutputFormat::Rgb8 => width * 3,
            OutputFormat::Nv12 => width,
        }
    }
}

/// Why a frame could not be decoded. `Copy`, no strings: decoding runs on the hot path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The compressed data is corrupt or unsupported.
    #[error("the {0} bitstream could not be decoded")]
    Corrupt(&'static str),
    /// The picture is not of the negotiated size.
    #[error("decoded {got_w}x{got_h}, expected {want_w}x{want_h}")]
    Size {
        /// Decoded width.
        got_w: u32,
        /// Decoded height.
        got_h: u32,
        /// Expected width.
        want_w: u32,
        /// Expected height.
        want_h: u32,
    },
    /// The output buffer is too small.
    #[error("output buffer of {got} bytes, {need} needed")]
    Output {
        /// Its length.
        got: usize,
        /// What the image needs.
        need: usize,
    },
    /// The decoder needs more data before it outputs a picture (H.264 without a picture yet).
    #[error("no picture yet")]
    NoPicture,
    /// The decoder could not be created.
    #[error("the decoder could not be created")]
    Init,
}

fn check_out(out: &[u8], format: OutputFormat, w: u32, h: u32) -> Result<(), DecodeError> {
    let need = format.image_len(w, h);
    if out.len() < need {
        return Err(DecodeError::Output {
            got: out.len(),
            need,
        });
    }
    Ok(())
}

/// MJPEG (baseline/progressive JPEG) into RGB8 or NV12.
#[derive(Debug)]
pub struct MjpegDecoder {
    /// Full-resolution YCbCr for the NV12 output (allocated on first NV12 use, then reused).
    scratch: Vec<u8>,
}

impl Default for MjpegDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl MjpegDecoder {
    /// A decoder.
    #[must_use]
    pub fn new() -> Self {
        MjpegDecoder {
            scratch: Vec::new(),
        }
    }

    /// Decodes `jpeg`, which must be `width` x `height`, into `out` as `format`.
    ///
    /// # Errors
    /// [`DecodeError`].
    pub fn decode(
        &mut self,
        jpeg: &[u8],
        width: u32,
        height: u32,
        format: OutputFormat,
        out: &mut [u8],
    ) -> Result<(), DecodeError> {
        check_out(out, format, width, height)?;
        let colorspace = match format {
            OutputFormat::Rgb8 => ColorSpace::RGB,
            OutputFormat::Nv12 => ColorSpace::YCbCr,
        };
        let options = DecoderOptions::default()
            .jpeg_set_out_colorspace(colorspace)
            .set_max_width(1 << 14)
            .set_max_height(1 << 14);
        let mut d = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(jpeg), options);
        d.decode_headers()
            .map_err(|_| DecodeError::Corrupt("jpeg"))?;
        let (w, h) = d
            .dimensions()
            .map(|(w, h)| (w as u32, h as u32))
            .ok_or(DecodeError::Corrupt("jpeg"))?;
        if (w, h) != (width, height) {
            return Err(DecodeError::Size {
                got_w: w,
                got_h: h,
                want_w: width,
                want_h: height,
            });
        }
        let n = (w * h * 3) as usize;
        match format {
            OutputFormat::Rgb8 => d
                .decode_into(&mut out[..n])
                .map_err(|_| DecodeError::Corrupt("jpeg")),
            OutputFormat::Nv12 => {
                if self.scratch.len() < n {
                    self.scratch.resize(n, 0);
                }
                d.decode_into(&mut self.scratch[..n])
                    .map_err(|_| DecodeError::Corrupt("jpeg"))?;
                ycbcr_to_nv12(&self.scratch[..n], w as usize, h as usize, out);
                Ok(())
            }
        }
    }
}

/// Full-resolution interleaved YCbCr (JFIF full range) to NV12 (limited range, chroma
/// averaged over 2x2).
fn ycbcr_to_nv12(src: &[u8], w: usize, h: usize, out: &mut [u8]) {
    let full_to_y = |v: u8| (16 + (u32::from(v) * 219 + 127) / 255) as u8;
    let full_to_c = |s: u32| (16 + (s * 224 + 510) / 1020) as u8;
    let (y_plane, uv_plane) = out.split_at_mut(w * h);
    for (row, dst) in src.chunks_exact(w * 3).zip(y_plane.chunks_exact_mut(w)) {
        for (px, d) in row.chunks_exact(3).zip(dst.iter_mut()) {
            *d = full_to_y(px[0]);
        }
    }
    for cy in 0..h.div_ceil(2) {
        let r0 = 2 * cy;
        let r1 = (r0 + 1).min(h - 1);
        for cx in 0..w.div_ceil(2) {
            let c0 = 2 * cx;
            let c1 = (c0 + 1).min(w - 1);
            let at = |r: usize, c: usize, k: usize| u32::from(src[(r * w + c) * 3 + k]);
            let cb = at(r0, c0, 1) + at(r0, c1, 1) + at(r1, c0, 1) + at(r1, c1, 1);
            let cr = at(r0, c0, 2) + at(r0, c1, 2) + at(r1, c0, 2) + at(r1, c1, 2);
            let o = cy * w + 2 * cx;
            uv_plane[o] = full_to_c(cb);
            if o + 1 < uv_plane.len() {
                uv_plane[o + 1] = full_to_c(cr);
            }
        }
    }
}

/// H.264 (Annex B access units) into RGB8 or NV12, with openh264.
pub struct H264Decoder {
    inner: Decoder,
}

impl std::fmt::Debug for H264Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Decoder").finish_non_exhaustive()
    }
}

impl H264Decoder {
    /// A decoder (openh264 built from the bundled source).
    ///
    /// # Errors
    /// [`DecodeError::Init`].
    pub fn new() -> Result<Self, DecodeError> {
        Ok(H264Decoder {
            inner: Decoder::new().map_err(|_| DecodeError::Init)?,
        })
    }

    /// Decodes one access unit that must give a `width` x `height` picture into `out`.
    ///
    /// # Errors
    /// [`DecodeError::NoPicture`] when the unit held only parameter sets, others otherwise.
    pub fn decode(
        &mut self,
        access_unit: &[u8],
        width: u32,
        height: u32,
        format: OutputFormat,
        out: &mut [u8],
    ) -> Result<(), DecodeError> {
        check_out(out, format, width, height)?;
        let pic = self
            .inner
            .decode(access_unit)
            .map_err(|_| DecodeError::Corrupt("h264"))?
            .ok_or(DecodeError::NoPicture)?;
        write_picture(&pic, width, height, format, out)
    }
}

fn write_picture(
    pic: &DecodedYUV<'_>,
    width: u32,
    height: u32,
    format: OutputFormat,
    out: &mut [u8],
) -> Result<(), DecodeError> {
    let (w, h) = pic.dimensions();
    if (w as u32, h as u32) != (width, height) {
        return Err(DecodeError::Size {
            got_w: w as u32,
            got_h: h as u32,
            want_w: width,
            want_h: height,
        });
    }
    match format {
        OutputFormat::Rgb8 => {
            pic.write_rgb8(&mut out[..w * h * 3]);
        }
        OutputFormat::Nv12 => {
            let (ys, us, vs) = pic.strides();
            i420_planes_to_nv12(pic.y(), ys, pic.u(), us, pic.v(), vs, w, h, out);
        }
    }
    Ok(())
}

/// Copies I420 planes (with strides) into a packed NV12 image.
#[allow(clippy::too_many_arguments)] // Three planes with their strides and a size.
pub fn i420_planes_to_nv12(
    y: &[u8],
    y_stride: usize,
    u: &[u8],
    u_stride: usize,
    v: &[u8],
    v_stride: usize,
    w: usize,
    h: usize,
    out: &mut [u8],
) {
    let (y_out, uv_out) = out.split_at_mut(w * h);
    for (r, dst) in y_out.chunks_exact_mut(w).enumerate() {
        dst.copy_from_slice(&y[r * y_stride..r * y_stride + w]);
    }
    let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
    for r in 0..ch {
        let dst = &mut uv_out[r * w..r * w + 2 * cw];
        let us = &u[r * u_stride..r * u_stride + cw];
        let vs = &v[r * v_stride..r * v_stride + cw];
        for ((pair, &cu), &cv) in dst.chunks_exact_mut(2).zip(us).zip(vs) {
            pair[0] = cu;
            pair[1] = cv;
        }
    }
}

/// RGB8 to I420 (planar Y, U, V; U and V at half resolution), BT.601 limited range, chroma
/// averaged over 2x2. `out` holds `w*h + 2*(w/2)*(h/2)` bytes; sizes must be even.
pub fn rgb_to_i420(rgb: &[u8], w: usize, h: usize, out: &mut [u8]) {
    let (y_plane, rest) = out.split_at_mut(w * h);
    let (u_plane, v_plane) = rest.split_at_mut((w / 2) * (h / 2));
    for (src, dst) in rgb.chunks_exact(w * 3).zip(y_plane.chunks_exact_mut(w)) {
        for (px, d) in src.chunks_exact(3).zip(dst.iter_mut()) {
            let (r, g, b) = (i32::from(px[0]), i32::from(px[1]), i32::from(px[2]));
            *d = (((66 * r + 129 * g + 25 * b + 128) >> 8) + 16) as u8;
        }
    }
    let cw = w / 2;
    for cy in 0..h / 2 {
        for cx in 0..cw {
            let mut s = [0i32; 3];
            for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                let o = ((2 * cy + dy) * w + 2 * cx + dx) * 3;
                for k in 0..3 {
                    s[k] += i32::from(rgb[o + k]);
                }
            }
            let (r, g, b) = (s[0], s[1], s[2]);
            u_plane[cy * cw + cx] = ((((-38 * r - 74 * g + 112 * b) / 4 + 128) >> 8) + 128) as u8;
            v_plane[cy * cw + cx] = ((((112 * r - 94 * g - 18 * b) / 4 + 128) >> 8) + 128) as u8;
        }
    }
}

/// I420 to NV12 (both packed, even sizes).
pub fn i420_to_nv12(i420: &[u8], w: usize, h: usize, out: &mut [u8]) {
    let (y, rest) = i420.split_at(w * h);
    let (u, v) = rest.split_at((w / 2) * (h / 2));
    i420_planes_to_nv12(y, w, u, w / 2, v, w / 2, w, h, out);
}

/// Peak signal-to-noise ratio of two equally long 8-bit images, dB (infinite when equal).
#[must_use]
pub fn psnr_db(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len(), "PSNR of images of different sizes");
    let se: u64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = i64::from(x) - i64::from(y);
            (d * d) as u64
        })
        .sum();
    if se == 0 {
        return f64::INFINITY;
    }
    let mse = se as f64 / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse).log10()
}

/// Whether an Annex-B access unit holds an IDR slice (NAL type 5): a point where decoding can
/// start.
#[must_use]
pub fn h264_is_idr(access_unit: &[u8]) -> bool {
    let b = access_unit;
    let mut i = 0;
    while i + 3 < b.len() {
        if b[i] == 0 && b[i + 1] == 0 && b[i + 2] == 1 {
            if b[i + 3] & 0x1F == 5 {
                return true;
            }
            i += 3;
        } else {
            i += 1;
        }
    }
    false
}

/// Why an encoder failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The encoder could not be created or configured.
    #[error("the encoder could not be created")]
    Init,
    /// Encoding a picture failed.
    #[error("encoding failed")]
    Encode,
}

/// H.264 encoder (openh264, constrained-baseline-like stream: every `intra_period`-th frame
/// an IDR with SPS/PPS) for the emulator.
pub struct H264Encoder {
    inner: Encoder,
    width: usize,
    height: usize,
}

impl std::fmt::Debug for H264Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Encoder")
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

impl H264Encoder {
    /// An encoder of `width` x `height` (even) at `fps` and `bitrate_bps`, an IDR every
    /// `intra_period` frames.
    ///
    /// # Errors
    /// [`EncodeError::Init`].
    pub fn new(
        width: usize,
        height: usize,
        fps: f32,
        bitrate_bps: u32,
        intra_period: u32,
    ) -> Result<Self, EncodeError> {
        use openh264::encoder::{BitRate, FrameRate, IntraFramePeriod, RateControlMode, UsageType};
        let config = EncoderConfig::new()
            .bitrate(BitRate::from_bps(bitrate_bps))
            .max_frame_rate(FrameRate::from_hz(fps))
            .rate_control_mode(RateControlMode::Bitrate)
            .usage_type(UsageType::CameraVideoRealTime)
            .skip_frames(false)
            .intra_frame_period(IntraFramePeriod::from_num_frames(intra_period));
        let inner = Encoder::with_api_config(openh264::OpenH264API::from_source(), config)
            .map_err(|_| EncodeError::Init)?;
        Ok(H264Encoder {
            inner,
            width,
            height,
        })
    }

    /// Encodes one I420 picture; appends the access unit (Annex B) to `out`.
    ///
    /// # Errors
    /// [`EncodeError::Encode`].
    pub fn encode_i420(&mut self, i420: &[u8], out: &mut Vec<u8>) -> Result<(), EncodeError> {
        let (w, h) = (self.width, self.height);
        let (y, rest) = i420.split_at(w * h);
        let (u, v) = rest.split_at((w / 2) * (h / 2));
        let src = YUVSlices::new((y, u, v), (w, h), (w, w / 2, w / 2));
        let bits = self.inner.encode(&src).map_err(|_| EncodeError::Encode)?;
        bits.write_vec(out);
        Ok(())
    }
}

/// Encodes RGB8 as a baseline JPEG (4:2:0) of `quality` (1-100) for the emulator.
///
/// # Errors
/// [`EncodeError::Encode`].
pub fn encode_jpeg(
    rgb: &[u8],
    w: u16,
    h: u16,
    quality: u8,
    out: &mut Vec<u8>,
) -> Result<(), EncodeError> {
    let mut enc = jpeg_encoder::Encoder::new(out, quality);
    enc.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_2);
    enc.encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|_| EncodeError::Encode)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests panic on unexpected errors")]
mod tests {
    use super::*;

    /// A smooth test picture with edges: gradients plus a few blocks.
    fn picture(w: usize, h: usize, t: usize) -> Vec<u8> {
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let o = (y * w + x) * 3;
                let block = ((x + t * 4) / 32 + y / 32).is_multiple_of(2);
                rgb[o] = (x * 255 / w) as u8;
                rgb[o + 1] = (y * 255 / h) as u8;
                rgb[o + 2] = if block { 200 } else { 40 };
            }
        }
        rgb
    }

    #[test]
    fn h264_round_trip_is_faithful_in_nv12_and_rgb() {
        let (w, h) = (320, 160);
        let mut enc = H264Encoder::new(w, h, 30.0, 4_000_000, 10).unwrap();
        let mut dec = H264Decoder::new().unwrap();
        let mut i420 = vec![0u8; w * h * 3 / 2];
        let mut truth = vec![0u8; w * h * 3 / 2];
        let mut nv12 = vec![0u8; w * h * 3 / 2];
        let mut rgb_out = vec![0u8; w * h * 3];
        for t in 0..5 {
            let rgb = picture(w, h, t);
            rgb_to_i420(&rgb, w, h, &mut i420);
            i420_to_nv12(&i420, w, h, &mut truth);
            let mut au = Vec::new();
            enc.encode_i420(&i420, &mut au).unwrap();
            assert_eq!(h264_is_idr(&au), t == 0, "frame {t}");
            dec.decode(&au, w as u32, h as u32, OutputFormat::Nv12, &mut nv12)
                .unwrap();
            let p = psnr_db(&truth, &nv12);
            assert!(p > 35.0, "frame {t}: {p:.1} dB");
            let mut dec2 = H264Decoder::new().unwrap();
            if t == 0 {
                dec2.decode(&au, w as u32, h as u32, OutputFormat::Rgb8, &mut rgb_out)
                    .unwrap();
                let p = psnr_db(&rgb, &rgb_out);
                assert!(p > 30.0, "rgb {p:.1} dB");
            }
        }
        // Wrong size and garbage are errors, not panics.
        let mut enc = H264Encoder::new(w, h, 30.0, 4_000_000, 10).unwrap();
        let mut au = Vec::new();
        enc.encode_i420(&i420, &mut au).unwrap();
        let mut dec = H264Decoder::new().unwrap();
        assert!(matches!(
            dec.decode(&au, 64, 64, OutputFormat::Nv12, &mut nv12),
            Err(DecodeError::Size { got_w: 320, .. })
        ));
        assert!(matches!(
            dec.decode(&au, 320, 160, OutputFormat::Nv12, &mut [0u8; 10]),
            Err(DecodeError::Output { .. })
        ));
    }

    #[test]
    fn mjpeg_round_trip_in_rgb_and_nv12() {
        let (w, h) = (96, 64);
        let rgb = picture(w, h, 0);
        let mut jpeg = Vec::new();
        encode_jpeg(&rgb, w as u16, h as u16, 95, &mut jpeg).unwrap();
        let mut d = MjpegDecoder::new();
        let mut out = vec![0u8; w * h * 3];
        d.decode(&jpeg, w as u32, h as u32, OutputFormat::Rgb8, &mut out)
            .unwrap();
        assert!(psnr_db(&rgb, &out) > 30.0, "{}", psnr_db(&rgb, &out));
        let mut i420 = vec![0u8; w * h * 3 / 2];
        rgb_to_i420(&rgb, w, h, &mut i420);
        let mut truth = vec![0u8; w * h * 3 / 2];
        i420_to_nv12(&i420, w, h, &mut truth);
        let mut nv12 = vec![0u8; w * h * 3 / 2];
        d.decode(&jpeg, w as u32, h as u32, OutputFormat::Nv12, &mut nv12)
            .unwrap();
        assert!(psnr_db(&truth, &nv12) > 33.0, "{}", psnr_db(&truth, &nv12));
        assert!(matches!(
            d.decode(&jpeg, 10, 10, OutputFormat::Rgb8, &mut out),
            Err(DecodeError::Size { .. })
        ));
        assert_eq!(
            d.decode(
                &jpeg[..20],
                w as u32,
                h as u32,
                OutputFormat::Rgb8,
                &mut out
            ),
            Err(DecodeError::Corrupt("jpeg"))
        );
    }

    #[test]
    fn psnr_of_known_error() {
        let a = [100u8; 100];
        let mut b = a;
        b[0] = 110; // MSE = 1
        assert!((psnr_db(&a, &b) - 48.13).abs() < 0.01);
        assert!(psnr_db(&a, &a).is_infinite());
    }
}
