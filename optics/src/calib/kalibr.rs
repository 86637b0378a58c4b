//! Kalibr camchain YAML (`camchain.yaml`, `camchain-imucam.yaml`).
//!
//! `cam0` .. `camN`, each with `camera_model` (pinhole | omni | ds | eucm), `intrinsics`
//! (pinhole `[fu, fv, pu, pv]`, omni `[xi, fu, fv, pu, pv]`, ds `[xi, alpha, fu, fv, pu, pv]`,
//! eucm `[alpha, beta, fu, fv, pu, pv]`), `distortion_model` (radtan | equidistant | fov | none)
//! with `distortion_coeffs`, `resolution [w, h]`, and for n >= 1 `T_cn_cnm1` (4x4, cam n-1 to
//! cam n). The reference frame is `cam0`. A camera without `T_cn_cnm1` is placed through
//! `T_cam_imu` when it and every camera before it have one.

use super::{
    Calibration, Camera, Result, Src, as_nums, as_size, flatten_nums, isometry_from_rows,
    yaml_to_json,
};
use crate::model::{CameraModel, Intrinsics, Projection, RadTan};
use nalgebra::Isometry3;
use serde_json::Value;

pub(super) fn parse(src: &Src<'_>) -> Result<Calibration> {
    let yaml: serde_yaml_ng::Value = serde_yaml_ng::from_str(src.text)
        .map_err(|e| src.syntax(e.location().map(|l| l.line()), e.to_string()))?;
    let root = yaml_to_json(yaml);
    let Value::Object(root) = root else {
        return Err(src.syntax(None, "expected a mapping of cam0, cam1, ..."));
    };
    let mut indices: Vec<usize> = root
        .keys()
        .filter_map(|k| k.strip_prefix("cam").and_then(|n| n.parse::<usize>().ok()))
        .collect();
    indices.sort_unstable();
    if indices.is_empty() {
        return Err(src.key(None, "cam0", "missing: no cameras (cam0, cam1, ...)"));
    }
    for (expected, &n) in indices.iter().enumerate() {
        if n != expected {
            return Err(src.key(
                None,
                format!("cam{expected}"),
                "missing: cameras must be numbered cam0, cam1, ... without gaps",
            ));
        }
    }
    let mut cameras: Vec<Camera> = Vec::with_capacity(indices.len());
    let mut t_imu: Vec<Option<Isometry3<f64>>> = Vec::new();
    for n in indices {
        let name = format!("cam{n}");
        let from = src.line_where(1, |l| l == format!("{name}:")).unwrap_or(1);
        let cam = root
            .get(&name)
            .and_then(Value::as_object)
            .ok_or_else(|| src.key(Some(from), name.clone(), "expected a mapping"))?;
        let line = |key: &str| src.line_of_key(from, key);
        let key = |k: &str| format!("{name}.{k}");
        let get = |k: &str| cam.get(k).filter(|v| !v.is_null());
        let require = |k: &str| get(k).ok_or_else(|| src.key(Some(from), key(k), "missing"));
        let nums = |k: &str| -> Result<Vec<f64>> {
            as_nums(require(k)?).map_err(|e| src.value(line(k), key(k), e))
        };
        let string = |k: &str| -> Result<Option<String>> {
            match get(k) {
                None => Ok(None),
                Some(Value::String(s)) => Ok(Some(s.clone())),
                Some(_) => Err(src.key(line(k), key(k), "expected a string")),
            }
        };

        let camera_model = string("camera_model")?
            .ok_or_else(|| src.key(Some(from), key("camera_model"), "missing"))?;
        let intr = nums("intrinsics")?;
        let distortion = string("distortion_model")?.unwrap_or_else(|| "none".into());
        let coeffs = match get("distortion_coeffs") {
            None => Vec::new(),
            Some(v) => as_nums(v)
                .map_err(|e| src.value(line("distortion_coeffs"), key("distortion_coeffs"), e))?,
        };
        let res = nums("resolution")?;
        if res.len() != 2 {
            return Err(src.key(
                line("resolution"),
                key("resolution"),
                format!("expected [width, height], found {} numbers", res.len()),
            ));
        }
        let size = |v: f64| {
            as_size(&Value::from(v))
                .map_err(|e| src.value(line("resolution"), key("resolution"), e))
        };
        let (width, height) = (size(res[0])?, size(res[1])?);

        let n_intr = match camera_model.as_str() {
            "pinhole" => 4,
            "omni" => 5,
            "ds" | "eucm" => 6,
            other => {
                return Err(src.key(
                    line("camera_model"),
                    key("camera_model"),
                    format!(
                        "unsupported camera model `{other}` (expected pinhole, omni, ds, eucm)"
                    ),
                ));
            }
        };
        if intr.len() != n_intr {
            return Err(src.key(
                line("intrinsics"),
                key("intrinsics"),
                format!(
                    "`{camera_model}` needs {n_intr} intrinsics, found {}",
                    intr.len()
                ),
            ));
        }
        let k = Intrinsics::new(
            intr[n_intr - 4],
            intr[n_intr - 3],
            intr[n_intr - 2],
            intr[n_intr - 1],
        );
        let n_coeffs = match distortion.as_str() {
            "radtan" => 4,
            "equidistant" => 4,
            "fov" => 1,
            "none" => 0,
            other => {
                return Err(src.key(
                    line("distortion_model"),
                    key("distortion_model"),
                    format!("unsupported distortion model `{other}` (expected radtan, equidistant, fov, none)"),
                ));
            }
        };
        if coeffs.len() != n_coeffs && !(n_coeffs == 0 && coeffs.iter().all(|&c| c == 0.0)) {
            return Err(src.key(
                line("distortion_coeffs"),
                key("distortion_coeffs"),
                format!(
                    "`{distortion}` needs {n_coeffs} coefficients, found {}",
                    coeffs.len()
                ),
            ));
        }
        let radtan = || {
            if coeffs.len() == 4 {
                RadTan::new(coeffs[0], coeffs[1], coeffs[2], coeffs[3], 0.0)
            } else {
                RadTan::default()
            }
        };
        let unsupported = || {
            src.key(
                line("distortion_model"),
                key("distortion_model"),
                format!(
                    "`{distortion}` distortion with a `{camera_model}` camera is not supported"
                ),
            )
        };
        let projection = match (camera_model.as_str(), distortion.as_str()) {
            ("pinhole", "radtan" | "none") => Projection::Pinhole {
                k,
                radtan: radtan(),
            },
            ("pinhole", "equidistant") => Projection::Kb4 {
                k,
                k1: coeffs[0],
                k2: coeffs[1],
                k3: coeffs[2],
                k4: coeffs[3],
                alpha: 0.0,
            },
            ("pinhole", "fov") => Projection::Fov { k, w: coeffs[0] },
            ("omni", "radtan" | "none") => Projection::Mei {
                k,
                xi: intr[0],
                radtan: radtan(),
            },
            ("ds", "none") => Projection::DoubleSphere {
                k,
                xi: intr[0],
                alpha: intr[1],
            },
            ("eucm", "none") => Projection::Eucm {
                k,
                alpha: intr[0],
                beta: intr[1],
            },
            _ => return Err(unsupported()),
        };
        let model = CameraModel::new(width, height, projection).map_err(|e| {
            let (k, l) = match e.param {
                "width" | "height" => ("resolution", line("resolution")),
                "fx" | "fy" | "cx" | "cy" | "xi" | "alpha" | "beta" => {
                    ("intrinsics", line("intrinsics"))
                }
                _ => ("distortion_coeffs", line("distortion_coeffs")),
            };
            src.key(l, key(k), format!("{}: {}", e.param, e.reason))
        })?;

        let transform = |k: &str| -> Result<Option<Isometry3<f64>>> {
            match get(k) {
                None => Ok(None),
                Some(v) => {
                    let flat = flatten_nums(v).map_err(|e| src.value(line(k), key(k), e))?;
                    isometry_from_rows(&flat)
                        .map(Some)
                        .map_err(|e| src.value(line(k), key(k), e))
                }
            }
        };
        let cam_imu = transform("T_cam_imu")?;
        let t_cam_ref = if n == 0 {
            Isometry3::identity()
        } else if let Some(t) = transform("T_cn_cnm1")? {
            t * cameras[n - 1].t_cam_ref
        } else if let (Some(t), Some(Some(t0))) = (cam_imu, t_imu.first()) {
            // T_cn_c0 = T_cn_imu * T_c0_imu^-1
            t * t0.inverse()
        } else {
            return Err(src.key(
                Some(from),
                key("T_cn_cnm1"),
                "missing (and no T_cam_imu for this camera and cam0)",
            ));
        };
        t_imu.push(cam_imu);
        cameras.push(Camera {
            name,
            model,
            t_cam_ref,
        });
    }
    Ok(Calibration {
        reference: "cam0".into(),
        cameras,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::{CalibError, load, tests::write_temp};
    use super::*;

    pub const CAMCHAIN: &str = "cam0:
  T_cam_imu:
  - [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975]
  - [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768]
  - [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [0.9999972564778, 0.0023171357, 0.000343393, -0.110073808127]
  - [-0.0023171757, 0.9999971, 0.0001149, 0.000399121547014]
  - [-0.00034312, -0.00011567, 0.99999994, -0.000853702503358]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: omni
  distortion_coeffs: [-0.1, 0.02, 0.0001, -0.0002]
  distortion_model: radtan
  intrinsics: [0.95, 700.0, 701.0, 376.0, 240.0]
  resolution: [752, 480]
cam2:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.1]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: ds
  distortion_coeffs: []
  distortion_model: none
  intrinsics: [-0.2, 0.58, 349.7, 349.6, 365.4, 238.5]
  resolution: [752, 480]
cam3:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.1]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  distortion_coeffs: [0.02, 0.003, -0.001, 0.0002]
  distortion_model: equidistant
  intrinsics: [330.0, 331.0, 640.0, 400.0]
  resolution: [1280, 800]
cam4:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.1]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: eucm
  distortion_model: none
  intrinsics: [0.6, 1.1, 400.0, 400.0, 640.0, 400.0]
  resolution: [1280, 800]
cam5:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.1]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  distortion_coeffs: [0.9]
  distortion_model: fov
  intrinsics: [400.0, 400.0, 640.0, 400.0]
  resolution: [1280, 800]
";

    #[test]
    fn camchain_all_models_and_chain() {
        let c = load(write_temp("camchain.yaml", CAMCHAIN)).unwrap();
        assert_eq!(c.reference, "cam0");
        assert_eq!(c.cameras.len(), 6);
        let names: Vec<_> = c.cameras.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["cam0", "cam1", "cam2", "cam3", "cam4", "cam5"]);
        assert!(
            matches!(c.cameras[0].model.projection(), Projection::Pinhole { k, radtan } if k.fx == 458.654 && radtan.k1 == -0.28340811)
        );
        assert!(
            matches!(c.cameras[1].model.projection(), Projection::Mei { k, xi, radtan } if k.fx == 700.0 && *xi == 0.95 && radtan.p2 == -0.0002)
        );
        assert!(
            matches!(c.cameras[2].model.projection(), Projection::DoubleSphere { xi, alpha, .. } if *xi == -0.2 && *alpha == 0.58)
        );
        assert!(
            matches!(c.cameras[3].model.projection(), Projection::Kb4 { k4, .. } if *k4 == 0.0002)
        );
        assert!(
            matches!(c.cameras[4].model.projection(), Projection::Eucm { alpha, beta, .. } if *alpha == 0.6 && *beta == 1.1)
        );
        assert!(matches!(c.cameras[5].model.projection(), Projection::Fov { w, .. } if *w == 0.9));
        assert_eq!(c.cameras[0].t_cam_ref, Isometry3::identity());
        // Chained: cam3 = three steps of -0.1 in x after cam1's -0.11.
        let t3 = c.cameras[3].t_cam_ref;
        let origin_ref_in_cam3 = t3 * nalgebra::Point3::origin();
        assert!(
            (origin_ref_in_cam3.x - (-0.110073808127 - 0.2)).abs() < 1e-3,
            "{origin_ref_in_cam3}"
        );
    }

    fn err(text: &str) -> CalibError {
        load(write_temp("camchain.yaml", text)).unwrap_err()
    }

    #[test]
    fn camchain_errors() {
        let e = err(&CAMCHAIN.replace(
            "intrinsics: [0.95, 700.0, 701.0, 376.0, 240.0]",
            "intrinsics: [700.0, 701.0, 376.0, 240.0]",
        ));
        assert_eq!(e.key(), Some("cam1.intrinsics"));
        assert_eq!(e.line(), Some(23));
        assert!(
            e.to_string()
                .contains("camchain.yaml:23: cam1.intrinsics: `omni` needs 5 intrinsics, found 4"),
            "{e}"
        );

        let e = err(&CAMCHAIN.replace("distortion_model: fov", "distortion_model: rational"));
        assert_eq!(e.key(), Some("cam5.distortion_model"));

        let e = err(&CAMCHAIN.replace("camera_model: eucm", "camera_model: kb8"));
        assert_eq!(e.key(), Some("cam4.camera_model"));

        let e = err(&CAMCHAIN.replace(
            "  camera_model: ds\n  distortion_coeffs: []\n  distortion_model: none",
            "  camera_model: ds\n  distortion_coeffs: [0.1]\n  distortion_model: radtan",
        ));
        assert_eq!(e.key(), Some("cam2.distortion_coeffs"));

        let e = err(&CAMCHAIN.replace(
            "resolution: [752, 480]\n  rostopic",
            "resolution: [752]\n  rostopic",
        ));
        assert_eq!(e.key(), Some("cam0.resolution"));
        assert_eq!(e.line(), Some(12));

        let e = err(&CAMCHAIN.replace("intrinsics: [458.654,", "intrinsics: [-458.654,"));
        assert_eq!(e.key(), Some("cam0.intrinsics"));
        assert!(e.to_string().contains("fx: must be > 0"), "{e}");

        let e = err(&CAMCHAIN.replace("cam2:", "cam7:"));
        assert_eq!(e.key(), Some("cam2"));

        let e = err(&CAMCHAIN.replace("cam1:\n  T_cn_cnm1:", "cam1:\n  T_other:"));
        assert_eq!(e.key(), Some("cam1.T_cn_cnm1"));

        let e = err(&CAMCHAIN.replace(
            "  - [0.0, 0.0, 0.0, 1.0]\n  camera_model: ds",
            "  camera_model: ds",
        ));
        assert_eq!(e.key(), Some("cam2.T_cn_cnm1"));
        assert!(e.to_string().contains("4x4"), "{e}");

        let e = err("cam0:\n  camera_model: [pinhole\n");
        assert!(
            matches!(e, CalibError::Syntax { line: Some(_), .. }),
            "{e:?}"
        );
    }
}
