//! `dual-fisheye`: the two lenses of one side-by-side frame stitched into one equirectangular
//! panorama.
//!
//! Built once (constructor): for every output pixel the ray, each lens's float map and its
//! angular distance from the lens's edge (`fov / 2 - theta`). Pixels one lens alone sees go
//! into one *primary* lookup table over the whole frame (so the SIMD remap does most of the
//! image in one pass); pixels both lenses see (the overlap) are listed, with both lenses' maps
//! packed into two small tables and the feathering weight of lens 0:
//! `w0 = d0 / (d0 + d1)` (`d` the angle from each lens's edge), or with `blend_deg = B`,
//! `w0 = clamp(1/2 + (d0 - d1) / (2 B), 0, 1)`.
//!
//! Per frame (no allocation): remap both overlap tables into two small buffers; estimate the
//! per-channel ratio of lens 0 to lens 1 from their means over the overlap (pixels with no
//! channel below 8 or above 247), smooth its logarithm over time (`gain_smoothing`), clamp it
//! to `1/gain_max..=gain_max`, and split it into gains `1/sqrt(r)` (lens 0) and `sqrt(r)`
//! (lens 1); remap the primary table into the output; scale each lens's pixels by its gain
//! (skipped when both gains round to 1); blend the overlap
//! `w0 g0 a + (1 - w0) g1 b` into place.

use panoptes_config::{DualFisheyeConfig, Half};
use panoptes_optics::view_rotation;
use panoptes_optics::{View, nalgebra::Vector3};
use panoptes_proto::{FrameHeader, Stream};
use panoptes_remap::{Lut, Remapper};
use tracing::info;

use super::lens::{self, Formats, Lens};
use super::{Input, Plugin, PluginError};
use crate::publish::StreamSpec;
use crate::source::Outputs;

/// Width of the packed overlap tables, pixels.
const OVERLAP_COLS: usize = 1024;
/// Fixed-point bits of the per-lens gains of the gain pass.
const GAIN_BITS: u32 = 10;
/// Fewest overlap pixels an estimate needs.
const MIN_GAIN_SAMPLES: u64 = 256;

/// Which lens an output pixel comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
enum Class {
    Lens0 = 0,
    Lens1 = 1,
    Blend = 2,
    None = 3,
}

/// A run of output pixels of one row from one lens: pixel index, length, lens.
#[derive(Debug, Clone, Copy)]
struct Run {
    start: u32,
    len: u32,
    lens: u8,
}

/// The stitcher (usable without shared memory: [`Stitcher::stitch_into`]).
#[derive(Debug)]
pub struct Stitcher {
    formats: Formats,
    in_w: u32,
    in_h: u32,
    out_w: u32,
    out_h: u32,
    remapper: Remapper,
    primary: Lut,
    /// Single-lens runs, for the gain pass.
    runs: Vec<Run>,
    /// Output pixel index of each overlap pixel.
    ov_index: Vec<u32>,
    /// Lens 0's weight of each overlap pixel.
    ov_w0: Vec<f32>,
    ov_lut: [Lut; 2],
    ov_buf: [Vec<u8>; 2],
    gain_on: bool,
    smoothing: f64,
    max_ratio: f64,
    /// Smoothed `ln(ratio)` per channel, `None` before the first estimate.
    log_ratio: Option<[f64; 4]>,
    gains: [[f32; 4]; 2],
}

impl Stitcher {
    /// Builds the tables for frames like `input` (the expensive part, once).
    pub fn new(c: &DualFisheyeConfig, input: &StreamSpec) -> Result<Self, PluginError> {
        let started = std::time::Instant::now();
        let formats = Formats::of(input.pixel_format, "dual-fisheye")?;
        let cal = lens::calibration(&c.calib, c.fov_deg, input)?;
        let names: [String; 2] = match c.cameras.as_slice() {
            [a, b] => [a.clone(), b.clone()],
            _ => ["0".to_owned(), "1".to_owned()],
        };
        if cal.cameras.len() < 2 {
            return Err(PluginError::Input(
                "dual-fisheye needs a calibration with two cameras".into(),
            ));
        }
        let lenses = [
            lens::select(&cal, &names[0], Half::Left, input)?,
            lens::select(&cal, &names[1], Half::Right, input)?,
        ];
        let (w, h) = (c.width as usize, c.height as usize);
        let view = View::Equirect {
            width: c.width,
            height: c.height,
        };
        let ref_from_pano = view_rotation(c.yaw, c.pitch, c.roll);
        let threads = c.threads as usize;
        let maps = [
            lens::frame_map(&lenses[0], &view, &ref_from_pano, threads, "dual-fisheye"),
            lens::frame_map(&lenses[1], &view, &ref_from_pano, threads, "dual-fisheye"),
        ];
        let edge = |l: &Lens, ray: &Vector3<f64>| {
            let cam = l.cam_from_ref * ray;
            l.model.max_angle() - cam.z.clamp(-1.0, 1.0).acos()
        };
        let blend = c.blend_deg.to_radians();
        let mut primary = vec![[f32::NAN; 2]; w * h];
        let mut runs = Vec::new();
        let mut ov_index = Vec::new();
        let mut ov_w0 = Vec::new();
        let mut ov_maps: [Vec<[f32; 2]>; 2] = [Vec::new(), Vec::new()];
        for v in 0..h {
            let mut run: Option<Run> = None;
            for u in 0..w {
                let i = v * w + u;
                let ok = [!maps[0][i][0].is_nan(), !maps[1][i][0].is_nan()];
                let class = match ok {
                    [true, false] => Class::Lens0,
                    [false, true] => Class::Lens1,
                    [false, false] => Class::None,
                    [true, true] => {
                        let ray = ref_from_pano * view.ray(u as f64, v as f64);
                        let d0 = edge(&lenses[0], &ray).max(0.0);
                        let d1 = edge(&lenses[1], &ray).max(0.0);
                        let w0 = if blend > 0.0 {
                            (0.5 + (d0 - d1) / (2.0 * blend)).clamp(0.0, 1.0)
                        } else if d0 + d1 > 0.0 {
                            d0 / (d0 + d1)
                        } else {
                            0.5
                        };
                        if w0 >= 1.0 - 1.0 / 512.0 {
                            Class::Lens0
                        } else if w0 <= 1.0 / 512.0 {
                            Class::Lens1
                        } else {
                            ov_index.push(i as u32);
                            ov_w0.push(w0 as f32);
                            ov_maps[0].push(maps[0][i]);
                            ov_maps[1].push(maps[1][i]);
                            Class::Blend
                        }
                    }
                };
                match class {
                    Class::Lens0 => primary[i] = maps[0][i],
                    Class::Lens1 => primary[i] = maps[1][i],
                    Class::Blend | Class::None => {}
                }
                let lens_id = class as u8;
                match &mut run {
                    Some(r) if r.lens == lens_id => r.len += 1,
                    _ => {
                        if let Some(r) = run.take()
                            && r.lens < 2
                        {
                            runs.push(r);
                        }
                        run = Some(Run {
                            start: i as u32,
                            len: 1,
                            lens: lens_id,
                        });
                    }
                }
            }
            if let Some(r) = run
                && r.lens < 2
            {
                runs.push(r);
            }
        }
        drop(maps);
        let (fw, fh) = (input.width as usize, input.height as usize);
        let primary = Lut::from_map(&primary, w, h, fw, fh).map_err(lens::remap_error)?;
        // The overlap, packed into rows of OVERLAP_COLS (padding maps to the border).
        let n = ov_index.len();
        let rows = n.div_ceil(OVERLAP_COLS).max(1);
        let ov_lut = ov_maps.map(|mut m| {
            m.resize(rows * OVERLAP_COLS, [f32::NAN; 2]);
            Lut::from_map(&m, OVERLAP_COLS, rows, fw, fh)
        });
        let [l0, l1] = ov_lut;
        let ov_lut = [
            l0.map_err(lens::remap_error)?,
            l1.map_err(lens::remap_error)?,
        ];
        let buf = vec![0u8; rows * OVERLAP_COLS * formats.out_bpp];
        info!(
            width = w,
            height = h,
            overlap_px = n,
            ms = started.elapsed().as_millis() as u64,
            "dual-fisheye: lookup tables built"
        );
        Ok(Stitcher {
            formats,
            in_w: input.width,
            in_h: input.height,
            out_w: c.width,
            out_h: c.height,
            remapper: lens::remapper(c.threads)?,
            primary,
            runs,
            ov_index,
            ov_w0,
            ov_lut,
            ov_buf: [buf.clone(), buf],
            gain_on: c.gain,
            smoothing: c.gain_smoothing,
            max_ratio: c.gain_max,
            log_ratio: None,
            gains: [[1.0; 4]; 2],
        })
    }

    /// Output bytes per frame.
    #[must_use]
    pub fn frame_len(&self) -> usize {
        self.out_w as usize * self.out_h as usize * self.formats.out_bpp
    }

    /// Output pixel format code.
    #[must_use]
    pub fn output_format(&self) -> u32 {
        self.formats.output
    }

    /// Output pixels in the blended overlap.
    #[must_use]
    pub fn overlap_pixels(&self) -> usize {
        self.ov_index.len()
    }

    /// Whether output pixel `index` (row-major) is blended from both lenses.
    #[must_use]
    pub fn is_overlap(&self, index: usize) -> bool {
        self.ov_index.binary_search(&(index as u32)).is_ok()
    }

    /// The gains applied to the last frame, `[lens][channel]`.
    #[must_use]
    pub fn gains(&self) -> [[f32; 4]; 2] {
        self.gains
    }

    /// Stitches the frame `data` (described by `header`) into `out` ([`Self::frame_len`] bytes,
    /// every byte written). No allocation.
    pub fn stitch_into(
        &mut self,
        header: &FrameHeader,
        data: &[u8],
        out: &mut [u8],
    ) -> Result<(), PluginError> {
        let src = self.formats.source(header, data, self.in_w, self.in_h)?;
        if out.len() != self.frame_len() {
            return Err(PluginError::Input("output size mismatch".into()));
        }
        let ch = self.formats.out_bpp;
        let n = self.ov_index.len();
        if n > 0 {
            for (lut, buf) in self.ov_lut.iter().zip(self.ov_buf.iter_mut()) {
                self.remapper
                    .remap(lut, &src, buf, OVERLAP_COLS * ch)
                    .map_err(lens::remap_error)?;
            }
            if self.gain_on {
                self.estimate_gains(n, ch);
            }
        }
        let stride = self.out_w as usize * ch;
        self.remapper
            .remap(&self.primary, &src, out, stride)
            .map_err(lens::remap_error)?;
        self.apply_gains(out, ch);
        self.blend(out, ch);
        Ok(())
    }

    /// Updates the smoothed lens-to-lens ratio from the overlap buffers.
    fn estimate_gains(&mut self, n: usize, ch: usize) {
        let mut sums = [[0u64; 4]; 2];
        let mut count = 0u64;
        let (a, b) = (&self.ov_buf[0][..n * ch], &self.ov_buf[1][..n * ch]);
        for (pa, pb) in a.chunks_exact(ch).zip(b.chunks_exact(ch)) {
            let usable = pa.iter().chain(pb).all(|&v| (8..=247).contains(&v));
            if usable {
                for c in 0..ch {
                    sums[0][c] += u64::from(pa[c]);
                    sums[1][c] += u64::from(pb[c]);
                }
                count += 1;
            }
        }
        if count < MIN_GAIN_SAMPLES {
            return;
        }
        let lim = self.max_ratio.ln();
        let mut measured = [0.0f64; 4];
        for c in 0..ch {
            let r = sums[0][c] as f64 / sums[1][c].max(1) as f64;
            measured[c] = r.ln().clamp(-lim, lim);
        }
        let smoothed = match self.log_ratio {
            None => measured,
            Some(prev) => {
                let s = self.smoothing;
                core::array::from_fn(|c| (s * prev[c] + (1.0 - s) * measured[c]).clamp(-lim, lim))
            }
        };
        self.log_ratio = Some(smoothed);
        for (c, l) in smoothed.iter().enumerate().take(ch) {
            let half = (l / 2.0).exp();
            self.gains[0][c] = (1.0 / half) as f32;
            self.gains[1][c] = half as f32;
        }
    }

    /// Scales each lens's single-lens pixels by its gains (`GAIN_BITS` fixed point).
    fn apply_gains(&self, out: &mut [u8], ch: usize) {
        let one = 1u32 << GAIN_BITS;
        let q = |g: f32| (f64::from(g) * f64::from(one)).round() as u32;
        let gq: [[u32; 4]; 2] =
            core::array::from_fn(|l| core::array::from_fn(|c| q(self.gains[l][c])));
        if gq.iter().all(|g| g[..ch].iter().all(|&v| v == one)) {
            return;
        }
        // 48 bytes hold whole pixels of 1, 3 or 4 channels: one gain pattern per lens.
        let pattern: [[u32; 48]; 2] =
            core::array::from_fn(|l| core::array::from_fn(|k| gq[l][k % ch]));
        let round = 1u32 << (GAIN_BITS - 1);
        let scale = |bytes: &mut [u8], g: &[u32]| {
            for (b, &g) in bytes.iter_mut().zip(g) {
                *b = ((u32::from(*b) * g + round) >> GAIN_BITS).min(255) as u8;
            }
        };
        for r in &self.runs {
            let (s, e) = (r.start as usize * ch, (r.start + r.len) as usize * ch);
            let g = &pattern[usize::from(r.lens)];
            let mut chunks = out[s..e].chunks_exact_mut(48);
            for chunk in &mut chunks {
                scale(chunk, g);
            }
            scale(chunks.into_remainder(), g);
        }
    }

    /// Writes the feathered overlap.
    fn blend(&self, out: &mut [u8], ch: usize) {
        let n = self.ov_index.len();
        let (a, b) = (&self.ov_buf[0][..n * ch], &self.ov_buf[1][..n * ch]);
        let [g0, g1] = self.gains;
        for (((&idx, &w0), pa), pb) in self
            .ov_index
            .iter()
            .zip(&self.ov_w0)
            .zip(a.chunks_exact(ch))
            .zip(b.chunks_exact(ch))
        {
            let o = idx as usize * ch;
            for c in 0..ch {
                let v = w0 * g0[c] * f32::from(pa[c]) + (1.0 - w0) * g1[c] * f32::from(pb[c]);
                out[o + c] = (v + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
}

impl Plugin for Stitcher {
    fn outputs(&self) -> Vec<StreamSpec> {
        vec![StreamSpec {
            stream: Stream::Frames,
            max_len: self.frame_len() as u64,
            width: self.out_w,
            height: self.out_h,
            pixel_format: self.formats.output,
        }]
    }

    fn process(&mut self, input: Input<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        let Input::Frame { header, data } = input else {
            return Ok(());
        };
        let mut loan = out.frames().loan(self.frame_len())?;
        self.formats
            .stamp(loan.header_mut(), header, self.out_w, self.out_h, 1);
        // Dropping the loan on error returns it unsent.
        self.stitch_into(header, data, loan.payload_mut())?;
        loan.send()?;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly")]
mod tests {
    use super::*;
    use panoptes_proto::pixel_format;
    use panoptes_sim::{DualFisheyeParams, DualFisheyeRenderer, PanoramaScene};

    use crate::plugin::lens::testing::{header, spec};

    /// PSNR of `a` against `b` over the pixels `keep` selects.
    fn psnr(a: &[u8], b: &[u8], keep: impl Fn(usize) -> bool) -> f64 {
        let (mut se, mut n) = (0.0f64, 0u64);
        for (p, (x, y)) in a.chunks_exact(3).zip(b.chunks_exact(3)).enumerate() {
            if keep(p) {
                for c in 0..3 {
                    let d = f64::from(x[c]) - f64::from(y[c]);
                    se += d * d;
                }
                n += 3;
            }
        }
        10.0 * (255.0f64 * 255.0 / (se / n as f64).max(1e-12)).log10()
    }

    struct Setup {
        scene: PanoramaScene,
        frame: Vec<u8>,
        w: u32,
        h: u32,
    }

    /// A 1108x554 sim frame: about one fisheye pixel per texel of the 1024x512 texture.
    fn setup() -> Setup {
        let (w, h) = (1108, 554);
        let mut scene = PanoramaScene::new(5, 1024, 512).unwrap();
        scene.update(250_000);
        let r = DualFisheyeRenderer::new(
            DualFisheyeParams {
                width: w,
                height: h,
                fov_deg: 195.0,
            },
            scene.texture_size(),
        )
        .unwrap();
        let mut frame = vec![0; r.frame_len()];
        r.render(&scene, &mut frame).unwrap();
        Setup { scene, frame, w, h }
    }

    fn config() -> DualFisheyeConfig {
        DualFisheyeConfig {
            width: 1024,
            height: 512,
            ..DualFisheyeConfig::default()
        }
    }

    #[test]
    fn stitches_the_sim_panorama() {
        let s = setup();
        let mut st = Stitcher::new(&config(), &spec(s.w, s.h, pixel_format::RGB8)).unwrap();
        assert_eq!(st.frame_len(), 1024 * 512 * 3);
        // 195-degree lenses overlap by 15 degrees around both seams.
        let n = st.overlap_pixels();
        assert!(n > 2 * 40 * 512 && n < 1024 * 512 / 3, "{n} overlap pixels");
        let mut out = vec![0u8; st.frame_len()];
        st.stitch_into(
            &header(s.w, s.h, pixel_format::RGB8, s.w * 3),
            &s.frame,
            &mut out,
        )
        .unwrap();
        let truth = s.scene.texture();
        let away = psnr(&out, truth, |p| !st.is_overlap(p));
        let seam = psnr(&out, truth, |p| st.is_overlap(p));
        // The scene's 255-contrast grid lines and checkers, nearest-sampled by the simulated
        // lenses at about one pixel per texel, bound this (flat areas agree to about 50 dB);
        // the band around the seam (lens edges, the +-90 degree meridians) is a little worse
        // for either lens alone, and blending improves on both.
        eprintln!("PSNR away from the seam {away:.2} dB, across it {seam:.2} dB");
        assert!(away > 20.0 && seam > away - 4.0, "{away} {seam}");
        // Same exposure in both lenses: gains stay 1.
        for g in st.gains() {
            assert!(g[..3].iter().all(|&g| (g - 1.0).abs() < 0.02), "{g:?}");
        }
    }

    #[test]
    fn gain_compensation_equalises_a_darker_lens() {
        let mut s = setup();
        let (w, h) = (s.w as usize, s.h as usize);
        // The right (back) lens at 80 %.
        for row in s.frame.chunks_exact_mut(w * 3) {
            for v in &mut row[h * 3..] {
                *v = (f64::from(*v) * 0.8).round() as u8;
            }
        }
        let c = DualFisheyeConfig {
            gain_smoothing: 0.5,
            ..config()
        };
        let mut st = Stitcher::new(&c, &spec(s.w, s.h, pixel_format::RGB8)).unwrap();
        let mut out = vec![0u8; st.frame_len()];
        let hdr = header(s.w, s.h, pixel_format::RGB8, s.w * 3);
        for _ in 0..10 {
            st.stitch_into(&hdr, &s.frame, &mut out).unwrap();
        }
        let [g0, g1] = st.gains();
        for c in 0..3 {
            let ratio = g1[c] / g0[c];
            assert!((ratio - 1.25).abs() < 0.03, "channel {c}: {g0:?} {g1:?}");
        }
        // Without compensation the back half is visibly darker; with it the means agree.
        let mean = |img: &[u8], cols: std::ops::Range<usize>| {
            let (mut s, mut n) = (0u64, 0u64);
            for row in img.chunks_exact(1024 * 3).skip(128).take(256) {
                for v in &row[cols.start * 3..cols.end * 3] {
                    s += u64::from(*v);
                    n += 1;
                }
            }
            s as f64 / n as f64
        };
        let truth = s.scene.texture();
        let front = mean(&out, 400..624) / mean(truth, 400..624);
        let back = mean(&out, 0..112) / mean(truth, 0..112);
        assert!((front / back - 1.0).abs() < 0.03, "{front} {back}");
        let plain = DualFisheyeConfig { gain: false, ..c };
        let mut st = Stitcher::new(&plain, &spec(s.w, s.h, pixel_format::RGB8)).unwrap();
        st.stitch_into(&hdr, &s.frame, &mut out).unwrap();
        let front = mean(&out, 400..624) / mean(truth, 400..624);
        let back = mean(&out, 0..112) / mean(truth, 0..112);
        assert!((front / back - 1.25).abs() < 0.03, "{front} {back}");
    }

    #[test]
    fn gains_are_clamped_and_nv12_is_read() {
        let s = setup();
        let (w, h) = (s.w as usize, s.h as usize);
        // NV12 of the frame's luma only (grey), the back lens at half brightness.
        let mut nv12 = vec![128u8; w * h + w * h / 2];
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) * 3;
                let l =
                    (u32::from(s.frame[i]) + u32::from(s.frame[i + 1]) + u32::from(s.frame[i + 2]))
                        / 3;
                let l = if x >= h { l / 2 } else { l };
                nv12[y * w + x] = (16 + l * 219 / 255) as u8;
            }
        }
        let c = DualFisheyeConfig {
            gain_max: 1.2,
            gain_smoothing: 0.0,
            ..config()
        };
        let mut st = Stitcher::new(&c, &spec(s.w, s.h, pixel_format::NV12)).unwrap();
        assert_eq!(st.output_format(), pixel_format::RGB8);
        let mut out = vec![0u8; st.frame_len()];
        st.stitch_into(&header(s.w, s.h, pixel_format::NV12, s.w), &nv12, &mut out)
            .unwrap();
        let [g0, g1] = st.gains();
        assert!((g1[0] / g0[0] - 1.2).abs() < 1e-3, "{g0:?} {g1:?}");
        // The wrong geometry is refused.
        assert!(
            st.stitch_into(
                &header(s.w, s.h, pixel_format::RGB8, s.w * 3),
                &s.frame,
                &mut out
            )
            .is_err()
        );
        let e = Stitcher::new(&c, &spec(s.h, s.h, pixel_format::RGB8)).unwrap_err();
        assert!(e.to_string().contains("width = 2 * height"), "{e}");
    }
}
