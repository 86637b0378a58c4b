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
//! **Content** (deterministic from the seed), defined as a function of the direction and
//! *band-limited*: every edge is a smooth ramp ([`soft_step`]) of [`SOFT_TEXELS`] texels either
//! side, measured on the sphere, so that any sampling at about one sample per texel or finer
//! (the texture itself, the fisheye renderer, a bilinear resampling of either) is a proper
//! sampling without aliasing. Smooth colour gradients; grid lines every 10 degrees of longitude
//! and latitude (the meridian at longitude 0 is red, +-90 blue, 180 magenta, the other
//! meridians white; the equator green, the other parallels near-black), `0.13` degrees (at
//! least half a texel) either side of the exact line before softening; a few black-and-white
//! checker patches on top; uniform grey polar caps above [`POLAR_CAP_DEG`] (where meridians
//! converge); and a few moving [`MovingObject`]s (discs and squares, measured on the sphere)
//! composited on top of everything by their coverage. A texel holds the colour at its centre
//! ([`PanoramaScene::color_at_direction`]): the background quantised to 8 bits, then the
//! objects composited on it.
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
    /// Directions within `radius` of the object's centre (a longitude difference counts
    /// `cos(latitude)` times), edges softened by [`SOFT_TEXELS`].
    Disc,
    /// Directions within `radius` of the centre along both axes (longitude as for `Disc`).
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

/// Softness of every edge of the scene (lines, checkers, patch borders, objects, the polar
/// caps), in texels of the texture at the equator: each edge is a C1 ramp ([`soft_step`]) over
/// `2 * SOFT_TEXELS` texels, measured on the sphere (a longitude difference counts
/// `cos(latitude)` times), so the scene is band-limited for any sampling at about one sample
/// per texel or finer.
pub const SOFT_TEXELS: f64 = 2.0;

/// Latitude, degrees, at which the polar caps (uniform grey) are half opaque.
pub const POLAR_CAP_DEG: f64 = 83.0;

/// Colour of the polar caps.
const CAP_COLOR: [f64; 3] = [128.0, 128.0, 128.0];

/// Coverage of an edge at signed distance `d` (positive inside) with softness `s` (same unit):
/// 0 below `-s`, 1 above `s`, `3t^2 - 2t^3` of `t = (d + s) / 2s` between (C1).
#[must_use]
pub fn soft_step(d: f64, s: f64) -> f64 {
    let t = ((d + s) / (2.0 * s)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// `a` wrapped into `[-180, 180)` degrees.
fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

fn lerp(c: &mut [f64; 3], to: [f64; 3], a: f64) {
    for (v, t) in c.iter_mut().zip(to) {
        *v += a * (t - *v);
    }
}

fn quantize(c: [f64; 3]) -> [u8; 3] {
    c.map(|v| (v + 0.5).clamp(0.0, 255.0) as u8)
}

/// Where an object is at one time: centre in degrees, half-size in degrees.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Placement {
    lon_deg: f64,
    lat_deg: f64,
    r_deg: f64,
    /// Unit direction of the centre.
    pub(crate) dir: [f64; 3],
    /// Cosine of [`Placement::reach_deg`] (nothing covered at a larger angle).
    cos_reach: f64,
}

impl Placement {
    /// Angular radius (degrees) outside which the object covers nothing.
    pub(crate) fn reach_deg(&self, soft_deg: f64) -> f64 {
        // The square's corners are sqrt(2) r from the centre.
        self.r_deg * core::f64::consts::SQRT_2 + soft_deg + 0.5
    }
}

/// A texel rectangle; columns may wrap (`u0` may be negative or `u1 > W`).
#[derive(Debug, Clone, Copy)]
struct Region {
    u0: i64,
    u1: i64,
    v0: u32,
    v1: u32,
}

/// The static background as a function of direction (band-limited, see [`SOFT_TEXELS`]).
#[derive(Debug, Clone)]
pub(crate) struct Background {
    phase: [f64; 4],
    patches: Vec<Patch>,
    soft_deg: f64,
    line_half_deg: f64,
}

#[derive(Debug, Clone)]
struct Patch {
    lon_deg: f64,
    lat_deg: f64,
    half_deg: f64,
    cell_deg: f64,
}

/// Signed distance (degrees) of `x` to the nearest edge of a square wave of cell `cell`:
/// positive in even cells, negative in odd ones.
fn square_wave_distance(x: f64, cell: f64) -> f64 {
    let m = x.rem_euclid(2.0 * cell);
    if m < cell {
        m.min(cell - m)
    } else {
        -((m - cell).min(2.0 * cell - m))
    }
}

impl Background {
    fn new(seed: u64, width: u32) -> Self {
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
        let texel_deg = 360.0 / f64::from(width);
        Self {
            phase,
            patches,
            soft_deg: SOFT_TEXELS * texel_deg,
            line_half_deg: (1.5f64 * 360.0 / 4096.0).max(0.5 * texel_deg),
        }
    }

    /// Colour (0..255, unquantised) at `(lon, lat)` in radians.
    fn color(&self, lon: f64, lat: f64) -> [f64; 3] {
        let p = &self.phase;
        let mut c = [
            120.0 + 80.0 * (lon + p[0]).sin(),
            120.0 + 80.0 * (2.0 * lat + p[1]).sin() + 30.0 * (3.0 * lon + p[2]).cos(),
            120.0 + 80.0 * (lon - lat + p[3]).cos(),
        ];
        let (lon_deg, lat_deg) = (lon.to_degrees(), lat.to_degrees());
        let (s, hw) = (self.soft_deg, self.line_half_deg);
        let cos_lat = lat.cos().max(0.0);
        // Parallels every 10 degrees (the two nearest), then meridians on top.
        let k0 = (lat_deg / 10.0).floor();
        for k in [k0, k0 + 1.0] {
            let par = k * 10.0;
            if par.abs() >= 90.0 {
                continue;
            }
            let a = soft_step(hw - (lat_deg - par).abs(), s);
            if a > 0.0 {
                let col = if k == 0.0 {
                    [0.0, 255.0, 0.0]
                } else {
                    [20.0, 20.0, 20.0]
                };
                lerp(&mut c, col, a);
            }
        }
        let m0 = (lon_deg / 10.0).floor();
        for k in [m0, m0 + 1.0] {
            let mer = k * 10.0;
            let a = soft_step(hw - ((lon_deg - mer) * cos_lat).abs(), s);
            if a > 0.0 {
                let col = match wrap_deg(mer).round() as i64 {
                    0 => [255.0, 0.0, 0.0],
                    90 | -90 => [0.0, 0.0, 255.0],
                    -180 => [255.0, 0.0, 255.0],
                    _ => [255.0, 255.0, 255.0],
                };
                lerp(&mut c, col, a);
            }
        }
        for pt in &self.patches {
            let dlon = wrap_deg(lon_deg - pt.lon_deg) * cos_lat;
            let dlat = lat_deg - pt.lat_deg;
            let a = soft_step(pt.half_deg - dlon.abs(), s) * soft_step(pt.half_deg - dlat.abs(), s);
            if a > 0.0 {
                let sx =
                    2.0 * soft_step(square_wave_distance(dlon + pt.half_deg, pt.cell_deg), s) - 1.0;
                let sy =
                    2.0 * soft_step(square_wave_distance(dlat + pt.half_deg, pt.cell_deg), s) - 1.0;
                let v = 127.5 * (1.0 - sx * sy);
                lerp(&mut c, [v, v, v], a);
            }
        }
        let cap = soft_step(lat_deg.abs() - POLAR_CAP_DEG, 1.5);
        if cap > 0.0 {
            lerp(&mut c, CAP_COLOR, cap);
        }
        c
    }
}

/// The procedural panorama. See the [module docs](self) for conventions.
#[derive(Debug, Clone)]
pub struct PanoramaScene {
    seed: u64,
    width: u32,
    height: u32,
    bg: Background,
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
        let bg = Background::new(seed, tex_width);
        let w = tex_width as usize;
        let mut background = vec![0u8; w * tex_height as usize * 3];
        for (j, row) in background.chunks_exact_mut(w * 3).enumerate() {
            for (i, px) in row.chunks_exact_mut(3).enumerate() {
                let (lon, lat) = texel_center_lon_lat(i as u32, j as u32, tex_width, tex_height);
                px.copy_from_slice(&quantize(bg.color(lon, lat)));
            }
        }
        let objects = make_objects(seed);
        let mut scene = Self {
            seed,
            width: tex_width,
            height: tex_height,
            bg,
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

    /// The seed the scene was built from.
    #[must_use]
    pub fn seed(&self) -> u64 {
        self.seed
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

    /// Edge softness in degrees ([`SOFT_TEXELS`] texels of this texture).
    #[must_use]
    pub fn soft_deg(&self) -> f64 {
        self.bg.soft_deg
    }

    /// The background colour (quantised) seen along world direction `d` (need not be unit).
    #[must_use]
    pub fn background_at_direction(&self, d: [f64; 3]) -> [u8; 3] {
        let (lon, lat) = direction_to_lon_lat(d);
        quantize(self.bg.color(lon, lat))
    }

    /// The exact colour the scene has along world direction `d` at time `t_us`: the quantised
    /// background there with the objects composited on top by their coverage. A texel is this
    /// function at its centre; the fisheye renderer writes it at each pixel's direction.
    #[must_use]
    pub fn color_at_direction(&self, t_us: i64, d: [f64; 3]) -> [u8; 3] {
        let places = self.placements(t_us);
        let n = self.objects.len().min(MAX_OBJECTS);
        self.composite(&places[..n], d, self.background_at_direction(d))
    }

    /// Every object's placement at `t_us` (the first `objects().len()` entries are used).
    pub(crate) fn placements(&self, t_us: i64) -> [Placement; MAX_OBJECTS] {
        let mut places = [Placement {
            lon_deg: 0.0,
            lat_deg: 0.0,
            r_deg: -1.0,
            dir: [1.0, 0.0, 0.0],
            cos_reach: 2.0,
        }; MAX_OBJECTS];
        for (k, p) in places.iter_mut().enumerate().take(self.objects.len()) {
            *p = self.placement(k, t_us);
        }
        places
    }

    /// `base` with the objects at `places` composited on top along direction `d`.
    pub(crate) fn composite(&self, places: &[Placement], d: [f64; 3], base: [u8; 3]) -> [u8; 3] {
        // Cheap rejection first: the angle to every object's centre beyond its reach.
        let n2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let near = places.iter().any(|p| {
            let dot = p.dir[0] * d[0] + p.dir[1] * d[1] + p.dir[2] * d[2];
            dot > p.cos_reach * n2.sqrt()
        });
        if !near {
            return base;
        }
        let (lon, lat) = direction_to_lon_lat(d);
        self.composite_lon_lat(places, lon, lat, base)
    }

    /// As [`Self::composite`] for a direction given as `(lon, lat)` in radians.
    fn composite_lon_lat(
        &self,
        places: &[Placement],
        lon: f64,
        lat: f64,
        base: [u8; 3],
    ) -> [u8; 3] {
        let (lon_deg, lat_deg) = (lon.to_degrees(), lat.to_degrees());
        let cos_lat = lat.cos().max(0.0);
        let s = self.bg.soft_deg;
        let mut c = base.map(f64::from);
        let mut any = false;
        for (o, p) in self.objects.iter().zip(places) {
            let dlat = lat_deg - p.lat_deg;
            if dlat.abs() > p.reach_deg(s) {
                continue;
            }
            let dlon = wrap_deg(lon_deg - p.lon_deg) * cos_lat;
            let a = match o.shape {
                Shape::Disc => soft_step(p.r_deg - (dlon * dlon + dlat * dlat).sqrt(), s),
                Shape::Square => {
                    soft_step(p.r_deg - dlon.abs(), s) * soft_step(p.r_deg - dlat.abs(), s)
                }
            };
            if a > 0.0 {
                lerp(&mut c, o.color.map(f64::from), a);
                any = true;
            }
        }
        if any { quantize(c) } else { base }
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
        let places = self.placements(t_us);
        let n = self.objects.len().min(MAX_OBJECTS);
        self.texel(&places[..n], col, row)
    }

    /// The colour of the texel nearest to world direction `d` at time `t_us`.
    #[must_use]
    pub fn truth_color_at_direction(&self, t_us: i64, d: [f64; 3]) -> [u8; 3] {
        let (lon, lat) = direction_to_lon_lat(d);
        let (col, row) = lon_lat_to_texel(lon, lat, self.width, self.height);
        self.truth_texel_at(t_us, col, row)
    }

    fn placement(&self, k: usize, t_us: i64) -> Placement {
        let o = &self.objects[k];
        let (lon_deg, lat_deg) = o.center_deg(t_us);
        let mut p = Placement {
            lon_deg,
            lat_deg,
            r_deg: o.radius_deg,
            dir: lon_lat_to_direction(lon_deg.to_radians(), lat_deg.to_radians()),
            cos_reach: -1.0,
        };
        p.cos_reach = p.reach_deg(self.bg.soft_deg).to_radians().cos();
        p
    }

    fn region(&self, p: Placement) -> Region {
        let px_per_deg = f64::from(self.width) / 360.0;
        let h = i64::from(self.height);
        let reach = p.reach_deg(self.bg.soft_deg);
        let u = (p.lon_deg + 180.0) * px_per_deg;
        let v = (90.0 - p.lat_deg) * px_per_deg;
        let far_lat = (p.lat_deg.abs() + reach).min(90.0);
        let half_u = if far_lat >= 89.0 {
            f64::from(self.width)
        } else {
            (reach / far_lat.to_radians().cos() * px_per_deg).min(f64::from(self.width))
        };
        let half_v = reach * px_per_deg;
        Region {
            u0: (u - half_u - 2.0).floor() as i64,
            u1: (u + half_u + 2.0).ceil() as i64,
            v0: ((v - half_v - 2.0).floor() as i64).clamp(0, h) as u32,
            v1: ((v + half_v + 2.0).ceil() as i64).clamp(0, h) as u32,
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

    /// Colour of texel `(col, row)` given every object's placement.
    fn texel(&self, places: &[Placement], col: u32, row: u32) -> [u8; 3] {
        let i = (row as usize * self.width as usize + col as usize) * 3;
        let base = [
            self.background[i],
            self.background[i + 1],
            self.background[i + 2],
        ];
        let (lon, lat) = texel_center_lon_lat(col, row, self.width, self.height);
        let d = lon_lat_to_direction(lon, lat);
        let near = places
            .iter()
            .any(|p| p.dir[0] * d[0] + p.dir[1] * d[1] + p.dir[2] * d[2] > p.cos_reach);
        if near {
            self.composite_lon_lat(places, lon, lat, base)
        } else {
            base
        }
    }

    fn paint_region(&mut self, region: Region, t_us: i64) {
        let mut tex = core::mem::take(&mut self.texture);
        self.paint_into(&mut tex, region, t_us);
        self.texture = tex;
    }

    fn paint_into(&self, tex: &mut [u8], region: Region, t_us: i64) {
        // At most a handful of objects: a fixed array keeps this allocation-free.
        let places = self.placements(t_us);
        let n = self.objects.len().min(MAX_OBJECTS);
        let w = i64::from(self.width);
        let u1 = region.u1.min(region.u0 + w);
        for row in region.v0..region.v1 {
            for u in region.u0..u1 {
                let col = u.rem_euclid(w) as u32;
                let c = self.texel(&places[..n], col, row);
                let i = (row as usize * self.width as usize + col as usize) * 3;
                tex[i..i + 3].copy_from_slice(&c);
            }
        }
    }
}

/// Most moving objects a scene has.
pub(crate) const MAX_OBJECTS: usize = 8;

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
        // Column 2048 (centre lon = +0.04 deg) lies on the softened red meridian unless a
        // patch (grey levels) covers it; checked at a latitude with no parallel nearby.
        let row_5deg = lon_lat_to_texel(0.0, 5f64.to_radians(), 4096, 2048).1 as usize;
        let [r, g, b] = at(2048, row_5deg);
        let grey = r.abs_diff(g) <= 1 && g.abs_diff(b) <= 1;
        assert!(grey || (r > 200 && g < 60 && b < 60), "{:?}", [r, g, b]);
        // The equator: the rows just above and below the exact line are mostly green.
        for row in [1023, 1024] {
            let [r, g, b] = at(100, row);
            let grey = r.abs_diff(g) <= 1 && g.abs_diff(b) <= 1;
            assert!(grey || (g > 200 && r < 60 && b < 60), "{:?}", [r, g, b]);
        }
        // Polar caps: uniform grey.
        assert_eq!(at(17, 3), [128, 128, 128]);
        assert_eq!(at(3000, 2045), [128, 128, 128]);
    }

    #[test]
    fn soft_step_is_a_c1_ramp() {
        assert_eq!(soft_step(-1.0, 0.5), 0.0);
        assert_eq!(soft_step(1.0, 0.5), 1.0);
        assert_eq!(soft_step(0.0, 0.5), 0.5);
        assert!(soft_step(0.2, 0.5) > 0.5 && soft_step(0.2, 0.5) < 1.0);
    }

    /// The texture has no hard edges: a 255-contrast edge softened over 2 * SOFT_TEXELS texels
    /// changes by at most 1.5 * 255 / 4 = 96 levels per texel (a hard edge: up to 255); where
    /// two ramps cross (a checker inside a patch border) slightly more.
    #[test]
    fn texture_is_band_limited() {
        let s = PanoramaScene::new(4, 1024, 512).unwrap();
        let tex = s.texture();
        let w = 1024usize;
        let max_step = (1.25 * 1.5 * 255.0 / (2.0 * SOFT_TEXELS)).ceil() as u8;
        let mut worst = 0u8;
        for row in 0..512usize {
            for col in 0..w {
                let i = (row * w + col) * 3;
                let right = (row * w + (col + 1) % w) * 3;
                for c in 0..3 {
                    worst = worst.max(tex[i + c].abs_diff(tex[right + c]));
                    if row + 1 < 512 {
                        worst = worst.max(tex[i + c].abs_diff(tex[i + 3 * w + c]));
                    }
                }
            }
        }
        assert!(worst <= max_step, "step {worst} > {max_step}");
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
