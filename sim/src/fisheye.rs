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
//! Each pixel is the scene's colour at the pixel's exact direction
//! ([`PanoramaScene::color_at_direction`]), a point sample of the band-limited scene; the
//! texture is the same function at the texel centres, so resampling the fisheye at the
//! texture's directions (bilinear at about one pixel per texel) reproduces the texture to
//! within interpolation error, with no aliasing.
//!
//! ```
//! use panoptes_sim::{DualFisheyeParams, DualFisheyeRenderer, PanoramaScene};
//! let scene = PanoramaScene::new(7, 512, 256)?;
//! let r = DualFisheyeRenderer::new(DualFisheyeParams { width: 256, height: 128, fov_deg: 195.0 },
//!     &scene)?;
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
use crate::scene::PanoramaScene;
#[cfg(test)]
use crate::scene::{direction_to_lon_lat, lon_lat_to_texel};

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

/// Renders a [`PanoramaScene`] as a dual-fisheye frame.
///
/// Built once for one scene: the static background is evaluated at every pixel's exact
/// direction ([`PanoramaScene::background_at_direction`]), so each pixel is a point sample of
/// the band-limited scene (no texture lookup, no interpolation error). Per frame the background
/// frame is copied and the moving objects are composited only inside their footprints (a
/// bounding box per object and lens).
#[derive(Debug, Clone)]
pub struct DualFisheyeRenderer {
    params: DualFisheyeParams,
    tex_size: (u32, u32),
    seed: u64,
    lenses: [LensGeometry; 2],
    /// The background frame (`frame_len()` bytes).
    background: Vec<u8>,
}

impl DualFisheyeRenderer {
    /// Validates `params` and renders the static background of `scene` (the expensive part).
    ///
    /// # Errors
    /// [`SimError::InvalidFisheyeSize`] or [`SimError::InvalidFov`].
    pub fn new(params: DualFisheyeParams, scene: &PanoramaScene) -> Result<Self, SimError> {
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
        let stride = width as usize * 3;
        let mut background = vec![0u8; stride * height as usize];
        for (v, row) in background.chunks_exact_mut(stride).enumerate() {
            for (x, px) in row.chunks_exact_mut(3).enumerate() {
                let l = &lenses[usize::from(x >= height as usize)];
                let u = (x - l.x_offset as usize) as f64;
                if let Some(d) = l.pixel_to_world(u, v as f64) {
                    px.copy_from_slice(&scene.background_at_direction(d));
                }
            }
        }
        Ok(Self {
            params,
            tex_size: scene.texture_size(),
            seed: scene.seed(),
            lenses,
            background,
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

    /// Renders the whole frame at the scene's current time ([`PanoramaScene::t_us`]) into
    /// `out` (`frame_len()` bytes), writing every byte and reading none. Allocates nothing.
    ///
    /// # Errors
    /// [`SimError::OutputSizeMismatch`] or [`SimError::TextureSizeMismatch`] (another scene
    /// than the renderer was built for); `out` is left untouched then.
    pub fn render(&self, scene: &PanoramaScene, out: &mut [u8]) -> Result<(), SimError> {
        self.render_rows(scene, 0..self.params.height, out)
    }

    /// Renders the whole frame at time `t_us` (whatever the scene's texture time: the renderer
    /// needs no texture, so a caller that only renders need not [`PanoramaScene::update`]).
    ///
    /// # Errors
    /// As [`Self::render`].
    pub fn render_at(
        &self,
        scene: &PanoramaScene,
        t_us: i64,
        out: &mut [u8],
    ) -> Result<(), SimError> {
        if out.len() != self.frame_len() {
            return Err(SimError::OutputSizeMismatch {
                expected: self.frame_len(),
                actual: out.len(),
            });
        }
        self.check_scene(scene)?;
        self.paint(scene, t_us, 0..self.params.height, None, out);
        Ok(())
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
        self.check_scene(scene)?;
        self.paint(scene, scene.t_us(), rows, None, out);
        Ok(())
    }

    /// Renders lens `lens` (0 front, 1 back) alone at time `t_us` (as [`Self::render_at`]) into
    /// `out`, a square `height x height` RGB8 image (`height * height * 3` bytes, stride `3 * height`): one camera of a pair.
    ///
    /// # Errors
    /// As [`Self::render`], and [`SimError::InvalidRowRange`] for a lens index above 1.
    pub fn render_lens(
        &self,
        scene: &PanoramaScene,
        t_us: i64,
        lens: usize,
        out: &mut [u8],
    ) -> Result<(), SimError> {
        let h = self.params.height;
        if lens > 1 {
            return Err(SimError::InvalidRowRange {
                start: lens as u32,
                end: lens as u32,
                height: 2,
            });
        }
        let expected = h as usize * h as usize * 3;
        if out.len() != expected {
            return Err(SimError::OutputSizeMismatch {
                expected,
                actual: out.len(),
            });
        }
        self.check_scene(scene)?;
        self.paint(scene, t_us, 0..h, Some(lens), out);
        Ok(())
    }

    fn check_scene(&self, scene: &PanoramaScene) -> Result<(), SimError> {
        if scene.texture_size() != self.tex_size || scene.seed() != self.seed {
            return Err(SimError::TextureSizeMismatch {
                expected_width: self.tex_size.0,
                expected_height: self.tex_size.1,
                actual_width: scene.texture_size().0,
                actual_height: scene.texture_size().1,
            });
        }
        Ok(())
    }

    /// Background rows `rows`, then the objects; `only`: one lens into a square image.
    fn paint(
        &self,
        scene: &PanoramaScene,
        t_us: i64,
        rows: Range<u32>,
        only: Option<usize>,
        out: &mut [u8],
    ) {
        let full = self.stride();
        let h = self.params.height as usize;
        let (stride, x0) = match only {
            None => (full, 0),
            Some(l) => (h * 3, self.lenses[l].x_offset as usize * 3),
        };
        for (k, row) in out.chunks_exact_mut(stride).enumerate() {
            let b = (rows.start as usize + k) * full + x0;
            row.copy_from_slice(&self.background[b..b + stride]);
        }
        let places = scene.placements(t_us);
        let n = scene.objects().len().min(crate::scene::MAX_OBJECTS);
        for p in &places[..n] {
            let reach_rad = p.reach_deg(scene.soft_deg()).to_radians();
            for (li, l) in self.lenses.iter().enumerate() {
                if only.is_some_and(|o| o != li) {
                    continue;
                }
                let Some((u0, u1, v0, v1)) = footprint(l, p.dir, reach_rad) else {
                    continue;
                };
                let (v0, v1) = (v0.max(rows.start), v1.min(rows.end));
                let shift = if only.is_some() { 0 } else { l.x_offset };
                for v in v0..v1 {
                    let row = (v - rows.start) as usize * stride;
                    let bg_row = v as usize * full;
                    for u in u0..u1 {
                        let Some(d) = l.pixel_to_world(f64::from(u), f64::from(v)) else {
                            continue;
                        };
                        let b = bg_row + (l.x_offset + u) as usize * 3;
                        let bg = &self.background[b..b + 3];
                        let c = scene.composite(&places[..n], d, [bg[0], bg[1], bg[2]]);
                        let i = row + (shift + u) as usize * 3;
                        out[i..i + 3].copy_from_slice(&c);
                    }
                }
            }
        }
    }
}

/// The lens-local pixel box `(u0, u1, v0, v1)` (half-open, clipped to the lens square) that
/// holds every pixel within `reach_rad` of world direction `dir`, `None` when the lens cannot
/// see any of it.
fn footprint(l: &LensGeometry, dir: [f64; 3], reach_rad: f64) -> Option<(u32, u32, u32, u32)> {
    use core::f64::consts::{FRAC_PI_2, PI};
    let r = &l.rotation_world_from_lens;
    let ray: [f64; 3] =
        core::array::from_fn(|c| r[0][c] * dir[0] + r[1][c] * dir[1] + r[2][c] * dir[2]);
    let theta_c = ray[2].clamp(-1.0, 1.0).acos();
    let half_fov = l.fov_deg.to_radians() / 2.0;
    if theta_c - reach_rad > half_fov {
        return None;
    }
    let r_min = (theta_c - reach_rad).max(0.0) * l.fx;
    let r_max = (theta_c + reach_rad).min(half_fov) * l.fx;
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut add = |rad: f64, phi: f64| {
        let (x, y) = (l.cx + rad * phi.cos(), l.cy + rad * phi.sin());
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    };
    let full =
        theta_c <= reach_rad || theta_c + reach_rad >= PI || reach_rad.sin() >= theta_c.sin();
    if full {
        add(r_max, 0.0);
        add(r_max, PI);
        add(r_max, FRAC_PI_2);
        add(r_max, -FRAC_PI_2);
    } else {
        let phi_c = ray[1].atan2(ray[0]);
        let dphi = (reach_rad.sin() / theta_c.sin()).asin();
        const STEPS: u32 = 32;
        for k in 0..=STEPS {
            let phi = phi_c - dphi + 2.0 * dphi * f64::from(k) / f64::from(STEPS);
            add(r_min, phi);
            add(r_max, phi);
        }
        // The arcs' extremes along the axes.
        for axis in [0.0, FRAC_PI_2, PI, -FRAC_PI_2, -PI] {
            let off = (axis - phi_c + PI).rem_euclid(2.0 * PI) - PI;
            if off.abs() <= dphi {
                add(r_max, axis);
            }
        }
    }
    let n = f64::from(l.height);
    let clip = |a: f64| a.clamp(0.0, n) as u32;
    let (u0, u1) = (clip((x0 - 2.0).floor()), clip((x1 + 3.0).ceil()));
    let (v0, v1) = (clip((y0 - 2.0).floor()), clip((y1 + 3.0).ceil()));
    (u0 < u1 && v0 < v1).then_some((u0, u1, v0, v1))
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
        let r = DualFisheyeRenderer::new(params, &scene).unwrap();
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
        let scene = PanoramaScene::new(0, 1024, 512).unwrap();
        let p = |width, height, fov_deg| DualFisheyeParams {
            width,
            height,
            fov_deg,
        };
        assert!(DualFisheyeRenderer::new(p(100, 51, 195.0), &scene).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 60, 195.0), &scene).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, 89.0), &scene).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, 251.0), &scene).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, f64::NAN), &scene).is_err());
        assert!(DualFisheyeRenderer::new(p(100, 50, 250.0), &scene).is_ok());
        let r = DualFisheyeRenderer::new(p(100, 50, 195.0), &scene).unwrap();
        let mut out = vec![0; r.frame_len()];
        for other in [
            PanoramaScene::new(0, 512, 256).unwrap(),
            PanoramaScene::new(1, 1024, 512).unwrap(),
        ] {
            assert!(matches!(
                r.render(&other, &mut out),
                Err(SimError::TextureSizeMismatch { .. })
            ));
        }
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
    fn pixels_are_the_scene_at_their_direction() {
        let (h, fov) = (256, 195.0);
        let mut scene = PanoramaScene::new(11, 1024, 512).unwrap();
        let params = DualFisheyeParams {
            width: 2 * h,
            height: h,
            fov_deg: fov,
        };
        let r = DualFisheyeRenderer::new(params, &scene).unwrap();
        let mut frame = vec![0xAB; r.frame_len()];
        for t_us in [0, 1_234_567] {
            scene.update(t_us);
            r.render(&scene, &mut frame).unwrap();
            let mut checked = 0;
            for y in 0..h {
                for x in 0..2 * h {
                    let got = px(&frame, 2 * h, x, y);
                    let Some(d) = analytic_direction(h, fov, x, y) else {
                        assert_eq!(got, [0, 0, 0], "outside the circle at ({x}, {y})");
                        continue;
                    };
                    assert_eq!(got, scene.color_at_direction(t_us, d), "pixel ({x}, {y})");
                    checked += 1;
                }
            }
            assert!(checked > 90_000);
        }
    }

    /// Bilinear at a fractional position of an RGB8 image (edge-clamped), as f64.
    fn bilinear(img: &[u8], w: usize, h: usize, x: f64, y: f64, c: usize) -> f64 {
        let (x, y) = (x.clamp(0.0, (w - 1) as f64), y.clamp(0.0, (h - 1) as f64));
        let (x0, y0) = (
            (x.floor() as usize).min(w - 2),
            (y.floor() as usize).min(h - 2),
        );
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at = |xx: usize, yy: usize| f64::from(img[(yy * w + xx) * 3 + c]);
        let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
        let bot = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
        top * (1.0 - fy) + bot * fy
    }

    /// The goal of the band-limited scene: resampling the rendered fisheye bilinearly at every
    /// texel's direction (about one pixel per texel, as the stitcher does) reproduces the truth
    /// texture, here to better than 35 dB, even where the moving objects are.
    #[test]
    fn bilinear_resampling_of_the_fisheye_reproduces_the_texture() {
        let h = 554u32;
        let mut scene = PanoramaScene::new(5, 1024, 512).unwrap();
        scene.update(750_000);
        let params = DualFisheyeParams {
            width: 2 * h,
            height: h,
            fov_deg: 195.0,
        };
        let r = DualFisheyeRenderer::new(params, &scene).unwrap();
        let mut frame = vec![0; r.frame_len()];
        r.render(&scene, &mut frame).unwrap();
        let truth = scene.truth_texture_at(750_000);
        let (mut se, mut n) = (0.0f64, 0u64);
        for row in 0..512 {
            for col in 0..1024 {
                let (lon, lat) = crate::scene::texel_center_lon_lat(col, row, 1024, 512);
                let d = crate::scene::lon_lat_to_direction(lon, lat);
                // The lens that sees it furthest from its edge: 2 pixels clear of the circle.
                let l = if d[0] >= 0.0 { r.lens(0) } else { r.lens(1) };
                let Some((u, v)) = l.world_to_pixel(d) else {
                    continue;
                };
                let (du, dv) = (u - l.cx, v - l.cy);
                if (du * du + dv * dv).sqrt() > l.circle_radius_px() - 2.0 {
                    continue;
                }
                let x = u + f64::from(l.x_offset);
                let i = (row as usize * 1024 + col as usize) * 3;
                for c in 0..3 {
                    let got = bilinear(&frame, 2 * h as usize, h as usize, x, v, c);
                    let e = got - f64::from(truth[i + c]);
                    se += e * e;
                    n += 1;
                }
            }
        }
        let psnr = 10.0 * (255.0f64 * 255.0 / (se / n as f64)).log10();
        assert!(n > 1024 * 512 * 3 * 9 / 10, "{n}");
        assert!(psnr >= 35.0, "PSNR {psnr:.2} dB");
        eprintln!("bilinear resampling of the fisheye: {psnr:.2} dB");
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
        // Pixel (128, 128) holds the scene's colour along its direction, which is close to the
        // texel there (the scene is smooth).
        let d = front.pixel_to_world(128.0, 128.0).unwrap();
        assert_eq!(px(&frame, 2 * h, 128, 128), scene.color_at_direction(0, d));
        let (lon, lat) = direction_to_lon_lat(d);
        let (c, rr) = lon_lat_to_texel(lon, lat, tw, th);
        let i = (rr as usize * tw as usize + c as usize) * 3;
        let texel = &scene.texture()[i..i + 3];
        let near = px(&frame, 2 * h, 128, 128)
            .iter()
            .zip(texel)
            .all(|(a, b)| a.abs_diff(*b) <= 100);
        assert!(near, "{texel:?}");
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
    fn render_lens_is_one_half_of_the_frame() {
        let (mut scene, r, _) = setup(64, 200.0);
        scene.update(2_500_000);
        let mut frame = vec![0u8; r.frame_len()];
        r.render(&scene, &mut frame).unwrap();
        for lens in 0..2 {
            let mut one = vec![0xAB; 64 * 64 * 3];
            r.render_lens(&scene, 2_500_000, lens, &mut one).unwrap();
            for (y, row) in one.chunks_exact(64 * 3).enumerate() {
                let f = y * r.stride() + lens * 64 * 3;
                assert_eq!(row, &frame[f..f + 64 * 3], "lens {lens} row {y}");
            }
        }
        let mut one = vec![0u8; 64 * 64 * 3];
        assert!(r.render_lens(&scene, 0, 2, &mut one).is_err());
        assert!(r.render_lens(&scene, 0, 0, &mut one[1..]).is_err());
        // render_at needs no texture update.
        let mut at = vec![0u8; r.frame_len()];
        let fresh = PanoramaScene::new(11, 1024, 512).unwrap();
        r.render_at(&fresh, 2_500_000, &mut at).unwrap();
        assert_eq!(at, frame);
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
