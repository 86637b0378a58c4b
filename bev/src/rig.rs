//! The rig description: cameras (source, intrinsics, pose in the vehicle frame), the ground
//! plane, the BEV grid and the vehicle footprint; read from and written to TOML.
//!
//! ```toml
//! [ground]
//! z_m = 0.0                    # the ground plane z = z_m in the vehicle frame (default 0)
//!
//! [bev]                        # the output grid; image up = vehicle forward (+x), right = -y
//! x_min_m = -5.0               # rear edge
//! x_max_m = 5.0                # front edge
//! y_min_m = -5.0               # right edge
//! y_max_m = 5.0                # left edge
//! m_per_px = 0.01              # => 1000 x 1000 pixels
//!
//! [vehicle]                    # optional footprint, painted `colour`, never sampled
//! x_min_m = -1.0
//! x_max_m = 1.0
//! y_min_m = -0.5
//! y_max_m = 0.5
//! colour = [40, 40, 40]
//!
//! [blend]                      # optional, defaults shown
//! range_power = 1.0            # weight ~ edge ramps * exp(-theta / angle_scale_deg) / range^power:
//! angle_scale_deg = 10.0       #   the camera seeing the point nearer its axis and from nearer wins
//! feather_deg = 10.0           # ramp to 0 over the last degrees of the lens's field of view
//! feather_px = 16.0            # ramp to 0 over the last pixels before the image border
//! blend_band = 0.5             # blend where each camera's weight share is within 0.5 +- 0.25
//! gain = true                  # photometric balance from the overlaps, every frame
//! gain_smoothing = 0.9         # temporal smoothing of the log gains (0 = none)
//! gain_max = 1.5               # gains clamped to 1/gain_max ..= gain_max
//!
//! [reference]                  # optional: pose of a Kalibr camchain's reference camera
//! translation_m = [1.0, 0.0, 0.8]
//! yaw_deg = 0.0
//! pitch_deg = 30.0
//!
//! [[camera]]
//! name = "front"
//! source = "front"             # node whose frames it is (default: name)
//! calib = "front.yaml"         # any file panoptes_optics::calib::load reads (relative: rig dir)
//! calib_camera = "cam0"        # which camera of that file (default: the first)
//! # or inline intrinsics in the project's calibration TOML keys:
//! # [camera.intrinsics]
//! # model = "kb4"  width = 1280  height = 800  fx = .. fy = .. cx = .. cy = .. k1 = ..
//! translation_m = [1.9, 0.0, 0.8]   # camera centre in the vehicle frame (x fwd, y left, z up)
//! yaw_deg = 0.0                # heading of the optical axis (0 = forward, 90 = left)
//! pitch_deg = 30.0             # tilt below the horizon
//! roll_deg = 0.0               # about the optical axis
//! ```
//!
//! A camera without `translation_m` takes its pose from the calibration file's extrinsics
//! (`t_cam_ref`, e.g. a Kalibr camchain's `T_cn_cnm1` chain) and the `[reference]` pose.

use std::path::{Path, PathBuf};

use panoptes_optics::nalgebra::{
    Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use panoptes_optics::{Calibration, Camera, CameraModel, Format, Projection};
use serde::{Deserialize, Serialize};

use crate::{BevError, RigReason};

/// The BEV output grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BevGrid {
    /// Rear edge, metres (vehicle x).
    pub x_min_m: f64,
    /// Front edge, metres.
    pub x_max_m: f64,
    /// Right edge, metres (vehicle y).
    pub y_min_m: f64,
    /// Left edge, metres.
    pub y_max_m: f64,
    /// Metres per BEV pixel.
    pub m_per_px: f64,
}

impl BevGrid {
    /// Width in pixels (along -y).
    #[must_use]
    pub fn width(&self) -> u32 {
        ((self.y_max_m - self.y_min_m) / self.m_per_px)
            .round()
            .max(0.0) as u32
    }

    /// Height in pixels (along -x).
    #[must_use]
    pub fn height(&self) -> u32 {
        ((self.x_max_m - self.x_min_m) / self.m_per_px)
            .round()
            .max(0.0) as u32
    }

    /// The ground position (vehicle x, y) of the centre of BEV pixel `(u, v)`.
    #[must_use]
    pub fn ground(&self, u: f64, v: f64) -> (f64, f64) {
        (
            self.x_max_m - (v + 0.5) * self.m_per_px,
            self.y_max_m - (u + 0.5) * self.m_per_px,
        )
    }

    /// The BEV pixel coordinates `(u, v)` of ground position `(x, y)`.
    #[must_use]
    pub fn pixel(&self, x: f64, y: f64) -> (f64, f64) {
        (
            (self.y_max_m - y) / self.m_per_px - 0.5,
            (self.x_max_m - x) / self.m_per_px - 0.5,
        )
    }
}

/// The vehicle's footprint on the ground (an axis-aligned rectangle in the vehicle frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Footprint {
    /// Rear, metres.
    pub x_min_m: f64,
    /// Front, metres.
    pub x_max_m: f64,
    /// Right, metres.
    pub y_min_m: f64,
    /// Left, metres.
    pub y_max_m: f64,
    /// RGB colour painted there.
    #[serde(default = "default_colour")]
    pub colour: [u8; 3],
}

fn default_colour() -> [u8; 3] {
    [40, 40, 40]
}

impl Footprint {
    /// Whether ground point `(x, y)` lies on the vehicle.
    #[must_use]
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x_min_m..=self.x_max_m).contains(&x) && (self.y_min_m..=self.y_max_m).contains(&y)
    }
}

/// Overlap weighting and gain balance settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BlendParams {
    /// Weight `~ ramp * exp(-theta / angle_scale_deg) / range^range_power`.
    pub range_power: f64,
    /// Angle scale of the weights, degrees.
    pub angle_scale_deg: f64,
    /// Ramp width at the lens's field-of-view edge, degrees.
    pub feather_deg: f64,
    /// Ramp width at the image border, pixels.
    pub feather_px: f64,
    /// Width of the band of weight shares that is blended, `0 < blend_band <= 1` (1: every
    /// pixel two cameras see is blended).
    pub blend_band: f64,
    /// Photometric gain balance from the overlaps.
    pub gain: bool,
    /// Temporal smoothing of the log gains, `0..1` (0 = the latest estimate alone).
    pub gain_smoothing: f64,
    /// Gains are clamped to `1/gain_max..=gain_max`.
    pub gain_max: f64,
}

impl Default for BlendParams {
    fn default() -> Self {
        BlendParams {
            range_power: 1.0,
            angle_scale_deg: 10.0,
            feather_deg: 10.0,
            feather_px: 16.0,
            blend_band: 0.5,
            gain: true,
            gain_smoothing: 0.9,
            gain_max: 1.5,
        }
    }
}

/// The pose of a camera: camera (optical frame: x right, y down, z forward) to vehicle
/// (x forward, y left, z up), `p_vehicle = pose * p_cam`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Camera to vehicle.
    pub vehicle_from_cam: Isometry3<f64>,
}

/// The optical frame looking along vehicle +x: columns are the camera axes in the vehicle.
fn base_rotation() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ))
}

impl Pose {
    /// From the camera centre and yaw (left positive), pitch (down positive), roll (degrees).
    #[must_use]
    pub fn from_ypr(translation_m: [f64; 3], yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Pose {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::x_axis(), roll_deg.to_radians())
            * base_rotation();
        Pose {
            vehicle_from_cam: Isometry3::from_parts(
                Translation3::new(translation_m[0], translation_m[1], translation_m[2]),
                UnitQuaternion::from_rotation_matrix(&r),
            ),
        }
    }

    /// `(translation_m, yaw_deg, pitch_deg, roll_deg)`.
    #[must_use]
    pub fn to_ypr(&self) -> ([f64; 3], f64, f64, f64) {
        let m = (self.vehicle_from_cam.rotation.to_rotation_matrix() * base_rotation().inverse())
            .into_inner();
        let yaw = m[(1, 0)].atan2(m[(0, 0)]);
        let pitch = (-m[(2, 0)]).clamp(-1.0, 1.0).asin();
        let roll = m[(2, 1)].atan2(m[(2, 2)]);
        let t = self.vehicle_from_cam.translation.vector;
        (
            [t.x, t.y, t.z],
            yaw.to_degrees(),
            pitch.to_degrees(),
            roll.to_degrees(),
        )
    }

    /// Camera centre in the vehicle frame.
    #[must_use]
    pub fn centre(&self) -> Vector3<f64> {
        self.vehicle_from_cam.translation.vector
    }

    /// Translation distance (m) and rotation angle (degrees) between two poses.
    #[must_use]
    pub fn error_to(&self, other: &Pose) -> (f64, f64) {
        let dt = (self.centre() - other.centre()).norm();
        let dr = self
            .vehicle_from_cam
            .rotation
            .angle_to(&other.vehicle_from_cam.rotation);
        (dt, dr.to_degrees())
    }
}

/// One camera of the rig.
#[derive(Debug, Clone, PartialEq)]
pub struct RigCamera {
    /// Camera name (`<name>_map.npy`).
    pub name: String,
    /// The node whose frames this camera's are.
    pub source: String,
    /// Its lens.
    pub model: CameraModel,
    /// Its pose.
    pub pose: Pose,
    /// Whether the file gave a pose (a rig to be calibrated may have none yet).
    pub pose_given: bool,
}

/// A surround rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Ground plane height in the vehicle frame, metres.
    pub ground_z_m: f64,
    /// The output grid.
    pub grid: BevGrid,
    /// The vehicle footprint.
    pub vehicle: Option<Footprint>,
    /// Weighting and gains.
    pub blend: BlendParams,
    /// The cameras (at most [`crate::MAX_CAMERAS`]).
    pub cameras: Vec<RigCamera>,
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GroundFile {
    #[serde(default)]
    z_m: f64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseFile {
    translation_m: [f64; 3],
    #[serde(default)]
    yaw_deg: f64,
    #[serde(default)]
    pitch_deg: f64,
    #[serde(default)]
    roll_deg: f64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraFile {
    name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    source: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    calib: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    calib_camera: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    translation_m: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    yaw_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pitch_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    roll_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    intrinsics: Option<toml::Table>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    #[serde(default)]
    ground: GroundFile,
    bev: BevGrid,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    vehicle: Option<Footprint>,
    #[serde(default)]
    blend: BlendParams,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reference: Option<PoseFile>,
    camera: Vec<CameraFile>,
}

fn err(path: &Path, reason: RigReason) -> BevError {
    BevError::Rig {
        path: path.to_path_buf(),
        line: None,
        reason,
    }
}

/// The intrinsics of `table` (the project's calibration TOML keys).
fn inline_model(path: &Path, name: &str, table: &toml::Table) -> Result<CameraModel, BevError> {
    let mut cam = table.clone();
    cam.insert("name".into(), toml::Value::String(name.to_owned()));
    let mut root = toml::Table::new();
    root.insert(
        "camera".into(),
        toml::Value::Array(vec![toml::Value::Table(cam)]),
    );
    let text = toml::to_string(&root).map_err(BevError::TomlWrite)?;
    let cal = panoptes_optics::parse(&text, Format::Toml, path).map_err(|source| {
        BevError::RigIntrinsics {
            path: path.to_path_buf(),
            camera: name.to_owned(),
            source: Box::new(source),
        }
    })?;
    cal.cameras
        .into_iter()
        .next()
        .map(|c| c.model)
        .ok_or_else(|| {
            err(
                path,
                RigReason::NoIntrinsics {
                    camera: name.to_owned(),
                },
            )
        })
}

/// The project's calibration TOML keys of `model` (for `[camera.intrinsics]`).
fn model_table(model: &CameraModel) -> Result<toml::Table, BevError> {
    let text = panoptes_optics::to_toml(&Calibration {
        reference: "rig".into(),
        cameras: vec![Camera {
            name: "c".into(),
            model: model.clone(),
            t_cam_ref: Isometry3::identity(),
        }],
    });
    let root: toml::Table = text.parse().map_err(BevError::CalibrationToml)?;
    let mut cam = root
        .get("camera")
        .and_then(|c| c.as_array())
        .and_then(|a| a.first())
        .and_then(|c| c.as_table())
        .cloned()
        .ok_or(BevError::CalibrationNoCamera)?;
    cam.remove("name");
    cam.remove("t_cam_ref");
    Ok(cam)
}

impl Rig {
    /// Reads a rig file (relative calibration paths are taken from its directory).
    pub fn load(path: impl AsRef<Path>) -> Result<Rig, BevError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| BevError::RigRead {
            path: path.to_path_buf(),
            source,
        })?;
        Rig::parse(&text, path)
    }

    /// Parses rig TOML `text` (`path` names it in errors and anchors relative paths).
    pub fn parse(text: &str, path: &Path) -> Result<Rig, BevError> {
        let file: RigFile = toml::from_str(text).map_err(|source| BevError::RigToml {
            path: path.to_path_buf(),
            source,
        })?;
        let base: PathBuf = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let g = file.bev;
        if !(g.m_per_px > 0.0 && g.x_max_m > g.x_min_m && g.y_max_m > g.y_min_m) {
            return Err(err(path, RigReason::GridBounds));
        }
        let (w, h) = (g.width(), g.height());
        if !(2..=8192).contains(&w) || !(2..=8192).contains(&h) {
            return Err(err(
                path,
                RigReason::GridSize {
                    width: w,
                    height: h,
                },
            ));
        }
        let b = file.blend;
        if !(b.range_power >= 0.0
            && b.angle_scale_deg > 0.0
            && b.feather_deg > 0.0
            && b.feather_px > 0.0
            && b.blend_band > 0.0
            && b.blend_band <= 1.0
            && (0.0..1.0).contains(&b.gain_smoothing)
            && b.gain_max >= 1.0)
        {
            return Err(err(path, RigReason::Blend));
        }
        if file.camera.is_empty() || file.camera.len() > crate::MAX_CAMERAS {
            return Err(err(
                path,
                RigReason::CameraCount {
                    count: file.camera.len(),
                },
            ));
        }
        let reference = file
            .reference
            .as_ref()
            .map(|p| Pose::from_ypr(p.translation_m, p.yaw_deg, p.pitch_deg, p.roll_deg));
        let mut cameras = Vec::new();
        for c in &file.camera {
            if cameras.iter().any(|k: &RigCamera| k.name == c.name) {
                return Err(err(
                    path,
                    RigReason::DuplicateCamera {
                        camera: c.name.clone(),
                    },
                ));
            }
            let (model, t_cam_ref) = match (&c.intrinsics, &c.calib) {
                (Some(t), None) => (inline_model(path, &c.name, t)?, None),
                (None, Some(file)) => {
                    let p = base.join(file);
                    let cal =
                        panoptes_optics::load(&p).map_err(|source| BevError::RigCalibration {
                            path: path.to_path_buf(),
                            camera: c.name.clone(),
                            source: Box::new(source),
                        })?;
                    let cam = match &c.calib_camera {
                        Some(n) => cal.camera(n).cloned().ok_or_else(|| {
                            err(
                                path,
                                RigReason::NoCalibCamera {
                                    camera: c.name.clone(),
                                    calib: p.clone(),
                                    wanted: n.clone(),
                                },
                            )
                        })?,
                        None => cal.cameras.first().cloned().ok_or_else(|| {
                            err(
                                path,
                                RigReason::EmptyCalibration {
                                    camera: c.name.clone(),
                                    calib: p.clone(),
                                },
                            )
                        })?,
                    };
                    (cam.model, Some(cam.t_cam_ref))
                }
                _ => {
                    return Err(err(
                        path,
                        RigReason::IntrinsicsSource {
                            camera: c.name.clone(),
                        },
                    ));
                }
            };
            let pose = match (c.translation_m, reference, t_cam_ref) {
                (None, None, _) if c.yaw_deg.is_none() && c.pitch_deg.is_none() => None,
                (Some(t), _, _) => Some(Pose::from_ypr(
                    t,
                    c.yaw_deg.unwrap_or(0.0),
                    c.pitch_deg.unwrap_or(0.0),
                    c.roll_deg.unwrap_or(0.0),
                )),
                (None, Some(r), Some(t_cam_ref)) => Some(Pose {
                    vehicle_from_cam: r.vehicle_from_cam * t_cam_ref.inverse(),
                }),
                _ => {
                    return Err(err(
                        path,
                        RigReason::NoPose {
                            camera: c.name.clone(),
                        },
                    ));
                }
            };
            cameras.push(RigCamera {
                name: c.name.clone(),
                source: c.source.clone().unwrap_or_else(|| c.name.clone()),
                model,
                pose_given: pose.is_some(),
                pose: pose.unwrap_or(Pose {
                    vehicle_from_cam: Isometry3::identity(),
                }),
            });
        }
        Ok(Rig {
            ground_z_m: file.ground.z_m,
            grid: g,
            vehicle: file.vehicle,
            blend: b,
            cameras,
        })
    }

    /// The rig as TOML (inline intrinsics, poses as translation and yaw/pitch/roll).
    pub fn to_toml(&self) -> Result<String, BevError> {
        let mut camera = Vec::new();
        for c in &self.cameras {
            let (t, yaw, pitch, roll) = c.pose.to_ypr();
            camera.push(CameraFile {
                name: c.name.clone(),
                source: (c.source != c.name).then(|| c.source.clone()),
                calib: None,
                calib_camera: None,
                translation_m: Some(t),
                yaw_deg: Some(yaw),
                pitch_deg: Some(pitch),
                roll_deg: Some(roll),
                intrinsics: Some(model_table(&c.model)?),
            });
        }
        let file = RigFile {
            ground: GroundFile {
                z_m: self.ground_z_m,
            },
            bev: self.grid,
            vehicle: self.vehicle,
            blend: self.blend,
            reference: None,
            camera,
        };
        toml::to_string(&file).map_err(BevError::TomlWrite)
    }

    /// The camera called `name`.
    #[must_use]
    pub fn camera(&self, name: &str) -> Option<&RigCamera> {
        self.cameras.iter().find(|c| c.name == name)
    }

    /// This rig with every camera's intrinsics scaled to frames of `sizes[i]` (a camera
    /// delivering a resized image of the same lens). Ocam models cannot be scaled.
    pub fn with_sizes(&self, sizes: &[(u32, u32)]) -> Result<Rig, BevError> {
        let mut rig = self.clone();
        for (cam, &(w, h)) in rig.cameras.iter_mut().zip(sizes) {
            if (cam.model.width(), cam.model.height()) != (w, h) {
                cam.model = scale_model(&cam.model, w, h)?;
            }
        }
        Ok(rig)
    }
}

/// `model` for images resized to `w x h` (pixel centres at integers: `c' = (c + 0.5) s - 0.5`).
pub fn scale_model(model: &CameraModel, w: u32, h: u32) -> Result<CameraModel, BevError> {
    let sx = f64::from(w) / f64::from(model.width());
    let sy = f64::from(h) / f64::from(model.height());
    let mut p = model.projection().clone();
    let k = match &mut p {
        Projection::Pinhole { k, .. }
        | Projection::Fov { k, .. }
        | Projection::Kb4 { k, .. }
        | Projection::Equidistant { k }
        | Projection::Equisolid { k }
        | Projection::Stereographic { k }
        | Projection::Orthographic { k }
        | Projection::Mei { k, .. }
        | Projection::DoubleSphere { k, .. }
        | Projection::Eucm { k, .. }
        | Projection::Ucm { k, .. } => k,
        Projection::Ocam(_) => {
            return Err(BevError::OcamRescale);
        }
    };
    k.fx *= sx;
    k.fy *= sy;
    k.cx = (k.cx + 0.5) * sx - 0.5;
    k.cy = (k.cy + 0.5) * sy - 0.5;
    let rescaled = |source: panoptes_optics::ModelError| BevError::Model {
        context: "rescaled camera",
        source,
    };
    let scaled = CameraModel::new(w, h, p).map_err(rescaled)?;
    match model.lens_fov_deg() {
        Some(fov) => scaled.with_fov_deg(fov).map_err(rescaled),
        None => Ok(scaled),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly")]
mod tests {
    use super::*;

    #[test]
    fn ypr_round_trip_and_axes() {
        let p = Pose::from_ypr([1.0, 2.0, 0.5], 30.0, 40.0, -5.0);
        let (t, y, pi, r) = p.to_ypr();
        assert_eq!(t, [1.0, 2.0, 0.5]);
        assert!((y - 30.0).abs() < 1e-9 && (pi - 40.0).abs() < 1e-9 && (r + 5.0).abs() < 1e-9);
        // Yaw 90, pitch 0: the optical axis points left (+y), image x points forward.
        let p = Pose::from_ypr([0.0; 3], 90.0, 0.0, 0.0);
        let z = p.vehicle_from_cam.rotation * Vector3::z();
        assert!((z - Vector3::y()).norm() < 1e-12);
        let x = p.vehicle_from_cam.rotation * Vector3::x();
        assert!((x - Vector3::x()).norm() < 1e-12);
        // Pitch down 90: looks at the ground.
        let p = Pose::from_ypr([0.0; 3], 0.0, 90.0, 0.0);
        let z = p.vehicle_from_cam.rotation * Vector3::z();
        assert!((z + Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn toml_round_trip() {
        let rig = crate::sim::sim_rig(320, 200, 0.05);
        let text = rig.to_toml().unwrap();
        let back = Rig::parse(&text, Path::new("rig.toml")).unwrap();
        assert_eq!(back.cameras.len(), 4);
        for (a, b) in rig.cameras.iter().zip(&back.cameras) {
            let (dt, dr) = a.pose.error_to(&b.pose);
            assert!(dt < 1e-12 && dr < 1e-9, "{dt} {dr}");
            assert_eq!(a.model, b.model);
        }
        assert_eq!(back.grid, rig.grid);
        assert_eq!(back.vehicle, rig.vehicle);
    }

    #[test]
    fn errors_name_the_problem() {
        let e = Rig::parse("[bev]\nx_min_m = 1\n", Path::new("r.toml")).unwrap_err();
        assert!(matches!(&e, BevError::RigToml { path, .. } if path == Path::new("r.toml")));
        assert_eq!(e.to_string(), "r.toml");
        let toml = std::error::Error::source(&e).expect("the TOML error is the source");
        assert!(toml.to_string().contains("x_max_m"), "{toml}");
        let text = "[bev]\nx_min_m=-1\nx_max_m=1\ny_min_m=-1\ny_max_m=1\nm_per_px=0.1\n[[camera]]\nname=\"a\"\n";
        let e = Rig::parse(text, Path::new("r.toml")).unwrap_err();
        assert!(
            matches!(&e, BevError::Rig { line: None, reason: RigReason::IntrinsicsSource { camera }, .. } if camera == "a"),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "r.toml: camera a: give exactly one of `calib` and `[camera.intrinsics]`"
        );
    }

    #[test]
    fn a_missing_calibration_file_is_the_source() {
        let text = "[bev]\nx_min_m=-1\nx_max_m=1\ny_min_m=-1\ny_max_m=1\nm_per_px=0.1\n[[camera]]\nname=\"a\"\ncalib=\"no-such-calibration.yaml\"\n";
        let e = Rig::parse(text, Path::new("/nonexistent-dir/r.toml")).unwrap_err();
        let BevError::RigCalibration { path, camera, .. } = &e else {
            panic!("{e:?}");
        };
        assert_eq!(
            (path.as_path(), camera.as_str()),
            (Path::new("/nonexistent-dir/r.toml"), "a")
        );
        assert_eq!(e.to_string(), "/nonexistent-dir/r.toml: camera a");
        let source = std::error::Error::source(&e).expect("the optics error is the source");
        assert!(
            source
                .downcast_ref::<Box<panoptes_optics::CalibError>>()
                .is_some(),
            "{source:?}"
        );
        assert!(
            source.to_string().contains("no-such-calibration.yaml"),
            "{source}"
        );
    }

    #[test]
    fn reference_pose_from_calibration_extrinsics() {
        let dir = std::env::temp_dir().join(format!("bev-rig-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let chain = "cam0:\n  camera_model: pinhole\n  intrinsics: [300, 300, 160, 100]\n  distortion_model: equidistant\n  distortion_coeffs: [0, 0, 0, 0]\n  resolution: [320, 200]\ncam1:\n  camera_model: pinhole\n  intrinsics: [300, 300, 160, 100]\n  distortion_model: equidistant\n  distortion_coeffs: [0, 0, 0, 0]\n  resolution: [320, 200]\n  T_cn_cnm1:\n  - [1, 0, 0, -0.5]\n  - [0, 1, 0, 0]\n  - [0, 0, 1, 0]\n  - [0, 0, 0, 1]\n";
        std::fs::write(dir.join("camchain.yaml"), chain).unwrap();
        let text = "[bev]\nx_min_m=-1\nx_max_m=1\ny_min_m=-1\ny_max_m=1\nm_per_px=0.1\n[reference]\ntranslation_m=[1,0,1]\n[[camera]]\nname=\"a\"\ncalib=\"camchain.yaml\"\ncalib_camera=\"cam0\"\n[[camera]]\nname=\"b\"\ncalib=\"camchain.yaml\"\ncalib_camera=\"cam1\"\n";
        let path = dir.join("rig.toml");
        std::fs::write(&path, text).unwrap();
        let rig = Rig::load(&path).unwrap();
        // cam1 = cam0 shifted 0.5 m along cam0's x (= vehicle -y).
        let c = rig.cameras[1].pose.centre();
        assert!((c - Vector3::new(1.0, -0.5, 1.0)).norm() < 1e-9, "{c}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
