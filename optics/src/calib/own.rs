//! The project's own calibration TOML.
//!
//! ```toml
//! reference = "rig"            # optional: name of the frame of t_cam_ref (default "rig")
//!
//! [[camera]]                   # or a single [camera] table
//! name = "front"               # optional (default cam0, cam1, ...)
//! model = "kb4"                # see the table below
//! width = 1280
//! height = 800
//! fx = 331.38                  # pixels; OpenCV pixel convention (centres at integers)
//! fy = 332.59
//! cx = 632.95
//! cy = 401.43
//! k1 = 0.0286                  # model parameters (absent optional ones are 0)
//! k2 = 0.0029
//! k3 = -0.0015
//! k4 = -0.0045
//! fov_deg = 195                # optional: lens field of view, rays beyond are invalid
//! t_cam_ref = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]   # optional, row-major
//! ```
//!
//! | model | required | optional |
//! |---|---|---|
//! | `pinhole` | fx fy cx cy | k1 k2 p1 p2 k3 |
//! | `fov` | fx fy cx cy w | |
//! | `kb4` | fx fy cx cy | k1 k2 k3 k4 alpha (skew) |
//! | `equidistant`, `equisolid`, `stereographic`, `orthographic` | fx fy cx cy | |
//! | `mei` | fx fy cx cy xi | k1 k2 p1 p2 |
//! | `ds` | fx fy cx cy xi alpha | |
//! | `eucm` | fx fy cx cy alpha beta | |
//! | `ucm` | fx fy cx cy alpha | |
//! | `ocam` | ss center_row center_col | invpol c (1) d (0) e (0) |
//!
//! Unknown keys, and keys that do not apply to the model, are errors.

use super::{Calibration, Camera, Result, Src, isometry_from_rows};
use crate::model::{CameraModel, Intrinsics, Ocam, Projection, RadTan};
use nalgebra::Isometry3;
use std::fmt::Write as _;
use toml::{Table, Value};

const COMMON: &[&str] = &["name", "model", "width", "height", "fov_deg", "t_cam_ref"];
const K: &[&str] = &["fx", "fy", "cx", "cy"];

/// Required and optional parameter keys of a model.
fn params(model: &str) -> Option<(&'static [&'static str], &'static [&'static str])> {
    Some(match model {
        "pinhole" => (&[], &["k1", "k2", "p1", "p2", "k3"]),
        "fov" => (&["w"], &[]),
        "kb4" => (&[], &["k1", "k2", "k3", "k4", "alpha"]),
        "equidistant" | "equisolid" | "stereographic" | "orthographic" => (&[], &[]),
        "mei" => (&["xi"], &["k1", "k2", "p1", "p2"]),
        "ds" => (&["xi", "alpha"], &[]),
        "eucm" => (&["alpha", "beta"], &[]),
        "ucm" => (&["alpha"], &[]),
        "ocam" => (
            &["ss", "center_row", "center_col"],
            &["invpol", "c", "d", "e"],
        ),
        _ => return None,
    })
}

const MODELS: &str = "pinhole, fov, kb4, equidistant, equisolid, stereographic, orthographic, mei, ds, eucm, ucm, ocam";

fn line_of_offset(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

pub(super) fn parse(src: &Src<'_>) -> Result<Calibration> {
    let table: Table = src.text.parse().map_err(|e: toml::de::Error| {
        let line = e.span().map(|s| line_of_offset(src.text, s.start));
        src.syntax(line, e.message().trim().to_string())
    })?;
    let mut reference = "rig".to_string();
    let mut cameras_v: Vec<&Table> = Vec::new();
    let mut single = false;
    for (key, value) in &table {
        let line = src.line_of_key(1, key);
        match key.as_str() {
            "reference" => {
                reference = value
                    .as_str()
                    .ok_or_else(|| src.key(line, "reference", "expected a string"))?
                    .to_string();
            }
            "camera" => match value {
                Value::Table(t) => {
                    single = true;
                    cameras_v.push(t);
                }
                Value::Array(a) => {
                    for (i, v) in a.iter().enumerate() {
                        cameras_v.push(v.as_table().ok_or_else(|| {
                            src.key(line, format!("camera[{i}]"), "expected a table")
                        })?);
                    }
                }
                _ => {
                    return Err(src.key(
                        line,
                        "camera",
                        "expected a [camera] table or [[camera]] tables",
                    ));
                }
            },
            other => return Err(src.key(line, other, "unknown key (expected reference, camera)")),
        }
    }
    if cameras_v.is_empty() {
        return Err(src.key(None, "camera", "missing: no [camera] or [[camera]] table"));
    }
    let header = if single { "[camera]" } else { "[[camera]]" };
    let mut cameras = Vec::with_capacity(cameras_v.len());
    let mut header_line = 0;
    for (i, t) in cameras_v.into_iter().enumerate() {
        header_line = src
            .line_where(header_line + 1, |l| l == header)
            .unwrap_or(header_line);
        let prefix = if single {
            "camera".to_string()
        } else {
            format!("camera[{i}]")
        };
        cameras.push(camera(src, t, &prefix, header_line.max(1), i)?);
    }
    Ok(Calibration { reference, cameras })
}

fn camera(src: &Src<'_>, t: &Table, prefix: &str, from: usize, index: usize) -> Result<Camera> {
    let line = |key: &str| src.line_of_key(from, key);
    let key_name = |key: &str| format!("{prefix}.{key}");
    let head = Some(from).filter(|&l| {
        src.text
            .lines()
            .nth(l - 1)
            .is_some_and(|s| s.trim().starts_with('['))
    });
    let model_name = match t.get("model") {
        None => {
            return Err(src.key(
                head,
                key_name("model"),
                format!("missing (one of {MODELS})"),
            ));
        }
        Some(v) => v
            .as_str()
            .ok_or_else(|| src.key(line("model"), key_name("model"), "expected a string"))?,
    };
    let (required, optional) = params(model_name).ok_or_else(|| {
        src.key(
            line("model"),
            key_name("model"),
            format!("unknown model `{model_name}` (one of {MODELS})"),
        )
    })?;
    let uses_k = model_name != "ocam";
    for key in t.keys() {
        let known = COMMON.contains(&key.as_str())
            || required.contains(&key.as_str())
            || optional.contains(&key.as_str())
            || (uses_k && K.contains(&key.as_str()));
        if !known {
            let all_params = [
                "fx",
                "fy",
                "cx",
                "cy",
                "k1",
                "k2",
                "k3",
                "k4",
                "p1",
                "p2",
                "alpha",
                "beta",
                "xi",
                "w",
                "ss",
                "invpol",
                "center_row",
                "center_col",
                "c",
                "d",
                "e",
            ];
            let msg = if all_params.contains(&key.as_str()) {
                format!("does not apply to model `{model_name}`")
            } else {
                "unknown key".to_string()
            };
            return Err(src.key(line(key), key_name(key), msg));
        }
    }
    let num = |key: &str| -> Result<Option<f64>> {
        match t.get(key) {
            None => Ok(None),
            Some(Value::Float(f)) => Ok(Some(*f)),
            Some(Value::Integer(i)) => Ok(Some(*i as f64)),
            Some(_) => Err(src.key(line(key), key_name(key), "expected a number")),
        }
    };
    let req = |key: &str| -> Result<f64> {
        num(key)?.ok_or_else(|| {
            src.key(
                head,
                key_name(key),
                format!("missing (model `{model_name}` needs it)"),
            )
        })
    };
    let opt = |key: &str| -> Result<f64> { Ok(num(key)?.unwrap_or(0.0)) };
    let size = |key: &str| -> Result<u32> {
        match t.get(key) {
            None => Err(src.key(head, key_name(key), "missing")),
            Some(Value::Integer(i)) if *i > 0 && *i <= u32::MAX as i64 => Ok(*i as u32),
            Some(_) => Err(src.key(line(key), key_name(key), "expected a positive integer")),
        }
    };
    let list = |key: &str| -> Result<Option<Vec<f64>>> {
        match t.get(key) {
            None => Ok(None),
            Some(Value::Array(a)) => a
                .iter()
                .map(|v| match v {
                    Value::Float(f) => Ok(*f),
                    Value::Integer(i) => Ok(*i as f64),
                    _ => Err(src.key(line(key), key_name(key), "expected a list of numbers")),
                })
                .collect::<Result<Vec<f64>>>()
                .map(Some),
            Some(_) => Err(src.key(line(key), key_name(key), "expected a list of numbers")),
        }
    };
    let name = match t.get("name") {
        None => format!("cam{index}"),
        Some(v) => v
            .as_str()
            .ok_or_else(|| src.key(line("name"), key_name("name"), "expected a string"))?
            .to_string(),
    };
    let width = size("width")?;
    let height = size("height")?;
    let k = || -> Result<Intrinsics> {
        Ok(Intrinsics::new(
            req("fx")?,
            req("fy")?,
            req("cx")?,
            req("cy")?,
        ))
    };
    let radtan = || -> Result<RadTan> {
        Ok(RadTan::new(
            opt("k1")?,
            opt("k2")?,
            opt("p1")?,
            opt("p2")?,
            opt("k3")?,
        ))
    };
    let projection = match model_name {
        "pinhole" => Projection::Pinhole {
            k: k()?,
            radtan: radtan()?,
        },
        "fov" => Projection::Fov {
            k: k()?,
            w: req("w")?,
        },
        "kb4" => Projection::Kb4 {
            k: k()?,
            k1: opt("k1")?,
            k2: opt("k2")?,
            k3: opt("k3")?,
            k4: opt("k4")?,
            alpha: opt("alpha")?,
        },
        "equidistant" => Projection::Equidistant { k: k()? },
        "equisolid" => Projection::Equisolid { k: k()? },
        "stereographic" => Projection::Stereographic { k: k()? },
        "orthographic" => Projection::Orthographic { k: k()? },
        "mei" => Projection::Mei {
            k: k()?,
            xi: req("xi")?,
            radtan: radtan()?,
        },
        "ds" => Projection::DoubleSphere {
            k: k()?,
            xi: req("xi")?,
            alpha: req("alpha")?,
        },
        "eucm" => Projection::Eucm {
            k: k()?,
            alpha: req("alpha")?,
            beta: req("beta")?,
        },
        "ucm" => Projection::Ucm {
            k: k()?,
            alpha: req("alpha")?,
        },
        _ => Projection::Ocam(Ocam {
            ss: list("ss")?
                .ok_or_else(|| src.key(head, key_name("ss"), "missing (model `ocam` needs it)"))?,
            invpol: list("invpol")?.unwrap_or_default(),
            center_row: req("center_row")?,
            center_col: req("center_col")?,
            c: num("c")?.unwrap_or(1.0),
            d: opt("d")?,
            e: opt("e")?,
        }),
    };
    let model = CameraModel::new(width, height, projection)
        .map_err(|e| src.key(line(e.param).or(head), key_name(e.param), e.reason))?;
    let model = match num("fov_deg")? {
        Some(fov) => model
            .with_fov_deg(fov)
            .map_err(|e| src.key(line("fov_deg"), key_name("fov_deg"), e.reason))?,
        None => model,
    };
    let t_cam_ref = match t.get("t_cam_ref") {
        None => Isometry3::identity(),
        Some(v) => {
            let bad = |msg: String| src.key(line("t_cam_ref"), key_name("t_cam_ref"), msg);
            let rows = v
                .as_array()
                .ok_or_else(|| bad("expected a 4x4 matrix (list of 4 rows)".into()))?;
            let mut flat = Vec::with_capacity(16);
            for row in rows {
                for x in row
                    .as_array()
                    .ok_or_else(|| bad("expected a 4x4 matrix (list of 4 rows)".into()))?
                {
                    flat.push(match x {
                        Value::Float(f) => *f,
                        Value::Integer(i) => *i as f64,
                        _ => return Err(bad("expected numbers".into())),
                    });
                }
            }
            if rows.len() != 4 {
                return Err(bad(format!("expected 4 rows, found {}", rows.len())));
            }
            isometry_from_rows(&flat)
                .map_err(|e| src.value(line("t_cam_ref"), key_name("t_cam_ref"), e))?
        }
    };
    Ok(Camera {
        name,
        model,
        t_cam_ref,
    })
}

/// Writes a calibration in the project's TOML (readable back by [`super::load`]).
pub fn to_toml(calib: &Calibration) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "reference = {:?}", calib.reference);
    for cam in &calib.cameras {
        let m = &cam.model;
        let _ = writeln!(
            s,
            "\n[[camera]]\nname = {:?}\nmodel = {:?}",
            cam.name,
            m.projection().name()
        );
        let _ = writeln!(s, "width = {}\nheight = {}", m.width(), m.height());
        let kv = |s: &mut String, k: &str, v: f64| {
            let _ = writeln!(s, "{k} = {v:?}");
        };
        if let Some(k) = m.projection().intrinsics() {
            kv(&mut s, "fx", k.fx);
            kv(&mut s, "fy", k.fy);
            kv(&mut s, "cx", k.cx);
            kv(&mut s, "cy", k.cy);
        }
        let radtan = |s: &mut String, d: &RadTan, k3: bool| {
            kv(s, "k1", d.k1);
            kv(s, "k2", d.k2);
            kv(s, "p1", d.p1);
            kv(s, "p2", d.p2);
            if k3 {
                kv(s, "k3", d.k3);
            }
        };
        match m.projection() {
            Projection::Pinhole { radtan: d, .. } => radtan(&mut s, d, true),
            Projection::Fov { w, .. } => kv(&mut s, "w", *w),
            Projection::Kb4 {
                k1,
                k2,
                k3,
                k4,
                alpha,
                ..
            } => {
                for (n, v) in [
                    ("k1", k1),
                    ("k2", k2),
                    ("k3", k3),
                    ("k4", k4),
                    ("alpha", alpha),
                ] {
                    kv(&mut s, n, *v);
                }
            }
            Projection::Mei { xi, radtan: d, .. } => {
                kv(&mut s, "xi", *xi);
                radtan(&mut s, d, false);
            }
            Projection::DoubleSphere { xi, alpha, .. } => {
                kv(&mut s, "xi", *xi);
                kv(&mut s, "alpha", *alpha);
            }
            Projection::Eucm { alpha, beta, .. } => {
                kv(&mut s, "alpha", *alpha);
                kv(&mut s, "beta", *beta);
            }
            Projection::Ucm { alpha, .. } => kv(&mut s, "alpha", *alpha),
            Projection::Ocam(o) => {
                let list = |v: &[f64]| {
                    v.iter()
                        .map(|x| format!("{x:?}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                };
                let _ = writeln!(s, "ss = [{}]\ninvpol = [{}]", list(&o.ss), list(&o.invpol));
                kv(&mut s, "center_row", o.center_row);
                kv(&mut s, "center_col", o.center_col);
                kv(&mut s, "c", o.c);
                kv(&mut s, "d", o.d);
                kv(&mut s, "e", o.e);
            }
            Projection::Equidistant { .. }
            | Projection::Equisolid { .. }
            | Projection::Stereographic { .. }
            | Projection::Orthographic { .. } => {}
        }
        if let Some(fov) = m.lens_fov_deg() {
            let _ = writeln!(s, "fov_deg = {fov:?}");
        }
        if cam.t_cam_ref != Isometry3::identity() {
            let h = cam.t_cam_ref.to_homogeneous();
            let rows: Vec<String> = (0..4)
                .map(|i| {
                    format!(
                        "[{}]",
                        (0..4)
                            .map(|j| format!("{:?}", h[(i, j)]))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })
                .collect();
            let _ = writeln!(s, "t_cam_ref = [{}]", rows.join(", "));
        }
    }
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::{CalibError, load, tests::write_temp};
    use super::*;

    const KB4: &str = r#"
reference = "rig"

[camera]
name = "front"
model = "kb4"
width = 1280
height = 800
fx = 331.38
fy = 332.59
cx = 632.95
cy = 401.43
k1 = 0.0286
k2 = 0.0029
k3 = -0.0015
k4 = -0.0045
fov_deg = 195
"#;

    #[test]
    fn single_camera() {
        let c = load(write_temp("cam.toml", KB4)).unwrap();
        assert_eq!(c.reference, "rig");
        assert_eq!(c.cameras.len(), 1);
        let cam = &c.cameras[0];
        assert_eq!(cam.name, "front");
        assert_eq!((cam.model.width(), cam.model.height()), (1280, 800));
        assert!(
            matches!(cam.model.projection(), Projection::Kb4 { k1, k4, .. } if *k1 == 0.0286 && *k4 == -0.0045)
        );
        assert_eq!(cam.model.lens_fov_deg(), Some(195.0));
        assert_eq!(cam.t_cam_ref, Isometry3::identity());
    }

    #[test]
    fn several_cameras_and_round_trip() {
        let text = r#"
[[camera]]
model = "ds"
width = 752
height = 480
fx = 349.7
fy = 349.6
cx = 365.4
cy = 238.5
xi = -0.2
alpha = 0.58

[[camera]]
name = "back"
model = "ocam"
width = 1024
height = 768
ss = [-193.4, 0.0, 1.2767e-3, -3.0875e-6, 7.5408e-9]
invpol = [283.38, 170.39]
center_row = 383.5
center_col = 510.7
c = 0.9997
d = -0.00015
e = 0.00023
t_cam_ref = [[-1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]
"#;
        let c = load(write_temp("rig.toml", text)).unwrap();
        assert_eq!(c.cameras.len(), 2);
        assert_eq!(c.cameras[0].name, "cam0");
        assert_eq!(c.cameras[1].name, "back");
        assert!((c.cameras[1].t_cam_ref.translation.vector.x - 0.1).abs() < 1e-15);
        assert!((c.cameras[1].t_cam_ref.rotation.angle() - std::f64::consts::PI).abs() < 1e-12);
        let again = load(write_temp("again.toml", &to_toml(&c))).unwrap();
        assert_eq!(again.cameras.len(), 2);
        for (a, b) in c.cameras.iter().zip(&again.cameras) {
            assert_eq!(a.model, b.model);
            assert_eq!(a.name, b.name);
            assert!(
                (a.t_cam_ref.to_homogeneous() - b.t_cam_ref.to_homogeneous())
                    .abs()
                    .max()
                    < 1e-12
            );
        }
        let kb4 = load(write_temp("kb4.toml", KB4)).unwrap();
        let again = load(write_temp("kb4b.toml", &to_toml(&kb4))).unwrap();
        assert_eq!(kb4.cameras[0].model, again.cameras[0].model);
    }

    fn err(text: &str) -> CalibError {
        load(write_temp("bad.toml", text)).unwrap_err()
    }

    #[test]
    fn errors_name_file_key_and_line() {
        let e = err(&KB4.replace("k4 = -0.0045", "k4 = -0.0045\nxi = 1.0"));
        assert_eq!(e.key(), Some("camera.xi"));
        assert_eq!(e.line(), Some(17));
        let msg = e.to_string();
        assert!(
            msg.contains("bad.toml:17: camera.xi: does not apply to model `kb4`"),
            "{msg}"
        );

        let e = err(&KB4.replace("fx = 331.38\n", ""));
        assert_eq!(e.key(), Some("camera.fx"));
        assert_eq!(e.line(), Some(4), "{e}");

        let e = err(&KB4.replace("model = \"kb4\"", "model = \"kb5\""));
        assert_eq!(e.key(), Some("camera.model"));
        assert!(e.to_string().contains("unknown model `kb5`"));

        let e = err(&KB4.replace("fy = 332.59", "fy = -1.0"));
        assert_eq!(e.key(), Some("camera.fy"));
        assert_eq!(e.line(), Some(10));

        let e = err(&KB4.replace("width = 1280", "width = \"wide\""));
        assert_eq!(e.key(), Some("camera.width"));

        let e = err(&KB4.replace("fov_deg = 195", "fov_deg = 400"));
        assert_eq!(e.key(), Some("camera.fov_deg"));

        let e = err(&KB4.replace("fx = 331.38", "fx = [1"));
        assert!(
            matches!(e, CalibError::Syntax { line: Some(10), .. }),
            "{e:?}"
        );
        assert!(e.to_string().contains("bad.toml:10:"), "{e}");

        let e = err("reference = \"x\"\n");
        assert_eq!(e.key(), Some("camera"));
        let e = err(&KB4.replace("reference = \"rig\"", "colour = 1"));
        assert_eq!(e.key(), Some("colour"));
        assert_eq!(e.line(), Some(2));
        let e = err(&KB4.replace("fov_deg = 195", "t_cam_ref = [[1, 0], [0, 1]]"));
        assert_eq!(e.key(), Some("camera.t_cam_ref"));
    }
}
