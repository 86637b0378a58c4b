//! Camera models (pinhole, fisheyes, Mei, double sphere, EUCM/UCM, OCamCalib), calibration import,
//! views and float lookup maps, shared by the daemon and clients.
//!
//! | module | what | main items |
//! |---|---|---|
//! | [`model`] | projection models on nalgebra (f64), explicit valid regions, closed-form or iterative inverses | [`CameraModel`] (`project`, `unproject`, `fov_deg`, `with_fov_deg`), [`Projection`], [`Intrinsics`], [`RadTan`], [`Ocam`] |
//! | [`view`] | output views (`pinhole:...`, `equirect:...`), rotation and equirectangular conventions, multi-threaded map building | [`View`], [`build_map`], [`build_map_with`], [`Map`], [`MapOptions`], [`view_rotation`] |
//! | [`calib`] | calibration import with `FILE:LINE: key: reason` errors | [`load`], [`parse`], [`Format`], [`Calibration`], [`Camera`], [`CalibError`], [`to_toml`] |
//! | [`export`] | SLAM settings: ORB-SLAM3 (`File.version: "1.0"`), stella_vslam, masks | [`export::orbslam3`], [`export::stella`], [`export::mask`], [`export::ExportOptions`], [`export::ExportError`] |
//!
//! | model ([`Projection`]) | formula | valid region | inverse |
//! |---|---|---|---|
//! | `Pinhole` + radtan (k1 k2 p1 p2 k3) | `K * distort(x/z, y/z)` | z > 0, radial distortion increasing | radial solve, then 2-D Newton |
//! | `Fov` (w) | `r_d = atan(2 r tan(w/2)) / w` | z > 0 | closed form |
//! | `Kb4` (k1..k4, skew) | `theta_d = theta (1 + k1 t^2 + ..)`, `theta = atan2(hypot(x, y), z)` | `theta_d` increasing (beyond 180 deg) | Newton on theta |
//! | `Equidistant`, `Equisolid`, `Stereographic`, `Orthographic` | `r = f theta`, `2f sin(theta/2)`, `2f tan(theta/2)`, `f sin(theta)` | theta <= 180 deg (90 for orthographic) | closed form |
//! | `Mei` (xi) + radtan | unit sphere, `z + xi`, divide, distort | `z > -w d`, `w = min(xi, 1/xi)`; radtan increasing | undistort, closed-form lift |
//! | `DoubleSphere` (xi, alpha) | Usenko et al. 2018 | `z > -w2 d1` | closed form |
//! | `Eucm` (alpha, beta), `Ucm` (alpha) | `x / (alpha d + (1 - alpha) z)` | `z > -w d` | closed form |
//! | `Ocam` (ss, invpol, centre, c d e) | Scaramuzza | `rho` within the image, angle increasing | exact (Newton on `ss`) |
//!
//! Conventions (OpenCV's): camera frame x right, y down, z forward; pixel centres at integer
//! coordinates. A lens's field of view ([`CameraModel::with_fov_deg`]) further limits any model.
//! `project` / `unproject` return `None` outside the valid region, never a non-finite value.

pub use nalgebra;

pub mod calib;
pub mod export;
pub mod model;
pub mod view;

pub use calib::{CalibError, Calibration, Camera, Format, load, parse, to_toml};
pub use model::{CameraModel, Intrinsics, ModelError, Ocam, Projection, RadTan};
pub use view::{Map, MapOptions, View, ViewParseError, build_map, build_map_with, view_rotation};
