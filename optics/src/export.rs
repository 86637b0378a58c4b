//! Settings for SLAM systems: an ORB-SLAM3 settings file (the `File.version: "1.0"` format of
//! its `Settings.cc`) and a stella_vslam (OpenVSLAM) configuration, from a [`Calibration`].
//!
//! The writers are pure functions returning the file's text; [`mask`] computes the 8-bit mask
//! stella_vslam takes next to an equirectangular (or any) view.
//!
//! | what is exported | ORB-SLAM3 `Camera.type` | stella_vslam `model` |
//! |---|---|---|
//! | `Pinhole` (radtan) camera | `"PinHole"` with `k1 k2 p1 p2 k3` | `"perspective"` |
//! | `Kb4` camera (skew 0), ideal `Equidistant` (`Kb4` with k = 0) | `"KannalaBrandt8"` | `"fisheye"` |
//! | a `pinhole:...` view (a dewarp plugin's output) | `"PinHole"`, no distortion | `"perspective"`, zero distortion |
//! | an `equirect:...` view (a panorama) | refused | `"equirectangular"` |
//!
//! Other models (FOV, Mei, double sphere, (E)UCM, OCamCalib, the ideal equisolid,
//! stereographic and orthographic fisheyes) and KB4 with a non-zero skew are refused with a
//! hint to export a `pinhole:...` view and feed the dewarped stream instead.
//!
//! Two cameras make an ORB-SLAM3 stereo file: `Camera2.*`, `Stereo.T_c1_c2` (`p_c1 = T_c1_c2
//! p_c2`) and, for KannalaBrandt8, the overlapping column ranges computed from the models (rays
//! at infinity). stella_vslam's stereo needs rectified pairs and is not written; several cameras
//! are accepted there only for an equirectangular view (a stitched panorama, whose mask is the
//! union of what the cameras see).
//!
//! Reals are written with a decimal point and a signed exponent when there is one (`600.0`,
//! `1.0e-5`), integers without a point, as OpenCV's FileStorage (`REAL` versus `INT` nodes, which
//! ORB-SLAM3's `readParameter` checks) and YAML 1.1 parsers (PyYAML) expect. Every real is the
//! shortest text that reads back to the calibration's f64.
//!
//! ```
//! use panoptes_optics::export::{ExportOptions, orbslam3, stella};
//! use panoptes_optics::{Calibration, Camera, CameraModel, Intrinsics, Projection, RadTan};
//! use panoptes_optics::nalgebra::Isometry3;
//!
//! let model = CameraModel::new(640, 480, Projection::Pinhole {
//!     k: Intrinsics::new(500.0, 500.0, 319.5, 239.5),
//!     radtan: RadTan::default(),
//! }).unwrap();
//! let calib = Calibration {
//!     reference: "cam0".into(),
//!     cameras: vec![Camera { name: "cam0".into(), model, t_cam_ref: Isometry3::identity() }],
//! };
//! let yaml = orbslam3(&calib, &ExportOptions::default()).unwrap();
//! assert!(yaml.starts_with("%YAML:1.0\n"));
//! assert!(yaml.contains("Camera1.fx: 500.0\n"));
//! assert!(stella(&calib, &ExportOptions::default()).unwrap().contains("model: \"perspective\""));
//! ```

use crate::calib::{Calibration, Camera};
use crate::model::{Intrinsics, Projection, RadTan};
use crate::view::{Map, MapOptions, View, build_map_with, view_rotation};
use nalgebra::{Isometry3, Matrix4, Point2, Translation3, UnitQuaternion};
use std::fmt::Write as _;

/// What to export: which cameras, through which view, at which rate and colour order.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    /// Camera names in the calibration; empty = its first camera. One camera is monocular, two
    /// are an ORB-SLAM3 stereo pair (the first is `Camera1`).
    pub cameras: Vec<String>,
    /// The view the SLAM system is fed (a dewarp or panorama plugin's output), or `None` for
    /// the raw camera images.
    pub view: Option<View>,
    /// Frame rate written to the file (`Camera.fps`, stella's `fps`), frames per second.
    pub fps: u32,
    /// The frames are BGR (`Camera.RGB: 0`, `color_order: "BGR"`); RGB otherwise.
    pub bgr: bool,
}

impl Default for ExportOptions {
    /// The first camera, raw images, 30 fps, RGB.
    fn default() -> Self {
        ExportOptions {
            cameras: Vec::new(),
            view: None,
            fps: 30,
            bgr: false,
        }
    }
}

/// Why a calibration cannot be exported for a SLAM system.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExportError {
    /// The calibration has no camera.
    #[error("the calibration has no cameras")]
    NoCameras,
    /// A requested camera name is not in the calibration.
    #[error("no camera `{name}` (cameras: {available})")]
    UnknownCamera {
        /// The name asked for.
        name: String,
        /// The calibration's camera names, comma-separated.
        available: String,
    },
    /// More cameras than the format and view take.
    #[error("{format}: {count} cameras given, at most {max} {why}")]
    TooManyCameras {
        /// The format (`ORB-SLAM3`, `stella_vslam`).
        format: &'static str,
        /// Cameras asked for.
        count: usize,
        /// The most this export takes.
        max: usize,
        /// What limits it.
        why: &'static str,
    },
    /// The camera's model has no counterpart in the format.
    #[error(
        "{camera}: {format} has no `{model}` model (it takes pinhole-radtan and Kannala-Brandt \
         KB4); export a dewarped view instead, e.g. --view pinhole:fx=..,width=..,height=.. and \
         feed that stream"
    )]
    UnsupportedModel {
        /// The camera's name.
        camera: String,
        /// The model's short name ([`Projection::name`]).
        model: &'static str,
        /// The format (`ORB-SLAM3`, `stella_vslam`).
        format: &'static str,
    },
    /// KB4 with a skew (OpenCV fisheye `alpha`), which neither format models.
    #[error(
        "{camera}: KB4 skew alpha = {alpha} is not 0 and {format}'s Kannala-Brandt has no skew; \
         export a dewarped view instead (--view pinhole:...)"
    )]
    Kb4Skew {
        /// The camera's name.
        camera: String,
        /// The skew.
        alpha: f64,
        /// The format.
        format: &'static str,
    },
    /// An equirectangular view for a format without that model.
    #[error("ORB-SLAM3 has no equirectangular model: use --view pinhole:... or --format stella")]
    EquirectForOrbSlam3,
    /// The two cameras of a stereo pair differ in model kind or image size.
    #[error(
        "stereo: {first} is {first_desc}, {second} is {second_desc}; ORB-SLAM3 needs one camera \
         type and one image size for both"
    )]
    StereoMismatch {
        /// Camera 1's name.
        first: String,
        /// Camera 1's type and size (`KannalaBrandt8 1280x800`).
        first_desc: String,
        /// Camera 2's name.
        second: String,
        /// Camera 2's type and size.
        second_desc: String,
    },
    /// The two KB4 cameras see nothing in common (ORB-SLAM3 needs the overlapping columns).
    #[error("stereo: {first} and {second} have no common field of view")]
    NoOverlap {
        /// Camera 1's name.
        first: String,
        /// Camera 2's name.
        second: String,
    },
    /// A number of the calibration is not finite.
    #[error("{camera}: {key} = {value} is not finite")]
    NotFinite {
        /// The camera's name.
        camera: String,
        /// The parameter (`fx`, `T_c1_c2`, ...).
        key: &'static str,
        /// Its value.
        value: f64,
    },
}

/// An 8-bit mask: `data[v * width + u]` is 255 where the view sees through some camera, 0
/// where nothing maps (the camera body, the blind region below a dual fisheye).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Width, pixels (the view's, or the camera's without a view).
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height` values, row-major, 0 or 255.
    pub data: Vec<u8>,
}

/// The cameras named in `names` (the first camera when empty), in that order.
///
/// # Errors
/// [`ExportError::NoCameras`], [`ExportError::UnknownCamera`].
pub fn select<'a>(
    calib: &'a Calibration,
    names: &[String],
) -> Result<Vec<&'a Camera>, ExportError> {
    if names.is_empty() {
        return calib
            .cameras
            .first()
            .map(|c| vec![c])
            .ok_or(ExportError::NoCameras);
    }
    names
        .iter()
        .map(|n| {
            calib.camera(n).ok_or_else(|| ExportError::UnknownCamera {
                name: n.clone(),
                available: calib
                    .cameras
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
        })
        .collect()
}

/// A camera as the SLAM system sees it.
#[derive(Debug, Clone)]
struct Slam {
    name: String,
    width: u32,
    height: u32,
    lens: Lens,
    /// Reference frame to this (possibly virtual) camera.
    t_cam_ref: Isometry3<f64>,
}

#[derive(Debug, Clone, Copy)]
enum Lens {
    Pinhole { k: Intrinsics, radtan: RadTan },
    Kb4 { k: Intrinsics, d: [f64; 4] },
}

impl Lens {
    fn orb_type(&self) -> &'static str {
        match self {
            Lens::Pinhole { .. } => "PinHole",
            Lens::Kb4 { .. } => "KannalaBrandt8",
        }
    }

    fn k(&self) -> &Intrinsics {
        match self {
            Lens::Pinhole { k, .. } | Lens::Kb4 { k, .. } => k,
        }
    }
}

const ORB: &str = "ORB-SLAM3";
const STELLA: &str = "stella_vslam";

/// The camera as the format sees it: its own lens, or the ideal pinhole of a `pinhole:` view
/// placed at the camera's centre and turned as the view is in the reference frame.
fn slam_camera(
    camera: &Camera,
    view: Option<&View>,
    format: &'static str,
) -> Result<Slam, ExportError> {
    let name = camera.name.clone();
    if let Some(&View::Pinhole {
        fx,
        fy,
        cx,
        cy,
        width,
        height,
        yaw,
        pitch,
        roll,
    }) = view
    {
        let ref_from_view = view_rotation(yaw, pitch, roll);
        let centre = camera.t_cam_ref.inverse().translation.vector;
        let view_from_ref = ref_from_view.inverse();
        let t_cam_ref = Isometry3::from_parts(
            Translation3::from(-(view_from_ref * centre)),
            UnitQuaternion::from_rotation_matrix(&view_from_ref),
        );
        return Ok(Slam {
            name,
            width,
            height,
            lens: Lens::Pinhole {
                k: Intrinsics::new(fx, fy, cx, cy),
                radtan: RadTan::default(),
            },
            t_cam_ref,
        });
    }
    let lens = match *camera.model.projection() {
        Projection::Pinhole { k, radtan } => Lens::Pinhole { k, radtan },
        Projection::Kb4 {
            k,
            k1,
            k2,
            k3,
            k4,
            alpha,
        } => {
            if alpha != 0.0 {
                return Err(ExportError::Kb4Skew {
                    camera: name,
                    alpha,
                    format,
                });
            }
            Lens::Kb4 {
                k,
                d: [k1, k2, k3, k4],
            }
        }
        // r = f theta is KB4 with k1..k4 = 0.
        Projection::Equidistant { k } => Lens::Kb4 { k, d: [0.0; 4] },
        ref p => {
            return Err(ExportError::UnsupportedModel {
                camera: name,
                model: p.name(),
                format,
            });
        }
    };
    Ok(Slam {
        name,
        width: camera.model.width(),
        height: camera.model.height(),
        lens,
        t_cam_ref: camera.t_cam_ref,
    })
}

/// A YAML real: always with a decimal point, a signed exponent when there is one.
fn real(camera: &str, key: &'static str, x: f64) -> Result<String, ExportError> {
    if !x.is_finite() {
        return Err(ExportError::NotFinite {
            camera: camera.to_string(),
            key,
            value: x,
        });
    }
    // Debug gives the shortest text that reads back to the same f64.
    let s = format!("{x:?}");
    let (mantissa, exponent) = match s.split_once('e') {
        Some((m, e)) => (m.to_string(), Some(e.to_string())),
        None => (s, None),
    };
    let mantissa = if mantissa.contains('.') {
        mantissa
    } else {
        format!("{mantissa}.0")
    };
    Ok(match exponent {
        None => mantissa,
        Some(e) if e.starts_with('-') => format!("{mantissa}e{e}"),
        Some(e) => format!("{mantissa}e+{e}"),
    })
}

/// A 4x4 `!!opencv-matrix` of floats, row-major.
fn opencv_matrix(
    out: &mut String,
    key: &str,
    camera: &str,
    m: &Matrix4<f64>,
) -> Result<(), ExportError> {
    let mut values = Vec::with_capacity(16);
    for r in 0..4 {
        for c in 0..4 {
            values.push(real(camera, "transform", m[(r, c)])?);
        }
    }
    let _ = writeln!(out, "{key}: !!opencv-matrix");
    let _ = writeln!(out, "   rows: 4");
    let _ = writeln!(out, "   cols: 4");
    let _ = writeln!(out, "   dt: f");
    let _ = writeln!(out, "   data: [ {},", values[0..4].join(", "));
    let _ = writeln!(out, "           {},", values[4..8].join(", "));
    let _ = writeln!(out, "           {},", values[8..12].join(", "));
    let _ = writeln!(out, "           {} ]", values[12..16].join(", "));
    Ok(())
}

fn orb_camera(out: &mut String, n: u32, cam: &Slam) -> Result<(), ExportError> {
    let k = cam.lens.k();
    let name = cam.name.as_str();
    for (key, label, v) in [
        ("fx", "fx", k.fx),
        ("fy", "fy", k.fy),
        ("cx", "cx", k.cx),
        ("cy", "cy", k.cy),
    ] {
        let _ = writeln!(out, "Camera{n}.{key}: {}", real(name, label, v)?);
    }
    match cam.lens {
        Lens::Pinhole { radtan, .. } => {
            if radtan.is_zero() {
                let _ = writeln!(
                    out,
                    "# no distortion (ORB-SLAM3 reads no Camera{n}.k1: no undistortion)"
                );
            } else {
                for (key, v) in [
                    ("k1", radtan.k1),
                    ("k2", radtan.k2),
                    ("p1", radtan.p1),
                    ("p2", radtan.p2),
                    ("k3", radtan.k3),
                ] {
                    let _ = writeln!(out, "Camera{n}.{key}: {}", real(name, key, v)?);
                }
            }
        }
        Lens::Kb4 { d, .. } => {
            for (key, v) in ["k1", "k2", "k3", "k4"].into_iter().zip(d) {
                let _ = writeln!(out, "Camera{n}.{key}: {}", real(name, key, v)?);
            }
        }
    }
    Ok(())
}

/// First and last column of `a` whose pixels `b` also sees (rays at infinity), every other row.
fn overlap(a: &Camera, b: &Camera) -> Option<(u32, u32)> {
    let b_from_a = b.t_cam_ref.rotation * a.t_cam_ref.rotation.inverse();
    let (wb, hb) = (f64::from(b.model.width()), f64::from(b.model.height()));
    let sees = |u: u32| {
        (0..a.model.height()).step_by(2).any(|v| {
            a.model
                .unproject(&Point2::new(f64::from(u), f64::from(v)))
                .and_then(|ray| b.model.project(&(b_from_a * ray)))
                .is_some_and(|p| p.x >= -0.5 && p.x <= wb - 0.5 && p.y >= -0.5 && p.y <= hb - 0.5)
        })
    };
    let first = (0..a.model.width()).find(|&u| sees(u))?;
    let last = (first..a.model.width()).rev().find(|&u| sees(u))?;
    Some((first, last))
}

fn is_imu(reference: &str) -> bool {
    matches!(reference.to_ascii_lowercase().as_str(), "imu" | "body")
}

/// The ORB-SLAM3 settings file (`%YAML:1.0`, `File.version: "1.0"`) for one camera
/// (monocular) or two (stereo), runnable as is with the examples' ORB and viewer settings.
///
/// When the calibration's reference frame is the IMU (`imu`, as Basalt's), `IMU.T_b_c1` is
/// written too; the IMU noise values (`IMU.NoiseGyro`, ...) must come from the user's IMU
/// calibration (Kalibr's `imu.yaml`) and are left out.
///
/// # Errors
/// Unknown camera, more than two cameras, an equirectangular view, a model ORB-SLAM3 lacks,
/// KB4 with skew, a stereo pair of different types or sizes or without a common field of
/// view, a non-finite number.
pub fn orbslam3(calib: &Calibration, opts: &ExportOptions) -> Result<String, ExportError> {
    let cameras = select(calib, &opts.cameras)?;
    if cameras.len() > 2 {
        return Err(ExportError::TooManyCameras {
            format: ORB,
            count: cameras.len(),
            max: 2,
            why: "(monocular or stereo)",
        });
    }
    if matches!(opts.view, Some(View::Equirect { .. })) {
        return Err(ExportError::EquirectForOrbSlam3);
    }
    let slam = cameras
        .iter()
        .map(|c| slam_camera(c, opts.view.as_ref(), ORB))
        .collect::<Result<Vec<_>, _>>()?;
    let c1 = &slam[0];
    let desc = |c: &Slam| format!("{} {}x{}", c.lens.orb_type(), c.width, c.height);
    if let Some(c2) = slam.get(1)
        && (c1.lens.orb_type() != c2.lens.orb_type()
            || c1.width != c2.width
            || c1.height != c2.height)
    {
        return Err(ExportError::StereoMismatch {
            first: c1.name.clone(),
            first_desc: desc(c1),
            second: c2.name.clone(),
            second_desc: desc(c2),
        });
    }

    let mut out = String::new();
    out.push_str("%YAML:1.0\n---\n");
    let names: Vec<&str> = slam.iter().map(|c| c.name.as_str()).collect();
    let _ = writeln!(
        out,
        "# ORB-SLAM3 settings written by `panoptes optics export` ({}, {}).",
        if slam.len() == 2 {
            "stereo"
        } else {
            "monocular"
        },
        names.join(" + ")
    );
    match opts.view {
        Some(view) => {
            let _ = writeln!(
                out,
                "# Feed the frames of a dewarp plugin with view {view}."
            );
        }
        None => {
            let _ = writeln!(
                out,
                "# Feed the raw camera frames ({}x{}).",
                c1.width, c1.height
            );
        }
    }
    out.push_str("File.version: \"1.0\"\n\n");
    let _ = writeln!(out, "Camera.type: \"{}\"", c1.lens.orb_type());
    orb_camera(&mut out, 1, c1)?;
    if let Some(c2) = slam.get(1) {
        out.push('\n');
        orb_camera(&mut out, 2, c2)?;
        if let (Lens::Kb4 { d: d1, .. }, Lens::Kb4 { d: d2, .. }) = (c1.lens, c2.lens) {
            if d1 != d2 {
                out.push_str(
                    "# ORB-SLAM3 1.0 reads Camera1.k1..k4 for camera 2 as well (Settings.cc, \
                     readCamera2).\n",
                );
            }
            let (a, b) = (cameras[0], cameras[1]);
            let no_overlap = || ExportError::NoOverlap {
                first: a.name.clone(),
                second: b.name.clone(),
            };
            let (b1, e1) = overlap(a, b).ok_or_else(no_overlap)?;
            let (b2, e2) = overlap(b, a).ok_or_else(no_overlap)?;
            out.push_str("# Columns each camera shares with the other (rays at infinity).\n");
            let _ = writeln!(out, "Camera1.overlappingBegin: {b1}");
            let _ = writeln!(out, "Camera1.overlappingEnd: {e1}");
            let _ = writeln!(out, "Camera2.overlappingBegin: {b2}");
            let _ = writeln!(out, "Camera2.overlappingEnd: {e2}");
        }
        out.push_str("\n# p_c1 = T_c1_c2 * p_c2 (metres)\n");
        let t = (c1.t_cam_ref * c2.t_cam_ref.inverse()).to_homogeneous();
        opencv_matrix(&mut out, "Stereo.T_c1_c2", &c1.name, &t)?;
        out.push_str("Stereo.ThDepth: 40.0\n");
    }
    out.push('\n');
    let _ = writeln!(out, "Camera.width: {}", c1.width);
    let _ = writeln!(out, "Camera.height: {}", c1.height);
    let _ = writeln!(out, "Camera.fps: {}", opts.fps);
    out.push_str("# 1: RGB, 0: BGR (ignored for grey images)\n");
    let _ = writeln!(out, "Camera.RGB: {}", u8::from(!opts.bgr));

    if is_imu(&calib.reference) {
        out.push_str("\n# Body (IMU) frame to camera 1: p_imu = T_b_c1 * p_c1.\n");
        out.push_str(
            "# For the IMU_* modes add IMU.NoiseGyro, IMU.NoiseAcc, IMU.GyroWalk, IMU.AccWalk and\n\
             # IMU.Frequency from your IMU calibration (Kalibr imu.yaml: gyroscope_noise_density,\n\
             # accelerometer_noise_density, gyroscope_random_walk, accelerometer_random_walk,\n\
             # update_rate).\n",
        );
        let t = c1.t_cam_ref.inverse().to_homogeneous();
        opencv_matrix(&mut out, "IMU.T_b_c1", &c1.name, &t)?;
    }

    let features = if slam.len() == 2 { 1200 } else { 1000 };
    out.push_str("\n# ORB extractor (ORB-SLAM3's example values)\n");
    let _ = writeln!(out, "ORBextractor.nFeatures: {features}");
    out.push_str(
        "ORBextractor.scaleFactor: 1.2\n\
         ORBextractor.nLevels: 8\n\
         ORBextractor.iniThFAST: 20\n\
         ORBextractor.minThFAST: 7\n\
         \n\
         # Viewer (ORB-SLAM3's example values)\n\
         Viewer.KeyFrameSize: 0.05\n\
         Viewer.KeyFrameLineWidth: 1.0\n\
         Viewer.GraphLineWidth: 0.9\n\
         Viewer.PointSize: 2.0\n\
         Viewer.CameraSize: 0.08\n\
         Viewer.CameraLineWidth: 3.0\n\
         Viewer.ViewpointX: 0.0\n\
         Viewer.ViewpointY: -0.7\n\
         Viewer.ViewpointZ: -1.8\n\
         Viewer.ViewpointF: 500.0\n",
    );
    Ok(out)
}

/// A YAML double-quoted string.
fn quoted(s: &str) -> String {
    let mut q = String::with_capacity(s.len() + 2);
    q.push('"');
    for c in s.chars() {
        match c {
            '"' => q.push_str("\\\""),
            '\\' => q.push_str("\\\\"),
            c if c.is_control() => {
                let _ = write!(q, "\\u{:04x}", u32::from(c));
            }
            c => q.push(c),
        }
    }
    q.push('"');
    q
}

/// The stella_vslam configuration (`Camera`, `Preprocessing`, `Feature` sections with stella's
/// defaults) for one camera, or for an equirectangular view of one or more cameras.
///
/// # Errors
/// Unknown camera, several cameras without an equirectangular view, a model stella_vslam
/// lacks, KB4 with skew, a non-finite number.
pub fn stella(calib: &Calibration, opts: &ExportOptions) -> Result<String, ExportError> {
    let cameras = select(calib, &opts.cameras)?;
    let names: Vec<&str> = cameras.iter().map(|c| c.name.as_str()).collect();
    let fps = real("", "fps", f64::from(opts.fps))?;
    let colour = if opts.bgr { "BGR" } else { "RGB" };
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# stella_vslam configuration written by `panoptes optics export` ({}).",
        names.join(" + ")
    );
    let (cols, rows) = match opts.view {
        Some(view @ View::Equirect { width, height }) => {
            let _ = writeln!(
                out,
                "# Feed the frames of a panorama / dewarp plugin with view {view}."
            );
            out.push_str("Camera:\n");
            let _ = writeln!(
                out,
                "  name: {}",
                quoted(&format!("panoptes {}", names.join("+")))
            );
            out.push_str("  setup: \"monocular\"\n  model: \"equirectangular\"\n");
            (width, height)
        }
        _ => {
            if cameras.len() > 1 {
                return Err(ExportError::TooManyCameras {
                    format: STELLA,
                    count: cameras.len(),
                    max: 1,
                    why: "(monocular; several cameras only for an equirect view)",
                });
            }
            let cam = slam_camera(cameras[0], opts.view.as_ref(), STELLA)?;
            match opts.view {
                Some(view) => {
                    let _ = writeln!(
                        out,
                        "# Feed the frames of a dewarp plugin with view {view}."
                    );
                }
                None => {
                    let _ = writeln!(
                        out,
                        "# Feed the raw camera frames ({}x{}).",
                        cam.width, cam.height
                    );
                }
            }
            let name = cam.name.as_str();
            out.push_str("Camera:\n");
            let _ = writeln!(out, "  name: {}", quoted(&format!("panoptes {name}")));
            out.push_str("  setup: \"monocular\"\n");
            let (model, coeffs): (&str, Vec<(&'static str, f64)>) = match cam.lens {
                Lens::Pinhole { radtan, .. } => (
                    "perspective",
                    vec![
                        ("k1", radtan.k1),
                        ("k2", radtan.k2),
                        ("p1", radtan.p1),
                        ("p2", radtan.p2),
                        ("k3", radtan.k3),
                    ],
                ),
                Lens::Kb4 { d, .. } => (
                    "fisheye",
                    vec![("k1", d[0]), ("k2", d[1]), ("k3", d[2]), ("k4", d[3])],
                ),
            };
            let _ = writeln!(out, "  model: \"{model}\"");
            let k = cam.lens.k();
            for (key, v) in [("fx", k.fx), ("fy", k.fy), ("cx", k.cx), ("cy", k.cy)]
                .into_iter()
                .chain(coeffs)
            {
                let _ = writeln!(out, "  {key}: {}", real(name, key, v)?);
            }
            (cam.width, cam.height)
        }
    };
    let _ = writeln!(out, "  fps: {fps}");
    let _ = writeln!(out, "  cols: {cols}");
    let _ = writeln!(out, "  rows: {rows}");
    let _ = writeln!(out, "  color_order: \"{colour}\"");
    out.push_str(
        "\n\
         # Feature.name is required (stella_vslam reads it without a default); the rest are \
         its defaults.\n\
         Preprocessing:\n  min_size: 800\n\
         \n\
         Feature:\n  name: \"default ORB feature extraction setting\"\n  scale_factor: 1.2\n  \
         num_levels: 8\n  ini_fast_threshold: 20\n  min_fast_threshold: 7\n",
    );
    Ok(out)
}

/// The mask of what the exported images see: for a view, 255 where its map (see
/// [`build_map_with`], sources clipped to the sensor) has a source in some selected camera, 0
/// where none does; without a view (one camera), 255 on the pixels the model can unproject (the
/// image circle of a fisheye), 0 elsewhere. `threads` as [`MapOptions::threads`].
///
/// # Errors
/// Unknown camera, several cameras without a view.
pub fn mask(
    calib: &Calibration,
    opts: &ExportOptions,
    threads: usize,
) -> Result<Mask, ExportError> {
    let cameras = select(calib, &opts.cameras)?;
    let Some(view) = opts.view else {
        if cameras.len() > 1 {
            return Err(ExportError::TooManyCameras {
                format: "mask",
                count: cameras.len(),
                max: 1,
                why: "without a view (a view's mask is the union of the cameras)",
            });
        }
        let m = &cameras[0].model;
        let (width, height) = (m.width(), m.height());
        let mut data = Vec::with_capacity(width as usize * height as usize);
        for v in 0..height {
            for u in 0..width {
                let seen = m
                    .unproject(&Point2::new(f64::from(u), f64::from(v)))
                    .is_some();
                data.push(if seen { 255 } else { 0 });
            }
        }
        return Ok(Mask {
            width,
            height,
            data,
        });
    };
    let options = MapOptions {
        threads,
        clip_to_sensor: true,
        progress: None,
    };
    let mut data = vec![0u8; view.width() as usize * view.height() as usize];
    for cam in cameras {
        let cam_from_ref = cam.t_cam_ref.rotation.to_rotation_matrix();
        let map: Map = build_map_with(&cam.model, &view, &cam_from_ref, &options);
        for (d, p) in data.iter_mut().zip(&map.data) {
            if !p[0].is_nan() {
                *d = 255;
            }
        }
    }
    Ok(Mask {
        width: view.width(),
        height: view.height(),
        data,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::model::CameraModel;
    use nalgebra::Vector3;

    fn calib(cameras: Vec<(&str, u32, u32, Projection, Isometry3<f64>)>) -> Calibration {
        Calibration {
            reference: "cam0".into(),
            cameras: cameras
                .into_iter()
                .map(|(name, w, h, p, t)| Camera {
                    name: name.into(),
                    model: CameraModel::new(w, h, p).unwrap(),
                    t_cam_ref: t,
                })
                .collect(),
        }
    }

    fn pinhole() -> Calibration {
        calib(vec![(
            "front",
            64,
            48,
            Projection::Pinhole {
                k: Intrinsics::new(50.0, 51.5, 31.5, 23.25),
                radtan: RadTan::new(-0.1, 0.01, 1e-3, -2e-4, 0.0),
            },
            Isometry3::identity(),
        )])
    }

    fn kb4(alpha: f64) -> Projection {
        Projection::Kb4 {
            k: Intrinsics::new(210.5, 211.25, 318.75, 238.5),
            k1: 0.045,
            k2: -0.0142,
            k3: 0.009,
            k4: -1.9e-5,
            alpha,
        }
    }

    const ORB_TAIL: &str = r#"
# ORB extractor (ORB-SLAM3's example values)
ORBextractor.nFeatures: 1000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7

# Viewer (ORB-SLAM3's example values)
Viewer.KeyFrameSize: 0.05
Viewer.KeyFrameLineWidth: 1.0
Viewer.GraphLineWidth: 0.9
Viewer.PointSize: 2.0
Viewer.CameraSize: 0.08
Viewer.CameraLineWidth: 3.0
Viewer.ViewpointX: 0.0
Viewer.ViewpointY: -0.7
Viewer.ViewpointZ: -1.8
Viewer.ViewpointF: 500.0
"#;

    const STELLA_TAIL: &str = r#"
# Feature.name is required (stella_vslam reads it without a default); the rest are its defaults.
Preprocessing:
  min_size: 800

Feature:
  name: "default ORB feature extraction setting"
  scale_factor: 1.2
  num_levels: 8
  ini_fast_threshold: 20
  min_fast_threshold: 7
"#;

    #[test]
    fn pinhole_exact_text() {
        let opts = ExportOptions::default();
        let want = r#"%YAML:1.0
---
# ORB-SLAM3 settings written by `panoptes optics export` (monocular, front).
# Feed the raw camera frames (64x48).
File.version: "1.0"

Camera.type: "PinHole"
Camera1.fx: 50.0
Camera1.fy: 51.5
Camera1.cx: 31.5
Camera1.cy: 23.25
Camera1.k1: -0.1
Camera1.k2: 0.01
Camera1.p1: 0.001
Camera1.p2: -0.0002
Camera1.k3: 0.0

Camera.width: 64
Camera.height: 48
Camera.fps: 30
# 1: RGB, 0: BGR (ignored for grey images)
Camera.RGB: 1
"#;
        assert_eq!(
            orbslam3(&pinhole(), &opts).unwrap(),
            format!("{want}{ORB_TAIL}")
        );
        let want = r#"# stella_vslam configuration written by `panoptes optics export` (front).
# Feed the raw camera frames (64x48).
Camera:
  name: "panoptes front"
  setup: "monocular"
  model: "perspective"
  fx: 50.0
  fy: 51.5
  cx: 31.5
  cy: 23.25
  k1: -0.1
  k2: 0.01
  p1: 0.001
  p2: -0.0002
  k3: 0.0
  fps: 30.0
  cols: 64
  rows: 48
  color_order: "RGB"
"#;
        assert_eq!(
            stella(&pinhole(), &opts).unwrap(),
            format!("{want}{STELLA_TAIL}")
        );
    }

    #[test]
    fn kb4_exact_text() {
        let k = calib(vec![("cam0", 640, 480, kb4(0.0), Isometry3::identity())]);
        let opts = ExportOptions {
            fps: 20,
            bgr: true,
            ..ExportOptions::default()
        };
        let want = r#"%YAML:1.0
---
# ORB-SLAM3 settings written by `panoptes optics export` (monocular, cam0).
# Feed the raw camera frames (640x480).
File.version: "1.0"

Camera.type: "KannalaBrandt8"
Camera1.fx: 210.5
Camera1.fy: 211.25
Camera1.cx: 318.75
Camera1.cy: 238.5
Camera1.k1: 0.045
Camera1.k2: -0.0142
Camera1.k3: 0.009
Camera1.k4: -1.9e-5

Camera.width: 640
Camera.height: 480
Camera.fps: 20
# 1: RGB, 0: BGR (ignored for grey images)
Camera.RGB: 0
"#;
        assert_eq!(orbslam3(&k, &opts).unwrap(), format!("{want}{ORB_TAIL}"));
        let want = r#"# stella_vslam configuration written by `panoptes optics export` (cam0).
# Feed the raw camera frames (640x480).
Camera:
  name: "panoptes cam0"
  setup: "monocular"
  model: "fisheye"
  fx: 210.5
  fy: 211.25
  cx: 318.75
  cy: 238.5
  k1: 0.045
  k2: -0.0142
  k3: 0.009
  k4: -1.9e-5
  fps: 20.0
  cols: 640
  rows: 480
  color_order: "BGR"
"#;
        assert_eq!(stella(&k, &opts).unwrap(), format!("{want}{STELLA_TAIL}"));
    }

    #[test]
    fn reals_keep_a_point_and_a_signed_exponent() {
        let r = |x: f64| real("c", "x", x).unwrap();
        assert_eq!(r(600.0), "600.0");
        assert_eq!(r(-0.25), "-0.25");
        assert_eq!(r(1e-5), "1.0e-5");
        assert_eq!(r(1.5e-7), "1.5e-7");
        assert_eq!(r(1e20), "1.0e+20");
        assert_eq!(r(0.1 + 0.2), "0.30000000000000004");
        for x in [1e-5, 1.5e-7, 1e20, 0.1 + 0.2, -1.9e-5] {
            assert_eq!(r(x).parse::<f64>().unwrap(), x);
        }
        assert!(matches!(
            real("c", "fx", f64::NAN),
            Err(ExportError::NotFinite { key: "fx", .. })
        ));
    }

    /// Two KB4 cameras 10 cm apart along x, the second turned 20 degrees about y.
    fn stereo() -> Calibration {
        let t1 = Isometry3::new(
            Vector3::new(-0.1, 0.002, 0.0),
            Vector3::y() * 20f64.to_radians(),
        );
        calib(vec![
            ("cam0", 640, 480, kb4(0.0), Isometry3::identity()),
            ("cam1", 640, 480, kb4(0.0), t1),
        ])
    }

    /// The value of `key: value` in `text`.
    fn value<'a>(text: &'a str, key: &str) -> &'a str {
        text.lines()
            .find_map(|l| l.strip_prefix(key).and_then(|r| r.strip_prefix(": ")))
            .unwrap_or_else(|| panic!("no {key} in\n{text}"))
    }

    fn matrix(text: &str, key: &str) -> Matrix4<f64> {
        let start = text.find(&format!("{key}: !!opencv-matrix")).unwrap();
        let rest = &text[start..];
        let data = &rest[rest.find('[').unwrap() + 1..rest.find(']').unwrap()];
        let v: Vec<f64> = data.split(',').map(|x| x.trim().parse().unwrap()).collect();
        assert_eq!(v.len(), 16);
        Matrix4::from_row_slice(&v)
    }

    #[test]
    fn stereo_pair_transform_and_overlap() {
        let c = stereo();
        let opts = ExportOptions {
            cameras: vec!["cam0".into(), "cam1".into()],
            ..ExportOptions::default()
        };
        let text = orbslam3(&c, &opts).unwrap();
        assert_eq!(value(&text, "Camera.type"), "\"KannalaBrandt8\"");
        assert_eq!(value(&text, "Camera2.fx"), "210.5");
        assert_eq!(value(&text, "Camera2.k4"), "-1.9e-5");
        assert_eq!(value(&text, "Stereo.ThDepth"), "40.0");
        assert_eq!(value(&text, "ORBextractor.nFeatures"), "1200");
        // p_c1 = T_c1_c2 p_c2 for a point seen by both.
        let t = matrix(&text, "Stereo.T_c1_c2");
        let p_ref = Vector3::new(0.3, -0.2, 2.0);
        let p1 = c.cameras[0].t_cam_ref * nalgebra::Point3::from(p_ref);
        let p2 = c.cameras[1].t_cam_ref * nalgebra::Point3::from(p_ref);
        let back = t * p2.to_homogeneous();
        assert!((back.xyz() - p1.coords).norm() < 1e-12, "{back} vs {p1}");
        // Each camera's overlap is a column range inside the image; the turned camera shares
        // less than the whole width.
        let col = |k: &str| value(&text, k).parse::<u32>().unwrap();
        let (b1, e1) = (
            col("Camera1.overlappingBegin"),
            col("Camera1.overlappingEnd"),
        );
        let (b2, e2) = (
            col("Camera2.overlappingBegin"),
            col("Camera2.overlappingEnd"),
        );
        assert!(
            b1 < e1 && e1 <= 639 && b2 < e2 && e2 <= 639,
            "{b1} {e1} {b2} {e2}"
        );
        // The column of camera 1 that looks along camera 2's axis is inside the range.
        let axis2 = c.cameras[1].t_cam_ref.rotation.inverse() * Vector3::z();
        let u = c.cameras[0].model.project(&axis2).unwrap().x;
        assert!(
            f64::from(b1) <= u && u <= f64::from(e1),
            "{u} in {b1}..={e1}"
        );
        // Same distortion: no note about ORB-SLAM3 reading camera 1's coefficients.
        assert!(!text.contains("readCamera2"));
        assert!(!text.contains("IMU.T_b_c1"));
    }

    #[test]
    fn imu_reference_writes_t_b_c1() {
        let mut c = pinhole();
        c.reference = "imu".into();
        let t_cam_imu = Isometry3::new(
            Vector3::new(0.01, -0.02, 0.03),
            Vector3::new(0.1, 0.2, -0.3),
        );
        c.cameras[0].t_cam_ref = t_cam_imu;
        let text = orbslam3(&c, &ExportOptions::default()).unwrap();
        let t = matrix(&text, "IMU.T_b_c1");
        assert!((t - t_cam_imu.inverse().to_homogeneous()).abs().max() < 1e-15);
        assert!(text.contains("IMU.NoiseGyro"));
    }

    #[test]
    fn pinhole_view_is_an_ideal_pinhole_at_each_camera() {
        let c = stereo();
        let view: View = "pinhole:fx=100,width=320,height=240,yaw=10"
            .parse()
            .unwrap();
        let opts = ExportOptions {
            cameras: vec!["cam0".into(), "cam1".into()],
            view: Some(view),
            ..ExportOptions::default()
        };
        let text = orbslam3(&c, &opts).unwrap();
        assert_eq!(value(&text, "Camera.type"), "\"PinHole\"");
        assert_eq!(value(&text, "Camera1.cx"), "159.5");
        assert_eq!(value(&text, "Camera2.fy"), "100.0");
        assert_eq!(value(&text, "Camera.width"), "320");
        assert!(
            !text
                .lines()
                .any(|l| l.starts_with("Camera1.k1") || l.starts_with("Camera2.k1"))
        );
        assert!(!text.contains("overlapping"));
        // Both virtual cameras look the same way: T_c1_c2 is a pure translation, the baseline.
        let t = matrix(&text, "Stereo.T_c1_c2");
        let rot = t.fixed_view::<3, 3>(0, 0).into_owned();
        assert!((rot - nalgebra::Matrix3::identity()).abs().max() < 1e-12);
        let centre = |i: usize| c.cameras[i].t_cam_ref.inverse().translation.vector;
        let baseline = t.fixed_view::<3, 1>(0, 3).into_owned();
        assert!((baseline.norm() - (centre(1) - centre(0)).norm()).abs() < 1e-12);
        let one = ExportOptions {
            cameras: vec!["cam1".into()],
            ..opts.clone()
        };
        let s = stella(&c, &one).unwrap();
        assert_eq!(value(&s, "  model"), "\"perspective\"");
        assert_eq!(value(&s, "  k3"), "0.0");
        assert_eq!(value(&s, "  cols"), "320");
    }

    #[test]
    fn equirect_view_for_stella_with_a_mask_of_the_union() {
        let c = stereo();
        let view: View = "equirect:width=96,height=48".parse().unwrap();
        let opts = ExportOptions {
            cameras: vec!["cam0".into(), "cam1".into()],
            view: Some(view),
            ..ExportOptions::default()
        };
        let s = stella(&c, &opts).unwrap();
        assert_eq!(value(&s, "  model"), "\"equirectangular\"");
        assert_eq!(value(&s, "  cols"), "96");
        assert_eq!(value(&s, "  rows"), "48");
        assert!(!s.contains("  fx:"));
        assert_eq!(
            orbslam3(&c, &opts).unwrap_err(),
            ExportError::EquirectForOrbSlam3
        );
        let m = mask(&c, &opts, 1).unwrap();
        assert_eq!((m.width, m.height, m.data.len()), (96, 48, 96 * 48));
        let maps: Vec<Map> = c
            .cameras
            .iter()
            .map(|cam| {
                let r = cam.t_cam_ref.rotation.to_rotation_matrix();
                crate::view::build_map(&cam.model, &view, &r)
            })
            .collect();
        for (i, &d) in m.data.iter().enumerate() {
            let seen = maps.iter().any(|map| !map.data[i][0].is_nan());
            assert_eq!(d, if seen { 255 } else { 0 }, "pixel {i}");
        }
        // Some of the sphere is seen, some is not.
        assert!(m.data.contains(&0) && m.data.contains(&255));
        // The second camera adds pixels the first does not see.
        let one = mask(
            &c,
            &ExportOptions {
                cameras: vec!["cam0".into()],
                ..opts.clone()
            },
            1,
        )
        .unwrap();
        let count = |m: &Mask| m.data.iter().filter(|&&d| d == 255).count();
        assert!(count(&m) > count(&one));
    }

    #[test]
    fn mask_without_view_is_the_valid_region() {
        let k = calib(vec![(
            "fish",
            200,
            200,
            Projection::Equidistant {
                k: Intrinsics::new(40.0, 40.0, 99.5, 99.5),
            },
            Isometry3::identity(),
        )]);
        let m = mask(&k, &ExportOptions::default(), 1).unwrap();
        // r = f theta reaches 180 degrees at r = 40 pi = 125.7 px: the corners are blind.
        assert_eq!(m.data[0], 0);
        assert_eq!(m.data[100 * 200 + 100], 255);
        assert_eq!(m.data[100 * 200 + 199], 255);
        // Equidistant is KB4 with zero coefficients.
        let text = orbslam3(&k, &ExportOptions::default()).unwrap();
        assert_eq!(value(&text, "Camera1.k1"), "0.0");
        assert_eq!(value(&text, "Camera.type"), "\"KannalaBrandt8\"");
    }

    #[test]
    fn errors_name_the_camera_and_the_way_out() {
        let opts = ExportOptions::default();
        let skew = calib(vec![("cam0", 640, 480, kb4(0.01), Isometry3::identity())]);
        let e = orbslam3(&skew, &opts).unwrap_err();
        assert!(matches!(e, ExportError::Kb4Skew { .. }), "{e}");
        assert!(e.to_string().contains("--view pinhole:"), "{e}");
        assert!(matches!(
            stella(&skew, &opts),
            Err(ExportError::Kb4Skew { .. })
        ));
        let mei = calib(vec![(
            "omni",
            640,
            480,
            Projection::Mei {
                k: Intrinsics::new(300.0, 300.0, 320.0, 240.0),
                xi: 0.9,
                radtan: RadTan::default(),
            },
            Isometry3::identity(),
        )]);
        let e = orbslam3(&mei, &opts).unwrap_err();
        assert_eq!(
            e,
            ExportError::UnsupportedModel {
                camera: "omni".into(),
                model: "mei",
                format: "ORB-SLAM3"
            }
        );
        assert!(e.to_string().contains("--view pinhole:"), "{e}");
        // Through a view, any model exports.
        let view = Some("pinhole:fx=200,width=320,height=240".parse().unwrap());
        let via = ExportOptions {
            view,
            ..opts.clone()
        };
        assert!(orbslam3(&mei, &via).is_ok() && stella(&mei, &via).is_ok());

        let e = orbslam3(
            &pinhole(),
            &ExportOptions {
                cameras: vec!["back".into()],
                ..opts.clone()
            },
        )
        .unwrap_err();
        assert_eq!(
            e,
            ExportError::UnknownCamera {
                name: "back".into(),
                available: "front".into()
            }
        );
        let c = stereo();
        let three = ExportOptions {
            cameras: vec!["cam0".into(), "cam1".into(), "cam0".into()],
            ..opts.clone()
        };
        assert!(matches!(
            orbslam3(&c, &three),
            Err(ExportError::TooManyCameras {
                count: 3,
                max: 2,
                ..
            })
        ));
        let two = ExportOptions {
            cameras: vec!["cam0".into(), "cam1".into()],
            ..opts.clone()
        };
        assert!(matches!(
            stella(&c, &two),
            Err(ExportError::TooManyCameras { max: 1, .. })
        ));
        assert!(matches!(
            mask(&c, &two, 1),
            Err(ExportError::TooManyCameras { .. })
        ));
        // A pinhole camera and a KB4 camera cannot be one ORB-SLAM3 pair.
        let mut mixed = pinhole();
        mixed.cameras.push(c.cameras[1].clone());
        let pair = ExportOptions {
            cameras: vec!["front".into(), "cam1".into()],
            ..opts.clone()
        };
        let e = orbslam3(&mixed, &pair).unwrap_err();
        assert!(matches!(e, ExportError::StereoMismatch { .. }), "{e}");
        assert!(e.to_string().contains("PinHole 64x48"), "{e}");
        // Back to back fisheyes of 120 degrees share nothing.
        let narrow = |t| {
            (
                "x",
                640,
                480,
                Projection::Kb4 {
                    k: Intrinsics::new(300.0, 300.0, 319.5, 239.5),
                    k1: 0.0,
                    k2: 0.0,
                    k3: 0.0,
                    k4: 0.0,
                    alpha: 0.0,
                },
                t,
            )
        };
        let mut b2b = calib(vec![
            narrow(Isometry3::identity()),
            narrow(Isometry3::new(
                Vector3::zeros(),
                Vector3::y() * std::f64::consts::PI,
            )),
        ]);
        b2b.cameras[1].name = "y".into();
        let pair = ExportOptions {
            cameras: vec!["x".into(), "y".into()],
            ..opts
        };
        assert!(matches!(
            orbslam3(&b2b, &pair),
            Err(ExportError::NoOverlap { .. })
        ));
        let empty = Calibration {
            reference: "rig".into(),
            cameras: vec![],
        };
        assert_eq!(
            orbslam3(&empty, &ExportOptions::default()).unwrap_err(),
            ExportError::NoCameras
        );
    }
}
