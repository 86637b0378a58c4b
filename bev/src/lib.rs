//! Bird's-eye view (BEV) from a surround rig of fisheye cameras. Knows nothing of iceoryx2:
//! the daemon's `bev` plugin, `sim-surround` source and `panoptes bev` run this code.
//!
//! | module | what |
//! |---|---|
//! | [`rig`] | the rig file (TOML; Kalibr camchain extrinsics via `[reference]`): cameras, poses, ground plane, BEV grid, vehicle footprint, blend settings |
//! | [`table`] | BEV pixel -> ground point -> camera ray -> source pixel, overlap weights, packed fixed-point tables |
//! | [`compose`] | per frame: remap, gain balance from the overlaps, blend (no allocation) |
//! | [`calibrate`] | camera poses from ground-point correspondences (homography init + Levenberg-Marquardt through the lens model) |
//! | [`sim`] | the `sim-surround` renderer and its exact ground texture |
//! | [`metrics`] | PSNR, geometric error, gaps and seam steps against the truth |
//!
//! ```
//! use panoptes_bev::{Compositor, Tables, sim};
//! use panoptes_remap::{PixelFormat, SrcImage};
//! let rig = sim::sim_rig(160, 100, 0.1);
//! let tables = Tables::build(&rig, 1).unwrap();
//! let mut bev = Compositor::new(tables, rig.blend, 1).unwrap();
//! let frames: Vec<Vec<u8>> = rig.cameras.iter().map(|c| {
//!     let mut f = vec![0u8; 160 * 100 * 3];
//!     sim::SurroundRenderer::new(c, 0.0).render(0, 1.0, &mut f).unwrap();
//!     f
//! }).collect();
//! let mut out = vec![0u8; bev.frame_len()];
//! bev.compose(|i| Ok(SrcImage::packed(PixelFormat::Rgb8, &frames[i], 160, 100, 480)?), &mut out)
//!     .unwrap();
//! ```

#[cfg(target_arch = "x86_64")]
mod avx2;
pub mod calibrate;
pub mod compose;
mod kernels;
pub mod metrics;
#[cfg(target_arch = "aarch64")]
mod neon;
pub mod rig;
mod scalar;
pub mod sim;
pub mod table;

pub use compose::Compositor;
pub use rig::{BevGrid, BlendParams, Footprint, Pose, Rig, RigCamera};
pub use table::{BevMaps, Tables};

use std::path::PathBuf;

/// Most cameras in a rig.
pub const MAX_CAMERAS: usize = 8;

/// The level each of this crate's run-time dispatched kernels runs at under the current SIMD
/// selection (`PANOPTES_SIMD`): `bev.compose` (the gain-scaled single-camera runs and the
/// blended overlaps). The compositor's remaps run remap's packed kernels
/// (`panoptes_remap::simd_kernels`, `remap.rgb8`).
#[must_use]
pub fn simd_kernels() -> panoptes_simd::KernelLevels {
    vec![("bev.compose", kernels::effective(panoptes_simd::selected()))]
}

/// Errors of rig loading, table building, composition and calibration.
///
/// A variant that wraps another library's error names only its context in its message and
/// keeps that error as its [`source`](std::error::Error::source) (`{:#}` in anyhow prints both).
#[derive(Debug, thiserror::Error)]
pub enum BevError {
    /// The rig or correspondence file is invalid: `FILE[:LINE]: reason`.
    #[error("{}{}: {reason}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Rig {
        /// The file.
        path: PathBuf,
        /// 1-based line, when known (correspondence files).
        line: Option<usize>,
        /// What is wrong.
        reason: RigReason,
    },
    /// The rig file cannot be read.
    #[error("{}", path.display())]
    RigRead {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The rig file is not TOML or lacks the rig's keys.
    #[error("{}", path.display())]
    RigToml {
        /// The file.
        path: PathBuf,
        /// The TOML parser's error.
        #[source]
        source: toml::de::Error,
    },
    /// A camera's inline `[camera.intrinsics]` are invalid.
    #[error("{}: camera {camera}: intrinsics", path.display())]
    RigIntrinsics {
        /// The rig file.
        path: PathBuf,
        /// The camera's name.
        camera: String,
        /// The optics crate's reason (boxed: it is large).
        #[source]
        source: Box<panoptes_optics::CalibError>,
    },
    /// A camera's calibration file cannot be loaded.
    #[error("{}: camera {camera}", path.display())]
    RigCalibration {
        /// The rig file.
        path: PathBuf,
        /// The camera's name.
        camera: String,
        /// The optics crate's reason (it names the calibration file; boxed: it is large).
        #[source]
        source: Box<panoptes_optics::CalibError>,
    },
    /// TOML could not be written (a rig, a camera's intrinsics).
    #[error("cannot write TOML")]
    TomlWrite(#[source] toml::ser::Error),
    /// The calibration writer's TOML for a camera model does not read back.
    #[error("the calibration writer's TOML does not parse")]
    CalibrationToml(#[source] toml::de::Error),
    /// The calibration writer's TOML for a camera model holds no camera.
    #[error("calibration writer gave no camera")]
    CalibrationNoCamera,
    /// A camera model refused its parameters.
    #[error("{context}")]
    Model {
        /// Which model (`the simulator's camera`, `rescaled camera`).
        context: &'static str,
        /// The optics crate's reason.
        #[source]
        source: panoptes_optics::ModelError,
    },
    /// An OCamCalib model cannot be scaled to another frame size.
    #[error("an OCamCalib model cannot be rescaled to a new frame size")]
    OcamRescale,
    /// A camera of the rig has no pose, so no maps can be built.
    #[error("camera {camera} has no pose (panoptes bev calibrate estimates it)")]
    NoPose {
        /// The camera's name.
        camera: String,
    },
    /// A camera's lookup table cannot be built.
    #[error("camera {camera}")]
    CameraTable {
        /// The camera's name.
        camera: String,
        /// The remap crate's reason.
        #[source]
        source: panoptes_remap::RemapError,
    },
    /// A map-building thread could not be spawned.
    #[error("cannot spawn a map thread")]
    Spawn(#[source] std::io::Error),
    /// A map-building thread panicked.
    #[error("a map thread panicked")]
    MapThreadPanicked,
    /// The output buffer does not have the frame's size.
    #[error("output buffer {got} bytes, need {need}")]
    OutputSize {
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        need: usize,
    },
    /// The simulator's render buffer is too small.
    #[error("render buffer {got} bytes, need {need}")]
    RenderSize {
        /// Bytes given.
        got: usize,
        /// Bytes needed.
        need: usize,
    },
    /// Too few correspondences to estimate a pose.
    #[error("{count} correspondences: at least 4 are needed")]
    TooFewCorrespondences {
        /// Correspondences given.
        count: usize,
    },
    /// The pose estimation found no starting pose.
    #[error("no initial pose")]
    NoInitialPose,
    /// The best pose leaves a correspondence outside the image.
    #[error("no pose sees every correspondence (check camera names and units)")]
    NoPoseFits,
    /// A frame does not fit the tables (hot path: no allocation).
    #[error("input: {0}")]
    Input(&'static str),
    /// A remap error.
    #[error(transparent)]
    Remap(#[from] panoptes_remap::RemapError),
}

/// What is wrong in a rig or correspondence file ([`BevError::Rig`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RigReason {
    /// The `[bev]` grid's bounds or resolution are impossible.
    #[error("bev: needs x_min_m < x_max_m, y_min_m < y_max_m and m_per_px > 0")]
    GridBounds,
    /// The `[bev]` grid is too small or too large.
    #[error("bev: {width}x{height} pixels, each side must be in 2..=8192")]
    GridSize {
        /// Grid width in pixels.
        width: u32,
        /// Grid height in pixels.
        height: u32,
    },
    /// A `[blend]` value is out of range.
    #[error(
        "blend: range_power >= 0, angle_scale_deg > 0, feather_deg > 0, feather_px > 0, 0 < blend_band <= 1, 0 <= gain_smoothing < 1, gain_max >= 1"
    )]
    Blend,
    /// Too few or too many cameras.
    #[error("{count} cameras: a rig has 1..={} cameras", MAX_CAMERAS)]
    CameraCount {
        /// Cameras in the file.
        count: usize,
    },
    /// Two cameras have the same name.
    #[error("camera {camera}: duplicate name")]
    DuplicateCamera {
        /// The name.
        camera: String,
    },
    /// The inline intrinsics gave no camera.
    #[error("camera {camera}: no intrinsics")]
    NoIntrinsics {
        /// The camera's name.
        camera: String,
    },
    /// Both or neither of `calib` and `[camera.intrinsics]` are given.
    #[error("camera {camera}: give exactly one of `calib` and `[camera.intrinsics]`")]
    IntrinsicsSource {
        /// The camera's name.
        camera: String,
    },
    /// The calibration file has no camera of the `calib_camera` name.
    #[error("camera {camera}: {} has no camera {wanted}", calib.display())]
    NoCalibCamera {
        /// The rig camera's name.
        camera: String,
        /// The calibration file.
        calib: PathBuf,
        /// The `calib_camera` asked for.
        wanted: String,
    },
    /// The calibration file has no cameras.
    #[error("camera {camera}: {} has no cameras", calib.display())]
    EmptyCalibration {
        /// The rig camera's name.
        camera: String,
        /// The calibration file.
        calib: PathBuf,
    },
    /// A camera has neither a pose nor a reference pose with calibrated extrinsics.
    #[error(
        "camera {camera}: no pose (give translation_m and yaw/pitch/roll, or a [reference] pose and a calibration file with extrinsics)"
    )]
    NoPose {
        /// The camera's name.
        camera: String,
    },
    /// A correspondence line does not have five fields, or a number does not parse.
    #[error("expected camera,u_px,v_px,x_m,y_m, got {text:?}")]
    Correspondence {
        /// The line (trimmed).
        text: String,
    },
}
