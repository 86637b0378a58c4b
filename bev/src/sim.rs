//! `sim-surround`: four fisheye cameras on a vehicle that drives over a textured ground plane
//! whose texture is known exactly, so a BEV can be compared with the truth.
//!
//! The ground texture is a periodic tile ([`TILE_M`] metres square, [`TILE_PX`] texels) of a
//! few smooth sinusoids per channel (wavelengths 0.45 m and more), sampled bilinearly and
//! wrapped: [`GroundTexture::sample`] is the exact truth at any ground point. The vehicle moves
//! on a gentle curve ([`vehicle_pose`]), a function of the sensor time alone, so every camera
//! (and the truth) agrees on where it is for a given `t_us`.

use std::path::Path;

use panoptes_optics::nalgebra::{Point2, Vector3};
use panoptes_optics::{CameraModel, Intrinsics, Projection};

use crate::BevError;
use crate::rig::{BevGrid, BlendParams, Footprint, Pose, Rig, RigCamera};

/// Side of the texture tile, metres.
pub const TILE_M: f64 = 4.0;
/// Texels per tile side.
pub const TILE_PX: usize = 256;
/// Sky colour (rays that miss the ground), before the camera's gain.
pub const SKY: [u8; 3] = [150, 180, 215];
/// Names of the simulated cameras, in rig order.
pub const CAMERAS: [&str; 4] = ["front", "left", "rear", "right"];

/// The exact ground texture.
#[derive(Debug, Clone)]
pub struct GroundTexture {
    /// `TILE_PX * TILE_PX` RGB texels, f32.
    texels: Vec<[f32; 3]>,
}

impl Default for GroundTexture {
    fn default() -> Self {
        Self::new()
    }
}

impl GroundTexture {
    /// The texture (deterministic).
    #[must_use]
    pub fn new() -> GroundTexture {
        // (kx, ky) cycles per tile, amplitude, phase; per channel; sums stay within 128 +- 85.
        const WAVES: [[(f64, f64, f64, f64); 3]; 3] = [
            [
                (3.0, 1.0, 40.0, 0.0),
                (-2.0, 5.0, 25.0, 1.0),
                (7.0, 4.0, 20.0, 2.5),
            ],
            [
                (2.0, -3.0, 38.0, 2.0),
                (5.0, 1.0, 27.0, 0.3),
                (-4.0, 7.0, 20.0, 4.0),
            ],
            [
                (1.0, 2.0, 35.0, 0.5),
                (4.0, -2.0, 30.0, 3.0),
                (6.0, 6.0, 20.0, 1.7),
            ],
        ];
        let n = TILE_PX;
        let mut texels = vec![[0.0f32; 3]; n * n];
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (i as f64 / n as f64, j as f64 / n as f64);
                let t = &mut texels[j * n + i];
                for (c, waves) in WAVES.iter().enumerate() {
                    let mut v = 128.0;
                    for &(kx, ky, a, ph) in waves {
                        v += a * (std::f64::consts::TAU * (kx * x + ky * y) + ph).sin();
                    }
                    t[c] = v as f32;
                }
            }
        }
        GroundTexture { texels }
    }

    /// The colour at world ground point `(x, y)` metres (texel `i` centred at `i * TILE_M / TILE_PX`).
    #[inline]
    #[must_use]
    pub fn sample(&self, x: f64, y: f64) -> [f32; 3] {
        let n = TILE_PX as f64;
        let (fx, fy) = (x / TILE_M * n, y / TILE_M * n);
        let (x0, y0) = (fx.floor(), fy.floor());
        let (ax, ay) = ((fx - x0) as f32, (fy - y0) as f32);
        let m = TILE_PX as i64 - 1;
        let (i0, j0) = ((x0 as i64) & m, (y0 as i64) & m);
        let (i1, j1) = ((i0 + 1) & m, (j0 + 1) & m);
        let at = |i: i64, j: i64| &self.texels[j as usize * TILE_PX + i as usize];
        let (a, b, c, d) = (at(i0, j0), at(i1, j0), at(i0, j1), at(i1, j1));
        let mut out = [0.0f32; 3];
        for k in 0..3 {
            let top = a[k] + (b[k] - a[k]) * ax;
            let bot = c[k] + (d[k] - c[k]) * ax;
            out[k] = top + (bot - top) * ay;
        }
        out
    }
}

/// The vehicle's pose in the world at sensor time `t_us`: `(x_m, y_m, yaw_rad)`.
#[must_use]
pub fn vehicle_pose(t_us: i64) -> (f64, f64, f64) {
    let t = t_us as f64 * 1e-6;
    (0.6 * t, 0.4 * (0.25 * t).sin(), 0.15 * (0.2 * t).sin())
}

/// World ground point of vehicle-frame ground point `(x, y)` at pose `(px, py, yaw)`.
#[inline]
#[must_use]
pub fn to_world(pose: (f64, f64, f64), x: f64, y: f64) -> (f64, f64) {
    let (s, c) = pose.2.sin_cos();
    (pose.0 + c * x - s * y, pose.1 + s * x + c * y)
}

/// The simulator's lens for a `width x height` camera: KB4, 190 degrees, scaled from a
/// 1280x800 design (f = 245 px).
pub fn sim_model(width: u32, height: u32) -> Result<CameraModel, BevError> {
    let s = f64::from(width) / 1280.0;
    let f = 245.0 * s;
    CameraModel::new(
        width,
        height,
        Projection::Kb4 {
            k: Intrinsics::new(
                f,
                f,
                (f64::from(width) - 1.0) / 2.0,
                (f64::from(height) - 1.0) / 2.0,
            ),
            k1: 0.02,
            k2: -0.005,
            k3: 0.0,
            k4: 0.0,
            alpha: 0.0,
        },
    )
    .and_then(|m| m.with_fov_deg(190.0))
    .map_err(|source| BevError::Model {
        context: "the simulator's camera",
        source,
    })
}

/// The `rig` setting (of the daemon's `bev` plugin and `sim-surround` source) that names the
/// simulator's rig rather than a file.
pub const SIM_RIG: &str = "sim";

/// The rig a `rig` setting names: [`SIM_RIG`], the simulator's rig at its default size (four
/// 1280x800 cameras, the BEV at 1 cm per pixel), or a rig file (taken from `base` when
/// relative and `base` is given).
///
/// # Errors
/// The file cannot be read or is not a valid rig.
pub fn load_rig(rig: &str, base: Option<&Path>) -> Result<Rig, BevError> {
    if rig == SIM_RIG {
        return Ok(sim_rig(1280, 800, 0.01));
    }
    let path = match base {
        Some(b) if Path::new(rig).is_relative() => b.join(rig),
        _ => Path::new(rig).to_path_buf(),
    };
    Rig::load(&path)
}

/// The simulator's rig: a 2.0 x 1.0 m vehicle with cameras front, left, rear, right, BEV
/// 10 x 10 m at `m_per_px`, cameras of `width x height`.
#[must_use]
pub fn sim_rig(width: u32, height: u32, m_per_px: f64) -> Rig {
    let poses = sim_poses();
    let model = sim_model(width, height).ok();
    Rig {
        ground_z_m: 0.0,
        grid: BevGrid {
            x_min_m: -5.0,
            x_max_m: 5.0,
            y_min_m: -5.0,
            y_max_m: 5.0,
            m_per_px,
        },
        vehicle: Some(Footprint {
            x_min_m: -1.0,
            x_max_m: 1.0,
            y_min_m: -0.5,
            y_max_m: 0.5,
            colour: [40, 40, 40],
        }),
        blend: BlendParams::default(),
        cameras: CAMERAS
            .iter()
            .zip(poses)
            .filter_map(|(name, pose)| {
                Some(RigCamera {
                    name: (*name).to_owned(),
                    source: (*name).to_owned(),
                    model: model.clone()?,
                    pose,
                    pose_given: true,
                })
            })
            .collect(),
    }
}

/// The true poses of the simulated cameras (front, left, rear, right).
#[must_use]
pub fn sim_poses() -> [Pose; 4] {
    [
        Pose::from_ypr([1.0, 0.0, 0.8], 0.0, 35.0, 0.0),
        Pose::from_ypr([0.1, 0.5, 0.95], 90.0, 50.0, 1.0),
        Pose::from_ypr([-1.0, 0.05, 0.85], 180.0, 35.0, -1.0),
        Pose::from_ypr([0.0, -0.5, 0.9], -90.0, 48.0, 0.5),
    ]
}

/// Renders one simulated camera: for every pixel its ray's ground point in the vehicle frame
/// (built once), then per frame the texture at that point's world position.
#[derive(Debug, Clone)]
pub struct SurroundRenderer {
    width: u32,
    height: u32,
    /// Vehicle-frame ground point per pixel, or NaN for sky.
    ground: Vec<[f32; 2]>,
    texture: GroundTexture,
}

/// Farthest ground point a simulated camera sees, metres.
const MAX_RANGE_M: f64 = 40.0;

impl SurroundRenderer {
    /// Builds the per-pixel ground points of `camera` above the plane `z = ground_z_m`.
    #[must_use]
    pub fn new(camera: &RigCamera, ground_z_m: f64) -> SurroundRenderer {
        let m = &camera.model;
        let (w, h) = (m.width(), m.height());
        let pose = camera.pose.vehicle_from_cam;
        let centre = pose.translation.vector;
        let mut ground = vec![[f32::NAN; 2]; w as usize * h as usize];
        for v in 0..h {
            for u in 0..w {
                let Some(ray) = m.unproject(&Point2::new(f64::from(u), f64::from(v))) else {
                    continue;
                };
                let d: Vector3<f64> = pose.rotation * ray;
                if d.z >= -1e-9 {
                    continue;
                }
                let s = (ground_z_m - centre.z) / d.z;
                let p = centre + d * s;
                if (p - centre).norm() > MAX_RANGE_M {
                    continue;
                }
                ground[(v * w + u) as usize] = [p.x as f32, p.y as f32];
            }
        }
        SurroundRenderer {
            width: w,
            height: h,
            ground,
            texture: GroundTexture::new(),
        }
    }

    /// Frame width.
    #[must_use]
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Frame height.
    #[must_use]
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Renders the view at sensor time `t_us` into `out` (RGB8, `width * 3` bytes per row),
    /// every value multiplied by `gain` (the camera's exposure). No allocation.
    pub fn render(&self, t_us: i64, gain: f32, out: &mut [u8]) -> Result<(), BevError> {
        let n = self.width as usize * self.height as usize;
        if out.len() < n * 3 {
            return Err(BevError::RenderSize {
                got: out.len(),
                need: n * 3,
            });
        }
        let pose = vehicle_pose(t_us);
        let q = |v: f32| (v * gain + 0.5).clamp(0.0, 255.0) as u8;
        let sky = SKY.map(|s| q(f32::from(s)));
        for (g, px) in self.ground.iter().zip(out.chunks_exact_mut(3)) {
            if g[0].is_nan() {
                px.copy_from_slice(&sky);
                continue;
            }
            let (x, y) = to_world(pose, f64::from(g[0]), f64::from(g[1]));
            let c = self.texture.sample(x, y);
            px[0] = q(c[0]);
            px[1] = q(c[1]);
            px[2] = q(c[2]);
        }
        Ok(())
    }
}

/// The exact BEV of `rig`'s grid at `t_us` (RGB f32 per pixel; the footprint gets its colour).
#[must_use]
pub fn truth_bev(rig: &Rig, texture: &GroundTexture, t_us: i64) -> Vec<[f32; 3]> {
    let (w, h) = (rig.grid.width() as usize, rig.grid.height() as usize);
    let pose = vehicle_pose(t_us);
    let mut out = Vec::with_capacity(w * h);
    for v in 0..h {
        for u in 0..w {
            let (x, y) = rig.grid.ground(u as f64, v as f64);
            if let Some(f) = rig.vehicle.filter(|f| f.contains(x, y)) {
                out.push(f.colour.map(f32::from));
                continue;
            }
            let (wx, wy) = to_world(pose, x, y);
            out.push(texture.sample(wx, wy));
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly")]
mod tests {
    use super::*;

    #[test]
    fn a_rig_setting_names_the_sim_rig_or_a_file_relative_to_base() {
        let sim = load_rig(SIM_RIG, None).unwrap();
        assert_eq!(sim.cameras.len(), 4);
        let size = |r: &Rig| (r.cameras[0].model.width(), r.cameras[0].model.height());
        assert_eq!(size(&sim), (1280, 800));
        let dir = std::env::temp_dir().join(format!("bev-load-rig-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let small = sim_rig(160, 100, 0.1);
        std::fs::write(dir.join("rig.toml"), small.to_toml().unwrap()).unwrap();
        let loaded = load_rig("rig.toml", Some(&dir)).unwrap();
        assert_eq!(loaded.cameras.len(), 4);
        assert_eq!(size(&loaded), (160, 100));
        assert_eq!(loaded.grid, small.grid);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn texture_is_smooth_and_periodic() {
        let t = GroundTexture::new();
        let a = t.sample(0.3, 1.7);
        let b = t.sample(0.3 + TILE_M, 1.7 - 2.0 * TILE_M);
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-3);
            assert!((43.0..=213.0).contains(&a[k]));
        }
        // Neighbouring points 1 cm apart differ by little (band-limited).
        let c = t.sample(0.31, 1.7);
        assert!((0..3).all(|k| (a[k] - c[k]).abs() < 8.0));
    }

    #[test]
    fn cameras_see_the_ground_below_them() {
        let rig = sim_rig(160, 100, 0.05);
        for cam in &rig.cameras {
            let r = SurroundRenderer::new(cam, 0.0);
            let seen = r.ground.iter().filter(|g| !g[0].is_nan()).count();
            assert!(seen > r.ground.len() / 3, "{}: {seen}", cam.name);
            let mut buf = vec![0u8; 160 * 100 * 3];
            r.render(1_000_000, 1.0, &mut buf).unwrap();
            assert!(buf.iter().any(|&b| b != 0));
        }
    }
}
