//! Basalt calibration JSON.
//!
//! `{"value0": {"T_imu_cam": [{px, py, pz, qx, qy, qz, qw}, ...], "intrinsics": [{"camera_type":
//! "ds" | "kb4" | "eucm" | "ucm" | "pinhole" | "fov", "intrinsics": {fx, fy, cx, cy, ...}}, ...],
//! "resolution": [[w, h], ...]}}`. The reference frame is `imu`.

use super::{Calibration, Camera, Result, Src, as_num, as_size, isometry_from};
use crate::model::{CameraModel, Intrinsics, Projection, RadTan};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde_json::Value;

pub(super) fn parse(src: &Src<'_>) -> Result<Calibration> {
    let root: Value =
        serde_json::from_str(src.text).map_err(|e| src.syntax(Some(e.line()), e.to_string()))?;
    let v0 = root
        .get("value0")
        .ok_or_else(|| src.key(None, "value0", "missing"))?;
    let list = |k: &str| -> Result<&Vec<Value>> {
        v0.get(k)
            .ok_or_else(|| src.key(None, format!("value0.{k}"), "missing"))?
            .as_array()
            .ok_or_else(|| {
                src.key(
                    src.line_of_key(1, k),
                    format!("value0.{k}"),
                    "expected a list",
                )
            })
    };
    let intrinsics = list("intrinsics")?;
    let poses = list("T_imu_cam")?;
    let resolution = list("resolution")?;
    if poses.len() != intrinsics.len() {
        return Err(src.key(
            src.line_of_key(1, "T_imu_cam"),
            "value0.T_imu_cam",
            format!("{} poses for {} cameras", poses.len(), intrinsics.len()),
        ));
    }
    if resolution.len() != intrinsics.len() {
        return Err(src.key(
            src.line_of_key(1, "resolution"),
            "value0.resolution",
            format!(
                "{} resolutions for {} cameras",
                resolution.len(),
                intrinsics.len()
            ),
        ));
    }
    // Line of the i-th camera_type, for errors inside intrinsics[i].
    let type_line = |i: usize| {
        let mut line = 0;
        for _ in 0..=i {
            line = src.line_of_key(line + 1, "camera_type")?;
        }
        Some(line)
    };
    let mut cameras = Vec::with_capacity(intrinsics.len());
    for (i, ((cam, pose), res)) in intrinsics.iter().zip(poses).zip(resolution).enumerate() {
        let prefix = format!("value0.intrinsics[{i}]");
        let tl = type_line(i);
        let camera_type = cam
            .get("camera_type")
            .ok_or_else(|| src.key(None, format!("{prefix}.camera_type"), "missing"))?
            .as_str()
            .ok_or_else(|| src.key(tl, format!("{prefix}.camera_type"), "expected a string"))?;
        let params = cam
            .get("intrinsics")
            .and_then(Value::as_object)
            .ok_or_else(|| {
                src.key(
                    tl,
                    format!("{prefix}.intrinsics"),
                    "missing or not a mapping",
                )
            })?;
        let p = |k: &str| -> Result<f64> {
            let key = format!("{prefix}.intrinsics.{k}");
            let line = tl.and_then(|l| src.line_of_key(l, k));
            as_num(
                params
                    .get(k)
                    .ok_or_else(|| src.key(tl, key.clone(), "missing"))?,
            )
            .map_err(|e| src.value(line, key, e))
        };
        let k = Intrinsics::new(p("fx")?, p("fy")?, p("cx")?, p("cy")?);
        let projection = match camera_type {
            "pinhole" => Projection::Pinhole {
                k,
                radtan: RadTan::default(),
            },
            "kb4" => Projection::Kb4 {
                k,
                k1: p("k1")?,
                k2: p("k2")?,
                k3: p("k3")?,
                k4: p("k4")?,
                alpha: 0.0,
            },
            "ds" => Projection::DoubleSphere {
                k,
                xi: p("xi")?,
                alpha: p("alpha")?,
            },
            "eucm" => Projection::Eucm {
                k,
                alpha: p("alpha")?,
                beta: p("beta")?,
            },
            "ucm" => Projection::Ucm {
                k,
                alpha: p("alpha")?,
            },
            "fov" => Projection::Fov { k, w: p("w")? },
            other => {
                return Err(src.key(
                    tl,
                    format!("{prefix}.camera_type"),
                    format!("unsupported camera type `{other}` (expected ds, kb4, eucm, ucm, pinhole, fov)"),
                ));
            }
        };
        let res_key = format!("value0.resolution[{i}]");
        let res_line = src.line_of_key(1, "resolution");
        let wh = res
            .as_array()
            .filter(|a| a.len() == 2)
            .ok_or_else(|| src.key(res_line, res_key.clone(), "expected [width, height]"))?;
        let width = as_size(&wh[0]).map_err(|e| src.value(res_line, res_key.clone(), e))?;
        let height = as_size(&wh[1]).map_err(|e| src.value(res_line, res_key.clone(), e))?;
        let model = CameraModel::new(width, height, projection).map_err(|e| {
            let key = if matches!(e.param, "width" | "height") {
                res_key.clone()
            } else {
                format!("{prefix}.intrinsics.{}", e.param)
            };
            src.key(tl.and_then(|l| src.line_of_key(l, e.param)), key, e.reason)
        })?;

        let pose_key = format!("value0.T_imu_cam[{i}]");
        let pose_line = src.line_of_key(1, "T_imu_cam");
        let q = |k: &str| -> Result<f64> {
            let v = pose
                .get(k)
                .ok_or_else(|| src.key(pose_line, format!("{pose_key}.{k}"), "missing"))?;
            as_num(v).map_err(|e| src.value(pose_line, format!("{pose_key}.{k}"), e))
        };
        let quat = Quaternion::new(q("qw")?, q("qx")?, q("qy")?, q("qz")?);
        if (quat.norm() - 1.0).abs() > 1e-3 {
            return Err(src.key(
                pose_line,
                pose_key,
                format!("quaternion norm {} is not 1", quat.norm()),
            ));
        }
        let rot = UnitQuaternion::from_quaternion(quat);
        let t_imu_cam = Isometry3::from_parts(Translation3::new(q("px")?, q("py")?, q("pz")?), rot);
        // Re-check through the common path (finite values, proper rotation).
        let t_imu_cam = isometry_from(
            *rot.to_rotation_matrix().matrix(),
            t_imu_cam.translation.vector,
        )
        .map_err(|e| src.value(pose_line, format!("value0.T_imu_cam[{i}]"), e))?;
        cameras.push(Camera {
            name: format!("cam{i}"),
            model,
            t_cam_ref: t_imu_cam.inverse(),
        });
    }
    Ok(Calibration {
        reference: "imu".into(),
        cameras,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::{CalibError, load, tests::write_temp};
    use super::*;
    use nalgebra::{Point3, Vector3};

    const BASALT: &str = r#"{
    "value0": {
        "T_imu_cam": [
            {
                "px": -0.0165,
                "py": -0.0680,
                "pz": 0.0044,
                "qx": -0.0078,
                "qy": 0.0104,
                "qz": 0.7017,
                "qw": 0.7123
            },
            {
                "px": 0.5,
                "py": 0.0,
                "pz": 0.0,
                "qx": 0.0,
                "qy": 0.0,
                "qz": 0.0,
                "qw": 1.0
            },
            {
                "px": 0.0, "py": 0.0, "pz": 0.0, "qx": 0.0, "qy": 0.0, "qz": 0.0, "qw": 1.0
            },
            {
                "px": 0.0, "py": 0.0, "pz": 0.0, "qx": 0.0, "qy": 0.0, "qz": 0.0, "qw": 1.0
            },
            {
                "px": 0.0, "py": 0.0, "pz": 0.0, "qx": 0.0, "qy": 0.0, "qz": 0.0, "qw": 1.0
            }
        ],
        "intrinsics": [
            {
                "camera_type": "ds",
                "intrinsics": {
                    "fx": 349.7,
                    "fy": 349.6,
                    "cx": 365.4,
                    "cy": 238.5,
                    "xi": -0.2,
                    "alpha": 0.58
                }
            },
            {
                "camera_type": "kb4",
                "intrinsics": {
                    "fx": 380.0,
                    "fy": 380.1,
                    "cx": 320.0,
                    "cy": 240.0,
                    "k1": 0.01,
                    "k2": -0.002,
                    "k3": 0.0003,
                    "k4": -0.0001
                }
            },
            {
                "camera_type": "eucm",
                "intrinsics": {"fx": 400.0, "fy": 400.0, "cx": 320.0, "cy": 240.0, "alpha": 0.6, "beta": 1.1}
            },
            {
                "camera_type": "ucm",
                "intrinsics": {"fx": 400.0, "fy": 400.0, "cx": 320.0, "cy": 240.0, "alpha": 0.6}
            },
            {
                "camera_type": "pinhole",
                "intrinsics": {"fx": 400.0, "fy": 400.0, "cx": 320.0, "cy": 240.0}
            }
        ],
        "resolution": [[752, 480], [640, 480], [640, 480], [640, 480], [640, 480]],
        "calib_accel_bias": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        "imu_update_rate": 200.0
    }
}"#;

    #[test]
    fn basalt_all_types() {
        let c = load(write_temp("calib.json", BASALT)).unwrap();
        assert_eq!(c.reference, "imu");
        assert_eq!(c.cameras.len(), 5);
        assert!(
            matches!(c.cameras[0].model.projection(), Projection::DoubleSphere { xi, alpha, .. } if *xi == -0.2 && *alpha == 0.58)
        );
        assert_eq!(c.cameras[0].model.width(), 752);
        assert!(
            matches!(c.cameras[1].model.projection(), Projection::Kb4 { k3, .. } if *k3 == 0.0003)
        );
        assert!(matches!(
            c.cameras[2].model.projection(),
            Projection::Eucm { .. }
        ));
        assert!(matches!(
            c.cameras[3].model.projection(),
            Projection::Ucm { .. }
        ));
        assert!(matches!(
            c.cameras[4].model.projection(),
            Projection::Pinhole { .. }
        ));
        // T_cam_imu = T_imu_cam^-1: camera 1 sits at +0.5 x in the IMU frame.
        let cam1_origin_in_imu = c.cameras[1].t_cam_ref.inverse() * Point3::origin();
        assert!((cam1_origin_in_imu.coords - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-12);
        let p = c.cameras[0].t_cam_ref.inverse() * Point3::origin();
        assert!((p.coords - Vector3::new(-0.0165, -0.0680, 0.0044)).norm() < 1e-12);
    }

    fn err(text: &str) -> CalibError {
        load(write_temp("calib.json", text)).unwrap_err()
    }

    #[test]
    fn basalt_errors() {
        let e = err(&BASALT.replace("\"camera_type\": \"kb4\"", "\"camera_type\": \"kb8\""));
        assert_eq!(e.key(), Some("value0.intrinsics[1].camera_type"));
        assert_eq!(e.line(), Some(45));
        assert!(
            e.to_string().contains(
                "calib.json:45: value0.intrinsics[1].camera_type: unsupported camera type `kb8`"
            ),
            "{e}"
        );

        let e = err(&BASALT.replace("\"k3\": 0.0003,", ""));
        assert_eq!(e.key(), Some("value0.intrinsics[1].intrinsics.k3"));

        let e = err(&BASALT.replace("\"alpha\": 0.58", "\"alpha\": \"high\""));
        assert_eq!(e.key(), Some("value0.intrinsics[0].intrinsics.alpha"));
        assert_eq!(e.line(), Some(41));

        let e = err(&BASALT.replace("\"alpha\": 0.58", "\"alpha\": 1.58"));
        assert_eq!(e.key(), Some("value0.intrinsics[0].intrinsics.alpha"));

        let e = err(&BASALT.replace("\"qw\": 0.7123", "\"qw\": 0.2"));
        assert_eq!(e.key(), Some("value0.T_imu_cam[0]"));

        let e = err(&BASALT.replace("[[752, 480], ", "["));
        assert_eq!(e.key(), Some("value0.resolution"));

        let text = BASALT.replace("\"value0\"", "\"value1\"");
        let e = super::super::parse(
            &text,
            super::super::Format::Basalt,
            std::path::Path::new("calib.json"),
        )
        .unwrap_err();
        assert_eq!(e.key(), Some("value0"));

        let e = err(&BASALT.replace("\"fx\": 349.7,", "\"fx\": 349.7,,"));
        assert!(
            matches!(e, CalibError::Syntax { line: Some(36), .. }),
            "{e:?}"
        );
    }
}
