//! A procedural 360-degree scene whose equirectangular texture is known exactly.
//!
//! # Conventions
//!
//! **World frame**: right-handed, `x` forward, `y` to the left, `z` up. Longitude is the
//! azimuth measured from `+x` *towards the right* (`-y`, clockwise seen from above), latitude
//! the elevation: a unit direction `d` has `lon = atan2(-d.y, d.x)` in `(-pi, pi]` and
//! `lat = asin(d.z)` in `[-pi/2, pi/2]`; conversely `d = (cos lat cos lon, -cos lat sin lon,
//! sin lat)`. So `+x` is (0, 0), `-y` (right) is lon +90 degrees, `+y` (left) lon -90 degrees.
//!
//! **Texture**: `W x H` RGB8 with `H = W/2`, row-major, stride `3W`, R first. Longitude grows
//! with the column (from `-pi` at the left edge of column 0 to `+pi` at the right edge of
//! column `W-1`) and latitude falls with the row (`+pi/2` at the top edge of row 0, `-pi/2` at
//! the bottom edge of row `H-1`): the usual 360-video layout, the world as seen from the
//! centre (forward in the middle column, right to the right, not mirrored). Pixel centres sit
//! at half-integers:
//! the centre of column `i`, row `j` is
//! `lon = -pi + (i + 0.5) * 2pi / W`, `lat = pi/2 - (j + 0.5) * pi / H`
//! ([`texel_center_lon_lat`]); a direction falls in texel
//! `i = floor((lon + pi) / 2pi * W) mod W`, `j = clamp(floor((pi/2 - lat) / pi * H), 0, H-1)`
//! ([`lon_lat_to_texel`]). One degree is `W / 360` texels along both axes.
//!
//! **Content** (deterministic from the seed): smooth colour gradients; grid lines every 10
//! degrees of longitude and latitude (the meridian at longitude 0 is red, +-90 blue, 180 magenta,
//! the other meridians white; the equator green, the other parallels near-black), about
//! `1.5 * W / 4096` texels either side of the exact line; a few black-and-white checker patches
//! on top; and a few moving [`MovingObject`]s (discs and squares in texture space) on top of
//! everything.
//!
//! ```
//! use panoptes_sim::PanoramaScene;
//! let mut scene = PanoramaScene::new(1, 512, 256)?;
//! scene.update(500_000);
//! assert_eq!(scene.texture(), &scene.truth_texture_at(500_000)[..]);
//! # Ok::<(), panoptes_sim::SimError>(())
//! ```

use core::f64::consts::{FRAC_PI_2, PI, TAU};

use crate::SimError;
use crate::rng::SplitMix64;

/// Centre (longitude, latitude) in radians of texel `(col, row)` of a `width x height` texture.
#[must_use]
pub fn texel_center_lon_lat(col: u32, row: u32, width: u32, height: u32) -> (f64, f64) {
    let lon = -PI + (f64::from(col) + 0.5) * TAU / f64::from(width);
    let lat = FRAC_PI_2 - (f64::from(row) + 0.5) * PI / f64::from(height);
    (lon, lat)
}

/// The texel `(col, row)` of a `width x height` texture holding direction `(lon, lat)`
/// (radians; any longitude, wrapped).
#[must_use]
pub fn lon_lat_to_texel(lon_rad: f64, lat_rad: f64, width: u32, height: u32) -> (u32, u32) {
    let u = (lon_rad + PI) / TAU * f64::from(width);
    let col = (u.floor() as i64).rem_euclid(i64::from(width)) as u32;
    let v = (FRAC_PI_2 - lat_rad) / PI * f64::from(height);
    let row = (v.floor() as i64).clamp(0, i64::from(height) - 1) as u32;
    (col, row)
}

/// `(lon, lat)` in radians of a world direction (need not be normalised, must be non-zero).
#[must_use]
pub fn direction_to_lon_lat(d: [f64; 3]) -> (f64, f64) {
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let lon = (-d[1]).atan2(d[0]);
    let lat = (d[2] / n).clamp(-1.0, 1.0).asin();
    (lon, lat)
}

/// The unit world direction of `(lon, lat)` in radians (inverse of [`direction_to_lon_lat`]).
#[must_use]
pub fn lon_lat_to_direction(lon_rad: f64, lat_rad: f64) -> [f64; 3] {
    let (cl, sl) = (lat_rad.cos(), lat_rad.sin());
    [cl * lon_rad.cos(), -cl * lon_rad.sin(), sl]
}

/// Shape of a [`MovingObject`], measured in texture space.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// Texels whose centre lies within `radius` of the object's centre.
    Disc,
    /// Texels whose centre lies within `radius` of the centre along both axes.
    Square,
}

/// A uniformly coloured object moving over the panorama.
///
/// At time `t` (seconds) its centre is at
/// `lon = lon0_deg + lon_speed_deg_s * t` (wrapped) and
/// `lat = lat0_deg + lat_amplitude_deg * sin(2pi t / lat_period_s + lat_phase_rad)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingObject {
    /// Disc or square.
    pub shape: Shape,
    /// RGB colour.
    pub color: [u8; 3],
    /// Half-size (radius of the disc, half side of the square), degrees.
    pub radius_deg: f64,
    /// Longitude of the centre at t = 0, degrees.
    pub lon0_deg: f64,
    /// Longitude speed, degrees per second.
    pub lon_speed_deg_s: f64,
    /// Mean latitude of the centre, degrees.
    pub lat0_deg: f64,
    /// Amplitude of the latitude oscillation, degrees.
    pub lat_amplitude_deg: f64,
    /// Period of the latitude oscillation, seconds.
    pub lat_period_s: f64,
    /// Phase of the latitude oscillation, radians.
    pub lat_phase_rad: f64,
}

impl MovingObject {
    /// Centre `(lon, lat)` in degrees at time `t_us` (longitude wrapped into `[-180, 180)`).
    #[must_use]
    pub fn center_deg(&self, t_us: i64) -> (f64, f64) {
        let t_s = t_us as f64 * 1e-6;
        let lon = (self.lon0_deg + self.lon_speed_deg_s * t_s + 180.0).rem_euclid(360.0) - 180.0;
        let lat = self.lat0_deg
            + self.lat_amplitude_deg * (TAU * t_s / self.lat_period_s + self.lat_phase_rad).sin();
        (lon, lat)
    }
}

/// Where an object is in texel units at one time.
#[derive(Debug, Clone, Copy)]
struct Placement {
    /// Centre, continuous texture coordinates (texel centres at half-integers).
    u: f64,
    v: f64,
    r: f64,
}

/// A texel rectangle; columns may wrap (`u0` may be negative or `u1 > W`).
#[derive(Debug, Clone, Copy)]
struct Region {
    u0: i64,
    u1: i64,
    v0: u32,
    v1: u32,
}

/// The procedural panorama. See the [module docs](self) for conventions.
#[derive(Debug, Clone)]
pub struct PanoramaScene {
    width: u32,
    height: u32,
    background: Vec<u8>,
    texture: Vec<u8>,
    objects: Vec<MovingObject>,
    t_us: i64,
}

impl PanoramaScene {
    /// Builds the scene for `seed` at time 0. `tex_height` must be `tex_width / 2` and
    /// `tex_width` even within `8..=32768` (e.g. 4096x2048).
    ///
    /// # Errors
    /// [`SimError::InvalidTextureSize`] for any other size.
    pub fn new(seed: u64, tex_width: u32, tex_height: u32) -> Result<Self, SimError> {
        if !(8..=32768).contains(&tex_width)
            || !tex_width.is_multiple_of(2)
            || tex_height != tex_width / 2
        {
            return Err(SimError::InvalidTextureSize {
                width: tex_width,
                height: tex_height,
            });
        }
        let background = render_background(seed, tex_width, tex_height);
        let objects = make_objects(seed);
        let mut scene = Self {
            width: tex_width,
            height: tex_height,
            texture: background.clone(),
            background,
            objects,
            t_us: 0,
        };
        for k in 0..scene.objects.len() {
            let region = scene.region(scene.placement(k, 0));
            scene.paint_region(region, 0);
        }
        Ok(scene)
    }

    /// Texture `(width, height)` in pixels.
    #[must_use]
    pub fn texture_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The texture at the time of the last [`update`](Self::update) (0 initially): row-major
    /// RGB8, stride `3 * width`.
    #[must_use]
    pub fn texture(&self) -> &[u8] {
        &self.texture
    }

    /// Time of the current texture, microseconds.
    #[must_use]
    pub fn t_us(&self) -> i64 {
        self.t_us
    }

    /// The moving objects (their motion is a pure function of time).
    #[must_use]
    pub fn objects(&self) -> &[MovingObject] {
        &self.objects
    }

    /// The static background (the texture without moving objects).
    #[must_use]
    pub fn background(&self) -> &[u8] {
        &self.background
    }

    /// Brings the texture to time `t_us` (any time, forwards or backwards), repainting only
    /// the texels the objects covered before and cover now. Allocates nothing.
    pub fn update(&mut self, t_us: i64) {
        if t_us == self.t_us {
            return;
        }
        for k in 0..self.objects.len() {
            let old = self.region(self.placement(k, self.t_us));
            let new = self.region(self.placement(k, t_us));
            match self.union_if_overlapping(old, new) {
                Some(both) => self.paint_region(both, t_us),
                None => {
                    self.paint_region(old, t_us);
                    self.paint_region(new, t_us);
                }
            }
        }
        self.t_us = t_us;
    }

    /// The exact texture at time `t_us` (a new buffer; for tests and ground truth).
    #[must_use]
    pub fn truth_texture_at(&self, t_us: i64) -> Vec<u8> {
        let mut tex = self.background.clone();
        for k in 0..self.objects.len() {
            let region = self.region(self.placement(k, t_us));
            self.paint_into(&mut tex, region, t_us);
        }
        tex
    }

    /// The exact colour of texel `(col, row)` at time `t_us`.
    #[must_use]
    pub fn truth_texel_at(&self, t_us: i64, col: u32, row: u32) -> [u8; 3] {
        let places: Vec<Placement> = (0..self.objects.len())
            .map(|k| self.placement(k, t_us))
            .collect();
        self.compose(&places, col, row)
    }

    /// The exact colour seen along world direction `d` at time `t_us` (nearest texel).
    #[must_use]
    pub fn truth_color_at_direction(&self, t_us: i64, d: [f64; 3]) -> [u8; 3] {
        let (lon, lat) = direction_to_lon_lat(d);
        let (col, row) = lon_lat_to_texel(lon, lat, self.width, self.height);
        self.truth_texel_at(t_us, col, row)
    }

    fn placement(&self, k: usize, t_us: i64) -> Placement {
        let o = &self.objects[k];
        let (lon, lat) = o.center_deg(t_us);
        let px_per_deg = f64::from(self.width) / 360.0;
        Placement {
            u: (lon + 180.0) * px_per_deg,
            v: (90.0 - lat) * px_per_deg,
            r: o.radius_deg * px_per_deg,
        }
    }

    fn region(&self, p: Placement) -> Region {
        let h = i64::from(self.height);
        Region {
            u0: (p.u - p.r - 2.0).floor() as i64,
            u1: (p.u + p.r + 2.0).ceil() as i64,
            v0: ((p.v - p.r - 2.0).floor() as i64).clamp(0, h) as u32,
            v1: ((p.v + p.r + 2.0).ceil() as i64).clamp(0, h) as u32,
        }
    }

    /// One region covering both `a` and `b` when they overlap (after unwrapping `b`'s columns
    /// next to `a`'s), so that a small move repaints the texels they share once.
    fn union_if_overlapping(&self, a: Region, b: Region) -> Option<Region> {
        let w = i64::from(self.width);
        let shift = ((a.u0 - b.u0) as f64 / w as f64).round() as i64 * w;
        let (b0, b1) = (b.u0 + shift, b.u1 + shift);
        let overlap = b0 <= a.u1 && a.u0 <= b1 && b.v0 <= a.v1 && a.v0 <= b.v1;
        overlap.then(|| Region {
            u0: a.u0.min(b0),
            u1: a.u1.max(b1),
            v0: a.v0.min(b.v0),
            v1: a.v1.max(b.v1),
        })
    }

    /// Colour of texel `(col, row)` given every object's placement (the last object on top).
    fn compose(&self, places: &[Placement], col: u32, row: u32) -> [u8; 3] {
        let w = f64::from(self.width);
        let uc = f64::from(col) + 0.5;
        let vc = f64::from(row) + 0.5;
        for (o, p) in self.objects.iter().zip(places).rev() {
            let mut du = (uc - p.u).rem_euclid(w);
            if du >= w / 2.0 {
                du -= w;
            }
            let dv = vc - p.v;
            let inside = match o.shape {
                Shape::Disc => du * du + dv * dv <= p.r * p.r,
                Shape::Square => du.abs() <= p.r && dv.abs() <= p.r,
            };
            if inside {
                return o.color;
            }
        }
        let i = (row as usize * self.width as usize + col as usize) * 3;
        [
            self.background[i],
            self.background[i + 1],
            self.background[i + 2],
        ]
    }

    fn paint_region(&mut self, region: Region, t_us: i64) {
        let mut tex = core::mem::take(&mut self.texture);
        self.paint_into(&mut tex, region, t_us);
        self.texture = tex;
    }

    fn paint_into(&self, tex: &mut [u8], region: Region, t_us: i64) {
        // At most a handful of objects: a fixed array keeps this allocation-free.
        let mut places = [Placement {
            u: 0.0,
            v: 0.0,
            r: -1.0,
        }; MAX_OBJECTS];
        let n = self.objects.len().min(MAX_OBJECTS);
        for (k, p) in places.iter_mut().enumerate().take(n) {
            *p = self.placement(k, t_us);
        }
        let w = i64::from(self.width);
        let u1 = region.u1.min(region.u0 + w);
        for row in region.v0..region.v1 {
            for u in region.u0..u1 {
                let col = u.rem_euclid(w) as u32;
                let c = self.compose(&places[..n], col, row);
                let i = (row as usize * self.width as usize + col as usize) * 3;
                tex[i..i + 3].copy_from_slice(&c);
            }
        }
    }
}

const MAX_OBJECTS: usize = 8;

fn make_objects(seed: u64) -> Vec<MovingObject> {
    let mut rng = SplitMix64::derived(seed, 2);
    let n = 3 + rng.below(3) as usize;
    let palette: [[u8; 3]; 6] = [
        [255, 40, 40],
        [40, 220, 40],
        [40, 80, 255],
        [255, 220, 0],
        [0, 230, 230],
        [255, 0, 200],
    ];
    (0..n)
        .map(|k| {
            let lon_speed = rng.uniform(10.0, 40.0) * if rng.below(2) == 0 { 1.0 } else { -1.0 };
            MovingObject {
                shape: if k % 2 == 0 {
                    Shape::Disc
                } else {
                    Shape::Square
                },
                color: palette[k % palette.len()],
                radius_deg: rng.uniform(2.0, 5.0),
                lon0_deg: rng.uniform(-180.0, 180.0),
                lon_speed_deg_s: lon_speed,
                lat0_deg: rng.uniform(-40.0, 40.0),
                lat_amplitude_deg: rng.uniform(5.0, 25.0),
                lat_period_s: rng.uniform(2.0, 8.0),
                lat_phase_rad: rng.uniform(0.0, TAU),
            }
        })
        .collect()
}

struct Patch {
    lon_deg: f64,
    lat_deg: f64,
    half_deg: f64,
    cell_deg: f64,
}

fn render_background(seed: u64, width: u32, height: u32) -> Vec<u8> {
    let mut rng = SplitMix64::derived(seed, 1);
    let phase: [f64; 4] = core::array::from_fn(|_| rng.uniform(0.0, TAU));
    let n_patches = 4 + rng.below(3) as usize;
    let patches: Vec<Patch> = (0..n_patches)
        .map(|_| Patch {
            lon_deg: rng.uniform(-170.0, 170.0),
            lat_deg: rng.uniform(-50.0, 50.0),
            half_deg: rng.uniform(5.0, 9.0),
            cell_deg: rng.uniform(1.0, 2.0),
        })
        .collect();
    let px_per_deg = f64::from(width) / 360.0;
    let line_half_px = (1.5 * f64::from(width) / 4096.0).max(0.5);
    let spacing_px = 10.0 * px_per_deg;
    let w = width as usize;
    let mut tex = vec![0u8; w * height as usize * 3];

    // Per-column and per-row terms, so the per-texel work is small.
    let col_info: Vec<(f64, Option<[u8; 3]>)> = (0..width)
        .map(|i| {
            let u = f64::from(i) + 0.5;
            let k = (u / spacing_px).round();
            let line = if (u - k * spacing_px).abs() < line_half_px {
                let lon = k as i64 * 10 - 180;
                Some(match lon {
                    0 => [255, 0, 0],
                    90 | -90 => [0, 0, 255],
                    180 | -180 => [255, 0, 255],
                    _ => [255, 255, 255],
                })
            } else {
                None
            };
            (-PI + u * TAU / f64::from(width), line)
        })
        .collect();

    for (j, row) in tex.chunks_exact_mut(w * 3).enumerate() {
        let v = j as f64 + 0.5;
        let lat = FRAC_PI_2 - v * PI / f64::from(height);
        let lat_deg = lat.to_degrees();
        let k = (v / spacing_px).round();
        let row_line = if (v - k * spacing_px).abs() < line_half_px {
            Some(if k as i64 == 9 {
                [0, 255, 0]
            } else {
                [20, 20, 20]
            })
        } else {
            None
        };
        let g_row = 120.0 + 80.0 * (2.0 * lat + phase[1]).sin();
        for (px, &(lon, col_line)) in row.chunks_exact_mut(3).zip(&col_info) {
            let mut c = [
                (120.0 + 80.0 * (lon + phase[0]).sin()) as u8,
                (g_row + 30.0 * (3.0 * lon + phase[2]).cos()) as u8,
                (120.0 + 80.0 * (lon - lat + phase[3]).cos()) as u8,
            ];
            if let Some(lc) = col_line.or(row_line) {
                c = lc;
            }
            let lon_deg = lon.to_degrees();
            for p in &patches {
                let mut dlon = (lon_deg - p.lon_deg).rem_euclid(360.0);
                if dlon >= 180.0 {
                    dlon -= 360.0;
                }
                let dlat = lat_deg - p.lat_deg;
                if dlon.abs() <= p.half_deg && dlat.abs() <= p.half_deg {
                    let a = ((dlon + p.half_deg) / p.cell_deg).floor() as i64;
                    let b = ((dlat + p.half_deg) / p.cell_deg).floor() as i64;
                    c = if (a + b).rem_euclid(2) == 0 {
                        [0, 0, 0]
                    } else {
                        [255, 255, 255]
                    };
                }
            }
            px.copy_from_slice(&c);
        }
    }
    tex
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_sizes() {
        assert!(PanoramaScene::new(0, 100, 49).is_err());
        assert!(PanoramaScene::new(0, 101, 50).is_err());
        assert!(PanoramaScene::new(0, 4, 2).is_err());
    }

    #[test]
    fn update_matches_truth_and_objects_move() {
        let mut scene = PanoramaScene::new(3, 1024, 512).unwrap();
        assert_eq!(scene.texture(), &scene.truth_texture_at(0)[..]);
        let mut prev = scene.texture().to_vec();
        for t_us in [33_333, 66_666, 1_000_000, 500_000, 12_345_678] {
            scene.update(t_us);
            let truth = scene.truth_texture_at(t_us);
            assert!(scene.texture() == &truth[..], "mismatch at {t_us}");
            assert_ne!(prev, truth, "nothing moved at {t_us}");
            prev = truth;
        }
        // Many small steps (the daemon's 30 fps cadence), where old and new regions overlap.
        for k in 1..=40 {
            scene.update(12_345_678 + k * 33_333);
        }
        assert!(scene.texture() == &scene.truth_texture_at(12_345_678 + 40 * 33_333)[..]);
        scene.update(12_345_678);
        // Objects are drawn: the texel under an object's centre has its colour.
        let o = scene.objects()[0];
        let (lon, lat) = o.center_deg(12_345_678);
        let (c, r) = lon_lat_to_texel(lon.to_radians(), lat.to_radians(), 1024, 512);
        let i = (r as usize * 1024 + c as usize) * 3;
        assert_eq!(scene.texture()[i..i + 3], o.color);
    }

    #[test]
    fn deterministic_from_seed_and_grid_lines_where_documented() {
        let a = PanoramaScene::new(9, 512, 256).unwrap();
        let b = PanoramaScene::new(9, 512, 256).unwrap();
        let c = PanoramaScene::new(10, 512, 256).unwrap();
        assert!(a.texture() == b.texture());
        assert!(a.texture() != c.texture());
        // Prime meridian: longitude 0 is the left edge of column W/2.
        let (col, _) = lon_lat_to_texel(1e-9, 0.3, 4096, 2048);
        assert_eq!(col, 2048);
        let s = PanoramaScene::new(5, 4096, 2048).unwrap();
        let bg = s.background();
        let at = |c: usize, r: usize| {
            let i = (r * 4096 + c) * 3;
            [bg[i], bg[i + 1], bg[i + 2]]
        };
        // Column 2048 (centre lon = +0.04 deg) lies on the red meridian unless a patch covers it;
        // check at latitudes with no parallel nearby and accept patches (black/white).
        let row_5deg = lon_lat_to_texel(0.0, 5f64.to_radians(), 4096, 2048).1 as usize;
        assert!(matches!(
            at(2048, row_5deg),
            [255, 0, 0] | [0, 0, 0] | [255, 255, 255]
        ));
        // The equator: the row just above and the row just below the exact line are green.
        assert!(matches!(
            at(100, 1023),
            [0, 255, 0] | [0, 0, 0] | [255, 255, 255]
        ));
        assert!(matches!(
            at(100, 1024),
            [0, 255, 0] | [0, 0, 0] | [255, 255, 255]
        ));
    }

    #[test]
    fn texel_conventions_round_trip() {
        for (c, r) in [(0, 0), (4095, 2047), (2048, 1024), (17, 999)] {
            let (lon, lat) = texel_center_lon_lat(c, r, 4096, 2048);
            assert_eq!(lon_lat_to_texel(lon, lat, 4096, 2048), (c, r));
            let d = lon_lat_to_direction(lon, lat);
            let (lon2, lat2) = direction_to_lon_lat(d);
            assert!((lon - lon2).abs() < 1e-12 && (lat - lat2).abs() < 1e-12);
        }
    }
}
