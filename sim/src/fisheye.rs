//! An ideal dual-fisheye camera rendering a [`PanoramaScene`].
//!
//! # Geometry
//!
//! One RGB8 frame of `width x height` (`width = 2 * height`, stride `3 * width`) holds two
//! square lens images side by side: lens 0 (front, looking along world `+x`, longitude 0) in
//! columns `0..height`, lens 1 (back, looking along world `-x`, longitude pi) in columns
//! `height..width` ([`LensGeometry::x_offset`]). World axes are those of [`crate::scene`]:
//! `x` forward, `y` left, `z` up.
//!
//! Each lens follows the ideal equidistant model `r = f * theta` (`theta` the angle from the
//! optical axis, `r` the distance from the principal point in pixels) with
//! `f = (height / 2) / (fov / 2 in radians)`, so the image circle of the full field of view
//! touches the four sides of the lens square. Pixels use OpenCV's convention: pixel centres at
//! integer coordinates, `u` to the right and `v` down within the lens square (frame column =
//! `x_offset + u`), principal point at the centre, `cx = cy = (height - 1) / 2`. A pixel is
//! inside the image circle when `sqrt((u-cx)^2 + (v-cy)^2) <= height / 2`; outside it is
//! black.
//!
//! The lens (camera) frame is OpenCV's: `x` right, `y` down, `z` along the optical axis. For
//! pixel `(u, v)`: `mx = (u - cx) / fx`, `my = (v - cy) / fy`, `theta = sqrt(mx^2 + my^2)`,
//! and the ray is `(sin(theta) * mx / theta, sin(theta) * my / theta, cos(theta))` in the lens
//! frame, `rotation_world_from_lens * ray` in the world:
//!
//! - front lens: camera `z -> +x`, camera `x` (right) `-> -y`, camera `y` (down) `-> -z`,
//!   `R = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]`;
//! - back lens: camera `z -> -x`, camera `x -> +y`, camera `y -> -z`,
//!   `R = [[0, 0, -1], [1, 0, 0], [0, -1, 0]]` (the front lens turned by pi about `z`).
//!
//! Colours are sampled with the nearest texel of the direction (see
//! [`crate::scene::lon_lat_to_texel`]), so a rendered pixel equals the truth texture exactly.
//!
//! ```
//! use panoptes_sim::{DualFisheyeParams, DualFisheyeRenderer, PanoramaScene};
//! let scene = PanoramaScene::new(7, 512, 256)?;
//! let r = DualFisheyeRenderer::new(DualFisheyeParams { width: 256, height: 128, fov_deg: 195.0 },
//!     scene.texture_size())?;
//! let front = r.lens(0);
//! assert_eq!((front.cx, front.x_offset), (63.5, 0));
//! let d = front.pixel_to_world(front.cx, front.cy).unwrap();
//! assert!((d[0] - 1.0).abs() < 1e-12); // the centre of the front lens looks along +x
//! let mut frame = vec![0u8; r.frame_len()];
//! r.render(&scene, &mut frame)?;
//! # Ok::<(), panoptes_sim::SimError>(())
//! ```

use core::ops::Range;

use crate::SimError;
use crate::scene::{PanoramaScene, direction_to_lon_lat, lon_lat_to_texel};

/// Parameters of a [`DualFisheyeRenderer`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DualFisheyeParams {
    /// Frame width in pixels (`2 * height`).
    pub width: u32,
    /// Frame height in pixels (each lens image is `height x height`); even.
    pub height: u32,
    /// Field of view of each lens, degrees, `90..=250`.
    pub fov_deg: f64,
}

impl Default for DualFisheyeParams {
    fn default() -> Self {
        Self {
            width: 3840,
            height: 1920,
            fov_deg: 195.0,
        }
    }
}

/// The intrinsics and pose of one lens, as data. See the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LensGeometry {
    /// Focal length in pixels, `(height / 2) / (fov_deg / 2 in radians)`.
    pub fx: f64,
    /// Equal to `fx` (square pixels).
    pub fy: f64,
    /// Principal point column within the lens square, `(height - 1) / 2`.
    pub cx: f64,
    /// Principal point row, `(height - 1) / 2`.
    pub cy: f64,
    /// Field of view, degrees.
    pub fov_deg: f64,
    /// Width of the lens image in pixels (= `height`).
    pub width: u32,
    /// Height of the lens image in pixels.
    pub height: u32,
    /// Frame column of the lens image's column 0 (0 for the front lens, `height` for the back).
    pub x_offset: u32,
    /// Rotation taking lens-frame vectors to world-frame vectors (row-major).
    pub rotation_world_from_lens: [[f64; 3]; 3],
}

impl LensGeometry {
    /// Radius of the image circle in pixels (`height / 2`).
    #[must_use]
    pub fn circle_radius_px(&self) -> f64 {
        f64::from(self.height) / 2.0
    }

    /// Whether lens-local pixel `(u, v)` lies inside the image circle.
    #[must_use]
    pub fn inside_circle(&self, u: f64, v: f64) -> bool {
        let (du, dv) = (u - self.cx, v - self.cy);
        let r = self.circle_radius_px();
        du * du + dv * dv <= r * r
    }

    /// The unit world direction seen by lens-local pixel `(u, v)`, `None` outside the circle.
    #[must_use]
    pub fn pixel_to_world(&self, u: f64, v: f64) -> Option<[f64; 3]> {
        if !self.inside_circle(u, v) {
            return None;
        }
        let mx = (u - self.cx) / self.fx;
        let my = (v - self.cy) / self.fy;
        let theta = (mx * mx + my * my).sqrt();
        let ray = if theta > 0.0 {
            let s = theta.sin() / theta;
            [s * mx, s * my, theta.cos()]
        } else {
            [0.0, 0.0, 1.0]
        };
        Some(mat_vec(&self.rotation_world_from_lens, ray))
    }

    /// The lens-local pixel `(u, v)` seeing world direction `d`, `None` when `d` is outside the
    /// field of view.
    #[must_use]
    pub fn world_to_pixel(&self, d: [f64; 3]) -> Option<(f64, f64)> {
        let r = &self.rotation_world_from_lens;
        // Lens-frame ray = R^T d.
        let ray: [f64; 3] =
            core::array::from_fn(|c| r[0][c] * d[0] + r[1][c] * d[1] + r[2][c] * d[2]);
        let n = (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt();
        let theta = (ray[2] / n).clamp(-1.0, 1.0).acos();
        if theta > self.fov_deg.to_radians() / 2.0 {
            return None;
        }
        let rho = (ray[0] * ray[0] + ray[1] * ray[1]).sqrt();
        if rho == 0.0 {
            return Some((self.cx, self.cy));
        }
        Some((
            self.cx + self.fx * theta * ray[0] / rho,
            self.cy + self.fy * theta * ray[1] / rho,
        ))
    }
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    core::array::from_fn(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

/// Front lens: camera z -> world +x, camera x -> world -y, camera y -> world -z.
const R_FRONT: [[f64; 3]; 3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
/// Back lens: camera z -> world -x, camera x -> world +y, camera y -> world -z.
const R_BACK: [[f64; 3]; 3] = [[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];

/// Renders a [`PanoramaScene`] as a dual-fisheye frame through a lookup table built once.
#[derive(Debug, Clone)]
pub struct DualFisheyeRenderer {
    params: DualFisheyeParams,
    tex_size: (u32, u32),
    lenses: [LensGeometry; 2],
    /// Per row: lens-local columns `x0..x1` inside the image circle (same for both lenses).
    spans: Vec<(u32, u32)>,
    /// Per row: index of the row's first entry in `lut`.
    row_start: Vec<usize>,
    /// Texture byte offsets of the in-circle pixels, row by row, lens 0 then lens 1.
    lut: Vec<u32>,
}

impl DualFisheyeRenderer {
    /// Validates `params` and builds the lookup table for a scene texture of `scene_tex_size`
    /// (`(width, height)`, as [`PanoramaScene::texture_size`] returns).
    ///
    /// # Errors
    /// [`SimError::InvalidFisheyeSize`], [`SimError::InvalidFov`], or
    /// [`SimError::InvalidTextureSize`] for a texture that no [`PanoramaScene`] can have.
    pub fn new(params: DualFisheyeParams, scene_tex_size: (u32, u32)) -> Result<Self, SimError> {
        let DualFisheyeParams {
            width,
            height,
            fov_deg,
        } = params;
        if !(2..=16384).contains(&height) || !height.is_multiple_of(2) || width != 2 * height {
            return Err(SimError::InvalidFisheyeSize { width, height });
        }
        if !fov_deg.is_finite() || !(90.0..=250.0).contains(&fov_deg) {
            return Err(SimError::InvalidFov { fov_deg });
        }
        let (tw, th) = scene_tex_size;
        if !(8..=32768).contains(&tw) || !tw.is_multiple_of(2) || th != tw / 2 {
            return Err(SimError::InvalidTextureSize {
                width: tw,
                height: th,
            });
        }
        let half = f64::from(height) / 2.0;
        let f = half / (fov_deg.to_radians() / 2.0);
        let c = (f64::from(height) - 1.0) / 2.0;
        let lens = |x_offset, rotation_world_from_lens| LensGeometry {
            fx: f,
            fy: f,
            cx: c,
            cy: c,
            fov_deg,
            width: height,
            height,
            x_offset,
            rotation_world_from_lens,
        };
        let lenses = [lens(0, R_FRONT), lens(height, R_BACK)];

        let mut spans = Vec::with_capacity(height as usize);
        let mut row_start = Vec::with_capacity(height as usize + 1);
        let mut lut = Vec::new();
        for v in 0..height {
            let vf = f64::from(v);
            let inside: Vec<u32> = (0..height)
                .filter(|&u| lenses[0].inside_circle(f64::from(u), vf))
                .collect();
            let span = match (inside.first(), inside.last()) {
                (Some(&a), Some(&b)) => (a, b + 1),
                _ => (0, 0),
            };
            spans.push(span);
            row_start.push(lut.len());
            for l in &lenses {
                for u in span.0..span.1 {
                    let d = l
                        .pixel_to_world(f64::from(u), vf)
                        .unwrap_or([1.0, 0.0, 0.0]);
                    let (lon, lat) = direction_to_lon_lat(d);
                    let (col, row) = lon_lat_to_texel(lon, lat, tw, th);
                    // At most 32768 * 16384 * 3 < 2^32 bytes: fits (saturate defensively).
                    let off = (u64::from(row) * u64::from(tw) + u64::from(col)) * 3;
                    lut.push(u32::try_from(off).unwrap_or(u32::MAX));
                }
            }
        }
        row_start.push(lut.len());
        Ok(Self {
            params,
            tex_size: scene_tex_size,
            lenses,
            spans,
            row_start,
            lut,
        })
    }

    /// The parameters.
    #[must_use]
    pub fn params(&self) -> DualFisheyeParams {
        self.params
    }

    /// Bytes of one frame, `width * height * 3`.
    #[must_use]
    pub fn frame_len(&self) -> usize {
        self.params.width as usize * self.params.height as usize * 3
    }

    /// Bytes per row, `width * 3`.
    #[must_use]
    pub fn stride(&self) -> usize {
        self.params.width as usize * 3
    }

    /// Geometry of lens `i` (0 = front, 1 = back; any other index gives the back lens).
    #[must_use]
    pub fn lens(&self, i: usize) -> LensGeometry {
        self.lenses[i.min(1)]
    }

    /// Renders the whole frame into `out` (`frame_len()` bytes), writing every byte and reading
    /// none. Allocates nothing.
    ///
    /// # Errors
    /// [`SimError::OutputSizeMismatch`] or [`SimError::TextureSizeMismatch`]; `out` is left
    /// untouched then.
    pub fn render(&self, scene: &PanoramaScene, out: &mut [u8]) -> Result<(), SimError> {
        self.render_rows(scene, 0..self.params.height, out)
    }

    /// Renders frame rows `rows` into `out`, which holds exactly those rows
    /// (`rows.len() * stride()` bytes), so that threads can render disjoint bands of one frame.
    ///
    /// # Errors
    /// [`SimError::InvalidRowRange`], [`SimError::OutputSizeMismatch`] or
    /// [`SimError::TextureSizeMismatch`]; `out` is left untouched then.
    pub fn render_rows(
        &self,
        scene: &PanoramaScene,
        rows: Range<u32>,
        out: &mut [u8],
    ) -> Result<(), SimError> {
        let h = self.params.height;
        if rows.start > rows.end || rows.end > h {
            return Err(SimError::InvalidRowRange {
                start: rows.start,
                end: rows.end,
                height: h,
            });
        }
        let stride = self.stride();
        let expected = (rows.end - rows.start) as usize * stride;
        if out.len() != expected {
            return Err(SimError::OutputSizeMismatch {
                expected,
                actual: out.len(),
            });
        }
        if scene.texture_size() != self.tex_size {
            return Err(SimError::TextureSizeMismatch {
                expected_width: self.tex_size.0,
                expected_height: self.tex_size.1,
                actual_width: scene.texture_size().0,
                actual_height: scene.texture_size().1,
            });
        }
        let tex = scene.texture();
        let lens_bytes = h as usize * 3;
        for (row_out, v) in out.chunks_exact_mut(stride).zip(rows) {
            let (x0, x1) = self.spans[v as usize];
            let (x0, x1) = (x0 as usize * 3, x1 as usize * 3);
            let n = (x1 - x0) / 3;
            let lut = &self.lut[self.row_start[v as usize]..self.row_start[v as usize + 1]];
            let (lut0, lut1) = lut.split_at(n);
            for (lens_out, lut) in row_out.chunks_exact_mut(lens_bytes).zip([lut0, lut1]) {
                lens_out[..x0].fill(0);
                lens_out[x1..].fill(0);
                gather(&mut lens_out[x0..x1], lut, tex);
            }
        }
        Ok(())
    }
}

/// `out[3k..3k+3] = tex[lut[k]..lut[k]+3]`, four pixels at a time: four 4-byte loads packed
/// into three 4-byte stores (fewer instructions per pixel keeps more texture loads in flight).
#[inline(always)]
fn gather(out: &mut [u8], lut: &[u32], tex: &[u8]) {
    let mut out_quads = out.chunks_exact_mut(12);
    let mut lut_quads = lut.chunks_exact(4);
    for (o, l) in (&mut out_quads).zip(&mut lut_quads) {
        let p = [
            load4(tex, l[0]),
            load4(tex, l[1]),
            load4(tex, l[2]),
            load4(tex, l[3]),
        ];
        let w0 = (p[0] & 0x00FF_FFFF) | (p[1] << 24);
        let w1 = ((p[1] >> 8) & 0xFFFF) | (p[2] << 16);
        let w2 = ((p[2] >> 16) & 0xFF) | (p[3] << 8);
        o[0..4].copy_from_slice(&w0.to_le_bytes());
        o[4..8].copy_from_slice(&w1.to_le_bytes());
        o[8..12].copy_from_slice(&w2.to_le_bytes());
    }
    for (px, &o) in out_quads
        .into_remainder()
        .chunks_exact_mut(3)
        .zip(lut_quads.remainder())
    {
        px.copy_from_slice(&load4(tex, o).to_le_bytes()[..3]);
    }
}

/// The 3 bytes of texture at byte offset `o` in the low 24 bits (black when out of range).
#[inline]
fn load4(tex: &[u8], o: u32) -> u32 {
    let o = o as usize;
    match tex.get(o..o + 4) {
        Some(b) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        None => match tex.get(o..o + 3) {
            Some(b) => u32::from_le_bytes([b[0], b[1], b[2], 0]),
            None => 0,
        },
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]
mod tests {
    use super::*;

    fn setup(h: u32, fov_deg: f64) -> (PanoramaScene, DualFisheyeRenderer, Vec<u8>) {
        let scene = PanoramaScene::new(11, 1024, 512).unwrap();
        let params = DualFisheyeParams {
            width: 2 * h,
            height: h,
            fov_deg,
        };
        let r = DualFisheyeRenderer::new(params, scene.texture_size()).unwrap();
        let mut frame = vec![0xAB; r.frame_len()];
        r.render(&scene, &mut frame).unwrap();
        (scene, r, frame)
    }

    fn px(frame: &[u8], w: u32, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * w as usize + x as usize) * 3;
        [frame[i], frame[i + 1], frame[i + 2]]
    }

    #[test]
    fn validates_params() {
        let t = (1024, 512);
        let p = |width, height, fov_deg| DualFisheyeParams {
            width,
            height,
            fov_deg,
        };
        assert!(DualFisheyeRenderer::new(p(100, 51, 195.0), t).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 60, 195.0), t).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, 89.0), t).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, 251.0), t).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, f64::NAN), t).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, 195.0), (100, 49)).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, 250.0), t).is_ok());
        let r = DualFisheyeRenderer::new(p(100, 50, 195.0), t).unwrap();
        let scene = PanoramaScene::new(0, 512, 256).unwrap();
        let mut out = vec![0; r.frame_len()];
        assert!(matches!(
            r.render(&scene, &mut out),
            Err(SimError::TextureSizeMismatch { .. })
        ));
        assert!(matches!(
            r.render(&scene, &mut out[1..]),
            Err(SimError::OutputSizeMismatch { .. })
        ));
    }

    /// Independent analytic geometry: direction of frame pixel (x, y) per the module docs.
    fn analytic_direction(h: u32, fov_deg: f64, x: u32, y: u32) -> Option<[f64; 3]> {
        let back = x >= h;
        let u = f64::from(if back { x - h } else { x });
        let v = f64::from(y);
        let c = (f64::from(h) - 1.0) / 2.0;
        let f = f64::from(h) / 2.0 / (fov_deg.to_radians() / 2.0);
        let (du, dv) = (u - c, v - c);
        let r = (du * du + dv * dv).sqrt();
        if r > f64::from(h) / 2.0 {
            return None;
        }
        let theta = r / f;
        let phi = dv.atan2(du); // angle in the image, from +u towards +v (down)
        // Lens frame: x right, y down, z forward.
        let (cx, cy, cz) = (
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        );
        // Front: world = (cz, -cx, -cy); back: world = (-cz, cx, -cy).
        Some(if back { [-cz, cx, -cy] } else { [cz, -cx, -cy] })
    }

    #[test]
    fn geometry_matches_truth_texture() {
        let (h, fov) = (256, 195.0);
        let (scene, _, frame) = setup(h, fov);
        let (tw, th) = scene.texture_size();
        let truth = scene.truth_texture_at(0);
        let mut checked = 0;
        for y in (0..h).step_by(3) {
            for x in (0..2 * h).step_by(5) {
                let got = px(&frame, 2 * h, x, y);
                let Some(d) = analytic_direction(h, fov, x, y) else {
                    assert_eq!(got, [0, 0, 0], "outside the circle at ({x}, {y})");
                    continue;
                };
                let lon = (-d[1]).atan2(d[0]);
                let lat = d[2].clamp(-1.0, 1.0).asin();
                let uu = (lon + core::f64::consts::PI) / core::f64::consts::TAU * f64::from(tw);
                let vv =
                    (core::f64::consts::FRAC_PI_2 - lat) / core::f64::consts::PI * f64::from(th);
                // Skip directions within rounding distance of a texel boundary.
                let near = |a: f64| (a - a.round()).abs() < 1e-6;
                if near(uu) || near(vv) {
                    continue;
                }
                let col = (uu.floor() as i64).rem_euclid(i64::from(tw)) as usize;
                let row = (vv.floor() as i64).clamp(0, i64::from(th) - 1) as usize;
                let i = (row * tw as usize + col) * 3;
                assert_eq!(got, truth[i..i + 3], "pixel ({x}, {y})");
                checked += 1;
            }
        }
        assert!(checked > 5000);
    }

    #[test]
    fn lens_centres_and_circle() {
        let (h, fov) = (256, 195.0);
        let (scene, r, frame) = setup(h, fov);
        let (tw, th) = scene.texture_size();
        let front = r.lens(0);
        let back = r.lens(1);
        assert_eq!(front.cx, 127.5);
        assert_eq!(back.x_offset, h);
        // The centre of the front lens looks at lon 0, lat 0; of the back lens at lon pi.
        let d = front.pixel_to_world(front.cx, front.cy).unwrap();
        assert_eq!(direction_to_lon_lat(d), (0.0, 0.0));
        let d = back.pixel_to_world(back.cx, back.cy).unwrap();
        let (lon, lat) = direction_to_lon_lat(d);
        assert!((lon.abs() - core::f64::consts::PI).abs() < 1e-12 && lat.abs() < 1e-12);
        // Pixel (128, 128) of the front lens sits just right of and below the centre: it sees
        // slightly right (-y, so lon > 0) and down (lat < 0).
        let d = front.pixel_to_world(128.0, 128.0).unwrap();
        assert!(d[1] < 0.0 && d[2] < 0.0);
        let (lon, lat) = direction_to_lon_lat(d);
        assert!(lon > 0.0 && lat < 0.0);
        // A pixel right of the back lens' centre sees +y (the back lens looks along -x).
        let d = back.pixel_to_world(200.0, back.cy).unwrap();
        assert!(d[1] > 0.0 && d[0] < 0.0);
        let (c, rr) = lon_lat_to_texel(lon, lat, tw, th);
        let i = (rr as usize * tw as usize + c as usize) * 3;
        assert_eq!(px(&frame, 2 * h, 128, 128), scene.texture()[i..i + 3]);
        // Top of the front lens circle sees up, at theta = fov/2 > 90 degrees: behind the zenith.
        let d = front.pixel_to_world(front.cx, 0.0).unwrap();
        assert!(d[2] > 0.99 && d[0] < 0.0);
        // Corners are black, and the round trip works.
        for (x, y) in [(0, 0), (h - 1, 0), (h, h - 1), (2 * h - 1, h - 1), (h, 0)] {
            assert_eq!(px(&frame, 2 * h, x, y), [0, 0, 0]);
        }
        for (u, v) in [(10.0, 128.0), (200.0, 30.0), (127.5, 127.5)] {
            for l in [front, back] {
                let d = l.pixel_to_world(u, v).unwrap();
                let (u2, v2) = l.world_to_pixel(d).unwrap();
                assert!((u - u2).abs() < 1e-9 && (v - v2).abs() < 1e-9);
            }
        }
        assert!(front.world_to_pixel([-1.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn render_rows_matches_render() {
        let (scene, r, frame) = setup(64, 220.0);
        let stride = r.stride();
        let mut band = vec![0u8; 10 * stride];
        r.render_rows(&scene, 20..30, &mut band).unwrap();
        assert_eq!(band, frame[20 * stride..30 * stride]);
        assert!(r.render_rows(&scene, 60..65, &mut band).is_err());
    }

    #[test]
    fn writes_every_byte() {
        let (scene, r, _) = setup(64, 195.0);
        let mut a = vec![0x00; r.frame_len()];
        let mut b = vec![0xFF; r.frame_len()];
        r.render(&scene, &mut a).unwrap();
        r.render(&scene, &mut b).unwrap();
        assert_eq!(a, b);
    }
}
