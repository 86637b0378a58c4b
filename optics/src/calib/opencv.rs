//! OpenCV FileStorage YAML (`%YAML:1.0`, `!!opencv-matrix`) and JSON (`"type_id":
//! "opencv-matrix"`) camera files.
//!
//! Keys: the camera matrix (`camera_matrix`, `K`, `cameraMatrix`, `intrinsic_matrix`), the
//! distortion (`dist_coeffs`, `distortion_coefficients`, `D`, `distCoeffs`, `distortion`), the
//! size (`image_width` + `image_height`, `width` + `height`, or `resolution` / `image_size` /
//! `imageSize` as `[w, h]`), the Mei `xi`. The model:
//! - `xi` present: Mei (cv2.omnidir), D = k1 k2 p1 p2;
//! - D with 4 elements and a key saying fisheye (`distortion_model`, `camera_model`, `model`,
//!   `lens`, `type` containing fisheye / equidistant / kb4 / kannala, or `fisheye: 1|true`):
//!   OpenCV fisheye (KB4);
//! - otherwise pinhole with D = k1 k2 p1 p2 [k3] (longer D only when the rational / prism terms
//!   are zero).
//!
//! Surround-view extras (`project_matrix`, `scale_xy`, `shift_xy`) and anything else are ignored.

use super::{
    Calibration, Camera, Result, Src, ValueError, as_num, as_size, type_name, yaml_to_json,
};
use crate::model::{CameraModel, Intrinsics, Projection, RadTan};
use nalgebra::Isometry3;
use serde_json::Value;

pub(super) fn parse_yaml(src: &Src<'_>) -> Result<Calibration> {
    // `%YAML:1.0` is not a valid YAML directive: blank it, keeping the line numbers.
    let text = src.text.trim_start_matches('\u{feff}');
    let text = if text.starts_with("%YAML") {
        match text.find('\n') {
            Some(nl) => format!("#{}", &text[1..nl].replace(':', " ")) + &text[nl..],
            None => String::new(),
        }
    } else {
        text.to_string()
    };
    let yaml: serde_yaml_ng::Value = serde_yaml_ng::from_str(&text)
        .map_err(|e| src.syntax(e.location().map(|l| l.line()), e.to_string()))?;
    interpret(src, &yaml_to_json(yaml))
}

pub(super) fn parse_json(src: &Src<'_>) -> Result<Calibration> {
    let root: Value =
        serde_json::from_str(src.text).map_err(|e| src.syntax(Some(e.line()), e.to_string()))?;
    interpret(src, &root)
}

/// A matrix: `!!opencv-matrix` / `opencv-matrix` mapping, a flat list, or a list of rows.
fn matrix(v: &Value) -> std::result::Result<(usize, usize, Vec<f64>), ValueError> {
    match v {
        Value::Object(m) => {
            let data = m.get("data").ok_or(ValueError::MissingField {
                what: "matrix",
                field: "data",
            })?;
            let data = super::flatten_nums(data).map_err(|e| ValueError::Field {
                field: "data",
                source: Box::new(e),
            })?;
            let rows = m.get("rows").map(as_num).transpose()?.map(|x| x as usize);
            let cols = m.get("cols").map(as_num).transpose()?.map(|x| x as usize);
            let (rows, cols) = match (rows, cols) {
                (Some(r), Some(c)) => (r, c),
                _ => (1, data.len()),
            };
            if rows * cols != data.len() {
                return Err(ValueError::Shape {
                    rows,
                    cols,
                    len: data.len(),
                });
            }
            Ok((rows, cols, data))
        }
        Value::Array(a) if a.iter().all(Value::is_array) => {
            let rows = a.len();
            let data = super::flatten_nums(v)?;
            let cols = data.len().checked_div(rows).unwrap_or(0);
            if rows * cols != data.len() {
                return Err(ValueError::RaggedRows);
            }
            Ok((rows, cols, data))
        }
        Value::Array(_) => {
            let data = super::as_nums(v)?;
            Ok((1, data.len(), data))
        }
        Value::Number(_) => Ok((1, 1, vec![as_num(v)?])),
        other => Err(ValueError::Type {
            expected: "a matrix",
            found: type_name(other),
        }),
    }
}

const K_KEYS: &[&str] = &[
    "camera_matrix",
    "K",
    "cameraMatrix",
    "intrinsic_matrix",
    "Camera_Matrix",
];
const D_KEYS: &[&str] = &[
    "dist_coeffs",
    "distortion_coefficients",
    "D",
    "distCoeffs",
    "distortion",
    "Distortion_Coefficients",
];
const HINT_KEYS: &[&str] = &[
    "distortion_model",
    "camera_model",
    "model",
    "lens",
    "lens_type",
    "type",
    "camera_type",
];

fn interpret(src: &Src<'_>, root: &Value) -> Result<Calibration> {
    let obj = root
        .as_object()
        .ok_or_else(|| src.syntax(None, "expected a mapping at the top level"))?;
    let line = |k: &str| src.line_of_key(1, k);
    let find = |keys: &[&'static str]| {
        keys.iter()
            .find_map(|k| obj.get(*k).filter(|v| !v.is_null()).map(|v| (*k, v)))
    };

    let (k_key, k_val) = find(K_KEYS).ok_or_else(|| {
        src.key(
            None,
            "camera_matrix",
            "missing (also tried K, cameraMatrix)",
        )
    })?;
    let (rows, cols, k) = matrix(k_val).map_err(|e| src.value(line(k_key), k_key, e))?;
    if (rows, cols) != (3, 3) {
        return Err(src.key(
            line(k_key),
            k_key,
            format!("expected a 3x3 matrix, found {rows}x{cols}"),
        ));
    }
    let intr = Intrinsics::new(k[0], k[4], k[2], k[5]);
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-12 {
        return Err(src.key(
            line(k_key),
            k_key,
            "expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]",
        ));
    }
    let skew = k[1];

    let (d_key, d) = match find(D_KEYS) {
        None => ("dist_coeffs", Vec::new()),
        Some((key, v)) => (key, matrix(v).map_err(|e| src.value(line(key), key, e))?.2),
    };

    let size = |k: &str| -> Result<Option<u32>> {
        obj.get(k)
            .map(|v| as_size(v).map_err(|e| src.value(line(k), k, e)))
            .transpose()
    };
    let (width, height) = if let (Some(w), Some(h)) = (size("image_width")?, size("image_height")?)
    {
        (w, h)
    } else if let (Some(w), Some(h)) = (size("width")?, size("height")?) {
        (w, h)
    } else if let Some((key, v)) = find(&["resolution", "image_size", "imageSize", "img_size"]) {
        let (_, _, wh) = matrix(v).map_err(|e| src.value(line(key), key, e))?;
        if wh.len() != 2 {
            return Err(src.key(
                line(key),
                key,
                format!("expected [width, height], found {} numbers", wh.len()),
            ));
        }
        let w = as_size(&Value::from(wh[0])).map_err(|e| src.value(line(key), key, e))?;
        let h = as_size(&Value::from(wh[1])).map_err(|e| src.value(line(key), key, e))?;
        (w, h)
    } else {
        return Err(src.key(
            None,
            "image_width",
            "missing image size (image_width/image_height, width/height or resolution)",
        ));
    };

    let xi = match obj.get("xi") {
        None => None,
        Some(v) => {
            let (_, _, x) = matrix(v).map_err(|e| src.value(line("xi"), "xi", e))?;
            if x.len() != 1 {
                return Err(src.key(
                    line("xi"),
                    "xi",
                    format!("expected one number, found {}", x.len()),
                ));
            }
            Some(x[0])
        }
    };
    let fisheye_hint = HINT_KEYS.iter().any(|k| {
        obj.get(*k).and_then(Value::as_str).is_some_and(|s| {
            let s = s.to_ascii_lowercase();
            ["fisheye", "equidistant", "kb4", "kannala"]
                .iter()
                .any(|w| s.contains(w))
        })
    }) || matches!(obj.get("fisheye"), Some(Value::Bool(true)))
        || obj.get("fisheye").and_then(Value::as_f64) == Some(1.0);

    let no_skew = |model: &str| -> Result<()> {
        if skew != 0.0 {
            Err(src.key(
                line(k_key),
                k_key,
                format!("skew K[0][1] = {skew} is not supported by the {model} model"),
            ))
        } else {
            Ok(())
        }
    };
    let projection = if let Some(xi) = xi {
        no_skew("Mei")?;
        let c = match d.len() {
            0 => [0.0; 4],
            4 => [d[0], d[1], d[2], d[3]],
            n => {
                return Err(src.key(
                    line(d_key),
                    d_key,
                    format!("the Mei model (xi) needs 4 coefficients k1 k2 p1 p2, found {n}"),
                ));
            }
        };
        Projection::Mei {
            k: intr,
            xi,
            radtan: RadTan::new(c[0], c[1], c[2], c[3], 0.0),
        }
    } else if fisheye_hint {
        if d.len() != 4 && !d.is_empty() {
            return Err(src.key(
                line(d_key),
                d_key,
                format!(
                    "the fisheye model needs 4 coefficients k1..k4, found {}",
                    d.len()
                ),
            ));
        }
        let c = if d.is_empty() {
            [0.0; 4]
        } else {
            [d[0], d[1], d[2], d[3]]
        };
        Projection::Kb4 {
            k: intr,
            k1: c[0],
            k2: c[1],
            k3: c[2],
            k4: c[3],
            alpha: skew / intr.fx,
        }
    } else {
        no_skew("pinhole")?;
        let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
        match d.len() {
            0 | 4 | 5 => {}
            8 | 12 | 14 if d[5..].iter().all(|&x| x == 0.0) => {}
            n => {
                return Err(src.key(
                    line(d_key),
                    d_key,
                    format!("{n} coefficients: only k1 k2 p1 p2 [k3] are supported (rational / prism / tilt terms must be 0)"),
                ));
            }
        }
        Projection::Pinhole {
            k: intr,
            radtan: RadTan::new(at(0), at(1), at(2), at(3), at(4)),
        }
    };
    let model = CameraModel::new(width, height, projection).map_err(|e| {
        let key = match e.param {
            "fx" | "fy" | "cx" | "cy" => k_key,
            "xi" => "xi",
            "width" | "height" => "image_width",
            _ => d_key,
        };
        src.key(line(key), key, format!("{}: {}", e.param, e.reason))
    })?;
    let name = obj
        .get("camera_name")
        .and_then(Value::as_str)
        .map(str::to_string)
        .unwrap_or_else(|| src.stem());
    Ok(Calibration {
        reference: name.clone(),
        cameras: vec![Camera {
            name,
            model,
            t_cam_ref: Isometry3::identity(),
        }],
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::{CalibError, load, tests::write_temp};
    use super::*;

    const PINHOLE_YAML: &str = "%YAML:1.0
---
calibration_time: \"Mon 01 Jan 2024\"
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.0e+02, 0., 3.195e+02, 0., 5.01e+02, 2.395e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.28, 0.07, 1.0e-03, -2.0e-04, 0. ]
avg_reprojection_error: 0.21
";

    const FISHEYE_YAML: &str = "%YAML:1.0
---
model: fisheye
resolution: !!opencv-matrix
   rows: 2
   cols: 1
   dt: i
   data: [ 1280, 800 ]
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 331.38, 0., 632.95, 0., 332.59, 401.43, 0., 0., 1. ]
dist_coeffs: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ 0.0286, 0.0029, -0.0015, -0.0045 ]
project_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]
scale_xy: !!opencv-matrix
   rows: 2
   cols: 1
   dt: f
   data: [ 0.7, 0.8 ]
";

    const MEI_JSON: &str = r#"{
    "camera_name": "omni",
    "image_width": 752,
    "image_height": 480,
    "camera_matrix": {
        "type_id": "opencv-matrix",
        "rows": 3,
        "cols": 3,
        "dt": "d",
        "data": [414.1, 0.0, 376.0, 0.0, 414.1, 240.0, 0.0, 0.0, 1.0]
    },
    "xi": 0.9989,
    "D": {
        "type_id": "opencv-matrix",
        "rows": 1,
        "cols": 4,
        "dt": "d",
        "data": [-0.178, 0.072, 0.00047, 0.00093]
    }
}"#;

    #[test]
    fn opencv_yaml_pinhole_fisheye_and_json_mei() {
        let c = load(write_temp("left.yaml", PINHOLE_YAML)).unwrap();
        assert_eq!(c.cameras[0].name, "left");
        let m = &c.cameras[0].model;
        assert_eq!((m.width(), m.height()), (640, 480));
        assert!(
            matches!(m.projection(), Projection::Pinhole { k, radtan } if k.fx == 500.0 && k.cy == 239.5 && radtan.p2 == -2.0e-4)
        );

        let c = load(write_temp("front.yaml", FISHEYE_YAML)).unwrap();
        let m = &c.cameras[0].model;
        assert_eq!((m.width(), m.height()), (1280, 800));
        assert!(matches!(m.projection(), Projection::Kb4 { k4, .. } if *k4 == -0.0045));
        // Without the hint, 4 coefficients are pinhole k1 k2 p1 p2.
        let c = load(write_temp(
            "front.yaml",
            &FISHEYE_YAML.replace("model: fisheye\n", ""),
        ))
        .unwrap();
        assert!(matches!(
            c.cameras[0].model.projection(),
            Projection::Pinhole { .. }
        ));

        let c = load(write_temp("omni.json", MEI_JSON)).unwrap();
        assert_eq!(c.cameras[0].name, "omni");
        assert!(
            matches!(c.cameras[0].model.projection(), Projection::Mei { xi, radtan, .. } if *xi == 0.9989 && radtan.k1 == -0.178)
        );
        // A JSON file with plain lists works too.
        let plain = r#"{"camera_matrix": [[400, 0, 320], [0, 400, 240], [0, 0, 1]], "dist_coeffs": [0.1, 0.01, 0, 0, 0.001], "width": 640, "height": 480}"#;
        let c = load(write_temp("plain.json", plain)).unwrap();
        assert!(
            matches!(c.cameras[0].model.projection(), Projection::Pinhole { radtan, .. } if radtan.k3 == 0.001)
        );
    }

    fn err(name: &str, text: &str) -> CalibError {
        load(write_temp(name, text)).unwrap_err()
    }

    #[test]
    fn opencv_errors() {
        let e = err(
            "c.yaml",
            &PINHOLE_YAML.replace(
                "cols: 5\n   dt: d\n   data: [ -0.28, 0.07, 1.0e-03, -2.0e-04, 0. ]",
                "cols: 6\n   dt: d\n   data: [ -0.28, 0.07, 1.0e-03, -2.0e-04, 0., 0.3 ]",
            ),
        );
        assert_eq!(e.key(), Some("distortion_coefficients"));
        assert_eq!(e.line(), Some(11));
        assert!(
            e.to_string()
                .starts_with(&format!("{}:11: distortion_coefficients:", e_path(&e))),
            "{e}"
        );

        let e = err(
            "c.yaml",
            &PINHOLE_YAML.replace("rows: 3\n   cols: 3", "rows: 2\n   cols: 3"),
        );
        assert_eq!(e.key(), Some("camera_matrix"));
        assert_eq!(e.line(), Some(6));

        let e = err("c.yaml", &PINHOLE_YAML.replace("camera_matrix", "cam_mat"));
        assert_eq!(e.key(), Some("camera_matrix"));

        let e = err("c.yaml", &PINHOLE_YAML.replace("image_width: 640\n", ""));
        assert_eq!(e.key(), Some("image_width"));

        let e = err(
            "c.yaml",
            &FISHEYE_YAML.replace(
                "rows: 4\n   cols: 1\n   dt: d\n   data: [ 0.0286, 0.0029, -0.0015, -0.0045 ]",
                "rows: 5\n   cols: 1\n   dt: d\n   data: [ 0.0286, 0.0029, -0.0015, -0.0045, 0.1 ]",
            ),
        );
        assert_eq!(e.key(), Some("dist_coeffs"));
        assert!(e.to_string().contains("fisheye model needs 4"), "{e}");

        let e = err("c.json", &MEI_JSON.replace("\"cols\": 4", "\"cols\": 5"));
        assert_eq!(e.key(), Some("D"));
        assert_eq!(e.line(), Some(13));

        let e = err(
            "c.json",
            &MEI_JSON.replace("414.1, 0.0, 376.0", "-414.1, 0.0, 376.0"),
        );
        assert_eq!(e.key(), Some("camera_matrix"));
        assert!(e.to_string().contains("fx: must be > 0"), "{e}");

        let e = err(
            "c.yaml",
            &PINHOLE_YAML.replace("image_height: 480", "image_height: [480"),
        );
        assert!(
            matches!(e, CalibError::Syntax { line: Some(_), .. }),
            "{e:?}"
        );
    }

    fn e_path(e: &CalibError) -> String {
        match e {
            CalibError::Key { path, .. } => path.display().to_string(),
            _ => String::new(),
        }
    }
}
